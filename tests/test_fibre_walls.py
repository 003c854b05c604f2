"""Fibre ends against walls: an end the step takes into a wall is put back on its surface
(:func:`parsph.fibres.keep_off_walls`), and the length constraint then moves its partner
alone (:func:`parsph.fibres.hold_length` with ``pinned``). Without it, Mix 2's slump let
a fibre end sink through the 18 mm base plate in 15 s."""
import dataclasses

import numpy as np
import pytest
from mpi4py import MPI

from decomposition import Box
from parsph.config import load_config
from parsph.fibres import fibre_pairs, hold_length, keep_off_walls, length_error
from parsph.isph import step
from parsph.kinds import FIBRE_END, FLUID, WALL
from parsph.neighbours import build_neighbours
from parsph.simulation import initial_particles, physics_from_config

DX_M = 0.01
L0_M = 0.03


def _plate(top_m: float = 0.0):
    """Three layers of wall particles below z = top over [-0.1, 0.1]^2, normal +z, with
    each particle's depth below the surface."""
    ax = np.arange(-0.1, 0.1, DX_M) + DX_M / 2
    z = top_m - DX_M * (np.arange(3) + 0.5)
    x = np.stack(np.meshgrid(ax, ax, z, indexing="ij"), axis=-1).reshape(-1, 3)
    return x, np.tile([0.0, 0.0, 1.0], (len(x), 1)), top_m - x[:, 2]


def _contacts(ends_x, ends_v, wall_v=(0.0, 0.0, 0.0), top_m=0.0, wall=None, dt=0.0):
    """keep_off_walls on the ends against a wall given at the start of a step of ``dt``."""
    wx, wn, wd = _plate(top_m) if wall is None else wall
    n = len(ends_x)
    xa = np.ascontiguousarray(np.concatenate([ends_x, wx]))
    off, idx, r = build_neighbours(xa, 2.6 * DX_M, n)
    is_wall = np.r_[np.zeros(n, bool), np.ones(len(wx), bool)]
    va = np.concatenate([ends_v, np.broadcast_to(wall_v, wx.shape)])
    nn = np.concatenate([np.zeros((n, 3)), wn])
    dd = np.r_[np.zeros(n), wd]
    x, v = ends_x.copy(), ends_v.copy()
    pinned = keep_off_walls(x, v, np.arange(n), off, idx, r, DX_M, dt, is_wall, xa, va, nn, dd)
    return x, v, pinned


def test_ends_below_a_plate_are_put_back_on_its_surface_and_lose_their_speed_into_it():
    rng = np.random.default_rng(3)
    z = np.array([-0.004, -0.017, -0.0001, 0.0, 0.002, 0.015])
    x0 = np.column_stack([rng.uniform(-0.05, 0.05, (len(z), 2)), z])
    v0 = rng.normal(0.0, 0.1, (len(z), 3))
    v0[:, 2] = [-0.2, 0.3, -0.05, -0.1, -0.3, 0.1]
    x, v, pinned = _contacts(x0, v0)
    below = z < 0
    np.testing.assert_array_equal(pinned, below)
    np.testing.assert_allclose(x[below, 2], 0.0, atol=1e-15)
    np.testing.assert_array_equal(x[below, :2], x0[below, :2])
    np.testing.assert_array_equal(x[~below], x0[~below])
    # into the wall (v_z < 0) is removed, out of it (0.3) kept; the tangential part kept
    np.testing.assert_allclose(v[below, 2], [0.0, 0.3, 0.0], atol=1e-15)
    np.testing.assert_array_equal(v[below, :2], v0[below, :2])
    np.testing.assert_array_equal(v[~below], v0[~below])


def test_an_end_keeps_the_speed_of_a_moving_wall_it_rests_on():
    """Relative to the wall: under a plate rising at 0.1 m/s an end is carried with it,
    onto the surface where the plate stands at the end of the step (2 mm higher)."""
    x0 = np.array([[0.01, 0.02, -0.003], [0.0, -0.03, 0.005]])
    v0 = np.array([[0.0, 0.0, 0.02], [0.0, 0.0, 0.0]])
    x, v, pinned = _contacts(x0, v0, wall_v=(0.0, 0.0, 0.1), top_m=-0.002, dt=0.02)
    np.testing.assert_array_equal(pinned, [True, False])
    assert v[0, 2] == pytest.approx(0.1, abs=1e-15)
    assert x[0, 2] == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_array_equal(v[1], v0[1])


