"""The one object that owns the parallel layout: communicator, box, slabs, halo."""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from . import reduce
from .box import Box
from .cg import CGResult, cg
from .halo import Halo
from .migration import migrate
from .particles import ParticleSet
from .slabs import Slabs, imbalance


class Distributor:
    """Owns the communicator, the slab decomposition and the current halo.

    A particle method asks it to migrate its particles, to build a halo of a given
    width, to refresh ghost values, and for global reductions; it never calls MPI
    itself. One rank is the same code path with no neighbours.

    Parameters
    ----------
    box
        the domain box and its periodic axes.
    axis
        the axis along which the box is cut into slabs.
    comm
        the communicator (default ``MPI.COMM_WORLD``).
    rebalance_threshold
        :meth:`rebalance` recomputes the cuts once max/mean load exceeds this.
    position
        the name of the position field in the particle sets.
    """

    def __init__(self, box: Box, axis: int = 0, comm: MPI.Comm | None = None,
                 rebalance_threshold: float = 1.1, position: str = "x"):
        self.comm = MPI.COMM_WORLD if comm is None else comm
        self.box = box
        self.slabs = Slabs(box, axis, self.comm.size)
        if not rebalance_threshold >= 1.0:
            raise ValueError(f"rebalance_threshold must be >= 1, got {rebalance_threshold}")
        self.rebalance_threshold = rebalance_threshold
        self.position = position
        self.halo: Halo | None = None

    @property
    def rank(self) -> int:
        return self.comm.rank

    @property
    def size(self) -> int:
        return self.comm.size

    @property
    def is_root(self) -> bool:
        return self.comm.rank == 0

    # -- particles ------------------------------------------------------------------
    def migrate(self, particles: ParticleSet) -> ParticleSet:
        """Send every particle (and group) to the rank that owns its anchor now."""
        self.halo = None
        return migrate(self.comm, particles, self.slabs, self.position)

    def rebalance(self, particles: ParticleSet, weights: np.ndarray | None = None,
                  force: bool = False) -> tuple[ParticleSet, bool]:
        """Recompute the cuts from the global quantiles of the (weighted) load when the
        imbalance exceeds the threshold (or when ``force``), then migrate.
        Returns the owned particles and whether the cuts moved."""
        load = len(particles) if weights is None else float(np.sum(weights))
        if not force and imbalance(self.comm, load) <= self.rebalance_threshold:
            return particles, False
        coord = particles[self.position][:, self.slabs.axis]
        self.slabs = self.slabs.rebalanced(self.comm, coord, weights)
        return self.migrate(particles), True

    def imbalance(self, particles: ParticleSet) -> float:
        """max over ranks of the particle count over the mean count."""
        return imbalance(self.comm, len(particles))

    # -- halo -------------------------------------------------------------------------
    def build_halo(self, particles: ParticleSet, width: float) -> Halo:
        """Find the ghosts of this configuration and keep the send lists (collective)."""
        self.halo = Halo.build(self.comm, particles, self.slabs, width, self.position)
        return self.halo

    def _need_halo(self) -> Halo:
        if self.halo is None:
            raise RuntimeError("no halo: call build_halo() after the last migrate()")
        return self.halo

    def ghosts(self, particles: ParticleSet, names: list[str] | None = None) -> ParticleSet:
        """The ghost particles with the fields ``names`` (default all), collective."""
        return self._need_halo().ghosts(particles, names)

    def refresh(self, values: np.ndarray) -> np.ndarray:
        """Fresh ghost values of one owned field (collective)."""
        return self._need_halo().exchange(values)

    # -- reductions and solvers --------------------------------------------------------
    def sum(self, x):
        return reduce.global_sum(self.comm, x)

    def count(self, n: int) -> int:
        return reduce.global_count(self.comm, n)

    def max(self, data, empty: float = -np.inf) -> float:
        return reduce.global_max(self.comm, data, empty)

    def min(self, data, empty: float = np.inf) -> float:
        return reduce.global_min(self.comm, data, empty)

    def concatenate(self, a: np.ndarray) -> np.ndarray:
        return reduce.global_concatenate(self.comm, a)

    def rows(self, x) -> np.ndarray:
        """Every rank's small array ``x``, stacked in rank order (one Allgather)."""
        return reduce.global_rows(self.comm, x)

    def dot(self, a: np.ndarray, b: np.ndarray) -> float:
        return reduce.global_dot(self.comm, a, b)

    def norm(self, a: np.ndarray) -> float:
        return reduce.global_norm(self.comm, a)

    def cg(self, matvec, b, subset=None, **kwargs) -> CGResult:
        """:func:`decomposition.cg.cg` with this distributor's halo as the refresh.
        ``subset`` (bool, over the owned entries followed by the ghosts of the halo)
        solves over some of the particles: the vectors then hold the subset's owned
        entries, in order, and ``matvec`` gets them followed by the subset's ghosts."""
        if self.halo is None or self.halo.n_ghosts + self.halo.n_sent == 0:
            return cg(self.comm, matvec, b, refresh=None, **kwargs)
        if subset is None:
            return cg(self.comm, matvec, b, refresh=self.refresh, **kwargs)
        n = len(subset) - self.halo.n_ghosts
        return cg(self.comm, matvec, b, refresh=self.halo.restricted(subset[:n], subset[n:]).exchange, **kwargs)
