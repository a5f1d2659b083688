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
import zipfile
import zlib
from pathlib import Path

import numpy as np

from curvelab.errors import CurvelabError, InputError

__all__ = [
    "register",
    "read_toolpath",
    "toolpath_up",
    "TOOLPATH_COLUMNS",
]

TOOLPATH_COLUMNS = ("x", "y", "z", "nx", "ny", "nz", "E", "h", "layer", "island", "travel")
TOOLPATH_NAMES = ("toolpath.csv", "toolpath.npz")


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


def _find_toolpath(path: Path) -> Path:
    if path.is_dir():
        for name in TOOLPATH_NAMES:
            for cand in (path / name, path / "toolpath" / name):
                if cand.is_file():
                    return cand
        found = sorted(path.glob("*toolpath*.csv")) + sorted(path.glob("*toolpath*.npz"))
        if len(found) == 1:
            return found[0]
        raise InputError(
            f"no toolpath.csv or toolpath.npz in the folder ({len(found)} candidates)", str(path)
        )
    if not path.is_file():
        raise InputError("toolpath file not found", str(path))
    return path


def read_toolpath(path):
    """Read a toolpath CSV (``x,y,z,nx,ny,nz,E,h,layer,island,travel``) or ``.npz`` (Toolpath
    field names), or the one inside a run folder, as a :class:`curvelab.toolpath.Toolpath`."""
    from curvelab.toolpath import Toolpath

    path = _find_toolpath(Path(path))
    src = str(path)
    if path.suffix.lower() == ".npz":
        with np.load(path, allow_pickle=False) as d:
            names = ("points", "directions", "thickness", "extrusion", "layer", "island", "travel")
            missing = [k for k in names if k not in d]
            if missing:
                raise InputError(
                    f"{len(missing)} Toolpath arrays missing (first: {missing[0]})", src
                )
            arr = {k: np.asarray(d[k]) for k in names}
        return Toolpath(**arr)
    with open(path) as fh:
        header = fh.readline().strip().split(",")
    if tuple(h.strip() for h in header) != TOOLPATH_COLUMNS:
        raise InputError(
            f"header must be {','.join(TOOLPATH_COLUMNS)}, got {','.join(header)[:80]}", src
        )
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise InputError(f"not a numeric CSV ({' '.join(str(exc).split())[:120]})", src) from None
    if data.shape[1] != len(TOOLPATH_COLUMNS):
        raise InputError(f"expected {len(TOOLPATH_COLUMNS)} columns, got {data.shape[1]}", src)
    if len(data) < 2:
        raise InputError(f"needs at least 2 points, got {len(data)}", src)
    return Toolpath(
        points=data[:, 0:3].copy(),
        directions=data[:, 3:6].copy(),
        extrusion=data[:, 6].copy(),
        thickness=data[:, 7].copy(),
        layer=data[:, 8].astype(np.int64),
        island=data[:, 9].astype(np.int64),
        travel=data[:, 10] != 0,
    )


def toolpath_up(source, up=None) -> np.ndarray:
    """The build direction: ``up`` if given, else ``model.up`` from a ``summary.json`` next to
    the toolpath (its folder or the run folder above), else +z."""
    from curvelab.tetmesh import parse_up

    if up is not None:
        return parse_up(up)
    source = Path(source)
    folder = source if source.is_dir() else source.parent
    for cand in (folder / "summary.json", folder.parent / "summary.json"):
        if cand.is_file():
            try:
                model = json.loads(cand.read_text()).get("model", {})
            except (json.JSONDecodeError, AttributeError):
                raise InputError("unreadable JSON", str(cand)) from None
            if "up" in model:
                return parse_up(model["up"])
    return np.array([0.0, 0.0, 1.0])


# --------------------------------------------------------------------------- commands


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (0 < v <= 600):
        raise argparse.ArgumentTypeError(f"expected seconds in (0, 600], got {text!r}")
    return v


def _read_toolpath_input(source):
    """:func:`read_toolpath`, with a damaged or foreign file as one :class:`InputError`."""
    try:
        return read_toolpath(source)
    except CurvelabError:
        raise
    except (ValueError, EOFError, KeyError, TypeError, zipfile.BadZipFile, zlib.error) as exc:
        why = " ".join(str(exc).split())[:80]
        raise InputError(f"not a readable toolpath file ({why})", str(source)) from None


def cmd_plan(args) -> int:
    from curvelab.folders.plan import plan_dir, write_plan_files
    from curvelab.machine.cell import load_cell
    from curvelab.machine.planning import plan_robot
    from curvelab.machine.report import format_report
    from curvelab.progress import progress

    inputs = [args.input] + ([args.cell] if args.cell else [])
    with plan_dir(args.out, inputs=inputs, overwrite=args.overwrite) as tmp:
        toolpath = _read_toolpath_input(args.input)
        cell = load_cell(args.cell)
        up = toolpath_up(args.input, args.up)
        plan = plan_robot(toolpath, cell, up=up, center=not args.no_center, progress=progress)
        report = write_plan_files(
            tmp,
            plan,
            script_mode=args.script_mode,
            script_sampling=args.script_sampling,
            png=args.png,
        )
    print(format_report(report))
    print(f"plan folder: {args.out}")
    return 0 if plan.valid else 1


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
