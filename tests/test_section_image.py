"""Section images: rendering, and the analysis of a rendered section against the geometry
of the same fibres (factors, per-fibre angles, border and touching traces).

Run with ``-s`` to see the measured errors.
"""
from __future__ import annotations

import parsph  # noqa: F401  first: one BLAS thread per process (parsph/__init__.py)

import numpy as np
import pytest
from scipy.spatial import cKDTree

from fibre_scenes import A_F_M2, D_M, L_M, hard_core_block, isotropic
from parsph.section import (Section, Traces, eta_crossing_mean, eta_crossing_weighted,
                            eta_section_count, section_traces)
from parsph.section_image import (FIBRE_LEVEL, MATRIX_LEVEL, analyse_section_image, load_image,
                                  render_section, save_image)

Z = (0.0, 0.0, 1.0)
SIDE_M = 0.1
VF = 0.01
FACTORS = ("eta_crossing_mean", "eta_crossing_weighted", "eta_section_count")


@pytest.fixture(scope="module")
def block_traces():
    """The traces on z = 0 of a 100 x 100 x 60 mm block of non-interpenetrating isotropic
    fibres at V_f = 1% (seed 0): the image of the face z = 0 is the whole section."""
    a, b = hard_core_block(0, SIDE_M, 0.06, VF)
    return section_traces(a, b, Section(Z, (0, 0, 0)), L_M, D_M)


def _geometric(tr: Traces, area_m2: float, weights=None) -> np.ndarray:
    w = np.ones(len(tr)) if weights is None else weights
    use = w > 0
    return np.array([eta_crossing_mean(tr.cos_theta_n[use], w[use]),
                     eta_crossing_weighted(tr.weight[use], w[use]),
                     eta_section_count(w.sum(), D_M, VF, area_m2)])


def _match(res, tr: Traces, px: float):
    """Image traces matched to true ones by centre (within 1 px); angle errors (deg)."""
    t = res.traces
    dist, j = cKDTree(tr.uv_m).query(t.uv_m)
    ok = dist < px
    theta_err = np.abs(t.theta_n_deg - tr.theta_n_deg[j])
    in_plane_err = np.abs((t.in_plane_deg - tr.in_plane_deg[j] + 90.0) % 180.0 - 90.0)
    return ok, j, dist, theta_err, in_plane_err


def _error_table(theta_true, theta_err, in_plane_err) -> str:
    rows = []
    for lo, hi in ((0, 5), (5, 10), (10, 15), (15, 20), (20, 30), (30, 45), (45, 60), (60, 90)):
        s = (theta_true >= lo) & (theta_true < hi)
        if not s.any():
            continue
        ip = in_plane_err[s]
        f = np.isfinite(ip)
        ip_txt = (f"in-plane n={f.sum():3d} max {ip[f].max():5.2f} mean {ip[f].mean():.3f}"
                  if f.any() else "in-plane undefined (round)")
        rows.append(f"    theta_n {lo:2d}-{hi:2d} deg: n={s.sum():3d} theta_n err max "
                    f"{theta_err[s].max():5.2f} mean {theta_err[s].mean():.3f} | {ip_txt}")
    return "\n".join(rows)


# ---------------------------------------------------------------------------
# rendering
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("minor_px,ratio,angle", [(11.0, 1.0, 0.0), (11.0, 0.5, 33.0),
                                                  (5.5, 0.2, 71.0), (22.0, 0.9, 125.0)])
def test_render_covers_the_ellipse_area(minor_px, ratio, angle):
    px = D_M / minor_px
    tr = Traces(np.arange(1), np.zeros((1, 3)), np.array([[0.01, 0.01]]), np.array([ratio]),
                np.array([D_M / ratio]), np.array([D_M]), np.array([angle]), L_M, D_M)
    img, origin = render_section(tr, px, extent_m=(0, 0.02, 0, 0.02))
    cover = (img.astype(float) - MATRIX_LEVEL) / (FIBRE_LEVEL - MATRIX_LEVEL)
    area_px = np.pi * (D_M / ratio) * D_M / 4 / px ** 2
    assert cover.sum() == pytest.approx(area_px, rel=2e-3)
    # the centre of coverage is the ellipse's centre (u right, v up the image)
    rows, cols = np.indices(img.shape)
    uc = (cover * (cols + 0.5)).sum() / cover.sum() * px
    vc = (img.shape[0] - (cover * (rows + 0.5)).sum() / cover.sum()) * px
    assert (uc, vc) == (pytest.approx(0.01, abs=0.02 * px), pytest.approx(0.01, abs=0.02 * px))


