r"""The slump-flow test (EN 12350-8): the Abrams cone (base 200 mm, top 100 mm, height
300 mm) on a flat base plate, filled with the mix and lifted vertically.

The cone is a shell of wall particles that rises at ``lift_height / lift_time`` from
t = 0 until it has risen by ``geometry.lift_height_m`` and then stays there; with
``geometry.lift_time_s = 0`` there is no cone (instant removal: the mix stands as a
frustum at t = 0). The base plate is a disc of wall particles, three layers below z = 0.

Metrics (EN 12350-8 and REFERENCES.md), from the footprint of the mix on the plate:
the spread diameter as the mean of two perpendicular diameters (the extents along x and
y) and as the diameter of the footprint's area; t500 from the start of the lift until
the mean diameter first reaches 500 mm; the final spread SF once the mean diameter grows
by less than 1 mm/s, its least-squares rate over the last ``REST_WINDOW_S``, the time of
that rest, and that rate at the end of the run.
"""
from __future__ import annotations

import bisect

import numpy as np

from decomposition import Box

from ..geometry import lattice
from ..homogeneity import column_tops, settlement
from ..kinds import FIBRE_END, FLUID, WALL
from ..mixes import spread_radius, viscous_spread_radius, viscous_spread_time
from .common import (MOVING, Estimate, least_squares_rate, lift_max_step, lift_speed_m_s, particle_fields,
                     set_lift_velocity)

WALL_LAYERS = 3
#: the spread is at rest when its mean diameter grows by less than REST_RATE_M_S, the
#: least-squares rate over the last REST_WINDOW_S (EN 12350-8 reads the spread when the
#: flow has stopped). Not the difference of two values 0.5 s apart, as before: a step's
#: jitter of the diameter (about 0.3 mm) moves that by about 1 mm/s, so that it called
#: Mix 1's slump at rest at 45.40 s while its growth fitted over 2 s was 1.4 mm/s
REST_RATE_M_S = 1e-3
REST_WINDOW_S = 2.0
T500_DIAMETER_M = 0.5


def _grid(lo, hi, dx):
    """Lattice points at (i + 1/2) dx, the same lattice for the mix, the cone and the
    plate (the bounds are rounded out to whole spacings)."""
    lo = np.floor(np.asarray(lo, float) / dx) * dx
    hi = np.ceil(np.asarray(hi, float) / dx) * dx
    return lattice(lo, hi, dx)


def _frustum(g):
    """(R0, R1, H, slope s): the cone's radius r(z) = R0 - s z."""
    R0, R1, H = g.cone_base_diameter_m / 2, g.cone_top_diameter_m / 2, g.cone_height_m
    return R0, R1, H, (R0 - R1) / H


