"""Workpiece-held motion planning for a UR cell (paper §4.1): toolpath in, validated plan out.

Contract: the robot holds the build plate; the nozzle is fixed (frames and IK in
:mod:`curvelab.machine.kinematics`). :func:`plan_robot`

1. takes the toolpath into the plate frame (build direction ``up`` -> +z, platform at z = 0);
2. chooses psi and the inverse-kinematics branch by dynamic programming over psi samples x 8
   branches x the laps of joints 4 and 6 on keyframe waypoints (joint motion + singularity
   penalties; infeasible states -- a hard margin, a joint limit, a lap past a joint limit, a
   link within the clearance of the tool -- and branch changes, which are jumps of the arm,
   cost 1e6), psi interpolated in between. A full psi range is a circle, so psi may wind and
   joint 6 unwind; keyframe intervals whose joint motion the search misjudged are cut and the
   search rerun;
3. times the path: per-segment trapezoidal speed profiles (feed rate for deposition, travel rate
   for travels, path acceleration, grbl-style junction speeds, stops where the extruder
   switches) in "generalised mm" ``max(length, rotation_radius * turn)``;
4. samples the servo trajectory at the servo rate with exact IK at every sample (so the tip and
   axis constraints hold at every sample to round-off), checks joint speeds per step and joint
   accelerations with velocities averaged over the servoJ lookahead window (the controller's own
   smoothing; the raw per-step value is reported too), and the extruder's analog full scale, and
   time-scales the offending segments until they pass (or reports them);
5. builds the extruder timeline (filament pushed per servo step -> on/off and a quantised rate);
6. checks the arm, the held plate and the part against the fixed hot end, extruder body and
   table along the servo trajectory (:func:`plan_clearance`, :mod:`curvelab.machine.clearance`);
7. explains the duration against the toolpath's feed-rate model
   (:func:`~curvelab.toolpath.print_time` with the cell's feeds): the time added by nozzle
   turns, accelerations and stops, the extruder full scale and the joint-limit slow-down
   (``_time_breakdown``).

:func:`check_trajectory` re-validates a servo trajectory on its own (limits, steps, speeds,
accelerations, margins, the tip on the path), without trusting a stored ``valid`` flag.
Lengths are mm, angles rad, times s. Work is bounded: the planner estimates its largest arrays
before allocating them and refuses above ``planning.max_memory_mb``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter1d

from curvelab.errors import InputError
from curvelab.machine.cell import Cell
from curvelab.machine.clearance import check_clearance
from curvelab.machine.kinematics import (
    constraint_errors,
    fk,
    flange_poses,
    ik_branch,
    plate_transform,
    point_under_nozzle,
    singularity_margins,
    wrap_angle,
)
from curvelab.machine.report import build_report
from curvelab.machine.search import hard_margins, psi_and_branches, psi_periodic, unwrap_nan
from curvelab.machine.timing import (
    _Path,
    _path_segments,
    _sample_segments,
    _time_breakdown,
    _timing,
    accel_window,
    smoothed_accel,
)
from curvelab.toolpath import Toolpath

__all__ = [
    "MAX_SLOWDOWN",
    "SERVO_BYTES_PER_SAMPLE",
    "Plan",
    "plan_robot",
    "path_at",
    "accel_window",
    "smoothed_accel",
    "check_trajectory",
    "plan_clearance",
    "psi_periodic",
    "extruder_levels",
]

log = logging.getLogger(__name__)

MAX_SLOWDOWN = 50.0  # a segment is never slowed below 1/50 of its feed rate (then reported)
_RETIME_PASSES = 5  # passes slowing whole stretches between stops (after the local passes)
_RETIME_MARGIN = 1.001  # each stretch slowed by its overrun times this
_RETIME_EXPO_PASS = 3  # _overrun's pass number from which accelerations count to the power 1
# peak memory per servo sample of one time-scaling pass (measured with tracemalloc: 1.76 kB)
SERVO_BYTES_PER_SAMPLE = 1800
_LIMIT_TOL = 1e-6  # relative slack on speed/acceleration limits (the planner's own test)
_TIP_TOL_MM = 1e-3  # a streamed sample must put the path on the nozzle tip within this


# --------------------------------------------------------------------------- path geometry


def _slerp(n0, n1, f):
    c = np.clip(np.sum(n0 * n1, axis=-1), -1.0, 1.0)
    th = np.arccos(c)
    s = np.sin(th)
    small = s < 1e-9
    ss = np.where(small, 1.0, s)
    w0 = np.where(small, 1.0 - f, np.sin((1.0 - f) * th) / ss)
    w1 = np.where(small, f, np.sin(f * th) / ss)
    n = w0[..., None] * n0 + w1[..., None] * n1
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def path_at(points, directions, psi, extrusion, seg, frac):
    """The toolpath at ``frac`` (0..1) along segments ``seg`` (k,) (segment i goes i -> i+1).

    Returns ``(p (k,3) mm, n (k,3) unit, psi (k,) rad, E (k,) mm)``: points and E linear,
    directions by slerp, psi linear.
    """
    p0, p1 = points[seg], points[seg + 1]
    p = p0 + frac[:, None] * (p1 - p0)
    n = _slerp(directions[seg], directions[seg + 1], frac)
    ps = psi[seg] + frac * (psi[seg + 1] - psi[seg])
    e = extrusion[seg] + frac * (extrusion[seg + 1] - extrusion[seg])
    return p, n, ps, e


def _real(name: str, value) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype.kind not in "biuf":
        raise InputError(f"toolpath.{name}: expected real numbers, got dtype {a.dtype.str}")
    return a.astype(float)


def _validate_toolpath(tp: Toolpath):
    pts = _real("points", tp.points)
    n = len(pts)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"toolpath.points: expected (n,3), got {pts.shape}")
    if n < 2:
        raise InputError(f"toolpath: needs at least 2 points, got {n}")
    dirs = _real("directions", tp.directions)
    if dirs.shape != (n, 3):
        raise InputError(f"toolpath.directions: expected ({n},3), got {dirs.shape}")
    for name, arr in (("points", pts), ("directions", dirs)):
        bad = ~np.all(np.isfinite(arr), axis=1)
        if bad.any():
            raise InputError(
                f"toolpath.{name}: {int(bad.sum())} rows not finite (first: {int(np.argmax(bad))})"
            )
    norm = np.linalg.norm(dirs, axis=1)
    bad = np.abs(norm - 1) > 1e-6
    if bad.any():
        raise InputError(
            f"toolpath.directions: {int(bad.sum())} not unit "
            f"(first: {int(np.argmax(bad))}, |n| = {norm[bad][0]:.6g})"
        )
    E = _real("extrusion", tp.extrusion).reshape(-1)
    travel = _real("travel", tp.travel).reshape(-1) != 0
    if E.shape != (n,) or travel.shape != (n,):
        raise InputError(
            f"toolpath.extrusion/travel: expected ({n},), got {E.shape}/{travel.shape}"
        )
    if not np.all(np.isfinite(E)):
        raise InputError("toolpath.extrusion: not finite")
    down = np.diff(E) < -1e-9
    if np.any(down):
        raise InputError(
            f"toolpath.extrusion: decreases at {int(np.sum(down))} steps "
            f"(first: {int(np.argmax(down)) + 1})"
        )
    layer = np.zeros(n, np.int64) if tp.layer is None else np.asarray(tp.layer).reshape(-1)
    if layer.shape != (n,) or layer.dtype.kind not in "iu":
        raise InputError(
            f"toolpath.layer: expected ({n},) integers, got {layer.shape} {layer.dtype.str}"
        )
    return pts, dirs / norm[:, None], E, travel, layer


# --------------------------------------------------------------------------- timing


def _ik_chunked(T, branch, robot, chunk=200_000):
    q = np.empty(T.shape[:-2] + (6,))
    ok = np.empty(T.shape[:-2], dtype=bool)
    for s in range(0, len(T), chunk):
        q[s : s + chunk], ok[s : s + chunk] = ik_branch(
            T[s : s + chunk], branch[s : s + chunk], robot
        )
    return q, ok


@dataclass(frozen=True)
class _Pass:
    """One sampling of the timed path at the servo rate."""

    times: np.ndarray  # (k,) s
    seg: np.ndarray  # (k,) segment of each sample
    frac: np.ndarray  # (k,) fraction along it
    q: np.ndarray  # (k,6) rad, unwrapped, NaN where out of reach
    ok: np.ndarray  # (k,) bool
    e: np.ndarray  # (k,) mm of filament
    dts: np.ndarray  # (k-1,) s
    qd: np.ndarray  # (k-1,6) rad/s
    qdd: np.ndarray  # (k-2,6) rad/s^2, lookahead-smoothed
    cum: np.ndarray  # (n,) s at each waypoint
    vpeak: np.ndarray  # (n-1,) generalised mm/s, top speed per segment
    sample: object  # t -> (seg, frac)


def _check_servo_size(total_s: float, cell: Cell) -> int:
    """The number of servo steps of a ``total_s`` s path, refused above the memory limit."""
    if not np.isfinite(total_s):
        raise InputError(f"plan: the timed path lasts {total_s} s (check the cell's rates)")
    k = int(np.ceil(total_s * cell.servo_rate - 1e-9))
    need = (k + 1) * SERVO_BYTES_PER_SAMPLE / 1e6
    limit = cell.planning.max_memory_mb
    if need > limit:
        raise InputError(
            f"plan: {total_s:.4g} s at {cell.servo_rate:g} Hz is {k + 1} servo samples, "
            f"~{need:.0f} MB to plan, over planning.max_memory_mb = {limit:g}; split the toolpath "
            "or raise planning.max_memory_mb"
        )
    return k


def _sample_pass(pts, dirs, psi, E, branch, path: _Path, slow, cell: Cell) -> _Pass:
    acc = cell.path_accel / slow**2
    v0, prof, dur = _timing(path.ell, path.vnom / slow, acc, path.stop, path.deflection, cell)
    cum = np.concatenate([[0.0], np.cumsum(dur)])
    total = float(cum[-1])
    k = _check_servo_size(total, cell)
    rate = cell.servo_rate
    times = np.minimum(np.arange(k + 1) / rate, total)
    seg, frac = _sample_segments(times, cum, v0, prof, acc, path.ell)
    p_t, n_t, psi_t, e_t = path_at(pts, dirs, psi, E, seg, frac)
    q_t, ok_t = _ik_chunked(flange_poses(p_t, n_t, psi_t, cell), branch[seg], cell.robot)
    q_t = unwrap_nan(np.where(ok_t[:, None], q_t, np.nan))
    dts = np.diff(times)
    dts = np.where(dts > 0, dts, 1.0 / rate)
    qd = np.diff(q_t, axis=0) / dts[:, None]
    return _Pass(
        times=times,
        seg=seg,
        frac=frac,
        q=q_t,
        ok=ok_t,
        e=e_t,
        dts=dts,
        qd=qd,
        qdd=smoothed_accel(qd, dts, cell),
        cum=cum,
        vpeak=prof[0],
        sample=lambda t: _sample_segments(t, cum, v0, prof, acc, path.ell),
    )


def _overrun(tr: _Pass, path: _Path, E, passes: int, cell: Cell) -> np.ndarray:
    """Per-segment factor (n-1,) by which the pass exceeds a joint or extruder limit (<= 1: ok).

    k = max(speed ratio, sqrt(accel ratio)): the speed cap is divided by k, the path
    acceleration by k^2.
    """
    fac = np.ones(len(path.ell))
    if len(tr.qd):
        rv = np.fmax.reduce(np.abs(tr.qd) / cell.qd_max, axis=1)
        np.maximum.at(fac, tr.seg[:-1], np.nan_to_num(rv, nan=1.0))
    if len(tr.qdd):
        ra = np.fmax.reduce(np.abs(tr.qdd) / cell.qdd_max, axis=1)
        # accel ~ 1/k^2 for a smooth path, ~ 1/k at a polyline vertex (a velocity jump in
        # one servo step): the first passes assume the former, later ones the latter
        expo = 0.5 if passes < 3 else 1.0
        np.maximum.at(fac, tr.seg[1:-1], np.nan_to_num(ra, nan=1.0) ** expo)
    # the extruder's rate (peak of each segment: dE/ell at the segment's top speed) must stay
    # within its analog full scale
    with np.errstate(divide="ignore", invalid="ignore"):
        lev = np.where(path.dwell, 0.0, np.diff(E) / path.ell * tr.vpeak / cell.extruder_full_scale)
    return np.maximum(fac, lev)


def _time_scale(pts, dirs, psi, E, branch, path: _Path, cell: Cell):
    """Sample, check and slow the offending segments down until every limit holds."""
    o = cell.planning
    slow = np.ones(len(path.ell))
    passes = 0
    while True:
        tr = _sample_pass(pts, dirs, psi, E, branch, path, slow, cell)
        fac = _overrun(tr, path, E, passes, cell)
        over = fac > 1.0 + 1e-9
        if not over.any() or passes >= o.max_slowdown_passes:
            break
        # segments through a hard singularity or out of reach are reported, not slowed
        bad_t = ~tr.ok | np.any(singularity_margins(tr.q, cell.robot) < hard_margins(cell), 1)
        bad_seg = path.dwell.copy()  # extruding in place: slowing cannot help
        bad_seg[tr.seg[bad_t]] = True
        over &= ~bad_seg
        if not over.any():
            break
        fac = np.clip(np.where(over, fac * 1.02, 1.0), 1.0, 4.0)
        fac = maximum_filter1d(fac, size=5, mode="nearest")
        slow = np.minimum(slow * fac, MAX_SLOWDOWN)
        passes += 1
    stats = {"slowdown_passes": passes}
    tr, slow, stats["retimed"] = _retime_stretches(pts, dirs, psi, E, branch, path, slow, tr, cell)
    stats["segments_slowed"] = int(np.sum(slow > 1))
    return tr, stats


def _stretch_ids(path: _Path) -> np.ndarray:
    """(n-1,) the stretch of each segment: runs of segments between two full stops (the
    extruder's switches, the path's ends)."""
    return np.concatenate([[0], np.cumsum(path.stop)]).astype(np.int64)


def _retime_stretches(pts, dirs, psi, E, branch, path: _Path, slow, tr: _Pass, cell: Cell):
    """Slow whole stretches between stops where a limit still fails after the local passes.

    The local passes slow single segments and their neighbours, which changes the junctions
    around them and can leave a limit a fraction of a per cent over. Slowing every segment of
    a stretch that starts and ends at rest by one factor r divides its speed caps by r and its
    path acceleration by r^2, so its junction speeds scale by 1/r and the stretch's whole
    timing is the same motion r times slower: joint speeds / r, joint accelerations / r^2 (or
    / r where the lookahead window averages a velocity jump). Each pass takes r as the largest
    overrun in the stretch (speed ratio; acceleration ratio to the power 1/2 on the first pass,
    to the power 1 after it, which is enough for both) and re-samples; segments through a hard
    singularity, out of reach or extruding in place do not count (slowing cannot help them;
    they are reported). Returns the pass, the slow-downs and ``{"stretches", "passes",
    "added_s"}`` (the time this stage added).
    """
    before = float(tr.cum[-1])
    sid = _stretch_ids(path)
    touched = np.zeros(int(sid[-1]) + 1 if len(sid) else 0, bool)
    passes = 0
    while passes < _RETIME_PASSES:
        # the first pass takes accelerations as smooth (overrun^0.5), later ones as jumps (^1)
        fac = _overrun(tr, path, E, 0 if passes == 0 else _RETIME_EXPO_PASS, cell)
        bad_t = ~tr.ok | np.any(singularity_margins(tr.q, cell.robot) < hard_margins(cell), 1)
        bad = path.dwell.copy()
        bad[tr.seg[bad_t]] = True
        worst = np.ones(len(touched))
        np.maximum.at(worst, sid, np.where(bad | ~np.isfinite(fac), 1.0, fac))
        over = worst > 1.0 + 1e-9
        if not over.any():
            break
        touched |= over
        slow = np.minimum(slow * np.where(over, worst * _RETIME_MARGIN, 1.0)[sid], MAX_SLOWDOWN)
        tr = _sample_pass(pts, dirs, psi, E, branch, path, slow, cell)
        passes += 1
    added = float(tr.cum[-1]) - before
    return tr, slow, {"stretches": int(touched.sum()), "passes": passes, "added_s": added}


def _fit_limits(q, lo, hi):
    """Shift each joint by a multiple of 2*pi to fit [lo, hi]; returns (q, joints that don't)."""
    q = q.copy()
    bad = []
    for j in range(6):
        col = q[:, j]
        if not np.isfinite(col).any():
            continue
        a, b = np.fmin.reduce(col), np.fmax.reduce(col)
        ks = np.arange(-3, 4)
        viol = np.maximum(0, lo[j] - (a + 2 * np.pi * ks)) + np.maximum(
            0, (b + 2 * np.pi * ks) - hi[j]
        )
        centre = np.abs((a + b) / 2 + 2 * np.pi * ks - (lo[j] + hi[j]) / 2)
        best = ks[np.lexsort((centre, viol))[0]]
        q[:, j] = col + 2 * np.pi * best
        if viol.min() > 1e-12:
            bad.append(j)
    return q, bad


def extruder_levels(rate, cell: Cell) -> np.ndarray:
    """Analog output levels (fraction of span) for filament rates ``rate`` (...,) mm/s: 0 where
    the rate is 0, else the rate over the full scale rounded to ``extruder_rate_step`` and kept
    within [step, 1] (a running extruder never gets level 0)."""
    rate = np.asarray(rate, dtype=float)
    step = cell.extruder_rate_step
    with np.errstate(invalid="ignore"):
        level = np.clip(np.round(rate / cell.extruder_full_scale / step) * step, step, 1.0)
    return np.where(rate > 0, level, 0.0)


def _extruder_timeline(e_t, dts, cell: Cell) -> dict:
    """On/off and quantised rate per servo step from the filament pushed during each step."""
    k = len(e_t)
    de = np.diff(e_t)
    on = np.zeros(k, dtype=bool)
    rate_e = np.zeros(k)
    on[:-1] = de > 1e-12  # the step pushes filament (a step may straddle a travel/print switch)
    rate_e[:-1] = np.where(on[:-1], de / dts, 0.0)
    level_raw = rate_e / cell.extruder_full_scale
    level = extruder_levels(rate_e, cell)
    step_l = cell.extruder_rate_step
    prev_on = np.concatenate([[False], on[:-1]])
    prev_level = np.concatenate([[0.0], level[:-1]])
    ev = np.flatnonzero((on != prev_on) | (np.abs(level - prev_level) > 0.5 * step_l))
    return {
        "extruder_on": on,
        "extruder_rate": rate_e,
        "event_index": ev.astype(np.int64),
        "event_on": on[ev],
        "event_level": level[ev],
        "event_rate": rate_e[ev],
        "level_raw": level_raw,
    }


# --------------------------------------------------------------------------- the plan


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned robot print: waypoints, a dense servo trajectory and the extruder timeline.

    Attributes
    ----------
    cell : Cell
    plate_from_part : (4,4) the toolpath's part frame -> plate frame (see
        :func:`~curvelab.machine.kinematics.plate_transform`)
    points, directions : (n,3) toolpath points (mm, plate frame) and unit nozzle directions
    extrusion : (n,) accumulated E, mm; travel : (n,) bool; layer : (n,) int
    psi : (n,) rad, the chosen rotation about the nozzle axis; branch : (n,) IK branch 0..7
    q_waypoints : (n,6) rad; waypoint_times : (n,) s; reachable : (n,) bool
    times : (k,) s at the servo rate (the last step may be shorter)
    q : (k,6) rad, the servo trajectory (joint-limit consistent, unwrapped)
    segment, fraction : (k,) where each sample lies on the path (segment i goes i -> i+1)
    margins : (k,3) singularity margins (wrist, elbow, shoulder) of each sample
    extruder_on : (k,) bool and extruder_rate : (k,) mm/s of filament during the step k -> k+1
    event_index : (e,) sample index at which the extruder state changes; event_on (e,) bool;
    event_level : (e,) analog output (fraction of span); event_rate : (e,) mm/s
    valid : bool; problems : tuple of one-line strings; report : dict (see
        :func:`~curvelab.machine.report.build_report`)

    The plan folder (:mod:`curvelab.folders.plan`) stores and reads it.
    """

    cell: Cell
    plate_from_part: np.ndarray
    points: np.ndarray
    directions: np.ndarray
    extrusion: np.ndarray
    travel: np.ndarray
    layer: np.ndarray
    psi: np.ndarray
    branch: np.ndarray
    q_waypoints: np.ndarray
    waypoint_times: np.ndarray
    reachable: np.ndarray
    times: np.ndarray
    q: np.ndarray
    segment: np.ndarray
    fraction: np.ndarray
    margins: np.ndarray
    extruder_on: np.ndarray
    extruder_rate: np.ndarray
    event_index: np.ndarray
    event_on: np.ndarray
    event_level: np.ndarray
    event_rate: np.ndarray
    valid: bool
    problems: tuple
    report: dict

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @property
    def start_q(self) -> np.ndarray:
        return self.q[0].copy()

    @property
    def dt(self) -> float:
        return 1.0 / self.cell.servo_rate

    def events(self):
        """Extruder events as a list of dicts ``{index, time, on, level, rate}``."""
        return [
            {
                "index": int(i),
                "time": float(self.times[i]),
                "on": bool(o),
                "level": float(lv),
                "rate": float(r),
            }
            for i, o, lv, r in zip(
                self.event_index, self.event_on, self.event_level, self.event_rate, strict=True
            )
        ]

    def task_samples(self):
        """Plate-frame point (k,3) and unit direction (k,3) the nozzle is on at each sample."""
        p, n, _, _ = path_at(
            self.points, self.directions, self.psi, self.extrusion, self.segment, self.fraction
        )
        return p, n

    def plot_data(self) -> dict:
        """Arrays for plotting: ``times (k,)``, ``q (k,6)`` rad, ``margins (k,3)``, thresholds."""
        o = self.cell.planning
        return {
            "times": self.times,
            "q": self.q,
            "margins": self.margins,
            "margin_names": ("wrist |sin q5|", "elbow |sin q3|", "shoulder"),
            "margin_min": (o.wrist_min, o.elbow_min, o.shoulder_min),
            "extruder_on": self.extruder_on,
            "valid": self.valid,
        }


def plan_robot(
    toolpath: Toolpath,
    cell: Cell,
    *,
    up=(0.0, 0.0, 1.0),
    center: bool = True,
    allow_collisions: bool = False,
    progress=None,
) -> Plan:
    """Plan a toolpath for a robot cell (see the module docstring for the method).

    Parameters
    ----------
    toolpath : Toolpath
        Points (n,3) mm in the part frame, unit directions, E, travel flags.
    cell : Cell
    up : (3,) array_like
        The toolpath's build direction (for example +y for the multi-axis models that stand on
        +y). The toolpath is taken into the plate frame by
        :func:`~curvelab.machine.kinematics.plate_transform` (up -> +z, platform at z = 0,
        centred); ``plan.plate_from_part`` records it and ``plan.points`` /
        ``plan.directions`` are in the plate frame.
    center : bool
        Centre the toolpath's footprint on the plate origin.
    allow_collisions : bool
        Plan a toolpath whose hot end dips under the plate (its platform collision) anyway;
        otherwise that makes the plan invalid. Link, plate and part hits always do.
    progress : callable, optional
        ``curvelab.progress.progress``-like wrapper for the DP loop.

    Returns
    -------
    Plan
        Always returned; ``plan.valid`` is False (with ``plan.problems``) when a waypoint is
        out of reach, a margin is below its hard minimum, a joint leaves its limits, the joint
        speed or acceleration limits still fail after the slow-down passes, or the extruder
        saturates.

    Raises
    ------
    InputError
        For a malformed toolpath, or when the estimated work exceeds
        ``cell.planning.max_memory_mb``.
    """
    t_start = time.perf_counter()
    pts, dirs, E, travel, layer = _validate_toolpath(toolpath)
    plate_from_part = plate_transform(pts, up, center=center)
    pts = pts @ plate_from_part[:3, :3].T + plate_from_part[:3, 3]
    dirs = dirs @ plate_from_part[:3, :3].T
    psi, branch, n_keys, dp_cost = psi_and_branches(pts, dirs, cell, progress)
    q_wp, reach = ik_branch(flange_poses(pts, dirs, psi, cell), branch, cell.robot)
    path = _path_segments(pts, dirs, psi, E, travel, cell)
    tr, stats = _time_scale(pts, dirs, psi, E, branch, path, cell)
    q_t, limit_bad = _fit_limits(tr.q, cell.q_min, cell.q_max)  # 2*pi offsets per joint
    nearest = np.clip(np.searchsorted(tr.times, tr.cum, side="left"), 0, len(tr.times) - 1)
    q_wp = np.where(reach[:, None], q_t[nearest] + wrap_angle(q_wp - q_t[nearest]), np.nan)
    ext = _extruder_timeline(tr.e, tr.dts, cell)
    level_raw = ext.pop("level_raw")
    kw = dict(
        cell=cell,
        plate_from_part=plate_from_part,
        points=pts,
        directions=dirs,
        extrusion=E,
        travel=travel,
        layer=np.asarray(layer),
        psi=psi,
        branch=branch,
        q_waypoints=q_wp,
        waypoint_times=tr.cum,
        reachable=reach,
        times=tr.times,
        q=q_t,
        segment=tr.seg.astype(np.int64),
        fraction=tr.frac,
        margins=singularity_margins(q_t, cell.robot),
        **ext,
    )
    problems = _problems(kw, tr, stats, limit_bad, path.dwell, level_raw, cell)
    plate_top = _plate_top(pts, toolpath)
    clear = plan_clearance(kw, cell, plate_top)
    problems += clear.problems(kw["times"], allow_platform=allow_collisions)
    measured = _measurements(kw, tr, cell)
    measured["clearance"] = {
        **clear.as_dict(), "plate_top_mm": plate_top, "platform_allowed": bool(allow_collisions)
    }  # fmt: skip
    measured.update(_time_breakdown(toolpath, path, E, float(tr.cum[-1]), cell))
    measured.update(stats, keyframes=n_keys, dp_cost=dp_cost, accel_window=accel_window(cell))
    report = build_report(kw, measured, problems, time.perf_counter() - t_start)
    return Plan(valid=not problems, problems=tuple(problems), report=report, **kw)


def _plate_top(pts, toolpath: Toolpath) -> float:
    """The plate's top face in the plate frame, mm: the lowest point less its layer thickness
    (the toolpath collision check's platform)."""
    h = getattr(toolpath, "thickness", None)
    h = np.zeros(len(pts)) if h is None else np.asarray(h, dtype=float).reshape(-1)
    if h.shape != (len(pts),) or not np.all(np.isfinite(h)):
        h = np.zeros(len(pts))
    return float(np.min(pts[:, 2] - h))


def plan_clearance(kw, cell: Cell, plate_top: float):
    """The collision check of a plan's servo trajectory against the cell's fixed obstacles
    (:func:`~curvelab.machine.clearance.check_clearance`); ``kw`` holds the plan's arrays by
    :class:`Plan` field name. The part is the toolpath's points that end or start a printing
    move, printed once the nozzle has passed them."""
    pts, travel, seg = kw["points"], np.asarray(kw["travel"], bool), np.asarray(kw["segment"])
    printing = ~travel
    printing[:-1] |= ~travel[1:]  # the start of a bead
    part = np.flatnonzero(printing)
    p, n, _, _ = path_at(pts, kw["directions"], kw["psi"], kw["extrusion"], seg, kw["fraction"])
    q = kw["q"]
    T_FW = cell.T_FW

    def plate_pose(idx):
        return fk(q[idx], cell.robot) @ T_FW

    return check_clearance(
        q,
        p,
        n,
        plate_pose,
        cell,
        part_points=pts[part],
        part_layer=np.asarray(kw["layer"])[part],
        printed_upto=np.searchsorted(part, seg, side="right"),
        plate_top=plate_top,
    )


# --------------------------------------------------------------------------- validation


def _margin_problems(margins, times, segment, cell: Cell) -> list[str]:
    out = []
    for j, name in enumerate(("wrist", "elbow", "shoulder")):
        col, hard = margins[:, j], hard_margins(cell)[j]
        if not np.isfinite(col).any():
            continue
        i = int(np.nanargmin(col))
        if col[i] < hard:
            out.append(
                f"{name} singularity: margin {col[i]:.4f} < {hard:g} at t = {times[i]:.2f} s "
                f"(waypoint {int(segment[i])}, {int(np.sum(col < hard))} samples)"
            )
    return out


def _rate_problems(qd, qdd, cell: Cell, after: str) -> list[str]:
    """Joint speed / acceleration over the cell's limits (``after``: where it was measured)."""
    out = []
    mqd = np.fmax.reduce(np.abs(qd), axis=0) if len(qd) else np.zeros(6)
    mqdd = np.fmax.reduce(np.abs(qdd), axis=0) if len(qdd) else np.zeros(6)
    if np.any(mqd > cell.qd_max * (1 + _LIMIT_TOL)):
        j = int(np.argmax(mqd / cell.qd_max))
        out.append(
            f"joint speed over the limit{after}: joint {j + 1} "
            f"{np.degrees(mqd[j]):.1f} > {np.degrees(cell.qd_max[j]):.1f} deg/s"
        )
    if np.any(mqdd > cell.qdd_max * (1 + _LIMIT_TOL)):
        j = int(np.argmax(mqdd / cell.qdd_max))
        out.append(
            f"joint acceleration over the limit{after}: joint {j + 1} "
            f"{np.degrees(mqdd[j]):.1f} > {np.degrees(cell.qdd_max[j]):.1f} deg/s^2"
        )
    return out


def _limit_problem(q, j, cell: Cell) -> str:
    return (
        f"joint {j + 1} range {np.degrees(np.fmin.reduce(q[:, j])):.1f}.."
        f"{np.degrees(np.fmax.reduce(q[:, j])):.1f} deg does not fit its limits "
        f"{np.degrees(cell.q_min[j]):.1f}..{np.degrees(cell.q_max[j]):.1f}"
    )


def _problems(kw, tr: _Pass, stats, limit_bad, dwell, level_raw, cell: Cell) -> list[str]:
    """Why a plan is invalid: one line per kind of failure (empty: valid)."""
    problems = []
    n, reach = len(kw["points"]), kw["reachable"]
    if not reach.all():
        problems.append(
            f"{int((~reach).sum())} of {n} waypoints out of reach (first: {int(np.argmax(~reach))})"
        )
    if not tr.ok.all():
        problems.append(f"{int((~tr.ok).sum())} of {len(tr.ok)} servo samples out of reach")
    problems += _margin_problems(kw["margins"], kw["times"], kw["segment"], cell)
    problems += _rate_problems(
        tr.qd, tr.qdd, cell, f" after {stats['slowdown_passes']} slow-down passes"
    )
    problems += [_limit_problem(kw["q"], j, cell) for j in limit_bad]
    if dwell.any():
        problems.append(
            f"toolpath extrudes without moving at {int(dwell.sum())} segments "
            f"(first: {int(np.argmax(dwell))})"
        )
    sat = int(np.sum(level_raw > 1.0 + 0.5 * cell.extruder_rate_step))
    if sat:
        problems.append(
            f"extruder rate over full scale ({cell.extruder_full_scale} mm/s) "
            f"during {sat} servo steps"
        )
    return problems


def _deviation_under_nozzle(q_mid, p_mid, cell: Cell) -> np.ndarray:
    return np.linalg.norm(point_under_nozzle(q_mid, cell) - p_mid, axis=1)


def _measurements(kw, tr: _Pass, cell: Cell) -> dict:
    """The dry-run numbers: constraint errors at waypoints and samples, and the deviation of
    the nozzle from the path under joint-linear motion between samples and between waypoints."""
    good = kw["reachable"]
    tip_w, ax_w = constraint_errors(
        kw["q_waypoints"][good], kw["points"][good], kw["directions"][good], cell
    )
    q_t, times = kw["q"], kw["times"]
    p_t, n_t, _, _ = path_at(
        kw["points"], kw["directions"], kw["psi"], kw["extrusion"], kw["segment"], kw["fraction"]
    )
    gt = np.all(np.isfinite(q_t), axis=1)
    tip_t, ax_t = constraint_errors(q_t[gt], p_t[gt], n_t[gt], cell)
    dev_servo = 0.0
    if len(q_t) > 1:
        qm = 0.5 * (q_t[1:] + q_t[:-1])
        gm = np.all(np.isfinite(qm), axis=1)
        sm, fm = tr.sample(0.5 * (times[1:] + times[:-1])[gm])
        pm, _, _, _ = path_at(kw["points"], kw["directions"], kw["psi"], kw["extrusion"], sm, fm)
        dev = _deviation_under_nozzle(qm[gm], pm, cell)
        dev_servo = float(dev.max()) if gm.any() else float("nan")
    dev_wp, dev_wp_travel = _waypoint_chord_deviation(kw, cell)
    return {
        "qd": tr.qd,
        "qdd": tr.qdd,
        "max_tip_error_mm": float(max(tip_w.max(initial=0), tip_t.max(initial=0))),
        "max_axis_error": float(max(ax_w.max(initial=0), ax_t.max(initial=0))),
        "max_deviation_between_samples_mm": dev_servo,
        "max_deviation_between_waypoints_mm": dev_wp,
        "max_deviation_between_waypoints_travel_mm": dev_wp_travel,
    }


def _waypoint_chord_deviation(kw, cell: Cell) -> tuple[float, float]:
    """Largest distance (mm, plate frame) between the path and the point under the nozzle
    midway between waypoints when the joints move linearly from waypoint to waypoint (what the
    waypoint-level URScript program does), over printing and over travel segments."""
    q = kw["q_waypoints"]
    if len(q) < 2:
        return 0.0, 0.0
    qm = 0.5 * (q[1:] + q[:-1])
    good = np.all(np.isfinite(qm), axis=1)
    if not good.any():
        return float("nan"), float("nan")
    pm = 0.5 * (kw["points"][1:] + kw["points"][:-1])[good]
    dev = _deviation_under_nozzle(qm[good], pm, cell)
    printing = ~kw["travel"][1:][good]
    return float(dev[printing].max(initial=0.0)), float(dev[~printing].max(initial=0.0))


def check_trajectory(plan: Plan) -> list[str]:
    """Re-validate the servo trajectory a robot run is about to send (the stored ``valid`` flag
    is not trusted).

    Checks the joints ``plan.q (k,6)`` as they will be streamed — one step per servo period
    ``1 / cell.servo_rate`` — against the cell: finite, inside the joint limits, joint speeds
    (the per-step jump over one period) and lookahead-smoothed accelerations within the limits,
    singularity margins above their hard minimums, the nozzle tip on the path at every sample
    (within 1e-3 mm), no link, plate or part collision with the hot end, extruder body or table
    (:func:`plan_clearance`), and the extruder events inside the trajectory with levels in
    [0, 1].

    Returns
    -------
    list of str
        One line per failed check; empty when the trajectory may be sent.
    """
    cell, q = plan.cell, np.asarray(plan.q, dtype=float)
    if q.ndim != 2 or q.shape[1] != 6 or len(q) < 2:
        return [f"servo trajectory: expected (k>=2, 6) joints, got {q.shape}"]
    bad = ~np.all(np.isfinite(q), axis=1)
    if bad.any():
        return [f"servo trajectory: {int(bad.sum())} samples not finite (first: {np.argmax(bad)})"]
    out = []
    lo, hi = cell.q_min, cell.q_max
    for j in np.flatnonzero(np.any((q < lo - 1e-9) | (q > hi + 1e-9), axis=0)):
        out.append(_limit_problem(q, int(j), cell))
    dt = np.full(len(q) - 1, 1.0 / cell.servo_rate)
    qd = np.diff(q, axis=0) / dt[:, None]
    out += _rate_problems(qd, smoothed_accel(qd, dt, cell), cell, " in the streamed trajectory")
    out += _margin_problems(singularity_margins(q, cell.robot), plan.times, plan.segment, cell)
    out += _tip_problems(plan)
    if not out:  # the link check needs a trajectory that passed the checks above
        stored = plan.report.get("clearance") or {}
        top = stored.get("plate_top_mm")
        top = float(top) if isinstance(top, int | float) else float(np.min(plan.points[:, 2]))
        kw = {f: getattr(plan, f) for f in ("points", "directions", "psi", "extrusion", "travel")}
        kw.update(layer=plan.layer, segment=plan.segment, fraction=plan.fraction, q=q)
        allowed = stored.get("platform_allowed") is True  # planned with --allow-collisions
        out += plan_clearance(kw, cell, top).problems(plan.times, allow_platform=allowed)
    ev, lv = np.asarray(plan.event_index), np.asarray(plan.event_level, dtype=float)
    if np.any((ev < 0) | (ev >= len(q))) or np.any(~np.isfinite(lv) | (lv < 0) | (lv > 1)):
        out.append("extruder events: an index outside the trajectory or a level outside [0, 1]")
    return out


def _tip_problems(plan: Plan) -> list[str]:
    seg, frac = np.asarray(plan.segment), np.asarray(plan.fraction, dtype=float)
    n, k = len(plan.points), len(plan.q)
    if seg.shape != (k,) or frac.shape != (k,) or np.any((seg < 0) | (seg > n - 2)):
        return ["servo trajectory: segment/fraction do not match the samples and waypoints"]
    p, d = plan.task_samples()
    tip, _ = constraint_errors(plan.q, p, d, plan.cell)
    far = tip > _TIP_TOL_MM
    if not far.any():
        return []
    return [
        f"nozzle tip off the path at {int(far.sum())} of {k} samples (first: {np.argmax(far)}, "
        f"{tip.max():.3g} mm)"
    ]
