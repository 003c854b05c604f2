r"""Preconditioners for the CG solves of the step (the systems of :mod:`parsph.csr`).

``jacobi``: :math:`M^{-1} = D^{-1}`.

``two-level``: Jacobi with a coarse space, the deflation preconditioner "A-DEF2" of
Tang, Nabben, Vuik & Erlangga (2009, J. Sci. Comput. 39:340),
:math:`M^{-1} = (I - Q A) D^{-1} + Q`, :math:`Q = Z E^{-1} Z^T`, :math:`E = Z^T A Z`, with
the piecewise-constant coarse space of Nicolaides (1987): Z is the indicator of
aggregates, the unknowns in one cell of a grid of edge ``COARSE_CELL_DX`` spacings.
Jacobi damps the error that varies from particle to particle; the coarse solve removes
the error that is smooth over many cells, which Jacobi-CG needs about one iteration per
particle across the domain to remove. The CG start is corrected to
:math:`x_0 + Q r_0` (so that :math:`Z^T r_0 = 0`), with which A-DEF2 gives the iterates of
the symmetric balancing preconditioner (BNN) at the cost of one coarse solve per
iteration. Where a coupling runs across a periodic face (beyond the stencil of cells
the coarse matrix is stored on, below) it is left out of E and the additive form
:math:`M^{-1} = D^{-1} + Q` ("AD", SPD whatever E) is used instead. The grid is fixed in
space (not in the slabs) and E is summed over all ranks and factored on every rank, so
the preconditioner, and the CG iteration count, do not depend on the rank count.

Measured on the slump (23,656 mix particles, a pressure system of step 5 solved to
1e-8): Jacobi 163 iterations, AD 38, A-DEF2 24; the viscous system 54, 22, 14.

Costs: setting up builds AZ (the rows of A summed over each aggregate, about 8 per row)
in one pass over the upper half of the matrix, sums E = Z^T A Z over the ranks as a
stencil over the cells around each aggregate (nc x 27 numbers when the cells are at
least a kernel support wide) and factors it (:class:`CoarseFactor`, a supernodal
sparse Cholesky), and keeps (D^{-1} AZ)^T besides AZ. Each application makes one sum over the ranks (of
Z^T r, (AZ)^T D^{-1} r and the two inner products CG needs, so it costs no
reduction of its own), one pass over (D^{-1} AZ)^T and two sparse triangular solves,
about half a matvec in all. Every rank makes the factorisation and the triangular solves
whole; with SuperLU's LU they were about a tenth of a late slump step on two ranks, and
CHOLMOD's Cholesky (:class:`CoarseFactor`) takes about a third less (12.2 s against 18.8
s for the factorisations and solves of Mix 1's first 2.5 s on one rank). Splitting them
over the ranks (a Schur complement on the aggregates two ranks share) does not pay at
this size: those are a quarter of E on two ranks (docs/performance-log.md).
"""
from __future__ import annotations

import numpy as np
from cvxopt import cholmod as _cholmod
from cvxopt import matrix as _cvx_matrix
from cvxopt import spmatrix as _cvx_spmatrix
from numba import njit
from .compiled import use_compiled

#: the preconditioners a solve can use (``solver.preconditioner``)
PRECONDITIONERS = ("two-level", "jacobi")
#: edge of an aggregate of the coarse space, in particle spacings: on the slump (23,656
#: mix particles, the first 3 steps) the pressure CG takes 267 iterations per step with
#: Jacobi, 72 with cells of 2 dx, 77 of 2.6, 85 of 3, 110 of 4.5; below the kernel
#: support (2.6 dx) the stencil of E grows from 27 to 125 cells and its setup costs more
#: than the iterations it saves
COARSE_CELL_DX = 3.0
#: most coarse unknowns: beyond, the cells grow by CELL_GROWTH. The factorisation of E
#: costs about nc^2 (SuperLU's LU: 10 ms at nc = 1581, 108 ms at 4848, 350 ms at 6500,
#: one core; CHOLMOD's Cholesky about half of it at nc ~ 1,500) and is made once per
#: solve; a coarser space costs iterations instead (24 per pressure solve with cells of
#: 3 dx, 31 with 4 dx, 38 with 5 dx on the slump)
COARSE_MAX = 3000
CELL_GROWTH = 1.1


#: bits per axis of a packed cell key (:func:`cell_keys`)
_KEY_BITS = 21
_KEY_MASK = (1 << _KEY_BITS) - 1


