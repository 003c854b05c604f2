"""The Bingham thin film (parsph.thin_film) against its two analytic limits: with no
yield stress, Huppert's (1982) similarity front; with one, Roussel & Coussot's resting
radius and its profile h = sqrt(2 tau0 (R - r) / (rho g)). One rank, no MPI."""
import numpy as np
import pytest

from parsph import thin_film
from parsph.mixes import spread_radius, viscous_spread_radius

G = 9.81
RHO = 2300.0
VOLUME = 5.5e-3          # the Abrams cone's volume, m^3
R0 = 0.2                 # the released disc's radius, m


def disc(dr: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Ring edges from the axis and a disc of VOLUME and radius R0 on them."""
    edges = np.arange(n + 1) * dr
    h = np.where(edges[1:] <= R0 + 1e-12, VOLUME / (np.pi * R0 ** 2), 0.0)
    return edges, h


def volume(edges, h):
    return float((h * np.pi * (edges[1:] ** 2 - edges[:-1] ** 2)).sum())


def test_a_newtonian_layer_spreads_as_huppert_and_keeps_its_volume():
    edges, h = disc(0.005, 120)
    eta = 40.0
    out = thin_film.spread(edges, h, RHO, eta, 0.0, 60.0, g=G, record_s=1.0)
    assert not out.at_rest
    assert volume(edges, out.h_m) == pytest.approx(VOLUME, rel=1e-12)
    # the disc's virtual time origin (R0 reached at about 0.2 s) and the ring's width
    # (half a ring on 0.4 m, 0.6%) are the differences
    for t in (20.0, 40.0, 60.0):
        front = np.interp(t, out.t_s, out.front_m)
        assert front == pytest.approx(viscous_spread_radius(t, eta, RHO, VOLUME, G), rel=0.02)
    # and it grows as t^(1/8)
    f20, f60 = np.interp([20.0, 60.0], out.t_s, out.front_m)
    assert np.log(f60 / f20) / np.log(3.0) == pytest.approx(0.125, rel=0.1)


def test_a_bingham_layer_comes_to_rest_at_roussel_and_coussot():
    dr = 0.0025
    edges, h = disc(dr, 160)
    tau0 = 100.0
    # the resting state does not depend on the viscosity: a low one gets there fast
    out = thin_film.spread(edges, h, RHO, 1.0, tau0, 600.0, g=G, record_s=0.5)
    radius = spread_radius(tau0, RHO, VOLUME, G)
    assert volume(edges, out.h_m) == pytest.approx(VOLUME, rel=1e-12)
    assert out.front_m[-1] == pytest.approx(radius, rel=0.02)
    # a Bingham layer stops in a finite time: no face yields any more
    assert out.at_rest and out.t_s[-1] < 600.0
    # where it flowed, the profile is the resting one, tau_w = tau0:
    # h = sqrt(2 tau0 (R - r) / (rho g)); the disc's middle never yielded (its wall
    # stress stayed below tau0) and keeps its height, 43.8 mm against the formula's 48 mm
    # on the axis, which puts the radius 0.7% beyond the formula's
    centres = 0.5 * (edges[1:] + edges[:-1])
    flowed = (centres > 0.3 * radius) & (centres < 0.9 * radius)
    expected = np.sqrt(2.0 * tau0 * (radius - centres[flowed]) / (RHO * G))
    assert np.abs(out.h_m[flowed] / expected - 1.0).max() < 0.02
    assert out.h_m[0] == pytest.approx(h[0], rel=1e-9)


def test_the_viscosity_sets_the_time_only():
    # q goes as 1 / eta: twice the viscosity, the same fronts at twice the times
    edges, h = disc(0.005, 100)
    a = thin_film.spread(edges, h, RHO, 10.0, 30.0, 5.0, g=G, record_s=0.5)
    b = thin_film.spread(edges, h, RHO, 20.0, 30.0, 10.0, g=G, record_s=1.0)
    assert np.interp(5.0, a.t_s, a.front_m) == pytest.approx(np.interp(10.0, b.t_s, b.front_m), rel=2e-3)
    assert a.front_m[-1] > R0 + 0.02


def test_the_ring_profile_and_its_front():
    edges = np.arange(11) * 0.01
    r = np.array([0.005, 0.015, 0.015, 0.095])
    h = thin_film.ring_profile(r, 1e-6, edges)
    assert h[0] == pytest.approx(1e-6 / (np.pi * 1e-4))
    assert h[1] == pytest.approx(2e-6 / (np.pi * (4e-4 - 1e-4)))
    assert h[2:9].sum() == 0.0
    # the front falls between the centres either side of the threshold
    prof = np.array([5e-3, 4e-3, 2e-3, 0.0])
    assert thin_film.front_radius(prof, np.arange(5) * 0.01, 1e-3) == pytest.approx(0.025 + 0.01 * 0.5)
    assert thin_film.front_radius(np.zeros(4), np.arange(5) * 0.01) == 0.0
    with pytest.raises(ValueError, match="edges"):
        thin_film.spread(np.arange(4) * 0.01 + 0.01, prof[:3], RHO, 1.0, 0.0, 1.0)


def test_the_check_script_spreads_a_runs_profile(tmp_path, capsys):
    """scripts/thin_film_check.py on a made-up run: a disc of particles at 10 s whose SPH
    history stood still; the film from it spreads as the module does from the same rings."""
    import importlib.util
    import json
    from pathlib import Path

    import h5py

    spec = importlib.util.spec_from_file_location(
        "thin_film_check", Path(__file__).resolve().parents[1] / "scripts" / "thin_film_check.py")
    check = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(check)
    dx = 0.01
    g1 = (np.arange(-25, 25) + 0.5) * dx
    x, y, z = np.meshgrid(g1, g1, (np.arange(3) + 0.5) * dx, indexing="ij")
    pts = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) < 0.2]
    plate = np.array([[0.0, 0.0, -0.005]])
    (tmp_path / "snapshots").mkdir()
    config = 'case = "slump-bingham"\n[fluid]\ndensity_kg_m3 = 2300.0\nviscosity_pa_s = 40.0\nyield_stress_pa = 30.0\n'
    n = len(pts) + 1
    with h5py.File(tmp_path / "snapshots" / "snapshot_000000.h5", "w") as f:
        f["x"] = np.concatenate([pts, plate])
        f["v"] = np.zeros((n, 3))
        f["kind"] = np.array([0] * len(pts) + [1], np.int8)
        f["id"] = np.arange(n)
        f.attrs.update({"time_s": 10.0, "step": 100, "particles": n, "spacing_m": dx, "config": config})
    hist = [[10.0, 0.4], [20.0, 0.4]]
    (tmp_path / "summary.json").write_text(json.dumps(
        {"case": "slump-bingham", "spread_history": hist, "at_rest": True, "time_to_rest_s": 20.0,
         "final_spread_m": 0.4}))
    png = tmp_path / "film.png"
    assert check.main([str(tmp_path), "--from", "10", "--until", "20", "--ring", "0.005", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    r = np.hypot(pts[:, 0], pts[:, 1])
    edges = np.arange(int(np.ceil(1.5 * r.max() / 0.005)) + 2) * 0.005
    ref = thin_film.spread(edges, thin_film.ring_profile(r, dx ** 3, edges), 2300.0, 40.0, 30.0, 10.0,
                           record_s=0.05, t0=10.0)
    assert f"{20.0:8.1f} {2e3 * ref.front_m[-1]:20.1f}" in out
    assert "SPH at rest: t = 20.00 s, diameter 400.0 mm" in out
    assert png.stat().st_size > 10_000
