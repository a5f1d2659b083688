"""Scale benchmark: the field solver (and the layers) from ~100k to 600k (1M) tets.

For each size, ``kitten_nf20k.off`` (x46.0792, +y) is tetrahedralised once (cached as NPZ under
``out/bench_scale/``, TetGen time not counted) and, in a fresh process per (size, solver) so
that the peak memory is that run's own, this prints:

* ``setup``: operators and the Poisson factorisation (``FieldSolver(...)``), s;
* ``heat``: the heat system's factorisation and solve (first ``heat_direction``), s;
* ``field``: one further field (divergence + Poisson solve + gradient), median of 3, s;
* ``floor``: the bare Poisson solve on the same right-hand side (the triangular solves of a
  factorisation; for AMG one V-cycle), median of 3, s;
* ``layers``: all layers at 0.5 mm (``pipeline.layers_of``; with the first solver only, they
  do not depend on it), s; ``rss``: peak RSS, MB.

Solvers: ``superlu`` (SciPy, today's), ``cholmod`` (cholespy), ``amg`` (pyamg SA + CG, relative
residual 1e-12); a solver whose package is missing is skipped. Then the growth exponent of each
stage between consecutive sizes (``log(t2/t1) / log(m2/m1)``) and over the whole range (least
squares), and a log-log plot ``out/bench_scale/scale.png``.

Run: ``.venv/bin/python bench/bench_scale.py [--tets 100000,300000,600000] [--solvers ...]``
(first run: TetGen for each size, ~1-3 min at 600k on the 2-core machine). Every measurement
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
STAGES = ("setup", "heat", "field", "floor", "layers")
SOLVERS = ("superlu", "cholmod", "amg")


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


def _median_time(fn, repeats=3):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def run_one(path: str, solver: str, with_layers: bool = True) -> dict:
    """One (size, solver) measurement in this process."""
    import resource

    from curvelab.field import FieldSolver
    from curvelab.pipeline import layers_of
    from curvelab.tetmesh import TetMesh, find_base

    d = np.load(path)
    mesh = TetMesh(d["V"], d["T"], up=d["up"])
    base = find_base(mesh)
    out = {"n_tets": int(mesh.n_tets), "solver": solver}
    t = time.perf_counter()
    s = FieldSolver(mesh, base, solver=solver)
    out["setup"] = time.perf_counter() - t
    t = time.perf_counter()
    s.heat_direction()
    out["heat"] = time.perf_counter() - t
    w = np.random.default_rng(0).uniform(0.5, 2.0, mesh.n_tets)
    f = s.field(w)
    repeats = 1 if solver == "amg" else 3  # an AMG-CG solve is as long as a factorisation
    out["field"] = _median_time(lambda: s.field(w), repeats)
    b = s.divergence(s.heat_direction() * w[:, None])[s.interior]
    floor = getattr(s._poisson_lu, "v_cycle", s.solve_floor)
    out["floor"] = _median_time(lambda: floor(b))
    geo = s.field()
    out["layers"], out["n_layers"] = float("nan"), 0
    if with_layers:
        t = time.perf_counter()
        out["n_layers"] = len(layers_of(mesh, geo, 0.5))
        out["layers"] = time.perf_counter() - t
    out["phi_max"] = float(geo.phi.max())
    out["phi_w_sum"] = float(f.phi.sum())
    out["rss"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def stored_results(solvers=None) -> dict:
    """The latest stored measurement per (solver, size), sorted by size; every solver's
    ``layers`` is the latest layer time at that size (measured with one solver per run)."""
    latest, layers = {}, {}
    path = CACHE / "results.jsonl"
    for line in path.read_text().splitlines() if path.exists() else []:
        r = json.loads(line)
        latest[(r["solver"], r["n_tets"])] = r
        if np.isfinite(r["layers"]):
            layers[r["n_tets"]] = r["layers"]
    for (_, n), r in latest.items():
        r["layers"] = layers.get(n, float("nan"))
    solvers = [s for s in SOLVERS if any(k == s for k, _ in latest)] if solvers is None else solvers
    return {
        s: sorted([r for (k, _), r in latest.items() if k == s], key=lambda r: r["n_tets"])
        for s in solvers
    }


def exponents(sizes, times):
    """Pairwise growth exponents and the least-squares slope over all sizes."""
    x, y = np.log(np.asarray(sizes, float)), np.log(np.maximum(np.asarray(times, float), 1e-6))
    pair = [(y[k + 1] - y[k]) / (x[k + 1] - x[k]) for k in range(len(x) - 1)]
    fit = float(np.polyfit(x, y, 1)[0]) if len(x) > 1 else float("nan")
    return pair, fit


def plot(results: dict, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5 * len(results), 4), squeeze=False)
    for ax, (solver, rows) in zip(axes[0], results.items(), strict=True):
        m = [r["n_tets"] for r in rows]
        for st in STAGES:
            if all(np.isfinite(r[st]) for r in rows):
                ax.loglog(m, [max(r[st], 1e-4) for r in rows], "o-", label=st)
        ref = np.array(m, float)
        ax.loglog(ref, rows[0]["setup"] * ref / ref[0], "k:", label="tets^1")
        ax.set_title(f"{solver}")
        ax.set_xlabel("tets")
        ax.set_ylabel("seconds")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tets", default="100000,300000,600000")
    ap.add_argument("--solvers", default="superlu,cholmod,amg")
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
        for k, solver in enumerate(solvers):  # interleaved per size; layers once per size
            p = subprocess.run(
                [sys.executable, __file__, "--one", str(path), solver, "1" if k == 0 else "0"],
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
                + ", ".join(f"{st} {r[st]:.3f} s" for st in STAGES)
                + f", rss {r['rss']:.0f} MB, {r['n_layers']} layers, phi max {r['phi_max']:.3f}",
                flush=True,
            )
    results = stored_results(None)  # every solver stored, this run's and earlier runs'

    print("\ngrowth exponents (consecutive sizes; least squares over all):")
    for solver, rows in results.items():
        if len(rows) < 2:
            continue
        m = [r["n_tets"] for r in rows]
        for st in STAGES + ("rss",):
            if not all(np.isfinite(r[st]) for r in rows):
                continue
            pair, fit = exponents(m, [r[st] for r in rows])
            print(f"  {solver:>8} {st:>6}: " + " ".join(f"{e:.2f}" for e in pair) + f" | {fit:.2f}")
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
    plot({s: r for s, r in results.items() if r}, CACHE / "scale.png")
    print(f"plot: {CACHE / 'scale.png'}")


if __name__ == "__main__":
    main()
