"""The proof that a point has no free admissible direction (:func:`_prove`): margins by which
a blocked nozzle axis can turn and stay blocked, bead points near the axis, cube-map cells."""

from __future__ import annotations

import logging
import math

import numpy as np

from curvelab.collision import _lowest
from curvelab.repair.directions import _admissible, _angle, _clamp, _rank, _unit

log = logging.getLogger("curvelab.repair")

_CHUNK = 4096  # points per block in _depth (bounds the memory; larger blocks page-fault)
_EPS = 1e-6  # mm, the margin of the certain-containment test over ``tolerance``


def _inside_rows(nozzle, tips, axes, X, lower, tol):
    """:func:`_inside` for rows: points ``X (p,3)`` against queries ``tips, axes (p,3)``,
    ``lower (p,)``; ``(p,)`` each."""
    V = X - tips
    a = np.einsum("pj,pj->p", V, axes)
    r2 = np.einsum("pj,pj->p", V, V) - a * a
    wide = nozzle.max_radius - tol - _EPS
    with np.errstate(invalid="ignore"):
        inside = (
            (a > np.maximum(lower, tol) + _EPS)
            & (a < nozzle.height - tol - _EPS)
            & (r2 < wide * wide)
        )  # the profile's radius is looked up only where these hold
        i = np.flatnonzero(inside)
        rho = nozzle.radius(a[i]) - tol - _EPS
        inside[i] = (rho > 0) & (r2[i] < rho * rho)
    return inside, a, np.sqrt(np.maximum(r2, 0.0))


def _inside(nozzle, tips, axes, W, lower, tol):
    """Per point of ``W (k,w,3)`` (NaN: none): whether it lies inside the nozzle at each query
    deeper than ``tol`` (plus 1e-6 mm) and higher than ``lower`` over its tip plane, ``(k,w)``
    bool; and its axial height and distance from the axis, ``(k,w)`` each, mm (NaN: none).
    Only the points given are tested."""
    shape = W.shape[:2]
    inside = np.zeros(shape, bool)
    a, r = np.full(shape, np.nan), np.full(shape, np.nan)
    qi, wi = np.nonzero(~np.isnan(W[..., 0]))
    if len(qi):
        lower = np.broadcast_to(np.asarray(lower, float), (shape[0],))
        inside[qi, wi], a[qi, wi], r[qi, wi] = _inside_rows(
            nozzle, tips[qi], axes[qi], W[qi, wi], lower[qi], tol
        )
    return inside, a, r


def _contains(nozzle, tips, axes, W, lower, tol):
    """Whether any of the points ``W (k,w,3)`` (NaN: none) is :func:`_inside` the nozzle at
    each query: then the query certainly meets the bead that point lies on."""
    return _inside(nozzle, tips, axes, W, lower, tol)[0].any(axis=1)


def _outline(nozzle, tol):
    """The nozzle's profile, radii less ``tol``, as segments ``(s,2,2)`` of ``(a, r)`` points:
    each part's side, and the step between consecutive parts."""
    parts = nozzle.parts()
    seg = []
    for j, (_, a0, a1, r0, r1) in enumerate(parts):
        seg.append(((a0, r0 - tol), (a1, r1 - tol)))
        if j + 1 < len(parts):
            seg.append(((a1, r1 - tol), (a1, parts[j + 1][3] - tol)))
    return np.array(seg, float)


def _margin(nozzle, tips, axes, W, lower, tol):
    """The largest of :func:`_margins` per query, ``(k,)``."""
    return _margins(nozzle, tips, axes, W, lower, tol).max(axis=1, initial=0.0)


def _margins(nozzle, tips, axes, W, lower, tol):
    """Per query and point of ``W (k,w,3)`` (NaN: none), ``(k,w)``: an angle (radians) by
    which the query's axis can turn about the tip while the point stays :func:`_inside` the
    nozzle; 0 where it is not inside (:func:`_margin_rows`)."""
    out = np.zeros(W.shape[:2])
    qi, wi = np.nonzero(~np.isnan(W[..., 0]))
    if len(qi):
        lower = np.broadcast_to(np.asarray(lower, float), (W.shape[0],))
        out[qi, wi] = _margin_rows(nozzle, tips[qi], axes[qi], W[qi, wi], lower[qi], tol)
    return out


