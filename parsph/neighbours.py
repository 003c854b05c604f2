"""Fixed-radius neighbour search with a cell-linked list, as CSR lists.

The points are ``x`` with shape ``(n, 3)``. The first ``n_query`` points are
the *owned* (query) points. The remaining ``n - n_query`` points are ghosts:
they can be neighbours of a query point, but they get no list of their own.
For every query point ``i`` the search finds all points ``j != i`` (owned or
ghost) with ``|x_i - x_j| < radius``. The result is stored in compressed
sparse row (CSR) form::

    js = indices[offsets[i]:offsets[i + 1]]    # neighbours of i, in cell order
    rs = distances[offsets[i]:offsets[i + 1]]  # |x_i - x_j| for those j

The neighbours of each query come in the order of the grid's cells (and by
index within a cell): a function of the point set and the radius alone, so the
same input gives the same lists, but not ascending in ``j``. There is no
periodicity: periodic images must already be present as ghost copies with
shifted positions.

Algorithm
---------
1. Find the bounding box of all points (numpy). Cover it with a regular grid
   of cells whose edge is at least ``radius / _SUBDIV`` (half the radius) in
   every direction. If the grid
   would have more than about ``8 n + 1000`` cells, the cells are made larger.
   This keeps the memory bounded for very spread point sets.
2. Compute the cell of every point. Counting-sort all points by cell (a stable
   counting sort, numba) and keep a cell-ordered copy of the coordinates, so
   that the inner loop reads contiguous memory.
3. One pass over the queries ``i = 0 .. n_query-1``: test the points of the
   5^3 surrounding cells and write those within ``radius`` as the row of ``i``,
   into room for ``GUESS_PER_QUERY`` neighbours a query. The rows are written
   one after the other, and the test is branch-free (every candidate is
   written, and the row's end moves past those that pass). Should a query's
   candidates not fit, the pass gives up, a counting pass over the queries
   sizes the output exactly, and a second written pass fills it. Before: a
   counting pass and a fill pass that visited the sources in ascending ``j``
   to get sorted rows, the fill's scattered writes most of it: 84 ms against
   51 ms on a late slump spread (56,029 points, 1.8 million pairs, one core;
   70 ms counting first). Growing the output by a copy instead raised the
   bench's peak memory by up to 600 bytes a particle.

An optional ``skip`` flag per point leaves out the pairs of two flagged
points (the solver flags its walls: a wall needs only its fluid neighbours).
The sort key is ``2 cell + skip``, so a cell's unskipped points come before
its skipped ones and a skipped query scans only the unskipped part of each
cell.

The pair test is ``d2 < radius**2`` with
``d2 = dx*dx + dy*dy + dz*dz`` and ``d = x_i - x_j``, evaluated in that
order. The distance is ``sqrt(d2)``. :func:`pairs_brute_force` uses the same
arithmetic, so the two functions give the same index sets exactly.
"""

import math

import numpy as np
from numba import njit
from .compiled import use_compiled

__all__ = ["build_neighbours", "filter_neighbours", "pairs_brute_force"]

# Relative widening of the cell edge over the search radius, so that floating
# point rounding in the cell assignment cannot hide a pair at distance just
# below the radius in a non-adjacent cell.
_CELL_SAFETY = 1.0 + 1e-8

# Neighbours per query the one-pass search makes room for (module docstring,
# step 3); beyond, it counts first.
GUESS_PER_QUERY = 80

# Cells per search radius along each axis (private tuning knob). With 1 the
# cells have edge >= radius and 3^3 cells are scanned. With 2, 5^3 cells of
# edge >= radius/2 are scanned: they cover (2.5 r)^3 instead of (3 r)^3, 42%
# fewer candidates, in 25 runs of contiguous cells instead of 9. On a slump's
# mid spread (48,907 points, 1.75 million pairs, one core) 79 ms against 107.
_SUBDIV = 2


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


@njit(cache=True, fastmath=False, inline="always")
def _scan_range(xsrc, src_order, xi0, xi1, xi2, i, r2, m0, m1, indices, sq, pos, write):
    """Count the sources ``m0..m1-1`` within ``sqrt(r2)`` of query ``i`` (not ``i``
    itself) from ``pos`` on, and with ``write`` store them there; returns the new end.
    Branch-free: every source is written, the end moves past the ones that pass."""
    for m in range(m0, m1):
        # d = x_i - x_j, summed in the same order as the brute-force reference
        d0 = xi0 - xsrc[m, 0]
        d1 = xi1 - xsrc[m, 1]
        d2 = xi2 - xsrc[m, 2]
        s = d0 * d0 + d1 * d1 + d2 * d2
        j = src_order[m]
        if write:
            indices[pos] = j
            sq[pos] = s
        pos += (s < r2) & (j != i)
    return pos


