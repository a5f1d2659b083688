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

Run: ``.venv/bin/python bench/bench_metrics.py [--model M] [--methods geodesic,planar]
[--baseline /tmp/metric_base] [--repeats 3]``; ``rbf`` is a seeded random RBF design (8 centres,
weights 0.7-1.3), not an optimised one.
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
    args = ap.parse_args()

    tt = args.target_tets if Path(args.model).suffix in (".off", ".stl", ".obj", ".ply") else None
    mesh = load_model(args.model, up=args.up, scale=args.scale, target_tets=tt)
    print(f"{Path(args.model).name} x{args.scale:g}: {mesh.n_tets} tets, one worker")
    for method in args.methods.split(","):
        bench_method(mesh, method.strip(), args)


if __name__ == "__main__":
    main()
