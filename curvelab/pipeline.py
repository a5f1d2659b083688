"""The one path through the stages: model -> field -> layers -> metrics -> toolpath -> machine.

Each function takes and returns the stage objects (``TetMesh``, ``Field``, ``Layer`` lists,
``LayerMetrics``, :class:`ToolpathResult`) and never prints or writes files: the command line,
the notebooks, the benchmarks and the 3D browsers all call these, so they run the same steps
with the same defaults. Reading and writing the folders lives in :mod:`curvelab.folders`.

>>> from curvelab import pipeline                                    # doctest: +SKIP
>>> mesh = pipeline.load_model("data/ring_genus1.tet")               # doctest: +SKIP
>>> sliced = pipeline.slice_model(mesh)                              # doctest: +SKIP
>>> tp = pipeline.plan_toolpath(mesh, sliced.layers, ToolpathParams())  # doctest: +SKIP
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import numpy as np

from curvelab import params as P
from curvelab.errors import InputError
from curvelab.field import Field, FieldSolver, planar_field
from curvelab.layers import Layer, layer_values, slice_field
from curvelab.tetmesh import TetMesh, find_base

__all__ = [
    "METHODS",
    "SliceParams",
    "SliceResult",
    "ToolpathResult",
    "load_model",
    "field_for",
    "layers_of",
    "slice_model",
    "evaluate_metrics",
    "rbf_params",
    "rbf_field",
    "Comparison",
    "compare_methods",
    "plan_toolpath",
    "toolpath_gcode",
    "gcode_program",
]

METHODS = ("planar", "geodesic")  # fields slice_model computes itself
FIELD_METHODS = METHODS + ("rbf",)  # "rbf": the field comes from curvelab.optimize


@dataclass(frozen=True, kw_only=True)
class SliceParams:
    """Slicing parameters (DESIGN.md defaults)."""

    method: str = "geodesic"  # "planar" | "geodesic" | "rbf" (field from the optimiser)
    layer_height: float = P.LAYER_HEIGHT  # dF, nominal layer height, mm
    base_tol: float = P.BASE_TOL  # base vertices: surface vertices within this of the platform
    t_factor: float = P.T_FACTOR  # heat time step t = (t_factor * mean edge)^2 (see field.py)
    heat_refine: int = P.HEAT_REFINE  # refinement steps of the heat direction (0: one solve)
    max_layers: int = P.MAX_LAYERS  # refuse a slicing into more layers than this
    solver: str = "auto"  # linear solver of the field (curvelab.field.SOLVERS)

    def __post_init__(self):
        P.check_choice("method", self.method, FIELD_METHODS)
        P.check("layer-height", self.layer_height, gt=0, unit="mm")
        P.check("base-tol", self.base_tol, ge=0, unit="mm")
        P.check("t-factor", self.t_factor, gt=0, le=1e3)
        P.check("heat-refine", self.heat_refine, ge=0, le=1000, integer=True)
        P.check("max-layers", self.max_layers, ge=1, integer=True)
        from curvelab.field import SOLVERS

        P.check_choice("solver", self.solver, ("auto", *SOLVERS))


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


def load_model(
    path, *, up="+z", scale: float = 1.0, target_tets: int | None = None, **kw
) -> TetMesh:
    """A validated :class:`TetMesh` from a volume mesh or a surface (see
    :func:`curvelab.io.load_model`; ``kw``: ``mesher``, ``max_tets``)."""
    from curvelab.io import load_model as _load

    return _load(path, up=up, scale=scale, target_tets=target_tets, **kw)


def field_for(mesh: TetMesh, params: SliceParams, base: np.ndarray | None = None) -> Field:
    """The field of ``params.method`` on ``mesh``."""
    if params.method not in METHODS:
        raise InputError(
            f"method {params.method!r}: the RBF field comes from the optimiser "
            "('curvelab optimize', or 'curvelab plan --method rbf')"
        )
    if base is None:
        base = find_base(mesh, params.base_tol)
    if params.method == "planar":
        return planar_field(mesh, base)
    solver = FieldSolver(
        mesh, base, t_factor=params.t_factor, solver=params.solver, one_off=True,
        refine=params.heat_refine,
    )  # fmt: skip
    return solver.field()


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
    layers = layers_of(
        mesh, f, params.layer_height, max_layers=params.max_layers, progress=progress
    )
    timings["layers_s"] = time.perf_counter() - t0
    return SliceResult(mesh=mesh, field=f, layers=layers, params=params, timings=timings)


def layers_of(
    mesh: TetMesh,
    field: Field,
    layer_height: float = P.LAYER_HEIGHT,
    *,
    thickness: bool = True,
    max_layers: int = P.MAX_LAYERS,
    progress=None,
) -> list[Layer]:
    """The curved layers of ``field`` every ``layer_height`` mm (§2.4).

    The layer count is estimated before anything is allocated; above ``max_layers`` it is
    refused with a message that says how to raise the limit.
    """
    P.check("layer-height", layer_height, gt=0, unit="mm")
    phi = np.asarray(field.phi, dtype=float)
    if not np.all(np.isfinite(phi)):
        raise InputError(f"field: {int((~np.isfinite(phi)).sum())} values are not finite")
    span = float(phi.max() - phi.min()) if len(phi) else 0.0
    estimate = span / layer_height
    if estimate > max_layers:
        raise InputError(
            f"layer-height: {layer_height:g} mm over a field span of {span:.4g} mm gives "
            f"{estimate:.3g} layers, above the limit of {max_layers} (raise --max-layers to allow)"
        )
    values = layer_values(phi, layer_height)
    return slice_field(mesh, phi, values, grad=field.grad, thickness=thickness, progress=progress)


def evaluate_metrics(mesh: TetMesh, field: Field, layers, params=None, *, workers=1, progress=None):
    """Manufacturability metrics of ``layers`` (§2.5): :class:`curvelab.metrics.LayerMetrics`."""
    from curvelab.metrics import MetricParams, evaluate_layers

    params = MetricParams() if params is None else params
    return evaluate_layers(mesh, field, layers, params, workers=workers, progress=progress)


def rbf_params(slice_params, *, nb=None, pop=None, gens=None, seed: int = 0):
    """The optimiser's parameters (:class:`curvelab.design.OptimizeParams`) for an RBF field at
    ``slice_params``' layer height, base and heat step; budget options left ``None`` keep the
    optimiser's defaults."""
    from curvelab.design import OptimizeParams
    from curvelab.rbf import RBFParams

    budget = {"nb": None if nb is None else (nb, nb), "pop_size": pop, "n_gen": gens}
    return OptimizeParams(
        rbf=RBFParams(layer_height=slice_params.layer_height),
        seed=seed,
        base_tol=slice_params.base_tol,
        t_factor=slice_params.t_factor,
        heat_refine=slice_params.heat_refine,
        **{k: v for k, v in budget.items() if v is not None},
    )


