"""The outputs as users open them: ParaView (the real one, under xvfb-run), pyvista, the
VTK export, the pictures and plots of ``parsph render``.

One run serves them all: the dam break at 1 cm on 2 ranks with 200 test fibres
(tests/mpi/run_output.py), 6 steps, a snapshot every 5 ms (steps 0, 3 and 6).
Nothing here is skipped: a missing pvpython or xvfb-run fails (scripts/setup installs
them).
"""
import json
import shutil
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest
from PIL import Image

from mpirun import HERE, run_command, run_mpi

pytestmark = pytest.mark.mpi


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("viewers") / "run"
    run_mpi("run_output.py", 2, "--fibres", "5", "run", "dam-break", "--out", d, "--quiet", "--set",
            "spacing_m=0.01", "geometry.tank_depth_m=0.1", "output.interval_s=0.005",
            "solver.max_steps=6", timeout=400)
    r = run_command([sys.executable, "-m", "parsph.cli", "export-vtk", str(d)], timeout=300)
    assert r.returncode == 0, r.stderr
    return d


def snapshots(run_dir):
    return sorted((run_dir / "snapshots").glob("snapshot_*.h5"))


def h5(path):
    with h5py.File(path) as f:
        out = {k: f[k][()] for k in f if isinstance(f[k], h5py.Dataset)}
        out["ends"] = f["fibres/ends"][()]
        out["time"] = float(f.attrs["time_s"])
    return out


def non_background_share(img: np.ndarray, background) -> float:
    """The share of pixels more than 3 levels away from the background colour."""
    rgb = img[..., :3].astype(int)
    return float((np.abs(rgb - np.asarray(background)[None, None, :]).max(axis=2) > 3).mean())


