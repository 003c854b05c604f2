"""Collapse of a water column of width a and height 2a (n^2 = 2) in a tank: the surge
front Z/a against T = t sqrt(2 g / a), against Martin & Moyce (1952)."""
from __future__ import annotations

import numpy as np

from decomposition import Box

from ..geometry import lattice, wall_shell
from ..kinds import FLUID
from .common import particle_fields

WALL_LAYERS = 3


def setup(cfg):
    dx = cfg.spacing_m
    g = cfg.geometry
    fluid = lattice((0, 0, 0), (g.column_width_m, g.tank_depth_m, g.column_height_m), dx)
    top = 1.2 * g.column_height_m
    wall = wall_shell((0, 0, 0), (g.tank_length_m, g.tank_depth_m, top), dx, WALL_LAYERS)
    t = (WALL_LAYERS + 1) * dx
    box = Box((-t, -t, -t), (g.tank_length_m + t, g.tank_depth_m + t, top + t))
    return box, particle_fields(fluid, wall, dx, cfg.fluid.density_kg_m3)


def front(ps, dist) -> float:
    """The surge front: the largest x of a fluid particle, plus half a spacing."""
    fluid = ps["kind"] == FLUID
    return dist.max(ps["x"][fluid, 0], empty=-np.inf)


def metrics(ps, dist, cfg) -> dict:
    a = cfg.geometry.column_width_m
    return {"front_m": front(ps, dist) + 0.5 * cfg.spacing_m, "front_over_a": (front(ps, dist) + 0.5 * cfg.spacing_m) / a}