def _margin_rows(nozzle, tips, axes, X, lower, tol):
    """Per point ``X (p,3)`` and its query (``tips, axes (p,3)``, ``lower (p,)``): an angle
    (radians) by which the query's axis can turn about the tip while the point stays
    :func:`_inside` the nozzle; 0 where it is not inside, ``(p,)``.

    A point at distance rho from the tip moves by at most rho * phi when the axis turns by
    phi, and so do its axial height and its distance from the axis; it stays inside while
    that is less than its distance ``delta`` from the boundary of the region
    :func:`_inside` tests (the profile shrunk by ``tol``, above ``lower``, below the top): the
    margin is ``delta / rho``. Only the points inside are measured.
    """
    out = np.zeros(len(X))
    inside, a, r = _inside_rows(nozzle, tips, axes, X, lower, tol)
    i = np.flatnonzero(inside)
    if len(i):
        delta = _depth(nozzle, a[i], r[i], lower[i], tol)
        rho = np.linalg.norm(X[i] - tips[i], axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[i] = np.where(delta > 0, delta / rho, 0.0)
    return out


def _depth(nozzle, a, r, lower, tol):
    """Distance (less 1e-6 mm) of the points at axial height ``a`` and radius ``r`` (``(p,)``
    each, mm) from the boundary of the region :func:`_inside` tests: the lower plane at
    ``lower`` (or ``tol``), the top, and the profile shrunk by ``tol`` (unsigned: also for
    points outside it), ``(p,)``."""
    out = np.empty(len(a))
    seg = _outline(nozzle, tol)
    p0, e = seg[:, 0], seg[:, 1] - seg[:, 0]
    ee = np.einsum("sj,sj->s", e, e)
    for c in range(0, len(a), _CHUNK):  # bounded memory
        ac, rc = a[c : c + _CHUNK], r[c : c + _CHUNK]
        lo = np.maximum(lower[c : c + _CHUNK], tol) + _EPS
        delta = np.minimum(ac - lo, nozzle.height - tol - _EPS - ac)
        Q = np.stack([ac, rc], axis=-1)[:, None, :] - p0  # (p,s,2)
        t = np.clip(np.einsum("psj,sj->ps", Q, e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
        d = np.linalg.norm(Q - t[..., None] * e, axis=-1).min(axis=-1)
        out[c : c + _CHUNK] = np.minimum(delta, d) - _EPS
    return out


class _Beads:
    """Points along the bead pieces of a :class:`PrintedPart` near a witness and near the
    nozzle's axis: the witness the part reports lies on the face of the highest part it
    meets, where its margin is nil, while the bead runs on inside, and beads near the axis lie
    deep inside whatever part holds them."""

    AXIS = (1.0, 2.5, 4.0, 7.0, 11.0, 16.0, 24.0, 34.0, 44.0)  # heights on the axis, mm

    def __init__(self, part, near: int = 4, samples: int = 7):
        from scipy.spatial import cKDTree

        self.ok = all(hasattr(part, a) for a in ("start", "end", "laid")) and len(part.laid) > 0
        if self.ok:
            self.start, self.end = np.asarray(part.start, float), np.asarray(part.end, float)
            self.laid = np.asarray(part.laid, np.int64)
            self.tree = cKDTree(0.5 * (self.start + self.end))
        self.near, self.t = near, np.linspace(0.0, 1.0, samples)

    def around(self, W, when, tips, axes):
        """The pieces nearest ``W (h,3)`` and nearest the axis ``axes (h,3)`` from ``tips
        (h,3)`` (at :attr:`AXIS` heights), those laid into points ``<= when (h,)``: ``(row,
        column)`` pairs of the ``(h, c)`` table of them in query order, and their pieces."""
        h = len(W)
        if not self.ok or h == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
        a = np.asarray(self.AXIS)
        Q = np.concatenate([W[:, None, :], tips[:, None, :] + a[None, :, None] * axes[:, None, :]],
                           axis=1)  # fmt: skip
        _, j = self.tree.query(Q.reshape(-1, 3), k=self.near)
        j = j.reshape(h, -1)
        ri, ci = np.nonzero(self.laid[j] <= np.asarray(when)[:, None])
        pc = j[ri, ci]
        # a piece met again later in a row adds nothing: its first pair is kept
        _, first = np.unique(ri * len(self.laid) + pc, return_index=True)
        first.sort()
        return ri[first], ci[first], pc[first]

    def _margins_of(self, nozzle, ri, A, B, tips, axes, lower, tol):
        """:func:`_margin_rows` of the sample points of pieces ``A -> B`` of queries ``ri``,
        ``(len(ri) * samples,)``."""
        X = (A[:, None, :] + self.t[None, :, None] * (B - A)[:, None, :]).reshape(-1, 3)
        rr = np.repeat(ri, len(self.t))
        return _margin_rows(nozzle, tips[rr], axes[rr], X, lower[rr], tol)

    def deepest(self, nozzle, W, when, tips, axes, lower, tol):
        """The bead point with the largest :func:`_margins` among ``W (h,3)`` and the points
        along the pieces :meth:`around` it (``samples`` per piece), per query: ``(margin (h,),
        point (h,3))``; of equal margins the first in the order ``W``, then the pieces in query
        order, each from its start (``W`` where none is inside)."""
        best = _margin_rows(nozzle, tips, axes, W, lower, tol)
        point = W.copy()
        ri, ci, pc = self.around(W, when, tips, axes)
        if len(ri) == 0:
            return best, point
        # pieces whose ball (centre, half length) misses the nozzle's height range or lies
        # wider than its widest part hold no point inside it
        A, B = self.start[pc], self.end[pc]
        V, half = 0.5 * (A + B) - tips[ri], 0.5 * np.linalg.norm(B - A, axis=1)
        am = np.einsum("pj,pj->p", V, axes[ri])
        rm2 = np.maximum(np.einsum("pj,pj->p", V, V) - am * am, 0.0)
        wide = nozzle.max_radius - tol + half
        near = (
            (am + half > np.maximum(lower[ri], tol))
            & (am - half < nozzle.height - tol)
            & (rm2 < wide * wide)
        )
        ri, ci, A, B = ri[near], ci[near], A[near], B[near]
        if len(ri) == 0:
            return best, point
        # a bound on the margin of any point of a piece: its depth and its distance from the
        # tip move by at most the half length from those of the centre (both 1-Lipschitz)
        V, half, am, rm2 = V[near], half[near], am[near], rm2[near]
        dm = _depth(nozzle, am, np.sqrt(rm2), lower[ri], tol) + half
        rho = np.linalg.norm(V, axis=1) - half
        with np.errstate(divide="ignore"):
            ub = np.where(dm <= 0, 0.0, np.where(rho > 0, dm / np.where(rho > 0, rho, 1.0),
                                                  np.inf)) * (1 + 1e-9)  # fmt: skip
        # the piece of best bound per query gives a margin the others must reach
        o = np.lexsort((-ub, ri))
        top = o[np.r_[True, ri[o][1:] != ri[o][:-1]]]
        mt = self._margins_of(nozzle, ri[top], A[top], B[top], tips, axes, lower, tol)
        lb = best.copy()
        np.maximum.at(lb, np.repeat(ri[top], len(self.t)), mt)
        keep = (ub > 0) & (ub >= lb[ri])
        ri, ci, A, B = ri[keep], ci[keep], A[keep], B[keep]
        if len(ri) == 0:
            return best, point
        ns = len(self.t)
        X = (A[:, None, :] + self.t[None, :, None] * (B - A)[:, None, :]).reshape(-1, 3)
        rr = np.repeat(ri, ns)
        pos = (ci[:, None] * ns + np.arange(ns)).ravel()
        m = _margin_rows(nozzle, tips[rr], axes[rr], X, lower[rr], tol)
        g = np.flatnonzero(m > 0)
        if len(g):
            o = np.lexsort((pos[g], -m[g], rr[g]))  # per query: largest margin, then first
            g = g[o]
            g = g[np.r_[True, rr[g][1:] != rr[g][:-1]]]
            win = g[m[g] > best[rr[g]]]  # ties go to W, which comes first
            best[rr[win]] = m[win]
            point[rr[win]] = X[win]
        return best, point


def _reach(nozzle) -> float:
    """Farthest point of the nozzle from its tip, mm (a point of it moves at most this times
    the angle when the axis turns about the tip)."""
    ends = [(a0, r0) for _, a0, _, r0, _ in nozzle.parts()]
    ends += [(a1, r1) for _, _, a1, _, r1 in nozzle.parts()]
    return max(math.hypot(a, r) for a, r in ends)


def _sunk(nozzle, height, th0, th1, tol):
    """Whether the nozzle reaches deeper than ``tol`` under the platform at every tilt from
    ``up`` in ``[th0, th1]`` (radians, ``(k,)``), its tip ``height (k,)`` mm above it.

    The lowest point of the nozzle (:func:`curvelab.collision._lowest`) at tilt th is the
    least over the profile's corners ``(a, r)`` of ``a cos th - r sin th`` = ``rho cos(th +
    phi)`` with phi in [0, pi/2]; on ``[th0, th1]`` within [0, pi] each is largest at an end
    (the cosine has no inner maximum on (0, 2 pi)), so the least of those largest values
    bounds the lowest point over the whole range from above.
    """
    th0, th1 = np.clip(th0, 0.0, math.pi), np.clip(th1, 0.0, math.pi)
    c0, s0, c1, s1 = np.cos(th0), np.sin(th0), np.cos(th1), np.sin(th1)
    top = np.full(len(height), np.inf)
    for _, a0, a1, r0, r1 in nozzle.parts():
        for a, r in ((a0, r0), (a1, r1)):
            top = np.minimum(top, np.maximum(a * c0 - r * s0, a * c1 - r * s1))
    return height + top < -tol


def _remember(wit, n_seen, j, w):
    """Keep the last ``wit.shape[1]`` bead points inside the nozzle per query point, round
    robin: ``j (h,)`` query points, ``w (h,3)`` their new points (in place)."""
    if len(j) == 0:
        return
    k, n_wit = wit.shape[:2]
    o = np.argsort(j, kind="stable")
    j, w = j[o], w[o]
    rank = np.arange(len(j)) - np.searchsorted(j, j, side="left")
    cnt = np.bincount(j, minlength=k)
    keep = rank >= cnt[j] - n_wit
    slot = (n_seen[j] + rank) % n_wit
    wit[j[keep], slot[keep]] = w[keep]
    n_seen += cnt


def _cube_dirs(face, u, v):
    """Unit directions through the points ``(u, v)`` in [-1, 1]^2 of cube faces ``face``
    (0..5: +x, -x, +y, -y, +z, -z)."""
    ax = face // 2
    X = np.zeros((len(face), 3))
    r = np.arange(len(face))
    X[r, ax] = np.where(face % 2 == 0, 1.0, -1.0)
    X[r, (ax + 1) % 3] = u
    X[r, (ax + 2) % 3] = v
    return _unit(X)


FINER_LEVELS = 2  # levels added for the points the first passes leave undecided


def _prove(part, nozzle, tp, pts, target, up, outward, params, tol, lower, waive, levels):
    """Search the whole admissible set of each point for a free direction, or prove there is
    none: ``(found (k,3), proved (k,), platform (k,))``; ``found`` NaN where no free direction
    was found, ``proved`` True where none exists (:func:`_prove_pass`), ``platform`` True
    where a cell's proof leant on the platform (False: every admissible direction meets a
    printed bead, whatever the platform).

    Three passes, each on the points the ones before left undecided: the cells of a level in
    four groups (the bead points found in one group's tests cover cells of the next), then
    the cells of a level all at once (the witnesses kept differ, and so can the cells left
    at the last level), then four groups again with :data:`FINER_LEVELS` more levels. A
    point's outcome in a pass does not depend on the other points searched with it; the
    free cells, and so the direction found, are the same in either of the first two.
    """
    beads = _Beads(part)
    waive = np.asarray(waive, bool)

    def run(sel, lv, groups):
        return _prove_pass(part, nozzle, tp, pts[sel], target[sel], up, outward[sel], params,
                           tol, lower[sel], waive[sel], lv, groups, beads)  # fmt: skip

    found, proved, plat = run(np.arange(len(pts)), levels, 4)
    for lv, groups in ((levels, 1), (levels + FINER_LEVELS, 4)):
        left = np.flatnonzero(~proved & np.isnan(found[:, 0]))
        if not len(left):
            break
        found[left], proved[left], plat[left] = run(left, lv, groups)
    return found, proved, plat


def _prove_pass(part, nozzle, tp, pts, target, up, outward, params, tol, lower, waive, levels,
                groups, beads):  # fmt: skip
    """Search the whole admissible set of each point for a free direction, or prove there is
    none: ``(found (k,3), proved (k,), platform (k,))``; ``found`` NaN where no free direction
    was found, ``proved`` True where none exists, ``platform`` True where a cell was proved
    blocked by the platform's margin and not by the beads' alone.

    The sphere of directions is cut into the cells of a cube map (8 per face edge, each
    split in four per level, ``levels`` levels). Cells wholly outside the admissible set go;
    each other cell is tested at an admissible direction ``c`` near its centre. A free one is
    a free admissible direction (the one nearest ``target`` is taken at the level where one
    is first found). A blocked one blocks every direction within a margin of ``c``: the
    angle by which the axis can turn while a bead point stays inside the nozzle
    (:func:`_margin`), or while the nozzle stays below the platform (its depth over
    :func:`_reach`). A cell the margin covers is proved blocked; the rest are split. A point
    is proved infeasible when no cell is left; cells left at the last level (the margins
    shrink to nothing at the edge of a free window narrower than a cell) leave it unproved.
    With ``groups`` 4 the cells of a level are tested in four interleaved groups, 1 all at
    once; ``beads`` is the :class:`_Beads` of ``part``.
    """
    k = len(pts)
    found = np.full((k, 3), np.nan)
    proved = np.zeros(k, bool)
    plat = np.zeros(k, bool)  # a cell's proof leant on the platform
    if k == 0:
        return found, proved, plat
    tips_all = np.asarray(tp.points, float)[pts]
    tilt, over = params["tilt"], params["over"]
    rule = np.isfinite(outward[:, 0]) & ~np.asarray(waive, bool)
    out0 = np.nan_to_num(outward)
    reach = _reach(nozzle)
    n0 = 8
    f, i, j = np.meshgrid(np.arange(6), np.arange(n0), np.arange(n0), indexing="ij")
    base = np.stack([f.ravel(), i.ravel(), j.ravel()], axis=1)
    cell_pt = np.repeat(np.arange(k), len(base))
    face = np.tile(base[:, 0], k)
    u0 = np.tile(-1.0 + 2.0 * base[:, 1] / n0, k)
    v0 = np.tile(-1.0 + 2.0 * base[:, 2] / n0, k)
    h = 2.0 / n0
    wit = np.full((k, 16, 3), np.nan)
    n_seen = np.zeros(k, np.int64)
    open_ = np.ones(k, bool)  # no free direction found yet
    left = np.zeros(k, bool)  # cells left unproved at the last level
    for level in range(levels):
        c = _cube_dirs(face, u0 + h / 2, v0 + h / 2)
        R = np.zeros(len(face))
        for du, dv in ((0, 0), (h, 0), (0, h), (h, h)):
            R = np.maximum(R, _angle(c, _cube_dirs(face, u0 + du, v0 + dv)))
        q = cell_pt
        o = out0[q]
        # cells wholly outside the admissible set
        cu = _angle(c, up[None, :])
        co = _angle(c, o)
        gone = (cu - R > tilt) | (rule[q] & (co - R >= over))
        keep = ~gone
        c, R, q, o = c[keep], R[keep], q[keep], o[keep]
        face, u0, v0 = face[keep], u0[keep], v0[keep]
        # the admissible direction tested: the centre brought into the tilt cone and, where
        # the rule holds, out of the cone the rule forbids
        t = _clamp(c, np.broadcast_to(up, c.shape), np.full(len(c), tilt))
        r_q = rule[q]
        if r_q.any():
            t[r_q] = _clamp(t[r_q], o[r_q], np.full(int(r_q.sum()), over - 1e-9))
        adm = _admissible(t[:, None, :], up, np.where(r_q[:, None], o, np.nan), tilt, over)[:, 0]
        reach_c = R + _angle(c, t)  # every direction of the cell lies this near t
        margin = np.zeros(len(t))
        beads_only = np.zeros(len(t))  # the margin from the beads alone
        if part.platform:
            low = _lowest(nozzle, tips_all[q], t, part.up) - part.floor
            margin = np.where(low < -tol, (-tol - low) / reach, 0.0)
            # a cell whose every tilt puts the nozzle under the platform is blocked whole
            cp = _angle(c, part.up[None, :])
            sunk = _sunk(nozzle, tips_all[q] @ part.up - part.floor, cp - R, cp + R, tol)
            margin[sunk] = np.inf
        # the cells in four interleaved groups (by the parity of their place on the face), one
        # after the other: the bead points found inside in a group's tests cover cells of the
        # next ones without a test (a cell that holds a free direction is never covered, so
        # the free cells, and the direction found, do not change)
        grp = 2 * (np.rint((u0 + 1) / h).astype(np.int64) % 2) + np.rint((v0 + 1) / h).astype(
            np.int64) % 2  # fmt: skip
        if groups == 1:
            grp[:] = 0
        free = np.zeros(len(t), bool)
        n_ask = 0
        for g in range(4):
            s = np.flatnonzero(grp == g)
            if not len(s):
                continue
            qs = q[s]
            beads_only[s] = _margin(nozzle, tips_all[qs], t[s], wit[qs], lower[qs], tol)
            margin[s] = np.maximum(margin[s], beads_only[s])
            # the part is asked where what is known does not cover the cell: it may be free,
            # or hold a bead point deeper inside
            ask = s[(margin[s] < reach_c[s] * (1 + 1e-9)) & adm[s]]
            n_ask += len(ask)
            if not len(ask):
                continue
            p, w = part.hits(nozzle, tips_all[q[ask]], t[ask], pts[q[ask]], lower[q[ask]],
                             tolerance=tol)  # fmt: skip
            hit = ask[p >= 0]
            qh = q[hit]
            wh = w[p >= 0]
            mh, xh = beads.deepest(nozzle, wh, pts[qh], tips_all[qh], t[hit], lower[qh], tol)
            margin[hit] = np.maximum(margin[hit], mh)
            beads_only[hit] = np.maximum(beads_only[hit], mh)
            _remember(wit, n_seen, qh, xh)  # the deepest kept
            # free of beads; and of the platform where no margin came from it
            free[ask[(p < 0) & (margin[ask] <= 0)]] = True
        # free admissible: the one nearest the target per point
        fi = np.flatnonzero(free)
        if len(fi):
            cost = _rank(t[fi][:, None, :], target[q[fi]], outward[q[fi]], over)[:, 0]
            best = np.full(k, np.inf)
            np.minimum.at(best, q[fi], cost)
            win = fi[cost <= best[q[fi]]]
            found[q[win]] = t[win]
            open_[q[fi]] = False
        covered = margin >= reach_c * (1 + 1e-9)
        plat[q[covered & ~(beads_only >= reach_c * (1 + 1e-9))]] = True
        rest = open_[q] & ~covered
        log.debug("proof level %d: %d cells, %d asked, %d free, %d left", level, len(t), n_ask,
                  len(fi), int(rest.sum()))  # fmt: skip
        if level == levels - 1:
            left[q[rest]] = True
            break
        # split the rest in four
        q, face, u0, v0 = q[rest], face[rest], u0[rest], v0[rest]
        h /= 2
        cell_pt = np.repeat(q, 4)
        face = np.repeat(face, 4)
        u0 = np.repeat(u0, 4) + np.tile([0.0, h, 0.0, h], len(q))
        v0 = np.repeat(v0, 4) + np.tile([0.0, 0.0, h, h], len(q))
        if not len(q):
            break
    proved = open_ & ~left
    return found, proved, plat
