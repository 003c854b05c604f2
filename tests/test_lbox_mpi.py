"""The L-box (EN 12350-10): its geometry, and the gate's lift on real ranks (the L-box
cases are experimental: this guards the mechanics of the gate and the metrics, not the
passing ratio against the lab)."""
import json

import h5py
import numpy as np
import pytest

from mpirun import run_mpi
from parsph.cases import lbox
from parsph.config import ConfigError, _build
from parsph.kinds import AGGREGATE, FLUID, WALL


@pytest.mark.parametrize("bars,gap_m", [(3, 0.041), (2, (0.2 - 0.024) / 3), (0, 0.2)])
def test_lbox_geometry(bars, gap_m):
    """At dx = 10 mm: the leg holds 10 x 20 x 60 mix particles (12 L); the gate is a
    panel of 3 x 20 x 60 wall particles; a 12 mm bar (radius under a spacing) is one
    column of wall particles up the trough's 150 mm, at 41 mm clear gaps (3 bars); no two
    particles closer than a spacing, every wall normal a unit vector."""
    cfg = _build("lbox-mix1", {"spacing_m": 0.01, "geometry.bars": bars})
    _, f = lbox.setup(cfg)
    kind, x = f["kind"], f["x"]
    assert (kind == FLUID).sum() == 10 * 20 * 60
    assert f["moving_wall"].sum() == 3 * 20 * 60
    gate = x[f["moving_wall"] == 1]
    assert gate[:, 0].min() == pytest.approx(0.005) and gate[:, 0].max() == pytest.approx(0.025)
    bar = (f["wall_slip"] == 1) & (f["moving_wall"] == 0)
    assert bar.sum() == bars * 15
    assert np.all(f["wall_slip"][f["moving_wall"] == 1] == 1)
    assert lbox.bar_gap_m(cfg.geometry) == pytest.approx(gap_m)
    if bars:
        y = np.unique(np.round(x[bar, 1], 9))
        assert len(y) == bars
        assert np.diff(np.concatenate([[0.0], y, [0.2]])) == pytest.approx(
            [gap_m + 0.006] + [gap_m + 0.012] * (bars - 1) + [gap_m + 0.006])
    from scipy.spatial import cKDTree
    d, _ = cKDTree(x).query(x, k=2)
    assert d[:, 1].min() > 0.01 * (1 - 1e-9)
    n = f["wall_normal"][kind == WALL]
    assert np.linalg.norm(n, axis=1) == pytest.approx(1.0)


def test_lbox_refuses_a_spacing_the_bars_do_not_fit():
    """Three 30 mm bars leave 27.5 mm gaps: at most 13.75 mm spacing; 20 mm is refused
    by the leg (five particles across its 100 mm) before the bars."""
    with pytest.raises(ConfigError, match=r"too coarse for the bars .*at most half the gap, 0.01375 m"):
        _build("lbox-mix1", {"spacing_m": 0.015, "geometry.bar_diameter_m": 0.03})
    _build("lbox-mix1", {"spacing_m": 0.0135, "geometry.bar_diameter_m": 0.03})
    with pytest.raises(ConfigError, match="do not fit across"):
        _build("lbox-mix1", {"spacing_m": 0.01, "geometry.bar_diameter_m": 0.07})
    with pytest.raises(ConfigError, match="at least 5 particles across"):
        _build("lbox-mix1", {"spacing_m": 0.021})


