"""SPH operators on a lattice and the Bingham law, against exact answers."""
import numpy as np
import pytest

from parsph import csr
from parsph import operators as op
from parsph.geometry import lattice, wall_shell
from parsph.neighbours import build_neighbours
from parsph.rheology import apparent_viscosity, stress

DX = 0.1
H = 1.3 * DX


@pytest.fixture(scope="module")
def cube():
    x = lattice((0, 0, 0), (1.2, 1.2, 1.2), DX)
    off, idx, r = build_neighbours(x, 2 * H, len(x))
    vol = np.full(len(x), DX ** 3)
    centre = np.linalg.norm(x - 0.6, axis=1) < 0.25  # full kernel support
    return x, off, idx, r, vol, centre


def test_corrected_gradient_and_divergence_of_linear_fields_are_exact(cube):
    x, off, idx, r, vol, centre = cube
    every = np.ones(len(x), np.bool_)
    corr = op.support_sums(off, idx, r, x, vol, H, DX, every)[2]
    NO_WALLS = (np.zeros(len(x), np.bool_), np.zeros((len(x), 3)), np.zeros(len(x)), DX, np.full(len(x), 1.5))
    p = 3.0 * x[:, 0] - 2.0 * x[:, 1] + 0.5 * x[:, 2]
    g = op.gradient(off, idx, r, x, p, vol, corr, H, every)
    # exact wherever the correction is on: inside, on faces and edges; corners (an
    # eighth of a support) fall back to the plain gradient
    on = ~np.all(np.isclose(corr, np.eye(3)), axis=(1, 2)) | centre
    assert on.sum() > 0.95 * len(x)
    assert np.allclose(g[on], [3.0, -2.0, 0.5], atol=1e-10)
    v = np.stack([2 * x[:, 0], -x[:, 1], 4 * x[:, 2] + x[:, 0]], axis=1)
    grad = op.velocity_gradient(off, idx, r, x, v, vol, corr, H, *NO_WALLS)
    assert np.allclose(grad[on], [[2, 0, 0], [0, -1, 0], [1, 0, 4]], atol=1e-10)
    # uncorrected divergence: exact for linear v up to the lattice kernel-sum error
    d = op.divergence(off, idx, r, x, v, vol, H, np.ones(len(x), dtype=np.bool_))
    assert np.allclose(d[centre], 5.0, rtol=0.03)
    # simple shear u = (gdot y, 0, 0): gdot = |gdot|
    s = op.shear_rate(op.velocity_gradient(off, idx, r, x, np.stack([7 * x[:, 1], 0 * x[:, 1], 0 * x[:, 1]], 1), vol, corr, H, *NO_WALLS))
    assert np.allclose(s[on], 7.0, atol=1e-9)


def test_laplacian_of_a_quadratic_and_free_surface_marker(cube):
    x, off, idx, r, vol, centre = cube
    coef = np.full(len(x), 0.5)
    c = op.laplacian_weights(off, idx, r, vol, coef, H, False)
    u = x[:, 0] ** 2 + 2 * x[:, 2] ** 2  # laplacian 6, k = 0.5 + 0.5 = 1 -> div(k grad u) = 6 * 0.5
    row = np.repeat(np.arange(len(x)), np.diff(off))
    lap = -np.bincount(row, weights=c * (u[row] - u[idx]), minlength=len(x)) / vol
    assert np.allclose(lap[centre], 3.0, rtol=0.05)
    divr = op.support_sums(off, idx, r, x, vol, H, DX, np.ones(len(x), np.bool_))[0]
    assert np.all(divr[centre] > 2.9)
    top_face = (x[:, 2] > 1.15) & (np.abs(x[:, 0] - 0.6) < 0.2) & (np.abs(x[:, 1] - 0.6) < 0.2)
    assert np.all(divr[top_face] < 2.2)


