"""``curvelab plan``: one command from a model to layers, metrics, toolpath, G-code and UR5 plan.

``curvelab plan MODEL [--up ...] [--scale S] [--method geodesic|planar|rbf] [--gcode]
[--robot] --out DIR`` runs :func:`curvelab.job.run_job`, prints a line per stage, and writes
``DIR/report.md`` with the key numbers and the pictures. Run again with the same ``--out``, the
stages whose inputs did not change are reused.
"""

from __future__ import annotations

import sys

from curvelab.cli.common import add_model_args, add_out_args
from curvelab.cli.slice import add_slice_args, slice_params_from_args
from curvelab.cli.toolpath import add_machine_args, add_toolpath_args

__all__ = ["register", "cmd_plan"]


def register(sub) -> None:
    p = sub.add_parser(
        "plan",
        help="the whole job: layers, metrics, toolpath, G-code and/or UR5 plan, report.md",
    )
    add_model_args(p)
    add_slice_args(p)
    for action in p._actions:  # the plan command also takes the optimiser's field
        if action.dest == "method":
            action.choices = ("planar", "geodesic", "rbf")
            action.help = "field: planar, heat-geodesic (default) or an optimised RBF field"
    p.add_argument("--pop", type=int, default=None, help="rbf: GA population (default: optimize's)")
    p.add_argument("--gens", type=int, default=None, help="rbf: GA generations")
    p.add_argument("--seed", type=int, default=0, help="rbf: random seed (default 0)")
    p.add_argument("--no-metrics", action="store_true", help="skip the manufacturability metrics")
    add_toolpath_args(p, orient_required=False)
    g = add_machine_args(p)
    g.add_argument("--gcode", action="store_true", help="write DIR/print.gcode")
    p.add_argument("--robot", action="store_true", help="plan the UR5 cell into DIR/robot/")
    p.add_argument(
        "--workers", type=int, default=1,
        help="processes for the metrics and the toolpath's contours (default 1)",
    )  # fmt: skip
    add_out_args(p, "job folder")
    p.set_defaults(func=cmd_plan)


def spec_from_args(args):
    from dataclasses import replace

    from curvelab.cli.toolpath import gcode_options, params_from_args, profile_from_args
    from curvelab.job import JobSpec
    from curvelab.metrics import MetricParams

    sp = slice_params_from_args(args)
    rbf = None
    if args.method == "rbf":
        from curvelab.pipeline import rbf_params

        rbf = rbf_params(sp, pop=args.pop, gens=args.gens, seed=args.seed)
    tpp, nozzle, orient = params_from_args(args)
    return JobSpec(
        model=args.model,
        up=args.up,
        scale=args.scale,
        target_tets=args.target_tets,
        mesher=args.mesher,
        slice=sp,
        rbf=rbf,
        metrics=None if args.no_metrics else MetricParams(base_tol=args.base_tol),
        toolpath=replace(tpp),
        nozzle=nozzle,
        orient=orient,
        collision=not args.no_collision,
        profile=profile_from_args(args),
        gcode=gcode_options(args),
        robot=args.robot,
        cell=args.cell,
        workers=args.workers,
    )


def cmd_plan(args) -> int:
    from curvelab.job import run_job
    from curvelab.progress import progress

    spec = spec_from_args(args)

    def on_stage(name, status, seconds):
        print(f"[{name}] {status} in {seconds:.1f} s", file=sys.stderr, flush=True)

    numbers = run_job(
        spec,
        args.out,
        overwrite=args.overwrite,
        progress=progress,
        on_stage=on_stage,
    )
    keys = ("layers", "V_O", "V_U", "VE_mm3", "collision_points", "print_time_h", "robot_valid")
    shown = ", ".join(f"{k} {numbers[k]:.4g}" if isinstance(numbers.get(k), float)
                      else f"{k} {numbers[k]}" for k in keys if k in numbers)  # fmt: skip
    print(f"{numbers['model']}: {shown} -> {args.out}/report.md")
    return 0 if numbers.get("robot_valid", True) is not False else 1
