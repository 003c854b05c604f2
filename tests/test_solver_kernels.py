"""The CG solve's machinery, on one rank, against direct references: the symmetric CSR
matvec against masked_matvec, the two-level preconditioner against its definition
(SPD, E = Z^T A Z), CG with it against a direct solve, the phase timer, the time
step's rule, and the free-surface rows' weights against the row they solve."""
import dataclasses

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.linalg
from mpi4py import MPI

from decomposition import Box, Distributor, ParticleSet, cg
from parsph import csr
from parsph import operators as op
from parsph import preconditioner as pc
from parsph.config import load_config
from parsph.geometry import lattice
from parsph.isph import FREE_SURFACE_GRADIENT, surface_rows, time_step
from parsph.neighbours import build_neighbours
from parsph.simulation import physics_after_lift, physics_from_config
from parsph.timing import PhaseTimer

DX = 0.1
H = 1.3 * DX


@pytest.fixture(scope="module")
def system():
    """A pressure-like system on a jittered lattice: 8 x 8 x 10 owned points, the last
    two layers ghosts (columns only), a tenth of the rows known."""
    rng = np.random.default_rng(3)
    x = lattice((0, 0, 0), (0.8, 0.8, 1.0), DX) + rng.normal(scale=0.05 * DX, size=(640, 3))
    order = np.argsort(x[:, 2], kind="stable")
    x = np.ascontiguousarray(x[order])
    n = 512                                     # z < 0.8: owned; above: ghosts
    off, idx, r = build_neighbours(x, 2 * H, n)
    vol = np.full(len(x), DX ** 3)
    c = op.laplacian_weights(off, idx, r, vol, 1.0 / rng.uniform(1000, 2000, len(x)), H, True)
    unknown_a = rng.random(len(x)) > 0.1
    base = np.where(unknown_a[:n], rng.uniform(0, 1e-9, n), 1.0)
    diag = op.assemble_diagonal(off, c, 1.0, base, unknown_a[:n])
    return x, n, off, idx, c, diag, unknown_a


def dense(off, idx, c, diag, unknown_a, n):
    """The owned rows of masked_matvec's matrix, columns over owned + ghost."""
    a = np.zeros((n, len(unknown_a)))
    for i in range(n):
        a[i, i] = diag[i]
        if unknown_a[i]:
            for k in range(off[i], off[i + 1]):
                if unknown_a[idx[k]]:
                    a[i, idx[k]] -= c[k]
    return a


@pytest.mark.parametrize("scale", [1.0, 0.37])
def test_symmetric_csr_matvec_equals_masked_matvec(system, scale):
    x, n, off, idx, c, diag, unknown_a = system
    rng = np.random.default_rng(0)
    sys_ = csr.compact(off, idx, c, scale, csr.numbering(unknown_a, n))
    # the upper half: a third to a half of the couplings (those to ghosts stay whole)
    assert 0.3 * len(idx) < len(sys_[1]) < 0.6 * len(idx)
    # over the unknowns alone: owned, then ghosts
    unknown = unknown_a[:n]
    assert len(sys_[0]) == unknown.sum() + 1 and sys_[1].max() < unknown_a.sum()
    u3 = rng.normal(size=(len(x), 3))
    want3 = np.empty((n, 3))
    op.masked_matvec(off, idx, c, scale, diag, unknown_a, u3, want3)
    want3 = want3[unknown]
    got3 = np.empty((unknown.sum(), 3))
    csr.matvec3(*sys_, diag[unknown], u3[unknown_a], got3)
    assert np.allclose(got3, want3, rtol=1e-13, atol=1e-13 * np.abs(want3).max())
    got1 = np.empty(unknown.sum())
    csr.matvec(*sys_, diag[unknown], u3[unknown_a, 1].copy(), got1)
    assert np.allclose(got1, want3[:, 1], rtol=1e-13, atol=1e-13 * np.abs(want3).max())


def one_rank(x):
    return Distributor(Box(x.min(axis=0) - 1, x.max(axis=0) + 1), comm=MPI.COMM_WORLD)


