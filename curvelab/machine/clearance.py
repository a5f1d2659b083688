"""The robot side of collision safety: the arm, the held plate and the part against the fixed
hot end, the extruder body and the table, along a planned trajectory (beyond the paper).

Contract: :func:`check_clearance` takes servo samples ``q (k,6)`` rad with the toolpath point
``p (k,3)`` mm and direction ``n (k,3)`` (plate frame W) on the nozzle at each, a
:class:`~curvelab.machine.cell.Cell` and the printed points, and returns a
:class:`ClearanceReport` (hits per moving body, smallest clearance, first hit). Lengths mm.

Geometry (robot base frame B unless said):

- **links**: eight capsules (segment + radius) built on the DH frames of
  :func:`~curvelab.machine.kinematics.fk_frames` and the lateral offsets of the real arm (the
  upper arm and forearm tubes sit ``upper_arm_offset`` and ``forearm_offset`` along the shoulder
  axis from the DH line); radii ``cell.link_radius`` (see ``default_cell.toml``);
- **the nozzle**: one :class:`~curvelab.collision.Nozzle` (:func:`hot_end`): the hot end
  (``cell.hot_end``: "v6" or "cone") with the **extruder body** on top as its last stage, a
  cylinder ``body_radius`` x ``body_height`` (extruder, motor and mount, as one bound), on the
  nozzle axis at ``p_N``; the toolpath's collision check and repair use the same object
  (``Nozzle()`` is the default cell's), so they see the body too. Against the links: one
  capsule per part of its profile (its radius; the capsule reaches one radius past the part's
  ends: conservative);
- **table**: the plane ``z = table_z`` the robot stands on;
- **plate**: a box in W, ``plate_size`` x ``plate_thickness`` under its top face, which is the
  platform of the toolpath (the lowest point less its layer thickness);
- **part**: the toolpath points, the ones printed so far against the extruder body, all of them
  (through their convex hull: the same lowest point) against the table. The part against the
  nozzle is the toolpath's own collision check (:mod:`curvelab.collision`, exact bead tree,
  the body included); only the body, with the clearance, is measured again here.

Pairs: every link against the hot end and the body (capsule distances, exact for capsules)
and, except the base, the table; the plate against the table (its corners); the part against
the body (covering spheres of the cylinder against the printed points) and the table. The
nozzle against the plate is the toolpath's platform test, now with the body in it: the
nozzle's lowest point against the plate's top face (a plane: the plate lies under it, so this
is never looser than the plate's box), at the toolpath's contact tolerance
(:data:`PLATFORM_TOL_MM`), measured exactly at *every* servo sample. The hot end (tip to heat
sink) dipping under it is the toolpath's platform collision, reported (``platform``) and not
counted again; the extruder body under it is a hit of the plate (a crash, never allowed). Why
no clearance there: the tip itself prints on that face, the body is bolted to the same
carriage as the tip (no error between them that the tip does not have), and its dimensions are
already a bound (35 mm against the motor's 30 mm corner); the repair admits what this test
admits. The arm against itself and the plate is not checked.

Sampling: between two servo samples no point of the moving geometry travels further than
``sum_j lever_j |dq_j|`` (``lever_j`` bounds the distance of anything carried by joint j from
its axis). Samples are checked where this bound has accumulated ``sweep_step`` since the last
checked one (and at every step longer than that), and each checked sample must clear its
obstacles by ``clearance`` plus half the bound to its neighbours: then the continuous motion in
between clears by ``clearance`` too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, cKDTree

from curvelab.collision.nozzle import EXTRUDER_BODY, V6_BODY, Nozzle
from curvelab.errors import InputError
from curvelab.machine.cell import Cell
from curvelab.machine.kinematics import dh_table, fk, fk_frames

__all__ = [
    "LINK_NAMES",
    "MOVING_NAMES",
    "ClearanceReport",
    "segment_distance",
    "link_capsules",
    "hot_end",
    "hot_end_capsules",
    "link_clearance",
    "tool_and_table_clearance",
    "sweep_samples",
    "check_clearance",
]

LINK_NAMES = (
    "base",
    "shoulder",
    "upper arm",
    "elbow",
    "forearm",
    "wrist 1",
    "wrist 2",
    "wrist 3",
)
MOVING_NAMES = LINK_NAMES + ("plate", "part")
_CHUNK = 50_000  # samples per forward-kinematics batch (bounds memory)
_BEAD_MM = 1.0  # the part's points are bead centre lines: half a 1 mm bead, half a 1 mm spacing
#: mm the hot end may reach under the plate's top face before it counts: the contact tolerance
#: of the toolpath's own platform test (:func:`curvelab.collision.check_collisions`)
PLATFORM_TOL_MM = 0.1


def segment_distance(a0, a1, b0, b1) -> np.ndarray:
    """Shortest distance between segments ``a0-a1`` and ``b0-b1`` (..., 3) -> (...,), mm.

    The closest pair of points by clamped parameters (Ericson, *Real-Time Collision
    Detection*, 5.1.9); zero-length segments are points. Inputs broadcast.
    """
    a0, a1, b0, b1 = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (a0, a1, b0, b1)))
    d1 = [a1[..., i] - a0[..., i] for i in range(3)]
    d2 = [b1[..., i] - b0[..., i] for i in range(3)]
    r = [a0[..., i] - b0[..., i] for i in range(3)]

    def dot(u, v):
        return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]

    a, e, b = dot(d1, d1), dot(d2, d2), dot(d1, d2)
    c, f = dot(d1, r), dot(d2, r)
    tiny = 1e-12
    sa = np.where(a > tiny, a, 1.0)
    se = np.where(e > tiny, e, 1.0)
    denom = a * e - b * b
    ok = denom > tiny * np.maximum(a * e, tiny)
    s = np.where(ok, (b * f - c * e) / np.where(ok, denom, 1.0), 0.0)
    s = np.clip(np.where(a > tiny, s, 0.0), 0.0, 1.0)
    t = np.where(e > tiny, (b * s + f) / se, 0.0)
    # t outside [0, 1]: clamp it and take the s closest to the clamped end
    s_lo = np.clip(np.where(a > tiny, -c / sa, 0.0), 0.0, 1.0)
    s_hi = np.clip(np.where(a > tiny, (b - c) / sa, 0.0), 0.0, 1.0)
    s = np.where(t < 0, s_lo, np.where(t > 1, s_hi, s))
    t = np.clip(t, 0.0, 1.0)
    w = [r[i] + s * d1[i] - t * d2[i] for i in range(3)]
    return np.sqrt(dot(w, w))


def link_capsules(q, cell: Cell):
    """Capsules of the arm's links at joints ``q (..., 6)`` rad.

    Returns
    -------
    ends : (..., 8, 2, 3) segment end points in the base frame, mm, in :data:`LINK_NAMES`
        order; radii : (8,) mm (``cell.link_radius``).
    """
    F = fk_frames(q, cell.robot)
    o = F[..., :3, 3]  # origins of DH frames 1..6
    z = F[..., :3, 2]  # their z axes (z_i is the axis of joint i + 1)
    d, _, _ = dh_table(cell.robot)
    s, f = cell.upper_arm_offset, cell.forearm_offset
    r = np.asarray(cell.link_radius)
    base0 = np.zeros_like(o[..., 0, :])
    base1 = base0 + np.array([0.0, 0.0, d[0]])
    o1, o2, o3, o4, o5, o6 = (o[..., i, :] for i in range(6))
    z1, z2, z3, z4, z5 = (z[..., i, :] for i in range(5))
    ends = [
        (base0, base1),
        (o1, o1 + s * z1),
        (o1 + s * z1, o2 + s * z1),
        (o2 + s * z2, o2 + f * z2),
        (o2 + f * z2, o3 + f * z3),
        (o3 + f * z3, o4),
        (o4, o5),
        # wrist 3 ends one radius short of the flange face, so that its cap stops at the face
        (o5, o6 - r[7] * F[..., :3, 2][..., 5, :]),
    ]
    del z4, z5
    return np.stack([np.stack(e, axis=-2) for e in ends], axis=-3), r


BODY = EXTRUDER_BODY[0]  # the name of the nozzle's extruder body stage


def hot_end(cell: Cell) -> Nozzle:
    """The cell's nozzle: the hot end (``cell.hot_end`` "v6": E3D V6-class, or "cone": tip,
    cone and hex) with the extruder body (``2 body_radius`` across, ``body_height`` tall, mm)
    as its top stage. The default cell gives ``Nozzle()``."""
    hot = V6_BODY if cell.hot_end == "v6" else ()
    return Nozzle(body=hot + ((BODY, 2 * cell.body_radius, cell.body_height),))


def body_of(nozzle: Nozzle) -> tuple[float, float, float]:
    """``(h0, h1, R)`` mm: heights along the axis and radius of the nozzle's extruder body stage
    (the top one named :data:`BODY`); InputError when it has none."""
    for name, a0, a1, r0, r1 in reversed(nozzle.parts()):
        if name == BODY:
            return a0, a1, max(r0, r1)
    raise InputError(
        f"nozzle: no {BODY!r} stage; the robot check takes its nozzle from the cell "
        "(curvelab.machine.clearance.hot_end)"
    )


def hot_end_capsules(cell: Cell, nozzle: Nozzle | None = None):
    """The fixed nozzle (hot end and extruder body) as capsules on its axis, base frame.

    Returns ``(names, ends (m, 2, 3) mm, radii (m,) mm)``: one per part of the nozzle profile
    (conservative bounds of cylinders; see the module docstring), the body last.
    """
    nozzle = hot_end(cell) if nozzle is None else nozzle
    body_of(nozzle)
    p, u = cell.p_N, cell.u_N
    names, ends, radii = [], [], []
    for name, a0, a1, r0, r1 in nozzle.parts():
        names.append(name if name == BODY else f"hot end {name}")
        ends.append((p + a0 * u, p + a1 * u))
        radii.append(max(r0, r1))
    return tuple(names), np.array(ends, dtype=float), np.array(radii)


def link_clearance(q, cell: Cell, nozzle: Nozzle | None = None, *, near=np.inf) -> dict:
    """Clearance of every link at joints ``q (k, 6)``: ``{name: (k,) mm}`` from the hot end,
    the extruder body and (every link but the base) the table; negative: they overlap. Links
    further than ``near`` from the whole tool get a lower bound instead (faster)."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    nozzle = hot_end(cell) if nozzle is None else nozzle
    names, _, _ = hot_end_capsules(cell, nozzle)
    return {k: g for k, (g, _) in _link_gaps(q, cell, nozzle, names, near).items()}