def test_an_end_under_the_edge_of_a_wall_is_not_in_it():
    """A vertical wall three spacings thick (its fluid side x = 0, normal +x) whose foot
    is at z = 0.05, like the rim of the rising slump cone: an end 4 mm below the foot is
    behind the wall's plane but not in its body, and stays; one in the body goes back to
    x = 0."""
    ax = np.arange(-0.1, 0.1, DX_M) + DX_M / 2
    xs = -DX_M * (np.arange(3) + 0.5)
    zs = 0.05 + DX_M * (np.arange(10) + 0.5)
    wx = np.stack(np.meshgrid(xs, ax, zs, indexing="ij"), axis=-1).reshape(-1, 3)
    wall = (wx, np.tile([1.0, 0.0, 0.0], (len(wx), 1)), -wx[:, 0])
    x0 = np.array([[-0.012, 0.003, 0.046], [-0.004, 0.003, 0.08]])
    v0 = np.array([[-0.1, 0.0, 0.0], [-0.1, 0.0, 0.0]])
    x, v, pinned = _contacts(x0, v0, wall=wall)
    np.testing.assert_array_equal(pinned, [False, True])
    np.testing.assert_array_equal(x[0], x0[0])
    np.testing.assert_array_equal(v[0], v0[0])
    np.testing.assert_allclose(x[1], [0.0, 0.003, 0.08], atol=1e-15)
    np.testing.assert_allclose(v[1], 0.0, atol=1e-15)


def test_no_wall_neighbours_no_change():
    x0 = np.array([[0.0, 0.0, 0.05]])
    v0 = np.array([[0.0, 0.0, -1.0]])
    x, v, pinned = _contacts(x0, v0)
    assert not pinned.any()
    np.testing.assert_array_equal(x, x0)
    np.testing.assert_array_equal(v, v0)


def _pairs(n: int, rng, box):
    mid = rng.uniform(0.05, 0.15, (n, 3))
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1)[:, None]
    L = L0_M * rng.uniform(0.8, 1.2, n)[:, None]
    x = np.concatenate([mid - 0.5 * L * p, mid + 0.5 * L * p])
    v = rng.normal(0.0, 0.1, (2 * n, 3))
    groups = np.r_[np.arange(n), np.arange(n)]
    ids = np.arange(2 * n)
    return x, v, groups, ids


