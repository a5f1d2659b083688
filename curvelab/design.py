"""GA encoding and scoring of RBF designs for one model (paper §3.1.1–3.1.3).

Stage contract: takes a :class:`~curvelab.tetmesh.TetMesh` and :class:`OptimizeParams`; gives an
:class:`Evaluator` that maps a GA vector ``x (n_var,)`` to an :class:`~curvelab.rbf.RBFDesign`,
its sequence field (:class:`~curvelab.field.Field`, one Poisson solve on a factorisation kept
for every evaluation) and its :class:`~curvelab.estimate.Scores`, GA objectives ``F`` and
constraints ``G <= 0``. The GA itself (NSGA-II, checkpoints, parallel evaluation) is
:mod:`curvelab.optimize`.

Design variables (§3.1.1), one GA vector ``x``:

* ``N_B`` — the number of active centres, a real gene rounded to an integer in
  ``[nb_lo, nb_hi]`` (absent when ``nb_lo == nb_hi``: a fixed ``N_B`` per run; Table 2 runs one
  range per column).
* per centre slot (``nb_hi`` slots, the first ``N_B`` active): a location ``u in [0,1]^3``
  mapped to the model's bounding box and snapped to the **nearest tet centroid** (a k-d tree),
  so every centre is a centroid inside the part, nearby genes give nearby centres (SBX and
  polynomial mutation keep their meaning), and no gene is wasted (a point outside the part
  snaps to the nearest centroid near the surface, so surface tets are somewhat favoured);
* per slot, ``log f_k in [log r_min, log r_max]``: the centre value on a log scale, so that
  halving and doubling the local thickness are equally far from the geodesic value 1;
* per slot, only with ``RBFParams.eps_range``: ``log eps_k`` in that range, the centre's own
  width (issue 11's "per-centre eps as a gene").

The kernel (multiquadric, or Wendland's compactly supported one) is ``RBFParams.kernel``.

Objectives (§3.1.2): total volumetric error VE and total number of high-risk vertices V_U, each
multiplied by ``1 + se_penalty * S_E / n_layers`` (S_E, the erroneous layers, as a penalty) and
divided by the geodesic baseline's penalised value (so the geodesic field scores (1, 1) and
W1/W2 weigh relative gains); with ``weights=(W1, W2)`` one objective ``W1 * VE + W2 * V_U``
(normalised the same way). Constraints ``G <= 0`` (§3.1.3), in :data:`CONSTRAINTS` order:

* ``V_O``: no worse than the geodesic field's, within a tolerance (``vo_tol`` of the geodesic
  count, at least :data:`VO_SLACK` vertices): the count sits at noise level (37 of ~9,800
  surface vertices on the kitten), and rejecting a design for one or two vertices pinned the
  search to the geodesic field (issue 11);
* ``thickness``: the tet-volume fraction whose local thickness ``dF / |grad phi|`` (smoothed,
  :func:`curvelab.estimate.thickness_violation`) leaves the absolute range ``[h_min, h_max]``
  at most ``thickness_tol`` (or the geodesic field's own fraction, if larger). The printed
  layers' thickness (points of the sliced layers outside the range) is checked by the full
  metric when the design is chosen (:func:`curvelab.choice.choose_by_full_metric`);
* ``layers``: with ``layer_budget="geodesic+10"`` at most 10 % more layers than the geodesic
  field (always satisfied otherwise).

Layer budget (``layer_budget``). ``phi`` is linear in ``R``: a weight ``c * R`` gives
``c * phi``, the same layer shapes at ``1/c`` the thickness. Such a uniform change trades VE
(about proportional to the thickness) against V_U (about proportional to the number of layers)
exactly as changing the geodesic field's layer height would; it is no improvement. Three modes:

* ``"geodesic"`` (the default): every candidate field is multiplied by the constant that gives it
  the geodesic field's maximum (the design records it as ``RBFDesign.scale``): equal layer
  count, so any thinning must be paid by thickening elsewhere;
* ``"geodesic+10"``: the level is free but the layer count is held within +10 % of the
  geodesic count (the ``layers`` constraint): the paper's "layer count free but reported" with
  the comparison kept near equal count;
* ``None``: free; the layer count is reported.

Objective functions (``objective=``): ``"estimate"`` (the default, in the loop:
:func:`curvelab.estimate.estimate_scores`, milliseconds per field) or ``"full"``
(:func:`full_metrics`: slice, remesh, curvature per layer, seconds per field; the numbers that
are reported).
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, field, replace

import numpy as np

from curvelab import params as P
from curvelab.errors import InputError
from curvelab.estimate import (
    EstimateGeometry,
    EstimateParams,
    Scores,
    estimate_scores,
    thickness_violation,
)
from curvelab.field import Field, FieldSolver
from curvelab.rbf import RBFDesign, RBFParams, rbf_coefficients, rbf_evaluate
from curvelab.tetmesh import TetMesh, find_base

__all__ = [
    "OptimizeParams",
    "Evaluator",
    "EvaluatorSpec",
    "estimate_objective",
    "full_metrics",
    "full_scores",
    "sliced_scores",
    "LARGE",
    "CONSTRAINTS",
    "LAYER_BUDGETS",
    "vo_allowed",
    "thickness_response",
]

log = logging.getLogger(__name__)

LARGE = 1e12  # objective / violation given to rejected candidates (NaN field, failed solve)
CONSTRAINTS = ("V_O", "thickness", "layers")  # the rows of G (module notes)
LAYER_BUDGETS = ("geodesic", "geodesic+10", None)
LAYER_MARGIN = 0.10  # "geodesic+10": at most this fraction more layers than the geodesic field
VO_SLACK = 5  # vertices: the smallest V_O excess tolerated (vo_tol of a small count is < 1)


@dataclass(frozen=True, kw_only=True)
class OptimizeParams:
    """Budget, bounds and objective settings of one optimisation run (§3.1).

    Attributes
    ----------
    rbf : RBFParams, thickness bounds, dF, eps, allowed N_B
    nb : (lo, hi) number of RBF centres searched (a fixed N_B when lo == hi)
    pop_size, n_gen : NSGA-II population and generations
    seed : int, seeds the initial population and the GA's numpy Generator
    weights : (W1, W2) or None; when given, one objective ``W1 VE + W2 V_U`` (§3.1.2)
    se_penalty : float, each erroneous layer's share of all layers inflates both objectives
    thickness_tol : float, allowed tet-volume fraction outside ``[h_min, h_max]``
    init_spread : float, the first population's log centre values are uniform in
        ``[-init_spread, init_spread]`` (0.3: weights within -26 %..+35 % of the geodesic's 1);
        the GA's bounds stay ``[log r_min, log r_max]``. Random designs over the whole range
        are almost all infeasible (100 of 100 on the kitten: overhang or thickness).
    layer_budget : "geodesic", "geodesic+10" or None (module notes). "geodesic": every RBF
        field is multiplied by the constant that gives it the geodesic field's maximum, so it
        has the same number of layers. "geodesic+10": the level is free, at most 10 % more
        layers than the geodesic field. None: free.
    vo_tol : float, allowed V_O excess as a fraction of the geodesic count (at least
        :data:`VO_SLACK` vertices)
    base_tol, t_factor : base detection (mm) and heat time factor, as in curvelab.field
    heat_refine : most refinement steps of the heat direction (0: the single heat solve)
    estimate : EstimateParams, thresholds shared with the metric
    """

    rbf: RBFParams = field(default_factory=RBFParams)
    nb: tuple[int, int] = (8, 8)
    pop_size: int = 40
    n_gen: int = 25
    seed: int = 0
    weights: tuple[float, float] | None = None
    se_penalty: float = 1.0
    thickness_tol: float = 0.01
    layer_budget: str | None = "geodesic"
    vo_tol: float = 0.1
    init_spread: float = 0.3
    base_tol: float = P.BASE_TOL  # mm
    t_factor: float = P.T_FACTOR
    heat_refine: int = P.HEAT_REFINE  # refinement steps of the heat direction (curvelab.field)
    estimate: EstimateParams = field(default_factory=EstimateParams)

    def __post_init__(self):
        nb = self.nb
        if isinstance(nb, int | np.integer) and not isinstance(nb, bool):
            nb = (int(nb), int(nb))
        try:
            lo, hi = (int(v) for v in nb)
            ok = all(int(v) == v and not isinstance(v, bool) for v in nb)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise InputError(f"nb: expected an integer or (lo, hi), got {self.nb!r}")
        if not (self.rbf.nb_min <= lo <= hi <= self.rbf.nb_max):
            raise InputError(
                f"N_B: range {lo}..{hi} is outside the allowed "
                f"{self.rbf.nb_min}..{self.rbf.nb_max} (or lo > hi)"
            )
        object.__setattr__(self, "nb", (lo, hi))
        for name, least in (("pop_size", 4), ("n_gen", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < least:
                raise InputError(f"{name}: expected an integer >= {least}, got {v!r}")
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            raise InputError(f"seed: expected an integer >= 0, got {self.seed!r}")
        if self.weights is not None:
            w = tuple(float(v) for v in self.weights)
            if len(w) != 2 or not all(np.isfinite(v) and v >= 0 for v in w) or sum(w) == 0:
                raise InputError(
                    f"weights: expected (W1, W2) >= 0, not both 0, got {self.weights!r}"
                )
            object.__setattr__(self, "weights", w)
        if not (np.isfinite(self.se_penalty) and self.se_penalty >= 0):
            raise InputError(f"se_penalty: must be >= 0, got {self.se_penalty!r}")
        if self.layer_budget not in LAYER_BUDGETS:
            raise InputError(
                f"layer_budget: expected 'geodesic', 'geodesic+10' or None, "
                f"got {self.layer_budget!r}"
            )
        if not (np.isfinite(self.vo_tol) and self.vo_tol >= 0):
            raise InputError(f"vo_tol: must be >= 0, got {self.vo_tol!r}")
        if not (np.isfinite(self.init_spread) and self.init_spread > 0):
            raise InputError(f"init_spread: must be > 0, got {self.init_spread!r}")
        if not (0 <= self.thickness_tol < 1):
            raise InputError(f"thickness_tol: must lie in [0, 1), got {self.thickness_tol!r}")

    @property
    def n_obj(self) -> int:
        return 1 if self.weights is not None else 2


def estimate_objective(ev: Evaluator, fld: Field) -> Scores:
    """The in-loop objective: :func:`curvelab.estimate.estimate_scores` with the run's settings."""
    p = ev.params
    return estimate_scores(
        ev.geometry, fld.phi, fld.grad, layer_height=p.rbf.layer_height, h_min=p.rbf.h_min,
        h_max=p.rbf.h_max, params=p.estimate,
    )  # fmt: skip


def full_metrics(ev: Evaluator, fld: Field, *, workers: int = 1):
    """Full metric of a field: slice at ``dF``, then ``curvelab.metrics.evaluate_layers``
    (remeshing, curvature per layer, prism volumes, overhang).

    Returns
    -------
    scores : Scores (``source="full"``; rejected when the field is not finite)
    metrics : curvelab.metrics.LayerMetrics or None
    layers : list of Layer as sliced
    """
    from curvelab import metrics
    from curvelab.layers import layer_values, slice_field

    p = ev.params
    if not (np.all(np.isfinite(fld.phi)) and np.all(np.isfinite(fld.grad))):
        return Scores.rejected("full"), None, []
    values = layer_values(fld.phi, p.rbf.layer_height)
    layers = slice_field(ev.mesh, fld.phi, values, grad=fld.grad)
    mp = ev.metric_params if ev.metric_params is not None else metrics.MetricParams()
    lm = metrics.evaluate_layers(ev.mesh, fld, layers, mp, workers=workers)
    s = Scores(
        VE=float(lm.VE),
        VU=float(lm.V_U),
        VO=float(lm.V_O),
        SE=float(lm.S_E),
        n_layers=len(layers),
        thickness_violation=thickness_violation(
            ev.geometry, fld.grad, p.rbf.layer_height, p.rbf.h_min, p.rbf.h_max
        ),
        source="full",
        n_thickness_violations=float(lm.totals()["n_thickness_violations"]),
    )
    return s, lm, layers


def full_scores(ev: Evaluator, fld: Field) -> Scores:
    """Scores from the full metric (:func:`full_metrics`)."""
    return full_metrics(ev, fld)[0]


def sliced_scores(ev: Evaluator, fld: Field) -> Scores:
    """The estimate plus the sliced layers' thickness check: points of the layers as sliced
    (not remeshed) whose thickness leaves ``[h_min, h_max]`` (``n_thickness_violations``) and
    the layer count. About 1 s at 55k tets, against ~20 s for the full metric; the estimate's
    volume fraction does not predict it (kitten, 16 designs near the geodesic field: 2.3e-4 of
    the volume thicker than 0.85 mm went with 172 and with 676 violations)."""
    from curvelab.layers import layer_values, slice_field
    from curvelab.metrics import thickness_stats

    s = estimate_objective(ev, fld)
    if not s.finite:
        return Scores.rejected("sliced")
    p = ev.params.rbf
    layers = slice_field(ev.mesh, fld.phi, layer_values(fld.phi, p.layer_height), grad=fld.grad)
    th = [np.asarray(lay.thickness, dtype=float).ravel() for lay in layers]
    ts = thickness_stats(np.concatenate(th) if th else np.empty(0), p.h_min, p.h_max)
    return replace(s, source="sliced", n_layers=len(layers),
                   n_thickness_violations=float(ts["n_thin"] + ts["n_thick"]))  # fmt: skip


_OBJECTIVES = {"estimate": estimate_objective, "sliced": sliced_scores, "full": full_scores}


@dataclass(frozen=True, eq=False)
class EvaluatorSpec:
    """Everything a worker needs to build its own :class:`Evaluator` (pickled once per worker)."""

    V: np.ndarray
    T: np.ndarray
    up: np.ndarray
    scale: float
    source: str
    base: np.ndarray
    params: OptimizeParams
    objective: str = "estimate"
    baseline: Scores | None = None  # the geodesic field's scores, when known (saves a solve)
    metric_params: object = None

    def build(self) -> Evaluator:
        mesh = TetMesh(V=self.V, T=self.T, up=self.up, scale=self.scale, source=self.source)
        return Evaluator(mesh, self.params, base=self.base, objective=self.objective,
                         baseline=self.baseline, metric_params=self.metric_params)  # fmt: skip

    @property
    def key(self) -> str:
        """Content hash: the same model, base, parameters and objective give the same key."""
        h = hashlib.sha1()
        for a in (self.V, self.T, self.up, self.base):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(repr((self.scale, self.params, self.objective, self.metric_params)).encode())
        return h.hexdigest()


class Evaluator:
    """Maps GA vectors to designs, fields and scores for one model (built once, reused).

    Parameters
    ----------
    mesh : TetMesh
    params : OptimizeParams
    base : (b,) base vertex ids (default: :func:`~curvelab.tetmesh.find_base`)
    objective : "estimate" (fast, in the loop), "full" (curvelab.metrics) or a callable
        ``objective(evaluator, field) -> Scores``
    metric_params : parameters passed to ``curvelab.metrics.evaluate_layers`` (full metric)
    baseline : Scores of the geodesic field by ``objective``, when already known (a worker of
        the full-metric re-rank gets it instead of measuring the geodesic field again)

    Attributes
    ----------
    solver : FieldSolver, factorised once
    baseline : Scores of the geodesic field (the constraint reference and normaliser)
    n_var : int, length of a GA vector; ``xl``, ``xu`` its bounds
    """

    def __init__(
        self,
        mesh: TetMesh,
        params: OptimizeParams | None = None,
        *,
        base: np.ndarray | None = None,
        objective="estimate",
        metric_params=None,
        baseline: Scores | None = None,
    ):
        from scipy.spatial import cKDTree

        self.mesh = mesh
        self.params = params = params or OptimizeParams()
        if base is None:
            base = find_base(mesh, params.base_tol)
        self.base = np.asarray(base, dtype=np.int64)
        self.solver = FieldSolver(
            mesh, self.base, t_factor=params.t_factor, refine=params.heat_refine
        )
        self.H = self.solver.heat_direction()
        self.geometry = EstimateGeometry.from_solver(
            mesh, self.solver, self.base, params.estimate.base_band
        )
        self.metric_params = metric_params
        if isinstance(objective, str):
            if objective not in _OBJECTIVES:
                raise InputError(
                    f"objective: expected one of {sorted(_OBJECTIVES)}, got {objective!r}"
                )
            self.objective_name = objective
            self._objective = _OBJECTIVES[objective]
        elif callable(objective):
            self.objective_name = getattr(objective, "__name__", "custom")
            self._objective = objective
        else:
            raise InputError(f"objective: expected a name or a callable, got {objective!r}")
        self._lo = mesh.V.min(axis=0)
        self._span = mesh.V.max(axis=0) - self._lo
        self._D = mesh.bbox_diagonal()
        self._cen = mesh.centroids
        self._cen_scaled = (self._cen - self._lo) / self._D
        self._tree = cKDTree(self._cen)
        lo, hi = params.nb
        self._has_nb_gene = hi > lo
        off = 1 if self._has_nb_gene else 0
        self._slot = 5 if params.rbf.eps_range is not None else 4  # x, y, z, log f (, log eps)
        self.n_var = off + self._slot * hi
        xl = np.zeros(self.n_var)
        xu = np.ones(self.n_var)
        if self._has_nb_gene:
            xl[0], xu[0] = lo - 0.5, hi + 0.5 - 1e-9
        vals = off + self._slot * np.arange(hi) + 3
        self.value_genes = vals
        xl[vals] = np.log(params.rbf.r_min)
        xu[vals] = np.log(params.rbf.r_max)
        if self._slot == 5:
            xl[vals + 1], xu[vals + 1] = np.log(params.rbf.eps_range)
        self.xl, self.xu = xl, xu
        self.geodesic = self.solver.field(None)
        self._phi_max_geo = float(np.max(self.geodesic.phi))
        self.baseline = baseline if baseline is not None else self.score(self.geodesic)
        if not self.baseline.finite:
            raise InputError("geodesic field: its scores are not finite", mesh.source or None)

    # -- encoding ------------------------------------------------------------------------------
    def n_centres(self, x: np.ndarray) -> int:
        lo, hi = self.params.nb
        if not self._has_nb_gene:
            return hi
        return int(np.clip(np.floor(x[0] + 0.5), lo, hi))

    def decode_slots(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | float]:
        """Centre tet ids ``(k,)``, values ``(k,)`` and widths (``(k,)`` with a per-centre
        width gene, else the run's ``eps``) of GA vector ``x``."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n_var,):
            raise InputError(f"x: expected {self.n_var} variables, got {x.shape}")
        k = self.n_centres(x) if np.isfinite(x[0]) else self.params.nb[1]
        off = 1 if self._has_nb_gene else 0
        slots = x[off:].reshape(-1, self._slot)[:k]
        u = np.clip(slots[:, :3], 0.0, 1.0)
        P = self._lo + u * self._span
        if not np.all(np.isfinite(P)):
            raise InputError("x: centre coordinates are not finite")
        _, tets = self._tree.query(P)
        eps = np.exp(slots[:, 4]) if self._slot == 5 else self.params.rbf.eps
        return np.asarray(tets, dtype=np.int64), np.exp(slots[:, 3]), eps

    def decode_tets(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centre tet ids ``(k,)`` and values ``(k,)`` of GA vector ``x``."""
        return self.decode_slots(x)[:2]

    def decode(self, x: np.ndarray) -> RBFDesign:
        """The :class:`RBFDesign` of GA vector ``x`` (centres at tet centroids); with a layer
        budget its ``scale`` holds the normalisation (one Poisson solve)."""
        tets, vals, eps = self.decode_slots(x)
        scale = 1.0
        if self.params.layer_budget == "geodesic":
            scale = self._budget_scale(self.solver.field(self.weight(x)).phi)
        return RBFDesign(centres=self._cen[tets], values=vals, eps=eps,
                         kernel=self.params.rbf.kernel, scale=scale)  # fmt: skip

    def encode(self, design: RBFDesign, rng: np.random.Generator | None = None) -> np.ndarray:
        """A GA vector for ``design`` (centres snap back to their nearest centroids); unused
        slots are filled from ``rng`` (or copies of the last centre)."""
        lo, hi = self.params.nb
        k = design.n_centres
        if not lo <= k <= hi:
            raise InputError(f"N_B: the design has {k} centres, this run searches {lo}..{hi}")
        x = np.empty(self.n_var)
        off = 1 if self._has_nb_gene else 0
        if off:
            x[0] = k
        slots = np.empty((hi, self._slot))
        span = np.where(self._span > 0, self._span, 1.0)
        slots[:k, :3] = np.clip((design.centres - self._lo) / span, 0, 1)
        slots[:k, 3] = np.log(np.clip(design.values, self.params.rbf.r_min, self.params.rbf.r_max))
        if self._slot == 5:
            e_lo, e_hi = self.params.rbf.eps_range
            eps = np.broadcast_to(np.asarray(design.eps, dtype=float), (k,))
            slots[:, 4] = np.log(np.sqrt(e_lo * e_hi))
            slots[:k, 4] = np.log(np.clip(eps, e_lo, e_hi))
        if k < hi:
            if rng is None:
                slots[k:] = slots[k - 1]
            else:
                slots[k:, :3] = rng.random((hi - k, 3))
                slots[k:, 3] = 0.0
                if self._slot == 5:
                    slots[k:, 4] = rng.uniform(*np.log(self.params.rbf.eps_range), hi - k)
        x[off:] = slots.ravel()
        return x

    def geodesic_x(self, rng: np.random.Generator) -> np.ndarray:
        """A random-centre GA vector whose values are all 1: the geodesic field."""
        x = rng.uniform(self.xl, self.xu)
        x[self.value_genes] = 0.0
        return x

    # -- fields and scores ---------------------------------------------------------------------
    def weight(self, x: np.ndarray) -> np.ndarray:
        """Per-tet clamped weight ``R (m,)`` of GA vector ``x`` (milliseconds)."""
        tets, vals, eps = self.decode_slots(x)
        tets, inv = np.unique(tets, return_inverse=True)
        inv = inv.ravel()
        n = np.bincount(inv)
        vals = np.bincount(inv, vals) / n
        if isinstance(eps, np.ndarray):
            eps = np.bincount(inv, eps) / n
        Cs = self._cen_scaled[tets]
        kernel = self.params.rbf.kernel
        W, c = rbf_coefficients(Cs, vals, eps, kernel)
        R = rbf_evaluate(self._cen_scaled, Cs, W, c, eps, kernel)
        return np.clip(R, self.params.rbf.r_min, self.params.rbf.r_max)

    def _budget_scale(self, phi: np.ndarray) -> float:
        top = float(np.max(phi))
        if not (np.isfinite(top) and top > 0):
            raise InputError(f"field: maximum {top} is not a positive height")
        return self._phi_max_geo / top

    def field_of(self, x_or_design) -> Field:
        """Sequence field of a GA vector or an :class:`RBFDesign` (one Poisson solve).

        A GA vector's field is rescaled to the layer budget (``params.layer_budget``); a
        design carries its own ``scale``.
        """
        if isinstance(x_or_design, RBFDesign):
            from curvelab.rbf import weight_field

            R = weight_field(self.mesh, x_or_design, self.params.rbf, check_inside=False)
            return self.solver.field(R, method="rbf")
        fld = self.solver.field(self.weight(x_or_design), method="rbf")
        if self.params.layer_budget != "geodesic":
            return fld
        c = self._budget_scale(fld.phi)
        return Field(
            phi=fld.phi * c, H=fld.H, grad=fld.grad * c, method="rbf", base=fld.base,
            weight=fld.weight * c,
        )  # fmt: skip

    def score(self, fld: Field) -> Scores:
        try:
            s = self._objective(self, fld)
        except (FloatingPointError, np.linalg.LinAlgError, InputError) as exc:
            log.debug("objective failed: %s", exc)
            return Scores.rejected(self.objective_name)
        return s

    def objectives(self, s: Scores) -> tuple[np.ndarray, np.ndarray]:
        """GA objectives ``F`` and constraints ``G <= 0`` of scores ``s`` (see module notes)."""
        p = self.params
        b = self.baseline
        if not s.finite:
            return np.full(p.n_obj, LARGE), np.full(len(CONSTRAINTS), LARGE)
        pen = 1.0 + p.se_penalty * s.SE / max(s.n_layers, 1)
        b_pen = 1.0 + p.se_penalty * b.SE / max(b.n_layers, 1)
        ve = s.VE * pen / max(b.VE * b_pen, 1e-12)
        vu = s.VU * pen / max(b.VU * b_pen, 1.0)
        if p.weights is None:
            F = np.array([ve, vu])
        else:
            F = np.array([p.weights[0] * ve + p.weights[1] * vu])
        layers = 0.0
        if p.layer_budget == "geodesic+10":
            layers = s.n_layers / max(b.n_layers, 1) - (1.0 + LAYER_MARGIN)
        G = np.array(
            [
                (s.VO - vo_allowed(b.VO, p.vo_tol)) / max(b.VO, 10.0),
                s.thickness_violation - max(b.thickness_violation, p.thickness_tol),
                layers,
            ]
        )
        return F, G

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, Scores]:
        """``(F, G, scores)`` of GA vector ``x``; a NaN field gives a rejected candidate.

        Raises :class:`InputError` only for a vector of the wrong length.
        """
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n_var,):
            raise InputError(f"x: expected {self.n_var} variables, got shape {x.shape}")
        try:
            fld = self.field_of(x)
        except (InputError, FloatingPointError, np.linalg.LinAlgError, ValueError) as exc:
            log.debug("candidate rejected: %s", exc)
            s = Scores.rejected(self.objective_name)
        else:
            if not (np.all(np.isfinite(fld.phi)) and np.all(np.isfinite(fld.grad))):
                s = Scores.rejected(self.objective_name)
            else:
                s = self.score(fld)
        F, G = self.objectives(s)
        return F, G, s

    def score_by(self, objective: str, x: np.ndarray) -> Scores:
        """:class:`Scores` of GA vector ``x`` by another objective of :data:`_OBJECTIVES`
        ("estimate", "sliced", "full") than the evaluator's own; a field that cannot be made or
        scored gives rejected scores (source ``objective``)."""
        if objective not in _OBJECTIVES:
            raise InputError(f"objective: expected one of {sorted(_OBJECTIVES)}, got {objective!r}")
        try:
            fld = self.field_of(np.asarray(x, dtype=float))
            if not (np.all(np.isfinite(fld.phi)) and np.all(np.isfinite(fld.grad))):
                return Scores.rejected(objective)
            return _OBJECTIVES[objective](self, fld)
        except (InputError, FloatingPointError, np.linalg.LinAlgError, ValueError) as exc:
            log.debug("%s objective failed: %s", objective, exc)
            return Scores.rejected(objective)

    def design_key(self, x: np.ndarray) -> bytes:
        """Bytes that are equal for GA vectors giving the same weight field: the distinct centre
        tets with their (averaged) values and widths, as :meth:`weight` uses them; every vector
        whose values are all 1 is the geodesic field (``b"geodesic"``), wherever its centres
        are. Caches of the slow objectives are keyed by it (identical designs are scored once).
        """
        tets, vals, eps = self.decode_slots(x)
        if np.all(vals == 1.0):
            return b"geodesic"
        tets, inv = np.unique(tets, return_inverse=True)
        inv = inv.ravel()
        n = np.bincount(inv)
        vals = np.bincount(inv, vals) / n
        eps = np.bincount(inv, eps) / n if isinstance(eps, np.ndarray) else np.array([eps])
        return b"".join(np.ascontiguousarray(a).tobytes() for a in (tets, vals, eps))

    def spec(self, objective: str | None = None, baseline: Scores | None = None) -> EvaluatorSpec:
        """What a worker needs to build this evaluator; ``objective`` (and its ``baseline``)
        to build one with another objective (the full-metric re-rank's workers)."""
        m = self.mesh
        name = objective or (self.objective_name if self.objective_name in _OBJECTIVES else None)
        if name is None:
            raise InputError("objective: a custom objective cannot be sent to other processes")
        if objective is None:
            baseline = self.baseline
        return EvaluatorSpec(
            V=m.V, T=m.T, up=m.up, scale=m.scale, source=m.source, base=self.base,
            params=self.params, objective=name, baseline=baseline,
            metric_params=self.metric_params,
        )  # fmt: skip


