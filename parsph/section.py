r"""A cut section through a fibre set: which fibres cross it, their traces, and the
orientation factors (DESIGN §3).

A section is the plane through point c with unit normal n. A fibre with ends A and B
crosses it when the ends lie on opposite sides, (A - c).n and (B - c).n of opposite sign
(an end exactly on the plane counts as being on its positive side, so that of two
sections sharing a plane no fibre is counted twice or lost). Its trace is the ellipse
cut from a cylinder of diameter d_f:

    centre  X = A + t (B - A),  t = (c - A).n / (B - A).n
    minor   d_f
    major   min(d_f / |cos theta_n|, sqrt(L^2 + d_f^2)),   cos theta_n = |p . n|
    angle   of the projection of p on the plane, from u towards v, in [0, 180) deg

with (u, v) = :func:`parsph.orientation.in_plane_axes` (n) the in-plane axes. The cap
on the major axis is the longest chord of a cylinder of length L: a fibre lying nearly
in the plane leaves a trace no longer than itself, not an infinitely long ellipse.

Orientation factors, each named for what it averages:

``eta_volume``
    <|p . n|> over all fibres: the orientation factor eta_n of the volume (0.5 for an
    isotropic set in 3D, 2/pi for planar random fibres in a plane containing n, 1 aligned).
``eta_section_count``
    N_f A_f / (V_f A) (Soroushian & Lee 1990): N_f traces in a section of concrete area
    A, A_f = pi d_f^2 / 4, V_f the fibre volume fraction. A fibre of direction p crosses
    a plane with probability proportional to L |p . n|, so E[N_f] = A V_f <|p . n|> / A_f:
    this estimates eta_volume from the count on one section.
``eta_crossing_mean``
    the mean of |cos theta_n| over the fibres that cross: biased, since crossing
    selects fibres with probability proportional to |cos theta_n| (2/3 for an isotropic
    set, pi/4 planar random, 1 aligned).
``eta_crossing_weighted``
    N / sum_k w_k with w_k = 1/|cos theta_n,k| capped at w_max = sqrt(1 + (L/d_f)^2):
    weighting each crossing by the inverse of its crossing probability undoes the bias
    and estimates eta_volume.

The cap on the weight. Among crossings of an isotropic set |cos theta_n| has density 2c
on [0, 1], so E[1/c] = 2 but E[1/c^2] is infinite: the uncapped estimator is consistent
but its variance diverges (logarithmically), and a single fibre lying nearly in the
plane can move it. The weight w = major / minor of the capped trace is bounded by w_max,
which is also all that an image of the section can measure. The price is a small bias:
for an isotropic set the capped estimator tends to 1 / (2 - 1/w_max) instead of 1/2
(0.5046 for L/d_f = 30/0.55); in general the bias is the share of crossings with
|cos theta_n| < 1/w_max, which is small unless the fibres lie in the plane.

References
----------
P. Soroushian, C.-D. Lee, Distribution and orientation of fibers in steel fiber
reinforced concrete, ACI Mater. J. 87 (1990) 433-439.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kinds import AGGREGATE, FIBRE_END, FLUID
from .orientation import axis_directions, in_plane_axes, point3, unit

__all__ = [
    "CONCRETE_KINDS",
    "Section",
    "Traces",
    "concrete_section_area",
    "crossing_weight_cap",
    "eta_crossing_mean",
    "eta_crossing_weighted",
    "eta_section_count",
    "eta_volume",
    "section_factors",
    "section_traces",
]

#: Particle kinds that are concrete (each stands for dx^3 of the mix): everything but walls.
CONCRETE_KINDS = (FLUID, FIBRE_END, AGGREGATE)


@dataclass(frozen=True)
class Section:
    """The plane through ``point_m`` with unit normal ``normal`` (normalised here), and
    its in-plane axes ``u``, ``v`` ((u, v, n) right-handed, see ``in_plane_axes``)."""

    normal: np.ndarray
    point_m: np.ndarray

    def __init__(self, normal, point_m):
        object.__setattr__(self, "normal", unit(normal, "normal"))
        object.__setattr__(self, "point_m", point3(point_m))

    @property
    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        return in_plane_axes(self.normal)

    def signed_distance_m(self, x) -> np.ndarray:
        """(x - c) . n for points x (..., 3)."""
        return (np.asarray(x, dtype=float) - self.point_m) @ self.normal

    def plane_coordinates_m(self, x) -> np.ndarray:
        """In-plane coordinates ((x - c) . u, (x - c) . v) of points x (..., 3) -> (..., 2)."""
        u, v = self.axes
        d = np.asarray(x, dtype=float) - self.point_m
        return np.stack([d @ u, d @ v], axis=-1)


def crossing_weight_cap(length_m: float, diameter_m: float) -> float:
    """w_max = sqrt(1 + (L/d_f)^2): the largest major/minor ratio of a fibre's trace."""
    return float(np.hypot(1.0, length_m / diameter_m))


