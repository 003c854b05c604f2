"""A column of fluid at rest in a box: the pressure against p = rho g (H - z)."""
from __future__ import annotations

import numpy as np

from decomposition import Box

from ..geometry import box_wall_normals, lattice, lattice_count, wall_shell, wall_shell_count
from ..kinds import FLUID
from .common import Estimate, particle_fields

WALL_LAYERS = 3


def setup(cfg):
    dx = cfg.spacing_m
    w, hgt = cfg.geometry.box_width_m, cfg.geometry.column_height_m
    fluid = lattice((0, 0, 0), (w, w, hgt), dx)
    wall = wall_shell((0, 0, 0), (w, w, 1.2 * hgt), dx, WALL_LAYERS)
    t = (WALL_LAYERS + 1) * dx
    box = Box((-t, -t, -t), (w + t, w + t, 1.2 * hgt + t))
    return box, particle_fields(fluid, wall, dx, cfg.fluid.density_kg_m3,
                                *box_wall_normals(wall, *((0, 0, 0), (w, w, 1.2 * hgt))))


def estimate(cfg) -> Estimate:
    """The particles :func:`setup` builds (exact), without building them."""
    dx = cfg.spacing_m
    w, hgt = cfg.geometry.box_width_m, cfg.geometry.column_height_m
    return Estimate(lattice_count((0, 0, 0), (w, w, hgt), dx),
                    wall_shell_count((0, 0, 0), (w, w, 1.2 * hgt), dx, WALL_LAYERS), (w, w, hgt))


def _base(ps, dist, cfg):
    """The mean pressure of the lowest fluid layer and rho g (H - z) there, Pa."""
    rho, dx = cfg.fluid.density_kg_m3, cfg.spacing_m
    g = abs(cfg.gravity_m_s2[2])
    fluid = ps["kind"] == FLUID
    z, p = ps["x"][fluid, 2], ps["p"][fluid]
    base = z < dx
    n = max(dist.count(int(base.sum())), 1)
    exact = rho * g * (cfg.geometry.column_height_m - z[base])
    return dist.sum(p[base].sum()) / n, dist.sum(exact.sum()) / n


def history(ps, dist, cfg):
    return _base(ps, dist, cfg)


def metrics(ps, dist, cfg, history) -> dict:
    """base_pressure_error: the mean pressure of the lowest fluid layer against
    rho g (H - z) at those particles, relative, averaged over the last third of the run
    (the pressure of a resting ISPH column flickers by a few percent from step to step);
    its step-to-step spread; the pressure error over the whole column at the end (RMS,
    relative to rho g H); the kinetic energy per unit mass."""
    rho = cfg.fluid.density_kg_m3
    g = abs(cfg.gravity_m_s2[2])
    hgt = cfg.geometry.column_height_m
    fluid = ps["kind"] == FLUID
    z, p = ps["x"][fluid, 2], ps["p"][fluid]
    exact = rho * g * (hgt - z)
    t = np.array([h[0] for h in history])
    late = t >= (2.0 / 3.0) * t[-1] if len(t) else np.zeros(0, bool)
    base = np.array([h[1][0] for h in history])[late]
    base_exact = np.array([h[1][1] for h in history])[late]
    err = np.abs(base.mean() - base_exact.mean()) / base_exact.mean() if base.size else float("nan")
    l2 = np.sqrt(dist.sum(((p - exact) ** 2).sum()) / max(dist.count(int(fluid.sum())), 1))
    ke = dist.sum(0.5 * (ps["m"][fluid] * (ps["v"][fluid] ** 2).sum(axis=1)).sum())
    mass = dist.sum(ps["m"][fluid].sum())
    return {
        "base_pressure_pa": float(base.mean()) if base.size else float("nan"),
        "base_pressure_reference_pa": float(base_exact.mean()) if base.size else float("nan"),
        "base_pressure_error": float(err),
        "base_pressure_spread": float(base.std() / base_exact.mean()) if base.size else float("nan"),
        "pressure_l2_error": l2 / (rho * g * hgt),
        "kinetic_energy_per_mass_j_kg": ke / mass,
        "max_speed_m_s": dist.max(np.sqrt((ps["v"][fluid] ** 2).sum(axis=1)), empty=0.0),
    }
