"""Whole 5-axis programs for the table-table machine, safe to run: the tip path guaranteed
under linear interpolation of the five axes, start/end code from the machine profile, soft
limits, C unwinding, and the read-back verification of a written program.

The machine model, its kinematics, the bare one-move-per-point writer and the G-code reader are
in :mod:`curvelab.machine.gcode`; the profile (start/end code, limits, feeds) in
:mod:`curvelab.machine.profile`.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from curvelab.errors import InputError
from curvelab.machine.gcode import (
    TableTable,
    _feeds,
    inverse_kinematics,
    parse_gcode,
    part_to_table,
)

__all__ = [
    "TIP_TOL",
    "MAX_TURN_DEG",
    "PATH_BEGIN",
    "PATH_END",
    "tip_deviation",
    "split_moves",
    "write_program",
    "verify_program",
]

TIP_TOL = 0.05  # mm: largest distance of the interpolated tip from its straight segment
MAX_TURN_DEG = 2.0  # deg: largest nozzle turn within one written move
DEVIATION_SAMPLES = 16  # points per move at which the interpolated tip is checked

# ----------------------------------------------------------------------------------------------
# The tip path under linear interpolation of the five axes


def _to_machine(Q: np.ndarray, BC: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """``X = R(B, C) (q - c) + c`` elementwise; Q ``(..., 3)`` mm, BC ``(..., 2)`` deg."""
    b, c = np.radians(BC[..., 0]), np.radians(BC[..., 1])
    cb, sb, cc, sc = np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    v = Q - centre
    x1 = cc * v[..., 0] - sc * v[..., 1]
    y1 = sc * v[..., 0] + cc * v[..., 1]
    X = np.stack([cb * x1 + sb * v[..., 2], y1, -sb * x1 + cb * v[..., 2]], -1)
    return X + centre


def _tips(M: np.ndarray, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tips and nozzle vectors ``(..., 3)`` (part/table frame) of machine coordinates
    ``(..., 5)``: :func:`forward_kinematics` without the rotation matrices."""
    b, c = np.radians(M[..., 3]), np.radians(M[..., 4])
    cb, sb, cc, sc = np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    v = M[..., :3] - centre
    x1 = cb * v[..., 0] - sb * v[..., 2]
    z1 = sb * v[..., 0] + cb * v[..., 2]
    P = np.stack([cc * x1 + sc * v[..., 1], -sc * x1 + cc * v[..., 1], z1], -1) + centre
    N = np.stack([-sb * cc, sb * sc, cb], -1)
    return P, N


