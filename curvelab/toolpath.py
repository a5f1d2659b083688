"""Multi-axis toolpaths on curved layers (paper §3.2, Eq. 12–13).

Contract: a :class:`Toolpath` is a flat, ordered sequence of points in the part (plate) frame,
mm, each with a unit nozzle direction (pointing from the deposited material towards the
nozzle, i.e. along the printing direction), the local layer thickness, the accumulated extrusion
E (mm of filament), its layer and island, and whether the move into it is a travel.

Stage: takes curved :class:`~curvelab.layers.Layer` s (remeshed at the line width beforehand,
:func:`curvelab.remesh.remesh_layers`) and :class:`ToolpathParams`; gives a :class:`Toolpath`.

1. **Contours.** Each island (connected component of a layer) gets the exact surface geodesic
   distance from its boundary (``igl.exact_geodesic``, Mitchell–Mount–Papadimitriou); its
   iso-lines at ``line_width/2 + k*line_width`` are cut by marching triangles (linear
   interpolation of the distance along edges), chained into closed loops (counter-clockwise seen
   from the printing direction around the island), subdivided so that no segment is longer than
   ``max_segment``, and joined outside-in into one path: each loop starts at its point nearest to
   where the previous one ended, so the connectors are about one line width long. Connectors
   longer than ``max_link`` (between loops around different holes) are travels.
2. **Nozzle vectors (Eq. 12).** ``P_V = normalise(alpha * P_avg + beta * P_N)`` with ``P_N``
   the layer's vertex normal interpolated to the point and ``P_avg`` the layer's area-weighted
   mean normal. :func:`overhang_check` tests P_V at the layer boundary against the part's
   outward surface normal (Eq. 11, 135 deg).
3. **Extrusion (Eq. 13).** Per printing move ``mu * l_e * d_n * h / (pi * r_m^2)`` with ``h``
   the mean local thickness of its two ends; E accumulates; travels extrude nothing.

Compute only: the ``*_text`` / ``*_csv`` / ``*_vtp`` functions return strings that the command
line writes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from curvelab import params as P
from curvelab.errors import InputError
from curvelab.meshops import boundary_edges, boundary_vertices, islands
from curvelab.params import BASE_TOL, OVERHANG_DEG

__all__ = [
    "Toolpath",
    "ToolpathParams",
    "PathGeometry",
    "Contour",
    "OverhangReport",
    "boundary_distance",
    "iso_contours",
    "contour_values",
    "refine_boundary",
    "island_path",
    "layer_paths",
    "nozzle_directions",
    "extrusion",
    "build_toolpath",
    "plan_toolpath",
    "print_time",
    "overhang_check",
    "mean_normal",
    "waypoints_text",
    "toolpath_csv",
    "toolpath_vtp",
]


@dataclass(frozen=True, eq=False)
class Toolpath:
    """An ordered multi-axis toolpath.

    Attributes
    ----------
    points : (n,3) float64, mm, part frame
    directions : (n,3) float64 unit nozzle vectors P_V (material -> nozzle)
    thickness : (n,) float64 local layer thickness h, mm
    extrusion : (n,) float64 accumulated filament length E, mm (non-decreasing)
    layer : (n,) int64 layer index
    island : (n,) int64 island index within the layer
    travel : (n,) bool, True where the move *into* point i does not extrude
        (always True for point 0)
    """

    points: np.ndarray
    directions: np.ndarray
    thickness: np.ndarray
    extrusion: np.ndarray
    layer: np.ndarray
    island: np.ndarray
    travel: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


# ----------------------------------------------------------------------------------------------
# Parameters

GOLDEN_ANGLE_DEG = 137.50776405003785
SEAMS = ("stagger", "aligned")
MEAN_NORMAL_SCOPES = ("layer", "island")


@dataclass(frozen=True, kw_only=True)
class ToolpathParams:
    """Toolpath parameters; paper defaults where the paper gives one.

    ``contours`` parallel contours per island (paper §3.2: g = 5), or every contour that fits
    when ``fill`` is set. Lengths in mm, speeds in mm/s, angles in degrees.
    """

    line_width: float = 1.0  # contour spacing = nozzle diameter d_n (§4.1), mm
    contours: int = 5  # g, contours per island (§3.2)
    fill: bool = False  # all contours until the boundary distance runs out (ignores contours)
    alpha: float = 0.0  # weight of the layer's mean normal P_avg (Eq. 12)
    beta: float = 1.0  # weight of the local normal P_N (Eq. 12)
    mean_normal: str = "layer"  # P_avg over the whole "layer" (paper) or per "island"
    max_segment: float | None = None  # longest segment inside a contour (None: line_width), mm
    max_link: float | None = None  # longer connectors become travels (None: 1.5 line_width), mm
    min_loop: float | None = None  # drop loops shorter than this (None: 2 line_width), mm
    boundary_step: float | None = None  # boundary split for the geodesic (None: line_width/2)
    straight_band: float | None = None  # straight-distance correction band (None: 2.5 line_width)
    simplify_tol: float = 0.01  # drop points within this of their neighbours' chord, mm (0: off)
    seam: str = "stagger"  # "stagger": start points turn by the golden angle per layer
    travel_lift: float = 2.0  # travels rise this far along P_V before and after, mm (0: none)
    mu: float = 0.7  # bead-shape factor (Eq. 13)
    nozzle_diameter: float = 1.0  # d_n (Eq. 13), mm
    filament_diameter: float = 1.75  # 2 r_m (Eq. 13), mm
    print_speed: float = 20.0  # printing feed, mm/s (not from the paper)
    travel_speed: float = 60.0  # travel feed, mm/s (not from the paper)

    def __post_init__(self):
        P.check("line_width", self.line_width, gt=0, unit="mm")
        P.check("contours", self.contours, ge=1, integer=True)
        for name in ("alpha", "beta"):
            P.check(name, getattr(self, name), ge=0)
        if self.alpha + self.beta <= 0:
            raise InputError("alpha, beta: at least one must be > 0")
        if self.mean_normal not in MEAN_NORMAL_SCOPES:
            raise InputError(
                f"mean_normal: expected one of {', '.join(MEAN_NORMAL_SCOPES)}, "
                f"got {self.mean_normal!r}"
            )
        if self.seam not in SEAMS:
            raise InputError(f"seam: expected one of {', '.join(SEAMS)}, got {self.seam!r}")
        for name in ("max_segment", "max_link", "min_loop", "boundary_step"):
            if getattr(self, name) is not None:
                P.check(name, getattr(self, name), gt=0, unit="mm")
        if self.straight_band is not None:
            P.check("straight_band", self.straight_band, ge=0, unit="mm")
        P.check("simplify_tol", self.simplify_tol, ge=0, unit="mm")
        P.check("travel_lift", self.travel_lift, ge=0, unit="mm")
        P.check("mu", self.mu, gt=0, le=2)
        for name in ("nozzle_diameter", "filament_diameter", "print_speed", "travel_speed"):
            P.check(name, getattr(self, name), gt=0)

    @property
    def segment(self) -> float:
        return self.line_width if self.max_segment is None else float(self.max_segment)

    @property
    def link(self) -> float:
        return 1.5 * self.line_width if self.max_link is None else float(self.max_link)

    @property
    def step(self) -> float:
        return self.line_width / 2 if self.boundary_step is None else float(self.boundary_step)

    @property
    def band(self) -> float:
        return 2.5 * self.line_width if self.straight_band is None else float(self.straight_band)

    @property
    def shortest_loop(self) -> float:
        return 2.0 * self.line_width if self.min_loop is None else float(self.min_loop)


# ----------------------------------------------------------------------------------------------
# Islands and the boundary distance


def _distance_to_segments(X, A, B, k: int = 8):
    """Euclidean distance from each row of X to the nearest of the segments A[i]-B[i]."""
    from scipy.spatial import cKDTree

    k = min(k, len(A))
    _, idx = cKDTree(0.5 * (A + B)).query(X, k=k)
    idx = idx.reshape(len(X), k)
    a, d = A[idx], B[idx] - A[idx]
    dd = np.einsum("ijk,ijk->ij", d, d)
    t = np.clip(np.einsum("ijk,ijk->ij", X[:, None] - a, d) / np.where(dd > 0, dd, 1.0), 0, 1)
    return np.linalg.norm(a + t[..., None] * d - X[:, None], axis=2).min(axis=1)


def boundary_distance(
    V: np.ndarray, F: np.ndarray, sources: np.ndarray | None = None, *, band: float = 0.0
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

    Returns
    -------
    D : (k,) float64, 0 on the sources; ``inf`` where no source is reachable.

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
    none = np.zeros(0, dtype=np.int64)
    D = igl.exact_geodesic(V, F, sources, none, np.arange(len(V), dtype=np.int64), none)
    D = np.asarray(D, dtype=float)
    bad = ~np.isfinite(D) | (D > 1e30)
    if bad.any():
        D[bad] = _edge_distance(V, F, sources)[bad]
    if band > 0:
        E = np.sort(boundary_edges(F), axis=1)
        if len(E):
            A, B = V[E[:, 0]], V[E[:, 1]]
            half = 0.5 * float(np.linalg.norm(B - A, axis=1).max())
            near = np.flatnonzero(D < 1.5 * band + half)
            if len(near):
                dE = _distance_to_segments(V[near], A, B)
                ok = (dE <= D[near] + 1e-12) & (D[near] - dE <= half + 1e-9)
                lam = np.clip((dE - band) / (0.5 * band), 0.0, 1.0)  # 0 inside band, 1 beyond
                corr = (1 - lam) * dE + lam * D[near]
                D[near] = np.where(ok, np.minimum(corr, D[near]), D[near])
    return D


def _edge_distance(V, F, sources):
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    G = sp.coo_matrix((w, (E[:, 0], E[:, 1])), shape=(len(V), len(V))).tocsr()
    return dijkstra(G, directed=False, indices=sources, min_only=True)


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


# ----------------------------------------------------------------------------------------------
# Marching triangles


@dataclass(frozen=True, eq=False)
class Contour:
    """One iso-line of the boundary distance: a closed (or open) polyline on a layer.

    Attributes
    ----------
    face : (p,) int64 layer face that segment i (from point i to point i+1) crosses
    bary : (p,3) float64 barycentric coordinates of point i in ``face[i]``
    bary_next : (p,3) float64 barycentric coordinates of point i+1 in ``face[i]``
    points : (p,3) float64 positions, mm
    closed : bool (for an open line the last row has no segment: ``bary_next`` repeats ``bary``)
    level : int, contour number counted from the boundary (0 outermost)
    """

    face: np.ndarray
    bary: np.ndarray
    bary_next: np.ndarray
    points: np.ndarray
    closed: bool
    level: int

    @property
    def length(self) -> float:
        P = self.points
        L = float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum())
        if self.closed and len(P) > 1:
            L += float(np.linalg.norm(P[0] - P[-1]))
        return L


# local edges of a triangle, counter-clockwise: (0,1), (1,2), (2,0)
_TRI_EDGES = np.array([[0, 1], [1, 2], [2, 0]])


def iso_contours(V: np.ndarray, F: np.ndarray, D: np.ndarray, value: float, level: int = 0):
    """Iso-line ``D = value`` of a per-vertex function on a triangle mesh, as :class:`Contour` s.

    Vertices with ``D >= value`` count as above. Each crossed triangle gives one segment,
    oriented so that the higher side lies on its left seen from the triangle's normal (loops run
    counter-clockwise around the region of larger D). Points on a shared edge are welded.

    Parameters
    ----------
    V : (k,3) float64; F : (f,3) int64 (consistently oriented); D : (k,) float64; value : float

    Returns
    -------
    list of Contour (closed loops first, then open lines), in no particular order.
    """
    F = np.asarray(F, dtype=np.int64)
    Df = D[F]
    above = Df >= value
    na = above.sum(axis=1)
    cross = (na == 1) | (na == 2)
    faces = np.flatnonzero(cross)
    if len(faces) == 0:
        return []
    ab = above[faces]
    # the lone vertex: the one whose state differs from the other two
    lone_is_above = na[faces] == 1
    lone = np.where(lone_is_above, np.argmax(ab, axis=1), np.argmin(ab, axis=1))
    nxt = (lone + 1) % 3
    prv = (lone + 2) % 3
    # lone above: segment runs from edge (lone, next) to edge (prev, lone); reversed if below
    sa, sb = np.where(lone_is_above, lone, prv), np.where(lone_is_above, nxt, lone)
    ea, eb = np.where(lone_is_above, prv, lone), np.where(lone_is_above, lone, nxt)
    Ff = F[faces]
    r = np.arange(len(faces))

    def point_on(la, lb):
        u, v = Ff[r, la], Ff[r, lb]
        du, dv = D[u], D[v]
        t = (value - du) / (dv - du)
        bary = np.zeros((len(faces), 3))
        bary[r, la] = 1.0 - t
        bary[r, lb] = t
        lo, hi = np.minimum(u, v), np.maximum(u, v)
        tt = np.where(u == lo, t, 1.0 - t)  # parameter from the lower id, for welding
        return bary, lo, hi, tt

    bs, ls, hs, ts = point_on(sa, sb)
    be, le, he, te = point_on(ea, eb)
    n = len(V)
    key_s = ls * n + hs
    key_e = le * n + he
    keys, inv = np.unique(np.concatenate([key_s, key_e]), return_inverse=True)
    start, end = inv[: len(faces)], inv[len(faces) :]
    npts = len(keys)
    # one outgoing segment per point on a manifold mesh; keep the first where not
    seg_of = -np.ones(npts, dtype=np.int64)
    seg_of[start[::-1]] = np.arange(len(faces))[::-1]
    has_in = np.zeros(npts, bool)
    has_in[end] = True
    nxt_pt = -np.ones(npts, dtype=np.int64)
    nxt_pt[start] = end
    W = V[Ff]  # (s,3,3)
    P_s = np.einsum("si,sij->sj", bs, W)
    vis = np.zeros(npts, bool)
    out = []

    # open lines first (start at points with no incoming segment), then loops
    starts = np.flatnonzero(~has_in & (seg_of >= 0)).tolist()
    starts += np.flatnonzero(has_in & (seg_of >= 0)).tolist()
    nxt_list = nxt_pt.tolist()
    seg_list = seg_of.tolist()
    for p0 in starts:
        if vis[p0]:
            continue
        seq = []
        p = p0
        while p >= 0 and not vis[p] and seg_list[p] >= 0:
            vis[p] = True
            seq.append(seg_list[p])
            p = nxt_list[p]
        closed = p == p0
        s = np.array(seq, dtype=np.int64)
        if closed:
            out.append(Contour(faces[s], bs[s], be[s], P_s[s], True, level))
        else:
            # append the end point of the last segment as a final vertex
            last = s[-1]
            fb = np.vstack([bs[s], be[last][None]])
            fn = np.vstack([be[s], be[last][None]])
            fp = np.vstack([P_s[s], (be[last] @ W[last])[None]])
            out.append(Contour(np.append(faces[s], faces[last]), fb, fn, fp, False, level))
    return _drop_degenerate(out, V, F)


def _drop_degenerate(contours, V, F):
    """Remove zero-length segments (an iso-value passing exactly through a vertex)."""
    res = []
    for c in contours:
        if len(c.points) < 2:
            continue
        P = c.points
        nxt = np.roll(P, -1, axis=0) if c.closed else np.vstack([P[1:], P[-1:]])
        seg = np.linalg.norm(nxt - P, axis=1)
        keep = seg > 1e-12
        if not c.closed:
            keep[-1] = True
        if keep.all():
            res.append(c)
            continue
        if keep.sum() < 2:
            continue
        res.append(
            Contour(c.face[keep], c.bary[keep], c.bary_next[keep], P[keep], c.closed, c.level)
        )
    return res


def _subdivide(c: Contour, V, F, max_len: float) -> Contour:
    """Insert points so that no segment is longer than ``max_len`` (they stay in their face)."""
    P = c.points
    if c.closed:
        Q = np.roll(P, -1, axis=0)
    else:
        Q = np.vstack([P[1:], P[-1:]])
    L = np.linalg.norm(Q - P, axis=1)
    k = np.maximum(1, np.ceil(L / max_len - 1e-9).astype(np.int64))
    if (k == 1).all():
        return c
    idx = np.repeat(np.arange(len(P)), k)
    s = (np.arange(len(idx)) - np.repeat(np.cumsum(k) - k, k)) / np.repeat(k, k)
    s1 = s + 1.0 / np.repeat(k, k)
    b0, b1 = c.bary[idx], c.bary_next[idx]
    bary = b0 + s[:, None] * (b1 - b0)
    bary_next = b0 + s1[:, None] * (b1 - b0)
    face = c.face[idx]
    pts = np.einsum("si,sij->sj", bary, V[F[face]])
    return Contour(face, bary, bary_next, pts, c.closed, c.level)


# ----------------------------------------------------------------------------------------------
# Joining contours into one path per island


@dataclass(frozen=True, eq=False)
class PathGeometry:
    """Toolpath positions before orientation: what does not depend on alpha/beta.

    Attributes
    ----------
    points : (n,3) float64, mm
    normals : (n,3) float64 unit layer normal P_N interpolated at each point
    mean_normals : (n,3) float64 unit P_avg of the point's layer (or island)
    thickness : (n,) float64 local layer thickness, mm
    layer : (n,) int64 layer index (``Layer.index``)
    island : (n,) int64 island index within the layer (0 the largest)
    travel : (n,) bool, the move into point i does not extrude (True at each island's start)
    level : (n,) int64 contour number from the boundary (0 outermost)
    loop : (n,) int64 loop number within its island, in printing order
    """

    points: np.ndarray
    normals: np.ndarray
    mean_normals: np.ndarray
    thickness: np.ndarray
    layer: np.ndarray
    island: np.ndarray
    travel: np.ndarray
    level: np.ndarray
    loop: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def _closest_on_loop(c: Contour, q: np.ndarray):
    """Segment id and parameter of the point of closed/open contour ``c`` closest to ``q``."""
    P = c.points
    Q = np.roll(P, -1, axis=0) if c.closed else np.vstack([P[1:], P[-1:]])
    d = Q - P
    dd = np.einsum("ij,ij->i", d, d)
    s = np.clip(np.einsum("ij,ij->i", q - P, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    X = P + s[:, None] * d
    dist = np.linalg.norm(X - q, axis=1)
    j = int(np.argmin(dist))
    return j, float(s[j]), float(dist[j])


def _rotate(c: Contour, j: int, s: float, V, F):
    """Loop ``c`` as a point sequence starting at parameter ``s`` of segment ``j``, closed.

    Returns (face, bary) per path point, the start repeated at the end for closed loops.
    """
    if not c.closed:
        # open line: walk from whichever end is nearer to the chosen point
        face, bary = c.face, c.bary
        if j >= len(c.points) / 2:
            face, bary = face[::-1], bary[::-1]
        return face, bary
    m = len(c.points)
    if s > 1 - 1e-9:
        j, s = (j + 1) % m, 0.0
    order = (j + np.arange(m)) % m
    face = c.face[order]
    bary = c.bary[order]
    if s > 1e-9:
        b_start = c.bary[j] + s * (c.bary_next[j] - c.bary[j])
        # start inside segment j; the segment j's own start goes to the end
        face = np.concatenate([[c.face[j]], c.face[order[1:]], [c.face[j]], [c.face[j]]])
        bary = np.vstack([b_start[None], c.bary[order[1:]], c.bary[j][None], b_start[None]])
    else:
        face = np.append(face, face[0])
        bary = np.vstack([bary, bary[:1]])
    return face, bary


def _seam_direction(avg: np.ndarray, angle_rad: float) -> np.ndarray:
    ref = np.array([1.0, 0.0, 0.0]) if abs(avg[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - (ref @ avg) * avg
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(avg, e1)
    return math.cos(angle_rad) * e1 + math.sin(angle_rad) * e2


def island_path(
    contours: list[Contour], V, F, *, start_dir=None, start_point=None, max_link: float = np.inf
):
    """Join an island's contours into one sequence, outside in.

    Level by level from the boundary; within a level the nearest loop next. The first loop
    starts at its point farthest along ``start_dir`` (the seam), or nearest to ``start_point``;
    every later loop at its point nearest to where the previous one ended.

    Returns
    -------
    face : (p,) int64, bary : (p,3), level : (p,) int64, travel : (p,) bool (True at the first
    point and where a connector is longer than ``max_link``), loop : (p,) int64 (loop number in
    printing order).
    """
    if not contours:
        z = np.zeros(0, np.int64)
        return z, np.zeros((0, 3)), z, np.zeros(0, bool), z
    remaining = sorted(range(len(contours)), key=lambda i: (contours[i].level, -contours[i].length))
    faces, barys, levels, travels, loops = [], [], [], [], []
    end = None
    first = True
    while remaining:
        lvl = contours[remaining[0]].level
        cand = [i for i in remaining if contours[i].level == lvl]
        if first:
            i = cand[0]  # the longest outermost loop
            c = contours[i]
            if start_point is not None:
                j, s, _ = _closest_on_loop(c, np.asarray(start_point, float))
            elif start_dir is not None:
                j, s = int(np.argmax(c.points @ start_dir)), 0.0
            else:
                j, s = 0, 0.0
            dist = 0.0
        else:
            best = None
            for i0 in cand:
                j0, s0, d0 = _closest_on_loop(contours[i0], end)
                if best is None or d0 < best[3]:
                    best = (i0, j0, s0, d0)
            i, j, s, dist = best
            c = contours[i]
        remaining.remove(i)
        f, b = _rotate(c, j, s, V, F)
        t = np.zeros(len(f), bool)
        t[0] = first or dist > max_link
        faces.append(f)
        barys.append(b)
        levels.append(np.full(len(f), c.level, np.int64))
        travels.append(t)
        loops.append(np.full(len(f), len(loops), np.int64))
        end = b[-1] @ V[F[f[-1]]]
        first = False
    return (
        np.concatenate(faces),
        np.vstack(barys),
        np.concatenate(levels),
        np.concatenate(travels),
        np.concatenate(loops),
    )


def _simplify(P, N, h, protect, *, tol: float, max_len: float, passes: int = 6):
    """Indices of points to keep: drop a point whose neighbours' chord passes within ``tol`` of
    it (and of its normal within 2 deg, its thickness within ``tol``) while the chord stays
    no longer than ``max_len``. Alternate candidates per pass, so no two neighbours go at once.
    """
    keep = np.arange(len(P))
    cos_tol = math.cos(math.radians(2.0))
    for _ in range(passes):
        if len(keep) < 3:
            break
        p, q, r = keep[:-2], keep[1:-1], keep[2:]
        d = P[r] - P[p]
        L = np.linalg.norm(d, axis=1)
        u = d / np.maximum(L, 1e-300)[:, None]
        w = P[q] - P[p]
        off = np.linalg.norm(w - np.einsum("ij,ij->i", w, u)[:, None] * u, axis=1)
        nm = N[p] + N[r]
        nm /= np.maximum(np.linalg.norm(nm, axis=1), 1e-300)[:, None]
        ok = (off < tol) & (L <= max_len) & ~protect[q]
        ok &= np.einsum("ij,ij->i", nm, N[q]) > cos_tol
        ok &= np.abs(h[q] - 0.5 * (h[p] + h[r])) < tol
        cand = np.flatnonzero(ok)
        if len(cand) == 0:
            break
        # no two adjacent candidates: keep every other one of each run
        run_start = np.r_[True, np.diff(cand) > 1]
        run_id = np.cumsum(run_start) - 1
        pos = np.arange(len(cand)) - np.flatnonzero(run_start)[run_id]
        drop = cand[pos % 2 == 0] + 1
        mask = np.ones(len(keep), bool)
        mask[drop] = False
        keep = keep[mask]
    return keep


def mean_normal(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted mean unit normal of a triangle mesh ``(3,)`` (zero vector if it cancels)."""
    c = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]).sum(axis=0)
    n = np.linalg.norm(c)
    return c / n if n > 1e-300 else np.zeros(3)