@dataclass(frozen=True)
class Traces:
    """The traces of the fibres that cross a section (one row per crossing fibre).

    Attributes
    ----------
    fibre : (k,) int array
        Index of the fibre in the input arrays.
    centre_m : (k, 3) array
        Intersection point of the fibre axis with the plane.
    uv_m : (k, 2) array
        The same in the plane's (u, v) coordinates about the section point.
    cos_theta_n : (k,) array
        |p . n| (the exact value, not the capped minor/major).
    major_m, minor_m : (k,) arrays
        Ellipse axes (full lengths): minor = d_f, major capped at sqrt(L^2 + d_f^2).
    in_plane_deg : (k,) array
        Angle of the major axis from u towards v in [0, 180) (the projection of p).
    length_m, diameter_m : float
    """

    fibre: np.ndarray
    centre_m: np.ndarray
    uv_m: np.ndarray
    cos_theta_n: np.ndarray
    major_m: np.ndarray
    minor_m: np.ndarray
    in_plane_deg: np.ndarray
    length_m: float
    diameter_m: float

    def __len__(self) -> int:
        return len(self.fibre)

    @property
    def theta_n_deg(self) -> np.ndarray:
        return np.degrees(np.arccos(np.clip(self.cos_theta_n, 0.0, 1.0)))

    @property
    def weight(self) -> np.ndarray:
        """major / minor = min(1/|cos theta_n|, w_max): the capped crossing weight."""
        return self.major_m / self.minor_m

    def select(self, mask) -> "Traces":
        mask = np.asarray(mask)
        return Traces(self.fibre[mask], self.centre_m[mask], self.uv_m[mask], self.cos_theta_n[mask],
                      self.major_m[mask], self.minor_m[mask], self.in_plane_deg[mask],
                      self.length_m, self.diameter_m)


def section_traces(a, b, section: Section, length_m: float, diameter_m: float) -> Traces:
    """The traces on ``section`` of the fibres with ends ``a``, ``b`` (n, 3), in fibre order."""
    if not (length_m > 0 and diameter_m > 0):
        raise ValueError("fibre length and diameter must be > 0")
    a = np.atleast_2d(np.asarray(a, dtype=float))
    b = np.atleast_2d(np.asarray(b, dtype=float))
    sa, sb = section.signed_distance_m(a), section.signed_distance_m(b)
    crosses = (sa < 0.0) != (sb < 0.0)
    idx = np.flatnonzero(crosses)
    a, b, sa, sb = a[idx], b[idx], sa[idx], sb[idx]
    t = sa / (sa - sb)  # sa and sb differ in sign here, so sa - sb != 0
    x = a + t[:, None] * (b - a)
    p = axis_directions(a, b)
    cos_n = np.abs(p @ section.normal)
    u, v = section.axes
    # cos_n = 0 is impossible for a crossing fibre; the division is capped at once anyway.
    with np.errstate(divide="ignore"):
        major = np.minimum(diameter_m / cos_n, np.hypot(length_m, diameter_m))
    in_plane = np.mod(np.degrees(np.arctan2(p @ v, p @ u)), 180.0)
    return Traces(idx, x, section.plane_coordinates_m(x), cos_n, major,
                  np.full(len(idx), float(diameter_m)), in_plane, float(length_m), float(diameter_m))


