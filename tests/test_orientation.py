"""Fibre orientation: angles, PDF, orientation tensor, cut sections and their factors,
reading a run. The statistical checks use fixed seeds and assert against analytic
values (isotropic, planar random, aligned sets), never against the code's own output.

Run with ``-s`` to see the measured values.
"""
from __future__ import annotations

import parsph  # noqa: F401  first: one BLAS thread per process (parsph/__init__.py)

import h5py
import numpy as np
import pytest
from scipy import integrate

from fibre_scenes import A_F_M2, D_M, L_M, isotropic, planar, slab
from parsph.kinds import FIBRE_END, FLUID, WALL
from parsph.orientation import (angles, axis_directions, in_plane_axes, isotropy_chi_square,
                                orientation_pdf, orientation_tensor, principal, reference_frames,
                                ring_stats, theta_marginal)
from parsph.run_reader import RunReadError, load_fibres
from parsph.section import (Section, concrete_section_area, crossing_weight_cap, eta_crossing_mean,
                            eta_crossing_weighted, eta_section_count, eta_volume, section_factors,
                            section_traces)

Z = np.array([0.0, 0.0, 1.0])
W_MAX = float(np.hypot(1.0, L_M / D_M))  # the weight cap of the 30 mm x 0.55 mm fibres


def _factors(p, rng, side_m=0.2):
    a, b, area, volume = slab(p, rng, side_m)
    vf = len(p) * L_M * A_F_M2 / volume
    f, traces = section_factors(a, b, Section(Z, (0, 0, 0)), L_M, D_M, vf, area)
    return f, traces


def _report(name, value, target, tol):
    print(f"\n  {name}: {value:.4f} (target {target:.4f} +- {tol:.4f}, off by {value - target:+.4f})")


# ---------------------------------------------------------------------------
# angles and frames
# ---------------------------------------------------------------------------


def test_in_plane_axes_are_cyclic_and_right_handed():
    for n, (u, v) in {(0, 0, 1): ((1, 0, 0), (0, 1, 0)), (1, 0, 0): ((0, 1, 0), (0, 0, 1)),
                      (0, 1, 0): ((0, 0, 1), (1, 0, 0))}.items():
        uu, vv = in_plane_axes(n)
        np.testing.assert_allclose(uu, u, atol=1e-15)
        np.testing.assert_allclose(vv, v, atol=1e-15)
    n = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    u, v = in_plane_axes(n)
    np.testing.assert_allclose([u @ n, v @ n, u @ v, u @ u, v @ v], [0, 0, 0, 1, 1], atol=1e-14)
    np.testing.assert_allclose(np.cross(u, v), n, atol=1e-14)


def test_angles_recover_known_directions_and_fold_the_sign():
    rng = np.random.default_rng(11)
    theta = rng.uniform(0, np.pi / 2, 200)
    phi = rng.uniform(0, 2 * np.pi, 200)
    p = np.column_stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    u, w = in_plane_axes(Z)  # x, y
    for sign in (1.0, -1.0):  # a fibre's axis has no sign
        t, f = angles(sign * p, Z, u, w)
        np.testing.assert_allclose(t, theta, atol=1e-12)
        np.testing.assert_allclose(np.angle(np.exp(1j * (f - phi))), 0, atol=1e-12)


def test_radial_frame_is_r_t_z():
    mid = np.array([[2.0, 1.0, 5.0], [1.0, 3.0, -2.0]])  # centre (1, 1): along +x and +y
    e, u, w = reference_frames(mid, "radial", centre=(1.0, 1.0, 0.0))
    np.testing.assert_allclose(e, [[1, 0, 0], [0, 1, 0]], atol=1e-15)
    np.testing.assert_allclose(u, [[0, 1, 0], [-1, 0, 0]], atol=1e-15)  # counter-clockwise
    np.testing.assert_allclose(w, [[0, 0, 1], [0, 0, 1]], atol=1e-15)
    # a radial fibre has theta = 0 about the radial reference, a vertical one 90 deg, phi 90
    t, f = angles(np.array([[-1.0, 0, 0], [0, 0, 1.0]]), e, u, w)
    np.testing.assert_allclose(np.degrees(t), [0, 90], atol=1e-12)
    assert np.degrees(f[1]) == pytest.approx(90.0)


