r"""The L-box test (EN 12350-10): a vertical leg (100 x 200 mm in plan, 600 mm high)
filled full with the mix (12 L), a gate at its foot lifted at t = 0, opening into a
horizontal trough 200 mm wide, 150 mm high and 700 mm long (open on top), with 3 (or 2,
or no) smooth vertical bars of 12 mm across its width just downstream of the gate.

Coordinates: x along the trough from the leg's front face (x = 0, where the gate is) to
its far end x = ``trough_length_m``; the leg is -``leg_length_m`` < x < 0; y across
(0 < y < width), z up from the floor. The gate is the leg's front wall, a panel of
``WALL_LAYERS`` lattice layers at 0 < x < 3 dx over the full width and the leg's height:
it rises at ``gate_lift_height_m / gate_lift_time_s`` from t = 0 until it has risen by
``gate_lift_height_m`` (default the trough's height: the opening is the trough's whole
section) and then stays there; with ``gate_lift_time_s = 0`` it is gone at t = 0. The
bars stand with their axes at x = 3 dx + dx + d/2 (one spacing downstream of the
gate's panel, which is a lattice artefact three spacings thick where the real gate is a
few mm), equally spaced across the width with clear gaps (W - n d) / (n + 1): 41 mm for
three bars, 59 mm for two. A bar thinner than the spacing is one column of wall
particles on its axis (a particle's width is about dx: at dx = 12 mm, the bar's); a
thicker one is the lattice of spacing dx about its axis within its radius. The bars are
free-slip walls (smooth steel), and so is the gate; the box's walls follow
``walls.slip``.

Metrics (EN 12350-10): the front, the largest x of the mix within ``FLOOR_LAYERS``
spacings of the trough's floor plus half a spacing, measured from the gate (x = 0);
t200 and t400, the times from the start of the lift until the front reaches 200 and
400 mm; H1, the depth of the mix just behind the gate (the median over the width of
the top of the mix over -2 dx < x < 0, :func:`depth_m`), H2 the same at the far end of
the trough (L - 2 dx < x < L), and the passing ratio PL = H2 / H1, at the end and as the means
over the last REST_WINDOW_S (:func:`window_heights`); the mix is at rest once, over the
last REST_WINDOW_S after the lift, each of the front, H1 and H2 changes by less than
1 mm/s (its least-squares rate over the window) and stays within REST_RANGE_M (its
range over the window). What PL is compared with: the H1 at which a Bingham layer of
the mix's yield stress rests with the simulated H2 (:func:`channel_h1_m`).
"""
from __future__ import annotations

import bisect

import numpy as np

from decomposition import Box

from ..geometry import box_wall_normals, lattice
from ..kinds import WALL
from .common import (MOVING, Estimate, least_squares_rate, lift_max_step, lift_speed_m_s, particle_fields,
                     set_lift_velocity)

WALL_LAYERS = 3
#: the front is the largest x of the mix within this many spacings of the floor
FLOOR_LAYERS = 2
#: H1 and H2 are read over this many spacings along x (behind the gate, at the far end)
HEIGHT_BAND_LAYERS = 2
#: a gap in a column of the mix wider than this many spacings ends the mass below it. A
#: column is one spacing across and two along x, two particles a layer: at 6.15 mm, 1.5
#: spacings cut five of 33 columns of the leg's resting mix at 3 to 17 mm (a gap left by
#: the disorder of the particles), 2 spacings cut one (lbox-mix1, 21.5 s)
GAP_LAYERS = 2.0
REST_RATE_M_S = 1e-3
#: the rest test's window: H1 and H2, medians over 13 to 33 lattice columns, step by
#: about a millimetre whenever a particle at the top of a column moves, so the rest test
#: fits a rate over 2 s. A range over 0.5 s (the test before) found a quiet half second
#: at 15 mm while H1 still fell by 4 mm/s (lbox-mix1, 14.5 to 16.5 s), and at 10 ms
#: steps never any (docs/slump-notes.md, L-box)
REST_WINDOW_S = 2.0
#: ... and each may not range over more than this within it (m): a particle at the top
#: of one of H1's ten columns at 20 mm moves it by 2 mm; a swing by 10 to 25 mm and back
#: is the mass moving (the coarse L-box at 10 ms steps, which a fit over 2 s calls still)
REST_RANGE_M = 4e-3
FRONT_MARKS_M = (0.2, 0.4)
#: zones of equal length along the trough for the homogeneity (the leg is one more)
TROUGH_ZONES = 4


