"""Particle lattices for filling fluid regions and building walls."""
from __future__ import annotations

import numpy as np


def lattice(lo, hi, dx: float) -> np.ndarray:
    """Cubic-lattice points at the centres of the cells of size ``dx`` that fill the box
    ``[lo, hi]`` (an axis whose extent is not a multiple of dx gets the whole cells that
    fit, centred), as an (n, 3) array."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    counts = np.maximum(np.floor((hi - lo) / dx + 1e-9).astype(int), 0)
    start = lo + 0.5 * ((hi - lo) - counts * dx) + 0.5 * dx
    axes = [start[a] + dx * np.arange(counts[a]) for a in range(3)]
    g = np.meshgrid(*axes, indexing="ij")
    return np.stack([c.ravel() for c in g], axis=1)


def wall_shell(inner_lo, inner_hi, dx: float, layers: int, closed=(True, True, True),
               open_top: bool = True) -> np.ndarray:
    """Wall particles in ``layers`` lattice layers around the box ``[inner_lo, inner_hi]``
    on the axes marked ``closed`` (the others are left open, for periodic axes), without
    a lid when ``open_top``. The lattice continues the fluid lattice across the wall."""
    inner_lo = np.asarray(inner_lo, dtype=np.float64)
    inner_hi = np.asarray(inner_hi, dtype=np.float64)
    t = layers * dx
    lo = inner_lo - np.where(closed, t, 0.0)
    hi = inner_hi + np.where(closed, t, 0.0)
    if open_top:
        hi[2] = inner_hi[2]
    pts = lattice(lo, hi, dx)
    inside = np.all((pts > inner_lo) & (pts < inner_hi), axis=1)
    return pts[~inside]


def box_wall_normals(points: np.ndarray, inner_lo, inner_hi) -> tuple[np.ndarray, np.ndarray]:
    """For wall particles outside the box ``[inner_lo, inner_hi]``: the unit normal from
    each towards the nearest point of the box (into the fluid) and the distance to it
    (the particle's depth below the wall surface)."""
    near = np.clip(points, np.asarray(inner_lo, float), np.asarray(inner_hi, float))
    d = near - points
    depth = np.linalg.norm(d, axis=1)
    normal = d / np.where(depth > 0, depth, 1.0)[:, None]
    return normal, depth