def cell_keys(agg, cell_ijk):
    """The grid cell of every row's aggregate packed into one integer,
    (i << 42) | (j << 21) | k, -1 for a row outside the coarse space: one lookup per
    pair in :func:`coarse_rows` instead of two."""
    if cell_ijk.size and cell_ijk.max() > _KEY_MASK:
        raise ValueError(f"a coarse grid of {cell_ijk.max() + 1} cells along an axis is beyond "
                         f"the packed keys")
    ijk = cell_ijk[np.maximum(agg, 0)]
    key = (ijk[:, 0] << 2 * _KEY_BITS) | (ijk[:, 1] << _KEY_BITS) | ijk[:, 2]
    return np.where(agg >= 0, key, -1)


@njit(cache=True)
def coarse_rows(offsets, columns, values, diag, agg, key, neighbour, reach):
    r"""AZ as a CSR over the coarse unknowns and E = Z^T A Z as a stencil, for A given
    as the compact upper half of :func:`parsph.csr.compact` (``offsets``, ``columns``,
    ``values``: row i's couplings a_ij to the unknowns j > i, owned or ghost, the
    ghosts numbered after the owned rows) and its diagonal ``diag`` over the owned
    rows; ``agg`` and ``key`` (:func:`cell_keys`) give each unknown's aggregate and its
    cell, owned + ghosts in the compact numbering. A coupling of two owned rows adds to
    both rows' sums, one to a ghost to the owned row's alone (the ghost's row is its
    owner's), so that every owned row of AZ is summed whole, in a stencil of the
    (2 ``reach`` + 1)^3 cell offsets around its aggregate, and written out as (AZ)_iJ
    for the aggregate J = ``neighbour[I, s]`` at the offset s; ``e[I, s]`` sums the rows
    of the owned members of I, so the ranks' E add up to the whole. The upper half holds
    a third to a half of the full lists' pairs, in 32-bit columns, and no pair to a
    known particle: from the full lists this took 15 to 17 ms of a late slump step on
    one core, 8 ms (the viscous system, 23,656 rows) and 16 ms (the pressure's, 46,227)
    from the half. Returns ``(az_off, az_col, az_val), e, dropped``, with the number of
    couplings (counted from both rows) beyond the stencil (across a periodic face),
    which are left out."""
    width = 2 * reach + 1
    last = width - 1
    slots = width ** 3
    n = len(offsets) - 1
    centre = (reach * width + reach) * width + reach
    # each row's sums by stencil slot: a row's own couplings, and the mirror of those of
    # the rows before it
    rows = np.zeros((n, slots))
    dropped = 0
    for i in range(n):
        ka = key[i]
        a0 = (ka >> 2 * _KEY_BITS) - reach
        a1 = ((ka >> _KEY_BITS) & _KEY_MASK) - reach
        a2 = (ka & _KEY_MASK) - reach
        rows[i, centre] += diag[i]
        for k in range(offsets[i], offsets[i + 1]):
            j = columns[k]
            kb = key[j]
            d0 = (kb >> 2 * _KEY_BITS) - a0
            d1 = ((kb >> _KEY_BITS) & _KEY_MASK) - a1
            d2 = (kb & _KEY_MASK) - a2
            if d0 < 0 or d0 > last or d1 < 0 or d1 > last or d2 < 0 or d2 > last:
                dropped += 2 if j < n else 1
                continue
            s = (d0 * width + d1) * width + d2
            rows[i, s] -= values[k]
            if j < n:
                # i sits at the opposite offset from j's aggregate
                rows[j, slots - 1 - s] -= values[k]
    e = np.zeros((neighbour.shape[0], slots))
    az_off = np.zeros(n + 1, np.int64)
    for i in range(n):
        count = 0
        for s in range(slots):
            count += rows[i, s] != 0.0
        az_off[i + 1] = az_off[i] + count
    az_col = np.empty(az_off[n], np.int32)
    az_val = np.empty(az_off[n])
    m = 0
    for i in range(n):
        a = agg[i]
        for s in range(slots):
            v = rows[i, s]
            if v != 0.0:
                az_col[m] = neighbour[a, s]
                az_val[m] = v
                m += 1
                e[a, s] += v
    return (az_off, az_col, az_val), e, dropped


