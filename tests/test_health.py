"""The per-step health checks (parsph.health) and the fault switch (parsph.faults), on
one rank with synthetic particles: each check finds what it should, names the
offending ids and passes a healthy set. The same checks on real ranks, with faults on
one rank only: tests/test_faults_mpi.py."""
import numpy as np
import pytest
from mpi4py import MPI

from decomposition import Box, Distributor, ParticleSet
from parsph.faults import FAULT_ENV, Fault
from parsph.health import FIBRE_LENGTH_TOLERANCE, HealthCheck
from parsph.isph import CGFailure, StepReport
from parsph.kinds import FIBRE_END, FLUID, WALL

L0 = 0.05
SUPPORT = 0.026


def particles() -> tuple[Distributor, ParticleSet]:
    """A 5 x 5 x 5 lattice (10 mm) in a box periodic along x, the last 25 of them walls,
    two fibres of length L0 along x (ids 0-1 and 2-3)."""
    box = Box((0.0, 0.0, 0.0), (0.1, 0.1, 0.1), periodic=(True, False, False))
    g = (np.arange(5) + 0.5) * 0.02
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    n = len(x)
    kind = np.full(n, FLUID, np.int8)
    kind[-25:] = WALL
    group = np.full(n, -1, np.int64)
    for f, (a, b) in enumerate(((0, 1), (2, 3))):
        x[b] = x[a] + (L0, 0.0, 0.0)
        group[[a, b]] = f
        kind[[a, b]] = FIBRE_END
    ps = ParticleSet({"id": np.arange(n, dtype=np.int64), "group": group, "x": x,
                      "v": np.zeros((n, 3)), "p": np.zeros(n), "m": np.full(n, 8e-3), "kind": kind})
    return Distributor(box, comm=MPI.COMM_SELF), ps


def report(speed=0.1) -> StepReport:
    return StepReport(1e-3, 10, 10, 1e-9, 1e-9, 0, speed)


def check(ps, before=None, rep=None, **kw):
    dist, start = particles()
    h = HealthCheck(dist, start, None, 1.0, SUPPORT, L0, 500)
    return h.check(ps, start if before is None else before, report() if rep is None else rep,
                   0.5, 7, **kw)


def changed(**fields) -> ParticleSet:
    _, ps = particles()
    ps = ps.take(np.arange(len(ps)))
    for name, (index, value) in fields.items():
        ps[name][index] = value
    return ps