def setup(cfg, fixed_walls=None, clear=None):
    """The box and the particle fields: the mix in the cone, the plate, the cone's shell.
    ``fixed_walls``, (points, normals, depths), adds fixed walls standing on the plate
    (the J-ring's bars); ``clear(points)`` is True for the cone's particles that would
    overlap them, which the cone leaves out."""
    dx = cfg.spacing_m
    g = cfg.geometry
    R0, R1, H, s = _frustum(g)
    pts = _grid((-R0, -R0, 0), (R0, R0, H), dx)
    r = np.hypot(pts[:, 0], pts[:, 1])
    fluid = pts[(r < R0 - s * pts[:, 2]) & (pts[:, 2] < H)]
    # the plate: a disc three layers thick below z = 0
    Rp = g.plate_diameter_m / 2
    plate = _grid((-Rp, -Rp, -WALL_LAYERS * dx), (Rp, Rp, 0), dx)
    plate = plate[np.hypot(plate[:, 0], plate[:, 1]) < Rp]
    plate_normal = np.tile([0.0, 0.0, 1.0], (len(plate), 1))
    plate_depth = -plate[:, 2]
    walls, normals, depths = [plate], [plate_normal], [plate_depth]
    if fixed_walls is not None:
        walls.append(fixed_walls[0])
        normals.append(fixed_walls[1])
        depths.append(fixed_walls[2])
    n_cone = 0
    if g.lift_time_s > 0:
        t = WALL_LAYERS * dx
        shell = _grid((-R0 - 2 * t, -R0 - 2 * t, 0), (R0 + 2 * t, R0 + 2 * t, H), dx)
        rs = np.hypot(shell[:, 0], shell[:, 1])
        # distance outside the conical surface r = R0 - s z, along its normal
        d = (rs - R0 + s * shell[:, 2]) / np.sqrt(1 + s * s)
        keep = (d > 0) & (d <= t) & (shell[:, 2] < H)
        if clear is not None:
            keep &= ~clear(shell)
        cone, dc = shell[keep], d[keep]
        rc = np.hypot(cone[:, 0], cone[:, 1])
        # inward normal of the surface: -(cos a, sin a, s) / sqrt(1 + s^2)
        nc = -np.stack([cone[:, 0] / rc, cone[:, 1] / rc, np.full(len(cone), s)], axis=1) / np.sqrt(1 + s * s)
        walls.append(cone)
        normals.append(nc)
        depths.append(dc)
        n_cone = len(cone)
    wall = np.concatenate(walls)
    fields = particle_fields(fluid, wall, dx, cfg.fluid.density_kg_m3, np.concatenate(normals),
                             np.concatenate(depths))
    moving = np.zeros(len(fields["id"]), np.int8)
    if n_cone:
        moving[-n_cone:] = 1
        fields["wall_slip"][-n_cone:] = int(g.cone_slip)
    fields[MOVING] = moving
    m = 4 * dx
    box = Box((-Rp - m, -Rp - m, -m), (Rp + m, Rp + m, H + g.lift_height_m + m))
    return box, fields


def estimate(cfg) -> Estimate:
    """The particles :func:`setup` builds, from volumes over dx^3 (within a few percent:
    the lattice does not follow the curved surfaces): the frustum pi H (R0^2 + R0 R1 +
    R1^2) / 3, the plate pi Rp^2 x 3 dx, the cone's shell pi (R0 + R1) x slant x 3 dx."""
    dx, g = cfg.spacing_m, cfg.geometry
    R0, R1, H, s = _frustum(g)
    # one division at a time: dx^3 of a spacing far too fine to run underflows to 0; the
    # counts of such a spacing overflow to inf, which the cap below takes as it is
    with np.errstate(over="ignore"):
        fluid = np.pi * H * (R0 * R0 + R0 * R1 + R1 * R1) / 3 / dx / dx / dx
        wall = np.pi * (g.plate_diameter_m / 2) ** 2 * WALL_LAYERS / dx / dx
        if g.lift_time_s > 0:
            wall += np.pi * (R0 + R1) * np.hypot(H, R0 - R1) * WALL_LAYERS / dx / dx
    big = 1e30
    return Estimate(int(min(fluid, big)), int(min(wall, big)), (2 * R0, 2 * R0, H))


def lift_speed(cfg) -> float:
    return lift_speed_m_s(cfg.geometry.lift_height_m, cfg.geometry.lift_time_s)


def wall_velocity(ps, t: float, cfg) -> None:
    """The cone rises during the lift, then stops (:func:`.common.set_lift_velocity`)."""
    set_lift_velocity(ps, t, cfg.geometry.lift_height_m, cfg.geometry.lift_time_s)


def max_step(t: float, cfg) -> float:
    """The time step may not carry the cone past the end of its lift."""
    return lift_max_step(t, cfg.geometry.lift_time_s)


