"""A set of particles as named, equally long numpy arrays (struct of arrays).

Every set carries two bookkeeping fields besides the caller's own:

``id``
    a global id per particle (int64), unique over all ranks;
``group``
    a group id (int64), ``-1`` for a particle that belongs to no group. The members of
    one group (the two ends of a fibre, say) always live on the same rank.

The container is physics-free: it knows nothing of what the fields mean, only that
the first axis of every array runs over the particles.
"""
from __future__ import annotations

from collections.abc import Iterator, Mapping

import numpy as np

ID = "id"
GROUP = "group"
NO_GROUP = -1


class ParticleSet:
    """Named arrays that share their first axis.

    Parameters
    ----------
    fields
        name -> array; every array must have the same length along axis 0.
        ``id`` is required; ``group`` defaults to all ``-1``.
    """

    __slots__ = ("_fields",)

    def __init__(self, fields: Mapping[str, np.ndarray]):
        if ID not in fields:
            raise ValueError("a ParticleSet needs an 'id' field (global particle ids)")
        arrays = {name: np.ascontiguousarray(a) for name, a in fields.items()}
        n = len(arrays[ID])
        if GROUP not in arrays:
            arrays[GROUP] = np.full(n, NO_GROUP, dtype=np.int64)
        for name, a in arrays.items():
            if a.ndim == 0 or len(a) != n:
                raise ValueError(
                    f"field {name!r} has length {len(a) if a.ndim else 'scalar'}, "
                    f"expected {n} (the length of 'id')"
                )
        arrays[ID] = arrays[ID].astype(np.int64, copy=False)
        arrays[GROUP] = arrays[GROUP].astype(np.int64, copy=False)
        self._fields = arrays

    # -- access -------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._fields[ID])

    def __getitem__(self, name: str) -> np.ndarray:
        return self._fields[name]

    def __setitem__(self, name: str, value: np.ndarray) -> None:
        value = np.ascontiguousarray(value)
        if value.ndim == 0 or len(value) != len(self):
            raise ValueError(f"field {name!r} must have length {len(self)}")
        self._fields[name] = value

    def __contains__(self, name: str) -> bool:
        return name in self._fields

    def __iter__(self) -> Iterator[str]:
        return iter(self._fields)

    @property
    def names(self) -> list[str]:
        return list(self._fields)

    @property
    def ids(self) -> np.ndarray:
        return self._fields[ID]

    @property
    def groups(self) -> np.ndarray:
        return self._fields[GROUP]

    def items(self):
        return self._fields.items()

    # -- building -----------------------------------------------------------------
    def take(self, index: np.ndarray) -> "ParticleSet":
        """The particles at ``index`` (integer indices or a boolean mask), copied."""
        return ParticleSet({k: v[index] for k, v in self._fields.items()})

    def split(self, n: int) -> tuple["ParticleSet", "ParticleSet"]:
        """The first ``n`` particles and the rest, as views of these arrays (no copy):
        for a caller that builds new arrays rather than writing into these."""
        return (ParticleSet({k: v[:n] for k, v in self._fields.items()}),
                ParticleSet({k: v[n:] for k, v in self._fields.items()}))

    def empty_like(self, n: int = 0) -> "ParticleSet":
        """A set of ``n`` zeroed particles with the same fields, dtypes and shapes."""
        return ParticleSet(
            {k: np.zeros((n,) + v.shape[1:], dtype=v.dtype) for k, v in self._fields.items()}
        )

    @staticmethod
    def concatenate(sets: list["ParticleSet"]) -> "ParticleSet":
        """The sets one after the other; all must have the same field names."""
        if not sets:
            raise ValueError("nothing to concatenate")
        names = sets[0].names
        for s in sets[1:]:
            if set(s.names) != set(names):
                raise ValueError(f"field names differ: {sorted(names)} vs {sorted(s.names)}")
        return ParticleSet({k: np.concatenate([s[k] for s in sets]) for k in names})

    # -- packing for transport ----------------------------------------------------
    def record_dtype(self) -> np.dtype:
        """One structured dtype holding a particle's values of every field."""
        return record_dtype(self._fields)

    def pack(self, index: np.ndarray | None = None) -> np.ndarray:
        """The particles (all, or at ``index``) as one structured record array."""
        return pack(self._fields, index)

    def unpack_like(self, records: np.ndarray) -> "ParticleSet":
        """A ParticleSet from records packed by a set with these fields."""
        return ParticleSet(unpack(records))

    def __repr__(self) -> str:
        shapes = ", ".join(f"{k}{list(v.shape[1:]) or ''}:{v.dtype}" for k, v in self.items())
        return f"ParticleSet(n={len(self)}; {shapes})"


def record_dtype(fields: Mapping[str, np.ndarray]) -> np.dtype:
    """A structured dtype with one member per field (its dtype and trailing shape)."""
    return np.dtype([(k, v.dtype, v.shape[1:]) for k, v in fields.items()])


def pack(fields: Mapping[str, np.ndarray], index: np.ndarray | None = None) -> np.ndarray:
    """Fields (all rows, or the rows at ``index``) interleaved into one record array."""
    dt = record_dtype(fields)
    n = len(next(iter(fields.values()))) if index is None else len(index)
    out = np.empty(n, dtype=dt)
    for k, v in fields.items():
        out[k] = v if index is None else v[index]
    return out


def unpack(records: np.ndarray) -> dict[str, np.ndarray]:
    """The fields of a record array, as contiguous arrays."""
    return {k: np.ascontiguousarray(records[k]) for k in records.dtype.names}