def colour_count(img: np.ndarray, background) -> int:
    """Distinct colours (16 levels a channel) among the non-background pixels."""
    rgb = img[..., :3].astype(int)
    fg = np.abs(rgb - np.asarray(background)[None, None, :]).max(axis=2) > 3
    return len(np.unique((rgb[fg] // 16) @ np.array([256, 16, 1])))


def test_xdmf_avoids_the_three_paraview_traps(run_dir):
    """The XDMF text: every Polyline topology says NodesPerElement="2" (without it
    ParaView's reader aborts), every Polyvertex topology has a connectivity item (without
    it there are no cells to draw), and the grids of one time carry the same attributes
    (otherwise the whole collection is drawn in one colour)."""
    root = ET.parse(run_dir / "snapshots.xdmf").getroot()
    series = root.find("Domain/Grid")
    assert series.get("CollectionType") == "Temporal"
    times = [float(g.find("Time").get("Value")) for g in series.findall("Grid")]
    assert times == [h5(p)["time"] for p in snapshots(run_dir)]
    for step in series.findall("Grid"):
        grids = step.findall("Grid")
        assert [g.get("Name") for g in grids] == ["particles", "fibres"]
        topo = {g.get("Name"): g.find("Topology") for g in grids}
        assert topo["fibres"].get("TopologyType") == "Polyline"
        assert topo["fibres"].get("NodesPerElement") == "2"
        assert topo["fibres"].get("NumberOfElements") == "200"
        assert topo["particles"].get("TopologyType") == "Polyvertex"
        assert topo["particles"].get("NodesPerElement") == "1"
        item = topo["particles"].find("DataItem")
        assert item is not None and item.text.endswith(":/id") and item.get("Dimensions") == "16112"
        names = [sorted(a.get("Name") for a in g.findall("Attribute")) for g in grids]
        assert names[0] == names[1] and {"p", "v", "kind", "eta", "gdot", "group"} <= set(names[0])


#: tries of pvpython when it aborts on its X connection (test_paraview_opens_xdmf_and_pvd)
PVPYTHON_ATTEMPTS = 10


def test_paraview_opens_xdmf_and_pvd(run_dir, tmp_path):
    """ParaView 5.11's pvpython opens the XDMF series with its default reader
    (Xdmf3ReaderS) and the .pvd (PVDReader): 3 time steps, 16,112 points with one vertex
    cell each, 200 line cells, the same fields on the particle and fibre blocks, values
    equal to the HDF5 datasets; a screenshot coloured by pressure is neither blank nor
    one colour."""
    pvpython, xvfb = shutil.which("pvpython"), shutil.which("xvfb-run")
    assert pvpython and xvfb, "pvpython or xvfb-run missing: scripts/setup installs " \
                              "paraview python3-paraview xvfb xauth"
    # Debian's pvpython under xvfb-run aborts now and then as it opens its window:
    # "vtkXOpenGLRenderWindow: bad X server connection" (XOpenDisplay failing on a live
    # Xvfb; 11 of 22 back-to-back runs here, 2026-12-17). That is the X
    # connection, not our files: such an abort alone is tried again, each time with a
    # fresh server
    for attempt in range(PVPYTHON_ATTEMPTS):
        r = run_command([xvfb, "-a", pvpython, str(HERE / "paraview" / "open_outputs.py"), str(run_dir),
                         str(tmp_path)], timeout=300)
        if not (r.returncode != 0 and "bad X server connection" in r.stderr):
            break
    assert r.returncode == 0 and "opened" in r.stdout, (attempt + 1, r.returncode, r.stdout, r.stderr)
    rep = json.loads((tmp_path / "report.json").read_text())
    arr = np.load(tmp_path / "arrays.npz")
    snaps = [h5(p) for p in snapshots(run_dir)]
    assert len(snaps) == 3
    n, nf = 16112, 200

    x = rep["xdmf"]
    assert x["reader"] == "Xdmf3ReaderS"
    assert x["times"] == [s["time"] for s in snaps]
    for k, (blocks, s) in enumerate(zip(x["steps"], snaps)):
        part, fib = blocks
        assert part["points"] == n and part["cells"] == n
        assert set(part["cell_types"]) <= {"1", "2"}          # VTK_VERTEX / VTK_POLY_VERTEX
        assert fib["cells"] == nf and fib["cell_types"] == {"4": nf} or fib["cell_types"] == {"3": nf}
        assert part["arrays"] == fib["arrays"]
        for b in (0, 1):
            assert np.array_equal(arr[f"xdmf/{k}/{b}/points"], s["x"])
            for name in ("p", "v", "kind", "id", "group", "eta", "gdot", "free_surface"):
                assert np.array_equal(arr[f"xdmf/{k}/{b}/{name}"], s[name]), (k, b, name)
        assert np.array_equal(arr[f"xdmf/{k}/1/lines"], s["ends"])

    p = rep["pvd"]
    assert p["reader"] == "PVDReader" and p["times"] == x["times"]
    for k, (blocks, s) in enumerate(zip(p["steps"], snaps)):
        (grid,) = blocks
        assert grid["points"] == n and grid["cell_types"] == {"1": n, "3": nf}
        assert np.array_equal(arr[f"pvd/{k}/0/points"], s["x"])
        for name in ("p", "v", "kind", "id", "group"):
            assert np.array_equal(arr[f"pvd/{k}/0/{name}"], s[name]), (k, name)
        assert np.array_equal(arr[f"pvd/{k}/0/lines"], s["ends"])

    # coloured by pressure with ParaView's default map (cool to warm): both its blue
    # and its red end show; drawn in one colour (a field missing on one grid: all white)
    # neither does (only the red x of the axes triad, 0.02%)
    img = np.asarray(Image.open(tmp_path / "xdmf_pressure.png").convert("RGB"))
    bg = np.round(np.array(rep["background"]) * 255)
    share = non_background_share(img, bg)
    rgb = img.astype(int)
    red, blue = ((rgb[..., 0] - rgb[..., 2]) > 60).mean(), ((rgb[..., 2] - rgb[..., 0]) > 60).mean()
    print(f"ParaView screenshot: {100 * share:.1f}% non-background pixels, {100 * red:.2f}% red, "
          f"{100 * blue:.2f}% blue")
    assert share > 0.05 and red > 1e-3 and blue > 1e-3, (share, red, blue)


def test_pyvista_reads_the_pvd(run_dir):
    import pyvista as pv

    reader = pv.get_reader(str(run_dir / "vtk" / "snapshots.pvd"))
    snaps = [h5(p) for p in snapshots(run_dir)]
    assert list(reader.time_values) == [s["time"] for s in snaps]
    reader.set_active_time_value(reader.time_values[-1])
    grid = reader.read()[0]
    s = snaps[-1]
    assert grid.n_points == 16112 and grid.n_cells == 16112 + 200
    assert int((grid.celltypes == pv.CellType.LINE).sum()) == 200
    assert np.array_equal(grid.points, s["x"]) and np.array_equal(grid.point_data["p"], s["p"])


def test_render_writes_pictures_that_are_not_blank(run_dir):
    """``parsph render``: top and side views, the fibres, the animation and the front
    plot, each with more than 1% of its pixels off the white background."""
    r = run_command([sys.executable, "-m", "parsph.cli", "render", str(run_dir)], timeout=400)
    assert r.returncode == 0, r.stderr
    pics = run_dir / "pictures"
    written = {Path(line.split()[-1]).name for line in r.stdout.splitlines() if "wrote" in line}
    assert written == {"top_speed.png", "side_pressure.png", "fibres.png", "flow.gif", "front.png"}
    for name in sorted(written - {"flow.gif"}):
        img = np.asarray(Image.open(pics / name).convert("RGB"))
        share = non_background_share(img, (255, 255, 255))
        print(f"{name}: {100 * share:.1f}% non-background")
        assert share > 0.01 and colour_count(img, (255, 255, 255)) >= 4, (name, share)
    gif = Image.open(pics / "flow.gif")
    assert gif.n_frames == len(snapshots(run_dir))
    for k in (0, gif.n_frames - 1):
        gif.seek(k)
        assert non_background_share(np.asarray(gif.convert("RGB")), (255, 255, 255)) > 0.01


def test_run_log(run_dir):
    """run.log: the start, a progress line, every snapshot, the checkpoint, the end."""
    log = (run_dir / "run.log").read_text()
    assert log.count("] start dam-break") == 1
    assert "step 1, dt = " in log and "CG p/v = " in log and "s left" in log
    assert log.count("] snapshot ") == 3 and log.count("] checkpoint at") == 1
    assert "6 steps to t = " in log and "results in" in log


def test_the_fibre_picture_is_framed_on_the_concrete(tmp_path):
    """A spread 0.6 m across on a plate 2 m wide under walls 1.2 m high (a lifted cone):
    the fibres, drawn in colour, span more than a third of the picture's width (47%),
    not the 13% they took when the camera framed the walls' extent."""
    from parsph.kinds import FLUID, WALL
    from parsph.render import frame_bounds, render_snapshot

    rng = np.random.default_rng(3)
    walls = np.array([[sx, sy, sz] for sx in (-1.0, 1.0) for sy in (-1.0, 1.0) for sz in (-0.02, 1.2)])
    r = 0.3 * np.sqrt(rng.random(3000))
    phi = 2 * np.pi * rng.random(3000)
    fluid = np.column_stack([r * np.cos(phi), r * np.sin(phi), 0.02 * rng.random(3000)])
    mid = fluid[:100]
    turn = 2 * np.pi * rng.random(100)
    half = 0.015 * np.column_stack([np.cos(turn), np.sin(turn), np.zeros(100)])
    x = np.concatenate([walls, fluid, mid - half, mid + half])
    kind = np.concatenate([np.full(len(walls), WALL), np.full(len(fluid) + 200, FLUID)])
    first = len(walls) + len(fluid)
    ends = np.column_stack([first + np.arange(100), first + 100 + np.arange(100)])
    snap = {"x": x, "kind": kind, "v": np.zeros_like(x), "p": np.zeros(len(x)),
            "attrs": {"spacing_m": 0.00615}, "fibres/ends": ends}
    assert np.allclose(frame_bounds(fluid, margin=0.0)[::2], fluid.min(axis=0))
    render_snapshot(snap, tmp_path)
    img = np.asarray(Image.open(tmp_path / "fibres.png").convert("RGB")).astype(int)
    # the fibres are coloured (viridis), the fluid light grey, the outline grey; the
    # colour bar along the bottom is left out
    coloured = (img.max(axis=2) - img.min(axis=2)) > 40
    cols = np.flatnonzero(coloured[: int(0.8 * img.shape[0])].any(axis=0))
    width = (cols.max() - cols.min()) / img.shape[1]
    print(f"fibres span {100 * width:.0f}% of the width")
    assert width > 0.35, width
