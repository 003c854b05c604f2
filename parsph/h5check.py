"""Checking the HDF5 files a command is given before it reads them.

A checkpoint given to ``parsph run --restart`` and the snapshots and final state read by
``export-vtk``, ``render`` and ``orientation`` may be missing, truncated (a write that
did not finish, a partial copy), not HDF5 at all, written by something else, or of
another format version. Each of these gets an :class:`H5FileError` whose one-line
message names the file and says what is wrong, instead of an exception from deep inside
h5py. The checks read the file's structure (groups, datasets, shapes, attributes) and,
for a checkpoint, its particle ids; they run serially, on one rank (a restart checks on
rank 0 and tells the others).
"""
from __future__ import annotations

import contextlib
import json
import re
from collections.abc import Iterable, Iterator
from pathlib import Path

import h5py
import numpy as np

__all__ = ["H5FileError", "check_checkpoint", "check_snapshot", "open_h5", "reading"]

#: the attributes and datasets a snapshot (and ``final_state.h5``) must have; every
#: per-particle dataset has one row per particle
SNAPSHOT_ATTRS = ("time_s", "step", "particles")
SNAPSHOT_DATASETS = {"x": (3,), "v": (3,), "kind": (), "id": ()}
#: the file attributes, particle datasets and run datasets of a checkpoint
CHECKPOINT_ATTRS = ("format", "config", "time_s", "step", "particles", "ranks", "rho0", "wall_s",
                    "restarts", "schedule", "extra", "rng", "box_lo", "box_hi", "box_periodic",
                    "slab_axis", "slab_cuts")
CHECKPOINT_JSON_ATTRS = ("schedule", "extra", "rng")
CHECKPOINT_FIELDS = {"x": (3,), "v": (3,), "id": (), "kind": ()}
CHECKPOINT_RUN = ("run/pressure_iterations", "run/viscous_iterations", "run/history_json")


class H5FileError(Exception):
    """An input file that cannot be read as what it should be; one line naming it."""


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def open_h5(path) -> h5py.File:
    """Open ``path`` read-only (serially), or raise H5FileError saying why it cannot be:
    missing, not a file, unreadable, empty, not HDF5 (no HDF5 signature), truncated
    (shorter than the end of file its superblock records), or otherwise damaged."""
    path = Path(path)
    if not path.exists():
        raise H5FileError(f"{path}: no such file")
    if not path.is_file():
        raise H5FileError(f"{path}: not a file")
    try:
        size = path.stat().st_size
        with open(path, "rb"):
            pass
    except OSError as e:
        raise H5FileError(f"{path}: cannot read it ({e.strerror or e})") from None
    if size == 0:
        raise H5FileError(f"{path}: empty (0 bytes), not an HDF5 file")
    try:
        hdf5 = h5py.is_hdf5(str(path))
    except OSError:
        hdf5 = False
    if not hdf5:
        raise H5FileError(f"{path}: not an HDF5 file (no HDF5 signature in its {size} bytes)")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        m = re.search(r"truncated file: eof = (\d+).*stored_eof = (\d+)", str(e))
        if m:
            raise H5FileError(f"{path}: truncated: {m.group(1)} of the {m.group(2)} bytes its "
                              f"HDF5 header records (a write that did not finish, or a partial "
                              f"copy)") from None
        raise H5FileError(f"{path}: a damaged HDF5 file ({_first_line(e)})") from None


@contextlib.contextmanager
def reading(path, what: str = "its data") -> Iterator[None]:
    """Turn an error of h5py while reading ``path`` into H5FileError (a file whose
    header opened but whose metadata or data further in is damaged)."""
    try:
        yield
    except H5FileError:
        raise
    except (OSError, KeyError, RuntimeError, ValueError, TypeError) as e:
        raise H5FileError(f"{path}: damaged: cannot read {what} ({_first_line(e)})") from None


def _require_attrs(obj, path, names: Iterable[str], where: str = "") -> None:
    for name in names:
        if name not in obj.attrs:
            raise H5FileError(f"{path}: no attribute {name!r}{where}; not a complete parsph file")


def _require_rows(f: h5py.File, path, name: str, tail: tuple, rows: int, what: str) -> h5py.Dataset:
    if name not in f or not isinstance(f[name], h5py.Dataset):
        raise H5FileError(f"{path}: no dataset {name!r}; not a complete parsph {what}")
    d = f[name]
    want = (rows, *tail)
    if d.shape != want:
        raise H5FileError(f"{path}: dataset {name!r} has shape {d.shape}, expected {want} "
                          f"(one row per particle)")
    return d


