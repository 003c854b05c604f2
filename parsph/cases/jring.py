r"""The J-ring test (EN 12350-12): the slump-flow test (:mod:`.slump`) with a ring of
smooth vertical bars (16 bars of 18 mm diameter, 100 mm high, their centres on a
300 mm diameter circle: 41 mm clear gaps) standing on the base plate around the cone.

Each bar is a fixed no-slip wall: a cylinder filled with wall particles on rings about
its axis (radii ``r_bar - (k + 1/2) dx``, about one spacing apart along each ring; a
ring that would be under half a spacing becomes a single column on the axis), in layers
``(j + 1/2) dx`` up to the bar's top. A particle's normal and depth are those of the
bar's nearer surface: its side (normal radial from the axis, depth ``r_bar - r``) or
its top (normal +z, depth ``h_bar - z``). The cone's shell leaves out its particles
that would fall within half a spacing of a bar.

Metrics (EN 12350-12, DESIGN.md §4): the slump's (:func:`.slump.metrics`), and under
the J-ring's names the spread SFJ (``sfj_m``, the mean of two perpendicular diameters
as :func:`.slump.spread` takes it), t500J (``t500j_s``) and the blocking step PJ
(``blocking_step_m``): the mean height of the mix's top surface over the footprint's
cells (dx x dx) whose centres lie just inside the ring, ``R - 2 d <= r <= R - d``, minus
the same just outside, ``R + d <= r <= R + 2 d`` (R the ring's radius, d a bar's
diameter); an annulus the mix has not reached counts as height 0.
"""
from __future__ import annotations

import numpy as np

from ..kinds import WALL
from . import slump
from .common import Estimate
from .slump import at_rest, done, history, lift_speed, max_step, progress_text, wall_velocity  # noqa: F401


def bar_centres(g) -> np.ndarray:
    """(bars, 2): the bars' axes on the ring's circle, the first on the +x axis."""
    a = 2 * np.pi * np.arange(g.bars) / g.bars
    R = g.ring_diameter_m / 2
    return np.stack([R * np.cos(a), R * np.sin(a)], axis=1)


def _bar_layout(dx: float, radius: float) -> list[tuple[float, int]]:
    """(ring radius, points on it) from the bar's surface inwards (module docstring)."""
    rings = []
    k = 0
    while radius - k * dx > 0:
        r = radius - (k + 0.5) * dx
        if r < 0.5 * dx:
            rings.append((0.0, 1))
            break
        rings.append((r, max(1, int(round(2 * np.pi * r / dx)))))
        k += 1
    return rings


def bars(cfg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points, normals, depths) of the bars' wall particles (module docstring)."""
    dx, g = cfg.spacing_m, cfg.geometry
    rb, hb = g.bar_diameter_m / 2, g.bar_height_m
    # the top layer at least half a spacing below the bar's top
    z = (np.arange(max(1, int(np.floor(hb / dx + 1e-9)))) + 0.5) * dx
    local, radius = [], []
    for k, (r, n) in enumerate(_bar_layout(dx, rb)):
        # alternate rings half a step apart so that neighbouring rings do not line up
        a = 2 * np.pi * (np.arange(n) + 0.5 * (k % 2)) / n
        local.append(np.stack([r * np.cos(a), r * np.sin(a)], axis=1))
        radius.append(np.full(n, r))
    local, radius = np.concatenate(local), np.concatenate(radius)
    pts, normals, depths = [], [], []
    for c in bar_centres(g):
        xy = np.repeat(c + local, len(z), axis=0)
        zz = np.tile(z, len(local))
        rr = np.repeat(radius, len(z))
        # radial from the axis; the axis column takes the direction away from the ring's centre
        off = xy - c
        rn = np.hypot(off[:, 0], off[:, 1])
        dirs = np.where(rn[:, None] > 0, off / np.maximum(rn, 1e-300)[:, None], c / np.hypot(*c))
        side, top = rb - rr, hb - zz
        on_top = top < side
        n = np.zeros((len(xy), 3))
        n[:, :2] = dirs
        n[on_top] = (0.0, 0.0, 1.0)
        pts.append(np.column_stack([xy, zz]))
        normals.append(n)
        depths.append(np.where(on_top, top, side))
    return np.concatenate(pts), np.concatenate(normals), np.concatenate(depths)


