r"""The 3D orientation distribution of a set of fibres: angles, PDF, orientation tensor.

A fibre with ends A and B has the unit axis p = (x_B - x_A) / |x_B - x_A| (DESIGN §3). A
fibre has no head or tail, so p and -p are the same orientation: every function here is
even in p.

Angles about a reference direction e (a fixed axis, or the horizontal radial direction at
the fibre's midpoint for the slump test, see :func:`reference_frames`) are

    theta = arccos |p . e|                     in [0, pi/2]  (p folded onto the e side)
    phi   = atan2(p . w, p . u)                in [0, 2 pi)

with the in-plane axes (u, w) of :func:`reference_frames`: (u, w, e) is a right-handed
orthonormal triad. The PDF psi(theta, phi) is a density on the hemisphere p . e >= 0 with
respect to solid angle,

    int_0^{2 pi} int_0^{pi/2} psi(theta, phi) sin(theta) dtheta dphi = 1,

so that an isotropic set has the flat psi = 1 / (2 pi); a histogram of raw angles is not
a PDF (its theta marginal of an isotropic set is sin(theta), not flat).

The second-order orientation tensor is a2 = <p (x) p> (Advani & Tucker 1987): symmetric,
trace 1, I/3 for an isotropic set, e (x) e for fibres all along e. Its eigenvalues
(descending) say how aligned the set is, its first eigenvector is the principal direction.

References
----------
S. G. Advani, C. L. Tucker III, The use of tensors to describe and predict fiber
orientation in short fiber composites, J. Rheol. 31 (1987) 751-784.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "OrientationPDF",
    "RingStats",
    "angles",
    "axis_directions",
    "in_plane_axes",
    "isotropy_chi_square",
    "orientation_pdf",
    "orientation_tensor",
    "point3",
    "principal",
    "reference_frames",
    "ring_stats",
    "theta_marginal",
    "unit",
]

#: Below this horizontal distance (m) from the centre's vertical axis the radial
#: direction is undefined; such a fibre gets the fixed axis u of the vertical instead.
_RADIAL_EPS_M = 1e-12


def unit(v, name: str = "vector") -> np.ndarray:
    """``v`` as a float unit vector (3,); ValueError when it is not a finite non-zero 3-vector."""
    v = np.asarray(v, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be three finite numbers, got {v.tolist()}")
    norm = np.linalg.norm(v)
    if norm == 0.0:
        raise ValueError(f"{name} must not be zero")
    return v / norm


def axis_directions(a, b) -> np.ndarray:
    """The unit axes p = (b - a) / |b - a| of fibres with ends ``a`` and ``b`` (n, 3).

    Raises ValueError for a fibre of zero length (its direction is undefined).
    """
    d = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    length = np.linalg.norm(d, axis=-1)
    if np.any(length == 0.0):
        raise ValueError(f"{int(np.sum(length == 0.0))} fibre(s) have both ends at the same point")
    return d / length[..., None]


def in_plane_axes(n) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal axes (u, v) of the plane normal to ``n``, with (u, v, n) right-handed.

    u is the projection on the plane of the coordinate axis that follows the largest
    component of n cyclically (x -> y -> z -> x), v = n x u. So n = z gives (u, v) = (x, y),
    n = x gives (y, z), n = y gives (z, x): for a section normal to a coordinate axis the
    in-plane axes are the other two in cyclic order, as a user would draw them.
    """
    n = unit(n, "normal")
    k = int(np.argmax(np.abs(n)))
    h = np.zeros(3)
    h[(k + 1) % 3] = 1.0
    # |n_{k+1}| <= |n_k| makes |h . n| <= 1/sqrt(2): the projection is never short.
    u = h - (h @ n) * n
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def reference_frames(midpoints, reference, centre=None, vertical=(0.0, 0.0, 1.0)):
    """The reference direction e and the in-plane axes (u, w) at each fibre, each (n, 3).

    Parameters
    ----------
    midpoints : (n, 3) array
        Fibre midpoints (m); used by the radial reference only.
    reference : {"radial"} or 3-vector
        A fixed axis e (any length; u, w from :func:`in_plane_axes`, w = e x u), or
        ``"radial"``: e = the horizontal radial direction from the vertical axis through
        ``centre`` to the fibre's midpoint (the principal flow direction of a slump test),
        u = the counter-clockwise tangential direction vertical x e, w = the vertical, so
        (e, u, w) = (r, t, z) of cylindrical coordinates and phi = 0 is tangential,
        phi = 90 deg vertical.
    centre : 3-vector, optional
        A point on the vertical axis of the radial reference (m); required for radial.
    vertical : 3-vector
        The up direction (default +z, the direction against gravity in every case).

    Returns
    -------
    e, u, w : (n, 3) arrays of unit vectors
    """
    mid = np.atleast_2d(np.asarray(midpoints, dtype=float))
    n = len(mid)
    if isinstance(reference, str):
        if reference != "radial":
            raise ValueError(f"reference must be 'radial' or a 3-vector, got {reference!r}")
        if centre is None:
            raise ValueError("the radial reference needs a centre")
        z = unit(vertical, "vertical")
        r = mid - point3(centre)
        r -= (r @ z)[:, None] * z  # horizontal part only
        rho = np.linalg.norm(r, axis=1)
        # On the axis itself the radial direction is undefined: any horizontal axis will
        # do, the fixed one of in_plane_axes(vertical) keeps the result deterministic.
        e = np.where(rho[:, None] > _RADIAL_EPS_M, r / np.maximum(rho, _RADIAL_EPS_M)[:, None],
                     in_plane_axes(z)[0])
        zz = np.broadcast_to(z, e.shape)
        return e, np.cross(zz, e), zz.copy()
    e = unit(reference, "reference")
    u, v = in_plane_axes(e)
    return (np.broadcast_to(e, (n, 3)).copy(), np.broadcast_to(u, (n, 3)).copy(),
            np.broadcast_to(v, (n, 3)).copy())


