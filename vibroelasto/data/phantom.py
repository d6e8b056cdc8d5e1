"""Phantoms in physical terms, and the mass-spring-damper chain of each A-line.

A :class:`Phantom` gives Young's modulus, viscosity and density at every point
``(depth, lateral)`` of a tissue column of depth ``depth_m`` resting on a fixed
boundary (bone, a rigid holder) at that depth. Regions are a background, horizontal
:class:`Layer` s and circular :class:`Inclusion` s (later ones win where they overlap).

:func:`phantom_chains` turns it into one chain per A-line (docs/theory.md section 2):
``n`` nodes ``dl = depth_m / n`` apart, node 1 at the skin (depth 0), element ``i``
spanning depths ``[(i-1) dl, i dl]`` below node ``i`` and element ``n`` tied to the fixed
boundary at ``depth_m``. For a column of cross-section ``A``:

- stiffness ``k_i = A / integral(dz / E)`` over the element (series springs; ``E A / dl``
  for a uniform element),
- damping ``b_i = A / integral(dz / eta)`` (series dashpots; ``eta A / dl`` when uniform),
- mass ``m_i = A integral(rho dz)`` (``rho A dl``), lumped at node ``i``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vibroelasto._util.limits import check_ceiling
from vibroelasto._util.validate import check_finite, check_positive, check_range

#: Relaxation time eta / E used when a region gives no viscosity: 2 ms, so that
#: k / b = E / eta = 500 1/s, the ratio of thesis section 5.1.4.
DEFAULT_RELAXATION_TIME_S = 2e-3


#: The ranges of a region's material values: soft tissue is 0.5-100 kPa, 1-100 Pa s and
#: about 1000 kg/m^3; the ranges reach far beyond (bone, steel) and keep the chains' and the
#: continuum's matrices finite (a modulus of 1e308 Pa overflowed them into NaN motion).
MATERIAL_RANGES = {"youngs_modulus_pa": (1e-3, 1e12, "Pa"),
                   "viscosity_pa_s": (1e-9, 1e9, "Pa s"),
                   "density_kg_m3": (1.0, 1e5, "kg/m^3")}


def _check_region(obj, name):
    for key, (lo, hi, unit) in MATERIAL_RANGES.items():
        value = getattr(obj, key)
        if value is not None:
            check_range(f"{name}.{key}", value, lo, hi, unit=unit)


def _check_length(name: str, value_m: float) -> None:
    """A depth, lateral position or radius of a region: finite and within the ceiling on a
    phantom's depth (a region beyond it lies outside any phantom)."""
    check_ceiling(name, check_finite(name, value_m), "phantom_depth_m",
                  fix="a length in metres")


@dataclass(frozen=True)
class Layer:
    """A horizontal layer between two depths.

    Parameters
    ----------
    top_m, bottom_m : float
        Depths of the layer's upper and lower faces, in metres, ``top_m < bottom_m``.
    youngs_modulus_pa : float
        Young's modulus, in Pa.
    viscosity_pa_s : float, optional
        Viscosity, in Pa s; default ``youngs_modulus_pa * 2 ms``.
    density_kg_m3 : float, optional
        Density, in kg/m^3; default the background's.
    """
    top_m: float
    bottom_m: float
    youngs_modulus_pa: float
    viscosity_pa_s: float | None = None
    density_kg_m3: float | None = None

    def __post_init__(self):
        if not (np.isfinite(self.top_m) and np.isfinite(self.bottom_m)
                and 0 <= self.top_m < self.bottom_m):
            raise ValueError(f"layer top_m={self.top_m!r}, bottom_m={self.bottom_m!r}: need "
                             "0 <= top_m < bottom_m (depths in metres)")
        _check_length("layer top_m", self.top_m)
        _check_length("layer bottom_m", self.bottom_m)
        _check_region(self, "layer")

    def contains(self, z, x):
        return (z >= self.top_m) & (z < self.bottom_m) & np.ones_like(x, dtype=bool)