@njit(cache=True, fastmath=False)
def _rows_pass(x, n_query, cc, ncx, ncy, ncz, span, r2, src_start, src_order, xsrc, skip,
               offsets, indices, sq, write):
    """Every row, query by query in ascending ``i``: the sources of the surrounding
    cells, in key order. An unskipped query scans the whole of cells
    (a, b, clo..chi), which are contiguous in key order; a skipped one only each
    cell's unskipped part. Fills ``offsets`` and returns the most candidates of one
    query (the slack a written pass needs past the last row); with ``write`` it also
    stores the rows, and gives up (returns -1) at the first query whose candidates
    might not fit in ``indices``."""
    pos = 0
    widest = 0
    room = len(indices)
    for i in range(n_query):
        a0 = cc[i, 0]
        b0 = cc[i, 1]
        c0 = cc[i, 2]
        alo = max(a0 - span, 0)
        ahi = min(a0 + span, ncx - 1)
        blo = max(b0 - span, 0)
        bhi = min(b0 + span, ncy - 1)
        clo = max(c0 - span, 0)
        chi = min(c0 + span, ncz - 1)
        xi0 = x[i, 0]
        xi1 = x[i, 1]
        xi2 = x[i, 2]
        if write:
            # the candidates of this query, at most (an unskipped query's whole cells
            # bound a skipped one's unskipped parts)
            most = 0
            for a in range(alo, ahi + 1):
                for b in range(blo, bhi + 1):
                    base = (a * ncy + b) * ncz
                    most += src_start[2 * (base + chi + 1)] - src_start[2 * (base + clo)]
            if pos + most > room:
                return -1
        most = 0
        for a in range(alo, ahi + 1):
            for b in range(blo, bhi + 1):
                base = (a * ncy + b) * ncz
                if skip[i]:
                    for c in range(clo, chi + 1):
                        # the unskipped sources of cell (a, b, c)
                        m0 = src_start[2 * (base + c)]
                        m1 = src_start[2 * (base + c) + 1]
                        most += m1 - m0
                        pos = _scan_range(xsrc, src_order, xi0, xi1, xi2, i, r2, m0, m1,
                                          indices, sq, pos, write)
                else:
                    m0 = src_start[2 * (base + clo)]
                    m1 = src_start[2 * (base + chi + 1)]
                    most += m1 - m0
                    pos = _scan_range(xsrc, src_order, xi0, xi1, xi2, i, r2, m0, m1,
                                      indices, sq, pos, write)
        widest = max(widest, most)
        offsets[i + 1] = pos
    return widest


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
                       span, skip, room):
    """Cell-list neighbour search, returning CSR ``(offsets, indices, dist)``;
    no pair of two points with ``skip`` set."""
    n = x.shape[0]
    n_cells = ncx * ncy * ncz
    cc = _cell_coords(x, xmin, 1.0 / cell, ncx, ncy, ncz)
    # the sort key 2 cell + skip puts a cell's skipped points after its others
    key = np.empty(n, dtype=np.int64)
    for p in range(n):
        key[p] = 2 * ((cc[p, 0] * ncy + cc[p, 1]) * ncz + cc[p, 2]) + skip[p]
    src_start, src_order = _counting_sort(key, n, 2 * n_cells)
    xsrc = _gather_rows(x, src_order)
    r2 = radius * radius
    offsets = np.zeros(n_query + 1, dtype=np.int64)
    # one written pass into a guessed size (a solver's point has up to about 75
    # neighbours, a wall about 35); if it falls short, a counting pass sizes the
    # output exactly and a second written pass fills it (growing by a copy would
    # raise the peak memory instead)
    indices = np.empty(room * n_query + 1024, dtype=np.int64)
    sq = np.empty(len(indices), dtype=np.float64)
    if _rows_pass(x, n_query, cc, ncx, ncy, ncz, span, r2, src_start, src_order, xsrc, skip,
                  offsets, indices, sq, True) < 0:
        indices = np.empty(0, dtype=np.int64)
        sq = np.empty(0, dtype=np.float64)
        widest = _rows_pass(x, n_query, cc, ncx, ncy, ncz, span, r2, src_start, src_order,
                            xsrc, skip, offsets, indices, sq, False)
        # the written pass stores every candidate of a row before it moves on: room
        # for the last row's
        indices = np.empty(offsets[n_query] + widest, dtype=np.int64)
        sq = np.empty(len(indices), dtype=np.float64)
        _rows_pass(x, n_query, cc, ncx, ncy, ncz, span, r2, src_start, src_order, xsrc, skip,
                   offsets, indices, sq, True)
    total = offsets[n_query]
    for k in range(total):
        sq[k] = math.sqrt(sq[k])
    return offsets, indices[:total], sq[:total]