def rbf_field(mesh: TetMesh, params, *, metric_params=None, rerank: int = 24, **kw):
    """An optimised RBF weight field (§3.1): ``(design, field, OptimizeResult)`` from a seeded
    NSGA-II run, chosen by the full metric among ``rerank`` designs and never worse than the
    geodesic field (its field is returned instead; ``result.choice.message`` says which)."""
    from curvelab.optimize import optimize_rbf

    return optimize_rbf(mesh, params, metric_params=metric_params, rerank=rerank, **kw)


@dataclass(frozen=True, eq=False)
class Comparison:
    """Several fields of one model, measured alike: ``metrics`` method -> LayerMetrics,
    ``layers`` method -> list of Layer, ``timings`` method -> seconds per step."""

    metrics: dict
    layers: dict
    timings: dict
    notes: dict = field(default_factory=dict)  # method -> one line (rbf: what was chosen)


def compare_methods(
    mesh: TetMesh,
    methods,
    slice_params: SliceParams,
    metric_params=None,
    *,
    rbf_params=None,
    workers: int = 1,
    progress=None,
    rerank: int = 24,
) -> Comparison:
    """Slice ``mesh`` with each of ``methods`` (planar, geodesic, rbf) at the same layer height
    and measure every result with the same metric (Table 1); the rbf design is chosen by the
    full metric among ``rerank`` designs (:func:`rbf_field`)."""
    from dataclasses import replace

    methods = list(methods)
    for m in methods:
        P.check_choice("methods", m, FIELD_METHODS)
    if len(set(methods)) != len(methods):
        raise InputError(f"methods: {','.join(methods)} names a method twice")
    if "rbf" in methods and rbf_params is None:
        raise InputError("methods: rbf needs the optimiser's parameters (rbf_params)")
    metrics, layers, timings, notes = {}, {}, {}, {}
    for method in methods:
        t0 = time.perf_counter()
        if method == "rbf":
            _, fld, res = rbf_field(mesh, rbf_params, metric_params=metric_params,
                                    rerank=rerank, workers=workers)  # fmt: skip
            notes[method] = res.choice.message
            lay = layers_of(
                mesh, fld, slice_params.layer_height, max_layers=slice_params.max_layers
            )
        else:
            res = slice_model(mesh, replace(slice_params, method=method), progress=progress)
            fld, lay = res.field, res.layers
        t1 = time.perf_counter()
        m = evaluate_metrics(mesh, fld, lay, metric_params, workers=workers, progress=progress)
        metrics[method], layers[method] = m, lay
        timings[method] = {
            "slice": round(t1 - t0, 3),
            **{k: round(v, 3) for k, v in m.timings.items()},
        }
    return Comparison(metrics=metrics, layers=layers, timings=timings, notes=notes)