def spread(ps, dist, cfg) -> tuple[float, float, float]:
    """(mean of the two perpendicular diameters along x and y, diameter of the
    footprint's area, its largest extent from the axis x 2), m. A particle counts for
    the footprint by its cell of the plate (dx x dx); each extent adds one spacing
    (half on each side) to the particle centres."""
    dx = cfg.spacing_m
    mix = ps["kind"] != WALL
    x = ps["x"][mix]
    ext = []
    for a in (0, 1):
        ext.append(dist.max(x[:, a], empty=-np.inf) - dist.min(x[:, a], empty=np.inf) + dx)
    # the footprint: cells of the plate under the mix, counted once over all ranks
    Rp = cfg.geometry.plate_diameter_m / 2
    n = int(np.ceil(2 * Rp / dx)) + 2
    ij = np.clip(np.floor((x[:, :2] + Rp) / dx).astype(np.int64) + 1, 0, n - 1)
    cells = np.zeros(n * n)
    cells[ij[:, 0] * n + ij[:, 1]] = 1.0
    area = float((dist.sum(cells) > 0).sum()) * dx * dx
    rmax = dist.max(np.hypot(x[:, 0], x[:, 1]), empty=0.0) + 0.5 * dx
    return 0.5 * (ext[0] + ext[1]), 2.0 * np.sqrt(area / np.pi), 2.0 * rmax


def profile_volume(ps, dist, cfg) -> float:
    """The volume under the top of the mix, m^3: over each dx x dx cell of the plate
    that holds mix, the height of its highest particle plus half a spacing. On the
    filled lattice it is the particles' volume; a layer whose particles have crowded
    together (a thin spread compresses, docs/slump-notes.md) holds less. It needs no full kernel
    support, unlike ``volume_drift``, and so gauges a spread two particles thick."""
    dx = cfg.spacing_m
    _, top = column_tops(ps["x"][ps["kind"] != WALL], dx, dist)
    return float(np.maximum(top + 0.5 * dx, 0.0).sum() * dx * dx)


def history(ps, dist, cfg):
    return spread(ps, dist, cfg)


def _series(history):
    t = np.array([h[0] for h in history])
    d = np.array([h[1][0] for h in history])
    return t, d


def _window_rate(history) -> tuple[float, float, float | None]:
    """(t, mean diameter) of the last entry and the diameter's growth over the last
    REST_WINDOW_S, m/s (:func:`fitted_growth`; None with fewer than three entries)."""
    t_end, d_end = history[-1][0], history[-1][1][0]
    # called every step: look up the start of the window, not the whole series
    k = bisect.bisect_left(history, t_end - REST_WINDOW_S, key=lambda h: h[0])
    if len(history) - k < 3:
        return t_end, d_end, None
    t, d = _series(history[k:])
    return t_end, d_end, fitted_growth(t, d)


def fitted_growth(t: np.ndarray, d: np.ndarray) -> float:
    """The growth of the mean diameter ``d`` over the last REST_WINDOW_S of the times
    ``t``, m/s: its least-squares rate (NaN with fewer than three entries in the
    window)."""
    last = t >= t[-1] - REST_WINDOW_S
    if last.sum() < 3:
        return float("nan")
    return float(least_squares_rate(t[last], d[last]))


def at_rest(history, cfg) -> float | None:
    """The time at which the spread came to rest (module docstring), or None."""
    if not history or history[-1][0] < cfg.geometry.lift_time_s + REST_WINDOW_S:
        return None
    t_end, _, rate = _window_rate(history)
    return float(t_end) if rate is not None and rate < REST_RATE_M_S else None


def done(history, cfg) -> bool:
    """The run may stop: the spread is at rest."""
    return at_rest(history, cfg) is not None


def progress_text(history, cfg) -> str:
    """For the progress line: the spread (mean of the two diameters) and its growth over
    the last REST_WINDOW_S, the rate the rest test compares with 1 mm/s."""
    if not history:
        return ""
    _, d_end, rate = _window_rate(history)
    return f"spread {1e3 * d_end:.0f} mm" + (f" ({1e3 * rate:+.1f} mm/s)" if rate is not None else "")


