"""Fast estimates of the layer metrics from the field itself (paper §2.5, §3.1.2–3.1.3).

Stage contract: takes a sequence field (``phi (n,)`` mm, per-tet ``grad (m,3)``) on a tet mesh and
the per-mesh arrays of :class:`EstimateGeometry` (built once per mesh); gives :class:`Scores`:
estimates of the total volumetric error VE (mm^3), the high-risk vertex count V_U and the
erroneous layers S_E, the exact surface overhang count V_O, the layer count and the tet-volume
fraction whose local thickness leaves ``[h_min, h_max]``, in milliseconds per field.

How this relates to :mod:`curvelab.metrics`: the metrics stage measures the same quantities on the
sliced, remeshed layers (seconds per field) and gives the numbers that are reported; this module
estimates them without slicing so that an optimiser can score thousands of candidate fields
(:mod:`curvelab.optimize`). The thresholds are the metric's (:meth:`EstimateParams.
from_metric_params`); V_O is the same count as ``curvelab.metrics.overhang``.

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
* **V_O**: exact: surface vertices off the platform whose printing direction (unit per-tet
  ``grad phi``, volume-averaged into the vertex) makes more than 135 deg with the outward
  vertex normal.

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
97k tets).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import scipy.sparse as sp

from curvelab import params as P
from curvelab.errors import InputError
from curvelab.meshops import boundary_faces, unique_ids

__all__ = [
    "EstimateParams",
    "Scores",
    "EstimateGeometry",
    "vertex_average",
    "level_set_curvatures",
    "thickness_violation",
    "estimate_scores",
]


@dataclass(frozen=True, kw_only=True)
class EstimateParams:
    """Thresholds shared with the full metric (§2.5, §3.1.3), used by the estimate.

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
    overhang_deg: float = P.OVERHANG_DEG  # §2.5.3
    base_band: float = P.BASE_TOL  # mm, DESIGN base_tol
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
            P.check(name, getattr(self, name), gt=0)
        P.check("sv_max", self.sv_max, ge=-1, le=1)
        P.check("overhang_deg", self.overhang_deg, ge=90, lt=180, unit="deg")
        P.check("base_band", self.base_band, ge=0, unit="mm")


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
    source : "estimate" or "full" (or the name of the objective that gave them)
    n_thickness_violations : float, points of the printed (sliced) layers whose thickness
        leaves ``[h_min, h_max]`` (``curvelab.metrics``; full metric only; -1: not measured,
        as for every estimate)
    """

    VE: float
    VU: float
    VO: float
    SE: float
    n_layers: int
    thickness_violation: float
    source: str = "estimate"
    n_thickness_violations: float = -1.0

    @classmethod
    def rejected(cls, source: str = "estimate") -> Scores:
        """The scores of a field that could not be scored (all NaN, no layers)."""
        nan = math.nan
        return cls(VE=nan, VU=nan, VO=nan, SE=nan, n_layers=0, thickness_violation=nan,
                   source=source)  # fmt: skip

    @property
    def finite(self) -> bool:
        return all(
            np.isfinite(v) for v in (self.VE, self.VU, self.VO, self.SE, self.thickness_violation)
        )

    def as_dict(self) -> dict:
        return asdict(self)


def vertex_average(T: np.ndarray, vol: np.ndarray, n: int) -> sp.csr_matrix:
    """Volume-weighted averaging of per-tet values onto vertices.

    Parameters
    ----------
    T : (m,4) int64 tets
    vol : (m,) tet volumes, mm^3 (signed is fine: the absolute value weighs)
    n : int, number of vertices

    Returns
    -------
    (n, m) csr_matrix whose rows sum to 1 (rows of unused vertices are zero)
    """
    m = len(T)
    rows = T.ravel()
    cols = np.repeat(np.arange(m), 4)
    w = np.repeat(np.abs(vol), 4)
    A = sp.csr_matrix((w, (rows, cols)), shape=(n, m))
    s = np.asarray(A.sum(axis=1)).ravel()
    return (sp.diags(1.0 / np.where(s > 0, s, 1.0)) @ A).tocsr()


class EstimateGeometry:
    """Per-mesh arrays every estimate reuses (built once per mesh, milliseconds per field).

    Parameters
    ----------
    V : (n,3) float64 vertices, mm
    T : (m,4) int64 positively oriented tets
    G : (3m, n) gradient operator (``curvelab.field.gradient_operator``)
    vol : (m,) tet volumes, mm^3
    height : (n,) height of each vertex above the platform along the build direction, mm
    base : (b,) int64 base vertex ids (on the platform)
    base_band : float, mm; surface within this height of the platform is the base

    Attributes
    ----------
    avg : (n, m) volume-weighted tet-to-vertex averaging (:func:`vertex_average`)
    face_area, face_normal, face_tet, face_vertices : the surface faces off the base
        ``(k,)``, ``(k,3)`` outward unit, ``(k,)`` owning tet, ``(k,3)``
    surf_vertices, surf_normals : overhang candidates (surface vertices off the base) ``(s,)``
        and their outward area-weighted unit normals ``(s,3)``
    """

    def __init__(self, V, T, G, vol, height, base, base_band: float):
        n = len(V)
        self.T = T
        self.G = G
        self.vol = np.abs(vol)
        self.vol_total = float(self.vol.sum())
        self.avg = vertex_average(T, vol, n)
        F, ft = boundary_faces(T, with_tets=True)
        fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        area2 = np.linalg.norm(fn, axis=1)
        on_base = np.zeros(n, bool)
        on_base[base] = True
        on_base |= height <= base_band
        keep = ~on_base[F].all(axis=1)
        self.face_area = 0.5 * area2[keep]
        self.face_normal = fn[keep] / np.where(area2[keep] > 0, area2[keep], 1.0)[:, None]
        self.face_tet = ft[keep]
        self.face_vertices = F[keep]
        vn = np.zeros((n, 3))
        for i in range(3):
            np.add.at(vn, F[:, i], fn)
        # overhang candidates: surface vertices except the base (as curvelab.metrics.overhang)
        sv = unique_ids(F)
        nrm = np.linalg.norm(vn[sv], axis=1)
        is_base = np.zeros(n, bool)
        is_base[base] = True
        keep_v = ~is_base[sv] & (nrm > 0)
        sv, nrm = sv[keep_v], nrm[keep_v]
        self.surf_vertices = sv
        self.surf_normals = vn[sv] / nrm[:, None]
        self.n_surface_vertices = len(sv)
        self.avg_surf = self.avg[sv]

    @classmethod
    def from_solver(cls, mesh, solver, base, base_band: float) -> EstimateGeometry:
        """From a :class:`~curvelab.tetmesh.TetMesh` and its factorised ``FieldSolver``."""
        return cls(mesh.V, mesh.T, solver.G, solver.vol, mesh.height, base, base_band)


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


def thickness_violation(
    geo: EstimateGeometry, grad: np.ndarray, layer_height: float, h_min: float, h_max: float
) -> float:
    """Tet-volume fraction whose local thickness ``dF / |grad phi|`` leaves ``[h_min, h_max]``.

    Parameters
    ----------
    geo : EstimateGeometry of the mesh
    grad : (m,3) per-tet gradient of phi
    layer_height : float, dF, mm (iso-value spacing)
    h_min, h_max : float, allowed layer thickness, mm

    Returns
    -------
    float in [0, 1]

    Notes
    -----
    ``|grad phi|`` is taken from the volume-averaged vertex gradients, averaged back over each
    tet's four vertices: the raw per-tet gradient of a heat-method field is noisy (on
    ``kitten_tet.mesh`` its geodesic field's raw per-tet thickness spans 0.23–1.33 mm at a
    nominal 0.5 mm, the smoothed one 0.36–0.87 mm), and a layer's thickness is a distance
    between layers, an average over several tets.
    """
    gv = np.linalg.norm(geo.avg @ grad, axis=1)
    T = geo.T
    gt = 0.25 * (gv[T[:, 0]] + gv[T[:, 1]] + gv[T[:, 2]] + gv[T[:, 3]])
    with np.errstate(divide="ignore", invalid="ignore"):
        th = layer_height / gt
    bad = (th < h_min) | (th > h_max) | ~np.isfinite(th)
    return float(geo.vol[bad].sum() / geo.vol_total)


def _per_layer(values: np.ndarray, layer: np.ndarray, n_layers: int) -> np.ndarray:
    return np.bincount(layer, values, minlength=n_layers)


def _high_risk(geo: EstimateGeometry, grad, gn, dF: float, e: EstimateParams) -> np.ndarray:
    """Expected high-risk vertices per tet ``(m,)`` (module notes, V_U)."""
    k1, k2 = level_set_curvatures(geo.G, geo.avg, geo.T, grad, e.smoothing)
    with np.errstate(invalid="ignore", divide="ignore"):
        sv = (2 / np.pi) * np.arctan2(k1 + k2, k2 - k1)
        cv = np.sqrt(0.5 * (k1**2 + k2**2)) * (e.cv_length * e.curvature_gain)
    risk = (sv < e.sv_max) & (cv > e.cv_min) & np.isfinite(sv)
    a_vertex = np.sqrt(3) / 2 * e.remesh_edge**2
    return np.where(risk, geo.vol * gn / (dF * a_vertex), 0.0)


def _staircase(geo: EstimateGeometry, grad, gn, dF: float) -> np.ndarray:
    """Staircase volume per surface face ``(k,)`` mm^3 (module notes, VE)."""
    ft = geo.face_tet
    with np.errstate(invalid="ignore", divide="ignore"):
        h = dF / gn[ft]
        cos = np.abs(np.einsum("ij,ij->i", grad[ft], geo.face_normal)) / gn[ft]
    return geo.face_area * np.minimum(h, 1e6) * cos / 2


def _overhang_count(geo: EstimateGeometry, grad, gn, overhang_deg: float) -> int:
    """Surface vertices whose printing direction is past ``overhang_deg`` from the normal."""
    with np.errstate(invalid="ignore", divide="ignore"):
        d = geo.avg_surf @ (grad / gn[:, None])
        dn = np.linalg.norm(d, axis=1)
        c = np.einsum("ij,ij->i", d, geo.surf_normals) / dn
    return int(np.count_nonzero(c < np.cos(np.radians(overhang_deg))))


def estimate_scores(
    geo: EstimateGeometry,
    phi: np.ndarray,
    grad: np.ndarray,
    *,
    layer_height: float,
    h_min: float,
    h_max: float,
    params: EstimateParams | None = None,
) -> Scores:
    """Fast estimate of VE, V_U, S_E and the exact V_O of a field (see the module notes).

    Parameters
    ----------
    geo : EstimateGeometry of the mesh
    phi : (n,) field values, mm
    grad : (m,3) per-tet gradient of phi
    layer_height : float, dF, mm: layers are the level sets ``phi = k dF``
    h_min, h_max : float, mm, the thickness range of :func:`thickness_violation`
    params : EstimateParams (thresholds; defaults: the paper's)

    Returns
    -------
    Scores with ``source="estimate"``; :meth:`Scores.rejected` when ``phi`` or ``grad`` is not
    finite.
    """
    e = params or EstimateParams()
    dF = layer_height
    if not (np.all(np.isfinite(grad)) and np.all(np.isfinite(phi))):
        return Scores.rejected()
    gn = np.linalg.norm(grad, axis=1)
    vu_tet = _high_risk(geo, grad, gn, dF, e)
    ve_face = _staircase(geo, grad, gn, dF)
    # layer index of each tet / face by its mean phi
    n_layers = max(int(np.floor(np.max(phi) / dF + 1e-9)), 1)
    tl = np.clip((phi[geo.T].mean(axis=1) / dF).astype(np.int64), 0, n_layers - 1)
    fl = np.clip((phi[geo.face_vertices].mean(axis=1) / dF).astype(np.int64), 0, n_layers - 1)
    vu_layer = _per_layer(vu_tet, tl, n_layers)
    ve_layer = _per_layer(ve_face, fl, n_layers)
    se = int(np.count_nonzero((vu_layer > e.k1_vu) | (ve_layer > e.k2_ve)))
    return Scores(
        VE=float(ve_face.sum()),
        VU=float(vu_tet.sum()),
        VO=float(_overhang_count(geo, grad, gn, e.overhang_deg)),
        SE=float(se),
        n_layers=n_layers,
        thickness_violation=thickness_violation(geo, grad, dF, h_min, h_max),
        source="estimate",
    )