# --------------------------------------------------------------------------- sampling


def _levers(cell: Cell, part_radius: float) -> np.ndarray:
    """(6,) mm: a bound on the distance from joint j's axis of anything joint j carries (every
    DH length from joint j on, the tube offset, the plate and the part, the widest link)."""
    d, a, _ = dh_table(cell.robot)
    tail = np.cumsum((np.abs(a) + np.abs(d))[::-1])[::-1]
    plate = np.linalg.norm(cell.plate_translation) + np.hypot(*cell.plate_size) / 2
    return tail + cell.upper_arm_offset + plate + part_radius + max(cell.link_radius)


def sweep_samples(move, step_mm: float):
    """Samples to check along a trajectory whose steps move anything by at most ``move (k-1,)``
    mm, and half the motion bound around each.

    Returns ``idx (m,)`` (first and last included; a new one wherever ``step_mm`` has
    accumulated, and both ends of every longer step) and ``half (m,)`` mm: half the largest
    bound of the intervals on either side of each checked sample.
    """
    if not step_mm > 0:
        raise InputError(f"sweep_step: must be > 0 mm, got {step_mm!r}")
    move = np.nan_to_num(np.asarray(move, dtype=float), nan=np.inf, posinf=np.inf)
    k = len(move) + 1
    if k < 2:
        return np.zeros(k, np.int64), np.zeros(k)
    finite = np.where(np.isfinite(move), move, 0.0)
    cum = np.concatenate([[0.0], np.cumsum(finite)])
    marks = np.arange(0.0, cum[-1], step_mm)
    long = np.flatnonzero(~(move <= step_mm))
    idx = np.unique(np.concatenate([[0, k - 1], np.searchsorted(cum, marks), long, long + 1]))
    gaps = np.diff(cum[idx])
    bad = np.concatenate([[0], np.cumsum(~np.isfinite(move))])  # steps out of reach (NaN)
    gaps[bad[idx[1:]] - bad[idx[:-1]] > 0] = np.inf
    half = 0.5 * np.maximum(np.concatenate([[0.0], gaps]), np.concatenate([gaps, [0.0]]))
    return idx, half


