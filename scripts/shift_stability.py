"""How large the shift's coefficient D may be before the shift itself pairs the
particles (parsph.isph.shift_reach): a periodic cubic lattice of 12^3 particles,
disordered by a normal jitter of 0.15 dx, shifted 200 times by dr = -D grad C (Lind et
al. 2012, with their term 1 + 0.2 (W/W(dx))^4; Wendland C2, h = 1.3 dx), the same D for
every particle and nothing else moving. Prints, for each D / h^2 given (default 0.1 0.2
0.4 0.6 1.0), the median distance to the nearest particle and the share of particles
with one nearer than 0.8 dx after 1, 10, 50 and 200 shifts.

    python scripts/shift_stability.py [D/h^2 ...]
"""
import sys

import numpy as np
from scipy.spatial import cKDTree

from parsph.kernels import f_wendland, w_wendland

DX = 1.0
H = 1.3 * DX
N = 12
BOX = N * DX


def concentration_gradient(x):
    """grad C_i = sum_j V_j (1 + 0.2 (W_ij / W(dx))^4) grad W_ij over the periodic box."""
    pairs = cKDTree(x, boxsize=BOX).query_pairs(2.0 * H, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    d = x[i] - x[j]
    d -= BOX * np.round(d / BOX)
    r = np.linalg.norm(d, axis=1)
    w = np.array([w_wendland(a, H) for a in r])
    f = np.array([f_wendland(a, H) for a in r])
    g = ((1.0 + 0.2 * (w / w_wendland(DX, H)) ** 4) * f)[:, None] * d
    out = np.zeros_like(x)
    np.add.at(out, i, DX ** 3 * g)
    np.add.at(out, j, -DX ** 3 * g)
    return out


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
