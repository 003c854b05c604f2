"""Random moves with migration and rebalancing keep every invariant.

usage: check_migration.py SEED BOXSPEC SCENARIO   (BOXSPEC like 'nnn' or 'pnn';
SCENARIO: random | all-on-one | rebalance-all-cuts)
"""
import sys

import numpy as np
from mpi4py import MPI

from common import gather, global_particles, parse_box, payload, scatter_arbitrarily
from decomposition import Distributor
from decomposition.groups import anchors

comm = MPI.COMM_WORLD
seed, spec, scenario = int(sys.argv[1]), sys.argv[2], sys.argv[3]
box = parse_box(spec)
N = 3000
ref = global_particles(seed, N, box)
if scenario in ("all-on-one", "rebalance-all-cuts"):
    # everything inside [0.05, 0.2): the first slab of up to 4 equal slabs
    ref["x"][:, 0] = 0.05 + 0.15 * (ref["x"][:, 0] - box.lo[0]) / (box.hi[0] - box.lo[0])
index_of = {int(i): k for k, i in enumerate(ref["id"])}
dist = Distributor(box, axis=0, comm=comm)
ps = dist.migrate(scatter_arbitrarily(comm, ref))
x_ref = ref["x"].copy()


def check(ps, label):
    g = gather(comm, ps)
    ids = np.sort(g["id"])
    assert np.array_equal(ids, np.sort(ref["id"])), f"{label}: ids lost or duplicated"
    assert np.allclose(g["payload"], payload(g["id"])), f"{label}: payload corrupted"
    assert np.array_equal(g["tag"], (g["id"] % 5).astype(np.int8)), f"{label}: tag corrupted"
    # every particle on the owner of its anchor
    a = anchors(ps["x"], ps.groups, box)
    assert np.all(dist.slabs.owner(a[:, 0]) == comm.rank) or len(ps) == 0, f"{label}: particle off its owner"
    for ax in range(box.dim):
        if box.periodic[ax]:
            assert np.all((a[:, ax] >= box.lo[ax]) & (a[:, ax] < box.hi[ax])), f"{label}: anchor not wrapped"
    # group members together
    grouped = g["group"] >= 0
    for gid in np.unique(g["group"][grouped]):
        ranks = np.unique(g["rank"][g["group"] == gid])
        assert len(ranks) == 1, f"{label}: group {gid} split over ranks {ranks}"
    # positions are the reference trajectory, up to periodic images
    k = np.array([index_of[int(i)] for i in g["id"]])
    d = box.minimum_image(g["x"] - x_ref[k])
    assert np.abs(d).max(initial=0) < 1e-12, f"{label}: positions changed in transit"


check(ps, "initial")
lo, hi = np.asarray(box.lo), np.asarray(box.hi)
moved_cuts = 0
for step in range(1, 41):
    rng = np.random.default_rng(seed * 1000 + step)
    disp = rng.normal(scale=0.03, size=x_ref.shape)
    jump = rng.random(len(x_ref)) < 0.05
    disp[jump, 0] += rng.choice([-0.55, 0.55], size=int(jump.sum()))  # past a neighbour slab
    if scenario != "random":
        disp[:] = 0.0
    # a group moves as one body: every member takes the first member's displacement
    for gid in np.unique(ref["group"][ref["group"] >= 0]):
        m = np.flatnonzero(ref["group"] == gid)
        disp[m] = disp[m[0]]
    x_new = x_ref + disp
    for ax in range(box.dim):
        if not box.periodic[ax]:
            # bounce off non-periodic walls, groups as a whole
            over = np.maximum(x_new[:, ax] - (hi[ax] - 1e-9), 0) + np.minimum(x_new[:, ax] - lo[ax], 0)
            for gid in np.unique(ref["group"][ref["group"] >= 0]):
                m = np.flatnonzero(ref["group"] == gid)
                over[m] = over[m][np.argmax(np.abs(over[m]))]
            x_new[:, ax] -= over
    x_ref = x_new
    k = np.array([index_of[int(i)] for i in ps.ids], dtype=np.int64)
    ps["x"] = x_ref[k] if len(k) else ps["x"]
    ps = dist.migrate(ps)
    check(ps, f"step {step}")
    if scenario == "rebalance-all-cuts" and step == 1:
        old = dist.slabs.cuts.copy()
        ps, moved = dist.rebalance(ps, force=True)
        assert moved
        if comm.size > 1:
            assert np.all(dist.slabs.cuts[1:-1] != old[1:-1]), "a cut did not move"
        moved_cuts += 1
        imb = dist.imbalance(ps)
        assert imb < 1.05, f"imbalance after rebalance {imb}"
        check(ps, "after rebalance")
    elif scenario == "random" and step % 5 == 0:
        ps, moved = dist.rebalance(ps, force=(step % 10 == 0))
        moved_cuts += int(moved)
        check(ps, f"step {step} rebalance")
if comm.rank == 0:
    print(f"OK migration seed={seed} box={spec} scenario={scenario} ranks={comm.size} "
          f"rebalances={moved_cuts} cuts={np.round(dist.slabs.cuts, 4).tolist()}")
