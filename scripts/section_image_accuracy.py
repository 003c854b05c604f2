"""Accuracy of the section-image analysis against the geometry (a measurement, not a test).

    .venv/bin/python scripts/section_image_accuracy.py [SCENES]     # default 6 scenes

Renders the face z = 0 of SCENES blocks (100 x 100 x 60 mm, V_f = 1%, isotropic fibres
that do not interpenetrate, seeds 0..SCENES-1; about 290 traces each) at 5.5, 8, 11, 16
and 22 px per fibre diameter, analyses each image as a whole section and prints the
per-fibre errors of theta_n and of the in-plane angle by theta_n band, all scenes pooled.
"""
from __future__ import annotations

import parsph  # noqa: F401  first: one BLAS thread per process

import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from fibre_scenes import D_M, L_M, hard_core_block  # noqa: E402
from parsph.section import Section, section_traces  # noqa: E402
from parsph.section_image import analyse_section_image, render_section  # noqa: E402

BANDS = ((0, 5), (5, 10), (10, 15), (15, 20), (20, 30), (30, 45), (45, 60), (60, 90))


def main(n_scenes: int) -> None:
    scenes = [section_traces(*hard_core_block(s), Section((0, 0, 1), (0, 0, 0)), L_M, D_M)
              for s in range(n_scenes)]
    for d_px in (5.5, 8.0, 11.0, 16.0, 22.0):
        px = D_M / d_px
        true_t, t_err, ip_err, found, total, factor_err = [], [], [], 0, 0, []
        for tr in scenes:
            img, origin = render_section(tr, px, extent_m=(0, 0.1, 0, 0.1))
            res = analyse_section_image(img, px, D_M, 0.01, origin_m=origin, whole_section=True)
            t = res.traces
            dist, j = cKDTree(tr.uv_m).query(t.uv_m)
            ok = (dist < px) & ~t.split
            found += int(ok.sum())
            total += len(tr)
            true_t.append(tr.theta_n_deg[j[ok]])
            t_err.append(np.abs(t.theta_n_deg[ok] - tr.theta_n_deg[j[ok]]))
            ip_err.append(np.abs((t.in_plane_deg[ok] - tr.in_plane_deg[j[ok]] + 90) % 180 - 90))
            c = tr.cos_theta_n
            factor_err.append([res.factors["eta_crossing_mean"] - c.mean(),
                               res.factors["eta_crossing_weighted"] - len(c) / tr.weight.sum()])
        true_t, t_err, ip_err = map(np.concatenate, (true_t, t_err, ip_err))
        fe = np.abs(np.array(factor_err)).max(axis=0)
        print(f"d_f = {d_px} px: {found} of {total} traces matched; theta_n error max {t_err.max():.2f} "
              f"mean {t_err.mean():.3f} deg; in-plane max {np.nanmax(ip_err):.2f} mean "
              f"{np.nanmean(ip_err):.3f} deg; factor differences max: crossing mean {fe[0]:.1e}, "
              f"weighted {fe[1]:.1e}")
        for lo, hi in BANDS:
            s = (true_t >= lo) & (true_t < hi)
            ip = ip_err[s][np.isfinite(ip_err[s])]
            ip_txt = f"in-plane max {ip.max():5.2f} mean {ip.mean():.3f}" if len(ip) else "in-plane undefined"
            print(f"   theta_n {lo:2d}-{hi:2d}: n={s.sum():4d} theta_n max {t_err[s].max():5.2f} "
                  f"mean {t_err[s].mean():.3f} | {ip_txt} (n={len(ip)})")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 6)
