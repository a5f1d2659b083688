"""Metrics benchmark: the full metric of one field (all layers of a sliced model), old beside new.

Default: ``kitten_tet.mesh`` (54,660 tets, +y, the Table 1 model) sliced at 0.5 mm (not timed),
one worker; prints the split of :func:`curvelab.metrics.evaluate_layers` (remeshing, curvature,
volumetric error, overhang: CPU seconds) and the CPU time of the whole call against the target
of issue 13: full metric <= 2 s per field at ~55k tets on one core (CPU seconds: on the shared
machine the wall time follows the load).

``--baseline DIR`` names a checkout of the code before (``git worktree add /tmp/metric_base
51e579b``): the same layers (sliced once here, handed over in a temporary .npz) are evaluated
by that checkout and by this one, each in a fresh child process, in turns (A B A B, ``--repeats``
pairs), and the medians (total and per stage), their ratio and both sets of totals are printed
side by side, with the largest per-layer difference of every table column.

``--remesher`` instead splits the remesher's cost: a call's fixed overhead, CPU per output vertex,
and whether remeshing several layers in one pymeshlab call (layers ``--batch-stride`` apart,
so that no vertex can reproject onto a neighbour) is cheaper and gives the same layers.

Run: ``.venv/bin/python bench/bench_metrics.py [--model M] [--methods geodesic,planar]
[--baseline /tmp/metric_base] [--repeats 3] [--remesher]``; ``rbf`` is a seeded random RBF
design (8 centres, weights 0.7-1.3), not an optimised one.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from curvelab.io import load_model
from curvelab.metrics import MetricParams, evaluate_layers
from curvelab.pipeline import SliceParams, layers_of, slice_model
from curvelab.tetmesh import TetMesh

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
TOTALS = ("V_O", "V_U", "VE_mm3", "S_E", "n_thickness_violations", "n_vertices", "n_degenerate")

# The child: evaluates the stored layers with whichever curvelab is first on sys.path and prints
# one JSON line (CPU seconds, stage split, totals, rows).
_CHILD = r"""
import json, sys, time, types
import numpy as np
from curvelab.layers import Layer
from curvelab.metrics import MetricParams, evaluate_layers
from curvelab.tetmesh import TetMesh
z = np.load(sys.argv[1])
mesh = TetMesh.from_arrays(z["V"], z["T"], up=z["up"])
field = types.SimpleNamespace(phi=z["phi"], grad=z["grad"], base=z["base"])
layers = []
for k in range(int(z["n_layers"])):
    g = lambda name: z[f"{k}_{name}"]
    lens = g("loop_len")
    loops = tuple(np.split(g("loops"), np.cumsum(lens)[:-1])) if len(lens) else ()
    layers.append(Layer(index=int(g("index")), value=float(g("value")), V=g("V"), F=g("F"),
                        normals=g("normals"), face_tet=g("face_tet"), boundary_loops=loops,
                        thickness=g("thickness")))
c = time.process_time()
m = evaluate_layers(mesh, field, layers, MetricParams())
cpu = time.process_time() - c
print(json.dumps(dict(cpu=cpu, timings=m.timings, totals=m.totals(), rows=m.to_rows())))
"""


def _store(path: str, mesh, field, layers) -> None:
    """Mesh, field and layers as plain arrays in one .npz for the child process."""
    arrays = dict(V=mesh.V, T=mesh.T, up=mesh.up, phi=field.phi, grad=field.grad, base=field.base)
    arrays["n_layers"] = np.array(len(layers))
    for k, lay in enumerate(layers):
        loops = lay.boundary_loops
        arrays.update({
            f"{k}_index": np.array(lay.index), f"{k}_value": np.array(lay.value),
            f"{k}_V": lay.V, f"{k}_F": lay.F, f"{k}_normals": lay.normals,
            f"{k}_face_tet": lay.face_tet, f"{k}_thickness": lay.thickness,
            f"{k}_loops": np.concatenate(loops) if loops else np.zeros(0, np.int64),
            f"{k}_loop_len": np.array([len(lp) for lp in loops], dtype=np.int64),
        })  # fmt: skip
    np.savez(path, **arrays)


def _baseline(checkout: str, npz: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(Path(checkout).resolve()))
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, npz], env=env, cwd=checkout, capture_output=True,
        text=True, check=True,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def _here(mesh, field, layers) -> dict:
    mesh = TetMesh.from_arrays(mesh.V, mesh.T, up=mesh.up)  # cold caches, as in the child
    c = time.process_time()
    m = evaluate_layers(mesh, field, layers, MetricParams())
    cpu = time.process_time() - c
    return dict(cpu=cpu, timings=m.timings, totals=m.totals(), rows=m.to_rows())


def _row_differences(a: list[dict], b: list[dict]) -> str:
    """The largest per-layer difference of every numeric column that differs at all."""
    if len(a) != len(b):
        return f"row counts differ: {len(a)} vs {len(b)}"
    out = []
    for key in a[0] if a else ():
        if isinstance(a[0][key], bool) or not isinstance(a[0][key], int | float):
            n = sum(x[key] != y[key] for x, y in zip(a, b, strict=True))
            if n:
                out.append(f"{key}: {n} rows")
            continue
        d = max(abs(x[key] - y[key]) for x, y in zip(a, b, strict=True))
        if d > 0:
            out.append(f"{key} {d:.3g}")
    return ", ".join(out) or "every row identical"


def _split(runs: list[dict]) -> str:
    """Median CPU seconds of each stage over ``runs``."""
    med = {
        k: statistics.median(r["timings"][k] for r in runs)
        for k in ("remesh", "curvature", "volume", "overhang")
    }
    return ", ".join(f"{k} {v:.2f}" for k, v in med.items())


def _random_rbf_field(mesh, seed: int, n_centres: int = 8):
    """The field of a seeded random RBF design (centres at tet centroids, weights 0.7-1.3): a
    curved field like the optimiser's, without running it."""
    from curvelab.field import FieldSolver, weighted_field
    from curvelab.rbf import RBFDesign, weight_field
    from curvelab.tetmesh import find_base

    rng = np.random.default_rng(seed)
    tets = rng.choice(mesh.n_tets, n_centres, replace=False)
    centres = mesh.V[mesh.T[tets]].mean(axis=1)
    design = RBFDesign(centres=centres, values=rng.uniform(0.7, 1.3, n_centres))
    solver = FieldSolver(mesh, find_base(mesh, SliceParams().base_tol))
    return weighted_field(solver, weight_field(mesh, design, check_inside=False))


