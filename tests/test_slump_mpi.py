"""The slump cone lift on real ranks (the slump cases are experimental: this guards the
mechanics of the lift, not the spread against the lab)."""
import json

import h5py
import numpy as np
import pytest

from mpirun import run_mpi
from parsph.kinds import AGGREGATE, FIBRE_END, FLUID, WALL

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
        vf_file = f["fibres"].attrs["volume_fraction"], f["fibres"].attrs["volume_fraction_simulated"]
    mix = kind != WALL
    # the mix's Vf, and the share the simulated fibres make up (which `parsph
    # orientation` sets a section's count against): nf L pi d^2/4 over the mix's volume
    assert vf_file[0] == 0.005
    assert vf_file[1] == pytest.approx(s["fibre_volume_fraction_simulated"], rel=1e-9)
    assert vf_file[1] == pytest.approx(s["fibres"] * 0.03 * np.pi * 0.00055 ** 2 / 4
                                       / (mix.sum() * 0.0185 ** 3), rel=0.05)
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
    # the coarse aggregate: 833 / 2700 of the mix particles (the fibre ends, which weigh
    # as the mortar, among them), counted per ring
    agg = kind == AGGREGATE
    assert agg.sum() == round(0.3085 * mix.sum())
    rings = s["aggregate_rings"]
    assert rings["count"] == agg.sum() and sum(rings["zone_counts"]) == agg.sum()
    assert len(rings["zone_counts"]) == 5 and 0 <= rings["chi2_p_value"] <= 1
    assert s["fibre_rings"]["count"] == s["fibres"]
    assert set(s["fibre_sections"]) == {"centre_normal_x", "mid_radius_radial_normal",
                                        "mid_radius_tangential_normal"}
    # the settlement, from the columns the two ranks share, against the same statistics
    # of the final state on one rank
    from decomposition import Box, Distributor
    from mpi4py import MPI

    from parsph.homogeneity import settlement
    one = Distributor(Box((-1, -1, -1), (1, 1, 1)), comm=MPI.COMM_SELF)
    serial = settlement(x[mix], kind[mix], 0.0185, one)
    assert set(s["settlement"]) == {"matrix", "aggregate", "fibre_ends", "column_m"}
    assert s["settlement"]["column_m"] == pytest.approx(0.037)
    for name in ("matrix", "aggregate", "fibre_ends"):
        for key, value in serial[name].items():
            assert s["settlement"][name][key] == pytest.approx(value, rel=1e-9, abs=1e-12), (name, key)
    assert s["roussel_coussot_radius_m"] == pytest.approx(0.3795, abs=2e-3)


def test_the_step_grows_once_the_cone_stops(tmp_path):
    """solver.body_force_dt_after_lift: while the cone rises (0.2 s here) the step is
    C sqrt(h/g) with C = body_force_dt (0.1: 4.95 ms at dx = 18.5 mm), once it has stopped
    the after-lift factor's (0.3: 14.85 ms), read off the spread's time series (one entry
    a step) of Mix 1 at dx = 18.5 mm on 2 ranks. The cone rises slowly (6 cm at 0.3 m/s)
    and the CFL number is 0.5, so that the body-force limit, not the CFL's, sets the
    step in both phases."""
    out = tmp_path / "slump"
    run_mpi("run_case.py", 2, out, "slump-mix1", "--spacing", "0.0185", "--end-time", "0.6",
            "--set", "geometry.lift_time_s=0.2", "geometry.lift_height_m=0.06", "solver.cfl=0.5",
            "solver.body_force_dt=0.1", "solver.body_force_dt_after_lift=0.3",
            "solver.dt_max_s=0.05", "output.interval_s=10", timeout=600)
    s = json.loads((out / "summary.json").read_text())
    t = np.concatenate([[0.0], np.array(s["spread_history"])[:, 0]])
    assert len(t) == s["steps"] + 1  # the start, and every step
    dt = np.diff(t)
    limit = np.sqrt(1.3 * 0.0185 / 9.81)
    during, after = dt[t[1:] <= 0.2 + 1e-9], dt[t[:-1] >= 0.2 - 1e-9]
    assert t[1:][np.argmin(np.abs(t[1:] - 0.2))] == pytest.approx(0.2, abs=1e-9)  # the lift's end is a step's
    # measured: 4.95 ms for all but the last two steps of the lift (the remainder split
    # in two), 11.2 to 14.85 ms after it
    assert during.max() == pytest.approx(0.1 * limit, rel=1e-9)
    assert after.max() == pytest.approx(0.3 * limit, rel=1e-9)


