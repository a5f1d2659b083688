"""Geodesic distance from a layer's boundary, and the contour values it is cut at."""

from __future__ import annotations

import math

import numpy as np

from curvelab.meshops import boundary_edges, boundary_vertices

# ----------------------------------------------------------------------------------------------
# Islands and the boundary distance


def distance_to_edges(X, A, B, k: int = 8, tree=None):
    """Euclidean distance from each row of X to the nearest of the segments A[i]-B[i] (among
    the ``k`` whose midpoints lie nearest; ``tree``: their ``cKDTree``, if built already)."""
    from scipy.spatial import cKDTree

    k = min(k, len(A))
    tree = cKDTree(0.5 * (A + B)) if tree is None else tree
    _, idx = tree.query(X, k=k)
    idx = idx.reshape(len(X), k)
    a, d = A[idx], B[idx] - A[idx]
    dd = np.einsum("ijk,ijk->ij", d, d)
    t = np.clip(np.einsum("ijk,ijk->ij", X[:, None] - a, d) / np.where(dd > 0, dd, 1.0), 0, 1)
    return np.linalg.norm(a + t[..., None] * d - X[:, None], axis=2).min(axis=1)


def boundary_distance(
    V: np.ndarray,
    F: np.ndarray,
    sources: np.ndarray | None = None,
    *,
    band: float = 0.0,
    reach: float | None = None,
    straight_first: bool = True,
) -> np.ndarray:
    """Surface geodesic distance from the boundary (or ``sources``) to every vertex, mm.

    Parameters
    ----------
    V : (k,3) float64, mm; F : (f,3) int64, one connected surface with a boundary
    sources : (s,) int64 source vertex ids (default: the boundary vertices)
    band : float, mm. Exact geodesics from boundary *vertices* give the distance to the nearest
        vertex, longer than the distance to the boundary curve by up to
        ``sqrt(d^2 + s^2/4) - d`` (s the vertex spacing). Within ``band`` of the boundary, where a
        layer is flat to within a micrometre over the distance (chord and arc differ by
        ``d^3 k^2 / 24``), the straight distance to the boundary edges replaces it wherever the
        two agree to ``s/2``; over the next ``band/2`` the two are blended. 0: no correction.
    reach : float, mm, optional. The distance is needed only up to ``reach`` (the outermost
        contour level): the exact method then runs on the faces near the sources only (see
        ``_boundary_distance_within``). D is the same on every face a level <= ``reach``
        crosses, so are the contours; elsewhere it is larger than ``reach``. None: everywhere.
    straight_first : bool. With ``reach`` and ``band``: first try to show, without the exact
        method, that the straight band sets D on every face a level <= ``reach`` can cross
        (``_straight_within``: shortest edge paths bound the exact distance from above); the
        exact method runs only where that fails. Same D on those faces (to round-off: the band
        takes the smaller of the straight and the exact value, equal there up to ~1e-15 mm).

    Returns
    -------
    D : (k,) float64, 0 on the sources; ``inf`` where no source is reachable (with ``reach``:
        a finite value larger than ``reach``).

    Uses ``igl.exact_geodesic`` (libigl 2.6 signature ``(V, F, VS, FS, VT, FT)``,
    Mitchell–Mount–Papadimitriou). Non-finite answers (degenerate triangles can upset the exact
    method) are replaced by shortest paths along edges (longer by a few per cent).
    """
    import igl

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    if sources is None:
        sources = boundary_vertices(F)
    sources = np.ascontiguousarray(sources, dtype=np.int64)
    if len(sources) == 0:
        return np.full(len(V), np.inf)
    if reach is not None:
        if straight_first and band > 0:
            D = _straight_within(V, F, sources, band, float(reach))
            if D is not None:
                return D
        return _boundary_distance_within(V, F, sources, band, float(reach))
    none = np.zeros(0, dtype=np.int64)
    D = igl.exact_geodesic(V, F, sources, none, np.arange(len(V), dtype=np.int64), none)
    D = np.asarray(D, dtype=float)
    bad = ~np.isfinite(D) | (D > 1e30)
    if bad.any():
        D[bad] = _edge_distance(V, F, sources)[bad]
    if band > 0:
        D = _straight_band(V, F, D, band)
    return D


