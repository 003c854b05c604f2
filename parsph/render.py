"""``parsph render DIR``: pictures of a run, drawn off-screen with pyvista.

Writes into ``DIR/pictures``:

- ``top_speed.png``: the last snapshot seen from above, coloured by the speed;
- ``side_pressure.png``: the last snapshot seen from the side (looking along +y),
  coloured by the pressure;
- ``fibres.png`` (runs with fibres): the fibres as lines coloured by their angle to the
  flow direction, 0 deg along it, 90 deg across, over the fluid in light grey, framed on
  the fluid (:func:`frame_bounds`);
- ``flow.gif``: every snapshot (at most :data:`MAX_FRAMES`, evenly chosen) from the side,
  coloured by speed on one colour scale for the whole run (frames assembled with Pillow,
  which matplotlib already brings: no video encoder needed);
- the plots of :mod:`parsph.plots` where the case has the quantity.

Walls are drawn as the outline of their extent only, so that they hide nothing.
Off-screen drawing goes through EGL (``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow``, set
by ``scripts/env.sh`` and by :func:`render_run` when unset); no display is needed.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .kinds import WALL
from .snapshots import read_snapshot, snapshot_files

PICTURE_DIR = "pictures"
WINDOW = (1200, 800)
BACKGROUND = "white"
MAX_FRAMES = 100


def parse_flow_direction(text: str | None):
    """None (the default, x), ``"radial"``, or a unit vector from ``"x,y,z"``."""
    if text is None:
        return np.array([1.0, 0.0, 0.0])
    if text.strip().lower() == "radial":
        return "radial"
    try:
        v = np.array([float(s) for s in text.split(",")])
    except ValueError:
        raise ValueError(f"--flow-direction {text!r}: expected x,y,z or radial") from None
    if v.shape != (3,) or not np.linalg.norm(v) > 0:
        raise ValueError(f"--flow-direction {text!r}: expected three numbers, not all zero")
    return v / np.linalg.norm(v)


def fibre_angles(x: np.ndarray, ends: np.ndarray, flow, fluid_xy_centre=None) -> np.ndarray:
    """The angle (deg, 0..90) between each fibre's axis and the flow direction: a
    vector, or ``"radial"`` (from the centre in the x-y plane through the fibre's
    midpoint)."""
    a, b = x[ends[:, 0]], x[ends[:, 1]]
    p = b - a
    p /= np.maximum(np.linalg.norm(p, axis=1), 1e-300)[:, None]
    if isinstance(flow, str):
        mid = 0.5 * (a + b)
        e = np.zeros_like(mid)
        e[:, :2] = mid[:, :2] - np.asarray(fluid_xy_centre)[None, :]
        e /= np.maximum(np.linalg.norm(e, axis=1), 1e-300)[:, None]
    else:
        e = np.broadcast_to(np.asarray(flow, dtype=float), p.shape)
    return np.degrees(np.arccos(np.clip(np.abs((p * e).sum(axis=1)), 0.0, 1.0)))


def _pv():
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    return pv


def _plotter(pv):
    p = pv.Plotter(off_screen=True, window_size=WINDOW)
    p.set_background(BACKGROUND)
    return p


def _add_scene(pv, plotter, snap: dict, field: str, title: str, clim=None, cmap="viridis",
               point_size: float = 0.0):
    x, kind = snap["x"], snap["kind"]
    wall, moving = kind == WALL, kind != WALL
    if wall.any():
        plotter.add_mesh(pv.PolyData(x[wall]).outline(), color="grey", line_width=1)
    cloud = pv.PolyData(x[moving])
    values = np.linalg.norm(snap["v"][moving], axis=1) if field == "speed" else snap[field][moving]
    cloud[title] = values
    # spheres about one spacing across at the scale of the whole scene
    span = float(np.ptp(x, axis=0).max()) if len(x) else 1.0
    dx = float(snap["attrs"].get("spacing_m", span / 50))
    size = point_size or max(2.0, 0.7 * WINDOW[0] * dx / max(span, dx))
    plotter.add_mesh(cloud, scalars=title, cmap=cmap, clim=clim, point_size=size,
                     render_points_as_spheres=True,
                     scalar_bar_args={"title": title, "color": "black", "vertical": True})


def _frame(plotter, bounds):
    """Point the camera, along its present direction, at the centre of ``bounds``
    (xmin, xmax, ..., zmax) from the distance at which their bounding sphere fills the
    view angle. Set by hand: ``reset_camera(bounds=...)`` left the camera where the
    whole scene had put it (pyvista 0.49)."""
    cam = plotter.camera
    b = np.asarray(bounds, dtype=float).reshape(3, 2)
    centre = b.mean(axis=1)
    radius = max(0.5 * float(np.linalg.norm(b[:, 1] - b[:, 0])), 1e-9)
    direction = np.asarray(cam.position) - np.asarray(cam.focal_point)
    direction /= np.linalg.norm(direction)
    distance = radius / np.sin(0.5 * np.radians(cam.view_angle))
    cam.focal_point = tuple(centre)
    cam.position = tuple(centre + distance * direction)
    plotter.renderer.ResetCameraClippingRange()


def _shot(plotter, view: str, path: Path | None, bounds=None):
    getattr(plotter, view)()
    if bounds is not None:
        _frame(plotter, bounds)
    plotter.camera.zoom(1.1)
    img = plotter.screenshot(str(path) if path else None, return_img=True)
    return img


def frame_bounds(x: np.ndarray, margin: float = 0.05) -> np.ndarray:
    """(xmin, xmax, ymin, ymax, zmin, zmax) of the points ``x`` (m), widened on every
    side by ``margin`` of their largest extent, the camera's frame."""
    lo, hi = x.min(axis=0), x.max(axis=0)
    pad = margin * float(np.max(hi - lo))
    return np.column_stack([lo - pad, hi + pad]).ravel()


