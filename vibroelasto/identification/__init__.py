"""Mechanical parameters from tracked motion: derivative estimators, MSD identification
from a moving reference, and transfer-function elasticity."""
from vibroelasto.identification.api import (IdentificationParams, IdentificationResult,
                                            identify, identify_array)
from vibroelasto.identification.compensate import (CompensationParams, compensate,
                                                   compensate_array)
from vibroelasto.identification.derivatives import (BandpassFilter, ConsistentFilter,
                                                    DerivativeEstimator,
                                                    KalmanSmoother, Kinematics, ThesisFilter)

__all__ = ["IdentificationParams", "IdentificationResult", "identify", "identify_array",
           "CompensationParams", "compensate", "compensate_array", "DerivativeEstimator",
           "BandpassFilter", "ConsistentFilter", "KalmanSmoother", "ThesisFilter",
           "Kinematics"]