def test_zero_length_fibre_is_an_error():
    with pytest.raises(ValueError, match="same point"):
        axis_directions([[0, 0, 0]], [[0, 0, 0]])


# ---------------------------------------------------------------------------
# the PDF and the chi-square test of isotropy
# ---------------------------------------------------------------------------


def test_pdf_normalised_with_the_sin_jacobian():
    rng = np.random.default_rng(1)
    p = isotropic(10_000, rng)
    t, f = angles(p, Z, *in_plane_axes(Z))
    pdf = orientation_pdf(t, f, 9, 18)
    assert np.sum(pdf.psi * pdf.solid_angle_sr) == pytest.approx(1.0, abs=1e-12)
    # the integral of psi sin(theta) dtheta dphi by the midpoint rule on the bins
    tc = 0.5 * (pdf.theta_edges[1:] + pdf.theta_edges[:-1])
    quad = np.sum(pdf.psi * np.sin(tc)[:, None]) * np.diff(pdf.theta_edges)[0] * np.diff(pdf.phi_edges)[0]
    assert quad == pytest.approx(1.0, abs=0.01)
    # flat: every bin near 1/(2 pi), the polar bins (fewest fibres) within 4 sigma of Poisson
    expected = 10_000 * pdf.solid_angle_sr / (2 * np.pi)
    z = (pdf.counts - expected) / np.sqrt(expected)
    print(f"\n  isotropic psi: mean {pdf.psi.mean():.4f} (1/(2 pi) = {1 / (2 * np.pi):.4f}), "
          f"max |z| per bin {np.abs(z).max():.2f}")
    assert np.abs(z).max() < 4.0
    density, edges = theta_marginal(t, 18)
    tc = 0.5 * (edges[1:] + edges[:-1])
    assert np.max(np.abs(density - np.sin(tc))) < 0.08  # the isotropic marginal is sin(theta)


def test_chi_square_isotropic_passes_aligned_fails():
    rng = np.random.default_rng(2)
    p = isotropic(10_000, rng)
    t, f = angles(p, Z, *in_plane_axes(Z))
    chi2, dof, pval = isotropy_chi_square(t, f, 6, 12)
    print(f"\n  isotropic 1e4: chi2 = {chi2:.1f}, dof = {dof}, p = {pval:.3f}")
    assert pval > 1e-3
    chi2e, dofe, pvale = isotropy_chi_square(t, f, 6, 12, equal_solid_angle=True)
    print(f"  isotropic 1e4, equal-solid-angle bins: chi2 = {chi2e:.1f}, dof = {dofe}, p = {pvale:.3f}")
    assert pvale > 1e-3
    # the expected counts matter: N / bins (ignoring sin theta) rejects an isotropic set
    naive = (np.histogram2d(t, f, bins=(np.linspace(0, np.pi / 2, 7), np.linspace(0, 2 * np.pi, 13)))[0]
             - 10_000 / 72) ** 2 / (10_000 / 72)
    assert naive.sum() > 1000
    # a strongly aligned set (about 10 deg around z) fails the same test
    q = Z + 0.2 * rng.normal(size=(10_000, 3))
    q /= np.linalg.norm(q, axis=1)[:, None]
    t2, f2 = angles(q, Z, *in_plane_axes(Z))
    chi2a, _, pa = isotropy_chi_square(t2, f2, 6, 12)
    print(f"  aligned 1e4: chi2 = {chi2a:.0f}, p = {pa:.3g}")
    assert pa < 1e-10
    # and so does a weakly anisotropic one: 10% of fibres along z
    mix = np.vstack([isotropic(9_000, rng), np.tile(Z, (1_000, 1))])
    t3, f3 = angles(mix, Z, *in_plane_axes(Z))
    assert isotropy_chi_square(t3, f3, 6, 12)[2] < 1e-10


def test_chi_square_refuses_bins_with_too_few_expected():
    rng = np.random.default_rng(3)
    t, f = angles(isotropic(50, rng), Z, *in_plane_axes(Z))
    with pytest.raises(ValueError, match="< 5"):
        isotropy_chi_square(t, f, 6, 12)


# ---------------------------------------------------------------------------
# orientation tensor and regions
# ---------------------------------------------------------------------------


