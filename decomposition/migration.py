"""Migration: every particle goes to the rank whose slab holds its anchor."""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from .box import Box
from .exchange import alltoallv_records
from .groups import anchors
from .particles import ParticleSet
from .slabs import Slabs


def migrate(comm: MPI.Comm, particles: ParticleSet, slabs: Slabs, position: str = "x") -> ParticleSet:
    """The particles this rank owns after a move, received from wherever they were.

    A particle's owner is the rank whose slab holds its anchor (its position, or its
    group's midpoint), so the members of a group always travel together. On periodic
    axes the anchor is wrapped into the box and each member is put at its image nearest
    the anchor, so a group's members stay next to each other (a member may then sit
    outside the box by up to the group's extent). Collective; a particle may go to any
    rank in one call, not only to a neighbour.
    """
    box: Box = slabs.box
    x = particles[position]
    anchor = anchors(x, particles.groups, box)
    anchor_shift = box.wrap_shift(anchor)
    shift = anchor_shift + box.image_shift(x - anchor)
    if np.any(shift):
        particles = ParticleSet({**dict(particles.items()), position: x + shift})
        anchor = anchor + anchor_shift
    dest = slabs.owner(anchor[:, slabs.axis])
    me = comm.rank
    if comm.size == 1:
        return particles
    stay = dest == me
    # Sending everyone's records through one Alltoallv also moves the particles that
    # stay; keeping them local and sending only the leavers is cheaper and preserves
    # the local order of the stayers.
    leave = np.flatnonzero(~stay)
    recv = alltoallv_records(comm, particles.pack(leave), dest[leave])
    kept = particles.take(np.flatnonzero(stay))
    if len(recv) == 0:
        return kept
    return ParticleSet.concatenate([kept, particles.unpack_like(recv)])