def point3(x) -> np.ndarray:
    """``x`` as a finite float 3-vector (a point: no normalisation)."""
    x = np.asarray(x, dtype=float)
    if x.shape != (3,) or not np.all(np.isfinite(x)):
        raise ValueError(f"a point must be three finite numbers, got {x.tolist()}")
    return x


def angles(p, e, u, w) -> tuple[np.ndarray, np.ndarray]:
    """Polar angle theta in [0, pi/2] and azimuth phi in [0, 2 pi) of unsigned axes ``p``.

    Each p is first folded onto the side of its e (p -> -p when p . e < 0), since a
    fibre's axis has no sign; then theta = arccos(p . e), phi = atan2(p . w, p . u).
    ``e, u, w`` are (3,) or (n, 3) (see :func:`reference_frames`).
    """
    p = np.atleast_2d(np.asarray(p, dtype=float))
    e, u, w = (np.broadcast_to(np.asarray(a, dtype=float), p.shape) for a in (e, u, w))
    pe = np.einsum("ij,ij->i", p, e)
    s = np.where(pe < 0.0, -1.0, 1.0)
    theta = np.arccos(np.clip(np.abs(pe), 0.0, 1.0))
    phi = np.arctan2(s * np.einsum("ij,ij->i", p, w), s * np.einsum("ij,ij->i", p, u))
    return theta, np.mod(phi, 2.0 * np.pi)


@dataclass(frozen=True)
class OrientationPDF:
    """psi(theta, phi) on a grid of bins (see :func:`orientation_pdf`).

    Attributes
    ----------
    psi : (n_theta, n_phi) array
        Mean density per unit solid angle in each bin (1/sr); 1/(2 pi) isotropic.
    counts : (n_theta, n_phi) int array
        Fibres per bin.
    solid_angle_sr : (n_theta, n_phi) array
        Exact solid angle of each bin, (cos theta_i - cos theta_{i+1}) dphi.
    theta_edges, phi_edges : arrays (rad)
    """

    psi: np.ndarray
    counts: np.ndarray
    solid_angle_sr: np.ndarray
    theta_edges: np.ndarray
    phi_edges: np.ndarray


