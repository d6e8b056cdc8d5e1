"""vibroelasto: ultrasound vibro-elastography from RF frames to elastograms.

The main job in five functions, each what its command does (README, "From Python")::

    import vibroelasto as ve
    scan = ve.read_rf("scan.h5")                 # any supported format
    d = ve.track(scan)                           # displacement of every window and line
    r = ve.identify(ve.compensate(d))            # relative stiffness, per element and line
    r.plot()                                     # the elastogram, in mm at true aspect

- :func:`read_rf`: :func:`vibroelasto.io.read_rf`, an :class:`~vibroelasto.io.RFScan`;
- :func:`track`: :func:`vibroelasto.tracking.track_scan`, a
  :class:`~vibroelasto.tracking.Displacements`;
- :func:`compensate`: :func:`vibroelasto.compensation.compensate`;
- :func:`identify`: :func:`vibroelasto.identification.identify`, an
  :class:`~vibroelasto.identification.IdentificationResult`;
- :func:`simulate`: :func:`vibroelasto.data.simulate.simulate`, a simulated scan with its
  ground truth.

Each is imported when first used, so ``import vibroelasto`` stays light. The subpackages
(docs/ARCHITECTURE.md): ``io`` (file formats), ``tracking``, ``compensation``,
``identification``, ``controlsim`` (the hand-held probe and its absorber), ``data``
(simulated phantoms and scans), ``evaluation``, ``plotting``, ``pipeline`` and ``cli``.
"""
from vibroelasto._util.version import __version__

#: The top-level functions: name -> (module, attribute), imported on first use.
_LAZY = {"read_rf": ("vibroelasto.io.readers", "read_rf"),
         "track": ("vibroelasto.tracking.scan", "track_scan"),
         "compensate": ("vibroelasto.compensation", "compensate"),
         "identify": ("vibroelasto.identification.api", "identify"),
         "simulate": ("vibroelasto.data.simulate", "simulate")}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        module, attribute = _LAZY[name]
        value = getattr(importlib.import_module(module), attribute)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'vibroelasto' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
