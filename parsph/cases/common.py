"""Pieces the case builders share."""
from __future__ import annotations

import numpy as np

from ..kinds import FLUID, WALL


def particle_fields(fluid: np.ndarray, wall: np.ndarray, dx: float, rho: float,
                    wall_velocity=(0.0, 0.0, 0.0)) -> dict[str, np.ndarray]:
    """The global particle arrays of a case: fluid first, then walls, ids 0..n-1; every
    particle has the volume dx^3 and the mass rho dx^3."""
    n_f, n_w = len(fluid), len(wall)
    n = n_f + n_w
    v = np.zeros((n, 3))
    v[n_f:] = wall_velocity
    return {
        "id": np.arange(n, dtype=np.int64),
        "x": np.concatenate([fluid, wall]).reshape(n, 3),
        "v": v,
        "vol": np.full(n, dx ** 3),
        "rho": np.full(n, rho),
        "m": np.full(n, rho * dx ** 3),
        "kind": np.concatenate([np.full(n_f, FLUID, np.int8), np.full(n_w, WALL, np.int8)]),
        "p": np.zeros(n),
        "eta": np.zeros(n),
        "gdot": np.zeros(n),
        "free_surface": np.zeros(n, np.int8),
    }
