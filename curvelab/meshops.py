"""Mesh primitives on plain arrays, defined once for every stage.

Triangle meshes are ``V (k,3) float64`` (mm) and ``F (f,3) int64``; tet meshes ``V (n,3)`` and
``T (m,4) int64`` positively oriented. Every stage (layers, remeshing, metrics, toolpaths, the
optimiser's estimates) takes its normals, boundaries, islands and gradients from here, so a
layer's boundary loops or island count never depend on which stage asked.

The rules, chosen once:

- **boundary edge**: an undirected edge used by exactly one triangle (degenerate edges with equal
  ends ignored), returned as it runs in that triangle;
- **boundary loop**: boundary edges chained by an undirected walk that stays in one island
  (robust to a pinch vertex or a badly oriented face), run the way most of its edges run in their
  triangles (counter-clockwise seen from the normal side), starting at its smallest vertex id,
  loops sorted by that id;
- **island**: faces connected through shared *edges* (libigl's ``facet_components``); two
  patches that touch at a single vertex are two islands, since a nozzle cannot print across a
  point contact;
- **boundary face** of a tet mesh: a face used by one tet, oriented outward.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "TET_FACES",
    "face_normals",
    "vertex_normals",
    "boundary_edges",
    "boundary_vertices",
    "unique_ids",
    "boundary_loops",
    "face_islands",
    "islands",
    "boundary_faces",
    "tet_gradient",
]

# Faces of a positively oriented tet (i, j, k, l), each oriented outward.
TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])


def face_normals(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals and face areas.

    Parameters
    ----------
    V : (k,3) float64 vertices, mm
    F : (f,3) int64 triangles

    Returns
    -------
    N : (f,3) unit normals (zero rows for zero-area faces)
    A : (f,) areas, mm^2
    """
    if len(F) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    c = cross_rows(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    d = np.linalg.norm(c, axis=1)
    N = np.divide(c, d[:, None], out=np.zeros_like(c), where=d[:, None] > 0)
    return N, 0.5 * d


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two ``(k,3)`` float64 arrays: the same values as ``np.cross``
    (each component ``a_i b_j - a_j b_i``, rounded the same way) without its dtype-promoting
    copies, which cost more than the products on large arrays."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    out = np.empty((len(a), 3), dtype=np.result_type(a, b))
    out[:, 0] = a1 * b2 - a2 * b1
    out[:, 1] = a2 * b0 - a0 * b2
    out[:, 2] = a0 * b1 - a1 * b0
    return out


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals ``(k,3)``; vertices with no area get ``(0,0,0)``."""
    if len(F) == 0:
        return np.zeros((len(V), 3))
    c = cross_rows(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    # corner 0 of every face, then corner 1, then corner 2: the order of three np.add.at passes,
    # so the same sums bit for bit (bincount: ~2x faster)
    corners = F.T.ravel()
    N = np.stack(
        [np.bincount(corners, weights=np.tile(c[:, k], 3), minlength=len(V)) for k in range(3)],
        axis=1,
    )
    d = np.linalg.norm(N, axis=1)
    return np.divide(N, d[:, None], out=np.zeros_like(N), where=d[:, None] > 0)


def _boundary_half_edges(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    if len(F) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64)
    H = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    face = np.tile(np.arange(len(F)), 3)
    keep = H[:, 0] != H[:, 1]
    H, face = H[keep], face[keep]
    n = int(F.max()) + 1
    key = np.minimum(H[:, 0], H[:, 1]) * n + np.maximum(H[:, 0], H[:, 1])
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    one = cnt[inv] == 1
    return H[one], face[one]


def boundary_edges(F: np.ndarray) -> np.ndarray:
    """Directed boundary half-edges ``(b,2)``: edges used by exactly one triangle, as they run in
    that triangle (degenerate edges with equal ends are ignored)."""
    return _boundary_half_edges(F)[0]


def unique_ids(a) -> np.ndarray:
    """``np.unique(a)`` (sorted distinct values, flattened) by a sort: numpy 2.4's hash-based
    ``np.unique`` without flags takes 15x as long on a few million ids (0.57 vs 0.04 s)."""
    s = np.sort(np.asarray(a).ravel())
    if len(s) == 0:
        return s
    return s[np.r_[True, s[1:] != s[:-1]]]


def boundary_vertices(F: np.ndarray) -> np.ndarray:
    """Sorted ids of the vertices on a boundary edge, ``(b,)`` int64."""
    B = boundary_edges(F)
    return unique_ids(B) if len(B) else np.zeros(0, np.int64)


def _walk_permutation(B: np.ndarray) -> tuple[np.ndarray, ...]:
    # Consistently oriented, no pinch vertex: the boundary is a permutation of its vertices.
    nxt = dict(zip(B[:, 0].tolist(), B[:, 1].tolist(), strict=True))
    seen = set()
    loops = []
    for v0 in sorted(nxt):
        if v0 in seen:
            continue
        loop = [v0]
        seen.add(v0)
        v = nxt[v0]
        while v != v0 and v in nxt and v not in seen:
            loop.append(v)
            seen.add(v)
            v = nxt[v]
        loops.append(np.asarray(loop, dtype=np.int64))
    return tuple(loops)


def _walk_undirected(B: np.ndarray, island: np.ndarray) -> tuple[np.ndarray, ...]:
    # The walk never leaves the island of the edge it started on, so two islands touching at a
    # vertex give two loops, not one figure of eight.
    directed = {(int(u), int(v)) for u, v in B}
    adj: dict[tuple[int, int], list[int]] = {}
    for e, (u, v) in enumerate(B):
        adj.setdefault((int(u), int(island[e])), []).append(e)
        adj.setdefault((int(v), int(island[e])), []).append(e)
    used = np.zeros(len(B), dtype=bool)
    loops = []
    # Start walks at the smallest unused vertex, so loops are reproducible.
    for e0 in np.argsort(np.minimum(B[:, 0], B[:, 1]), kind="stable"):
        if used[e0]:
            continue
        u0, v0 = int(B[e0, 0]), int(B[e0, 1])
        start = min(u0, v0)
        loop = [start]
        used[e0] = True
        cur = v0 if start == u0 else u0
        isl = int(island[e0])
        while cur != start:
            loop.append(cur)
            nxt = next((e for e in adj[(cur, isl)] if not used[e]), None)
            if nxt is None:
                break  # open chain (non-manifold input)
            used[nxt] = True
            a, b = int(B[nxt, 0]), int(B[nxt, 1])
            cur = b if a == cur else a
        lp = np.asarray(loop, dtype=np.int64)
        if len(lp) >= 2:
            fwd = sum(
                (int(a), int(b)) in directed for a, b in zip(lp, np.roll(lp, -1), strict=True)
            )
            if fwd < len(lp) - fwd:
                lp = np.concatenate([lp[:1], lp[1:][::-1]])
        loops.append(lp)
    loops.sort(key=lambda lp: int(lp[0]))
    return tuple(loops)


def boundary_loops(F: np.ndarray) -> tuple[np.ndarray, ...]:
    """Closed boundary loops of a triangle mesh (the module's loop rule).

    Parameters
    ----------
    F : (f,3) int64 triangles

    Returns
    -------
    tuple of (l,) int64 arrays of vertex ids, first != last; each starts at its smallest id and
    the loops are sorted by it, so the result does not depend on face order. A chain that cannot
    close (only on non-manifold input) is returned open.
    """
    B, face = _boundary_half_edges(F)
    if len(B) == 0:
        return ()
    if np.bincount(B[:, 0]).max() == 1 and np.bincount(B[:, 1]).max() == 1:
        return _walk_permutation(B)
    return _walk_undirected(B, face_islands(F)[face])


def face_islands(F: np.ndarray) -> np.ndarray:
    """Island label per face ``(f,)`` int64 (faces sharing an edge), numbered from 0 by first
    face, so labels do not depend on libigl's numbering."""
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    if len(F) == 0:
        return np.zeros(0, dtype=np.int64)
    import igl

    out = igl.facet_components(F)
    lab = np.asarray(out[-1] if isinstance(out, tuple) else out, dtype=np.int64).ravel()
    _, first = np.unique(lab, return_index=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(np.argsort(first))] = np.arange(len(first))
    return rank[np.searchsorted(np.unique(lab), lab)]


def islands(F: np.ndarray) -> list[np.ndarray]:
    """Islands of a triangle mesh (faces sharing an edge), largest first.

    Returns
    -------
    list of (f_i,) int64 face-id arrays (ascending ids), by decreasing face count; ties keep the
    order of their first face.
    """
    lab = face_islands(F)
    if len(lab) == 0:
        return []
    order = np.argsort(lab, kind="stable")
    starts = np.searchsorted(lab[order], np.arange(lab.max() + 2))
    comps = [order[starts[i] : starts[i + 1]] for i in range(lab.max() + 1)]
    comps.sort(key=len, reverse=True)
    return comps


def boundary_faces(T: np.ndarray, *, with_tets: bool = False):
    """Faces of a tet mesh used by exactly one tet, oriented outward.

    Parameters
    ----------
    T : (m,4) int64 positively oriented tets
    with_tets : bool
        Also return the tet each face belongs to.

    Returns
    -------
    F : (k,3) int64, in the order of their tets; and ``tet (k,) int64`` with ``with_tets``.
    """
    T = np.asarray(T, dtype=np.int64)
    F = T[:, TET_FACES].reshape(-1, 3)
    S = np.sort(F, axis=1)
    n = int(S.max()) + 1 if len(S) else 1
    if n < 2_000_000:  # one int64 key per face (n^3 < 2^63): one argsort, 4x a 3-key lexsort
        key = (S[:, 0] * n + S[:, 1]) * n + S[:, 2]
        order = np.argsort(key, kind="stable")
        ks = key[order]
        same = ks[1:] == ks[:-1]
    else:
        order = np.lexsort((S[:, 2], S[:, 1], S[:, 0]))
        Ss = S[order]
        same = np.all(Ss[1:] == Ss[:-1], axis=1)
    dup = np.zeros(len(S), bool)
    dup[1:] |= same
    dup[:-1] |= same
    one = np.sort(order[~dup])
    if with_tets:
        return F[one], (one // 4).astype(np.int64)
    return F[one]


_TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])  # a tet's six edges


def tet_edge_ids(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Global edge list ``(e,2)`` (rows sorted, ``E[:,0] < E[:,1]``, in key order) and the
    per-tet edge ids ``(m,6)`` (edges 01 02 03 12 13 23 of each tet)."""
    a, b = T[:, _TET_EDGES[:, 0]], T[:, _TET_EDGES[:, 1]]
    n = int(T.max()) + 1 if len(T) else 0
    key, inv = np.unique((np.minimum(a, b) * n + np.maximum(a, b)).ravel(), return_inverse=True)
    return np.stack(np.divmod(key, n), axis=1), inv.reshape(-1, 6)


def mesh_edge_ids(mesh) -> tuple[np.ndarray, np.ndarray]:
    """:func:`tet_edge_ids` of a :class:`~curvelab.tetmesh.TetMesh`, computed once per mesh
    (the field's stiffness and the layers' edge crossings share it)."""
    if "tet_edge_ids" not in mesh._cache:
        mesh._cache["tet_edge_ids"] = tet_edge_ids(np.asarray(mesh.T))
    return mesh._cache["tet_edge_ids"]


def tet_gradient(V: np.ndarray, T: np.ndarray, phi: np.ndarray, tets=None) -> np.ndarray:
    """Per-tet gradient ``(m,3)`` of the piecewise-linear vertex function ``phi (n,)``.

    ``tets`` (optional index array) restricts the computation to those tets.
    """
    T = T if tets is None else T[tets]
    x0 = V[T[:, 0]]
    D = np.stack([V[T[:, i]] - x0 for i in (1, 2, 3)], axis=1)
    d = np.stack([phi[T[:, i]] - phi[T[:, 0]] for i in (1, 2, 3)], axis=1)
    return np.linalg.solve(D, d[..., None])[..., 0]