def near_bars(cfg):
    """The cone's ``clear``: True for points within half a spacing of a bar's surface."""
    dx, g = cfg.spacing_m, cfg.geometry
    centres = bar_centres(g)
    reach = g.bar_diameter_m / 2 + 0.5 * dx

    def clear(points: np.ndarray) -> np.ndarray:
        out = np.zeros(len(points), bool)
        low = points[:, 2] < g.bar_height_m + 0.5 * dx
        for c in centres:
            out |= low & (np.hypot(points[:, 0] - c[0], points[:, 1] - c[1]) < reach)
        return out

    return clear


def setup(cfg):
    return slump.setup(cfg, fixed_walls=bars(cfg), clear=near_bars(cfg))


def estimate(cfg) -> Estimate:
    """The slump's estimate plus the bars' particles (counted exactly by :func:`bars`'s
    rule; the cone's few left-out particles are not subtracted)."""
    base = slump.estimate(cfg)
    dx, g = cfg.spacing_m, cfg.geometry
    if g.bar_diameter_m / dx > 1e6:  # a spacing far too fine to run: by volume
        n = int(min(g.bars * np.pi * (g.bar_diameter_m / 2) ** 2 * g.bar_height_m / dx / dx / dx, 1e30))
    else:
        layers = max(1, int(np.floor(g.bar_height_m / dx + 1e-9)))
        n = g.bars * layers * sum(k for _, k in _bar_layout(dx, g.bar_diameter_m / 2))
    return Estimate(base.fluid, base.wall + n, base.fluid_extent_m)


def top_heights(ps, dist, cfg, r_lo: float, r_hi: float) -> np.ndarray:
    """The top of the mix (highest particle centre + dx/2, m) in each footprint cell
    (dx x dx, the grid of :func:`.slump.spread`) whose centre lies at r_lo <= r <= r_hi
    from the plate's centre and which holds mix; the same array on every rank."""
    dx = cfg.spacing_m
    mix = ps["kind"] != WALL
    x = ps["x"][mix]
    ij = np.floor(x[:, :2] / dx).astype(np.int64)
    rc = np.hypot((ij[:, 0] + 0.5) * dx, (ij[:, 1] + 0.5) * dx)
    sel = (rc >= r_lo) & (rc <= r_hi)
    rows = dist.concatenate(np.column_stack([ij[sel].astype(float), x[sel, 2]]))
    if len(rows) == 0:
        return np.zeros(0)
    cells, inverse = np.unique(rows[:, :2], axis=0, return_inverse=True)
    top = np.full(len(cells), -np.inf)
    np.maximum.at(top, inverse.ravel(), rows[:, 2])
    return top + 0.5 * dx


def blocking_step(ps, dist, cfg) -> tuple[float, float, float]:
    """(PJ, mean height just inside the ring, just outside), m (module docstring)."""
    g = cfg.geometry
    R, d = g.ring_diameter_m / 2, g.bar_diameter_m
    inside = top_heights(ps, dist, cfg, R - 2 * d, R - d)
    outside = top_heights(ps, dist, cfg, R + d, R + 2 * d)
    h_in = float(inside.mean()) if len(inside) else 0.0
    h_out = float(outside.mean()) if len(outside) else 0.0
    return h_in - h_out, h_in, h_out


def metrics(ps, dist, cfg, history) -> dict:
    out = slump.metrics(ps, dist, cfg, history)
    out["sfj_m"] = out["final_spread_m"]
    out["t500j_s"] = out.get("t500_s", float("nan"))
    pj, h_in, h_out = blocking_step(ps, dist, cfg)
    out["blocking_step_m"] = pj
    out["height_inside_ring_m"] = h_in
    out["height_outside_ring_m"] = h_out
    mix = ps["kind"] != WALL
    r = np.hypot(ps["x"][mix, 0], ps["x"][mix, 1])
    out["mix_outside_ring_fraction"] = (dist.count(int((r > cfg.geometry.ring_diameter_m / 2).sum()))
                                       / max(dist.count(int(mix.sum())), 1))
    return out