def metrics(ps, dist, cfg, history) -> dict:
    mean_d, area_d, max_d = spread(ps, dist, cfg)
    out = {"final_spread_m": mean_d, "final_spread_area_diameter_m": area_d,
           "final_spread_max_diameter_m": max_d}
    if history:
        t, d = _series(history)
        reached = np.flatnonzero(d >= T500_DIAMETER_M)
        if len(reached):
            k = reached[0]
            # interpolate between the steps either side of 500 mm
            if k > 0:
                f = (T500_DIAMETER_M - d[k - 1]) / (d[k] - d[k - 1])
                out["t500_s"] = float(t[k - 1] + f * (t[k] - t[k - 1]))
            else:
                out["t500_s"] = float(t[k])
        rest = at_rest(history, cfg)
        out["time_to_rest_s"] = rest if rest is not None else float("nan")
        out["at_rest"] = rest is not None
        out["spread_growth_fit_m_s"] = fitted_growth(t, d)
        keep = np.unique(np.linspace(0, len(t) - 1, min(len(t), 400)).astype(int))
        out["spread_history"] = [[float(t[i]), float(d[i])] for i in keep]
        out["spread_area_diameter_history"] = [[float(t[i]), float(history[i][1][1])] for i in keep]
    mix = ps["kind"] != WALL
    zmax = dist.max(ps["x"][mix, 2], empty=0.0) + 0.5 * cfg.spacing_m
    out["final_height_m"] = zmax
    lattice_volume = dist.sum(float(ps["vol"][mix].sum()))
    out["spread_profile_volume_m3"] = profile_volume(ps, dist, cfg)
    out["spread_profile_volume_share"] = out["spread_profile_volume_m3"] / lattice_volume
    out["height_over_radius"] = zmax / (0.5 * mean_d)
    out["lift_time_s"] = cfg.geometry.lift_time_s
    g = float(np.linalg.norm(cfg.gravity_m_s2))
    rho, eta = cfg.fluid.density_kg_m3, cfg.fluid.viscosity_pa_s
    # what the plastic viscosity alone allows: a Newtonian fluid of it released at once
    # (Huppert 1982) reaches 500 mm after this; t500 grows as eta
    out["huppert_t500_s"] = viscous_spread_time(0.5 * T500_DIAMETER_M, eta, rho, lattice_volume, g)
    if cfg.fluid.yield_stress_pa == 0 and cfg.geometry.lift_time_s == 0 and history:
        radius = viscous_spread_radius(history[-1][0], eta, rho, lattice_volume, g)
        out["huppert_radius_m"] = radius
        out["huppert_radius_error"] = (0.5 * mean_d - radius) / radius
        out["huppert_area_radius_error"] = (0.5 * area_d - radius) / radius
    if cfg.fluid.yield_stress_pa > 0:
        # Roussel & Coussot (2005) for the volume the particles carry (the lattice's cone,
        # within a few percent of the exact 5.50 L), against the final spread's radius
        volume = lattice_volume
        radius = spread_radius(cfg.fluid.yield_stress_pa, rho, volume, g)
        out["mix_volume_m3"] = volume
        out["roussel_coussot_radius_m"] = radius
        out["spread_radius_error"] = (0.5 * mean_d - radius) / radius
    out.update(rest_state(ps, dist, cfg, 0.5 * mean_d))
    # the lab's slump flow and t500 beside the slump's (not the J-ring's: the lab
    # measured them without the ring)
    if cfg.case.startswith("slump-"):
        if cfg.fluid.lab_slump_flow_m > 0:
            out["lab_final_spread_m"] = cfg.fluid.lab_slump_flow_m
        if cfg.fluid.lab_t500_s > 0:
            out["lab_t500_s"] = cfg.fluid.lab_t500_s
    return out


#: radial rings of equal width over the spread for the homogeneity and orientation
RINGS = 5


