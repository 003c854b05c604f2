"""Fixed-radius neighbour search with a cell-linked list, as CSR lists.

The points are ``x`` with shape ``(n, 3)``. The first ``n_query`` points are
the *owned* (query) points. The remaining ``n - n_query`` points are ghosts:
they can be neighbours of a query point, but they get no list of their own.
For every query point ``i`` the search finds all points ``j != i`` (owned or
ghost) with ``|x_i - x_j| < radius``. The result is stored in compressed
sparse row (CSR) form::

    js = indices[offsets[i]:offsets[i + 1]]    # neighbours of i, ascending
    rs = distances[offsets[i]:offsets[i + 1]]  # |x_i - x_j| for those j

The neighbours of each query are sorted by ascending index ``j``. The output
therefore depends only on the point set, not on the cell layout. There is no
periodicity: periodic images must already be present as ghost copies with
shifted positions.

Algorithm
---------
1. Find the bounding box of all points (numpy). Cover it with a regular grid
   of cells whose edge is at least ``radius`` in every direction. If the grid
   would have more than about ``8 n + 1000`` cells, the cells are made larger.
   This keeps the memory bounded for very spread point sets.
2. Compute the cell of every point. Counting-sort the query points by cell,
   and separately all points by cell (a stable counting sort, numba). Keep
   cell-ordered copies of the coordinates so that the inner loops read
   contiguous memory.
3. Counting pass: visit the sources cell by cell. For each source, test the
   query points in the 27 surrounding cells (branch-free) and increment their
   counts. A prefix sum of the counts gives ``offsets``.
4. Fill pass: visit the sources ``j = 0 .. n-1`` in ascending order. Scan the
   same 27 cells and append ``j`` (and the distance) to the row of every
   query ``i != j`` within ``radius``. Because ``j`` increases, every row
   comes out sorted with no extra sort.

An optional ``skip`` flag per point leaves out the pairs of two flagged
points in both passes (the solver flags its walls: a wall needs only its
fluid neighbours).

The pair test is ``d2 < radius**2`` with
``d2 = dx*dx + dy*dy + dz*dz`` and ``d = x_i - x_j``, evaluated in that
order. The distance is ``sqrt(d2)``. :func:`pairs_brute_force` uses the same
arithmetic, so the two functions give the same index sets exactly.
"""

import math

import numpy as np
from numba import njit

__all__ = ["build_neighbours", "pairs_brute_force"]

# Relative widening of the cell edge over the search radius, so that floating
# point rounding in the cell assignment cannot hide a pair at distance just
# below the radius in a non-adjacent cell.
_CELL_SAFETY = 1.0 + 1e-8

# Cells per search radius along each axis (private tuning knob). With 1 the
# cells have edge >= radius and 3^3 cells are scanned. With 2, 5^3 cells of
# edge >= radius/2 are scanned. They cover (2.5 r)^3 instead of (3 r)^3, but
# the extra loop overhead makes this only ~5-10 % faster at ~60 neighbours.
_SUBDIV = 1


# ---------------------------------------------------------------------------
# numba kernels
# ---------------------------------------------------------------------------


@njit(cache=True, fastmath=False)
def _cell_coords(x, xmin, inv_cell, ncx, ncy, ncz):
    """Integer cell coordinates (n, 3) of every point, clamped to the grid."""
    n = x.shape[0]
    cc = np.empty((n, 3), dtype=np.int64)
    nc0 = ncx - 1
    nc1 = ncy - 1
    nc2 = ncz - 1
    for p in range(n):
        a = int(math.floor((x[p, 0] - xmin[0]) * inv_cell))
        b = int(math.floor((x[p, 1] - xmin[1]) * inv_cell))
        c = int(math.floor((x[p, 2] - xmin[2]) * inv_cell))
        if a < 0:
            a = 0
        elif a > nc0:
            a = nc0
        if b < 0:
            b = 0
        elif b > nc1:
            b = nc1
        if c < 0:
            c = 0
        elif c > nc2:
            c = nc2
        cc[p, 0] = a
        cc[p, 1] = b
        cc[p, 2] = c
    return cc