def _bin_edges(n_theta: int, n_phi: int, equal_solid_angle: bool = False):
    if n_theta < 1 or n_phi < 1:
        raise ValueError("need at least one bin in theta and in phi")
    te = (np.arccos(np.linspace(1.0, 0.0, n_theta + 1)) if equal_solid_angle
          else np.linspace(0.0, np.pi / 2, n_theta + 1))
    te[0], te[-1] = 0.0, np.pi / 2
    return te, np.linspace(0.0, 2 * np.pi, n_phi + 1)


def orientation_pdf(theta, phi, n_theta: int = 9, n_phi: int = 18,
                    equal_solid_angle: bool = False) -> OrientationPDF:
    r"""Histogram estimate of psi(theta, phi) with the sin(theta) Jacobian.

    Notes
    -----
    psi_ij = N_ij / (N Omega_ij), with Omega_ij = (cos theta_i - cos theta_{i+1})
    (phi_{j+1} - phi_j) the exact solid angle of bin ij, so that
    sum_ij psi_ij Omega_ij = 1 = int psi sin(theta) dtheta dphi exactly, and an isotropic
    set has E[psi_ij] = 1/(2 pi) in every bin whatever the bin sizes.

    Bins are equal in theta, or with ``equal_solid_angle`` equal in cos(theta) (so that
    every bin spans the same solid angle).
    """
    te, pe = _bin_edges(n_theta, n_phi, equal_solid_angle)
    theta = np.asarray(theta, dtype=float)
    counts, _, _ = np.histogram2d(theta, np.asarray(phi, dtype=float), bins=(te, pe))
    omega = np.outer(np.cos(te[:-1]) - np.cos(te[1:]), np.diff(pe))
    n = max(len(theta), 1)
    return OrientationPDF(counts / (n * omega), counts.astype(np.int64), omega, te, pe)


def theta_marginal(theta, n_theta: int = 18) -> tuple[np.ndarray, np.ndarray]:
    """Density of theta on [0, pi/2] (1/rad, integrating to 1) and the bin edges.

    The isotropic reference is sin(theta): the marginal of a flat psi over the hemisphere.
    """
    te = np.linspace(0.0, np.pi / 2, n_theta + 1)
    density, _ = np.histogram(np.asarray(theta, dtype=float), bins=te, density=True)
    return density, te


def isotropy_chi_square(theta, phi, n_theta: int = 6, n_phi: int = 12,
                        equal_solid_angle: bool = False) -> tuple[float, int, float]:
    r"""Pearson's chi-square test of "psi is flat" (the set is isotropic).

    The expected count of bin ij under isotropy is N Omega_ij / (2 pi) (its share of the
    hemisphere's solid angle), not N / (number of bins), unless the bins are of equal
    solid angle (``equal_solid_angle``, as in :func:`orientation_pdf`).

    Returns
    -------
    chi2 : float
        sum (N_ij - E_ij)^2 / E_ij.
    dof : int
        Degrees of freedom, bins - 1 (nothing is fitted).
    p_value : float
        P(chi2_dof >= chi2): small means not isotropic.

    Raises
    ------
    ValueError
        When a bin expects fewer than 5 fibres (the chi-square law would not hold).
    """
    from scipy.special import chdtrc   # scipy.stats.chi2.sf, without importing scipy.stats

    pdf = orientation_pdf(theta, phi, n_theta, n_phi, equal_solid_angle)
    n = int(pdf.counts.sum())
    expected = n * pdf.solid_angle_sr / (2.0 * np.pi)
    if expected.min() < 5.0:
        raise ValueError(f"a bin expects {expected.min():.2f} < 5 fibres: use fewer bins or more fibres")
    chi2 = float(np.sum((pdf.counts - expected) ** 2 / expected))
    dof = pdf.counts.size - 1
    return chi2, dof, float(chdtrc(dof, chi2))


