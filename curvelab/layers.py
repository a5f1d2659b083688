"""Curved layers by marching tetrahedra (paper §2.4, Eq. 5).

Takes a tet mesh and a per-vertex fabrication field ``phi (n,)``; gives, per iso-value, a
:class:`Layer`: a welded triangle mesh whose normals point along ``grad phi``, its boundary
loops, and the local thickness (distance to the previous layer, or to the platform).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from curvelab.errors import InputError
from curvelab.meshops import (
    _TET_EDGES,
    boundary_loops,
    mesh_edge_ids,
    tet_edge_ids,
    tet_gradient,
    vertex_normals,
)

__all__ = ["Layer"]


@dataclass(frozen=True, eq=False)
class Layer:
    """One curved layer.

    Attributes
    ----------
    index : int, 0 for the first layer above the platform
    value : float, iso-value of phi (mm for geodesic/planar fields)
    V : (k,3) float64 vertices, mm
    F : (f,3) int64 triangles, oriented so that face normals point along grad phi
    normals : (k,3) float64 unit vertex normals (area-weighted face normals, along grad phi)
    face_tet : (f,) int64 id of the tet each triangle was cut from
    boundary_loops : tuple of (l,) int64 arrays, closed loops of vertex ids (first != last)
    thickness : (k,) float64 local thickness at each vertex: distance to the previous layer
        (for the first layer: height above the platform), mm
    """

    index: int
    value: float
    V: np.ndarray
    F: np.ndarray
    normals: np.ndarray
    face_tet: np.ndarray
    boundary_loops: tuple
    thickness: np.ndarray

    @property
    def n_vertices(self) -> int:
        return len(self.V)

    @property
    def area(self) -> float:
        a = self.V[self.F[:, 1]] - self.V[self.F[:, 0]]
        b = self.V[self.F[:, 2]] - self.V[self.F[:, 0]]
        return float(0.5 * np.linalg.norm(np.cross(a, b), axis=1).sum())

    @property
    def boundary_vertices(self) -> np.ndarray:
        if not self.boundary_loops:
            return np.zeros(0, dtype=np.int64)
        return np.concatenate(self.boundary_loops)


__all__ += ["layer_values", "extract_isosurface", "slice_field"]

_EDGES = _TET_EDGES  # the local edge ids of the case table and of tet_edge_ids
_EDGE_ID = {tuple(e): i for i, e in enumerate(_EDGES.tolist())}


def _edge(a: int, b: int) -> int:
    return _EDGE_ID[(min(a, b), max(a, b))]


def _case_tables():
    """Crossed tet edges for each of the 16 above/below cases, as up to two triangles.

    Bit i of the case is set when vertex i is "above" (phi >= F). One or three vertices above
    give one triangle; two give a quad cut along a diagonal into two triangles (paper Fig. 5).
    Orientation is fixed later against grad phi, so only the cyclic order matters here.
    """
    tri = -np.ones((16, 2, 3), dtype=np.int64)
    for case in range(16):
        up = [i for i in range(4) if case >> i & 1]
        dn = [i for i in range(4) if not case >> i & 1]
        if len(up) in (1, 3):
            lone, others = (up[0], dn) if len(up) == 1 else (dn[0], up)
            tri[case, 0] = [_edge(lone, o) for o in others]
        elif len(up) == 2:
            (a, b), (c, d) = up, dn
            quad = [_edge(a, c), _edge(a, d), _edge(b, d), _edge(b, c)]
            tri[case, 0] = quad[:3]
            tri[case, 1] = [quad[0], quad[2], quad[3]]
    return tri


_CASE_TRIS = _case_tables()


def layer_values(phi: np.ndarray, layer_height: float, first: float | None = None) -> np.ndarray:
    """Iso-values ``first + k * layer_height`` up to ``max(phi)``.

    The default ``first = layer_height`` puts layer k at the top of the k-th printed layer, so a
    slab of height Z sliced planar gives ``Z / layer_height`` layers, the last on its top face.
    """
    if not (np.isfinite(layer_height) and layer_height > 0):
        raise InputError(f"layer_height: must be > 0 mm, got {layer_height}")
    first = layer_height if first is None else float(first)
    top = float(np.max(phi))
    if first > top:
        raise InputError(f"first layer at {first} lies above the field's maximum {top:.4g}")
    n = int(np.floor((top - first) / layer_height + 1e-9)) + 1
    return first + layer_height * np.arange(n)


def _edge_points(V, E, phi, values):
    """Every crossing of an edge by an iso-value, welded once, in output order.

    An edge ``(a, b)`` is crossed by the values in ``(min phi, max phi]``; a value equal to
    the upper vertex's phi *snaps* the crossing to that vertex (shared by all its edges).
    Points are laid out layer by layer; within a layer the edge points by edge id, then the
    snapped vertices by vertex id (the order of the earlier per-corner ``np.unique``).

    Returns ``P (k,3)``, ``p_start (L+1,)`` (layer ``j``'s points are
    ``P[p_start[j]:p_start[j+1]]``), ``k_lo (e,)`` (first value crossing each edge),
    ``c_start (e,)`` (its first crossing's id) and ``pos (c,)`` (the point of each crossing),
    so the point of edge ``e`` at value ``k`` is ``pos[c_start[e] + k - k_lo[e]]``.
    """
    n, L = len(V), len(values)
    pa, pb = phi[E[:, 0]], phi[E[:, 1]]
    swap = pa > pb  # crossing edges run from the lower to the upper vertex
    lo_v = np.where(swap, E[:, 1], E[:, 0])
    hi_v = np.where(swap, E[:, 0], E[:, 1])
    p_lo, p_hi = np.minimum(pa, pb), np.maximum(pa, pb)
    k_lo = np.searchsorted(values, p_lo, side="right")
    count = np.searchsorted(values, p_hi, side="right") - k_lo
    c_start = np.cumsum(count) - count
    ce = np.repeat(np.arange(len(E)), count)  # crossing -> edge, edge-major
    ck = np.repeat(k_lo - c_start, count) + np.arange(len(ce))  # crossing -> value id
    F = values[ck]
    a, b = lo_v[ce], hi_v[ce]
    snapped = p_hi[ce] == F
    # snapped crossings: one point per (value, vertex)
    s_key = ck[snapped] * n + b[snapped]
    s_u, s_inv = np.unique(s_key, return_inverse=True)
    s_k = s_u // n
    free = np.flatnonzero(~snapped)
    k_free = ck[free]
    idx_type = np.int16 if L < 2**15 else np.int64  # small ints: a radix sort
    free = free[np.argsort(k_free.astype(idx_type), kind="stable")]  # by layer, then edge
    n_free = np.bincount(k_free, minlength=L)
    n_snap = np.bincount(s_k, minlength=L)
    p_start = np.concatenate([[0], np.cumsum(n_free + n_snap)])
    free_start = np.cumsum(n_free) - n_free
    snap_start = np.cumsum(n_snap) - n_snap
    pos = np.empty(len(ce), dtype=np.int64)
    kf = ck[free]
    pos[free] = p_start[kf] + np.arange(len(free)) - free_start[kf]
    s_pos = p_start[s_k] + n_free[s_k] + np.arange(len(s_u)) - snap_start[s_k]
    pos[snapped] = s_pos[s_inv]
    P = np.empty((int(p_start[-1]), 3))
    af, bf = a[free], b[free]
    s = (F[free] - phi[af]) / (phi[bf] - phi[af])
    P[pos[free]] = V[af] + s[:, None] * (V[bf] - V[af])
    P[s_pos] = V[s_u % n]
    return P, p_start, k_lo, c_start, pos, s_pos


#: (tet, layer) pairs cut per pass of :func:`_march`: the layers are marched in groups of about
#: this many pairs, so its temporaries (~200 bytes a pair) stay small and are reused from group
#: to group. All at once, the 620k-tet kitten's 188 layers grew the process by 450 MB in 8 s
#: of fresh pages (a fresh page costs far more than its arithmetic on the shared VM).
MARCH_PAIRS = 400_000


def _march(V, T, phi, values, TE=None, grad=None, E=None, pairs=MARCH_PAIRS):
    """All iso-surfaces at once. Returns per-layer (P, F, face_tet) lists.

    Points come from the mesh edges, once per crossing (:func:`_edge_points`); each cut tet
    gives its one or two triangles by the case table, their corners looked up by edge id.
    The layers are cut in groups of about ``pairs`` (tet, layer) pairs (the same faces in the
    same order as one pass).
    """
    values = np.asarray(values, dtype=float)
    if TE is None or E is None:
        E, TE = tet_edge_ids(T)
    P, p_start, k_lo, c_start, pos, s_pos = _edge_points(V, E, phi, values)
    pt = phi[T]
    lo = np.searchsorted(values, pt.min(axis=1), side="right")  # first k with value > min
    hi = np.searchsorted(values, pt.max(axis=1), side="right")  # k with value <= max are < hi
    # only faces with snapped corners can repeat: a face of two cut tets lying on the value
    snap = np.zeros(len(P), bool)
    snap[s_pos] = True
    L = len(values)
    per_layer = np.cumsum(np.bincount(lo, minlength=L + 1) - np.bincount(hi, minlength=L + 1))
    cum = np.cumsum(per_layer[:L])
    cuts = [0]
    while cuts[-1] < L:  # each group: at least one layer, else up to ``pairs`` pairs
        done = cum[cuts[-1] - 1] if cuts[-1] else 0
        nxt = int(np.searchsorted(cum, done + max(int(pairs), 1), side="right"))
        cuts.append(min(max(nxt, cuts[-1] + 1), L))
    cut = (P, p_start, k_lo, c_start, pos, snap, T, TE, V, phi, pt, values, grad)
    out = []
    for k0, k1 in zip(cuts[:-1], cuts[1:], strict=True):
        sel = np.flatnonzero((lo < k1) & (hi > k0))
        out += _march_group(cut, sel, np.maximum(lo[sel], k0), np.minimum(hi[sel], k1), k0, k1)
    return out


def _march_group(cut, sel, lo, hi, k0, k1):
    """The faces of layers ``k0 .. k1-1`` from the tets ``sel`` (cut by layers ``lo .. hi-1``);
    ``cut``: :func:`_march`'s crossings and mesh arrays."""
    P, p_start, k_lo, c_start, pos, snap, T, TE, V, phi, pt, values, grad = cut
    count = hi - lo
    tet = np.repeat(sel, count)
    k = np.repeat(lo - np.cumsum(count) + count, count) + np.arange(len(tet))
    above = pt[tet] >= values[k][:, None]
    case = above @ (1 << np.arange(4))
    del above
    tris = _CASE_TRIS[case]  # (p,2,3) local edge ids, -1 for none
    pair_idx, slot = np.nonzero(tris[:, :, 0] >= 0)
    le = tris[pair_idx, slot]  # (f,3) local edge ids
    del tris, slot
    ft = tet[pair_idx]
    fk = k[pair_idx]
    del tet, k, pair_idx
    e = TE.reshape(-1)[ft[:, None] * 6 + le]
    inv = pos[(c_start - k_lo)[e] + fk[:, None]]
    del e, le
    # drop triangles collapsed by snapping
    ok = (inv[:, 0] != inv[:, 1]) & (inv[:, 1] != inv[:, 2]) & (inv[:, 0] != inv[:, 2])
    if not ok.all():
        inv, ft, fk = inv[ok], ft[ok], fk[ok]
    # orient along grad phi: the sign of (b - a) x (c - a) . g
    C = P[inv]  # (f,3,3) corners
    u, w = C[:, 1] - C[:, 0], C[:, 2] - C[:, 0]
    del C
    g = grad[ft] if grad is not None else tet_gradient(V, T, phi, ft)
    dot = (u[:, 1] * w[:, 2] - u[:, 2] * w[:, 1]) * g[:, 0]
    dot += (u[:, 2] * w[:, 0] - u[:, 0] * w[:, 2]) * g[:, 1]
    dot += (u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]) * g[:, 2]
    del u, w, g
    flip = dot < 0
    inv[flip] = inv[flip][:, [0, 2, 1]]
    # split into layers (faces in tet order within a layer)
    idx_type = np.int16 if len(values) < 2**15 else np.int64
    order = np.argsort((fk - k0).astype(idx_type), kind="stable")
    inv, ft = inv[order], ft[order]
    f_start = np.concatenate([[0], np.cumsum(np.bincount(fk - k0, minlength=k1 - k0))])
    out = []
    for j in range(k0, k1):
        Fj = inv[f_start[j - k0] : f_start[j - k0 + 1]] - p_start[j]
        tj = ft[f_start[j - k0] : f_start[j - k0 + 1]]
        if snap[p_start[j] : p_start[j + 1]].any():
            Fj, tj = _dedupe_faces(Fj, tj)
        out.append((P[p_start[j] : p_start[j + 1]], Fj, tj))
    return out