def _grid(lo, hi, dx):
    """Lattice points at (i + 1/2) dx, one lattice for the mix, the walls and the gate
    (the bounds are rounded out to whole spacings)."""
    lo = np.floor(np.asarray(lo, float) / dx) * dx
    hi = np.ceil(np.asarray(hi, float) / dx) * dx
    return lattice(lo, hi, dx)


def _axis_points(lo: float, hi: float, dx: float) -> float:
    """The points (i + 1/2) dx of :func:`_grid` strictly inside (lo, hi) (a float: a
    spacing far too fine to run gives more than an int64 holds)."""
    n = min(np.ceil(hi / dx - 0.5 - 1e-9) - np.floor(lo / dx - 0.5 + 1e-9) - 1, 1e30)
    return max(float(n), 0.0)


def _inside(pts, lo, hi):
    return np.all((pts > np.asarray(lo, float)) & (pts < np.asarray(hi, float)), axis=1)


def _boxes(g):
    """(leg lo, leg hi), (trough lo, trough hi): the two fluid boxes, m."""
    W = g.width_m
    leg = ((-g.leg_length_m, 0.0, 0.0), (0.0, W, g.leg_height_m))
    trough = ((0.0, 0.0, 0.0), (g.trough_length_m, W, g.trough_height_m))
    return leg, trough


def bar_gap_m(g) -> float:
    """The clear gap between the bars (and between a bar and a side wall), m."""
    return (g.width_m - g.bars * g.bar_diameter_m) / (g.bars + 1) if g.bars else g.width_m


def bar_axes_m(g, dx: float) -> tuple[float, np.ndarray]:
    """(x of the bars' axes, their y), m."""
    d = g.bar_diameter_m
    gap = bar_gap_m(g)
    y = gap + 0.5 * d + (gap + d) * np.arange(g.bars)
    return (WALL_LAYERS + 1) * dx + 0.5 * d, y


def _bars(g, dx):
    """Wall particles of the bars, their normals (radial, into the fluid; upstream, -x,
    on the axis) and depths below the bar's surface."""
    if not g.bars:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    R = 0.5 * g.bar_diameter_m
    xb, yb = bar_axes_m(g, dx)
    n = int(np.floor(R / dx))
    off = dx * np.arange(-n, n + 1)
    ox, oy = np.meshgrid(off, off, indexing="ij")
    keep = np.hypot(ox, oy) <= R * (1 + 1e-9)
    ox, oy = ox[keep], oy[keep]
    z = dx * (np.arange(int(np.ceil(g.trough_height_m / dx))) + 0.5)
    pts, normals, depths = [], [], []
    for y in yb:
        cx, cz = np.meshgrid(ox, z, indexing="ij")
        cy, _ = np.meshgrid(oy, z, indexing="ij")
        p = np.stack([xb + cx.ravel(), y + cy.ravel(), cz.ravel()], axis=1)
        r = np.hypot(cx.ravel(), cy.ravel())
        nrm = np.stack([cx.ravel(), cy.ravel(), np.zeros(len(r))], axis=1)
        on_axis = r < 1e-12
        nrm[on_axis] = (-1.0, 0.0, 0.0)
        nrm[~on_axis] /= r[~on_axis, None]
        pts.append(p)
        normals.append(nrm)
        depths.append(R - r)
    return np.concatenate(pts), np.concatenate(normals), np.concatenate(depths)


