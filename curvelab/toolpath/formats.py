"""Text formats of a toolpath: S3-Slicer waypoints, CSV, VTK polylines."""

from __future__ import annotations

import numpy as np

from curvelab.toolpath.types import Toolpath

# ----------------------------------------------------------------------------------------------
# Text formats (the command line writes them)


def waypoints_text(tp: Toolpath, layer: int) -> str:
    """One layer's waypoints in the S3-Slicer layout: ``x y z nx ny nz`` per line (mm, unit)."""
    sel = tp.layer == layer
    A = np.hstack([tp.points[sel], tp.directions[sel]])
    return "".join(
        f"{r[0]:.6f} {r[1]:.6f} {r[2]:.6f} {r[3]:.6f} {r[4]:.6f} {r[5]:.6f}\n" for r in A
    )


CSV_COLUMNS = ("x", "y", "z", "nx", "ny", "nz", "E", "h", "layer", "island", "travel")


def toolpath_csv(tp: Toolpath) -> str:
    """The whole toolpath as CSV with the header ``x,y,z,nx,ny,nz,E,h,layer,island,travel``."""
    lines = [",".join(CSV_COLUMNS) + "\n"]
    P, D = tp.points, tp.directions
    for i in range(len(tp)):
        lines.append(
            f"{P[i, 0]:.6f},{P[i, 1]:.6f},{P[i, 2]:.6f},{D[i, 0]:.7f},{D[i, 1]:.7f},"
            f"{D[i, 2]:.7f},{tp.extrusion[i]:.6f},{tp.thickness[i]:.6f},{int(tp.layer[i])},"
            f"{int(tp.island[i])},{int(bool(tp.travel[i]))}\n"
        )
    return "".join(lines)


def toolpath_vtp(tp: Toolpath) -> str:
    """The printing moves as VTK XML PolyData polylines (one per run between travels).

    Point data: ``direction`` (P_V, 3 components), ``thickness``, ``E``, ``layer``, ``island``.
    Binary inline base64 with a UInt64 header (:func:`curvelab.io.polydata_xml`).
    """
    from curvelab.io import polydata_xml

    n = len(tp)
    start = np.flatnonzero(np.asarray(tp.travel, bool)) if n else np.zeros(0, np.int64)
    if n and (len(start) == 0 or start[0] != 0):
        start = np.concatenate([[0], start])
    ends = np.append(start[1:], n)
    keep = ends - start >= 2
    start, ends = start[keep], ends[keep]
    conn = (
        np.concatenate([np.arange(s, e) for s, e in zip(start, ends, strict=True)])
        if len(start)
        else np.zeros(0, np.int64)
    )
    data = {
        "direction": np.asarray(tp.directions, np.float64),
        "thickness": np.asarray(tp.thickness, np.float64),
        "E": np.asarray(tp.extrusion, np.float64),
        "layer": np.asarray(tp.layer, np.int64),
        "island": np.asarray(tp.island, np.int64),
    }
    return polydata_xml(
        np.asarray(tp.points, np.float64),
        lines=(conn.astype(np.int64), np.cumsum(ends - start).astype(np.int64)),
        point_data=data,
        point_attributes='Vectors="direction" Scalars="thickness"',
    )
