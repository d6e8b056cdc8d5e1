"""vibroelasto: ultrasound vibro-elastography from RF frames to elastograms.

Subpackages (docs/ARCHITECTURE.md): ``io`` (file formats: readers, the RF container,
HDF5 mechanics), ``tracking`` (windowed NCC along A-lines), ``identification``
(mechanical parameters from motion), ``controlsim`` (the hand-held probe and its
vibration absorber), ``data`` (simulated phantoms and scans), ``evaluation`` (elastogram
quality against truth), ``pipeline`` (stages, batch, images, reports) and ``cli``.
"""
from vibroelasto._util.version import __version__

__all__ = ["__version__"]