@dataclass(frozen=True)
class Inclusion:
    """A circular inclusion in the imaging plane (a cylinder across the elevation).

    Parameters
    ----------
    depth_m, lateral_m : float
        Centre, in metres (lateral 0 is the middle of the probe).
    radius_m : float
        Radius, in metres.
    youngs_modulus_pa, viscosity_pa_s, density_kg_m3
        As for :class:`Layer`.
    """
    depth_m: float
    lateral_m: float
    radius_m: float
    youngs_modulus_pa: float
    viscosity_pa_s: float | None = None
    density_kg_m3: float | None = None

    def __post_init__(self):
        check_positive("inclusion.radius_m", self.radius_m)
        check_positive("inclusion.depth_m", self.depth_m)
        if not np.isfinite(self.lateral_m):
            raise ValueError(f"inclusion lateral_m={self.lateral_m!r} must be finite")
        for key in ("radius_m", "depth_m", "lateral_m"):
            _check_length(f"inclusion.{key}", getattr(self, key))
        _check_region(self, "inclusion")

    def contains(self, z, x):
        return (z - self.depth_m) ** 2 + (x - self.lateral_m) ** 2 <= self.radius_m ** 2


@dataclass(frozen=True)
class Phantom:
    """A tissue column in physical terms.

    Parameters
    ----------
    name : str
        What it is called (written to the scan's provenance).
    depth_m : float
        Depth of the fixed boundary below the skin, in metres (default 4 cm).
    youngs_modulus_pa : float
        Background Young's modulus, in Pa (default 15 kPa, soft tissue; thesis 5.1.4 uses
        20 kPa for breast fat).
    viscosity_pa_s : float, optional
        Background viscosity, in Pa s; default ``youngs_modulus_pa * 2 ms``.
    density_kg_m3 : float
        Background density, in kg/m^3 (default 1000).
    layers, inclusions : tuple
        :class:`Layer` and :class:`Inclusion` regions; inclusions are applied after layers.
    """
    name: str = "homogeneous"
    depth_m: float = 0.04
    youngs_modulus_pa: float = 15e3
    viscosity_pa_s: float | None = None
    density_kg_m3: float = 1000.0
    layers: tuple = field(default_factory=tuple)
    inclusions: tuple = field(default_factory=tuple)

    def __post_init__(self):
        check_positive("phantom depth_m", self.depth_m)
        check_ceiling("phantom depth_m", self.depth_m, "phantom_depth_m",
                      fix="a depth in metres")
        _check_region(self, "phantom")
        object.__setattr__(self, "layers", tuple(self.layers))
        object.__setattr__(self, "inclusions", tuple(self.inclusions))
        for r in self.layers + self.inclusions:
            if not isinstance(r, (Layer, Inclusion)):
                raise TypeError(f"phantom regions must be Layer or Inclusion, not {type(r)}")

    def _eta(self, region) -> float:
        if region.viscosity_pa_s is not None:
            return float(region.viscosity_pa_s)
        return float(region.youngs_modulus_pa) * DEFAULT_RELAXATION_TIME_S

    def properties(self, depth_m, lateral_m):
        """Young's modulus (Pa), viscosity (Pa s) and density (kg/m^3) at the given points.

        ``depth_m`` and ``lateral_m`` broadcast against each other.
        """
        z, x = np.broadcast_arrays(np.asarray(depth_m, float), np.asarray(lateral_m, float))
        e = np.full(z.shape, float(self.youngs_modulus_pa))
        eta = np.full(z.shape, self._eta(self))
        rho = np.full(z.shape, float(self.density_kg_m3))
        for r in self.layers + self.inclusions:
            inside = r.contains(z, x)
            e[inside] = r.youngs_modulus_pa
            eta[inside] = self._eta(r)
            if r.density_kg_m3 is not None:
                rho[inside] = r.density_kg_m3
        return e, eta, rho

    def relative_modulus(self, depth_m, lateral_m) -> np.ndarray:
        """Young's modulus over the background's, image orientation ``(n_depths, n_lines)``."""
        e, _, _ = self.properties(np.asarray(depth_m)[:, None], np.asarray(lateral_m)[None, :])
        return e / self.youngs_modulus_pa


