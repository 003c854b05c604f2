"""A column of fluid at rest in a box: the pressure against p = rho g (H - z)."""
from __future__ import annotations

import numpy as np

from decomposition import Box

from ..geometry import lattice, wall_shell
from ..kinds import FLUID
from .common import particle_fields

WALL_LAYERS = 3


def setup(cfg):
    dx = cfg.spacing_m
    w, hgt = cfg.geometry.box_width_m, cfg.geometry.column_height_m
    fluid = lattice((0, 0, 0), (w, w, hgt), dx)
    wall = wall_shell((0, 0, 0), (w, w, 1.2 * hgt), dx, WALL_LAYERS)
    t = (WALL_LAYERS + 1) * dx
    box = Box((-t, -t, -t), (w + t, w + t, 1.2 * hgt + t))
    return box, particle_fields(fluid, wall, dx, cfg.fluid.density_kg_m3)


def metrics(ps, dist, cfg) -> dict:
    """Base pressure error: the mean pressure of the lowest fluid layer against
    rho g (H - z) at those particles, relative; the pressure error over the whole column
    (L2, relative to rho g H); the kinetic energy per unit mass."""
    rho, dx = cfg.fluid.density_kg_m3, cfg.spacing_m
    g = abs(cfg.gravity_m_s2[2])
    hgt = cfg.geometry.column_height_m
    fluid = ps["kind"] == FLUID
    z, p = ps["x"][fluid, 2], ps["p"][fluid]
    exact = rho * g * (hgt - z)
    base = z < dx
    base_p = dist.sum(p[base].sum()) / max(dist.count(int(base.sum())), 1)
    base_exact = dist.sum(exact[base].sum()) / max(dist.count(int(base.sum())), 1)
    l2 = np.sqrt(dist.sum(((p - exact) ** 2).sum()) / max(dist.count(int(fluid.sum())), 1))
    ke = dist.sum(0.5 * (ps["m"][fluid] * (ps["v"][fluid] ** 2).sum(axis=1)).sum())
    mass = dist.sum(ps["m"][fluid].sum())
    return {
        "base_pressure_pa": base_p,
        "base_pressure_reference_pa": base_exact,
        "base_pressure_error": abs(base_p - base_exact) / base_exact,
        "pressure_l2_error": l2 / (rho * g * hgt),
        "kinetic_energy_per_mass_j_kg": ke / mass,
        "max_speed_m_s": dist.max(np.sqrt((ps["v"][fluid] ** 2).sum(axis=1)), empty=0.0),
    }