def _sections(radius: float):
    """(name, section, window) of the cut sections at rest: a vertical plane through the
    centre (normal x); at mid-radius, the vertical plane x = R/2 (normal x, radial where
    it crosses the x axis) and the plane y = 0 over R/4 < x < 3R/4 (normal y, tangential
    there). ``window`` selects the points of a plane that count, by (x, y)."""
    from ..section import Section

    everywhere = lambda xy: np.ones(len(xy), bool)  # noqa: E731
    return [
        ("centre_normal_x", Section((1, 0, 0), (0, 0, 0)), everywhere),
        ("mid_radius_radial_normal", Section((1, 0, 0), (0.5 * radius, 0, 0)), everywhere),
        ("mid_radius_tangential_normal", Section((0, 1, 0), (0, 0, 0)),
         lambda xy: (xy[:, 0] > 0.25 * radius) & (xy[:, 0] < 0.75 * radius)),
    ]


def rest_state(ps, dist, cfg, radius: float) -> dict:
    """Homogeneity and fibre orientation of the spread: fibre count and aggregate share
    per radial ring against a uniform spread and the settlement of the aggregate and
    the fibre ends in the layer (:mod:`parsph.homogeneity`), the orientation
    tensor per ring in each fibre's (r, t, z) frame (:func:`parsph.orientation.ring_stats`),
    and the orientation factors of the cut sections of :func:`_sections`
    (:func:`parsph.section.section_factors`). Rings of equal width out to the spread
    radius ``radius`` (m), about the plate's centre; a particle beyond it counts in the
    outer ring."""
    from ..fibres import fibre_pairs, simulated_volume_fraction
    from ..homogeneity import uniformity, zone_of
    from ..kinds import AGGREGATE
    from ..orientation import ring_stats
    from ..section import concrete_section_area, section_factors

    dx = cfg.spacing_m
    edges = np.linspace(0.0, max(radius, dx), RINGS + 1)
    mix = ps["kind"] != WALL
    r = np.minimum(np.hypot(ps["x"][:, 0], ps["x"][:, 1]), edges[-1] * (1 - 1e-12))
    zone = zone_of(r, edges)
    share = dist.sum(np.bincount(zone[mix], weights=ps["vol"][mix], minlength=RINGS).astype(float))
    out = {"ring_edges_m": edges.tolist()}
    agg = ps["kind"] == AGGREGATE
    if dist.count(int(agg.sum())):
        observed = dist.sum(np.bincount(zone[agg], minlength=RINGS).astype(float))
        out["aggregate_rings"] = uniformity(observed, share)
    out["settlement"] = settlement(ps["x"][mix], ps["kind"][mix], dx, dist)
    _, a, b = fibre_pairs(ps.groups, ps.ids)
    if dist.count(len(a)) == 0:
        return out
    xa = ps["x"][a]
    xb = xa + dist.box.minimum_image(ps["x"][b] - xa)
    ends = dist.concatenate(np.hstack([xa, xb]))
    xa, xb = ends[:, :3], ends[:, 3:]
    mid = 0.5 * (xa + xb)
    p = (xb - xa) / np.linalg.norm(xb - xa, axis=1)[:, None]
    rm = np.minimum(np.hypot(mid[:, 0], mid[:, 1]), edges[-1] * (1 - 1e-12))
    out["fibre_rings"] = uniformity(np.bincount(zone_of(rm, edges), minlength=RINGS), share)
    out["fibre_orientation_rings"] = [s.to_dict() for s in ring_stats(p, mid, (0, 0, 0), edges)]
    f = cfg.fibres
    # what the section count estimator needs (the seed's count rule gives far fewer
    # fibres than the mix's Vf would hold)
    vf = simulated_volume_fraction(cfg, len(p), dist.sum(float(ps["vol"][mix].sum())))
    out["fibre_volume_fraction_simulated"] = vf
    sections = {}
    for name, section, window in _sections(radius):
        keep = window(mid[:, :2])
        near = mix & window(ps["x"][:, :2])
        _, count = concrete_section_area(ps["x"][near], ps["kind"][near], section, dx)
        area = dist.count(count) * dx * dx
        factors, _ = section_factors(xa[keep], xb[keep], section, f.length_m, f.diameter_m, vf,
                                     area if area > 0 else None)
        sections[name] = factors
    out["fibre_sections"] = sections
    return out
