"""Reading the fibres of a finished run (``DIR/final_state.h5``), serially on one rank.

The file contract (written by the solver):

- per-particle datasets by global id (row k is particle k): ``x`` (n, 3) m, ``kind``
  (n,) int8 (0 fluid, 1 wall, 2 fibre end, 3 aggregate, :mod:`parsph.kinds`), ``group``
  (n,) int64 (the fibre a particle belongs to, -1 for none);
- a group ``fibres`` with ``ends`` (nf, 2) int64 particle ids and the attributes
  ``length_m``, ``diameter_m``, ``volume_fraction`` (the mix's) and
  ``volume_fraction_simulated`` (the share of the mix's volume the simulated fibres make
  up, which the section count is set against when the file has it);
- the file attribute ``spacing_m``.

When ``fibres/ends`` is missing the pairs are built from ``group`` (the two particles
of each group id >= 0, in id order). When ``length_m`` is missing it is the mean
end-to-end distance (the rigid-length constraint makes them all equal); when
``volume_fraction`` is missing it is estimated as nf L pi d_f^2 / 4 over the volume of
the concrete particles, count x dx^3. The diameter cannot be inferred and is required.
Every problem raises :class:`RunReadError` with a one-line message naming the file.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .h5check import H5FileError, open_h5, reading
from .kinds import WALL

__all__ = ["FibreState", "RunReadError", "load_fibres"]

FINAL_STATE = "final_state.h5"


class RunReadError(H5FileError):
    """A run directory that cannot be analysed; the message is one line."""


@dataclass(frozen=True)
class FibreState:
    """The fibres (and the particles around them) of a run's final state.

    Attributes
    ----------
    ends_a_m, ends_b_m : (nf, 3) arrays
        Positions of the two ends of each fibre (m).
    length_m, diameter_m, volume_fraction : float
    volume_fraction_source : str
        ``"file, of the simulated fibres"``, ``"file"`` or ``"estimated"`` (see the
        module notes).
    spacing_m : float or None
        Particle spacing dx (None when the file does not say).
    x_m : (n, 3) array, kind : (n,) int8 array
        Every particle, for the section area.
    path : Path
    """

    ends_a_m: np.ndarray
    ends_b_m: np.ndarray
    length_m: float
    diameter_m: float
    volume_fraction: float
    volume_fraction_source: str
    spacing_m: float | None
    x_m: np.ndarray
    kind: np.ndarray
    path: Path

    def __len__(self) -> int:
        return len(self.ends_a_m)

    @property
    def midpoints_m(self) -> np.ndarray:
        return 0.5 * (self.ends_a_m + self.ends_b_m)


def _pairs_from_groups(group: np.ndarray, path: Path) -> np.ndarray:
    ids = np.flatnonzero(group >= 0)
    if len(ids) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    order = np.lexsort((ids, group[ids]))  # by group, then by id
    ids = ids[order]
    g = group[ids]
    starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
    counts = np.diff(np.r_[starts, len(ids)])
    bad = np.flatnonzero(counts != 2)
    if len(bad):
        raise RunReadError(f"{path}: fibre group {int(g[starts[bad[0]]])} has "
                           f"{int(counts[bad[0]])} particle(s), expected 2")
    return np.column_stack([ids[starts], ids[starts + 1]]).astype(np.int64)


def _attr(obj, name: str):
    value = obj.attrs.get(name) if obj is not None else None
    if value is None:
        return None
    value = float(np.asarray(value).ravel()[0])
    return value if np.isfinite(value) else None


def load_fibres(run_dir) -> FibreState:
    """The fibres of ``run_dir/final_state.h5`` (or of that file given directly).

    Raises
    ------
    RunReadError
        The file is missing or unreadable, lacks ``x``, holds no fibres, or has no
        fibre diameter; the message is one line, naming the file.
    """
    p = Path(run_dir)
    path = p / FINAL_STATE if p.is_dir() else p
    if not path.is_file():
        where = f"{p} has no {FINAL_STATE}" if p.is_dir() else f"{path}: no such file or directory"
        raise RunReadError(where)
    try:
        f = open_h5(path)
    except H5FileError as e:
        raise RunReadError(str(e)) from None
    try:
        with f, reading(path):
            return _read_fibres(f, path)
    except RunReadError:
        raise
    except H5FileError as e:
        raise RunReadError(str(e)) from None


def _read_fibres(f, path: Path) -> FibreState:
    """The FibreState of an open final state (see :func:`load_fibres`)."""
    import h5py

    if "x" not in f:
        raise RunReadError(f"{path}: has no particle positions (dataset 'x')")
    x = np.asarray(f["x"][...], dtype=float)
    if x.ndim != 2 or x.shape[1] != 3:
        raise RunReadError(f"{path}: dataset 'x' has shape {x.shape}, expected (n, 3)")
    n = len(x)
    kind = np.asarray(f["kind"][...], dtype=np.int8) if "kind" in f else np.zeros(n, np.int8)
    fib = f["fibres"] if "fibres" in f and isinstance(f["fibres"], h5py.Group) else None
    if fib is not None and "ends" in fib:
        ends = np.asarray(fib["ends"][...], dtype=np.int64).reshape(-1, 2)
    elif "group" in f:
        ends = _pairs_from_groups(np.asarray(f["group"][...], dtype=np.int64), path)
    else:
        ends = np.zeros((0, 2), dtype=np.int64)
    if len(ends) == 0:
        raise RunReadError(f"{path}: holds no fibres (no 'fibres/ends' and no particle "
                           f"with a group id >= 0)")
    if ends.min() < 0 or ends.max() >= n:
        raise RunReadError(f"{path}: 'fibres/ends' refers to particle ids outside 0..{n - 1}")
    length = _attr(fib, "length_m")
    diameter = _attr(fib, "diameter_m")
    vf = _attr(fib, "volume_fraction")
    vf_simulated = _attr(fib, "volume_fraction_simulated")
    spacing = _attr(f, "spacing_m")
    a, b = x[ends[:, 0]], x[ends[:, 1]]
    if np.any(np.all(a == b, axis=1)):
        raise RunReadError(f"{path}: a fibre has both ends at the same point")
    if diameter is None or diameter <= 0:
        raise RunReadError(f"{path}: no fibre diameter (attribute 'diameter_m' of group 'fibres')")
    if length is None or length <= 0:
        length = float(np.mean(np.linalg.norm(b - a, axis=1)))
    source = "file"
    if vf_simulated is not None and vf_simulated > 0:
        vf, source = vf_simulated, "file, of the simulated fibres"
    elif vf is None or vf <= 0:
        concrete = int(np.sum(kind != WALL))
        if spacing is None or concrete == 0:
            vf, source = float("nan"), "unknown"
        else:
            vf = len(ends) * length * np.pi * diameter ** 2 / 4 / (concrete * spacing ** 3)
            source = "estimated"
    return FibreState(a, b, float(length), float(diameter), float(vf), source, spacing, x, kind, path)
