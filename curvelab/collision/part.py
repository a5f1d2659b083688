"""The printed part: bead pieces in a tree of boxes (layers, then space), walked for many points."""

from __future__ import annotations

import math

import numpy as np

from curvelab.collision.nozzle import _LATTICE, METHODS, Nozzle
from curvelab.errors import InputError


def _lattice(n: int) -> np.ndarray:
    if n not in _LATTICE:
        ij = [(i, j) for i in range(n + 1) for j in range(n + 1 - i)]
        b = np.array([[n - i - j, i, j] for i, j in ij], dtype=float) / n
        _LATTICE[n] = b
    return _LATTICE[n]


def sample_triangles(V: np.ndarray, F: np.ndarray, spacing: float):
    """Points on every triangle no farther apart than about ``spacing`` (a barycentric lattice).

    Returns
    -------
    P : (s,3) float64 points, mm; face : (s,) int64; bary : (s,3) float64.
    Points on shared edges appear once per triangle.
    """
    F = np.asarray(F, dtype=np.int64)
    if len(F) == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros((0, 3))
    W = V[F]
    e = np.linalg.norm(W - np.roll(W, 1, axis=1), axis=2).max(axis=1)
    n = np.maximum(1, np.ceil(e / spacing - 1e-9)).astype(np.int64)
    P, fid, bary = [], [], []
    for k in np.unique(n).tolist():
        f = np.flatnonzero(n == k)
        b = _lattice(k)
        P.append(np.einsum("lb,fbj->flj", b, W[f]).reshape(-1, 3))
        fid.append(np.repeat(f, len(b)))
        bary.append(np.tile(b, (len(f), 1)))
    return np.vstack(P), np.concatenate(fid), np.vstack(bary)


_MARGIN = 1e-3  # mm, slack of the float32 pruning tests (coordinates up to ~1000 mm)
_PROOF_EVERY = 3  # tree levels between proof tests (speed only)
_CHUNK = 1024  # queries per tree walk in PrintedPart.hits (bounds the memory: walks of 2048
# queries deep inside the part spent as much time in page faults as in the walk)