def layer_paths(layer, params: ToolpathParams, *, seam_index: int | None = None):
    """The contour path of one layer, every island, as arrays (see :class:`PathGeometry`).

    Parameters
    ----------
    layer : Layer (remeshed at about the line width for regular contours)
    params : ToolpathParams
    seam_index : int, optional, the seam turns by the golden angle per index (default: the
        layer's index); ignored when ``params.seam == "aligned"``.

    Returns
    -------
    dict of arrays ``points, normals, mean_normals, thickness, island, travel, level, loop``, plus
    ``islands`` (number of islands) and ``skipped`` (islands too narrow for one contour).
    """
    V, F = layer.V, np.asarray(layer.F, dtype=np.int64)
    avg_layer = mean_normal(V, F)
    k = layer.index if seam_index is None else seam_index
    angle = 0.0 if params.seam == "aligned" else math.radians(GOLDEN_ANGLE_DEG) * k
    out = {
        key: []
        for key in (
            "points",
            "normals",
            "mean_normals",
            "thickness",
            "island",
            "travel",
            "level",
            "loop",
        )
    }
    skipped = 0
    comps = islands(F)
    end = None
    order = []
    paths = []
    for comp in comps:
        Fi = F[comp]
        vid, Fl = np.unique(Fi, return_inverse=True)
        Vi, Fl, att, bnd = refine_boundary(
            V[vid],
            Fl.reshape(-1, 3),
            {"normals": layer.normals[vid], "thickness": layer.thickness[vid]},
            params.step,
        )
        D = boundary_distance(Vi, Fl, np.flatnonzero(bnd), band=params.band)
        values = contour_values(D, params.line_width, None if params.fill else params.contours)
        cs = []
        for lvl, val in enumerate(values):
            for c in iso_contours(Vi, Fl, D, float(val), lvl):
                if c.length >= params.shortest_loop:
                    cs.append(_subdivide(c, Vi, Fl, params.segment))
        if not cs:
            skipped += 1
            continue
        avg = mean_normal(Vi, Fl) if params.mean_normal == "island" else avg_layer
        if not np.any(avg):
            avg = avg_layer if np.any(avg_layer) else np.array([0.0, 0.0, 1.0])
        paths.append((att, Fl, Vi, cs, avg))
    # islands in order: largest first, then the nearest to where the previous ended
    todo = list(range(len(paths)))
    while todo:
        if end is None:
            i = todo[0]
        else:
            dists = [np.min(np.linalg.norm(paths[t][3][0].points - end, axis=1)) for t in todo]
            i = todo[int(np.argmin(dists))]
        todo.remove(i)
        att, Fl, Vi, cs, avg = paths[i]
        sd = _seam_direction(avg, angle + 0.5 * len(order)) if end is None else None
        f, b, lv, tr, lp = island_path(
            cs, Vi, Fl, start_dir=sd, start_point=end, max_link=params.link
        )
        tri = Fl[f]
        P = np.einsum("pi,pij->pj", b, Vi[tri])
        N = np.einsum("pi,pij->pj", b, att["normals"][tri])
        nn = np.linalg.norm(N, axis=1, keepdims=True)
        N = N / np.where(nn > 0, nn, 1.0)
        h = np.einsum("pi,pi->p", b, att["thickness"][tri])
        protect = tr.copy()
        change = np.flatnonzero(np.diff(lp) != 0)
        protect[change] = True  # a loop's last point
        protect[change + 1] = True  # and the next one's first
        protect[-1] = True
        if params.simplify_tol > 0:
            k = _simplify(P, N, h, protect, tol=params.simplify_tol, max_len=params.segment)
            P, N, h, lv, tr, lp = P[k], N[k], h[k], lv[k], tr[k], lp[k]
        out["points"].append(P)
        out["normals"].append(N)
        out["mean_normals"].append(np.broadcast_to(avg, P.shape))
        out["thickness"].append(h)
        out["island"].append(np.full(len(P), len(order), np.int64))
        out["travel"].append(tr)
        out["level"].append(lv)
        out["loop"].append(lp)
        order.append(i)
        end = P[-1]
    res = {}
    for key, arrs in out.items():
        if arrs:
            res[key] = np.concatenate(arrs)
        else:
            res[key] = np.zeros(
                (0, 3) if key in ("points", "normals", "mean_normals") else 0,
                dtype=bool
                if key == "travel"
                else (np.int64 if key in ("island", "level", "loop") else float),
            )
    res["islands"] = len(comps)
    res["skipped"] = skipped
    return res