def test_viscous_weights_are_the_harmonic_laplacian_with_the_no_slip_extrapolation(cube):
    """The fused pass against its definition written out: factor times the Laplacian
    weights with the harmonic mean of eta, and for a fluid row's wall neighbour the
    fluid's own viscosity, k_ij = 2 eta_i, whatever the wall particle's eta, and the
    factor (1 + beta), beta = min(d_j / max(d_i, dx/2), cap); a wall's row is zero."""
    x, off, idx, r, vol, centre = cube
    rng = np.random.default_rng(3)
    wall = x[:, 2] < 0.25  # the bottom layers: a plate, its surface at z = 0.25
    normal = np.zeros((len(x), 3))
    normal[wall, 2] = 1.0
    depth = np.where(wall, 0.25 - x[:, 2], 0.0)
    cap = np.where(rng.random(len(x)) < 0.2, -1.0, 1.5)  # some walls free-slip
    eta = rng.uniform(40.0, 2e6, len(x))
    factor = 1.07
    got = op.viscous_weights(off, idx, r, x, vol, eta, H, factor, wall, normal, depth, DX, cap)
    want = factor * op.laplacian_weights(off, idx, r, vol, eta, H, True)
    i = np.repeat(np.arange(len(x)), np.diff(off))
    j = idx
    pair = ~wall[i] & wall[j]
    di = (x[i] - x[j])[pair] @ np.array([0.0, 0.0, 1.0]) - depth[j][pair]
    beta = np.minimum(depth[j][pair] / np.maximum(di, 0.5 * DX), cap[j][pair])
    # the weight with k_ij = 2 eta_i: the harmonic one over k_ij = 4 eta_i eta_j / (eta_i + eta_j)
    ei, ej = eta[i][pair], eta[j][pair]
    want[pair] = want[pair] * (1.0 + beta) * 2.0 * ei / (4.0 * ei * ej / (ei + ej))
    want[wall[i]] = 0.0
    assert pair.sum() > 1000 and (beta < 0).any() and (beta > 0).any()
    assert np.allclose(got, want, rtol=1e-13, atol=0.0)
    # a fluid row does not see the wall particles' own viscosity
    other = np.where(wall, rng.uniform(40.0, 2e6, len(x)), eta)
    again = op.viscous_weights(off, idx, r, x, vol, other, H, factor, wall, normal, depth, DX, cap)
    assert np.array_equal(again, got)
    # nor does its velocity gradient; a wall's row is zero
    corr = op.support_sums(off, idx, r, x, vol, H, DX, np.ones(len(x), np.bool_))[2]
    v = rng.random((len(x), 3))
    grad = op.velocity_gradient(off, idx, r, x, v, vol, corr, H, wall, normal, depth, DX, cap)
    none = op.velocity_gradient(off, idx, r, x, v, vol, corr, H, np.zeros(len(x), np.bool_), normal, depth,
                                DX, cap)
    touching = np.bincount(i[pair], minlength=len(x)) > 0
    assert np.all(grad[wall] == 0.0) and np.any(none[wall] != 0.0)
    assert np.array_equal(grad[~wall & ~touching], none[~wall & ~touching])
    assert not np.array_equal(grad[touching], none[touching])


def test_passes_over_some_rows_leave_the_others_at_their_stated_values(cube):
    """With a row mask, the summed rows equal the full pass bit for bit and the others
    hold zero (the support sums: div r = 0, grad C = 0, L = I and the own kernel sum)."""
    x, off, idx, r, vol, centre = cube
    rng = np.random.default_rng(5)
    n = len(x)
    rows = rng.random(n) < 0.6
    every = np.ones(n, np.bool_)
    full = op.support_sums(off, idx, r, x, vol, H, DX, every)
    part = op.support_sums(off, idx, r, x, vol, H, DX, rows)
    for a, b in zip(full, part):
        assert np.array_equal(a[rows], b[rows])
    assert np.all(part[0][~rows] == 0.0) and np.all(part[1][~rows] == 0.0)
    assert np.all(part[2][~rows] == np.eye(3)) and np.allclose(part[3][~rows], vol[~rows] * op.w_wendland(0.0, H))
    corr = full[2]
    p = rng.random(n)
    v = rng.random((n, 3))
    for f, args in ((op.gradient, (off, idx, r, x, p, vol, corr, H)),
                    (op.kernel_average, (off, idx, r, vol, v, H, every))):
        a, b = f(*args, every), f(*args, rows)
        assert np.array_equal(a[rows], b[rows]) and np.all(b[~rows] == 0.0)
        assert np.any(a[~rows] != 0.0)


def _plate(x, rng):
    """The cube's lowest layers as a wall plate (normal +z, its surface at z = 0.25),
    a fifth of its particles free-slip (cap -1), the others no-slip (cap 1.5)."""
    n = len(x)
    wall = x[:, 2] < 0.25
    normal = np.zeros((n, 3))
    normal[wall, 2] = 1.0
    depth = np.where(wall, 0.25 - x[:, 2], 0.0)
    cap = np.where(rng.random(n) < 0.2, -1.0, 1.5)
    return wall, normal, depth, cap