def _slice(mesh, method: str, args):
    """Field and layers of one method (``rbf``: :func:`_random_rbf_field`)."""
    if method != "rbf":
        res = slice_model(mesh, SliceParams(method=method, layer_height=args.layer_height))
        return res.field, res.layers
    field = _random_rbf_field(mesh, args.seed)
    return field, layers_of(mesh, field, args.layer_height)


def bench_method(mesh, method: str, args) -> None:
    field, layers = _slice(mesh, method, args)
    n_raw = sum(len(lay.V) for lay in layers)
    print(f"-- {method}: {len(layers)} layers at {args.layer_height} mm, {n_raw} raw vertices")
    old, new = [], []
    with tempfile.TemporaryDirectory() as tmp:
        npz = str(Path(tmp) / "layers.npz")
        if args.baseline:
            _store(npz, mesh, field, layers)
        for _ in range(args.repeats):
            if args.baseline:  # both in a fresh child process, in turns: the same start
                old.append(_baseline(args.baseline, npz))
                new.append(_baseline(str(ROOT), npz))
            else:
                new.append(_here(mesh, field, layers))
    cpu_new = statistics.median(r["cpu"] for r in new)
    print(f"new: CPU {cpu_new:.2f} s (median of {len(new)}; {_split(new)})")
    if old:
        cpu_old = statistics.median(r["cpu"] for r in old)
        print(f"old: CPU {cpu_old:.2f} s (median of {len(old)}; {_split(old)})")
        print(f"ratio new / old {cpu_new / cpu_old:.2f} (speed-up {cpu_old / cpu_new:.2f}x)")
    for key in TOTALS:
        a = new[-1]["totals"][key]
        line = f"  {key:24s} new {a:12.6g}"
        if old:
            b = old[-1]["totals"][key]
            line += f"   old {b:12.6g}   new - old {a - b:+.3g}"
        print(line)
    if old:
        print("  per-layer table:", _row_differences(new[-1]["rows"], old[-1]["rows"]))
    status = "OK" if cpu_new <= args.target_s else "over"
    print(
        f"target: full metric <= {args.target_s:g} s CPU per field at {mesh.n_tets} tets -> "
        f"{cpu_new:.2f} s ({status}); load average {os.getloadavg()[0]:.1f}"
    )


