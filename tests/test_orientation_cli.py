"""``parsph orientation`` and ``parsph section-image`` as processes: outputs, figures and
exit statuses, with the expected values computed here from the fibres themselves."""
from __future__ import annotations

import parsph  # noqa: F401  first: one BLAS thread per process (parsph/__init__.py)

import json
import sys

import numpy as np
import pytest

from fibre_scenes import A_F_M2, D_M, L_M, hard_core_block, isotropic
from mpirun import mpiexec, run_command
from parsph.section import Section, section_traces
from parsph.section_image import render_section, save_image
from test_orientation import write_run

PNG = b"\x89PNG\r\n\x1a\n"


def _cli(*args, cwd, timeout=120):
    return run_command([sys.executable, "-m", "parsph.cli", *map(str, args)], timeout, cwd=cwd)


def _is_png(path) -> bool:
    import matplotlib.image

    if not path.is_file() or path.read_bytes()[:8] != PNG:
        return False
    return matplotlib.image.imread(path).shape[0] > 50


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run directory: a 30 x 30 x 10 lattice of concrete particles (dx = 1 cm) and 300
    isotropic fibres inside."""
    rng = np.random.default_rng(31)
    dx = 0.01
    grid = (np.mgrid[0:30, 0:30, 0:10].reshape(3, -1).T + 0.5) * dx
    p = isotropic(300, rng)
    mid = rng.uniform((0.03, 0.03, 0.02), (0.27, 0.27, 0.08), (300, 3))
    a, b = mid - 0.5 * L_M * p, mid + 0.5 * L_M * p
    vf = 300 * L_M * A_F_M2 / (grid.shape[0] * dx ** 3)
    path = write_run(tmp_path_factory.mktemp("run") / "run", a, b, matrix=grid, spacing=dx, vf=vf)
    return path, a, b, grid, vf


def test_orientation_command(run_dir, tmp_path):
    path, a, b, grid, vf = run_dir
    z0 = 0.05
    r = _cli("orientation", path, "--normal", "0,0,2", "--point", f"0,0,{z0}", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    # the expected values, from the arrays directly
    p = (b - a) / np.linalg.norm(b - a, axis=1)[:, None]
    cross = (a[:, 2] < z0) != (b[:, 2] < z0)
    c = np.abs(p[cross, 2])
    # the concrete particles within dx/2 of the plane: the lattice and the fibre ends
    zs = np.concatenate([grid[:, 2], a[:, 2], b[:, 2]]) - z0
    layer = np.sum((zs >= -0.005) & (zs < 0.005))
    count_factor = cross.sum() * A_F_M2 / (vf * layer * 0.01 ** 2)
    expected = {"eta_volume": np.mean(np.abs(p[:, 2])), "eta_crossing_mean": c.mean(),
                "eta_crossing_weighted": len(c) / np.sum(np.minimum(1 / c, np.hypot(1, L_M / D_M))),
                "eta_section_count": count_factor}
    for name, value in expected.items():
        line = next(ln for ln in r.stdout.splitlines() if ln.strip().startswith(name))
        assert float(line.split("=")[1].split()[0]) == pytest.approx(value, abs=6e-5), line
    assert f"{cross.sum()} fibres cross it" in r.stdout
    for name in ("orientation_pdf.png", "orientation_theta.png", "section_traces.png"):
        assert _is_png(path / name), name

    r = _cli("orientation", path, "--normal", "0,0,1", "--point", f"0,0,{z0}", "--reference", "radial",
             "--centre", "0.15,0.15,0", "--rings", "0,0.05,0.1,0.2", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for name, value in expected.items():
        assert out[name] == pytest.approx(value, rel=1e-12), name
    assert out["section"]["crossing_fibres"] == int(cross.sum())
    assert out["section"]["area_m2"] == pytest.approx(layer * 1e-4)
    assert out["reference"] == {"kind": "radial", "axis": None, "centre_m": [0.15, 0.15, 0.0]}
    np.testing.assert_allclose(out["a2"], p.T @ p / len(p), atol=1e-12)
    mid = 0.5 * (a + b)
    rho = np.hypot(mid[:, 0] - 0.15, mid[:, 1] - 0.15)
    assert [ring["count"] for ring in out["rings"]] == [
        int(np.sum((rho >= lo) & (rho < hi))) for lo, hi in ((0, 0.05), (0.05, 0.1), (0.1, 0.2))]
    assert out["isotropy_p_value"] > 1e-3  # the fibres are isotropic
    assert len(out["figures"]) == 3


@pytest.mark.parametrize("args,message", [
    (["orientation", "{missing}", "--normal", "0,0,1", "--point", "0,0,0"], "has no final_state.h5"),
    (["orientation", "{empty}", "--normal", "0,0,1", "--point", "0,0,0"], "holds no fibres"),
    (["orientation", "{run}", "--normal", "0,0", "--point", "0,0,0"],
     "--normal '0,0': expected three numbers nx,ny,nz"),
    (["orientation", "{run}", "--normal", "0,0,0", "--point", "0,0,0"], "--normal '0,0,0': must not be zero"),
    (["orientation", "{run}", "--normal", "0,0,1", "--point", "0,0,0", "--reference", "w"],
     "--reference 'w': expected radial, x, y, z or three numbers ax,ay,az (not all zero)"),
    (["orientation", "{run}", "--normal", "0,0,1", "--point", "0,0,0", "--rings", "0.2,0.1"],
     "--rings '0.2,0.1': expected two or more increasing radii >= 0 (m)"),
])
def test_orientation_bad_input_exit_2(run_dir, tmp_path, args, message):
    import h5py

    (tmp_path / "missing").mkdir()
    (tmp_path / "empty").mkdir()
    with h5py.File(tmp_path / "empty" / "final_state.h5", "w") as f:
        f["x"] = np.zeros((4, 3))
        f["group"] = np.full(4, -1, np.int64)
    names = {"missing": tmp_path / "missing", "empty": tmp_path / "empty", "run": run_dir[0]}
    r = _cli(*[a.format(**names) for a in args], cwd=tmp_path)
    assert r.returncode == 2
    assert r.stdout == ""
    assert len(r.stderr.splitlines()) == 1 and "Traceback" not in r.stderr
    assert r.stderr.startswith("parsph: error: ") and message in r.stderr, r.stderr


@pytest.fixture(scope="module")
def section_png(tmp_path_factory):
    """A rendered whole section (100 x 100 mm at 0.05 mm/px) and its geometric factors."""
    a, b = hard_core_block(1, 0.1, 0.06, 0.01)
    tr = section_traces(a, b, Section((0, 0, 1), (0, 0, 0)), L_M, D_M)
    img, _ = render_section(tr, 0.05e-3, extent_m=(0, 0.1, 0, 0.1))
    path = save_image(tmp_path_factory.mktemp("img") / "section.png", img)
    c = tr.cos_theta_n
    geo = {"eta_crossing_mean": c.mean(), "eta_crossing_weighted": len(c) / tr.weight.sum(),
           "eta_section_count": len(c) * A_F_M2 / (0.01 * 0.1 * 0.1)}
    return path, len(tr), geo


def test_section_image_command(section_png, tmp_path):
    path, n, geo = section_png
    r = _cli("section-image", path, "--pixel-size", "0.05", "--fibre-diameter", "0.55",
             "--volume-fraction", "0.01", "--whole-section", "--json", "--overlay",
             tmp_path / "over.png", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["traces"] == n and out["traces_used"] == n
    print(f"\n  section-image CLI: {n} traces; " + ", ".join(
        f"{k} {out[k]:.4f} (geometry {v:.4f})" for k, v in geo.items()))
    for name, value in geo.items():
        assert abs(out[name] - value) < 0.02, name
    assert _is_png(tmp_path / "over.png")
    # text output, default overlay next to the image, no volume fraction: no count factor
    r = _cli("section-image", path, "--pixel-size", "0.05", "--fibre-diameter", "0.55", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "eta_crossing_weighted" in r.stdout and "needs --volume-fraction" in r.stdout
    assert _is_png(path.with_name("section_overlay.png"))


@pytest.mark.parametrize("args,message", [
    (["{missing}", "--pixel-size", "0.05", "--fibre-diameter", "0.55"], "no such image file"),
    (["{notimage}", "--pixel-size", "0.05", "--fibre-diameter", "0.55"], "cannot read image"),
    (["{png}", "--pixel-size", "-1", "--fibre-diameter", "0.55"], "--pixel-size '-1': must be > 0 (mm)"),
    (["{png}", "--pixel-size", "0.05", "--fibre-diameter", "x"], "--fibre-diameter 'x': expected a number (mm)"),
    (["{png}", "--pixel-size", "0.05", "--fibre-diameter", "0.55", "--volume-fraction", "2"],
     "--volume-fraction '2': must be < 1"),
])
def test_section_image_bad_input_exit_2(section_png, tmp_path, args, message):
    (tmp_path / "notimage.png").write_text("hello")
    names = {"missing": tmp_path / "nope.png", "notimage": tmp_path / "notimage.png", "png": section_png[0]}
    r = _cli("section-image", *[a.format(**names) for a in args], cwd=tmp_path)
    assert r.returncode == 2
    assert r.stdout == ""
    assert len(r.stderr.splitlines()) == 1 and "Traceback" not in r.stderr
    assert r.stderr.startswith("parsph: error: ") and message in r.stderr, r.stderr


@pytest.mark.mpi
def test_orientation_under_mpiexec_prints_once(run_dir, tmp_path):
    cmd = [mpiexec(), "-n", "2", sys.executable, "-m", "mpi4py", "-m", "parsph.cli", "orientation",
           str(run_dir[0]), "--normal", "0,0,1", "--point", "0,0,0.05", "--json"]
    r = run_command(cmd, 120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["fibres"] == 300  # one JSON object: rank 0 alone printed
    r = run_command(cmd[:-6] + ["/nonexistent", "--normal", "0,0,1", "--point", "0,0,0"], 120, cwd=tmp_path)
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