def test_two_level_preconditioner_against_its_definition(system):
    """On the owned block alone (no ghosts): AZ and E = Z^T A Z from the stencils equal
    the dense products; M^{-1} applied to the unit vectors is A-DEF2,
    (I - Q A) D^{-1} + Q with Q = Z E^{-1} Z^T, and its additive form D^{-1} + Q is
    symmetric positive definite; the corrected start has Z^T r = 0."""
    x, n, off, idx, c, diag, unknown_a = system
    xo = x[:n]
    off_o, idx_o, r_o = build_neighbours(np.ascontiguousarray(xo), 2 * H, n)
    c_o = op.laplacian_weights(off_o, idx_o, r_o, np.full(n, DX ** 3), np.ones(n), H, True)
    unknown = unknown_a[:n]
    diag_o = op.assemble_diagonal(off_o, c_o, 1.0, np.where(unknown, 1e-9, 1.0), unknown)
    dist = one_rank(xo)
    sys_ = csr.compact(off_o, idx_o, c_o, 1.0, csr.numbering(unknown, n))
    m = pc.preconditioner("two-level", dist, sys_, diag_o, unknown, xo, DX, 2 * H)
    assert m.deflate
    agg, cell_ijk, number, shape, cell = pc.aggregates(xo, unknown, dist, DX)
    nc = len(cell_ijk)
    assert 5 < nc < n // 10 and np.all(agg[~unknown] == -1) and np.all(agg[unknown] >= 0)
    a = dense(off_o, idx_o, c_o, diag_o, unknown, n)
    z = np.zeros((n, nc))
    z[np.flatnonzero(unknown), agg[unknown]] = 1.0
    reach = int(np.ceil(2 * H / cell * (1 + 1e-9)))
    neighbour = pc.neighbour_table(cell_ijk, number, shape, reach)
    # from the upper half: the unknowns' rows, each summed whole
    agg_u = agg[unknown]
    (az_off, az_col, az_val), e, dropped = pc.coarse_rows(*sys_, diag_o[unknown], agg_u,
                                                          pc.cell_keys(agg_u, cell_ijk),
                                                          neighbour, reach)
    indptr, indices, data = pc.coarse_operator(e, neighbour)
    e = scipy.sparse.csc_matrix((data, indices, indptr), shape=(nc, nc)).toarray()
    assert dropped == 0
    assert np.allclose(e, z.T @ a @ z, rtol=1e-12, atol=1e-12 * np.abs(e).max())
    az_dense = np.zeros((int(unknown.sum()), nc))
    np.add.at(az_dense, (np.repeat(np.arange(len(az_off) - 1), np.diff(az_off)), az_col), az_val)
    assert np.allclose(az_dense, (a @ z)[unknown], rtol=1e-12, atol=1e-12 * np.abs(a).max())
    # the preconditioner acts on the unknowns alone (a known row has no couplings)
    a, z, xo = a[np.ix_(unknown, unknown)], z[unknown], xo[unknown]
    nu = int(unknown.sum())
    q = z @ np.linalg.solve(e, z.T)
    dinv = np.diag(1.0 / diag_o[unknown])
    minv = np.stack([m(col) for col in np.eye(nu)], axis=1)
    want = (np.eye(nu) - q @ a) @ dinv + q
    assert np.allclose(minv, want, rtol=1e-9, atol=1e-10 * np.abs(want).max())
    r = np.random.default_rng(1).normal(size=nu)
    zf, rr, rz = m.fused(r)
    assert np.allclose(zf, minv @ r) and np.isclose(rr, r @ r) and np.isclose(rz, r @ (minv @ r))
    # the additive form
    m.deflate = False
    additive = np.stack([m(col) for col in np.eye(nu)], axis=1)
    assert np.allclose(additive, dinv + q, rtol=1e-9, atol=1e-10 * np.abs(additive).max())
    assert np.linalg.eigvalsh(0.5 * (additive + additive.T)).min() > 0
    # the start: x + Q r, with its residual
    m.deflate = True
    b = r
    x0 = np.cos(xo[:, 0])
    xs, rs = m.start(x0.copy(), b - a @ x0)
    assert np.allclose(xs, x0 + q @ (b - a @ x0)) and np.allclose(rs, b - a @ xs)
    assert np.abs(z.T @ rs).max() < 1e-10 * np.abs(b).max()


