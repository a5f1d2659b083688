"""``curvelab toolpath``: contours, nozzle vectors, extrusion, collision check and G-code.

``curvelab toolpath RUN_DIR (--alpha A [--beta B] | --auto-orient) [--contours G | --fill]
[--line-width W] [--gcode FILE] --out DIR`` reads the layers of the run folder written by
``curvelab slice``, runs :func:`curvelab.pipeline.plan_toolpath` (remeshing at the line width,
contours, nozzle vectors, extrusion, overhang and collision checks) and writes the toolpath
folder (:mod:`curvelab.folders.toolpath`) into ``DIR`` (atomically):

- ``waypoints/layer_NNNN.txt`` — S3-Slicer layout, ``x y z nx ny nz`` per line;
- ``toolpath.csv`` — ``x,y,z,nx,ny,nz,E,h,layer,island,travel`` (read by ``curvelab robot``);
- ``toolpath.vtp`` — the printing runs as polylines with the nozzle vectors (ParaView);
- ``collisions.csv`` — the points where the nozzle meets printed material, and where;
- ``overhang.csv`` — layer-boundary points where P_V is more than 135 deg from the outward
  surface normal (Eq. 11 applied to Eq. 12);
- ``summary.json`` — parameters, alpha/beta, counts, print time, overhang and collision
  reports, timings; ``model.up`` for the robot planner;
- with ``--repair``: ``infeasible.csv`` — the points with no free admissible direction and
  what blocks them (the platform: a pedestal need; the overhang rule; the part); with
  ``--figure`` also ``collision.png``, the toolpath before and after the repair, hits marked.

With ``--gcode FILE`` the 5-axis table–table G-code goes to FILE as well.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from curvelab.cli.common import add_out_args
from curvelab.errors import InputError
from curvelab.progress import progress

__all__ = ["register", "cmd_toolpath"]


def register(sub) -> None:
    p = sub.add_parser(
        "toolpath",
        help="multi-axis toolpath of a sliced run: contours, nozzle vectors, E, collisions, G-code",
    )
    p.add_argument("run", metavar="RUN_DIR", help="folder written by 'curvelab slice'")
    add_toolpath_args(p, orient_required=True)
    g = add_machine_args(p)
    g.add_argument("--gcode", default=None, help="write 5-axis G-code to this file")
    p.add_argument(
        "--contour-mesh",
        choices=("split", "remesh", "raw"),  # curvelab.pipeline.CONTOUR_MESHES
        default=None,
        help="how the layers are triangulated for contouring: split the faces the contours "
        "cross (default), remesh at the line width, or raw (as sliced; also --no-remesh)",
    )
    p.add_argument(
        "--figure",
        action="store_true",
        help="with --repair: write collision.png, the toolpath before and after the repair "
        "with the collision and infeasible points marked (needs the viz extra)",
    )
    add_out_args(p, "toolpath folder")
    p.set_defaults(func=cmd_toolpath)


def add_toolpath_args(p, *, orient_required: bool) -> None:
    """Orientation (Eq. 12), contours, speeds and the nozzle of the collision check."""
    o = p.add_mutually_exclusive_group(required=orient_required)
    o.add_argument(
        "--alpha",
        type=float,
        default=None if orient_required else 0.0,
        help="weight of the layer's mean normal, 0..1 (Eq. 12; beta = 1 - alpha)",
    )
    o.add_argument(
        "--auto-orient",
        action="store_true",
        help="search alpha (beta = 1 - alpha) for the fewest collisions",
    )
    p.add_argument(
        "--repair",
        action="store_true",
        help="after Eq. 12, turn each colliding point to the nearest collision-free direction "
        "(tilt, overhang and turn-rate bounds); points with none are reported infeasible",
    )
    p.add_argument(
        "--beta", type=float, default=None, help="weight of the local normal (default 1 - alpha)"
    )
    p.add_argument(
        "--max-violations",
        type=int,
        default=None,
        help="auto-orient: overhang violations allowed (default: as many as plain normals give)",
    )
    c = p.add_mutually_exclusive_group()
    c.add_argument("--contours", type=int, default=5, help="contours per island (paper g = 5)")
    c.add_argument("--fill", action="store_true", help="contours until the layer is full")
    p.add_argument("--line-width", type=float, default=1.0, help="contour spacing, mm")
    p.add_argument("--no-remesh", action="store_true", help="contour the layers as sliced")
    p.add_argument("--seam", choices=("stagger", "aligned"), default="stagger")
    p.add_argument(
        "--mean-normal",
        choices=("layer", "island"),
        default="layer",
        help="P_avg over the whole layer (paper) or per island",
    )
    p.add_argument("--print-speed", type=float, default=20.0, help="mm/s")
    p.add_argument("--travel-speed", type=float, default=60.0, help="mm/s")
    n = p.add_argument_group("nozzle (collision check; defaults: curvelab.collision.Nozzle)")
    n.add_argument(
        "--nozzle",
        choices=("v6", "cone"),
        default=None,
        help="v6: an E3D V6-class hot end with heater block and heat sink (default); "
        "cone: tip, cone and holder only; both with the default cell's extruder body on top",
    )
    n.add_argument(
        "--cell",
        default=None,
        help="robot cell file (.toml): its hot end and extruder body are the nozzle checked "
        "(and, with plan --robot, the cell planned; default: the packaged UR5 cell)",
    )
    n.add_argument("--tip-diameter", type=float, default=None, help="mm")
    n.add_argument("--cone-angle", type=float, default=None, help="cone half-angle, degrees")
    n.add_argument("--cone-height", type=float, default=None, help="mm")
    n.add_argument("--holder-diameter", type=float, default=None, help="mm")
    n.add_argument("--holder-height", type=float, default=None, help="mm")
    n.add_argument("--no-collision", action="store_true", help="skip the collision check")


def add_machine_args(p):
    """The machine-profile options; returns the group so the caller adds ``--gcode``."""
    g = p.add_argument_group(
        "G-code (table-table XYZ + tilt + rotation; defaults: the machine profile)"
    )
    g.add_argument(
        "--machine-profile",
        default=None,
        help="machine profile (.toml; default: the packaged table_table.toml)",
    )
    g.add_argument("--axes", default=None, help="five axis letters, e.g. XYZUV (Open5x)")
    g.add_argument("--rotation-centre", default=None, help="x,y,z of the rotary axes, mm")
    g.add_argument("--tilt-limits", default=None, help="low,high tilt travel, degrees")
    g.add_argument("--feed-mode", choices=("effective", "inverse_time", "plain"), default=None)
    g.add_argument("--relative-e", action="store_true", help="M83 relative extrusion")
    g.add_argument(
        "--singular-deg",
        type=float,
        default=None,
        help="nozzle within this of vertical: C is held (default: the profile's)",
    )
    g.add_argument(
        "--tip-tol",
        type=float,
        default=None,
        help="largest tip deviation from the path between written moves, mm (default 0.05)",
    )
    g.add_argument(
        "--max-turn", type=float, default=None, help="largest nozzle turn per move, deg (def. 2)"
    )
    g.add_argument(
        "--allow-collisions",
        action="store_true",
        help="write the G-code even when the collision check found hits",
    )
    g.add_argument(
        "--verify", action="store_true", help="read the G-code back and compare with the path"
    )
    return g


def _floats(text: str, k: int, name: str) -> tuple:
    try:
        vals = tuple(float(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        raise InputError(f"{name}: expected {k} comma-separated numbers, got {text!r}") from None
    if len(vals) != k or not all(np.isfinite(vals)):
        raise InputError(f"{name}: expected {k} comma-separated numbers, got {text!r}")
    return vals


def params_from_args(args):
    """``(ToolpathParams, Nozzle, orient)`` from the toolpath options."""
    from curvelab.collision import Nozzle
    from curvelab.collision.nozzle import EXTRUDER_BODY
    from curvelab.toolpath import ToolpathParams

    if args.auto_orient and args.beta is not None:
        raise InputError("--beta: goes with --alpha, not with --auto-orient")
    if args.max_violations is not None and not args.auto_orient:
        raise InputError("--max-violations: goes with --auto-orient")
    alpha = 0.0 if args.auto_orient else float(args.alpha)
    if not args.auto_orient and not (0.0 <= alpha <= 1.0 or args.beta is not None):
        raise InputError(f"--alpha: must be within [0, 1] (beta = 1 - alpha), got {alpha:g}")
    beta = 1.0 if args.auto_orient else (1.0 - alpha if args.beta is None else float(args.beta))
    params = ToolpathParams(
        line_width=args.line_width,
        contours=args.contours,
        fill=args.fill,
        alpha=alpha,
        beta=beta,
        seam=args.seam,
        mean_normal=args.mean_normal,
        print_speed=args.print_speed,
        travel_speed=args.travel_speed,
    )
    given = {
        "tip_diameter": args.tip_diameter,
        "cone_half_angle": args.cone_angle,
        "cone_height": args.cone_height,
        "holder_diameter": args.holder_diameter,
        "holder_height": args.holder_height,
    }
    given = {k: v for k, v in given.items() if v is not None}
    if getattr(args, "cell", None) is not None:
        # one nozzle model: the cell's hot end and extruder body, as the robot plan checks them
        from curvelab.machine.cell import load_cell
        from curvelab.machine.clearance import hot_end

        flags = {"cone_half_angle": "--cone-angle"}
        clash = [flags.get(k, "--" + k.replace("_", "-")) for k in given]
        clash += ["--nozzle"] if args.nozzle else []
        if clash:
            raise InputError(f"{clash[0]}: goes without --cell (the cell file gives the nozzle)")
        nozzle = hot_end(load_cell(args.cell))
    else:
        if args.nozzle == "cone":
            given["body"] = (EXTRUDER_BODY,)
        nozzle = Nozzle(**given)
    if args.repair and args.auto_orient:
        raise InputError("--repair: goes with --alpha, not with --auto-orient")
    orient = "auto" if args.auto_orient else ("repair" if args.repair else "fixed")
    return params, nozzle, orient


def profile_from_args(args):
    """The machine profile of the G-code options (None without ``--gcode``): the profile file,
    with the axis options given on the command line replacing its values."""
    from dataclasses import replace

    from curvelab.machine.profile import load_profile

    if not args.gcode:
        return None
    profile = load_profile(args.machine_profile)
    m = profile.machine
    over = {}
    if args.axes is not None:
        over["axes"] = tuple(args.axes.strip().upper())
    if args.rotation_centre is not None:
        over["rotation_centre"] = _floats(args.rotation_centre, 3, "--rotation-centre")
    if args.tilt_limits is not None:
        lim = list(m.limits)
        lim[3] = _floats(args.tilt_limits, 2, "--tilt-limits")
        over["limits"] = tuple(lim)
    if args.feed_mode is not None:
        over["feed_mode"] = args.feed_mode
    if args.relative_e:
        over["relative_e"] = True
    return replace(profile, machine=replace(m, **over)) if over else profile


def gcode_options(args) -> dict:
    """Keyword arguments of :func:`curvelab.pipeline.toolpath_gcode` from the options."""
    return {
        "tol": args.tip_tol,
        "max_turn_deg": args.max_turn,
        "singular_deg": args.singular_deg,
        "allow_collisions": args.allow_collisions,
        "verify": args.verify,
    }


def _gcode_path(args, out: Path):
    """``(path, inside)``: the G-code file, and whether it goes inside the output folder."""
    if not args.gcode:
        return None, False
    gpath = Path(args.gcode)
    inside = gpath.resolve().parent == out.resolve()
    if not inside and not gpath.resolve().parent.is_dir():
        raise InputError(f"--gcode: folder {str(gpath.parent)!r} does not exist")
    return gpath, inside


def _print_result(result, source, out, gsum, gpath) -> None:
    tp, coll = result.toolpath, result.collision
    c = "" if coll is None else f", {coll.hits} collision points"
    print(
        f"{source}: {len(result.layers)} layers, {len(tp)} points, "
        f"alpha {result.alpha:.3g} beta {result.beta:.3g}, E {tp.extrusion[-1]:.1f} mm, "
        f"{result.print_time['total_s'] / 3600:.2f} h, "
        f"{result.overhang.violations} overhang violations{c} -> {out}"
    )
    rep = result.repair
    if rep is not None:
        s = rep.summary()
        print(
            f"repair: {s['hits_before']} -> {s['hits_after']} collision points "
            f"({s['infeasible']} proved infeasible: {s['platform_bound']} platform, "
            f"{s['overhang_bound']} overhang rule, {s['part_bound']} part; "
            f"{s['unproved']} unproved), overhang at the rim points {s['overhang_before']} -> "
            f"{s['overhang_after']} (the count above is the layers' Eq. 12 directions), largest "
            f"turn {s['max_turn_deg_per_mm']:.3g} deg/mm, {s['moves_over_bound']} moves over "
            f"the bound; {s['beyond_tilt_before']} points beyond the tilt limit -> "
            f"{s['beyond_tilt_after']}"
        )
    if gsum is not None:
        print(
            f"G-code: {gsum.get('lines')} lines, worst tip deviation "
            f"{gsum.get('worst_tip_deviation_mm', float('nan')):.3g} mm -> {gpath}"
        )


def cmd_toolpath(args) -> int:
    from curvelab import pipeline
    from curvelab.folders.run import read_run
    from curvelab.folders.toolpath import summary_of, write_toolpath_dir
    from curvelab.io import atomic_write
    from curvelab.outputs import atomic_dir, check_output_dir

    params, nozzle, orient = params_from_args(args)
    if args.figure and orient != "repair":
        raise InputError("--figure: goes with --repair")
    if args.no_remesh and args.contour_mesh not in (None, "raw"):
        raise InputError(f"--no-remesh: contradicts --contour-mesh {args.contour_mesh}")
    contour_mesh = "raw" if args.no_remesh else (args.contour_mesh or "split")
    profile = profile_from_args(args)
    where = {"kind": "toolpath", "inputs": [args.run], "overwrite": args.overwrite}
    out = check_output_dir(args.out, **where)
    gpath, inside = _gcode_path(args, out)
    run = read_run(args.run)
    result = pipeline.plan_toolpath(
        run.mesh, run.layers(), params, nozzle=nozzle, orient=orient,
        max_violations=args.max_violations, collision=not args.no_collision,
        contour_mesh=contour_mesh, progress=progress,
    )  # fmt: skip
    gcode, gsum = None, None
    if profile is not None:  # before any output: collisions or a limit refuse the program
        header = f"from {args.run}; alpha {result.alpha:.4g} beta {result.beta:.4g}"
        gcode, gsum = pipeline.toolpath_gcode(
            result, run.mesh, profile, header=header, **gcode_options(args)
        )
    summary = {**summary_of(result, run.mesh, run=args.run), "gcode": gsum}
    with atomic_dir(out, **where) as tmp:
        write_toolpath_dir(tmp, result, summary, files={gpath.name: gcode} if inside else {})
        if args.figure:
            from curvelab.viz.collision import repair_figure

            repair_figure(result.repair, None, tmp / "collision.png", mesh=run.mesh, nozzle=nozzle)
        if gpath is not None and not inside:
            atomic_write(gpath, gcode)
    _print_result(result, run.mesh.source, out, gsum, gpath)
    return 0
