"""vibroelasto: ultrasound vibro-elastography from RF frames to elastograms.

Subpackages: ``io`` (readers, the RF container, product files), ``tracking``
(windowed NCC along A-lines), ``identification`` (mechanical parameters from
motion), ``controlsim`` (the hand-held probe and its vibration absorber),
``data`` (simulated phantoms and scans) and ``pipeline`` (stages, batch).
"""
from vibroelasto._util.version import __version__

__all__ = ["__version__"]
