"""The continuum's mesh (vibroelasto.data.fem): a tensor mesh refined in zones."""
from __future__ import annotations

import numpy as np


def _axis_nodes(breaks, h):
    """Nodes from ``min(breaks)`` to ``max(breaks)`` through every break, each interval
    between breaks cut into equal parts of at most ``h``."""
    b = np.unique(np.asarray(breaks, float))
    b = b[np.concatenate([[True], np.diff(b) > 1e-9 * (b[-1] - b[0])])]
    parts = [np.linspace(lo, hi, max(1, int(np.ceil((hi - lo) / h - 1e-9))) + 1)[:-1]
             for lo, hi in zip(b[:-1], b[1:])]
    return np.concatenate(parts + [b[-1:]])


def coarse_spacing(h, far, *, near_fraction):
    """The coarse mesh's spacing: at most ``far``, and halved ``n`` times it must give at
    most ``h`` near the probe. Either ``h 2^n`` (the near zone at ``h`` exactly) or ``far``
    itself (the near zone between ``h / 2`` and ``h``), whichever has fewer elements, the
    near zone being ``near_fraction`` of the domain."""
    n = int(np.floor(np.log2(far / h) + 1e-9))
    options = [(h * 2.0 ** n, h), (far, far / 2.0 ** (n + 1))]
    cost = [near_fraction / fine ** 2 + (1 - near_fraction) / coarse ** 2
            for coarse, fine in options]
    return options[int(np.argmin(cost))][0]


def _intervals(breaks, h) -> int:
    """How many parts :func:`_axis_nodes` cuts ``breaks`` into at spacing ``h`` (nothing
    allocated)."""
    b = np.unique(np.asarray(breaks, float))
    b = b[np.concatenate([[True], np.diff(b) > 1e-9 * (b[-1] - b[0])])]
    return int(sum(max(1, int(np.ceil((hi - lo) / h - 1e-9))) for lo, hi in zip(b[:-1], b[1:])))


def estimated_elements(*, depth, half_width, x_breaks, z_breaks, coarse, zones) -> int:
    """An upper estimate of the triangles :func:`build_mesh` makes, from the sizes alone
    (nothing allocated): the tensor mesh's ``2 nx nz``, and in each zone its area over
    ``l^2 / 2`` (a right triangle of legs ``l``), ``l`` the coarse spacing halved until it
    is at most the zone's size; overlapping zones are counted twice."""
    nx = _intervals(list(x_breaks) + [-half_width, half_width], coarse)
    nz = _intervals(list(z_breaks) + [0.0, depth], coarse)
    n = 2.0 * nx * nz
    for x0, x1, z0, z1, size in zones:
        if size >= coarse:
            continue
        area = max(0.0, min(x1, half_width) - max(x0, -half_width)) * \
            max(0.0, min(z1, depth) - max(z0, 0.0))
        leg = coarse / 2.0 ** np.ceil(np.log2(coarse / size) - 1e-9)
        n += 2.0 * area / leg ** 2
    return int(min(n, 2.0 ** 62))


def build_mesh(*, depth, half_width, x_breaks, z_breaks, coarse, zones):
    """A conforming triangle mesh: a tensor mesh of spacing ``coarse`` through the breaks
    (the probe face's edges, the layers' faces), its elements halved (red-green-blue
    refinement) until every element whose centroid lies in a zone ``(x0, x1, z0, z1,
    size)`` has legs of at most ``size``."""
    import skfem

    xn = _axis_nodes(list(x_breaks) + [-half_width, half_width], coarse)
    zn = _axis_nodes(list(z_breaks) + [0.0, depth], coarse)
    mesh = skfem.MeshTri.init_tensor(xn, zn)
    while True:
        p, t = mesh.p, mesh.t
        c = p[:, t].mean(axis=1)                                  # centroids (2, n)
        e1, e2 = p[:, t[1]] - p[:, t[0]], p[:, t[2]] - p[:, t[0]]
        leg = np.sqrt(np.abs(e1[0] * e2[1] - e1[1] * e2[0]))      # sqrt(2 area): the legs
        target = np.full(t.shape[1], np.inf)
        for x0, x1, z0, z1, size in zones:
            inside = (c[0] >= x0) & (c[0] <= x1) & (c[1] >= z0) & (c[1] <= z1)
            target[inside] = np.minimum(target[inside], size)
        marked = np.flatnonzero(leg > target * (1 + 1e-6))
        if marked.size == 0:
            return mesh
        mesh = mesh.refined(marked)