@njit(cache=True, fastmath=False)
def _counting_sort(cell_of, n_items, n_cells):
    """Stable counting sort of items ``0..n_items-1`` by ``cell_of[item]``.

    Returns
    -------
    cell_start : int64 array (n_cells + 1)
        Items of cell ``c`` are ``order[cell_start[c]:cell_start[c + 1]]``.
    order : int64 array (n_items)
        Item indices sorted by cell. Within a cell they are in ascending order.
    """
    cell_start = np.zeros(n_cells + 1, dtype=np.int64)
    for p in range(n_items):
        cell_start[cell_of[p] + 1] += 1
    for c in range(n_cells):
        cell_start[c + 1] += cell_start[c]
    cursor = cell_start[:-1].copy()
    order = np.empty(n_items, dtype=np.int64)
    for p in range(n_items):
        c = cell_of[p]
        order[cursor[c]] = p
        cursor[c] += 1
    return cell_start, order


@njit(cache=True, fastmath=False)
def _count_pass(xsrc, xs, r2, ncx, ncy, ncz, span, src_start, cell_start,
                counts):
    """Add the number of sources within ``sqrt(r2)`` to each query.

    Points are sorted by the key ``2 cell + skip``: the unskipped points of a
    cell come before its skipped ones. The sources are visited key by key
    (``xsrc`` holds all points in that order, and ``src_start`` gives the key
    boundaries), so memory is read locally. Counting does not depend on the
    order. ``counts`` is indexed by the sorted query position ``k``. The test
    is branch-free. An unskipped source tests every query of the 27
    surrounding cells, a skipped one only their unskipped queries, so a pair
    of two skipped points is never counted. Every unskipped query also counts
    itself (distance 0); the caller removes that self count.
    """
    for key in range(2 * ncx * ncy * ncz):
        m0 = src_start[key]
        m1 = src_start[key + 1]
        if m0 == m1:
            continue
        skipped = key & 1
        cell_id = key >> 1
        c0 = cell_id % ncz
        b0 = (cell_id // ncz) % ncy
        a0 = cell_id // (ncz * ncy)
        alo = max(a0 - span, 0)
        ahi = min(a0 + span, ncx - 1)
        blo = max(b0 - span, 0)
        bhi = min(b0 + span, ncy - 1)
        clo = max(c0 - span, 0)
        chi = min(c0 + span, ncz - 1)
        for m in range(m0, m1):
            xj0 = xsrc[m, 0]
            xj1 = xsrc[m, 1]
            xj2 = xsrc[m, 2]
            for a in range(alo, ahi + 1):
                for b in range(blo, bhi + 1):
                    base = (a * ncy + b) * ncz
                    if skipped:
                        for c in range(clo, chi + 1):
                            # the unskipped queries of cell (a, b, c)
                            _count_range(xs, xj0, xj1, xj2, r2,
                                         cell_start[2 * (base + c)],
                                         cell_start[2 * (base + c) + 1], counts)
                    else:
                        # cells (a, b, clo..chi) are contiguous in sorted order
                        _count_range(xs, xj0, xj1, xj2, r2, cell_start[2 * (base + clo)],
                                     cell_start[2 * (base + chi + 1)], counts)


@njit(cache=True, fastmath=False, inline="always")
def _count_range(xs, xj0, xj1, xj2, r2, k0, k1, counts):
    for k in range(k0, k1):
        d0 = xs[k, 0] - xj0
        d1 = xs[k, 1] - xj1
        d2 = xs[k, 2] - xj2
        s = d0 * d0 + d1 * d1 + d2 * d2
        counts[k] += s < r2


@njit(cache=True, fastmath=False, inline="always")
def _fill_range(xs, xj0, xj1, xj2, r2, k0, k1, j, order, cursor, indices, distances):
    for k in range(k0, k1):
        # d = x_i - x_j, summed in the same order as the brute-force reference
        d0 = xs[k, 0] - xj0
        d1 = xs[k, 1] - xj1
        d2 = xs[k, 2] - xj2
        s = d0 * d0 + d1 * d1 + d2 * d2
        if s < r2 and order[k] != j:
            pos = cursor[k]
            indices[pos] = j
            distances[pos] = math.sqrt(s)
            cursor[k] = pos + 1


@njit(cache=True, fastmath=False)
def _fill_pass(x, xs, r2, cc, ncx, ncy, ncz, span, cell_start, order,
               cursor, indices, distances, skip):
    """Store every pair. The sources are visited in ascending ``j``.

    ``cursor[k]`` holds the next free slot in the row of query ``order[k]``.
    Because ``j`` increases through the loop, every row is filled in
    ascending neighbour index. A skipped source scans only the unskipped
    queries, as in :func:`_count_pass`.
    """
    n = x.shape[0]
    for j in range(n):
        xj0 = x[j, 0]
        xj1 = x[j, 1]
        xj2 = x[j, 2]
        a0 = cc[j, 0]
        b0 = cc[j, 1]
        c0 = cc[j, 2]
        alo = max(a0 - span, 0)
        ahi = min(a0 + span, ncx - 1)
        blo = max(b0 - span, 0)
        bhi = min(b0 + span, ncy - 1)
        clo = max(c0 - span, 0)
        chi = min(c0 + span, ncz - 1)
        for a in range(alo, ahi + 1):
            for b in range(blo, bhi + 1):
                base = (a * ncy + b) * ncz
                if skip[j]:
                    for c in range(clo, chi + 1):
                        _fill_range(xs, xj0, xj1, xj2, r2, cell_start[2 * (base + c)],
                                    cell_start[2 * (base + c) + 1], j, order, cursor,
                                    indices, distances)
                else:
                    _fill_range(xs, xj0, xj1, xj2, r2, cell_start[2 * (base + clo)],
                                cell_start[2 * (base + chi + 1)], j, order, cursor,
                                indices, distances)


@njit(cache=True, fastmath=False)
def _gather_rows(x, order):
    """``x[order]`` as a new C-contiguous (len(order), 3) array."""
    m = order.shape[0]
    out = np.empty((m, 3), dtype=np.float64)
    for k in range(m):
        p = order[k]
        out[k, 0] = x[p, 0]
        out[k, 1] = x[p, 1]
        out[k, 2] = x[p, 2]
    return out


@njit(cache=True, fastmath=False)
def _neighbours_kernel(x, n_query, radius, xmin, cell, ncx, ncy, ncz,
                       span, skip):
    """Cell-list neighbour search, returning CSR ``(offsets, indices, dist)``;
    no pair of two points with ``skip`` set."""
    n = x.shape[0]
    n_cells = ncx * ncy * ncz
    cc = _cell_coords(x, xmin, 1.0 / cell, ncx, ncy, ncz)
    # the sort key 2 cell + skip puts a cell's skipped points after its others
    key = np.empty(n, dtype=np.int64)
    for p in range(n):
        key[p] = 2 * ((cc[p, 0] * ncy + cc[p, 1]) * ncz + cc[p, 2]) + skip[p]
    # queries sorted by key (the targets of both passes)
    cell_start, order = _counting_sort(key, n_query, 2 * n_cells)
    xs = _gather_rows(x, order)
    # all points sorted by key (the sources of the counting pass)
    src_start, src_order = _counting_sort(key, n, 2 * n_cells)
    xsrc = _gather_rows(x, src_order)

    r2 = radius * radius
    cursor = np.zeros(n_query, dtype=np.int64)
    _count_pass(xsrc, xs, r2, ncx, ncy, ncz, span, src_start, cell_start,
                cursor)

    offsets = np.empty(n_query + 1, dtype=np.int64)
    offsets[0] = 0
    counts = np.empty(n_query, dtype=np.int64)
    # remove the self pair (d2 = 0 passes the test unless r2 underflowed, or
    # the point is skipped)
    self_count = 1 if r2 > 0.0 else 0
    for k in range(n_query):
        counts[order[k]] = cursor[k] - (0 if skip[order[k]] else self_count)
    for i in range(n_query):
        offsets[i + 1] = offsets[i] + counts[i]
    total = offsets[n_query]
    indices = np.empty(total, dtype=np.int64)
    distances = np.empty(total, dtype=np.float64)
    for k in range(n_query):
        cursor[k] = offsets[order[k]]
    _fill_pass(x, xs, r2, cc, ncx, ncy, ncz, span, cell_start, order,
               cursor, indices, distances, skip)
    for k in range(n_query):
        if cursor[k] != offsets[order[k] + 1]:
            raise RuntimeError("neighbour count and fill passes disagree")
    return offsets, indices, distances


# ---------------------------------------------------------------------------
# Python API
# ---------------------------------------------------------------------------


def _check_inputs(x, radius, n_query):
    if not isinstance(x, np.ndarray):
        raise ValueError(f"x must be a numpy.ndarray, got {type(x).__name__}")
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"x must have shape (n, 3), got {x.shape}")
    if x.dtype != np.float64:
        raise ValueError(f"x must have dtype float64, got {x.dtype}")
    if not x.flags.c_contiguous:
        raise ValueError("x must be C-contiguous (use np.ascontiguousarray)")
    if isinstance(n_query, (bool, np.bool_)) or not isinstance(
            n_query, (int, np.integer)):
        raise ValueError(f"n_query must be an integer, got {n_query!r}")
    n = x.shape[0]
    if not 0 <= n_query <= n:
        raise ValueError(f"n_query must satisfy 0 <= n_query <= n = {n}, "
                         f"got {n_query}")
    try:
        radius = float(radius)
    except (TypeError, ValueError):
        raise ValueError(f"radius must be a real number, got {radius!r}") \
            from None
    if not (math.isfinite(radius) and radius > 0.0):
        raise ValueError(f"radius must be finite and > 0, got {radius!r}")
    if n > 0 and not np.isfinite(x).all():
        raise ValueError("x contains non-finite coordinates (nan or inf)")
    return radius, int(n_query)


