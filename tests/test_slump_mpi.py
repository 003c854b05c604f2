"""The slump cone lift on real ranks (the slump cases are experimental: this guards the
mechanics of the lift, not the spread against the lab)."""
import json

import h5py
import numpy as np
import pytest

from mpirun import run_mpi
from parsph.kinds import FIBRE_END, WALL

pytestmark = pytest.mark.mpi


def test_cone_lift_releases_the_mix(tmp_path):
    """Mix 1 at dx = 18.5 mm (872 mix particles), the cone lifted at 0.15 m/s, 1.5 s on
    2 ranks: nothing of the mix rides up with the cone (without the release of walls
    under suction a skin of it reached z = 0.46 m), the mix spreads beyond the cone's
    base and keeps its fibres whole, and no particle moves faster than free fall from the
    cone's top (2.4 m/s)."""
    out = tmp_path / "slump"
    run_mpi("run_case.py", 2, out, "slump-mix1", "--spacing", "0.0185", "--end-time", "1.5",
            "--set", "solver.body_force_dt=0.25", timeout=600)
    s = json.loads((out / "summary.json").read_text())
    with h5py.File(out / "final_state.h5", "r") as f:
        x, v, kind = f["x"][()], f["v"][()], f["kind"][()]
    mix = kind != WALL
    # the seed's rule: round(Vf x the mix particles), the ends among them
    assert s["fibres"] == round(0.005 * mix.sum()) == (kind == FIBRE_END).sum() // 2 > 0
    assert s["fibre_length_error_max"] < 1e-6
    # the cone's bottom is at 0.225 m by now; the mix has slumped well below it
    assert x[mix, 2].max() < 0.1, x[mix, 2].max()
    assert np.linalg.norm(v[mix], axis=1).max() < 2.4
    t, d = np.array(s["spread_history"]).T
    assert d[0] == pytest.approx(0.2, abs=0.03)        # the cone's base
    assert d[-1] > 0.35 and s["final_spread_area_diameter_m"] > 0.3
    assert s["lab_final_spread_m"] == 0.76 and s["lab_t500_s"] == 3.0