class PrintedPart:
    """The beads a toolpath lays down, as segments that know when they were laid, indexed.

    Every printing move (one into a point with ``travel == False``) is a bead centre-line
    segment, split into pieces no longer than ``max_piece``; the bead on the move into point m
    is printed once the nozzle reaches m. The segments follow the beads' tops (where the tip
    passed), the side the nozzle meets first, and are tested exactly (no sampling). They do not
    depend on the nozzle vectors, so one part serves every orientation of the same path
    (:func:`auto_orient`, :func:`curvelab.repair.repair_orientation`).

    The pieces are indexed by a binary tree of axis-aligned boxes built top down
    (:func:`_tree_ranges`): a node holding pieces of several layers splits at the layer
    boundary nearest its middle, a node within one layer at the median of its pieces'
    midpoints along the longest axis of their box, down to at most ``leaf`` pieces. Upper
    nodes are runs of whole layers in print order (their first-laid time prunes what is not
    yet printed), lower ones compact patches of one layer (tight boxes, thin slabs).

    Parameters
    ----------
    tp : Toolpath (only ``points``, ``travel``, ``layer``, ``directions`` and ``thickness`` are
        used)
    max_piece : float, longest segment piece, mm
    up : (3,) build direction for the platform test (default +z)
    floor : float, platform height along ``up``, mm (default: the lowest point minus its
        layer thickness)
    platform : bool, test the platform plane
    leaf : int, most pieces per leaf box (speed only)

    Attributes
    ----------
    start, end : (s,3) float64 the bead pieces' ends, mm, in tree order (every node a range)
    laid : (s,) int64 the point each piece is laid into (it counts for queries at or after it)
    """

    def __init__(
        self,
        tp,
        *,
        max_piece: float = 1.0,
        up=None,
        floor: float | None = None,
        platform: bool = True,
        leaf: int = 4,
    ):
        if not (isinstance(max_piece, int | float) and math.isfinite(max_piece) and max_piece > 0):
            raise InputError(f"max_piece: must be > 0 mm, got {max_piece!r}")
        if not (isinstance(leaf, int | np.integer) and leaf >= 1):
            raise InputError(f"leaf: must be an integer >= 1, got {leaf!r}")
        P = np.asarray(tp.points, float)
        tr = np.asarray(tp.travel, bool)
        self.n_points = len(P)
        self.up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float)
        self.up = self.up / np.linalg.norm(self.up)
        m = np.flatnonzero(~tr[1:]) + 1 if len(P) > 1 else np.zeros(0, np.int64)
        if len(m):
            L = np.linalg.norm(P[m] - P[m - 1], axis=1)
            k = np.maximum(1, np.ceil(L / max_piece - 1e-9)).astype(np.int64)
            move = np.repeat(np.arange(len(m)), k)
            j = np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k)
            t0 = j / np.repeat(k, k)
            t1 = (j + 1) / np.repeat(k, k)
            a, b = P[m[move] - 1], P[m[move]]
            self.start = a + t0[:, None] * (b - a)
            self.end = a + t1[:, None] * (b - a)
            self.laid = m[move]
            layer = np.asarray(tp.layer)[self.laid]
            dirs = np.asarray(tp.directions, float)[self.laid]
        else:
            self.start = self.end = np.zeros((0, 3))
            self.laid = np.zeros(0, np.int64)
            layer, dirs = np.zeros(0, np.int64), np.zeros((0, 3))
        self.leaf = int(leaf)
        self._build_tree(layer, dirs)
        if floor is None:
            h = P @ self.up - np.asarray(tp.thickness, float) if len(P) else np.zeros(1)
            floor = float(h.min())
        self.floor = float(floor)
        self.platform = bool(platform)

    def _build_tree(self, layer: np.ndarray, dirs: np.ndarray) -> None:
        """Reorder the pieces so that every tree node is a range of them, and store per level
        (root first) the nodes' packed float32 rows, first-laid times and first-laid pieces,
        first children (-1: a leaf) and ranges."""
        perm, levels = _tree_ranges(self.start, self.end, layer, self.leaf)
        self.start, self.end, self.laid = self.start[perm], self.end[perm], self.laid[perm]
        dirs = dirs[perm]
        self._levels = []
        below = None
        for S, E, kid in levels[::-1]:  # bottom up: inner nodes from their children
            rows, first, argfirst, below = _node_rows(
                self.start, self.end, self.laid, dirs, S, E, kid, below
            )
            self._levels.append((rows, first, argfirst, kid, S, E))
        self._levels.reverse()

    def hits(
        self,
        nozzle: Nozzle,
        tips: np.ndarray,
        axes: np.ndarray,
        when: np.ndarray,
        lower: np.ndarray,
        *,
        tolerance: float = 0.1,
        method: str = "bvh",
    ) -> tuple[np.ndarray, np.ndarray]:
        """The highest nozzle part that meets beads laid up to ``when``, per query.

        Parameters
        ----------
        nozzle : Nozzle
        tips : (k,3) tip positions, mm
        axes : (k,3) unit nozzle axes
        when : (k,) int64, beads laid into points ``<= when`` count
        lower : (k,) float, mm: beads must reach higher than this above the tip plane
        tolerance : float, mm: and deeper than this into the nozzle
        method : "bvh" (the tree) or "brute" (every bead piece laid before; for checking)

        Returns
        -------
        part : (k,) int64 index into ``nozzle.parts()`` (-1: none)
        witness : (k,3) float64 a bead point inside that part (NaN where none), mm
        """
        if method not in METHODS:
            raise InputError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
        k = len(tips)
        part = np.full(k, -1, np.int64)
        wit = np.full((k, 3), np.nan)
        if k == 0 or len(self.laid) == 0:
            return part, wit
        lower = np.maximum(np.asarray(lower, float), tolerance)
        tips, axes = np.asarray(tips, float), np.asarray(axes, float)
        when = np.asarray(when, np.int64)
        for c0 in range(0, k, _CHUNK):  # bounded memory for any number of queries
            c = slice(c0, c0 + _CHUNK)
            part[c], wit[c] = self._hits_chunk(
                nozzle, tips[c], axes[c], when[c], lower[c], tolerance, method
            )
        return part, wit

    def _hits_chunk(self, nozzle, tips, axes, when, lower, tolerance, method):
        k = len(tips)
        part = np.full(k, -1, np.int64)
        wit = np.full((k, 3), np.nan)
        if method == "bvh":
            qi, sj, part, wit, lower = self._candidates(nozzle, tips, axes, when, lower, tolerance)
        else:
            qi, sj = self._all_laid_before(nozzle, tips, when)
        if len(qi) == 0:
            return part, wit
        w0 = self.start[sj] - tips[qi]
        dw = self.end[sj] - self.start[sj]
        p, t = _segment_hits(w0, dw, axes[qi], lower[qi], nozzle, tolerance, query=qi)
        ok = p >= 0
        qi, p, q = qi[ok], p[ok], self.start[sj[ok]] + t[ok, None] * dw[ok]
        if len(qi) == 0:
            return part, wit
        order = np.lexsort((-p, qi))  # per query, the highest part first
        qi, p, q = qi[order], p[order], q[order]
        first = np.r_[True, qi[1:] != qi[:-1]]
        qi, p, q = qi[first], p[first], q[first]
        better = p > part[qi]
        part[qi[better]] = p[better]
        wit[qi[better]] = q[better]
        return part, wit

    def _all_laid_before(self, nozzle: Nozzle, tips, when):
        """(query, piece) pairs for every piece laid up to ``when`` within the nozzle's reach."""
        reach = math.hypot(nozzle.height, nozzle.max_radius)
        mid = 0.5 * (self.start + self.end)
        half = 0.5 * np.linalg.norm(self.end - self.start, axis=1)
        Q, S = [], []
        for i in range(len(tips)):
            d = np.linalg.norm(mid - tips[i], axis=1)
            j = np.flatnonzero((d <= reach + half) & (self.laid <= when[i]))
            Q.append(np.full(len(j), i, np.int64))
            S.append(j)
        return np.concatenate(Q), np.concatenate(S)

    @staticmethod
    def _prove(q, node, ac, ext, rc2, rad, first, argfirst, when, cert, cert_piece, raised,
               lo_q, nozzle_parts):  # fmt: skip
        """Proofs of hits: boxes laid in time wholly inside a part above the query's plane.

        Updates ``cert`` (the highest part proved per query), ``cert_piece`` (a witness),
        ``raised`` and ``lo_q`` (the query's plane rises to the bottom of the next part) in
        place; returns the pairs ``(q, node)`` that still reach above the raised planes.
        """
        P0, P1, Pr, H, tolerance = nozzle_parts
        n_parts = len(P0)
        alo = (ac - ext).astype(float) - _MARGIN
        ahi64 = (ac + ext).astype(float) + _MARGIN
        rout = np.sqrt(np.maximum(rc2, 0)).astype(float) + rad + _MARGIN
        # the parts are consecutive height intervals: only the one holding the box's
        # bottom can hold the whole box
        jp = np.minimum(np.searchsorted(P1, alo, side="right"), n_parts - 1)
        inside = (
            (first[node] <= when[q])
            & (alo > np.maximum(P0[jp], raised[q]))
            & (ahi64 < np.minimum(P1[jp], H - tolerance))
            & (rout < Pr[jp])
        )
        got = np.flatnonzero(inside & (jp > cert[q]))
        if len(got) == 0:
            return q, node
        gq, gb, gn = q[got], jp[got], node[got]
        o = np.lexsort((-gb, gq))
        gq, gb, gn = gq[o], gb[o], gn[o]
        u = np.r_[True, gq[1:] != gq[:-1]]
        gq, gb, gn = gq[u], gb[u], gn[u]
        cert[gq] = gb
        cert_piece[gq] = argfirst[gn]
        nxt = np.where(gb + 1 < n_parts, P0[np.minimum(gb + 1, n_parts - 1)], np.inf)
        raised[gq] = np.maximum(raised[gq], nxt)
        lo_q[gq] = np.where(np.isfinite(nxt), nxt - _MARGIN, np.inf).astype(np.float32)
        r = np.flatnonzero((ac + ext) > lo_q[q])
        return q[r], node[r]

    def _candidates(self, nozzle: Nozzle, tips, axes, when, lower, tolerance: float = 0.1):
        """(query, piece) pairs that survive the tree walk, and what the walk proved.

        Each query walks the tree breadth first; a node goes when its first piece was laid
        after the query's time, its box (or its slab, where that is thinner along the axis)
        lies wholly below the query's ignore plane or above the nozzle, or its bounding ball
        lies farther from the axis than the widest part of the nozzle below the box's top (a
        table every 1/8 mm, :func:`_reach_table`). All tests of a level run together with one
        compaction; the pieces of the leaves reached go to the exact test. Every
        ``_PROOF_EVERY`` levels, a node laid in time whose box lies wholly inside a
        part (deeper than the tolerance) proves a hit of that part, its first-laid piece the
        witness; the query then needs only pieces that reach the parts above, so its ignore
        plane rises to the bottom of the next part (and it is done after the top part). The
        tests run in float32 with a margin of ``_MARGIN`` mm: rounding never drops a node that
        a float64 test would keep, nor proves a hit that it would not.

        Returns
        -------
        qi, sj : (p,) int64 query and piece indices of the pairs left for the exact test
        part : (k,) int64 the highest part proved per query (-1: none)
        witness : (k,3) float64 a bead point inside it (NaN where none)
        lower : (k,) float64 the raised ignore planes (mm above the tip plane)
        """
        k = len(tips)
        f4 = np.float32
        # per query: tip, axis, |axis| (the box's extent along the axis)
        Qrows = np.hstack([tips, axes, np.abs(axes)]).astype(f4)
        lo_q = (np.asarray(lower, float) - _MARGIN).astype(f4)
        top = f4(nozzle.height + _MARGIN)
        reach_of, per_mm = _reach_table(nozzle)
        parts = nozzle.parts()
        P0 = np.array([p[1] for p in parts])
        P1 = np.array([p[2] for p in parts])
        Pr = np.array([min(p[3], p[4]) for p in parts]) - tolerance - _MARGIN
        H = nozzle.height
        cert = np.full(k, -1, np.int64)
        cert_piece = np.zeros(k, np.int64)
        raised = np.asarray(lower, float).copy()
        q = np.arange(k, dtype=np.int32)
        node = np.zeros(k, np.int32)
        at_leaf = []  # (query, range start, range end) of the leaves reached
        for depth, (rows, first, argfirst, kid, S, E) in enumerate(self._levels):
            G = rows.take(node, axis=0)
            Qg = Qrows.take(q, axis=0)
            w = G[:, 0:3] - Qg[:, 0:3]
            ac = np.einsum("ij,ij->i", w, Qg[:, 3:6])
            ext = np.einsum("ij,ij->i", G[:, 3:6], Qg[:, 6:9])
            nd = np.abs(np.einsum("ij,ij->i", G[:, 6:9], Qg[:, 3:6]))
            slab = G[:, 9] * nd + G[:, 10] * np.sqrt(np.maximum(1 - nd * nd, 0))
            np.minimum(ext, slab, out=ext)
            ahi = ac + ext
            rc2 = np.einsum("ij,ij->i", w, w) - ac * ac
            j = np.clip(ahi * per_mm, 0, len(reach_of) - 1).astype(np.int32)
            bound = reach_of[j] + G[:, 10]
            keep = (first[node] <= when[q]) & (ahi > lo_q[q]) & (ac - ext < top)
            r = np.flatnonzero(keep & (rc2 < bound * bound))
            q, node, ac, ext, rc2, rad = q[r], node[r], ac[r], ext[r], rc2[r], G[r, 10]
            if depth % _PROOF_EVERY == 0:
                q, node = self._prove(
                    q, node, ac, ext, rc2, rad, first, argfirst, when, cert, cert_piece,
                    raised, lo_q, (P0, P1, Pr, H, tolerance),
                )  # fmt: skip
            child = kid[node]
            leaf = child < 0
            if leaf.any():
                at_leaf.append((q[leaf], S[node[leaf]], E[node[leaf]]))
                q, child = q[~leaf], child[~leaf]
            if len(q) == 0:
                break
            q = np.repeat(q, 2)
            node = np.repeat(child, 2)
            node[1::2] += 1
        wit = np.full((k, 3), np.nan)
        proved = cert >= 0
        wit[proved] = self.start[cert_piece[proved]]
        if at_leaf:
            q, s0, s1 = (np.concatenate(x) for x in zip(*at_leaf, strict=True))
        else:
            q = s0 = s1 = np.zeros(0, np.int64)
        sj, pair, _ = _ranges(s0, s1)
        qi = q[pair]
        ok = self.laid[sj] <= when[qi]
        qi, sj = qi[ok], sj[ok]
        # pieces wholly below the ignore plane or above the nozzle
        d = axes[qi]
        a0 = np.einsum("ij,ij->i", self.start[sj] - tips[qi], d)
        a1 = np.einsum("ij,ij->i", self.end[sj] - tips[qi], d)
        ok = (np.maximum(a0, a1) > raised[qi]) & (np.minimum(a0, a1) < nozzle.height)
        return qi[ok], sj[ok], cert, wit, raised


