"""Global reductions over all ranks, safe on ranks that hold no particles.

Every convergence test, time step and norm goes through these helpers, so that no rank
ever judges on its own data alone and every rank gets the same answer.
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI


def _allreduce_scalar(comm: MPI.Comm, value: float, op) -> float:
    # Buffer-based Allreduce: the lowercase, pickling form costs several times more
    # and CG calls this twice per iteration.
    out = np.empty(1, dtype=np.float64)
    comm.Allreduce(np.array([value], dtype=np.float64), out, op=op)
    return float(out[0])


def global_sum(comm: MPI.Comm, x) -> float | np.ndarray:
    """Sum of ``x`` (a scalar, or an array summed elementwise) over all ranks."""
    a = np.asarray(x, dtype=np.float64)
    out = np.empty_like(a)
    comm.Allreduce(np.ascontiguousarray(a), out, op=MPI.SUM)
    return float(out) if out.ndim == 0 else out


def global_count(comm: MPI.Comm, n: int) -> int:
    """Sum of a local integer count over all ranks (exact, in int64)."""
    out = np.zeros(1, dtype=np.int64)
    comm.Allreduce(np.array([n], dtype=np.int64), out, op=MPI.SUM)
    return int(out[0])


def global_max(comm: MPI.Comm, data, empty: float = -np.inf) -> float:
    """Largest value of ``data`` over all ranks; a rank with no data counts as ``empty``."""
    a = np.asarray(data, dtype=np.float64)
    local = float(a.max()) if a.size else float(empty)
    return _allreduce_scalar(comm, local, MPI.MAX)


def global_min(comm: MPI.Comm, data, empty: float = np.inf) -> float:
    """Smallest value of ``data`` over all ranks; a rank with no data counts as ``empty``."""
    a = np.asarray(data, dtype=np.float64)
    local = float(a.min()) if a.size else float(empty)
    return _allreduce_scalar(comm, local, MPI.MIN)


def global_dot(comm: MPI.Comm, a: np.ndarray, b: np.ndarray) -> float:
    """Euclidean inner product of two distributed vectors (owned entries only)."""
    local = float(np.vdot(a.ravel(), b.ravel())) if a.size else 0.0
    return _allreduce_scalar(comm, local, MPI.SUM)


def global_norm(comm: MPI.Comm, a: np.ndarray) -> float:
    """Euclidean norm of a distributed vector."""
    return float(np.sqrt(global_dot(comm, a, a)))


def global_concatenate(comm: MPI.Comm, a: np.ndarray) -> np.ndarray:
    """The rows of ``a`` of every rank, in rank order, on every rank (for small sets:
    the fibres of a run, a few numbers per rank; it goes through pickling)."""
    parts = comm.allgather(np.ascontiguousarray(a))
    return np.concatenate(parts, axis=0)


def global_rows(comm: MPI.Comm, x) -> np.ndarray:
    """Every rank's ``x`` (a small array of the same shape and dtype on every rank),
    stacked in rank order: shape ``(size, *x.shape)``. One Allgather, so several
    sums and maxima (and which rank holds what) come out of a single collective."""
    a = np.ascontiguousarray(x)
    out = np.empty((comm.size, *a.shape), dtype=a.dtype)
    comm.Allgather(a, out)
    return out