def setup(cfg):
    dx = cfg.spacing_m
    g = cfg.geometry
    (leg_lo, leg_hi), (tr_lo, tr_hi) = _boxes(g)
    t = WALL_LAYERS * dx
    fluid = _grid(leg_lo, leg_hi, dx)
    fluid = fluid[_inside(fluid, leg_lo, leg_hi)]
    # the fixed walls: lattice points within t of the leg or the trough, outside both
    # and outside the gate's slot, below the tops (both are open), with the normal and
    # depth of the nearer box
    around = _grid(np.subtract(leg_lo, t), (tr_hi[0] + t, tr_hi[1] + t, leg_hi[2]), dx)
    n_leg, d_leg = box_wall_normals(around, leg_lo, leg_hi)
    n_tr, d_tr = box_wall_normals(around, tr_lo, tr_hi)
    use_leg = d_leg <= d_tr
    depth = np.where(use_leg, d_leg, d_tr)
    normal = np.where(use_leg[:, None], n_leg, n_tr)
    top = np.where(around[:, 0] < t, g.leg_height_m, g.trough_height_m)
    slot_lo, slot_hi = (0.0, 0.0, 0.0), (t, g.width_m, g.leg_height_m)
    gate_pts = _inside(around, slot_lo, slot_hi)
    # and beside the slot: the leg's front corners, which neither box's skin reaches
    _, d_slot = box_wall_normals(around, slot_lo, slot_hi)
    near = (depth <= t * (1 + 1e-9)) | ((d_slot <= t * (1 + 1e-9)) & (around[:, 2] > g.trough_height_m))
    fixed = (depth > 0) & near & (around[:, 2] < top) & ~gate_pts
    walls, normals, depths = [around[fixed]], [normal[fixed]], [depth[fixed]]
    n_gate = 0
    if g.gate_lift_time_s > 0:
        gate = around[gate_pts]
        walls.append(gate)
        normals.append(np.tile([-1.0, 0.0, 0.0], (len(gate), 1)))
        depths.append(gate[:, 0])
        n_gate = len(gate)
    bars, bar_n, bar_d = _bars(g, dx)
    walls.append(bars)
    normals.append(bar_n)
    depths.append(bar_d)
    fields = particle_fields(fluid, np.concatenate(walls), dx, cfg.fluid.density_kg_m3,
                             np.concatenate(normals), np.concatenate(depths))
    moving = np.zeros(len(fields["id"]), np.int8)
    n = len(moving)
    if n_gate:
        moving[n - len(bars) - n_gate:n - len(bars)] = 1
    # the gate and the bars are smooth steel: free-slip whatever walls.slip says (a
    # no-slip gate drags a skin of the mix up with it: at 20 mm, the leg's top rose by
    # 75 mm while it drained)
    fields["wall_slip"][n - len(bars) - n_gate:] = 1
    fields[MOVING] = moving
    m = (WALL_LAYERS + 1) * dx
    box = Box((-g.leg_length_m - m, -m, -m),
              (g.trough_length_m + m, g.width_m + m, g.leg_height_m + g.gate_lift_height_m + m))
    return box, fields


def estimate(cfg) -> Estimate:
    """The particles :func:`setup` builds: the leg's mix exactly, the walls from their
    volume over dx^3 (within 10%: the lattice rounds the boxes to whole spacings), a
    skin of three layers over the wetted surfaces and the gate's panel."""
    dx, g = cfg.spacing_m, cfg.geometry
    L, W, H, Lt, Ht = g.leg_length_m, g.width_m, g.leg_height_m, g.trough_length_m, g.trough_height_m
    # the leg's lattice points, counted along each axis (exact)
    fluid = 1.0
    for lo, hi in zip(*_boxes(g)[0]):
        fluid *= _axis_points(lo, hi, dx)
    # floor, the leg's back and sides, the trough's sides and end, the leg's front above
    skin = (L + Lt) * W + W * H + 2 * L * H + 2 * Lt * Ht + W * Ht + W * (H - Ht)
    wall = skin * WALL_LAYERS / dx / dx
    # the leg's two front corners beside the gate's slot, above the trough
    wall += 2 * WALL_LAYERS * WALL_LAYERS * (H - Ht) / dx
    if g.gate_lift_time_s > 0:
        wall += W * H * WALL_LAYERS / dx / dx
    big = 1e30
    return Estimate(int(min(fluid, big)), int(min(wall, big)), (L, W, H))


def lift_speed(cfg) -> float:
    return lift_speed_m_s(cfg.geometry.gate_lift_height_m, cfg.geometry.gate_lift_time_s)


def wall_velocity(ps, t: float, cfg) -> None:
    """The gate rises during the lift, then stops (:func:`.common.set_lift_velocity`)."""
    set_lift_velocity(ps, t, cfg.geometry.gate_lift_height_m, cfg.geometry.gate_lift_time_s)


