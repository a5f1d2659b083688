"""Multi-objective optimisation of the RBF-weighted sequence field (paper §3.1).

Stage contract: takes a :class:`~curvelab.tetmesh.TetMesh`, :class:`OptimizeParams` (bounds,
budget, weights W1/W2, seed); gives an :class:`OptimizeResult`: the Pareto set of RBF designs
(:class:`~curvelab.rbf.RBFDesign`) with their scores, the chosen design, its field, the geodesic
baseline and the per-generation history.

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
  halving and doubling the local thickness are equally far from the geodesic value 1.

Objectives (§3.1.2): total volumetric error VE and total number of high-risk vertices V_U, each
multiplied by ``1 + se_penalty * S_E / n_layers`` (S_E, the erroneous layers, as a penalty) and
divided by the geodesic baseline's penalised value (so the geodesic field scores (1, 1) and
W1/W2 weigh relative gains); with ``weights=(W1, W2)`` one objective ``W1 * VE + W2 * V_U``
(normalised the same way). Constraints (§3.1.3): V_O no worse than the geodesic field; the
tet-volume fraction whose local thickness ``dF / |grad phi|`` (smoothed, see
:func:`thickness_violation`) leaves ``[h_min, h_max]`` no worse than the geodesic field's (or
``thickness_tol``, whichever is larger). The first population holds the geodesic design and
designs near it (``init_spread``); NSGA-II is elitist, so the final Pareto set never loses to the
geodesic field in the in-loop objectives. The design reported is chosen among the best few
Pareto designs by the full metric (:func:`choose_by_full_metric`).

Layer budget (``layer_budget="geodesic"``, the default). ``phi`` is linear in ``R``: a weight
``c * R`` gives ``c * phi``, the same layer shapes at ``1/c`` the thickness. Such a uniform
change trades VE (about proportional to the thickness) against V_U (about proportional to the
number of layers) exactly as changing the geodesic field's layer height would; it is no
improvement. So every candidate field is multiplied by the constant that gives it the geodesic
field's maximum (the design records it as ``RBFDesign.scale``): the GA compares fields with the
same number of layers, and the RBF-versus-geodesic comparison is at equal layer count. The local
thickness still varies (it is what the weight changes).

Fitness inside the loop (``objective="estimate"``, :func:`estimate_scores`): the full metric
(slice, remesh, curvature per layer) takes seconds per field, so the GA uses estimates computed
from the field itself in milliseconds:

* **V_U**: the shape operator of the level set through a tet is ``P Hess(phi) P / |grad phi|``
  (``P`` the projector onto the level set). The Hessian is the gradient of the per-vertex
  (volume-averaged) gradient, symmetrised; its two tangential eigenvalues are the principal
  curvatures k1 <= k2 (positive = convex seen along the printing direction, as for layers).
  ``S_V`` and ``C_V`` (Eq. 6–7) follow; a tet is high-risk when ``S_V < 0.2`` and ``C_V > 4``
  (Eq. 8). By the coarea formula the layers at spacing ``dF`` have total area
  ``vol * |grad phi| / dF`` inside a tet, and a layer remeshed at edge ``e`` has one vertex per
  ``sqrt(3)/2 e^2`` of area, so ``V_U ~ sum_risk vol |grad phi| / (dF sqrt(3)/2 e^2)``.
* **VE**: where a layer of thickness h meets the model surface at angle theta between the
  printing direction n and the outward normal nu, consecutive layer boundaries are offset by
  ``h cot(theta)`` along the layer, so the staircase cross-section (Eq. 9) has area
  ``h^2 |cot theta| / 2``; layer boundaries cross the surface every ``h / sin(theta)``, so the
  error per unit surface area is ``h |cos theta| / 2 = h |n . nu| / 2`` and
  ``VE ~ sum_faces area * h |n . nu| / 2`` with ``h = dF / |grad phi|`` in the face's tet (base
  faces on the platform excluded). Per-layer sums (faces and tets binned by ``phi / dF``) give
  the per-layer ``H_V``, ``H_K`` and so ``S_E``.
* **V_O**: exact, not estimated (the same count as ``curvelab.metrics.overhang``): surface
  vertices off the platform whose printing direction (unit per-tet ``grad phi``,
  volume-averaged into the vertex) makes more than 135 deg with the outward vertex normal.

How well the estimate ranks candidates like the full metric (``bench/bench_optimize.py rank``:
the geodesic field and 20 random N_B = 8 designs per model, log centre values uniform in
``[-s, s]``, s = 0.15/0.3/0.6, at the geodesic layer budget; Spearman rank correlation of
estimate and full metric over the 21 fields):

============  ========  ========  ========  =============================
model         VE        V_U       V_O       VE/VE_geo + V_U/V_U_geo
============  ========  ========  ========  =============================
kitten        0.91      0.98      1.00      0.76
2-genus       1.00      0.97      (equal)   0.94
3-genus       0.98      0.96      1.00      0.80
============  ========  ========  ========  =============================

The curvature settings (no Hessian smoothing, ``curvature_gain`` 1.3) were picked on the kitten
and the 2-genus model among smoothing 0/1/2 and gain 1/1.3 (V_U: 0.74 and 0.28 with one
smoothing pass and no gain) and confirmed on the 3-genus model (0.96; 0.90 before). The
estimated V_U is then of the full metric's size (full / estimate 0.7–1.1). One estimate takes
0.08–0.15 s on these ~52k-tet models against 27–69 s for the full metric (0.11 s CPU at
97k tets). Reported numbers come from the full metric (:func:`full_metrics`, ``curvelab.metrics``).

Parallel evaluation: one :class:`Evaluator` per process (built once per worker by an initializer,
never pickled per task), local processes (``workers``, started with "spawn": a script that
calls :func:`optimize` with workers needs an ``if __name__ == "__main__":`` guard) or a Dask
cluster (``dask`` address; each worker process builds its evaluator once, keyed by a content
hash of model and parameters). Results do not depend on the back-end.
Checkpoints: the whole pymoo algorithm (population, its numpy Generator) and the archive of
scores, pickled after every generation through a temp file and ``os.replace``; resuming continues
from the last checkpoint and reaches the same final Pareto set as an uninterrupted run.
"""

