"""Tests for the Wendland C2 kernel and the cell-list neighbour search."""

import math

import numpy as np
import pytest

from parsph.kernels import dwdr_wendland, f_wendland, w_wendland
from parsph.neighbours import build_neighbours, filter_neighbours, pairs_brute_force

H_VALUES = [0.013, 0.5, 1.0, 3.7]


# ---------------------------------------------------------------------------
# kernel
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("h", H_VALUES)
def test_kernel_normalised(h):
    # Gauss-Legendre on [0, 2h]. W r^2 is a polynomial of degree 7 in r, so
    # this is exact up to round-off. The tolerance asked for is 1e-6.
    xg, wg = np.polynomial.legendre.leggauss(40)
    r = h * (xg + 1.0)            # map [-1, 1] -> [0, 2h]
    wr = np.array([w_wendland(ri, h) for ri in r])
    integral = 4.0 * math.pi * h * np.sum(wg * wr * r * r)
    assert abs(integral - 1.0) < 1e-6

    # an independent check: composite Simpson on a fine grid
    rs = np.linspace(0.0, 2.0 * h, 4001)
    f = np.array([w_wendland(ri, h) for ri in rs]) * rs * rs
    dr = rs[1] - rs[0]
    simpson = dr / 3.0 * (f[0] + f[-1] + 4.0 * f[1:-1:2].sum()
                          + 2.0 * f[2:-1:2].sum())
    assert abs(4.0 * math.pi * simpson - 1.0) < 1e-6


@pytest.mark.parametrize("h", H_VALUES)
def test_kernel_compact_support(h):
    for r in (2.0 * h, 2.0 * h * (1 + 1e-12), 2.5 * h, 10.0 * h, 1e6 * h):
        assert w_wendland(r, h) == 0.0
        assert dwdr_wendland(r, h) == 0.0
        assert f_wendland(r, h) == 0.0
    # strictly positive just inside the support
    assert w_wendland(1.999 * h, h) > 0.0
    assert dwdr_wendland(1.999 * h, h) < 0.0


@pytest.mark.parametrize("h", H_VALUES)
def test_kernel_value_at_origin(h):
    expected = 21.0 / (16.0 * math.pi * h ** 3)
    assert w_wendland(0.0, h) == pytest.approx(expected, rel=1e-14)
    assert dwdr_wendland(0.0, h) == 0.0
    # F(0) is finite and equals the limit -5 alpha_D / h^2
    assert f_wendland(0.0, h) == pytest.approx(-5.0 * expected / h ** 2,
                                               rel=1e-14)
    assert np.isfinite(f_wendland(1e-300, h))


@pytest.mark.parametrize("h", H_VALUES)
def test_dwdr_matches_finite_difference(h):
    eps = 1e-6 * h
    for q in np.linspace(0.01, 1.99, 57):
        r = q * h
        fd = (w_wendland(r + eps, h) - w_wendland(r - eps, h)) / (2.0 * eps)
        an = dwdr_wendland(r, h)
        assert an <= 0.0
        scale = 21.0 / (16.0 * math.pi * h ** 4)  # size of dW/dr
        assert abs(fd - an) < 1e-7 * scale, (q, fd, an)


@pytest.mark.parametrize("h", H_VALUES)
def test_f_equals_dwdr_over_r(h):
    for q in np.linspace(0.05, 2.5, 50):
        r = q * h
        assert f_wendland(r, h) == pytest.approx(dwdr_wendland(r, h) / r,
                                                 rel=1e-12, abs=0.0)


@pytest.mark.parametrize("dx", [1.0, 0.01])
def test_lattice_partition_of_unity(dx):
    # m / rho = dx^3 on a cubic lattice, h = 1.3 dx, support 2.6 dx
    h = 1.3 * dx
    k = np.arange(-4, 5)
    g = np.stack(np.meshgrid(k, k, k, indexing="ij"), axis=-1).reshape(-1, 3)
    r = np.linalg.norm(g * dx, axis=1)
    total = sum(dx ** 3 * w_wendland(ri, h) for ri in r)
    assert abs(total - 1.0) < 0.01, total