@pytest.mark.parametrize("definite", [True, False])
def test_coarse_factor_against_a_dense_solve(definite):
    """CoarseFactor's E^{-1} rhs (Cholesky, or the LU it falls back to where E is not
    positive definite) equals a dense solve, for one and for three right-hand sides."""
    rng = np.random.default_rng(5)
    n = 60
    # a 1-D Laplacian plus a random symmetric sparse coupling: SPD, or shifted past it
    b = scipy.sparse.random(n, n, density=0.05, random_state=6)
    e = scipy.sparse.diags([-1.0, 2.5, -1.0], [-1, 0, 1], shape=(n, n)) + 0.1 * (b + b.T)
    if not definite:
        e = e - 3.0 * scipy.sparse.eye(n)
    e = scipy.sparse.csc_matrix(e)
    ev = np.linalg.eigvalsh(e.toarray())
    assert (ev.min() > 0) == definite
    f = pc.CoarseFactor((e.indptr, e.indices, e.data))
    assert (f.lu is None) == definite
    for shape in [(n,), (n, 3)]:
        rhs = rng.normal(size=shape)
        want = np.linalg.solve(e.toarray(), rhs)
        got = f.solve(rhs)
        assert got.shape == shape
        assert np.allclose(got, want, rtol=1e-10, atol=1e-11 * np.abs(want).max())


def test_cg_two_level_against_direct_solve(system):
    """A Poisson problem (p = 0 on a layer of known rows at the top): CG with the
    two-level preconditioner and with Jacobi give the direct solution; the two-level
    one in fewer iterations."""
    x, n, off, idx, c, diag, unknown_a = system
    xo = np.ascontiguousarray(x[:n])
    off_o, idx_o, r_o = build_neighbours(xo, 2 * H, n)
    c_o = op.laplacian_weights(off_o, idx_o, r_o, np.full(n, DX ** 3), np.ones(n), H, True)
    unknown = xo[:, 2] < 0.65
    diag_o = op.assemble_diagonal(off_o, c_o, 1.0, np.where(unknown, 0.0, 1.0), unknown)
    sys_ = csr.compact(off_o, idx_o, c_o, 1.0, csr.numbering(unknown, n))
    b = np.where(unknown, np.sin(7 * xo[:, 0]) + xo[:, 1], 0.0)
    exact = scipy.sparse.linalg.spsolve(scipy.sparse.csr_matrix(dense(off_o, idx_o, c_o, diag_o, unknown, n)), b)
    # the solve holds the unknowns alone; the known rows' p = 0
    assert np.all(exact[~unknown] == 0) and unknown.sum() < 0.9 * n
    exact = exact[unknown]
    out = np.empty(unknown.sum())

    def matvec(v):
        csr.matvec(*sys_, diag_o[unknown], v, out)
        return out.copy()

    dist = one_rank(xo)
    runs = {kind: cg(MPI.COMM_WORLD, matvec, b[unknown], rtol=1e-12, maxiter=2000,
                     precond=pc.preconditioner(kind, dist, sys_, diag_o, unknown, xo, DX, 2 * H))
            for kind in pc.PRECONDITIONERS}
    for kind, res in runs.items():
        assert res.converged, kind
        assert np.allclose(res.x, exact, rtol=1e-9, atol=1e-10 * np.abs(exact).max()), kind
        assert set(res.seconds) == {"matvec", "refresh", "reduce", "precond"}
    assert runs["two-level"].iterations < runs["jacobi"].iterations


def test_phase_timer_laps_and_steps():
    t = PhaseTimer(keep_steps=True)
    t.start()
    t.lap("neighbours")
    t.add("pressure_solve", 2.0)
    t.count("pressure_iterations", 7)
    t.end_step()
    t.add("pressure_solve", 1.0)
    t.end_step()
    assert t.totals()["pressure_solve"] == 3.0 and t.totals()["neighbours"] >= 0.0
    assert [s["seconds"]["pressure_solve"] for s in t.steps] == [2.0, 1.0]
    assert t.steps[0]["counts"] == {"pressure_iterations": 7} and t.steps[1]["counts"] == {}


@pytest.mark.parametrize("remaining,expected", [
    (10.0, 0.01),       # far from the end: the body-force limit
    (0.015, 0.0075),    # between one and two steps: two equal halves, no sliver
    (0.02, 0.01),       # exactly two steps
    (0.004, 0.004),     # less than a step: the rest
])
def test_time_step_splits_the_last_two_steps_evenly(remaining, expected):
    """dt = C sqrt(h/g) at rest (C = 0.1, h = 0.0981 m, g = 9.81 m/s^2: 0.01 s); a
    remainder between dt and 2 dt is taken as two steps of half of it."""
    ph = dataclasses.replace(physics_from_config(load_config("hydrostatic", [])), dt_max=1.0,
                             h=0.0981, body_force_dt=0.1, gravity=(0.0, 0.0, -9.81))
    ps = ParticleSet({"id": np.arange(3), "x": np.zeros((3, 3)), "v": np.zeros((3, 3))})
    dist = Distributor(Box(np.zeros(3), np.ones(3)), comm=MPI.COMM_SELF)
    assert time_step(ps, dist, ph, remaining) == pytest.approx(expected, rel=1e-12)


