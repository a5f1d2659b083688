"""Per-point repair of the nozzle directions against collisions (DESIGN.md "Collision").

Takes a :class:`~curvelab.toolpath.Toolpath` whose directions come from Eq. 12, a
:class:`~curvelab.collision.Nozzle`, the local layer normal at every point (the centre of the
search) and, at layer-boundary points, the part's outward surface normal (for the overhang rule
of Eq. 11); gives new directions with which no point meets the part printed before it, except
the points where no admissible direction is free, which are reported as infeasible with their
layer and position (:class:`RepairResult`).

A point whose Eq. 12 direction lies beyond the tilt limit is searched as a colliding one is
(the machine cannot reach it), nearest the admissible direction nearest its own: on the limit,
turned towards the build direction.

For a colliding point the candidates are a cap of directions around the local normal (rings
``step_deg`` apart up to ``cap_deg``); admissible are those within ``tilt_limit_deg`` of the
build direction and, at a layer-boundary point, less than ``overhang_deg`` from the outward
normal (θ_B < 135°, paper §3.1). They are tried nearest the Eq. 12 direction first, in growing
batches for all colliding points at once, against the same :class:`PrintedPart` (the beads do
not depend on the directions); the first free one is taken, then bisected towards its target
while it stays free (``REFINE_STEPS``: the samples are a step apart, and neighbours that take
different samples turn fast against each other). Then the path is smoothed so that the
direction turns by at most ``max_turn_deg_per_mm`` per mm of path, the repaired points held: by
default along the whole path, the Eq. 12 directions included (a forward and a backward clamp of
each direction into the cone its neighbour allows); with ``smooth="repaired"`` only near
repaired points (each point clamped into the cones its nearest held points before and after
allow at its path distance). The points that changed are checked again; those that now collide
or break a rule are searched in turn (nearest the smoothed direction, which their neighbours
ask for), as are runs of repaired points that turn too fast against each other (nearest the
mean direction of their neighbours in the run, which is tried first). This repeats until no
point changes or ``max_iter`` rounds. Points with no free admissible direction (proved
infeasible or unproved) are not held: they collide whichever direction they take, so they
follow the smoothing like the Eq. 12 directions, from their own (turned onto the tilt limit
where beyond it), kept within the tilt limit and, where their own direction keeps the overhang
rule, within it (:func:`~curvelab.repair.directions._smooth_following`); they are not checked
again. Then the held points of moves still over the bound, and those within a few moves of
them, are let go and smoothed from where they stand; each takes its smoothed direction where
that is free and admissible, or the farthest free one towards it (:func:`_relax`), and the
rounds resume (checking what moved), up to :data:`RELAX_ROUNDS` times.

A colliding point whose cap holds no free admissible direction is searched over the whole
admissible set (:func:`_prove`): the sphere of directions in cells, each tested at one
admissible direction; a blocked test direction blocks every direction within a margin of it
(the angle the axis can turn while a bead point stays inside the nozzle, or the nozzle stays
below the platform; a cell whose every tilt sinks the nozzle under the platform is blocked
whole), and a cell inside that margin is proved blocked; other cells are split, down to
``proof_levels`` levels (the points still undecided then get two levels more). "Infeasible"
means proved: every admissible direction meets the part or the platform. A point the proof
search neither frees nor proves blocked (a free window narrower than its finest cells, or none
and margins too thin to show it) is reported as unresolved, not infeasible.

The overhang rule is a quality rule and collision a safety rule: a boundary point whose Eq. 12
direction breaks the rule already (``overhang_fallback``) may take a free direction that breaks
it as well, the one that breaks it least, where none keeps it; the count of violations does not
grow.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from curvelab.collision import Nozzle, PrintedPart, _lowest, checked_points
from curvelab.errors import InputError
from curvelab.repair.directions import (  # noqa: F401 (_clamp, _frame: for the tests)
    CAP_DEG,
    STEP_DEG,
    _admissible,
    _angle,
    _clamp,
    _frame,
    _rank,
    _smooth,
    _smooth_following,
    _smooth_path,
    _unit,
    cap_directions,
    turn_per_mm,
)
from curvelab.repair.proof import _contains, _inside, _margins, _prove, _remember  # noqa: F401

log = logging.getLogger(__name__)

__all__ = [
    "RepairResult",
    "repair_orientation",
    "cap_directions",
    "turn_per_mm",
    "path_frames",
    "geometry_index",
    "CAP_DEG",
    "STEP_DEG",
    "OVERHANG_DEG",
    "TILT_LIMIT_DEG",
    "MAX_TURN_DEG_PER_MM",
]

OVERHANG_DEG = 135.0  # θ_B bound against the outward normal at the layer boundary (paper §3.1)
TILT_LIMIT_DEG = 120.0  # largest angle from the build direction (table-table B travel), deg
MAX_TURN_DEG_PER_MM = 10.0  # largest change of direction per mm of path, deg/mm
PROOF_LEVELS = 10  # cell refinements of the proof search: ~11 deg cells down to ~0.02 deg
REFINE_STEPS = 5  # bisections of a found direction towards its target (5 deg / 32)
CONFLICT_ROUNDS = 8  # searches of a run of repaired points that turn too fast against each other
RELAX_ROUNDS = 6  # rounds that move held points of too-fast moves along their free set
RELAX_WINDOW = 8  # held points this many moves either side of a too-fast move move with it


@dataclass(frozen=True, eq=False)
class RepairResult:
    """Outcome of :func:`repair_orientation`.

    Attributes
    ----------
    toolpath : Toolpath with the new directions (travel lifts follow their anchor points)
    directions : (n,3) float64 unit nozzle vectors
    repaired : (r,) int64 points that collided before and are free now
    infeasible : (m,) int64 points proved to have no free direction in their admissible set
        (within the tilt limit and, unless waived, the overhang rule; see :func:`_prove`)
    unresolved : (u,) int64 points that still collide though not proved infeasible (the
        proof search left cells it could neither free nor prove blocked, the rounds ran
        out, or smoothing pushed them back)
    unproved : (p,) int64 those of ``unresolved`` the proof search left
    infeasible_layer : (m,) int64 their layers
    infeasible_points : (m,3) float64 their positions, mm
    changed : (c,) int64 points whose direction changed
    hits_before, hits_after : int, colliding points before and after
    max_turn_deg_per_mm : float, the largest direction change per mm of path after repair,
        over the printing moves next to a changed point
    moves_over_bound : int, those of these moves that turn faster than the bound
    moves_over_bound_before : int, the same moves with the Eq. 12 directions (the normals
        themselves can turn fast: short moves, kinks of the layer mesh)
    iterations : int, search-and-smooth rounds run
    converged : bool, the last round changed nothing
    overhang_before, overhang_after : int, boundary points over ``overhang_deg``
    timings : dict, seconds: ``check_s`` (first full check), ``repair_s`` (the rest)
    pedestal : (m,) float64 per infeasible point, the platform's part in it: the least depth
        (mm) the nozzle reaches below the platform over the admissible directions that meet
        no printed bead (a pedestal or raft at least that tall frees the point); NaN where
        every admissible direction meets the printed part (infeasible whatever the platform)
    original : Toolpath given (the Eq. 12 directions)
    report_before, report_after : CollisionReport of ``original`` and of ``toolpath``
    overhang_bound : (m,) bool per infeasible point: not platform-bound, but a direction in
        the cap within the tilt limit is free if the overhang rule is set aside (the rule,
        not the part, leaves no room: e.g. an underside facing the platform)
    tilted : (t,) int64 points that did not collide but whose Eq. 12 direction lay beyond the
        tilt limit, and are free within it now
    beyond_tilt_before, beyond_tilt_after : int, checked points beyond the tilt limit with
        the Eq. 12 directions and after the repair
    """

    toolpath: object
    directions: np.ndarray
    repaired: np.ndarray
    infeasible: np.ndarray
    unresolved: np.ndarray
    unproved: np.ndarray
    infeasible_layer: np.ndarray
    infeasible_points: np.ndarray
    changed: np.ndarray
    hits_before: int
    hits_after: int
    max_turn_deg_per_mm: float
    moves_over_bound: int
    moves_over_bound_before: int
    iterations: int
    converged: bool
    overhang_before: int
    overhang_after: int
    timings: dict = field(default_factory=dict)
    pedestal: np.ndarray = field(default_factory=lambda: np.zeros(0))
    overhang_bound: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    tilted: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    beyond_tilt_before: int = 0
    beyond_tilt_after: int = 0
    original: object = field(default=None, repr=False)
    report_before: object = field(default=None, repr=False)
    report_after: object = field(default=None, repr=False)

    def _causes(self):
        """Masks over ``infeasible``: platform-bound, overhang-bound, part-bound."""
        plat = np.isfinite(self.pedestal)
        over = np.asarray(self.overhang_bound, bool) & ~plat
        return plat, over, ~plat & ~over

    def cause(self) -> np.ndarray:
        """Per infeasible point: "platform" (a pedestal need), "overhang" or "part"."""
        plat, over, _ = self._causes()
        return np.where(plat, "platform", np.where(over, "overhang", "part"))

    @property
    def platform_bound(self) -> np.ndarray:
        """Infeasible points only the platform blocks (free of the part on a pedestal)."""
        return self.infeasible[self._causes()[0]]

    @property
    def part_bound(self) -> np.ndarray:
        """Infeasible points the printed part blocks in every direction of the cap within the
        tilt limit, the overhang rule set aside."""
        return self.infeasible[self._causes()[2]]

    def infeasible_summary(self) -> dict:
        """Infeasible points split into pedestal needs and part collisions, by layer."""
        lay = np.asarray(self.infeasible_layer)
        plat, over, part = self._causes()

        def layers(sel):
            k, c = np.unique(lay[sel], return_counts=True)
            return {int(a): int(b) for a, b in zip(k, c, strict=True)}

        return {
            "platform_bound": int(plat.sum()),
            "pedestal_mm": float(self.pedestal[plat].max()) if plat.any() else 0.0,
            "platform_bound_layers": layers(plat),
            "overhang_bound": int(over.sum()),
            "overhang_bound_layers": layers(over),
            "part_bound": int(part.sum()),
            "part_bound_layers": layers(part),
        }

    def summary(self) -> dict:
        return {
            "hits_before": self.hits_before,
            "hits_after": self.hits_after,
            "repaired": len(self.repaired),
            "infeasible": len(self.infeasible),
            "unresolved": len(self.unresolved),
            "unproved": len(self.unproved),
            "changed": len(self.changed),
            "max_turn_deg_per_mm": self.max_turn_deg_per_mm,
            "moves_over_bound": self.moves_over_bound,
            "moves_over_bound_before": self.moves_over_bound_before,
            "iterations": self.iterations,
            "converged": self.converged,
            "overhang_before": self.overhang_before,
            "overhang_after": self.overhang_after,
            "tilted": len(self.tilted),
            "beyond_tilt_before": self.beyond_tilt_before,
            "beyond_tilt_after": self.beyond_tilt_after,
            **self.infeasible_summary(),
            **self.timings,
        }


def _free(part, nozzle, tips, axes, when, lower, tol):
    """Whether the nozzle at each query meets nothing (no bead, and above the platform), and a
    bead point inside it where it meets one (NaN otherwise)."""
    p, wit = part.hits(nozzle, tips, axes, when, lower, tolerance=tol)
    ok = p < 0
    if part.platform:
        ok &= _lowest(nozzle, tips, axes, part.up) - part.floor >= -tol
    return ok, wit


def _search(part, nozzle, tp, pts, centre, target, up, outward, params, tol, lower, waive=None):
    """First free admissible direction per point, nearest ``target`` (``target`` itself, then
    the sampled cap around ``centre``); NaN rows where none.

    Candidates below the platform go first (a closed form); a candidate that holds a bead
    point found inside an earlier candidate of the same point collides without a tree walk;
    the rest are checked in growing batches in rank order.
    """
    cap = cap_directions(params["cap"], params["step"])
    u, v = _frame(centre)
    dirs = (
        cap[None, :, 0, None] * u[:, None, :]
        + cap[None, :, 1, None] * v[:, None, :]
        + cap[None, :, 2, None] * centre[:, None, :]
    )
    # the target itself first, where it lies in the cap
    dirs = np.concatenate([target[:, None, :], dirs], axis=1)
    k, m = dirs.shape[:2]
    ok = _admissible(dirs, up, outward, params["tilt"], params["over"], waive)
    ok[:, 0] &= _angle(target, centre) <= math.radians(params["cap"]) + 1e-12
    tips_all = np.asarray(tp.points, float)[pts]
    if part.platform:
        low = _lowest(nozzle, np.repeat(tips_all, m, 0), dirs.reshape(-1, 3), part.up)
        ok &= (low - part.floor >= -tol).reshape(k, m)
    cost = np.where(ok, _rank(dirs, target, outward, params["over"]), np.inf)
    order = np.argsort(cost, axis=1, kind="stable")
    n_ok = ok.sum(axis=1)
    out = np.full((k, 3), np.nan)
    n_wit = 16
    wit = np.full((k, n_wit, 3), np.nan)
    n_seen = np.zeros(k, np.int64)
    open_ = np.flatnonzero(n_ok > 0)
    start, size = 0, 4
    while len(open_) and start < m:
        cols = order[open_, start : start + size]  # (o, s)
        valid = np.arange(start, min(start + size, m))[None, :] < n_ok[open_, None]
        oi, cj = np.nonzero(valid)
        pi = open_[oi]
        cand = dirs[pi, cols[oi, cj]]
        free = np.zeros(len(oi), bool)
        known = _contains(nozzle, tips_all[pi], cand, wit[pi], lower[pi], tol)
        q = np.flatnonzero(~known)
        if len(q):
            i = pts[pi[q]]
            f, w = _free(part, nozzle, tips_all[pi[q]], cand[q], i, lower[pi[q]], tol)
            free[q] = f
            hit = np.flatnonzero(~f & np.isfinite(w[:, 0]))
            _remember(wit, n_seen, pi[q[hit]], w[hit])
        first = np.full(len(open_), -1)
        # the first free column per point (columns are in rank order)
        fi = np.flatnonzero(free)
        if len(fi):
            best = np.full(len(open_), np.iinfo(np.int64).max)
            np.minimum.at(best, oi[fi], cj[fi])
            first = np.where(best < np.iinfo(np.int64).max, best, -1)
        got = first >= 0
        g = np.flatnonzero(got)
        out[open_[g]] = dirs[open_[g], order[open_[g], start + first[g]]]
        start += size
        size *= 2
        open_ = open_[~got & (n_ok[open_] > start)]
    return out


def _refine(part, nozzle, tp, pts, found, target, up, outward, params, tol, lower, steps):
    """The free directions ``found (k,3)`` moved towards ``target (k,3)`` by bisection along
    the great circle between them: ``steps`` halvings, each kept where it is free and keeps
    the rules (the sampled search gives the nearest free direction only to within a step;
    neighbouring points that take different samples turn fast against each other)."""
    lo = found.copy()
    hi = target.copy()
    gap = _angle(lo, hi)
    ok = (
        (gap > math.radians(0.05))
        & (gap < math.radians(170))
        & _admissible(lo[:, None, :], up, outward, params["tilt"], params["over"])[:, 0]
    )  # where the found one breaks a waived rule, it stays as it is
    idx = np.flatnonzero(ok)
    tips = np.asarray(tp.points, float)[pts]
    for _ in range(steps):
        if not len(idx):
            break
        mid = _unit(lo[idx] + hi[idx])
        adm = _admissible(mid[:, None, :], up, outward[idx], params["tilt"], params["over"])[:, 0]
        free = np.zeros(len(idx), bool)
        a = np.flatnonzero(adm)
        if len(a):
            free[a], _ = _free(part, nozzle, tips[idx[a]], mid[a], pts[idx[a]], lower[idx[a]], tol)
        lo[idx[free]] = mid[free]
        hi[idx[~free]] = mid[~free]
    return lo


def _relax(part, nozzle, tp, D0, D, movable, held, tested, S, rate, up, outward, params, tol,
           lower, bound, window=RELAX_WINDOW):  # fmt: skip
    """Held points of printing moves that turn faster than ``bound`` (deg/mm), and the held
    points within ``window`` moves of them (``movable`` only: the turn spreads along the path),
    moved, in place in ``D``, towards the directions the path smoothing gives them when they
    are let go (:func:`_smooth_path` from their present directions, only the other held points
    held): the whole way where that is free and admissible, else as far along the great circle
    as :func:`_refine` finds it free. Points whose direction breaks the overhang rule (waived)
    keep it. Returns the points moved."""
    n = len(D)
    tr = turn_per_mm(np.asarray(tp.points, float), D)
    over = np.flatnonzero((tr > bound * (1 + 1e-6)) & ~np.asarray(tp.travel[1:], bool))
    # the held points within ``window`` points of such a move share the turn
    ends = np.unique((over[:, None] + np.arange(-window + 1, window + 1)[None, :]).ravel())
    ends = ends[(ends >= 0) & (ends < n)]
    ends = ends[movable[ends] & tested[ends]]
    if not len(ends):
        return ends
    rel = held.copy()
    rel[ends] = False
    start = D0.copy()
    start[ends] = D[ends]  # from where they are: turned no more than their neighbours ask
    cand = _smooth_path(start, D, rel, np.diff(S), rate)[ends]
    cur = D[ends]
    adm_now = _admissible(cur[:, None, :], up, outward[ends], params["tilt"], params["over"])[:, 0]
    keep = adm_now & (_angle(cand, cur) > 1e-9)
    ends, cand, cur = ends[keep], cand[keep], cur[keep]
    if not len(ends):
        return ends
    ok = _admissible(cand[:, None, :], up, outward[ends], params["tilt"], params["over"])[:, 0]
    a = np.flatnonzero(ok)
    free = np.zeros(len(ends), bool)
    if len(a):
        pts = ends[a]
        free[a], _ = _free(part, nozzle, tp.points[pts], cand[a], pts, lower[pts], tol)
    new = np.where(free[:, None], cand, cur)
    rest = np.flatnonzero(~free)
    if len(rest):
        new[rest] = _refine(
            part, nozzle, tp, ends[rest], cur[rest], cand[rest], up, outward[ends[rest]], params,
            tol, lower[ends[rest]], REFINE_STEPS,
        )  # fmt: skip
    moved = _angle(new, cur) > 1e-9
    D[ends[moved]] = new[moved]
    return ends[moved]


def _pedestal_need(part, nozzle, tp, pts, centre, up, outward, params, tol, lower, waive=None):
    """Per point, the least depth (mm) the nozzle reaches below the platform over the sampled
    admissible directions that meet no printed bead; NaN where all of them meet one.

    The depth grows with the tilt from ``up`` (every part's lowest rim sinks as the axis
    leans), so the first part-free direction nearest ``up`` gives the least depth.
    """
    if len(pts) == 0:
        return np.zeros(0)
    off = copy.copy(part)
    off.platform = False
    target = np.broadcast_to(up, (len(pts), 3)).copy()
    found = _search(off, nozzle, tp, pts, centre, target, up, outward, params, tol, lower, waive)
    ok = np.isfinite(found[:, 0])
    depth = np.full(len(pts), np.nan)
    if ok.any():
        tips = np.asarray(tp.points, float)[pts[ok]]
        low = _lowest(nozzle, tips, found[ok], part.up) - part.floor
        depth[ok] = np.maximum(-low, 0.0)
    return depth


def geometry_index(geom, tp) -> np.ndarray:
    """The :class:`~curvelab.toolpath.PathGeometry` point each toolpath point comes from,
    ``(len(tp),)`` int64: itself, or for a travel lift the point it rises from or drops onto
    (:func:`curvelab.toolpath.build_toolpath` inserts two lifts before every travel).

    Raises
    ------
    InputError
        When ``tp`` is not ``geom`` built with or without lifts.
    """
    n, m = len(geom), len(tp)
    if m == n:
        pos = np.arange(n)
        idx = np.arange(n)
    else:
        j = np.flatnonzero(np.asarray(geom.travel[1:], bool)) + 1
        if m != n + 2 * len(j):
            raise InputError(f"tp: {m} points do not come from this geometry of {n} points")
        shift = np.zeros(n, np.int64)
        shift[j] = 2
        pos = np.arange(n) + np.cumsum(shift)
        idx = np.empty(m, np.int64)
        idx[pos] = np.arange(n)
        idx[pos[j] - 2] = j - 1
        idx[pos[j] - 1] = j
    if not np.array_equal(np.asarray(tp.points)[pos], np.asarray(geom.points)):
        raise InputError(f"tp: its points are not those of this geometry ({n} points)")
    return idx


def path_frames(geom, tp, mesh=None, *, base_tol: float = 0.5):
    """Local layer normals and outward surface normals per toolpath point, for the repair.

    Parameters
    ----------
    geom : PathGeometry that ``tp`` was built from
    tp : Toolpath
    mesh : TetMesh the layers were cut from, optional (without it: no outward normals)
    base_tol : float, mm: surface faces on the platform are left out, as in
        :func:`curvelab.toolpath.overhang_check`

    Returns
    -------
    normals : (n,3) unit P_N of each point's geometry point
    outward : (n,3) at points of the outermost contour (``geom.level == 0``, lifts excluded):
        the normal of the nearest model surface face (the platform's left out); NaN elsewhere
    """
    idx = geometry_index(geom, tp)
    normals = np.asarray(geom.normals, float)[idx]
    outward = np.full((len(tp), 3), np.nan)
    if mesh is None:
        return normals, outward
    import igl

    from curvelab.toolpath import surface_without_base

    own = np.zeros(len(tp), bool)
    own[np.flatnonzero(np.asarray(tp.points == np.asarray(geom.points)[idx]).all(axis=1))] = True
    rim = np.flatnonzero(own & (np.asarray(geom.level)[idx] == 0))
    if len(rim):
        Fb, nrm = surface_without_base(mesh, base_tol)
        _, fi, _ = igl.point_mesh_squared_distance(np.asarray(tp.points)[rim], mesh.V, Fb)
        outward[rim] = nrm[fi]
    return normals, outward


def _conflict_runs(fast: np.ndarray, fixed: np.ndarray, D: np.ndarray, window: int = 8):
    """Points of the runs of consecutive fixed points holding a too-fast move ``fast`` (move
    k -> k+1), and per point the mean direction of the run's points within ``window``."""
    if len(fast) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    n = len(fixed)
    run = np.cumsum(np.r_[True, fixed[1:] != fixed[:-1]])  # label of each stretch
    hot = np.unique(run[fast])
    pts = np.flatnonzero(fixed & np.isin(run, hot))
    C = np.vstack([np.zeros((1, 3)), np.cumsum(D[pts], axis=0)])
    r = run[pts]
    first = np.searchsorted(r, r, side="left")
    last = np.searchsorted(r, r, side="right")
    k = np.arange(len(pts))
    lo = np.maximum(first, k - window)
    hi = np.minimum(last, k + window + 1)
    target = _unit(C[hi] - C[lo])
    weak = np.linalg.norm(C[hi] - C[lo], axis=1) < 1e-9 * n
    target[weak] = D[pts[weak]]
    return pts, target


def _validate(name, X, n):
    X = np.asarray(X, float)
    if X.shape != (n, 3):
        raise InputError(f"{name}: expected shape ({n}, 3), got {X.shape}")
    return X


def repair_orientation(
    tp,
    nozzle: Nozzle | None = None,
    *,
    up=(0.0, 0.0, 1.0),
    floor: float | None = None,
    normals: np.ndarray | None = None,
    outward: np.ndarray | None = None,
    part: PrintedPart | None = None,
    tolerance: float = 0.1,
    cap_deg: float = CAP_DEG,
    step_deg: float = STEP_DEG,
    overhang_deg: float = OVERHANG_DEG,
    tilt_limit_deg: float = TILT_LIMIT_DEG,
    max_turn_deg_per_mm: float = MAX_TURN_DEG_PER_MM,
    max_iter: int = 50,
    platform: bool = True,
    smooth: str = "path",
    overhang_fallback: bool = True,
    proof_levels: int = PROOF_LEVELS,
    relax: bool = True,
    follow: bool = True,
) -> RepairResult:
    """Give every colliding point the free admissible direction nearest its Eq. 12 direction,
    bend the path towards it within a turn-rate bound, and repeat (see the module docstring).

    Parameters
    ----------
    tp : Toolpath, directions from Eq. 12 (the targets)
    nozzle : Nozzle (default: ``Nozzle()``, the E3D V6-class hot end)
    up : (3,) build direction (tilt limit, platform)
    floor : float, platform height along ``up``, mm (default: as :class:`PrintedPart`)
    normals : (n,3) unit local layer normals P_N, the centres of the search caps (default: the
        directions of ``tp``)
    outward : (n,3) outward surface normal at layer-boundary points, NaN rows elsewhere
        (default: no overhang rule); see :func:`path_frames`
    part : PrintedPart of ``tp`` (built with ``up``, ``floor`` and ``platform`` otherwise)
    tolerance : float, mm, as :func:`curvelab.collision.check_collisions`
    cap_deg : float, search cap half-angle around the normal, deg
    step_deg : float, spacing of the sampled directions, deg
    overhang_deg : float, θ_B bound at boundary points, deg (paper: 135)
    tilt_limit_deg : float, largest angle from ``up``, deg
    max_turn_deg_per_mm : float, largest change of direction per mm of path, deg/mm
    max_iter : int, search-and-smooth rounds at most
    platform : bool, count the platform as an obstacle
    smooth : "path" (default): the turn-rate bound is enforced along the whole path, the Eq. 12
        directions included (they may turn fast themselves); "repaired": only the points near
        repaired ones are bent, each into the cones its nearest repaired (or infeasible)
        neighbours allow
    overhang_fallback : bool, a boundary point whose Eq. 12 direction already breaks the
        overhang rule (counted among the Eq. 12 violations) may take a free direction that
        breaks it too, the one that breaks it least, where no free direction keeps it (the
        count of violations does not grow)
    proof_levels : int, refinements of the search over the whole admissible set for points
        the cap leaves without a free direction (cells of ~11 deg halved per level;
        :data:`PROOF_LEVELS` ends at ~0.02 deg)
    relax : bool, once the rounds settle, move the repaired points of moves that still turn
        faster than the bound towards the directions the smoothing asks of them, as far as
        they stay free and admissible (:func:`_relax`; up to :data:`RELAX_ROUNDS` times, each
        followed by a round of smoothing and checking)
    follow : bool, points left with no free admissible direction (proved infeasible or
        unproved) follow the smoothing like the Eq. 12 directions, from their own (turned onto
        the tilt limit where beyond it), within the tilt limit and, where their direction keeps
        the overhang rule, keeping it; they collide whichever they take, and a smooth path is
        what the machine needs (``False``: they hold their direction and their neighbours)

    Returns
    -------
    RepairResult
    """
    from curvelab.collision import check_collisions
    from curvelab.toolpath import Toolpath

    nozzle = Nozzle() if nozzle is None else nozzle
    if smooth not in ("path", "repaired"):
        raise InputError(f"smooth: expected path or repaired, got {smooth!r}")
    n = len(tp)
    for name, val, lo, hi in (
        ("cap_deg", cap_deg, 0.0, 180.0),
        ("step_deg", step_deg, 1e-3, 90.0),
        ("overhang_deg", overhang_deg, 0.0, 180.0),
        ("tilt_limit_deg", tilt_limit_deg, 0.0, 180.0),
        ("max_turn_deg_per_mm", max_turn_deg_per_mm, 1e-6, math.inf),
        ("proof_levels", proof_levels, 1, 12),
    ):
        if not (isinstance(val, int | float) and lo <= val <= hi):
            raise InputError(f"{name}: must be in [{lo}, {hi}], got {val!r}")
    if not (isinstance(max_iter, int) and max_iter >= 1):
        raise InputError(f"max_iter: must be an integer >= 1, got {max_iter!r}")
    up = np.asarray(up, float)
    if up.shape != (3,) or not np.linalg.norm(up) > 0:
        raise InputError(f"up: expected a non-zero 3-vector, got {up!r}")
    up = up / np.linalg.norm(up)
    D0 = np.asarray(tp.directions, float)
    N = D0 if normals is None else _unit(_validate("normals", normals, n))
    OUT = np.full((n, 3), np.nan) if outward is None else _validate("outward", outward, n)
    has_out = np.isfinite(OUT).all(axis=1)
    OUT = np.where(has_out[:, None], _unit(np.nan_to_num(OUT)), np.nan)
    if part is None:
        part = PrintedPart(tp, up=up, floor=floor, platform=platform)
    elif part.n_points != n:
        raise InputError(f"part: built from a toolpath of {part.n_points} points, this one has {n}")
    params = {
        "cap": float(cap_deg),
        "step": float(step_deg),
        "tilt": math.radians(tilt_limit_deg),
        "over": math.radians(overhang_deg),
    }
    rate = math.radians(max_turn_deg_per_mm)
    t0 = time.perf_counter()
    before = check_collisions(tp, part, nozzle, tolerance=tolerance)
    t1 = time.perf_counter()
    tested = np.zeros(n, bool)
    tested[checked_points(tp)] = True
    lower_all = np.asarray(tp.thickness, float)
    S = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(tp.points, axis=0), axis=1))]

    # boundary points whose Eq. 12 direction breaks the overhang rule already
    waive = np.zeros(n, bool)
    if overhang_fallback:
        waive[has_out] = _angle(D0[has_out], OUT[has_out]) >= params["over"]

    def inadmissible(idx, D, D_prev=None):
        ok = _admissible(D[idx][:, None, :], up, OUT[idx], params["tilt"], params["over"])[:, 0]
        was = _admissible(D0[idx][:, None, :], up, OUT[idx], params["tilt"], params["over"])[:, 0]
        if D_prev is not None:  # after a relaxation: nor those it made break it again
            was |= _admissible(D_prev[idx][:, None, :], up, OUT[idx], params["tilt"],
                               params["over"])[:, 0]  # fmt: skip
        # only points the repair made break a rule, and any beyond the machine's tilt
        return idx[(~ok & was) | (_angle(D[idx], up) > params["tilt"] + 1e-12)]

    D = D0.copy()
    base = D0.copy()  # where the smoothing starts a point it does not hold
    fixed = np.zeros(n, bool)
    infeasible = np.zeros(n, bool)
    unproved = np.zeros(n, bool)  # no free direction found, none proved absent
    stuck = np.zeros(n, bool)  # infeasible or unproved: they follow the smoothing
    on_platform = np.zeros(n, bool)  # proved infeasible with the platform's help
    # points beyond the machine's tilt limit are searched as the colliding ones: the nearest
    # free admissible direction (the G-code cannot reach them as they are)
    beyond = tested & (_angle(D0, up) > params["tilt"] + 1e-12)
    bad = np.flatnonzero((before.hit | beyond) & tested)
    targets = D0[bad]
    again = np.zeros(0, np.int64)  # repaired points searched again (they had a free direction)
    searched = np.zeros(n, np.int64)  # times each point was searched again for a fast turn
    relax_left = RELAX_ROUNDS if relax else 0
    relaxing = False  # the round before relaxed held points

    def smoother(start, Dh, h, project=None):  # ``start`` where not held (``h``), ``Dh`` there
        if smooth == "path":
            return _smooth_path(start, Dh, h, np.diff(S), rate, project=project)
        return _smooth(start, Dh, h, S, rate)

    it = 0
    converged = False
    for it in range(1, max_iter + 1):  # noqa: B007 (reported)
        if len(bad):
            # a target beyond the tilt limit: the admissible direction nearest it, on the limit
            targets = _clamp(targets, np.broadcast_to(up, targets.shape),
                             np.full(len(targets), params["tilt"]))  # fmt: skip
            found = _search(
                part, nozzle, tp, bad, N[bad], targets, up, OUT[bad], params, tolerance,
                lower_all[bad], waive[bad],
            )  # fmt: skip
            none = np.isnan(found[:, 0])
            keep = none & np.isin(bad, again)  # no better one: the free one it had stays
            fixed[bad[keep]] = True
            # none in the cap: the whole admissible set is searched, or proved blocked
            hard = np.flatnonzero(none & ~keep)
            if len(hard):
                h = bad[hard]
                wide, proof, plat = _prove(
                    part, nozzle, tp, h, targets[hard], up, OUT[h], params, tolerance,
                    lower_all[h], waive[h], proof_levels,
                )  # fmt: skip
                ok = np.isfinite(wide[:, 0])
                found[hard[ok]] = wide[ok]
                none[hard[ok]] = False
                infeasible[h[proof]] = True
                on_platform[h[proof]] = plat[proof]
                unproved[h[~ok & ~proof]] = True
                # no free admissible direction: the point collides whichever it takes, but the
                # machine must still reach it (a tilted torus's G-code was refused at B 164 deg):
                # one beyond the tilt limit is turned onto the limit, towards up
                s = h[~ok]
                D[s] = _clamp(
                    D[s], np.broadcast_to(up, (len(s), 3)), np.full(len(s), params["tilt"])
                )  # fmt: skip
                stuck[s] = True
                if follow:
                    base[s] = D[s]
            got = bad[~none]
            found[~none] = _refine(
                part, nozzle, tp, got, found[~none], targets[~none], up, OUT[got], params,
                tolerance, lower_all[got], REFINE_STEPS,
            )  # fmt: skip
            D[got] = found[~none]
            fixed[got] = True
        # points with no free direction follow the smoothing (follow) or hold their
        # direction and their neighbours like repaired ones
        held = fixed if follow else fixed | stuck
        if follow and stuck.any():
            # within the tilt limit, and keeping the overhang rule where their own does
            f = np.flatnonzero(stuck)
            wv = np.ones(n, bool)
            wv[f] = waive[f] | (_angle(base[f], OUT[f]) >= params["over"])
            D_new = _smooth_following(
                smoother, base, D, held, f, up, OUT, params["tilt"], params["over"], wv
            )  # fmt: skip
        else:
            D_new = smoother(base, D, held)
        moved = np.flatnonzero(_angle(D_new, D) > 1e-9)
        D_prev, D = D, D_new
        # what moved is checked again: points that now collide or break a rule come next
        # (not the followers: they collide whichever way they turn)
        chk = moved[tested[moved] & ~fixed[moved] & ~stuck[moved]]
        new_bad = np.zeros(0, np.int64)
        if len(chk):
            free, _ = _free(part, nozzle, tp.points[chk], D[chk], chk, lower_all[chk], tolerance)
            new_bad = np.union1d(chk[~free], inadmissible(chk, D, D_prev if relaxing else None))
        # repaired neighbours that turn too fast: their run of repaired points is searched
        # again, each nearest the mean direction of its neighbours in the run
        tr = turn_per_mm(tp.points, D)
        fast = np.flatnonzero((tr > max_turn_deg_per_mm * (1 + 1e-6)) & fixed[1:] & fixed[:-1])
        conflict, conflict_target = _conflict_runs(fast, fixed, D)
        # a run searched CONFLICT_ROUNDS times keeps what it has: the fast turn is reported
        fresh = searched[conflict] < CONFLICT_ROUNDS
        conflict, conflict_target = conflict[fresh], conflict_target[fresh]
        searched[conflict] += 1
        if len(new_bad) == 0 and len(conflict) == 0:
            # held points of moves still too fast are moved towards what the smoothing asks
            # of them, as far as they stay free and keep the rules; the path is smoothed and
            # checked again around them in the next round
            relaxed = np.zeros(0, np.int64)
            if relax_left > 0:
                relax_left -= 1
                relaxed = _relax(
                    part, nozzle, tp, base, D, held & ~stuck, held, tested, S,
                    rate, up, OUT, params, tolerance, lower_all, max_turn_deg_per_mm,
                )  # fmt: skip
            if not len(relaxed):
                converged = True
                break
            bad, targets, again = np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0, np.int64)
            relaxing = True
            continue
        relaxing = False
        fixed[conflict] = False
        again = conflict
        bad = np.r_[new_bad, conflict]
        targets = np.vstack([D[new_bad], conflict_target])
    D_final = D
    # travel lifts follow the point they rise from or drop onto
    P = np.array(tp.points, float, copy=True)
    for k in np.flatnonzero(~tested):
        for a in (k - 1, k + 1):
            if 0 <= a < n and tested[a]:
                off = P[k] - tp.points[a]
                L = np.linalg.norm(off)
                if L > 0 and np.linalg.norm(np.cross(off / L, D0[a])) < 1e-6:
                    P[k] = tp.points[a] + L * D_final[a]
                    D_final[k] = D_final[a]
                    break
    new_tp = Toolpath(
        points=P,
        directions=D_final,
        thickness=tp.thickness,
        extrusion=tp.extrusion,
        layer=tp.layer,
        island=tp.island,
        travel=tp.travel,
    )
    after = check_collisions(new_tp, part, nozzle, tolerance=tolerance)
    hit_before = before.hit
    repaired = np.flatnonzero(hit_before & ~after.hit)
    past = tested & (_angle(D_final, up) > params["tilt"] + 1e-12)
    tilted = np.flatnonzero(beyond & ~hit_before & ~after.hit & ~past)
    inf = np.flatnonzero(infeasible & after.hit)
    # what blocks the infeasible points: the platform, the overhang rule or the part
    # (sampled over the whole sphere within the tilt limit, as the proof searched it)
    # (a point whose proof never leant on the platform meets a bead in every admissible
    # direction: no pedestal frees it; one whose rule is waived or absent has the proof's
    # admissible set without the rule as well: nothing is free there)
    diag = {**params, "cap": 180.0}
    pedestal = np.full(len(inf), np.nan)
    lean = np.flatnonzero(on_platform[inf])
    if part.platform and len(lean):
        p_ = inf[lean]
        pedestal[lean] = _pedestal_need(
            part, nozzle, tp, p_, N[p_], up, OUT[p_], diag, tolerance, lower_all[p_], waive[p_],
        )  # fmt: skip
    rest = np.flatnonzero(~np.isfinite(pedestal) & has_out[inf] & ~waive[inf])
    no_rule = {**diag, "over": math.pi + 1e-9}
    free_no_rule = _search(
        part, nozzle, tp, inf[rest], N[inf[rest]], D0[inf[rest]], up, OUT[inf[rest]], no_rule,
        tolerance, lower_all[inf[rest]],
    )  # fmt: skip
    overhang_bound = np.zeros(len(inf), bool)
    overhang_bound[rest] = np.isfinite(free_no_rule[:, 0])
    t2 = time.perf_counter()
    unresolved = np.flatnonzero(after.hit & ~infeasible)
    unproved_pts = np.flatnonzero(after.hit & unproved & ~infeasible)
    changed = np.flatnonzero(_angle(D_final, D0) > 1e-9)
    near = np.zeros(max(n - 1, 0), bool)
    if len(changed):
        ch = np.zeros(n, bool)
        ch[changed] = True
        near = ch[1:] | ch[:-1]
    tr = turn_per_mm(new_tp.points, D_final)
    tr0 = turn_per_mm(np.asarray(tp.points, float), D0)
    sel = near & ~np.asarray(tp.travel[1:], bool)
    max_turn = float(tr[sel].max()) if sel.any() else 0.0
    limit = max_turn_deg_per_mm * (1 + 1e-6)

    def overhang(Dx):
        if not has_out.any():
            return 0
        return int((_angle(Dx[has_out], OUT[has_out]) >= params["over"]).sum())

    return RepairResult(
        toolpath=new_tp,
        directions=D_final,
        repaired=repaired,
        infeasible=inf,
        unresolved=unresolved,
        unproved=unproved_pts,
        infeasible_layer=np.asarray(tp.layer)[inf],
        infeasible_points=np.asarray(tp.points)[inf],
        changed=changed,
        hits_before=before.hits,
        hits_after=after.hits,
        max_turn_deg_per_mm=max_turn,
        moves_over_bound=int((tr[sel] > limit).sum()),
        moves_over_bound_before=int((tr0[sel] > limit).sum()),
        iterations=it,
        converged=converged,
        overhang_before=overhang(D0),
        overhang_after=overhang(D_final),
        timings={"check_s": t1 - t0, "repair_s": t2 - t1},
        pedestal=pedestal,
        overhang_bound=overhang_bound,
        tilted=tilted,
        beyond_tilt_before=int(beyond.sum()),
        beyond_tilt_after=int(past.sum()),
        original=tp,
        report_before=before,
        report_after=after,
    )