# ---------------------------------------------------------------------------
# neighbour search
# ---------------------------------------------------------------------------


def _ascending(off, idx, dist):
    """The lists with each row sorted by neighbour index (the search gives them in
    cell order, the brute force ascending)."""
    row = np.repeat(np.arange(len(off) - 1), np.diff(off))
    order = np.lexsort((idx, row))
    return off, idx[order], dist[order]


def _assert_same(x, radius, n_query):
    off, idx, dist = _ascending(*build_neighbours(x, radius, n_query))
    off_b, idx_b, dist_b = pairs_brute_force(x, radius, n_query)
    assert off.dtype == np.int64 and idx.dtype == np.int64
    assert dist.dtype == np.float64
    assert off.shape == (n_query + 1,)
    np.testing.assert_array_equal(off, off_b)
    np.testing.assert_array_equal(idx, idx_b)
    np.testing.assert_allclose(dist, dist_b, rtol=0.0, atol=1e-12)
    # structural properties: no pair twice, never i itself
    assert off[0] == 0 and idx.shape == dist.shape == (off[-1],)
    for i in range(n_query):
        row = idx[off[i]:off[i + 1]]
        assert np.all(np.diff(row) > 0)
        assert i not in row
    assert np.all(dist < radius)
    return off, idx, dist


def _radius_for(n, neighbours, volume=1.0):
    return (3.0 * neighbours * volume / (4.0 * math.pi * max(n, 1))) ** (1 / 3)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("n", [1, 2, 17, 400, 3000])
def test_uniform_matches_brute_force(seed, n):
    rng = np.random.default_rng(seed)
    x = rng.random((n, 3))
    radius = _radius_for(n, 40)
    off, _, _ = _assert_same(x, radius, n)
    if n == 3000:
        assert off[-1] > 20 * n     # the test is not trivially empty


@pytest.mark.parametrize("n_query", [3000, 2000])
def test_skipped_pairs_are_left_out(n_query):
    # the solver's walls: a pair of two flagged points is left out, every other pair
    # stays, against the brute-force search and against the full lists filtered
    rng = np.random.default_rng(4)
    x = rng.random((3000, 3))
    skip = x[:, 2] < 0.4
    radius = _radius_for(3000, 40)
    off, idx, dist = build_neighbours(x, radius, n_query, skip=skip)
    off_b, idx_b, dist_b = pairs_brute_force(x, radius, n_query, skip=skip)
    _, idx_s, dist_s = _ascending(off, idx, dist)
    np.testing.assert_array_equal(off, off_b)
    np.testing.assert_array_equal(idx_s, idx_b)
    np.testing.assert_allclose(dist_s, dist_b, rtol=0.0, atol=1e-12)
    off_f, idx_f, dist_f = _ascending(*build_neighbours(x, radius, n_query))
    row = np.repeat(np.arange(n_query), np.diff(off_f))
    keep = ~(skip[row] & skip[idx_f])
    np.testing.assert_array_equal(idx_s, idx_f[keep])
    np.testing.assert_array_equal(dist_s, dist_f[keep])
    assert 0 < keep.sum() < len(keep) and off[-1] == keep.sum()
    with pytest.raises(ValueError, match="skip must be a bool array"):
        build_neighbours(x, radius, n_query, skip=skip[:-1])