def test_a2_isotropic_is_a_third_of_identity():
    a2 = orientation_tensor(isotropic(10_000, np.random.default_rng(4)))
    err = np.abs(a2 - np.eye(3) / 3).max()
    print(f"\n  isotropic a2: max |a2 - I/3| = {err:.4f} (sampling sigma ~0.003)")
    assert err < 0.01
    assert np.trace(a2) == pytest.approx(1.0, abs=1e-12)


def test_a2_aligned_eigen():
    d = np.array([2.0, -1.0, 0.5]) / np.linalg.norm([2.0, -1.0, 0.5])
    p = np.tile(d, (100, 1)) * np.where(np.arange(100) % 2, 1.0, -1.0)[:, None]  # signs mixed
    vals, vec = principal(orientation_tensor(p))
    np.testing.assert_allclose(vals, [1, 0, 0], atol=1e-12)
    assert abs(vec @ d) == pytest.approx(1.0, abs=1e-12)
    vals, vec = principal(orientation_tensor(np.tile([1.0, 0, 0], (10, 1))))
    np.testing.assert_allclose(vals, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(vec, [1, 0, 0], atol=1e-12)


def test_ring_stats_radial_and_tangential_fibres():
    rng = np.random.default_rng(5)
    r = rng.uniform(0.0, 0.3, 400)
    phi = rng.uniform(0, 2 * np.pi, 400)
    centre = np.array([0.5, 0.5, 0.0])
    mid = centre + np.column_stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(0, 0.05, 400)])
    radial = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(400)])
    tangential = np.column_stack([-np.sin(phi), np.cos(phi), np.zeros(400)])
    edges = [0.0, 0.1, 0.2, 0.3]
    for p, diag, eta in ((radial, [1, 0, 0], 1.0), (tangential, [0, 1, 0], 0.0)):
        rings = ring_stats(p, mid, centre, edges)
        assert [x.count for x in rings] == [int(np.sum((r >= lo) & (r < hi)))
                                            for lo, hi in zip(edges[:-1], edges[1:])]
        for ring in rings:
            np.testing.assert_allclose(np.diag(ring.a2_local), diag, atol=1e-12)
            np.testing.assert_allclose(ring.eigenvalues, [1, 0, 0], atol=1e-12)
            assert ring.eta_radial == pytest.approx(eta, abs=1e-12)
    # isotropic fibres: a2 in the local frame is I/3 in every ring, eta_radial 1/2
    rings = ring_stats(isotropic(400, rng), mid, centre, edges)
    for ring in rings:
        assert np.abs(ring.a2_local - np.eye(3) / 3).max() < 0.12
        assert abs(ring.eta_radial - 0.5) < 0.1
    with pytest.raises(ValueError):
        ring_stats(radial, mid, centre, [0.2, 0.1])


# ---------------------------------------------------------------------------
# sections: crossings, traces, factors
# ---------------------------------------------------------------------------


def test_trace_of_one_fibre():
    # a fibre at 60 deg to the normal z, in the xz plane, crossing z = 0.1 at x = 0.3
    t = np.radians(60.0)
    p = np.array([np.sin(t), 0.0, np.cos(t)])
    x0 = np.array([0.3, 0.2, 0.1])
    a, b = x0 - 0.01 * p, x0 + 0.02 * p
    tr = section_traces([a], [b], Section((0, 0, 2.0), (5.0, 5.0, 0.1)), 0.03, 0.001)
    assert len(tr) == 1
    np.testing.assert_allclose(tr.centre_m[0], x0, atol=1e-14)
    np.testing.assert_allclose(tr.uv_m[0], [0.3 - 5.0, 0.2 - 5.0], atol=1e-14)
    assert tr.cos_theta_n[0] == pytest.approx(0.5)
    assert tr.major_m[0] == pytest.approx(0.002) and tr.minor_m[0] == 0.001
    assert tr.in_plane_deg[0] == pytest.approx(0.0, abs=1e-12)
    # reversed ends: the same trace (the in-plane angle is an axis, in [0, 180))
    tr2 = section_traces([b], [a], Section((0, 0, -1.0), (0, 0, 0.1)), 0.03, 0.001)
    assert tr2.in_plane_deg[0] == pytest.approx(0.0, abs=1e-9) or tr2.in_plane_deg[0] == pytest.approx(180.0)
    # nearly in the plane: the major axis is capped at the fibre's longest chord
    q = np.array([np.cos(1e-4), 0, np.sin(1e-4)])
    tr3 = section_traces([x0 - 0.015 * q], [x0 + 0.015 * q], Section(Z, x0), 0.03, 0.001)
    assert tr3.major_m[0] == pytest.approx(np.hypot(0.03, 0.001))
    assert tr3.weight[0] == pytest.approx(crossing_weight_cap(0.03, 0.001))
    # not crossing, and an end exactly on the plane (counted on its positive side only)
    assert len(section_traces([[0, 0, 0.2]], [[0, 0, 0.3]], Section(Z, x0), 0.03, 0.001)) == 0
    on = [[0, 0, 0.1]]
    assert len(section_traces(on, [[0, 0, 0.05]], Section(Z, x0), 0.03, 0.001)) == 1
    assert len(section_traces(on, [[0, 0, 0.15]], Section(Z, x0), 0.03, 0.001)) == 0
    # the in-plane angle from u towards v for a section normal to x (u = y, v = z)
    p4 = np.array([0.5, np.cos(np.radians(30)), np.sin(np.radians(30))])
    p4 /= np.linalg.norm(p4)
    tr4 = section_traces([-0.01 * p4], [0.01 * p4], Section((1, 0, 0), (0, 0, 0)), 0.03, 0.001)
    assert tr4.in_plane_deg[0] == pytest.approx(30.0)


