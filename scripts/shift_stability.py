"""How large the shift's coefficient D may be before the shift itself pairs the
particles (parsph.isph.shift_reach): a periodic cubic lattice of 12^3 particles,
disordered by a normal jitter of 0.15 dx, shifted 200 times by dr = -D grad C (the
solver's grad C of Lind et al. 2012, with their term 1 + 0.2 (W/W(dx))^4; Wendland C2,
h = 1.3 dx), the same D for every particle and nothing else moving. Prints, for each
D / h^2 given (default 0.1 0.2 0.4 0.6 1.0), the median distance to the nearest
particle and the share of particles with one nearer than 0.8 dx after 1, 10, 50 and
200 shifts.

    python scripts/shift_stability.py [D/h^2 ...]
"""
import itertools
import sys

import numpy as np
from scipy.spatial import cKDTree

from parsph import operators as op
from parsph.neighbours import build_neighbours

DX = 1.0
H = 1.3 * DX
N = 12
BOX = N * DX


def concentration_gradient(x):
    """grad C of the solver (:func:`parsph.operators.support_sums`) over the periodic
    box: the particles' images within a support of a face are its ghosts."""
    images = [x + BOX * np.array(s) for s in itertools.product((-1, 0, 1), repeat=3) if any(s)]
    ghosts = np.concatenate([g[np.all((g > -2.0 * H) & (g < BOX + 2.0 * H), axis=1)] for g in images])
    xa = np.ascontiguousarray(np.concatenate([x, ghosts]))
    off, idx, r = build_neighbours(xa, 2.0 * H, len(x))
    return op.support_sums(off, idx, r, xa, np.full(len(xa), DX ** 3), H, DX, np.ones(len(x), np.bool_))[1]


def order(x):
    nearest = cKDTree(x, boxsize=BOX).query(x, 2)[0][:, 1] / DX
    return float(np.median(nearest)), float(np.mean(nearest < 0.8))


def main(argv):
    g = (np.arange(N) + 0.5) * DX
    lattice = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    for kappa in [float(a) for a in argv] or [0.1, 0.2, 0.4, 0.6, 1.0]:
        x = (lattice + np.random.default_rng(1).normal(0.0, 0.15 * DX, lattice.shape)) % BOX
        row = []
        for k in range(1, 201):
            x = (x - kappa * H * H * concentration_gradient(x)) % BOX
            if k in (1, 10, 50, 200):
                median, close = order(x)
                row.append(f"after {k}: median {median:.3f} dx, nearer than 0.8 dx {100 * close:.1f}%")
        print("D = %.2f h^2  " % kappa + "; ".join(row), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
