"""Slab decomposition: the box cut along one axis into one interval per rank."""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from .box import Box
from .reduce import global_max, global_sum

#: bins of the global histogram from which balanced cuts are read
HISTOGRAM_BINS = 1 << 16


class Slabs:
    """Rank ``r`` owns the positions whose coordinate along ``axis`` lies in
    ``[cuts[r], cuts[r+1])``; ``cuts[0] = box.lo[axis]``, ``cuts[-1] = box.hi[axis]``.
    Positions beyond the box belong to the first or the last slab.
    """

    def __init__(self, box: Box, axis: int, n_ranks: int, cuts: np.ndarray | None = None):
        if not 0 <= axis < box.dim:
            raise ValueError(f"decomposition axis {axis} is not an axis of a {box.dim}-D box")
        if n_ranks < 1:
            raise ValueError(f"need at least one rank, got {n_ranks}")
        self.box = box
        self.axis = axis
        self.n_ranks = n_ranks
        lo, hi = box.lo[axis], box.hi[axis]
        if cuts is None:
            cuts = np.linspace(lo, hi, n_ranks + 1)
        cuts = np.asarray(cuts, dtype=np.float64).copy()
        if cuts.shape != (n_ranks + 1,) or np.any(np.diff(cuts) < 0):
            raise ValueError(f"cuts must be {n_ranks + 1} non-decreasing values, got {cuts}")
        cuts[0], cuts[-1] = lo, hi
        self.cuts = cuts

    def owner(self, coord: np.ndarray) -> np.ndarray:
        """The rank that owns each coordinate along the decomposition axis."""
        return np.searchsorted(self.cuts[1:-1], coord, side="right").astype(np.int64)

    def interval(self, rank: int) -> tuple[float, float]:
        return float(self.cuts[rank]), float(self.cuts[rank + 1])

    def rebalanced(self, comm: MPI.Comm, coord: np.ndarray, weights: np.ndarray | None = None) -> "Slabs":
        """New slabs whose cuts sit at the global quantiles of ``coord`` (weighted by
        ``weights``), so that every rank owns the same share of the total weight.

        The quantiles are read from a global histogram of ``HISTOGRAM_BINS`` bins
        (summed over ranks), interpolating linearly inside a bin: the cuts depend only on
        the global particle distribution, not on which rank holds what.
        """
        lo, hi = self.box.lo[self.axis], self.box.hi[self.axis]
        c = np.clip(np.asarray(coord, dtype=np.float64), lo, hi)
        w = np.ones_like(c) if weights is None else np.asarray(weights, dtype=np.float64)
        hist, edges = np.histogram(c, bins=HISTOGRAM_BINS, range=(lo, hi), weights=w)
        total = np.empty_like(hist)
        comm.Allreduce(hist, total, op=MPI.SUM)
        cum = np.concatenate([[0.0], np.cumsum(total)])
        if cum[-1] <= 0:
            return Slabs(self.box, self.axis, self.n_ranks)
        targets = cum[-1] * np.arange(1, self.n_ranks) / self.n_ranks
        # np.interp over a non-decreasing cumulative weight: flat stretches (empty bins)
        # resolve to their left end, which is where the previous particle is.
        inner = np.interp(targets, cum, edges)
        return Slabs(self.box, self.axis, self.n_ranks, np.concatenate([[lo], inner, [hi]]))


def imbalance(comm: MPI.Comm, load: float) -> float:
    """max over ranks of the local load (particle count or weight) over the mean load;
    1 is a perfect balance."""
    mean = global_sum(comm, float(load)) / comm.size
    peak = global_max(comm, [float(load)])
    return float(peak / mean) if mean > 0 else 1.0