@pytest.mark.parametrize("seed", [0, 5, 9])
@pytest.mark.parametrize("frac", [0.0, 0.1, 0.5, 0.97])
def test_with_ghosts_matches_brute_force(seed, frac):
    rng = np.random.default_rng(seed)
    n = 2500
    x = rng.uniform(-1.0, 2.0, (n, 3))
    n_query = int(frac * n)
    off, idx, _ = _assert_same(x, _radius_for(n, 50, 27.0), n_query)
    if 0 < n_query < n - 100:
        assert np.any(idx >= n_query)   # ghosts really appear as sources


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_clustered_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0.0, 10.0, (6, 3))
    parts = [c + rng.normal(0.0, 0.05, (400, 3)) for c in centres]
    parts.append(rng.uniform(0.0, 10.0, (300, 3)))
    x = np.ascontiguousarray(np.concatenate(parts))
    rng.shuffle(x)
    _assert_same(x, 0.03, 2500)
    _assert_same(x, 0.2, len(x))


@pytest.mark.parametrize("seed", [0, 1])
def test_very_spread_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    # a dense cluster plus far-away outliers: the uncapped grid would have
    # ~1e27 cells
    x = np.concatenate([rng.random((2000, 3)),
                        rng.uniform(-1e8, 1e8, (50, 3))])
    off, _, _ = _assert_same(x, 0.1, len(x))
    assert off[-1] > 0
    # coordinates spread uniformly over a huge box with a tiny radius
    y = rng.uniform(-1e6, 1e6, (1500, 3))
    y[:10] = y[0] + rng.normal(0.0, 1e-3, (10, 3))  # a few close pairs
    off, _, _ = _assert_same(y, 1e-2, 1000)
    assert off[-1] > 0


def test_empty_inputs():
    x = np.empty((0, 3))
    off, idx, dist = build_neighbours(x, 1.0, 0)
    np.testing.assert_array_equal(off, [0])
    assert idx.shape == (0,) and dist.shape == (0,)
    _assert_same(x, 1.0, 0)

    x = np.random.default_rng(0).random((50, 3))
    off, idx, dist = build_neighbours(x, 0.5, 0)
    np.testing.assert_array_equal(off, [0])
    assert idx.size == 0 and dist.size == 0
    _assert_same(x, 0.5, 0)


def test_single_cell_and_degenerate():
    rng = np.random.default_rng(3)
    # radius larger than the box: everything in one cell, all pairs
    x = rng.random((300, 3))
    off, idx, _ = _assert_same(x, 10.0, 200)
    assert np.all(np.diff(off) == 299)
    # coincident points: distance 0 is a neighbour, but not i itself
    y = np.ones((20, 3))
    off, idx, dist = _assert_same(y, 1e-3, 20)
    assert np.all(np.diff(off) == 19) and np.all(dist == 0.0)
    # points on a line and on a plane (zero extent along some axes)
    line = np.zeros((500, 3))
    line[:, 1] = rng.random(500)
    _assert_same(line, 0.01, 400)
    plane = np.zeros((800, 3))
    plane[:, [0, 2]] = rng.random((800, 2))
    _assert_same(plane, 0.05, 800)


def test_points_exactly_at_radius_are_excluded():
    dx = 0.25
    x = np.array([[0.0, 0.0, 0.0], [dx, 0.0, 0.0], [2 * dx, 0.0, 0.0]])
    off, idx, dist = _assert_same(x, dx, 3)
    assert off[-1] == 0
    off, idx, dist = _assert_same(x, 2 * dx * (1 + 1e-9), 3)
    np.testing.assert_array_equal(idx, [1, 2, 0, 2, 0, 1])


def test_lattice_exactly_on_radius():
    # dyadic lattice: the distances 2*dx are exact, so |v| = 2 lies exactly
    # on the radius and must be excluded: |v|^2 in {1, 2, 3} -> 26 neighbours
    dx = 0.25
    k = np.arange(-4, 5)
    v = np.stack(np.meshgrid(k, k, k, indexing="ij"), axis=-1).reshape(-1, 3)
    x = np.ascontiguousarray(v * dx, dtype=np.float64)
    off, idx, dist = _assert_same(x, 2 * dx, len(x))
    interior = np.all(np.abs(v) <= 2, axis=1)
    assert np.all(np.diff(off)[interior] == 26)