@pytest.mark.parametrize("tau0_pa,end_s,error_max", [
    # measured at 1.5 s: +0.1% (H/R = 0.22); at 2.5 s: -6.5% (H/R = 0.15), still
    # creeping by a few mm/s as the layer thins to three particles
    (200.0, 1.5, 0.05),
    (100.0, 2.5, 0.10),
])
def test_roussel_coussot_spread(tmp_path, tau0_pa, end_s, error_max):
    """Roussel & Coussot (2005): a Bingham fluid (eta = 40 Pa s, rho = 2300 kg/m3, no
    fibres) released at once from the Abrams cone spreads to the radius
    R = (225 rho g Omega^2 / (128 pi^2 tau0))^(1/5), here for the lattice's 5.50 L at
    dx = 12 mm (3,200 mix particles) on 2 ranks. tau0 = 50 Pa (R = 0.30 m, a layer of
    20 mm, under two spacings) is beyond this resolution: -16% at 1.5 s."""
    out = tmp_path / "rc"
    run_mpi("run_case.py", 2, out, "slump-bingham", "--spacing", "0.012", "--end-time", str(end_s),
            "--set", f"fluid.yield_stress_pa={tau0_pa}", "geometry.lift_time_s=0",
            "output.interval_s=10", timeout=900)
    s = json.loads((out / "summary.json").read_text())
    assert s["mix_volume_m3"] == pytest.approx(5.50e-3, rel=0.01)
    radius = (225 * 2300 * 9.81 * s["mix_volume_m3"] ** 2 / (128 * np.pi ** 2 * tau0_pa)) ** 0.2
    assert s["roussel_coussot_radius_m"] == pytest.approx(radius, rel=1e-12)
    assert abs(s["spread_radius_error"]) < error_max, s["spread_radius_error"]
    # a thin spread (the formula's premise) that has stopped falling
    assert s["height_over_radius"] < 0.3
    t, d = np.array(s["spread_history"]).T
    late = t > 0.6 * end_s
    assert (d[late][-1] - d[late][0]) / (t[late][-1] - t[late][0]) < 0.03  # m/s


def test_viscous_spread_against_huppert(tmp_path):
    """Huppert (1982): a Newtonian fluid (tau0 = 0, eta = 40 Pa s, rho = 2300 kg/m3)
    released at once from the Abrams cone spreads as R = 0.894 (rho g Omega^3 t /
    (3 eta))^(1/8) once its layer is thin and inertia spent, here at dx = 12 mm on 2
    ranks to 1.2 s. This is the flow that sets t500: it checks the slump's dynamics (the
    viscous predictor, the no-slip plate), where Roussel & Coussot checks its statics.
    Measured from 0.3 s on: the radius of the footprint's area +0.8 to +2.9%, the mean of
    the two diameters (each extent plus a spacing) +4.1 to +5.7% (at 6.15 mm, -0.2 to
    +2.8% and +0.8 to +3.5%)."""
    out = tmp_path / "huppert"
    run_mpi("run_case.py", 2, out, "slump-bingham", "--spacing", "0.012", "--end-time", "1.2",
            "--set", "fluid.yield_stress_pa=0", "geometry.lift_time_s=0",
            "output.interval_s=10", timeout=900)
    s = json.loads((out / "summary.json").read_text())
    rho_g = 2300 * 9.81
    omega = float(np.pi * 0.3 * (0.1 ** 2 + 0.1 * 0.05 + 0.05 ** 2) / 3)  # the exact cone

    def huppert(t):
        return 0.8939 * (rho_g * omega ** 3 * t / (3 * 40.0)) ** 0.125

    assert s["huppert_radius_m"] == pytest.approx(huppert(s["simulated_time_s"]), rel=0.01)
    assert s["huppert_t500_s"] == pytest.approx((0.25 / 0.8939) ** 8 * 120.0 / (rho_g * omega ** 3), rel=0.03)
    assert abs(s["huppert_area_radius_error"]) < 0.05, s["huppert_area_radius_error"]
    assert abs(s["huppert_radius_error"]) < 0.08, s["huppert_radius_error"]
    t, d = np.array(s["spread_area_diameter_history"]).T
    for when in (0.4, 0.8):
        r = 0.5 * np.interp(when, t, d)
        assert abs(r / huppert(when) - 1) < 0.06, (when, r, huppert(when))
    # still spreading, as a fluid without yield stress must
    assert d[-1] > np.interp(0.8, t, d) + 0.005


