"""Rows redistributed into contiguous blocks of a global key (for writing files by id).

Output laid out by global id (row k holds particle k) must not depend on which rank
owns which particle. Writing each rank's scattered ids straight into such a file makes
a point selection per rank; sending every row to the rank that owns its block of keys
first turns the write into one contiguous hyperslab per rank (the "rearranger" of
parallel I/O libraries), at the cost of one Alltoallv.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from mpi4py import MPI

from .exchange import alltoallv_records
from .particles import pack, unpack


def block_bounds(n: int, size: int, rank: int) -> tuple[int, int]:
    """The keys ``[lo, hi)`` of block ``rank`` when ``n`` keys are cut into ``size``
    nearly equal blocks (the first ``n % size`` blocks one longer)."""
    return rank * n // size, (rank + 1) * n // size


def block_owner(keys: np.ndarray, n: int, size: int) -> np.ndarray:
    """The block (rank) that holds each key of ``range(n)``."""
    keys = np.asarray(keys, dtype=np.int64)
    starts = np.array([block_bounds(n, size, r)[0] for r in range(size)] + [n], dtype=np.int64)
    return (np.searchsorted(starts, keys, side="right") - 1).astype(np.int64)


def to_key_blocks(comm: MPI.Comm, fields: Mapping[str, np.ndarray], key: np.ndarray,
                  n_keys: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Send every row of ``fields`` to the rank whose block of ``range(n_keys)`` holds
    its ``key``; return the rows this rank receives and their keys, sorted by key.

    Collective. Keys need not be unique (rows with equal keys keep the order of the
    sending ranks, then the order each sender held them). An empty rank takes part
    like any other.
    """
    key = np.asarray(key, dtype=np.int64)
    if key.size and (key.min() < 0 or key.max() >= n_keys):
        raise ValueError(f"keys must lie in [0, {n_keys}), got [{key.min()}, {key.max()}]")
    fields = {"__key__": key, **fields}
    dest = block_owner(key, n_keys, comm.size)
    recv = unpack(alltoallv_records(comm, pack(fields), dest))
    order = np.argsort(recv["__key__"], kind="stable")
    keys = recv.pop("__key__")[order]
    return {k: np.ascontiguousarray(v[order]) for k, v in recv.items()}, keys


def exscan_offset(comm: MPI.Comm, n: int) -> tuple[int, int]:
    """(the number of rows on the ranks before this one, the total over all ranks)."""
    counts = np.array(comm.allgather(int(n)), dtype=np.int64)
    return int(counts[:comm.rank].sum()), int(counts.sum())