def orientation_tensor(p) -> np.ndarray:
    """a2 = <p (x) p> over the fibres (3, 3); I/3 isotropic, e (x) e all along e.

    Even in p, so the sign of each axis does not matter. NaN for an empty set.
    """
    p = np.atleast_2d(np.asarray(p, dtype=float))
    if len(p) == 0:
        return np.full((3, 3), np.nan)
    return np.einsum("ni,nj->ij", p, p) / len(p)


def principal(a2) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues of a2 in descending order and the principal direction.

    The direction is the first eigenvector, signed so that its largest component is
    positive (an axis has no sign; this makes the output reproducible).
    """
    a2 = np.asarray(a2, dtype=float)
    if not np.all(np.isfinite(a2)):
        return np.full(3, np.nan), np.full(3, np.nan)
    vals, vecs = np.linalg.eigh(0.5 * (a2 + a2.T))
    vals, v = vals[::-1], vecs[:, -1]
    if v[np.argmax(np.abs(v))] < 0:
        v = -v
    return vals, v


@dataclass(frozen=True)
class RingStats:
    """Orientation of the fibres whose midpoints lie in one radial ring (see :func:`ring_stats`).

    ``a2_local``, its eigenvalues and principal direction are in the local cylindrical
    frame (radial, tangential, vertical) of each fibre; ``eta_radial`` = <|p . e_r|>.
    """

    r_inner_m: float
    r_outer_m: float
    count: int
    a2_local: np.ndarray
    eigenvalues: np.ndarray
    principal_direction_local: np.ndarray
    eta_radial: float

    def to_dict(self) -> dict:
        def clean(a):
            return [None if not np.isfinite(x) else float(x) for x in np.ravel(a)]
        return {"r_inner_m": self.r_inner_m, "r_outer_m": self.r_outer_m, "count": self.count,
                "a2_local_rtz": np.reshape(clean(self.a2_local), (3, 3)).tolist(),
                "eigenvalues": clean(self.eigenvalues),
                "principal_direction_rtz": clean(self.principal_direction_local),
                "eta_radial": None if not np.isfinite(self.eta_radial) else self.eta_radial}


def ring_stats(p, midpoints, centre, edges_m: Sequence[float], vertical=(0.0, 0.0, 1.0)) -> list[RingStats]:
    """Orientation per radial ring about the vertical axis through ``centre``.

    A fibre belongs to ring k when the horizontal distance of its midpoint from the axis
    is in [edges_m[k], edges_m[k+1]). Its axis is expressed in its own cylindrical frame
    (e_r, e_t, e_z) of :func:`reference_frames` before averaging: in a global frame the
    radial fibres of a ring would average to an in-plane isotropic tensor, whatever their
    alignment with the flow. So a ring of purely radial fibres has a2_local = diag(1, 0, 0).

    Returns one :class:`RingStats` per ring (NaN tensors and factors for an empty ring).
    """
    edges = np.asarray(edges_m, dtype=float)
    if edges.ndim != 1 or len(edges) < 2 or np.any(np.diff(edges) <= 0) or edges[0] < 0:
        raise ValueError("ring edges must be at least two increasing radii >= 0 (m)")
    p = np.atleast_2d(np.asarray(p, dtype=float))
    mid = np.atleast_2d(np.asarray(midpoints, dtype=float))
    e_r, e_t, e_z = reference_frames(mid, "radial", centre, vertical)
    local = np.stack([np.einsum("ij,ij->i", p, a) for a in (e_r, e_t, e_z)], axis=1)
    z = unit(vertical, "vertical")
    rel = mid - point3(centre)
    rho = np.linalg.norm(rel - (rel @ z)[:, None] * z, axis=1)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (rho >= lo) & (rho < hi)
        a2 = orientation_tensor(local[sel])
        vals, vec = principal(a2)
        eta = float(np.mean(np.abs(local[sel, 0]))) if sel.any() else float("nan")
        out.append(RingStats(float(lo), float(hi), int(sel.sum()), a2, vals, vec, eta))
    return out