# ---------------------------------------------------------------------------
# a whole section against its geometry
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("minor_px", [5.5, 11.0, 16.0])
def test_whole_section_image_matches_geometry(block_traces, minor_px):
    tr = block_traces
    px = D_M / minor_px
    img, origin = render_section(tr, px, extent_m=(0, SIDE_M, 0, SIDE_M))
    res = analyse_section_image(img, px, D_M, VF, origin_m=origin, whole_section=True)
    geo = _geometric(tr, SIDE_M ** 2)
    found = np.array([res.factors[k] for k in FACTORS])
    ok, j, dist, theta_err, in_plane_err = _match(res, tr, px)
    print(f"\n  whole section, d_f = {minor_px} px ({px * 1e3:.4f} mm/px, image {img.shape[1]} x "
          f"{img.shape[0]}): {len(tr)} true traces, {len(res.traces)} found, {ok.sum()} matched, "
          f"{res.merged_components} merged, {int(res.traces.border.sum())} on the border")
    for name, g, f in zip(FACTORS, geo, found):
        print(f"    {name}: image {f:.4f} geometry {g:.4f} difference {f - g:+.5f}")
    print(f"    centre error max {dist[ok].max() / px:.3f} px; theta_n error max "
          f"{theta_err[ok].max():.2f} mean {theta_err[ok].mean():.3f} deg; in-plane error max "
          f"{np.nanmax(in_plane_err[ok]):.2f} mean {np.nanmean(in_plane_err[ok]):.3f} deg "
          f"({np.isfinite(in_plane_err[ok]).sum()} defined)")
    print(_error_table(tr.theta_n_deg[j[ok]], theta_err[ok], in_plane_err[ok]))
    assert len(tr) >= 200
    assert np.all(np.abs(found - geo) < 0.02)
    if minor_px >= 10:  # traces about 10 px across or more: every one found, 3 deg
        assert len(res.traces) == len(tr) and ok.all()
        assert len(set(j)) == len(tr)
        assert theta_err.max() < 3.0
        assert np.nanmax(in_plane_err) < 3.0
        # the in-plane angle is withheld only for the round traces (minor/major > 0.97)
        defined = np.isfinite(res.traces.in_plane_deg)
        assert np.all(defined == (res.traces.cos_theta_n <= 0.97))