@dataclass(frozen=True)
class ChainParameters:
    """One mass-spring-damper chain per A-line.

    Attributes
    ----------
    mass_kg, damping_n_s_per_m, stiffness_n_per_m : (n_lines, n_elements) arrays
        Node masses (kg), element damping (N s/m) and stiffness (N/m); element ``i`` joins
        node ``i`` to node ``i + 1``, the last one joins the last node to the fixed boundary.
    node_depth_m : (n_nodes,) array
        Rest depth of each node, ``i * dl``, in metres (node 0 at the skin).
    boundary_depth_m : float
        Depth of the fixed boundary, ``n_nodes * dl``, in metres.
    column_area_m2 : float
        Cross-section of each line's column, in m^2.
    """
    mass_kg: np.ndarray
    damping_n_s_per_m: np.ndarray
    stiffness_n_per_m: np.ndarray
    node_depth_m: np.ndarray
    boundary_depth_m: float
    column_area_m2: float

    @property
    def n_lines(self) -> int:
        return self.mass_kg.shape[0]

    @property
    def n_nodes(self) -> int:
        return self.mass_kg.shape[1]

    @property
    def element_length_m(self) -> float:
        return self.boundary_depth_m / self.n_nodes


def phantom_chains(phantom: Phantom, lateral_m, *, n_elements: int = 40,
                   column_area_m2: float = 1e-4, subsamples: int = 64) -> ChainParameters:
    """The MSD chain of each A-line at lateral positions ``lateral_m``.

    Parameters
    ----------
    phantom : Phantom
    lateral_m : (n_lines,) array
        Lateral position of each line, in metres.
    n_elements : int
        Elements (= nodes) per chain; ``dl = phantom.depth_m / n_elements``.
    column_area_m2 : float
        Cross-section ``A`` of each line's column, in m^2 (default 1 cm^2).
    subsamples : int
        Points per element for the integrals over depth (midpoint rule).
    """
    if int(n_elements) < 1:
        raise ValueError(f"{n_elements=} must be >= 1")
    area = check_positive("column_area_m2", column_area_m2)
    n = int(n_elements)
    lat = np.atleast_1d(np.asarray(lateral_m, dtype=float))
    dl = phantom.depth_m / n
    # midpoints of `subsamples` sub-intervals of each element: (n, subsamples)
    z = (np.arange(n)[:, None] + (np.arange(subsamples) + 0.5)[None, :] / subsamples) * dl
    e, eta, rho = phantom.properties(z[None, :, :], lat[:, None, None])
    h = dl / subsamples
    stiffness = area / np.sum(h / e, axis=2)          # k_i = A / int dz/E
    damping = area / np.sum(h / eta, axis=2)          # b_i = A / int dz/eta
    mass = area * np.sum(rho * h, axis=2)             # m_i = A int rho dz
    return ChainParameters(mass_kg=mass, damping_n_s_per_m=damping, stiffness_n_per_m=stiffness,
                           node_depth_m=np.arange(n) * dl, boundary_depth_m=float(phantom.depth_m),
                           column_area_m2=area)


def named_phantom(name: str) -> Phantom:
    """A built-in phantom: ``homogeneous``, ``three-layer`` or ``inclusion``.

    - ``homogeneous``: 4 cm of 15 kPa, 30 Pa s, 1000 kg/m^3.
    - ``three-layer``: the thesis's gelatin phantom (5.2.3): 10 kPa (gelatin is about 9 kPa,
      docs/theory.md section 2) with a 30 kPa middle layer from 13 to 27 mm, same density, so the
      layer is invisible in B-mode.
    - ``inclusion``: 15 kPa background with a 45 kPa circular inclusion of 6 mm radius
      centred at 20 mm depth, lateral 0.

    Parameters
    ----------
    name : str
        One of :data:`NAMED_PHANTOMS`.

    Returns
    -------
    Phantom

    Examples
    --------
    >>> from vibroelasto.data import named_phantom
    >>> p = named_phantom("three-layer")
    >>> p.youngs_modulus_pa, [(l.top_m, l.bottom_m, l.youngs_modulus_pa) for l in p.layers]
    (10000.0, [(0.013, 0.027, 30000.0)])
    """
    if name == "homogeneous":
        return Phantom(name="homogeneous")
    if name == "three-layer":
        return Phantom(name="three-layer", youngs_modulus_pa=10e3,
                       layers=(Layer(top_m=0.013, bottom_m=0.027, youngs_modulus_pa=30e3),))
    if name == "inclusion":
        return Phantom(name="inclusion", youngs_modulus_pa=15e3,
                       inclusions=(Inclusion(depth_m=0.02, lateral_m=0.0, radius_m=0.006,
                                             youngs_modulus_pa=45e3),))
    raise ValueError(f"phantom {name!r} is not built in; use one of {', '.join(NAMED_PHANTOMS)} "
                     "or give a TOML phantom file")


NAMED_PHANTOMS = ("homogeneous", "three-layer", "inclusion")
