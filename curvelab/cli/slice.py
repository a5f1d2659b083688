"""``curvelab slice``, ``curvelab info`` and ``curvelab render``."""

from __future__ import annotations

import json
import time
from pathlib import Path

from curvelab import params as P
from curvelab.cli.common import (
    add_model_args,
    add_out_args,
    check_output_file,
    load_model_from_args,
)
from curvelab.errors import InputError
from curvelab.folders.run import LAYER_FORMATS
from curvelab.progress import progress

__all__ = ["register", "add_slice_args", "slice_params_from_args"]


def add_slice_args(p) -> None:
    """``--method --layer-height --base-tol --t-factor --heat-refine --max-layers``."""
    p.add_argument(
        "--method",
        choices=("planar", "geodesic"),
        default="geodesic",
        help="field to slice: planar heights or the heat-geodesic field from the base "
        "(default geodesic; an optimised RBF field comes from 'curvelab optimize')",
    )
    p.add_argument(
        "--layer-height",
        type=float,
        default=P.LAYER_HEIGHT,
        help=f"nominal layer height dF, mm (default {P.LAYER_HEIGHT})",
    )
    p.add_argument(
        "--base-tol",
        type=float,
        default=P.BASE_TOL,
        help=f"base = surface vertices within this of the platform, mm (default {P.BASE_TOL})",
    )
    p.add_argument(
        "--t-factor",
        type=float,
        default=P.T_FACTOR,
        help=f"heat step t = (t_factor * mean edge)^2 (default {P.T_FACTOR})",
    )
    p.add_argument(
        "--heat-refine",
        type=int,
        default=P.HEAT_REFINE,
        help="most refinement steps of the heat direction, H <- grad phi/|grad phi| "
        f"(default {P.HEAT_REFINE}, until converged; 0: the single heat solve)",
    )
    p.add_argument(
        "--max-layers",
        type=int,
        default=P.MAX_LAYERS,
        help=f"refuse to cut more layers than this (default {P.MAX_LAYERS})",
    )
    p.add_argument(
        "--solver",
        choices=("auto", "superlu", "cholmod", "amg"),
        default="auto",
        help="field solver: auto (CHOLMOD on large meshes when installed, else SuperLU), "
        "superlu, cholmod (cholespy), amg (pyamg; for one-off very large fields)",
    )


def slice_params_from_args(args):
    from curvelab.pipeline import SliceParams

    return SliceParams(
        method=args.method,
        layer_height=args.layer_height,
        base_tol=args.base_tol,
        t_factor=args.t_factor,
        heat_refine=args.heat_refine,
        max_layers=args.max_layers,
        solver=args.solver,
    )


