r"""Pockets of the pressure system: unknowns with no path through it to a known pressure.

The pressure Poisson system (:func:`parsph.isph._pressure`) couples each unknown row to
its neighbours; it is positive definite only where every connected part of it touches a
known pressure: a free-surface particle (p = 0 on it, or beyond it through its Robin
row) or a wall released under suction. A part that touches none is a Neumann problem of
its own, singular, and solvable only if its right-hand side sums to zero; the CG then
diverges. It happens when the mix is pushed into a wall where no other mix reaches: in
the L-box at 10 mm two particles of the skin on the leg's back wall, a spacing deep
among its wall particles, formed such a pocket with the 66 walls around them, and the
pressure CG diverged at 38 s (docs/slump-notes.md, L-box). This module finds those parts, to name
them in the failure message; it is called only when the pressure CG has failed.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .kinds import WALL
from .compiled import use_compiled


@njit(cache=True)
def spread_marks(offsets, indices, unknown_a, marked_a):
    """Marks, in place, every unknown owned row joined to a marked row (owned or ghost)
    through unknown rows of the neighbour lists ``offsets``, ``indices`` (owned rows,
    columns over the owned particles and then the ghosts). An unknown row with a known
    neighbour (p = 0 there) is marked first. Returns the number of owned rows marked."""
    n = len(offsets) - 1
    stack = np.empty(n, np.int64)
    top = 0
    for i in range(n):
        if not unknown_a[i]:
            continue
        if not marked_a[i]:
            for k in range(offsets[i], offsets[i + 1]):
                j = indices[k]
                if not unknown_a[j] or (j >= n and marked_a[j]):
                    marked_a[i] = True
                    break
        if marked_a[i]:
            stack[top] = i
            top += 1
    while top > 0:
        top -= 1
        i = stack[top]
        for k in range(offsets[i], offsets[i + 1]):
            j = indices[k]
            if j < n and unknown_a[j] and not marked_a[j]:
                marked_a[j] = True
                stack[top] = j
                top += 1
    count = 0
    for i in range(n):
        count += marked_a[i]
    return count


def ungrounded(offsets, indices, unknown_a, grounded, dist) -> np.ndarray:
    """The owned unknown rows with no path through the unknowns to a known pressure or
    to a row of ``grounded`` (the Robin rows of the surface, which carry their own
    condition). Collective: the marks spread on each rank, then cross the slab faces
    through the halo, until no rank marks another row."""
    n = len(offsets) - 1
    marked = np.asarray(unknown_a[:n] & grounded, dtype=bool)
    total = -1
    while True:
        marked_a = np.concatenate([marked, dist.refresh(marked.astype(np.int8)).astype(bool)])
        now = dist.count(int(spread_marks(offsets, indices, unknown_a, marked_a)))
        marked = marked_a[:n]
        if now == total:
            return unknown_a[:n] & ~marked
        total = now


def describe(pocket: np.ndarray, x: np.ndarray, kind: np.ndarray, dist) -> str:
    """One sentence on the pockets ``pocket`` (a mask over the owned particles with
    positions ``x`` and kinds ``kind``) for the failure message, or "" when there are
    none: how many particles, how many of them the mix, and the box they lie in (m).
    Collective."""
    count = dist.count(int(pocket.sum()))
    if not count:
        return ""
    mix = pocket & (kind != WALL)
    n_mix = dist.count(int(mix.sum()))
    where = x[mix] if n_mix else x[pocket]
    lo = [dist.min(where[:, a]) for a in range(3)]
    hi = [dist.max(where[:, a]) for a in range(3)]
    box = ", ".join(f"{name} {a:.4g} to {b:.4g}" for name, a, b in zip("xyz", lo, hi))
    return (f"{count} particle(s) of the pressure system, {n_mix} of them the mix, have no path "
            f"through it to the free surface ({'the mix' if n_mix else 'they'} at {box} m): a "
            f"part with no pressure reference, whose system is singular")


# the kernels compiled ahead of time, where they are built from these sources
use_compiled(globals())
