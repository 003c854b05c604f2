"""Ghosts equal a brute-force answer, and refreshed fields equal their owners' values.

usage: check_halo.py SEED BOXSPEC SCENARIO WIDTH
SCENARIO: random | uneven (cuts from a weighted rebalance) | all-on-one
"""
import sys

import numpy as np
from mpi4py import MPI

from common import gather, global_particles, parse_box, payload, scatter_arbitrarily, shift_combos
from decomposition import Distributor

comm = MPI.COMM_WORLD
seed, spec, scenario, w = int(sys.argv[1]), sys.argv[2], sys.argv[3], float(sys.argv[4])
box = parse_box(spec)
N = 2500
ref = global_particles(seed, N, box)
if scenario == "all-on-one":
    ref["x"][:, 0] = 0.05 + 0.15 * ref["x"][:, 0]
dist = Distributor(box, axis=0, comm=comm)
ps = dist.migrate(scatter_arbitrarily(comm, ref))
if scenario == "uneven":
    weights = 1.0 + 5.0 * (ps["x"][:, 0] > 0.5)
    ps, _ = dist.rebalance(ps, weights=weights, force=True)

dist.build_halo(ps, w)
gh = dist.ghosts(ps)
g = gather(comm, ps)
L = box.length
lo, hi = np.asarray(box.lo), np.asarray(box.hi)
me = comm.rank
# this rank's region: its slab, widened to hold what it owns (fibre ends can stick out)
region = np.stack([lo, hi], axis=1).astype(float)
region[0] = dist.slabs.interval(me)
mine = g["x"][g["rank"] == me]
if len(mine):
    region[:, 0] = np.minimum(region[:, 0], mine.min(axis=0))
    region[:, 1] = np.maximum(region[:, 1], mine.max(axis=0))
assert np.array_equal(dist.halo.regions[me], region)

# brute force: every image of every particle within w of this rank's region
expected = set()
for s in shift_combos(box):
    s = np.asarray(s)
    img = g["x"] + s * L
    ok = (img[:, 0] >= region[0, 0] - w) & (img[:, 0] < region[0, 1] + w)
    for ax in range(1, box.dim):
        if s[ax] != 0:
            ok &= (img[:, ax] >= region[ax, 0] - w) & (img[:, ax] < region[ax, 1] + w)
    if not s.any():
        ok &= g["rank"] != me
    expected |= {(int(i), tuple(s)) for i in g["id"][ok]}
# ... closed over groups: a ghost's group mates come along with the same image shift
gid_of = dict(zip(g["id"].tolist(), g["group"].tolist()))
members = {}
for i, gg in gid_of.items():
    if gg >= 0:
        members.setdefault(gg, []).append(i)
for i, s in list(expected):
    if gid_of[i] >= 0:
        expected |= {(m, s) for m in members[gid_of[i]]}

pos_of = {int(i): k for k, i in enumerate(g["id"])}
k = np.array([pos_of[int(i)] for i in gh.ids], dtype=np.int64)
shift = np.round((gh["x"] - g["x"][k]) / L).astype(int) if len(k) else np.zeros((0, 3), int)
got = [(int(i), tuple(s)) for i, s in zip(gh.ids, shift)]
assert len(got) == len(set(got)), f"rank {me}: a ghost arrived twice"
assert set(got) == expected, (
    f"rank {me}: ghosts differ from brute force: missing {sorted(expected - set(got))[:5]}, "
    f"extra {sorted(set(got) - expected)[:5]}")
if len(k):
    assert np.abs(gh["x"] - (g["x"][k] + shift * L)).max() < 1e-12
    assert np.allclose(gh["payload"], payload(gh.ids))
    assert np.array_equal(gh["tag"], (gh.ids % 5).astype(np.int8))

# completeness, the property a particle method needs: every particle within w of an
# owned particle (minimum image) is there, owned or ghost, at the image next to it
local_x = np.concatenate([ps["x"], gh["x"]])
local_id = np.concatenate([ps.ids, gh.ids])
by_id = {}
for i, x in zip(local_id.tolist(), local_x):
    by_id.setdefault(i, []).append(x)
for i in range(len(ps)):
    d = box.minimum_image(g["x"] - ps["x"][i])
    near = np.flatnonzero((np.linalg.norm(d, axis=1) < w) & (g["id"] != ps.ids[i]))
    for j in near:
        y = ps["x"][i] + d[j]
        cands = np.asarray(by_id.get(int(g["id"][j]), []))
        assert len(cands) and np.abs(cands - y).max(axis=1).min() < 1e-9, \
            f"rank {me}: neighbour {g['id'][j]} of {ps.ids[i]} missing from owned+ghosts"

# refresh with the kept send lists, twice, scalar and vector fields
for it in range(2):
    f = ps.ids * 1.5 + 0.25 + it
    v = np.stack([ps.ids * 1.0, -ps.ids * 2.0, ps.ids + 0.5 * it], axis=1)
    assert np.array_equal(dist.refresh(f), gh.ids * 1.5 + 0.25 + it)
    assert np.array_equal(dist.refresh(v), np.stack([gh.ids * 1.0, -gh.ids * 2.0, gh.ids + 0.5 * it], axis=1))
assert np.array_equal(dist.halo.exchange_positions(ps["x"]), gh["x"])

# a subset's halo (the CG's unknowns): from the subset's values alone, the whole
# field's exchange at the subset's ghosts
sub = ps.ids % 3 != 1
sub_gh = dist.refresh(sub.astype(np.int8)).astype(bool)
assert np.array_equal(sub_gh, gh.ids % 3 != 1)
restricted = dist.halo.restricted(sub, sub_gh)
for f in (ps.ids * 1.5 + 0.25, np.stack([ps.ids * 1.0, -ps.ids * 2.0, ps.ids + 0.5], axis=1)):
    assert np.array_equal(restricted.exchange(f[sub]), dist.refresh(f)[sub_gh])
assert restricted.n_ghosts == int(sub_gh.sum())

n_ghosts, n_owned = comm.allgather(len(gh)), comm.allgather(len(ps))
if me == 0:
    print(f"OK halo seed={seed} box={spec} scenario={scenario} w={w} ranks={comm.size} "
          f"owned={n_owned} ghosts={n_ghosts}")
