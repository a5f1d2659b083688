"""``curvelab optimize`` (RBF field by NSGA-II, §3.1) and ``curvelab tables`` (Tables 1–2)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from curvelab.cli.common import add_model_args, load_model_from_args
from curvelab.errors import InputError

__all__ = [
    "register",
    "parse_nb",
    "parse_weights",
    "parse_eps_range",
    "params_from_args",
    "checkpoint_paths",
]

CHECKPOINT = "checkpoint.npz"  # in a finished optimize folder; ``.NAME.checkpoint.npz`` beside it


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
        "--kernel",
        default="multiquadric",
        choices=("multiquadric", "wendland"),
        help="RBF kernel: the paper's multiquadric (global) or Wendland C2 (support D/eps)",
    )
    p.add_argument(
        "--eps-range",
        default=None,
        metavar="LO-HI",
        help="a width per centre, searched in [LO, HI] (diagonal units); default: --eps for all",
    )
    p.add_argument(
        "--weights", default=None, help="W1,W2: one objective W1*VE + W2*V_U (normalised)"
    )
    p.add_argument("--base-tol", type=float, default=0.5)
    p.add_argument(
        "--layer-budget",
        default="geodesic",
        choices=("geodesic", "geodesic+10", "free"),
        help="layer count: equal to the geodesic field's (default), at most 10 %% more, or free",
    )
    p.add_argument(
        "--vo-tol",
        type=float,
        default=0.1,
        help="V_O allowed above the geodesic count, as a fraction of it (at least 5 vertices)",
    )
    p.add_argument("--workers", type=int, default=1, help="local worker processes")
    p.add_argument("--dask", default=None, metavar="ADDRESS", help="Dask scheduler address")
    p.add_argument(
        "--rerank",
        type=int,
        default=24,
        help="re-score this many designs with the full metric and choose among them (default "
        "24; in parallel with --workers); the geodesic field when none is at least as good",
    )
    p.add_argument(
        "--full-evals",
        type=int,
        default=100,
        help="designs scored by the full metric in all (default 100): the re-rank's, then a "
        "(mu+lambda) search on the full metric seeded with them; 0: the re-rank alone",
    )
    p.add_argument("--resume", action="store_true", help="continue from the run's checkpoint")
    p.add_argument("--out", required=True, help="output folder (written atomically)")
    p.add_argument(
        "--overwrite", action="store_true", help="replace --out even if curvelab did not write it"
    )
    p.set_defaults(func=cmd_optimize)

    p = sub.add_parser("tables", help="rerun the paper's Tables 1 and 2 on the shared models")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--quick",
        dest="quick",
        action="store_true",
        default=True,
        help="coarse models and a small GA budget, minutes; checks the orderings (default)",
    )
    g.add_argument(
        "--full",
        dest="quick",
        action="store_false",
        help="the shared models at full resolution and the real GA budget (the tables' numbers)",
    )
    p.add_argument("--models", default="kitten,genus2,genus3", help="comma-separated names")
    p.add_argument("--workers", type=int, default=1, help="processes for the GA (default 1)")
    p.add_argument("--pop", type=int, default=None, help="GA population (default: the mode's)")
    p.add_argument("--gens", type=int, default=None, help="GA generations (default: the mode's)")
    p.add_argument(
        "--rerank", type=int, default=None, help="designs re-scored by the full metric per range"
    )
    p.add_argument(
        "--data",
        default=None,
        metavar="DIR",
        help="folder holding the table models (default: $CURVELAB_DATA)",
    )
    p.add_argument("--out", default=None, help="folder for tables.md, tables.csv, tables.json")
    p.add_argument(
        "--overwrite", action="store_true", help="replace --out even if curvelab did not write it"
    )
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


def parse_eps_range(text: str | None):
    """``"2-20"`` -> (2.0, 20.0); None stays None."""
    if text is None:
        return None
    try:
        lo, hi = (float(t) for t in str(text).split("-"))
    except ValueError:
        raise InputError(f"--eps-range: expected LO-HI (numbers), got {text!r}") from None
    return lo, hi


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


def params_from_args(args):
    """``(OptimizeParams, MetricParams)`` from the ``optimize`` options."""
    from curvelab.design import OptimizeParams
    from curvelab.estimate import EstimateParams
    from curvelab.metrics import MetricParams
    from curvelab.rbf import RBFParams

    mp = MetricParams(h_min=args.h_min, h_max=args.h_max, base_tol=args.base_tol)
    rbf = RBFParams(
        layer_height=args.layer_height, h_min=args.h_min, h_max=args.h_max, eps=args.eps,
        kernel=args.kernel, eps_range=parse_eps_range(args.eps_range),
    )  # fmt: skip
    params = OptimizeParams(
        rbf=rbf,
        nb=parse_nb(args.nb),
        pop_size=args.pop,
        n_gen=args.gens,
        seed=args.seed,
        weights=parse_weights(args.weights),
        base_tol=args.base_tol,
        layer_budget=None if args.layer_budget == "free" else args.layer_budget,
        vo_tol=args.vo_tol,
        estimate=EstimateParams.from_metric_params(mp),
    )
    return params, mp


def check_output(out, **kw) -> None:
    """Every check of :func:`curvelab.outputs.atomic_dir` on ``out``, now, before any work."""
    from curvelab.outputs import check_output_dir

    check_output_dir(out, **kw)


def checkpoint_paths(out: Path, resume: bool) -> tuple[Path, Path | None]:
    """``(checkpoint, resume_from)`` of the optimize folder ``out``.

    Checkpoints go to ``.NAME.checkpoint.npz`` beside ``out`` while the run goes on; a finished
    run keeps its last one as ``out/checkpoint.npz``. ``--resume`` continues from the first of
    the two that exists (nothing is copied, so a refused resume leaves nothing behind).
    """
    ckpt = out.parent / f".{out.name}.checkpoint.npz"
    if not resume:
        return ckpt, None
    for src in (ckpt, out / CHECKPOINT):
        if src.is_file():
            return ckpt, src
    for old in (out.parent / f".{out.name}.checkpoint.pkl", out / "checkpoint.pkl"):
        if old.is_file():
            raise InputError(
                f"--resume: {str(old)!r} is a pickle checkpoint of an older curvelab; it is not "
                "read (a pickle can run code): run again without --resume"
            )
    raise InputError(f"--resume: no checkpoint at {str(ckpt)!r} or {str(out / CHECKPOINT)!r}")


def cmd_optimize(args) -> int:
    from curvelab.folders.optimize import write_optimize_folder
    from curvelab.optimize import optimize_model
    from curvelab.outputs import atomic_dir

    out = Path(args.out)
    if args.full_evals < 0:
        raise InputError(f"--full-evals: expected an integer >= 0, got {args.full_evals}")
    params, mp = params_from_args(args)
    where = {"kind": "optimize", "inputs": [args.model], "overwrite": args.overwrite}
    check_output(out, **where)
    ckpt, source = checkpoint_paths(out, args.resume)
    mesh = load_model_from_args(args)
    if source is None:
        ckpt.unlink(missing_ok=True)  # a stale checkpoint of an earlier, killed run
    run = optimize_model(
        mesh, params, metric_params=mp, rerank=args.rerank, refine=args.full_evals,
        workers=args.workers, dask=args.dask, checkpoint=ckpt, resume=source or False,
    )  # fmt: skip
    with atomic_dir(out, **where) as tmp:
        write_optimize_folder(tmp, run, model_path=args.model, workers=args.workers, dask=args.dask)
        last = ckpt if ckpt.is_file() else source
        if last is not None:
            shutil.copyfile(last, tmp / CHECKPOINT)
    ckpt.unlink(missing_ok=True)
    b, t, res = run.baseline_full, run.metrics.totals(), run.result
    print(
        f"{mesh.source}: {res.n_evals} evaluations in {run.seconds_optimize:.1f} s, "
        f"N_B {run.design.n_centres}, {len(run.layers)} layers -> {out}"
    )
    print(f"  geodesic  V_O {int(b.VO):6d}  V_U {int(b.VU):7d}  VE {b.VE:10.1f} mm^3")
    print(f"  rbf       V_O {t['V_O']:6d}  V_U {t['V_U']:7d}  VE {t['VE_mm3']:10.1f} mm^3")
    if run.choice.rerank is not None:
        print(f"  re-rank alone: {run.choice.rerank.message}")
    print(f"  {run.choice.message}")
    return 0


def cmd_tables(args) -> int:
    from curvelab.folders._common import to_json
    from curvelab.outputs import atomic_dir, atomic_write
    from curvelab.tables import run_tables, to_csv, to_markdown

    names = [n.strip() for n in args.models.split(",") if n.strip()]
    where = {"kind": "tables", "overwrite": args.overwrite}
    if args.out:
        check_output(args.out, **where)
    budget = {}
    for key, flag, v, lo in (("pop_size", "--pop", args.pop, 1), ("n_gen", "--gens", args.gens, 1),
                             ("rerank", "--rerank", args.rerank, 0)):  # fmt: skip
        if v is not None:
            if v < lo:
                raise InputError(f"{flag}: must be >= {lo}, got {v}")
            budget[key] = v
    result = run_tables(names, quick=args.quick, workers=args.workers, data=args.data, **budget)
    md = to_markdown(result)
    if args.out:
        with atomic_dir(args.out, **where) as tmp:
            atomic_write(tmp / "tables.md", md)
            atomic_write(tmp / "tables.csv", to_csv(result))
            atomic_write(tmp / "tables.json", json.dumps(result, indent=1, default=to_json))
    print(md, end="")
    return 0
