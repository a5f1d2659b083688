"""Manufacturability metrics of curved layers (paper §2.5, Eq. 6–11; §3.1.3).

Takes a :class:`~curvelab.tetmesh.TetMesh`, its fabrication field (``phi (n,)`` and a per-tet
printing direction) and the layers sliced from it; gives per layer and in total:

* ``H_K`` / ``V_U``: high-risk (gouging-prone) vertices of the remeshed layer, from the shape
  index ``S_V`` and curvedness ``C_V`` (Eq. 6–8; §2.5.1);
* ``H_V`` / ``VE``: volumetric error between adjacent layers by the prism model (Eq. 9–10;
  §2.5.2), mm^3;
* ``V_O``: boundary-surface vertices of the tet mesh in overhang, and the overhanging area
  (Eq. 11; §2.5.3);
* local thickness statistics and the points outside ``[h_min, h_max]``; erroneous layers
  ``S_E`` (``H_K > K1`` or ``H_V > K2``; §3.1.3).

Conventions (DESIGN.md, "Definitions and defaults"):

* Principal curvatures ``k1 <= k2`` (1/mm) are signed so that a surface that is convex seen from
  above along the printing direction (the layer normal) is positive: a dome under a nozzle
  pointing down onto it has ``k1 = k2 = +1/R``, a bowl ``-1/R``.
* Shape index ``S_V = (2/pi) atan2(k2 + k1, k2 - k1)``: in ``[-1, 1]``; an umbilic point
  (``k1 == k2 != 0``) gets ``sign(k1)``, a planar point (curvedness below
  :attr:`MetricParams.planar_tol`) gets 0.
* Curvatures come from a least-squares quadric fit over the vertices within
  ``MetricParams.curvature_radius`` (3 mm) of each vertex of the remeshed layer: the scale at
  which a layer is "curved" is stated, not left to the mesh density.
* Curvedness ``C_V`` is dimensionless: ``L_ref * sqrt((k1^2 + k2^2) / 2)`` with
  ``L_ref = MetricParams.curvature_length`` (46 mm by default). Why: the paper gives C_V no
  unit, and its threshold (``C_V > 4``) and figures (max C_V 5–8 on a kitten layer) would mean
  radii of curvature of 0.12–0.25 mm if read in 1/mm on a ~100 mm part, finer than a 1 mm
  nozzle can even lay down. They are consistent with curvature measured on the models at the
  unit scale they are distributed in: the kitten is ~2 units tall and prints at 92 mm, a factor
  of 46. Multiplying by ``L_ref = 46 mm`` reproduces that reading on the printed kitten and makes
  the threshold an explicit length: ``C_V > 4`` means a radius of curvature below
  ``L_ref / 4 = 11.5 mm`` (for an umbilic point). To get a scale-free criterion on other models,
  pass ``L_ref`` = half the model height (the kitten's 92 mm / 2).

* Volumetric error: boundary loops resampled every ``boundary_spacing`` mm; each sample's
  partner is the closest point of the adjacent layer's boundary polyline (the dense limit of the
  paper's nearest boundary vertex, so that totals do not depend on mesh density).
* Overhang: vertices standing on the platform (the field's base) are never overhangs.

Every function is a plain function over arrays; nothing here prints or writes files.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, fields

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from curvelab.errors import InputError
from curvelab.layers import Layer
from curvelab.meshops import boundary_edges, face_islands, tet_gradient, vertex_normals
from curvelab.remesh import FEATURE_DEG, ITERATIONS, MIN_FACES, canonical_layer
from curvelab.tetmesh import TetMesh, find_base

__all__ = [
    "MetricParams",
    "LayerRow",
    "LayerMetrics",
    "Overhang",
    "principal_curvatures",
    "shape_index",
    "curvedness",
    "high_risk",
    "resample_loop",
    "volumetric_error",
    "volumetric_error_detail",
    "VolumeErrorDetail",
    "vertex_directions",
    "surface_normals",
    "overhang",
    "thickness_stats",
    "evaluate_layers",
    "row_fields",
]


# --------------------------------------------------------------------------------------------
# Parameters


@dataclass(frozen=True, kw_only=True)
class MetricParams:
    """Parameters of the manufacturability metrics (defaults: DESIGN.md and the paper).

    Attributes
    ----------
    remesh : bool
        Remesh layers isotropically before curvature (DESIGN "Remeshing"). False measures the
        layers as sliced (about 3x faster) and counts H_K as the number of vertices an
        isotropic mesh at ``target_edge`` would have in the high-risk area
        (area / (sqrt(3)/2 e^2)), so that it still does not depend on mesh density.
    target_edge : float
        Remeshing target edge length, mm (DESIGN: the nozzle diameter, 1 mm).
    remesh_iterations : int
        Remesher rounds (2: edge lengths within [0.6, 1.45] x target for 90 % of edges on the
        kitten's layers; more rounds cost time and change H_K by a few per cent).
    remesh_feature_deg : float
        Interior edges with a larger dihedral angle are kept as creases, degrees.
    curvature_length : float
        ``L_ref`` in mm: C_V = L_ref * (RMS principal curvature in 1/mm); see the module notes.
    curvature_radius : float or None
        Radius of the neighbourhood of the curvature fit, mm (vertices within it on the same
        sheet). 3 mm averages out the facets of marching tetrahedra on ~1.5 mm tets and the
        jitter of remeshing at 1 mm, and keeps concave features a few mm wide. None: use the
        ``curvature_ring``-ring instead.
    curvature_ring : int
        k-ring of the curvature fit when ``curvature_radius`` is None.
    curvature_method : str
        ``"quadric"`` (own least-squares height-function fit, vectorised) or ``"igl"``
        (``igl.principal_curvature``; vertices it rejects fall back to the quadric fit).
    planar_tol : float
        RMS curvature (1/mm) below which a point counts as planar (S_V = 0).
    sv_max, cv_min : float
        High-risk vertex: ``S_V < sv_max and C_V > cv_min`` (Eq. 8: 0.2 and 4).
    boundary_spacing : float
        Arc length between samples of the boundary loops in the prism model, mm (§2.5.2).
    max_gap : float
        Boundary samples whose nearest counterpart on the adjacent layer is farther than this
        (mm) form no prism (a layer island that ends, rather than a staircase step).
    overhang_deg : float
        Overhang where the angle between printing direction and outward normal exceeds this,
        degrees (§2.5.3: 135).
    base_tol : float
        Surface vertices within this height of the platform (mm) stand on it and are never
        overhangs (DESIGN "Base vertices": 0.5 mm). Used when the field carries no base.
    h_min, h_max : float
        Admissible local thickness, mm (§3.1.3: 0.1 and 0.9).
    max_high_risk : int
        K1: a layer with more high-risk vertices is erroneous (§3.1.3: 6).
    max_volume_error : float
        K2: a layer with a larger volumetric error is erroneous, mm^3 (§3.1.3: 200).
    """

    remesh: bool = True
    target_edge: float = 1.0  # mm, DESIGN "Remeshing" (nozzle diameter)
    remesh_iterations: int = ITERATIONS  # curvelab.remesh
    remesh_feature_deg: float = FEATURE_DEG  # deg, curvelab.remesh
    curvature_length: float = 46.0  # mm, L_ref of C_V (see module notes)
    curvature_radius: float | None = 3.0  # mm
    curvature_ring: int = 2
    curvature_method: str = "quadric"
    planar_tol: float = 1e-6  # 1/mm
    sv_max: float = 0.2  # Eq. 8
    cv_min: float = 4.0  # Eq. 8
    boundary_spacing: float = 0.5  # mm, §2.5.2
    max_gap: float = 10.0  # mm
    overhang_deg: float = 135.0  # deg, §2.5.3
    base_tol: float = 0.5  # mm, DESIGN "Base vertices"
    h_min: float = 0.1  # mm, §3.1.3
    h_max: float = 0.9  # mm, §3.1.3
    max_high_risk: int = 6  # K1, §3.1.3
    max_volume_error: float = 200.0  # K2, mm^3, §3.1.3

    def __post_init__(self):
        def pos(name):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InputError(f"{name}: must be a finite number > 0, got {v!r}")

        for name in ("target_edge", "curvature_length", "boundary_spacing", "max_gap", "h_max"):
            pos(name)
        if self.curvature_radius is not None:
            pos("curvature_radius")
        if not (0.0 <= self.remesh_feature_deg <= 180.0):
            raise InputError(
                f"remesh_feature_deg: must be in [0, 180] degrees, got {self.remesh_feature_deg!r}"
            )
        for name in ("remesh_iterations", "curvature_ring"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 1 <= v <= 10):
                raise InputError(f"{name}: must be an integer in [1, 10], got {v!r}")
        if self.curvature_method not in ("quadric", "igl"):
            raise InputError(
                f"curvature_method: expected 'quadric' or 'igl', got {self.curvature_method!r}"
            )
        if not (math.isfinite(self.planar_tol) and self.planar_tol >= 0):
            raise InputError(f"planar_tol: must be finite and >= 0, got {self.planar_tol!r}")
        if not (-1.0 <= self.sv_max <= 1.0):
            raise InputError(f"sv_max: must be in [-1, 1], got {self.sv_max!r}")
        if not (math.isfinite(self.cv_min) and self.cv_min >= 0):
            raise InputError(f"cv_min: must be finite and >= 0, got {self.cv_min!r}")
        if not (90.0 <= self.overhang_deg <= 180.0):
            raise InputError(
                f"overhang_deg: must be in [90, 180] degrees, got {self.overhang_deg!r}"
            )
        if not (math.isfinite(self.base_tol) and self.base_tol >= 0):
            raise InputError(f"base_tol: must be finite and >= 0 mm, got {self.base_tol!r}")
        if not (math.isfinite(self.h_min) and 0 <= self.h_min < self.h_max):
            raise InputError(
                f"h_min: must satisfy 0 <= h_min < h_max = {self.h_max}, got {self.h_min!r}"
            )
        if not (isinstance(self.max_high_risk, int) and self.max_high_risk >= 0):
            raise InputError(f"max_high_risk: must be an integer >= 0, got {self.max_high_risk!r}")
        if not (math.isfinite(self.max_volume_error) and self.max_volume_error >= 0):
            raise InputError(
                f"max_volume_error: must be finite and >= 0 mm^3, got {self.max_volume_error!r}"
            )


# --------------------------------------------------------------------------------------------
# Curvature, shape index, curvedness (Eq. 6–8)


def _ring_pairs(F: np.ndarray, n: int, ring: int) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) pairs, j != i, with j in the ``ring``-ring of i, sorted by i."""
    if len(F) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n)).tocsr()
    A = ((A + A.T) > 0).astype(np.float64)
    R = A.copy()
    for _ in range(ring - 1):
        R = ((R + R @ A) > 0).astype(np.float64)
    R = R.tocsr()
    row = np.repeat(np.arange(n, dtype=np.int64), np.diff(R.indptr))  # sorted by row
    col = R.indices.astype(np.int64)
    keep = row != col
    return row[keep], col[keep]