# ----------------------------------------------------------------------------------------------
# Orientation, extrusion, assembly


def nozzle_directions(
    normals: np.ndarray, mean_normals: np.ndarray, alpha: float, beta: float
) -> np.ndarray:
    """Eq. 12: ``P_V = normalise(alpha * P_avg + beta * P_N)``, row-wise.

    Parameters
    ----------
    normals : (n,3) unit P_N; mean_normals : (n,3) or (3,) unit P_avg; alpha, beta : float >= 0

    Returns
    -------
    (n,3) unit vectors. Where the blend cancels (P_avg opposite P_N) the normal P_N is used.
    """
    N = np.asarray(normals, dtype=float)
    A = np.broadcast_to(np.asarray(mean_normals, dtype=float), N.shape)
    P = alpha * A + beta * N
    n = np.linalg.norm(P, axis=1, keepdims=True)
    bad = n[:, 0] < 1e-9
    P = P / np.where(n > 0, n, 1.0)
    if bad.any():
        P[bad] = N[bad]
    return P


def extrusion(
    points: np.ndarray,
    thickness: np.ndarray,
    travel: np.ndarray,
    params: ToolpathParams = ToolpathParams(),
) -> np.ndarray:
    """Accumulated filament E (Eq. 13), mm, ``(n,)``; E[0] = 0.

    Each printing move i-1 -> i adds ``mu * l_e * d_n * h / (pi * r_m^2)`` with ``l_e`` its
    length and ``h`` the mean thickness of its ends; travel moves add nothing.
    """
    P = np.asarray(points, dtype=float)
    if len(P) == 0:
        return np.zeros(0)
    le = np.linalg.norm(np.diff(P, axis=0), axis=1)
    h = 0.5 * (thickness[1:] + thickness[:-1])
    r_m = params.filament_diameter / 2
    f = params.mu * le * params.nozzle_diameter * h / (math.pi * r_m**2)
    f[np.asarray(travel[1:], bool)] = 0.0
    return np.concatenate([[0.0], np.cumsum(f)])


