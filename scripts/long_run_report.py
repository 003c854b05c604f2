"""The figures of a long run (scripts/long-run) from its summary.json and run.log, and
a check of its invariant record: exits 1 when an invariant was not checked at every
step or did not hold.

usage: long_run_report.py DIR
"""
import json
import re
import sys
from pathlib import Path

run = Path(sys.argv[1])
s = json.loads((run / "summary.json").read_text())
log = (run / "run.log").read_text()
segments = len(re.findall(r"\] (start|restart) ", log))
figures = {
    "case": s["case"],
    "particles": s["particles"],
    "fibres": s["fibres"],
    "ranks": s["ranks"],
    "steps": s["steps"],
    "simulated_time_s": round(s["simulated_time_s"], 9),
    "shear_strain_final": s.get("shear_strain_final"),
    "wall_time_s": round(s["wall_time_s"], 1),
    "wall_s_per_step": round(s["wall_time_s"] / max(s["steps"], 1), 4),
    "run_segments": segments,
    "invariant_checks": s["invariant_checks"],
    "fibre_slab_crossings": s.get("fibre_slab_crossings", 0),
    "reference_fibre_rank_changes": s.get("fibre_rank_changes"),
    "rebalances": s["rebalances"],
    "fibre_length_error_max": s.get("fibre_length_error_max", 0.0),
    "fibre_stretch_per_step_max": s.get("fibre_stretch_per_step_max", 0.0),
    "mass_drift_max": s["mass_drift_max"],
    "volume_drift": s["volume_drift"],
    "angle_error_max": s.get("angle_error_max"),
    "health_check_share": s["health_check_share"],
    "pressure_cg_iterations_mean": round(s["pressure_cg_iterations_mean"], 2),
    "viscous_cg_iterations_mean": round(s["viscous_cg_iterations_mean"], 2),
}
for k, v in figures.items():
    print(f"{k} = {v}")
ok = (s["invariant_checks"] == s["steps"] and figures["fibre_length_error_max"] <= 1e-6
      and s["mass_drift_max"] <= 1e-10)
print("invariants: checked at every step and kept" if ok else "invariants: NOT kept at every step")
sys.exit(0 if ok else 1)