def _ball_pairs(V: np.ndarray, N: np.ndarray, F: np.ndarray, radius: float):
    """(i, j) pairs, j != i, with |V_j - V_i| <= radius on the same sheet, sorted by i.

    Same sheet: the pair is in the same connected component and the normals differ by less
    than 90 degrees, so that a fold or a nearby island of the layer never enters a fit.
    """
    import igl

    P = cKDTree(V).query_pairs(radius, output_type="ndarray")
    if len(P) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    comp = igl.vertex_components(F) if len(F) else np.zeros(len(V), np.int64)
    keep = (comp[P[:, 0]] == comp[P[:, 1]]) & (np.einsum("ij,ij->i", N[P[:, 0]], N[P[:, 1]]) > 0)
    P = P[keep]
    i = np.concatenate([P[:, 0], P[:, 1]])
    j = np.concatenate([P[:, 1], P[:, 0]])
    o = np.argsort(i, kind="stable")
    return i[o].astype(np.int64), j[o].astype(np.int64)


def _quadric_curvatures(V, F, N, ring, radius=None):
    """Least-squares height-function fit ``w = a u^2 + b uv + c v^2 + d u + e v`` per vertex in
    the frame of its normal; curvatures from the shape operator of the fitted graph.

    Returns (k1, k2, ok) with k1 <= k2 in 1/mm, signed positive where convex seen along N.
    """
    n = len(V)
    k1 = np.zeros(n)
    k2 = np.zeros(n)
    ok = np.zeros(n, dtype=bool)
    if n == 0 or len(F) == 0:
        return k1, k2, ok
    if radius is None:
        i, j = _ring_pairs(F, n, ring)
    else:
        i, j = _ball_pairs(V, N, F, radius)
    nrm = np.linalg.norm(N, axis=1)
    good_n = nrm > 0.5
    # Tangent frame per vertex.
    Nn = np.where(good_n[:, None], N / np.where(nrm > 0, nrm, 1.0)[:, None], [0.0, 0.0, 1.0])
    helper = np.where(np.abs(Nn[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(Nn, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(Nn, t1)
    D = V[j] - V[i]
    dist = np.linalg.norm(D, axis=1)
    cnt = np.bincount(i, minlength=n)
    scale = np.bincount(i, weights=dist, minlength=n) / np.maximum(cnt, 1)
    scale = np.where(scale > 0, scale, 1.0)
    s = scale[i]
    u = np.einsum("ij,ij->i", D, t1[i]) / s
    v = np.einsum("ij,ij->i", D, t2[i]) / s
    w = np.einsum("ij,ij->i", D, Nn[i]) / s
    cols = (u * u, u * v, v * v, u, v)  # design columns; target w
    iu, ju = np.triu_indices(5)
    prod = np.empty((len(iu) + 5, len(i)))
    for k, (a, b) in enumerate(zip(iu, ju, strict=True)):
        np.multiply(cols[a], cols[b], out=prod[k])
    for a in range(5):
        np.multiply(cols[a], w, out=prod[len(iu) + a])
    # Pairs come sorted by i (CSR order): sum each vertex's contiguous run.
    has = cnt > 0
    starts = np.concatenate([[0], np.cumsum(cnt)[:-1]])[has]
    sums = np.zeros((n, prod.shape[0]))
    if len(starts):
        sums[has] = np.add.reduceat(prod, starts, axis=1).T
    ATA = np.zeros((n, 5, 5))
    ATA[:, iu, ju] = sums[:, : len(iu)]
    ATA[:, ju, iu] = sums[:, : len(iu)]
    ATb = sums[:, len(iu) :]
    full = cnt >= 6
    quad = (cnt >= 3) & ~full
    coef = np.zeros((n, 5))
    for mask, k in ((full, 5), (quad, 3)):
        if not mask.any():
            continue
        M = ATA[mask][:, :k, :k]
        tr = np.trace(M, axis1=1, axis2=2)
        M = M + (1e-10 * np.maximum(tr, 1e-300))[:, None, None] * np.eye(k)
        coef[mask, :k] = np.linalg.solve(M, ATb[mask][:, :k, None])[..., 0]
        # Reject ill-conditioned fits (neighbours on a line, collapsed neighbourhoods): the
        # Cholesky pivots bound the spread of the eigenvalues from below.
        dg = np.diagonal(np.linalg.cholesky(M), axis1=1, axis2=2) ** 2
        ok[np.flatnonzero(mask)] = dg.min(axis=1) > 1e-8 * dg.max(axis=1)
    a, b, c, d, e = coef.T
    a, b, c = a / scale, b / scale, c / scale  # back to 1/mm
    # Shape operator S = I^-1 II of the graph at the origin.
    g = 1.0 + d * d + e * e
    sq = np.sqrt(g)
    II = np.stack([2 * a, b, b, 2 * c], axis=1).reshape(-1, 2, 2) / sq[:, None, None]
    Iinv = (
        np.stack([1 + e * e, -d * e, -d * e, 1 + d * d], axis=1).reshape(-1, 2, 2)
        / g[:, None, None]
    )
    S = Iinv @ II
    tr = S[:, 0, 0] + S[:, 1, 1]
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    disc = np.sqrt(np.maximum(0.25 * tr * tr - det, 0.0))
    # w grows along the normal, so a dome (convex seen from the normal side) has w_uu < 0.
    lam_hi = 0.5 * tr + disc
    lam_lo = 0.5 * tr - disc
    k1 = -lam_hi
    k2 = -lam_lo
    ok &= good_n & np.isfinite(k1) & np.isfinite(k2)
    k1 = np.where(ok, k1, 0.0)
    k2 = np.where(ok, k2, 0.0)
    return k1, k2, ok


def principal_curvatures(
    V: np.ndarray,
    F: np.ndarray,
    normals: np.ndarray | None = None,
    *,
    ring: int = 2,
    radius: float | None = None,
    method: str = "quadric",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed principal curvatures of a triangle mesh at its vertices.

    Parameters
    ----------
    V : (k,3) float64 vertices, mm
    F : (f,3) int64 triangles; with ``normals`` None their orientation fixes the sign
    normals : (k,3) float64, optional
        Unit vertex normals pointing along the printing direction (``Layer.normals``).
    ring : int
        Neighbourhood of the fit (k-ring), >= 1 (``"igl"`` uses at least 2).
    radius : float, optional
        Fit over the vertices within this distance (mm) on the same sheet instead of the ring
        (``"quadric"`` only).
    method : {"quadric", "igl"}
        ``"quadric"``: least-squares fit of a height function ``w = a u^2 + b uv + c v^2 +
        d u + e v`` in the frame of each vertex normal (the same fit as libigl's, to 1e-9 on the
        same ring, vectorised over vertices). ``"igl"``: ``igl.principal_curvature``; vertices it
        rejects, and meshes too small for it, fall back to the quadric fit.

    Returns
    -------
    k1, k2 : (k,) float64, ``k1 <= k2``, 1/mm; positive where the surface is convex seen from
        the normal side (a dome seen from above); 0 where no fit was possible
    ok : (k,) bool, False where no fit was possible (isolated vertex, < 3 neighbours, collinear)
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    if method not in ("quadric", "igl"):
        raise InputError(f"method: expected 'quadric' or 'igl', got {method!r}")
    if isinstance(ring, bool) or int(ring) != ring or ring < 1:
        raise InputError(f"ring: must be an integer >= 1, got {ring!r}")
    if radius is not None and not (np.isfinite(radius) and radius > 0):
        raise InputError(f"radius: must be a finite length > 0 mm, got {radius}")
    normals = vertex_normals(V, F) if normals is None else np.asarray(normals, dtype=np.float64)
    if normals.shape != V.shape:
        raise InputError(f"normals: expected shape {V.shape}, got {normals.shape}")
    if method == "igl" and len(F) >= MIN_FACES:
        import igl

        try:
            _, _, pmax, pmin, bad = igl.principal_curvature(V, F, radius=max(2, int(ring)))
        except Exception:  # igl rejects some meshes: the quadric fit takes over
            pmax = pmin = None
        if pmax is not None:
            # igl's sign follows its own normals (from F); align with the given ones.
            sgn = np.sign(np.einsum("ij,ij->i", vertex_normals(V, F), normals))
            sgn = np.where(sgn == 0, 1.0, sgn)
            a, b = pmin * sgn, pmax * sgn
            use = np.ones(len(V), dtype=bool)
            use[np.asarray(bad, dtype=np.int64)] = False
            use &= np.isfinite(a) & np.isfinite(b)
            k1, k2 = np.minimum(a, b), np.maximum(a, b)
            if use.all():
                return k1, k2, use
            q1, q2, qok = _quadric_curvatures(V, F, normals, int(ring), radius)
            return np.where(use, k1, q1), np.where(use, k2, q2), use | qok
    return _quadric_curvatures(V, F, normals, int(ring), radius)


def shape_index(k1: np.ndarray, k2: np.ndarray, *, planar_tol: float = 1e-6) -> np.ndarray:
    """Shape index S_V (Eq. 6), ``(2/pi) atan2(k2 + k1, k2 - k1)`` for ``k1 <= k2``.

    Returns ``(k,)`` in [-1, 1]: 1 dome, 0.5 ridge (cylinder), 0 saddle, -0.5 rut, -1 bowl.
    Umbilic points (``k1 == k2 != 0``) get ``sign(k1)``; planar points (RMS curvature below
    ``planar_tol``, 1/mm) get 0 by convention. Inputs in either order are sorted first.
    """
    k1 = np.asarray(k1, dtype=np.float64)
    k2 = np.asarray(k2, dtype=np.float64)
    lo, hi = np.minimum(k1, k2), np.maximum(k1, k2)
    S = (2.0 / np.pi) * np.arctan2(hi + lo, hi - lo)
    flat = np.sqrt(0.5 * (lo * lo + hi * hi)) <= planar_tol
    return np.where(flat, 0.0, S)


def curvedness(k1: np.ndarray, k2: np.ndarray, *, length: float = 46.0) -> np.ndarray:
    """Curvedness C_V (Eq. 7) made dimensionless: ``length * sqrt((k1^2 + k2^2) / 2)``.

    ``k1, k2`` in 1/mm, ``length`` (L_ref) in mm; see the module notes for why 46 mm.
    """
    k1 = np.asarray(k1, dtype=np.float64)
    k2 = np.asarray(k2, dtype=np.float64)
    return float(length) * np.sqrt(0.5 * (k1 * k1 + k2 * k2))


def high_risk(
    S: np.ndarray, C: np.ndarray, *, sv_max: float = 0.2, cv_min: float = 4.0
) -> np.ndarray:
    """High-risk (gouging-prone) vertices, Eq. 8: ``S_V < sv_max and C_V > cv_min``; (k,) bool."""
    return (np.asarray(S) < sv_max) & (np.asarray(C) > cv_min)


# --------------------------------------------------------------------------------------------
# Volumetric error (Eq. 9–10)


def resample_loop(P: np.ndarray, spacing: float) -> np.ndarray:
    """Points at equal arc length along the closed polyline ``P (l,3)``.

    The count is ``ceil(length / spacing)`` (at least 3), so the step is at most ``spacing``.
    Sampling starts at the lexicographically smallest vertex (x, then y, then z), so the result
    depends on the geometry, not on vertex numbering. Returns ``(s,3)``; a loop of zero length
    gives its single point.
    """
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    if len(P) == 0:
        return P
    s0 = np.lexsort((P[:, 2], P[:, 1], P[:, 0]))[0]
    P = np.roll(P, -s0, axis=0)
    Q = np.roll(P, -1, axis=0)
    seg = np.linalg.norm(Q - P, axis=1)
    L = seg.sum()
    if not L > 0:
        return P[:1]
    ns = max(3, int(math.ceil(L / spacing - 1e-9)))
    t = np.arange(ns) * (L / ns)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    k = np.clip(np.searchsorted(cum, t, side="right") - 1, 0, len(P) - 1)
    frac = np.divide(t - cum[k], seg[k], out=np.zeros(ns), where=seg[k] > 0)
    return P[k] + frac[:, None] * (Q[k] - P[k])


def _tri_area(a, b, c):
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def _loops_samples(layer: Layer, spacing: float):
    loops = [resample_loop(layer.V[lp], spacing) for lp in layer.boundary_loops if len(lp) >= 2]
    return [s for s in loops if len(s) >= 3]


@dataclass(frozen=True, eq=False)
class VolumeErrorDetail:
    """The cross-sections of the prism model between two layers (see :func:`volumetric_error`).

    ``samples`` are on the boundary with fewer samples; ``partner`` the closest point of the
    other boundary; ``foot`` the third corner; ``area`` mm^2 (0 where unmatched); ``loop`` the
    loop each sample belongs to; ``volume`` the total, mm^3.
    """

    volume: float
    samples: np.ndarray  # (s,3) points on the shorter boundary
    partner: np.ndarray  # (s,3) nearest sample on the other boundary
    foot: np.ndarray  # (s,3) third corner of each cross-section
    area: np.ndarray  # (s,) cross-section areas, mm^2 (0 where unmatched)
    matched: np.ndarray  # (s,) bool
    loop: np.ndarray  # (s,) loop id of each sample


def volumetric_error_detail(
    layer_a: Layer,
    layer_b: Layer,
    spacing: float = 0.5,
    *,
    max_gap: float = 10.0,
    jump: float = 4.0,
) -> VolumeErrorDetail:
    """The prism model of :func:`volumetric_error` with its cross-sections (for tests and plots).

    ``jump``: a prism edge between consecutive partners (or feet) longer than ``jump`` times the
    sample step means the correspondence jumped to another part of the other boundary; that
    edge then counts as long as the step itself.
    """
    import igl

    if not (np.isfinite(spacing) and spacing > 0):
        raise InputError(f"spacing: must be a finite arc length > 0 mm, got {spacing}")
    empty = VolumeErrorDetail(
        0.0, *(np.zeros((0, 3)),) * 3, np.zeros(0), np.zeros(0, bool), np.zeros(0, int)
    )
    sa, sb = _loops_samples(layer_a, spacing), _loops_samples(layer_b, spacing)
    if not sa or not sb or len(layer_a.F) == 0 or len(layer_b.F) == 0:
        return empty
    na, nb = sum(len(s) for s in sa), sum(len(s) for s in sb)
    # Iterate over the boundary with fewer samples (the paper's m < n).
    if nb < na:
        S, sS, L = layer_b, sb, layer_a
    else:
        S, sS, L = layer_a, sa, layer_b
    P = np.concatenate(sS)
    loop = np.concatenate([np.full(len(s), k) for k, s in enumerate(sS)])
    # Partner: the closest point of the other boundary polyline (the limit of the paper's nearest
    # boundary vertex as the sampling gets dense; a nearest *sample* would add up to half a
    # sample step of tangential offset to every cross-section).
    BL = boundary_edges(L.F)
    d2, _, Q = igl.point_mesh_squared_distance(P, np.asarray(L.V, float), BL)
    matched = np.sqrt(d2) <= max_gap
    # Third corner: the foot of the inner boundary point on the other layer. Which of the two
    # boundary points is inner is decided per sample by the larger triangle: projecting the
    # outer point onto the other layer lands on that layer's boundary (next to its partner) and
    # gives a sliver.
    _, _, f1 = igl.point_mesh_squared_distance(P, np.asarray(L.V, float), np.asarray(L.F, np.int64))
    _, _, f2 = igl.point_mesh_squared_distance(Q, np.asarray(S.V, float), np.asarray(S.F, np.int64))
    A1, A2 = _tri_area(P, Q, f1), _tri_area(P, Q, f2)
    use1 = A1 >= A2
    foot = np.where(use1[:, None], f1, f2)
    area = np.where(matched, np.maximum(A1, A2), 0.0)
    vol = 0.0
    start = 0
    for s in sS:
        k = np.arange(start, start + len(s))
        nxt = np.roll(k, -1)
        both = matched[k] & matched[nxt]
        l1 = np.linalg.norm(P[nxt] - P[k], axis=1)
        l2 = np.linalg.norm(Q[nxt] - Q[k], axis=1)
        l3 = np.linalg.norm(foot[nxt] - foot[k], axis=1)
        # Where the nearest-vertex correspondence jumps (to another part of the other boundary),
        # that edge is not a prism edge: use the sample step instead.
        cap = jump * np.maximum(l1, spacing)
        l2 = np.where(l2 > cap, l1, l2)
        l3 = np.where(l3 > cap, l1, l3)
        H = (l1 + l2 + l3) / 3.0
        A = 0.5 * (area[k] + area[nxt])
        vol += float(np.sum(np.where(both, A * H, 0.0)))
        start += len(s)
    return VolumeErrorDetail(vol, P, Q, foot, area, matched, loop)


def volumetric_error(
    layer_a: Layer, layer_b: Layer, spacing: float = 0.5, *, max_gap: float = 10.0
) -> float:
    """Volumetric error H_V between two adjacent layers by the oblique-prism model, mm^3.

    Both layers' boundary loops are resampled every ``spacing`` mm (so the result does not
    depend on mesh density). For each sample ``p`` of the boundary with fewer samples, its
    partner ``q`` is the nearest sample of the other boundary (Euclidean); the cross-section is
    the triangle ``(p, q, f)`` with ``f`` the foot of the inner of the two points on the other
    layer (its height ``|f - q|`` or ``|f - p|`` is the local layer thickness). Consecutive
    cross-sections of a loop bound an oblique prism of volume ``A * (l1 + l2 + l3) / 3``
    (Eq. 9; A the mean of the two areas, l the lengths of its three edges); H_V is their sum
    (Eq. 10).

    Parameters
    ----------
    layer_a, layer_b : Layer
    spacing : float
        Arc length between boundary samples, mm.
    max_gap : float
        Samples whose partner is farther than this (mm) are unmatched and form no prism.

    Returns
    -------
    float, mm^3; 0 when either layer has no boundary.

    Notes
    -----
    For nested planar layers of a solid of revolution the sum is the revolved volume of the
    triangles (Pappus), i.e. the exact volume between the staircase of cylinders at the smaller
    radius and the frusta through consecutive boundary circles; the chord-vs-arc difference to a
    curved profile (sphere) is not counted, so it underestimates there by O(h / R).
    """
    return volumetric_error_detail(layer_a, layer_b, spacing, max_gap=max_gap).volume


# --------------------------------------------------------------------------------------------
# Overhang (Eq. 11)


def vertex_directions(mesh: TetMesh, direction: np.ndarray) -> np.ndarray:
    """Unit printing direction per vertex ``(n,3)`` from a per-tet or per-vertex field.

    A per-tet field ``(m,3)`` is normalised per tet and averaged into each vertex with tet-volume
    weights; a per-vertex field ``(n,3)`` is just normalised (a mesh with as many tets as vertices
    takes it as per-vertex). Vertices with a zero result get ``mesh.up``.
    """
    D = np.asarray(direction, dtype=np.float64)
    n, m = mesh.n_vertices, mesh.n_tets
    if D.ndim != 2 or D.shape[1] != 3 or D.shape[0] not in (n, m):
        raise InputError(
            f"direction: expected shape ({n},3) per vertex or ({m},3) per tet, got {D.shape}"
        )
    if not np.all(np.isfinite(D)):
        raise InputError(f"direction: {int((~np.isfinite(D)).any(1).sum())} rows are not finite")
    if D.shape[0] != n:
        nd = np.linalg.norm(D, axis=1, keepdims=True)
        U = np.divide(D, nd, out=np.zeros_like(D), where=nd > 0) * np.abs(mesh.volumes)[:, None]
        D = np.zeros((n, 3))
        for c in range(4):
            np.add.at(D, mesh.T[:, c], U)
    nd = np.linalg.norm(D, axis=1, keepdims=True)
    return np.where(nd > 0, D / np.where(nd > 0, nd, 1.0), mesh.up[None, :])


def surface_normals(mesh: TetMesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Outward unit normals and areas at the boundary-surface vertices.

    Returns
    -------
    ids : (s,) int64 ``mesh.surface_vertices``
    normals : (s,3) area-weighted unit outward normals
    area : (s,) vertex areas (a third of the incident boundary triangles' area), mm^2
    """
    BF = mesh.boundary_faces
    ids = mesh.surface_vertices
    c = np.cross(mesh.V[BF[:, 1]] - mesh.V[BF[:, 0]], mesh.V[BF[:, 2]] - mesh.V[BF[:, 0]])
    N = np.zeros((mesh.n_vertices, 3))
    A = np.zeros(mesh.n_vertices)
    a = 0.5 * np.linalg.norm(c, axis=1) / 3.0
    for k in range(3):
        np.add.at(N, BF[:, k], c)
        np.add.at(A, BF[:, k], a)
    N = N[ids]
    nn = np.linalg.norm(N, axis=1, keepdims=True)
    return ids, np.divide(N, nn, out=np.zeros_like(N), where=nn > 0), A[ids]


@dataclass(frozen=True, eq=False)
class Overhang:
    """Overhang at the part's boundary-surface vertices (§2.5.3).

    Attributes
    ----------
    vertices : (s,) int64 surface vertex ids (``mesh.surface_vertices``)
    angle_deg : (s,) angle between printing direction and outward normal, degrees
    supported : (s,) bool, vertices standing on the platform (never overhangs)
    mask : (s,) bool, overhanging vertices (angle > threshold and not supported)
    count : int, V_O
    area : float, overhanging area (vertex areas of the overhanging vertices), mm^2
    """

    vertices: np.ndarray
    angle_deg: np.ndarray
    supported: np.ndarray
    mask: np.ndarray
    count: int
    area: float


def overhang(
    mesh: TetMesh,
    direction: np.ndarray,
    *,
    max_angle_deg: float = 135.0,
    base: np.ndarray | None = None,
    base_tol: float = 0.5,
) -> Overhang:
    """Overhanging boundary-surface vertices, V_O (Eq. 11 with the 135 deg criterion).

    Parameters
    ----------
    mesh : TetMesh
    direction : (n,3) per-vertex or (m,3) per-tet printing direction (grad phi, any length)
    max_angle_deg : float
        A vertex overhangs where angle(direction, outward normal) > this, degrees.
    base : (b,) int64, optional
        Vertices standing on the platform (the field's base); default: :func:`find_base`
        with ``base_tol``.
    base_tol : float
        mm, used only when ``base`` is None.

    Returns
    -------
    Overhang
    """
    if not (90.0 <= max_angle_deg <= 180.0):
        raise InputError(f"max_angle_deg: must be in [90, 180] degrees, got {max_angle_deg}")
    D = vertex_directions(mesh, direction)
    ids, N, A = surface_normals(mesh)
    cosang = np.clip(np.einsum("ij,ij->i", D[ids], N), -1.0, 1.0)
    ang = np.degrees(np.arccos(cosang))
    if base is None:
        base = find_base(mesh, base_tol)
    on_base = np.zeros(mesh.n_vertices, dtype=bool)
    on_base[np.asarray(base, dtype=np.int64)] = True
    supported = on_base[ids]
    mask = (ang > max_angle_deg) & ~supported & (np.linalg.norm(N, axis=1) > 0)
    return Overhang(
        vertices=ids,
        angle_deg=ang,
        supported=supported,
        mask=mask,
        count=int(mask.sum()),
        area=float(A[mask].sum()),
    )


# --------------------------------------------------------------------------------------------
# Thickness


def thickness_stats(thickness: np.ndarray, h_min: float = 0.1, h_max: float = 0.9) -> dict:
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
    A = np.zeros(len(V))
    if len(F):
        a = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
        for k in range(3):
            np.add.at(A, F[:, k], a / 3.0)
    return A


@dataclass(frozen=True, eq=False)
class _Part:
    layer: Layer
    degenerate: bool
    note: str
    S: np.ndarray
    C: np.ndarray
    risk: np.ndarray
    ok: np.ndarray
    t_remesh: float
    t_curv: float


def _layer_part(layer: Layer, params: MetricParams) -> _Part:
    """Remeshing and curvature of one layer (the per-layer, parallelisable part)."""
    from curvelab.remesh import _remesh

    t = time.process_time()
    if params.remesh:
        lay, why = _remesh(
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
    is_deg = why is not None or len(lay.F) < MIN_FACES or not lay.area > 0
    if not is_deg and not ok.any():
        is_deg, note = True, "no curvature fit at any vertex"
    if is_deg and not note:
        note = f"{len(lay.F)} triangles, area {lay.area:.3g} mm^2"
    R = high_risk(S, C, sv_max=params.sv_max, cv_min=params.cv_min) & ok
    if is_deg:  # curvature at sub-target resolution is not meaningful: count nothing
        R = np.zeros(len(lay.V), dtype=bool)
    return _Part(lay, is_deg, note, S, C, R, ok, t_remesh, time.process_time() - t)


def _chunk(layers: list, params: MetricParams):
    """Parts of consecutive layers and the volumetric errors of the pairs inside the chunk."""
    parts = [_layer_part(lay, params) for lay in layers]
    t = time.process_time()
    hv = [
        volumetric_error(a.layer, b.layer, params.boundary_spacing, max_gap=params.max_gap)
        for a, b in zip(parts[:-1], parts[1:], strict=True)
    ]
    return parts, hv, time.process_time() - t


def evaluate_layers(
    mesh: TetMesh,
    field,
    layers,
    params: MetricParams = MetricParams(),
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
    params : MetricParams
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
    from curvelab.progress import progress as bar

    if not isinstance(params, MetricParams):
        raise InputError(f"params: expected MetricParams, got {type(params).__name__}")
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise InputError(f"workers: must be an integer >= 1, got {workers!r}")
    layers = list(layers)
    for k, lay in enumerate(layers):
        if not isinstance(lay, Layer):
            raise InputError(f"layers[{k}]: expected a Layer, got {type(lay).__name__}")
    t0 = time.perf_counter()
    _, grad, base = _field_parts(mesh, field)
    timings = {}

    t = time.perf_counter()
    n_chunks = 1 if workers == 1 else min(len(layers), 4 * int(workers))
    bounds = np.linspace(0, len(layers), n_chunks + 1).round().astype(int) if layers else [0, 0]
    chunks = [layers[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]
    if workers == 1 or len(chunks) <= 1:
        results = [
            _chunk(c, params)
            for c in bar(chunks, total=len(chunks), desc="metrics", enabled=progress)
        ]
    else:
        import concurrent.futures as cf
        import multiprocessing as mp

        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
        with cf.ProcessPoolExecutor(max_workers=int(workers), mp_context=ctx) as ex:
            futs = [ex.submit(_chunk, c, params) for c in chunks]
            for _ in bar(cf.as_completed(futs), total=len(futs), desc="metrics", enabled=progress):
                pass
            results = [f.result() for f in futs]
    parts = [p for ps, _, _ in results for p in ps]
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
    HV = HV[: len(parts)]
    timings["remesh"] = float(sum(p.t_remesh for p in parts))
    timings["curvature"] = float(sum(p.t_curv for p in parts))
    timings["volume"] = float(t_vol)
    timings["layers_wall"] = time.perf_counter() - t

    t = time.process_time()
    ov = overhang(
        mesh, grad, max_angle_deg=params.overhang_deg, base=base, base_tol=params.base_tol
    )
    timings["overhang"] = time.process_time() - t

    rows = []
    for k, part in enumerate(parts):
        lay = part.layer
        ts = thickness_stats(lay.thickness, params.h_min, params.h_max)
        F = np.asarray(lay.F, dtype=np.int64)
        risk_area = float(_vertex_areas(lay.V, F)[part.risk].sum()) if part.risk.any() else 0.0
        if params.remesh:
            hk = int(part.risk.sum())
        else:  # vertices an isotropic mesh at target_edge would have there (density-free)
            hk = int(round(risk_area / (0.5 * math.sqrt(3.0) * params.target_edge**2)))
        hv = float(HV[k])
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
        n_isl = int(face_islands(F).max()) + 1 if len(F) else 0
        rows.append(
            LayerRow(
                index=int(lay.index),
                value=float(lay.value),
                area=float(lay.area) if len(F) else 0.0,
                n_vertices=int(len(lay.V)),
                n_faces=int(len(F)),
                n_islands=n_isl,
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
        )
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