def test_the_physics_after_a_lift():
    """solver.body_force_dt_after_lift: none without it, without a lift or with an
    instant removal; with it, that body-force factor and the strain rate from the
    prediction, the rest as before the lift's end. The seed's slumps have 0.7 and a
    longest step of 20 ms after the lift (10 ms before it), their J-rings 0.35 and
    10 ms, their L-boxes 0.35 and 10 ms too (0.08 before 2026-12-25) and keep their mix
    out of the walls, as the slumps and J-rings do."""
    for case, sets in [("slump-mix1", ["solver.body_force_dt_after_lift=0"]),
                       ("slump-mix1", ["geometry.lift_time_s=0"]),
                       ("slump-bingham", []),
                       ("hydrostatic", ["solver.body_force_dt_after_lift=0.35"])]:
        cfg = load_config(case, sets)
        assert physics_after_lift(cfg, physics_from_config(cfg)) is None, (case, sets)
    for case, factor, dt_max in (("slump-mix2", 0.7, 0.02), ("jring-mix1", 0.35, 0.01)):
        cfg = load_config(case)
        ph = physics_from_config(cfg)
        after = physics_after_lift(cfg, ph)
        assert ph.dt_max == 0.01 and after.dt_max == dt_max and after.body_force_dt == factor
    for case in ("lbox-mix1", "lbox-mix2"):
        cfg = load_config(case, [], spacing=0.02)
        after = physics_after_lift(cfg, physics_from_config(cfg))
        assert after.body_force_dt == 0.35 and after.rheology_from_prediction
        assert after.dt_max == physics_from_config(cfg).dt_max
        assert cfg.walls.keep_mix_out and after.keep_mix_out
    # the seed mixes' slumps and J-rings keep their mix out too; the verification cases do not
    for case in ("slump-mix1", "slump-mix2", "jring-mix1", "jring-mix2"):
        assert load_config(case).walls.keep_mix_out, case
    for case in ("slump-bingham", "hydrostatic", "dam-break"):
        assert not load_config(case).walls.keep_mix_out, case
    cfg = load_config("slump-mix1", [])
    ph = physics_from_config(cfg)
    after = physics_after_lift(cfg, ph)
    assert after.body_force_dt == 0.7 and after.rheology_from_prediction
    assert not ph.rheology_from_prediction and ph.body_force_dt == 0.25
    assert dataclasses.replace(after, body_force_dt=0.25, dt_max=0.01, rheology_from_prediction=False) == ph


def test_pockets_are_the_unknowns_with_no_path_to_a_known_pressure():
    """parsph.pockets.ungrounded on a graph of 9 rows: 0-1-2 a chain to the Robin row 0;
    3-4 joined to each other only; 5 known, and 6 beside it (p = 0 there); 7-8 joined
    through the known 5 alone, which carries no path, but each touches it. The pockets:
    3 and 4. With 4 beside the known 5 as well, none."""
    from decomposition import Box, Distributor, ParticleSet
    from mpi4py import MPI
    from parsph.pockets import ungrounded

    def lists(pairs, n=9):
        nb = [[] for _ in range(n)]
        for a, b in pairs:
            nb[a].append(b)
            nb[b].append(a)
        off = np.cumsum([0] + [len(r) for r in nb]).astype(np.int64)
        return off, np.array([j for r in nb for j in r], np.int64)

    dist = Distributor(Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)), comm=MPI.COMM_SELF)
    dist.build_halo(ParticleSet({"id": np.arange(9), "x": np.full((9, 3), 0.5)}), 0.1)  # no ghosts
    unknown = np.ones(9, bool)
    unknown[5] = False
    robin = np.zeros(9, bool)
    robin[0] = True
    pairs = [(0, 1), (1, 2), (3, 4), (5, 6), (7, 5), (8, 5)]
    off, idx = lists(pairs)
    assert np.flatnonzero(ungrounded(off, idx, unknown, robin, dist)).tolist() == [3, 4]
    off, idx = lists(pairs + [(4, 5)])
    assert not ungrounded(off, idx, unknown, robin, dist).any()
    # no Robin row: the chain 0-1-2 is a pocket too
    off, idx = lists(pairs)
    assert np.flatnonzero(ungrounded(off, idx, unknown, np.zeros(9, bool), dist)).tolist() == [0, 1, 2, 3, 4]