def build_toolpath(
    geom: PathGeometry,
    params: ToolpathParams = ToolpathParams(),
    *,
    alpha: float | None = None,
    beta: float | None = None,
) -> Toolpath:
    """Orient (Eq. 12), add travel lifts, and extrude (Eq. 13) a :class:`PathGeometry`.

    ``alpha``/``beta`` override ``params``. With ``params.travel_lift > 0`` every travel into
    point i (i > 0) becomes three moves: up along P_V from point i-1, across, and down onto i.
    """
    a = params.alpha if alpha is None else float(alpha)
    b = params.beta if beta is None else float(beta)
    if not (a >= 0 and b >= 0 and a + b > 0):
        raise InputError(f"alpha, beta: must be >= 0 and not both 0, got {a}, {b}")
    d = nozzle_directions(geom.normals, geom.mean_normals, a, b)
    P, h, lay, isl, tr = geom.points, geom.thickness, geom.layer, geom.island, geom.travel.copy()
    if len(P):
        tr[0] = True
    lift = params.travel_lift
    if lift > 0 and len(P) > 1:
        j = np.flatnonzero(tr[1:]) + 1  # travel into j
        if len(j):
            n = len(P)
            # new index of each original point after inserting 2 per travel
            shift = np.zeros(n, np.int64)
            shift[j] = 2
            pos = np.arange(n) + np.cumsum(shift)
            m = n + 2 * len(j)
            P2 = np.empty((m, 3))
            d2 = np.empty((m, 3))
            h2 = np.empty(m)
            lay2 = np.empty(m, np.int64)
            isl2 = np.empty(m, np.int64)
            tr2 = np.zeros(m, bool)
            P2[pos], d2[pos], h2[pos], lay2[pos], isl2[pos], tr2[pos] = P, d, h, lay, isl, tr
            up1, up2 = pos[j] - 2, pos[j] - 1
            P2[up1] = P[j - 1] + lift * d[j - 1]
            d2[up1], h2[up1], lay2[up1], isl2[up1] = d[j - 1], h[j - 1], lay[j - 1], isl[j - 1]
            P2[up2] = P[j] + lift * d[j]
            d2[up2], h2[up2], lay2[up2], isl2[up2] = d[j], h[j], lay[j], isl[j]
            tr2[up1] = tr2[up2] = True
            P, d, h, lay, isl, tr = P2, d2, h2, lay2, isl2, tr2
    E = extrusion(P, h, tr, params)
    return Toolpath(
        points=P, directions=d, thickness=h, extrusion=E, layer=lay, island=isl, travel=tr
    )