#: How :func:`plan_toolpath` triangulates the layers it contours.
CONTOUR_MESHES = ("split", "remesh", "raw")


@dataclass(frozen=True, eq=False)
class ToolpathResult:
    """A planned toolpath and what was checked on it.

    Attributes
    ----------
    layers : list of Layer, as contoured (triangulated as ``contour_mesh`` says)
    geometry : curvelab.toolpath.PathGeometry, the contour paths before orientation
    report : dict, contouring counts (``islands``, ``skipped_islands``, ``empty_layers``)
    toolpath : curvelab.toolpath.Toolpath, points, nozzle vectors, E
    params : curvelab.toolpath.ToolpathParams (with the alpha/beta actually used)
    overhang : curvelab.toolpath.OverhangReport at the layer boundaries
    collision : curvelab.collision.CollisionReport or None (not checked)
    orient : curvelab.collision.OrientResult or None (fixed alpha/beta)
    nozzle : curvelab.collision.Nozzle used for the check
    print_time : dict, seconds and mm printing/travelling
    timings : dict, seconds per step
    contour_mesh : str, how the layers were triangulated for contouring (:data:`CONTOUR_MESHES`)
    """

    layers: list
    geometry: object
    report: dict
    toolpath: object
    params: object
    overhang: object
    collision: object
    orient: object
    nozzle: object
    print_time: dict
    floor: float
    timings: dict = field(default_factory=dict)
    repair: object = None  # curvelab.repair.RepairResult with orient="repair"
    contour_mesh: str = "split"

    @property
    def alpha(self) -> float:
        return self.params.alpha

    @property
    def beta(self) -> float:
        return self.params.beta


