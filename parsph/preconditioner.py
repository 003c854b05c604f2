r"""Preconditioners for the CG solves of the step (the systems of
:func:`parsph.operators.masked_matvec`).

``jacobi``: :math:`M^{-1} = D^{-1}`.

``two-level``: the additive coarse-grid correction
:math:`M^{-1} = D^{-1} + Z E^{-1} Z^T`, :math:`E = Z^T A Z` (the "AD" preconditioner of
Tang, Nabben, Vuik & Erlangga 2009, J. Sci. Comput. 39:340; Nicolaides 1987 for the
piecewise-constant coarse space). Z is the indicator of aggregates: the unknowns in one
cell of a grid of edge ``COARSE_CELL_DX`` spacings. Jacobi damps the error that varies
from particle to particle; the coarse solve removes the error that is smooth over many
cells, which Jacobi-CG needs about one iteration per particle across the domain to
remove. Both terms are SPD / PSD, so M is SPD and plain CG applies. The grid is fixed in
space (not in the slabs) and E is summed over all ranks and factored on every rank, so
the preconditioner, and the CG iteration count, do not depend on the rank count.

Costs: setting up assembles E in one pass over the matrix, as a stencil over the cells
around each aggregate, sums it over the ranks (nc x 27 numbers when the cells are at
least a kernel support wide) and factors it (sparse LU, which for an SPD matrix in a
symmetric order is a Cholesky); each application adds one sum of nc (x k) numbers over
the ranks and two sparse triangular solves, both small against the matvec.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
from numba import njit

#: the preconditioners a solve can use (``solver.preconditioner``)
PRECONDITIONERS = ("two-level", "jacobi")
#: edge of an aggregate of the coarse space, in particle spacings: on the slump (23,656
#: mix particles, the first 3 steps) the pressure CG takes 267 iterations per step with
#: Jacobi, 72 with cells of 2 dx, 77 of 2.6, 85 of 3, 110 of 4.5; below the kernel
#: support (2.6 dx) the stencil of E grows from 27 to 125 cells and its setup costs more
#: than the iterations it saves
COARSE_CELL_DX = 3.0
#: most coarse unknowns: beyond, the cells grow (the stencil of E is summed over the
#: ranks and E factored on each)
COARSE_MAX = 20000


@njit(cache=True)
def coarse_stencil(offsets, indices, weights, diag, agg, cell_ijk, reach):
    r"""E = Z^T A Z for A of :mod:`parsph.csr` (the aggregate ``agg`` is -1 on the known
    rows and columns), as a stencil: ``out[I, s]`` is E_IJ for the aggregate J at the
    cell offset s (in [-reach, reach]^3, ordered like a C array) from I. E_IJ sums, over
    the owned unknown rows i in I and their unknown neighbours j in J, A_ij
    (A_ii = diag_i, A_ij = -a_ij): an owned-owned coupling of the upper half counts for
    both rows, a coupling to a ghost for the owned row (the ghost's row is summed by its
    owner), so the ranks' sums add up to the whole. A coupling across a periodic face
    (J beyond the stencil) is left out of E: E keeps its symmetry and its diagonal
    dominance, so it stays SPD."""
    width = 2 * reach + 1
    out = np.zeros((cell_ijk.shape[0], width ** 3))
    centre = (reach * width + reach) * width + reach
    last = width - 1
    n = len(offsets) - 1
    for i in range(n):
        a = agg[i]
        if a < 0:
            continue
        out[a, centre] += diag[i]
        for k in range(offsets[i], offsets[i + 1]):
            j = indices[k]
            b = agg[j]
            if b < 0:
                continue
            d0 = cell_ijk[b, 0] - cell_ijk[a, 0] + reach
            d1 = cell_ijk[b, 1] - cell_ijk[a, 1] + reach
            d2 = cell_ijk[b, 2] - cell_ijk[a, 2] + reach
            if d0 < 0 or d0 > last or d1 < 0 or d1 > last or d2 < 0 or d2 > last:
                continue
            out[a, (d0 * width + d1) * width + d2] -= weights[k]
            if j < n:
                out[b, ((last - d0) * width + last - d1) * width + last - d2] -= weights[k]
    return out


@njit(cache=True)
def restrict_and_dots(agg, dinv, r, nc):
    """[r.r, r.D^{-1}r, (Z^T r) flattened]: the owned rank's share of what one
    application of the preconditioner sums over the ranks."""
    k = r.shape[1]
    out = np.zeros(2 + nc * k)
    for i in range(r.shape[0]):
        a = agg[i]
        for c in range(k):
            v = r[i, c]
            out[0] += v * v
            out[1] += dinv[i] * v * v
            if a >= 0:
                out[2 + a * k + c] += v
    return out


@njit(cache=True)
def jacobi_plus_prolong(dinv, r, agg, y):
    """D^{-1} r + Z y."""
    out = np.empty_like(r)
    for i in range(r.shape[0]):
        a = agg[i]
        for c in range(r.shape[1]):
            out[i, c] = dinv[i] * r[i, c]
            if a >= 0:
                out[i, c] += y[a, c]
    return out


def aggregates(x, unknown, dist, dx, cell_dx=COARSE_CELL_DX, most=COARSE_MAX):
    """The aggregates: ``(agg, cell_ijk, number, shape, cell)``, the aggregate of every
    owned particle (-1 for a known row), the grid cell of every aggregate, the aggregate
    of every grid cell (-1: empty), the grid's shape and its edge. The aggregates are the
    occupied cells of a grid of edge ``cell_dx * dx`` over the global bounding box of the
    unknowns, numbered in grid order (the same on every rank count); the cells grow by
    1.25 until at most ``most`` are occupied."""
    pts = x[unknown]
    lo = np.array([dist.min(pts[:, a], empty=np.inf) for a in range(3)])
    hi = np.array([dist.max(pts[:, a], empty=-np.inf) for a in range(3)])
    agg = np.full(len(x), -1, dtype=np.int64)
    if not np.all(hi >= lo):
        return agg, np.zeros((0, 3), np.int64), np.zeros(0, np.int64), (0, 0, 0), 0.0
    cell = cell_dx * dx
    while True:
        shape = np.maximum(np.floor((hi - lo) / cell).astype(np.int64) + 1, 1)
        ijk = np.minimum(np.floor((pts - lo) / cell).astype(np.int64), shape - 1)
        flat = (ijk[:, 0] * shape[1] + ijk[:, 1]) * shape[2] + ijk[:, 2]
        occupied = dist.sum(np.bincount(flat, minlength=int(np.prod(shape))).astype(np.float64)) > 0
        if int(occupied.sum()) <= most:
            break
        cell *= 1.25
    number = np.where(occupied, np.cumsum(occupied) - 1, -1)
    agg[unknown] = number[flat]
    cell_ijk = np.stack(np.unravel_index(np.flatnonzero(occupied), tuple(shape)), axis=1).astype(np.int64)
    return agg, cell_ijk, number, tuple(int(s) for s in shape), cell


def coarse_operator(stencil, cell_ijk, number, shape, reach):
    """E as a scipy CSC matrix from its stencil (:func:`coarse_stencil`)."""
    width = 2 * reach + 1
    off = np.stack(np.unravel_index(np.arange(width ** 3), (width,) * 3), axis=1) - reach
    rows, slots = np.nonzero(stencil)
    to = cell_ijk[rows] + off[slots]
    cols = number[np.ravel_multi_index(to.T, shape)]
    nc = len(cell_ijk)
    return scipy.sparse.csc_matrix((stencil[rows, slots], (rows, cols)), shape=(nc, nc))


def preconditioner(kind, dist, system, diag, unknown_a, x, dx, reach_m, k=None):
    """The inverse preconditioner for :func:`decomposition.cg.cg` of the system
    ``(offsets, indices, weights)`` of :func:`parsph.csr.compact` with the diagonal
    ``diag`` and the unknowns ``unknown_a`` (owned + ghosts): an array (Jacobi) or a
    callable on owned vectors (``two-level``, module docstring). ``x`` are
    the owned positions, ``reach_m`` the longest coupling (the kernel support), ``k`` the
    trailing size of the unknown vectors (None: 1-D). Not for a singular system (a
    closed domain, whose pressure is fixed only up to a constant): E is singular too."""
    dinv = 1.0 / diag
    jacobi = dinv if k is None else dinv[:, None]
    if kind == "jacobi":
        return jacobi
    if kind != "two-level":
        raise ValueError(f"unknown preconditioner {kind!r} (known: {', '.join(PRECONDITIONERS)})")
    n = len(diag)
    unknown = unknown_a[:n]
    agg, cell_ijk, number, shape, cell = aggregates(x, unknown, dist, dx)
    nc = len(cell_ijk)
    if nc == 0:
        return jacobi
    agg_a = np.concatenate([agg, dist.refresh(agg)]) if dist.halo is not None else agg
    # a neighbour within reach_m lies at most this many cells away along each axis
    reach = int(np.ceil(reach_m / cell * (1 + 1e-9)))
    stencil = coarse_stencil(*system, diag, agg_a, cell_ijk, reach)
    e = coarse_operator(dist.sum(stencil.ravel()).reshape(stencil.shape), cell_ijk, number, shape, reach)
    # E is SPD: no pivoting, a symmetric fill-reducing order
    lu = scipy.sparse.linalg.splu(e, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                  options={"SymmetricMode": True})
    return TwoLevel(dist, dinv, agg, nc, lu)


class TwoLevel:
    """M^{-1} r = D^{-1} r + Z E^{-1} Z^T r (module docstring), with E factored."""

    def __init__(self, dist, dinv, agg, nc, lu):
        self.dist, self.dinv, self.agg, self.nc, self.lu = dist, dinv, agg, nc, lu

    def fused(self, r):
        """(M^{-1} r, r.r, r.M^{-1}r) with one sum over the ranks, which carries Z^T r
        and the two products' shares: r.M^{-1}r = r.D^{-1}r + (Z^T r).E^{-1}(Z^T r)."""
        r2 = r[:, None] if r.ndim == 1 else r
        g = self.dist.sum(restrict_and_dots(self.agg, self.dinv, r2, self.nc))
        rc = g[2:].reshape(self.nc, r2.shape[1])
        y = self.lu.solve(rc).reshape(rc.shape)
        z = jacobi_plus_prolong(self.dinv, r2, self.agg, y).reshape(r.shape)
        return z, float(g[0]), float(g[1] + np.vdot(rc, y))

    def __call__(self, r):
        return self.fused(r)[0]