def test_theta_n_near_zero_is_ill_conditioned():
    """theta_n = arccos(minor/major): d theta_n = -d(ratio) / sin(theta_n). The ratio is
    measured to the same accuracy at every theta_n; the angle is not. 60 isolated traces
    per theta_n, random sub-pixel centres and in-plane angles, d_f = 11 px."""
    rng = np.random.default_rng(17)
    px = 0.05e-3
    rows = []
    for theta in (0.0, 2.0, 5.0, 10.0, 20.0, 45.0):
        c = np.cos(np.radians(theta))
        k = 60
        uv = (np.column_stack([np.arange(k) % 10, np.arange(k) // 10]) + 0.5) * 2e-3
        uv += rng.uniform(-0.5, 0.5, (k, 2)) * px
        tr = Traces(np.arange(k), np.zeros((k, 3)), uv, np.full(k, c), np.full(k, D_M / c),
                    np.full(k, D_M), rng.uniform(0, 180, k), L_M, D_M)
        img, origin = render_section(tr, px, extent_m=(0, 0.02, 0, 0.012))
        res = analyse_section_image(img, px, D_M, origin_m=origin, whole_section=True)
        ok, j, dist, theta_err, in_plane_err = _match(res, tr, px)
        assert ok.all() and len(res.traces) == k
        ratio_err = np.abs(res.traces.cos_theta_n - c)
        rows.append((theta, ratio_err.max(), theta_err.mean(), theta_err.max(),
                     np.nanmax(in_plane_err) if np.isfinite(in_plane_err).any() else np.nan))
    print("\n  near-round traces, d_f = 11 px (60 each):")
    for theta, r_max, t_mean, t_max, ip_max in rows:
        print(f"    theta_n {theta:4.1f} deg: |minor/major error| max {r_max:.4f}; theta_n error "
              f"mean {t_mean:.2f} max {t_max:.2f} deg; in-plane error max {ip_max:.2f} deg")
    rows = np.array(rows)
    assert np.all(rows[:, 1] < 0.003)  # the ratio is measured well at every theta_n
    assert np.all(rows[rows[:, 0] >= 10, 3] < 3.0)  # and so is theta_n away from 0
    assert np.all(np.isnan(rows[rows[:, 0] < 14, 4]))  # in-plane undefined for round traces


def test_cropped_window_border_traces():
    """A window cut out of a larger section: border traces are counted and left out, the
    others carry the Miles-Lantuejoul weights. Fibres here may interpenetrate (merged
    traces occur); the image must agree with the geometry under the same rule."""
    rng = np.random.default_rng(7)
    n = int(round(VF * (SIDE_M + L_M) ** 2 / A_F_M2))
    p = isotropic(n, rng)
    mid = np.column_stack([rng.uniform(-L_M / 2, SIDE_M + L_M / 2, (n, 2)), rng.uniform(-L_M / 2, L_M / 2, n)])
    tr = section_traces(mid - 0.5 * L_M * p, mid + 0.5 * L_M * p, Section(Z, (0, 0, 0)), L_M, D_M)
    px = 0.05e-3
    img, origin = render_section(tr, px, extent_m=(0, SIDE_M, 0, SIDE_M))
    res = analyse_section_image(img, px, D_M, VF, origin_m=origin)
    # the geometry under the image's rule: a trace whose box, grown by the 2 px rim and
    # half a pixel, reaches the frame is out; the rest weigh W H / ((W - b_w)(H - b_h))
    a, b = 0.5 * tr.major_m / px, 0.5 * tr.minor_m / px
    t = np.radians(tr.in_plane_deg)
    rx, ry = np.hypot(a * np.cos(t), b * np.sin(t)), np.hypot(a * np.sin(t), b * np.cos(t))
    cx, cy, w = tr.uv_m[:, 0] / px, tr.uv_m[:, 1] / px, SIDE_M / px
    visible = (cx + rx > 0) & (cx - rx < w) & (cy + ry > 0) & (cy - ry < w)
    cut = (cx - rx < 0) | (cx + rx > w) | (cy - ry < 0) | (cy + ry > w)
    near = (cx - rx - 2.5 <= 0) | (cx + rx + 2.5 >= w) | (cy - ry - 2.5 <= 0) | (cy + ry + 2.5 >= w)
    weight = np.where(near, 0.0, w * w / ((w - 2 * (rx + 2.5)) * (w - 2 * (ry + 2.5))))
    geo_same = _geometric(tr, SIDE_M ** 2, np.where(visible, weight, 0.0))
    centre_in = np.all((tr.uv_m >= 0) & (tr.uv_m < SIDE_M), axis=1)
    geo_all = _geometric(tr.select(centre_in), SIDE_M ** 2)
    found = np.array([res.factors[k] for k in FACTORS])
    n_border = int(res.traces.border.sum())
    print(f"\n  cropped window: {centre_in.sum()} traces centred in it, {n_border} on the border "
          f"(geometry: {int((cut & visible).sum())} cut by the frame, {int((near & visible).sum())} "
          f"within 2.5 px of it), {res.merged_components} merged blobs, {res.split_components} split "
          f"into {res.traces_from_splits}")
    for name, f, gs, ga in zip(FACTORS, found, geo_same, geo_all):
        print(f"    {name}: image {f:.4f}; geometry, same rule {gs:.4f} ({f - gs:+.4f}); all "
              f"centred in the window {ga:.4f} ({f - ga:+.4f})")
    assert int((cut & visible).sum()) <= n_border <= int((near & visible).sum())
    assert np.all(res.traces.edge_weight[res.traces.border] == 0)
    assert np.all(res.traces.edge_weight[~res.traces.border] > 1)
    assert np.all(np.abs(found - geo_same) < 0.02)


def test_touching_traces_are_split():
    """40 pairs of traces touching (overlapping by half a pixel), d_f = 11 px."""
    rng = np.random.default_rng(3)
    px = 0.05e-3
    b_px = 0.5 * D_M / px

    def inside(pts, c, a, b, ang):
        t = np.radians(ang)
        du, dv = pts[:, 0] - c[0], pts[:, 1] - c[1]
        x, y = du * np.cos(t) + dv * np.sin(t), -du * np.sin(t) + dv * np.cos(t)
        return (x / a) ** 2 + (y / b) ** 2 <= 1

    def outline(c, a, b, ang):
        s, t = np.linspace(0, 2 * np.pi, 720, endpoint=False), np.radians(ang)
        x, y = a * np.cos(s), b * np.sin(s)
        return np.column_stack([c[0] + x * np.cos(t) - y * np.sin(t), c[1] + x * np.sin(t) + y * np.cos(t)])

    uv, major, angle, cos = [], [], [], []
    for k in range(40):
        c = np.sqrt(rng.uniform(0.04, 1, 2))  # crossing density 2c, |cos| >= 0.2
        g = rng.uniform(0, 180, 2)
        a = b_px / c
        phi = rng.uniform(0, 2 * np.pi)
        e = np.array([np.cos(phi), np.sin(phi)])
        lo, hi = 0.0, a.sum() + 2 * b_px
        for _ in range(50):  # the separation at which they just touch
            m = 0.5 * (lo + hi)
            touch = (inside(outline(m * e, a[1], b_px, g[1]), (0, 0), a[0], b_px, g[0]).any()
                     or inside(outline((0, 0), a[0], b_px, g[0]), m * e, a[1], b_px, g[1]).any())
            lo, hi = (m, hi) if touch else (lo, m)
        centre = np.array([(k % 7 + 0.5), (k // 7 + 0.5)]) * 0.025
        uv += [centre, centre + (hi - 0.5) * px * e]
        major += list(2 * a * px)
        angle += list(g)
        cos += list(c)
    n = len(uv)
    tr = Traces(np.arange(n), np.zeros((n, 3)), np.array(uv), np.array(cos), np.array(major),
                np.full(n, D_M), np.array(angle), L_M, D_M)
    img, origin = render_section(tr, px, extent_m=(0, 0.175, 0, 0.175))
    res = analyse_section_image(img, px, D_M, origin_m=origin)
    ok, j, dist, theta_err, in_plane_err = _match(res, tr, px)
    print(f"\n  touching pairs: {res.merged_components} merged blobs, {res.split_components} split "
          f"into {res.traces_from_splits} traces; {ok.sum()} of {n} matched; centre error max "
          f"{dist[ok].max() / px:.2f} px; theta_n error max {theta_err[ok].max():.2f} mean "
          f"{theta_err[ok].mean():.3f} deg; in-plane error max {np.nanmax(in_plane_err[ok]):.2f} "
          f"mean {np.nanmean(in_plane_err[ok]):.3f} deg")
    assert (res.merged_components, res.split_components, res.traces_from_splits) == (40, 40, 80)
    assert ok.all() and len(set(j)) == n and res.traces.split.all()
    assert np.median(theta_err) < 1.0 and np.nanmedian(in_plane_err) < 1.0
    assert theta_err.max() < 5.0 and np.nanmax(in_plane_err) < 5.0


def test_dark_noisy_colour_photo_like_image(block_traces, tmp_path):
    """Dark traces on a light matrix, Gaussian noise of 4 grey levels, saved as a colour
    PNG: the polarity is found, and the factors still agree with the geometry."""
    tr = block_traces
    px = 0.05e-3
    img, origin = render_section(tr, px, extent_m=(0, SIDE_M, 0, SIDE_M))
    noisy = 255.0 - img + np.random.default_rng(21).normal(0, 4.0, img.shape)
    rgb = np.repeat(np.clip(np.rint(noisy), 0, 255).astype(np.uint8)[..., None], 3, axis=2)
    path = save_image(tmp_path / "photo.png", rgb)
    loaded = load_image(path)
    assert loaded.shape == img.shape
    res = analyse_section_image(loaded, px, D_M, VF, origin_m=origin, whole_section=True)
    geo = _geometric(tr, SIDE_M ** 2)
    found = np.array([res.factors[k] for k in FACTORS])
    ok, j, dist, theta_err, in_plane_err = _match(res, tr, px)
    print(f"\n  dark, noisy (sigma 4 levels), colour: {len(res.traces)} found of {len(tr)}, "
          f"{res.merged_components} merged; differences "
          + ", ".join(f"{k} {f - g:+.4f}" for k, f, g in zip(FACTORS, found, geo))
          + f"; theta_n error max {theta_err[ok].max():.2f} mean {theta_err[ok].mean():.3f}; "
            f"in-plane max {np.nanmax(in_plane_err[ok]):.2f}")
    assert len(res.traces) == len(tr) and ok.all()
    assert np.all(np.abs(found - geo) < 0.02)


def test_bad_images():
    with pytest.raises(ValueError, match="uniform"):
        analyse_section_image(np.full((20, 20), 7.0), 1e-4, D_M)
    with pytest.raises(ValueError, match="2D"):
        analyse_section_image(np.zeros((4, 4, 4)), 1e-4, D_M)
    with pytest.raises(ValueError, match="> 0"):
        analyse_section_image(np.eye(20), -1.0, D_M)