@njit(cache=True)
def restrict_and_dots(agg, dinv, r, nc, t_off, t_row, t_val, deflate):
    """This rank's share of what one application sums over the ranks:
    [r.r, r.D^{-1}r, Z^T r, and with ``deflate`` (AZ)^T D^{-1} r], flattened, with
    (D^{-1} AZ)^T given as a CSR over the coarse unknowns (:func:`scaled_transpose`): a
    gather per coarse unknown, where the rows of AZ would scatter into the few
    aggregates around each row (four times slower at 24,000 rows, k = 3)."""
    k = r.shape[1]
    out = np.zeros(2 + (2 if deflate else 1) * nc * k)
    rr = 0.0
    rdr = 0.0
    for i in range(r.shape[0]):
        a = agg[i]
        for c in range(k):
            v = r[i, c]
            rr += v * v
            rdr += dinv[i] * v * v
            if a >= 0:
                out[2 + a * k + c] += v
    out[0] = rr
    out[1] = rdr
    if deflate:
        t0 = 2 + nc * k
        for a in range(nc):
            if k == 3:
                # the velocity's three components in one pass over the column
                a0 = 0.0
                a1 = 0.0
                a2 = 0.0
                for q in range(t_off[a], t_off[a + 1]):
                    w = t_val[q]
                    i = t_row[q]
                    a0 += w * r[i, 0]
                    a1 += w * r[i, 1]
                    a2 += w * r[i, 2]
                out[t0 + a * 3] = a0
                out[t0 + a * 3 + 1] = a1
                out[t0 + a * 3 + 2] = a2
            else:
                for c in range(k):
                    acc = 0.0
                    for q in range(t_off[a], t_off[a + 1]):
                        acc += t_val[q] * r[t_row[q], c]
                    out[t0 + a * k + c] = acc
    return out


@njit(cache=True)
def scaled_transpose(az_off, az_col, az_val, dinv, nc):
    """(D^{-1} AZ)^T as a CSR over the ``nc`` coarse unknowns, from AZ as a CSR over
    the rows (``dinv`` = D^{-1} of each row): ``(t_off, t_row, t_val)``, each coarse
    unknown's rows ascending."""
    t_off = np.zeros(nc + 1, np.int64)
    for q in range(len(az_col)):
        t_off[az_col[q] + 1] += 1
    for a in range(nc):
        t_off[a + 1] += t_off[a]
    fill = t_off[:-1].copy()
    t_row = np.empty(len(az_col), np.int64)
    t_val = np.empty(len(az_col))
    for i in range(len(az_off) - 1):
        for q in range(az_off[i], az_off[i + 1]):
            a = az_col[q]
            t_row[fill[a]] = i
            t_val[fill[a]] = dinv[i] * az_val[q]
            fill[a] += 1
    return t_off, t_row, t_val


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


@njit(cache=True)
def coarse_start(x, r, agg, az_off, az_col, az_val, u):
    """x += Z u, r -= (AZ) u: the CG start moved by the coarse correction u."""
    for i in range(x.shape[0]):
        a = agg[i]
        for c in range(x.shape[1]):
            if a >= 0:
                x[i, c] += u[a, c]
            acc = 0.0
            for q in range(az_off[i], az_off[i + 1]):
                acc += az_val[q] * u[az_col[q], c]
            r[i, c] -= acc


def aggregates(x, unknown, dist, dx, cell_dx=COARSE_CELL_DX, most=COARSE_MAX):
    """The aggregates: ``(agg, cell_ijk, number, shape, cell)``, the aggregate of every
    owned particle (-1 for a known row), the grid cell of every aggregate, the aggregate
    of every grid cell (-1: empty), the grid's shape and its edge. The aggregates are the
    occupied cells of a grid of edge ``cell_dx * dx`` over the global bounding box of the
    unknowns, numbered in grid order (the same on every rank count); the cells grow by
    CELL_GROWTH until at most ``most`` are occupied."""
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
        cell *= CELL_GROWTH
    number = np.where(occupied, np.cumsum(occupied) - 1, -1)
    agg[unknown] = number[flat]
    cell_ijk = np.stack(np.unravel_index(np.flatnonzero(occupied), tuple(shape)), axis=1).astype(np.int64)
    return agg, cell_ijk, number, tuple(int(s) for s in shape), cell