def test_isotropic_factors():
    """1e4 isotropic fibres in a slab one fibre length thick: about 5,000 cross."""
    f, traces = _factors(isotropic(10_000, np.random.default_rng(6)), np.random.default_rng(60))
    n_c = f["crossing_fibres"]
    # N_c ~ Binomial(N, 1/2): the section count's sampling error
    sigma_count = 0.5 * np.sqrt(1.0 / 10_000)
    _report("eta_volume (1e4 isotropic)", f["eta_volume"], 0.5, 0.01)
    _report(f"eta_crossing_mean ({n_c} crossings)", f["eta_crossing_mean"], 2 / 3, 0.01)
    _report("eta_crossing_weighted", f["eta_crossing_weighted"], 0.5, 0.02)
    _report("eta_section_count", f["eta_section_count"], 0.5, 3 * sigma_count)
    assert abs(f["eta_volume"] - 0.5) < 0.01
    assert abs(f["eta_crossing_mean"] - 2 / 3) < 0.01
    assert abs(f["eta_crossing_weighted"] - 0.5) < 0.02
    assert abs(f["eta_section_count"] - 0.5) < 3 * sigma_count
    assert f["crossing_weight_cap"] == pytest.approx(W_MAX)


def test_isotropic_crossing_statistics_1e5():
    """1e5 isotropic fibres (about 50,000 crossings) against the analytic values of the
    estimators as defined, with the weight cap: the crossing |cos| has density 2c, so
    E[min(1/c, W)] = 2 - 1/W and the capped weighted factor tends to 1/(2 - 1/W)."""
    f, traces = _factors(isotropic(100_000, np.random.default_rng(7)), np.random.default_rng(70))
    n_c = f["crossing_fibres"]
    target_w = 1.0 / (2.0 - 1.0 / W_MAX)
    var_w = 1.0 + 2.0 * np.log(W_MAX) - (2.0 - 1.0 / W_MAX) ** 2  # Var(min(1/c, W)), c ~ 2c dc
    sigma_w = np.sqrt(var_w / n_c) * target_w ** 2
    sigma_m = np.sqrt((0.5 - 4.0 / 9.0) / n_c)
    _report(f"eta_crossing_mean (1e5, {n_c} crossings)", f["eta_crossing_mean"], 2 / 3, 3 * sigma_m)
    _report("eta_crossing_weighted vs the capped limit", f["eta_crossing_weighted"], target_w, 3 * sigma_w)
    _report("eta_volume (1e5)", f["eta_volume"], 0.5, 0.01)
    assert abs(f["eta_crossing_mean"] - 2 / 3) < 3 * sigma_m
    assert abs(f["eta_crossing_weighted"] - target_w) < 3 * sigma_w
    assert abs(f["eta_crossing_weighted"] - 0.5) < 0.02
    # the weights are bounded by the cap
    assert traces.weight.max() <= W_MAX + 1e-12