def check_snapshot(path, f: h5py.File | None = None) -> int:
    """Check that ``path`` is a snapshot (or a final state) that can be read: the file
    attributes of :data:`SNAPSHOT_ATTRS`, the datasets of :data:`SNAPSHOT_DATASETS` with
    one row per particle, and a ``fibres`` group with ``ends`` (nf, 2) when it has one.
    Returns the particle count. Raises H5FileError."""
    if f is None:
        with open_h5(path) as f:
            return check_snapshot(path, f)
    with reading(path, "its structure"):
        _require_attrs(f, path, SNAPSHOT_ATTRS)
        n = int(np.asarray(f.attrs["particles"]).ravel()[0])
        for name, tail in SNAPSHOT_DATASETS.items():
            _require_rows(f, path, name, tail, n, "snapshot")
        if "fibres" in f and "ends" in f["fibres"]:
            ends = f["fibres/ends"]
            if ends.ndim != 2 or ends.shape[1] != 2:
                raise H5FileError(f"{path}: dataset 'fibres/ends' has shape {ends.shape}, "
                                  f"expected (fibres, 2)")
    return n


def check_checkpoint(path) -> dict:
    """Check that ``path`` is a checkpoint this parsph can restart from: its format
    version, every attribute of :data:`CHECKPOINT_ATTRS` (the JSON ones parse), the
    particle fields listed in ``particles/fields`` with one row per particle, rank
    offsets that add up, particle ids exactly 0..n-1, and the run's lists.

    Returns
    -------
    dict
        ``particles``, ``ranks``, ``step``, ``time_s`` and the ``schedule``.

    Raises
    ------
    H5FileError
    """
    from .checkpoint import FORMAT

    with open_h5(path) as f, reading(path, "its structure"):
        if "format" not in f.attrs:
            raise H5FileError(f"{path}: no attribute 'format'; not a parsph checkpoint")
        fmt = np.asarray(f.attrs["format"]).ravel()
        if fmt.size != 1 or not np.issubdtype(fmt.dtype, np.integer) or int(fmt[0]) != FORMAT:
            shown = fmt[0].item() if fmt.size == 1 else fmt.tolist()
            raise H5FileError(f"{path}: checkpoint format {shown!r}, this parsph reads "
                              f"format {FORMAT}")
        _require_attrs(f, path, CHECKPOINT_ATTRS)
        for name in CHECKPOINT_JSON_ATTRS:
            try:
                json.loads(f.attrs[name])
            except (TypeError, ValueError):
                raise H5FileError(f"{path}: attribute {name!r} is not valid JSON") from None
        n, ranks = int(f.attrs["particles"]), int(f.attrs["ranks"])
        if "particles" not in f or not isinstance(f["particles"], h5py.Group):
            raise H5FileError(f"{path}: no group 'particles'; not a complete parsph checkpoint")
        g = f["particles"]
        _require_attrs(g, path, ["fields"], " of group 'particles'")
        try:
            names = json.loads(g.attrs["fields"])
        except (TypeError, ValueError):
            raise H5FileError(f"{path}: attribute 'fields' of group 'particles' is not valid "
                              f"JSON") from None
        for name in CHECKPOINT_FIELDS:
            if name not in names:
                raise H5FileError(f"{path}: the particles have no field {name!r}")
        for name in names:
            key = f"particles/{name}"
            tail = CHECKPOINT_FIELDS.get(name, g[name].shape[1:] if name in g else ())
            _require_rows(f, path, key, tail, n, "checkpoint")
        offsets = _require_rows(f, path, "particles/rank_offsets", (), ranks + 1, "checkpoint")[()]
        if offsets[0] != 0 or offsets[-1] != n or np.any(np.diff(offsets) < 0):
            raise H5FileError(f"{path}: 'particles/rank_offsets' {offsets.tolist()} do not split "
                              f"{n} particles over {ranks} ranks")
        for name in CHECKPOINT_RUN:
            if name not in f or not isinstance(f[name], h5py.Dataset):
                raise H5FileError(f"{path}: no dataset {name!r}; not a complete parsph checkpoint")
    with open_h5(path) as f, reading(path, "the particle ids"):
        ids = f["particles/id"][()]
        if not np.array_equal(np.sort(ids), np.arange(n)):
            raise H5FileError(f"{path}: the particle ids are not exactly 0..{n - 1}")
        return {"particles": n, "ranks": ranks, "step": int(f.attrs["step"]),
                "time_s": float(f.attrs["time_s"]), "schedule": json.loads(f.attrs["schedule"])}

