"""Homogeneity statistics (parsph.homogeneity) and the aggregate particles
(parsph.aggregates), against exact counts and sampling theory."""
import numpy as np
import pytest

from parsph.aggregates import mortar_density, tag_aggregates
from parsph.cases.common import particle_fields
from parsph.config import ConfigError, load_config
from parsph.homogeneity import uniformity, zone_of
from parsph.kinds import AGGREGATE, FIBRE_END, FLUID, WALL


def test_zones():
    edges = np.array([0.0, 1.0, 2.0, 4.0])
    assert zone_of(np.array([-0.1, 0.0, 0.99, 1.0, 3.9, 4.0]), edges).tolist() == [-1, 0, 0, 1, 2, -1]


def test_exact_expected_counts_are_perfectly_even():
    share = np.array([1.0, 3.0, 5.0, 7.0])
    r = uniformity(share * 10, share)
    assert r["segregation_index"] == pytest.approx(0.0, abs=1e-15)
    assert r["chi2"] == pytest.approx(0.0, abs=1e-12) and r["chi2_p_value"] == pytest.approx(1.0)
    assert r["zone_ratio"] == pytest.approx([1.0] * 4)
    assert r["segregation_index_sampling"] == pytest.approx(np.sqrt(3 / 160))


def test_uniform_random_spread_matches_sampling_theory():
    """2,000 draws of N = 200 items over 5 rings of a disc (shares by area): the mean
    S^2 is (K - 1)/N and the chi^2 p-values are uniform (5% below 0.05)."""
    rng = np.random.default_rng(3)
    edges = np.linspace(0.0, 1.0, 6)
    share = np.diff(edges ** 2)
    s2, low = [], 0
    for _ in range(2000):
        r = np.sqrt(rng.random(200))  # uniform over the unit disc
        u = uniformity(np.bincount(zone_of(r, edges), minlength=5), share)
        s2.append(u["segregation_index"] ** 2)
        low += u["chi2_p_value"] < 0.05
    assert np.mean(s2) == pytest.approx(4 / 200, rel=0.05)
    assert 0.035 < low / 2000 < 0.065


def test_segregated_spread_is_found():
    """All items in the outer two rings: S far above its sampling value, p ~ 0."""
    share = np.diff(np.linspace(0.0, 1.0, 6) ** 2)
    u = uniformity(np.array([0, 0, 0, 100, 100]), share)
    assert u["segregation_index"] > 5 * u["segregation_index_sampling"]
    assert u["chi2_p_value"] < 1e-10
    assert uniformity(np.zeros(5), share) == {"count": 0}


def _fields(n_fluid=1000, n_wall=200, dx=0.01, rho=2465.0):
    x = np.random.default_rng(0).random((n_fluid + n_wall, 3))
    return particle_fields(x[:n_fluid], x[n_fluid:], dx, rho, np.zeros((n_wall, 3)), np.zeros(n_wall))


def test_aggregates_keep_the_mix_density():
    cfg = load_config("slump-mix1")
    phi, rho_a = cfg.fluid.aggregate_volume_fraction, cfg.fluid.aggregate_density_kg_m3
    assert phi == pytest.approx(833 / 2700, abs=1e-4) and rho_a == 2700.0
    f = _fields(rho=cfg.fluid.density_kg_m3)
    mass0 = f["m"][f["kind"] == FLUID].sum()
    f = tag_aggregates(f, cfg, np.random.default_rng(5))
    agg, mortar, wall = f["kind"] == AGGREGATE, f["kind"] == FLUID, f["kind"] == WALL
    assert agg.sum() == round(phi * 1000) and wall.sum() == 200
    assert f["m"][agg | mortar].sum() == pytest.approx(mass0, rel=2e-3)  # round(phi n) / n vs phi
    assert np.all(f["rho"][agg] == rho_a)
    rho_m = (cfg.fluid.density_kg_m3 - phi * rho_a) / (1 - phi)
    assert mortar_density(cfg) == pytest.approx(rho_m) and np.allclose(f["rho"][mortar], rho_m)
    assert np.allclose(f["m"], f["rho"] * f["vol"])
    # the same draw from the same seed; none without aggregate
    g = tag_aggregates(_fields(rho=cfg.fluid.density_kg_m3), cfg, np.random.default_rng(5))
    assert np.array_equal(g["kind"], f["kind"])
    none = load_config("slump-mix2")
    assert none.fluid.aggregate_volume_fraction == 0.0
    h = tag_aggregates(_fields(), none, np.random.default_rng(5))
    assert not np.any(h["kind"] == AGGREGATE) and np.all(h["rho"] == 2465.0)


