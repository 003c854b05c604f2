"""Neighbour lists kept over several steps: Verlet lists with a skin (Verlet 1967).

A step needs the pairs closer than the kernel support 2h. A search of radius 2h + s
(the skin s) finds those and every pair that can come within 2h while no particle
moves by more than s/2 from where the search saw it (the triangle inequality). Until
then a step keeps the candidates within 2h (:func:`parsph.neighbours.filter_neighbours`),
which gives the pairs and the distances of a fresh search; only the order of a row's
pairs may differ, so sums change by rounding alone. The search, the halo (built
``2h + s`` wide, so that it holds every ghost such a pair needs), the choice of the
walls that take part in the step (:func:`parsph.isph.active_particles`, with the same
reach) and the migration are made only when the lists are renewed: once some particle
on some rank has moved by s/2, when a particle has crossed a periodic face (so that
the migration wraps it back into the box), and whenever the run reorders its particles
(:meth:`VerletLists.clear`).

Between renewals a particle may stand up to s/2 beyond its slab's face; its owner keeps
it, and the halo of the search still brings it to the ranks that need it.

The wider search costs more than the search of 2h, and the filter comes on top, so the
lists pay only if they serve several steps. A step searches with the skin only when the
last step's largest speed says that the lists would serve at least ``MIN_STEPS``
steps, s/2 >= MIN_STEPS |u|max dt; otherwise it searches 2h as without the lists
(and migrates). Measured on one core on a jittered lattice (125,000 points, a dense
block), a search of 2h + 0.5 dx took 1.6 times one of 2h and the filter 0.6 of one,
so there the lists break even after about 3 steps; in the thin late spread of a slump
the filter costs about a fifth of a plain step's search (docs/performance-log.md). During
the slump's lift a particle crosses a quarter of a spacing a step, and the step is the
plain one.
"""
from __future__ import annotations

import numpy as np

from .operators import row_norms

#: fewest steps the lists must be expected to serve for a step to search with the skin.
#: In a late slump's thin layer the filter costs about a fifth of a plain search, so
#: there 2 steps pay for the wider search; from Mix 1's 20 s state to 24 s on 2 ranks
#: (201 steps) 25 searches against 61 with 4, the neighbour phase 4.1 to 5.0 s
#: against 5.3 to 6.3 s (docs/performance-log.md)
MIN_STEPS = 2


class VerletLists:
    """The candidate lists of the last search and what a step needs to reuse them.

    ``skin_m``: the skin s, m. A step with :attr:`ready` false searches and calls
    :meth:`keep`; :meth:`expired` (collective) says after each step whether the next
    one must search again."""

    def __init__(self, skin_m: float):
        if not skin_m > 0:
            raise ValueError(f"the skin must be positive, got {skin_m} m")
        self.skin_m = float(skin_m)
        #: the largest speed of the last step, m/s (none yet: the first step searches 2h)
        self.last_speed = np.inf
        self.clear()

    def worth(self, dt: float) -> bool:
        """Whether a search with the skin is expected to serve at least MIN_STEPS steps
        of ``dt`` at the last step's largest speed (the same on every rank)."""
        return 0.5 * self.skin_m >= MIN_STEPS * self.last_speed * dt

    def clear(self) -> None:
        """Forget the lists: the next step searches (after a reordering of the
        particles, a migration, a restart)."""
        self.ready = False
        self.halo = None
        self.offsets = self.indices = self.x_ref = None
        self.n_active = 0

    def keep(self, offsets: np.ndarray, indices: np.ndarray, halo, n_active: int,
             x_ref: np.ndarray) -> None:
        """Keep a search: its CSR candidate lists (rows of the ``n_active`` particles
        that take part in the step, indices into those followed by the ghosts of
        ``halo``), and ``x_ref``, the positions of all owned particles it saw (the
        active ones first, in the order the step returns them)."""
        self.offsets = offsets
        # int32 halves the kept candidates' memory (the step's own lists are int64)
        self.indices = indices.astype(np.int32) if len(x_ref) + halo.n_ghosts < 2**31 else indices
        self.halo, self.n_active, self.x_ref = halo, int(n_active), x_ref.copy()
        self.ready = True

    def expired(self, x: np.ndarray, dist) -> bool:
        """Whether the next step must search again (collective, one reduction): some
        particle has moved by more than half the skin since the search, or left the box
        across a periodic face."""
        if not self.ready:
            return True
        moved = float(row_norms(x - self.x_ref).max()) if len(x) else 0.0
        box = dist.box
        lo, hi = np.asarray(box.lo, float), np.asarray(box.hi, float)
        periodic = np.asarray(box.periodic, bool)
        crossed = bool(len(x) and np.any(((x < lo) | (x > hi))[:, periodic]))
        worst = dist.max(np.array([moved, np.inf if crossed else 0.0]), empty=0.0)
        return not worst <= 0.5 * self.skin_m