def test_a_pinned_end_stays_and_its_partner_takes_the_whole_correction():
    rng = np.random.default_rng(5)
    box = Box((0, 0, 0), (0.2, 0.2, 0.2))
    n = 200
    x, v, groups, ids = _pairs(n, rng, box)
    pinned = np.zeros(2 * n, bool)
    pinned[:n // 2] = True               # first ends of the first half
    pinned[n // 4:n // 2] = False
    pinned[n + n // 4:n + n // 2] = True  # second ends of the second quarter
    pinned[n // 2:3 * n // 4] = True      # both ends of the third quarter
    pinned[n + n // 2:n + 3 * n // 4] = True
    x0, v0 = x.copy(), v.copy()
    hold_length(x, v, groups, ids, L0_M, box, pinned)
    assert length_error(x, groups, ids, L0_M, box) < 1e-13
    _, a, b = fibre_pairs(groups, ids)
    d = x[b] - x[a]
    p = d / np.linalg.norm(d, axis=1)[:, None]
    assert np.abs(((v[b] - v[a]) * p).sum(axis=1)).max() < 1e-14
    # the direction is kept whichever end moves
    d0 = x0[b] - x0[a]
    np.testing.assert_allclose(p, d0 / np.linalg.norm(d0, axis=1)[:, None], atol=1e-14)
    one = pinned[a] ^ pinned[b]
    stay = np.where(pinned[a], a, b)[one]
    np.testing.assert_array_equal(x[stay], x0[stay])
    np.testing.assert_array_equal(v[stay], v0[stay])
    # unpinned or both pinned: the midpoint and the momentum are kept
    even = ~one
    np.testing.assert_allclose((x[a] + x[b])[even], (x0[a] + x0[b])[even], atol=1e-15)
    np.testing.assert_allclose((v[a] + v[b])[even], (v0[a] + v0[b])[even], atol=1e-14)
    assert even.sum() == n // 2 and one.sum() == n // 2


def test_a_step_keeps_a_compressed_fibre_standing_on_the_floor_out_of_it():
    """A column at rest in a box; a fibre tilted 60 degrees from the floor, its lower end
    0.1 mm above it and 10% short of its length. The step's symmetric correction would
    push the lower end 1.3 mm into the floor; with it on the floor, the upper end takes the
    whole correction and the lower end stays on the floor."""
    cfg = load_config("hydrostatic", ["spacing_m=0.01", "geometry.column_height_m=0.1",
                                      "geometry.box_width_m=0.1", "fluid.viscosity_pa_s=40"])
    _, dist, ps, _ = initial_particles(cfg, MPI.COMM_SELF)
    ph = dataclasses.replace(physics_from_config(cfg), fibre_length=L0_M)
    p = np.array([np.cos(np.pi / 3), 0.0, np.sin(np.pi / 3)])
    low = np.array([0.035, 0.05, 1e-4])
    high = low + 0.9 * L0_M * p
    fluid = np.flatnonzero(ps["kind"] == FLUID)
    x = ps["x"]
    pick = [fluid[np.argmin(np.linalg.norm(x[fluid] - e, axis=1))] for e in (low, high)]
    x[pick[0]], x[pick[1]] = low, high
    kind, groups = ps["kind"].copy(), ps.groups.copy()
    kind[pick] = FIBRE_END
    groups[pick] = 0
    ps["kind"], ps["group"], ps["x"] = kind, groups, x
    ids = ps.ids[pick]
    out, report = step(ps, dist, ph, 1e-3)
    assert report.fibre_stretch == pytest.approx(0.1, rel=0.01)  # measured after the advection
    at = [int(np.flatnonzero(out.ids == i)[0]) for i in ids]
    lo, hi = out["x"][at[0]], out["x"][at[1]]
    assert abs(np.linalg.norm(hi - lo) - L0_M) < 1e-12 * L0_M
    assert lo[2] >= -1e-15
    # the flow of one step moves an end by well under 0.1 mm; the correction 3 mm
    assert np.linalg.norm(lo - low) < 2e-4
    assert np.linalg.norm(hi - high) == pytest.approx(0.1 * L0_M, rel=0.1)


def test_walls_keep_mix_out_puts_a_mix_particle_below_the_floor_back_on_it():
    """walls.keep_mix_out: a mix particle of a resting column 2 mm below the floor's
    surface, sinking at 5 cm/s, ends the step on the surface with no speed into it;
    without the option it stays below. Every other particle ends the step where it
    does without the option."""
    sets = ["spacing_m=0.01", "geometry.column_height_m=0.1", "geometry.box_width_m=0.1",
            "fluid.viscosity_pa_s=40"]
    runs = []
    for option in (False, True):
        cfg = load_config("hydrostatic", sets + [f"walls.keep_mix_out={str(option).lower()}"])
        _, dist, ps, _ = initial_particles(cfg, MPI.COMM_SELF)
        ph = physics_from_config(cfg)
        assert ph.keep_mix_out == option
        fluid = np.flatnonzero(ps["kind"] == FLUID)
        x, v = ps["x"], ps["v"]
        i = fluid[np.argmin(np.linalg.norm(x[fluid] - [0.045, 0.055, 0.005], axis=1))]
        x[i] = [0.045, 0.055, -0.002]
        v[i] = [0.01, 0.0, -0.05]
        ps["x"], ps["v"] = x, v
        out, _ = step(ps, dist, ph, 1e-3)
        order = np.argsort(out.ids)
        runs.append((out["x"][order], out["v"][order], int(np.flatnonzero(out.ids[order] == ps.ids[i])[0])))
    (x0, _, k), (x1, v1, _) = runs
    assert x0[k, 2] < -1e-3
    assert x1[k, 2] == pytest.approx(0.0, abs=1e-15) and v1[k, 2] >= 0.0
    others = np.arange(len(x0)) != k
    np.testing.assert_array_equal(x1[others], x0[others])