def _check_skip(skip, n):
    """``skip`` as a bool array of length ``n`` (all False for None)."""
    if skip is None:
        return np.zeros(n, dtype=np.bool_)
    if not isinstance(skip, np.ndarray) or skip.dtype != np.bool_ or skip.shape != (n,):
        raise ValueError(f"skip must be a bool array of shape ({n},), got "
                         f"{getattr(skip, 'dtype', type(skip).__name__)} "
                         f"{getattr(skip, 'shape', '')}")
    return np.ascontiguousarray(skip)


def _grid(x, radius, subdiv=_SUBDIV):
    """Grid covering the bounding box of ``x``.

    Returns ``(xmin, cell, (ncx, ncy, ncz), span)``. The cell edge is about
    ``radius / subdiv`` (enlarged if the cell cap requires it), and
    ``span * cell >= radius``, so every neighbour of a point is within
    ``span`` cells of it along each axis.
    """
    n = x.shape[0]
    xmin = x.min(axis=0)
    ext = x.max(axis=0) - xmin
    if not np.isfinite(ext).all():
        raise ValueError("the coordinate range of x overflows float64")
    max_cells = 8 * n + 1000
    reach = radius * _CELL_SAFETY
    cell = reach / subdiv
    # Start from a cell size that gives at most max_cells cells per axis,
    # then grow it until the total number of cells is below the cap.
    cell = max(cell, float(ext.max()) / max_cells)
    while True:
        nc = [max(1, int(math.floor(e / cell))) if e > 0.0 else 1
              for e in ext.tolist()]
        if nc[0] * nc[1] * nc[2] <= max_cells:
            break
        cell *= 1.25
    span = max(1, int(math.ceil(reach / cell)))
    while span * cell < reach:      # guard against rounding in ceil
        span += 1
    return np.ascontiguousarray(xmin, dtype=np.float64), cell, nc, span


