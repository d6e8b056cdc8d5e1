"""Identification parameters for the tests' chains.

The chains these tests simulate have one mass per tracking window (the thesis's set-ups,
5.1.4 and 5.2.2), so every window is a node (``node_stride = 1``, where the default 4
averages four windows of a finer continuum), and the transfer-function band rule looks up
to 5 Hz (their excitations are coherent from the lowest bins, where the default 10 Hz
suits the default 5-25 Hz sweep). Their masses are lumped at the nodes, so the MSD
methods use the thesis's lumped mass model (the default, consistent bar elements, is
for elements that span a continuum).
"""
from vibroelasto.identification import IdentificationParams

PER_WINDOW = {"node_stride": 1, "max_band_hz": 5.0, "mass_model": "lumped"}


def chain_params(**kw) -> IdentificationParams:
    """``IdentificationParams`` with :data:`PER_WINDOW` under ``kw``."""
    return IdentificationParams(**{**PER_WINDOW, **kw})

#: The same settings as ``vibroelasto identify`` flags.
PER_WINDOW_FLAGS = ["--node-stride", "1", "--max-band", "5", "--mass-model", "lumped"]