def test_aligned_factors_are_one():
    rng = np.random.default_rng(8)
    for n in ((0, 0, 1.0), (0, 0, -1.0)):
        f, traces = _factors(np.tile(n, (2_000, 1)), rng)
        assert f["crossing_fibres"] == 2_000  # a slab one length thick: every fibre crosses
        for name in ("eta_volume", "eta_section_count", "eta_crossing_mean", "eta_crossing_weighted"):
            assert f[name] == pytest.approx(1.0, abs=1e-12), name


def test_planar_random_factors():
    """Fibres uniform in the xz plane, which contains n = z: eta_n = <|cos|> = 2/pi; the
    crossing mean is <cos^2>/<|cos|> = pi/4."""
    rng = np.random.default_rng(9)
    f, traces = _factors(planar(10_000, rng), rng)
    # the capped weighted limit: |cos| = c has density g(c) = 2 / (pi sqrt(1 - c^2))
    g = lambda c: 2.0 / (np.pi * np.sqrt(1.0 - c * c))  # noqa: E731
    num = (integrate.quad(lambda c: W_MAX * c * g(c), 0, 1 / W_MAX)[0]
           + integrate.quad(g, 1 / W_MAX, 1)[0])
    target_w = (2 / np.pi) / num
    p_cross = 2 / np.pi
    sigma_count = (2 / np.pi) * np.sqrt((1 - p_cross) / (10_000 * p_cross))
    _report("planar eta_volume", f["eta_volume"], 2 / np.pi, 0.01)
    _report("planar eta_crossing_mean", f["eta_crossing_mean"], np.pi / 4, 0.01)
    _report(f"planar eta_crossing_weighted (capped limit {target_w:.4f})",
            f["eta_crossing_weighted"], 2 / np.pi, 0.02)
    _report("planar eta_section_count", f["eta_section_count"], 2 / np.pi, 3 * sigma_count)
    assert abs(f["eta_volume"] - 2 / np.pi) < 0.01
    assert abs(f["eta_crossing_mean"] - np.pi / 4) < 0.01
    assert abs(f["eta_crossing_weighted"] - 2 / np.pi) < 0.02
    assert abs(f["eta_section_count"] - 2 / np.pi) < 3 * sigma_count


def test_factor_functions_by_hand():
    p = np.array([[0, 0, 1.0], [1.0, 0, 0], [0.6, 0, 0.8]])
    assert eta_volume(p, Z) == pytest.approx(0.6)
    assert eta_crossing_mean([0.5, 1.0]) == pytest.approx(0.75)
    assert eta_crossing_weighted([2.0, 1.0]) == pytest.approx(2 / 3)
    assert eta_section_count(10, 0.001, 0.01, 0.5) == pytest.approx(10 * np.pi * 1e-6 / 4 / 0.005)
    assert np.isnan(eta_crossing_mean([])) and np.isnan(eta_crossing_weighted([]))
    assert np.isnan(eta_section_count(3, 0.001, 0.0, 1.0))


def test_concrete_section_area_counts_particles_within_half_a_spacing():
    dx = 0.01
    g = (np.mgrid[0:10, 0:8, 0:6].reshape(3, -1).T + 0.5) * dx
    kind = np.full(len(g), FLUID, np.int8)
    kind[g[:, 0] < dx] = WALL  # one wall layer: not concrete
    kind[-5:] = FIBRE_END  # fibre ends are concrete
    for z0 in (2.5 * dx, 2.2 * dx, 2.9 * dx):
        area, count = concrete_section_area(g, kind, Section(Z, (0, 0, z0)), dx)
        assert count == 9 * 8 and area == pytest.approx(72 * dx * dx)
    # A diagonal plane y - z = s through a 20^3 lattice (a cube of side 0.2 m): the count
    # depends on where the plane falls between lattice rows; its mean over s matches the
    # mean exact area, 0.2 sqrt(2) (0.2 - |s|) with |s| = dx/4 on average.
    g = (np.mgrid[0:20, 0:20, 0:20].reshape(3, -1).T + 0.5) * dx
    kind = np.full(len(g), FLUID, np.int8)
    offsets = (np.arange(40) / 40 - 0.5) * dx
    mean = np.mean([concrete_section_area(g, kind, Section((0, 1, -1), (0, 0.1 + s, 0.1)), dx)[0]
                    for s in offsets])
    exact = 0.2 * np.sqrt(2) * (0.2 - dx / 4)
    print(f"\n  diagonal section: mean area {mean:.5f} m^2, exact {exact:.5f} m^2")
    assert mean == pytest.approx(exact, rel=0.01)