def plan_geometry(layers, params: ToolpathParams = ToolpathParams(), *, progress=None):
    """Contour paths of every layer, concatenated (:class:`PathGeometry`) plus a small report.

    Returns
    -------
    geom : PathGeometry
    report : dict with ``islands``, ``skipped_islands`` (too narrow for one contour) and
        ``empty_layers`` (layer indices with no path).
    """
    it = layers if progress is None else progress(layers, desc="toolpath")
    parts = []
    islands = skipped = 0
    empty = []
    for layer in it:
        r = layer_paths(layer, params)
        islands += r["islands"]
        skipped += r["skipped"]
        if len(r["points"]) == 0:
            empty.append(int(layer.index))
            continue
        r["layer"] = np.full(len(r["points"]), layer.index, np.int64)
        parts.append(r)
    keys = (
        "points",
        "normals",
        "mean_normals",
        "thickness",
        "layer",
        "island",
        "travel",
        "level",
        "loop",
    )
    if parts:
        cat = {k: np.concatenate([p[k] for p in parts]) for k in keys}
    else:
        cat = {
            k: np.zeros((0, 3))
            if k in ("points", "normals", "mean_normals")
            else np.zeros(0, bool if k == "travel" else (float if k == "thickness" else np.int64))
            for k in keys
        }
    geom = PathGeometry(**{k: np.ascontiguousarray(v) for k, v in cat.items()})
    return geom, {"islands": islands, "skipped_islands": skipped, "empty_layers": empty}


