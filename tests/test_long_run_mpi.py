"""A short version of the long run (scripts/long-run: shear-fibre with 25 fibres on 2
ranks cut along the flow, the slabs recut at 1% imbalance): every invariant is checked
after every step (parsph.health stops the run otherwise), the fibres cross slab faces
and the slabs are recut while it runs. The 10,000-step run is not a test (67 min
here on a loaded machine); its figures are in the README."""
import json
import os
import signal
from pathlib import Path

import pytest

import mpirun

pytestmark = pytest.mark.mpi
ROOT = Path(__file__).resolve().parent.parent
STEPS = 150


def test_short_long_run_keeps_every_invariant(tmp_path):
    out = tmp_path / "long"
    try:
        r = mpirun.run_command([str(ROOT / "scripts" / "long-run"), str(STEPS), str(out)], timeout=900)
    finally:
        # the ranks run in sessions of their own: kill whatever a timeout left
        for p in Path("/proc").iterdir():
            try:
                if p.name.isdigit() and str(out).encode() in (p / "cmdline").read_bytes():
                    os.kill(int(p.name), signal.SIGKILL)
            except OSError:
                pass
    assert r.returncode == 0, r.stdout + r.stderr
    assert "invariants: checked at every step and kept" in r.stdout
    s = json.loads((out / "summary.json").read_text())
    print({k: s[k] for k in ("steps", "invariant_checks", "fibre_slab_crossings", "rebalances",
                             "fibre_length_error_max", "mass_drift_max", "health_check_share")})
    assert s["steps"] == s["invariant_checks"] == STEPS
    assert s["particles"] == 1920 and s["fibres"] == 25 and s["ranks"] == 2
    assert s["fibre_slab_crossings"] > 0 and s["rebalances"] > 0
    assert s["fibre_length_error_max"] < 1e-12       # the constraint leaves rounding only
    assert s["mass_drift_max"] < 1e-13
