"""Scale benchmark: the field solver (and the layers) from ~100k to 600k (1M) tets.

For each size, ``kitten_nf20k.off`` (x46.0792, +y) is tetrahedralised once (cached as NPZ under
``out/bench_scale/``, TetGen time not counted) and, in a fresh process per (size, solver) so
that the peak memory is that run's own, this prints:

* ``setup``: operators and the Poisson factorisation (``FieldSolver(...)``), s;
* ``heat``: the heat system's factorisation and solve (first ``heat_direction``), s;
* ``field``: one further field (divergence + Poisson solve + gradient), median of 3, s;
* ``floor``: the bare Poisson solve on the same right-hand side (the triangular solves of a
  factorisation; for AMG one V-cycle), median of 3, s;
* ``layers``: all layers at 0.5 mm (``pipeline.layers_of``), s;
* ``metrics``: the manufacturability metrics of those layers (``pipeline.evaluate_metrics``,
  default parameters, one worker: remesh, curvature, VE, overhang), s;
* ``toolpath``: contours, nozzle vectors and extrusion (``pipeline.plan_toolpath`` with
  ``orient="fixed"``, no collision check, ``contour_mesh="split"``), s;
* ``rss``: peak RSS, MB.

Every stage is also timed in CPU seconds (``setup_cpu`` ... ``toolpath_cpu``; their exponents
are printed too: on a shared machine they move less with the load than wall seconds).

``layers``, ``metrics`` and ``toolpath`` are measured with the first solver only (the geodesic
field's layers do not depend on it beyond round-off) and are reported as the "pipeline" rows.

Solvers: ``superlu`` (SciPy, today's), ``cholmod`` (cholespy), ``amg`` (pyamg SA + CG, relative
residual 1e-12); a solver whose package is missing is skipped. Then the growth exponent of each
stage between consecutive sizes (``log(t2/t1) / log(m2/m1)``) and over the whole range (least
squares), and a log-log plot ``out/bench_scale/scale.png``.

Run: ``.venv/bin/python bench/bench_scale.py [--tets 100000,300000,600000,1000000]
[--solvers ...] [--no-pipeline]`` (first run: TetGen for each size, ~1-3 min at 600k and ~10 min
at 1M on the 2-core machine; cached). The summary flags every stage whose growth exponent beyond
300k tets exceeds :data:`LINEAR_ENOUGH`. Every measurement
is appended to ``out/bench_scale/results.jsonl``; the summary uses the latest per (size, solver),
so sizes can be measured in separate runs (``--summary`` only summarises).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
CACHE = ROOT / "out" / "bench_scale"
SOLVER_STAGES = ("setup", "heat", "field", "floor")
PIPELINE_STAGES = ("layers", "metrics", "toolpath")
STAGES = SOLVER_STAGES + PIPELINE_STAGES
SOLVERS = ("superlu", "cholmod", "amg")
#: Issue 13's bound on the growth exponent of every stage beyond 300k tets.
LINEAR_ENOUGH = 1.2


def mesh_file(target: int) -> Path:
    """The cached tetrahedralisation at ``target`` tets, made on first use."""
    p = CACHE / f"kitten_{target}.npz"
    if not p.exists():
        from curvelab.io import load_model

        CACHE.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        m = load_model(SHARED / "kitten_nf20k.off", up="+y", scale=46.0792, target_tets=target)
        np.savez(p, V=m.V, T=m.T, up=m.up)
        print(f"  tetrahedralised {m.n_tets} tets in {time.perf_counter() - t:.1f} s", flush=True)
    return p


def _median_time(fn, repeats=3) -> tuple[float, float]:
    """Median wall and CPU seconds of ``fn()`` over ``repeats`` calls."""
    wall, cpu = [], []
    for _ in range(repeats):
        c, t = time.process_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(wall), statistics.median(cpu)


def run_one(path: str, solver: str, with_layers: bool = True) -> dict:
    """One (size, solver) measurement in this process (``with_layers``: the pipeline stages
    too)."""
    import resource

    from curvelab.field import FieldSolver
    from curvelab.pipeline import evaluate_metrics, layers_of, plan_toolpath
    from curvelab.tetmesh import TetMesh, find_base

    d = np.load(path)
    mesh = TetMesh(d["V"], d["T"], up=d["up"])
    base = find_base(mesh)
    out = {"n_tets": int(mesh.n_tets), "solver": solver}
    c, t = time.process_time(), time.perf_counter()
    s = FieldSolver(mesh, base, solver=solver)
    out["setup"], out["setup_cpu"] = time.perf_counter() - t, time.process_time() - c
    c, t = time.process_time(), time.perf_counter()
    s.heat_direction()
    out["heat"], out["heat_cpu"] = time.perf_counter() - t, time.process_time() - c
    w = np.random.default_rng(0).uniform(0.5, 2.0, mesh.n_tets)
    f = s.field(w)
    repeats = 1 if solver == "amg" else 3  # an AMG-CG solve is as long as a factorisation
    out["field"], out["field_cpu"] = _median_time(lambda: s.field(w), repeats)
    b = s.divergence(s.heat_direction() * w[:, None])[s.interior]
    floor = getattr(s._poisson_lu, "v_cycle", s.solve_floor)
    out["floor"], out["floor_cpu"] = _median_time(lambda: floor(b))
    geo = s.field()
    out["n_layers"] = 0
    for st in PIPELINE_STAGES:
        out[st] = out[st + "_cpu"] = float("nan")
    if with_layers:
        c, t = time.process_time(), time.perf_counter()
        layers = layers_of(mesh, geo, 0.5)
        out["layers"], out["layers_cpu"] = time.perf_counter() - t, time.process_time() - c
        out["n_layers"] = len(layers)
        c, t = time.process_time(), time.perf_counter()
        metrics = evaluate_metrics(mesh, geo, layers)
        out["metrics"], out["metrics_cpu"] = time.perf_counter() - t, time.process_time() - c
        out["metrics_parts"] = {k: round(v, 3) for k, v in metrics.timings.items()}
        out["VE"] = float(metrics.VE)
        c, t = time.process_time(), time.perf_counter()
        tp = plan_toolpath(mesh, layers, orient="fixed", collision=False, contour_mesh="split")
        out["toolpath"], out["toolpath_cpu"] = time.perf_counter() - t, time.process_time() - c
        out["toolpath_parts"] = {k: round(v, 3) for k, v in tp.timings.items()}
        out["n_points"] = int(len(tp.toolpath.points))
    out["phi_max"] = float(geo.phi.max())
    out["phi_w_sum"] = float(f.phi.sum())
    out["rss"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def stored_results(solvers=None) -> tuple[dict, list]:
    """The latest stored measurement per (solver, size), sorted by size, and the latest
    pipeline measurement (layers, metrics, toolpath; made with one solver per size) per size."""
    latest, pipeline = {}, {}
    path = CACHE / "results.jsonl"
    for line in path.read_text().splitlines() if path.exists() else []:
        r = json.loads(line)
        latest[(r["solver"], r["n_tets"])] = r
        if all(np.isfinite(r.get(st, float("nan"))) for st in PIPELINE_STAGES):
            pipeline[r["n_tets"]] = r
    solvers = [s for s in SOLVERS if any(k == s for k, _ in latest)] if solvers is None else solvers
    by_solver = {
        s: sorted([r for (k, _), r in latest.items() if k == s], key=lambda r: r["n_tets"])
        for s in solvers
    }
    return by_solver, sorted(pipeline.values(), key=lambda r: r["n_tets"])


def exponents(sizes, times):
    """Pairwise growth exponents and the least-squares slope over all sizes."""
    x, y = np.log(np.asarray(sizes, float)), np.log(np.maximum(np.asarray(times, float), 1e-6))
    pair = [(y[k + 1] - y[k]) / (x[k + 1] - x[k]) for k in range(len(x) - 1)]
    fit = float(np.polyfit(x, y, 1)[0]) if len(x) > 1 else float("nan")
    return pair, fit


def beyond(rows: list, stages, start: int = 300_000) -> dict:
    """Per stage, the least-squares growth exponent over the sizes from ~``start`` tets on."""
    rows = [r for r in rows if r["n_tets"] >= 0.9 * start]
    out = {}
    for st in stages:
        ok = [r for r in rows if np.isfinite(r.get(st, float("nan")))]
        if len(ok) >= 2:
            out[st] = exponents([r["n_tets"] for r in ok], [r[st] for r in ok])[1]
    return out


def plot(results: dict, pipeline: list, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(s, rows, SOLVER_STAGES) for s, rows in results.items() if rows]
    if len(pipeline) > 1:
        cpu = tuple(st + "_cpu" for st in PIPELINE_STAGES)  # steadier than wall when shared
        panels.append(("pipeline (amg field), CPU s", pipeline, cpu))
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4), squeeze=False)
    for ax, (title, rows, stages) in zip(axes[0], panels, strict=True):
        m = [r["n_tets"] for r in rows]
        for st in stages:
            if all(np.isfinite(r[st]) for r in rows):
                e = exponents(m, [r[st] for r in rows])[1]
                ax.loglog(m, [max(r[st], 1e-4) for r in rows], "o-", label=f"{st} (^{e:.2f})")
        ref = np.array(m, float)
        t0 = rows[0][stages[0]]
        ax.loglog(ref, t0 * ref / ref[0], "k:", label="tets^1")
        ax.loglog(ref, t0 * (ref / ref[0]) ** LINEAR_ENOUGH, "k--", lw=0.8, label="tets^1.2")
        ax.set_title(title)
        ax.set_xlabel("tets")
        ax.set_ylabel("seconds")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tets", default="100000,300000,600000,1000000")
    ap.add_argument("--solvers", default="superlu,cholmod,amg")
    ap.add_argument(
        "--no-pipeline", action="store_true", help="only the solvers (no layers, metrics, toolpath)"
    )
    ap.add_argument(
        "--summary", action="store_true", help="only summarise the stored results.jsonl"
    )
    ap.add_argument("--one", nargs=3, help=argparse.SUPPRESS)  # child: path solver layers
    a = ap.parse_args(argv)
    if a.one:
        path, solver, with_layers = a.one
        print("RESULT " + json.dumps(run_one(path, solver, with_layers == "1")), flush=True)
        return
    from curvelab.field import available_solvers

    have = available_solvers()
    solvers = [s for s in a.solvers.split(",") if s in have]
    targets = [int(x) for x in a.tets.split(",")]
    for target in [] if a.summary else targets:
        path = mesh_file(target)
        for k, solver in enumerate(solvers):  # interleaved per size; pipeline once per size
            pipe = "1" if k == 0 and not a.no_pipeline else "0"
            p = subprocess.run(
                [sys.executable, __file__, "--one", str(path), solver, pipe],
                capture_output=True,
                text=True,
            )
            if p.returncode != 0:
                print(f"  {solver} at {target}: failed\n{p.stderr[-1500:]}")
                continue
            r = json.loads(p.stdout.split("RESULT ", 1)[1])
            with open(CACHE / "results.jsonl", "a") as fh:  # kept across runs (--summary)
                fh.write(json.dumps(r) + "\n")
            print(
                f"{r['n_tets']:>8} tets {solver:>8}: "
                + ", ".join(f"{st} {r[st]:.3f} s" for st in STAGES if np.isfinite(r[st]))
                + f", rss {r['rss']:.0f} MB, {r['n_layers']} layers, phi max {r['phi_max']:.3f}",
                flush=True,
            )
    results, pipeline = stored_results(None)  # every solver stored, this run's and earlier ones

    print("\ngrowth exponents (consecutive sizes; least squares over all | from 300k on):")
    solver_cpu = tuple(st + "_cpu" for st in SOLVER_STAGES)
    tables = [(s, rows, SOLVER_STAGES + solver_cpu + ("rss",)) for s, rows in results.items()]
    cpu = tuple(st + "_cpu" for st in PIPELINE_STAGES)  # CPU s: steadier on a shared machine
    tables.append(("pipeline", pipeline, PIPELINE_STAGES + cpu + ("rss",)))
    worse = []
    for name, rows, stages in tables:
        if len(rows) < 2:
            continue
        m = [r["n_tets"] for r in rows]
        print(f"  {name}: sizes " + ", ".join(f"{k / 1e3:.0f}k" for k in m))
        late = beyond(rows, stages)
        for st in stages:
            if not all(np.isfinite(r.get(st, float("nan"))) for r in rows):
                continue
            pair, fit = exponents(m, [r[st] for r in rows])
            tail = f" | {late[st]:.2f}" if st in late else ""
            print(
                f"  {name:>8} {st:>12}: "
                + " ".join(f"{e:.2f}" for e in pair)
                + f" | {fit:.2f}{tail}"
            )
            if st not in ("rss", "floor", "floor_cpu") and late.get(st, 0.0) > LINEAR_ENOUGH:
                worse.append(f"{name} {st} ({late[st]:.2f})")
    print(
        f"  stages above tets^{LINEAR_ENOUGH} beyond 300k: "
        + (", ".join(worse) or "none")
        + " (floor: the bare solve, printed beside its solver)"
    )
    for r in pipeline:
        print(
            f"  pipeline at {r['n_tets']} tets: layers {r['layers']:.2f} s ({r['layers_cpu']:.2f} "
            f"CPU), metrics {r['metrics']:.2f} s ({r['metrics_cpu']:.2f}) {r['metrics_parts']}, "
            f"toolpath {r['toolpath']:.2f} s ({r['toolpath_cpu']:.2f}) {r['toolpath_parts']}, "
            f"{r['n_layers']} layers, {r['n_points']} points"
        )
    ref = results.get("superlu")
    for solver, rows in results.items():
        if ref and solver != "superlu":
            for r, q in zip(rows, ref, strict=False):
                print(
                    f"  {solver} / superlu at {r['n_tets']} tets: setup+heat "
                    f"{(r['setup'] + r['heat']) / (q['setup'] + q['heat']):.2f}, field "
                    f"{r['field'] / q['field']:.2f}, rss {r['rss'] / q['rss']:.2f}; "
                    f"phi max diff {abs(r['phi_max'] - q['phi_max']):.2e} mm"
                )
    CACHE.mkdir(parents=True, exist_ok=True)
    plot({s: r for s, r in results.items() if r}, pipeline, CACHE / "scale.png")
    print(f"plot: {CACHE / 'scale.png'}")


if __name__ == "__main__":
    main()
