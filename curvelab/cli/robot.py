"""``curvelab robot plan``, ``curvelab robot run`` and ``curvelab robot cell``.

``plan RUN_DIR_OR_TOOLPATH --cell cell.toml --out DIR`` plans a toolpath (a toolpath CSV with the
columns ``x,y,z,nx,ny,nz,E,h,layer,island,travel``, a toolpath ``.npz`` with the Toolpath field
names, or a run folder holding one) for a UR cell and writes the plan folder:

- ``plan.npz`` — everything (:meth:`curvelab.machine.ur.Plan.to_arrays`), read by ``robot run``;
- ``trajectory.csv`` — the servo trajectory ``t,q1..q6,extruder_on,extruder_rate`` (s, rad, mm/s);
- ``waypoints.csv`` — per toolpath point: time, joints, psi, branch, margins;
- ``program.script`` — a URScript program (servoj per segment, digital/analog extruder outputs);
- ``report.json`` / ``report.txt`` — the dry-run report; ``cell.toml`` — the cell used;
- ``joints.png`` with ``--png`` — joint angles and singularity margins over time.

``run PLAN --host IP [--live]`` prints the dry-run report and, with ``--host``, reads the robot's
joints (read-only); only ``--live`` moves the robot, and only for a valid plan.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from curvelab.errors import InputError

__all__ = [
    "register",
    "read_toolpath",
    "toolpath_up",
    "write_plan_dir",
    "read_plan",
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


# --------------------------------------------------------------------------- plan folder


def _trajectory_csv(plan) -> str:
    cols = np.column_stack([plan.times, plan.q, plan.extruder_on.astype(int), plan.extruder_rate])
    head = "t,q1,q2,q3,q4,q5,q6,extruder_on,extruder_rate\n"
    fmt = ["%.6f"] + ["%.8f"] * 6 + ["%d", "%.6f"]
    return head + _savetxt(cols, fmt)


def _waypoints_csv(plan) -> str:
    from curvelab.machine.ur import singularity_margins

    m = singularity_margins(plan.q_waypoints, plan.cell.robot)
    cols = np.column_stack(
        [
            np.arange(len(plan.points)),
            plan.waypoint_times,
            plan.q_waypoints,
            np.degrees(plan.psi),
            plan.branch,
            m,
        ]
    )
    head = "i,t,q1,q2,q3,q4,q5,q6,psi_deg,branch,wrist,elbow,shoulder\n"
    fmt = ["%d", "%.6f"] + ["%.8f"] * 6 + ["%.4f", "%d", "%.5f", "%.5f", "%.5f"]
    return head + _savetxt(cols, fmt)


def _savetxt(cols, fmt) -> str:
    import io

    buf = io.StringIO()
    np.savetxt(buf, cols, fmt=fmt, delimiter=",")
    return buf.getvalue()


def write_plan_dir(
    plan, folder, *, script_mode="servoj", script_sampling="adaptive", png=False
) -> Path:
    """Write a plan folder (see the module docstring) atomically; returns its path."""
    from curvelab.io import atomic_dir
    from curvelab.machine.cell import cell_to_toml
    from curvelab.machine.ur import format_report, urscript

    with atomic_dir(folder) as tmp:
        np.savez_compressed(tmp / "plan.npz", **plan.to_arrays())
        (tmp / "trajectory.csv").write_text(_trajectory_csv(plan))
        (tmp / "waypoints.csv").write_text(_waypoints_csv(plan))
        (tmp / "report.json").write_text(json.dumps(plan.report, indent=2) + "\n")
        (tmp / "report.txt").write_text(format_report(plan.report) + "\n")
        (tmp / "cell.toml").write_text(cell_to_toml(plan.cell))
        if plan.valid:
            (tmp / "program.script").write_text(
                urscript(plan, mode=script_mode, sampling=script_sampling)
            )
        if png:
            from curvelab.machine.plots import plot_joints

            plot_joints(plan, tmp / "joints.png")
    return Path(folder)


def read_plan(path):
    """Read a plan folder or ``plan.npz`` back as a :class:`curvelab.machine.ur.Plan`."""
    from curvelab.machine.ur import Plan

    path = Path(path)
    if path.is_dir():
        path = path / "plan.npz"
    if not path.is_file():
        raise InputError("plan not found (expected a plan folder or plan.npz)", str(path))
    try:
        with np.load(path, allow_pickle=False) as d:
            arrays = {k: d[k] for k in d.files}
    except (OSError, ValueError) as exc:
        raise InputError(f"not a plan file ({exc})", str(path)) from None
    return Plan.from_arrays(arrays, str(path))


# --------------------------------------------------------------------------- commands


def cmd_plan(args) -> int:
    from curvelab.machine.cell import load_cell
    from curvelab.machine.ur import format_report, plan_robot
    from curvelab.progress import progress

    toolpath = read_toolpath(args.input)
    cell = load_cell(args.cell)
    up = toolpath_up(args.input, args.up)
    plan = plan_robot(toolpath, cell, up=up, center=not args.no_center, progress=progress)
    write_plan_dir(
        plan,
        args.out,
        script_mode=args.script_mode,
        script_sampling=args.script_sampling,
        png=args.png,
    )
    print(format_report(plan.report))
    print(f"plan folder: {args.out}")
    return 0 if plan.valid else 1


def cmd_run(args) -> int:
    from curvelab.machine.rtde import RobotSession, RtdeExecutor
    from curvelab.machine.ur import format_report
    from curvelab.progress import progress

    plan = read_plan(args.plan)
    print(format_report(plan.report))
    if args.live and not plan.valid:
        raise InputError(
            f"plan is invalid ({len(plan.problems)} problems); --live refused, no motion sent",
            args.plan,
        )
    if args.live and not args.host:
        raise InputError("--live needs --host")
    if not args.host:
        print("dry run: no robot contacted (give --host to read its joints, --live to move it)")
        return 0 if plan.valid else 1
    executor = RtdeExecutor.from_cell(args.host, plan.cell)
    bar = progress(total=len(plan.q) - 1, desc="robot: servo") if args.live else None

    def on_step(session, k, n):
        if bar is not None and k % 25 == 0:
            bar.update(25)

    session = None
    try:
        executor.connect(control=args.live)
        session = RobotSession(
            plan, executor, live=args.live, on_step=on_step, log_every=args.log_every
        )
        session.run()
    finally:
        if bar is not None:
            bar.close()
        executor.close()
        if args.live and session is not None:  # the log is kept after a stop or an error too
            _save_run_log(session.log, args)
    log = session.log
    q = log.start_q
    print(
        f"robot at {args.host}: joints [{', '.join(f'{np.degrees(x):.2f}' for x in q)}] deg, "
        f"{np.degrees(log.start_distance):.2f} deg from the plan's start"
    )
    if args.live:
        print(f"run: {json.dumps(log.summary())}")
    else:
        print("dry run: nothing sent (add --live to move the robot)")
    return 0 if plan.valid else 1


def _save_run_log(log, args) -> None:
    plan_dir = Path(args.plan) if Path(args.plan).is_dir() else Path(args.plan).parent
    out = Path(args.log) if args.log else plan_dir / "run_log.npz"
    np.savez_compressed(out, **log.arrays(), summary=np.array(json.dumps(log.summary())))
    print(f"run log: {out}")


def cmd_cell(args) -> int:
    from importlib import resources

    text = resources.files("curvelab.machine").joinpath("default_cell.toml").read_text()
    if args.out:
        Path(args.out).write_text(text)
        print(f"default cell written to {args.out}")
    else:
        print(text, end="")
    return 0
