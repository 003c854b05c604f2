"""The decomposition package on real MPI ranks (3 and 4 oversubscribed on 2 cores)."""
import numpy as np
import pytest

from mpirun import run_mpi

pytestmark = pytest.mark.mpi
RANKS = [1, 2, 3, 4]


@pytest.mark.parametrize("nprocs", RANKS)
@pytest.mark.parametrize("spec,scenario", [
    ("nnn", "random"),
    ("pnn", "random"),     # periodic along the decomposition axis
    ("nnp", "random"),     # periodic across it
    ("nnn", "all-on-one"),  # every other rank empty
    ("nnn", "rebalance-all-cuts"),
])
def test_migration_keeps_invariants(nprocs, spec, scenario):
    out = run_mpi("check_migration.py", nprocs, 11, spec, scenario, timeout=240)
    assert f"OK migration seed=11 box={spec} scenario={scenario} ranks={nprocs}" in out


@pytest.mark.parametrize("nprocs", RANKS)
@pytest.mark.parametrize("spec,scenario,width", [
    ("nnn", "random", 0.08),
    ("pnn", "random", 0.08),
    ("ppp", "random", 0.12),
    ("nnn", "uneven", 0.08),
    ("pnn", "all-on-one", 0.08),
    ("pnn", "random", 0.3),  # slabs thinner than the halo on 4 ranks: ghosts from two slabs away
])
def test_halo_matches_brute_force(nprocs, spec, scenario, width):
    out = run_mpi("check_halo.py", nprocs, 5, spec, scenario, width, timeout=240)
    assert f"OK halo seed=5 box={spec} scenario={scenario} w={width} ranks={nprocs}" in out


@pytest.mark.parametrize("nprocs", RANKS)
def test_dense_block_puts_each_row_at_its_key(nprocs):
    out = run_mpi("check_dense_block.py", nprocs, 4, timeout=120)
    assert f"OK dense block ranks={nprocs}" in out


@pytest.mark.parametrize("spec,scenario", [("nnn", "random"), ("pnp", "random"), ("nnn", "all-on-one")])
def test_cg_same_on_every_rank_count(tmp_path, spec, scenario):
    results = {}
    for nprocs in RANKS:
        f = tmp_path / f"cg{nprocs}.npz"
        out = run_mpi("check_cg.py", nprocs, 3, spec, scenario, f, timeout=240)
        assert "OK cg" in out
        results[nprocs] = np.load(f)
    one = results[1]
    for nprocs, r in results.items():
        assert np.array_equal(r["ids"], one["ids"])
        assert tuple(r["iterations"]) == tuple(one["iterations"]), (nprocs, r["iterations"], one["iterations"])
        for k in ("x1", "x3", "xs"):
            err = np.abs(r[k] - one[k]).max() / np.abs(one[k]).max()
            assert err < 1e-9, (nprocs, k, err)
