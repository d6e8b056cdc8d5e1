"""Phantom files (TOML): a background, layers and inclusions (docs/FORMATS.md, "Phantom file").

Example::

    name = "two inclusions"
    depth_m = 0.04
    youngs_modulus_pa = 15e3
    density_kg_m3 = 1000

    [[layer]]
    top_m = 0.010
    bottom_m = 0.020
    youngs_modulus_pa = 30e3

    [[inclusion]]
    depth_m = 0.025
    lateral_m = -0.005
    radius_m = 0.004
    youngs_modulus_pa = 60e3
    viscosity_pa_s = 100

Unknown keys are rejected, naming the key and the table.
"""
from __future__ import annotations

from pathlib import Path

from vibroelasto.data.phantom import Inclusion, Layer, Phantom
from vibroelasto.errors import ConfigError


_TOP_KEYS = {"name", "depth_m", "youngs_modulus_pa", "viscosity_pa_s", "density_kg_m3",
             "layer", "inclusion"}
_LAYER_KEYS = {"top_m", "bottom_m", "youngs_modulus_pa", "viscosity_pa_s", "density_kg_m3"}
_INCLUSION_KEYS = {"depth_m", "lateral_m", "radius_m", "youngs_modulus_pa", "viscosity_pa_s",
                   "density_kg_m3"}
_REQUIRED = {"layer": {"top_m", "bottom_m", "youngs_modulus_pa"},
             "inclusion": {"depth_m", "lateral_m", "radius_m", "youngs_modulus_pa"}}


def _check_keys(table: dict, allowed: set, where: str, path) -> None:
    for key in table:
        if key not in allowed:
            raise ConfigError(f"{path}: unknown key {key!r} in {where}; allowed keys: "
                              f"{', '.join(sorted(allowed))}")


def _number(table, key, where, path):
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{path}: {where} {key}={v!r} must be a number (SI units)")
    return float(v)


def phantom_from_dict(d: dict, *, path="phantom") -> Phantom:
    """Build a :class:`Phantom` from the parsed TOML tables."""
    _check_keys(d, _TOP_KEYS, "the top level", path)
    regions = {"layer": [], "inclusion": []}
    for kind, cls, allowed in (("layer", Layer, _LAYER_KEYS),
                               ("inclusion", Inclusion, _INCLUSION_KEYS)):
        tables = d.get(kind, [])
        if isinstance(tables, dict):
            tables = [tables]
        if not isinstance(tables, list):
            raise ConfigError(f"{path}: {kind} must be an array of tables ([[{kind}]])")
        for i, t in enumerate(tables):
            where = f"[[{kind}]] number {i + 1}"
            if not isinstance(t, dict):
                raise ConfigError(f"{path}: {where} must be a table")
            _check_keys(t, allowed, where, path)
            missing = sorted(_REQUIRED[kind] - set(t))
            if missing:
                raise ConfigError(f"{path}: {where} lacks {', '.join(missing)}")
            kwargs = {k: _number(t, k, where, path) for k in t}
            try:
                regions[kind].append(cls(**kwargs))
            except ValueError as exc:
                raise ConfigError(f"{path}: {where}: {exc}") from None
    kwargs = {k: _number(d, k, "top level", path) for k in d
              if k not in ("name", "layer", "inclusion")}
    name = d.get("name", Path(str(path)).stem)
    if not isinstance(name, str):
        raise ConfigError(f"{path}: name={name!r} must be a string")
    try:
        return Phantom(name=name, layers=tuple(regions["layer"]),
                       inclusions=tuple(regions["inclusion"]), **kwargs)
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def load_phantom(path) -> Phantom:
    r"""Read a TOML phantom file (docs/FORMATS.md, "Phantom file").

    Parameters
    ----------
    path : path-like
        The TOML file: the background's modulus, density and viscosity, its depth, and
        ``[[layer]]`` / ``[[inclusion]]`` tables, in SI units.

    Returns
    -------
    Phantom
        Checked: a value outside its physical range is a configuration error naming the
        file and the key.

    Examples
    --------
    >>> from vibroelasto.data import load_phantom
    >>> _ = (tmp / "soft.toml").write_text(
    ...     'name = "soft-layer"\n[[layer]]\ntop_m = 0.01\nbottom_m = 0.02\n'
    ...     'youngs_modulus_pa = 3000.0\n')
    >>> p = load_phantom(tmp / "soft.toml")
    >>> p.name, p.layers[0].youngs_modulus_pa
    ('soft-layer', 3000.0)
    """
    from vibroelasto._util.toml import read_toml

    path = Path(path)
    d = read_toml(path, what="phantom file", missing="give a TOML file or one of "
                  "homogeneous, three-layer, inclusion", see="docs/FORMATS.md, 'Phantom file'")
    return phantom_from_dict(d, path=path)
