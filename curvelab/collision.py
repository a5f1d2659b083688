"""Nozzle gouging and collision against the part printed so far (DESIGN.md "Collision").

Takes a :class:`~curvelab.toolpath.Toolpath` (points and nozzle vectors P_V, part frame, mm), a
:class:`Nozzle` (an axially symmetric hot end: flat tip, cone, hex, heater block, heat break,
heat sink; E3D V6-class by default) and a :class:`PrintedPart` built once from the toolpath;
gives, per toolpath point, whether the nozzle solid placed there (tip on the point, axis along
P_V) meets material printed before it, which part of the nozzle does (tip or cone: *gouging*;
hex, heater block, heat break or heat sink: *collision*; or the platform plane), and one
witness point (:class:`CollisionReport`, with a diagnosis by kind, part, layer and island).

What is printed before point i is what the path has laid down before it: the beads of every
printing move up to i, earlier layers and the same layer alike (the printed shell of g
contours, or the full layer with ``fill``; never material not yet printed). Each bead is its
top centre line (where the tip passed, the side a nozzle meets first), a segment tested
*exactly*: in the nozzle frame its height along the axis is linear and its squared distance
from the axis quadratic in the segment parameter, and every part of the nozzle is a frustum
(radius linear in height), so "deeper than ``tolerance`` inside a part" is the minimum of a
quadratic over an interval. Beads less than ``ignore`` (default: the local layer thickness)
above the tip plane do not count: that is the layer being laid, which the flat tip face irons,
and what lies under it.

Candidates come from a bounding-volume hierarchy over the bead pieces *in print order*: a
complete binary tree whose leaves are runs of consecutive pieces, each node an axis-aligned
box and the time its first piece was laid. It is walked breadth first for many points at once
(numpy, no Python loop per point); a node is dropped when it was laid after the point, lies
wholly below the point's ignore plane, beyond the nozzle's height, or farther from its axis
than the nozzle is wide over the node's height range. The bulk of the part lies below the tip
plane, so most nodes go at once. Results do not depend on the search settings (leaf size,
batch); ``method="brute"`` tests every piece laid before each point, for checking.

:func:`auto_orient` searches alpha (beta = 1 - alpha) of Eq. 12 per model for the fewest hits,
preferring the smallest alpha, under the overhang criterion (by default no more violations
than plain normals give). Per-point repair of the directions is
:func:`curvelab.repair.repair_orientation`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from curvelab.errors import InputError

__all__ = [
    "Nozzle",
    "V6_BODY",
    "PrintedPart",
    "CollisionReport",
    "OrientResult",
    "nozzle_contains",
    "sample_triangles",
    "checked_points",
    "check_collisions",
    "auto_orient",
    "KIND_NAMES",
]

NONE, GOUGE, COLLISION, PLATFORM = 0, 1, 2, 3
KIND_NAMES = {GOUGE: "cone", COLLISION: "holder", PLATFORM: "platform"}
METHODS = ("bvh", "brute")

# E3D V6 above the nozzle's hex, as cylinders about the nozzle axis: (name, diameter mm,
# height mm), bottom to top. Read off E3D's published V6 drawings (heater block 16 x 20 x
# 11.5 mm, heat sink 22.3 mm across its fins and 26 mm tall, about 2.5 mm of heat break
# between them). The block is taken as the cylinder through its corners (half-diagonal of
# 16 x 20 mm about the nozzle: 12.8 mm), so any rotation of the block about the axis is inside.
# The groove mount, the carriage and the part-cooling duct above or around the sink belong to
# the machine and are not modelled.
V6_BODY = (
    ("heater block", 25.6, 11.5),
    ("heat break", 6.0, 2.5),
    ("heat sink", 22.3, 26.0),
)


def _positive(name: str, v, *, zero: bool = False) -> None:
    ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
    if not (ok and (v >= 0 if zero else v > 0)):
        raise InputError(f"{name}: must be a finite length {'>=' if zero else '>'} 0 mm, got {v!r}")


@dataclass(frozen=True, kw_only=True)
class Nozzle:
    """An axially symmetric hot end: a flat tip, a cone, a hex, then cylindrical body stages.

    In the nozzle frame (tip at the origin, axis ``d`` = P_V pointing away from the part), a
    point at height ``a = (q - tip) . d`` and radius ``r`` from the axis is inside when
    ``0 <= a <= height`` and ``r <= radius(a)``: the cone ``tip_diameter/2 + a
    tan(cone_half_angle)`` up to ``cone_height``, then the holder (the nozzle's hex) of
    ``holder_diameter`` for ``holder_height``, then each ``body`` stage ``(name, diameter,
    height)`` in turn. Lengths in mm, the angle in degrees.

    Defaults: an E3D V6 with a 1.0 mm nozzle (the paper's 1 mm line width), approximate
    dimensions read off E3D's V6 drawings: a flat tip face of 1.5 mm around the bore, a 45 deg
    cone 2 mm tall, the 7 mm hex (8.1 mm across corners) 3 mm tall, then :data:`V6_BODY`
    (heater block, heat break, heat sink; 42 mm above the hex). ``body=()`` gives the plain
    cone-and-holder nozzle of earlier versions.

    The lowest half of the cone is reported as the *tip*, the rest as the *cone* (both
    gouging, kind 1); the hex and the body as the *holder* (collision, kind 2).
    """

    tip_diameter: float = 1.5  # flat face around the 1.0 mm bore, mm
    cone_half_angle: float = 45.0  # E3D V6 nozzle cone, deg
    cone_height: float = 2.0  # tip face to the hex, mm
    holder_diameter: float = 8.1  # the 7 mm hex across its corners, mm
    holder_height: float = 3.0  # hex height (below the heater block), mm
    body: tuple = V6_BODY  # (name, diameter mm, height mm) stages above the hex

    def __post_init__(self):
        for name in ("tip_diameter", "cone_height", "holder_diameter"):
            _positive(name, getattr(self, name))
        _positive("holder_height", self.holder_height, zero=True)
        if not (0 <= self.cone_half_angle < 89):
            raise InputError(
                f"cone_half_angle: must be in [0, 89) deg, got {self.cone_half_angle!r}"
            )
        body = tuple(tuple(s) for s in self.body)
        for k, s in enumerate(body):
            if len(s) != 3 or not isinstance(s[0], str):
                raise InputError(f"body: stage {k} must be (name, diameter, height), got {s!r}")
            _positive(f"body[{k}] diameter", s[1])
            _positive(f"body[{k}] height", s[2])
        object.__setattr__(self, "body", body)

    def parts(self) -> list[tuple[str, float, float, float, float]]:
        """Frustum parts ``(name, a0, a1, r0, r1)`` bottom to top (heights ``a``, radii mm)."""
        k = math.tan(math.radians(self.cone_half_angle))
        r_tip = self.tip_diameter / 2
        h = self.cone_height
        out = [
            ("tip", 0.0, h / 2, r_tip, r_tip + k * h / 2),
            ("cone", h / 2, h, r_tip + k * h / 2, r_tip + k * h),
        ]
        a = h
        stages = [("hex", self.holder_diameter, self.holder_height)] + list(self.body)
        for name, dia, height in stages:
            if height > 0:
                out.append((name, a, a + height, dia / 2, dia / 2))
                a += height
        return out

    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(p[0] for p in self.parts())

    @property
    def height(self) -> float:
        return self.parts()[-1][2]

    @property
    def max_radius(self) -> float:
        return max(max(p[3], p[4]) for p in self.parts())

    def _radius_bound(self) -> tuple[np.ndarray, np.ndarray]:
        """Part tops ``(p,)`` and the widest radius up to each ``(p,)``: a bound on the radius
        below any height (for pruning)."""
        parts = self.parts()
        tops = np.array([p[2] for p in parts])
        return tops, np.maximum.accumulate(np.array([max(p[3], p[4]) for p in parts]))

    def part_kinds(self) -> np.ndarray:
        """Kind code per part: GOUGE (1) for the tip and cone, COLLISION (2) above."""
        return np.array([GOUGE if n in ("tip", "cone") else COLLISION for n in self.part_names])

    def radius(self, a: np.ndarray) -> np.ndarray:
        """Profile radius at axial height ``a`` (mm); -inf outside ``[0, height]``."""
        a = np.asarray(a, dtype=float)
        parts = self.parts()
        tops = np.array([p[2] for p in parts])
        j = np.minimum(np.searchsorted(tops, a, side="left"), len(parts) - 1)
        a0, a1, r0, r1 = (np.array([p[i] for p in parts])[j] for i in (1, 2, 3, 4))
        r = r0 + (r1 - r0) * (a - a0) / np.where(a1 > a0, a1 - a0, 1.0)
        return np.where((a >= 0) & (a <= self.height), r, -np.inf)


def nozzle_contains(
    nozzle: Nozzle, tip: np.ndarray, axis: np.ndarray, Q: np.ndarray, *, tolerance: float = 0.0
) -> np.ndarray:
    """Which points ``Q (k,3)`` lie deeper than ``tolerance`` inside the nozzle at ``tip``.

    Parameters
    ----------
    tip : (3,) or (k,3) tip positions, mm
    axis : (3,) or (k,3) unit nozzle axes (P_V)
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


def _morton(X: np.ndarray, bits: int = 16) -> np.ndarray:
    """Z-order keys ``(k,)`` uint64 of points ``X (k,3)`` on a ``2^bits`` grid over their box."""
    lo = X.min(axis=0)
    span = max(float((X.max(axis=0) - lo).max()), 1e-12)
    q = np.minimum(((X - lo) / span * (2**bits - 1)).astype(np.uint64), 2**bits - 1)
    key = np.zeros(len(X), np.uint64)
    for b in range(bits):
        for j in range(3):
            key |= ((q[:, j] >> np.uint64(b)) & np.uint64(1)) << np.uint64(3 * b + j)
    return key


_MARGIN = 1e-3  # mm, slack of the float32 pruning tests (coordinates up to ~1000 mm)
_TIME_LEVELS = 8  # tree levels from the root where nodes laid later are dropped
_CHUNK = 2048  # queries per tree walk in PrintedPart.hits (bounds the memory)


class PrintedPart:
    """The beads a toolpath lays down, as segments that know when they were laid, indexed.

    Every printing move (one into a point with ``travel == False``) is a bead centre-line
    segment, split into pieces no longer than ``max_piece``; the bead on the move into point m
    is printed once the nozzle reaches m. The segments follow the beads' tops (where the tip
    passed), the side the nozzle meets first, and are tested exactly (no sampling). They do not
    depend on the nozzle vectors, so one part serves every orientation of the same path
    (:func:`auto_orient`, :func:`curvelab.repair.repair_orientation`).

    The pieces are kept in print order and indexed by a complete binary tree of axis-aligned
    boxes over runs of ``leaf`` consecutive pieces (see the module docstring).

    Parameters
    ----------
    tp : Toolpath (only ``points``, ``travel`` and ``thickness`` are used)
    max_piece : float, longest segment piece, mm
    up : (3,) build direction for the platform test (default +z)
    floor : float, platform height along ``up``, mm (default: the lowest point minus its
        layer thickness)
    platform : bool, test the platform plane
    leaf : int, pieces per leaf box (speed only)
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
            self._layer_of_piece = np.asarray(tp.layer)[self.laid]
            self._dir_of_piece = np.asarray(tp.directions, float)[self.laid]
        else:
            self.start = self.end = np.zeros((0, 3))
            self.laid = np.zeros(0, np.int64)
        self.leaf = int(leaf)
        self._build_tree()
        if floor is None:
            h = P @ self.up - np.asarray(tp.thickness, float) if len(P) else np.zeros(1)
            floor = float(h.min())
        self.floor = float(floor)
        self.platform = bool(platform)

    def _build_tree(self) -> None:
        """Boxes per tree level (root first), ``2^k`` nodes at level k.

        Pieces are ordered layer by layer in print order (runs of one layer index) and, within
        a layer, along a Morton (Z-order) curve of their midpoints, so that a node is a compact
        patch of one layer (tight boxes) and its first-laid time still bounds when it matters.
        """
        s = len(self.laid)
        if s:
            lay = np.asarray(self._layer_of_piece)
            run = np.cumsum(np.r_[0, lay[1:] != lay[:-1]])
            order = np.lexsort((_morton(0.5 * (self.start + self.end)), run))
            self.start, self.end, self.laid = self.start[order], self.end[order], self.laid[order]
            dirs = self._dir_of_piece[order]
        else:
            dirs = np.zeros((0, 3))
        n_leaves = max(1, -(-s // self.leaf))
        depth = max(0, (n_leaves - 1).bit_length())
        width = 1 << depth
        pad = width * self.leaf - s
        lo = np.minimum(self.start, self.end)
        hi = np.maximum(self.start, self.end)
        lo = np.vstack([lo, np.full((pad, 3), np.inf)]).reshape(width, self.leaf, 3).min(axis=1)
        hi = np.vstack([hi, np.full((pad, 3), -np.inf)]).reshape(width, self.leaf, 3).max(axis=1)
        big = np.iinfo(np.int64).max
        laid_pad = np.r_[self.laid, np.full(pad, big)].reshape(width, self.leaf)
        first = laid_pad.min(axis=1)
        argfirst = np.arange(width) * self.leaf + laid_pad.argmin(axis=1)
        levels = [(lo, hi, first, argfirst)]
        while len(levels[-1][0]) > 1:
            lo, hi, first, argfirst = levels[-1]
            left = first[0::2] <= first[1::2]
            levels.append(
                (
                    np.minimum(lo[0::2], lo[1::2]),
                    np.maximum(hi[0::2], hi[1::2]),
                    np.minimum(first[0::2], first[1::2]),
                    np.where(left, argfirst[0::2], argfirst[1::2]),
                )
            )

        # slabs: each node's pieces lie within t of its centre along a unit n (the mean of the
        # directions they were laid with): thin for a patch of one layer, however tilted
        def padded(X):
            fill = X[-1:] if len(X) else np.zeros((1, 3))
            return np.vstack([X, np.repeat(fill, pad, 0)])

        S0, S1, Nd = padded(self.start), padded(self.end), padded(dirs)
        # per level, float32 columns: box centre (3), half extent (3), bounding radius, slab
        # normal (3) and half thickness, and the first time laid; empty padding nodes (first
        # laid = max) are never kept
        f4 = np.float32
        self._levels32 = []
        for lev, (lo, hi, first, argfirst) in enumerate(levels[::-1]):
            empty = first == big
            lo = np.where(empty[:, None], 0.0, lo)
            hi = np.where(empty[:, None], 0.0, hi)
            c, e = 0.5 * (lo + hi), 0.5 * (hi - lo)
            B = len(S0) >> lev
            nrm = Nd.reshape(1 << lev, B, 3).sum(axis=1)
            ln = np.linalg.norm(nrm, axis=1)
            nrm = np.where((ln > 1e-9)[:, None], nrm / np.where(ln > 1e-9, ln, 1)[:, None], 0.0)
            ps = np.einsum("kbj,kj->kb", S0.reshape(1 << lev, B, 3), nrm)
            pe = np.einsum("kbj,kj->kb", S1.reshape(1 << lev, B, 3), nrm)
            cn = np.einsum("kj,kj->k", c, nrm)
            t = np.maximum(
                np.abs(np.minimum(ps.min(axis=1), pe.min(axis=1)) - cn),
                np.abs(np.maximum(ps.max(axis=1), pe.max(axis=1)) - cn),
            )
            # no mean direction (n = 0): the slab term is the bounding ball, valid as it is
            t = np.where((ln > 1e-9) & ~empty, t, 0.0)
            cols = [c[:, j].astype(f4) for j in range(3)] + [e[:, j].astype(f4) for j in range(3)]
            slab = [nrm[:, j].astype(f4) for j in range(3)] + [t.astype(f4)]
            rad = np.sqrt((e * e).sum(axis=1)).astype(f4)
            self._levels32.append((*cols, rad, *slab, first, argfirst))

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

    def _candidates(self, nozzle: Nozzle, tips, axes, when, lower, tolerance: float = 0.1):
        """(query, piece) pairs that survive the tree walk, and what the walk proved.

        Each query walks the tree breadth first; a node goes when its first piece was laid
        after the query's time, its box lies wholly below the query's ignore plane or above
        the nozzle, or its bounding ball lies farther from the axis than the widest part of
        the nozzle below the box's top. A node laid in time whose box lies wholly inside a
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
        T = [np.ascontiguousarray(tips[:, j], f4) for j in range(3)]
        D = [np.ascontiguousarray(axes[:, j], f4) for j in range(3)]
        A = [np.abs(d) for d in D]
        lo_q = (np.asarray(lower, float) - _MARGIN).astype(f4)
        top = f4(nozzle.height + _MARGIN)
        tops, cummax = nozzle._radius_bound()
        tops = tops.astype(f4)
        cummax = (cummax + _MARGIN).astype(f4)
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
        last = len(self._levels32) - 1
        for depth, level in enumerate(self._levels32):
            cx, cy, cz, ex, ey, ez, rad, nx, ny, nz, tn, first, argfirst = level
            # (the time test prunes near the root; below, the pieces' own times decide)
            if depth <= _TIME_LEVELS:
                r = np.flatnonzero(first[node] <= when[q])
                q, node = q[r], node[r]
            wx, wy, wz = cx[node] - T[0][q], cy[node] - T[1][q], cz[node] - T[2][q]
            ac = wx * D[0][q] + wy * D[1][q] + wz * D[2][q]
            ext = ex[node] * A[0][q] + ey[node] * A[1][q] + ez[node] * A[2][q]
            nd = np.abs(nx[node] * D[0][q] + ny[node] * D[1][q] + nz[node] * D[2][q])
            slab = tn[node] * nd + rad[node] * np.sqrt(np.maximum(1 - nd * nd, 0))
            ext = np.minimum(ext, slab)
            ahi = ac + ext
            r = np.flatnonzero((ahi > lo_q[q]) & (ac - ext < top))
            q, node, ac, ahi, ext = q[r], node[r], ac[r], ahi[r], ext[r]
            rc2 = wx[r] * wx[r] + wy[r] * wy[r] + wz[r] * wz[r] - ac * ac
            j = np.minimum(np.searchsorted(tops, ahi, side="left"), len(tops) - 1)
            bound = cummax[j] + rad[node]
            r = np.flatnonzero(rc2 < bound * bound)
            q, node, ac, ext, rc2 = q[r], node[r], ac[r], ext[r], rc2[r]
            # proofs: boxes laid in time wholly inside a part above the query's plane
            alo = (ac - ext).astype(float) - _MARGIN
            ahi64 = (ac + ext).astype(float) + _MARGIN
            rout = np.sqrt(np.maximum(rc2, 0)).astype(float) + rad[node] + _MARGIN
            timely = first[node] <= when[q]
            best = np.full(len(q), -1, np.int64)
            for jp in range(len(parts)):
                inside = (
                    timely
                    & (alo > np.maximum(P0[jp], raised[q]))
                    & (ahi64 < min(P1[jp], H - tolerance))
                    & (rout < Pr[jp])
                )
                best[inside] = jp
            got = np.flatnonzero(best > cert[q])
            if len(got):
                gq, gb, gn = q[got], best[got], node[got]
                o = np.lexsort((-gb, gq))
                gq, gb, gn = gq[o], gb[o], gn[o]
                u = np.r_[True, gq[1:] != gq[:-1]]
                gq, gb, gn = gq[u], gb[u], gn[u]
                up = gb > cert[gq]
                gq, gb, gn = gq[up], gb[up], gn[up]
                cert[gq] = gb
                cert_piece[gq] = argfirst[gn]
                nxt = np.where(gb + 1 < len(parts), P0[np.minimum(gb + 1, len(parts) - 1)], np.inf)
                raised[gq] = np.maximum(raised[gq], nxt)
                lo_q[gq] = np.where(np.isfinite(nxt), nxt - _MARGIN, np.inf).astype(f4)
                r = np.flatnonzero((ac + ext) > lo_q[q])
                q, node = q[r], node[r]
            if depth < last:
                q = np.repeat(q, 2)
                node = np.repeat(2 * node, 2)
                node[1::2] += 1
        wit = np.full((k, 3), np.nan)
        proved = cert >= 0
        wit[proved] = self.start[cert_piece[proved]]
        L = self.leaf
        sj = (node[:, None] * L + np.arange(L)[None, :]).ravel()
        qi = np.repeat(q, L)
        ok = sj < len(self.laid)
        qi, sj = qi[ok], sj[ok]
        ok = self.laid[sj] <= when[qi]
        qi, sj = qi[ok], sj[ok]
        # pieces wholly below the ignore plane or above the nozzle
        d = axes[qi]
        a0 = np.einsum("ij,ij->i", self.start[sj] - tips[qi], d)
        a1 = np.einsum("ij,ij->i", self.end[sj] - tips[qi], d)
        ok = (np.maximum(a0, a1) > raised[qi]) & (np.minimum(a0, a1) < nozzle.height)
        return qi[ok], sj[ok], cert, wit, raised


@dataclass(frozen=True, eq=False)
class CollisionReport:
    """Per-point collision results.

    Attributes
    ----------
    kind : (n,) int8, 0 none, 1 cone or tip (gouging), 2 holder (collision), 3 platform
    witness : (n,3) float64 a printed point inside the nozzle (NaN where none), mm
    per_layer : dict layer index -> number of points with a hit
    checked : int, toolpath points tested (printing moves and their endpoints)
    complete : bool, False when the check stopped early at ``max_hits``
    part : (n,) int8 index into ``nozzle.part_names`` of the highest part hit (-1: none or
        the platform)
    per_island : dict (layer, island) -> number of points with a hit
    """

    kind: np.ndarray
    witness: np.ndarray
    per_layer: dict
    checked: int
    nozzle: Nozzle = field(repr=False, default=None)
    complete: bool = True
    part: np.ndarray | None = field(repr=False, default=None)
    per_island: dict = field(default_factory=dict)

    @property
    def hit(self) -> np.ndarray:
        return self.kind > 0

    @property
    def hits(self) -> int:
        return int((self.kind > 0).sum())

    def counts(self) -> dict:
        """Points per hit kind: ``{"cone": .., "holder": .., "platform": ..}`` (cone: gouging,
        the tip included)."""
        return {name: int((self.kind == k).sum()) for k, name in KIND_NAMES.items()}

    def by_part(self) -> dict:
        """Points per nozzle part hit (the highest one per point), then ``platform``."""
        names = self.nozzle.part_names if self.nozzle is not None else ()
        out = {}
        if self.part is not None:
            for j, name in enumerate(names):
                out[name] = int((self.part == j).sum())
        out["platform"] = int((self.kind == PLATFORM).sum())
        return out

    def by_kind(self) -> dict:
        """Points per kind with the tip apart: ``{"tip", "cone", "holder", "platform"}``."""
        tip = self.by_part().get("tip", 0)
        c = self.counts()
        return {
            "tip": tip,
            "cone": c["cone"] - tip,
            "holder": c["holder"],
            "platform": c["platform"],
        }

    def summary(self) -> dict:
        """Counts for the toolpath report: hits by kind and by nozzle part, the checked points,
        the layers and islands with hits and the five worst of each (JSON-ready)."""
        worst = sorted(self.per_layer.items(), key=lambda kv: -kv[1])[:5]
        worst_i = sorted(self.per_island.items(), key=lambda kv: -kv[1])[:5]
        return {
            "hits": self.hits,
            **self.counts(),
            "by_kind": self.by_kind(),
            "by_part": self.by_part(),
            "checked": self.checked,
            "layers_with_hits": len(self.per_layer),
            "worst_layers": dict(worst),
            "islands_with_hits": len(self.per_island),
            "worst_islands": {f"layer {a} island {b}": c for (a, b), c in worst_i},
            "complete": self.complete,
        }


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


def checked_points(tp, *, include_travel: bool = False) -> np.ndarray:
    """Indices of the points :func:`check_collisions` tests: the ends of printing moves (every
    point with ``include_travel``), ``(k,)`` int64 ascending."""
    n = len(tp)
    tr = np.asarray(tp.travel, bool)
    test = ~tr
    if n:
        test[:-1] |= ~tr[1:]
    if include_travel:
        test[:] = True
    return np.flatnonzero(test)


def check_collisions(
    tp,
    part: PrintedPart,
    nozzle: Nozzle = Nozzle(),
    *,
    tolerance: float = 0.1,
    ignore: float | None = None,
    include_travel: bool = False,
    batch: int = 1024,
    max_hits: int | None = None,
    stride: int = 1,
    points: np.ndarray | None = None,
    method: str = "bvh",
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
    batch : int, points per tree walk (speed and memory only)
    max_hits : int, optional: stop once more points than this have hits (the report then has
        ``complete = False`` and counts only the points checked so far)
    stride : int, test every stride-th point only (a quick estimate; 1 = every point)
    points : (k,) int, optional: test these point indices instead (``stride`` then applies
        to them)
    method : "bvh" (default) or "brute" (every bead laid before each point; slow, for checking)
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
    if not (isinstance(batch, int | np.integer) and batch >= 1):
        raise InputError(f"batch: must be an integer >= 1, got {batch!r}")
    if method not in METHODS:
        raise InputError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    if points is None:
        idx = checked_points(tp, include_travel=include_travel)
    else:
        idx = np.unique(np.asarray(points, np.int64))
        if len(idx) and (idx[0] < 0 or idx[-1] >= n):
            bad = int(((idx < 0) | (idx >= n)).sum())
            raise InputError(f"points: {bad} indices outside [0, {n})")
    idx = idx[::stride]
    tips = np.asarray(tp.points, float)[idx]
    axes = np.asarray(tp.directions, float)[idx]
    lower = tp.thickness[idx] if ignore is None else np.full(len(idx), float(ignore))
    found = np.full(len(idx), -1, np.int64)
    wit = np.full((len(idx), 3), np.nan)
    chunks = list(range(0, len(idx), int(batch)))
    it = chunks if progress is None else progress(chunks, desc="collision")
    complete = True
    done = len(idx)
    for s0 in it:
        s = slice(s0, s0 + int(batch))
        found[s], wit[s] = part.hits(
            nozzle, tips[s], axes[s], idx[s], lower[s], tolerance=tolerance, method=method
        )
        if max_hits is not None and int((found[: s0 + int(batch)] >= 0).sum()) > max_hits:
            complete = False
            done = min(len(idx), s0 + int(batch))
            break
    kinds = nozzle.part_kinds()
    code = np.where(found >= 0, kinds[np.maximum(found, 0)], NONE).astype(np.int8)
    code[done:] = NONE
    found[done:] = -1
    if part.platform and done:
        low = _lowest(nozzle, tips[:done], axes[:done], part.up) - part.floor
        plat = np.flatnonzero((low < -tolerance) & (code[:done] == NONE))
        code[plat] = PLATFORM
        wit[plat] = tips[plat] - (tips[plat] @ part.up - part.floor)[:, None] * part.up
    kind = np.zeros(n, np.int8)
    witness = np.full((n, 3), np.nan)
    part_hit = np.full(n, -1, np.int8)
    kind[idx] = code
    witness[idx] = np.where((code > 0)[:, None], wit, np.nan)
    part_hit[idx] = found
    per, per_isl = {}, {}
    if n and kind.any():
        hk, hc = np.unique(tp.layer[kind > 0], return_counts=True)
        per = {int(a): int(b) for a, b in zip(hk, hc, strict=True)}
        li = np.stack([tp.layer[kind > 0], tp.island[kind > 0]], axis=1)
        pk, pc = np.unique(li, axis=0, return_counts=True)
        per_isl = {(int(a), int(b)): int(c) for (a, b), c in zip(pk, pc, strict=True)}
    return CollisionReport(
        kind=kind,
        witness=witness,
        per_layer=per,
        checked=int(min(done, len(idx))),
        nozzle=nozzle,
        complete=complete,
        part=part_hit,
        per_island=per_isl,
    )


def _lowest(nozzle: Nozzle, tips, axes, up):
    """Lowest height along ``up`` of the nozzle solid at each tip (exact for frustums)."""
    c = np.clip(axes @ up, -1.0, 1.0)
    s = np.sqrt(np.maximum(0.0, 1.0 - c * c))
    h0 = tips @ up
    best = np.full(len(tips), np.inf)
    for _, a0, a1, r0, r1 in nozzle.parts():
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

    @property
    def excluded(self) -> tuple:
        """``(alpha, violations)`` of the values the overhang bound ruled out, by alpha."""
        return tuple(sorted((a, v) for a, h, v in self.evaluated if h is None))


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
