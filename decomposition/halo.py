"""Halos: ghost copies of the particles near a rank's slab, with kept send lists."""
from __future__ import annotations

import itertools

import numpy as np
from mpi4py import MPI

from .exchange import SparseExchange
from .groups import group_members
from .particles import ParticleSet, pack, unpack
from .slabs import Slabs


class Halo:
    """The ghosts of one rank for one particle configuration.

    A rank's region is its slab (the whole box across the decomposition axis), widened
    to hold every particle it owns (see :func:`regions`). It receives a ghost copy of
    every particle of another rank whose position lies within ``width`` of its region
    along the decomposition axis, and of every periodic image (of anyone's particle,
    its own included) that lies within ``width`` of its region along every axis on
    which the image is shifted; where one member of a
    group is sent, all members of that group are sent with the same image shift. A
    ghost's position is the image position, so the receiver needs no periodic logic.

    The send lists are kept: :meth:`exchange` refreshes any per-particle field (pressure
    during CG, say) with one message per neighbouring rank and no new search.

    Build with :meth:`Halo.build` (collective).
    """

    def __init__(self, comm, send_index, send_shift, pattern: SparseExchange, position: str):
        self.comm = comm
        self.send_index = send_index
        self.send_shift = send_shift
        self.pattern = pattern
        self.position = position

    @property
    def n_ghosts(self) -> int:
        return self.pattern.n_recv

    @property
    def n_sent(self) -> int:
        return self.pattern.n_send

    # -- construction -------------------------------------------------------------
    @classmethod
    def build(cls, comm: MPI.Comm, particles: ParticleSet, slabs: Slabs, width: float,
              position: str = "x") -> "Halo":
        box = slabs.box
        if not width > 0:
            raise ValueError(f"halo width must be positive, got {width}")
        length = box.length
        for a in range(box.dim):
            if box.periodic[a] and width > length[a]:
                raise ValueError(
                    f"halo width {width} exceeds the periodic length {length[a]} of axis {a}"
                )
        x = particles[position]
        region = regions(comm, x, slabs)
        entries_i, entries_r, entries_s, shifts = _candidates(x, slabs, width, comm.rank, region)
        entries_i, entries_r, entries_s = _close_groups(
            particles.groups, entries_i, entries_r, entries_s, len(shifts)
        )
        order = np.lexsort((entries_i, entries_s, entries_r))
        send_index = entries_i[order]
        dest = entries_r[order]
        send_shift = shifts[entries_s[order]]
        counts = np.bincount(dest, minlength=comm.size).astype(np.int64)
        halo = cls(comm, send_index, send_shift, SparseExchange(comm, counts), position)
        halo.regions = region
        return halo

    # -- refresh ------------------------------------------------------------------
    def exchange(self, values: np.ndarray) -> np.ndarray:
        """The ghosts' values of one owned field (any trailing shape), fresh from
        their owners. Values are copied as they are: positions need
        :meth:`exchange_positions`, which adds each ghost's image shift."""
        return self.pattern.run(np.ascontiguousarray(values)[self.send_index])

    def restricted(self, owned: np.ndarray, ghosts: np.ndarray) -> "Halo":
        """The halo of a subset of the particles, for fields that hold the subset alone:
        ``owned`` (bool over the owned particles) and ``ghosts`` (bool over the ghosts,
        the owners' ``owned`` as :meth:`exchange` brings it). Its :meth:`exchange` takes
        the owned subset's values, in order, and returns those of the subset's ghosts,
        what the exchange of the whole field gives at them, while sending the subset's
        rows alone (no whole field is filled, no row outside the subset travels).
        Local: every rank counts what it sends and receives itself."""
        owned, ghosts = np.asarray(owned, bool), np.asarray(ghosts, bool)
        size = self.comm.size
        keep = owned[self.send_index]
        dest = np.repeat(np.arange(size), self.pattern.send_counts)
        source = np.repeat(np.arange(size), self.pattern.recv_counts)
        pattern = SparseExchange(self.comm, np.bincount(dest[keep], minlength=size),
                                 np.bincount(source[ghosts], minlength=size))
        number = np.cumsum(owned) - 1
        return Halo(self.comm, number[self.send_index[keep]], self.send_shift[keep], pattern, self.position)

    def exchange_positions(self, x: np.ndarray) -> np.ndarray:
        """The ghosts' positions: owned positions plus each ghost's image shift."""
        return self.pattern.run(x[self.send_index] + self.send_shift)

    def ghosts(self, particles: ParticleSet, names: list[str] | None = None) -> ParticleSet:
        """The ghosts as a ParticleSet with the fields ``names`` (default: all) and
        ``id`` and ``group``, packed into one message per neighbour."""
        keep = particles.names if names is None else list(dict.fromkeys(["id", "group", *names]))
        fields = {k: particles[k] for k in keep}
        records = pack(fields, self.send_index)
        if self.position in records.dtype.names:
            records[self.position] += self.send_shift
        return ParticleSet(unpack(self.pattern.run(records)))


