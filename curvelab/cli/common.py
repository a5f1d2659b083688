"""Helpers shared by the subcommands: model options, run folders."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from curvelab.errors import InputError
from curvelab.field import Field, gradient_operator
from curvelab.tetmesh import TetMesh, parse_up

__all__ = ["add_model_args", "load_model_from_args", "load_run", "RUN_MODEL", "RUN_SUMMARY"]

RUN_MODEL = "model.tet"  # the (scaled, validated) tet mesh a run was computed on
RUN_SUMMARY = "summary.json"
RUN_FIELD = "field.vtu"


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


def load_model_from_args(args) -> TetMesh:
    from curvelab.io import load_model

    if args.target_tets is not None and args.target_tets < 100:
        raise InputError(f"--target-tets: expected at least 100, got {args.target_tets}")
    return load_model(args.model, up=args.up, scale=args.scale, target_tets=args.target_tets)


def load_run(run_dir) -> tuple[TetMesh, Field, dict]:
    """Mesh, field and summary of a folder written by ``curvelab slice`` (or ``optimize``).

    The mesh comes from the run's own ``model.tet`` (already scaled), so a run folder is
    self-contained; the field is ``phi`` (and ``weight`` when present) from ``field.vtu``.
    """
    from curvelab.io import read_tet

    run = Path(run_dir)
    if not run.is_dir():
        raise InputError(
            "not a run folder (expected a folder written by 'curvelab slice')", str(run)
        )
    for name in (RUN_SUMMARY, RUN_MODEL, RUN_FIELD):
        if not (run / name).is_file():
            raise InputError(f"run folder lacks {name}", str(run))
    try:
        summary = json.loads((run / RUN_SUMMARY).read_text())
    except json.JSONDecodeError as exc:
        raise InputError(
            f"unreadable JSON ({exc.msg} at line {exc.lineno})", str(run / RUN_SUMMARY)
        ) from None
    V, T = read_tet(run / RUN_MODEL)
    model = summary.get("model", {})
    mesh = TetMesh(
        V=V,
        T=T,
        up=parse_up(model.get("up", "+z")),
        scale=float(model.get("scale", 1.0)),
        source=model.get("source", RUN_MODEL),
    )
    import meshio

    fm = meshio.read(run / RUN_FIELD)
    if "phi" not in fm.point_data or len(fm.point_data["phi"]) != mesh.n_vertices:
        raise InputError("field.vtu has no 'phi' point data matching model.tet", str(run))
    phi = np.asarray(fm.point_data["phi"], dtype=float)
    weight = np.ones(mesh.n_tets)
    if "weight" in fm.cell_data:
        weight = np.asarray(fm.cell_data["weight"][0], dtype=float)
    H = (
        np.asarray(fm.cell_data["H"][0], dtype=float)
        if "H" in fm.cell_data
        else np.zeros((mesh.n_tets, 3))
    )
    G, _ = gradient_operator(mesh.V, mesh.T)
    field = Field(
        phi=phi,
        H=H,
        grad=(G @ phi).reshape(-1, 3),
        method=summary.get("method", "geodesic"),
        base=np.flatnonzero(np.asarray(fm.point_data.get("base", np.zeros(len(phi))))).astype(
            np.int64
        ),
        weight=weight,
    )
    return mesh, field, summary
