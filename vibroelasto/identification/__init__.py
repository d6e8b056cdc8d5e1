"""Mechanical parameters from tracked motion: transfer-function elasticity (``tf``),
mass-spring-damper chains from a moving reference (``msd-ls``, ``msd-iv``, ``msd-vp``)
and the 2-D model-based inversion (``fem``).

:func:`identify` is the entry point (:func:`identify_array` its array twin); its
parameters are :class:`IdentificationParams`, the method and one section per method
(:class:`TFParams`, :class:`MSDParams`, :class:`InversionParams`); it returns an
:class:`IdentificationResult`. Each method lives in a private module of its own
(``_tf``, ``_msd``, ``_fem``) beside the numerics it uses (``tf``, ``msd``, ``inversion``,
``derivatives``, ``probe_band``, ``viscosity``).
"""
from vibroelasto.compensation import CompensationParams, compensate, compensate_array
from vibroelasto.identification.api import identify, identify_array
from vibroelasto.identification.derivatives import (BandpassFilter, ConsistentFilter,
                                                    DerivativeEstimator,
                                                    KalmanSmoother, Kinematics, ThesisFilter)
from vibroelasto.identification.params import (METHODS, IdentificationParams,
                                               InversionParams, MSDParams, TFParams)
from vibroelasto.identification.result import IdentificationResult, ProbeChoice

__all__ = ["IdentificationParams", "TFParams", "MSDParams", "InversionParams", "METHODS",
           "IdentificationResult", "ProbeChoice", "identify", "identify_array",
           "CompensationParams", "compensate", "compensate_array", "DerivativeEstimator",
           "BandpassFilter", "ConsistentFilter", "KalmanSmoother", "ThesisFilter",
           "Kinematics"]