def joint_motion(q, levers) -> np.ndarray:
    """(k-1,) mm: how far anything the arm carries can move per step of ``q (k, 6)``, for
    levers ``(6,)`` or per step ``(k-1, 6)``."""
    return np.sum(np.abs(np.diff(np.asarray(q, dtype=float), axis=0)) * levers, axis=-1)


def _carried_points(q, cell: Cell, carried_w) -> np.ndarray:
    """(m, 8 * 2 + c, 3) capsule ends of the links and ``carried_w (c, 3)`` (W frame) in the
    base frame at joints ``q (m, 6)``."""
    ends, _ = link_capsules(q, cell)
    T = fk(q, cell.robot) @ cell.T_FW
    w = np.einsum("kij,cj->kci", T[:, :3, :3], carried_w) + T[:, None, :3, 3]
    return np.concatenate([ends.reshape(len(q), -1, 3), w], axis=1)


def local_levers(q, cell: Cell, carried_w, carried_r, every: int = 10) -> np.ndarray:
    """(k-1, 6) mm: per step of ``q (k, 6)``, a bound on the distance from joint j's origin of
    anything joint j carries (the links after it, the plate, the part).

    Measured by forward kinematics every ``every`` samples; between two of them a distance
    grows by at most the motion there under the global levers (:func:`_levers`), which is
    added. ``carried_w (c, 3)`` are points in the plate frame with radii ``carried_r (c,)``
    (plate corners, the part's centre and radius).
    """
    q = np.asarray(q, dtype=float)
    k = len(q)
    if k < 2:
        return np.zeros((0, 6))
    coarse = np.unique(np.concatenate([np.arange(0, k, every), [k - 1]]))
    r = np.concatenate([np.repeat(np.asarray(cell.link_radius), 2), carried_r])
    first = np.concatenate([np.repeat(np.arange(8), 2), np.full(len(carried_r), 8)])
    lev = np.zeros((len(coarse), 6))
    for s in range(0, len(coarse), _CHUNK):
        qc = q[coarse[s : s + _CHUNK]]
        pts = _carried_points(qc, cell, carried_w)
        F = fk_frames(qc, cell.robot)
        origins = np.concatenate([np.zeros((len(qc), 1, 3)), F[:, :5, :3, 3]], axis=1)
        for j in range(6):
            far = np.linalg.norm(pts - origins[:, j, None, :], axis=-1) + r
            lev[s : s + _CHUNK, j] = np.max(np.where(first > j, far, 0.0), axis=1)
    # growth between coarse samples: the motion there under the global levers
    glob = _levers(cell, float(np.max(carried_r, initial=0.0)))
    move = np.concatenate([[0.0], np.cumsum(joint_motion(q, glob))])
    grow = move[coarse[1:]] - move[coarse[:-1]]  # (c-1,)
    per = np.maximum(lev[:-1], lev[1:]) + grow[:, None]  # per coarse interval
    seg = np.searchsorted(coarse, np.arange(k - 1), side="right") - 1
    return per[np.minimum(seg, len(per) - 1)]


