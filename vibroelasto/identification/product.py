"""The identification product ``results.h5``, format version 1: atomic writer and reader.

Schema (docs/FORMATS.md, "Results product"): images ``/relative_stiffness`` and
``/coherence`` ``(n_elements, n_lines)``; axes ``/element_depth_m``, ``/lateral_m``,
``/node_depth_m``; ``/band_hz (n_lines, 2)``; for MSD methods (and TF with the viscosity
fit) ``/mass``, ``/damping``, ``/stiffness`` ``(n_lines, n_elements)`` relative to k_0,
``/relative_se/<name>``; for MSD ``/probe_acceleration (n_lines, n_frames)``,
``/history/{delta_m,delta_b,delta_k,cost} (n_lines, max_iter)``, ``/converged``,
``/n_iterations``; for TF ``/frequency_hz``, ``/transfer_magnitude`` and
``/coherence_spectra`` ``(n_lines, n_elements, n_freq)``. Root attributes ``format``,
``format_version``, ``method``, ``normalisation``, ``param_<name>`` and provenance.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vibroelasto.errors import SchemaError
from vibroelasto._util.atomic import atomic_path
from vibroelasto.identification.api import IdentificationResult
from vibroelasto.io.h5access import check_all
from vibroelasto.io.h5write import new_hdf5
from vibroelasto.io.hdf5 import check_product_format, open_hdf5, provenance_attrs

FORMAT_NAME = "vibroelasto.results"
FORMAT_VERSION = 1
REQUIRED = ("relative_stiffness", "coherence", "element_depth_m", "lateral_m")
OPTIONAL = ("node_depth_m", "band_hz", "mass", "damping", "stiffness", "probe_acceleration",
            "converged", "n_iterations", "frequency_hz", "transfer_magnitude",
            "coherence_spectra")
UNITS = {"relative_stiffness": "1 (k_e / k_0)", "coherence": "1", "element_depth_m": "m",
         "lateral_m": "m", "node_depth_m": "m", "band_hz": "Hz", "mass": "s^2 (m / k_0)",
         "damping": "s (b / k_0)", "stiffness": "1 (k / k_0)", "probe_acceleration": "m/s^2",
         "frequency_hz": "Hz", "transfer_magnitude": "1", "coherence_spectra": "1"}


def _put(f, name, data):
    data = np.asarray(data)
    if data.dtype == bool:
        data = data.astype(np.uint8)
    kw = dict(chunks=True, fletcher32=True) if data.ndim and data.size else {}
    ds = f.create_dataset(name, data=data, **kw)
    base = name.split("/")[-1]
    if base in UNITS:
        ds.attrs["units"] = UNITS[base]
    return ds


def write_results(path, result, *, provenance: dict | None = None) -> Path:
    """Write an :class:`~vibroelasto.identification.IdentificationResult` atomically."""
    prov = provenance_attrs() if provenance is None else provenance
    with atomic_path(path) as tmp:
        with new_hdf5(tmp) as (f, _):       # a full disk: one error, the file closed cleanly
            f.attrs["format"] = FORMAT_NAME
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["method"] = result.method
            f.attrs["normalisation"] = result.normalisation
            f.attrs["mass_column_rule"] = ("column e of /mass is the mass of node e, the upper "
                                           "node of element e; NaN where not identified "
                                           "(node 0 and the deepest node)")
            for k, v in result.parameters.items():
                f.attrs[f"param_{k}"] = json.dumps(v) if isinstance(v, (list, dict)) else v
            for k, v in prov.items():
                f.attrs[k] = v
            for name in REQUIRED + OPTIONAL:
                value = getattr(result, name)
                if value is not None:
                    _put(f, name, value)
            for group in ("history", "relative_se"):
                d = getattr(result, group)
                if d:
                    for key, arr in d.items():
                        _put(f, f"{group}/{key}", arr)
    return Path(path)


def read_results(path):
    """Read ``results.h5`` into an :class:`~vibroelasto.identification.IdentificationResult`."""
    path = Path(path)
    with open_hdf5(path, kind="a results product") as f:
        check_product_format(f, FORMAT_NAME, FORMAT_VERSION, path)
        check_all(f, path=path)     # every link kept inside, every dataset's storage checked
        missing = [n for n in REQUIRED if n not in f]
        if missing:
            raise SchemaError(f"lacks {', '.join('/' + n for n in missing)}", path=path)
        kw = {n: f[n][...] for n in REQUIRED + OPTIONAL if n in f}
        for n in ("converged",):
            if n in kw:
                kw[n] = kw[n].astype(bool)
        for group in ("history", "relative_se"):
            if group in f:
                kw[group] = {k: f[group][k][...] for k in f[group]}
        params = {}
        for k, v in f.attrs.items():
            if k.startswith("param_"):
                v = v.decode() if isinstance(v, bytes) else v
                v = v.item() if isinstance(v, np.generic) else v
                params[k[6:]] = v
        shape = kw["relative_stiffness"].shape
        if kw["coherence"].shape != shape or kw["element_depth_m"].shape != shape[:1] \
                or kw["lateral_m"].shape != shape[1:]:
            raise SchemaError(f"/relative_stiffness {shape}, /coherence "
                              f"{kw['coherence'].shape}, /element_depth_m "
                              f"{kw['element_depth_m'].shape} and /lateral_m "
                              f"{kw['lateral_m'].shape} disagree", path=path)
        if "node_depth_m" not in kw:
            kw["node_depth_m"] = np.zeros(shape[0] + 1)
        method = f.attrs.get("method", "")
        method = method.decode() if isinstance(method, bytes) else str(method)
        norm = f.attrs.get("normalisation", "")
        norm = norm.decode() if isinstance(norm, bytes) else str(norm)
        return IdentificationResult(method=method, normalisation=norm, parameters=params, **kw)
