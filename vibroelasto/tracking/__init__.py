"""Windowed normalized cross-correlation along A-lines: displacement, quality and strain.

>>> from vibroelasto.tracking import TrackingParams, track_scan, axial_strain
"""
from vibroelasto.tracking.params import TrackingParams
from vibroelasto.tracking.quality import outlier_fraction
from vibroelasto.tracking.result import Displacements, TrackingQuality
from vibroelasto.tracking.strain import axial_strain
from vibroelasto.tracking.scan import track_scan
from vibroelasto.tracking.track import FrameTracker, iter_track_scan, track

__all__ = ["TrackingParams", "Displacements", "TrackingQuality", "track", "track_scan",
           "iter_track_scan", "FrameTracker", "axial_strain", "outlier_fraction"]