def regions(comm: MPI.Comm, x: np.ndarray, slabs: Slabs) -> np.ndarray:
    """The region of every rank, shape (ranks, dim, 2): its slab (the whole box across
    the decomposition axis) widened to hold every particle it owns. A group member can
    sit outside its slab, or outside the box on a periodic axis, by up to the group's
    extent, and its neighbours must still arrive."""
    box = slabs.box
    lo = np.array(box.lo, dtype=np.float64)
    hi = np.array(box.hi, dtype=np.float64)
    lo[slabs.axis], hi[slabs.axis] = slabs.interval(comm.rank)
    if len(x):
        # column by column (numpy's reduction along the first axis of an (n, 3) array
        # is 20 times slower)
        lo = np.minimum(lo, [x[:, a].min() for a in range(x.shape[1])])
        hi = np.maximum(hi, [x[:, a].max() for a in range(x.shape[1])])
    mine = np.stack([lo, hi], axis=1)
    allr = np.empty((comm.size,) + mine.shape)
    comm.Allgather(mine, allr)
    return allr


def _candidates(x: np.ndarray, slabs: Slabs, width: float, me: int, region: np.ndarray):
    """Every (local particle, destination rank, image shift) whose image lies within
    ``width`` of the destination's region, except a particle's own identity on itself.

    Along an axis that is neither the decomposition axis nor shifted, every rank's
    region spans the whole box, so no test is needed there.
    """
    box = slabs.box
    axis = slabs.axis
    length = box.length
    combos = list(itertools.product(*[(-1, 0, 1) if p else (0,) for p in box.periodic]))
    shifts = np.array(combos, dtype=np.float64).reshape(len(combos), box.dim) * length
    # the decomposition-axis extents of the regions are ordered like the slabs, but
    # widened ones may overlap: test every rank whose widened interval could hold c
    r_lo = region[:, axis, 0] - width
    r_hi = region[:, axis, 1] + width
    span_lo = np.minimum.accumulate(r_lo[::-1])[::-1]  # min over ranks >= r
    span_hi = np.maximum.accumulate(r_hi)             # max over ranks <= r
    out_i, out_r, out_s = [], [], []
    for s_index, combo in enumerate(combos):
        mask = np.ones(len(x), dtype=bool)
        for a, k in enumerate(combo):
            if k != 0 and a != axis:
                xa = x[:, a] + shifts[s_index, a]
                mask &= (xa >= region[:, a, 0].min() - width) & (xa < region[:, a, 1].max() + width)
        idx = np.flatnonzero(mask)
        if len(idx) == 0:
            continue
        c = x[idx, axis] + shifts[s_index, axis]
        # candidate ranks: from the first whose widened interval can reach c ...
        r_first = np.searchsorted(span_hi, c, side="right")
        # ... to the last whose widened interval starts at or below c
        r_last = np.searchsorted(span_lo, c, side="right") - 1
        identity = not any(combo)
        n_off = int((r_last - r_first).max(initial=-1)) + 1
        for off in range(n_off):
            r = np.minimum(r_first + off, slabs.n_ranks - 1)
            ok = (r_first + off <= r_last) & (c >= r_lo[r]) & (c < r_hi[r])
            for a, k in enumerate(combo):
                if k != 0 and a != axis:
                    xa = x[idx, a] + shifts[s_index, a]
                    ok &= (xa >= region[r, a, 0] - width) & (xa < region[r, a, 1] + width)
            if identity:
                ok &= r != me
            out_i.append(idx[ok])
            out_r.append(r[ok])
            out_s.append(np.full(int(ok.sum()), s_index, dtype=np.int64))
    if not out_i:
        empty = np.empty(0, dtype=np.int64)
        return empty, empty, empty, shifts
    return np.concatenate(out_i), np.concatenate(out_r), np.concatenate(out_s), shifts


def _close_groups(groups, ent_i, ent_r, ent_s, n_shifts):
    """Add the group mates of every sent grouped particle, with the same destination
    and image shift, and drop repeated entries."""
    labels, offsets, members = group_members(groups)
    if len(labels) and len(ent_i):
        g = groups[ent_i]
        has = g >= 0
        if np.any(has):
            gk = np.searchsorted(labels, g[has])
            key = (ent_r[has] * n_shifts + ent_s[has]) * len(labels) + gk
            key = np.unique(key)
            gk_u = key % len(labels)
            rs = key // len(labels)
            sizes = offsets[gk_u + 1] - offsets[gk_u]
            start = np.repeat(offsets[gk_u], sizes)
            within = np.arange(int(sizes.sum())) - np.repeat(np.cumsum(sizes) - sizes, sizes)
            mates = members[start + within]
            rs_rep = np.repeat(rs, sizes)
            ent_i = np.concatenate([ent_i, mates])
            ent_r = np.concatenate([ent_r, rs_rep // n_shifts])
            ent_s = np.concatenate([ent_s, rs_rep % n_shifts])
    if len(ent_i) == 0:
        return ent_i, ent_r, ent_s
    # unique (rank, shift, index) triples, sorted, as one packed integer each (np.unique
    # over the columns of a stacked array sorts records, 10 times slower)
    n_index = int(ent_i.max()) + 1
    key = np.unique((ent_r * n_shifts + ent_s) * n_index + ent_i)
    rs, ent_i = np.divmod(key, n_index)
    return ent_i, rs // n_shifts, rs % n_shifts
