"""Metrics benchmark: the full metric of one field (all layers of a sliced model).

Default: ``kitten_tet.mesh`` (54,660 tets, +y, the Table 1 model) sliced at 0.5 mm (not timed
as part of the metrics), one worker; prints the split of
:func:`curvelab.metrics.evaluate_layers`: remeshing, curvature, volumetric error, overhang (CPU
seconds of work, whichever process ran them), the wall time and the CPU time of all processes,
against the target of issue 13: full metric <= 2 s per field at ~55k tets on one core (CPU
seconds: on the shared machine the wall time follows the load). ``--model kitten_nf20k.off
--scale 46 --target-tets 100000 --workers 2`` is the earlier ~100k-tet configuration (target:
total under 10 s).

Run: ``.venv/bin/python bench/bench_metrics.py [--method geodesic] [--workers N] [--repeats N]``
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import time
from pathlib import Path

from curvelab.io import load_model
from curvelab.metrics import MetricParams, evaluate_layers
from curvelab.pipeline import SliceParams, slice_model

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _cpu() -> float:
    """CPU seconds of this process and its finished children (the worker processes)."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + ch.ru_utime + ch.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(SHARED / "kitten_tet.mesh"))
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--up", default="+y")
    ap.add_argument("--target-tets", type=int, default=None, help="surfaces only")
    ap.add_argument("--method", default="geodesic", choices=("planar", "geodesic"))
    ap.add_argument("--layer-height", type=float, default=0.5)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--target-s", type=float, default=2.0, help="CPU seconds per field")
    ap.add_argument("--iterations", type=int, default=MetricParams().remesh_iterations)
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()

    t0 = time.perf_counter()
    tt = args.target_tets if Path(args.model).suffix in (".off", ".stl", ".obj", ".ply") else None
    mesh = load_model(args.model, up=args.up, scale=args.scale, target_tets=tt)
    t_load = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = slice_model(mesh, SliceParams(method=args.method, layer_height=args.layer_height))
    t_slice = time.perf_counter() - t0
    n_raw = sum(len(lay.V) for lay in res.layers)
    print(
        f"{Path(args.model).name} x{args.scale:g}: {mesh.n_tets} tets, {len(res.layers)} "
        f"{args.method} layers at {args.layer_height} mm, {n_raw} raw layer vertices "
        f"(load {t_load:.1f} s, slice {t_slice:.1f} s; not part of the metrics)"
    )
    params = MetricParams(remesh_iterations=args.iterations)
    runs = []
    for _ in range(args.repeats):
        c0 = _cpu()
        m = evaluate_layers(mesh, res.field, res.layers, params, workers=args.workers)
        runs.append((m.timings, _cpu() - c0))
    keys = ("remesh", "curvature", "volume", "overhang", "total")
    med = {k: statistics.median(t[k] for t, _ in runs) for k in keys}
    cpu = statistics.median(c for _, c in runs)
    tot = m.totals()
    print(
        f"metrics ({args.workers} workers, {args.iterations} remesh iterations, median of "
        f"{args.repeats}): CPU remesh {med['remesh']:.2f} s, curvature {med['curvature']:.2f} s, "
        f"volume {med['volume']:.2f} s, overhang {med['overhang']:.2f} s; "
        f"wall total {med['total']:.2f} s; CPU all processes {cpu:.2f} s "
        f"(/ {args.workers} = {cpu / args.workers:.2f} s); load average {os.getloadavg()[0]:.1f}"
    )
    print(
        f"remeshed vertices {tot['n_vertices']}, V_O {tot['V_O']}, V_U {tot['V_U']}, "
        f"VE {tot['VE_mm3']:.1f} mm^3, S_E {tot['S_E']}, degenerate {tot['n_degenerate']}"
    )
    per_core = cpu / args.workers
    status = "OK" if per_core <= args.target_s else "over"
    print(
        f"target: full metric <= {args.target_s:g} s CPU per field per core at {mesh.n_tets} "
        f"tets -> {per_core:.2f} s ({status}); split of the CPU: remesh "
        f"{med['remesh'] / max(cpu, 1e-9):.0%}, curvature {med['curvature'] / max(cpu, 1e-9):.0%}"
    )


if __name__ == "__main__":
    main()
