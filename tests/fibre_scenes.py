"""Random fibre sets with known orientation statistics, for the orientation tests."""
from __future__ import annotations

import parsph  # noqa: F401  first: one BLAS thread per process (parsph/__init__.py)

import numpy as np

L_M = 0.03  # fibre length
D_M = 0.00055  # fibre diameter
A_F_M2 = np.pi * D_M ** 2 / 4


def isotropic(n: int, rng) -> np.ndarray:
    """n unit vectors uniform on the sphere (normalised Gaussians)."""
    p = rng.normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1)[:, None]


def planar(n: int, rng, a=(0.0, 0.0, 1.0), b=(1.0, 0.0, 0.0)) -> np.ndarray:
    """n unit vectors uniform on the circle of the plane spanned by unit a and b (a . b = 0)."""
    t = rng.uniform(0.0, 2 * np.pi, n)
    return np.cos(t)[:, None] * np.asarray(a) + np.sin(t)[:, None] * np.asarray(b)


def slab(p, rng, side_m: float = 0.2, length_m: float = L_M):
    """Fibres of directions p with midpoints uniform in [0, side]^2 x [-L/2, L/2).

    The slab is one fibre length thick about the plane z = 0, so a fibre of direction p
    crosses z = 0 with probability |p_z| exactly. Returns (a, b, area_m2, volume_m3).
    """
    n = len(p)
    mid = np.column_stack([rng.uniform(0, side_m, n), rng.uniform(0, side_m, n),
                           rng.uniform(-length_m / 2, length_m / 2, n)])
    return (mid - 0.5 * length_m * p, mid + 0.5 * length_m * p, side_m ** 2, side_m ** 2 * length_m)


def segment_distances(p0, p1, q0, q1) -> np.ndarray:
    """Shortest distances between the segment p0-p1 and the segments q0-q1 (m, 3)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = d1 @ d1
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c, bq = r @ d1, d2 @ d1
    den = a * e - bq * bq
    s = np.where(den > 1e-18, np.clip((bq * f - c * e) / np.where(den > 1e-18, den, 1.0), 0, 1), 0.0)
    t = (bq * s + f) / e
    s = np.where(t < 0, np.clip(-c / a, 0, 1), np.where(t > 1, np.clip((bq - c) / a, 0, 1), s))
    t = np.clip(t, 0, 1)
    return np.linalg.norm(p0 + s[:, None] * d1 - (q0 + t[:, None] * d2), axis=1)


def hard_core_block(seed: int, side_m: float = 0.1, height_m: float = 0.06,
                    volume_fraction: float = 0.01):
    """Isotropic fibres inside a block [0, side]^2 x [-h/2, h/2] that do not interpenetrate.

    Random sequential addition: a fibre is kept when both ends lie inside the block (at
    least d_f from the side faces, so its trace stays inside the face z = 0) and its
    axis is at least d_f from every kept fibre's axis (steel fibres cannot cross). The
    count is V_f x block volume / (L A_f). Returns (a, b).
    """
    rng = np.random.default_rng(seed)
    n = int(round(volume_fraction * side_m ** 2 * height_m / (L_M * A_F_M2)))
    lo = np.array([D_M, D_M, -height_m / 2])
    hi = np.array([side_m - D_M, side_m - D_M, height_m / 2])
    a, b = np.empty((n, 3)), np.empty((n, 3))
    k = 0
    while k < n:
        p = isotropic(1, rng)[0]
        m = rng.uniform((0, 0, -height_m / 2), (side_m, side_m, height_m / 2))
        ea, eb = m - 0.5 * L_M * p, m + 0.5 * L_M * p
        if not (np.all((ea >= lo) & (ea <= hi)) and np.all((eb >= lo) & (eb <= hi))):
            continue
        if k and segment_distances(ea, eb, a[:k], b[:k]).min() < D_M:
            continue
        a[k], b[k] = ea, eb
        k += 1
    return a, b
