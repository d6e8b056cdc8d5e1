"""The hand-held probe and its active vibration absorber: models, tuning, stability,
operational ranges and time-domain simulation (docs/theory.md section 7, thesis chapters 2-4).

The data simulator calls :func:`probe_motion`::

    from vibroelasto.controlsim import probe_motion, named_parameters
    motion = probe_motion(force_n, dt_s, absorber="dr", params=named_parameters("thesis-ch3"),
                          tune_frequency_hz=10.0)
    motion.probe_displacement_m   # (n,), m, positive into the tissue
"""
from .paramfile import load_parameters, parameters_from_dict, parameters_to_toml, resolve_parameters
from .params import (NAMED_SETS, AbsorberParams, ActuatorParams, FilterParams, PrimaryParams,
                     SystemParams, named_parameters)
from .simulate import ABSORBERS, ProbeMotion, probe_motion
from .stability import (DominantRoot, OperationalRange, dr_dominant_root, operational_range,
                        pi_dominant_root, rhp_count)
from .tuning import DRTuning, PITuning, dr_max_frequency_hz, tune_dr, tune_pi

__all__ = [
    "ABSORBERS", "NAMED_SETS", "AbsorberParams", "ActuatorParams", "DRTuning", "DominantRoot",
    "FilterParams", "OperationalRange", "PITuning", "PrimaryParams", "ProbeMotion",
    "SystemParams", "dr_dominant_root", "dr_max_frequency_hz", "load_parameters",
    "named_parameters", "operational_range", "parameters_from_dict", "parameters_to_toml",
    "pi_dominant_root", "probe_motion", "resolve_parameters", "rhp_count", "tune_dr", "tune_pi",
]
