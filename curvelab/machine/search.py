"""The psi / branch search of a robot plan (paper §4.1, beyond it): which rotation psi about
the nozzle axis and which inverse-kinematics branch at every waypoint.

Contract: :func:`psi_and_branches` takes the toolpath in the plate frame (points ``(n,3)`` mm,
unit directions ``(n,3)``) and a :class:`~curvelab.machine.cell.Cell` and returns psi
``(n,)`` rad (unwrapped: it may wind when the psi range is a full turn), the branch ``(n,)``,
the number of keyframes and the search's cost. Dynamic programming over (psi sample, branch,
laps of joints 4 and 6) on keyframe waypoints; a state is infeasible below a hard singularity
margin, outside a joint limit (laps included) or with a link within the clearance (plus a
margin) of the tool or table, and a state pays for a link near the tool, so that the motion
between keyframes keeps clear too (:func:`~curvelab.machine.clearance.tool_and_table_clearance`:
capsule distances, vectorised over the states). Angles rad, lengths mm.
"""

from __future__ import annotations

import numpy as np

from curvelab.errors import InputError
from curvelab.machine.cell import Cell, dp_memory_mb
from curvelab.machine.clearance import tool_and_table_clearance
from curvelab.machine.kinematics import (
    flange_poses,
    ik,
    ik_branch,
    singularity_margins,
    wrap_angle,
)

__all__ = ["psi_and_branches", "psi_periodic", "hard_margins", "unwrap_nan"]

_UNREACHABLE = 1e12  # DP state cost of a pose with no IK solution on that branch
_INFEASIBLE = 1e6  # DP state cost of a state below a hard margin or outside the joint limits
_DP_LINK_MARGIN = 10.0  # mm of room beyond the clearance the search keeps between arm and tool
#: mm of room beyond the clearance under which a keyframe state pays for the arm's nearness to
#: the tool or table: ``_LINK_WEIGHT * (_LINK_SOFT_MM / room - 1)^2`` (the singularity
#: penalty's form), so that the search keeps the arm away where it can and the motion between
#: two keyframes seldom brings it within the clearance
_LINK_SOFT_MM = 60.0
_LINK_WEIGHT = 1.0  # rad^2 of joint motion per unit of the nearness penalty


def _limits_feasible(q, lo, hi):
    """(…,6) -> (…,) some 2*pi representative of every joint lies within [lo, hi]."""
    k_lo = np.ceil((lo - q) / (2 * np.pi))
    k_hi = np.floor((hi - q) / (2 * np.pi))
    return np.all(k_lo <= k_hi, axis=-1)


def hard_margins(cell: Cell) -> np.ndarray:
    o = cell.planning
    return np.array([o.wrist_min, o.elbow_min, o.shoulder_min])


def _state_cost(Q, ok, cell: Cell):
    o = cell.planning
    Qz = np.where(ok[..., None], Q, 0.0)
    m = singularity_margins(Qz, cell.robot)
    with np.errstate(divide="ignore"):
        pen = (
            np.maximum(0.0, o.margin_soft / np.maximum(m, 1e-9) - 1.0)
            if o.margin_soft > 0
            else 0 * m
        )
    cost = o.singularity_weight * np.sum(np.minimum(pen, 1e3) ** 2, axis=-1)
    bad = np.any(m < hard_margins(cell), axis=-1) | ~_limits_feasible(Qz, cell.q_min, cell.q_max)
    # the links only where the state is otherwise feasible (an infeasible state costs the same)
    tool, room = _link_room(Qz, ok & ~bad, cell)
    bad |= room < _DP_LINK_MARGIN
    cost = cost + _link_penalty(tool)
    cost = cost + np.where(bad, _INFEASIBLE, 0.0)
    return np.where(ok, cost, _UNREACHABLE)


