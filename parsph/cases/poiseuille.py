"""Plane Bingham Poiseuille flow between plates at y = +-H, periodic along x and z,
driven by a body force G along x (REFERENCES.md):

    sheared zone  u = (G / 2 nu) [(H^2 - y^2) - 2 y0 (H - |y|)],
    plug          u = (G / 2 nu) (H - y0)^2,   y0 = tau0 / (rho G),

written here with the body force per unit mass G (the pressure gradient is rho G) and
nu = eta / rho; no flow when tau0 >= rho G H.
"""
from __future__ import annotations

import numpy as np

from ..kinds import FLUID
from .common import plane_channel, plane_channel_estimate

WALL_LAYERS = 3
#: a stretch of the profile flatter than this share of its steepest slope is plug
PLUG_SLOPE = 0.05


def setup(cfg):
    return plane_channel(cfg, WALL_LAYERS)


def estimate(cfg):
    """The particles :func:`setup` builds (exact), without building them."""
    return plane_channel_estimate(cfg, WALL_LAYERS)


def body_force(cfg) -> np.ndarray:
    """The driving body force G along x, m/s^2."""
    return np.array([cfg.geometry.body_force_m_s2, 0.0, 0.0])


def analytic(y, G, rho, eta, tau0, H):
    """u(y) of the ideal Bingham fluid (m -> infinity), m/s."""
    y0 = tau0 / (rho * G)
    if y0 >= H:
        return np.zeros_like(y)
    a = np.abs(y)
    nu = eta / rho
    u = (G / (2 * nu)) * ((H ** 2 - a ** 2) - 2 * y0 * (H - a))
    return np.where(a <= y0, (G / (2 * nu)) * (H - y0) ** 2, u)


def metrics(ps, dist, cfg, history) -> dict:
    """velocity_l2_error: the RMS of u_x - u_exact over the fluid particles, relative to
    the analytic peak; plug_half_width_m: where the profile (averaged per lattice row)
    becomes flat, against y0 = tau0 / (rho G)."""
    rho, eta, tau0 = cfg.fluid.density_kg_m3, cfg.fluid.viscosity_pa_s, cfg.fluid.yield_stress_pa
    G, H = cfg.geometry.body_force_m_s2, cfg.geometry.half_width_m
    fluid = ps["kind"] == FLUID
    y, u = ps["x"][fluid, 1], ps["v"][fluid, 0]
    exact = analytic(y, G, rho, eta, tau0, H)
    peak = float(analytic(np.zeros(1), G, rho, eta, tau0, H)[0])
    n = max(dist.count(int(fluid.sum())), 1)
    l2 = np.sqrt(dist.sum(((u - exact) ** 2).sum()) / n)
    # the profile, averaged per lattice row of y (rows are dx apart)
    dx = cfg.spacing_m
    rows = np.round((y + H) / dx - 0.5).astype(int)
    nrow = int(round(2 * H / dx))
    su = np.bincount(np.clip(rows, 0, nrow - 1), weights=u, minlength=nrow)
    cu = np.bincount(np.clip(rows, 0, nrow - 1), minlength=nrow).astype(float)
    su, cu = dist.sum(su), dist.sum(cu)
    prof = su / np.maximum(cu, 1)
    yc = -H + dx * (np.arange(nrow) + 0.5)
    umax = prof.max() if len(prof) else 0.0
    # the plug edge: the outermost point between two rows where the profile's slope is
    # below PLUG_SLOPE of its largest (the slope falls to zero at the edge, linearly)
    slope = np.abs(np.diff(prof)) / dx
    y_mid = 0.5 * (yc[1:] + yc[:-1])
    flat = slope < PLUG_SLOPE * slope.max() if slope.size and slope.max() > 0 else np.zeros(0, bool)
    plug = float(np.abs(y_mid[flat]).max()) if flat.any() and tau0 > 0 else 0.0
    return {
        "velocity_l2_error": l2 / peak if peak > 0 else l2,
        "peak_velocity_m_s": float(umax),
        "peak_velocity_reference_m_s": peak,
        "plug_half_width_m": plug,
        "plug_half_width_reference_m": min(tau0 / (rho * G), H),
        "profile_y_m": yc.tolist(),
        "profile_u_m_s": prof.tolist(),
    }