def max_step(t: float, cfg) -> float:
    """The time step may not carry the gate past the end of its lift."""
    return lift_max_step(t, cfg.geometry.gate_lift_time_s)


def front_m(ps, dist, cfg) -> float:
    """The front: the largest x of the mix within FLOOR_LAYERS spacings of the floor,
    plus half a spacing, from the gate (0 while the mix is all in the leg), m."""
    dx = cfg.spacing_m
    low = (ps["kind"] != WALL) & (ps["x"][:, 2] < FLOOR_LAYERS * dx)
    return max(dist.max(ps["x"][low, 0], empty=-np.inf) + 0.5 * dx, 0.0)


def depth_m(ps, dist, cfg, x_lo: float, x_hi: float) -> float:
    """The depth of the mix over x_lo < x < x_hi: in each lattice column across the
    width, the top of the mass that stands on the floor (from the lowest particle up to
    the first gap of more than GAP_LAYERS spacings, plus half a spacing: a skin left on
    the leg's walls above does not count), and the median over the columns (an empty
    column counts 0), m. The median, as EN 12350-10 reads the depth at points across the
    width away from the walls: a skin on a side wall joins its column's mass, and the
    mean over the columns swung with it by 30 mm from one second to the next while the
    mass stood still (lbox-mix1 at 6.15 mm: the mean 63 to 99 mm, the median 78 to 79 mm
    from 13 to 21.5 s, docs/slump-notes.md)."""
    dx, W = cfg.spacing_m, cfg.geometry.width_m
    mix = ps["kind"] != WALL
    x = ps["x"][mix]
    band = dist.concatenate(x[(x[:, 0] > x_lo) & (x[:, 0] < x_hi)][:, 1:])
    return float(np.median(column_tops_m(band, dx, W)))


def column_tops_m(band, dx: float, width: float, gap_layers: float = GAP_LAYERS) -> np.ndarray:
    """The top of the mass standing on the floor in each lattice column (one spacing
    across the width) of the (y, z) points ``band``: from the lowest point up to the
    first gap of more than ``gap_layers`` spacings, plus half a spacing; 0 for an empty
    column, m."""
    n = max(int(round(width / dx)), 1)
    col = np.clip(np.floor(band[:, 0] / width * n).astype(np.int64), 0, n - 1)
    tops = np.zeros(n)
    for c in range(n):
        z = np.sort(np.concatenate([[0.0], band[col == c, 1]]))
        gap = np.flatnonzero(np.diff(z) > gap_layers * dx)
        top = z[gap[0]] if len(gap) else z[-1]
        tops[c] = top + 0.5 * dx if top > 0 else 0.0
    return tops


def heights(ps, dist, cfg) -> tuple[float, float]:
    """(H1 just behind the gate, H2 at the far end of the trough), m."""
    dx, g = cfg.spacing_m, cfg.geometry
    band = HEIGHT_BAND_LAYERS * dx
    return (depth_m(ps, dist, cfg, -band, 0.0),
            depth_m(ps, dist, cfg, g.trough_length_m - band, g.trough_length_m))


def history(ps, dist, cfg):
    """(front, H1, H2), m."""
    return (front_m(ps, dist, cfg), *heights(ps, dist, cfg))


def _window(history) -> tuple[np.ndarray, np.ndarray]:
    """The last REST_WINDOW_S of ``history``: its times, s, and its (front, H1, H2)
    rows, m."""
    t_end = history[-1][0]
    # called every step: look up the start of the window, not the whole series
    k = bisect.bisect_left(history, t_end - REST_WINDOW_S, key=lambda h: h[0])
    return (np.array([h[0] for h in history[k:]], dtype=float),
            np.array([h[1] for h in history[k:]], dtype=float))


def at_rest(history, cfg) -> float | None:
    """The time at which the front, H1 and H2 came to rest (module docstring), or None.
    The rate of each is the least-squares slope over the window
    (:func:`parsph.cases.common.least_squares_rate`)."""
    if not history or history[-1][0] < cfg.geometry.gate_lift_time_s + REST_WINDOW_S:
        return None
    t, w = _window(history)
    if len(t) < 3:
        return None
    rate = np.abs(least_squares_rate(t, w))
    spread = w.max(axis=0) - w.min(axis=0)
    still = (rate.max() < REST_RATE_M_S) and (spread.max() < REST_RANGE_M)
    return float(t[-1]) if still else None