@njit(cache=True)
def neighbour_table(cell_ijk, number, shape, reach):
    """neighbour[I, s]: the aggregate at the cell offset s from I (-1: none), the
    offsets of the (2 ``reach`` + 1)^3 stencil slots ordered like a C array (the last
    axis fastest); ``number`` is the aggregate of every cell of the grid of ``shape``
    (-1: empty), flattened in C order."""
    width = 2 * reach + 1
    nc = cell_ijk.shape[0]
    s0, s1, s2 = shape
    out = np.full((nc, width ** 3), -1, np.int64)
    for a in range(nc):
        s = 0
        for d0 in range(-reach, reach + 1):
            i = cell_ijk[a, 0] + d0
            for d1 in range(-reach, reach + 1):
                j = cell_ijk[a, 1] + d1
                for d2 in range(-reach, reach + 1):
                    k = cell_ijk[a, 2] + d2
                    if 0 <= i < s0 and 0 <= j < s1 and 0 <= k < s2:
                        out[a, s] = number[(i * s1 + j) * s2 + k]
                    s += 1
    return out


@njit(cache=True)
def coarse_operator(stencil, neighbour):
    """E in compressed sparse columns ``(indptr, indices, data)`` from its stencil
    (:func:`coarse_rows`): e[a, s] is the entry of row a in the column of the aggregate
    at slot s, neighbour[a, s], so column b holds the rows a = neighbour[b, s]
    (ascending with s) with the entry of a at the opposite slot, e[a, slots - 1 - s],
    where that is not zero. E is symmetric, so these are its compressed rows too."""
    nc, slots = stencil.shape
    indptr = np.zeros(nc + 1, np.int64)
    for b in range(nc):
        for s in range(slots):
            a = neighbour[b, s]
            if a >= 0 and stencil[a, slots - 1 - s] != 0.0:
                indptr[b + 1] += 1
        indptr[b + 1] += indptr[b]
    indices = np.empty(indptr[nc], np.int64)
    data = np.empty(indptr[nc])
    m = 0
    for b in range(nc):
        for s in range(slots):
            a = neighbour[b, s]
            if a >= 0 and stencil[a, slots - 1 - s] != 0.0:
                indices[m] = a
                data[m] = stencil[a, slots - 1 - s]
                m += 1
    return indptr, indices, data


class CoarseFactor:
    r"""E^{-1} of an SPD coarse matrix E (compressed sparse columns ``(indptr,
    indices, data)``, both triangles), factored once and applied in
    every CG iteration: :math:`E = P^T L L^T P` by CHOLMOD's supernodal Cholesky (Chen,
    Davis, Hager & Rajamanickam 2008, ACM TOMS 35:22; through cvxopt) on E's lower
    triangle, in CHOLMOD's own fill-reducing order. On the slump's coarse matrices (nc
    1,050 to 1,567) it factors in 3.3 to 5.6 ms against 6 to 11 ms for SuperLU's LU in the MMD order of
    A^T + A, and solves in 0.16 against 0.21 ms (k = 1); its L holds 16 to 23% more
    entries (zeros padded into dense supernodes), worked on as dense blocks. Should E
    not be positive definite in floating point (CHOLMOD meets a non-positive pivot), it
    falls back to SuperLU's LU without pivoting, as before. Every rank holds the same E,
    so every rank's factor is the same. (scipy.sparse and scipy.sparse.linalg are
    imported for that fallback alone: 0.2 s of every rank's start.)"""

    def __init__(self, e):
        indptr, indices, data = (np.asarray(a) for a in e)
        self.n = n = len(indptr) - 1
        col = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
        low = indices >= col
        a = _cvx_spmatrix(data[low], indices[low].astype(np.int64), col[low], (n, n))
        self.lu = None
        self.factor = _cholmod.symbolic(a, uplo="L")
        try:
            _cholmod.numeric(a, self.factor)
        except ArithmeticError:
            import scipy.sparse
            from scipy.sparse.linalg import splu
            self.factor = None
            # no pivoting, a symmetric fill-reducing order
            self.lu = splu(scipy.sparse.csc_matrix((data, indices, indptr), shape=(n, n)),
                           permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})

    def solve(self, rhs):
        """E^{-1} rhs for ``rhs`` of shape (nc,) or (nc, k)."""
        if self.lu is not None:
            return self.lu.solve(rhs).reshape(rhs.shape)
        b = _cvx_matrix(np.asfortranarray(rhs.reshape(self.n, -1), dtype=np.float64))
        _cholmod.solve(self.factor, b)
        return np.array(b).reshape(rhs.shape)


