r"""The late spread of a Bingham layer on a plate by lubrication theory: a reference for
how far a slump can creep before the rest test calls it at rest, independent of SPH.

An axisymmetric layer h(r, t), thin against its radius, inertia neglected, no slip at
the plate and no stress at its surface. With the wall stress
:math:`\tau_w = \rho g h |h_r|`, the layer shears below the height
:math:`Y = \max(0,\ h - \tau_0 / (\rho g |h_r|))` and rides above it as a plug, which
gives the radial flux per unit length of circumference (Liu & Mei 1989, J. Fluid Mech.
199:241; Balmforth, Craster, Rust & Sassi 2006, J. Non-Newtonian Fluid Mech. 139:103)

.. math::  q = -\operatorname{sgn}(h_r)\, \frac{\rho g |h_r|}{6 \eta}\, Y^2 (3h - Y),
           \qquad h_t + \frac{1}{r} \frac{\partial (r q)}{\partial r} = 0 .

With :math:`\tau_0 = 0` it is Huppert's (1982) current, whose front goes as
:func:`parsph.mixes.viscous_spread_radius`; its resting state, :math:`\tau_w = \tau_0`
everywhere, is :math:`h = \sqrt{2 \tau_0 (R - r) / (\rho g)}`, whose volume gives Roussel
& Coussot's radius (:func:`parsph.mixes.spread_radius`). Both are the tests
(``tests/test_thin_film.py``). Between the two the layer approaches its rest slowly:
where the wall stress exceeds tau0 by :math:`\Delta\tau`, the plug rides at about
:math:`h \Delta\tau^2 / (2 \eta \tau_w)`, so a mix of high viscosity and low yield stress
still creeps by the rest test's 1 mm/s with its stress well above tau0 (docs/slump-notes.md,
"How far the Bingham law lets a slump creep").

Finite volumes on rings of width ``dr`` from the axis, the flux at the faces from the
mean height and the slope across each, explicit steps of a fifth of the diffusive limit
:math:`dr^2 / \max(\rho g Y^2 (3h - Y) / (6 \eta))`: the volume is conserved to rounding.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: the explicit step, as a share of the diffusive limit dr^2 / D_max
STEP_SHARE = 0.2
#: the height below which a ring counts as dry for the front, m
FRONT_HEIGHT_M = 1e-3


@dataclass
class FilmSpread:
    """The film's front against time and its last profile."""

    t_s: np.ndarray        # times, s
    front_m: np.ndarray    # front radius at each time, m
    edges_m: np.ndarray    # ring edges, m
    h_m: np.ndarray        # the last profile, m per ring
    at_rest: bool          # every face below its yield stress: the layer has stopped


def ring_profile(r: np.ndarray, volume_each: float | np.ndarray, edges: np.ndarray) -> np.ndarray:
    """The height of a layer per ring, m: the volume of the particles at radii ``r`` in
    each ring between ``edges`` over the ring's area."""
    weights = np.broadcast_to(np.asarray(volume_each, float), r.shape)
    vol, _ = np.histogram(r, edges, weights=weights)
    return vol / (np.pi * (edges[1:] ** 2 - edges[:-1] ** 2))


def front_radius(h: np.ndarray, edges: np.ndarray, h_front: float = FRONT_HEIGHT_M) -> float:
    """Where the profile falls through ``h_front``, interpolated between ring centres, m
    (0 for a dry plate)."""
    wet = np.flatnonzero(h > h_front)
    if not len(wet):
        return 0.0
    centres = 0.5 * (edges[1:] + edges[:-1])
    i = wet[-1]
    if i + 1 >= len(h):
        return float(centres[i])
    return float(centres[i] + (centres[i + 1] - centres[i]) * (h[i] - h_front) / (h[i] - h[i + 1]))


def face_flux(h: np.ndarray, dr: float, rho_g: float, eta: float, tau0: float) -> tuple[np.ndarray, np.ndarray]:
    """(q, D) at the inner faces of the rings, m^2/s: the Bingham lubrication flux (module
    docstring) from the faces' mean height and slope, and its diffusivity
    D = rho g Y^2 (3h - Y) / (6 eta), with q = -D h_r."""
    slope = (h[1:] - h[:-1]) / dr
    hf = 0.5 * (h[1:] + h[:-1])
    steep = np.abs(slope)
    y = np.clip(hf - tau0 / (rho_g * np.maximum(steep, 1e-300)), 0.0, hf)
    diffusivity = rho_g * y * y * (3.0 * hf - y) / (6.0 * eta)
    return -diffusivity * slope, diffusivity


def spread(edges: np.ndarray, h0: np.ndarray, density: float, viscosity: float, tau0: float,
           duration_s: float, g: float = 9.81, record_s: float = 0.05, t0: float = 0.0,
           h_front: float = FRONT_HEIGHT_M) -> FilmSpread:
    """The layer ``h0`` (m per ring between ``edges``, from the axis) spread for
    ``duration_s`` from ``t0`` (module docstring); the front is recorded every ``record_s``.
    Stops early once no face yields (the layer is at rest)."""
    edges = np.asarray(edges, float)
    h = np.asarray(h0, float).copy()
    if edges[0] != 0.0 or len(edges) != len(h) + 1:
        raise ValueError("edges must start on the axis and hold one more entry than h0")
    dr = float(edges[1] - edges[0])
    centres = 0.5 * (edges[1:] + edges[:-1])
    faces = edges[1:-1]
    rho_g = density * g
    t, t_end = t0, t0 + duration_s
    times, fronts = [t], [front_radius(h, edges, h_front)]
    at_rest = False
    while t < t_end:
        q, diffusivity = face_flux(h, dr, rho_g, viscosity, tau0)
        d_max = diffusivity.max(initial=0.0)
        if d_max == 0.0:
            at_rest = True
            break
        dt = min(STEP_SHARE * dr * dr / d_max, t_end - t, record_s)
        flux = np.concatenate([[0.0], faces * q, [0.0]])
        h = np.maximum(h - dt * (flux[1:] - flux[:-1]) / (centres * dr), 0.0)
        t += dt
        if t - times[-1] >= record_s * (1.0 - 1e-9) or t >= t_end:
            times.append(t)
            fronts.append(front_radius(h, edges, h_front))
    if at_rest and times[-1] < t:
        times.append(t)
        fronts.append(front_radius(h, edges, h_front))
    return FilmSpread(np.array(times), np.array(fronts), edges, h, at_rest)