def _link_penalty(room) -> np.ndarray:
    """The nearness cost of the arm whose nearest link has ``room`` mm beyond the clearance
    from the tool (0 from :data:`_LINK_SOFT_MM` on; capped like the singularity penalty)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        pen = np.maximum(0.0, _LINK_SOFT_MM / np.maximum(room, 1e-9) - 1.0)
    return _LINK_WEIGHT * np.minimum(pen, 1e3) ** 2


def _link_room(Q, ok, cell: Cell, *, near: float | None = None):
    """``(tool, any)`` (...,) mm: how far the nearest link at joints ``Q (..., 6)`` is beyond
    the cell's clearance from the tool (hot end and extruder body), and from the tool or the
    table, where ``ok`` (inf elsewhere). Links further than ``near`` (default: the clearance
    plus :data:`_LINK_SOFT_MM`, where the nearness costs nothing) from the tool get a lower
    bound. Capsule distances, vectorised: the search calls it on every keyframe state.

    The table enters the hard test only: the shoulder and the upper arm's root stand at a
    fixed height over it whatever psi and branch (24 mm beyond the default clearance), which
    would mask the nearness of the links that psi moves."""
    flat, good = Q.reshape(-1, 6), ok.reshape(-1)
    tool = np.full(len(flat), np.inf)
    anyr = np.full(len(flat), np.inf)
    gi = np.flatnonzero(good)
    near = cell.clearance + _LINK_SOFT_MM if near is None else near
    for s in range(0, len(gi), 100_000):
        sel = gi[s : s + 100_000]
        t, tab = tool_and_table_clearance(flat[sel], cell, near=near)
        tool[sel] = t.min(axis=1) - cell.clearance
        anyr[sel] = np.minimum(tool[sel], tab.min(axis=1) - cell.clearance)
    return tool.reshape(ok.shape), anyr.reshape(ok.shape)


def _links_too_close(Q, ok, cell: Cell) -> np.ndarray:
    """(...,) bool: some link at joints ``Q (..., 6)`` (where ``ok``) is nearer the hot end,
    extruder body or table than the cell's clearance plus :data:`_DP_LINK_MARGIN` (the search
    keeps the arm clear, with room for the motion between keyframes)."""
    return _link_room(Q, ok, cell, near=cell.clearance + _DP_LINK_MARGIN)[1] < _DP_LINK_MARGIN


def psi_periodic(cell: Cell) -> bool:
    """The psi range is a full turn: psi and psi + 2 pi are the same pose, so the psi samples
    form a circle and psi may wind along the path (which lets joint 6 unwind)."""
    o = cell.planning
    return o.psi_max - o.psi_min >= 2 * np.pi - 1e-9


def _psi_grid(cell: Cell) -> np.ndarray:
    o = cell.planning
    P = int(o.psi_samples)
    if P == 1:
        return np.array([0.5 * (o.psi_min + o.psi_max)])
    return np.linspace(o.psi_min, o.psi_max, P, endpoint=not psi_periodic(cell))


def _check_dp_size(n_keys: int, cell: Cell) -> None:
    o = cell.planning
    need = dp_memory_mb(n_keys, o)
    if need > o.max_memory_mb:
        raise InputError(
            f"planning.psi_samples = {o.psi_samples} over {n_keys} keyframes needs ~{need:.0f} MB "
            f"for the psi/branch search, over planning.max_memory_mb = {o.max_memory_mb:g}; "
            "lower planning.psi_samples or planning.max_keyframes (or raise max_memory_mb)"
        )


# Joints that wind: wrist 1 and wrist 3 turn by a full revolution each time the wrist's path
# circles its singular direction (q5 = 0), and joint 6 with every turn of the part about the
# nozzle axis. The search counts their revolutions ("laps") so that it sees the joint limits.
_WOUND_JOINTS = (3, 5)
_WHIP_RAD = np.pi  # a joint travelling half a turn more than the keyframes see is cut
_LAP_INSET_RAD = np.radians(5.0)  # the keyframes keep joints 4 and 6 this far inside their limits
_REFINE_PASSES = 4  # keyframe refinements (each cuts a misjudged interval into 8)
#: a step of the toolpath whose direction turns more than this gets keyframes at both ends:
#: the arm moves most there (the repaired ring turns up to 100 deg in one 0.7 mm step), and a
#: keyframe interval holding such a step is the one whose motion the search misjudges
_TURN_KEY_RAD = np.radians(20.0)


def _lap_range(lo: float, hi: float) -> np.ndarray:
    """Laps l with some ``q + 2 pi l`` in [lo, hi] for q in (-pi, pi]."""
    return np.arange(np.ceil((lo - np.pi) / (2 * np.pi)), np.floor((hi + np.pi) / (2 * np.pi)) + 1)


class _DP:
    """The (psi sample, branch, laps of joints 4 and 6) search between consecutive keyframes.

    Joint motion between states is ``sum_j 4 sin^2(dq_j / 2)`` (= dq^2 for small steps,
    wrap-safe) = ``12 - 2 (cos q . cos q' + sin q . sin q')``: one small matrix product per
    keyframe over the psi neighbours within ``psi_window``. Each joint of :data:`_WOUND_JOINTS`
    carries its lap l (the unwrapped angle is the IK angle + 2 pi l); a step moves it the short
    way round, so a lap is gained or lost where the short way crosses +-pi; a lap that puts the
    joint outside its limits is infeasible. The state cost is ``(P, 8, laps4, laps6)``.
    """

    def __init__(self, Q, ok, grid, cell: Cell):
        o = cell.planning
        P = len(grid)
        periodic = psi_periodic(cell) and P > 1
        # a wider window holds no more neighbours
        W = min(int(o.psi_window), (P - 1) // 2 if periodic else P - 1)
        Qz = np.where(ok[..., None], Q, 0.0)
        self.F = np.concatenate([np.cos(Qz), np.sin(Qz)], axis=-1)  # (k, P, 8, 12)
        self.Qw = Qz[..., list(_WOUND_JOINTS)]  # (k, P, 8, 2)
        self.P, self.W, self.D = P, W, 2 * W + 1
        # nb[d, p]: the psi sample d - W steps from p (around the circle when periodic)
        nb = np.arange(P)[None, :] + np.arange(self.D)[:, None] - W
        self.valid_d = np.ones_like(nb, dtype=bool) if periodic else (nb >= 0) & (nb < P)
        self.nb = nb % P if periodic else np.clip(nb, 0, P - 1)
        step = grid[1] - grid[0] if P > 1 else 0.0
        self.dpsi = o.psi_weight * (step * (nb - np.arange(P)[None, :])) ** 2
        # away from a singularity the branches never meet: a branch change is a jump of the arm
        self.branch_jump = _INFEASIBLE * (1.0 - np.eye(8))
        self.laps = [_lap_range(cell.q_min[j], cell.q_max[j]) for j in _WOUND_JOINTS]
        # the keyframes keep the wound joints a little inside their limits: the waypoints
        # between two keyframes may run a few degrees past both (the repaired ring's joint 6
        # reached 362 deg between keyframes at 358); none where the range is one turn only
        lo, hi = cell.q_min[list(_WOUND_JOINTS)], cell.q_max[list(_WOUND_JOINTS)]
        inset = np.clip((hi - lo - 2 * np.pi) / 4, 0.0, _LAP_INSET_RAD)
        self.lo, self.hi = lo + inset, hi - inset

    @property
    def shape(self) -> tuple:
        return (self.P, 8, len(self.laps[0]), len(self.laps[1]))

    def lap_cost(self, k) -> np.ndarray:
        """(P, 8, laps4, laps6): infeasible where a lap puts joint 4 or 6 outside its limits."""
        bad = np.zeros(self.shape, dtype=bool)
        for i, laps in enumerate(self.laps):
            q = self.Qw[k][..., i][..., None] + 2 * np.pi * laps  # (P, 8, laps)
            out = (q < self.lo[i] - 1e-9) | (q > self.hi[i] + 1e-9)
            bad |= out[:, :, :, None] if i == 0 else out[:, :, None, :]
        return np.where(bad, _INFEASIBLE, 0.0)

    def _crossings(self, k):
        """(D, P, 8b, 8c, 2) laps gained by joints 4 and 6 on the step (prev c -> this b)."""
        prev = self.Qw[k - 1][self.nb][:, :, None, :, :]  # (D, P, 1, 8c, 2)
        cur = self.Qw[k][None, :, :, None, :]  # (1, P, 8b, 1, 2)
        moved = prev + wrap_angle(cur - prev)  # the short way round from prev
        return np.rint((moved - cur) / (2 * np.pi)).astype(np.int64)

    def step(self, k, cost):
        """Best predecessor of every state at keyframe ``k``: (best cost, back) of ``shape``;
        back is the flat index of the predecessor state."""
        P, D = self.P, self.D
        n4, n6 = self.shape[2:]
        prevF = self.F[k - 1][self.nb]  # (D, P, 8c, 12)
        tr = 12.0 - 2.0 * np.matmul(self.F[k][None], prevF.swapaxes(-1, -2))  # (D, P, 8b, 8c)
        tr = tr + self.dpsi[:, :, None, None] + self.branch_jump
        x = self._crossings(k)
        pad = np.pad(cost, ((0, 0), (0, 0), (1, 1), (1, 1)), constant_values=np.inf)
        l4 = np.arange(n4)[:, None] - x[..., 0, None, None] + 1  # (D, P, 8, 8, n4, 1)
        l6 = np.arange(n6)[None, :] - x[..., 1, None, None] + 1  # (D, P, 8, 8, 1, n6)
        pp = self.nb[:, :, None, None, None, None]
        cc = np.arange(8)[None, None, None, :, None, None]
        prev_cost = np.where(
            self.valid_d[:, :, None, None, None, None], pad[pp, cc, l4, l6], np.inf
        )
        tot = tr[..., None, None] + prev_cost  # (D, P, 8b, 8c, n4, n6)
        tot = tot.transpose(1, 2, 4, 5, 0, 3).reshape(P, 8, n4, n6, D * 8)
        arg = np.argmin(tot, axis=-1)
        best = np.take_along_axis(tot, arg[..., None], -1)[..., 0]
        dsel, csel = np.divmod(arg, 8)
        pi = np.arange(P)[:, None, None, None]
        bi = np.arange(8)[None, :, None, None]
        xs = x[dsel, pi, bi, csel]  # (P, 8, n4, n6, 2)
        prev_l4 = np.arange(n4)[None, None, :, None] - xs[..., 0]
        prev_l6 = np.arange(n6)[None, None, None, :] - xs[..., 1]
        prev_p = self.nb[dsel, pi]
        back = np.ravel_multi_index(
            (prev_p, csel, np.clip(prev_l4, 0, n4 - 1), np.clip(prev_l6, 0, n6 - 1)), self.shape
        )
        return best, back


def _key_states(points, directions, keys, grid, cell: Cell, cache: dict | None):
    """IK ``Q (k, P, 8, 6)``, ``ok (k, P, 8)`` and state cost ``C (k, P, 8)`` at the keyframes
    (``cache``: by waypoint index, kept between the refinement passes)."""
    cache = {} if cache is None else cache
    new = np.array([k for k in keys if int(k) not in cache], dtype=np.int64)
    if len(new):
        P = len(grid)
        nd = np.broadcast_to(directions[new][:, None, :], (len(new), P, 3))
        Q, ok = ik(flange_poses(points[new][:, None, :], nd, grid, cell), cell.robot)
        C = _state_cost(Q, ok, cell)
        for i, k in enumerate(new):
            cache[int(k)] = (Q[i], ok[i], C[i])
    got = [cache[int(k)] for k in keys]
    return tuple(np.stack([g[i] for g in got]) for i in range(3))


def _choose_psi_branch(points, directions, keys, cell: Cell, progress=None, cache=None):
    """Dynamic programming over (psi sample, IK branch, laps of joints 4 and 6) at the keyframe
    waypoints ``keys`` -> (psi (k,) rad, unwrapped along the keyframes, branch (k,), cost)."""
    _check_dp_size(len(keys), cell)
    grid = _psi_grid(cell)
    nkeys = len(keys)
    Q, ok, C = _key_states(points, directions, keys, grid, cell, cache)
    dp = _DP(Q, ok, grid, cell)
    back = np.zeros((nkeys,) + dp.shape, dtype=np.int32)
    cost = C[0][:, :, None, None] + dp.lap_cost(0)
    it = range(1, nkeys)
    if progress is not None:
        it = progress(it, total=nkeys - 1, desc="robot: psi/branch DP")
    for k in it:
        best, back[k] = dp.step(k, cost)
        cost = best + C[k][:, :, None, None] + dp.lap_cost(k)
    s = int(np.argmin(cost))
    ps, bs = np.empty(nkeys, dtype=np.int64), np.empty(nkeys, dtype=np.int64)
    ps[-1], bs[-1] = np.unravel_index(s, dp.shape)[:2]
    for k in range(nkeys - 1, 0, -1):
        s = int(back[k].flat[s])
        ps[k - 1], bs[k - 1] = np.unravel_index(s, dp.shape)[:2]
    psi = np.unwrap(grid[ps]) if psi_periodic(cell) else grid[ps]
    return psi, bs, float(cost.min())


def _interpolate_keys(keys, psi_k, br_k, n):
    psi = np.interp(np.arange(n), keys, psi_k)
    branch = br_k[np.searchsorted(keys, np.arange(n), side="right") - 1]
    return psi, branch.astype(np.int64)


def _misjudged(keys, q):
    """Keyframe intervals (bool per interval) whose joint motion the search misjudges: along
    the waypoints ``q (n,6)`` (unwrapped) some joint ends a lap away from where the short way
    between the interval's ends would put it, or travels more than :data:`_WHIP_RAD` further
    than that short way (a wrist whipping round near its singularity between two keyframes)."""
    good = np.all(np.isfinite(q), axis=1)
    step = np.where(good[1:, None] & good[:-1, None], np.abs(np.diff(q, axis=0)), 0.0)
    cum = np.concatenate([np.zeros((1, 6)), np.cumsum(step, axis=0)])
    travelled = cum[keys[1:]] - cum[keys[:-1]]  # (m, 6)
    moved = np.nan_to_num(q[keys[1:]] - q[keys[:-1]])
    short = wrap_angle(moved)
    lap = np.abs(moved - short) > np.pi
    return np.any(lap | (travelled - np.abs(short) > _WHIP_RAD), axis=1)


def _refine_keys(keys, bad, splits: int = 8):
    """``keys`` with each interval marked ``bad`` cut into ``splits`` (or into single steps)."""
    extra = [
        np.linspace(a, b, splits + 1).round().astype(np.int64)[1:-1]
        for a, b in zip(keys[:-1][bad], keys[1:][bad], strict=True)
    ]
    return np.unique(np.concatenate([keys, *extra]))


def _close_intervals(keys, q, cell: Cell) -> np.ndarray:
    """Keyframe intervals (bool per interval) holding a waypoint ``q (n, 6)`` where some link
    comes nearer the tool or table than the clearance plus :data:`_DP_LINK_MARGIN` (every
    waypoint): the states at their ends were clear, the motion between them is not."""
    good = np.all(np.isfinite(q), axis=1)
    close = np.zeros(len(q), dtype=bool)
    close[good] = _links_too_close(q[good], np.ones(int(good.sum()), bool), cell)
    out = np.zeros(len(keys) - 1, dtype=bool)
    iv = np.clip(np.searchsorted(keys, np.flatnonzero(close), side="right") - 1, 0, len(keys) - 2)
    out[iv] = True
    return out


def _initial_keys(dirs, cell: Cell) -> np.ndarray:
    """The first keyframes: ``planning.max_keyframes`` evenly spread over the waypoints (the
    first and last included), and both ends of every step whose direction ``dirs (n, 3)``
    turns more than :data:`_TURN_KEY_RAD` (the sharpest ``max_keyframes / 2`` of them)."""
    n = len(dirs)
    step = max(1, int(np.ceil(n / cell.planning.max_keyframes)))
    cos = np.sum(dirs[1:] * dirs[:-1], axis=1)
    turn = np.flatnonzero(cos < np.cos(_TURN_KEY_RAD))
    # at most max_keyframes more (the sharpest turns): a bound on the search's work
    turn = turn[np.argsort(cos[turn], kind="stable")[: cell.planning.max_keyframes // 2]]
    return np.unique(np.concatenate([np.arange(0, n, step), [n - 1], turn, turn + 1]))


def psi_and_branches(pts, dirs, cell: Cell, progress):
    """psi (n,) rad and branch (n,) per waypoint: DP on keyframes, psi interpolated between.

    The keyframes start evenly spread, plus both ends of every step whose direction turns
    more than :data:`_TURN_KEY_RAD`; the search is rerun (at most :data:`_REFINE_PASSES`
    times) with the intervals where its result misleads it cut: those whose joint motion it
    misjudged (a fast wrist motion or a lap of joint 4 or 6 between two keyframes) and those
    where a link comes too close to the tool or table between two clear keyframes."""
    n = len(pts)
    keys = _initial_keys(dirs, cell)
    cache: dict = {}
    for refine in range(_REFINE_PASSES + 1):
        psi_k, br_k, dp_cost = _choose_psi_branch(pts, dirs, keys, cell, progress, cache)
        psi, branch = _interpolate_keys(keys, psi_k, br_k, n)
        q, ok = ik_branch(flange_poses(pts, dirs, psi, cell), branch, cell.robot)
        q = unwrap_nan(np.where(ok[:, None], q, np.nan))
        bad = _misjudged(keys, q) | _close_intervals(keys, q, cell)
        bad &= np.diff(keys) > 1
        if refine == _REFINE_PASSES or not bad.any():
            break
        keys = _refine_keys(keys, bad)
    return psi, branch, len(keys), dp_cost


def unwrap_nan(q):
    out = q.copy()
    good = np.all(np.isfinite(q), axis=1)
    if good.any():
        out[good] = np.unwrap(q[good], axis=0)
    return out
