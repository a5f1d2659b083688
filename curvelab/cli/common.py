"""Helpers shared by the subcommands: model and output options, run folders."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from curvelab.errors import InputError
from curvelab.field import Field
from curvelab.tetmesh import TetMesh

__all__ = [
    "add_model_args",
    "add_out_args",
    "check_output_file",
    "load_model_from_args",
    "load_run",
    "join_up_values",
]


def join_up_values(argv: list[str]) -> list[str]:
    """``--up -z`` as the help writes it: argparse would take ``-z`` for an option, so the
    value is joined to its flag (``--up=-z``) before parsing."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a == "--up" and i + 1 < len(argv) and argv[i + 1][:1] == "-" and argv[i + 1] != "--":
            out.append(f"--up={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def add_model_args(p) -> None:
    """``MODEL`` plus ``--up``, ``--scale``, ``--target-tets``."""
    p.add_argument(
        "model",
        metavar="MODEL",
        help="tet mesh (.tet .mesh .msh .vtu .vtk) or closed surface (.stl .obj .off .ply)",
    )
    p.add_argument(
        "--up", default="+z", help="build direction: +x -y +z ... or 'x,y,z' (default +z)"
    )
    p.add_argument(
        "--scale", type=float, default=1.0, help="factor applied to the coordinates (result in mm)"
    )
    p.add_argument(
        "--target-tets",
        type=int,
        default=None,
        help="approximate tet count when tetrahedralising a surface",
    )
    p.add_argument(
        "--mesher",
        choices=("tetgen", "ftetwild"),
        default="tetgen",
        help="tetrahedraliser for surfaces: tetgen (keeps the surface; needs it closed and "
        "manifold) or ftetwild (fTetWild: open, self-intersecting, non-manifold surfaces)",
    )
    p.add_argument(
        "--max-tets",
        type=int,
        default=None,
        help="raise the limit on --target-tets (default 5,000,000: a bound on work)",
    )


def load_model_from_args(args) -> TetMesh:
    from curvelab.io import load_model

    if args.target_tets is not None and args.target_tets < 100:
        raise InputError(f"--target-tets: expected at least 100, got {args.target_tets}")
    kw = {} if getattr(args, "max_tets", None) is None else {"max_tets": args.max_tets}
    kw["mesher"] = getattr(args, "mesher", "tetgen")
    mesh = load_model(args.model, up=args.up, scale=args.scale, target_tets=args.target_tets, **kw)
    for line in input_hints(mesh, getattr(args, "layer_height", None)):
        print(f"curvelab: warning: {line}", file=sys.stderr)
    return mesh


#: a part shorter than this many layers is most likely in metres or unit-scaled
MIN_LAYERS_HINT = 10


def input_hints(mesh: TetMesh, layer_height=None) -> list[str]:
    """Warnings for inputs that are valid but probably not what the user meant."""
    from curvelab import params as P

    lh = P.LAYER_HEIGHT if layer_height is None else float(layer_height)
    hints = []
    height = float(mesh.height.max()) if mesh.n_vertices else 0.0
    if lh > 0 and height < MIN_LAYERS_HINT * lh:
        size = float(np.max(mesh.V.max(0) - mesh.V.min(0)))
        guess = 100.0 / size if size > 0 else 1.0
        hints.append(
            f"{mesh.source}: the part is only {height:.3g} mm tall along up "
            f"({height / lh:.3g} layers of {lh:g} mm); is it in metres or unit-scaled? "
            f"coordinates are read as mm: use --scale (e.g. --scale {guess:.3g} for a "
            f"100 mm part)"
        )
    too_many = lh > 0 and height / lh > P.MAX_LAYERS  # the slicer refuses it: no warning first
    if layer_height is not None and not (P.H_MIN <= lh <= P.H_MAX) and not too_many:
        hints.append(
            f"--layer-height {lh:g} mm is outside the printable range [{P.H_MIN:g}, "
            f"{P.H_MAX:g}] mm (paper §3.1.3); the thickness checks will flag most layers"
        )
    return hints


def load_run(run_dir) -> tuple[TetMesh, Field, dict]:
    """Mesh, field and summary of a run folder (:func:`curvelab.folders.run.load_run`)."""
    from curvelab.folders.run import load_run as _load

    return _load(run_dir)


def add_out_args(p, what: str = "output folder") -> None:
    """``--out DIR`` and ``--overwrite``."""
    p.add_argument(
        "--out",
        required=True,
        help=f"{what} (written atomically; replaces only a folder curvelab wrote)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace --out even if curvelab did not write it (never the command's inputs)",
    )


def check_output_file(path, suffix: str, option: str) -> Path:
    """Check an output file name before any work: the suffix, and that its folder exists and is
    writable. Returns it as a Path."""
    import os

    p = Path(path)
    if p.is_dir():
        raise InputError(f"{option}: {str(p)!r} is a folder; give a file name ending in {suffix}")
    if p.suffix.lower() != suffix:
        raise InputError(f"{option}: expected a file name ending in {suffix}, got {str(p)!r}")
    parent = p.parent
    if not parent.is_dir():
        raise InputError(f"{option}: folder {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{option}: folder {str(parent)!r} is not writable")
    return p