def _straight_band(V, F, D, band, exact_to=np.inf):
    """``D`` with the straight distance to the boundary edges blended in within ``band`` (at
    the vertices where ``D <= exact_to``: beyond, D is only a bound)."""
    E = np.sort(boundary_edges(F), axis=1)
    if len(E):
        A, B = V[E[:, 0]], V[E[:, 1]]
        half = 0.5 * float(np.linalg.norm(B - A, axis=1).max())
        near = np.flatnonzero((D < 1.5 * band + half) & (D <= exact_to))
        if len(near):
            dE = distance_to_edges(V[near], A, B)
            ok = (dE <= D[near] + 1e-12) & (D[near] - dE <= half + 1e-9)
            lam = np.clip((dE - band) / (0.5 * band), 0.0, 1.0)  # 0 inside band, 1 beyond
            corr = (1 - lam) * dE + lam * D[near]
            D[near] = np.where(ok, np.minimum(corr, D[near]), D[near])
    return D


def _boundary_distance_within(V, F, sources, band, reach):
    """:func:`boundary_distance` with ``reach``: the exact method on the faces near the sources.

    Why the contours are the same: D is at least the straight distance ``e`` to the nearest
    source and changes by at most an edge's length along it. A face that a level <= ``reach``
    crosses has a vertex with ``e <= reach``, so its vertices have ``D <= R = reach + s``
    (s the longest edge of those faces). The shortest path to a vertex with ``D <= R`` only
    crosses faces holding a point with ``e <= R``, so with a vertex of ``e <= R`` plus their
    own longest edge: on those faces the exact distance is the full mesh's wherever it is
    <= R, and larger than R elsewhere (a smaller mesh only lengthens paths). The straight band
    changes the value of a vertex only from its own, so it is applied where D <= R; beyond R
    the full mesh's band never brings a value down to ``reach`` either (it needs
    ``D - half <= d_E``, and the longest boundary edge ``2 half`` is one of the edges in s).
    Pays where a layer is large against ``reach``: the exact method grows faster than its
    face count (about as faces^2.5 on 50k-60k vertex layers)."""
    from scipy.spatial import cKDTree

    e, _ = cKDTree(V[sources]).query(V)
    longest = np.linalg.norm(V[F] - V[np.roll(F, 1, axis=1)], axis=2).max(axis=1)
    e_face = e[F].min(axis=1)
    crossed = e_face <= reach
    R = reach + (float(longest[crossed].max()) if crossed.any() else 0.0)
    keep = np.flatnonzero(e_face <= R + longest)
    if len(keep) == len(F):
        return boundary_distance(V, F, sources, band=band)
    vid, Fs = np.unique(F[keep], return_inverse=True)
    local = np.full(len(V), -1, np.int64)
    local[vid] = np.arange(len(vid))
    Ds = boundary_distance(V[vid], Fs.reshape(-1, 3), local[sources], band=0.0)
    # the exact method answers 0 on a piece cut off from the sources; D >= e always
    wrong = Ds < e[vid] - 1e-9
    if (e[vid][wrong] <= R).any():
        return boundary_distance(V, F, sources, band=band)
    Ds[wrong] = np.inf
    D = e.copy()  # beyond the faces kept: the straight distance, a lower bound (> R)
    D[vid] = np.where(np.isfinite(Ds), Ds, np.maximum(e[vid], R) + 1.0)
    if band > 0:
        D = _straight_band(V, F, D, band, exact_to=R)
    return D