__all__ += ["plan_geometry"]


def plan_toolpath(layers, params: ToolpathParams = ToolpathParams(), *, progress=None) -> Toolpath:
    """Toolpath over all ``layers`` in order (:func:`plan_geometry` then :func:`build_toolpath`).

    Parameters
    ----------
    layers : sequence of Layer, in printing order (remeshed at the line width for regular
        contours, see :func:`curvelab.remesh.remesh_layers`)
    params : ToolpathParams
    progress : callable wrapping an iterable, ``progress(iterable, desc=...)``, optional
        (e.g. :func:`curvelab.progress.progress`)
    """
    geom, _ = plan_geometry(layers, params, progress=progress)
    return build_toolpath(geom, params)


def print_time(tp: Toolpath, params: ToolpathParams = ToolpathParams()) -> dict:
    """Print-time estimate from the feed rates: seconds printing, travelling, and in total.

    Only path length counts (no acceleration, no rotary-axis limits), so it is a lower bound.
    """
    if len(tp) < 2:
        return {"print_s": 0.0, "travel_s": 0.0, "total_s": 0.0, "print_mm": 0.0, "travel_mm": 0.0}
    le = np.linalg.norm(np.diff(tp.points, axis=0), axis=1)
    tr = np.asarray(tp.travel[1:], bool)
    pm, tm = float(le[~tr].sum()), float(le[tr].sum())
    ps, ts = pm / params.print_speed, tm / params.travel_speed
    return {"print_s": ps, "travel_s": ts, "total_s": ps + ts, "print_mm": pm, "travel_mm": tm}