from __future__ import annotations

import hashlib
import logging
import math
import pickle
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from curvelab.errors import InputError
from curvelab.field import Field, FieldSolver
from curvelab.rbf import RBFDesign, RBFParams, rbf_coefficients, rbf_evaluate
from curvelab.tetmesh import TetMesh, find_base

__all__ = [
    "EstimateParams",
    "OptimizeParams",
    "Scores",
    "Evaluator",
    "EvaluatorSpec",
    "OptimizeResult",
    "estimate_scores",
    "full_scores",
    "full_metrics",
    "thickness_violation",
    "FullChoice",
    "choose_by_full_metric",
    "full_rank_key",
    "level_set_curvatures",
    "optimize",
    "optimize_rbf",
    "pareto_front_data",
    "load_checkpoint",
]

log = logging.getLogger(__name__)

_LARGE = 1e12  # objective / violation given to rejected candidates (NaN field, failed solve)
CHECKPOINT_VERSION = 1


# ----------------------------------------------------------------------------------------------
# Parameters


@dataclass(frozen=True, kw_only=True)
class EstimateParams:
    """Thresholds shared with the full metric (§2.5, §3.1.3), used by the in-loop estimate.

    Attributes
    ----------
    sv_max, cv_min : high-risk vertex when ``S_V < sv_max and C_V > cv_min`` (Eq. 8)
    cv_length : float, mm. ``C_V`` is the curvature (1/mm) times this reference length, the
        unit the metrics stage states for C_V (DESIGN "Shape index and curvedness").
    remesh_edge : float, mm, target edge of the remeshed layers (one vertex per
        ``sqrt(3)/2 * edge^2`` of layer area)
    k1_vu, k2_ve : per-layer limits: a layer is erroneous when ``H_K > k1_vu`` or
        ``H_V > k2_ve`` mm^3 (§3.1.3, DESIGN "Erroneous layers")
    overhang_deg : float, overhang where printing direction and outward normal exceed this
    base_band : float, mm: surface within this height of the platform is the base (no overhang,
        no staircase)
    smoothing : int, Hessian averaging passes of the curvature estimate
    curvature_gain : float, factor on the estimated principal curvatures before ``C_V`` is
        formed. The field's Hessian, differentiated on ~2 mm tets, sees less curvature than
        the metric's quadric fit on layers remeshed at 1 mm; see the module notes for how 0
        smoothing passes and a gain of 1.3 were chosen against the full metric.
    """

    sv_max: float = 0.2  # Eq. 8
    cv_min: float = 4.0  # Eq. 8
    cv_length: float = 46.0  # mm, C_V = kappa * cv_length (curvelab.metrics' curvature_length)
    remesh_edge: float = 1.0  # mm, nozzle diameter (DESIGN "Remeshing")
    k1_vu: float = 6.0  # §3.1.3 (DESIGN's K1)
    k2_ve: float = 200.0  # mm^3, §3.1.3 (DESIGN's K2)
    overhang_deg: float = 135.0  # §2.5.3
    base_band: float = 0.5  # mm, DESIGN base_tol
    smoothing: int = 0  # Hessian averaging passes (level_set_curvatures); see the notes
    curvature_gain: float = 1.3  # estimated curvature x this before the C_V test; see the notes

    @classmethod
    def from_metric_params(cls, mp, **kw) -> EstimateParams:
        """The same thresholds as a ``curvelab.metrics.MetricParams``."""
        return cls(
            sv_max=mp.sv_max,
            cv_min=mp.cv_min,
            cv_length=mp.curvature_length,
            remesh_edge=mp.target_edge,
            k1_vu=float(mp.max_high_risk),
            k2_ve=mp.max_volume_error,
            overhang_deg=mp.overhang_deg,
            base_band=mp.base_tol,
            **kw,
        )

    def __post_init__(self):
        if (
            isinstance(self.smoothing, bool)
            or int(self.smoothing) != self.smoothing
            or not (0 <= self.smoothing <= 5)
        ):
            raise InputError(f"smoothing: expected an integer in [0, 5], got {self.smoothing!r}")
        for name in ("cv_min", "cv_length", "remesh_edge", "k1_vu", "k2_ve", "curvature_gain"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{name}: must be finite and > 0, got {v!r}")
        if not -1 <= self.sv_max <= 1:
            raise InputError(f"sv_max: must lie in [-1, 1], got {self.sv_max!r}")
        if not 90 <= self.overhang_deg < 180:
            raise InputError(f"overhang_deg: must lie in [90, 180), got {self.overhang_deg!r}")
        if not (np.isfinite(self.base_band) and self.base_band >= 0):
            raise InputError(f"base_band: must be >= 0 mm, got {self.base_band!r}")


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
    layer_budget : "geodesic" or None. "geodesic": every RBF field is multiplied by the
        constant that gives it the geodesic field's maximum, so it has the same number of
        layers (the layer shapes are unchanged; local thickness still varies). None: the
        weight's overall level is free, and thinner layers everywhere trade V_U for VE.
    base_tol, t_factor : base detection (mm) and heat time factor, as in curvelab.field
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
    init_spread: float = 0.3
    base_tol: float = 0.5
    t_factor: float = 2.0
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
        if self.layer_budget not in (None, "geodesic"):
            raise InputError(
                f"layer_budget: expected 'geodesic' or None, got {self.layer_budget!r}"
            )
        if not (np.isfinite(self.init_spread) and self.init_spread > 0):
            raise InputError(f"init_spread: must be > 0, got {self.init_spread!r}")
        if not (0 <= self.thickness_tol < 1):
            raise InputError(f"thickness_tol: must lie in [0, 1), got {self.thickness_tol!r}")

    @property
    def n_obj(self) -> int:
        return 1 if self.weights is not None else 2


@dataclass(frozen=True)
class Scores:
    """Totals for one field (estimate or full metric).

    Attributes
    ----------
    VE : float, total volumetric error, mm^3
    VU : float, high-risk vertices (estimate: expected count)
    VO : float, surface vertices in overhang
    SE : float, erroneous layers
    n_layers : int, layers
    thickness_violation : float, tet-volume fraction with local thickness outside the bounds
    source : "estimate" or "full"
    """

    VE: float
    VU: float
    VO: float
    SE: float
    n_layers: int
    thickness_violation: float
    source: str = "estimate"

    @property
    def finite(self) -> bool:
        return all(
            np.isfinite(v) for v in (self.VE, self.VU, self.VO, self.SE, self.thickness_violation)
        )

    def as_dict(self) -> dict:
        return asdict(self)


# ----------------------------------------------------------------------------------------------
# Geometry shared by every evaluation


def _vertex_average(T: np.ndarray, vol: np.ndarray, n: int) -> sp.csr_matrix:
    """``(n, m)`` volume-weighted averaging of per-tet values onto vertices."""
    m = len(T)
    rows = T.ravel()
    cols = np.repeat(np.arange(m), 4)
    w = np.repeat(np.abs(vol), 4)
    A = sp.csr_matrix((w, (rows, cols)), shape=(n, m))
    s = np.asarray(A.sum(axis=1)).ravel()
    return (sp.diags(1.0 / np.where(s > 0, s, 1.0)) @ A).tocsr()


_TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])