def build_neighbours(x, radius, n_query, skip=None):
    """Fixed-radius neighbour lists of the query points, in CSR form.

    Parameters
    ----------
    x : ndarray of float64, shape (n, 3), C-contiguous
        All points. Rows ``0..n_query-1`` are the owned (query) points. The
        remaining rows are ghost points, which are only sources.
    radius : float
        Search radius (> 0). A pair is a neighbour pair when
        ``|x_i - x_j| < radius`` (strict inequality).
    n_query : int
        Number of query points, ``0 <= n_query <= n``.
    skip : ndarray of bool, shape (n,), optional
        Points whose pairs among themselves are left out: a pair ``(i, j)``
        is listed unless both ``skip[i]`` and ``skip[j]`` are set (the
        solver's wall particles, which only need their fluid neighbours).
        The lists stay symmetric.

    Returns
    -------
    offsets : ndarray of int64, shape (n_query + 1,)
        Row pointers. ``offsets[0] == 0`` and ``offsets[-1]`` is the number
        of pairs.
    indices : ndarray of int64, shape (offsets[-1],)
        Neighbour indices into ``x``. Row ``i`` is
        ``indices[offsets[i]:offsets[i+1]]``. It is sorted ascending and
        never contains ``i`` itself.
    distances : ndarray of float64, shape (offsets[-1],)
        ``|x_i - x_j|`` for each stored pair.

    Raises
    ------
    ValueError
        If ``x`` is not a C-contiguous float64 ``(n, 3)`` array with finite
        values, if ``radius`` is not finite and positive, if ``n_query``
        is not an integer in ``[0, n]``, or if ``skip`` is not a bool array
        of length ``n``.

    Notes
    -----
    Cell-linked list with cells of edge >= ``radius``, counting sort, and two
    numba passes (count, fill) over the 27 neighbouring cells. The expected
    cost is O(n * neighbours). See the module docstring for details.

    The grid is dense over the bounding box, with at most about
    ``8 n + 1000`` cells, so memory stays O(n) for any spread. The cost
    does not: if a few far outliers blow up the bounding box, the cap makes
    the cells huge, and a dense cluster then falls into one cell, costing
    O(n_cluster^2). For example, 99,000 points in a unit cube plus 1,000
    points spread over 1e9 take about 40 s instead of 0.3 s. The result is
    still exact.
    """
    radius, n_query = _check_inputs(x, radius, n_query)
    skip = _check_skip(skip, x.shape[0])
    n = x.shape[0]
    if n == 0 or n_query == 0:
        return (np.zeros(n_query + 1, dtype=np.int64),
                np.empty(0, dtype=np.int64),
                np.empty(0, dtype=np.float64))
    xmin, cell, (ncx, ncy, ncz), span = _grid(x, radius)
    return _neighbours_kernel(x, n_query, radius, xmin, cell, ncx, ncy, ncz,
                              span, skip)


def pairs_brute_force(x, radius, n_query, skip=None):
    """Reference O(n^2) neighbour search in pure numpy (for tests).

    Same parameters, same returns and same pair test as
    :func:`build_neighbours`: for each query ``i`` it lists all
    ``j != i`` with ``|x_i - x_j| < radius`` and not both skipped, in
    ascending ``j``, in CSR form.
    """
    radius, n_query = _check_inputs(x, radius, n_query)
    skip = _check_skip(skip, x.shape[0])
    r2 = radius * radius
    offsets = np.zeros(n_query + 1, dtype=np.int64)
    rows_j = []
    rows_d = []
    for i in range(n_query):
        d = x[i] - x
        s = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]
        mask = s < r2
        mask[i] = False
        if skip[i]:
            mask &= ~skip
        j = np.flatnonzero(mask).astype(np.int64)
        rows_j.append(j)
        rows_d.append(np.sqrt(s[j]))
        offsets[i + 1] = offsets[i] + j.size
    if n_query:
        indices = np.concatenate(rows_j)
        distances = np.concatenate(rows_d)
    else:
        indices = np.empty(0, dtype=np.int64)
        distances = np.empty(0, dtype=np.float64)
    return offsets, indices, distances