def preconditioner(kind, dist, system, diag, unknown_a, x, dx, reach_m, k=None):
    """The inverse preconditioner for :func:`decomposition.cg.cg` of the system given
    as its compact upper half (:func:`parsph.csr.compact`: ``system = (offsets,
    columns, values)``), its diagonal ``diag`` over the owned particles and the
    unknowns ``unknown_a`` (owned + ghosts, the numbering of the compact columns): an
    array (Jacobi) or a :class:`TwoLevel` (module docstring), for vectors that hold the
    owned unknowns alone. ``x`` are the owned positions, ``reach_m`` the longest
    coupling (the kernel support), ``k`` the trailing size of the unknown vectors (None:
    1-D). Not for a singular system (a closed domain, whose pressure is fixed only up to
    a constant): E is singular too."""
    n = len(diag)
    unknown = unknown_a[:n]
    rows = np.flatnonzero(unknown)
    dinv = 1.0 / diag[rows]
    jacobi = dinv if k is None else dinv[:, None]
    if kind == "jacobi":
        return jacobi
    if kind != "two-level":
        raise ValueError(f"unknown preconditioner {kind!r} (known: {', '.join(PRECONDITIONERS)})")
    agg, cell_ijk, number, shape, cell = aggregates(x, unknown, dist, dx)
    nc = len(cell_ijk)
    if nc == 0:
        return jacobi
    agg_a = np.concatenate([agg, dist.refresh(agg)]) if dist.halo is not None else agg
    # the unknowns in the compact numbering: owned, then ghosts, each in order
    agg_c = agg_a[unknown_a]
    # a neighbour within reach_m lies at most this many cells away along each axis
    reach = int(np.ceil(reach_m / cell * (1 + 1e-9)))
    neighbour = neighbour_table(cell_ijk, number, shape, reach)
    az, e, dropped = coarse_rows(*system, diag[rows], agg_c, cell_keys(agg_c, cell_ijk), neighbour, reach)
    coarse = CoarseFactor(coarse_operator(dist.sum(e.ravel()).reshape(e.shape), neighbour))
    deflate = dist.count(dropped) == 0
    return TwoLevel(dist, dinv, agg[rows], nc, coarse, az, scaled_transpose(*az, dinv, nc), deflate)


class TwoLevel:
    """The two-level preconditioner (module docstring) with E factored (``coarse``, a
    :class:`CoarseFactor`): A-DEF2 with ``deflate`` (and then the CG start is corrected,
    :meth:`start`), else AD."""

    def __init__(self, dist, dinv, agg, nc, coarse, az, az_t, deflate):
        self.dist, self.dinv, self.agg, self.nc, self.coarse = dist, dinv, agg, nc, coarse
        self.az, self.az_t, self.deflate = az, az_t, deflate

    def fused(self, r):
        """(M^{-1} r, r.r, r.M^{-1}r) with one sum over the ranks. With y = D^{-1} r,
        s = Z^T r, t = (AZ)^T y and u = E^{-1}(s - t): M^{-1} r = y + Z u and
        r.M^{-1}r = r.y + s.u (AD: t = 0)."""
        r2 = r[:, None] if r.ndim == 1 else r
        k = r2.shape[1]
        g = self.dist.sum(restrict_and_dots(self.agg, self.dinv, r2, self.nc, *self.az_t, self.deflate))
        s = g[2:2 + self.nc * k].reshape(self.nc, k)
        rhs = s - g[2 + self.nc * k:].reshape(self.nc, k) if self.deflate else s
        u = self.coarse.solve(rhs)
        z = jacobi_plus_prolong(self.dinv, r2, self.agg, u).reshape(r.shape)
        return z, float(g[0]), float(g[1] + np.vdot(s, u))

    def start(self, x, r):
        """The CG start x + Q r and its residual r - AZ E^{-1} Z^T r (A-DEF2 only: AD
        starts where it is given)."""
        if not self.deflate:
            return x, r
        x2, r2 = (x[:, None], r[:, None]) if r.ndim == 1 else (x, r)
        zero = np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        g = self.dist.sum(restrict_and_dots(self.agg, self.dinv, r2, self.nc, *zero, False))
        u = self.coarse.solve(g[2:].reshape(self.nc, r2.shape[1]))
        coarse_start(x2, r2, self.agg, *self.az, u)
        return x, r

    def __call__(self, r):
        return self.fused(r)[0]


# the kernels compiled ahead of time, where they are built from these sources
use_compiled(globals())