@njit(cache=True, fastmath=False)
def _filter_kernel(cand_off, cand_idx, x, r2):
    """The candidates of each row within ``sqrt(r2)``, in the candidates' order, with
    the pair test and the distance of :func:`_scan_range` (so the same pairs and the
    same distances as a fresh search at ``x``). A counting pass sizes the output
    exactly: sized to the candidates it would hold about 1.7 times the pairs for the
    whole step (a skin of half a spacing)."""
    n_query = cand_off.shape[0] - 1
    offsets = np.zeros(n_query + 1, dtype=np.int64)
    for i in range(n_query):
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        count = 0
        for k in range(cand_off[i], cand_off[i + 1]):
            j = cand_idx[k]
            d0 = xi0 - x[j, 0]
            d1 = xi1 - x[j, 1]
            d2 = xi2 - x[j, 2]
            count += d0 * d0 + d1 * d1 + d2 * d2 < r2
        offsets[i + 1] = offsets[i] + count
    # branch-free, as the search: every candidate is written and the end moves past the
    # ones that pass; a row's last write may fall on the next row's first slot (which
    # that row writes again), or on the one slot past the end
    total = offsets[n_query]
    indices = np.empty(total + 1, dtype=np.int64)
    dist = np.empty(total + 1, dtype=np.float64)
    pos = 0
    for i in range(n_query):
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        for k in range(cand_off[i], cand_off[i + 1]):
            j = cand_idx[k]
            d0 = xi0 - x[j, 0]
            d1 = xi1 - x[j, 1]
            d2 = xi2 - x[j, 2]
            s = d0 * d0 + d1 * d1 + d2 * d2
            indices[pos] = j
            dist[pos] = s
            pos += s < r2
    for k in range(total):
        dist[k] = math.sqrt(dist[k])
    return offsets, indices[:total], dist[:total]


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
    # column by column: numpy's reduction along the first axis of an (n, 3) array is
    # 20 times slower than three over its columns
    xmin = np.array([x[:, a].min() for a in range(3)])
    ext = np.array([x[:, a].max() for a in range(3)]) - xmin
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


def build_neighbours(x, radius, n_query, skip=None, room=GUESS_PER_QUERY):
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
    room : int, optional
        Neighbours per query the one written pass makes room for (default
        ``GUESS_PER_QUERY``, which suits the support 2h of the solver's lattice);
        a search of a larger radius needs more to avoid the counting pass.

    Returns
    -------
    offsets : ndarray of int64, shape (n_query + 1,)
        Row pointers. ``offsets[0] == 0`` and ``offsets[-1]`` is the number
        of pairs.
    indices : ndarray of int64, shape (offsets[-1],)
        Neighbour indices into ``x``. Row ``i`` is
        ``indices[offsets[i]:offsets[i+1]]``, in cell order (module
        docstring); it never contains ``i`` itself.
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
    Cell-linked list with cells of edge >= ``radius / 2``, counting sort, and one
    numba pass over the 5^3 neighbouring cells of each query (two passes, count
    and write, when the rows are longer than ``GUESS_PER_QUERY``). The expected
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
    room = int(room)
    if room < 1:
        raise ValueError(f"room must be a positive integer, got {room}")
    return _neighbours_kernel(x, n_query, radius, xmin, cell, ncx, ncy, ncz,
                              span, skip, room)


def filter_neighbours(cand_offsets, cand_indices, x, radius):
    """The neighbour lists at the points ``x`` from candidate lists found at nearby
    positions, in the CSR form of :func:`build_neighbours`.

    ``cand_offsets``, ``cand_indices`` (CSR, any integer type) are the lists of a search
    of radius ``radius + skin`` at positions ``x_ref``. While no point has moved by
    more than ``skin / 2`` since, every pair with ``|x_i - x_j| < radius`` is among
    the candidates (the triangle inequality), so this pass, which keeps the candidates
    within ``radius`` in their order, gives the pairs of a fresh search at ``x``, with
    the same pair test and the same distances; only the order within a row may differ.
    Verlet lists (Verlet 1967); the skin trades a longer list for searches made only
    every few steps. The candidates' ``skip`` rule carries over, as no pair is added.
    """
    cand_offsets = np.ascontiguousarray(cand_offsets, dtype=np.int64)
    radius, _ = _check_inputs(x, radius, len(cand_offsets) - 1)
    return _filter_kernel(cand_offsets, np.ascontiguousarray(cand_indices), x, radius * radius)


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


# the kernels compiled ahead of time, where they are built from these sources
use_compiled(globals())
