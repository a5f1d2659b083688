"""Principal curvatures, shape index S_V, curvedness C_V and high-risk vertices (Eq. 6–8).

Signs, units and the fit neighbourhood: see :mod:`curvelab.metrics`.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from curvelab.errors import InputError
from curvelab.meshops import vertex_normals
from curvelab.remesh import MIN_FACES

__all__ = ["principal_curvatures", "shape_index", "curvedness", "high_risk"]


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
    a, b = np.ascontiguousarray(P[:, 0]), np.ascontiguousarray(P[:, 1])
    Nx, Ny, Nz = (np.ascontiguousarray(N[:, k]) for k in range(3))
    dot = Nx[a] * Nx[b]
    dot += Nz[a] * Nz[b]  # (x + z) + y: np.einsum's order, so the same pairs as before
    dot += Ny[a] * Ny[b]
    keep = (comp[a] == comp[b]) & (dot > 0)
    a, b = a[keep], b[keep]
    i = np.concatenate([a, b])
    j = np.concatenate([b, a])
    # a stable sort by i; on 16-bit keys numpy's stable sort is a radix sort (~15x faster than
    # its merge sort on int64), and the permutation is the same
    o = np.argsort(i.astype(np.uint16) if len(V) <= 65536 else i, kind="stable")
    return i[o].astype(np.int64), j[o].astype(np.int64)


def _tangent_frames(N: np.ndarray):
    """Unit normal, two unit tangents and the mask of usable normals (|N| > 0.5) per vertex."""
    nrm = np.linalg.norm(N, axis=1)
    good_n = nrm > 0.5
    Nn = np.where(good_n[:, None], N / np.where(nrm > 0, nrm, 1.0)[:, None], [0.0, 0.0, 1.0])
    helper = np.where(np.abs(Nn[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(Nn, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(Nn, t1)
    return Nn, t1, t2, good_n


_IU, _JU = np.triu_indices(5)
# products of the linear columns (u, v: 3, 4) that are the quadratic columns (uu, uv, vv: 0-2)
_SQUARES = {(3, 3): 0, (3, 4): 1, (4, 4): 2}


def _dot3(Dx, Dy, Dz, T, i):
    """``D . T[i]`` per pair from the coordinate columns of ``D``; summed as ``(x + z) + y``,
    the order ``np.einsum("ij,ij->i", ...)`` gave before (the fits are bitwise unchanged)."""
    out = T[:, 0][i] * Dx
    out += T[:, 2][i] * Dz
    out += T[:, 1][i] * Dy
    return out


def _normal_equations(V, i, j, Nn, t1, t2):
    """Sums of the least-squares normal equations of every vertex's height-function fit.

    ``i`` must be sorted (each vertex's pairs contiguous, as both pair builders give them), so
    that the sums are ``reduceat`` runs. Returns ``sums (n, 20)`` (15 upper-triangle entries of
    A^T A, then A^T b), the pair count and the mean neighbour distance (the scale of u, v, w) per
    vertex. Per pair the work is done on coordinate columns (one pass per product, no (p,3)
    temporaries): the same operations in the same order as a row-wise formulation.
    """
    n = len(V)
    cnt = np.bincount(i, minlength=n)
    Vx, Vy, Vz = (np.ascontiguousarray(V[:, k]) for k in range(3))
    Dx, Dy, Dz = Vx[j] - Vx[i], Vy[j] - Vy[i], Vz[j] - Vz[i]
    dist = np.sqrt(Dx * Dx + Dy * Dy + Dz * Dz)
    scale = np.bincount(i, weights=dist, minlength=n) / np.maximum(cnt, 1)
    scale = np.where(scale > 0, scale, 1.0)
    s = scale[i]
    u, v, w = (_dot3(Dx, Dy, Dz, T, i) / s for T in (t1, t2, Nn))
    cols = (u * u, u * v, v * v, u, v)  # design columns; target w
    prod = np.empty((len(_IU) + 5, len(i)))
    for k, (a, b) in enumerate(zip(_IU, _JU, strict=True)):
        if (a, b) in _SQUARES:  # u*u, u*v, v*v are columns 0-2 already
            prod[k] = cols[_SQUARES[a, b]]
        else:
            np.multiply(cols[a], cols[b], out=prod[k])
    for a in range(5):
        np.multiply(cols[a], w, out=prod[len(_IU) + a])
    has = cnt > 0
    starts = np.concatenate([[0], np.cumsum(cnt)[:-1]])[has]
    sums = np.zeros((n, prod.shape[0]))
    if len(starts):
        sums[has] = np.add.reduceat(prod, starts, axis=1).T
    return sums, cnt, scale


def _solve_fits(sums, cnt):
    """Coefficients ``(n, 5)`` of the fits (5 terms with >= 6 neighbours, the 3 quadratic ones
    with 3-5) and whether each fit was well conditioned."""
    n = len(cnt)
    ATA = np.zeros((n, 5, 5))
    ATA[:, _IU, _JU] = sums[:, : len(_IU)]
    ATA[:, _JU, _IU] = sums[:, : len(_IU)]
    ATb = sums[:, len(_IU) :]
    full = cnt >= 6
    quad = (cnt >= 3) & ~full
    coef = np.zeros((n, 5))
    ok = np.zeros(n, dtype=bool)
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
    return coef, ok


def _graph_curvatures(coef, scale):
    """Principal curvatures (k1 <= k2, 1/mm) of the fitted graphs at their origins, from the
    shape operator S = I^-1 II; positive where convex seen along the normal."""
    a, b, c, d, e = coef.T
    a, b, c = a / scale, b / scale, c / scale  # back to 1/mm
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
    return -(0.5 * tr + disc), -(0.5 * tr - disc)


def _quadric_curvatures(V, F, N, ring, radius=None):
    """Least-squares height-function fit ``w = a u^2 + b uv + c v^2 + d u + e v`` per vertex in
    the frame of its normal; curvatures from the shape operator of the fitted graph.

    Returns (k1, k2, ok) with k1 <= k2 in 1/mm, signed positive where convex seen along N.
    """
    n = len(V)
    if n == 0 or len(F) == 0:
        return np.zeros(n), np.zeros(n), np.zeros(n, dtype=bool)
    if radius is None:
        i, j = _ring_pairs(F, n, ring)
    else:
        i, j = _ball_pairs(V, N, F, radius)
    Nn, t1, t2, good_n = _tangent_frames(N)
    sums, cnt, scale = _normal_equations(V, i, j, Nn, t1, t2)
    coef, ok = _solve_fits(sums, cnt)
    k1, k2 = _graph_curvatures(coef, scale)
    ok &= good_n & np.isfinite(k1) & np.isfinite(k2)
    return np.where(ok, k1, 0.0), np.where(ok, k2, 0.0), ok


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
