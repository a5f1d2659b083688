"""Toolpath benchmark: every layer of a ~100k-tet model, contours to G-code, with the split.

Model: ``kitten_nf20k.off`` x46 (92 mm tall, up +y) tetrahedralised to ~100k tets, geodesic
field, layers every 0.5 mm. Target: the toolpath of all layers (contours, nozzle vectors,
extrusion) in under 30 s. Everything runs through :func:`curvelab.pipeline.plan_toolpath`, whose
``timings`` give the split: remeshing at the line width, contours, orientation and extrusion
with the overhang check, the collision check (or the automatic alpha search); then the G-code.

Run: ``.venv/bin/python bench/bench_toolpath.py [--no-remesh] [--auto]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from curvelab import pipeline
from curvelab.toolpath import ToolpathParams

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--no-remesh", action="store_true", help="contour the raw layers")
    ap.add_argument("--auto", action="store_true", help="also run the automatic alpha search")
    ap.add_argument("--alpha", type=float, default=0.35, help="Eq. 12 alpha (paper: kitten 0.35)")
    args = ap.parse_args()

    t = {}
    t0 = time.perf_counter()
    mesh = pipeline.load_model(SHARED / "kitten_nf20k.off", up="+y", scale=46, target_tets=100000)
    t["load+tetgen"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    sliced = pipeline.slice_model(mesh)
    t["field+layers"] = time.perf_counter() - t0
    params = ToolpathParams(alpha=args.alpha, beta=1 - args.alpha)
    res = pipeline.plan_toolpath(mesh, sliced.layers, params, remesh=not args.no_remesh)
    t |= res.timings
    t0 = time.perf_counter()
    gcode, gsum = pipeline.toolpath_gcode(res, mesh, allow_collisions=True)
    t["G-code"] = time.perf_counter() - t0
    auto = None
    if args.auto:
        auto = pipeline.plan_toolpath(mesh, sliced.layers, params, orient="auto")
        t["auto-orient (whole plan)"] = sum(auto.timings.values())
    tp, over, coll, pt = res.toolpath, res.overhang, res.collision, res.print_time
    toolpath_s = t["contours_s"] + t["orient_extrude_s"]
    print(f"model: {mesh.source} x46, {mesh.n_tets} tets, {len(res.layers)} layers at 0.5 mm")
    print(
        f"toolpath: {len(tp)} points, {res.report['islands']} islands "
        f"({res.report['skipped_islands']} too narrow), E {tp.extrusion[-1]:.0f} mm, "
        f"print time {pt['total_s'] / 3600:.2f} h, G-code {len(gcode) / 1e6:.1f} MB, "
        f"worst tip deviation {gsum['worst_tip_deviation_mm']:.3g} mm"
    )
    print(
        f"alpha {params.alpha} beta {params.beta}: overhang violations {over.violations} / "
        f"{over.checked}, collision points {coll.hits} {coll.counts()}"
    )
    if auto is not None:
        print(f"auto-orient: alpha {auto.alpha:.4g}, {auto.collision.hits} hits, "
              f"{auto.overhang.violations} overhang violations")  # fmt: skip
    for k, v in t.items():
        print(f"  {k:26s} {v:7.2f} s")
    verdict = "OK" if toolpath_s < 30 else "over"
    print(f"toolpath of all layers: {toolpath_s:.2f} s (target < 30 s: {verdict})")
    assert np.all(np.diff(tp.extrusion) >= 0)


if __name__ == "__main__":
    main()
