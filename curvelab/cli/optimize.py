"""``curvelab optimize`` (RBF field by NSGA-II, §3.1) and ``curvelab tables`` (Tables 1–2)."""

from __future__ import annotations

import csv
import io
import json
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from curvelab.cli.common import add_model_args, load_model_from_args
from curvelab.errors import InputError

__all__ = ["register", "parse_nb", "parse_weights"]


def register(sub) -> None:
    p = sub.add_parser(
        "optimize",
        help="optimise the RBF-weighted fabrication field (NSGA-II over VE and V_U)",
        description="Multi-objective GA over RBF centres and values (paper §3.1). The loop uses "
        "a fast estimate; the reported numbers come from the full metric.",
    )
    add_model_args(p)
    p.add_argument("--nb", default="8", help="number of RBF centres N_B: K or LO-HI (default 8)")
    p.add_argument("--pop", type=int, default=40, help="population size (default 40)")
    p.add_argument("--gens", type=int, default=25, help="generations (default 25)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--layer-height", type=float, default=0.5, help="dF, mm (default 0.5)")
    p.add_argument("--h-min", type=float, default=0.1, help="min layer thickness, mm")
    p.add_argument("--h-max", type=float, default=0.9, help="max layer thickness, mm")
    p.add_argument(
        "--eps", type=float, default=10.0, help="multiquadric shape parameter (diagonal units)"
    )
    p.add_argument(
        "--weights", default=None, help="W1,W2: one objective W1*VE + W2*V_U (normalised)"
    )
    p.add_argument("--base-tol", type=float, default=0.5)
    p.add_argument("--workers", type=int, default=1, help="local worker processes")
    p.add_argument("--dask", default=None, metavar="ADDRESS", help="Dask scheduler address")
    p.add_argument(
        "--rerank",
        type=int,
        default=3,
        help="re-score this many Pareto designs with the full metric and keep the best (0: off)",
    )
    p.add_argument("--resume", action="store_true", help="continue from the run's checkpoint")
    p.add_argument("--out", required=True, help="output folder (written atomically)")
    p.set_defaults(func=cmd_optimize)

    p = sub.add_parser("tables", help="rerun the paper's Tables 1 and 2 on the shared models")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--quick", dest="quick", action="store_true", default=True)
    g.add_argument("--full", dest="quick", action="store_false")
    p.add_argument("--models", default="kitten,genus2,genus3", help="comma-separated names")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--out", default=None, help="folder for tables.md, tables.csv, tables.json")
    p.set_defaults(func=cmd_tables)


def parse_nb(text: str) -> tuple[int, int]:
    """``"8"`` -> (8, 8); ``"4-6"`` -> (4, 6)."""
    try:
        parts = [int(t) for t in str(text).split("-")]
    except ValueError:
        raise InputError(f"--nb: expected K or LO-HI (integers), got {text!r}") from None
    if len(parts) == 1:
        return parts[0], parts[0]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise InputError(f"--nb: expected K or LO-HI (integers), got {text!r}")


def parse_weights(text: str | None):
    if text is None:
        return None
    try:
        w = tuple(float(t) for t in text.split(","))
    except ValueError:
        raise InputError(f"--weights: expected W1,W2, got {text!r}") from None
    if len(w) != 2:
        raise InputError(f"--weights: expected two numbers W1,W2, got {text!r}")
    return w


@dataclass(frozen=True)
class _RunParams:
    method: str
    layer_height: float
    base_tol: float
    t_factor: float


def _csv(rows: list[dict], cols: list[str] | None = None) -> str:
    buf = io.StringIO()
    if not rows:
        return ""
    cols = cols or list(rows[0])
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue()


