"""``curvelab metrics`` and ``curvelab compare``: manufacturability metrics on the command line.

``metrics RUN_DIR_OR_MODEL``: the per-layer table and totals (V_O, V_U, VE, S_E, thickness) of a
run folder written by ``curvelab slice`` (its mesh and field; layers are cut again from the
field at the run's layer height) or of a model sliced here with ``--method``. Writes
``metrics.csv`` (one row per layer) and ``metrics.json`` (totals, parameters, rows) into
``--out`` (default: ``RUN_DIR/metrics`` for a run folder, nothing for a model).

``compare MODEL --methods planar,geodesic``: slices the model with each method and prints a
Table-1-style Markdown table; writes ``compare.md``, ``compare.csv``, ``compare.json`` and one
``layers_<method>.csv`` per method into ``--out``.
"""

from __future__ import annotations

import csv
import io
import json
import os
import time
from pathlib import Path

from curvelab.cli.common import add_model_args, load_model_from_args
from curvelab.errors import InputError

__all__ = ["register", "cmd_metrics", "cmd_compare", "markdown_table"]

DEFAULT_WORKERS = max(1, min(4, os.cpu_count() or 1))


def _add_metric_args(p) -> None:
    from curvelab.metrics import MetricParams

    d = MetricParams()
    g = p.add_argument_group("metrics (defaults: DESIGN.md and the paper)")
    g.add_argument(
        "--layer-height",
        type=float,
        default=None,
        help="nominal layer height, mm (default 0.5, or the run's)",
    )
    g.add_argument(
        "--target-edge",
        type=float,
        default=d.target_edge,
        help=f"remeshing edge length, mm (default {d.target_edge})",
    )
    g.add_argument(
        "--no-remesh",
        action="store_true",
        help="measure the layers as sliced (faster; H_K then depends on mesh density)",
    )
    g.add_argument(
        "--curvature-length",
        type=float,
        default=d.curvature_length,
        help=f"L_ref: C_V = L_ref x RMS curvature, mm (default {d.curvature_length})",
    )
    g.add_argument(
        "--curvature-radius",
        type=float,
        default=d.curvature_radius,
        help=f"curvature fit radius, mm (default {d.curvature_radius})",
    )
    g.add_argument(
        "--overhang-deg",
        type=float,
        default=d.overhang_deg,
        help=f"overhang threshold, degrees (default {d.overhang_deg})",
    )
    g.add_argument(
        "--workers",
        type=int,
        default=DEFAULT_WORKERS,
        help=f"processes for the per-layer work (default {DEFAULT_WORKERS})",
    )
    g.add_argument(
        "--json", action="store_true", help="print the totals as JSON instead of a table"
    )


def register(sub) -> None:
    p = sub.add_parser(
        "metrics",
        help="manufacturability metrics (V_O, V_U, VE, S_E, thickness) of a run folder or a model",
        description=__doc__.split("\n\n")[1],
    )
    p.add_argument(
        "model",
        metavar="RUN_DIR_OR_MODEL",
        help="a folder written by 'curvelab slice', or a model file",
    )
    p.add_argument(
        "--method",
        choices=("planar", "geodesic"),
        default="geodesic",
        help="field for a model file (default geodesic)",
    )
    p.add_argument(
        "--up",
        default="+z",
        help="build direction for a model file: +x -y +z ... or 'x,y,z' (default +z)",
    )
    p.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="factor applied to a model file's coordinates (result in mm)",
    )
    p.add_argument(
        "--target-tets",
        type=int,
        default=None,
        help="approximate tet count when tetrahedralising a surface",
    )
    p.add_argument(
        "--out", default=None, help="output folder (written atomically; default RUN_DIR/metrics)"
    )
    _add_metric_args(p)
    p.set_defaults(func=cmd_metrics)

    p = sub.add_parser(
        "compare",
        help="slice a model with several methods and print a Table-1-style comparison",
        description=__doc__.split("\n\n")[2],
    )
    add_model_args(p)
    p.add_argument(
        "--methods",
        default="planar,geodesic",
        help="comma-separated methods: planar, geodesic, rbf (default planar,geodesic)",
    )
    p.add_argument("--nb", type=int, default=8, help="rbf: number of RBF centres (default 8)")
    p.add_argument("--pop", type=int, default=40, help="rbf: GA population (default 40)")
    p.add_argument("--gens", type=int, default=25, help="rbf: GA generations (default 25)")
    p.add_argument("--seed", type=int, default=0, help="rbf: GA seed (default 0)")
    p.add_argument(
        "--out",
        default=None,
        help="output folder (written atomically; default out/compare_<model>)",
    )
    _add_metric_args(p)
    p.set_defaults(func=cmd_compare)