def test_the_start_of_a_step_in_one_pass_equals_the_three_passes(cube):
    """start_sums gives the corrected pressure gradient and the velocity gradient (with
    a plate of no-slip and free-slip wall particles) bit for bit as gradient and
    velocity_gradient do, over the rows that are not walls; its support sums are those
    of support_sums, which the tests above check against exact answers."""
    x, off, idx, r, vol, centre = cube
    rng = np.random.default_rng(11)
    n = len(x)
    wall, normal, depth, cap = _plate(x, rng)
    p = rng.random(n)
    v = rng.random((n, 3))
    got = op.start_sums(off, idx, r, x, vol, H, DX, ~wall, p, v, wall, normal, depth, cap)
    sums = op.support_sums(off, idx, r, x, vol, H, DX, ~wall)
    corr = sums[2]
    want = (*sums, op.gradient(off, idx, r, x, p, vol, corr, H, ~wall),
            op.velocity_gradient(off, idx, r, x, v, vol, corr, H, wall, normal, depth, DX, cap))
    for a, b in zip(got, want):
        assert a.shape == b.shape and np.array_equal(a, b)
    assert np.any(got[4][~wall] != 0.0) and np.any(got[5][~wall] != 0.0)


def test_row_norms_are_numpys_bit_for_bit():
    """row_norms gives np.sqrt((a ** 2).sum(axis=1)) bit for bit, on a strided view too,
    and nothing for no rows."""
    a = np.random.default_rng(3).normal(size=(1001, 3)) * 10.0 ** np.arange(-6, 5, 1.0).repeat(91)[:, None]
    for b in (a, a[::3], a[:0]):
        assert np.array_equal(op.row_norms(b), np.sqrt((b ** 2).sum(axis=1)))


def test_the_pressure_sums_and_the_viscous_system_in_one_pass_equal_the_separate_passes(cube):
    """pressure_sums gives the pressure weights, their row sums, the fluid's divergence
    and the walls' Neumann source, and viscous_system the compact viscous system (no-slip
    and free-slip walls), its diagonal and the known walls' coupling, bit for bit as
    laplacian_weights, assemble_diagonal, divergence, wall_pressure_source,
    viscous_weights, csr.compact and known_coupling do (which the tests above and
    tests/test_solver_kernels.py check against exact answers)."""
    x, off, idx, r, vol, centre = cube
    rng = np.random.default_rng(12)
    n = len(x)
    wall, normal, depth, cap = _plate(x, rng)
    rho = rng.uniform(2000.0, 2600.0, n)
    v = rng.normal(size=(n, 3))
    eta = np.where(wall, 0.0, 10.0 ** rng.uniform(0.0, 4.0, n))
    mass = rho * vol
    dt = 7e-3
    c, coupling, div, source = op.pressure_sums(off, idx, r, x, v, vol, rho, 1.0 / rho, H, wall, dt)
    c_want = op.laplacian_weights(off, idx, r, vol, 1.0 / rho, H, True)
    assert np.array_equal(c, c_want)
    assert np.array_equal(coupling, op.assemble_diagonal(off, c_want, 1.0, np.zeros(n), np.ones(n, bool)))
    assert np.array_equal(div[~wall], op.divergence(off, idx, r, x, v, vol, H, ~wall)[~wall])
    assert np.all(div[wall] == 0.0) and np.any(div[~wall] != 0.0)
    assert np.array_equal(source, op.wall_pressure_source(off, idx, x, v, rho, c_want, wall, dt))
    assert np.any(source[wall] != 0.0)
    number = csr.numbering(~wall, n)
    system, diag, known = op.viscous_system(off, idx, r, x, vol, eta, H, 1.1, wall, normal, depth, DX, cap,
                                            dt, mass, v, number)
    c_want = op.viscous_weights(off, idx, r, x, vol, eta, H, 1.1, wall, normal, depth, DX, cap)
    for a, b in zip(system, csr.compact(off, idx, c_want, dt, number)):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert np.array_equal(diag, op.assemble_diagonal(off, c_want, dt, mass, ~wall))
    assert np.array_equal(known, op.known_coupling(off, idx, c_want, dt, ~wall, v))
    assert np.any(known[~wall] != 0.0)


