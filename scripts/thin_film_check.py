"""How far a slump's late spread would creep by Bingham lubrication theory
(parsph.thin_film), against the SPH run's own spread, from the same profile.

The run's snapshot nearest ``--from`` gives the layer's height per ring (its mix
particles' lattice volume over each ring's area); the film then spreads it with the run's
density, plastic viscosity and yield stress. Printed: both diameters at the same times,
the film's rest by the slump's own test (the least-squares growth over the last 2 s below
1 mm/s) beside the run's, and the film's diameter long after, against Roussel & Coussot's;
with ``--plot``, both against time.

usage: python scripts/thin_film_check.py RUN_DIR [--from S] [--until S] [--ring M] [--plot PNG]
"""
import argparse
import json
import sys
import tomllib
from pathlib import Path

import h5py
import numpy as np

from parsph import thin_film
from parsph.cases.slump import REST_RATE_M_S, REST_WINDOW_S, fitted_growth
from parsph.kinds import WALL
from parsph.mixes import spread_radius
from parsph.snapshots import read_snapshot, snapshot_files


def rest(t: np.ndarray, d: np.ndarray) -> tuple[float, float] | None:
    """(time, diameter) at which the growth of ``d``, fitted over REST_WINDOW_S, first
    falls below REST_RATE_M_S (the slump's rest test), or None."""
    for i in range(len(t)):
        if t[i] - t[0] >= REST_WINDOW_S and fitted_growth(t[: i + 1], d[: i + 1]) < REST_RATE_M_S:
            return float(t[i]), float(d[i])
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--from", dest="start", type=float, default=10.0, help="start time, s (default 10)")
    ap.add_argument("--until", type=float, default=100.0, help="end time of the film, s (default 100)")
    ap.add_argument("--ring", type=float, default=0.001, help="ring width, m (default 1 mm)")
    ap.add_argument("--plot", type=Path, help="draw both diameters against time into this PNG")
    a = ap.parse_args(argv)
    if not (a.run / "summary.json").is_file():
        sys.exit(f"thin_film_check: no summary.json in {a.run} (a run that has not finished has "
                 f"none: its spread history is written at the end)")
    summary = json.loads((a.run / "summary.json").read_text())
    snaps = snapshot_files(a.run)
    if not snaps:
        sys.exit(f"thin_film_check: no snapshots in {a.run / 'snapshots'}")
    times = []
    for p in snaps:
        with h5py.File(p, "r") as f:
            times.append(float(f.attrs["time_s"]))
    snap = read_snapshot(snaps[int(np.argmin(np.abs(np.array(times) - a.start)))])
    t0, dx = float(snap["attrs"]["time_s"]), float(snap["attrs"]["spacing_m"])
    cfg = tomllib.loads(snap["attrs"]["config"])
    x, kind = snap["x"], snap["kind"]
    fluid = cfg["fluid"]
    rho, eta, tau0 = fluid["density_kg_m3"], fluid["viscosity_pa_s"], fluid["yield_stress_pa"]
    g = float(np.linalg.norm(cfg.get("gravity_m_s2", [0.0, 0.0, -9.81])))
    r = np.hypot(x[kind != WALL, 0], x[kind != WALL, 1])
    edges = np.arange(int(np.ceil(1.5 * r.max() / a.ring)) + 2) * a.ring
    h0 = thin_film.ring_profile(r, dx ** 3, edges)
    volume = float(len(r) * dx ** 3)
    film = thin_film.spread(edges, h0, rho, eta, tau0, a.until - t0, g=g, record_s=0.05, t0=t0)
    sph = np.array(summary["spread_history"])
    print(f"{a.run}: {summary['case']}, dx = {1e3 * dx:.2f} mm; rho {rho} kg/m3, eta {eta} Pa s, "
          f"tau0 {tau0} Pa; the film from the snapshot at t = {t0:.2f} s")
    print(f"{'t [s]':>8} {'film diameter [mm]':>20} {'SPH mean diameter [mm]':>24}")
    marks = [t0] + [t for t in (12, 15, 20, 25, 30, 35, 40, 50, 60, 80, 100, 150, 200) if t0 < t <= a.until]
    for t in marks:
        sph_d = f"{1e3 * np.interp(t, sph[:, 0], sph[:, 1]):24.1f}" if t <= sph[-1, 0] else f"{'-':>24}"
        print(f"{t:8.1f} {2e3 * np.interp(t, film.t_s, film.front_m):20.1f} {sph_d}")
    at = rest(film.t_s, 2.0 * film.front_m)
    print(f"film at rest (growth over {REST_WINDOW_S:g} s below {1e3 * REST_RATE_M_S:g} mm/s): "
          + (f"t = {at[0]:.2f} s, diameter {1e3 * at[1]:.1f} mm" if at else "not within the times"))
    # the run's own verdict, from its every step (the summary's history is thinned)
    print("SPH at rest: " + (f"t = {summary['time_to_rest_s']:.2f} s, diameter "
                             f"{1e3 * summary['final_spread_m']:.1f} mm" if summary.get("at_rest")
                             else "no"))
    state = "at rest" if film.at_rest else "still spreading"
    print(f"film at t = {film.t_s[-1]:.1f} s: diameter {2e3 * film.front_m[-1]:.1f} mm ({state}); "
          f"Roussel & Coussot: {2e3 * spread_radius(tau0, rho, volume, g):.1f} mm")
    if a.plot:
        plot(a.plot, summary, sph, film, at, 2.0 * spread_radius(tau0, rho, volume, g), t0)
        print(f"plot: {a.plot}")
    return 0


def plot(path: Path, summary: dict, sph: np.ndarray, film: thin_film.FilmSpread,
         at: tuple[float, float] | None, rc_d: float, t0: float):
    """Both mean diameters against time, mm, with the lab's SF, Roussel & Coussot's and
    the film's rest ``at`` (time, diameter) where it has one."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.2), dpi=120)
    ax = fig.add_subplot()
    ax.plot(sph[:, 0], 1e3 * sph[:, 1], label=f"SPH ({summary['case']})")
    ax.plot(film.t_s, 2e3 * film.front_m, "--", label=f"Bingham thin film from the SPH profile at {t0:.1f} s")
    lab = summary.get("lab_final_spread_m", 0.0)
    if lab and abs(lab - rc_d) < 0.005:
        # tau0 was inferred from the lab's SF: the two lines are one
        ax.axhline(1e3 * rc_d, color="k", ls=":", lw=0.8,
                   label="lab SF = Roussel & Coussot's rest (t -> infinity), tau0 inferred from it")
    else:
        ax.axhline(1e3 * rc_d, color="0.4", lw=0.8, label="Roussel & Coussot (at rest, t -> infinity)")
        if lab:
            ax.axhline(1e3 * lab, color="k", ls=":", lw=0.8, label="lab SF")
    if summary.get("at_rest"):
        ax.plot([summary["time_to_rest_s"]], [1e3 * summary["final_spread_m"]], "o", color="C0",
                label="SPH at rest (1 mm/s over 2 s)")
    if at:
        ax.plot([at[0]], [1e3 * at[1]], "o", color="C1", label="film at rest by the same test")
    ax.set_xlabel("time from the start of the lift [s]")
    ax.set_ylabel("spread, mean diameter [mm]")
    ax.set_ylim(1e3 * 0.8 * float(np.interp(t0, sph[:, 0], sph[:, 1])), 1e3 * 1.05 * max(rc_d, sph[:, 1].max()))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)


if __name__ == "__main__":
    raise SystemExit(main())
