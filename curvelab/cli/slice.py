"""``curvelab slice``, ``curvelab info`` and ``curvelab render``."""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import numpy as np

from curvelab import __version__
from curvelab.cli.common import (
    RUN_FIELD,
    RUN_MODEL,
    RUN_SUMMARY,
    add_model_args,
    load_model_from_args,
)
from curvelab.errors import InputError
from curvelab.progress import progress

__all__ = ["register", "write_run"]

LAYER_FORMATS = ("vtp", "ply", "obj")


def register(sub) -> None:
    p = sub.add_parser("slice", help="compute the fabrication field and cut it into curved layers")
    add_model_args(p)
    p.add_argument("--method", choices=("planar", "geodesic"), default="geodesic")
    p.add_argument(
        "--layer-height", type=float, default=0.5, help="nominal layer height dF, mm (default 0.5)"
    )
    p.add_argument(
        "--base-tol",
        type=float,
        default=0.5,
        help="base: surface vertices within this of the platform, mm",
    )
    p.add_argument(
        "--t-factor", type=float, default=2.0, help="heat step t = (t_factor * mean edge)^2"
    )
    p.add_argument(
        "--layer-format", choices=LAYER_FORMATS, default="vtp", help="per-layer file format"
    )
    p.add_argument("--out", required=True, help="output folder (written atomically)")
    p.add_argument("--png", default=None, help="also draw the layer stack to this PNG")
    p.set_defaults(func=cmd_slice)

    p = sub.add_parser("info", help="print mesh statistics and validation findings")
    add_model_args(p)
    p.add_argument("--base-tol", type=float, default=0.5)
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("model", help="generate a procedural test model (genus 0-3) as a .tet file")
    p.add_argument("name", help="ring | genus2 | genus3 | overhang, or 'bundled' to rewrite data/")
    p.add_argument("--size", type=float, default=80.0, help="largest dimension, mm (default 80)")
    p.add_argument("--tets", type=int, default=20000, help="approximate tet count (default 20000)")
    p.add_argument("--out", default=None, help="output .tet file (not with 'bundled')")
    p.set_defaults(func=cmd_model)

    p = sub.add_parser("render", help="draw the layer stack of a run folder off-screen")
    p.add_argument("run", metavar="RUN_DIR")
    p.add_argument("--png", required=True)
    p.add_argument("--color", choices=("layer", "thickness"), default="layer")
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
    from curvelab.io import atomic_dir
    from curvelab.pipeline import SliceParams, slice_model

    params = SliceParams(
        method=args.method,
        layer_height=args.layer_height,
        base_tol=args.base_tol,
        t_factor=args.t_factor,
    )
    out = Path(args.out)
    if args.png and Path(args.png).resolve().parent == out.resolve():
        raise InputError("--png: give a path outside the output folder (it is replaced whole)")
    t0 = time.perf_counter()
    mesh = load_model_from_args(args)
    load_s = time.perf_counter() - t0
    result = slice_model(mesh, params, progress=lambda it, desc: progress(it, desc=desc))
    result.timings["load_s"] = load_s
    with atomic_dir(out) as tmp:
        write_run(tmp, result, model_path=args.model, layer_format=args.layer_format)
    n = len(result.layers)
    th = result.thickness_stats()
    print(
        f"{mesh.source}: {args.method} field, {n} layers at {args.layer_height} mm "
        f"(phi max {result.field.phi.max():.2f} mm), "
        f"thickness median {th.get('median_mm', float('nan')):.3f} mm "
        f"-> {out}"
    )
    if args.png:
        from curvelab import viz

        viz.render_run(out, args.png)
        print(f"picture: {args.png}")
    return 0


def write_run(
    folder: Path, result, *, model_path: str, layer_format: str = "vtp", extra: dict | None = None
):
    """Write a slicing result into ``folder`` (the CLI hands in a temporary folder)."""
    from curvelab.io import (
        atomic_write,
        write_field_vtu,
        write_polydata_vtp,
        write_surface,
        write_tet,
        write_vtm,
    )

    t0 = time.perf_counter()
    mesh, f, layers = result.mesh, result.field, result.layers
    folder = Path(folder)
    write_tet(folder / RUN_MODEL, mesh.V, mesh.T)
    base = np.zeros(mesh.n_vertices)
    base[f.base] = 1.0
    write_field_vtu(
        folder / RUN_FIELD,
        mesh.V,
        mesh.T,
        point_data={"phi": f.phi, "height": mesh.height, "base": base},
        cell_data={"H": f.H, "grad": f.grad, "weight": f.weight},
    )
    (folder / "layers").mkdir()
    names = []
    for layer in layers:
        name = f"layers/layer_{layer.index:04d}.{layer_format}"
        data = {"Normals": layer.normals, "thickness": layer.thickness}
        write_surface(folder / name, layer.V, layer.F, point_data=data)
        names.append(name)
    if layer_format == "vtp":
        write_vtm(folder / "layers.vtm", names, names=[f"layer {k}" for k in range(len(names))])
    # one combined file: every layer with its index, for ParaView and `curvelab render`
    if layers:
        offs = np.cumsum([0] + [layer.n_vertices for layer in layers])
        V = np.concatenate([layer.V for layer in layers])
        F = np.concatenate([layer.F + o for layer, o in zip(layers, offs, strict=False)])
        idx = np.concatenate([np.full(layer.n_vertices, layer.index, float) for layer in layers])
        write_polydata_vtp(
            folder / "layers.vtp",
            V,
            F,
            point_data={
                "layer": idx,
                "thickness": np.concatenate([layer.thickness for layer in layers]),
                "Normals": np.concatenate([layer.normals for layer in layers]),
            },
        )
    result.timings["write_s"] = time.perf_counter() - t0
    summary = {
        "curvelab": __version__,
        "python": platform.python_version(),
        "method": f.method,
        "params": {k: getattr(result.params, k) for k in result.params.__dataclass_fields__},
        "model": {
            **mesh.stats(),
            "path": str(Path(model_path).resolve()),
            "findings": list(mesh.findings),
        },
        "base_vertex_count": int(len(f.base)),
        "field": {"min": float(f.phi.min()), "max": float(f.phi.max())},
        "layers": {
            "count": len(layers),
            "first_value": layers[0].value if layers else None,
            "last_value": layers[-1].value if layers else None,
            "vertices": int(sum(layer.n_vertices for layer in layers)),
            "triangles": int(sum(len(layer.F) for layer in layers)),
            "boundary_loops": int(sum(len(layer.boundary_loops) for layer in layers)),
            "format": layer_format,
        },
        "thickness": result.thickness_stats(),
        "timings_s": {k: round(v, 4) for k, v in result.timings.items()},
        "files": {
            "model": RUN_MODEL,
            "field": RUN_FIELD,
            "layers": "layers/",
            "combined": "layers.vtp",
        },
    }
    if extra:
        summary.update(extra)
    atomic_write(folder / RUN_SUMMARY, json.dumps(summary, indent=2))
    return summary


def cmd_model(args) -> int:
    from curvelab import models
    from curvelab.io import write_tet

    if args.name == "bundled":
        for filename, (name, opts) in models.BUNDLED.items():
            mesh = models.make(name, **opts)
            write_tet(models.bundled_path(filename), mesh.V, mesh.T)
            path = models.bundled_path(filename)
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

    run = Path(args.run)
    if not (run / "layers.vtp").is_file():
        raise InputError("no layers.vtp (expected a folder written by 'curvelab slice')", str(run))
    viz.render_run(run, args.png, color=args.color)
    print(f"picture: {args.png}")
    return 0