def register(sub) -> None:
    p = sub.add_parser("slice", help="compute the fabrication field and cut it into curved layers")
    add_model_args(p)
    add_slice_args(p)
    p.add_argument(
        "--layer-format", choices=LAYER_FORMATS, default="vtp", help="per-layer file format"
    )
    add_out_args(p, "run folder")
    p.add_argument("--png", default=None, help="also draw the layer stack to this .png file")
    p.set_defaults(func=cmd_slice)

    p = sub.add_parser("info", help="print mesh statistics and validation findings")
    add_model_args(p)
    p.add_argument(
        "--base-tol",
        type=float,
        default=P.BASE_TOL,
        help=f"base = surface vertices within this of the platform, mm (default {P.BASE_TOL})",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("model", help="generate a procedural test model (genus 0-3) as a .tet file")
    p.add_argument("name", help="ring | genus2 | genus3 | overhang, or 'bundled' to rewrite data/")
    p.add_argument("--size", type=float, default=80.0, help="largest dimension, mm (default 80)")
    p.add_argument("--tets", type=int, default=20000, help="approximate tet count (default 20000)")
    p.add_argument("--out", default=None, help="output .tet file (not with 'bundled')")
    p.add_argument(
        "--data",
        default=None,
        help="with 'bundled': the folder to write (default ./data)",
    )
    p.set_defaults(func=cmd_model)

    p = sub.add_parser(
        "render",
        help="draw a run folder's layers, a toolpath folder or a G-code file off-screen",
    )
    p.add_argument(
        "run",
        metavar="RUN_DIR|TOOLPATH_DIR|GCODE",
        help="folder written by 'curvelab slice' or 'curvelab toolpath', or a .gcode file",
    )
    p.add_argument("--png", required=True, help="picture to write (.png)")
    p.add_argument(
        "--color",
        choices=("layer", "thickness", "tilt", "feed", "order"),
        default=None,
        help="run: layer | thickness (mm); toolpath: layer | tilt (deg) | thickness; "
        "G-code: tilt | feed | order (default: the first)",
    )
    p.add_argument(
        "--animate",
        default=None,
        help="toolpath or G-code: also a .gif building the print up layer by layer",
    )
    p.add_argument("--up", default=None, help="G-code: the build direction it was written for")
    p.add_argument("--machine-profile", default=None, help="G-code: the machine profile (.toml)")
    p.set_defaults(func=cmd_render)


def cmd_info(args) -> int:
    from curvelab.tetmesh import find_base

    mesh = load_model_from_args(args)
    stats = mesh.stats()
    try:
        stats["base_vertices"] = int(len(find_base(mesh, args.base_tol)))
    except InputError as exc:
        stats["base_vertices"] = 0
        stats["base_error"] = exc.detail
    stats["findings"] = list(mesh.findings)
    if args.json:
        print(json.dumps(stats, indent=2))
        return 0
    for key, val in stats.items():
        if key == "findings":
            continue
        if isinstance(val, list):
            val = "(" + ", ".join(f"{v:.4g}" for v in val) + ")"
        elif isinstance(val, float):
            val = f"{val:.6g}"
        print(f"{key:18s} {val}")
    print("findings          " + ("; ".join(stats["findings"]) if stats["findings"] else "none"))
    return 0


def cmd_slice(args) -> int:
    from curvelab.folders.run import write_run
    from curvelab.outputs import atomic_dir, check_output_dir
    from curvelab.pipeline import slice_model

    params = slice_params_from_args(args)
    out = check_output_dir(args.out, kind="run", inputs=[args.model], overwrite=args.overwrite)
    png = check_output_file(args.png, ".png", "--png") if args.png else None
    if png is not None and png.resolve().parent == out.resolve():
        raise InputError("--png: give a path outside the output folder (it is replaced whole)")
    t0 = time.perf_counter()
    mesh = load_model_from_args(args)
    load_s = time.perf_counter() - t0
    result = slice_model(mesh, params, progress=lambda it, desc: progress(it, desc=desc))
    result.timings["load_s"] = load_s
    with atomic_dir(out, kind="run", inputs=[args.model], overwrite=args.overwrite) as tmp:
        write_run(tmp, result, model_path=args.model, layer_format=args.layer_format)
        if png is not None:  # drawn before the swap: a failed picture keeps the old run
            from curvelab import viz

            viz.render_run(tmp, png)
    th = result.thickness_stats()
    print(
        f"{mesh.source}: {args.method} field, {len(result.layers)} layers at "
        f"{args.layer_height} mm (phi max {result.field.phi.max():.2f} mm), "
        f"thickness median {th.get('median_mm', float('nan')):.3f} mm -> {out}"
    )
    if png is not None:
        print(f"picture: {png}")
    return 0


def cmd_model(args) -> int:
    from curvelab import models
    from curvelab.io import write_tet

    if args.name == "bundled":
        root = "data" if args.data is None else args.data
        Path(root).mkdir(parents=True, exist_ok=True)
        for filename, (name, opts) in models.BUNDLED.items():
            mesh = models.make(name, **opts)
            path = models.bundled_path(filename, root)
            write_tet(path, mesh.V, mesh.T)
            print(f"{path}: {mesh.n_vertices} vertices, {mesh.n_tets} tets")
        return 0
    if not args.out:
        raise InputError("model: --out FILE.tet is required")
    if not args.out.endswith(".tet"):
        raise InputError(f"--out: expected a .tet file name, got {args.out!r}")
    mesh = models.make(args.name, size=args.size, target_tets=args.tets)
    write_tet(args.out, mesh.V, mesh.T)
    print(f"{args.out}: {args.name}, {mesh.n_vertices} vertices, {mesh.n_tets} tets")
    return 0


def cmd_render(args) -> int:
    from curvelab import viz
    from curvelab.io import read_layers_vtp

    src = Path(args.run)
    png = check_output_file(args.png, ".png", "--png")
    gif = check_output_file(args.animate, ".gif", "--animate") if args.animate else None
    is_toolpath = src.is_dir() and any(
        (src / n).is_file() for n in ("toolpath.npz", "toolpath.csv")
    )
    if is_toolpath or src.is_file():
        up = None
        if args.up is not None:
            from curvelab.tetmesh import parse_up

            up = parse_up(args.up)
        viz.render_preview(src, png, color=args.color, up=up, profile=args.machine_profile,
                           animate=gif)  # fmt: skip
        print(f"picture: {png}" + (f", animation: {gif}" if gif else ""))
        return 0
    if gif is not None:
        raise InputError("--animate: goes with a toolpath folder or a G-code file")
    if not (src / "layers.vtp").is_file():
        raise InputError("no layers.vtp (expected a folder written by 'curvelab slice')", str(src))
    color = args.color or "layer"
    if color not in ("layer", "thickness"):
        raise InputError(f"--color: a run folder is coloured by layer or thickness, not {color}")
    _, _, data = read_layers_vtp(src / "layers.vtp")  # a damaged file: one line, not VTK's
    if color not in data:
        raise InputError(f"layers.vtp has no {color!r} point data", str(src))
    viz.render_run(src, png, color=color)
    print(f"picture: {png}")
    return 0