def _ranges(S: np.ndarray, E: np.ndarray):
    """Positions of the ranges ``[S, E)`` one after another, their node per position and
    where each range begins in that list (``(p,)``, ``(p,)``, ``(m,)`` int64)."""
    c = E - S
    off = np.cumsum(c) - c
    node = np.repeat(np.arange(len(S)), c)
    return np.arange(int(c.sum())) - off[node] + S[node], node, off


def _tree_ranges(start: np.ndarray, end: np.ndarray, layer: np.ndarray, leaf: int):
    """The top-down split of the pieces of :class:`PrintedPart` into tree nodes.

    A node with more than ``leaf`` pieces splits in two: at the layer boundary nearest its
    middle if it holds pieces of several layers (runs of one layer index in print order),
    otherwise at the median of its pieces' midpoints along the longest axis of their box.

    Returns
    -------
    perm : (s,) int64 the order of the pieces in which every node is a range ``[S, E)``
    levels : list, per level (root first), of ``(S, E, kid)``: ``(m,)`` int64 range starts and
        ends, ``(m,)`` int32 the first child's index in the next level (the second follows it;
        -1: a leaf)
    """
    s = len(start)
    perm = np.arange(s)
    if s == 0:
        return perm, []
    mid = 0.5 * (start + end)
    # each piece's rank along x, y and z (exact, ties by index): a node's pieces sort along
    # an axis by one integer key (node, rank)
    rank = np.empty((3, s), np.int64)
    for a in range(3):
        rank[a, np.argsort(mid[:, a], kind="stable")] = np.arange(s)
    run = np.cumsum(np.r_[0, layer[1:] != layer[:-1]])
    # runs never mix (a node is sorted only within one run): positions keep their run
    bounds = np.flatnonzero(run[1:] != run[:-1]) + 1
    S, E = np.zeros(1, np.int64), np.full(1, s, np.int64)
    levels = []
    while True:
        split = E - S > leaf
        kid = np.full(len(S), -1, np.int32)
        kid[split] = 2 * np.arange(int(split.sum()), dtype=np.int32)
        levels.append((S, E, kid))
        if not split.any():
            return perm, levels
        S, E = S[split], E[split]
        cut = (S + E) // 2
        multi = run[S] != run[E - 1]
        if multi.any():
            cut[multi] = _nearest_bound(bounds, S[multi], E[multi])
        one = ~multi
        if one.any():
            pos, node, off = _ranges(S[one], E[one])
            X = mid[perm[pos]]
            ax = np.argmax(np.maximum.reduceat(X, off) - np.minimum.reduceat(X, off), axis=1)
            order = np.argsort(node * s + rank[ax[node], perm[pos]])
            perm[pos] = perm[pos[order]]
        S, E = np.ravel(np.stack([S, cut], 1)), np.ravel(np.stack([cut, E], 1))


