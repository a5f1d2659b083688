"""Nozzle gouging and collision against the part printed so far (DESIGN.md "Collision").

Takes a :class:`~curvelab.toolpath.Toolpath` (points and nozzle vectors P_V, part frame, mm), a
:class:`Nozzle` (flat tip, cone, cylindrical holder) and a :class:`PrintedPart` built once from
the toolpath; gives, per toolpath point, whether the nozzle solid placed there (tip on the
point, axis along P_V) meets material printed before it, which part of the nozzle does (the
cone: *gouging*; the holder: *collision*; or the platform plane), and one witness point.

What is printed before point i is what the path has laid down before it: the beads of every
printing move up to i, earlier layers and the same layer alike (the printed shell of g
contours, or the full layer with ``fill``; never material not yet printed). Each bead is its
top centre line (where the tip passed, the side a nozzle meets first), a segment tested
*exactly*: in the nozzle frame its height along the axis is linear and its squared distance
from the axis quadratic in the segment parameter, so "deeper than ``tolerance`` inside the cone
or the holder" is the minimum of a quadratic over an interval. Beads less than ``ignore``
(default: the local layer thickness) above the tip plane do not count: that is the layer being
laid, which the flat tip face irons, and what lies under it.

Candidates come from KD-trees (``scipy.spatial.cKDTree``) over bead midpoints, queried with
balls that bound pieces of the nozzle (all but the one at the tip lie above the tip plane, so
the bulk of the part never becomes a candidate), over prefixes of the print order (Fenwick
blocks), in batches of whole layers. Results do not depend on those search settings.

:func:`auto_orient` searches alpha (beta = 1 - alpha) of Eq. 12 per model for the fewest hits,
preferring the smallest alpha, under the overhang criterion (by default no more violations
than plain normals give).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import chain

import numpy as np
from scipy.spatial import cKDTree

from curvelab.errors import InputError

__all__ = [
    "Nozzle",
    "PrintedPart",
    "CollisionReport",
    "OrientResult",
    "nozzle_contains",
    "sample_triangles",
    "check_collisions",
    "auto_orient",
]

NONE, GOUGE, COLLISION, PLATFORM = 0, 1, 2, 3
KIND_NAMES = {GOUGE: "cone", COLLISION: "holder", PLATFORM: "platform"}


@dataclass(frozen=True, kw_only=True)
class Nozzle:
    """An axially symmetric nozzle: a flat tip, a cone, a cylindrical holder above it.

    In the nozzle frame (tip at the origin, axis ``d`` = P_V pointing away from the part), a
    point at height ``a = (q - tip) . d`` and radius ``r`` from the axis is inside when
    ``0 <= a <= cone_height`` and ``r <= tip_diameter/2 + a tan(cone_half_angle)`` (the cone), or
    ``cone_height < a <= cone_height + holder_height`` and ``r <= holder_diameter/2`` (the
    holder). Lengths in mm, the angle in degrees. Defaults: a sharpened 1 mm nozzle (not from
    the paper).
    """

    tip_diameter: float = 1.5  # flat face around the 1 mm bore, mm
    cone_half_angle: float = 30.0  # deg
    cone_height: float = 10.0  # mm
    holder_diameter: float = 20.0  # heater block / holder, mm
    holder_height: float = 40.0  # mm

    def __post_init__(self):
        for name in ("tip_diameter", "cone_height", "holder_diameter"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InputError(f"{name}: must be a finite length > 0 mm, got {v!r}")
        if not (
            isinstance(self.holder_height, int | float)
            and math.isfinite(self.holder_height)
            and self.holder_height >= 0
        ):
            raise InputError(f"holder_height: must be >= 0 mm, got {self.holder_height!r}")
        if not (0 <= self.cone_half_angle < 89):
            raise InputError(
                f"cone_half_angle: must be in [0, 89) deg, got {self.cone_half_angle!r}"
            )

    @property
    def height(self) -> float:
        return self.cone_height + self.holder_height

    def radius(self, a: np.ndarray) -> np.ndarray:
        """Profile radius at axial height ``a`` (mm); -inf outside ``[0, height]``."""
        a = np.asarray(a, dtype=float)
        r = np.where(
            a <= self.cone_height,
            self.tip_diameter / 2 + a * math.tan(math.radians(self.cone_half_angle)),
            self.holder_diameter / 2,
        )
        return np.where((a >= 0) & (a <= self.height), r, -np.inf)

    def pieces(self) -> list[tuple[float, float, float, float]]:
        """Axial pieces ``(a0, a1, r0, r1)``, each about as long as it is wide."""
        out = []
        a = 0.0
        while a < self.cone_height - 1e-9:
            r0 = float(self.radius(a))
            step = max(r0, 0.5)
            a1 = min(self.cone_height, a + step)
            out.append((a, a1, r0, float(self.radius(a1))))
            a = a1
        R = self.holder_diameter / 2
        a = self.cone_height
        while a < self.height - 1e-9:
            a1 = min(self.height, a + 2 * R)
            out.append((a, a1, R, R))
            a = a1
        return out


def nozzle_contains(
    nozzle: Nozzle, tip: np.ndarray, axis: np.ndarray, Q: np.ndarray, *, tolerance: float = 0.0
) -> np.ndarray:
    """Which points ``Q (k,3)`` lie deeper than ``tolerance`` inside the nozzle at ``tip``.

    Parameters
    ----------
    tip : (3,) or (k,3) tip positions, mm; axis : (3,) or (k,3) unit nozzle axes (P_V)
    Q : (k,3) points, mm

    Returns
    -------
    (k,) bool
    """
    w = np.asarray(Q, float) - tip
    a = np.einsum("ij,ij->i", w, np.broadcast_to(axis, w.shape))
    r2 = np.maximum(np.einsum("ij,ij->i", w, w) - a * a, 0.0)
    rho = nozzle.radius(a) - tolerance
    return (a > tolerance) & (a < nozzle.height - tolerance) & (rho > 0) & (r2 < rho * rho)


_LATTICE: dict[int, np.ndarray] = {}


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


class _PrefixIndex:
    """KD-trees over the first ``m`` rows of a point array, for any ``m``: aligned blocks of
    sizes ``b * 2^k`` (a Fenwick decomposition, built on demand) plus one filtered block."""

    def __init__(self, P: np.ndarray, block: int | None = None):
        self.P = np.ascontiguousarray(P, dtype=float)
        n = len(self.P)
        self.block = max(2048, n // 32) if block is None else int(block)
        self._trees: dict[tuple[int, int], cKDTree] = {}

    def _tree(self, start: int, size: int) -> cKDTree:
        key = (start, size)
        if key not in self._trees:
            self._trees[key] = cKDTree(self.P[start : start + size])
        return self._trees[key]

    def blocks(self, m: int):
        """(start, size, limit) triples covering rows [0, m); limit < size for the partial one."""
        m = min(int(m), len(self.P))
        out = []
        q, rem = divmod(m, self.block)
        start = 0
        for k in reversed(range(q.bit_length())):
            if q >> k & 1:
                size = self.block << k
                out.append((start, size, size))
                start += size
        if rem:
            size = min(self.block, len(self.P) - start)
            out.append((start, size, rem))
        return out

    def query(self, X: np.ndarray, r: np.ndarray, m: int):
        """(i, j) pairs with ``|X[i] - P[j]| <= r[i]`` and ``j < m``."""
        I, J = [], []
        for start, size, limit in self.blocks(m):
            res = self._tree(start, size).query_ball_point(X, r, return_sorted=False)
            cnt = np.fromiter(map(len, res), dtype=np.int64, count=len(res))
            if cnt.sum() == 0:
                continue
            j = np.fromiter(chain.from_iterable(res), dtype=np.int64, count=int(cnt.sum()))
            i = np.repeat(np.arange(len(X)), cnt)
            if limit < size:
                keep = j < limit
                i, j = i[keep], j[keep]
            I.append(i)
            J.append(j + start)
        if not I:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(I), np.concatenate(J)


def _chords(start, end, laid, k: int, deviation: float):
    """Merge runs of ``k`` consecutive pieces into chords where every joint lies within
    ``deviation`` of the chord; groups that do not are halved until they do (or are single)."""
    n = len(start)
    if n == 0 or k <= 1:
        return start, end, laid
    cont = np.r_[False, np.all(np.abs(start[1:] - end[:-1]) < 1e-12, axis=1)]  # joins previous
    run = np.cumsum(~cont) - 1
    pos = np.arange(n) - np.flatnonzero(~cont)[run]
    groups = []  # (first piece, count)
    first = np.flatnonzero(pos % k == 0)
    count = np.diff(np.r_[first, n])
    # a group may not cross a run boundary
    run_end = np.r_[np.flatnonzero(~cont)[1:], n]
    count = np.minimum(count, run_end[run[first]] - first)
    todo = (first, count)
    while len(todo[0]):
        f, c = todo
        a, b = start[f], end[f + c - 1]
        ab = b - a
        L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
        gid = np.repeat(np.arange(len(f)), np.maximum(c - 1, 0))
        joint = f[gid] + (np.arange(len(gid)) - np.repeat(np.cumsum(c - 1) - (c - 1), c - 1)) + 1
        ok = np.ones(len(f), bool)
        if len(gid):
            w = start[joint] - a[gid]
            t = np.einsum("ij,ij->i", w, ab[gid]) / L2[gid]
            d = np.linalg.norm(w - t[:, None] * ab[gid], axis=1)
            bad = np.zeros(len(f), bool)
            np.logical_or.at(bad, gid, (d > deviation) | (t < 0) | (t > 1))
            ok = ~bad
        groups.append((f[ok], c[ok]))
        f, c = f[~ok], c[~ok]
        h = (c + 1) // 2
        nf, nc = np.r_[f, f + h], np.r_[h, c - h]
        todo = (nf[nc > 0], nc[nc > 0])
    f = np.concatenate([g[0] for g in groups])
    c = np.concatenate([g[1] for g in groups])
    order = np.argsort(f, kind="stable")
    f, c = f[order], c[order]
    return start[f], end[f + c - 1], laid[f + c - 1]


class PrintedPart:
    """The beads a toolpath lays down, as segments that know when they were laid.

    Every printing move (one into a point with ``travel == False``) is a bead centre-line
    segment, split into pieces no longer than ``max_piece``; the bead on the move into point m
    is printed once the nozzle reaches m. The segments follow the beads' tops (where the tip
    passed), the side the nozzle meets first, and are tested exactly (no sampling). They do not
    depend on the nozzle vectors, so one part serves every orientation of the same path
    (:func:`auto_orient`).

    Parameters
    ----------
    tp : Toolpath (only ``points``, ``travel`` and ``thickness`` are used)
    max_piece : float, longest segment piece, mm (bounds the KD-tree search radius)
    up : (3,) build direction for the platform test (default +z)
    floor : float, platform height along ``up``, mm (default: the lowest point minus its
        layer thickness)
    platform : bool, test the platform plane
    chords : pieces per chord on the coarser levels (the cone's upper part uses the first, the
        holder the last); a chord replaces its pieces only where they all lie within
        ``deviation`` (mm) of it, and counts as laid when its last piece is
    """

    @staticmethod
    def _level(start, end, laid):
        half = 0.5 * float(np.linalg.norm(end - start, axis=1).max()) if len(laid) else 0.0
        return start, end, laid, _PrefixIndex(0.5 * (start + end)), half

    def __init__(
        self,
        tp,
        *,
        max_piece: float = 1.0,
        up=None,
        floor: float | None = None,
        platform: bool = True,
        chords: tuple = (4, 8),
        deviation: float = 0.05,
    ):
        if not (isinstance(max_piece, int | float) and math.isfinite(max_piece) and max_piece > 0):
            raise InputError(f"max_piece: must be > 0 mm, got {max_piece!r}")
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
        else:
            self.start = self.end = np.zeros((0, 3))
            self.laid = np.zeros(0, np.int64)
        # coarser levels: chords over runs of consecutive pieces, each within `deviation` of
        # the pieces it stands for, for the wide parts of the nozzle
        self.levels = [self._level(self.start, self.end, self.laid)]
        for k in chords:
            self.levels.append(self._level(*_chords(self.start, self.end, self.laid, k, deviation)))
        self.deviation = float(deviation)
        if floor is None:
            h = P @ self.up - np.asarray(tp.thickness, float) if len(P) else np.zeros(1)
            floor = float(h.min())
        self.floor = float(floor)
        self.platform = bool(platform)


@dataclass(frozen=True, eq=False)
class CollisionReport:
    """Per-point collision results.

    Attributes
    ----------
    kind : (n,) int8, 0 none, 1 cone (gouging), 2 holder (collision), 3 platform
    witness : (n,3) float64 a printed point inside the nozzle (NaN where none), mm
    per_layer : dict layer index -> number of points with a hit
    checked : int, toolpath points tested (printing moves and their endpoints)
    complete : bool, False when the check stopped early at ``max_hits``
    """

    kind: np.ndarray
    witness: np.ndarray
    per_layer: dict
    checked: int
    nozzle: Nozzle = field(repr=False, default=None)
    complete: bool = True

    @property
    def hit(self) -> np.ndarray:
        return self.kind > 0

    @property
    def hits(self) -> int:
        return int((self.kind > 0).sum())

    def counts(self) -> dict:
        """Points per hit kind: ``{"cone": .., "holder": .., "platform": ..}``."""
        return {name: int((self.kind == k).sum()) for k, name in KIND_NAMES.items()}

    def summary(self) -> dict:
        worst = sorted(self.per_layer.items(), key=lambda kv: -kv[1])[:5]
        return {
            "hits": self.hits,
            **self.counts(),
            "checked": self.checked,
            "layers_with_hits": len(self.per_layer),
            "worst_layers": dict(worst),
            "complete": self.complete,
        }


def _enclosing(rims, floor):
    """Ball ``(c, R)`` on the axis holding the rims ``[(a, r)]``: the smallest one if it stays
    above height ``floor``, else the one tangent to the tip plane at the tip (radius c)."""
    a = np.array([p[0] for p in rims])
    r = np.array([p[1] for p in rims])
    lo, hi = float(a.min()), float(a.max())
    for _ in range(60):  # ternary search on a convex function of c
        m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        f1 = np.max((m1 - a) ** 2 + r * r)
        f2 = np.max((m2 - a) ** 2 + r * r)
        lo, hi = (lo, m2) if f1 <= f2 else (m1, hi)
    c = 0.5 * (lo + hi)
    R = float(np.sqrt(np.max((c - a) ** 2 + r * r)))
    if c - R >= floor:
        return c, R
    t = float(np.max((a * a + r * r) / (2 * a)))
    return t, t


def _ball_plan(nozzle: Nozzle, tolerance: float, factor: float = 2.0):
    """Balls ``(centre height, radius, part)`` on the axis that hold the nozzle solid above the
    tip plane (``a > tolerance``); ``part`` is GOUGE (cone) or COLLISION (holder), holder first.

    The solid is cut into pieces (geometric lengths up the cone, the holder radius along the
    holder). The flat tip face (up to a third of its diameter) gets its own smallest ball;
    other pieces of the cone whose narrowest radius lies in one band ``[r, factor r)`` share a
    ball, and so do pieces of the holder two radii long: the
    smallest enclosing one if it stays above the tip plane, else one *tangent to the tip plane
    at the tip* (centre c, radius c, c >= (a^2 + r^2) / (2a) on every rim: enough, that bound
    being convex in a for cones and cylinders). Material below the tip plane, the bulk of the
    printed part, so never becomes a candidate.
    """
    t = max(tolerance, 1e-3)
    cuts = [t, min(nozzle.cone_height, max(2 * t, nozzle.tip_diameter / 3))]
    while cuts[-1] < nozzle.cone_height - 1e-9:
        cuts.append(min(nozzle.cone_height, max(cuts[-1] * 1.5, cuts[-1] + 0.5)))
    pieces = [
        (a, b, float(nozzle.radius(a)), float(nozzle.radius(b)))
        for a, b in zip(cuts[:-1], cuts[1:], strict=True)
    ]
    R = nozzle.holder_diameter / 2
    a = nozzle.cone_height
    while a < nozzle.height - 1e-9:
        b = min(nozzle.height, a + R)
        pieces.append((a, b, R, R))
        a = b
    r_tip = nozzle.tip_diameter / 2
    groups: list[list] = []
    for num, p in enumerate(pieces):
        holder = p[0] >= nozzle.cone_height
        if num == 0:  # the flat tip face gets a ball of its own
            key = ("tip",)
        elif holder:  # two holder radii of length per ball
            key = ("holder", int((p[0] - nozzle.cone_height + 1e-9) // (2 * R)))
        else:
            key = (
                "cone",
                int(math.floor(math.log(max(min(p[2], p[3]), r_tip) / r_tip, factor) + 1e-9)),
            )
        if groups and groups[-1][0] == key:
            groups[-1][1].append(p)
        else:
            groups.append([key, [p]])
    out = []
    for key, ps in groups:
        rims = [(p[0], p[2]) for p in ps] + [(p[1], p[3]) for p in ps]
        c, Rb = _enclosing(rims, -np.inf if key[0] == "tip" else 0.0)
        out.append((c, Rb, COLLISION if key[0] == "holder" else GOUGE))
    # holder balls first: a point with a holder hit needs no cone test
    return sorted(out, key=lambda b: -b[2])


def _cluster_bounds(n: int, size: int, starts: np.ndarray):
    """Consecutive groups of at most ``size`` points that do not cross any of ``starts``."""
    bounds = np.append(np.union1d(np.asarray(starts, np.int64), [0]), n)
    out = []
    for s0, s1 in zip(bounds[:-1], bounds[1:], strict=True):
        for a in range(int(s0), int(s1), size):
            out.append((a, min(a + size, int(s1))))
    return np.array(out, dtype=np.int64).reshape(-1, 2)


def _min_quadratic(q2, q1, q0, lo, hi):
    """Minimum of ``q2 t^2 + q1 t + q0`` over ``[lo, hi]`` (rows), and where; +inf if empty."""
    tv = np.where(q2 > 0, -q1 / np.where(q2 > 0, 2 * q2, 1.0), lo)
    cand = np.stack([lo, hi, np.clip(tv, lo, hi)], axis=1)
    val = q2[:, None] * cand**2 + q1[:, None] * cand + q0[:, None]
    k = np.argmin(val, axis=1)
    r = np.arange(len(lo))
    v = val[r, k]
    return np.where(lo <= hi, v, np.inf), cand[r, k]


def _segment_hits(w0, dw, d, floor, nozzle: Nozzle, tol: float, only: int | None = None):
    """Which segments ``tip + w0 + t dw`` (t in [0,1]) reach deeper than ``tol`` into the nozzle
    (axis ``d``) higher than ``floor`` (per row, mm) above the tip plane; kind and t per row.

    In the nozzle frame ``a(t)`` is linear and ``r(t)^2`` quadratic, so each part (cone:
    ``r < r_tip - tol + a tan(theta)``; holder: ``r < R - tol``) is a quadratic inequality on the
    interval where the segment lies within the part's height range: the minimum of a quadratic
    over an interval. ``only``: test just that part (GOUGE or COLLISION).
    """
    n = len(w0)
    a0 = np.einsum("ij,ij->i", w0, d)
    da = np.einsum("ij,ij->i", dw, d)
    A = np.einsum("ij,ij->i", dw, dw)
    B = 2 * np.einsum("ij,ij->i", w0, dw)
    C = np.einsum("ij,ij->i", w0, w0)
    kind = np.zeros(n, np.int8)
    tbest = np.zeros(n)
    k = math.tan(math.radians(nozzle.cone_half_angle))
    lo_cone = np.maximum(tol, floor)
    parts = [
        (GOUGE, lo_cone, nozzle.cone_height, nozzle.tip_diameter / 2 - tol, k),
        (
            COLLISION,
            np.maximum(lo_cone, nozzle.cone_height),
            nozzle.height - tol,
            nozzle.holder_diameter / 2 - tol,
            0.0,
        ),
    ]
    flat = np.abs(da) < 1e-300
    inv = 1.0 / np.where(flat, 1.0, da)
    for code, alo, ahi, b, kk in parts:
        if only is not None and code != only:
            continue
        # slab alo < a(t) < ahi
        ta = np.where(flat, -np.inf, (alo - a0) * inv)
        tb = np.where(flat, np.inf, (ahi - a0) * inv)
        lo = np.maximum(0.0, np.minimum(ta, tb))
        hi = np.minimum(1.0, np.maximum(ta, tb))
        hi = np.where(flat & ~((a0 > alo) & (a0 < ahi)), -1.0, hi)
        # f(t) = r^2 - (b + kk a)^2 with r^2 = |w|^2 - a^2; b + kk a > 0 on the slab
        g0, g1 = b + kk * a0, kk * da
        v, tt = _min_quadratic(
            A - da * da - g1 * g1, B - 2 * a0 * da - 2 * g0 * g1, C - a0 * a0 - g0 * g0, lo, hi
        )
        hit = (v < 0) & (kind == 0)
        kind[hit] = code
        tbest[hit] = tt[hit]
    return kind, tbest


def check_collisions(
    tp,
    part: PrintedPart,
    nozzle: Nozzle = Nozzle(),
    *,
    tolerance: float = 0.1,
    ignore: float | None = None,
    include_travel: bool = False,
    cluster: int = 1,
    batch: int = 1024,
    max_hits: int | None = None,
    stride: int = 1,
    progress=None,
) -> CollisionReport:
    """Test the nozzle at every toolpath point against the beads printed before it.

    Parameters
    ----------
    tp : Toolpath (the one ``part`` was built from, or the same path oriented differently)
    part : PrintedPart
    nozzle : Nozzle
    tolerance : float, mm: a bead must reach deeper than this into the nozzle to count
    ignore : float, optional, mm: beads less than this above the tip plane are the layer being
        laid, which the flat tip face irons, and what lies under it (default: each point's local
        layer thickness); higher ones count wherever they meet the nozzle
    include_travel : bool, also test travel-only points (lifts); off by default
    cluster : int, consecutive points that share one KD-tree query (speed only: the test is
        exact for each point)
    batch : int, points (whole layers) per KD-tree query; the beads laid within a batch after
        a point are candidates that the time filter then drops (speed only)
    max_hits : int, optional: stop once more points than this have hits (the report then has
        ``complete = False`` and counts only the layers checked so far)
    stride : int, test every stride-th point only (a quick estimate; 1 = every point)
    progress : callable wrapping an iterable, optional

    Returns
    -------
    CollisionReport
    """
    n = len(tp)
    if part.n_points != n:
        raise InputError(f"part: built from a toolpath of {part.n_points} points, this one has {n}")
    if not (math.isfinite(tolerance) and tolerance >= 0):
        raise InputError(f"tolerance: must be >= 0 mm, got {tolerance!r}")
    if not (isinstance(stride, int | np.integer) and stride >= 1):
        raise InputError(f"stride: must be an integer >= 1, got {stride!r}")
    kind = np.zeros(n, np.int8)
    witness = np.full((n, 3), np.nan)
    tr = np.asarray(tp.travel, bool)
    printed = ~tr  # end points of printing moves
    if n:
        printed[:-1] |= ~tr[1:]  # and their start points
    test = np.ones(n, bool) if include_travel else printed
    if stride > 1:
        sel = np.flatnonzero(test)
        test[:] = False
        test[sel[::stride]] = True
    idx = np.flatnonzero(test)
    tips = tp.points[idx]
    axes = tp.directions[idx]
    floor = tp.thickness[idx] if ignore is None else np.full(len(idx), float(ignore))
    found = np.zeros(len(idx), np.int8)
    wit = np.full((len(idx), 3), np.nan)
    plan = _ball_plan(nozzle, tolerance)
    lay = tp.layer[idx]
    layer_start = np.flatnonzero(np.r_[True, lay[1:] != lay[:-1]]) if len(idx) else np.zeros(0)
    # batches of whole layers, about `batch` points: "laid before" is one prefix per batch
    batches = []
    b0 = 0
    for s in [int(x) for x in layer_start[1:]] + [len(idx)]:
        if s - b0 >= batch or s == len(idx):
            if s > b0:
                batches.append((b0, s))
            b0 = s
    it = batches if progress is None else progress(batches, desc="collision")
    complete = True
    for s0, s1 in it:
        inner = layer_start[(layer_start > s0) & (layer_start < s1)] - s0
        for c, R, code in plan:
            wide = R >= 3.0 * nozzle.tip_diameter / 2  # wide balls: coarser chords, clusters
            size = max(1, int(cluster) * (1 if not wide else (2 if code == GOUGE else 4)))
            cb = _cluster_bounds(s1 - s0, size, inner) + s0
            gid = np.repeat(np.arange(len(cb)), cb[:, 1] - cb[:, 0])
            cnt = (cb[:, 1] - cb[:, 0]).astype(float)
            C = tips[s0:s1] + c * axes[s0:s1]
            csum = np.zeros((len(cb), 3))
            np.add.at(csum, gid, C)
            cen = csum / cnt[:, None]
            spread = np.zeros(len(cb))
            np.maximum.at(spread, gid, np.linalg.norm(C - cen[gid], axis=1))
            open_ = np.zeros(len(cb), bool)  # clusters with a point not yet hit
            np.logical_or.at(open_, gid, found[s0:s1] == 0)
            live = np.flatnonzero(open_)
            if len(live) == 0:
                break
            lv = 0 if not wide else min(len(part.levels) - 1, 1 if code == GOUGE else 2)
            p_start, p_end, p_laid, p_index, p_half = part.levels[lv]
            m = int(np.searchsorted(p_laid, idx[s1 - 1], side="right"))
            if m == 0:
                continue
            gi, jj = p_index.query(cen[live], (R + spread + p_half)[live], m)
            if len(gi) == 0:
                continue
            gi = live[gi]
            k = cb[gi, 1] - cb[gi, 0]
            ii = np.repeat(cb[gi, 0], k) + (np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k))
            jj = np.repeat(jj, k)
            keep = p_laid[jj] <= idx[ii]
            keep &= found[ii] == 0  # holder balls come first: a hit point is settled
            ii, jj = ii[keep], jj[keep]
            if len(ii) == 0:
                continue
            w0 = p_start[jj] - tips[ii]
            dw = p_end[jj] - p_start[jj]
            kd, tt = _segment_hits(w0, dw, axes[ii], floor[ii], nozzle, tolerance, only=code)
            ok = kd > 0
            if not ok.any():
                continue
            hi, kd = ii[ok], kd[ok]
            hq = p_start[jj[ok]] + tt[ok, None] * dw[ok]
            order = np.lexsort((-kd, hi))  # per point, the holder before the cone
            hi, kd, hq = hi[order], kd[order], hq[order]
            first = np.r_[True, hi[1:] != hi[:-1]]
            hi, kd, hq = hi[first], kd[first], hq[first]
            better = kd > found[hi]
            found[hi[better]] = kd[better]
            wit[hi[better]] = hq[better]
        if max_hits is not None and int((found > 0).sum()) > max_hits:
            complete = False
            break
    if part.platform and len(idx):
        low = _lowest(nozzle, tips, axes, part.up) - part.floor
        plat = (low < -tolerance) & (found == 0)
        found[plat] = PLATFORM
        wit[plat] = tips[plat] - (tips[plat] @ part.up - part.floor)[:, None] * part.up
    kind[idx] = found
    witness[idx] = wit
    per = {}
    if n:
        hk, hc = np.unique(tp.layer[kind > 0], return_counts=True)
        per = {int(a): int(b) for a, b in zip(hk, hc, strict=True)}
    return CollisionReport(
        kind=kind,
        witness=witness,
        per_layer=per,
        checked=int(test.sum()),
        nozzle=nozzle,
        complete=complete,
    )


def _lowest(nozzle: Nozzle, tips, axes, up):
    """Lowest height along ``up`` of the nozzle solid at each tip (exact for cones/cylinders)."""
    c = np.clip(axes @ up, -1.0, 1.0)
    s = np.sqrt(np.maximum(0.0, 1.0 - c * c))
    h0 = tips @ up
    best = np.full(len(tips), np.inf)
    for a0, a1, r0, r1 in nozzle.pieces():
        for a, r in ((a0, r0), (a1, r1)):
            best = np.minimum(best, h0 + a * c - r * s)
    return best


# ----------------------------------------------------------------------------------------------
# Automatic alpha/beta


@dataclass(frozen=True, eq=False)
class OrientResult:
    """Outcome of :func:`auto_orient`.

    Attributes
    ----------
    alpha, beta : float, the chosen Eq. 12 weights (beta = 1 - alpha)
    hits : int, toolpath points with a hit at the chosen weights
    overhang_violations : int, at the chosen weights
    baseline_violations : int, with plain normals (alpha = 0): the overhang bound
    evaluated : tuple of (alpha, hits, violations), in evaluation order; hits are counted on
        every ``search_stride``-th point, inf where counting stopped early, None where the
        overhang bound ruled the value out
    report : CollisionReport at the chosen weights
    """

    alpha: float
    beta: float
    hits: int
    overhang_violations: int
    baseline_violations: int
    evaluated: tuple
    report: CollisionReport


def auto_orient(
    geom,
    nozzle: Nozzle = Nozzle(),
    *,
    layers=None,
    mesh=None,
    params=None,
    part: PrintedPart | None = None,
    coarse: int = 5,
    refine: int = 2,
    max_violations: int | None = None,
    tolerance: float = 0.1,
    search_stride: int = 4,
    progress=None,
) -> OrientResult:
    """Search alpha in [0, 1] (beta = 1 - alpha) for the fewest collision hits, coarse to fine.

    A grid of ``coarse`` values is evaluated, then ``refine`` times a 5-point grid around the
    best value so far (each a quarter as wide). Best: overhang violations at most
    ``max_violations`` (default: those of plain normals, alpha = 0), then fewest hits, then the
    smallest alpha (the nozzle as close to the layer normal as the part allows). Values that
    break the overhang bound are not collision-checked. The search counts hits on every
    ``search_stride``-th point and stops counting a value once it is worse than the best so
    far; the chosen value is then checked at every point.

    Parameters
    ----------
    geom : PathGeometry from :func:`curvelab.toolpath.plan_geometry`
    nozzle : Nozzle
    layers, mesh : the layers ``geom`` was planned on and their TetMesh, for the overhang check
        (:func:`curvelab.toolpath.overhang_check`); without them the check is skipped
    params : ToolpathParams (travel lift, extrusion, mean-normal scope), optional
    part : PrintedPart of this path, optional (built from it otherwise, with ``mesh.up``)

    Returns
    -------
    OrientResult
    """
    from curvelab.toolpath import ToolpathParams, build_toolpath, overhang_check

    params = ToolpathParams() if params is None else params
    if coarse < 2 or refine < 0:
        raise InputError(f"coarse >= 2 and refine >= 0 expected, got {coarse}, {refine}")
    if part is None:
        tp0 = build_toolpath(geom, params, alpha=0.0, beta=1.0)
        up = None if mesh is None else mesh.up
        floor = None if mesh is None else float((mesh.V @ mesh.up).min())
        part = PrintedPart(tp0, up=up, floor=floor)
    cache = {}
    check = layers is not None and mesh is not None

    def violations(alpha):
        if not check:
            return 0
        return overhang_check(
            layers, mesh, alpha=alpha, beta=1 - alpha, mean_normal_scope=params.mean_normal
        ).violations

    base_v = violations(0.0)
    limit = base_v if max_violations is None else int(max_violations)

    def evaluate(alpha):
        alpha = round(float(alpha), 6)
        if alpha not in cache:
            v = violations(alpha) if alpha > 0 else base_v
            if v > limit:
                cache[alpha] = (None, v, None)
            else:
                tp = build_toolpath(geom, params, alpha=alpha, beta=1 - alpha)
                done = [h for h, _, r in cache.values() if h is not None and r.complete]
                bound = min(done) if done else None  # worse than the best: stop counting
                rep = check_collisions(
                    tp, part, nozzle, tolerance=tolerance, max_hits=bound, stride=search_stride
                )
                cache[alpha] = (rep.hits if rep.complete else np.inf, v, rep)
        return cache[alpha]

    def key(alpha):
        h, v, _ = cache[alpha]
        return (h is None, np.inf if h is None else h, alpha)

    grid = np.linspace(0.0, 1.0, coarse)
    step = float(grid[1] - grid[0])
    todo = list(grid)
    for _ in range(refine):
        todo.append(None)  # marker: refine around the best so far
    it = todo if progress is None else progress(todo, desc="auto-orient")
    for a in it:
        if a is not None:
            evaluate(a)
            continue
        best = min(cache, key=key)
        lo, hi = max(0.0, best - step), min(1.0, best + step)
        step = (hi - lo) / 4
        for b in np.linspace(lo, hi, 5):
            evaluate(b)
    best = min(cache, key=key)
    h, v, rep = cache[best]
    if rep is None:  # nothing met the overhang bound: plain normals, checked anyway
        best, v = 0.0, base_v
    tp = build_toolpath(geom, params, alpha=best, beta=1 - best)
    rep = check_collisions(tp, part, nozzle, tolerance=tolerance)  # every point
    h = rep.hits
    ev = tuple((a, cache[a][0], cache[a][1]) for a in cache)
    return OrientResult(
        alpha=float(best),
        beta=float(1 - best),
        hits=int(h),
        overhang_violations=int(v),
        baseline_violations=int(base_v),
        evaluated=ev,
        report=rep,
    )