def test_surface_depth_reads_a_flat_surface_off_the_kernel_sum():
    """On a resting lattice under a flat surface, a particle's kernel sum (over the
    lattice's) gives back its depth: half a spacing on the top layer, 1.5 one layer
    down; a wall above the particle does not count as mix, the plate below it does."""
    from parsph.isph import SURFACE_DEPTH_MAX, SURFACE_OFFSET, lattice_kernel_sum, surface_depth, surface_depth_table

    table = surface_depth_table(H / DX)
    c, d = np.array(table[0]), np.array(table[1])
    assert d[0] == SURFACE_OFFSET and d[-1] == SURFACE_DEPTH_MAX and np.all(np.diff(c) > 0)
    # a layer three particles deep on a plate two deep, a wall standing above its surface
    # on one side (x < 0)
    grid = lattice((0, 0, 0), (1.2, 1.2, 0.3), DX)
    plate = grid[grid[:, 2] < 0.2].copy()
    plate[:, 2] -= 0.2
    side = lattice((-0.3, 0, 0), (0.0, 1.2, 0.6), DX)
    x = np.concatenate([grid, plate, side])
    is_wall = np.arange(len(x)) >= len(grid)
    off, idx, r = build_neighbours(x, 2 * H, len(x))[:3]
    vol = np.full(len(x), DX ** 3)
    up = np.zeros((len(x), 3))
    up[:, 2] = 1.0
    rows = ~is_wall
    fill = op.surface_kernel_sum(off, idx, r, x, vol, H, is_wall, up, rows) / lattice_kernel_sum(H / DX)
    away = rows & (np.abs(x[:, 1] - 0.6) < 0.3)
    middle = away & (np.abs(x[:, 0] - 0.6) < 0.3)
    beside = away & (x[:, 0] < DX)
    for layer, depth, low in ((0.25, 0.5, 0.35), (0.15, 1.5, 1.2)):
        at = np.isclose(x[:, 2], layer)
        assert np.allclose(surface_depth(fill[middle & at], table), depth, atol=1e-9)
        # beside the wall, the wall's particles below the particle's centre fill the
        # support as the mix would; those above it, below the surface, are left out
        # with the rest of the wall above it (1.29 spacings one layer down)
        got = surface_depth(fill[beside & at], table)
        assert np.all((got > low) & (got < depth + 0.15)), got
    # the bottom layer, on the plate, two layers down: beyond the table, at its deepest
    assert np.allclose(surface_depth(fill[middle & np.isclose(x[:, 2], 0.05)], table), SURFACE_DEPTH_MAX)
    assert np.all(fill[is_wall] == 0.0)
    # counting the wall above the surface would put the particle beside it deeper
    everything = op.surface_kernel_sum(off, idx, r, x, vol, H, np.zeros(len(x), np.bool_), up, rows)
    top_beside = beside & np.isclose(x[:, 2], 0.25)
    assert np.all(everything[top_beside] > fill[top_beside] * 1.05)


def test_apparent_bingham_viscosity():
    gdot = np.array([0.0, 1e-12, 1e-6, 1e-3, 1.0, 100.0])
    eta, tau0, m = 40.0, 16.0, 1e5
    e = apparent_viscosity(gdot, eta, tau0, m, 0.0)
    assert e[0] == pytest.approx(eta + m * tau0)  # 1.6e6 Pa s at rest
    assert np.allclose(e[2:] * gdot[2:], stress(gdot[2:], eta, tau0, m), rtol=1e-12)
    assert e[-1] == pytest.approx(eta + tau0 / 100.0, rel=1e-12)
    capped = apparent_viscosity(gdot, eta, tau0, m, 1e4)
    assert capped.max() == 1e4 and capped[-1] == e[-1]


def test_wall_shell_wraps_the_fluid_lattice():
    fluid = lattice((0, 0, 0), (0.3, 0.2, 0.4), DX)
    wall = wall_shell((0, 0, 0), (0.3, 0.2, 0.4), DX, 3)
    assert len(fluid) == 3 * 2 * 4
    assert len(wall) == 9 * 8 * 7 - 3 * 2 * 4  # open top: no lid
    both = np.concatenate([fluid, wall])
    assert len(np.unique(np.round(both / DX, 6), axis=0)) == len(both)