def tool_motion(p, n, reach: float) -> np.ndarray:
    """(k-1,) mm: how far any point of an axially symmetric solid on the nozzle axis, within
    ``reach`` of the tip, moves per step of the tip ``p (k, 3)`` and axis ``n (k, 3)`` (W
    frame): the tip's step plus ``reach`` times the turn of the axis."""
    dp = np.linalg.norm(np.diff(p, axis=0), axis=1)
    turn = np.arccos(np.clip(np.sum(n[1:] * n[:-1], axis=1), -1.0, 1.0))
    return dp + reach * turn


# --------------------------------------------------------------------------- the check


@dataclass(frozen=True)
class ClearanceReport:
    """Collision check of a trajectory against the cell's fixed obstacles.

    Attributes
    ----------
    checked : (int, int), samples checked for the arm and what it carries (base frame) and
        for the plate and part against the tool (plate frame), of ``samples``; the plate
        against the hot end is checked at every sample
    largest_sweep_mm : float, the largest motion bound between two checked samples
    clearance_mm : float, the clearance asked for
    hits : dict, checked samples in collision per moving body (:data:`MOVING_NAMES`)
    min_clearance_mm : dict, per moving body, the smallest clearance less half the motion bound
    first_hit : dict, per body hit: ``{"sample": i, "obstacle": name}``
    platform : dict, ``{"samples", "deepest_mm"}``: samples where the hot end dips more than
        :data:`PLATFORM_TOL_MM` under the plate's top face, and the deepest dip. That is the
        toolpath's own platform collision (:mod:`curvelab.collision` finds it too); not counted
        in ``hits``,
        but a problem of the plan unless allowed (:meth:`problems`).
    """

    samples: int
    checked: tuple
    largest_sweep_mm: float
    clearance_mm: float
    hits: dict
    min_clearance_mm: dict
    first_hit: dict
    platform: dict

    @property
    def ok(self) -> bool:
        return not any(self.hits.values())

    def as_dict(self) -> dict:
        return {
            "samples": self.samples,
            "checked_samples": {"arm": self.checked[0], "tool": self.checked[1]},
            "largest_sweep_mm": self.largest_sweep_mm,
            "clearance_mm": self.clearance_mm,
            "hits": dict(self.hits),
            "min_clearance_mm": dict(self.min_clearance_mm),
            "first_hit": dict(self.first_hit),
            "platform": dict(self.platform),
        }

    def problems(self, times=None, *, allow_platform: bool = False) -> list[str]:
        """One line per body hit, and one for the hot end under the plate unless
        ``allow_platform`` (the toolpath's platform collision let through on purpose, as
        ``--allow-collisions`` does for G-code); empty: clear."""
        out = []
        if self.platform.get("samples") and not allow_platform:
            out.append(
                f"collision: the hot end dips under the plate's top face at "
                f"{self.platform['samples']} samples, {self.platform['deepest_mm']:.2f} mm deep "
                "(the toolpath's platform collision; --allow-collisions plans it anyway)"
            )
        for name, count in self.hits.items():
            if count:
                f = self.first_hit[name]
                at = f"t = {times[f['sample']]:.2f} s" if times is not None else "sample"
                out.append(
                    f"collision: {name} meets the {f['obstacle']} at {count} checked samples "
                    f"(first: {at}, sample {f['sample']})"
                )
        return out