def _dedupe_faces(F, ft):
    """A tet face lying exactly on the iso-value with both neighbours below yields it twice."""
    if len(F) < 2:
        return F, ft
    S = np.sort(F, axis=1).astype(np.int64)
    n = int(S.max()) + 1
    _, idx = np.unique((S[:, 0] * n + S[:, 1]) * n + S[:, 2], return_index=True)
    if len(idx) == len(F):
        return F, ft
    idx.sort()
    return F[idx], ft[idx]


def extract_isosurface(V: np.ndarray, T: np.ndarray, phi: np.ndarray, value: float):
    """Welded iso-surface ``phi = value`` of a piecewise-linear field by marching tetrahedra.

    Parameters
    ----------
    V : (n,3) float64, T : (m,4) int64, phi : (n,) float64, value : float

    Returns
    -------
    P : (k,3) float64 points, F : (f,3) int64 triangles oriented along grad phi.
    Vertices with ``phi == value`` count as above and become surface points themselves.
    """
    P, F, _ = _march(V, T, np.asarray(phi, dtype=float), [float(value)])[0]
    used = np.zeros(len(P), bool)
    used[F.ravel()] = True
    remap = np.cumsum(used) - 1
    return P[used], remap[F]


def _compact(P, F):
    used = np.zeros(len(P), bool)
    used[F.ravel()] = True
    remap = np.cumsum(used) - 1
    return P[used], remap[F].astype(np.int64)


