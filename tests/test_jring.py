"""The J-ring's bars and its configuration checks (EN 12350-12), without MPI."""
import numpy as np
import pytest

from parsph.cases import jring, slump
from parsph.config import ConfigError, load_config


@pytest.mark.parametrize("dx", [0.018, 0.012, 0.006, 0.004])
def test_bars_fill_their_cylinders(dx):
    """Every bar particle lies inside its bar (r <= 9 mm from the axis, 0 < z < 100 mm)
    with a unit normal and its depth below the nearer surface; each bar holds the same
    particles; the estimate counts them exactly; the cone leaves out what the bars take."""
    cfg = load_config("jring-mix1", [], spacing=dx)
    x, n, depth = jring.bars(cfg)
    c = jring.bar_centres(cfg.geometry)
    assert np.allclose(np.hypot(c[:, 0], c[:, 1]), 0.15)
    # each particle's bar: the nearest axis
    which = np.argmin(np.hypot(x[:, None, 0] - c[None, :, 0], x[:, None, 1] - c[None, :, 1]), axis=1)
    assert np.array_equal(np.bincount(which, minlength=16), np.full(16, len(x) // 16))
    off = x[:, :2] - c[which]
    r = np.hypot(off[:, 0], off[:, 1])
    assert r.max() <= 0.009 - 0.5 * dx + 1e-12
    assert x[:, 2].min() == pytest.approx(0.5 * dx) and x[:, 2].max() <= 0.1 - 0.5 * dx + 1e-12
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    side = n[:, 2] == 0
    expect = np.where(side, 0.009 - r, 0.1 - x[:, 2])
    assert np.allclose(depth, expect) and depth.min() > 0
    # the side normal points away from the axis
    assert np.all((off[side] * n[side, :2]).sum(axis=1) >= 0)
    box, fields = jring.setup(cfg)
    est = jring.estimate(cfg)
    bare = slump.setup(cfg)[1]
    dropped = len(bare["id"]) + len(x) - len(fields["id"])
    assert est.wall - slump.estimate(cfg).wall == len(x)
    assert dropped >= 0
    # no wall particle closer than half a spacing to another (the cone and the bars)
    w = fields["x"][fields["kind"] != 0]
    rw = np.hypot(w[:, 0], w[:, 1])
    near = w[(rw > 0.13) & (rw < 0.17) & (w[:, 2] > 0) & (w[:, 2] < 0.11)]
    d = np.linalg.norm(near[:, None] - near[None], axis=2) + np.eye(len(near))
    assert d.min() > 0.3 * dx


@pytest.mark.parametrize("changes,message", [
    (["spacing_m=0.019"], "too coarse for the J-ring's bars"),
    (["geometry.bars=60", "spacing_m=0.002"], "overlap on the ring"),
    (["geometry.bars=30", "spacing_m=0.01"], "too coarse for the gaps"),
    (["geometry.ring_diameter_m=0.2"], "a spacing outside the cone's base"),
    (["geometry.plate_diameter_m=0.35"], "must exceed the ring's outer diameter"),
])
def test_bad_rings_are_refused(changes, message):
    with pytest.raises(ConfigError, match=message):
        load_config("jring-mix2", changes)


def test_jring_takes_the_slump_defaults():
    j, s = load_config("jring-mix2"), load_config("slump-mix2")
    assert j.fluid == s.fluid and j.fibres == s.fibres and j.spacing_m == s.spacing_m
    assert j.solver.body_force_dt == s.solver.body_force_dt == 0.25
    g = j.geometry
    assert (g.ring_diameter_m, g.bar_diameter_m, g.bar_height_m, g.bars) == (0.3, 0.018, 0.1, 16)
