"""Marching triangles: iso-lines of the boundary distance as closed contours."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