def _straight_within(V, F, sources, band, reach):
    """:func:`boundary_distance` with ``reach`` and ``band`` where the straight band decides it
    without the exact method; None where it cannot tell (the caller then runs the exact one).

    The band gives a vertex ``min(dE, D)`` (dE the straight distance to the boundary edges, D
    the exact geodesic from the sources) wherever ``dE <= band``, D is near (below
    ``1.5 band + half``, and below R on the faces kept by ``_boundary_distance_within``) and
    ``D - dE <= half`` (half: half the longest boundary edge). D lies between the straight
    distance e to the nearest source and the shortest path U along the edges of the faces
    that the exact method would see, so ``dE <= e`` and U meeting those bounds decide a vertex:
    its value is dE (0 on a source). Only the vertices of faces with a vertex at ``dE < reach``
    matter: a level <= reach crosses no other face, because every value is at least dE (to
    round-off). The others get ``max(e, reach + m)`` (> every level, as ``contour_values``
    needs). The few vertices that matter and are not decided get the exact method on the faces
    around them (``_exact_near``) and the band's rule; None where that cannot be done."""
    from scipy.spatial import cKDTree

    E = np.sort(boundary_edges(F), axis=1)
    if len(E) == 0:
        return None
    A, B = V[E[:, 0]], V[E[:, 1]]
    half = 0.5 * float(np.linalg.norm(B - A, axis=1).max())
    m = 1e-6 * max(reach, 1e-3)
    mids = cKDTree(0.5 * (A + B))
    e, _ = cKDTree(V[sources]).query(V)  # straight distance to the nearest source
    # dE >= (distance to the nearest boundary vertex) - half: only those within reach + half
    r = reach + m + half
    ends = np.unique(E)
    if np.array_equal(ends, np.unique(sources)):  # the sources are the boundary vertices
        cand = np.flatnonzero(e <= r)
    else:
        cand = np.flatnonzero(cKDTree(V[ends]).query(V, distance_upper_bound=r)[0] <= r)
    dE = np.full(len(V), np.inf)
    if len(cand):
        dE[cand] = distance_to_edges(V[cand], A, B, tree=mids)
    core = dE < reach + m
    src = np.zeros(len(V), bool)
    src[sources] = True
    S = np.zeros(len(V), bool)
    S[F[core[F].any(axis=1)].ravel()] = True
    miss = np.flatnonzero(S & ~np.isfinite(dE))
    if len(miss):
        dE[miss] = distance_to_edges(V[miss], A, B, tree=mids)
    # the faces the exact method would run on, and R (as in _boundary_distance_within)
    W = V[F] - V[np.roll(F, 1, axis=1)]
    longest = np.sqrt((W * W).sum(axis=2).max(axis=1))  # = the norm's max, bit for bit
    e_face = e[F].min(axis=1)
    crossed = e_face <= reach
    R = reach + (float(longest[crossed].max()) if crossed.any() else 0.0)
    keep = e_face <= R + longest
    exact_to = np.inf if keep.all() else R
    s = np.flatnonzero(S & ~src)
    tol = 1e-9 * max(1.0, reach + band)
    # U decides a vertex up to max(dE) + half, and bounds the paths of the others up to R (or
    # to the band's reach); a path that short only runs through vertices that close to a
    # source, so the faces beyond are left out of the graph (fewer faces only lengthen paths:
    # U stays an upper bound of the exact distance)
    lim = (float(dE[s].max()) if len(s) else 0.0) + half
    lim = max(lim, exact_to if np.isfinite(exact_to) else 1.5 * band + half)
    U = _edge_distance(V, F[keep & (e_face <= lim)], sources, limit=lim)
    ok = (dE[s] <= band) & (dE[s] <= e[s]) & (U[s] - dE[s] <= half - tol)
    ok &= (U[s] < 1.5 * band + half - tol) & (U[s] <= exact_to - tol)
    D = np.maximum(e, reach + m)
    D[s] = dE[s]
    bad = s[~ok]
    if len(bad):
        Db = _exact_near(V, F, keep, sources, bad, (e[bad], U[bad]), exact_to, tol)
        if Db is None:
            return None
        # the band's rule (_straight_band) on the exact values
        near = (Db < 1.5 * band + half) & (Db <= exact_to)
        d = dE[bad]
        agree = (d <= Db + 1e-12) & (Db - d <= half + 1e-9)
        lam = np.clip((d - band) / (0.5 * band), 0.0, 1.0)
        D[bad] = np.where(near & agree, np.minimum((1 - lam) * d + lam * Db, Db), Db)
    D[sources] = 0.0
    return D