def _nearest_bound(bounds: np.ndarray, S: np.ndarray, E: np.ndarray) -> np.ndarray:
    """Per range ``[S, E)`` that holds at least one of the sorted ``bounds`` inside
    (``S < b < E``), the one nearest the range's middle."""
    h = 0.5 * (S + E)
    j = np.searchsorted(bounds, h)
    below = bounds[np.maximum(j - 1, 0)]
    above = bounds[np.minimum(j, len(bounds) - 1)]
    ok_below = (below > S) & (below < E)
    ok_above = (above > S) & (above < E)
    return np.where(ok_below & (~ok_above | (h - below <= above - h)), below, above)


def _node_rows(start, end, laid, dirs, S, E, kid, below):
    """Per node of one level (ranges ``[S, E)`` of pieces, first children ``kid``): the
    packed float32 row the walk gathers (box centre, half extent, slab normal, slab half
    thickness, bounding radius), the first time laid and the position of the first-laid
    piece; and the box, times and summed directions again for the level above (``below`` is
    that of the level below, None for the last).

    A leaf's box, first time and direction sum come from its pieces, an inner node's from its
    two children. The slab: the node's pieces lie within ``t`` of its centre along the unit
    mean of the directions they were laid with, thin for a patch of one layer however tilted;
    where those directions cancel (no mean), the normal is 0 and ``t`` too, and the slab term
    of the walk is the bounding ball, valid as it is.
    """
    s, m = len(laid), len(S)
    lo, hi, nsum = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3))
    first, argfirst = np.empty(m, np.int64), np.empty(m, np.int64)
    leaf = kid < 0
    if leaf.any():
        pos, node, off = _ranges(S[leaf], E[leaf])
        A, B, when = start[pos], end[pos], laid[pos]
        lo[leaf] = np.minimum.reduceat(np.minimum(A, B), off)
        hi[leaf] = np.maximum.reduceat(np.maximum(A, B), off)
        nsum[leaf] = np.add.reduceat(dirs[pos], off)
        f = np.minimum.reduceat(when, off)
        k = np.flatnonzero(when == f[node])
        first[leaf], argfirst[leaf] = f, pos[k[np.r_[True, node[k][1:] != node[k][:-1]]]]
    if not leaf.all():
        blo, bhi, bfirst, bargfirst, bnsum = below
        i, j = kid[~leaf], kid[~leaf] + 1
        lo[~leaf] = np.minimum(blo[i], blo[j])
        hi[~leaf] = np.maximum(bhi[i], bhi[j])
        nsum[~leaf] = bnsum[i] + bnsum[j]
        first[~leaf] = np.minimum(bfirst[i], bfirst[j])
        argfirst[~leaf] = np.where(bfirst[i] <= bfirst[j], bargfirst[i], bargfirst[j])
    c, e = 0.5 * (lo + hi), 0.5 * (hi - lo)
    ln = np.linalg.norm(nsum, axis=1)
    has = ln > 1e-9
    nrm = np.where(has[:, None], nsum / np.where(has, ln, 1.0)[:, None], 0.0)
    # the pieces' extent along their node's normal: reduceat at S and E in turn (over one
    # row past the end, so that E = s is an index), every other result kept
    pos, node, _ = _ranges(S, E)
    of = np.full(s + 1, m)  # node per position (m: in no node of this level)
    of[pos] = node
    n_of = np.vstack([nrm, np.zeros((1, 3))])[of]
    ps = np.einsum("ij,ij->i", np.vstack([start, start[-1:]]), n_of)
    pe = np.einsum("ij,ij->i", np.vstack([end, end[-1:]]), n_of)
    at = np.ravel(np.stack([S, E], axis=1))
    cn = np.einsum("kj,kj->k", c, nrm)
    t = np.maximum(
        np.abs(np.minimum.reduceat(np.minimum(ps, pe), at)[0::2] - cn),
        np.abs(np.maximum.reduceat(np.maximum(ps, pe), at)[0::2] - cn),
    )
    t = np.where(has, t, 0.0)
    rad = np.sqrt((e * e).sum(axis=1))
    rows = np.hstack([c, e, nrm, t[:, None], rad[:, None]]).astype(np.float32)
    return rows, first, argfirst, (lo, hi, first, argfirst, nsum)


