"""The robot plan's timing model: per-segment generalised lengths and nominal speeds,
trapezoidal profiles with junction speeds and stops, sampling at the servo period, the
acceleration seen through the servoJ lookahead window, and the plan's duration explained
against the toolpath's feed-rate model.

Pure functions of the path and the cell: no inverse kinematics (that is
:mod:`curvelab.machine.planning`, which calls these).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from curvelab.machine.cell import Cell
from curvelab.toolpath import Toolpath, ToolpathParams, print_time

__all__ = ["accel_window", "smoothed_accel"]


@dataclass(frozen=True)
class _Path:
    """Per-segment quantities of the timing model (all (n-1,) except ``stop``/``deflection``)."""

    ell: np.ndarray  # generalised mm: max(length, rotation_radius * turn)
    vnom: np.ndarray  # mm/s nominal speed (feed or travel)
    stop: np.ndarray  # (n-2,) bool: the extruder switches at the junction
    deflection: np.ndarray  # (n-2,) rad between consecutive segments
    dwell: np.ndarray  # bool: extrudes without moving


def _path_segments(pts, dirs, psi, E, travel, cell: Cell) -> _Path:
    n = len(pts)
    dp = np.diff(pts, axis=0)
    L = np.linalg.norm(dp, axis=1)
    theta = np.arccos(np.clip(np.sum(dirs[:-1] * dirs[1:], axis=1), -1, 1))
    turns = [cell.rotation_radius * theta, cell.rotation_radius * np.abs(np.diff(psi))]
    ell = np.maximum.reduce([L, *turns, np.full(n - 1, 1e-9)])
    extruding = ~travel[1:]
    vnom = np.where(extruding, cell.feed_rate, cell.travel_rate)
    tan = np.where(L[:, None] > 1e-9, dp / np.maximum(L, 1e-300)[:, None], 0.0)
    if n > 2:
        cosb = np.clip(np.sum(tan[:-1] * tan[1:], axis=1), -1, 1)
        deflection = np.where((L[:-1] > 1e-9) & (L[1:] > 1e-9), np.arccos(cosb), np.pi)
        stop = extruding[:-1] != extruding[1:]
    else:
        deflection, stop = np.zeros(0), np.zeros(0, dtype=bool)
    dwell = (np.diff(E) > 1e-12) & (ell <= 1e-6)
    return _Path(ell=ell, vnom=vnom, stop=stop, deflection=deflection, dwell=dwell)


def _segment_profile(ell, v0, v1, vc, a):  # all (n-1,) arrays
    """Trapezoidal speed profile per segment: returns (vp, ta, tc, td, da, dc)."""
    vp = np.minimum(vc, np.sqrt(np.maximum((2 * a * ell + v0**2 + v1**2) / 2, 0.0)))
    vp = np.maximum(vp, np.maximum(v0, v1))
    da = (vp**2 - v0**2) / (2 * a)
    dd = (vp**2 - v1**2) / (2 * a)
    dc = np.maximum(ell - da - dd, 0.0)
    ta = (vp - v0) / a
    td = (vp - v1) / a
    with np.errstate(divide="ignore", invalid="ignore"):
        tc = np.where(vp > 0, dc / vp, 0.0)
    return vp, ta, tc, td, da, dc


def _timing(seg_len, vcap, acc, stop, deflection, cell: Cell):
    """Junction speeds (forward/backward passes) and per-segment trapezoid parameters.

    ``vcap`` (n-1,) speed caps and ``acc`` (n-1,) accelerations per segment, generalised mm.
    """
    n = len(seg_len) + 1
    vj = np.zeros(n)
    if n > 2:
        cb = np.cos(deflection / 2)
        a_j = np.minimum(acc[:-1], acc[1:])
        with np.errstate(divide="ignore", invalid="ignore"):
            vdev = np.sqrt(a_j * cell.junction_deviation * cb / np.maximum(1 - cb, 1e-300))
        vj[1:-1] = np.minimum(np.minimum(vcap[:-1], vcap[1:]), vdev)
        vj[1:-1] = np.where(stop, 0.0, vj[1:-1])
    reach = 2 * acc * seg_len
    for i in range(1, n):
        vj[i] = min(vj[i], np.sqrt(vj[i - 1] ** 2 + reach[i - 1]))
    for i in range(n - 2, -1, -1):
        vj[i] = min(vj[i], np.sqrt(vj[i + 1] ** 2 + reach[i]))
    v0 = vj[:-1]
    prof = _segment_profile(seg_len, v0, vj[1:], vcap, acc)
    vp, ta, tc, td, da, dc = prof
    return v0, prof, ta + tc + td


def _sample_segments(t, cum, v0, prof, acc, seg_len):
    """Segment index and fraction (0..1) of the path at times ``t``."""
    vp, ta, tc, td, da, dc = prof
    i = np.clip(np.searchsorted(cum, t, side="right") - 1, 0, len(seg_len) - 1)
    tau = np.clip(t - cum[i], 0.0, None)
    ta_, tc_, vp_, v0_, a = ta[i], tc[i], vp[i], v0[i], acc[i]
    s1 = v0_ * tau + 0.5 * a * tau**2
    s2 = da[i] + vp_ * (tau - ta_)
    t3 = np.minimum(tau - ta_ - tc_, td[i])
    s3 = da[i] + dc[i] + vp_ * t3 - 0.5 * a * t3**2
    s = np.where(tau < ta_, s1, np.where(tau < ta_ + tc_, s2, s3))
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(seg_len[i] > 0, np.clip(s / seg_len[i], 0.0, 1.0), 1.0)
    return i, f


def accel_window(cell: Cell) -> int:
    """Servo steps over which joint accelerations are measured: the servoJ lookahead time."""
    return max(1, int(round(cell.lookahead_time * cell.servo_rate)))


def smoothed_accel(qd, dts, cell: Cell):
    """Joint accelerations (k-2, 6) of the servo stream as the controller executes it.

    servoJ smooths its targets over ``lookahead_time``; a polyline toolpath has a velocity jump
    at every vertex, whose per-step difference quotient (jump / servo period) is no motion the
    arm makes. The velocities ``qd (k-1, 6)`` rad/s (steps ``dts (k-1,)`` s) are averaged over
    the lookahead window (a centred moving average) before differencing, so a jump dv counts as
    dv / lookahead_time, while smooth accelerations are unchanged. The raw per-step value is
    reported as well (``max_step_accel_deg_s2``).
    """
    if len(qd) < 2:
        return np.zeros((0, 6))
    m = accel_window(cell)
    if m > 1 and len(qd) > m:
        c = np.cumsum(np.vstack([np.zeros((1, 6)), np.nan_to_num(qd)]), axis=0)
        lo = np.clip(np.arange(len(qd)) - m // 2, 0, len(qd))
        hi = np.clip(lo + m, 0, len(qd))
        lo = hi - m
        qd = (c[hi] - c[lo]) / m
    return np.diff(qd, axis=0) / dts[1:, None]


def _time_breakdown(toolpath: Toolpath, path: _Path, E, duration: float, cell: Cell) -> dict:
    """The plan's duration explained against the toolpath's feed-rate model, in layers.

    ``feed_time_s`` is :func:`~curvelab.toolpath.print_time` of the toolpath with the cell's
    feeds (printing length / ``cell.feed_rate`` + travel length / ``cell.travel_rate``). Each
    later model adds one thing, and the difference to the one before is its share (s):

    - ``nozzle_turns``: segments in generalised mm ``max(length, rotation_radius * turn)`` at
      the same feeds (the nozzle turning faster than the path moves);
    - ``accelerations``: the trapezoidal profiles, junction speeds and stops where the
      extruder switches (``cell.path_accel``), no other limit;
    - ``extruder``: and each segment's speed capped so the extruder rate stays within its
      full scale (``cell.extruder_full_scale``);
    - ``joint_limits``: the rest, up to the planned ``duration`` (s): the slow-down passes for
      the joint speed and acceleration limits (with their 2% margin and neighbour smoothing).

    Cheap: three timing passes over the segments, no inverse kinematics.
    """
    params = ToolpathParams(print_speed=cell.feed_rate, travel_speed=cell.travel_rate)
    feed = print_time(toolpath, params)["total_s"]
    turns = float(np.sum(path.ell / path.vnom))
    acc = np.full(len(path.ell), cell.path_accel)
    _, _, dur = _timing(path.ell, path.vnom, acc, path.stop, path.deflection, cell)
    nominal = float(np.sum(dur))
    with np.errstate(divide="ignore", invalid="ignore"):
        cap = np.where(
            path.dwell | (np.diff(E) <= 0),
            np.inf,
            cell.extruder_full_scale * path.ell / np.diff(E),
        )
    _, _, dur = _timing(path.ell, np.minimum(path.vnom, cap), acc, path.stop, path.deflection, cell)
    extruder = float(np.sum(dur))
    return {
        "feed_time_s": feed,
        "feed_rates_mm_s": {"print": cell.feed_rate, "travel": cell.travel_rate, "from": "cell"},
        "time_added_s": {  # rounded to the microsecond: no -0.0 from round-off
            k: round(v, 6) + 0.0
            for k, v in (
                ("nozzle_turns", turns - feed),
                ("accelerations", nominal - turns),
                ("extruder", extruder - nominal),
                ("joint_limits", duration - extruder),
            )
        },
    }
