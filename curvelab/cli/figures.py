"""``curvelab figures``: the paper's figures (Figs. 8, 10, 11, 12, Tables 1-2) of run folders.

Reads a run folder (``curvelab slice``), optionally an RBF run (``curvelab optimize``) and a
tables folder (``curvelab tables --out``); plans the toolpath twice for Fig. 8 and measures a
sample of layers for Fig. 11 through :mod:`curvelab.pipeline`; draws with
:func:`curvelab.viz.figures.gallery`. Writes PNG (and SVG/PDF) files into a figures folder.
"""

from __future__ import annotations

import json
from pathlib import Path

from curvelab.cli.common import add_out_args
from curvelab.errors import InputError

__all__ = ["register", "parse_formats"]

TABLES_JSON = "tables.json"


def parse_formats(text: str) -> tuple[str, ...]:
    """``"png,svg"`` -> ``("png", "svg")``; each of png, svg, pdf, at least one."""
    from curvelab.viz.figures import FORMATS

    formats = tuple(f.strip().lower().lstrip(".") for f in text.split(",") if f.strip())
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise InputError(
            f"--formats: expected a comma-separated list of {', '.join(FORMATS)}, got {text!r}"
        )
    return formats


def register(sub) -> None:
    p = sub.add_parser(
        "figures",
        help="draw the paper's figures (Figs. 8, 10, 11, 12, Tables 1-2) of run folders",
        description="Fig. 8 (nozzle vectors before/after alpha, beta) and Fig. 11 (S_V/C_V on "
        "a layer) from RUN_DIR; Fig. 10 (weight field and centres) from --rbf; Fig. 12 "
        "(geodesic against RBF layers) from both; the Table 1/2 bars from --tables.",
    )
    p.add_argument("run", metavar="RUN_DIR", help="run folder written by 'curvelab slice'")
    p.add_argument(
        "--rbf",
        default=None,
        metavar="RUN_DIR",
        help="folder written by 'curvelab optimize' (its field and design.json)",
    )
    p.add_argument(
        "--tables",
        default=None,
        metavar="DIR",
        help=f"folder written by 'curvelab tables --out' (its {TABLES_JSON})",
    )
    p.add_argument(
        "--formats", default="png,svg", help="comma-separated: png, svg, pdf (default png,svg)"
    )
    p.add_argument("--dpi", type=int, default=300, help="PNG resolution (default 300)")
    p.add_argument(
        "--alpha",
        type=float,
        default=0.35,
        help="Fig. 8 'after' alpha of Eq. 12 ('before' is the plain layer normal; default 0.35)",
    )
    p.add_argument("--beta", type=float, default=0.65, help="Fig. 8 'after' beta (default 0.65)")
    p.add_argument(
        "--auto",
        action="store_true",
        help="Fig. 8 'after': search alpha (beta = 1 - alpha) for the fewest collisions (slow)",
    )
    p.add_argument("--no-toolpath", action="store_true", help="leave out Fig. 8 (the slow one)")
    p.add_argument(
        "--metric-layers",
        type=int,
        default=12,
        help="Fig. 11: layers measured, evenly spread; the riskiest is drawn (default 12)",
    )
    add_out_args(p, "figures folder")
    p.set_defaults(func=cmd_figures)


def _read_tables(folder) -> dict:
    path = Path(folder) / TABLES_JSON
    if not path.is_file():
        raise InputError(
            f"--tables: no {TABLES_JSON} (write it with 'curvelab tables --out')", str(folder)
        )
    try:
        result = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"--tables: unreadable {TABLES_JSON} ({exc})", str(path)) from None
    if not isinstance(result, dict) or not isinstance(result.get("models"), list):
        raise InputError(f"--tables: {TABLES_JSON} has no 'models' list", str(path))
    return result


def _read_design(folder):
    from curvelab.rbf import RBFDesign

    path = Path(folder) / "design.json"
    if not path.is_file():
        raise InputError(
            "--rbf: no design.json (an RBF run comes from 'curvelab optimize')", str(folder)
        )
    return RBFDesign.from_json(path.read_text())


def _inputs(args) -> dict:
    """Everything :func:`curvelab.viz.figures.gallery` draws, read and computed from ``args``."""
    from curvelab import pipeline
    from curvelab.folders.run import read_run
    from curvelab.progress import progress
    from curvelab.toolpath import ToolpathParams

    geo = read_run(args.run)
    kw = {"mesh": geo.mesh, "geodesic": geo.field, "layer_height": geo.layer_height}
    if args.rbf is not None:
        rbf = read_run(args.rbf)
        if rbf.mesh.n_tets != geo.mesh.n_tets or rbf.mesh.n_vertices != geo.mesh.n_vertices:
            raise InputError(
                f"--rbf: its model has {rbf.mesh.n_tets} tets, RUN_DIR's {geo.mesh.n_tets}: "
                "give two runs of the same model",
                str(args.rbf),
            )
        # Fig. 12 compares both fields at the RBF run's dF
        kw.update(rbf=rbf.field, design=_read_design(args.rbf), layer_height=rbf.layer_height)
    if args.tables is not None:
        kw["tables"] = _read_tables(args.tables)
    if args.metric_layers < 1:
        raise InputError(f"--metric-layers: expected at least 1, got {args.metric_layers}")
    layers = geo.layers()
    step = max(1, len(layers) // args.metric_layers)
    kw["metrics"] = pipeline.evaluate_metrics(geo.mesh, geo.field, layers[::step], progress=None)
    if not args.no_toolpath:
        before = pipeline.plan_toolpath(
            geo.mesh, layers, ToolpathParams(alpha=0.0, beta=1.0), progress=progress
        )
        after = pipeline.plan_toolpath(
            geo.mesh,
            layers,
            ToolpathParams(alpha=args.alpha, beta=args.beta),
            orient="auto" if args.auto else "fixed",
            progress=progress,
        )
        kw["toolpaths"] = (before, after)
    return kw


def cmd_figures(args) -> int:
    from curvelab.outputs import atomic_dir
    from curvelab.viz.figures import gallery

    formats = parse_formats(args.formats)
    if not 50 <= args.dpi <= 2400:
        raise InputError(f"--dpi: expected 50 to 2400, got {args.dpi}")
    inputs = [p for p in (args.run, args.rbf, args.tables) if p is not None]
    kw = _inputs(args)
    with atomic_dir(args.out, kind="figures", inputs=inputs, overwrite=args.overwrite) as tmp:
        written = gallery(tmp, formats=formats, dpi=args.dpi, **kw)
    skipped = written.pop("skipped")
    for stem, paths in written.items():
        print(f"{stem}: " + ", ".join(p.name for p in paths))
    for stem, why in skipped.items():
        print(f"{stem}: skipped ({why})")
    print(f"{len(written)} figures -> {args.out}")
    return 0