def _reach_table(nozzle: Nozzle, per_mm: float = 8.0):
    """The widest nozzle radius below each height, tabulated every ``1/per_mm`` mm: entry i
    bounds the radius anywhere below ``(i + 1) / per_mm`` (float32, with the margin), so
    ``table[int(a * per_mm)]`` bounds it below ``a`` (a lookup instead of a search)."""
    tops, cummax = nozzle._radius_bound()
    n = int(math.ceil(nozzle.height * per_mm)) + 1
    h = (np.arange(n) + 1) / per_mm
    j = np.minimum(np.searchsorted(tops, h, side="left"), len(tops) - 1)
    return (cummax[j] + _MARGIN).astype(np.float32), np.float32(per_mm)


def _min_quadratic(q2, q1, q0, lo, hi):
    """Minimum of ``q2 t^2 + q1 t + q0`` over ``[lo, hi]`` (rows), and where; +inf if empty."""
    tv = np.where(q2 > 0, -q1 / np.where(q2 > 0, 2 * q2, 1.0), lo)
    cand = np.stack([lo, hi, np.clip(tv, lo, hi)], axis=1)
    val = q2[:, None] * cand**2 + q1[:, None] * cand + q0[:, None]
    k = np.argmin(val, axis=1)
    r = np.arange(len(lo))
    v = val[r, k]
    return np.where(lo <= hi, v, np.inf), cand[r, k]


