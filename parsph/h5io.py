"""Parallel HDF5 helpers: collective row writes that every rank joins, also with no rows.

h5py's high-level ``dset[a:b] = data`` returns early on a rank whose selection is
empty, so that rank never enters the collective ``H5Dwrite`` and the ranks with data
wait for it for ever (an empty slab is an ordinary case here). :func:`write_rows` goes
through the low-level API with ``select_none`` instead, so every rank makes the call.
File and dataset creation and attributes are collective too: every rank must create the
same datasets with the same shapes and set the same attributes, in the same order.
"""
from __future__ import annotations

import subprocess
from functools import lru_cache
from pathlib import Path

import h5py
import numpy as np
from mpi4py import MPI

from decomposition.blocks import block_bounds, exscan_offset, to_dense_block

from . import __version__


def write_rows(dset: h5py.Dataset, start: int, data: np.ndarray) -> None:
    """Write ``data`` into rows ``start ... start + len(data) - 1`` of ``dset``,
    collectively (every rank of the file's communicator must call, with or without
    rows)."""
    if dset.size == 0:
        return  # nothing is allocated to write into (the same on every rank)
    data = np.ascontiguousarray(data, dtype=dset.dtype)
    n, tail = len(data), dset.shape[1:]
    fspace = dset.id.get_space()
    if n:
        fspace.select_hyperslab((start,) + (0,) * len(tail), (n,) + tail)
        mspace = h5py.h5s.create_simple(data.shape)
    else:
        fspace.select_none()
        data = np.zeros((1,) + tail, dtype=dset.dtype)
        mspace = h5py.h5s.create_simple(data.shape)
        mspace.select_none()
    dxpl = h5py.h5p.create(h5py.h5p.DATASET_XFER)
    if dset.file.driver == "mpio":
        dxpl.set_dxpl_mpio(h5py.h5fd.MPIO_COLLECTIVE)
    dset.id.write(mspace, fspace, data, dxpl=dxpl)


def create(group: h5py.Group, name: str, shape: tuple, dtype, unit: str | None = None,
           **attrs) -> h5py.Dataset:
    """A new dataset with its unit (and other attributes); collective."""
    d = group.create_dataset(name, shape=shape, dtype=dtype)
    if unit is not None:
        d.attrs["unit"] = unit
    for k, v in attrs.items():
        d.attrs[k] = v
    return d


def write_by_id(group: h5py.Group, fields: dict[str, tuple[np.ndarray, str]], ids: np.ndarray,
                n_total: int, comm: MPI.Comm) -> None:
    """Write per-particle arrays so that row k holds the particle with global id k.

    ``fields`` maps a dataset name to (this rank's array, unit). The rows are first
    sent to the rank that owns their block of ids
    (:func:`decomposition.blocks.to_dense_block`), which then writes one contiguous
    hyperslab per dataset: the file does not depend on the rank count.
    Collective. The ids over all ranks must be exactly ``0 .. n_total - 1``.
    """
    arrays = {k: a for k, (a, _) in fields.items()}
    try:
        blocks = to_dense_block(comm, arrays, ids, n_total)
    except ValueError:
        raise ValueError(f"particle ids are not exactly 0..{n_total - 1}: cannot lay the "
                         f"file out by id") from None
    lo, _ = block_bounds(n_total, comm.size, comm.rank)
    for name, (a, unit) in fields.items():
        d = create(group, name, (n_total,) + a.shape[1:], a.dtype, unit)
        write_rows(d, lo, blocks[name])


def write_concatenated(group: h5py.Group, name: str, data: np.ndarray, comm: MPI.Comm,
                       unit: str | None = None) -> tuple[int, int]:
    """Write the ranks' rows one after the other in rank order; returns (this rank's
    first row, the total). Collective; dtype and trailing shape equal on every rank."""
    start, total = exscan_offset(comm, len(data))
    d = create(group, name, (total,) + data.shape[1:], data.dtype, unit)
    write_rows(d, start, data)
    return start, total


@lru_cache(maxsize=1)
def _git_describe() -> str:
    here = Path(__file__).resolve().parent
    try:
        r = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=12"], cwd=here,
                           capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return ""
    return r.stdout.strip() if r.returncode == 0 else ""


def code_version(comm: MPI.Comm) -> str:
    """``parsph <version>`` and, in a git checkout, ``+g<commit>`` (``-dirty`` with local
    changes): rank 0's answer on every rank, so collective attributes agree."""
    text = None
    if comm.rank == 0:
        commit = _git_describe()
        text = __version__ + (f"+g{commit}" if commit else "")
    return comm.bcast(text, root=0)
