"""``curvelab robot plan``, ``curvelab robot run`` and ``curvelab robot cell``.

``plan RUN_DIR_OR_TOOLPATH --cell cell.toml --out DIR`` plans a toolpath (a toolpath CSV with the
columns ``x,y,z,nx,ny,nz,E,h,layer,island,travel``, a toolpath ``.npz`` with the Toolpath field
names, or a run folder holding one) for a UR cell and writes the plan folder
(:mod:`curvelab.folders.plan` describes its files).

``run PLAN --host IP [--live]`` prints the dry-run report, re-validates the trajectory it would
send and, with ``--host``, reads the robot's joints (read-only); only ``--live`` moves the robot,
and only for a valid plan whose checksum and re-validation pass.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from curvelab.errors import InputError
from curvelab.folders.toolpath import read_toolpath, toolpath_up

__all__ = ["register"]


def register(sub) -> None:
    robot = sub.add_parser("robot", help="plan and run prints on a UR5/UR5e holding the workpiece")
    rs = robot.add_subparsers(dest="robot_command", metavar="ROBOT_COMMAND", required=True)

    p = rs.add_parser(
        "plan", help="plan a toolpath for a robot cell (dry run, writes a plan folder)"
    )
    p.add_argument(
        "input", metavar="RUN_DIR_OR_TOOLPATH", help="toolpath .csv/.npz or a folder with one"
    )
    p.add_argument("--cell", default=None, help="cell TOML (default: the packaged UR5 cell)")
    p.add_argument(
        "--up",
        default=None,
        help="the toolpath's build direction (+y, or x,y,z); default: the run folder's "
        "summary.json model.up, else +z",
    )
    p.add_argument("--no-center", action="store_true", help="keep the toolpath's x, y on the plate")
    p.add_argument("--out", required=True, help="plan folder (written atomically)")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing --out folder even if curvelab did not write it",
    )
    p.add_argument("--script-mode", choices=("servoj", "movej"), default="servoj")
    p.add_argument(
        "--script-sampling", choices=("adaptive", "waypoints", "dense"), default="adaptive"
    )
    p.add_argument(
        "--script-limit",
        type=float,
        default=1.0,
        help="largest URScript file the controller takes, MB; a longer program is written as "
        "program_001.script, ... (default 1.0)",
    )
    p.add_argument(
        "--allow-collisions",
        action="store_true",
        help="plan even where the hot end dips under the plate (the toolpath's platform "
        "collision); without it such a plan is invalid",
    )
    p.add_argument("--png", action="store_true", help="also draw joints.png (joints and margins)")
    p.set_defaults(func=cmd_plan)

    p = rs.add_parser("run", help="dry-run (default) or run a plan on the robot")
    p.add_argument("plan", metavar="PLAN", help="plan folder or plan.npz")
    p.add_argument("--host", default=None, help="robot controller address (RTDE port 30004)")
    p.add_argument(
        "--live", action="store_true", help="really move the robot (needs --host and a valid plan)"
    )
    p.add_argument("--log-every", type=int, default=1, help="log actual joints every N servo steps")
    p.add_argument("--log", default=None, help="run log .npz (default: PLAN/run_log.npz)")
    p.add_argument(
        "--timeout",
        type=_seconds,
        default=3.0,
        help="seconds to wait for the controller to accept and answer each connection",
    )
    p.set_defaults(func=cmd_run)

    p = rs.add_parser("cell", help="print (or write) the default cell TOML")
    p.add_argument("--out", default=None, help="write it to this file")
    p.set_defaults(func=cmd_cell)


# --------------------------------------------------------------------------- toolpath input


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (0 < v <= 600):
        raise argparse.ArgumentTypeError(f"expected seconds in (0, 600], got {text!r}")
    return v


def cmd_plan(args) -> int:
    from curvelab.folders.plan import plan_dir, write_plan_files
    from curvelab.machine.cell import load_cell
    from curvelab.machine.planning import plan_robot
    from curvelab.machine.report import format_report
    from curvelab.progress import progress

    if not (0.01 <= args.script_limit <= 1000):
        raise InputError(f"--script-limit: expected 0.01..1000 MB, got {args.script_limit:g}")
    inputs = [args.input] + ([args.cell] if args.cell else [])
    with plan_dir(args.out, inputs=inputs, overwrite=args.overwrite) as tmp:
        toolpath = read_toolpath(args.input)
        cell = load_cell(args.cell)
        up = toolpath_up(args.input, args.up)
        _warn_other_nozzle(args.input, cell)
        plan = plan_robot(
            toolpath, cell, up=up, center=not args.no_center,
            allow_collisions=args.allow_collisions, progress=progress,
        )  # fmt: skip
        report = write_plan_files(
            tmp,
            plan,
            script_mode=args.script_mode,
            script_sampling=args.script_sampling,
            script_limit_bytes=int(args.script_limit * 1_000_000),
            png=args.png,
        )
    print(format_report(report))
    print(f"plan folder: {args.out}")
    return 0 if plan.valid else 1


def _toolpath_nozzle(source) -> dict | None:
    """The nozzle a toolpath folder was checked with (its summary's ``nozzle``), or None."""
    folder = Path(source)
    for cand in (folder, folder / "toolpath", folder.parent):
        f = cand / "summary.json"
        if f.is_file():
            try:
                data = json.loads(f.read_bytes().decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError):
                return None
            if isinstance(data, dict) and isinstance(data.get("nozzle"), dict):
                return data["nozzle"]
    return None


def _warn_other_nozzle(source, cell) -> None:
    """A warning when the toolpath was checked with another nozzle than the cell's hot end
    (the robot plan checks the arm, plate and part against the cell's)."""
    from curvelab.machine.clearance import hot_end

    given = _toolpath_nozzle(source)
    if given is None:
        return
    mine = hot_end(cell)
    theirs = {k: getattr(mine, k) for k in mine.__dataclass_fields__}
    same = all(json.dumps(given.get(k)) == json.dumps(_plain(v)) for k, v in theirs.items())
    if not same:
        print(
            f"warning: the toolpath was checked with another nozzle than the cell's hot end "
            f"({cell.hot_end!r}); set [obstacles] hot_end, body_radius and body_height in the "
            "cell file to the toolpath's nozzle, or plan the toolpath with --cell",
            file=sys.stderr,
        )


def _plain(v):
    return [_plain(x) for x in v] if isinstance(v, tuple | list) else v


def cmd_run(args) -> int:
    from curvelab.folders.plan import read_plan, write_run_log
    from curvelab.machine.planning import check_trajectory
    from curvelab.machine.report import format_report
    from curvelab.machine.rtde import refuse_live, run_on_robot

    plan = read_plan(args.plan)
    print(format_report(plan.report))
    problems = check_trajectory(plan)  # the stored valid flag is not trusted
    print(f"re-validation of the trajectory to send: {len(problems) or 'no'} problems")
    for p in problems:
        print(f"  problem: {p}")
    if args.live:
        refuse_live(plan, problems)
        if not args.host:
            raise InputError("--live needs --host")
    if not args.host:
        print("dry run: no robot contacted (give --host to read its joints, --live to move it)")
        return 0 if plan.valid and not problems else 1
    bar = _ServoBar(len(plan.q) - 1) if args.live else None
    try:
        log = run_on_robot(
            plan,
            args.host,
            live=args.live,
            connect_timeout=args.timeout,
            log_every=args.log_every,
            on_step=bar,
            on_exit=lambda log: print(f"run log: {write_run_log(log, args.plan, args.log)}"),
            problems=problems,
        )
    finally:
        if bar is not None:
            bar.close()
    _print_run(log, args)
    return 0 if plan.valid and not problems else 1


class _ServoBar:
    """A progress bar over the servo steps (an ``on_step`` callback of a robot session)."""

    def __init__(self, total: int):
        from curvelab.progress import progress

        self.bar = progress(total=total, desc="robot: servo")

    def __call__(self, session, k, n):
        if k % 25 == 0:
            self.bar.update(25)

    def close(self):
        self.bar.close()


def _print_run(log, args) -> None:
    q = log.start_q
    print(
        f"robot at {args.host}: joints [{', '.join(f'{np.degrees(x):.2f}' for x in q)}] deg, "
        f"{np.degrees(log.start_distance):.2f} deg from the plan's start"
    )
    if args.live:
        print(f"run: {json.dumps(log.summary())}")
    else:
        print("dry run: nothing sent (add --live to move the robot)")


def cmd_cell(args) -> int:
    from importlib import resources

    from curvelab.outputs import atomic_write

    text = resources.files("curvelab.machine").joinpath("default_cell.toml").read_text()
    if args.out:
        atomic_write(args.out, text)
        print(f"default cell written to {args.out}")
    else:
        print(text, end="")
    return 0