def _boundary_faces_with_tets(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward boundary faces ``(k,3)`` and the tet each belongs to ``(k,)``."""
    F = T[:, _TET_FACES].reshape(-1, 3).astype(np.int64)
    S = np.sort(F, axis=1)
    n = int(T.max()) + 1
    key = (S[:, 0] * n + S[:, 1]) * n + S[:, 2]  # exact for n < 2e6
    order = np.argsort(key, kind="stable")
    ks = key[order]
    dup = np.zeros(len(ks), bool)
    same = ks[1:] == ks[:-1]
    dup[1:] |= same
    dup[:-1] |= same
    one = np.sort(order[~dup])
    return F[one], (one // 4).astype(np.int64)


class _Geometry:
    """Per-mesh arrays the estimate reuses (built once per evaluator)."""

    def __init__(self, mesh: TetMesh, solver: FieldSolver, base: np.ndarray, base_band: float):
        n = mesh.n_vertices
        self.vol = np.abs(solver.vol)
        self.vol_total = float(self.vol.sum())
        self.avg = _vertex_average(mesh.T, solver.vol, n)
        F, ft = _boundary_faces_with_tets(mesh.T)
        V = mesh.V
        fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        area2 = np.linalg.norm(fn, axis=1)
        height = mesh.height
        on_base = np.zeros(n, bool)
        on_base[base] = True
        on_base |= height <= base_band
        keep = ~on_base[F].all(axis=1)
        self.face_area = 0.5 * area2[keep]
        self.face_normal = fn[keep] / np.where(area2[keep] > 0, area2[keep], 1.0)[:, None]
        self.face_tet = ft[keep]
        self.face_vertices = F[keep]
        # outward vertex normals of the surface (area-weighted), overhang candidates
        vn = np.zeros((n, 3))
        for i in range(3):
            np.add.at(vn, F[:, i], fn)
        # overhang candidates: surface vertices except the base (as curvelab.metrics.overhang)
        sv = np.unique(F)
        nrm = np.linalg.norm(vn[sv], axis=1)
        is_base = np.zeros(n, bool)
        is_base[base] = True
        keep_v = ~is_base[sv] & (nrm > 0)
        sv, nrm = sv[keep_v], nrm[keep_v]
        self.surf_vertices = sv
        self.surf_normals = vn[sv] / nrm[:, None]
        self.n_surface_vertices = len(sv)
        self.avg_surf = self.avg[sv]


def level_set_curvatures(
    G: sp.spmatrix, avg: sp.spmatrix, T: np.ndarray, grad: np.ndarray, smoothing: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Principal curvatures of the level sets of a piecewise-linear field, per tet.

    Parameters
    ----------
    G : (3m, n) gradient operator (``curvelab.field.gradient_operator``)
    avg : (n, m) per-tet to per-vertex averaging (volume weights)
    T : (m,4) tets
    grad : (m,3) per-tet gradient of phi
    smoothing : int, passes of tet -> vertex -> tet averaging of the Hessian. On irregular tets
        the second difference of an averaged gradient is noisy (about 20 % median error on a
        jittered grid, not falling with refinement); one pass brings it to about 2.5 %, two
        to about 1 % (tests/test_optimize.py).

    Returns
    -------
    k1, k2 : (m,) principal curvatures, 1/mm, ``k1 <= k2``; positive means the level set bends
        away from the printing direction (convex seen from above, like a sphere around a point
        source). NaN where ``grad`` vanishes.

    Notes
    -----
    The shape operator of ``{phi = c}`` is ``P Hess(phi) P / |grad phi|`` with
    ``P = I - n n^T``, ``n = grad / |grad|``. ``Hess`` is the gradient of the per-vertex averaged
    gradient (symmetrised); ``P Hess P`` annihilates n, so its trace and its second invariant give
    k1 + k2 and k1 k2 in closed form.
    """
    m = len(grad)
    gv = avg @ grad  # (n,3)
    J = np.empty((m, 3, 3))
    for j in range(3):
        J[:, :, j] = (G @ gv[:, j]).reshape(m, 3)  # J[t, i, j] = d gv_j / d x_i
    Hs = 0.5 * (J + np.transpose(J, (0, 2, 1)))
    for _ in range(int(smoothing)):
        Hv = avg @ Hs.reshape(m, 9)
        Hs = (Hv[T[:, 0]] + Hv[T[:, 1]] + Hv[T[:, 2]] + Hv[T[:, 3]]).reshape(m, 3, 3) * 0.25
    gn = np.sqrt(np.einsum("ti,ti->t", grad, grad))
    with np.errstate(invalid="ignore", divide="ignore"):
        nvec = grad / gn[:, None]
        Hn = np.einsum("tij,tj->ti", Hs, nvec)
        nHn = np.einsum("ti,ti->t", nvec, Hn)
        trS = (np.einsum("tii->t", Hs) - nHn) / gn
        # |P H P|_F^2 = |H|_F^2 - 2 |H n|^2 + (n^T H n)^2
        fro = np.einsum("tij,tij->t", Hs, Hs) - 2 * np.einsum("ti,ti->t", Hn, Hn) + nHn**2
        trS2 = fro / gn**2
        disc = np.sqrt(np.maximum(2 * trS2 - trS**2, 0.0))
    return 0.5 * (trS - disc), 0.5 * (trS + disc)


def thickness_violation(ev: Evaluator, grad: np.ndarray) -> float:
    """Tet-volume fraction whose local thickness ``dF / |grad phi|`` leaves ``[h_min, h_max]``.

    ``|grad phi|`` is taken from the volume-averaged vertex gradients, averaged back over each
    tet's four vertices: the raw per-tet gradient of a heat-method field is noisy (on
    ``kitten_tet.mesh`` its geodesic field's raw per-tet thickness spans 0.23–1.33 mm at a
    nominal 0.5 mm, the smoothed one 0.36–0.87 mm), and a layer's thickness is a distance
    between layers, an average over several tets.
    """
    p = ev.params.rbf
    gv = np.linalg.norm(ev.geometry.avg @ grad, axis=1)
    T = ev.mesh.T
    gt = 0.25 * (gv[T[:, 0]] + gv[T[:, 1]] + gv[T[:, 2]] + gv[T[:, 3]])
    with np.errstate(divide="ignore", invalid="ignore"):
        th = p.layer_height / gt
    bad = (th < p.h_min) | (th > p.h_max) | ~np.isfinite(th)
    geo = ev.geometry
    return float(geo.vol[bad].sum() / geo.vol_total)


def estimate_scores(ev: Evaluator, fld: Field) -> Scores:
    """Fast estimate of VE, V_U, S_E and the exact V_O of a field (see module notes)."""
    p = ev.params
    e = p.estimate
    geo = ev.geometry
    dF = p.rbf.layer_height
    g = fld.grad
    gn = np.linalg.norm(g, axis=1)
    if not (np.all(np.isfinite(g)) and np.all(np.isfinite(fld.phi))):
        return _rejected()
    k1, k2 = level_set_curvatures(ev.solver.G, geo.avg, ev.mesh.T, g, e.smoothing)
    with np.errstate(invalid="ignore", divide="ignore"):
        sv = (2 / np.pi) * np.arctan2(k1 + k2, k2 - k1)
        cv = np.sqrt(0.5 * (k1**2 + k2**2)) * (e.cv_length * e.curvature_gain)
    risk = (sv < e.sv_max) & (cv > e.cv_min) & np.isfinite(sv)
    a_vertex = np.sqrt(3) / 2 * e.remesh_edge**2
    vu_tet = np.where(risk, geo.vol * gn / (dF * a_vertex), 0.0)
    # layer index of each tet / face by its mean phi
    phi = fld.phi
    n_layers = max(int(np.floor(np.max(phi) / dF + 1e-9)), 1)
    tet_phi = phi[ev.mesh.T].mean(axis=1)
    tl = np.clip((tet_phi / dF).astype(np.int64), 0, n_layers - 1)
    vu_layer = np.bincount(tl, vu_tet, minlength=n_layers)
    # staircase error on the surface
    ft = geo.face_tet
    with np.errstate(invalid="ignore", divide="ignore"):
        h = dF / gn[ft]
        cos = np.abs(np.einsum("ij,ij->i", g[ft], geo.face_normal)) / gn[ft]
    ve_face = geo.face_area * np.minimum(h, 1e6) * cos / 2
    fl = np.clip((phi[geo.face_vertices].mean(axis=1) / dF).astype(np.int64), 0, n_layers - 1)
    ve_layer = np.bincount(fl, ve_face, minlength=n_layers)
    se = int(np.count_nonzero((vu_layer > e.k1_vu) | (ve_layer > e.k2_ve)))
    # overhang at surface vertices: unit per-tet directions, volume-averaged into vertices
    with np.errstate(invalid="ignore", divide="ignore"):
        d = geo.avg_surf @ (g / gn[:, None])
        dn = np.linalg.norm(d, axis=1)
        c = np.einsum("ij,ij->i", d, geo.surf_normals) / dn
    vo = int(np.count_nonzero(c < np.cos(np.radians(e.overhang_deg))))
    tv = thickness_violation(ev, g)
    return Scores(
        VE=float(ve_face.sum()),
        VU=float(vu_tet.sum()),
        VO=float(vo),
        SE=float(se),
        n_layers=n_layers,
        thickness_violation=tv,
        source="estimate",
    )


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
        return _rejected("full"), None, []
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
        thickness_violation=thickness_violation(ev, fld.grad),
        source="full",
    )
    return s, lm, layers