# ---------------------------------------------------------------------------
# reading a run
# ---------------------------------------------------------------------------


def write_run(path, a, b, *, ends=True, attrs=True, spacing=0.01, matrix=None, vf=0.01):
    """A final_state.h5 as the solver writes it: matrix particles, then fibre ends."""
    matrix = np.zeros((0, 3)) if matrix is None else matrix
    nf, nm = len(a), len(matrix)
    x = np.concatenate([matrix, a, b])
    kind = np.r_[np.full(nm, FLUID, np.int8), np.full(2 * nf, FIBRE_END, np.int8)]
    group = np.r_[np.full(nm, -1), np.arange(nf), np.arange(nf)].astype(np.int64)
    path.mkdir(parents=True, exist_ok=True)
    with h5py.File(path / "final_state.h5", "w") as f:
        f["x"], f["kind"], f["group"] = x, kind, group
        fib = f.create_group("fibres")
        if ends:
            fib["ends"] = np.column_stack([nm + np.arange(nf), nm + nf + np.arange(nf)]).astype(np.int64)
        if attrs:
            fib.attrs.update(length_m=L_M, diameter_m=D_M, volume_fraction=vf)
        if spacing is not None:
            f.attrs["spacing_m"] = spacing
    return path


def test_load_fibres_with_and_without_ends(tmp_path):
    rng = np.random.default_rng(12)
    p = isotropic(50, rng)
    mid = rng.uniform(0, 0.1, (50, 3))
    a, b = mid - 0.5 * L_M * p, mid + 0.5 * L_M * p
    matrix = rng.uniform(0, 0.1, (30, 3))
    for ends in (True, False):
        fs = load_fibres(write_run(tmp_path / f"run{ends}", a, b, ends=ends, matrix=matrix))
        assert len(fs) == 50
        np.testing.assert_array_equal(fs.ends_a_m, a)
        np.testing.assert_array_equal(fs.ends_b_m, b)
        assert (fs.length_m, fs.diameter_m, fs.volume_fraction) == (L_M, D_M, 0.01)
        assert fs.volume_fraction_source == "file" and fs.spacing_m == 0.01
    # the simulated fibres' share, when the file has it, before the mix's V_f
    path = write_run(tmp_path / "simulated", a, b, matrix=matrix)
    with h5py.File(path / "final_state.h5", "a") as f:
        f["fibres"].attrs["volume_fraction_simulated"] = 2.5e-4
    fs = load_fibres(path)
    assert (fs.volume_fraction, fs.volume_fraction_source) == (2.5e-4, "file, of the simulated fibres")
    # no length or volume fraction attributes: the measured length, the estimated V_f
    path = write_run(tmp_path / "noattrs", a, b, matrix=matrix, vf=0.0)
    fs = load_fibres(path)
    assert fs.volume_fraction == pytest.approx(50 * L_M * A_F_M2 / (130 * 0.01 ** 3))
    assert fs.volume_fraction_source == "estimated"


def test_load_fibres_errors(tmp_path):
    rng = np.random.default_rng(13)
    a = rng.uniform(0, 0.1, (4, 3))
    b = a + [0.03, 0, 0]
    with pytest.raises(RunReadError, match="has no final_state.h5"):
        load_fibres(tmp_path)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "final_state.h5").write_text("not hdf5")
    with pytest.raises(RunReadError, match="not an HDF5 file"):
        load_fibres(tmp_path / "junk")
    with h5py.File(tmp_path / "none.h5", "w") as f:
        f["x"] = np.zeros((3, 3))
        f["group"] = np.full(3, -1, np.int64)
    with pytest.raises(RunReadError, match="holds no fibres"):
        load_fibres(tmp_path / "none.h5")
    path = write_run(tmp_path / "three", a, b, ends=False)
    with h5py.File(path / "final_state.h5", "a") as f:
        g = f["group"][...]
        g[-1] = 0  # fibre 0 now has three particles
        f["group"][...] = g
    with pytest.raises(RunReadError, match="fibre group 0 has 3 particle"):
        load_fibres(path)
    with pytest.raises(RunReadError, match="no fibre diameter"):
        load_fibres(write_run(tmp_path / "nodiam", a, b, attrs=False))
    for msg in (str(e) for e in (RunReadError("x"),)):
        assert "\n" not in msg