def _remesh_tagged(V, F, tag_v, tag_f, args):
    """The metric's pymeshlab call sequence (curvelab.remesh._pymeshlab_remesh) on one mesh whose
    vertices and faces carry a layer tag (vertex / face quality, kept through splits and
    collapses); returns V, F and both tags of the result."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(
        pymeshlab.Mesh(vertex_matrix=V, face_matrix=F, v_scalar_array=tag_v, f_scalar_array=tag_f)
    )
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_unreferenced_vertices()
    ms.meshing_isotropic_explicit_remeshing(
        iterations=int(args.iterations), targetlen=pymeshlab.PureValue(1.0), featuredeg=60.0,
        checksurfdist=False, reprojectflag=True,
    )  # fmt: skip
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    return (
        np.array(m.vertex_matrix()), np.array(m.face_matrix()),
        np.array(m.vertex_scalar_array()), np.array(m.face_scalar_array()),
    )  # fmt: skip


def bench_remesher(layers, args) -> None:
    """Where the remesher's time goes: per-call overhead (a 4-triangle patch), CPU per output
    vertex (least squares over the layers), and layers ``--batch-stride`` apart remeshed in one
    call (tagged, split back) against one call per layer: CPU and how many layers come back
    identical (same vertices, same faces, same order)."""
    from curvelab.remesh import _pymeshlab_remesh, canonical_layer, remesh_status

    it = int(args.iterations)
    tiny_v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [2, 0, 0], [2, 1, 0]], float)
    tiny_f = np.array([[0, 1, 2], [1, 3, 2], [1, 4, 3], [4, 5, 3]])
    c = time.process_time()
    for _ in range(200):
        _pymeshlab_remesh(0.3 * tiny_v, tiny_f, 1.0, it, 60.0)
    per_call = (time.process_time() - c) / 200
    lays = [canonical_layer(lay, loops=False) for lay in layers]
    lays = [lay for lay in lays if remesh_status(lay, 1.0) is None]
    cpu, n_out, sep = [], [], []
    for lay in lays:
        c = time.process_time()
        sep.append(_pymeshlab_remesh(lay.V, lay.F, 1.0, it, 60.0))
        cpu.append(time.process_time() - c)
        n_out.append(len(sep[-1][0]))
    fit = np.linalg.lstsq(np.c_[np.ones(len(cpu)), n_out], np.array(cpu), rcond=None)[0]
    print(
        f"remesher ({it} rounds, {len(lays)} layers): {sum(cpu):.2f} s CPU for {sum(n_out)} "
        f"output vertices ({1e6 * sum(cpu) / sum(n_out):.1f} us each); fit {1e3 * fit[0]:.2f} ms "
        f"per call + {1e6 * fit[1]:.1f} us per vertex; a 4-triangle call {1e3 * per_call:.2f} ms"
    )
    stride = int(args.batch_stride)
    c = time.process_time()
    same = 0
    for start in range(stride):
        group = list(range(start, len(lays), stride))
        if not group:
            continue
        offs = np.cumsum([0] + [len(lays[k].V) for k in group])
        V2, F2, tv, tf = _remesh_tagged(
            np.concatenate([lays[k].V for k in group]),
            np.concatenate([lays[k].F + o for k, o in zip(group, offs, strict=False)]),
            np.concatenate([np.full(len(lays[k].V), float(k)) for k in group]),
            np.concatenate([np.full(len(lays[k].F), float(k)) for k in group]),
            args,
        )
        for k in group:
            vi, fi = np.flatnonzero(tv == k), np.flatnonzero(tf == k)
            new_id = np.full(len(V2), -1)
            new_id[vi] = np.arange(len(vi))
            a, b = sep[k]
            same += int(np.array_equal(a, V2[vi]) and np.array_equal(b, new_id[F2[fi]]))
    print(
        f"  batched (layers {stride} apart in one call): {time.process_time() - c:.2f} s CPU "
        f"against {sum(cpu):.2f} s one call per layer; {same} of {len(lays)} layers identical"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(SHARED / "kitten_tet.mesh"))
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--up", default="+y")
    ap.add_argument("--target-tets", type=int, default=None, help="surfaces only")
    ap.add_argument("--methods", default="geodesic", help="comma-separated: planar, geodesic, rbf")
    ap.add_argument("--seed", type=int, default=0, help="of the random RBF design (rbf)")
    ap.add_argument("--layer-height", type=float, default=0.5)
    ap.add_argument("--baseline", default=None, help="checkout of the old code (A B A B)")
    ap.add_argument("--target-s", type=float, default=2.0, help="CPU seconds per field")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--remesher", action="store_true", help="the remesher's cost split (see below)")
    ap.add_argument("--iterations", type=int, default=2, help="remesher rounds (--remesher)")
    ap.add_argument("--batch-stride", type=int, default=10, help="--remesher: layers k, k+s, ...")
    args = ap.parse_args()

    tt = args.target_tets if Path(args.model).suffix in (".off", ".stl", ".obj", ".ply") else None
    mesh = load_model(args.model, up=args.up, scale=args.scale, target_tets=tt)
    print(f"{Path(args.model).name} x{args.scale:g}: {mesh.n_tets} tets, one worker")
    for method in args.methods.split(","):
        if args.remesher:
            bench_remesher(_slice(mesh, method.strip(), args)[1], args)
        else:
            bench_method(mesh, method.strip(), args)


if __name__ == "__main__":
    main()