def eta_volume(p, normal) -> float:
    """<|p . n|> over all fibres (the volume orientation factor eta_n); NaN if none."""
    p = np.atleast_2d(np.asarray(p, dtype=float))
    return float(np.mean(np.abs(p @ unit(normal, "normal")))) if len(p) else float("nan")


def eta_section_count(n_crossings: float, diameter_m: float, volume_fraction: float,
                      area_m2: float) -> float:
    """N_f A_f / (V_f A), A_f = pi d_f^2 / 4 (Soroushian & Lee 1990); NaN when V_f or A is 0.

    ``n_crossings`` may be a weighted (edge-corrected) count.
    """
    if not (volume_fraction > 0 and area_m2 > 0):
        return float("nan")
    return float(n_crossings * np.pi * diameter_m ** 2 / 4.0 / (volume_fraction * area_m2))


def eta_crossing_mean(cos_theta_n, sample_weight=None) -> float:
    """Mean |cos theta_n| over crossing fibres (biased: 2/3 isotropic); NaN if none.

    ``sample_weight`` (optional) weights each crossing, e.g. an edge correction of an image.
    """
    c = np.asarray(cos_theta_n, dtype=float)
    if c.size == 0:
        return float("nan")
    return float(np.average(c, weights=sample_weight))


def eta_crossing_weighted(weight, sample_weight=None) -> float:
    """N / sum(w) with w = min(1/|cos theta_n|, w_max) = major/minor of each trace.

    Estimates eta_volume from the crossings (the 1/|cos| weight undoes the crossing
    bias; see the module notes for the cap). ``sample_weight`` as in
    :func:`eta_crossing_mean`. NaN if there is no crossing.
    """
    w = np.asarray(weight, dtype=float)
    if w.size == 0:
        return float("nan")
    s = np.ones_like(w) if sample_weight is None else np.asarray(sample_weight, dtype=float)
    return float(np.sum(s) / np.sum(s * w))


def concrete_section_area(x, kind, section: Section, spacing_m: float,
                          kinds=CONCRETE_KINDS) -> tuple[float, int]:
    """Concrete area of a section estimated from the particles: count x dx^2.

    Each particle stands for a cube dx^3 of the mix, so the particles of the given
    ``kinds`` within a slab of thickness dx about the plane, -dx/2 <= (x - c).n < dx/2,
    cover count x dx^3 / dx of its area. The error is of the order of the perimeter
    times dx (the particles along the free surface and the walls).

    Returns
    -------
    area_m2, count
    """
    s = section.signed_distance_m(x)
    sel = np.isin(np.asarray(kind), kinds) & (s >= -0.5 * spacing_m) & (s < 0.5 * spacing_m)
    count = int(np.sum(sel))
    return count * spacing_m ** 2, count


def _finite(x: float):
    return float(x) if np.isfinite(x) else None


def section_factors(a, b, section: Section, length_m: float, diameter_m: float,
                    volume_fraction: float | None, area_m2: float | None) -> tuple[dict, Traces]:
    """All the orientation factors of one section, by name, and its traces.

    The dict holds ``fibres``, ``crossing_fibres``, ``eta_volume``, ``eta_section_count``
    (None without a volume fraction or an area), ``eta_crossing_mean``,
    ``eta_crossing_weighted`` (None without crossings), ``crossing_weight_cap``,
    ``section_area_m2``, ``normal`` and ``point_m``.
    """
    traces = section_traces(a, b, section, length_m, diameter_m)
    p = axis_directions(a, b)
    count = (eta_section_count(len(traces), diameter_m, volume_fraction, area_m2)
             if volume_fraction is not None and area_m2 is not None else float("nan"))
    return {
        "fibres": int(len(p)),
        "crossing_fibres": int(len(traces)),
        "eta_volume": _finite(eta_volume(p, section.normal)),
        "eta_section_count": _finite(count),
        "eta_crossing_mean": _finite(eta_crossing_mean(traces.cos_theta_n)),
        "eta_crossing_weighted": _finite(eta_crossing_weighted(traces.weight)),
        "crossing_weight_cap": crossing_weight_cap(length_m, diameter_m),
        "section_area_m2": _finite(area_m2) if area_m2 is not None else None,
        "normal": section.normal.tolist(),
        "point_m": section.point_m.tolist(),
    }, traces