def test_aggregate_heavier_than_the_mix_allows_is_refused():
    with pytest.raises(ConfigError, match="leaves the mortar no mass"):
        load_config("slump-mix1", overrides=["fluid.aggregate_volume_fraction=0.6",
                                             "fluid.aggregate_density_kg_m3=4200"])
    with pytest.raises(ConfigError, match="aggregate_volume_fraction"):
        load_config("slump-mix1", overrides=["fluid.aggregate_volume_fraction=0.7"])


def test_settlement_of_a_component_in_the_bottom_half_of_its_columns():
    """A layer on a lattice of spacing dx over 10 x 10 plate columns of 2 dx, 3 to 6
    particles deep by column: the k-th particle from the plate (centre (k + 1/2) dx) of a
    column n deep is at relative height (k + 1/2)/n exactly (the top, half a spacing over
    the highest centre, is n dx). Every third particle of the lower half of each column
    is aggregate, every fifth of the upper half a fibre end: the shifts of their means
    from the matrix's are the differences of those exact means, and the sampling error
    s_matrix sqrt(1/n + 1/n_matrix)."""
    from decomposition import Box, Distributor
    from mpi4py import MPI

    from parsph.homogeneity import SETTLEMENT_COLUMN_DX, relative_heights, settlement

    dx = 0.01
    assert SETTLEMENT_COLUMN_DX == 2.0
    x, rel, kind = [], [], []
    for i in range(10):
        for j in range(10):
            n = 3 + (i + 2 * j) % 4
            for k in range(n):
                for a in range(2):
                    for b in range(2):
                        x.append(((2 * i + a + 0.5) * dx, (2 * j + b + 0.5) * dx, (k + 0.5) * dx))
                        rel.append((k + 0.5) / n)
                        m = len(rel)
                        low = k + 0.5 < n / 2
                        kind.append(AGGREGATE if low and m % 3 == 0 else
                                    FIBRE_END if not low and m % 5 == 0 else FLUID)
    x, rel, kind = np.array(x) - [0.1, 0.1, 0.0], np.array(rel), np.array(kind)
    dist = Distributor(Box((-1, -1, -1), (1, 1, 1)), comm=MPI.COMM_SELF)
    assert relative_heights(x, dx, dist) == pytest.approx(rel, abs=1e-12)
    s = settlement(x, kind, dx, dist)
    assert s["column_m"] == 2 * dx
    matrix = rel[kind == FLUID]
    assert s["matrix"] == {"count": len(matrix), "relative_height_mean": pytest.approx(matrix.mean(), abs=1e-12)}
    for name, code in (("aggregate", AGGREGATE), ("fibre_ends", FIBRE_END)):
        h = rel[kind == code]
        assert s[name]["count"] == len(h)
        assert s[name]["relative_height_mean"] == pytest.approx(h.mean(), abs=1e-12)
        assert s[name]["shift"] == pytest.approx(h.mean() - matrix.mean(), abs=1e-12)
        assert s[name]["shift_sampling_error"] == pytest.approx(
            matrix.std(ddof=1) * np.sqrt(1 / len(h) + 1 / len(matrix)), rel=1e-12)
    assert s["aggregate"]["shift"] < -10 * s["aggregate"]["shift_sampling_error"]
    assert s["fibre_ends"]["shift"] > 5 * s["fibre_ends"]["shift_sampling_error"]
    # a matrix alone: no components
    assert set(settlement(x, np.full(len(x), FLUID), dx, dist)) == {"column_m", "matrix"}
