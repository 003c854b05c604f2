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

from .exchange import SparseExchange, alltoallv_records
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


def to_dense_block(comm: MPI.Comm, fields: Mapping[str, np.ndarray], key: np.ndarray,
                   n_keys: int) -> dict[str, np.ndarray]:
    """For keys that are ``0 .. n_keys - 1`` over all ranks, each exactly once: this
    rank's block ``[lo, hi)`` of :func:`block_bounds`, with row ``k - lo`` of every
    field holding the row of key ``k``. The same rows as :func:`to_key_blocks`, which
    any keys may use, in less time: the rows are grouped by destination with a radix
    sort, each field goes as it is (no records to pack and unpack), and the receiver
    puts each row in its place instead of sorting the keys. For a slump's snapshot
    (98,728 rows, 9 fields) 12 against 42 ms on 2 ranks, 20 against 73 ms on 1; with
    one message per field, ranks that share a core wait longer (3 ranks on 2 cores: 97
    against 73 ms).

    Collective. Raises ValueError on every rank when the keys are not exactly
    ``0 .. n_keys - 1``."""
    key = np.asarray(key, dtype=np.int64)
    inside = not key.size or (key.min() >= 0 and key.max() < n_keys)
    if not comm.allreduce(bool(inside), op=MPI.LAND):
        raise ValueError(f"keys are not exactly 0..{n_keys - 1}: some lie outside")
    size = comm.size
    dest = block_owner(key, n_keys, size)
    # a small integer type makes numpy's stable sort a radix sort
    order = np.argsort(dest.astype(np.min_scalar_type(size)), kind="stable")
    ex = SparseExchange(comm, np.bincount(dest, minlength=size))
    lo, hi = block_bounds(n_keys, size, comm.rank)
    place = ex.run(key[order]) - lo
    filled = np.zeros(hi - lo, dtype=bool)
    filled[place] = True
    dense = len(place) == hi - lo and bool(filled.all())
    if not comm.allreduce(dense, op=MPI.LAND):
        raise ValueError(f"keys are not exactly 0..{n_keys - 1}: some are missing or repeated")
    out = {}
    for name, a in fields.items():
        rows = ex.run(np.asarray(a)[order])
        block = np.empty_like(rows)
        block[place] = rows
        out[name] = block
    return out


def exscan_offset(comm: MPI.Comm, n: int) -> tuple[int, int]:
    """(the number of rows on the ranks before this one, the total over all ranks)."""
    counts = np.array(comm.allgather(int(n)), dtype=np.int64)
    return int(counts[:comm.rank].sum()), int(counts.sum())