def _params(args):
    from curvelab.metrics import MetricParams

    if isinstance(args.workers, bool) or args.workers < 1:
        raise InputError(f"--workers: expected an integer >= 1, got {args.workers}")
    return MetricParams(
        remesh=not args.no_remesh,
        target_edge=args.target_edge,
        curvature_length=args.curvature_length,
        curvature_radius=args.curvature_radius,
        overhang_deg=args.overhang_deg,
    )


def _slice_params(method: str, layer_height):
    from curvelab.pipeline import SliceParams

    if layer_height is None:
        return SliceParams(method=method)
    return SliceParams(method=method, layer_height=layer_height)


def _rows_csv(rows: list[dict]) -> str:
    from curvelab.metrics import row_fields

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=row_fields(), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def _evaluate(mesh, field, layers, params, args):
    from curvelab.metrics import evaluate_layers

    return evaluate_layers(mesh, field, layers, params, workers=args.workers, progress=None)


def _print_totals(name: str, tot: dict, as_json: bool, extra: dict) -> None:
    if as_json:
        print(json.dumps({**extra, **tot}, indent=2, allow_nan=False))
        return
    print(
        f"{name}: {tot['n_layers']} layers, V_O {tot['V_O']} "
        f"({tot['overhang_area_mm2']:.1f} mm^2), V_U {tot['V_U']}, VE {tot['VE_mm3']:.1f} mm^3, "
        f"S_E {tot['S_E']}, thickness outside range at {tot['n_thickness_violations']} points, "
        f"{tot['n_degenerate']} degenerate layers"
    )


def cmd_metrics(args) -> int:
    from curvelab.io import atomic_dir, atomic_write

    params = _params(args)
    target = Path(args.model)
    t0 = time.perf_counter()
    if target.is_dir():
        from curvelab.cli.common import load_run
        from curvelab.layers import layer_values, slice_field

        mesh, field, summary = load_run(target)
        lh = args.layer_height
        if lh is None:
            lh = float(
                summary.get("params", {}).get(
                    "layer_height", _slice_params("planar", None).layer_height
                )
            )
        if not (lh > 0):
            raise InputError(f"--layer-height: must be > 0 mm, got {lh}")
        layers = slice_field(mesh, field.phi, layer_values(field.phi, lh), grad=field.grad)
        method = field.method
        source = {"run": str(target.resolve()), "model": summary.get("model", {}).get("path")}
        out = Path(args.out) if args.out else target / "metrics"
    else:
        from curvelab.pipeline import slice_model

        sp = _slice_params(args.method, args.layer_height)
        mesh = load_model_from_args(args)
        res = slice_model(mesh, sp)
        field, layers, lh, method = res.field, res.layers, sp.layer_height, sp.method
        source = {"model": str(target.resolve())}
        out = Path(args.out) if args.out else None
    t_slice = time.perf_counter() - t0
    m = _evaluate(mesh, field, layers, params, args)
    tot = m.totals()
    extra = {
        **source,
        "method": method,
        "layer_height_mm": lh,
        "up": mesh.up.tolist(),
        "scale": float(mesh.scale),
        "tets": int(mesh.n_tets),
    }
    if out is not None:
        from dataclasses import asdict

        doc = {
            **extra,
            "totals": tot,
            "params": asdict(m.params),
            "timings_s": {
                **{k: round(v, 4) for k, v in m.timings.items()},
                "slice": round(t_slice, 4),
            },
            "layers": m.to_rows(),
        }
        with atomic_dir(out) as tmp:
            atomic_write(tmp / "metrics.csv", _rows_csv(m.to_rows()))
            atomic_write(tmp / "metrics.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
    _print_totals(f"{mesh.source} ({method})", tot, args.json, extra)
    if out is not None and not args.json:
        print(f"per-layer table: {out / 'metrics.csv'}")
    return 0


COLUMNS = (
    ("method", "method"),
    ("layers", "n_layers"),
    ("V_O", "V_O"),
    ("overhang area (mm^2)", "overhang_area_mm2"),
    ("V_U", "V_U"),
    ("VE (mm^3)", "VE_mm3"),
    ("S_E", "S_E"),
    ("thickness violations", "n_thickness_violations"),
    ("degenerate layers", "n_degenerate"),
)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.1f}"
    return str(v)