def cmd_optimize(args) -> int:
    from curvelab.io import atomic_dir, atomic_write
    from curvelab.metrics import MetricParams
    from curvelab.optimize import (
        EstimateParams,
        Evaluator,
        OptimizeParams,
        choose_by_full_metric,
        full_metrics,
        optimize,
        pareto_front_data,
    )
    from curvelab.pipeline import SliceResult
    from curvelab.rbf import RBFParams

    from .slice import write_run

    t0 = time.perf_counter()
    out = Path(args.out)
    if out.name in ("", ".", ".."):
        raise InputError(f"--out: give a folder name, got {args.out!r}")
    if args.rerank < 0:
        raise InputError(f"--rerank: expected an integer >= 0, got {args.rerank}")
    mp = MetricParams(h_min=args.h_min, h_max=args.h_max, base_tol=args.base_tol)
    params = OptimizeParams(
        rbf=RBFParams(
            layer_height=args.layer_height, h_min=args.h_min, h_max=args.h_max, eps=args.eps
        ),
        nb=parse_nb(args.nb),
        pop_size=args.pop,
        n_gen=args.gens,
        seed=args.seed,
        weights=parse_weights(args.weights),
        base_tol=args.base_tol,
        estimate=EstimateParams.from_metric_params(mp),
    )
    ckpt = out.parent / f".{out.name}.checkpoint.pkl"
    if args.resume and not ckpt.is_file():
        done = out / "checkpoint.pkl"
        if not done.is_file():
            raise InputError(f"--resume: no checkpoint at {str(ckpt)!r} or {str(done)!r}")
        shutil.copyfile(done, ckpt)
    elif not args.resume and ckpt.exists():
        ckpt.unlink()
    out.parent.mkdir(parents=True, exist_ok=True)
    mesh = load_model_from_args(args)
    ev = Evaluator(mesh, params, metric_params=mp)
    result = optimize(
        ev,
        workers=args.workers,
        dask=args.dask,
        checkpoint=ckpt,
        resume=args.resume,
        progress=None,
    )
    t_opt = time.perf_counter() - t0
    best = result.best
    full = {}
    if args.rerank > 0:
        ch = choose_by_full_metric(ev, result, args.rerank, workers=args.workers)
        best, full, base_full = ch.index, ch.scores, ch.baseline
        fld, layers, lm = ch.field, ch.layers, ch.metrics
    else:
        base_full = full_metrics(ev, ev.geodesic, workers=args.workers)[0]
        fld = ev.field_of(result.X[best])
        _, lm, layers = full_metrics(ev, fld, workers=args.workers)
    design = result.designs[best]
    totals = lm.totals()
    est = result.scores[best]
    base_est = result.baseline
    front = pareto_front_data(result)
    pareto_rows = []
    for i, (d, s) in enumerate(zip(result.designs, result.scores, strict=True)):
        f = full.get(i)
        pareto_rows.append(
            {
                "index": i,
                "N_B": d.n_centres,
                "VE_est": s.VE,
                "VU_est": s.VU,
                "VO": s.VO,
                "SE_est": s.SE,
                "thickness_violation": s.thickness_violation,
                "feasible": bool(result.feasible[i]),
                "chosen": i == best,
                "VE_full": f.VE if f else "",
                "VU_full": f.VU if f else "",
                "VO_full": f.VO if f else "",
            }
        )
    evals = [
        {"VE_est": s.VE, "VU_est": s.VU, "VO": s.VO, "SE_est": s.SE,
         "thickness_violation": s.thickness_violation}
        for _, s in result.all_scores
    ]  # fmt: skip
    summary_extra = {
        "optimize": {
            "params": _params_dict(params),
            "n_evals": result.n_evals,
            "generations": len(result.history),
            "seconds_optimize": round(t_opt, 2),
            "workers": args.workers,
            "dask": args.dask,
            "resumed": bool(args.resume),
            "chosen_index": int(best),
            "chosen_by": "full metric" if args.rerank > 0 else "in-loop estimate",
            "N_B": design.n_centres,
        },
        "metrics_full": {"rbf": totals, "geodesic": base_full.as_dict()},
        "metrics_estimate": {"rbf": est.as_dict(), "geodesic": base_est.as_dict()},
        "beats_geodesic": {
            "VE": totals["VE_mm3"] < base_full.VE,
            "V_U": totals["V_U"] < base_full.VU,
            "V_O_no_worse": totals["V_O"] <= base_full.VO,
        },
    }
    run = SliceResult(
        mesh=mesh,
        field=fld,
        layers=layers,
        params=_RunParams("rbf", args.layer_height, args.base_tol, params.t_factor),
        timings={"optimize_s": t_opt},
    )
    with atomic_dir(out) as tmp:
        write_run(tmp, run, model_path=args.model, extra=summary_extra)
        design_doc = {
            **design.to_dict(),
            "N_B": design.n_centres,
            "model": {"source": mesh.source, "up": mesh.up.tolist(), "scale": mesh.scale},
            "rbf_params": asdict(params.rbf),
            "weight_range": [params.rbf.r_min, params.rbf.r_max],
        }
        atomic_write(tmp / "design.json", json.dumps(design_doc, indent=2))
        atomic_write(tmp / "metrics.csv", _csv(lm.to_rows()))
        atomic_write(tmp / "pareto.csv", _csv(pareto_rows))
        atomic_write(tmp / "evaluations.csv", _csv(evals))
        atomic_write(tmp / "history.csv", _csv(result.history))
        atomic_write(
            tmp / "pareto.json",
            json.dumps({k: _jsonable(v) for k, v in front.items()}, indent=1),
        )
        if ckpt.is_file():
            shutil.copyfile(ckpt, tmp / "checkpoint.pkl")
    if ckpt.is_file():
        ckpt.unlink()
    b = base_full
    print(
        f"{mesh.source}: {result.n_evals} evaluations in {t_opt:.1f} s, N_B {design.n_centres}, "
        f"{len(layers)} layers -> {out}"
    )
    print(f"  geodesic  V_O {int(b.VO):6d}  V_U {int(b.VU):7d}  VE {b.VE:10.1f} mm^3")
    print(
        f"  rbf       V_O {totals['V_O']:6d}  V_U {totals['V_U']:7d}  "
        f"VE {totals['VE_mm3']:10.1f} mm^3"
    )
    return 0


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _params_dict(params) -> dict:
    d = asdict(params)
    d["nb"] = list(params.nb)
    return d


def cmd_tables(args) -> int:
    from curvelab.io import atomic_dir, atomic_write
    from curvelab.tables import run_tables, to_csv, to_markdown

    names = [n.strip() for n in args.models.split(",") if n.strip()]
    result = run_tables(names, quick=args.quick, workers=args.workers)
    md = to_markdown(result)
    if args.out:
        with atomic_dir(args.out) as tmp:
            atomic_write(tmp / "tables.md", md)
            atomic_write(tmp / "tables.csv", to_csv(result))
            atomic_write(tmp / "tables.json", json.dumps(result, indent=1, default=_jsonable))
    print(md, end="")
    return 0