@pytest.mark.parametrize("dx", [1.0, 0.037])
def test_lattice_neighbour_count(dx):
    k = np.arange(-5, 6)
    v = np.stack(np.meshgrid(k, k, k, indexing="ij"), axis=-1).reshape(-1, 3)
    # exact count of non-zero integer vectors with |v| < 2.6 (|v|^2 <= 6)
    exact = int(np.sum((v * v).sum(axis=1) < 2.6 ** 2)) - 1
    assert exact == 80

    x = np.ascontiguousarray(v * dx + np.array([0.3, -1.7, 12.1]))
    off, idx, dist = build_neighbours(x, 2.6 * dx, len(x))
    counts = np.diff(off)
    interior = np.all(np.abs(v) <= 5 - 3, axis=1)
    assert interior.sum() > 1
    assert np.all(counts[interior] == exact)
    # the centre point in particular
    centre = int(np.flatnonzero(np.all(v == 0, axis=1))[0])
    assert counts[centre] == exact
    # and the whole lattice agrees with the brute force search
    _assert_same(x, 2.6 * dx, len(x))


def test_tiny_radius_underflow():
    # radius**2 underflows to 0: no pair passes d2 < r2, not even duplicates
    x = np.zeros((5, 3))
    off, idx, _ = _assert_same(x, 1e-200, 5)
    assert off[-1] == 0


@pytest.mark.parametrize("subdiv", [2, 3])
def test_finer_cells_match_brute_force(subdiv):
    # the private grid knob: cells of edge radius/subdiv, scanned +-subdiv
    from parsph import neighbours as nb
    rng = np.random.default_rng(11)
    x = rng.random((2000, 3))
    radius = _radius_for(2000, 40)
    xmin, cell, (ncx, ncy, ncz), span = nb._grid(x, radius, subdiv)
    assert span == subdiv and span * cell >= radius
    got = _ascending(*nb._neighbours_kernel(x, 1500, radius, xmin, cell, ncx, ncy, ncz,
                                            span, np.zeros(len(x), np.bool_), nb.GUESS_PER_QUERY))
    ref = pairs_brute_force(x, radius, 1500)
    np.testing.assert_array_equal(got[0], ref[0])
    np.testing.assert_array_equal(got[1], ref[1])
    np.testing.assert_allclose(got[2], ref[2], rtol=0.0, atol=1e-12)


def test_input_validation():
    x = np.random.default_rng(0).random((10, 3))
    with pytest.raises(ValueError, match="shape"):
        build_neighbours(x[:, :2].copy(), 0.1, 10)
    with pytest.raises(ValueError, match="shape"):
        build_neighbours(x.ravel(), 0.1, 10)
    with pytest.raises(ValueError, match="float64"):
        build_neighbours(x.astype(np.float32), 0.1, 10)
    with pytest.raises(ValueError, match="contiguous"):
        build_neighbours(np.asfortranarray(x), 0.1, 10)
    with pytest.raises(ValueError, match="radius"):
        build_neighbours(x, 0.0, 10)
    with pytest.raises(ValueError, match="radius"):
        build_neighbours(x, -1.0, 10)
    with pytest.raises(ValueError, match="radius"):
        build_neighbours(x, float("nan"), 10)
    with pytest.raises(ValueError, match="n_query"):
        build_neighbours(x, 0.1, 11)
    with pytest.raises(ValueError, match="n_query"):
        build_neighbours(x, 0.1, -1)
    with pytest.raises(ValueError, match="n_query"):
        build_neighbours(x, 0.1, 2.0)
    with pytest.raises(ValueError, match="ndarray"):
        build_neighbours(x.tolist(), 0.1, 10)
    bad = x.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        build_neighbours(bad, 0.1, 10)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_filtered_candidates_match_a_fresh_search(seed):
    """Candidates of radius r + s at some positions, filtered at positions each moved by
    up to s/2 (some by exactly s/2), give the pairs and the distances of the brute force
    at the new positions, with the skip rule of the search; moved by more, pairs go
    missing (so the test can fail)."""
    rng = np.random.default_rng(seed)
    n, n_query = 3000, 2500
    x0 = rng.random((n, 3))
    radius, skin = _radius_for(n, 40), 0.02
    skip = rng.random(n) < 0.3
    cand = build_neighbours(x0, radius + skin, n_query, skip=skip)
    step = rng.normal(size=(n, 3))
    step *= (0.5 * skin * rng.random(n) ** 0.3 / np.linalg.norm(step, axis=1))[:, None]
    step[::7] *= 0.5 * skin / np.linalg.norm(step[::7], axis=1)[:, None]
    x = np.ascontiguousarray(x0 + step)
    off, idx, dist = _ascending(*filter_neighbours(cand[0], cand[1].astype(np.int32), x, radius))
    off_b, idx_b, dist_b = pairs_brute_force(x, radius, n_query, skip=skip)
    np.testing.assert_array_equal(off, off_b)
    np.testing.assert_array_equal(idx, idx_b)
    np.testing.assert_array_equal(dist, dist_b)
    far = np.ascontiguousarray(x0 + 4.0 * step)
    assert filter_neighbours(cand[0], cand[1], far, radius)[0][-1] < pairs_brute_force(
        far, radius, n_query, skip=skip)[0][-1]


