"""An L-box run's H1 and H2 read again from its snapshots, by the present
``parsph.cases.lbox.heights`` (the median of the columns' tops), beside the mean of the
columns with a column's mass ended by a gap of 1.5 spacings (parsph up to 2026-12-24), and
the L-box's rest test applied to the snapshots' series.

Printed: the time at which that series first meets the rest test, with H1, H2 and PL over
the test's window. With ``--plot``: both measures of H1 and H2 against time. With
``--json``: the rows (t, H1, H2, H1 and H2 by the mean, all in m) and the rest.

A run from before 2026-12-25 recorded the mean in its ``height_history``; this gives its
heights by the median without running it again. The rest found here is on the snapshots'
interval (0.1 s by default), where the run tests every step.

usage: python scripts/lbox_heights.py RUN_DIR [--plot PNG] [--json JSON]
"""
import argparse
import json
from pathlib import Path

import h5py
import numpy as np
from mpi4py import MPI

from decomposition import Box, Distributor
from parsph.cases import lbox
from parsph.config import load_config
from parsph.kinds import WALL

#: what lbox.depth_m took before 2026-12-25: a column's mass ends at a gap of 1.5 spacings
OLD_GAP_LAYERS = 1.5


def mean_depth_m(x, dx: float, width: float, x_lo: float, x_hi: float) -> float:
    """The depth of the mix over x_lo < x < x_hi as parsph read it up to 2026-12-24: the
    mean over the columns of the top of each column's mass (ended at a gap of 1.5
    spacings), m."""
    band = x[(x[:, 0] > x_lo) & (x[:, 0] < x_hi)][:, 1:]
    return float(lbox.column_tops_m(band, dx, width, OLD_GAP_LAYERS).mean())


def series(run: Path):
    """(cfg, rows of (t s, H1, H2, mean H1, mean H2 m), the first rest on the snapshots
    as (t s, lbox.window_heights) or None)."""
    cfg = load_config(str(run / "config.toml"))
    dist = Distributor(Box((-1, -1, -1), (1, 1, 1)), comm=MPI.COMM_SELF)
    dx, g = cfg.spacing_m, cfg.geometry
    band = lbox.HEIGHT_BAND_LAYERS * dx
    files = sorted((run / "snapshots").glob("*.h5"))
    if not files:
        raise SystemExit(f"{run}/snapshots holds no snapshot (*.h5)")
    rows, history, rest = [], [], None
    for fn in files:
        with h5py.File(fn, "r") as f:
            t = float(f.attrs["time_s"])
            ps = {"x": f["x"][()], "kind": f["kind"][()]}
        history.append((t, lbox.history(ps, dist, cfg)))
        mix = ps["x"][ps["kind"] != WALL]
        rows.append((t, *history[-1][1][1:],
                     mean_depth_m(mix, dx, g.width_m, -band, 0.0),
                     mean_depth_m(mix, dx, g.width_m, g.trough_length_m - band, g.trough_length_m)))
        if rest is None and lbox.at_rest(history, cfg) is not None:
            rest = (t, lbox.window_heights(history))
    return cfg, np.array(rows), rest


def plot(cfg, rows, rest, png: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 4.5))
    t = rows[:, 0]
    ax.plot(t, 1e3 * rows[:, 3], color="tab:blue", alpha=0.4, lw=1,
            label="H1, mean of the columns (gap 1.5 dx, before)")
    ax.plot(t, 1e3 * rows[:, 4], color="tab:orange", alpha=0.4, lw=1, label="H2, mean of the columns (before)")
    ax.plot(t, 1e3 * rows[:, 1], color="tab:blue", lw=2, label="H1, median of the columns (gap 2 dx, now)")
    ax.plot(t, 1e3 * rows[:, 2], color="tab:orange", lw=2, label="H2, median of the columns (now)")
    if rest:
        ax.axvline(rest[0], color="k", ls="--", lw=1)
        ax.text(rest[0] + 0.2, 10, f"rest test met at {rest[0]:.1f} s: "
                f"PL {rest[1]['passing_ratio_window_mean']:.2f}", fontsize=9)
    ax.set_xlabel("time from the start of the lift, t [s]")
    ax.set_ylabel("depth [mm]")
    ax.set_ylim(0, 140)
    ax.set_xlim(0, t[-1])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(f"{cfg.case} at dx = {1e3 * cfg.spacing_m:.2f} mm: H1 behind the gate, H2 at the "
                 f"trough's end (snapshots every {t[1] - t[0]:.2g} s)", fontsize=9)
    fig.tight_layout()
    fig.savefig(png, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--plot", type=Path)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    cfg, rows, rest = series(a.run)
    if rest:
        w = rest[1]
        print(f"rest test met on the snapshots at {rest[0]:.2f} s: H1 {1e3 * w['h1_window_mean_m']:.1f} mm, "
              f"H2 {1e3 * w['h2_window_mean_m']:.1f} mm, PL {w['passing_ratio_window_mean']:.3f} "
              "(means over the window)")
    else:
        print("the snapshots never meet the rest test")
    t, h1, h2 = rows[-1, :3]
    print(f"last snapshot, {t:.2f} s: H1 {1e3 * h1:.1f} mm, H2 {1e3 * h2:.1f} mm "
          f"(the mean of the columns: {1e3 * rows[-1, 3]:.1f} and {1e3 * rows[-1, 4]:.1f} mm)")
    if a.plot:
        plot(cfg, rows, rest, a.plot)
    if a.json:
        a.json.write_text(json.dumps({"rows_t_h1_h2_mean_h1_mean_h2_m": rows.tolist(), "rest": rest}))


if __name__ == "__main__":
    main()