# ----------------------------------------------------------------------------------------------
# Overhang criterion for the nozzle vectors (Eq. 11 applied to P_V)


@dataclass(frozen=True, eq=False)
class OverhangReport:
    """Boundary points where P_V makes more than ``overhang_deg`` with the outward normal.

    Attributes
    ----------
    checked : int, boundary vertices tested (all layers)
    violations : int
    layer : (k,) int64 layer index of each violation
    points : (k,3) float64 where, mm
    angles_deg : (k,) float64 the angle there
    max_angle_deg : float, largest angle over all checked points
    per_layer : dict layer index -> count (layers with violations only)
    overhang_deg : float
    """

    checked: int
    violations: int
    layer: np.ndarray
    points: np.ndarray
    angles_deg: np.ndarray
    max_angle_deg: float
    per_layer: dict
    overhang_deg: float


def _surface_without_base(mesh, base_tol: float):
    Fb = mesh.boundary_faces
    h = mesh.height
    keep = ~(h[Fb] <= base_tol).all(axis=1)
    Fb = Fb[keep]
    c = np.cross(mesh.V[Fb[:, 1]] - mesh.V[Fb[:, 0]], mesh.V[Fb[:, 2]] - mesh.V[Fb[:, 0]])
    nrm = c / np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-300)
    return Fb, nrm