#: At most this many vertices per island get the exact method on the faces around them
#: (``_exact_near``); more, and the exact method runs on the whole island.
_EXACT_NEAR_MAX = 256


def _exact_near(V, F, keep, sources, targets, bounds, exact_to, tol):
    """The exact distance at ``targets`` from the faces that their shortest paths can cross, or
    None (too many targets, or one with no upper bound, or one beyond ``exact_to``, or an
    answer outside its bounds). ``bounds``: the straight distance to the nearest source and
    the edge-path length U at each target.

    A shortest path to a target of length <= U (an edge path's length, on the faces ``keep``)
    stays within U of it in space, so it crosses only faces of ``keep`` with a vertex within
    U + their longest edge of the target: the exact method on those faces gives the distance
    on ``keep``. Below ``exact_to`` (R) that is also the whole mesh's distance (a path that
    short only crosses faces of ``keep``), whichever of its branches
    ``_boundary_distance_within`` takes."""
    import igl

    lo, U = bounds
    if len(targets) > _EXACT_NEAR_MAX or not np.all(np.isfinite(U)):
        return None
    if np.isfinite(exact_to) and np.any(U > exact_to - tol):
        return None
    X = V[targets]
    slack = np.full(len(V), np.inf)  # min over targets of |x - target| - U(target)
    for i in range(0, len(X), 32):
        d = np.linalg.norm(V[:, None, :] - X[None, i : i + 32], axis=2) - U[None, i : i + 32]
        slack = np.minimum(slack, d.min(axis=1))
    W = V[F] - V[np.roll(F, 1, axis=1)]
    longest = np.sqrt((W * W).sum(axis=2).max(axis=1))
    faces = np.flatnonzero(keep & (slack[F].min(axis=1) <= longest + tol))
    vid, Fs = np.unique(F[faces], return_inverse=True)
    local = np.full(len(V), -1, np.int64)
    local[vid] = np.arange(len(vid))
    src = local[sources]
    src = np.ascontiguousarray(src[src >= 0], dtype=np.int64)
    none = np.zeros(0, dtype=np.int64)
    Vs = np.ascontiguousarray(V[vid], dtype=np.float64)
    Fs = np.ascontiguousarray(Fs.reshape(-1, 3), dtype=np.int64)
    D = np.asarray(igl.exact_geodesic(Vs, Fs, src, none, local[targets], none), dtype=float)
    if not np.all(np.isfinite(D) & (D < 1e30) & (D <= U + tol) & (D >= lo - 1e-9)):
        return None
    return D