def _segment_hits(w0, dw, d, lower, nozzle: Nozzle, tol: float, query=None):
    """The highest nozzle part (axis ``d``, tip at the origin) that segments ``w0 + t dw``
    (t in [0,1]) reach deeper than ``tol`` into, higher than ``lower`` (per row, mm) above the
    tip plane: part index (-1 none) and t per row.

    In the nozzle frame ``a(t)`` is linear and ``r(t)^2`` quadratic; each part is a frustum
    ``r < r0 - tol + k (a - a0)`` on ``a0 < a < a1``, so the test is a quadratic inequality on
    the interval where the segment lies within the part's height range: the minimum of a
    quadratic over an interval. Only rows whose height range meets a part are tested against
    it; with ``query`` (row -> query id), parts are tried top down and a row whose query
    already met a higher part is skipped (its answer cannot change the query's highest part).
    """
    n = len(w0)
    a0 = np.einsum("ij,ij->i", w0, d)
    da = np.einsum("ij,ij->i", dw, d)
    amin, amax = np.minimum(a0, a0 + da), np.maximum(a0, a0 + da)
    part = np.full(n, -1, np.int64)
    tbest = np.zeros(n)
    parts = nozzle.parts()
    H = nozzle.height
    done = None
    if query is not None:
        done = np.zeros(int(query.max()) + 1 if n else 0, bool)
    for j in reversed(range(len(parts))):
        _, pa0, pa1, r0, r1 = parts[j]
        alo_all = np.maximum(lower, pa0)
        ahi = min(pa1, H - tol)
        sel = (amax > alo_all) & (amin < ahi)
        if done is not None:
            sel &= ~done[query]
        r = np.flatnonzero(sel)
        if len(r) == 0:
            continue
        kk = (r1 - r0) / (pa1 - pa0)
        b = r0 - kk * pa0 - tol
        x0, xa, alo = a0[r], da[r], alo_all[r]
        W, D = w0[r], dw[r]
        A = np.einsum("ij,ij->i", D, D)
        B = 2 * np.einsum("ij,ij->i", W, D)
        C = np.einsum("ij,ij->i", W, W)
        flat = np.abs(xa) < 1e-300
        inv = 1.0 / np.where(flat, 1.0, xa)
        ta = np.where(flat, -np.inf, (alo - x0) * inv)
        tb = np.where(flat, np.inf, (ahi - x0) * inv)
        lo = np.maximum(0.0, np.minimum(ta, tb))
        hi = np.minimum(1.0, np.maximum(ta, tb))
        hi = np.where(flat & ~((x0 > alo) & (x0 < ahi)), -1.0, hi)
        # f(t) = r^2 - (b + kk a)^2 with r^2 = |w|^2 - a^2; b + kk a > 0 on the slab
        g0, g1 = b + kk * x0, kk * xa
        v, tt = _min_quadratic(
            A - xa * xa - g1 * g1, B - 2 * x0 * xa - 2 * g0 * g1, C - x0 * x0 - g0 * g0, lo, hi
        )
        new = r[v < 0]
        part[new] = j
        tbest[new] = tt[v < 0]
        if done is not None:
            done[query[new]] = True
    return part, tbest