def tip_deviation(
    start, end, machine: TableTable = TableTable(), *, samples: int = DEVIATION_SAMPLES
) -> tuple[np.ndarray, np.ndarray]:
    """How far the tip leaves each move when the controller interpolates the axes linearly.

    Parameters
    ----------
    start, end : (m,5) machine coordinates (mm, deg) where each move starts and ends
    machine : TableTable (its rotation centre)
    samples : int, the move is checked at ``samples - 1`` evenly spaced interior points

    Returns
    -------
    deviation : (m,) mm, the largest distance of the interpolated tip from the straight
        segment between the tips at ``start`` and ``end`` (part frame)
    turn : (m,) deg, the angle the nozzle vector sweeps over the move (sum over the samples)
    """
    S = np.asarray(start, dtype=float).reshape(-1, 5)
    E = np.asarray(end, dtype=float).reshape(-1, 5)
    if S.shape != E.shape:
        raise InputError(f"end: {len(E)} moves for {len(S)} starts")
    if int(samples) < 2:
        raise InputError(f"samples: must be >= 2, got {samples}")
    cen = machine.centre
    t = np.arange(int(samples) + 1) / int(samples)
    dev = np.zeros(len(S))
    turn = np.zeros(len(S))
    step = max(1, 400_000 // len(t))
    for lo in range(0, len(S), step):  # chunks bound the (chunk, samples, 5) temporaries
        s, e = S[lo : lo + step], E[lo : lo + step]
        P, N = _tips(s[:, None, :] + t[None, :, None] * (e - s)[:, None, :], cen)
        a, d = P[:, :1, :], P[:, -1:, :] - P[:, :1, :]
        dd = np.einsum("mki,mki->mk", d, d)
        u = np.clip(np.einsum("mki,mki->mk", P - a, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
        off = P - a - u[..., None] * d
        dev[lo : lo + step] = np.sqrt(np.einsum("mki,mki->mk", off, off)).max(axis=1)
        cos = np.clip(np.einsum("mki,mki->mk", N[:, 1:], N[:, :-1]), -1.0, 1.0)
        turn[lo : lo + step] = np.degrees(np.arccos(cos)).sum(axis=1)
    return dev, turn


def _unwind(C: np.ndarray, travel: np.ndarray, turns: float, limits=None) -> np.ndarray:
    """Multiples of 360 deg added to C from each travel on, so that |C| stays within
    ``turns`` turns at every travel (C unwinds while the nozzle is not printing).

    With ``limits`` (C's travel, deg), a printing run that would still leave them from the
    unwound start (a run can wind several turns: every loop around a hole is one, and a nozzle
    near vertical adds more) starts instead at the whole turn that centres it in the limits."""
    off = np.zeros(len(C))
    shift = 0.0
    starts = np.flatnonzero(travel)
    ends = np.r_[starts[1:], len(C)]
    for i, j in zip(starts, ends, strict=True):
        c = C[i] + shift
        if abs(c) > 360.0 * turns:
            shift -= 360.0 * round(c / 360.0)
        if limits is not None:
            lo, hi = C[i:j].min() + shift, C[i:j].max() + shift
            if lo < limits[0] or hi > limits[1]:
                shift += 360.0 * round((0.5 * (limits[0] + limits[1]) - 0.5 * (lo + hi)) / 360.0)
        off[i:] = shift
    return off


def _subdivide(Q0, Q1, S, M1, k, machine):
    """Written moves for segments ``q0 -> q1`` split into ``k`` pieces each: end points on the
    segment, B and C linear from ``S`` to ``M1``; rounded as written. Returns the move ends
    ``(sum k, 5)``, the segment of each move and its fraction of the segment."""
    seg = np.repeat(np.arange(len(k)), k)
    first = np.cumsum(k) - k
    s = (np.arange(len(seg)) - first[seg] + 1) / k[seg]
    BC = S[seg, 3:] + s[:, None] * (M1[seg, 3:] - S[seg, 3:])
    X = _to_machine(Q0[seg] + s[:, None] * (Q1[seg] - Q0[seg]), BC, machine.centre)
    W = np.column_stack([np.round(X, machine.decimals), np.round(BC, machine.angle_decimals)])
    return W, seg, s, first


def split_moves(
    Q,
    M,
    machine: TableTable = TableTable(),
    *,
    tol: float = TIP_TOL,
    max_turn_deg: float = MAX_TURN_DEG,
    reset_c=None,
    samples: int = DEVIATION_SAMPLES,
    max_rounds: int = 30,
) -> dict:
    """Split the moves between consecutive machine poses so that the tip stays on its path.

    Parameters
    ----------
    Q : (n,3) mm, intended tip positions (table frame)
    M : (n,5) mm/deg, machine coordinates of each (from :func:`inverse_kinematics`, C
        unwound or not)
    machine : TableTable
    tol : float, mm, largest tip distance from the segment ``Q[i-1] -> Q[i]``
    max_turn_deg : float, deg, largest nozzle turn within one written move
    reset_c : (n,) deg or None; where finite, C is set to this value (``G92``) before the move
        into point i, which then starts there
    samples : int, see :func:`tip_deviation`
    max_rounds : int, refinement rounds before giving up

    Returns
    -------
    dict: ``M (w,5)`` written move ends (rounded), ``start (w,5)`` where each starts,
    ``source (w,)`` the toolpath point each move leads to, ``fraction (w,)`` how far along its
    segment it ends, ``deviation (w,)`` mm and ``turn (w,)`` deg per move (0 for the first),
    ``pieces (n,)`` moves per segment. Move 0 reaches point 0 from wherever the machine is.
    """
    Q = np.asarray(Q, dtype=float).reshape(-1, 3)
    M = np.asarray(M, dtype=float).reshape(-1, 5)
    if len(Q) != len(M):
        raise InputError(f"M: {len(M)} poses for {len(Q)} points")
    if not (tol > 0 and max_turn_deg > 0):
        raise InputError(f"tol, max_turn_deg: must be > 0, got {tol}, {max_turn_deg}")
    if tol < 20 * 10.0 ** (-machine.decimals):
        raise InputError(f"tol: {tol} mm is below 20 written digits ({machine.decimals} decimals)")
    n = len(M)
    S = np.vstack([M[:1], M[:-1]])  # where the move into each point starts
    if reset_c is not None:
        rc = np.asarray(reset_c, dtype=float)
        S[:, 4] = np.where(np.isfinite(rc), rc, S[:, 4])
    Q0 = np.vstack([Q[:1], Q[:-1]])
    k = np.ones(n, dtype=np.int64)
    for _ in range(max_rounds):
        W, seg, frac, first = _subdivide(Q0, Q, S, M, k, machine)
        start = np.vstack([W[:1], W[:-1]])
        start[first, 4] = np.round(S[:, 4], machine.angle_decimals)  # a G92 reset lands here
        dev, turn = tip_deviation(start, W, machine, samples=samples)
        dev[0] = turn[0] = 0.0
        # deviation ~ step^2; the 1 % margin covers the tip between the samples (a parabola
        # peaks at most 1/samples^2 of its height above its nearest sample: 0.4 % at 16)
        need = np.maximum(np.sqrt(dev / (0.99 * tol)), turn / (0.99 * max_turn_deg))
        worst = np.zeros(n)
        np.maximum.at(worst, seg, need)
        bad = worst > 1.0
        if not bad.any():
            return {
                "M": W,
                "start": start,
                "source": seg,
                "fraction": frac,
                "deviation": dev,
                "turn": turn,
                "pieces": k,
            }
        k = np.where(bad, np.maximum(k + 1, np.ceil(k * worst * 1.1)).astype(np.int64), k)
    raise InputError(
        f"tol: {int(bad.sum())} moves still leave the path by more than {tol} mm after "
        f"{max_rounds} rounds of splitting (first: point {int(np.flatnonzero(bad)[0])})"
    )


# ----------------------------------------------------------------------------------------------
# Whole programs: start code, split moves, end code; and their verification

PATH_BEGIN = "; curvelab path begin"
PATH_END = "; curvelab path end"


def write_program(
    tp,
    profile,
    *,
    up=(0.0, 0.0, 1.0),
    floor: float = 0.0,
    tol: float = TIP_TOL,
    max_turn_deg: float = MAX_TURN_DEG,
    singular_deg: float | None = None,
    collisions: int = 0,
    allow_collisions: bool = False,
    split: bool = True,
    header: str = "",
) -> tuple[str, dict]:
    """A complete G-code program for a :class:`~curvelab.toolpath.Toolpath` on a machine profile.

    Parameters
    ----------
    tp : Toolpath (part frame, mm)
    profile : :class:`~curvelab.machine.profile.MachineProfile` (machine, feeds, start/end code,
        units, C unwinding)
    up, floor : the part's build direction and platform height along it (:func:`part_to_table`)
    tol : float, mm — largest distance of the interpolated tip from its straight segment
    max_turn_deg : float, deg — largest nozzle turn within one written move
    singular_deg : float, deg, optional — overrides ``profile.machine.singular_deg``
    collisions : int — collision points of the toolpath (from the collision check)
    allow_collisions : bool — write even when ``collisions > 0``
    split : bool — split moves (False: one move per toolpath point, to show what splitting
        buys; the summary still reports the true deviation)
    header : str — extra comment lines

    Returns
    -------
    text : str — the program: comments, units, start code, ``PATH_BEGIN``, the moves (the
        first point reached and the last one left along the nozzle axis from
        ``profile.approach_mm`` away), ``PATH_END``, end code
    summary : dict — lines, moves, moves_split (moves added by splitting), worst tip deviation
        (mm) and turn (deg) over all moves, largest nozzle-vector error at the toolpath points
        (deg, from holding C near +z), axis ranges, C turns and unwinds, print time (s, from
        the written feeds, no acceleration) and the part of it the tip path alone needs

    Raises
    ------
    InputError
        collisions without ``allow_collisions``; a move outside an axis limit (names the axis,
        the limit, the first line and toolpath point).
    """
    if collisions and not allow_collisions:
        raise InputError(
            f"toolpath: {int(collisions)} collision points; G-code not written "
            "(allow_collisions=True / --allow-collisions writes it anyway)"
        )
    machine = profile.machine
    if singular_deg is not None:
        machine = replace(machine, singular_deg=float(singular_deg))
    if len(tp.points) == 0:
        raise InputError("toolpath: no points")
    Q, N, M, E, travel, reset, pid, unwinds = _program_poses(tp, profile, machine, up, floor)
    n = len(tp.points)
    if split:
        sp = split_moves(Q, M, machine, tol=tol, max_turn_deg=max_turn_deg, reset_c=reset)
    else:  # one move per point; the deviation is still measured
        sp = split_moves(Q, M, machine, tol=math.inf, max_turn_deg=math.inf, reset_c=reset)
    W, start, src, frac = sp["M"], sp["start"], sp["source"], sp["fraction"]
    prev = np.maximum(src - 1, 0)
    Ew = E[prev] + frac * (E[src] - E[prev])
    tr = travel[src]
    Qw = Q[prev] + frac[:, None] * (Q[src] - Q[prev])
    tip = np.r_[0.0, np.linalg.norm(np.diff(Qw, axis=0), axis=1)]
    unit = 25.4 if profile.units == "inch" else 1.0
    dMw = W - start
    dMw[:, :3] /= unit
    feeds = np.where(
        tr,
        _feeds(machine, profile.travel_feed, tip, dMw, unit=unit),
        _feeds(machine, profile.print_feed, tip, dMw, unit=unit),
    )
    lines, move_line = _program_lines(profile, machine, W, Ew, tr, feeds, sp, reset, header)
    _check_program_limits(W, machine, move_line, pid[src])
    ends = frac == 1.0
    _, Nw = _tips(W[ends], machine.centre)
    dir_err = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", Nw, _unit(N[src[ends]])), -1, 1)))
    summary = {
        "lines": len(lines),
        "moves": len(W),
        "points": n,
        "moves_split": len(W) - len(M),
        "segments_split": int((sp["pieces"] > 1).sum()),
        "worst_tip_deviation_mm": float(sp["deviation"].max()),
        "worst_turn_deg": float(sp["turn"].max()),
        "max_direction_error_deg": float(dir_err.max()),
        "axis_ranges": {
            a: [float(W[:, k].min()), float(W[:, k].max())] for k, a in enumerate(machine.axes)
        },
        "c_turns": float(np.abs(W[:, 4]).max() / 360.0),
        "c_unwinds": unwinds,
        "print_time_s": _program_seconds(machine, feeds, dMw),
        # the same moves if only the tip path counted: the rest is rotation at rotary_feed
        "print_time_tip_only_s": float(
            60.0 * (tip / np.where(tr, profile.travel_feed, profile.print_feed)).sum()
        ),
        "tol_mm": float(tol),
        "max_turn_deg": float(max_turn_deg),
        "singular_deg": float(machine.singular_deg),
        "split": bool(split),
        "units": profile.units,
        "feed_mode": machine.feed_mode,
        "collisions": int(collisions),
    }
    return "\n".join(lines) + "\n", summary


def _program_poses(tp, profile, machine, up, floor):
    """Tips ``Q``, nozzle vectors ``N`` (table frame), machine poses ``M`` (C unwound), E,
    travel flags, ``G92`` C resets (or None), toolpath point of each pose and the number of
    unwinds; with the approach and departure poses when ``profile.approach_mm > 0``."""
    R, t = part_to_table(up, floor)
    Q = np.asarray(tp.points, dtype=float) @ R.T + t
    N = np.asarray(tp.directions, dtype=float) @ R.T
    M = inverse_kinematics(Q, N, machine, check_limits=False)
    n = len(M)
    travel = np.asarray(tp.travel, bool).copy()
    travel[0] = True
    E = np.asarray(tp.extrusion, dtype=float)
    reset, unwinds = None, 0
    if profile.c_unwind != "none":
        off = _unwind(M[:, 4], travel, profile.c_unwind_turns, machine.limits[4])
        jumps = 1 + np.flatnonzero(np.diff(off) != 0)
        unwinds = len(jumps)
        if profile.c_unwind == "reset":
            reset = np.full(n, np.nan)
            reset[jumps] = M[jumps - 1, 4] + off[jumps]  # the previous C, renumbered
        M[:, 4] += off
    pid = np.arange(n)
    lift = float(profile.approach_mm)
    if lift > 0:  # reach the first point and leave the last along the nozzle axis
        Ma, Md = M[0] + [0, 0, lift, 0, 0], M[-1] + [0, 0, lift, 0, 0]
        Qa, Qd = _tips(np.array([Ma, Md]), machine.centre)[0]
        M, Q, N = np.vstack([Ma, M, Md]), np.vstack([Qa, Q, Qd]), np.vstack([N[:1], N, N[-1:]])
        E, travel, pid = np.r_[E[0], E, E[-1]], np.r_[True, travel, True], np.r_[0, pid, n - 1]
        reset = None if reset is None else np.r_[np.nan, reset, np.nan]
    return Q, N, M, E, travel, reset, pid, unwinds


def _unit(V: np.ndarray) -> np.ndarray:
    return V / np.linalg.norm(V, axis=1, keepdims=True)


def _program_lines(profile, machine, W, Ew, tr, feeds, sp, reset, header):
    """The program's text lines and the line number (1-based) of each move."""
    ax, ex = machine.axes, machine.extruder
    inch = profile.units == "inch"
    unit = 25.4 if inch else 1.0
    inv = machine.feed_mode == "inverse_time"
    pre = [f"; curvelab 5-axis G-code, table-table {''.join(ax)}: {profile.name}"]
    pre += [f"; {line}" for line in header.splitlines()]
    pre += [
        f"; rotation centre {tuple(float(v) for v in machine.rotation_centre)} mm; "
        f"feed mode {machine.feed_mode}; C unwind {profile.c_unwind}",
        "G20 ; inches" if inch else "G21 ; millimetres",
        "G90 ; absolute axes",
        "M83 ; relative extrusion" if machine.relative_e else "M82 ; absolute extrusion",
        *profile.start_lines(),
        PATH_BEGIN,
        "G93 ; inverse-time feed" if inv else "G94 ; feed per minute",
        f"G92 {ex}{Ew[0] / unit:.6f}",
    ]
    fx = f"{{:.{machine.decimals + (2 if inch else 0)}f}}"  # inch: the same resolution in mm
    fa = f"{{:.{machine.angle_decimals}f}}"
    fmt = " ".join(f"{a}{fx if k < 3 else fa}" for k, a in enumerate(ax))
    Ww = W.copy()
    Ww[:, :3] /= unit
    Ev = np.round(Ew / unit, 6)
    if machine.relative_e:  # differences of the written values: their sum does not drift
        Ev = np.r_[Ev[0], np.diff(Ev)]
    rows = Ww.tolist()
    first = np.cumsum(sp["pieces"]) - sp["pieces"]
    resets = {}
    if reset is not None:
        for i in np.flatnonzero(np.isfinite(reset)):
            resets[int(first[i])] = f"G92 {ax[4]}{reset[i]:.{machine.angle_decimals}f}"
    body, move_line = [], np.empty(len(W), dtype=np.int64)
    base = len(pre) + 1
    for j in range(len(W)):
        if j in resets:
            body.append(resets[j] + " ; unwind C (no motion)")
        coords = fmt.format(*rows[j])
        move_line[j] = base + len(body)
        if tr[j]:
            body.append(f"G0 {coords}" if j == 0 or inv else f"G0 {coords} F{feeds[j]:.7g}")
        else:
            body.append(f"G1 {coords} {ex}{Ev[j]:.6f} F{feeds[j]:.7g}")
    post = [PATH_END, *(["G94 ; feed per minute"] if inv else []), *profile.end_lines()]
    return pre + body + post, move_line


def _check_program_limits(W, machine, move_line, src) -> None:
    for k, (lo, hi) in enumerate(machine.limits):
        out = np.flatnonzero((W[:, k] < lo - 1e-9) | (W[:, k] > hi + 1e-9))
        if len(out):
            j = int(out[0])
            a = machine.axes[k]
            raise InputError(
                f"machine limits: {len(out)} moves outside {a} [{lo:g}, {hi:g}] (first: line "
                f"{int(move_line[j])}, toolpath point {int(src[j])}, {a}={W[j, k]:.4f})"
            )


def _program_seconds(machine, feeds, dMw) -> float:
    """Seconds the controller takes for the written moves at their F words (no acceleration)."""
    if machine.feed_mode == "inverse_time":
        minutes = np.where(feeds < 1e8, 1.0 / feeds, 0.0)
        return float(60.0 * minutes.sum())
    # effective and plain: the controller spreads F over the combined axis distance
    return float(60.0 * (np.linalg.norm(dMw, axis=1) / feeds).sum())


def verify_program(
    text: str,
    tp,
    profile,
    *,
    up=(0.0, 0.0, 1.0),
    floor: float = 0.0,
    tol: float = TIP_TOL,
    angle_tol_deg: float | None = None,
    samples: int = DEVIATION_SAMPLES,
) -> dict:
    """Read a written program back and compare it with its toolpath.

    The moves between ``PATH_BEGIN`` and ``PATH_END`` (all moves if the markers are missing)
    are parsed with :func:`parse_gcode` and taken to the part frame by forward kinematics.
    Each toolpath point must be reached, in order, by a move within ``tol`` (its nozzle vector
    within ``angle_tol_deg``, default ``singular_deg + 0.01``; its E within ``tol``; G0 exactly
    where the toolpath travels); every other move must end within ``tol`` of the segment it
    splits, or, before the first point and after the last, differ from it in Z only (the
    approach along the nozzle axis); and the interpolated tip of every move must stay within
    ``tol`` of its segment.

    Returns
    -------
    dict: ``ok`` and the numbers behind it — moves, points, unmatched points, the largest
    point / direction / E errors at the matched moves, travel mismatches, split moves off
    their segment, the worst tip deviation (mm) and turn (deg), moves outside the limits.
    """
    machine = profile.machine
    ang = machine.singular_deg + 0.01 if angle_tol_deg is None else float(angle_tol_deg)
    g = parse_gcode(text, machine)
    lines = text.splitlines()
    if PATH_BEGIN in lines and PATH_END in lines:
        lo, hi = lines.index(PATH_BEGIN) + 1, lines.index(PATH_END) + 1
        keep = (g["line"] > lo) & (g["line"] < hi)
        g = {k: v[keep] for k, v in g.items()}
    R, t = part_to_table(up, floor)
    Pm, Nm = _tips(g["M"], machine.centre)
    W, WN = (Pm - t) @ R, Nm @ R
    P = np.asarray(tp.points, dtype=float)
    N = _unit(np.asarray(tp.directions, dtype=float))
    match = _match_points(W, WN, P, N, tol)
    found = match >= 0
    m = match[found]
    perr = np.linalg.norm(W[m] - P[found], axis=1)
    derr = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", WN[m], N[found]), -1, 1)))
    eerr = np.abs(g["E"][m] - np.asarray(tp.extrusion, dtype=float)[found])
    trav = np.asarray(tp.travel, bool)[found]
    trav_bad = int((g["rapid"][m][1:] != trav[1:]).sum()) if len(m) > 1 else 0
    off_seg, far, approach = 0, 0.0, 0
    if found.all() and len(m):
        other = np.setdiff1d(np.arange(len(W)), m)
        seg = np.searchsorted(m, other)  # the segment (seg-1 -> seg) each split move lies on
        inside = (seg > 0) & (seg < len(m))
        # before the first point and after the last: only along its nozzle axis (machine Z)
        ref = g["M"][np.where(seg == 0, m[0], m[-1])[~inside]]
        axial = np.abs(g["M"][other[~inside]] - ref)[:, [0, 1, 3, 4]].max(axis=1, initial=0)
        approach = int((~inside).sum())
        off_seg = int((axial > 1e-6).sum())
        a, b = P[seg[inside] - 1], P[seg[inside]]
        d = _segment_distance(W[other[inside]], a, b)
        far = float(d.max()) if len(d) else 0.0
        off_seg += int((d > tol).sum())
    ok_start = np.all(np.isfinite(g["start"]), axis=1)
    ok_start[:1] = False
    dev, turn = tip_deviation(g["start"][ok_start], g["M"][ok_start], machine, samples=samples)
    limits = 0
    for k, (lo_, hi_) in enumerate(machine.limits):
        limits += int(((g["M"][:, k] < lo_ - 1e-9) | (g["M"][:, k] > hi_ + 1e-9)).sum())
    res = {
        "moves": len(W),
        "points": len(P),
        "unmatched_points": int((~found).sum()),
        "max_point_error_mm": float(perr.max()) if len(perr) else 0.0,
        "max_direction_error_deg": float(derr.max()) if len(derr) else 0.0,
        "max_extrusion_error_mm": float(eerr.max()) if len(eerr) else 0.0,
        "travel_mismatches": trav_bad,
        "approach_moves": approach,
        "split_moves_off_segment": off_seg,
        "max_split_distance_mm": far,
        "worst_tip_deviation_mm": float(dev.max()) if len(dev) else 0.0,
        "worst_turn_deg": float(turn.max()) if len(turn) else 0.0,
        "moves_outside_limits": limits,
    }
    res["ok"] = bool(
        res["unmatched_points"] == 0
        and res["max_direction_error_deg"] <= ang
        and res["max_extrusion_error_mm"] <= tol
        and trav_bad == 0
        and off_seg == 0
        and res["worst_tip_deviation_mm"] <= tol
        and limits == 0
    )
    return res


def _segment_distance(X, A, B) -> np.ndarray:
    d = B - A
    dd = np.einsum("ij,ij->i", d, d)
    u = np.clip(np.einsum("ij,ij->i", X - A, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    return np.linalg.norm(X - A - u[:, None] * d, axis=1)


_SAME_POINT_MM = 1e-3  # tips closer than this are one point to the matching (digits: 1e-4)


def _match_points(W, WN, P, N, tol) -> np.ndarray:
    """For each toolpath point, in order, the written move that reaches it: the first run of
    consecutive moves within ``tol`` after the previous match; of its members as close as the
    closest (within ``_SAME_POINT_MM``, the written digits) the one with the closest nozzle
    vector. -1 where none is found (and for every later point)."""
    match = np.full(len(P), -1, dtype=np.int64)
    Wl, Pl = W.tolist(), P.tolist()
    t2, m, j = tol * tol, len(Wl), 0

    def d2(jj, p):
        w = Wl[jj]
        return (w[0] - p[0]) ** 2 + (w[1] - p[1]) ** 2 + (w[2] - p[2]) ** 2

    for i, p in enumerate(Pl):
        while j < m and d2(j, p) > t2:
            j += 1
        if j == m:
            break
        run = [j]
        while run[-1] + 1 < m and d2(run[-1] + 1, p) <= t2:
            run.append(run[-1] + 1)
        r = np.array(run)
        dist = np.sqrt([d2(jj, p) for jj in run])
        near = r[dist <= dist.min() + _SAME_POINT_MM]  # a turn on the spot: all of its moves
        best = near[np.argmax(WN[near] @ N[i])] if len(near) > 1 else near[0]
        match[i] = int(best)
        j = int(best) + 1
    return match