def slice_field(mesh, phi: np.ndarray, values, *, grad=None, thickness=True, progress=None):
    """Curved layers of ``phi`` at the iso-values ``values`` (ascending).

    Parameters
    ----------
    mesh : TetMesh
    phi : (n,) float64 per-vertex field
    values : (L,) ascending iso-values (see :func:`layer_values`)
    grad : (m,3) per-tet gradient of phi, optional (computed when missing)
    thickness : bool, compute the local thickness (distance to the previous layer)
    progress : callable wrapping an iterable (``curvelab.progress.progress``), optional

    Returns
    -------
    list of :class:`Layer`, one per value that cuts the mesh (empty cuts are dropped).
    """
    phi = np.asarray(phi, dtype=float)
    if phi.shape != (mesh.n_vertices,):
        raise InputError(f"phi: expected shape ({mesh.n_vertices},), got {phi.shape}")
    if not np.all(np.isfinite(phi)):
        raise InputError(f"phi: {int((~np.isfinite(phi)).sum())} values are not finite")
    values = np.asarray(values, dtype=float)
    if values.ndim != 1 or np.any(np.diff(values) <= 0):
        raise InputError("values: iso-values must be a strictly increasing 1-D sequence")
    E, TE = mesh_edge_ids(mesh)
    raw = _march(mesh.V, mesh.T, phi, values, TE=TE, grad=grad, E=E)
    layers = []
    it = range(len(values)) if progress is None else progress(range(len(values)), desc="layers")
    prev = None
    for j in it:
        P, F, ft = raw[j]
        if len(F) == 0:
            continue
        P, F = _compact(P, F)
        if thickness:
            th = _thickness(mesh, P, prev)
        else:
            th = np.full(len(P), np.nan)
        layer = Layer(
            index=len(layers),
            value=float(values[j]),
            V=P,
            F=F,
            normals=vertex_normals(P, F),
            face_tet=ft.astype(np.int64),
            boundary_loops=boundary_loops(F),
            thickness=th,
        )
        layers.append(layer)
        prev = layer
    return layers


def _thickness(mesh, P, prev):
    """Distance from each point to the previous layer (to the platform for the first)."""
    if prev is None:
        return P @ mesh.up - float((mesh.V @ mesh.up).min())
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(P, prev.V, prev.F)
    return np.sqrt(d2)
