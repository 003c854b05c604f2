r"""Fibres in simple shear: plates at y = -+H moving at -+gdot H along x, periodic along x
and z, a Newtonian fluid in steady Couette flow u = gdot y (set at the start).

A fibre in the plane of shear (x-y) at the angle phi from the flow direction turns as
a rigid rod of infinite aspect ratio (Jeffery 1922, xi = 1; REFERENCES.md):

    cot(phi(t)) = cot(phi0) + gdot t,

towards the flow, never tumbling. The case places one fibre per angle of
``FIBRE_ANGLES_DEG``, their midpoints spread along the channel at y = -+ MIDPOINT_OFFSET
H so that they drift along x at -+gdot y and cross the slab faces as they turn.
``fibres.count`` adds that many fibres at random places and directions (fibre ids 5
on): a suspension that keeps crossing the slab faces; the angle metrics stay those of
the five reference fibres.
"""
from __future__ import annotations

import numpy as np

from ..fibres import directions, place_fibres
from .common import periodic_lengths, plane_channel, plane_channel_estimate

WALL_LAYERS = 3
#: the initial angles phi0 of the fibres in the plane of shear, degrees from the flow
FIBRE_ANGLES_DEG = (30.0, 60.0, 90.0, 120.0, 150.0)
#: fibre midpoints sit at y = -+ this share of H (alternating), to drift along x
MIDPOINT_OFFSET = 0.125


def setup(cfg):
    dx = cfg.spacing_m
    g = cfg.geometry
    H, gdot = g.half_width_m, g.shear_rate_1_s
    L, D = periodic_lengths(cfg)
    box, fields = plane_channel(cfg, WALL_LAYERS)
    # the steady Couette profile from the start; the plates move at -+gdot H
    fields["v"][:, 0] = gdot * np.clip(fields["x"][:, 1], -H, H)
    n = len(FIBRE_ANGLES_DEG)
    phi = np.radians(FIBRE_ANGLES_DEG)
    # midpoints on lattice planes of z (so each end has one nearest particle) and
    # between lattice columns of x, spread along the channel
    nz = max(round(D / dx), 1)
    mid = np.stack([(np.arange(n) + 0.5) * L / n,
                    MIDPOINT_OFFSET * H * np.where(np.arange(n) % 2 == 0, 1.0, -1.0),
                    (np.arange(n) % nz + 0.5) * dx], axis=1)
    p = np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], axis=1)
    fields = place_fibres(fields, cfg, n, np.random.default_rng(cfg.seed), box, midpoints=mid,
                          directions=p)
    if cfg.fibres.count > 0:
        fields = place_fibres(fields, cfg, cfg.fibres.count, np.random.default_rng(cfg.seed), box)
    return box, fields


def estimate(cfg):
    """The particles :func:`setup` builds (exact), without building them."""
    return plane_channel_estimate(cfg, WALL_LAYERS)


def _reference(ps, dist) -> tuple[np.ndarray, np.ndarray]:
    """The local reference fibres (ids below len(FIBRE_ANGLES_DEG)) and their directions."""
    ids, p = directions(ps["x"], ps.groups, ps.ids, dist.box)
    keep = ids < len(FIBRE_ANGLES_DEG)
    return ids[keep], p[keep]


def angles(ps, dist, cfg) -> np.ndarray:
    """phi of every fibre (by fibre id), radians in [0, pi): the angle of its axis
    (unsigned) from the flow direction in the plane of shear."""
    ids, p = _reference(ps, dist)
    out = np.zeros(len(FIBRE_ANGLES_DEG))
    out[ids] = np.mod(np.arctan2(p[:, 1], p[:, 0]), np.pi)
    return dist.sum(out)


def out_of_plane(ps, dist) -> float:
    _, p = _reference(ps, dist)
    return dist.max(np.abs(p[:, 2]), empty=0.0)


def owners(ps, dist) -> np.ndarray:
    """The rank that owns each fibre (by fibre id)."""
    ids, _ = _reference(ps, dist)
    out = np.zeros(len(FIBRE_ANGLES_DEG))
    out[ids] = dist.rank
    return dist.sum(out)


def history(ps, dist, cfg) -> tuple[np.ndarray, np.ndarray]:
    return angles(ps, dist, cfg), owners(ps, dist)


def reference(phi0: np.ndarray, gdot_t: float) -> np.ndarray:
    """phi(t) from cot(phi) = cot(phi0) + gdot t, in (0, pi)."""
    return np.arctan2(1.0, 1.0 / np.tan(phi0) + gdot_t)


def metrics(ps, dist, cfg, history) -> dict:
    """angle_error_max: over the fibres, the largest |phi - phi_Jeffery| over the run
    relative to the fibre's angle change phi0 - phi_Jeffery(t_end)."""
    gdot = cfg.geometry.shear_rate_1_s
    phi0 = np.radians(FIBRE_ANGLES_DEG)
    if not history:
        return {}
    t = np.array([h[0] for h in history])
    phi = np.array([h[1][0] for h in history])
    owner = np.array([h[1][1] for h in history])
    ref = np.stack([reference(phi0, gdot * tt) for tt in t])
    change = np.abs(phi0 - ref[-1])
    err = np.abs(phi - ref).max(axis=0) / change
    return {
        "angle_error_max": float(err.max()),
        "angle_error_per_fibre": err.tolist(),
        "shear_strain_final": float(gdot * t[-1]),
        "fibre_angles_initial_deg": list(FIBRE_ANGLES_DEG),
        "fibre_angles_final_deg": np.degrees(phi[-1]).tolist(),
        "fibre_angles_reference_final_deg": np.degrees(ref[-1]).tolist(),
        "fibre_out_of_plane_max": out_of_plane(ps, dist),
        # how often a fibre changed its owning rank (crossed a slab face)
        "fibre_rank_changes": int((np.diff(owner, axis=0) != 0).sum()),
        "angle_history_t_s_phi_deg": [[float(tt), *np.degrees(ph).tolist()] for tt, ph in zip(t, phi)],
    }
