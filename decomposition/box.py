"""The domain box: bounds and which axes are periodic."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Box:
    """An axis-aligned box ``lo <= x < hi`` in ``dim`` dimensions.

    Along a periodic axis a position is taken modulo the length ``hi - lo``; along
    the others the box only bounds the decomposition (particles outside it belong to
    the first or last slab).
    """

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    periodic: tuple[bool, ...] = field(default=())

    def __post_init__(self):
        lo = tuple(float(v) for v in self.lo)
        hi = tuple(float(v) for v in self.hi)
        per = tuple(bool(v) for v in self.periodic) or (False,) * len(lo)
        if not (len(lo) == len(hi) == len(per)) or len(lo) == 0:
            raise ValueError(f"box lo {lo}, hi {hi} and periodic {per} must have one entry per axis")
        for a, (l, h) in enumerate(zip(lo, hi)):
            if not np.isfinite(l) or not np.isfinite(h) or h <= l:
                raise ValueError(f"box axis {a}: need finite lo < hi, got lo={l}, hi={h}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "periodic", per)

    @property
    def dim(self) -> int:
        return len(self.lo)

    @property
    def length(self) -> np.ndarray:
        return np.subtract(self.hi, self.lo)

    def wrap_shift(self, x: np.ndarray) -> np.ndarray:
        """The shift (a multiple of the box length on periodic axes, 0 elsewhere) that
        brings each position ``x`` (n, dim) into ``[lo, hi)``."""
        x = np.asarray(x, dtype=np.float64)
        shift = np.zeros_like(x)
        lo = np.asarray(self.lo)
        length = self.length
        for a in range(self.dim):
            if self.periodic[a]:
                shift[:, a] = -np.floor((x[:, a] - lo[a]) / length[a]) * length[a]
        return shift

    def wrap(self, x: np.ndarray) -> np.ndarray:
        """Positions brought into the box along the periodic axes."""
        x = np.asarray(x, dtype=np.float64)
        w = x + self.wrap_shift(x)
        # floor() can leave a value equal to hi by rounding; hi belongs to the next image.
        for a in range(self.dim):
            if self.periodic[a]:
                w[:, a] = np.where(w[:, a] >= self.hi[a], self.lo[a], w[:, a])
        return w

    def image_shift(self, d: np.ndarray) -> np.ndarray:
        """The multiple of the box length to add to separations ``d`` (n, dim) on
        periodic axes to bring them to their nearest image (0 on other axes)."""
        d = np.asarray(d, dtype=np.float64)
        shift = np.zeros_like(d)
        length = self.length
        for a in range(self.dim):
            if self.periodic[a]:
                shift[..., a] = -np.round(d[..., a] / length[a]) * length[a]
        return shift

    def minimum_image(self, d: np.ndarray) -> np.ndarray:
        """Separation vectors ``d`` (n, dim) reduced to their nearest periodic image."""
        return np.asarray(d, dtype=np.float64) + self.image_shift(d)
