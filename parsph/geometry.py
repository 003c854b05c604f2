"""Particle lattices for filling fluid regions and building walls."""
from __future__ import annotations

import numpy as np

#: :func:`wall_shell_count` is exact up to this many lattice points along an axis
AXIS_POINTS_EXACT = 1_000_000
#: the counts of the lattice functions stop here (1e30 points along an axis)
AXIS_POINTS_CAP = 1e30


def _lattice_counts(lo: np.ndarray, hi: np.ndarray, dx: float) -> list[int]:
    """Points along each axis of :func:`lattice` (Python ints, capped at
    :data:`AXIS_POINTS_CAP` for a spacing far too fine to run)."""
    counts = []
    for l, h in zip(lo, hi):
        n = min(np.floor((h - l) / dx + 1e-9), AXIS_POINTS_CAP)
        counts.append(max(int(n), 0))
    return counts


def lattice_axes(lo, hi, dx: float) -> list[np.ndarray]:
    """The coordinates along each axis of the points of :func:`lattice` (three 1-D
    arrays): the lattice without building it."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    counts = _lattice_counts(lo, hi, dx)
    start = lo + 0.5 * ((hi - lo) - np.asarray(counts, float) * dx) + 0.5 * dx
    return [start[a] + dx * np.arange(counts[a]) for a in range(3)]


def lattice(lo, hi, dx: float) -> np.ndarray:
    """Cubic-lattice points at the centres of the cells of size ``dx`` that fill the box
    ``[lo, hi]`` (an axis whose extent is not a multiple of dx gets the whole cells that
    fit, centred), as an (n, 3) array."""
    g = np.meshgrid(*lattice_axes(lo, hi, dx), indexing="ij")
    return np.stack([c.ravel() for c in g], axis=1)


def lattice_count(lo, hi, dx: float) -> int:
    """The number of points of :func:`lattice` ``(lo, hi, dx)``, without building it."""
    a, b, c = _lattice_counts(np.asarray(lo, float), np.asarray(hi, float), dx)
    return a * b * c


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


def wall_shell_count(inner_lo, inner_hi, dx: float, layers: int, closed=(True, True, True),
                     open_top: bool = True) -> int:
    """The number of points of :func:`wall_shell` with the same arguments, without
    building it: the points of the outer lattice less those strictly inside the box."""
    inner_lo = np.asarray(inner_lo, dtype=np.float64)
    inner_hi = np.asarray(inner_hi, dtype=np.float64)
    t = layers * dx
    lo = inner_lo - np.where(closed, t, 0.0)
    hi = inner_hi + np.where(closed, t, 0.0)
    if open_top:
        hi[2] = inner_hi[2]
    counts = _lattice_counts(lo, hi, dx)
    if max(counts) > AXIS_POINTS_EXACT:
        # far too many to run anyway: the shell's volume over dx^3
        outer = float(np.prod(np.asarray(counts, float)))
        inner = float(np.prod(np.minimum(np.maximum(inner_hi - inner_lo, 0.0) / dx, AXIS_POINTS_CAP)))
        return int(max(outer - inner, 0.0))
    axes = lattice_axes(lo, hi, dx)
    inside = [int(np.sum((c > inner_lo[a]) & (c < inner_hi[a]))) for a, c in enumerate(axes)]
    return counts[0] * counts[1] * counts[2] - inside[0] * inside[1] * inside[2]


def box_wall_normals(points: np.ndarray, inner_lo, inner_hi) -> tuple[np.ndarray, np.ndarray]:
    """For wall particles outside the box ``[inner_lo, inner_hi]``: the unit normal from
    each towards the nearest point of the box (into the fluid) and the distance to it
    (the particle's depth below the wall surface)."""
    near = np.clip(points, np.asarray(inner_lo, float), np.asarray(inner_hi, float))
    d = near - points
    depth = np.linalg.norm(d, axis=1)
    normal = d / np.where(depth > 0, depth, 1.0)[:, None]
    return normal, depth
