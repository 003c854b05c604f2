"""The snapshot and checkpoint writers on synthetic particles, on any rank count.

usage: check_output_writers.py DIR

The global set (ids shuffled, pairs of particles grouped as fibres, some with the lower
id on the second member, fields of several dtypes and shapes, one of them a new field
the writers have never heard of) is dealt out unevenly, the last rank empty when there
are several. Checks that the snapshot holds row k = particle k and the fibres sorted by
lower id, and that a checkpoint read back on the same ranks gives every rank its own
particles in its own order, every field bitwise.
"""
import sys
from pathlib import Path

import h5py
import numpy as np
from mpi4py import MPI

from decomposition import Box, Distributor, ParticleSet
from parsph.checkpoint import Checkpointer, RunState, load, run_stream
from parsph.config import load_config
from parsph.kinds import WALL
from parsph.snapshots import read_snapshot, write_state

comm = MPI.COMM_WORLD
out = Path(sys.argv[1])
n, n_pairs = 997, 120
rng = np.random.default_rng(7)
ids = rng.permutation(n).astype(np.int64)   # the particle at row i has id ids[i]
x = rng.random((n, 3))
group = np.full(n, -1, np.int64)
for k in range(n_pairs):
    a, b = 2 * k, 2 * k + 1
    group[a] = group[b] = 3 * k + 11      # sparse group ids
    x[b] = x[a] + rng.normal(size=3) * 0.01
fields = {
    "id": ids, "group": group, "x": x, "v": rng.normal(size=(n, 3)), "p": rng.normal(size=n),
    "eta": rng.random(n), "gdot": rng.random(n), "kind": rng.integers(0, 4, n).astype(np.int8),
    "free_surface": rng.integers(0, 2, n).astype(np.int8), "m": rng.random(n),
    "vol": rng.uniform(0.5e-6, 1.5e-6, n),
    "new_field": rng.random((n, 2)).astype(np.float32), "flag": rng.random(n) < 0.5,
}
# an uneven deal, pairs together, the last rank empty when there are several
holders = max(comm.size - 1, 1)
owner_key = np.where(group >= 0, group, np.arange(n))
owner = (owner_key * 7919) % holders
ps = ParticleSet({k: v[owner == comm.rank] for k, v in fields.items()})
cfg = load_config("dam-break", ["fibres.volume_fraction=0.01"])
if comm.rank == 0:
    out.mkdir(parents=True, exist_ok=True)
comm.Barrier()

# -- snapshot ---------------------------------------------------------------------
write_state(out / "snap.h5", ps, n, cfg, comm, t=0.25, step=7)
if comm.rank == 0:
    s = read_snapshot(out / "snap.h5")
    by_id = np.argsort(ids)               # row of the particle with id k
    for name in ("x", "v", "p", "eta", "gdot", "kind", "free_surface", "group"):
        assert np.array_equal(s[name], fields[name][by_id]), name
    assert np.array_equal(s["id"], np.arange(n))
    assert s["kind"].dtype == np.int8 and s["group"].dtype == np.int64
    with h5py.File(out / "snap.h5") as f:
        assert f["x"].attrs["unit"] == "m" and f["p"].attrs["unit"] == "Pa"
        assert f["eta"].attrs["unit"] == "Pa s" and f["gdot"].attrs["unit"] == "1/s"
        assert "fibre end" in f["kind"].attrs["meaning"]
        assert f.attrs["time_s"] == 0.25 and f.attrs["step"] == 7
        assert f.attrs["config"].startswith("# parsph configuration")
        assert f.attrs["parsph_version"].startswith("0.")
        assert f.attrs["spacing_m"] == cfg.spacing_m and f.attrs["fibres"] == n_pairs
        assert f["fibres"].attrs["length_m"] == cfg.fibres.length_m
        assert f["fibres"].attrs["diameter_m"] == cfg.fibres.diameter_m
        assert f["fibres"].attrs["volume_fraction"] == 0.01
        # the simulated fibres' share: n_f pi d^2 L / 4 over the volume of the non-walls
        mix_volume = fields["vol"][fields["kind"] != WALL].sum()
        share = n_pairs * np.pi * 0.00055 ** 2 * 0.03 / 4 / mix_volume
        assert abs(f["fibres"].attrs["volume_fraction_simulated"] / share - 1) < 1e-12
    ends, direction = s["fibres/ends"], s["fibres/direction"]
    assert ends.shape == (n_pairs, 2) and ends.dtype == np.int64
    assert np.all(ends[:, 0] < ends[:, 1]) and np.all(np.diff(ends[:, 0]) > 0)
    for (lo, hi), d, g in zip(ends, direction, s["fibres/group"]):
        assert s["group"][lo] == s["group"][hi] == g
        sep = s["x"][hi] - s["x"][lo]
        assert np.allclose(d, sep / np.linalg.norm(sep), rtol=0, atol=1e-15)
    print("snapshot ok", flush=True)

# -- checkpoint -------------------------------------------------------------------
box = Box((0, 0, 0), (1, 1, 1))
dist = Distributor(box, comm=comm)
state = RunState(ps=ps, dist=dist, n_total=n, rng=run_stream(3), t=0.125, steps=5,
                 p_iters=[4, 5], v_iters=[1, 2], history=[(0.1, 0.5), (0.2, (1.0, 2.0))],
                 extra={"stretch_max": 0.25})
state.rng.random(3)                       # a stream part-way through
saved_state = state.rng.bit_generator.state
ck = Checkpointer(out, 0.1, comm)
ck.write(state, cfg)
back = load(out, cfg, comm)
assert back.ps.names == ps.names, (back.ps.names, ps.names)
for name in ps.names:
    a, b = ps[name], back.ps[name]
    assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), name
assert back.t == 0.125 and back.steps == 5 and back.n_total == n
assert back.p_iters == [4, 5] and back.v_iters == [1, 2]
assert back.history == [[0.1, 0.5], [0.2, [1.0, 2.0]]], back.history
assert back.extra == {"stretch_max": 0.25}
assert back.rng.bit_generator.state == saved_state
assert np.array_equal(back.rng.random(4), state.rng.random(4))
assert np.array_equal(back.dist.slabs.cuts, dist.slabs.cuts)
# a checkpoint read on another rank count is tested through whole runs
comm.Barrier()
if comm.rank == 0:
    print("checkpoint ok", flush=True)
