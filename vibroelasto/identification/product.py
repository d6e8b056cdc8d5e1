"""The identification product ``results.h5``, format version 2: atomic writer and reader.

Schema (docs/FORMATS.md, "Results product"): every per-element dataset is an image
``(n_elements, n_lines)`` (spectra ``(n_elements, n_lines, n_freq)``), per-frame ones
``(n_frames, n_lines)``, per-line ones ``(n_lines, ...)``, as the result's
(:mod:`vibroelasto.identification.result`); the diagnostics and the parameters are root
attributes. Version 1 (per-element arrays ``(n_lines, n_elements)``, a ``param_<name>``
attribute per input) is refused with the command that writes version 2.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vibroelasto.errors import ConfigError, SchemaError
from vibroelasto._util.atomic import atomic_path
from vibroelasto.identification.params import IdentificationParams
from vibroelasto.identification.result import IdentificationResult, ProbeChoice
from vibroelasto.io.h5access import check_all
from vibroelasto.io.h5write import new_hdf5
from vibroelasto.io.hdf5 import check_product_format, open_hdf5, provenance_attrs

FORMAT_NAME = "vibroelasto.results"
FORMAT_VERSION = 2
REQUIRED = ("relative_stiffness", "coherence", "element_depth_m", "lateral_m")
OPTIONAL = ("node_depth_m", "band_hz", "mass", "damping", "stiffness", "probe_acceleration",
            "line_converged", "line_iterations", "frequency_hz", "transfer_magnitude",
            "coherence_spectra", "reference_elements", "youngs_modulus_pa",
            "shear_viscosity_pa_s", "stiffness_error")
BOOLEAN = ("line_converged", "reference_elements")
GROUPS = ("history", "relative_se")
#: Scalar diagnostics stored as root attributes of the same name (None: not written).
SCALARS = ("converged", "n_iterations", "message", "node_stride", "motion_reference",
           "identified_from", "cutoff_hz", "instruments", "reference_unreliable_lines",
           "misfit", "model_elements", "pad_m", "density_kg_m3", "scale_source",
           "regularization", "scale_error")
UNITS = {"relative_stiffness": "1 (k_e / k_ref)", "coherence": "1", "element_depth_m": "m",
         "lateral_m": "m", "node_depth_m": "m", "band_hz": "Hz",
         "mass": "s^2 (m / k_ref)", "damping": "s (b / k_ref)", "stiffness": "1 (k / k_ref)",
         "probe_acceleration": "m/s^2", "frequency_hz": "Hz", "transfer_magnitude": "1",
         "coherence_spectra": "1", "youngs_modulus_pa": "Pa", "shear_viscosity_pa_s": "Pa s",
         "stiffness_error": "1 (standard error of ln modulus)"}
AXES = {"relative_stiffness": "element, line", "coherence": "element, line",
        "mass": "element, line", "damping": "element, line", "stiffness": "element, line",
        "reference_elements": "element, line", "probe_acceleration": "frame, line",
        "youngs_modulus_pa": "element, line", "shear_viscosity_pa_s": "element, line",
        "stiffness_error": "element, line",
        "transfer_magnitude": "element, line, frequency",
        "coherence_spectra": "element, line, frequency", "band_hz": "line, (lo, hi)"}
FIX_V1 = ("it was written by an earlier vibroelasto (per-element arrays (n_lines, "
          "n_elements)); identify the motion again (`vibroelasto identify` or `run`) to "
          "write version 2")


def _put(f, name, data):
    data = np.asarray(data)
    if data.dtype == bool:
        data = data.astype(np.uint8)
    kw = dict(chunks=True, fletcher32=True) if data.ndim and data.size else {}
    ds = f.create_dataset(name, data=data, **kw)
    base = name.split("/")[-1]
    if base in UNITS:
        ds.attrs["units"] = UNITS[base]
    if name in AXES:
        ds.attrs["axes"] = AXES[name]
    return ds


def _attr(v):
    if isinstance(v, (bool, np.bool_)):
        return np.uint8(v)
    return v


def write_results(path, result, *, provenance: dict | None = None) -> Path:
    """Write an :class:`~vibroelasto.identification.IdentificationResult` atomically."""
    prov = provenance_attrs() if provenance is None else provenance
    with atomic_path(path) as tmp:
        with new_hdf5(tmp) as (f, _):       # a full disk: one error, the file closed cleanly
            f.attrs["format"] = FORMAT_NAME
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["method"] = result.method
            f.attrs["normalisation"] = result.normalisation
            f.attrs["mass_row_rule"] = ("row e of /mass is the mass of node e, the upper node "
                                        "of element e; NaN where not identified (node 0 and "
                                        "the deepest node)")
            f.attrs["params"] = json.dumps(result.params.as_dict())
            f.attrs["notes"] = json.dumps(list(result.notes))
            for name in SCALARS:
                value = getattr(result, name)
                if value is not None:
                    f.attrs[name] = _attr(value)
            if result.probe is not None:
                p = result.probe
                for k in ("model", "reason", "record", "band_source", "detection"):
                    f.attrs[f"probe_{k}"] = getattr(p, k)
                f.attrs["probe_bands_hz"] = json.dumps([list(b) for b in p.bands_hz])
                f.attrs["probe_tones_hz"] = json.dumps([float(t) for t in p.tones_hz])
                f.attrs["probe_evidence"] = json.dumps(p.evidence)
            for k, v in prov.items():
                f.attrs[k] = v
            for name in REQUIRED + OPTIONAL:
                value = getattr(result, name)
                if value is not None:
                    _put(f, name, value)
            for group in GROUPS:
                d = getattr(result, group)
                if d:
                    for key, arr in d.items():
                        _put(f, f"{group}/{key}", arr)
    return Path(path)


def _text(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def _json(attrs, name, path, default):
    if name not in attrs:
        return default
    try:
        return json.loads(_text(attrs[name]))
    except ValueError:
        raise SchemaError(f"root attribute {name} is not JSON", path=path) from None


def _scalar(v):
    v = v.item() if isinstance(v, np.generic) else v
    return _text(v) if isinstance(v, bytes) else v


def read_results(path) -> IdentificationResult:
    """Read ``results.h5`` into an :class:`~vibroelasto.identification.IdentificationResult`."""
    path = Path(path)
    with open_hdf5(path, kind="a results product") as f:
        check_product_format(f, FORMAT_NAME, FORMAT_VERSION, path, fix=FIX_V1)
        check_all(f, path=path)     # every link kept inside, every dataset's storage checked
        missing = [n for n in REQUIRED if n not in f]
        if missing:
            raise SchemaError(f"lacks {', '.join('/' + n for n in missing)}", path=path)
        kw = {n: f[n][...] for n in REQUIRED + OPTIONAL if n in f}
        for n in BOOLEAN:
            if n in kw:
                kw[n] = kw[n].astype(bool)
        for group in GROUPS:
            if group in f:
                kw[group] = {k: f[group][k][...] for k in f[group]}
        attrs = f.attrs
        for name in SCALARS:
            if name in attrs:
                kw[name] = _scalar(attrs[name])
        if "converged" in kw:
            kw["converged"] = bool(kw["converged"])
        try:
            params = IdentificationParams.from_dict(_json(attrs, "params", path, None))
        except (ConfigError, TypeError) as exc:
            raise SchemaError(f"root attribute params does not hold identification "
                              f"parameters ({exc})", path=path) from None
        if "probe_model" in attrs:
            kw["probe"] = ProbeChoice(
                model=_text(attrs["probe_model"]), reason=_text(attrs.get("probe_reason", "")),
                record=_text(attrs.get("probe_record", "none")),
                band_source=_text(attrs.get("probe_band_source", "none")),
                bands_hz=tuple(tuple(b) for b in _json(attrs, "probe_bands_hz", path, [])),
                tones_hz=tuple(_json(attrs, "probe_tones_hz", path, [])),
                detection=_text(attrs.get("probe_detection", "")),
                evidence=_json(attrs, "probe_evidence", path, {}))
        shape = kw["relative_stiffness"].shape
        if kw["coherence"].shape != shape or kw["element_depth_m"].shape != shape[:1] \
                or kw["lateral_m"].shape != shape[1:]:
            raise SchemaError(f"/relative_stiffness {shape}, /coherence "
                              f"{kw['coherence'].shape}, /element_depth_m "
                              f"{kw['element_depth_m'].shape} and /lateral_m "
                              f"{kw['lateral_m'].shape} disagree", path=path)
        kw.setdefault("node_depth_m", np.zeros(shape[0] + 1))
        kw.setdefault("band_hz", np.full((shape[1], 2), np.nan))
        return IdentificationResult(
            method=_text(attrs.get("method", "")), params=params,
            normalisation=_text(attrs.get("normalisation", "")),
            notes=tuple(_json(attrs, "notes", path, [])), **kw)