def window_heights(history) -> dict:
    """H1 and H2 over the last REST_WINDOW_S of ``history`` (the rest test's window):
    their means, their ranges (largest minus smallest, m) and the passing ratio of the
    means. H1 jitters by some millimetres within the window (a particle or two at the
    top of a column behind the gate: at dx = 10 mm and 10 ms steps, 3 to 14 mm over
    0.5 s from 13 to 20 s), so the last value alone can give H2 / H1 above 1 (1.11
    there at 20 s, where the means over 0.5 s give 0.97)."""
    w = _window(history)[1][:, 1:]
    h1, h2 = w.mean(axis=0)
    r1, r2 = w.max(axis=0) - w.min(axis=0)
    return {"h1_window_mean_m": float(h1), "h2_window_mean_m": float(h2),
            "h1_window_range_m": float(r1), "h2_window_range_m": float(r2),
            "passing_ratio_window_mean": float(h2 / h1) if h1 > 0 else float("nan")}


def done(history, cfg) -> bool:
    """The run may stop: the mix is at rest."""
    return at_rest(history, cfg) is not None


def progress_text(history, cfg) -> str:
    """For the progress line: the front, H1 and H2."""
    if not history:
        return ""
    front, h1, h2 = history[-1][1]
    return f"front {1e3 * front:.0f} mm, H1 {1e3 * h1:.0f} mm, H2 {1e3 * h2:.0f} mm"


def crossing_s(t: np.ndarray, front: np.ndarray, mark_m: float) -> float:
    """The first time the front reaches ``mark_m`` (linear between the steps either
    side), NaN if it did not."""
    reached = np.flatnonzero(front >= mark_m)
    if not len(reached):
        return float("nan")
    k = reached[0]
    if k == 0:
        return float(t[0])
    f = (mark_m - front[k - 1]) / (front[k] - front[k - 1])
    return float(t[k - 1] + f * (t[k] - t[k - 1]))


def channel_h1_m(h2_m: float, yield_stress_pa: float, density_kg_m3: float, g_m_s2: float,
                 length_m: float, width_m: float) -> float:
    r"""H1 of a Bingham layer at rest in a channel of width W whose depth is H2 a length L
    downstream: at rest the weight's pull down the slope of the surface is held by the
    yield stress on the floor and on both side walls (the assumption with which Coussot &
    Boyer, Rheol. Acta 34, 1995, found the depths at rest in open channels to agree with
    rheometry), rho g W h |dh/dx| = tau0 (W + 2 h), which integrates from H2 to H1 to

        rho g W [(H1 - H2) / 2 - (W / 4) ln((W + 2 H1) / (W + 2 H2))] = tau0 L

    (as W -> infinity, H1^2 - H2^2 = 2 tau0 L / (rho g)). The bars are left out. Solved
    for H1 by Brent's method: the left side's slope in H1 is H1 / (W + 2 H1), at least
    H2 / (W + 2 H2), so the root lies below H2 + (target) (W + 2 H2) / H2. NaN for
    H2 <= 0 (the layer does not reach the end, and the length it covers is not L)."""
    if not h2_m > 0:
        return float("nan")
    from scipy.optimize import brentq

    W, target = width_m, yield_stress_pa * length_m / (density_kg_m3 * g_m_s2 * width_m)

    def excess(h1):
        return 0.5 * (h1 - h2_m) - 0.25 * W * np.log((W + 2 * h1) / (W + 2 * h2_m)) - target

    return float(brentq(excess, h2_m, h2_m + target * (W + 2 * h2_m) / h2_m, xtol=1e-14, rtol=1e-12))


def channel_metrics(cfg, h2_m: float) -> dict:
    """The channel formula's H1 (:func:`channel_h1_m`) with the simulated H2 over the
    trough's length and width, and its passing ratio H2 / H1: what the simulated PL is
    compared with, since no lab L-box figures exist for the seed's mixes. NaN with
    ``walls.slip``: a floor and walls that slip hold no yield stress."""
    if cfg.walls.slip:
        return {"h1_channel_m": float("nan"), "passing_ratio_channel": float("nan")}
    g = cfg.geometry
    h1 = channel_h1_m(h2_m, cfg.fluid.yield_stress_pa, cfg.fluid.density_kg_m3,
                      abs(cfg.gravity_m_s2[2]), g.trough_length_m, g.width_m)
    return {"h1_channel_m": h1, "passing_ratio_channel": h2_m / h1 if h1 > 0 else float("nan")}