def test_a_healthy_set_passes_and_the_reference_is_the_start():
    dist, ps = particles()
    h = HealthCheck(dist, ps, None, 1.0, SUPPORT, L0, 500)
    assert h.reference == {"particles": 125.0, "id_sum": float(124 * 125 // 2),
                           "mass_kg": pytest.approx(1.0), "fibre_ends": 4.0, "fibre_id_sum": 2.0}
    v = h.check(ps, ps, report(), 0.5, 7)
    assert not v.failed and not v.stop and v.fibre_arrivals == 0
    assert v.length_error < 1e-12 and v.mass_drift < 1e-15


@pytest.mark.parametrize("field,index,value", [("x", (5, 1), np.nan), ("v", (6, 2), np.inf),
                                               ("p", 7, np.nan)])
def test_non_finite_values_are_found_by_id(field, index, value):
    v = check(changed(**{field: (index, value)}))
    assert v.failed
    text = v.message(7, 0.5)
    assert text.startswith("step 7, t = 0.5 s: 1 particle(s) have a non-finite position")
    idx = index[0] if isinstance(index, tuple) else index
    assert f"non-finite: particle ids [{idx}] on rank 0" in text
    assert "solver.cfl" in text


def test_a_runaway_speed_fails():
    ps = changed(v=((9, 0), 2.0))
    v = check(ps, rep=report(speed=2.0))
    assert v.failed and "moves at 2 m/s, above the 1 m/s" in v.message(7, 0.5)
    assert "too fast: particle ids [9] on rank 0" in v.message(7, 0.5)


def test_cg_failure_names_the_solver_and_the_key():
    _, ps = particles()
    v = check(ps, rep=None, cg_failure=CGFailure("viscous", 500, 3e-4))
    text = v.message(7, 0.5)
    assert "the viscous CG did not converge in 500 iterations (relative residual 3.00e-04; " \
           "solver.cg_maxiter = 500)" in text
    assert "loosen solver.viscous_rtol" in text


def test_a_pressure_failure_on_a_pocket_names_it_and_advises_keeping_the_mix_out():
    _, ps = particles()
    pocket = "3 particle(s) of the pressure system, 1 of them the mix, have no path through it"
    text = check(ps, rep=None, cg_failure=CGFailure("pressure", 36, 2e7, pocket)).message(7, 0.5)
    assert "the pressure CG did not converge in 36 iterations" in text and pocket in text
    assert "walls.keep_mix_out = true" in text and "raise solver.cg_maxiter" not in text


def test_escape_through_a_wall_but_not_across_a_periodic_face_nor_by_a_wall():
    # particle 10 beyond y = 0.1 by more than the support; 11 beyond by less; 12 far
    # beyond x (periodic); 120 (a wall) far beyond z
    ps = changed(x=([10, 11, 12, 120], [[0.05, 0.1 + 1.01 * SUPPORT, 0.05], [0.05, 0.1 + 0.9 * SUPPORT, 0.05],
                                       [0.5, 0.05, 0.05], [0.05, 0.05, 1.0]]))
    v = check(ps)
    text = v.message(7, 0.5)
    assert "1 particle(s) left the box by more than the kernel support 0.026 m" in text
    assert "outside the box: particle ids [10] on rank 0" in text
    # a run that lets the mix into its walls is told how to keep it out; one that keeps
    # it out is not
    assert "walls.keep_mix_out = true" in text
    dist, start = particles()
    kept = HealthCheck(dist, start, None, 1.0, SUPPORT, L0, 500, keep_mix_out=True)
    text = kept.check(ps, start, report(), 0.5, 7).message(7, 0.5)
    assert "outside the box: particle ids [10] on rank 0" in text and "keep_mix_out" not in text


def test_a_fibre_off_its_length():
    dist, ps = particles()
    x = ps["x"].copy()
    x[3, 0] += 10 * FIBRE_LENGTH_TOLERANCE * L0       # fibre 1 (ids 2-3) off by 1e-5
    x[1, 0] += 0.1 * FIBRE_LENGTH_TOLERANCE * L0      # fibre 0 off by 1e-7: within
    bad = changed(x=(slice(None), x))
    v = check(bad)
    text = v.message(7, 0.5)
    assert v.length_error == pytest.approx(1e-5, rel=1e-6)
    assert "a fibre is off its length L0 = 0.05 m by 1e-05 of L0" in text
    assert "off length: fibre ids [1] on rank 0" in text
    ok = changed(x=(1, x[1]))
    assert not check(ok).failed


def test_a_lost_particle_is_named():
    _, ps = particles()
    v = check(ps.take(np.setdiff1d(np.arange(len(ps)), [42])))
    text = v.message(7, 0.5)
    assert "the particle count changed: 124 particles, 125 at the start" in text
    assert "missing ids [42] (1), doubled ids [] (0)" in text
    assert "this is a bug" in text


def test_a_changed_id_with_the_count_kept():
    v = check(changed(id=(42, 43)))
    text = v.message(7, 0.5)
    assert "the particle ids changed" in text and "missing ids [42] (1), doubled ids [43] (1)" in text


def test_a_broken_fibre():
    v = check(changed(group=(3, -1)))
    text = v.message(7, 0.5)
    assert "the fibres are broken: 2 fibre(s) without their two ends on one rank, 3 fibre ends " \
           "(4 at the start)" in text
    assert "broken: fibre ids [-1, 1] on rank 0" in text


def test_a_mass_change():
    v = check(changed(m=(50, 9e-3)))
    assert "the total mass changed by 0.001 of its start value" in v.message(7, 0.5)


def test_stop_request_and_fibre_arrivals():
    _, ps = particles()
    before = ps.take(np.flatnonzero(ps.groups != 1))  # fibre 1 was not here before the step
    v = check(ps, before=before, stop=True)
    assert v.stop and v.fibre_arrivals == 1
    assert not v.failed


def test_the_fault_switch():
    assert Fault.from_env({}) is None and Fault.from_env({FAULT_ENV: " "}) is None
    assert Fault.from_env({FAULT_ENV: "rank=1,step=5,kind=nan"}) == Fault(1, 5, "nan")
    for bad in ("rank=1,step=5", "rank=x,step=5,kind=nan", "rank=1,step=5,kind=melt"):
        with pytest.raises(ValueError, match=FAULT_ENV):
            Fault.from_env({FAULT_ENV: bad})
    dist, ps = particles()
    f = Fault(0, 3, "count")
    assert f.inject(ps, 1, 3, dist.box, SUPPORT, L0, 500)[0] is ps      # another rank
    assert f.inject(ps, 0, 2, dist.box, SUPPORT, L0, 500)[0] is ps      # another step
    out, cg = f.inject(ps, 0, 3, dist.box, SUPPORT, L0, 500)
    assert len(out) == len(ps) - 1 and cg is None and np.all(out.groups >= -1)
    _, cg = Fault(0, 3, "cg").inject(ps, 0, 3, dist.box, SUPPORT, L0, 500)
    assert cg.solver == "pressure" and cg.iterations == 500
    out, _ = Fault(0, 3, "fibre").inject(ps, 0, 3, dist.box, SUPPORT, L0, 500)
    assert np.linalg.norm(out["x"][1] - out["x"][0]) == pytest.approx(L0 * 1.001)
    assert np.array_equal(ps["x"][1] - ps["x"][0], (L0, 0, 0))   # the original is untouched
