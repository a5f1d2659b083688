"""Toolpath benchmark: every layer of a ~100k-tet model, contours to G-code, with the split.

Model: ``kitten_nf20k.off`` x46 (92 mm tall, up +y) tetrahedralised to ~100k tets, geodesic
field, layers every 0.5 mm. Target: the toolpath of all layers (contours, nozzle vectors,
extrusion) in under 30 s. Printed separately: remeshing the layers at the line width (before
contouring, owned by ``curvelab.remesh``), the overhang check, one full collision check, the
automatic alpha search and the G-code.

Run: ``.venv/bin/python bench/bench_toolpath.py [--no-remesh] [--no-auto]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from curvelab.collision import Nozzle, PrintedPart, auto_orient, check_collisions
from curvelab.field import geodesic_field
from curvelab.io import load_model
from curvelab.layers import layer_values, slice_field
from curvelab.machine.gcode import TableTable, toolpath_gcode
from curvelab.toolpath import (
    ToolpathParams,
    build_toolpath,
    overhang_check,
    plan_geometry,
    print_time,
)

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--no-remesh", action="store_true", help="contour the raw layers")
    ap.add_argument("--no-auto", action="store_true", help="skip the automatic alpha search")
    ap.add_argument("--alpha", type=float, default=0.35, help="Eq. 12 alpha (paper: kitten 0.35)")
    args = ap.parse_args()

    t = {}
    t0 = time.perf_counter()
    mesh = load_model(SHARED / "kitten_nf20k.off", up="+y", scale=46, target_tets=100000)
    t["load+tetgen"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    f = geodesic_field(mesh)
    layers = slice_field(mesh, f.phi, layer_values(f.phi, 0.5), grad=f.grad)
    t["field+layers"] = time.perf_counter() - t0
    if not args.no_remesh:
        from curvelab.remesh import remesh_layers

        t0 = time.perf_counter()
        layers, _ = remesh_layers(layers, 1.0)
        t["remesh (line width)"] = time.perf_counter() - t0
    params = ToolpathParams(alpha=args.alpha, beta=1 - args.alpha)
    t0 = time.perf_counter()
    geom, rep = plan_geometry(layers, params)
    t["contours"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    tp = build_toolpath(geom, params)
    t["orient+extrude"] = time.perf_counter() - t0
    toolpath_s = t["contours"] + t["orient+extrude"]
    t0 = time.perf_counter()
    over = overhang_check(layers, mesh, alpha=params.alpha, beta=params.beta)
    t["overhang check"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    part = PrintedPart(tp, up=mesh.up, floor=float((mesh.V @ mesh.up).min()))
    coll = check_collisions(tp, part, Nozzle())
    t["collision check"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    gcode = toolpath_gcode(tp, TableTable(), up=mesh.up, floor=float((mesh.V @ mesh.up).min()))
    t["G-code"] = time.perf_counter() - t0
    orient = None
    if not args.no_auto:
        t0 = time.perf_counter()
        orient = auto_orient(geom, Nozzle(), layers=layers, mesh=mesh, params=params, part=part)
        t["auto-orient"] = time.perf_counter() - t0

    pt = print_time(tp, params)
    print(f"model: {mesh.source} x46, {mesh.n_tets} tets, {len(layers)} layers at 0.5 mm")
    print(
        f"toolpath: {len(tp)} points, {rep['islands']} islands ({rep['skipped_islands']} too "
        f"narrow), E {tp.extrusion[-1]:.0f} mm, print time {pt['total_s'] / 3600:.2f} h, "
        f"G-code {len(gcode) / 1e6:.1f} MB"
    )
    print(
        f"alpha {params.alpha} beta {params.beta}: overhang violations {over.violations} / "
        f"{over.checked}, collision points {coll.hits} {coll.counts()}"
    )
    if orient is not None:
        print(
            f"auto-orient: alpha {orient.alpha:.4g}, {orient.hits} hits, "
            f"{orient.overhang_violations} overhang violations (bound {orient.baseline_violations})"
        )
    for k, v in t.items():
        print(f"  {k:22s} {v:7.2f} s")
    verdict = "OK" if toolpath_s < 30 else "over"
    print(f"toolpath of all layers: {toolpath_s:.2f} s (target < 30 s: {verdict})")
    assert np.all(np.diff(tp.extrusion) >= 0)


if __name__ == "__main__":
    main()