def markdown_table(results: dict) -> str:
    """A Markdown table, one row per method, of the totals in ``results`` (method -> totals)."""
    head = "| " + " | ".join(c for c, _ in COLUMNS) + " |"
    sep = "|" + "|".join("---" if i == 0 else "---:" for i in range(len(COLUMNS))) + "|"
    lines = [head, sep]
    for method, tot in results.items():
        lines.append(
            "| " + " | ".join(_fmt({**tot, "method": method}[k]) for _, k in COLUMNS) + " |"
        )
    return "\n".join(lines) + "\n"


def _rbf_field_and_layers(mesh, slice_params, args, metric_params):
    """The RBF column: a seeded NSGA-II run (curvelab.optimize), its chosen field and layers."""
    from curvelab.layers import layer_values, slice_field
    from curvelab.optimize import OptimizeParams, optimize_rbf
    from curvelab.rbf import RBFParams

    params = OptimizeParams(
        rbf=RBFParams(layer_height=slice_params.layer_height),
        nb=(args.nb, args.nb),
        pop_size=args.pop,
        n_gen=args.gens,
        seed=args.seed,
        base_tol=slice_params.base_tol,
        t_factor=slice_params.t_factor,
    )
    _, field, _ = optimize_rbf(mesh, params, metric_params=metric_params, rerank=3)
    values = layer_values(field.phi, slice_params.layer_height)
    return field, slice_field(mesh, field.phi, values, grad=field.grad)


def cmd_compare(args) -> int:
    from curvelab.io import atomic_dir, atomic_write
    from curvelab.pipeline import METHODS, slice_model

    methods = [m.strip() for m in str(args.methods).split(",") if m.strip()]
    if not methods:
        raise InputError("--methods: give at least one method, e.g. planar,geodesic")
    known = (*METHODS, "rbf")
    bad = [m for m in methods if m not in known]
    if bad:
        raise InputError(f"--methods: unknown method {bad[0]!r} (known: {', '.join(known)})")
    if len(set(methods)) != len(methods):
        raise InputError(f"--methods: {args.methods!r} names a method twice")
    params = _params(args)
    slice_params = {
        m: _slice_params("geodesic" if m == "rbf" else m, args.layer_height) for m in methods
    }
    out = Path(args.out) if args.out else Path("out") / f"compare_{Path(args.model).stem}"
    mesh = load_model_from_args(args)
    results, tables, timings = {}, {}, {}
    for method in methods:
        t0 = time.perf_counter()
        if method == "rbf":
            field, layers = _rbf_field_and_layers(mesh, slice_params[method], args, params)
        else:
            res = slice_model(mesh, slice_params[method])
            field, layers = res.field, res.layers
        t1 = time.perf_counter()
        m = _evaluate(mesh, field, layers, params, args)
        results[method] = m.totals()
        tables[method] = m.to_rows()
        timings[method] = {
            "slice": round(t1 - t0, 3),
            **{k: round(v, 3) for k, v in m.timings.items()},
        }
    lh = slice_params[methods[0]].layer_height
    title = (
        f"{mesh.source}: {mesh.n_tets} tets, up {mesh.up.tolist()}, scale {mesh.scale:g}, "
        f"layer height {lh} mm, C_V with L_ref = {params.curvature_length:g} mm"
    )
    md = f"{title}\n\n" + markdown_table(results)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([k for _, k in COLUMNS])
    for method, tot in results.items():
        w.writerow([{**tot, "method": method}[k] for _, k in COLUMNS])
    from dataclasses import asdict

    doc = {
        "model": str(Path(args.model).resolve()),
        "tets": int(mesh.n_tets),
        "up": mesh.up.tolist(),
        "scale": float(mesh.scale),
        "layer_height_mm": lh,
        "params": asdict(params),
        "totals": results,
        "timings_s": timings,
    }
    with atomic_dir(out) as tmp:
        atomic_write(tmp / "compare.md", md)
        atomic_write(tmp / "compare.csv", buf.getvalue())
        atomic_write(tmp / "compare.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
        for method, rows in tables.items():
            atomic_write(tmp / f"layers_{method}.csv", _rows_csv(rows))
    if args.json:
        print(json.dumps(doc, indent=2, allow_nan=False))
        return 0
    print(md, end="")
    print(f"\nwritten: {out}/compare.md, compare.csv, compare.json, layers_<method>.csv")
    return 0
