"""Benchmarks of the RBF optimisation stage (curvelab.optimize).

    python bench/bench_optimize.py eval      # per-evaluation time at ~100k tets
    python bench/bench_optimize.py run       # a small full run, 1 vs 2 workers side by side
    python bench/bench_optimize.py parallel  # the whole 1000-evaluation kitten GA (40 x 25), each
                                             # run a fresh process, 1 and 2 workers alternated
                                             # (A B A B, --reps rounds): medians, ratio, CPU split
                                             # and the Amdahl prediction for an idle machine
    python bench/bench_optimize.py rank      # estimate vs full metric: Spearman over designs
    python bench/bench_optimize.py resume    # checkpoint size and write time, replay on resume
    python bench/bench_optimize.py kitten    # the whole kitten optimisation (GA, slicing screen,
                                             # full-metric re-rank, full-metric stage), time
                                             # split against 15 min

Each mode prints one JSON object per measurement on stdout (and nothing else), so results can be
pasted into notes. Models are read from ../shared/data (never copied into the repository).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"


def _emit(d: dict) -> None:
    print(json.dumps(d), flush=True)


def _kitten_100k():
    from curvelab.io import load_model

    return load_model(SHARED / "kitten_nf20k.off", up="+y", scale=46, target_tets=100000)


def bench_eval(n: int = 20) -> None:
    """Evaluator build time and per-evaluation time (median of n random designs), one core."""
    from curvelab.design import Evaluator, OptimizeParams

    t = time.perf_counter()
    mesh = _kitten_100k()
    t_load = time.perf_counter() - t
    t = time.perf_counter()
    ev = Evaluator(mesh, OptimizeParams())
    t_build = time.perf_counter() - t
    rng = np.random.default_rng(0)
    X = rng.uniform(ev.xl, ev.xu, size=(n, ev.n_var))
    times, cpu, parts = [], [], {"weight": [], "poisson": [], "estimate": []}
    for x in X:
        t0, c0 = time.perf_counter(), time.process_time()
        ev.evaluate(x)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        t0 = time.perf_counter()
        R = ev.weight(x)
        t1 = time.perf_counter()
        fld = ev.solver.field(R)
        t2 = time.perf_counter()
        ev.score(fld)
        t3 = time.perf_counter()
        parts["weight"].append(t1 - t0)
        parts["poisson"].append(t2 - t1)
        parts["estimate"].append(t3 - t2)
    _emit(
        {
            "bench": "eval",
            "model": "kitten_nf20k.off x46 (+y)",
            "tets": mesh.n_tets,
            "vertices": mesh.n_vertices,
            "load_s": round(t_load, 3),
            "evaluator_build_s": round(t_build, 3),
            "eval_median_s": round(float(np.median(times)), 4),
            "eval_max_s": round(float(np.max(times)), 4),
            "eval_cpu_median_s": round(float(np.median(cpu)), 4),
            "load_average_1min": round(os.getloadavg()[0], 2),
            **{f"{k}_median_s": round(float(np.median(v)), 4) for k, v in parts.items()},
            "n": n,
            "cpus": os.cpu_count(),
        }
    )


def bench_run(pop: int = 40, gens: int = 6) -> None:
    """A small full run on kitten_tet.mesh: 1 worker and 2 workers, same seed, side by side."""
    from curvelab.design import Evaluator, OptimizeParams
    from curvelab.io import load_model
    from curvelab.optimize import optimize

    mesh = load_model(SHARED / "kitten_tet.mesh", up="+y")
    params = OptimizeParams(nb=(8, 8), pop_size=pop, n_gen=gens, seed=0)
    t = time.perf_counter()
    ev = Evaluator(mesh, params)
    t_build = time.perf_counter() - t
    res = {}
    for workers in (1, 2):
        t = time.perf_counter()
        r = optimize(ev, workers=workers, progress=False)
        res[workers] = (time.perf_counter() - t, r)
    t1, r1 = res[1]
    t2, r2 = res[2]

    def steady(r):  # seconds per generation after the first (no start-up)
        h = r.history
        return (h[-1]["s"] - h[0]["s"]) / (len(h) - 1)

    g1, g2 = steady(r1), steady(r2)
    _emit(
        {
            "bench": "run",
            "model": "kitten_tet.mesh (+y)",
            "tets": mesh.n_tets,
            "pop": pop,
            "gens": gens,
            "evals": r1.n_evals,
            "evaluator_build_s": round(t_build, 2),
            "run_1_worker_s": round(t1, 2),
            "run_2_workers_s": round(t2, 2),
            "speedup_2_workers": round(t1 / t2, 2),
            "gen_1_worker_s": round(g1, 2),
            "gen_2_workers_s": round(g2, 2),
            "speedup_2_workers_steady": round(g1 / g2, 2),
            "load_average_1min": round(os.getloadavg()[0], 2),
            "same_pareto_set": bool(np.array_equal(r1.X, r2.X)),
            "note": "run_*: whole call incl. spawning workers and building their evaluators; "
            "gen_*: per generation after the first",
        }
    )


def _ga_once(workers: int, pop: int, gens: int, start: str) -> dict:
    """One whole GA run as ``curvelab optimize`` starts it (load, evaluator, pool, 40 x 25
    evaluations with a checkpoint per generation, Pareto set), in this process: wall and CPU
    per part. Works on older trees too (the parts it cannot find are left out)."""
    import resource
    import tempfile

    import curvelab.optimize as O
    from curvelab.design import Evaluator, OptimizeParams
    from curvelab.io import load_model

    clock = {}

    def timed(name, fn):
        def run(*a, **k):
            t, c = time.perf_counter(), time.process_time()
            try:
                return fn(*a, **k)
            finally:
                w, u = clock.get(name, (0.0, 0.0))
                clock[name] = (w + time.perf_counter() - t, u + time.process_time() - c)
        return run

    def wait_timed(fn):  # _submit: time the submit and, separately, the wait in finish()
        def run(*a, **k):
            return timed("wait", timed("submit", fn)(*a, **k))
        return run

    if hasattr(O, "_submit"):
        O._submit = wait_timed(O._submit)
    else:  # older trees: dispatch and wait in one call
        O._evaluate = timed("wait", O._evaluate)
    for name in ("save_checkpoint", "_tell", "_result", "_history_row"):
        setattr(O, name, timed(name, getattr(O, name)))
    t0, c0 = time.perf_counter(), time.process_time()
    mesh = load_model(SHARED / "kitten_tet.mesh", up="+y")
    t_load = time.perf_counter() - t0
    params = OptimizeParams(nb=(8, 8), pop_size=pop, n_gen=gens, seed=0)
    t = time.perf_counter()
    ev = Evaluator(mesh, params)
    t_build = time.perf_counter() - t
    kw = {} if start == "auto" else {"executor": O._LazyExecutor(ev, workers=workers, start=start)}
    with tempfile.TemporaryDirectory() as tmp:
        t, c = time.perf_counter(), time.process_time()
        r = O.optimize(ev, workers=workers, checkpoint=Path(tmp) / "c.npz", progress=False, **kw)
        t_ga, c_ga = time.perf_counter() - t, time.process_time() - c
        if kw:
            kw["executor"].close()
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    key = hashlib.sha1(np.ascontiguousarray(r.X).tobytes() + np.ascontiguousarray(r.F).tobytes())
    return {"workers": workers, "start": start, "evals": r.n_evals, "t_load": t_load,
            "t_build": t_build, "t_ga": t_ga, "t_total": time.perf_counter() - t0,
            "cpu_parent_ga": c_ga, "cpu_parent_total": time.process_time() - c0,
            "cpu_workers": ch.ru_utime + ch.ru_stime, "pareto": key.hexdigest()[:12],
            **{f"t_{k}": v[0] for k, v in clock.items()},
            **{f"cpu_{k}": v[1] for k, v in clock.items()}}  # fmt: skip


def bench_parallel(reps: int = 3, pop: int = 40, gens: int = 25, tree: str | None = None,
                   start: str = "auto") -> None:  # fmt: skip
    """1 vs 2 workers on the whole kitten GA, A B A B, each run a fresh process (``tree``: run
    another checkout's curvelab, e.g. a ``git worktree`` of an older commit). Prints one row
    per run, then the medians, the wall ratio (it depends on the load) and the prediction from
    CPU accounting for an idle 2-core machine: ``work`` = the 1-worker GA's CPU; in the
    2-worker runs ``serial`` = the parent's CPU (it evaluates nothing: GA, dispatch,
    checkpoints, results) and ``extra`` = the workers' CPU beyond ``work`` (start-up,
    evaluator builds; CPU seconds under load scatter by several per cent, so it is clipped at
    0): ``work / (serial + (work + extra) / 2)``, serial fraction ``serial / work``. Idle time
    at generation ends (the workers' last tasks) is not CPU and not in the prediction."""
    import subprocess

    env = dict(os.environ)
    if tree:
        env["PYTHONPATH"] = str(Path(tree).resolve())
    runs = {1: [], 2: []}
    for rep in range(reps):
        for w in (1, 2):
            load = os.getloadavg()[0]
            out = subprocess.run(
                [sys.executable, str(Path(__file__).resolve()), "_ga_once", "--workers", str(w),
                 "--pop", str(pop), "--gens", str(gens), "--start", start],
                env=env, capture_output=True, text=True, check=True, cwd=ROOT,
            ).stdout  # fmt: skip
            row = json.loads(out.strip().splitlines()[-1])
            row.update(rep=rep, load_before=round(load, 2), load_after=round(os.getloadavg()[0], 2))
            runs[w].append(row)
            _emit({"bench": "parallel_run", **{k: round(v, 3) if isinstance(v, float) else v
                                                for k, v in row.items()}})  # fmt: skip

    def med(w, k):
        vals = [r[k] for r in runs[w] if k in r]
        return float(np.median(vals)) if vals else float("nan")

    work = med(1, "cpu_parent_ga")
    serial, kids = med(2, "cpu_parent_ga"), med(2, "cpu_workers")
    ratio = [a["t_ga"] / b["t_ga"] for a, b in zip(runs[1], runs[2], strict=True)]
    ratio_total = [a["t_total"] / b["t_total"] for a, b in zip(runs[1], runs[2], strict=True)]
    _emit({"bench": "parallel", "model": "kitten_tet.mesh (+y)", "pop": pop, "gens": gens,
           "reps": reps, "tree": tree or str(ROOT), "start": start,
           "ga_1_worker_s": round(med(1, "t_ga"), 2), "ga_2_workers_s": round(med(2, "t_ga"), 2),
           "speedup_ga_median": round(float(np.median(ratio)), 3),
           "speedup_ga_pairs": [round(x, 3) for x in ratio],
           "speedup_whole_process_median": round(float(np.median(ratio_total)), 3),
           "cpu_1_worker_ga_s": round(work, 2),
           "cpu_2_workers_parent_s": round(med(2, "cpu_parent_ga"), 2),
           "cpu_2_workers_children_s": round(kids, 2),
           "serial_fraction": round(serial / work, 4),
           "cpu_2_workers_extra_s": round(max(kids - work, 0.0), 2),
           "predicted_speedup_2_idle": round(work / (serial + (work + max(kids - work, 0)) / 2),
                                             3),
           "same_pareto_set": len({r["pareto"] for v in runs.values() for r in v}) == 1,
           "load_1min": [r["load_before"] for v in runs.values() for r in v],
           "cpus": os.cpu_count(), "sched_autogroup": _autogroup()})  # fmt: skip


def _autogroup() -> str | None:
    """Linux's per-session CPU share ("1": on). With it on, the processes of one session share
    one slice of a busy machine, so a second worker cannot raise the run's share: the wall
    ratio only shows on a machine the other sessions leave idle."""
    try:
        return Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip()
    except OSError:
        return None


def bench_resume(pop: int = 20, gens: int = 8) -> None:
    """Checkpoint cost (size, save, load) and a resume that replays every generation from the
    archive (no evaluation) against the uninterrupted run, on kitten_tet.mesh."""
    import tempfile

    from curvelab.checkpoint import load_checkpoint, save_checkpoint
    from curvelab.design import Evaluator, OptimizeParams
    from curvelab.io import load_model
    from curvelab.optimize import optimize

    mesh = load_model(SHARED / "kitten_tet.mesh", up="+y")
    ev = Evaluator(mesh, OptimizeParams(nb=(8, 8), pop_size=pop, n_gen=gens, seed=0))
    with tempfile.TemporaryDirectory() as tmp:
        ck = Path(tmp) / "c.npz"
        t = time.perf_counter()
        full = optimize(ev, checkpoint=ck, progress=False)
        t_run = time.perf_counter() - t
        t = time.perf_counter()
        state = load_checkpoint(ck)
        t_load = time.perf_counter() - t
        t = time.perf_counter()
        save_checkpoint(Path(tmp) / "d.npz", state)
        t_save = time.perf_counter() - t
        t = time.perf_counter()
        again = optimize(ev, checkpoint=Path(tmp) / "e.npz", resume=ck, progress=False)
        t_replay = time.perf_counter() - t
        size = ck.stat().st_size
    _emit(
        {
            "bench": "resume",
            "model": "kitten_tet.mesh (+y)",
            "tets": mesh.n_tets,
            "pop": pop,
            "gens": gens,
            "evals": full.n_evals,
            "run_s": round(t_run, 2),
            "checkpoint_bytes": size,
            "checkpoint_save_s": round(t_save, 4),
            "checkpoint_load_s": round(t_load, 4),
            "replay_all_gens_s": round(t_replay, 3),
            "same_pareto_set": bool(np.array_equal(full.X, again.X))
            and bool(np.array_equal(full.F, again.F)),
        }
    )


def rank_study(model: str, n: int = 20, seed: int = 0, out: str | None = None) -> dict:
    """Spearman rank correlation between the in-loop estimate and the full metric.

    ``n`` random designs (N_B = 8, centres uniform in the part, log values uniform in
    ``[-s, s]`` with ``s`` cycling through 0.15, 0.3, 0.6: the GA's first population uses 0.3)
    plus the geodesic field, all at the geodesic layer budget (the optimiser's default).
    """
    from scipy.stats import spearmanr

    from curvelab.design import Evaluator, OptimizeParams, full_scores
    from curvelab.estimate import EstimateParams
    from curvelab.metrics import MetricParams
    from curvelab.tables import MODELS, load_table_model

    spec = MODELS[model]
    mesh = load_table_model(spec, quick=False)
    mp = MetricParams()
    params = OptimizeParams(estimate=EstimateParams.from_metric_params(mp))
    ev = Evaluator(mesh, params, metric_params=mp)
    rng = np.random.default_rng(seed)
    X = [ev.geodesic_x(rng)]
    for i in range(n):
        x = rng.uniform(ev.xl, ev.xu)
        spread = (0.15, 0.3, 0.6)[i % 3]
        x[ev.value_genes] = rng.uniform(-spread, spread, size=len(ev.value_genes))
        X.append(x)
    rows = []
    for i, x in enumerate(X):
        fld = ev.field_of(x)
        t = time.perf_counter()
        est = ev.score(fld)
        t_est = time.perf_counter() - t
        t = time.perf_counter()
        full = full_scores(ev, fld)
        t_full = time.perf_counter() - t
        rows.append({"i": i, "est": est.as_dict(), "full": full.as_dict(),
                     "t_est": t_est, "t_full": t_full})  # fmt: skip
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    out_d = {"bench": "rank", "model": model, "tets": mesh.n_tets, "n": len(rows)}
    for k in ("VE", "VU", "VO", "SE", "sum"):
        if k == "sum":  # the normalised objective sum the final choice ranks by
            a = [r["est"]["VE"] / rows[0]["est"]["VE"] + r["est"]["VU"] / rows[0]["est"]["VU"]
                 for r in rows]  # fmt: skip
            b = [r["full"]["VE"] / rows[0]["full"]["VE"] + r["full"]["VU"] / rows[0]["full"]["VU"]
                 for r in rows]  # fmt: skip
        else:
            a = [r["est"][k] for r in rows]
            b = [r["full"][k] for r in rows]
        rho = spearmanr(a, b).statistic
        out_d[f"spearman_{k}"] = None if not np.isfinite(rho) else round(float(rho), 3)
    out_d["t_est_median_s"] = float(np.median([r["t_est"] for r in rows]))
    out_d["t_full_median_s"] = float(np.median([r["t_full"] for r in rows]))
    out_d["rows"] = rows
    if out:
        Path(out).write_text(json.dumps(out_d, indent=1))
    return out_d


def bench_kitten(workers: int = 2, rerank: int = 24, pop: int = 40, gens: int = 25,
                 full_evals: int = 100, layer_budget: str | None = None,
                 model: str = "kitten_tet.mesh") -> None:  # fmt: skip
    """A whole optimisation as ``curvelab optimize`` runs it (seed 0, N_B 8): GA, slicing
    screen and re-rank, the full-metric stage; their times against the 15-minute target, the
    chosen design's full metric against the geodesic field's, and what the stage changed
    against the re-rank alone. Prints the load beside it (others share the machine)."""
    from curvelab.design import OptimizeParams
    from curvelab.estimate import EstimateParams
    from curvelab.metrics import MetricParams
    from curvelab.optimize import optimize_model
    from curvelab.pipeline import load_model

    load0 = os.getloadavg()
    mesh = load_model(SHARED / model, up="+y")
    mp = MetricParams()
    params = OptimizeParams(pop_size=pop, n_gen=gens, layer_budget=layer_budget,
                            estimate=EstimateParams.from_metric_params(mp))  # fmt: skip
    t0 = time.perf_counter()
    run = optimize_model(mesh, params, metric_params=mp, rerank=rerank, refine=full_evals,
                         workers=workers, progress=False)  # fmt: skip
    total = time.perf_counter() - t0
    ch, b = run.choice, run.baseline_full
    r = ch.rerank.scores if ch.rerank is not None else ch.scores

    def ratios(f):
        return {"VE": round(f.VE / b.VE, 4), "VU": round(f.VU / max(b.VU, 1), 4),
                "VO": [f.VO, b.VO], "thickness_violations": [f.n_thickness_violations,
                                                          b.n_thickness_violations],
                "layers": [f.n_layers, b.n_layers]}  # fmt: skip

    _emit({"bench": "kitten", "model": model, "tets": mesh.n_tets, "workers": workers,
           "pop": pop, "gens": gens, "layer_budget": layer_budget, "rerank": rerank,
           "full_evals": ch.n_full, "screened": ch.screened,
           "t_ga_s": round(run.seconds_optimize, 1),
           "t_rerank_s": round(ch.rerank.seconds, 1) if ch.rerank is not None else None,
           "t_full_stage_s": round(run.seconds_refine, 1), "t_total_s": round(total, 1),
           "target_s": 900, "within_target": total <= 900, "fallback": ch.fallback,
           "chosen": ratios(ch.scores), "rerank_alone": ratios(r), "moved": run.moved,
           "load_before": load0, "load_after": os.getloadavg()})  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "mode", nargs="?", default="eval",
        choices=["eval", "run", "rank", "resume", "kitten", "parallel", "_ga_once"],
    )  # fmt: skip
    ap.add_argument("--model", default="kitten", help="rank: kitten, genus2 or genus3")
    ap.add_argument("-n", type=int, default=20)
    ap.add_argument("--out", default=None, help="rank: write all rows as JSON here")
    ap.add_argument("--full-evals", type=int, default=100, help="kitten: full-metric budget")
    ap.add_argument("--layer-budget", default=None, help="kitten: geodesic, geodesic+10 or free")
    ap.add_argument("--reps", type=int, default=3, help="parallel: A B rounds")
    ap.add_argument("--workers", type=int, default=2, help="_ga_once: workers of the one run")
    ap.add_argument("--pop", type=int, default=40)
    ap.add_argument("--gens", type=int, default=25)
    ap.add_argument("--tree", default=None, help="parallel: another checkout's curvelab to time")
    ap.add_argument("--start", default="auto", help="parallel: auto, fork or spawn workers")
    args = ap.parse_args(argv)
    if args.mode == "eval":
        bench_eval(args.n)
    elif args.mode == "run":
        bench_run()
    elif args.mode == "resume":
        bench_resume()
    elif args.mode == "parallel":
        bench_parallel(args.reps, args.pop, args.gens, args.tree, args.start)
    elif args.mode == "_ga_once":
        _emit(_ga_once(args.workers, args.pop, args.gens, args.start))
    elif args.mode == "kitten":
        budget = None if args.layer_budget in (None, "free") else args.layer_budget
        bench_kitten(full_evals=args.full_evals, layer_budget=budget)
    else:
        d = rank_study(args.model, args.n, out=args.out)
        d.pop("rows")
        _emit(d)
    return 0


if __name__ == "__main__":
    sys.exit(main())