@pytest.mark.mpi
def test_lbox_gate_lift_lets_the_mix_through_the_bars(tmp_path):
    """Mix 1 at dx = 20 mm (1,500 mix particles, 7,320 walls), the gate lifted by
    150 mm in 0.25 s, 0.5 s on 2 ranks: the gate ends 150 mm up and no mix rides on it,
    the mix passes the three bars (axes at x = 86 mm) into the trough, the front never
    moves back by more than a fifth of a spacing, and the metrics exist: H1 below the
    mean height of what is left in the leg (its surface is drawn down towards the gate)
    but above half of it, H2 = 0 (the front is far from the end). Measured: 957 of the
    1,500 particles left in the leg (mean height 0.38 m by count), H1 0.265 m; H1 is
    the average of ten lattice columns of a band two spacings wide, each cut at its
    first gap, so it moves by a few centimetres with the particles' order (0.317 m with
    the shifting of a43df87)."""
    out = tmp_path / "lbox"
    run_mpi("run_case.py", 2, out, "lbox-mix1", "--spacing", "0.02", "--end-time", "0.5",
            "--set", "geometry.gate_lift_time_s=0.25", "output.interval_s=10", timeout=900)
    s = json.loads((out / "summary.json").read_text())
    with h5py.File(out / "final_state.h5", "r") as f:
        x, kind = f["x"][()], f["kind"][()]
    mix = kind != WALL
    # the gate's panel (0 < x < 60 mm, inside the width): lifted by 0.15 m exactly
    panel = (kind == WALL) & (x[:, 0] > 0) & (x[:, 0] < 0.06) & (x[:, 1] > 0) & (x[:, 1] < 0.2) & (x[:, 2] > 0)
    assert x[panel, 2].min() == pytest.approx(0.15 + 0.01, abs=1e-9)
    assert x[mix, 2].max() < 0.65
    assert s["bars"] == 3 and s["bar_gap_m"] == pytest.approx(0.041)
    beyond = mix & (x[:, 0] > s["bars_axis_x_m"] + 0.006)
    assert beyond.sum() > 20, beyond.sum()
    t, front = np.array(s["front_history"]).T
    assert np.all(np.diff(front) > -0.2 * 0.02)
    assert front[-1] > s["bars_axis_x_m"] and s["front_m"] == pytest.approx(front[-1])
    leg_height = (mix & (x[:, 0] < 0)).sum() * 0.02 ** 3 / (0.1 * 0.2)
    assert 0.3 < leg_height < 0.5, leg_height
    assert 0.5 * leg_height < s["h1_m"] < leg_height, (s["h1_m"], leg_height)
    assert s["h2_m"] == 0.0 and s["passing_ratio"] == 0.0
    # the channel formula needs a layer that reaches the end
    assert np.isnan(s["h1_channel_m"]) and np.isnan(s["passing_ratio_channel"])
    # over the last 2 s (the whole run): H1 fell as the leg drained, from 0.6 m
    h1 = np.array(s["height_history"])[:, 1]
    assert s["h1_window_mean_m"] > s["h1_m"] and s["h1_window_range_m"] > 0.1
    assert s["h1_window_mean_m"] < 0.6 and s["h2_window_mean_m"] == 0.0 == s["passing_ratio_window_mean"]
    assert h1.min() <= s["h1_window_mean_m"] <= h1.max()
    assert np.isnan(s["t200_s"]) or s["t200_s"] > 0
    assert s["mix_volume_m3"] == pytest.approx(0.012, rel=1e-9)
    assert s["at_rest"] is False
    agg = s["aggregate_zones"]
    assert agg["count"] == (kind == AGGREGATE).sum() > 0
    assert len(agg["zone_counts"]) == 5 and sum(agg["zone_counts"]) == agg["count"]
    assert s["fibre_zones"]["count"] == s["fibres"]
    # the settlement over the floor, from the two ranks' columns, against the final state
    # on one rank
    from decomposition import Box, Distributor
    from mpi4py import MPI

    from parsph.homogeneity import settlement
    one = Distributor(Box((-1, -1, -1), (1, 1, 1)), comm=MPI.COMM_SELF)
    serial = settlement(x[mix], kind[mix], 0.02, one)
    assert set(s["settlement"]) == set(serial) >= {"matrix", "aggregate", "column_m"}
    for name in set(serial) - {"column_m"}:
        for key, value in serial[name].items():
            assert s["settlement"][name][key] == pytest.approx(value, rel=1e-9, abs=1e-12), (name, key)