def render_snapshot(snap: dict, out: Path, flow=None) -> list[Path]:
    """The top, side and fibre pictures of one snapshot into ``out``."""
    pv = _pv()
    out.mkdir(parents=True, exist_ok=True)
    written = []
    p = _plotter(pv)
    _add_scene(pv, p, snap, "speed", "speed (m/s)")
    _shot(p, "view_xy", out / "top_speed.png")
    p.close()
    written.append(out / "top_speed.png")
    p = _plotter(pv)
    _add_scene(pv, p, snap, "p", "p (Pa)", cmap="plasma")
    _shot(p, "view_xz", out / "side_pressure.png")
    p.close()
    written.append(out / "side_pressure.png")
    ends = snap.get("fibres/ends", np.zeros((0, 2), np.int64))
    if len(ends):
        x, kind = snap["x"], snap["kind"]
        fluid = kind != WALL
        flow = np.array([1.0, 0.0, 0.0]) if flow is None else flow
        angle = fibre_angles(x, ends, flow, x[fluid, :2].mean(axis=0))
        lines = np.column_stack([np.full(len(ends), 2), ends]).ravel()
        fib = pv.PolyData(x, lines=lines)
        fib.cell_data["angle to flow (deg)"] = angle
        p = _plotter(pv)
        if (kind == WALL).any():
            p.add_mesh(pv.PolyData(x[kind == WALL]).outline(), color="grey", line_width=1)
        p.add_mesh(pv.PolyData(x[fluid]), color="lightgrey", opacity=0.15, point_size=2)
        p.add_mesh(fib, scalars="angle to flow (deg)", cmap="viridis", clim=(0, 90), line_width=3,
                   scalar_bar_args={"title": "angle to flow (deg)", "color": "black"})
        # framed on the concrete, not on the walls' extent: a slump's plate and lifted
        # cone left the spread of the main job a quarter of the picture's width
        _shot(p, "view_isometric", out / "fibres.png", bounds=frame_bounds(x[fluid]))
        p.close()
        written.append(out / "fibres.png")
    return written


def animate(files: list[Path], path: Path, frame_ms: int = 120) -> Path:
    """A GIF of the snapshots from the side, coloured by speed on one scale."""
    from PIL import Image

    pv = _pv()
    if len(files) > MAX_FRAMES:
        files = [files[i] for i in np.linspace(0, len(files) - 1, MAX_FRAMES).round().astype(int)]
    snaps = [read_snapshot(f) for f in files]
    vmax = max(float(np.linalg.norm(s["v"][s["kind"] != WALL], axis=1).max(initial=0.0)) for s in snaps)
    bounds = None
    frames = []
    for s in snaps:
        p = _plotter(pv)
        _add_scene(pv, p, s, "speed", "speed (m/s)", clim=(0.0, max(vmax, 1e-12)))
        p.add_text(f"t = {float(s['attrs']['time_s']):.3f} s", color="black", font_size=14)
        if bounds is None:  # one camera for every frame: the first frame with its walls
            bounds = frame_bounds(s["x"], margin=0.0)
        frames.append(Image.fromarray(_shot(p, "view_xz", None, bounds)))
        p.close()
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=frame_ms, loop=0)
    return path


def render_run(run_dir: Path, flow=None, animation: bool = True) -> list[Path]:
    """Every picture of a run directory; returns the paths written."""
    from . import plots

    run_dir = Path(run_dir)
    files = snapshot_files(run_dir)
    if not files:
        raise FileNotFoundError(f"no snapshots in {run_dir} (expected {run_dir}/snapshots/*.h5)")
    out = run_dir / PICTURE_DIR
    written = render_snapshot(read_snapshot(files[-1]), out, flow)
    if animation:
        written.append(animate(files, out / "flow.gif"))
    summary_path = run_dir / "summary.json"
    if summary_path.exists():
        summary = json.loads(summary_path.read_text())
        final = run_dir / "final_state.h5"
        final_state = read_snapshot(final) if final.exists() else {}
        for path in (plots.front_plot(summary, out / "front.png"),
                     plots.profile_plot(summary, out / "profile.png"),
                     plots.hydrostatic_plot(summary, final_state, out / "pressure.png"),
                     plots.spread_plot(summary, out / "spread.png"),
                     plots.jeffery_plot(summary, out / "fibre_angles.png"),
                     plots.lbox_plot(summary, out / "lbox.png"),
                     plots.settlement_plot(summary, final_state, out / "settlement.png")):
            if path is not None:
                written.append(path)
    return written