def test_roussel_coussot_spread_comes_to_rest_at_paper_resolution(tmp_path):
    """Roussel & Coussot at the paper's dx = 6.15 mm (23,656 mix particles, 85,900 in
    all) on 2 ranks, tau0 = 200 Pa, released at once: the spread comes to rest (its
    diameter's least-squares growth over the last 2 s is below 1 mm/s) and the run stops
    there, at a radius within 5% of R = (225 rho g Omega^2 / (128 pi^2 tau0))^(1/5) =
    0.227 m, and the mix not compressed: in the spread's core (within 50 mm of the axis,
    a spacing above the plate to two below the top) its particles are within 3% of one
    per dx^3. Measured with p = 0 as deep as the kernel sum puts it
    (solver.surface_offset = kernel-sum, 2026-12-23): at rest at 3.35 s, -2.3%, core
    density 0.996, H/R 0.26, profile volume share 1.06 (584 steps, 125 s); with p = 0
    half a spacing beyond every free-surface particle, 4.04 s and -3.0%. The share (the
    volume under each dx x dx cell's highest particle plus half a spacing) is a gauge of
    the surface's order as much as of the volume: it reads 0.90 to 1.11 for one spread
    depending on the cells' size (docs/slump-notes.md). Before the incremental projection this spread
    crept by 5 mm/s at 5 s."""
    out = tmp_path / "rc-paper"
    run_mpi("run_case.py", 2, out, "slump-bingham", "--end-time", "5",
            "--set", "fluid.yield_stress_pa=200", "geometry.lift_time_s=0",
            "output.interval_s=10", timeout=1500)
    s = json.loads((out / "summary.json").read_text())
    assert s["spacing_m"] == 0.00615 and s["fluid_particles"] == 23656
    assert s["at_rest"] is True
    assert s["time_to_rest_s"] == pytest.approx(s["simulated_time_s"]) and s["simulated_time_s"] < 5
    assert abs(s["spread_radius_error"]) < 0.05, s["spread_radius_error"]
    assert abs(s["spread_profile_volume_share"] - 1) < 0.1, s["spread_profile_volume_share"]
    with h5py.File(out / "final_state.h5", "r") as f:
        x, kind = f["x"][()], f["kind"][()]
    z = x[kind != WALL, 2]
    core = np.hypot(x[kind != WALL, 0], x[kind != WALL, 1]) < 0.05
    lo, hi = 0.00615, np.percentile(z[core], 99) - 1.5 * 0.00615
    band = core & (z >= lo) & (z < hi)
    density = band.sum() * 0.00615 ** 3 / (np.pi * 0.05 ** 2 * (hi - lo))
    assert abs(density - 1) < 0.03, density
    assert s["height_over_radius"] < 0.3
    # the rest test's growth, fitted over the last 2 s from every step: under 1 mm/s, and
    # the fit of the 400 entries the summary keeps (about three steps in five) within
    # 0.05 mm/s of it
    assert s["spread_growth_fit_m_s"] < 1e-3
    t, d = np.array(s["spread_history"]).T
    last = t >= t[-1] - 2.0
    assert s["spread_growth_fit_m_s"] == pytest.approx(np.polyfit(t[last], d[last], 1)[0], abs=5e-5)