def test_a_free_surface_row_fades_to_its_neighbours_instead_of_jumping_to_zero():
    """One free-surface particle with couplings c_j to neighbours at p_j = 100 Pa: its
    row (S + w') p = sum_j c_j p_j, S = sum_j c_j. As its surface weight w falls through
    0, or its |grad C| h through the clarity band, p moves continuously to
    100 / (1 + floor) with the floor; without it, p jumps to 0 (the old rule)."""
    c = np.array([0.3, 0.5, 0.2, 1.0])
    s_c, load = c.sum(), (c * 100.0).sum()
    free = np.ones(1, bool)

    def p_of(w, gc_h, floor):
        wp, robin = surface_rows(free, np.array([w]), np.array([gc_h]), np.array([s_c]), floor)
        return load / (s_c + wp[0]) if robin[0] else 0.0

    clear = FREE_SURFACE_GRADIENT
    ws, gs = np.linspace(2.0, -1.0, 3001), np.linspace(clear, 0.0, 3001)
    for floor in (0.05, 0.2):
        p_w = np.array([p_of(w, clear, floor) for w in ws])    # w through 0
        p_g = np.array([p_of(1.0, g, floor) for g in gs])      # the normal blurs
        assert p_w[0] == pytest.approx(load / (s_c + 2.0)) and p_g[0] == pytest.approx(load / (s_c + 1.0))
        for p in (p_w, p_g):
            assert p[-1] == pytest.approx(100.0 / (1.0 + floor))
            # continuous: no step larger than the slope of p allows over a sweep's step
            assert np.abs(np.diff(p)).max() < 0.1, np.abs(np.diff(p)).max()
    # the old rule: the same sweeps end at p = 0, by a jump
    p_old = np.array([p_of(w, clear, 0.0) for w in ws])
    assert p_old[-1] == 0.0 and np.abs(np.diff(p_old)).max() > 50.0
    assert p_of(1.0, 0.49 * clear, 0.0) == 0.0 and p_of(1.0, 0.51 * clear, 0.0) == pytest.approx(load / (s_c + 1.0))
    # a particle without couplings (a lone droplet) is known, p = 0, with any floor
    wp, robin = surface_rows(free, np.array([0.0]), np.array([0.0]), np.array([0.0]), 0.05)
    assert not robin[0] and wp[0] == 0.0
    # a particle off the free surface has no surface weight
    wp, robin = surface_rows(~free, np.array([1.0]), np.array([clear]), np.array([s_c]), 0.05)
    assert not robin[0] and wp[0] == 0.0


def test_a_step_leaves_the_set_it_is_given_as_it_was():
    """The run keeps the state before a step as a shallow copy of the set (to fall back
    on if the step fails its checks), so a step must write into none of the set's
    arrays: with the neighbour lists kept over steps it works on views of the active
    particles (a slump on one rank, 4 steps, the idle walls split off by the lists at
    least once), and every array of every set it was given is as it was."""
    from parsph.isph import step, time_step
    from parsph.simulation import fresh_state, physics_from_config
    from parsph.verlet import VerletLists
    from parsph.config import load_config
    cfg = load_config("slump-mix1", ["spacing_m=0.0185"])
    ph = physics_from_config(cfg)
    state = fresh_state(cfg, MPI.COMM_SELF, ph)
    lists = VerletLists(cfg.solver.neighbour_skin * cfg.spacing_m)
    ps, dist, split_views = state.ps, state.dist, 0
    for _ in range(4):
        kept = {name: ps[name].copy() for name in ps}
        split_views += int(lists.ready and lists.n_active < len(ps))
        new, _ = step(ps, dist, ph, time_step(ps, dist, ph, 1.0), None, lists)
        for name, values in kept.items():
            assert np.array_equal(ps[name], values, equal_nan=True), name
        ps = new
    assert split_views > 0


