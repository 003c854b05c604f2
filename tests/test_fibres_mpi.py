"""Fibres in the flow on real ranks: Jeffery's rotation in shear, and N ranks = 1 rank
with fibres split across and crossing slab faces."""
import json

import h5py
import numpy as np
import pytest

from mpirun import run_mpi
from parsph.kinds import FIBRE_END

pytestmark = pytest.mark.mpi
EXACT = ["solver.pressure_rtol=1e-10", "solver.viscous_rtol=1e-10"]


def _run(tmp_path, name, nprocs, case, *sets, timeout=900):
    out = tmp_path / name
    run_mpi("run_case.py", nprocs, out, case, *(["--set", *sets] if sets else []), timeout=timeout)
    with h5py.File(out / "final_state.h5", "r") as f:
        state = {k: f[k][()] for k in ("x", "v", "p", "kind")}
    return json.loads((out / "summary.json").read_text()), state


def test_shear_fibre_follows_jeffery(tmp_path):
    """Five fibres (phi0 = 30 to 150 deg) in simple shear, gdot = 1/s, to gdot t = 10,
    on 2 ranks (6,240 particles, dx = 4 mm): the angle follows cot(phi) = cot(phi0) +
    gdot t within 2% of each fibre's angle change (0.77% measured, the 30 deg fibre;
    2.06% at 5 mm),
    the length is held to rounding after every step, and fibres cross the slab face."""
    s, _ = _run(tmp_path, "shear", 2, "shear-fibre")
    assert s["fibres"] == 5 and s["shear_strain_final"] == pytest.approx(10.0)
    assert s["angle_error_max"] < 0.02, s["angle_error_per_fibre"]
    assert s["fibre_length_error_max"] < 1e-6
    # the flow stretches a fibre by gdot dt sin(phi) cos(phi) per step before the correction
    assert 1e-3 < s["fibre_stretch_per_step_max"] < 2e-2
    assert s["fibre_rank_changes"] >= 2, s["fibre_rank_changes"]
    assert s["fibre_out_of_plane_max"] < 0.01
    # every fibre has turned towards the flow, none past it
    final, ref = np.array(s["fibre_angles_final_deg"]), np.array(s["fibre_angles_reference_final_deg"])
    assert np.all(final < 10.0) and np.all(np.abs(final - ref) < 1.0)
    # so the fibres lie along the flow: a2's principal direction is x
    o = s["orientation"]
    assert o["a2_eigenvalues"][0] > 0.95 and abs(o["a2_principal_direction"][0]) > 0.99
    assert o["eta_volume_x"] > 0.99 > 0.2 > o["eta_volume_z"]


@pytest.mark.parametrize("case,nprocs,sets", [
    # fibres whose ends lie on two ranks, and that drift across the face
    ("shear-fibre", 2, ["solver.max_steps=60"]),
    ("shear-fibre", 3, ["solver.max_steps=60"]),
    # random fibres in a collapsing column with a free surface
    ("dam-break", 2, ["solver.max_steps=12", "spacing_m=0.01", "geometry.tank_depth_m=0.1",
                      "fibres.count=12"]),
])
def test_fibres_n_ranks_equal_one_rank(tmp_path, case, nprocs, sets):
    """Positions (fibre ends among them), velocities and pressures on N ranks equal the
    1-rank run to 1e-8 relative (CG tolerances 1e-10); the fibre angles of the shear case
    agree at every step."""
    one, f1 = _run(tmp_path, "one", 1, case, *EXACT, *sets)
    many, fn = _run(tmp_path, "many", nprocs, case, *EXACT, *sets)
    assert many["fibres"] == one["fibres"] > 0 and many["steps"] == one["steps"]
    assert (f1["kind"] == FIBRE_END).sum() == 2 * one["fibres"]
    for k in ("x", "v", "p"):
        err = np.abs(f1[k] - fn[k]).max() / np.abs(f1[k]).max()
        assert err < 1e-8, (k, err)
    ends = f1["kind"] == FIBRE_END
    assert np.abs(f1["x"][ends] - fn["x"][ends]).max() < 1e-8 * np.abs(f1["x"]).max()
    assert many["fibre_length_error_max"] < 1e-6
    # the orientation summary: the same on every rank count, a2 of unit trace
    o1, on = one["orientation"], many["orientation"]
    assert o1["fibres"] == on["fibres"] == one["fibres"]
    assert np.trace(np.array(o1["a2"])) == pytest.approx(1.0, abs=1e-12)
    assert np.abs(np.array(o1["a2"]) - np.array(on["a2"])).max() < 1e-8
    assert abs(o1["eta_volume_x"] - on["eta_volume_x"]) < 1e-8
    if case == "shear-fibre":
        # a fibre crossed a slab face during the run (its midpoint changed rank)
        assert many["fibre_rank_changes"] >= 1
        a = np.array(one["angle_history_t_s_phi_deg"])
        b = np.array(many["angle_history_t_s_phi_deg"])
        assert np.abs(a - b).max() < 1e-6  # degrees