def _edge_distance(V, F, sources, limit=np.inf):
    """Shortest paths along the edges of ``F`` from the nearest of ``sources`` (``inf`` beyond
    ``limit`` and where none is reachable)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    G = sp.coo_matrix((w, (E[:, 0], E[:, 1])), shape=(len(V), len(V))).tocsr()
    return dijkstra(G, directed=False, indices=sources, min_only=True, limit=limit)


def refine_boundary(
    V: np.ndarray, F: np.ndarray, attrs: dict | None = None, max_len: float = 0.125
):
    """Split boundary edges so that none is longer than ``max_len``; interior edges unchanged.

    Exact geodesics from boundary *vertices* measure the distance to the nearest vertex, which
    exceeds the distance to the boundary curve by ``sqrt(d^2 + s^2/4) - d`` (s the vertex
    spacing: 0.2 mm at d = 0.5 mm on a 1 mm mesh). Splitting the boundary into pieces of
    ``max_len`` brings that below ``max_len^2 / (8 d)``. A triangle with one boundary edge is
    fanned from its opposite vertex; one with more gets a new vertex at its centroid.

    Parameters
    ----------
    V : (k,3) float64; F : (f,3) int64, consistently oriented
    attrs : dict name -> (k,) or (k,c) per-vertex arrays, interpolated linearly (optional)
    max_len : float, mm

    Returns
    -------
    V2 (k2,3), F2 (f2,3) same orientation, attrs2 (same keys), is_boundary (k2,) bool
    """
    attrs = {} if attrs is None else attrs
    F = np.asarray(F, dtype=np.int64)
    n = len(V)
    he = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = np.minimum(he[:, 0], he[:, 1]) * n + np.maximum(he[:, 0], he[:, 1])
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    isb = (cnt[inv.ravel()] == 1).reshape(3, -1).T  # (f,3): local edge (i, i+1) is boundary
    nb = isb.sum(axis=1)
    bnd = np.zeros(n, bool)
    bnd[he[isb.T.ravel()].ravel()] = True
    if not nb.any():
        return V, F, dict(attrs), bnd
    newV = [V]
    newA = {k: [np.asarray(a, dtype=float)] for k, a in attrs.items()}
    newF = [F[nb == 0]]
    newB = [bnd]
    count = n

    def add_points(a, b, k):
        """Points a + (b-a) * i/k, i = 1..k-1, for arrays of edges; returns their ids (e,k+1)."""
        nonlocal count
        e = len(a)
        reps = k - 1
        idx = np.repeat(np.arange(e), reps)
        i = np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps) + 1
        s = i / k[idx]
        newV.append(V[a[idx]] + s[:, None] * (V[b[idx]] - V[a[idx]]))
        for name, arr in attrs.items():
            arr = np.asarray(arr, dtype=float)
            x = arr[a[idx]] + (s.reshape((-1,) + (1,) * (arr.ndim - 1))) * (
                arr[b[idx]] - arr[a[idx]]
            )
            newA[name].append(x)
        newB.append(np.ones(len(idx), bool))
        ids = count + np.arange(len(idx))
        count += len(idx)
        return idx, i, ids

    one = np.flatnonzero(nb == 1)
    if len(one):
        le = np.argmax(isb[one], axis=1)
        a = F[one, le]
        b = F[one, (le + 1) % 3]
        c = F[one, (le + 2) % 3]
        k = np.maximum(1, np.ceil(np.linalg.norm(V[b] - V[a], axis=1) / max_len - 1e-9)).astype(
            np.int64
        )
        idx, i, ids = add_points(a, b, k)
        # chain per edge: a, new..., b
        starts = np.cumsum(k + 1) - (k + 1)
        chain = np.empty(int((k + 1).sum()), np.int64)
        chain[starts] = a
        chain[starts + k] = b
        chain[starts[idx] + i] = ids
        e_of = np.repeat(np.arange(len(one)), k)
        j = np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k)
        p0 = chain[starts[e_of] + j]
        p1 = chain[starts[e_of] + j + 1]
        newF.append(np.stack([p0, p1, c[e_of]], axis=1))
    for f in np.flatnonzero(nb > 1).tolist():
        tri = F[f]
        ring = []
        for le in range(3):
            a, b = tri[le], tri[(le + 1) % 3]
            ring.append(a)
            if isb[f, le]:
                k = max(1, math.ceil(float(np.linalg.norm(V[b] - V[a])) / max_len - 1e-9))
                if k > 1:
                    _, _, ids = add_points(np.array([a]), np.array([b]), np.array([k]))
                    ring.extend(ids.tolist())
        cen = count
        count += 1
        newV.append(V[tri].mean(axis=0)[None])
        for name, arr in attrs.items():
            newA[name].append(np.asarray(arr, dtype=float)[tri].mean(axis=0)[None])
        newB.append(np.zeros(1, bool))
        ring = np.array(ring, np.int64)
        newF.append(np.stack([ring, np.roll(ring, -1), np.full(len(ring), cen)], axis=1))
    V2 = np.vstack(newV)
    F2 = np.vstack(newF).astype(np.int64)
    A2 = {k: np.concatenate(v) for k, v in newA.items()}
    return V2, F2, A2, np.concatenate(newB)


def contour_values(D: np.ndarray, line_width: float, contours: int | None) -> np.ndarray:
    """Iso-distances ``line_width * (k + 1/2)``: the first ``contours`` (None: all below max D)."""
    top = float(np.max(D[np.isfinite(D)])) if np.isfinite(D).any() else 0.0
    n = int(np.floor(top / line_width - 0.5 - 1e-9)) + 1 if top > line_width / 2 else 0
    if contours is not None:
        n = min(n, int(contours))
    return line_width * (np.arange(n) + 0.5)