def full_scores(ev: Evaluator, fld: Field) -> Scores:
    """Scores from the full metric (:func:`full_metrics`)."""
    return full_metrics(ev, fld)[0]


def _rejected(source: str = "estimate") -> Scores:
    return Scores(
        VE=math.nan, VU=math.nan, VO=math.nan, SE=math.nan, n_layers=0,
        thickness_violation=math.nan, source=source,
    )  # fmt: skip


_OBJECTIVES = {"estimate": estimate_scores, "full": full_scores}


# ----------------------------------------------------------------------------------------------
# Evaluator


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

    def build(self) -> Evaluator:
        mesh = TetMesh(V=self.V, T=self.T, up=self.up, scale=self.scale, source=self.source)
        return Evaluator(mesh, self.params, base=self.base, objective=self.objective)

    @property
    def key(self) -> str:
        """Content hash: the same model, base, parameters and objective give the same key."""
        h = hashlib.sha1()
        for a in (self.V, self.T, self.up, self.base):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(repr((self.scale, self.params, self.objective)).encode())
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
    ):
        from scipy.spatial import cKDTree

        self.mesh = mesh
        self.params = params = params or OptimizeParams()
        if base is None:
            base = find_base(mesh, params.base_tol)
        self.base = np.asarray(base, dtype=np.int64)
        self.solver = FieldSolver(mesh, self.base, t_factor=params.t_factor)
        self.H = self.solver.heat_direction()
        self.geometry = _Geometry(mesh, self.solver, self.base, params.estimate.base_band)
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
        self.n_var = off + 4 * hi
        xl = np.zeros(self.n_var)
        xu = np.ones(self.n_var)
        if self._has_nb_gene:
            xl[0], xu[0] = lo - 0.5, hi + 0.5 - 1e-9
        vals = off + 4 * np.arange(hi) + 3
        self.value_genes = vals
        xl[vals] = np.log(params.rbf.r_min)
        xu[vals] = np.log(params.rbf.r_max)
        self.xl, self.xu = xl, xu
        self.geodesic = self.solver.field(None)
        self._phi_max_geo = float(np.max(self.geodesic.phi))
        self.baseline = self.score(self.geodesic)
        if not self.baseline.finite:
            raise InputError("geodesic field: its scores are not finite", mesh.source or None)

    # -- encoding ------------------------------------------------------------------------------
    def n_centres(self, x: np.ndarray) -> int:
        lo, hi = self.params.nb
        if not self._has_nb_gene:
            return hi
        return int(np.clip(np.floor(x[0] + 0.5), lo, hi))

    def decode_tets(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centre tet ids ``(k,)`` and values ``(k,)`` of GA vector ``x``."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n_var,):
            raise InputError(f"x: expected {self.n_var} variables, got {x.shape}")
        k = self.n_centres(x) if np.isfinite(x[0]) else self.params.nb[1]
        off = 1 if self._has_nb_gene else 0
        slots = x[off:].reshape(-1, 4)[:k]
        u = np.clip(slots[:, :3], 0.0, 1.0)
        P = self._lo + u * self._span
        if not np.all(np.isfinite(P)):
            raise InputError("x: centre coordinates are not finite")
        _, tets = self._tree.query(P)
        return np.asarray(tets, dtype=np.int64), np.exp(slots[:, 3])

    def decode(self, x: np.ndarray) -> RBFDesign:
        """The :class:`RBFDesign` of GA vector ``x`` (centres at tet centroids); with a layer
        budget its ``scale`` holds the normalisation (one Poisson solve)."""
        tets, vals = self.decode_tets(x)
        scale = 1.0
        if self.params.layer_budget is not None:
            scale = self._budget_scale(self.solver.field(self.weight(x)).phi)
        return RBFDesign(centres=self._cen[tets], values=vals, eps=self.params.rbf.eps, scale=scale)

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
        slots = np.empty((hi, 4))
        span = np.where(self._span > 0, self._span, 1.0)
        slots[:k, :3] = np.clip((design.centres - self._lo) / span, 0, 1)
        slots[:k, 3] = np.log(np.clip(design.values, self.params.rbf.r_min, self.params.rbf.r_max))
        if k < hi:
            if rng is None:
                slots[k:] = slots[k - 1]
            else:
                slots[k:, :3] = rng.random((hi - k, 3))
                slots[k:, 3] = 0.0
        x[off:] = slots.ravel()
        return x

    def geodesic_x(self, rng: np.random.Generator) -> np.ndarray:
        """A random-centre GA vector whose values are all 1: the geodesic field."""
        x = rng.uniform(self.xl, self.xu)
        off = 1 if self._has_nb_gene else 0
        x[off + 3 :: 4] = 0.0
        return x

    # -- fields and scores ---------------------------------------------------------------------
    def weight(self, x: np.ndarray) -> np.ndarray:
        """Per-tet clamped weight ``R (m,)`` of GA vector ``x`` (milliseconds)."""
        tets, vals = self.decode_tets(x)
        tets, inv = np.unique(tets, return_inverse=True)
        inv = inv.ravel()
        vals = np.bincount(inv, vals) / np.bincount(inv)
        Cs = self._cen_scaled[tets]
        W, c = rbf_coefficients(Cs, vals, self.params.rbf.eps)
        R = rbf_evaluate(self._cen_scaled, Cs, W, c, self.params.rbf.eps)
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
        if self.params.layer_budget is None:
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
            return _rejected(self.objective_name)
        return s

    def objectives(self, s: Scores) -> tuple[np.ndarray, np.ndarray]:
        """GA objectives ``F`` and constraints ``G <= 0`` of scores ``s`` (see module notes)."""
        p = self.params
        b = self.baseline
        if not s.finite:
            return np.full(p.n_obj, _LARGE), np.full(2, _LARGE)
        pen = 1.0 + p.se_penalty * s.SE / max(s.n_layers, 1)
        b_pen = 1.0 + p.se_penalty * b.SE / max(b.n_layers, 1)
        ve = s.VE * pen / max(b.VE * b_pen, 1e-12)
        vu = s.VU * pen / max(b.VU * b_pen, 1.0)
        if p.weights is None:
            F = np.array([ve, vu])
        else:
            F = np.array([p.weights[0] * ve + p.weights[1] * vu])
        G = np.array(
            [
                (s.VO - b.VO) / max(b.VO, 10.0),
                s.thickness_violation - max(b.thickness_violation, p.thickness_tol),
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
            s = _rejected(self.objective_name)
        else:
            if not (np.all(np.isfinite(fld.phi)) and np.all(np.isfinite(fld.grad))):
                s = _rejected(self.objective_name)
            else:
                s = self.score(fld)
        F, G = self.objectives(s)
        return F, G, s

    def spec(self) -> EvaluatorSpec:
        m = self.mesh
        name = self.objective_name if self.objective_name in _OBJECTIVES else None
        if name is None:
            raise InputError("objective: a custom objective cannot be sent to other processes")
        return EvaluatorSpec(
            V=m.V, T=m.T, up=m.up, scale=m.scale, source=m.source, base=self.base,
            params=self.params, objective=name,
        )  # fmt: skip


# ----------------------------------------------------------------------------------------------
# Parallel back-ends: one evaluator per worker process

_WORKER: dict = {}


def _worker_init(spec: EvaluatorSpec) -> None:
    _WORKER["ev"] = spec.build()


def _worker_eval(x: np.ndarray):
    return _WORKER["ev"].evaluate(x)


def _dask_eval_chunk(X: np.ndarray, key: str, spec: EvaluatorSpec):
    """Evaluate rows of ``X`` on a Dask worker, building its evaluator once per process."""
    import threading

    lock = _WORKER.setdefault("lock", threading.Lock())
    with lock:  # threads of one worker share the evaluator (SuperLU solves are not re-entrant)
        ev = _WORKER.get(key)
        if ev is None:
            ev = _WORKER[key] = spec.build()
        return [ev.evaluate(x) for x in X]


class _Serial:
    def __init__(self, ev: Evaluator):
        self.ev = ev

    def map(self, X):
        return [self.ev.evaluate(x) for x in X]

    def close(self):
        pass


class _Processes:
    def __init__(self, spec: EvaluatorSpec, workers: int):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self.workers = workers
        self.pool = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=mp.get_context("spawn"),
            initializer=_worker_init,
            initargs=(spec,),
        )

    def map(self, X):
        chunk = max(1, len(X) // (2 * self.workers))
        return list(self.pool.map(_worker_eval, list(X), chunksize=chunk))

    def close(self):
        self.pool.shutdown(wait=True, cancel_futures=True)


class _Dask:
    def __init__(self, spec: EvaluatorSpec, address, timeout: float = 5.0):
        try:
            from distributed import Client
        except ImportError:
            raise InputError("dask: the 'distributed' package is not installed") from None
        self._own = not hasattr(address, "submit")
        if self._own:
            try:
                self.client = Client(address, timeout=f"{timeout}s", set_as_default=False)
            except (OSError, TimeoutError, ValueError) as exc:
                raise InputError(
                    f"dask: no scheduler answers at {address!r} within {timeout:g} s "
                    f"({type(exc).__name__})"
                ) from None
        else:
            self.client = address
        self.key = spec.key
        self.spec = self.client.scatter(spec, broadcast=True)
        info = self.client.scheduler_info()
        self.n = max(1, sum(w.get("nthreads", 1) for w in info.get("workers", {}).values()))

    def map(self, X):
        X = np.asarray(X)
        chunks = np.array_split(X, min(len(X), 2 * self.n)) if len(X) else []
        futs = [
            self.client.submit(_dask_eval_chunk, c, self.key, self.spec, pure=False) for c in chunks
        ]
        out = []
        for part in self.client.gather(futs):
            out.extend(part)
        return out

    def close(self):
        if self._own:
            self.client.close()


# ----------------------------------------------------------------------------------------------
# The GA


def _make_problem(n_var, n_obj, xl, xu):
    """A pymoo Problem with bounds only (evaluation is ask/tell); picklable by value."""
    from pymoo.core.problem import Problem

    class RBFProblem(Problem):
        def __init__(self):
            super().__init__(n_var=n_var, n_obj=n_obj, n_ieq_constr=2, xl=xl, xu=xu)

        def __reduce__(self):
            return (_make_problem, (n_var, n_obj, xl, xu))

    return RBFProblem()


def _make_algorithm(ev: Evaluator, params: OptimizeParams, seeds: list[RBFDesign] | None):
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.core.population import Population
    from pymoo.termination import get_termination

    rng = np.random.default_rng(params.seed)
    X = rng.uniform(ev.xl, ev.xu, size=(params.pop_size, ev.n_var))
    vals = ev.value_genes
    X[:, vals] = np.clip(
        rng.uniform(-params.init_spread, params.init_spread, size=(params.pop_size, len(vals))),
        ev.xl[vals],
        ev.xu[vals],
    )
    X[0] = ev.geodesic_x(rng)  # the geodesic field is always in the first population
    for i, d in enumerate(seeds or []):
        if i + 1 < params.pop_size:
            X[i + 1] = ev.encode(d, rng)
    problem = _make_problem(ev.n_var, params.n_obj, ev.xl, ev.xu)
    algo = NSGA2(
        pop_size=params.pop_size, sampling=Population.new("X", X), eliminate_duplicates=True
    )
    algo.setup(problem, termination=get_termination("n_gen", params.n_gen), seed=params.seed)
    return algo


def _tell(algo, pop, results, archive):
    from pymoo.core.evaluator import Evaluator as PymooEvaluator
    from pymoo.problems.static import StaticProblem

    F = np.array([r[0] for r in results])
    G = np.array([r[1] for r in results])
    for x, r in zip(pop.get("X"), results, strict=True):
        archive[np.asarray(x, dtype=float).tobytes()] = r[2]
    static = StaticProblem(algo.problem, F=F, G=G)
    PymooEvaluator().eval(static, pop)
    algo.tell(infills=pop)


@dataclass(frozen=True, eq=False)
class OptimizeResult:
    """Outcome of :func:`optimize`.

    Attributes
    ----------
    X : (p, n_var) GA vectors of the final Pareto set (feasible non-dominated; the least
        infeasible one when none is feasible)
    F : (p, n_obj) their GA objectives (normalised by the geodesic baseline)
    designs : list of RBFDesign, one per row of X
    scores : list of Scores (the in-loop objective's), one per row of X
    feasible : (p,) bool
    best : int, index of the chosen design (smallest ``W1 VE + W2 V_U`` on normalised values)
    baseline : Scores of the geodesic field
    history : list of dicts, per generation (gen, evals, best VE / V_U so far, feasible, s)
    all_scores : list of (x, Scores) of every evaluated candidate
    n_evals : int
    seconds : float, wall time of this call (not of resumed earlier parts)
    params : OptimizeParams
    """

    X: np.ndarray
    F: np.ndarray
    designs: list
    scores: list
    feasible: np.ndarray
    best: int
    baseline: Scores
    history: list
    all_scores: list
    n_evals: int
    seconds: float
    params: OptimizeParams

    @property
    def best_design(self) -> RBFDesign:
        return self.designs[self.best]

    @property
    def best_scores(self) -> Scores:
        return self.scores[self.best]


def _choose(F: np.ndarray, feasible: np.ndarray, weights) -> int:
    w = np.ones(F.shape[1]) if weights is None or F.shape[1] == 1 else np.asarray(weights)
    s = F @ w if F.shape[1] > 1 else F[:, 0]
    s = np.where(feasible, s, np.inf) if feasible.any() else s
    return int(np.argmin(s))


def load_checkpoint(path) -> dict:
    """Read an optimisation checkpoint written by :func:`optimize`."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"checkpoint {str(path)!r} does not exist")
    try:
        with open(path, "rb") as f:
            state = pickle.load(f)
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError) as exc:
        raise InputError(f"checkpoint {str(path)!r} is unreadable ({type(exc).__name__})") from None
    if not isinstance(state, dict) or state.get("version") != CHECKPOINT_VERSION:
        raise InputError(f"checkpoint {str(path)!r}: not a curvelab optimisation checkpoint")
    return state


def _write_checkpoint(path: Path, state: dict) -> None:
    from curvelab.io import atomic_write

    atomic_write(path, pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL))


def _best_so_far(archive: dict, ev: Evaluator) -> dict:
    best = {"VE": math.inf, "VU": math.inf, "feasible": 0}
    for s in archive.values():
        if not s.finite:
            continue
        _, G = ev.objectives(s)
        if np.all(G <= 0):
            best["feasible"] += 1
            best["VE"] = min(best["VE"], s.VE)
            best["VU"] = min(best["VU"], s.VU)
    return best


def optimize(
    mesh_or_evaluator,
    params: OptimizeParams | None = None,
    *,
    workers: int = 1,
    dask=None,
    dask_timeout: float = 5.0,
    checkpoint=None,
    resume: bool = False,
    seeds: list[RBFDesign] | None = None,
    progress: bool | None = None,
    callback=None,
) -> OptimizeResult:
    """NSGA-II over RBF designs (§3.1), seeded, checkpointed, resumable, parallel.

    Parameters
    ----------
    mesh_or_evaluator : TetMesh or Evaluator (reuse one to skip the factorisation)
    params : OptimizeParams
    workers : int, local worker processes (1: evaluate in this process)
    dask : str address of an existing Dask scheduler (or a ``distributed.Client``); overrides
        ``workers``. A scheduler that does not answer within ``dask_timeout`` s raises
        :class:`InputError`.
    checkpoint : path of the checkpoint file, written atomically after every generation
    resume : continue from ``checkpoint`` (which must exist and match model and parameters)
    seeds : designs put into the first population (besides the geodesic one, always there)
    progress : show a progress bar with the best VE / V_U so far (None: when on a terminal)
    callback : ``callback(gen, history_row)`` after each generation's checkpoint; raising
        from it stops the run (the checkpoint stays)

    Returns
    -------
    OptimizeResult
    """
    from curvelab.progress import progress as progress_bar

    t0 = time.perf_counter()
    if isinstance(mesh_or_evaluator, Evaluator):
        ev = mesh_or_evaluator
        if params is not None and params != ev.params:
            ev = Evaluator(ev.mesh, params, base=ev.base, objective=ev._objective,
                           metric_params=ev.metric_params)  # fmt: skip
    else:
        ev = Evaluator(mesh_or_evaluator, params)
    params = ev.params
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise InputError(f"workers: expected an integer >= 1, got {workers!r}")
    ckpt = Path(checkpoint) if checkpoint is not None else None
    if resume and ckpt is None:
        raise InputError("resume: needs a checkpoint path")
    key = _run_key(ev)
    if resume:
        state = load_checkpoint(ckpt)
        if state["key"] != key:
            raise InputError(
                f"checkpoint {str(ckpt)!r} was written for another model or other parameters"
            )
        algo, archive, history = state["algorithm"], state["archive"], state["history"]
        from pymoo.termination import get_termination

        # the budget may be extended on resume (n_gen is not part of the run key)
        algo.termination = get_termination("n_gen", params.n_gen)
    else:
        algo = _make_algorithm(ev, params, seeds)
        archive, history = {}, []
    backend = None
    bar = progress_bar(total=params.n_gen, desc="optimize", enabled=progress)
    try:
        if len(history):
            bar.update(len(history))
        while algo.has_next():
            pop = algo.ask()
            if pop is None or len(pop) == 0:
                break
            X = pop.get("X")
            if backend is None:
                backend = _backend(ev, workers, dask, dask_timeout)
            results = backend.map(X)
            _tell(algo, pop, results, archive)
            best = _best_so_far(archive, ev)
            row = {
                "gen": len(history) + 1,
                "evals": len(archive),
                "best_VE": best["VE"],
                "best_VU": best["VU"],
                "feasible": best["feasible"],
                "s": time.perf_counter() - t0,
            }
            history.append(row)
            if ckpt is not None:
                _write_checkpoint(
                    ckpt,
                    {
                        "version": CHECKPOINT_VERSION,
                        "key": key,
                        "algorithm": algo,
                        "archive": archive,
                        "history": history,
                        "params": params,
                    },
                )
            bar.update(1)
            bar.set_postfix(VE=f"{best['VE']:.4g}", VU=f"{best['VU']:.4g}", ok=best["feasible"])
            if callback is not None:
                callback(row["gen"], row)
    finally:
        bar.close()
        if backend is not None:
            backend.close()
    return _result(ev, algo, archive, history, time.perf_counter() - t0)


def _run_key(ev: Evaluator) -> str:
    h = hashlib.sha1()
    for a in (ev.mesh.V, ev.mesh.T, ev.base):
        h.update(np.ascontiguousarray(a).tobytes())
    p = ev.params
    h.update(repr((p.rbf, p.nb, p.pop_size, p.seed, p.weights, p.se_penalty, p.thickness_tol,
                   p.base_tol, p.t_factor, p.estimate, ev.objective_name)).encode())  # fmt: skip
    return h.hexdigest()


def _backend(ev: Evaluator, workers: int, dask, timeout: float):
    if dask is not None:
        return _Dask(ev.spec(), dask, timeout)
    if workers > 1:
        return _Processes(ev.spec(), workers)
    return _Serial(ev)


def _result(ev: Evaluator, algo, archive: dict, history: list, seconds: float) -> OptimizeResult:
    opt = algo.opt if algo.opt is not None and len(algo.opt) else algo.pop
    X = np.asarray(opt.get("X"), dtype=float)
    F = np.asarray(opt.get("F"), dtype=float)
    CV = np.asarray(opt.get("CV"), dtype=float).reshape(-1)
    order = np.lexsort(F.T[::-1])
    X, F, CV = X[order], F[order], CV[order]
    feasible = CV <= 0
    scores = [archive[x.tobytes()] for x in X]
    designs = [ev.decode(x) for x in X]
    return OptimizeResult(
        X=X,
        F=F,
        designs=designs,
        scores=scores,
        feasible=feasible,
        best=_choose(F, feasible, ev.params.weights),
        baseline=ev.baseline,
        history=list(history),
        all_scores=[(np.frombuffer(k), s) for k, s in archive.items()],
        n_evals=len(archive),
        seconds=seconds,
        params=ev.params,
    )


def pareto_front_data(result: OptimizeResult) -> dict:
    """Plot-ready arrays of a run (for ``curvelab.viz``): every evaluated candidate, the Pareto
    set, the chosen design and the geodesic baseline, in raw units (VE mm^3, V_U count).

    Returns
    -------
    dict with ``all_VE, all_VU (c,)``, ``all_feasible (c,) bool``, ``pareto_VE, pareto_VU
    (p,)``, ``pareto_feasible (p,)``, ``chosen`` (index into pareto), ``baseline_VE``,
    ``baseline_VU``, ``source`` ("estimate" or "full").
    """
    ev_b = result.baseline
    allv = [(s.VE, s.VU, s.VO, s.thickness_violation) for _, s in result.all_scores if s.finite]
    A = np.array(allv, dtype=float).reshape(-1, 4)
    p = result.params
    ok = (A[:, 2] <= ev_b.VO) & (A[:, 3] <= max(ev_b.thickness_violation, p.thickness_tol))
    return {
        "all_VE": A[:, 0],
        "all_VU": A[:, 1],
        "all_feasible": ok,
        "pareto_VE": np.array([s.VE for s in result.scores]),
        "pareto_VU": np.array([s.VU for s in result.scores]),
        "pareto_feasible": result.feasible.copy(),
        "chosen": int(result.best),
        "baseline_VE": ev_b.VE,
        "baseline_VU": ev_b.VU,
        "source": ev_b.source,
    }


def optimize_rbf(
    mesh: TetMesh,
    params: OptimizeParams | None = None,
    *,
    base: np.ndarray | None = None,
    metric_params=None,
    rerank: int = 0,
    **kw,
) -> tuple[RBFDesign, Field, OptimizeResult]:
    """Optimise and return ``(design, field, result)`` — the entry point for ``compare``.

    Parameters
    ----------
    mesh : TetMesh
    params : OptimizeParams
    base : base vertex ids (default from ``params.base_tol``)
    metric_params : parameters for ``curvelab.metrics`` (used when ``rerank > 0``)
    rerank : int, re-score up to this many Pareto designs with the full metric and choose
        among them (prefer designs that beat the geodesic field on both VE and V_U with V_O no
        worse, then the smallest normalised sum); 0 keeps the in-loop choice
    **kw : passed to :func:`optimize` (workers, dask, checkpoint, resume, seeds, progress)
    """
    ev = Evaluator(mesh, params, base=base, metric_params=metric_params)
    result = optimize(ev, **kw)
    best = result.best
    if rerank > 0:
        best = choose_by_full_metric(ev, result, rerank).index
        result = replace(result, best=best)
    design = result.designs[best]
    return design, ev.field_of(result.X[best]), result


def full_rank_key(f: Scores, baseline: Scores) -> tuple:
    """Sort key of full-metric scores: designs that beat ``baseline`` on VE and V_U with V_O
    no worse first, then by ``VE / VE_base + V_U / V_U_base``; rejected designs last."""
    if not f.finite:
        return (2, math.inf)
    beats = f.VE < baseline.VE and f.VU < baseline.VU and f.VO <= baseline.VO
    return (0 if beats else 1, f.VE / max(baseline.VE, 1e-12) + f.VU / max(baseline.VU, 1.0))


@dataclass(frozen=True, eq=False)
class FullChoice:
    """Pareto designs re-scored by the full metric (:func:`choose_by_full_metric`).

    Attributes
    ----------
    index : int, the chosen row of the result
    scores : dict row -> Scores (full metric) of the re-scored rows
    baseline : Scores, full metric of the geodesic field
    metrics : LayerMetrics of the chosen design
    layers : list of Layer (as sliced) of the chosen design
    field : Field of the chosen design
    """

    index: int
    scores: dict
    baseline: Scores
    metrics: object
    layers: list
    field: Field

    @property
    def beats_geodesic(self) -> bool:
        f, b = self.scores[self.index], self.baseline
        return f.finite and f.VE < b.VE and f.VU < b.VU and f.VO <= b.VO


def choose_by_full_metric(
    ev: Evaluator,
    result: OptimizeResult,
    k: int = 5,
    *,
    workers: int = 1,
    baseline: Scores | None = None,
) -> FullChoice:
    """Score ``k`` Pareto designs by the full metric and choose one.

    Candidates: the feasible Pareto designs with the smallest worst normalised objective
    ``max(VE / VE_geo, V_U / V_U_geo)`` (in-loop values), i.e. those that improve on the
    geodesic field in both objectives by the largest common margin; the sum would favour
    lopsided designs that trade one objective for the other. Choice among them: first those
    that beat the geodesic field's full scores on VE and V_U with V_O no worse, then the
    smallest ``VE / VE_geo + V_U / V_U_geo`` (:func:`full_rank_key`).

    ``baseline``: the geodesic field's full scores when already known (else computed).
    """
    base_full = (
        baseline if baseline is not None else full_metrics(ev, ev.geodesic, workers=workers)[0]
    )
    F = result.F
    s = F.max(axis=1)
    s = np.where(result.feasible, s, np.inf) if result.feasible.any() else s
    cand = [int(i) for i in np.argsort(s, kind="stable")[: max(1, k)]]
    full, detail = {}, {}
    for i in cand:
        fld = ev.field_of(result.X[i])
        sc, lm, layers = full_metrics(ev, fld, workers=workers)
        full[i] = sc
        detail[i] = (lm, layers, fld)

    best = min(cand, key=lambda i: full_rank_key(full[i], base_full))
    lm, layers, fld = detail[best]
    return FullChoice(
        index=best, scores=full, baseline=base_full, metrics=lm, layers=layers, field=fld
    )