def vo_allowed(vo_geodesic: float, vo_tol: float) -> float:
    """The largest V_O a design may have: the geodesic count plus ``vo_tol`` of it, at least
    :data:`VO_SLACK` vertices more."""
    return vo_geodesic + max(vo_tol * vo_geodesic, VO_SLACK)


def thickness_response(ev: Evaluator, fld: Field) -> dict:
    """How much of the intended change of layer thickness a weighted field realises.

    A weight ``R`` asks for the local thickness divided by ``R`` (intended change of log
    thickness ``-log R``); the Poisson step keeps only the gradient part of ``R H``, so the
    realised change is ``-log(|grad phi| / |grad phi_geo|)``. Both are centred on their
    volume-weighted means (a uniform factor, such as the layer budget's scale, changes the
    layer count, not the shape), then the realised change is regressed on the intended one.

    Returns
    -------
    dict with ``slope`` (1: all of the intended change is realised; NaN for a uniform weight),
    ``r2`` (the share of the realised change the intended one explains), ``rms_intended`` and
    ``rms_realised`` (volume-weighted RMS of the centred changes)
    """
    w = ev.geometry.vol / ev.geometry.vol_total
    g0 = np.linalg.norm(ev.geodesic.grad, axis=1)
    g1 = np.linalg.norm(np.asarray(fld.grad, dtype=float), axis=1)
    R = np.asarray(fld.weight, dtype=float).reshape(-1)
    ok = (g0 > 0) & (g1 > 0) & (R > 0)
    if not ok.any():
        return {"slope": float("nan"), "r2": float("nan"), "rms_intended": float("nan"),
                "rms_realised": float("nan")}  # fmt: skip
    w = w[ok] / w[ok].sum()
    a, b = -np.log(R[ok]), -np.log(g1[ok] / g0[ok])
    a, b = a - w @ a, b - w @ b
    va, vb, cab = float(w @ a**2), float(w @ b**2), float(w @ (a * b))
    tiny = 1e-12
    slope = cab / va if va > tiny else float("nan")
    r2 = cab**2 / (va * vb) if va > tiny and vb > tiny else float("nan")
    return {"slope": slope, "r2": r2, "rms_intended": float(np.sqrt(va)),
            "rms_realised": float(np.sqrt(vb))}  # fmt: skip