def plan_toolpath(
    mesh: TetMesh,
    layers,
    params=None,
    *,
    nozzle=None,
    orient: str = "fixed",
    max_violations: int | None = None,
    collision: bool = True,
    contour_mesh: str = "split",
    workers: int = 1,
    progress=None,
) -> ToolpathResult:
    """Contours, nozzle vectors (Eq. 12), extrusion (Eq. 13), overhang and collision checks.

    Parameters
    ----------
    mesh : TetMesh, the part (for the outward normals and the platform)
    layers : list of Layer, as sliced (e.g. read back from a run folder)
    params : curvelab.toolpath.ToolpathParams (``alpha``/``beta`` used with ``orient="fixed"``)
    nozzle : curvelab.collision.Nozzle, optional (default nozzle)
    orient : "fixed" (params' alpha/beta), "auto" (search one alpha, beta = 1 - alpha, for the
        fewest collisions without more overhang violations than ``max_violations``) or
        "repair" (params' alpha/beta, then every colliding point gets the collision-free
        direction nearest to it within the tilt, overhang and turn-rate bounds:
        :func:`curvelab.repair.repair_orientation`; points with none are reported infeasible)
    collision : bool, check the nozzle against the printed material
    contour_mesh : how the layers are triangulated for contouring: "split" (default: faces the
        contour levels cross split down to the line width, the surface unchanged:
        :func:`curvelab.toolpath.layers_for_contours`), "remesh" (isotropic remesh at the line
        width, the earlier default; contours farther from the layer's own) or "raw" (as given)
    workers : processes for the split and the contours, layer by layer (the same paths on any
        number; timed together as ``split_contours_s`` when above 1)
    """
    from curvelab.collision import Nozzle
    from curvelab.executors import check_workers
    from curvelab.toolpath import ToolpathParams, build_toolpath, overhang_check, print_time

    params = ToolpathParams() if params is None else params
    nozzle = Nozzle() if nozzle is None else nozzle
    check_workers(workers)
    P.check_choice("orient", orient, ("fixed", "auto", "repair"))
    P.check_choice("contour_mesh", contour_mesh, CONTOUR_MESHES)
    timings = {}
    layers, geom, report = _contours(mesh, layers, params, contour_mesh, timings, progress,
                                     workers)  # fmt: skip
    floor = float((mesh.V @ mesh.up).min())
    found = None
    if orient == "auto":
        with _timed(timings, "auto_orient_s"):
            found = _auto_orient(mesh, layers, geom, params, nozzle, max_violations, progress)
        params = replace(params, alpha=found.alpha, beta=found.beta)
    with _timed(timings, "orient_extrude_s"):
        tp = build_toolpath(geom, params)
        over = overhang_check(
            layers, mesh, alpha=params.alpha, beta=params.beta, mean_normal_scope=params.mean_normal
        )
    fixed = None
    if orient == "repair":
        with _timed(timings, "repair_s"):
            fixed = _repair(mesh, geom, tp, nozzle, floor)
        tp = fixed.toolpath
    coll = None
    if collision or fixed is not None:
        with _timed(timings, "collision_s"):
            if found is not None:
                coll = found.report
            elif fixed is not None and fixed.report_after is not None:
                coll = fixed.report_after  # the repair's own last check of this toolpath
            else:
                coll = _collisions(mesh, tp, nozzle, floor)
    return ToolpathResult(
        layers=list(layers), geometry=geom, report=report, toolpath=tp, params=params,
        overhang=over, collision=coll, orient=found, nozzle=nozzle,
        print_time=print_time(tp, params), floor=floor, timings=timings, repair=fixed,
        contour_mesh=contour_mesh,
    )  # fmt: skip


@contextmanager
def _timed(timings: dict, key: str):
    t0 = time.perf_counter()
    yield
    timings[key] = time.perf_counter() - t0


def _contours(mesh, layers, params, contour_mesh: str, timings: dict, progress, workers=1):
    """Triangulate for contouring (``contour_mesh``) and contour: ``(layers, geometry, report)``."""
    from curvelab.toolpath import contour_layers, layers_for_contours, plan_geometry

    if contour_mesh == "remesh":
        from curvelab.remesh import remesh_layers

        with _timed(timings, "remesh_s"):
            layers, _ = remesh_layers(layers, params.line_width)
    elif workers != 1:  # split and contour each layer on a worker: one pass, timed together
        with _timed(timings, "split_contours_s"):
            layers, geom, report = contour_layers(
                layers, params, split=contour_mesh == "split", workers=workers, progress=progress
            )
        return _no_empty_toolpath(mesh, layers, geom, report)
    elif contour_mesh == "split":
        with _timed(timings, "split_s"):
            layers = layers_for_contours(layers, params)
    with _timed(timings, "contours_s"):
        geom, report = plan_geometry(layers, params, progress=progress)
    return _no_empty_toolpath(mesh, layers, geom, report)


