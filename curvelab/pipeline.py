"""The slicing pipeline as one plain function: model -> field -> layers (with timings).

Used by the command line, the notebooks and the benchmarks so that all of them run the same
steps with the same defaults.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from curvelab.errors import InputError
from curvelab.field import Field, FieldSolver, planar_field
from curvelab.layers import Layer, layer_values, slice_field
from curvelab.tetmesh import TetMesh, find_base

__all__ = ["SliceParams", "SliceResult", "slice_model", "field_for", "METHODS"]

METHODS = ("planar", "geodesic")


@dataclass(frozen=True, kw_only=True)
class SliceParams:
    """Slicing parameters (DESIGN.md defaults)."""

    method: str = "geodesic"  # "planar" | "geodesic"
    layer_height: float = 0.5  # dF, nominal layer height, mm
    base_tol: float = 0.5  # base vertices: surface vertices within this of the platform, mm
    t_factor: float = 2.0  # heat time step t = (t_factor * mean edge)^2 (see field.py)

    def __post_init__(self):
        if self.method not in METHODS:
            raise InputError(f"method: expected one of {', '.join(METHODS)}, got {self.method!r}")
        if not (np.isfinite(self.layer_height) and self.layer_height > 0):
            raise InputError(f"layer-height: must be > 0 mm, got {self.layer_height}")
        if not (np.isfinite(self.base_tol) and self.base_tol >= 0):
            raise InputError(f"base-tol: must be >= 0 mm, got {self.base_tol}")
        if not (np.isfinite(self.t_factor) and self.t_factor > 0):
            raise InputError(f"t-factor: must be > 0, got {self.t_factor}")


@dataclass(frozen=True, eq=False)
class SliceResult:
    mesh: TetMesh
    field: Field
    layers: list[Layer]
    params: SliceParams
    timings: dict = field(default_factory=dict)

    def thickness_stats(self) -> dict:
        th = np.concatenate([layer.thickness for layer in self.layers]) if self.layers else []
        if len(th) == 0:
            return {}
        return {
            "min_mm": float(np.min(th)),
            "median_mm": float(np.median(th)),
            "mean_mm": float(np.mean(th)),
            "max_mm": float(np.max(th)),
            "p05_mm": float(np.percentile(th, 5)),
            "p95_mm": float(np.percentile(th, 95)),
        }


def field_for(mesh: TetMesh, params: SliceParams, base: np.ndarray | None = None) -> Field:
    """The field of ``params.method`` on ``mesh``."""
    if base is None:
        base = find_base(mesh, params.base_tol)
    if params.method == "planar":
        return planar_field(mesh, base)
    return FieldSolver(mesh, base, t_factor=params.t_factor).field()


def slice_model(
    mesh: TetMesh, params: SliceParams = SliceParams(), *, progress=None
) -> SliceResult:
    """Field and curved layers of ``mesh``; ``timings`` holds seconds per step."""
    timings = {}
    t0 = time.perf_counter()
    base = find_base(mesh, params.base_tol)
    f = field_for(mesh, params, base)
    timings["field_s"] = time.perf_counter() - t0
    if not np.all(np.isfinite(f.phi)):
        raise InputError(
            f"field: {int((~np.isfinite(f.phi)).sum())} values are not finite", mesh.source
        )
    t0 = time.perf_counter()
    values = layer_values(f.phi, params.layer_height)
    layers = slice_field(mesh, f.phi, values, grad=f.grad, progress=progress)
    timings["layers_s"] = time.perf_counter() - t0
    return SliceResult(mesh=mesh, field=f, layers=layers, params=params, timings=timings)
