"""``curvelab toolpath``: contours, nozzle vectors, extrusion, collision check and G-code.

``curvelab toolpath RUN_DIR (--alpha A [--beta B] | --auto-orient) [--contours G | --fill]
[--line-width W] [--gcode FILE] --out DIR`` re-slices the run folder written by
``curvelab slice`` (its ``model.tet``, ``field.vtu`` and ``summary.json``), remeshes the layers
at the line width, plans the toolpath and writes into ``DIR`` (atomically):

- ``waypoints/layer_NNNN.txt`` — S3-Slicer layout, ``x y z nx ny nz`` per line;
- ``toolpath.csv`` — ``x,y,z,nx,ny,nz,E,h,layer,island,travel`` (read by ``curvelab robot``);
- ``toolpath.vtp`` — the printing runs as polylines with the nozzle vectors (ParaView);
- ``collisions.csv`` — the points where the nozzle meets printed material, and where;
- ``overhang.csv`` — layer-boundary points where P_V is more than 135 deg from the outward
  surface normal (Eq. 11 applied to Eq. 12);
- ``summary.json`` — parameters, alpha/beta, counts, print time, overhang and collision
  reports, timings; ``model.up`` for the robot planner.

With ``--gcode FILE`` the 5-axis table–table G-code goes to FILE as well.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from curvelab.errors import InputError

__all__ = ["register", "cmd_toolpath"]


def register(sub) -> None:
    p = sub.add_parser(
        "toolpath",
        help="multi-axis toolpath of a sliced run: contours, nozzle vectors, E, collisions, G-code",
    )
    p.add_argument("run", metavar="RUN_DIR", help="folder written by 'curvelab slice'")
    o = p.add_mutually_exclusive_group(required=True)
    o.add_argument("--alpha", type=float, help="weight of the layer's mean normal (Eq. 12)")
    o.add_argument(
        "--auto-orient",
        action="store_true",
        help="search alpha (beta = 1 - alpha) for the fewest collisions",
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
    n = p.add_argument_group("nozzle (collision check)")
    n.add_argument("--tip-diameter", type=float, default=1.5, help="mm")
    n.add_argument("--cone-angle", type=float, default=30.0, help="cone half-angle, degrees")
    n.add_argument("--cone-height", type=float, default=10.0, help="mm")
    n.add_argument("--holder-diameter", type=float, default=20.0, help="mm")
    n.add_argument("--holder-height", type=float, default=40.0, help="mm")
    n.add_argument("--no-collision", action="store_true", help="skip the collision check")
    g = p.add_argument_group("G-code (table-table XYZ + tilt + rotation)")
    g.add_argument("--gcode", default=None, help="write 5-axis G-code to this file")
    g.add_argument("--axes", default="XYZBC", help="five axis letters, e.g. XYZUV (Open5x)")
    g.add_argument("--rotation-centre", default="0,0,0", help="x,y,z of the rotary axes, mm")
    g.add_argument("--tilt-limits", default="-120,120", help="low,high tilt travel, degrees")
    g.add_argument(
        "--feed-mode", choices=("effective", "inverse_time", "plain"), default="effective"
    )
    g.add_argument("--relative-e", action="store_true", help="M83 relative extrusion")
    p.add_argument("--out", required=True, help="output folder (written atomically)")
    p.set_defaults(func=cmd_toolpath)


def _floats(text: str, k: int, name: str) -> tuple:
    try:
        vals = tuple(float(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        raise InputError(f"{name}: expected {k} comma-separated numbers, got {text!r}") from None
    if len(vals) != k or not all(np.isfinite(vals)):
        raise InputError(f"{name}: expected {k} comma-separated numbers, got {text!r}")
    return vals


def cmd_toolpath(args) -> int:
    from curvelab.cli.common import load_run
    from curvelab.collision import Nozzle, PrintedPart, auto_orient, check_collisions
    from curvelab.io import atomic_dir, atomic_write
    from curvelab.layers import layer_values, slice_field
    from curvelab.machine.gcode import TableTable, toolpath_gcode
    from curvelab.progress import progress
    from curvelab.toolpath import (
        ToolpathParams,
        build_toolpath,
        overhang_check,
        plan_geometry,
        print_time,
        toolpath_csv,
        toolpath_vtp,
        waypoints_text,
    )

    if args.auto_orient and args.beta is not None:
        raise InputError("--beta: goes with --alpha, not with --auto-orient")
    if args.max_violations is not None and not args.auto_orient:
        raise InputError("--max-violations: goes with --auto-orient")
    alpha = 0.0 if args.auto_orient else float(args.alpha)
    beta = (1.0 - alpha if args.beta is None else float(args.beta)) if not args.auto_orient else 1.0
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
    nozzle = Nozzle(
        tip_diameter=args.tip_diameter,
        cone_half_angle=args.cone_angle,
        cone_height=args.cone_height,
        holder_diameter=args.holder_diameter,
        holder_height=args.holder_height,
    )
    machine = None
    if args.gcode:
        axes = tuple(args.axes.strip().upper())
        machine = TableTable(
            axes=axes,
            rotation_centre=_floats(args.rotation_centre, 3, "--rotation-centre"),
            limits=((-np.inf, np.inf),) * 3
            + (_floats(args.tilt_limits, 2, "--tilt-limits"), (-np.inf, np.inf)),
            feed_mode=args.feed_mode,
            relative_e=args.relative_e,
        )
    out = Path(args.out)
    gpath = Path(args.gcode) if args.gcode else None
    if (
        gpath is not None
        and gpath.resolve().parent != out.resolve()
        and not gpath.resolve().parent.is_dir()
    ):
        raise InputError(f"--gcode: folder {str(gpath.parent)!r} does not exist")
    timings = {}
    t0 = time.perf_counter()
    mesh, field, summary = load_run(args.run)
    lh = float(summary.get("params", {}).get("layer_height", 0.5))
    values = layer_values(field.phi, lh)
    layers = slice_field(
        mesh, field.phi, values, grad=field.grad, progress=lambda it, desc: progress(it, desc=desc)
    )
    timings["slice_s"] = time.perf_counter() - t0
    if not args.no_remesh:
        from curvelab.remesh import remesh_layers

        t0 = time.perf_counter()
        layers, _ = remesh_layers(layers, args.line_width)
        timings["remesh_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    geom, report = plan_geometry(layers, params, progress=lambda it, desc: progress(it, desc=desc))
    timings["contours_s"] = time.perf_counter() - t0
    if len(geom) == 0:
        raise InputError(f"no toolpath: {len(layers)} layers gave no contour", args.run)
    floor = float((mesh.V @ mesh.up).min())
    orient = None
    if args.auto_orient:
        t0 = time.perf_counter()
        orient = auto_orient(
            geom,
            nozzle,
            layers=layers,
            mesh=mesh,
            params=params,
            max_violations=args.max_violations,
            progress=lambda it, desc: progress(it, desc=desc),
        )
        alpha, beta = orient.alpha, orient.beta
        timings["auto_orient_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    tp = build_toolpath(geom, params, alpha=alpha, beta=beta)
    over = overhang_check(layers, mesh, alpha=alpha, beta=beta, mean_normal_scope=args.mean_normal)
    timings["orient_extrude_s"] = time.perf_counter() - t0
    coll = None
    if not args.no_collision:
        t0 = time.perf_counter()
        part = PrintedPart(tp, up=mesh.up, floor=floor)
        coll = orient.report if orient is not None else check_collisions(tp, part, nozzle)
        timings["collision_s"] = time.perf_counter() - t0
    gcode = None
    if machine is not None:
        gcode = toolpath_gcode(
            tp,
            machine,
            print_feed=60 * args.print_speed,
            travel_feed=60 * args.travel_speed,
            up=mesh.up,
            floor=floor,
            header=f"from {args.run}; alpha {alpha:.4g} beta {beta:.4g}",
        )
    pt = print_time(tp, params)
    result = {
        "run": str(Path(args.run).resolve()),
        "model": {"source": mesh.source, "up": mesh.up.tolist(), "scale": mesh.scale},
        "params": {k: getattr(params, k) for k in params.__dataclass_fields__},
        "alpha": alpha,
        "beta": beta,
        "remeshed": not args.no_remesh,
        "layers": len(layers),
        "islands": report["islands"],
        "skipped_islands": report["skipped_islands"],
        "empty_layers": report["empty_layers"],
        "points": len(tp),
        "travels": int(np.asarray(tp.travel).sum()),
        "extrusion_mm": float(tp.extrusion[-1]),
        "print_time": {k: round(v, 3) for k, v in pt.items()},
        "overhang": {
            "checked": over.checked,
            "violations": over.violations,
            "max_angle_deg": over.max_angle_deg,
            "per_layer": over.per_layer,
        },
        "nozzle": {k: getattr(nozzle, k) for k in nozzle.__dataclass_fields__},
        "collision": None if coll is None else {**coll.summary(), "per_layer": coll.per_layer},
        "auto_orient": None
        if orient is None
        else {
            "evaluated": [list(e) for e in orient.evaluated],
            "baseline_violations": orient.baseline_violations,
        },
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
    }
    with atomic_dir(out) as tmp:
        (tmp / "waypoints").mkdir()
        for k in np.unique(tp.layer):
            atomic_write(tmp / "waypoints" / f"layer_{int(k):04d}.txt", waypoints_text(tp, int(k)))
        atomic_write(tmp / "toolpath.csv", toolpath_csv(tp))
        atomic_write(tmp / "toolpath.vtp", toolpath_vtp(tp))
        if coll is not None:
            hit = np.flatnonzero(coll.hit)
            rows = ["index,layer,x,y,z,kind,wx,wy,wz\n"] + [
                f"{i},{int(tp.layer[i])},{tp.points[i, 0]:.4f},{tp.points[i, 1]:.4f},"
                f"{tp.points[i, 2]:.4f},{['', 'cone', 'holder', 'platform'][coll.kind[i]]},"
                f"{coll.witness[i, 0]:.4f},{coll.witness[i, 1]:.4f},{coll.witness[i, 2]:.4f}\n"
                for i in hit
            ]
            atomic_write(tmp / "collisions.csv", "".join(rows))
        inside = gpath is not None and gpath.resolve().parent == out.resolve()
        if inside:
            atomic_write(tmp / gpath.name, gcode)
        rows = ["layer,x,y,z,angle_deg\n"] + [
            f"{int(k)},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f},{a:.3f}\n"
            for k, p, a in zip(over.layer, over.points, over.angles_deg, strict=True)
        ]
        atomic_write(tmp / "overhang.csv", "".join(rows))
        atomic_write(tmp / "summary.json", json.dumps(result, indent=2, default=_json))
    if gpath is not None and not inside:
        atomic_write(gpath, gcode)
    c = "" if coll is None else f", {coll.hits} collision points"
    print(
        f"{mesh.source}: {len(layers)} layers, {len(tp)} points, "
        f"alpha {alpha:.3g} beta {beta:.3g}, "
        f"E {tp.extrusion[-1]:.1f} mm, {pt['total_s'] / 3600:.2f} h, "
        f"{over.violations} overhang violations{c} -> {out}"
    )
    return 0


def _json(o):
    if isinstance(o, np.integer | np.floating):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)
