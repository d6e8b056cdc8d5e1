"""Synthetic scans with ground truth: phantoms, tissue motion, RF speckle, a vibrating probe.

- :mod:`~vibroelasto.data.phantom`: :class:`Phantom` (layers, inclusions) and the MSD chain of
  each A-line; :func:`named_phantom`, :func:`load_phantom` (TOML).
- :mod:`~vibroelasto.data.chain`: exact (zero-order-hold) motion of many chains at once.
- :mod:`~vibroelasto.data.fem`: the phantom as a 2-D plane-strain viscoelastic continuum
  (finite elements): :class:`FEMStepper`, the chains' counterpart, and :class:`FEMParams`.
- :mod:`~vibroelasto.data.excitation`: noise, sweep, tone, multi-tone and user forces.
- :mod:`~vibroelasto.data.rf`: RF speckle from moving scatterers seen from a moving probe.
- :mod:`~vibroelasto.data.scan`: :class:`ScanConfig`, :func:`simulate_scan` (native rf.h5 with
  the full /truth group), :func:`simulate_motion`.
- :mod:`~vibroelasto.data.presets`: the thesis's chains of sections 5.1.4 and 5.2.2 (motion only).
"""
from .chain import (ChainResponse, ChainStepper, chain_matrices, discretize, displacement_at_depth,
                    simulate_chain)
from .excitation import EXCITATION_KINDS, Excitation, ForceSignal, make_force
from .fem import FEMModel, FEMParams, FEMStepper, GridDisplacement
from .phantom import (NAMED_PHANTOMS, ChainParameters, Inclusion, Layer, Phantom, named_phantom,
                      phantom_chains)
from .phantom_toml import load_phantom, phantom_from_dict
from .presets import THESIS_PRESETS, ChainMotion, thesis_preset
from .rf import RFParams, RFRenderer, Scatterers, make_scatterers, pulse
from .scan import ScanConfig, ScanMotion, simulate_motion, simulate_scan

__all__ = [
    "EXCITATION_KINDS", "NAMED_PHANTOMS", "THESIS_PRESETS", "ChainMotion", "ChainParameters", "ChainResponse", "ChainStepper",
    "Excitation", "FEMModel", "FEMParams", "FEMStepper", "ForceSignal", "GridDisplacement",
    "Inclusion", "Layer", "Phantom", "RFParams", "RFRenderer",
    "ScanConfig", "ScanMotion", "Scatterers", "chain_matrices", "discretize",
    "displacement_at_depth", "load_phantom", "make_force", "make_scatterers", "named_phantom",
    "phantom_chains", "phantom_from_dict", "pulse", "simulate_chain", "simulate_motion",
    "simulate_scan", "thesis_preset",
]