def _no_empty_toolpath(mesh, layers, geom, report):
    if len(geom) == 0:
        raise InputError(f"no toolpath: {len(layers)} layers gave no contour", mesh.source)
    return layers, geom, report


def _auto_orient(mesh, layers, geom, params, nozzle, max_violations, progress):
    from curvelab.collision import auto_orient

    return auto_orient(
        geom,
        nozzle,
        layers=layers,
        mesh=mesh,
        params=replace(params, alpha=0.0, beta=1.0),
        max_violations=max_violations,
        progress=progress,
    )


def _repair(mesh, geom, tp, nozzle, floor: float):
    from curvelab.repair import path_frames, repair_orientation

    normals, outward = path_frames(geom, tp, mesh)
    return repair_orientation(tp, nozzle, up=mesh.up, floor=floor, normals=normals, outward=outward)


def _collisions(mesh, tp, nozzle, floor: float):
    from curvelab.collision import PrintedPart, check_collisions

    return check_collisions(tp, PrintedPart(tp, up=mesh.up, floor=floor), nozzle)


def toolpath_gcode(result: ToolpathResult, mesh: TetMesh, profile=None, **kw) -> tuple[str, dict]:
    """:func:`gcode_program` of a planned toolpath (its speeds, platform and collision count)."""
    coll = result.collision
    return gcode_program(
        result.toolpath,
        mesh,
        profile,
        speeds=(result.params.print_speed, result.params.travel_speed),
        floor=result.floor,
        collisions=0 if coll is None else int(coll.hits),
        **kw,
    )


def gcode_program(
    toolpath,
    mesh: TetMesh,
    profile=None,
    *,
    speeds: tuple[float, float],
    floor: float,
    collisions: int = 0,
    tol: float | None = None,
    max_turn_deg: float | None = None,
    singular_deg: float | None = None,
    allow_collisions: bool = False,
    verify: bool = False,
    header: str = "",
) -> tuple[str, dict]:
    """A complete 5-axis table-table program: ``(text, summary)``.

    The tip stays within ``tol`` of the path under linear interpolation of the five axes and no
    move turns the nozzle more than ``max_turn_deg``
    (:func:`curvelab.machine.program.write_program`, defaults there). The feeds are the
    toolpath's ``speeds`` (print, travel; mm/s), so the toolpath's and the program's print times
    start from the same rates. ``collisions`` > 0
    refuses the program unless ``allow_collisions``. With ``verify`` the program is read back
    and compared with the toolpath (``summary["verify"]``); a mismatch is an error.
    """
    from dataclasses import replace

    from curvelab.machine import program
    from curvelab.machine.profile import load_profile

    profile = load_profile(None) if profile is None else profile
    profile = replace(profile, print_feed=60.0 * speeds[0], travel_feed=60.0 * speeds[1])
    kw = {k: v for k, v in {"tol": tol, "max_turn_deg": max_turn_deg}.items() if v is not None}
    text, summary = program.write_program(
        toolpath,
        profile,
        up=mesh.up,
        floor=floor,
        singular_deg=singular_deg,
        collisions=collisions,
        allow_collisions=allow_collisions,
        header=header,
        **kw,
    )
    if verify:
        check = program.verify_program(
            text, toolpath, profile, up=mesh.up, floor=floor, tol=kw.get("tol", program.TIP_TOL)
        )
        summary["verify"] = check
        if not check.get("ok"):
            raise InputError(f"G-code verification failed: {_short(check)}")
    return text, summary


def _short(check: dict) -> str:
    keys = [k for k, v in check.items() if k != "ok" and not isinstance(v, dict | list)]
    return ", ".join(f"{k} {check[k]}" for k in keys[:6])
