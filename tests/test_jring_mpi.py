"""The J-ring on real ranks (experimental like the slump: this guards the mechanics of
the bars and the metrics, not the spread against the lab)."""
import json

import h5py
import numpy as np
import pytest

from mpirun import run_mpi
from parsph.cases import jring
from parsph.config import load_config
from parsph.kinds import WALL

pytestmark = pytest.mark.mpi

DX = 0.018


def test_mix_passes_the_fixed_bars(tmp_path):
    """Mix 1 at dx = 18 mm (the coarsest the bars allow: one column of wall particles
    per bar, 2.3 spacings of gap), the cone lifted at 0.15 m/s, 0.5 s on 2 ranks: every
    bar particle is where setup put it and at rest, mix has passed between the bars
    (more than 30 particles beyond the bars' outer edge: 68 measured; at 0.4 s, as this
    test ran before, 10 to 11, too close to its bound of 10), and the J-ring metrics are
    there: SFJ is the slump's spread, the blocking step PJ is the difference of the two
    annuli's heights and no lower than one spacing below 0."""
    out = tmp_path / "jring"
    run_mpi("run_case.py", 2, out, "jring-mix1", "--spacing", str(DX), "--end-time", "0.5",
            "--set", "solver.body_force_dt=0.25", "output.interval_s=10", timeout=900)
    s = json.loads((out / "summary.json").read_text())
    with h5py.File(out / "final_state.h5", "r") as f:
        x, v, kind = f["x"][()], f["v"][()], f["kind"][()]
    cfg = load_config("jring-mix1", ["solver.body_force_dt=0.25"], spacing=DX)
    bars, _, _ = jring.bars(cfg)
    assert len(bars) == 16 * 5      # one axis column of 5 layers per bar at 18 mm
    wall = kind == WALL
    # each bar particle has a wall particle at exactly its place, at rest
    d = np.linalg.norm(x[wall][None, :, :] - bars[:, None, :], axis=2)
    k = d.argmin(axis=1)
    assert d[np.arange(len(bars)), k].max() < 1e-12
    assert np.abs(v[wall][k]).max() == 0.0
    mix = ~wall
    r = np.hypot(x[mix, 0], x[mix, 1])
    ring_out = 0.15 + 0.009
    assert (r > ring_out).sum() > 30
    assert s["mix_outside_ring_fraction"] == pytest.approx((r > 0.15).sum() / mix.sum())
    assert s["sfj_m"] == s["final_spread_m"] > 2 * ring_out
    assert "t500j_s" in s and "t500_s" not in s       # 500 mm not reached by 0.5 s
    pj = s["blocking_step_m"]
    assert np.isfinite(pj) and pj >= -DX
    assert pj == pytest.approx(s["height_inside_ring_m"] - s["height_outside_ring_m"], abs=1e-12)
    assert 0 < s["height_outside_ring_m"] < s["height_inside_ring_m"] < 0.3