def _plate_corners(cell: Cell, top: float) -> np.ndarray:
    sx, sy = np.asarray(cell.plate_size) / 2
    zs = (top, top - cell.plate_thickness)
    return np.array([[x, y, z] for x in (-sx, sx) for y in (-sy, sy) for z in zs])


def _plate_vs_nozzle(p, n, nozzle: Nozzle, top: float) -> tuple[np.ndarray, np.ndarray]:
    """``(hot end (k,), body (k,))`` mm: heights of the lowest point of the hot end (the parts
    below the extruder body) and of the body over the plate's top face (W frame; exact for
    frustums: the lowest point of each is on the rim of one of its end faces)."""
    c = np.clip(n[:, 2], -1.0, 1.0)
    s = np.sqrt(np.maximum(0.0, 1.0 - c * c))
    hot, body = np.full(len(p), np.inf), np.full(len(p), np.inf)
    for name, a0, a1, r0, r1 in nozzle.parts():
        low = np.minimum(p[:, 2] + a0 * c - r0 * s, p[:, 2] + a1 * c - r1 * s)
        if name == BODY:
            body = np.minimum(body, low)
        else:
            hot = np.minimum(hot, low)
    return hot - top, body - top


def _body_spheres(p, n, cell: Cell, nozzle: Nozzle):
    """Spheres covering the body cylinder (W frame): centres (k, s, 3) and their radius, mm.

    Centres every R/2 along the axis; a sphere of radius sqrt(R^2 + (R/4)^2) covers the slice
    of the cylinder around its centre (the union bulges past the cylinder: conservative)."""
    h0, h1, R = body_of(nozzle)
    m = max(1, int(np.ceil((h1 - h0) / (R / 2))))
    a = h0 + (np.arange(m) + 0.5) * (h1 - h0) / m
    rho = float(np.hypot(R, 0.5 * (h1 - h0) / m))
    return p[:, None, :] + a[None, :, None] * n[:, None, :], rho