def test_the_interior_gauges_see_a_pair_that_the_density_alone_would_call_compression():
    """interior_gauges on a cubic block of mix (12^3 particles at 1 cm, one rank) against
    the same figures counted pair by pair over the particles with a full support (the
    block's inner ones): on the lattice the nearest neighbour is one spacing (to the
    histogram's 0.005) and no pair is close; one particle moved half a spacing towards its
    neighbour makes one close pair, counted at the ends with a full support, and raises the kernel density
    that the volume gauge reads, with no change of the block's volume; made a wall
    particle, it is no pair of the mix."""
    from parsph.kinds import FLUID, WALL
    from parsph.simulation import CLOSE_PAIR_DX, interior_gauges
    cfg = load_config("hydrostatic", ["spacing_m=0.01"])
    ph = physics_from_config(cfg)
    dx = cfg.spacing_m
    x = lattice((0.0, 0.0, 0.0), (12 * dx, 12 * dx, 12 * dx), dx)
    n = len(x)
    rho = 1000.0

    def gauges(pos, kind=None):
        kind = np.full(n, FLUID, np.int8) if kind is None else kind
        ps = ParticleSet({"id": np.arange(n, dtype=np.int64), "x": pos, "v": np.zeros((n, 3)),
                          "kind": kind, "vol": np.full(n, dx ** 3),
                          "m": np.full(n, rho * dx ** 3), "rho": np.full(n, rho)})
        box = Box((-dx, -dx, -dx), (13 * dx, 13 * dx, 13 * dx))
        return interior_gauges(ps, Distributor(box, comm=MPI.COMM_SELF), ph)

    def by_pairs(pos):
        """(median nearest / dx, close pairs a particle) over the full supports, from
        every pair's distance."""
        off, idx, r = build_neighbours(pos, 2.0 * ph.h, n)
        divr = op.support_sums(off, idx, r, pos, np.full(n, dx ** 3), ph.h, dx, np.ones(n, np.bool_))[0]
        full = np.flatnonzero(divr > 2.9)
        d = np.sqrt(((pos[:, None, :] - pos[None, :, :]) ** 2).sum(-1))
        np.fill_diagonal(d, np.inf)
        d = d[full]
        return np.median(d.min(axis=1)) / dx, (d < CLOSE_PAIR_DX * dx).sum(axis=1).mean(), len(full)

    on = gauges(x)
    median, close, rows = by_pairs(x)
    assert abs(on["nearest_median_dx"] - median) <= 0.005 and abs(median - 1.0) < 1e-9
    assert on["close_per_particle"] == close == 0.0
    moved = x.copy()
    i = int(np.argmin(((x - 6 * dx) ** 2).sum(axis=1)))
    moved[i, 0] += 0.5 * dx
    paired = gauges(moved)
    median, close, rows = by_pairs(moved)
    # the pair's two ends, each counted where its support is full (the moved particle's
    # div r, from a lopsided support, may fall below the gauge's 2.9)
    assert 0.5 < CLOSE_PAIR_DX and 200 < rows < n
    ends = close * rows
    assert abs(ends - round(ends)) < 1e-9 and round(ends) in (1, 2)
    assert abs(paired["close_per_particle"] - close) < 1e-12
    assert abs(paired["nearest_median_dx"] - median) <= 0.005
    assert paired["density"] > on["density"]
    kind = np.full(n, FLUID, np.int8)
    kind[i] = WALL
    beside_a_wall = gauges(moved, kind)
    assert beside_a_wall["close_per_particle"] == 0.0
    assert abs(beside_a_wall["nearest_median_dx"] - 1.0) <= 0.005


def test_shift_reach_takes_the_mix_largest_speed_inside_and_its_own_on_the_surface():
    """shift_reach: D = A h U dt with U the largest speed of the shifted rows for the
    rows inside, each free-surface row's own speed, nothing for rows not shifted (a
    faster wall does not set U)."""
    from parsph.isph import shift_reach

    dist = Distributor(Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)), comm=MPI.COMM_SELF)
    speed = np.array([0.1, 0.3, 0.2, 0.05, 0.9])
    shifted = np.array([True, True, True, True, False])
    free = np.array([False, False, True, False, False])
    a, h, dt = 2.0, 0.01, 0.004
    own = shift_reach(a, h, dt, speed, shifted, free, "own", dist)
    assert np.allclose(own, a * h * dt * np.array([0.1, 0.3, 0.2, 0.05, 0.0]), rtol=1e-15, atol=0)
    largest = shift_reach(a, h, dt, speed, shifted, free, "largest", dist)
    assert np.allclose(largest, a * h * dt * np.array([0.3, 0.3, 0.2, 0.3, 0.0]), rtol=1e-15, atol=0)