def test_filter_input_validation():
    x = np.zeros((4, 3))
    off, idx = np.zeros(5, np.int64), np.empty(0, np.int64)
    with pytest.raises(ValueError, match="radius"):
        filter_neighbours(off, idx, x, 0.0)
    with pytest.raises(ValueError, match="float64"):
        filter_neighbours(off, idx, x.astype(np.float32), 1.0)
    with pytest.raises(ValueError, match="n_query"):
        filter_neighbours(np.zeros(6, np.int64), idx, x, 1.0)


class _OneRank:
    """What VerletLists.expired asks of a Distributor, on one rank."""

    def __init__(self, periodic):
        from decomposition import Box
        self.box = Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), periodic)

    def max(self, data, empty=-np.inf):
        return float(np.max(data)) if len(data) else empty


def test_kept_lists_expire_at_half_the_skin_and_at_a_periodic_face():
    from parsph.verlet import VerletLists

    class Halo:
        n_ghosts = 0

    x = np.array([[0.5, 0.5, 0.5], [0.995, 0.5, 0.5]])
    lists = VerletLists(0.04)
    assert not lists.ready and lists.expired(x, _OneRank((False,) * 3))
    lists.keep(np.array([0, 1, 2]), np.array([1, 0]), Halo(), 2, x)
    assert lists.ready and lists.indices.dtype == np.int32
    moved = x.copy()
    moved[0, 2] += 0.0199
    assert not lists.expired(moved, _OneRank((False,) * 3))
    moved[0, 2] += 0.0002
    assert lists.expired(moved, _OneRank((False,) * 3))
    # 0.015 on, past the face x = 1 (under half the skin): a non-periodic box keeps the lists,
    # a periodic one renews them, so that the migration wraps the particle
    crossed = x.copy()
    crossed[1, 0] = 1.01
    assert not lists.expired(crossed, _OneRank((False,) * 3))
    assert lists.expired(crossed, _OneRank((True, False, False)))
    lists.clear()
    assert not lists.ready and lists.indices is None
    # the skin's search only where the lists should serve MIN_STEPS = 2 steps: not before
    # a speed is known; at 0.1 m/s half the skin (20 mm) lasts 20 steps of 10 ms, 2.02 of
    # 99 ms, and 1.98 of 101 ms
    fresh = VerletLists(0.04)
    assert not fresh.worth(1e-3)
    fresh.last_speed = 0.1
    assert fresh.worth(0.01) and fresh.worth(0.099) and not fresh.worth(0.101)
    with pytest.raises(ValueError, match="positive"):
        VerletLists(0.0)
