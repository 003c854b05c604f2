"""Open a run's outputs in ParaView as a user would; run by ``xvfb-run -a pvpython``.

usage: open_outputs.py RUN_DIR OUT_DIR

Opens ``RUN_DIR/snapshots.xdmf`` and ``RUN_DIR/vtk/snapshots.pvd`` with the readers
ParaView picks by default (``OpenDataFile``), visits every time step and writes
``OUT_DIR/report.json`` (reader, times, and per time step and block: points, cells by
VTK cell type, point array names) and ``OUT_DIR/arrays.npz`` (the points, the point
arrays and the line connectivity of each block at every time step), then a screenshot
of the XDMF series at its last time, coloured by pressure, ``OUT_DIR/xdmf_pressure.png``.
Runs in ParaView's own Python: imports nothing from parsph.
"""
import json
import sys
from pathlib import Path

import numpy as np
from paraview import servermanager as sm
from paraview.simple import (ColorBy, GetActiveViewOrCreate, OpenDataFile, Render,
                             SaveScreenshot, Show)
from vtkmodules.util.numpy_support import vtk_to_numpy as _view


def vtk_to_numpy(a):
    """A copy: the view would dangle once the fetched data set is freed."""
    return np.array(_view(a), copy=True)

run_dir, out_dir = Path(sys.argv[1]), Path(sys.argv[2])
out_dir.mkdir(parents=True, exist_ok=True)


def leaves(data):
    """The data sets of a composite data set, depth first (or the data set itself)."""
    if not data.IsA("vtkCompositeDataSet"):
        return [data]
    found = []
    it = data.NewIterator()
    it.InitTraversal()
    while not it.IsDoneWithTraversal():
        found.append(it.GetCurrentDataObject())
        it.GoToNextItem()
    return found


report, arrays = {}, {}
for label, path in (("xdmf", run_dir / "snapshots.xdmf"), ("pvd", run_dir / "vtk" / "snapshots.pvd")):
    reader = OpenDataFile(str(path))
    times = list(reader.TimestepValues)
    entry = {"reader": reader.GetXMLName(), "times": times, "steps": []}
    for k, t in enumerate(times):
        reader.UpdatePipeline(t)
        blocks = []
        for b, block in enumerate(leaves(sm.Fetch(reader))):
            types = vtk_to_numpy(block.GetCellTypesArray()) if block.GetNumberOfCells() else np.zeros(0, int)
            pd = block.GetPointData()
            names = sorted(pd.GetArrayName(i) for i in range(pd.GetNumberOfArrays()))
            blocks.append({"points": block.GetNumberOfPoints(), "cells": block.GetNumberOfCells(),
                           "cell_types": {str(c): int((types == c).sum()) for c in np.unique(types)},
                           "arrays": names})
            key = f"{label}/{k}/{b}"
            arrays[f"{key}/points"] = vtk_to_numpy(block.GetPoints().GetData())
            for name in names:
                arrays[f"{key}/{name}"] = vtk_to_numpy(pd.GetArray(name))
            lines = np.isin(types, (3, 4))   # VTK_LINE, VTK_POLY_LINE
            if lines.any():
                conn = vtk_to_numpy(block.GetCells().GetConnectivityArray())
                offs = vtk_to_numpy(block.GetCells().GetOffsetsArray())
                arrays[f"{key}/lines"] = np.array([conn[offs[i]:offs[i + 1]] for i in np.flatnonzero(lines)])
        entry["steps"].append(blocks)
    report[label] = entry
    if label == "xdmf":
        view = GetActiveViewOrCreate("RenderView")
        view.ViewSize = [800, 600]
        view.ViewTime = times[-1]
        display = Show(reader, view)
        display.SetRepresentationType("Points")
        display.PointSize = 4
        ColorBy(display, ("POINTS", "p"))
        display.RescaleTransferFunctionToDataRange(True, False)
        view.CameraPosition = [0.3, -1.5, 0.12]
        view.CameraFocalPoint = [0.3, 0.05, 0.12]
        view.CameraViewUp = [0, 0, 1]
        view.ResetCamera()
        Render(view)
        SaveScreenshot(str(out_dir / "xdmf_pressure.png"), view, ImageResolution=[800, 600])
        report["background"] = [float(c) for c in view.Background]

(out_dir / "report.json").write_text(json.dumps(report, indent=1))
np.savez(out_dir / "arrays.npz", **arrays)
print("opened", flush=True)