def metrics(ps, dist, cfg, history) -> dict:
    g, dx = cfg.geometry, cfg.spacing_m
    front = front_m(ps, dist, cfg)
    h1, h2 = heights(ps, dist, cfg)
    out = {"front_m": front, "h1_m": h1, "h2_m": h2,
           "passing_ratio": h2 / h1 if h1 > 0 else float("nan"),
           "gate_lift_time_s": g.gate_lift_time_s, "bars": g.bars,
           "bar_gap_m": bar_gap_m(g), "bars_axis_x_m": bar_axes_m(g, dx)[0] if g.bars else None}
    mix = ps["kind"] != WALL
    out["mix_volume_m3"] = dist.sum(float(ps["vol"][mix].sum()))
    if history:
        t = np.array([0.0] + [h[0] for h in history])
        fr = np.array([0.0] + [h[1][0] for h in history])
        for mark in FRONT_MARKS_M:
            out[f"t{round(1000 * mark)}_s"] = crossing_s(t, fr, mark)
        rest = at_rest(history, cfg)
        out["time_to_rest_s"] = rest if rest is not None else float("nan")
        out["at_rest"] = rest is not None
        out.update(window_heights(history))
        out.update(channel_metrics(cfg, out["h2_window_mean_m"]))
        keep = np.unique(np.linspace(0, len(t) - 1, min(len(t), 400)).astype(int))
        out["front_history"] = [[float(t[i]), float(fr[i])] for i in keep]
        hs = [(0.0, 0.0)] + [h[1][1:] for h in history]
        out["height_history"] = [[float(t[i]), float(hs[i][0]), float(hs[i][1])] for i in keep]
    out.update(homogeneity(ps, dist, cfg))
    return out


def homogeneity(ps, dist, cfg) -> dict:
    """Fibre count and aggregate share per zone along the box against a uniform spread
    (:mod:`parsph.homogeneity`): the leg (x < 0) and TROUGH_ZONES lengths of the trough
    (a particle beyond its end counts in the last one); a zone's share is its volume of
    the mix, a fibre counts in the zone of its midpoint. And the settlement of the
    aggregate and the fibre ends in the layer over the floor (the leg's and the
    trough's)."""
    from ..fibres import fibre_pairs
    from ..homogeneity import settlement, uniformity, zone_of
    from ..kinds import AGGREGATE

    g = cfg.geometry
    edges = np.concatenate([[-g.leg_length_m - g.trough_length_m],
                            np.linspace(0.0, g.trough_length_m, TROUGH_ZONES + 1)])
    k = len(edges) - 1
    clip = lambda x: np.clip(x, edges[0], edges[-1] * (1 - 1e-12))  # noqa: E731
    mix = ps["kind"] != WALL
    zone = zone_of(clip(ps["x"][:, 0]), edges)
    share = dist.sum(np.bincount(zone[mix], weights=ps["vol"][mix], minlength=k).astype(float))
    edges_out = edges.copy()
    edges_out[0] = -g.leg_length_m
    out = {"zone_edges_x_m": edges_out.tolist(), "zone_mix_volume_m3": share.tolist()}
    agg = ps["kind"] == AGGREGATE
    if dist.count(int(agg.sum())):
        observed = dist.sum(np.bincount(zone[agg], minlength=k).astype(float))
        out["aggregate_zones"] = uniformity(observed, share)
    out["settlement"] = settlement(ps["x"][mix], ps["kind"][mix], cfg.spacing_m, dist)
    _, a, b = fibre_pairs(ps.groups, ps.ids)
    if dist.count(len(a)) == 0:
        return out
    xa = ps["x"][a]
    mid = xa + 0.5 * dist.box.minimum_image(ps["x"][b] - xa)
    mid_x = dist.concatenate(mid[:, 0])
    out["fibre_zones"] = uniformity(np.bincount(zone_of(clip(mid_x), edges), minlength=k), share)
    return out
