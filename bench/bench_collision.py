"""Collision benchmark: the box-tree checker against the KD-tree one it replaced, on the kitten.

Model: ``kitten_tet.mesh`` (54,660 tets, up +y), geodesic layers every 0.5 mm remeshed at
1 mm, 5 contours, plain normals (alpha 0): about 150k toolpath points. Times (median of
``--repeats`` runs, wall and CPU seconds, one process) of a full check:

- ``old``: the KD-tree checker (balls along the axis, Fenwick prefix trees, chords), loaded
  from git history (``--old-commit``), with its default nozzle (cone 10 mm, holder 20 x 40 mm);
- ``new``: :func:`curvelab.collision.check_collisions` with the same nozzle (``body=()``);
- ``previous V6``: the box tree as it was before the top-down split (``--prev-commit``: a
  complete binary tree over the pieces in layer order, Morton order within a layer; the packed
  float32 walk), the V6 nozzle;
- ``new V6``: the current tree (layers split at their boundaries, then space at the median
  of the longest axis) with the default E3D V6-class nozzle.

Agreement: the hit points of old and new on the old nozzle, and of new and the brute-force
checker (every bead laid before) on a seeded sample of points; the previous and new V6 hits
must be the same point for point (kind and nozzle part). Target: a full check of ~150k points
in <= 5 s on one core (CPU, the part's tree built inside the timing). ``--repair`` also times
:func:`curvelab.repair.repair_orientation` with the V6 nozzle (target <= 60 s), and with
``--repair-previous`` the repair package of ``--repair-commit`` (with today's checker) beside
it, in turns (``--repair-repeats``), and whether the two give the same directions and the same
proved and unproved points.

Run: ``.venv/bin/python bench/bench_collision.py [--repeats 3] [--repair]``
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np

from curvelab.collision import V6_BODY, Nozzle, PrintedPart, check_collisions, checked_points
from curvelab.io import load_model
from curvelab.pipeline import SliceParams, slice_model
from curvelab.remesh import remesh_layers
from curvelab.toolpath import ToolpathParams, build_toolpath, plan_geometry

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
OLD_COMMIT = "d9c1c12"  # the last commit with the KD-tree checker
PREV_COMMIT = "525821b"  # the complete tree in Morton order (packed walk)
REPAIR_COMMIT = "9b621e0"  # the repair package before the proof's margins were bounded


def old_checker(commit: str):
    """The collision module as it was at ``commit`` (one file then, read with ``git show``)."""
    return module_at(commit, "curvelab/collision.py", "old_collision")


def module_at(commit: str, path: str, name: str):
    """The module file ``path`` as it was at ``commit``, loaded as ``name``."""
    src = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{commit}:{path}"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    mod = types.ModuleType(name)
    sys.modules[name] = mod
    exec(compile(src, f"{commit}:{path}", "exec"), mod.__dict__)
    return mod


def package_at(commit: str, path: str, name: str, modules: tuple):
    """The package at ``path`` as it was at ``commit``, loaded as ``name``: its ``modules``
    (in import order, ``__init__`` last), their imports of one another renamed."""
    pkg = types.ModuleType(name)
    pkg.__path__ = []
    sys.modules[name] = pkg
    dotted = path.replace("/", ".") + "."
    for sub in modules:
        src = subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{commit}:{path}/{sub}.py"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.replace(dotted, name + ".")
        mod = pkg if sub == "__init__" else types.ModuleType(f"{name}.{sub}")
        if mod is not pkg:
            sys.modules[mod.__name__] = mod
        exec(compile(src, f"{commit}:{path}/{sub}.py", "exec"), mod.__dict__)
    return pkg


def timed(*fns, repeats: int):
    """Median wall and CPU seconds of each of ``fns`` and its last result, ``(wall, cpu,
    out)`` per function; the functions take turns (A B A B ...) so that a change in the
    machine's load falls on all of them alike."""
    wall = [[] for _ in fns]
    cpu = [[] for _ in fns]
    out = [None] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            w0, c0 = time.perf_counter(), time.process_time()
            out[i] = fn()
            wall[i].append(time.perf_counter() - w0)
            cpu[i].append(time.process_time() - c0)
    return [
        (statistics.median(w), statistics.median(c), o)
        for w, c, o in zip(wall, cpu, out, strict=True)
    ]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sample", type=int, default=200, help="points for the brute-force check")
    ap.add_argument("--old-commit", default=OLD_COMMIT)
    ap.add_argument("--prev-commit", default=PREV_COMMIT)
    ap.add_argument("--repair", action="store_true", help="also time one repair (V6)")
    ap.add_argument(
        "--repair-previous", action="store_true", help="with --repair: the previous one too"
    )
    ap.add_argument("--repair-commit", default=REPAIR_COMMIT)
    ap.add_argument("--repair-repeats", type=int, default=1)
    args = ap.parse_args()

    t0 = time.perf_counter()
    mesh = load_model(SHARED / "kitten_tet.mesh", up="+y")
    sliced = slice_model(mesh, SliceParams(layer_height=0.5))
    layers, _ = remesh_layers(sliced.layers, 1.0)
    params = ToolpathParams()
    geom, _ = plan_geometry(layers, params)
    tp = build_toolpath(geom, params, alpha=0.0, beta=1.0)
    floor = float((mesh.V @ mesh.up).min())
    print(
        f"kitten_tet: {mesh.n_tets} tets, {len(layers)} layers, {len(tp)} points "
        f"({len(checked_points(tp))} checked); chain {time.perf_counter() - t0:.1f} s"
    )

    old = old_checker(args.old_commit)
    plain = Nozzle(
        tip_diameter=1.5,
        cone_half_angle=30.0,
        cone_height=10.0,
        holder_diameter=20.0,
        holder_height=40.0,
        body=(),
    )
    v6 = Nozzle(body=V6_BODY)  # the hot end alone (Nozzle() adds the cell's extruder body)

    def run_old():
        return old.check_collisions(tp, old.PrintedPart(tp, up=mesh.up, floor=floor), old.Nozzle())

    def run_new(nz, cls=PrintedPart):
        return lambda: check_collisions(tp, cls(tp, up=mesh.up, floor=floor), nz)

    prev = module_at(args.prev_commit, "curvelab/collision/part.py", "prev_part")

    rows = []
    (w, c, rep_old), (w1, c1, rep_new) = timed(run_old, run_new(plain), repeats=args.repeats)
    rows.append(("old (KD-tree), old nozzle", w, c, rep_old.hits))
    rows.append(("new tree, old nozzle", w1, c1, rep_new.hits))
    (w, c, rep_prev), (w1, c1, rep_v6) = timed(
        run_new(v6, prev.PrintedPart), run_new(v6), repeats=args.repeats
    )
    rows.append(("previous box tree, V6 nozzle", w, c, rep_prev.hits))
    rows.append(("new tree, V6 nozzle", w1, c1, rep_v6.hits))
    same_v6 = np.array_equal(rep_prev.kind, rep_v6.kind) and np.array_equal(
        rep_prev.part, rep_v6.part
    )
    print(f"\nfull check, median of {args.repeats}, in turns (wall and CPU seconds):")
    print(f"  {'checker':30s} {'wall s':>8s} {'cpu s':>8s} {'hits':>7s}")
    for name, w, c, h in rows:
        print(f"  {name:30s} {w:8.2f} {c:8.2f} {h:7d}")
    print(
        f"  ratio old/new (same nozzle): wall {rows[0][1] / rows[1][1]:.2f}x, "
        f"CPU {rows[0][2] / rows[1][2]:.2f}x; previous/new (V6): wall "
        f"{rows[2][1] / rows[3][1]:.2f}x, CPU {rows[2][2] / rows[3][2]:.2f}x; target <= 5 s: "
        f"{'met' if rows[3][2] <= 5 else 'not met'} (V6, CPU); same V6 hits as previous: "
        f"{same_v6}"
    )
    differ = np.flatnonzero((rep_old.kind > 0) != (rep_new.kind > 0))
    print(
        f"old vs new hit points (old nozzle): {len(differ)} differ of {rep_new.checked} "
        "(the old one merged pieces into chords within 0.05 mm)"
    )
    rng = np.random.default_rng(0)
    idx = checked_points(tp)
    hits = np.flatnonzero(rep_v6.kind > 0)
    sample = np.union1d(
        rng.choice(idx, args.sample, replace=False),
        rng.choice(hits, min(len(hits), args.sample // 4), replace=False),
    )
    part = PrintedPart(tp, up=mesh.up, floor=floor)
    t0 = time.perf_counter()
    brute = check_collisions(tp, part, v6, points=sample, method="brute")
    tb = time.perf_counter() - t0
    fast = check_collisions(tp, part, v6, points=sample)
    same = np.array_equal(brute.kind[sample], fast.kind[sample]) and np.array_equal(
        brute.part[sample], fast.part[sample]
    )
    print(
        f"new vs brute force on {len(sample)} points ({brute.hits} hits, brute {tb:.1f} s): "
        f"{'same hits and parts' if same else 'DIFFERENT'}"
    )
    print("diagnosis (V6):", rep_v6.summary())
    if args.repair:
        from curvelab.repair import path_frames, repair_orientation

        normals, outward = path_frames(geom, tp, mesh)
        kw = {"up": mesh.up, "floor": floor, "normals": normals, "outward": outward}
        runs = [("new", repair_orientation)]
        if args.repair_previous:
            old_rep = package_at(args.repair_commit, "curvelab/repair", "prev_repair",
                                 ("directions", "proof", "__init__"))  # fmt: skip
            runs.insert(0, ("previous", old_rep.repair_orientation))
        fns = [lambda fn=fn: fn(tp, v6, part=part, **kw) for _, fn in runs]
        results = timed(*fns, repeats=args.repair_repeats)
        for (name, _), (w, c, res) in zip(runs, results, strict=True):
            s = res.summary()
            print(
                f"repair (V6, {name}, median of {args.repair_repeats}): wall {w:.1f} s, CPU "
                f"{c:.1f} s; hits {s['hits_before']} -> "
                f"{s['hits_after']} ({s['infeasible']} infeasible, {s['unresolved']} unresolved"
                f"), {s['iterations']} rounds, converged {s['converged']}, largest turn "
                f"{s['max_turn_deg_per_mm']:.0f} deg/mm, {s['moves_over_bound']} moves over "
                f"the bound, overhang {s['overhang_before']} -> {s['overhang_after']}"
            )
            print(f"  summary: {s}")
        if len(results) == 2:
            a, b = results[0][2], results[1][2]
            same = np.array_equal(a.directions, b.directions)
            print(
                f"previous and new repair: {'the same' if same else 'DIFFERENT'} directions; "
                f"infeasible {len(a.infeasible)} -> {len(b.infeasible)} (same points: "
                f"{np.array_equal(a.infeasible, b.infeasible)}), unproved {len(a.unproved)} -> "
                f"{len(b.unproved)}, causes {a.infeasible_summary()['platform_bound']}/"
                f"{a.infeasible_summary()['overhang_bound']}/{a.infeasible_summary()['part_bound']}"
                f" -> {b.infeasible_summary()['platform_bound']}/"
                f"{b.infeasible_summary()['overhang_bound']}/{b.infeasible_summary()['part_bound']}"
                " (platform/overhang/part)"
            )
    sys.stdout.flush()


if __name__ == "__main__":
    main()
