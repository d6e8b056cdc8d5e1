"""vibroelasto: ultrasound vibro-elastography from RF frames to elastograms.

Subpackages: ``io`` (readers, the RF container, product files), ``tracking``
(windowed NCC along A-lines), ``identification`` (mechanical parameters from
motion), ``controlsim`` (the hand-held probe and its vibration absorber),
``data`` (simulated phantoms and scans) and ``pipeline`` (stages, batch).
"""
from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("vibroelasto")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
