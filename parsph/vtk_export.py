"""``parsph export-vtk DIR``: the snapshots of a run as VTK files and a ``.pvd`` series.

Each snapshot becomes ``DIR/vtk/snapshot_NNNNNN.vtu`` (meshio, binary): the particles
as points with one vertex cell each, the fibres as line cells joining their two end
particles, every per-particle dataset as point data (cell data would have to cover the
vertex and the line cells alike, so the fibres carry none: their angle and direction
follow from the end points). ``DIR/vtk/snapshots.pvd`` lists them with their times, a
series that ParaView and pyvista open.
"""
from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np

from .snapshots import read_snapshot, snapshot_files

VTK_DIR = "vtk"
PVD_NAME = "snapshots.pvd"


def snapshot_mesh(snap: dict) -> meshio.Mesh:
    """A meshio Mesh of one snapshot (as :func:`parsph.snapshots.read_snapshot` gives)."""
    n = int(snap["attrs"]["particles"])
    cells = [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))]
    ends = snap.get("fibres/ends", np.zeros((0, 2), np.int64))
    if len(ends):
        cells.append(("line", np.asarray(ends, dtype=np.int64)))
    point_data = {k: v for k, v in snap.items()
                  if isinstance(v, np.ndarray) and k != "x" and "/" not in k and v.shape[:1] == (n,)}
    return meshio.Mesh(points=snap["x"], cells=cells, point_data=point_data)


def write_pvd(path: Path, items: list[tuple[float, str]]) -> None:
    """A ParaView collection file: (time, file relative to ``path``) per data set."""
    rows = "\n".join(f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(f)}/>'
                     for t, f in items)
    path.write_text('<?xml version="1.0"?>\n'
                    '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
                    f"  <Collection>\n{rows}\n  </Collection>\n</VTKFile>\n")


def export(run_dir: Path) -> Path:
    """Write the VTK files of every snapshot of ``run_dir`` and the ``.pvd``; returns
    the path of the ``.pvd``."""
    run_dir = Path(run_dir)
    files = snapshot_files(run_dir)
    if not files:
        raise FileNotFoundError(f"no snapshots in {run_dir} (expected {run_dir}/snapshots/*.h5)")
    out = run_dir / VTK_DIR
    out.mkdir(exist_ok=True)
    items = []
    for path in files:
        snap = read_snapshot(path)
        name = path.with_suffix(".vtu").name
        meshio.write(out / name, snapshot_mesh(snap), file_format="vtu")
        items.append((float(snap["attrs"]["time_s"]), name))
    pvd = out / PVD_NAME
    write_pvd(pvd, items)
    return pvd