def _blocks(n_points: int, layer) -> np.ndarray:
    """Start indices of blocks of whole layers (each at least 1/64 of the points), 0 first."""
    layer = np.asarray(layer)
    starts = np.flatnonzero(np.diff(layer) != 0) + 1 if len(layer) > 1 else np.zeros(0, int)
    out, last = [0], 0
    for s in starts:
        if s - last >= max(1, n_points // 64):
            out.append(int(s))
            last = s
    return np.array(out, dtype=np.int64)


def _cylinder_gap(w, n, h0, h1, R) -> np.ndarray:
    """Distance (m,) mm of points ``w (m, 3)`` (from the tip) from the cylinder on unit axis
    ``n`` between heights h0 and h1 of radius R; negative inside (the depth to its side)."""
    ax = w @ n
    rad = np.sqrt(np.maximum(np.sum(w * w, axis=1) - ax * ax, 0.0))
    below, above = h0 - ax, ax - h1
    off = np.maximum(below, above)  # > 0: beyond an end face
    side = rad - R
    outside_end = np.where(side > 0, np.hypot(np.maximum(off, 0), side), off)
    return np.where(off > 0, outside_end, side)


def _ball(tree, centres, r) -> np.ndarray:
    """Indices of the tree's points within ``r`` of any of ``centres (m, 3)``."""
    lists = tree.query_ball_point(centres, r)
    if not any(len(x) for x in lists):
        return np.zeros(0, np.int64)
    return np.unique(np.concatenate([np.asarray(x, dtype=np.int64) for x in lists]))


def _part_vs_body(
    p, n, upto, part_pts, part_layer, cell: Cell, nozzle: Nozzle, margin
) -> np.ndarray:
    """Clearance (k,) mm of the body cylinder from the part points printed so far (the first
    ``upto[i]`` of ``part_pts``), W frame.

    First a lower bound through covering spheres (k-d tree nearest-point queries: the points
    of the finished blocks of layers in a tree per block start, the current block's printed
    points in a tree of that block); where that bound is within the clearance, the exact
    distance of the printed points near the body from the cylinder.
    """
    k = len(p)
    out = np.full(k, np.inf)
    if not len(part_pts) or not k:
        return out
    centres, rho = _body_spheres(p, n, cell, nozzle)
    h0, h1, R = body_of(nozzle)
    starts = _blocks(len(part_pts), part_layer)
    ends = np.append(starts[1:], len(part_pts))
    blk = np.searchsorted(starts, upto, side="right") - 1
    margin = np.broadcast_to(np.asarray(margin, dtype=float), (k,))
    reach = rho + float(np.max(margin, initial=0.0)) + cell.clearance + _BEAD_MM
    for j in np.unique(blk):
        sel = np.flatnonzero(blk == j)
        c = centres[sel].reshape(-1, 3)
        s0 = starts[j]
        done = cKDTree(part_pts[:s0]) if s0 > 0 else None
        cur = cKDTree(part_pts[s0 : ends[j]])
        lower = np.full(len(sel), np.inf)
        if done is not None:  # blocks finished before this one: all printed
            d, _ = done.query(c, distance_upper_bound=reach)
            lower = d.reshape(len(sel), -1).min(axis=1) - rho
        counts = cur.query_ball_point(c, reach, return_length=True).reshape(len(sel), -1)
        need = cell.clearance + margin[sel] + _BEAD_MM
        for i in np.flatnonzero((lower < need) | (counts.sum(axis=1) > 0)):
            ci = sel[i]
            idx = _ball(cur, centres[ci], reach) + s0
            idx = idx[idx < upto[ci]]  # printed so far in the current block
            keep = lower[i]  # the finished blocks' bound, unless measured exactly below
            if done is not None and lower[i] < need[i]:
                idx = np.concatenate([idx, _ball(done, centres[ci], reach)])
                keep = np.inf
            exact = np.inf
            if len(idx):
                exact = float(_cylinder_gap(part_pts[idx] - p[ci], n[ci], h0, h1, R).min())
            lower[i] = min(keep, exact)
        out[sel] = lower
    return out - _BEAD_MM


def check_clearance(
    q,
    p,
    n,
    plate_from_base,
    cell: Cell,
    *,
    part_points,
    part_layer,
    printed_upto,
    plate_top: float = 0.0,
    nozzle: Nozzle | None = None,
) -> ClearanceReport:
    """Check a servo trajectory against the cell's fixed obstacles (see the module docstring).

    The bodies the arm carries are checked in the base frame at samples picked by the joint
    motion bound; the plate and the part against the hot end and body in the plate frame at
    samples picked by the motion of the nozzle in that frame. Everything keeps
    ``cell.clearance``. The hot end under the plate's top face (the toolpath's platform
    collision) is measured at every servo sample and reported apart (``platform``).

    Parameters
    ----------
    q : (k, 6) joints, rad
    p, n : (k, 3) toolpath point (mm) and unit direction on the nozzle at each sample, plate
        frame W
    plate_from_base : callable, ``idx -> (m, 4, 4)`` the plate pose T_BW at samples ``idx``
    cell : Cell (geometry and ``clearance``, ``sweep_step``)
    part_points : (r, 3) mm, W frame, the part's points in print order (toolpath points)
    part_layer : (r,) int, their layers (blocks of whole layers speed the search up)
    printed_upto : (k,) int, how many of ``part_points`` are printed at each sample
    plate_top : float, mm, the plate's top face in W (the toolpath's platform)
    nozzle : Nozzle, default ``hot_end(cell)``
    """
    nozzle = hot_end(cell) if nozzle is None else nozzle
    q = np.asarray(q, dtype=float)
    p, n = np.asarray(p, dtype=float), np.asarray(n, dtype=float)
    part_points = np.asarray(part_points, dtype=float).reshape(-1, 3)
    lo, hi = part_points.min(axis=0, initial=0.0), part_points.max(axis=0, initial=0.0)
    part_centre = 0.5 * (lo + hi)
    part_radius = 0.5 * float(np.linalg.norm(hi - lo))
    gaps = {name: [] for name in MOVING_NAMES}  # (sample idx, gap, half, need, obstacle)
    # the arm and what it carries, base frame
    carried = np.vstack([_plate_corners(cell, plate_top), [part_centre]])
    carried_r = np.concatenate([np.zeros(8), [part_radius]])
    levers = local_levers(q, cell, carried, carried_r)
    idx, half = sweep_samples(joint_motion(q, levers), cell.sweep_step)
    obs_names, _, _ = hot_end_capsules(cell, nozzle)
    hull = _hull_points(part_points)
    corners = _plate_corners(cell, plate_top)
    for s in range(0, len(idx), _CHUNK):
        ii, hh = idx[s : s + _CHUNK], half[s : s + _CHUNK]
        near = cell.clearance + float(hh.max(initial=0.0)) + 1.0
        for name, (g, w) in _link_gaps(q[ii], cell, nozzle, obs_names, near).items():
            gaps[name].append((ii, g, hh, cell.clearance, w))
        T = plate_from_base(ii)
        gaps["plate"].append((ii, _table_gap(T, corners, cell), hh, cell.clearance, "table"))
        gaps["part"].append((ii, _table_gap(T, hull, cell), hh, cell.clearance, "table"))
    # the plate and the part against the tool, plate frame
    reach = float(np.hypot(nozzle.height, nozzle.max_radius))
    jdx, whalf = sweep_samples(tool_motion(p, n, reach), cell.sweep_step)
    pj, nj = p[jdx], n[jdx]
    # the nozzle against the plate's top face: the toolpath's platform test (body included),
    # at every servo sample, at contact tolerance (the steps move it by tenths of a mm while
    # printing); the hot end under it is the toolpath's platform collision, the body a hit
    plate_hot, plate_body = _plate_vs_nozzle(p, n, nozzle, plate_top)
    platform = {
        "samples": int(np.sum(plate_hot < -PLATFORM_TOL_MM)),
        "deepest_mm": float(-min(0.0, plate_hot.min(initial=0.0))),
    }
    every = np.arange(len(p))
    gaps["plate"].append((every, plate_body, np.zeros(len(p)), -PLATFORM_TOL_MM, BODY))
    upto = np.asarray(printed_upto)[jdx]
    body = _part_vs_body(pj, nj, upto, part_points, part_layer, cell, nozzle, whalf)
    gaps["part"].append((jdx, body, whalf, cell.clearance, "extruder body"))
    largest = max(half.max(initial=0), whalf.max(initial=0))
    return _report(len(q), (len(idx), len(jdx)), largest, gaps, cell, platform)


def _hull_points(points) -> np.ndarray:
    if len(points) < 5:
        return points
    try:
        return points[ConvexHull(points).vertices]
    except Exception:  # flat or degenerate point sets: all points (the same lowest point)
        return points


def tool_and_table_clearance(q, cell: Cell, nozzle: Nozzle | None = None, *, near=np.inf):
    """Clearance of every link at joints ``q (k, 6)`` from the tool (hot end and extruder
    body) and from the table, apart: ``(tool (k, 8), table (k, 8))`` mm in
    :data:`LINK_NAMES` order (the base's table clearance is inf: it stands on it). Links
    further than ``near`` from the whole tool get a lower bound of their tool clearance."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    nozzle = hot_end(cell) if nozzle is None else nozzle
    tool, _, table = _tool_table_gaps(q, cell, nozzle, near)
    return tool, table


def _tool_table_gaps(q, cell, nozzle, near: float):
    """``(tool (m, 8), part (m, 8) index of the nearest tool capsule, table (m, 8))`` mm at
    joints ``q (m, 6)``.

    Each link is first measured against one capsule around the whole tool (tip to the top of
    the body, the widest radius: a lower bound on every part's gap); only links nearer than
    ``near`` to it are measured part by part."""
    ends, r = link_capsules(q, cell)
    _, obs, ro = hot_end_capsules(cell, nozzle)
    a, b = ends[..., 0, :], ends[..., 1, :]
    # one capsule around the whole tool first: far links keep that lower bound
    best = segment_distance(a, b, obs[0, 0], obs[-1, 1]) - r - ro.max()  # (m, 8)
    which = np.full(best.shape, len(obs) - 1)
    ka, la = np.nonzero(best < near)
    if len(ka):
        d = (
            segment_distance(
                a[ka, la][:, None], b[ka, la][:, None], obs[None, :, 0], obs[None, :, 1]
            )
            - r[la][:, None]
            - ro[None, :]
        )
        j = np.argmin(d, axis=1)
        best[ka, la] = d[np.arange(len(j)), j]
        which[ka, la] = j
    low = np.min(ends[..., 2], axis=-1) - r[None, :] - cell.table_z
    low[:, 0] = np.inf  # the base stands on the table
    return best, which, low


def _link_gaps(q, cell, nozzle, obs_names, near: float) -> dict:
    """``{link: (gap (m,) mm, obstacle (m,) names)}`` at joints ``q (m, 6)``: the nearer of
    the tool (:func:`_tool_table_gaps`) and the table."""
    best, which, low = _tool_table_gaps(q, cell, nozzle, near)
    names = np.asarray(obs_names, dtype=object)
    out = {}
    for i, name in enumerate(LINK_NAMES):
        table = low[:, i] < best[:, i]
        out[name] = (
            np.minimum(best[:, i], low[:, i]),
            np.where(table, "table", names[which[:, i]]),
        )
    return out


def _table_gap(T, pts_w, cell) -> np.ndarray:
    """Height over the table of the lowest of ``pts_w`` (W frame) under the plate poses T."""
    if not len(pts_w):
        return np.full(len(T), np.inf)
    z = np.einsum("kj,mj->km", T[:, 2, :3], pts_w) + T[:, 2, 3][:, None]
    return z.min(axis=1) - cell.table_z


def _report(k, checked, largest_half, gaps, cell, platform) -> ClearanceReport:
    hits, mins, first = {}, {}, {}
    for name in MOVING_NAMES:
        count, low, best = 0, None, None
        for idx, g, half, need, what in gaps[name]:
            margin = g - need - half  # < 0: a hit
            count += int(np.sum(margin < 0))
            fin = np.isfinite(margin)
            if fin.any():
                m = float(np.min(g[fin] - half[fin]))
                low = m if low is None else min(low, m)
            if (margin < 0).any():
                i = int(np.argmax(margin < 0))
                cand = (int(idx[i]), what if isinstance(what, str) else str(what[i]))
                best = cand if best is None or cand[0] < best[0] else best
        hits[name], mins[name] = count, low
        if best is not None:
            first[name] = {"sample": best[0], "obstacle": best[1]}
    return ClearanceReport(
        samples=k,
        checked=checked,
        largest_sweep_mm=float(2 * largest_half),
        clearance_mm=cell.clearance,
        hits=hits,
        min_clearance_mm=mins,
        first_hit=first,
        platform=platform,
    )