def overhang_check(
    layers,
    mesh,
    *,
    alpha: float = 0.0,
    beta: float = 1.0,
    mean_normal_scope: str = "layer",
    overhang_deg: float = OVERHANG_DEG,
    base_tol: float = BASE_TOL,
) -> OverhangReport:
    """Test P_V (Eq. 12) at every layer-boundary vertex against the part's outward normal.

    The outward normal is that of the model's boundary triangle nearest to the vertex (faces on
    the platform, all three vertices within ``base_tol`` of it, are left out: the platform holds
    them). A violation is an angle above ``overhang_deg`` (paper: 135 deg).

    Parameters
    ----------
    layers : sequence of Layer; mesh : TetMesh they were cut from
    alpha, beta : float, Eq. 12 weights; mean_normal_scope : "layer" or "island"
    """
    import igl

    if mean_normal_scope not in MEAN_NORMAL_SCOPES:
        raise InputError(f"mean_normal_scope: expected layer or island, got {mean_normal_scope!r}")
    Fb, nrm = _surface_without_base(mesh, base_tol)
    pts, pv, lay = [], [], []
    for layer in layers:
        bv = layer.boundary_vertices
        if len(bv) == 0:
            continue
        F = np.asarray(layer.F, np.int64)
        if mean_normal_scope == "island":
            avg = np.zeros((len(layer.V), 3))
            for comp in islands(F):
                Fi = F[comp]
                avg[np.unique(Fi)] = mean_normal(layer.V, Fi)
            A = avg[bv]
        else:
            A = mean_normal(layer.V, F)
        pts.append(layer.V[bv])
        pv.append(nozzle_directions(layer.normals[bv], A, alpha, beta))
        lay.append(np.full(len(bv), layer.index, np.int64))
    if not pts:
        return OverhangReport(
            0,
            0,
            np.zeros(0, np.int64),
            np.zeros((0, 3)),
            np.zeros(0),
            0.0,
            {},
            float(overhang_deg),
        )
    P, D, L = np.vstack(pts), np.vstack(pv), np.concatenate(lay)
    _, fi, _ = igl.point_mesh_squared_distance(P, mesh.V, Fb)
    cosang = np.clip(np.einsum("ij,ij->i", D, nrm[fi]), -1.0, 1.0)
    ang = np.degrees(np.arccos(cosang))
    bad = ang > overhang_deg
    per = {}
    for k, c in zip(*np.unique(L[bad], return_counts=True), strict=True):
        per[int(k)] = int(c)
    return OverhangReport(
        checked=len(P),
        violations=int(bad.sum()),
        layer=L[bad],
        points=P[bad],
        angles_deg=ang[bad],
        max_angle_deg=float(ang.max()),
        per_layer=per,
        overhang_deg=float(overhang_deg),
    )


# ----------------------------------------------------------------------------------------------
# Text formats (the command line writes them)


def waypoints_text(tp: Toolpath, layer: int) -> str:
    """One layer's waypoints in the S3-Slicer layout: ``x y z nx ny nz`` per line (mm, unit)."""
    sel = tp.layer == layer
    A = np.hstack([tp.points[sel], tp.directions[sel]])
    return "".join(
        f"{r[0]:.6f} {r[1]:.6f} {r[2]:.6f} {r[3]:.6f} {r[4]:.6f} {r[5]:.6f}\n" for r in A
    )


CSV_COLUMNS = ("x", "y", "z", "nx", "ny", "nz", "E", "h", "layer", "island", "travel")


def toolpath_csv(tp: Toolpath) -> str:
    """The whole toolpath as CSV with the header ``x,y,z,nx,ny,nz,E,h,layer,island,travel``."""
    lines = [",".join(CSV_COLUMNS) + "\n"]
    P, D = tp.points, tp.directions
    for i in range(len(tp)):
        lines.append(
            f"{P[i, 0]:.6f},{P[i, 1]:.6f},{P[i, 2]:.6f},{D[i, 0]:.7f},{D[i, 1]:.7f},"
            f"{D[i, 2]:.7f},{tp.extrusion[i]:.6f},{tp.thickness[i]:.6f},{int(tp.layer[i])},"
            f"{int(tp.island[i])},{int(bool(tp.travel[i]))}\n"
        )
    return "".join(lines)


def toolpath_vtp(tp: Toolpath) -> str:
    """The printing moves as VTK XML PolyData polylines (one per run between travels).

    Point data: ``direction`` (P_V, 3 components), ``thickness``, ``E``, ``layer``, ``island``.
    Binary inline base64 with a UInt64 header (:func:`curvelab.io.polydata_xml`).
    """
    from curvelab.io import polydata_xml

    n = len(tp)
    start = np.flatnonzero(np.asarray(tp.travel, bool)) if n else np.zeros(0, np.int64)
    if n and (len(start) == 0 or start[0] != 0):
        start = np.concatenate([[0], start])
    ends = np.append(start[1:], n)
    keep = ends - start >= 2
    start, ends = start[keep], ends[keep]
    conn = (
        np.concatenate([np.arange(s, e) for s, e in zip(start, ends, strict=True)])
        if len(start)
        else np.zeros(0, np.int64)
    )
    data = {
        "direction": np.asarray(tp.directions, np.float64),
        "thickness": np.asarray(tp.thickness, np.float64),
        "E": np.asarray(tp.extrusion, np.float64),
        "layer": np.asarray(tp.layer, np.int64),
        "island": np.asarray(tp.island, np.int64),
    }
    return polydata_xml(
        np.asarray(tp.points, np.float64),
        lines=(conn.astype(np.int64), np.cumsum(ends - start).astype(np.int64)),
        point_data=data,
        point_attributes='Vectors="direction" Scalars="thickness"',
    )
