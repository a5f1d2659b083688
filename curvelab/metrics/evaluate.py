"""The evaluation driver: per-layer table, totals, and the work split over layers (§2.5, §3.1.3).

:func:`evaluate_layers` validates its input, cuts the layers into chunks of consecutive layers,
runs each chunk (remeshing, curvature, the volumetric errors inside the chunk) here or in a
process pool, joins the volumetric errors across chunk boundaries, and builds one row per layer.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from curvelab.errors import InputError
from curvelab.executors import check_workers, map_runs, runs_of
from curvelab.layers import Layer
from curvelab.meshops import face_islands, face_normals, tet_gradient
from curvelab.metrics.curvature import curvedness, high_risk, principal_curvatures, shape_index
from curvelab.metrics.overhang import Overhang, overhang
from curvelab.metrics.params import MetricParams
from curvelab.metrics.volume import volumetric_error, volumetric_errors
from curvelab.params import H_MAX, H_MIN
from curvelab.remesh import MIN_FACES, canonical_layer
from curvelab.tetmesh import TetMesh

__all__ = ["thickness_stats", "LayerRow", "LayerMetrics", "evaluate_layers", "row_fields"]


def thickness_stats(thickness: np.ndarray, h_min: float = H_MIN, h_max: float = H_MAX) -> dict:
    """Min / median / max local thickness (mm) and the counts outside ``[h_min, h_max]``.

    Non-finite values are left out and counted as ``n_undefined``; with no finite value the
    statistics are 0.0 (never NaN).
    """
    t = np.asarray(thickness, dtype=np.float64).ravel()
    fin = np.isfinite(t)
    tf = t[fin]
    if len(tf) == 0:
        return dict(
            min=0.0, median=0.0, max=0.0, n_thin=0, n_thick=0, n_undefined=int((~fin).sum())
        )
    return dict(
        min=float(tf.min()),
        median=float(np.median(tf)),
        max=float(tf.max()),
        n_thin=int((tf < h_min).sum()),
        n_thick=int((tf > h_max).sum()),
        n_undefined=int((~fin).sum()),
    )


# --------------------------------------------------------------------------------------------
# Per-layer table and totals


@dataclass(frozen=True)
class LayerRow:
    """One row of the per-layer table. ``H_V`` of row k is the error between layers k-1 and k
    (0 for the first layer); ``flags`` joins ``high_risk``, ``volume_error``, ``thickness`` and
    ``degenerate`` with ``|``."""

    index: int
    value: float
    area: float  # mm^2 (remeshed layer)
    n_vertices: int
    n_faces: int
    n_islands: int
    H_K: int
    high_risk_area: float  # mm^2, vertex areas of the H_K vertices (density-independent)
    H_V: float  # mm^3
    max_C_V: float
    thickness_min: float  # mm
    thickness_median: float  # mm
    thickness_max: float  # mm
    n_thin: int
    n_thick: int
    n_thickness_violations: int
    erroneous: bool
    degenerate: bool
    flags: str
    note: str


@dataclass(frozen=True, eq=False)
class LayerMetrics:
    """Metrics of one sliced model: the per-layer table, totals and per-vertex data for plots.

    Attributes
    ----------
    params : MetricParams
    rows : tuple of LayerRow, one per layer in slicing order
    layers : tuple of Layer, the (remeshed) layers the numbers were measured on
    shape_index, curvedness : tuple of (k,) float64 per layer, S_V and C_V per vertex
    high_risk : tuple of (k,) bool per layer
    overhang : Overhang
    timings : dict, seconds per stage (remesh, curvature, volume, overhang, total)
    """

    params: MetricParams
    rows: tuple
    layers: tuple
    shape_index: tuple
    curvedness: tuple
    high_risk: tuple
    overhang: Overhang
    timings: dict = field(default_factory=dict)

    @property
    def V_O(self) -> int:
        return int(self.overhang.count)

    @property
    def V_U(self) -> int:
        return int(sum(r.H_K for r in self.rows))

    @property
    def VE(self) -> float:
        return float(sum(r.H_V for r in self.rows))

    @property
    def S_E(self) -> int:
        return int(sum(r.erroneous for r in self.rows))

    def to_rows(self) -> list[dict]:
        """The per-layer table as plain dicts (CSV / JSON ready)."""
        return [asdict(r) for r in self.rows]

    def totals(self) -> dict:
        """Totals as a plain dict of numbers (JSON ready)."""
        th = [np.asarray(lay.thickness, dtype=float).ravel() for lay in self.layers]
        ts = thickness_stats(
            np.concatenate(th) if th else np.zeros(0), self.params.h_min, self.params.h_max
        )
        return {
            "n_layers": len(self.rows),
            "V_O": self.V_O,
            "overhang_area_mm2": float(self.overhang.area),
            "V_U": self.V_U,
            "high_risk_area_mm2": float(sum(r.high_risk_area for r in self.rows)),
            "VE_mm3": self.VE,
            "S_E": self.S_E,
            "n_degenerate": int(sum(r.degenerate for r in self.rows)),
            "n_vertices": int(sum(r.n_vertices for r in self.rows)),
            "n_thickness_violations": int(sum(r.n_thickness_violations for r in self.rows)),
            "thickness_min_mm": ts["min"],
            "thickness_median_mm": ts["median"],
            "thickness_max_mm": ts["max"],
            "max_C_V": float(max((r.max_C_V for r in self.rows), default=0.0)),
            "curvature_length_mm": float(self.params.curvature_length),
            "target_edge_mm": float(self.params.target_edge),
        }


def _field_parts(mesh: TetMesh, field_or_phi):
    phi = getattr(field_or_phi, "phi", field_or_phi)
    phi = np.asarray(phi, dtype=np.float64)
    if phi.shape != (mesh.n_vertices,):
        raise InputError(f"field.phi: expected shape ({mesh.n_vertices},), got {phi.shape}")
    if not np.all(np.isfinite(phi)):
        raise InputError(f"field.phi: {int((~np.isfinite(phi)).sum())} values are not finite")
    grad = getattr(field_or_phi, "grad", None)
    if grad is None or np.shape(grad) != (mesh.n_tets, 3):
        grad = tet_gradient(mesh.V, mesh.T, phi)
    base = getattr(field_or_phi, "base", None)
    if base is not None and len(base) == 0:
        base = None  # a field always has its base; an empty one means "not recorded"
    return phi, np.asarray(grad, dtype=np.float64), base


def _vertex_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """A third of the incident triangle areas per vertex, mm^2."""
    if not len(F):
        return np.zeros(len(V))
    a = face_normals(V, F)[1]
    # corner 0 of every face, then corner 1, then 2: the order of three np.add.at passes
    return np.bincount(F.T.ravel(), weights=np.tile(a / 3.0, 3), minlength=len(V))


@dataclass(frozen=True, eq=False)
class _Part:
    layer: Layer
    degenerate: bool
    note: str
    S: np.ndarray
    C: np.ndarray
    risk: np.ndarray
    ok: np.ndarray
    n_islands: int
    area: float  # mm^2 of the measured layer (0 without faces)
    t_remesh: float
    t_curv: float


def _layer_part(layer: Layer, params: MetricParams) -> _Part:
    """Remeshing and curvature of one layer (the per-layer, parallelisable part)."""
    from curvelab.remesh import _remesh_with_islands

    t = time.process_time()
    islands = None
    if params.remesh:
        lay, why, islands = _remesh_with_islands(
            layer, params.target_edge, params.remesh_iterations, params.remesh_feature_deg, None
        )
    else:
        lay, why = canonical_layer(layer), None
    t_remesh = time.process_time() - t
    t = time.process_time()
    note = why or ""
    k1, k2, ok = principal_curvatures(
        lay.V,
        lay.F,
        lay.normals,
        ring=params.curvature_ring,
        radius=params.curvature_radius,
        method=params.curvature_method,
    )
    S = shape_index(k1, k2, planar_tol=params.planar_tol)
    C = curvedness(k1, k2, length=params.curvature_length)
    area = lay.area if len(lay.F) else 0.0
    is_deg = why is not None or len(lay.F) < MIN_FACES or not area > 0
    if not is_deg and not ok.any():
        is_deg, note = True, "no curvature fit at any vertex"
    if is_deg and not note:
        note = f"{len(lay.F)} triangles, area {area:.3g} mm^2"
    R = high_risk(S, C, sv_max=params.sv_max, cv_min=params.cv_min) & ok
    if is_deg:  # curvature at sub-target resolution is not meaningful: count nothing
        R = np.zeros(len(lay.V), dtype=bool)
    if islands is None:
        islands = face_islands(np.asarray(lay.F, dtype=np.int64))
    n_isl = int(islands.max()) + 1 if len(islands) else 0
    t_curv = time.process_time() - t
    return _Part(lay, is_deg, note, S, C, R, ok, n_isl, float(area), t_remesh, t_curv)


def _chunk(layers: list, params: MetricParams):
    """Parts of consecutive layers and the volumetric errors of the pairs inside the chunk."""
    parts = [_layer_part(lay, params) for lay in layers]
    t = time.process_time()
    hv = volumetric_errors(
        [p.layer for p in parts], params.boundary_spacing, max_gap=params.max_gap
    )
    return parts, hv, time.process_time() - t


def _check_inputs(params, workers, layers) -> tuple[MetricParams, list]:
    """The validated parameters and layers of :func:`evaluate_layers`."""
    params = MetricParams() if params is None else params
    if not isinstance(params, MetricParams):
        raise InputError(f"params: expected MetricParams, got {type(params).__name__}")
    check_workers(workers)
    layers = list(layers)
    for k, lay in enumerate(layers):
        if not isinstance(lay, Layer):
            raise InputError(f"layers[{k}]: expected a Layer, got {type(lay).__name__}")
    return params, layers


def _join_volume_errors(results: list, params: MetricParams) -> tuple[list[float], float]:
    """H_V per layer (0 for the first) from the chunks' own pairs and the pairs across chunk
    boundaries; and the CPU seconds of all of them."""
    HV = [0.0]
    t_vol = sum(tv for _, _, tv in results)
    for ci, (ps, hv, _) in enumerate(results):
        if ci > 0:  # the pair across the chunk boundary
            tv = time.process_time()
            HV.append(
                volumetric_error(
                    results[ci - 1][0][-1].layer,
                    ps[0].layer,
                    params.boundary_spacing,
                    max_gap=params.max_gap,
                )
            )
            t_vol += time.process_time() - tv
        HV.extend(hv)
    n = sum(len(ps) for ps, _, _ in results)
    return HV[:n], t_vol


def _layer_row(part: _Part, hv: float, params: MetricParams) -> LayerRow:
    """The table row of one measured layer with its volumetric error ``hv`` (mm^3)."""
    lay = part.layer
    ts = thickness_stats(lay.thickness, params.h_min, params.h_max)
    F = np.asarray(lay.F, dtype=np.int64)
    risk_area = float(_vertex_areas(lay.V, F)[part.risk].sum()) if part.risk.any() else 0.0
    if params.remesh:
        hk = int(part.risk.sum())
    else:  # vertices an isotropic mesh at target_edge would have there (density-free)
        hk = int(round(risk_area / (0.5 * math.sqrt(3.0) * params.target_edge**2)))
    hv = float(hv)
    err = hk > params.max_high_risk or hv > params.max_volume_error
    flags = [
        name
        for name, on in (
            ("high_risk", hk > params.max_high_risk),
            ("volume_error", hv > params.max_volume_error),
            ("thickness", ts["n_thin"] + ts["n_thick"] > 0),
            ("degenerate", part.degenerate),
        )
        if on
    ]
    return LayerRow(
        index=int(lay.index),
        value=float(lay.value),
        area=part.area,
        n_vertices=int(len(lay.V)),
        n_faces=int(len(F)),
        n_islands=part.n_islands,
        H_K=hk,
        high_risk_area=risk_area,
        H_V=hv,
        max_C_V=0.0 if part.degenerate else _max_or0(part.C[part.ok]),
        thickness_min=ts["min"],
        thickness_median=ts["median"],
        thickness_max=ts["max"],
        n_thin=ts["n_thin"],
        n_thick=ts["n_thick"],
        n_thickness_violations=ts["n_thin"] + ts["n_thick"],
        erroneous=bool(err),
        degenerate=bool(part.degenerate),
        flags="|".join(flags),
        note=part.note,
    )


def evaluate_layers(
    mesh: TetMesh,
    field,
    layers,
    params: MetricParams | None = None,
    *,
    workers: int = 1,
    progress=None,
) -> LayerMetrics:
    """All manufacturability metrics of a sliced model.

    Parameters
    ----------
    mesh : TetMesh
    field : curvelab.field.Field or (n,) array
        The fabrication field; ``phi`` is used for the printing direction (``grad`` when the
        field carries it) and ``base`` for the platform vertices when present.
    layers : sequence of Layer, in slicing order (adjacent entries are adjacent layers)
    params : MetricParams, optional (None: the defaults)
    workers : int
        Processes for the per-layer work (remeshing, curvature, volumetric error); 1 runs
        everything here. Results do not depend on it.
    progress : bool, optional
        Progress bar on stderr (None: only on a terminal).

    Returns
    -------
    LayerMetrics
        Degenerate layers (too small to remesh, no faces, rejected by the remesher, no curvature
        fit anywhere) are kept in the table with ``degenerate`` set and count no high-risk
        vertices; nothing in the result is NaN. ``timings`` (seconds): ``remesh``,
        ``curvature``, ``volume`` and ``overhang`` are CPU seconds of work summed over the
        layers (in whichever process ran them; CPU time, so that a busy machine does not
        inflate them); ``layers_wall`` and ``total`` are wall-clock.
    """
    params, layers = _check_inputs(params, workers, layers)
    t0 = time.perf_counter()
    _, grad, base = _field_parts(mesh, field)
    timings = {}

    t = time.perf_counter()
    # consecutive runs of layers, here or on forked workers, in order
    runs = runs_of(layers, workers)
    results = map_runs(_chunk, runs, params, workers=workers, progress=progress, desc="metrics")
    parts = [p for ps, _, _ in results for p in ps]
    HV, t_vol = _join_volume_errors(results, params)
    timings["remesh"] = float(sum(p.t_remesh for p in parts))
    timings["curvature"] = float(sum(p.t_curv for p in parts))
    timings["volume"] = float(t_vol)
    timings["layers_wall"] = time.perf_counter() - t

    t = time.process_time()
    ov = overhang(mesh, grad, overhang_deg=params.overhang_deg, base=base, base_tol=params.base_tol)
    timings["overhang"] = time.process_time() - t
    rows = [_layer_row(part, hv, params) for part, hv in zip(parts, HV, strict=True)]
    timings["total"] = time.perf_counter() - t0
    return LayerMetrics(
        params=params,
        rows=tuple(rows),
        layers=tuple(p.layer for p in parts),
        shape_index=tuple(p.S for p in parts),
        curvedness=tuple(p.C for p in parts),
        high_risk=tuple(p.risk for p in parts),
        overhang=ov,
        timings=timings,
    )


def _max_or0(x: np.ndarray) -> float:
    x = np.asarray(x)
    x = x[np.isfinite(x)]
    return float(x.max()) if len(x) else 0.0


def row_fields() -> list[str]:
    """Column names of the per-layer table, in order."""
    return [f.name for f in fields(LayerRow)]
