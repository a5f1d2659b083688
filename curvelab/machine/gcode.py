"""5-axis G-code for a table–table printer: XYZ + B (tilt) + C (rotation) (DESIGN.md "Machines").

Takes a :class:`~curvelab.toolpath.Toolpath` (part frame, mm, unit nozzle vectors) and a
:class:`TableTable` machine (or a :class:`~curvelab.machine.profile.MachineProfile`, which adds
start/end code, feeds, temperatures and C unwinding); gives G-code text, and reads it back.

Kinematics. The nozzle is fixed and points along machine +z; the table turns the part so that
the nozzle vector n of each point comes to +z. A part point p goes to machine coordinates
``X = R(B, C) (p - c) + c`` with ``R(B, C) = R_y(B) R_z(C)`` (C turns the part about its own z,
then B tilts the C table about machine y; both right-handed, degrees in the G-code) and ``c``
the rotation centre, the point where the two axes meet (part frame = machine frame at
B = C = 0). ``R(B, C) n = +z`` for ``B = -acos(n_z)``, ``C = -atan2(n_y, n_x)``, and for the
second solution ``(-B, C + 180 deg)``. Along the path the solution nearer the previous one is
taken and C is unwrapped (never jumps by 360 deg). Where n is within ``singular_deg`` of +z
(C is ill-defined there) C is held at its previous value and B is the tilt that brings n
closest to +z with that C, so the nozzle vector is off by less than ``singular_deg`` there
(default 0.5 deg) and C does not swing.

Tip path (:mod:`curvelab.machine.program`). A controller moves all five axes linearly from one
line to the next; the tip then leaves the straight segment between the two intended tip positions
(by ``r (1 - cos(dC/2))`` for a turn dC at distance r from the C axis). Each move is split into
k pieces whose end points lie on the segment, with B and C linear in between, k chosen so that
the interpolated tip (forward kinematics of densely sampled axis values) stays within ``tol``
of the segment and the nozzle turns at most ``max_turn_deg`` per line.
``program.tip_deviation`` measures this for any program, ``program.verify_program`` reads a written
program back and compares it with its toolpath.

Feed. The deposition rate is set by the tip's speed over the part, so the time of a move is its
tip path length over the feed rate. ``feed_mode``: ``"inverse_time"`` writes G93 and
``F = 1 / minutes`` per move; ``"effective"`` writes, per move, the feed that makes a
controller which spreads F over all five axes (mm and degrees together, as Marlin and
RepRapFirmware do) take that time; ``"plain"`` writes the feed as is. Rotary moves with (almost)
no tip motion get the time their largest angle needs at ``rotary_feed`` deg/min.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from curvelab.errors import InputError

__all__ = [
    "TableTable",
    "part_to_table",
    "rotation",
    "inverse_kinematics",
    "forward_kinematics",
    "toolpath_gcode",
    "parse_gcode",
    "gcode_to_toolpath",
    "FEED_MODES",
    "SINGULAR_DEG",
]

FEED_MODES = ("inverse_time", "effective", "plain")
SINGULAR_DEG = 0.5  # deg: C is held inside this cone about +z (nozzle-vector error below it)
_INF = (-math.inf, math.inf)


@dataclass(frozen=True, kw_only=True)
class TableTable:
    """A table–table 5-axis machine. Lengths mm, angles degrees, feeds mm/min or deg/min.

    ``axes`` are the letters of X, Y, Z, tilt, rotation (Open5x-style machines: ``U``/``V`` for
    the rotary axes); ``limits`` the (low, high) travel of each, in that order.
    """

    axes: tuple = ("X", "Y", "Z", "B", "C")
    extruder: str = "E"
    rotation_centre: tuple = (0.0, 0.0, 0.0)  # where the B and C axes meet, mm
    limits: tuple = (_INF, _INF, _INF, (-120.0, 120.0), _INF)
    singular_deg: float = SINGULAR_DEG  # n within this of +z: C is held (module docstring)
    feed_mode: str = "effective"
    rotary_feed: float = 3600.0  # deg/min, for moves that are (almost) rotation only
    relative_e: bool = False  # M83 (relative E) instead of M82 (absolute)
    decimals: int = 6  # mm digits
    angle_decimals: int = 7  # degree digits

    def __post_init__(self):
        if len(self.axes) != 5 or not all(
            isinstance(a, str) and re.fullmatch(r"[A-Z]", a) for a in self.axes
        ):
            raise InputError(f"axes: expected 5 single capital letters, got {self.axes!r}")
        if len(set(self.axes) | {self.extruder}) != 6 or not re.fullmatch(r"[A-Z]", self.extruder):
            raise InputError(
                f"extruder: expected a capital letter not among the axes, got {self.extruder!r}"
            )
        if set(self.axes + (self.extruder,)) & {"G", "M", "F", "N", "T", "S", "P"}:
            raise InputError(f"axes: letters G M F N T S P are taken, got {self.axes!r}")
        c = np.asarray(self.rotation_centre, dtype=float)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise InputError(
                f"rotation_centre: expected 3 finite numbers, got {self.rotation_centre!r}"
            )
        if len(self.limits) != 5 or any(
            len(lim) != 2 or not lim[0] < lim[1] for lim in self.limits
        ):
            raise InputError(
                f"limits: expected 5 (low, high) pairs with low < high, got {self.limits!r}"
            )
        if self.feed_mode not in FEED_MODES:
            raise InputError(
                f"feed_mode: expected one of {', '.join(FEED_MODES)}, got {self.feed_mode!r}"
            )
        if not (self.rotary_feed > 0 and 0 < self.singular_deg < 90):
            raise InputError("rotary_feed must be > 0 and singular_deg in (0, 90)")
        if not (0 <= self.decimals <= 12 and 0 <= self.angle_decimals <= 12):
            raise InputError("decimals, angle_decimals: expected 0..12")

    @property
    def centre(self) -> np.ndarray:
        return np.asarray(self.rotation_centre, dtype=float)


def part_to_table(up=(0.0, 0.0, 1.0), floor: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The rigid map ``q = R p + t`` from the part frame to the table frame: the smallest
    rotation taking the build direction ``up`` to +z, and the platform (height ``floor`` along
    ``up``) to z = 0."""
    u = np.asarray(up, dtype=float)
    u = u / np.linalg.norm(u)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(u, z)
    c = float(u @ z)
    if np.linalg.norm(v) < 1e-12:
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        R = np.eye(3) + K + K @ K / (1 + c)
    return R, np.array([0.0, 0.0, -float(floor)])


def rotation(B, C) -> np.ndarray:
    """``R_y(B) R_z(C)`` for angles in degrees; ``(..., 3, 3)``."""
    b, c = np.radians(np.asarray(B, float)), np.radians(np.asarray(C, float))
    cb, sb, cc, sc = np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    z, o = np.zeros_like(cb), np.ones_like(cb)
    Ry = np.stack(
        [np.stack([cb, z, sb], -1), np.stack([z, o, z], -1), np.stack([-sb, z, cb], -1)], -2
    )
    Rz = np.stack(
        [np.stack([cc, -sc, z], -1), np.stack([sc, cc, z], -1), np.stack([z, z, o], -1)], -2
    )
    return Ry @ Rz


def inverse_kinematics(
    points,
    directions,
    machine: TableTable = TableTable(),
    *,
    start_c: float = 0.0,
    check_limits: bool = True,
) -> np.ndarray:
    """Machine coordinates ``(n,5)`` = X, Y, Z (mm), B, C (deg) for each point and direction.

    Of the two solutions the one closer (|dB| + |dC|) to the previous point's is taken, within
    the B limits when one of them is; C is unwrapped; within ``machine.singular_deg`` of +z C is
    held and B brings n closest to +z. Raises :class:`InputError` naming the first point
    outside the limits.
    """
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    N = np.asarray(directions, dtype=float).reshape(-1, 3)
    if len(P) != len(N):
        raise InputError(f"directions: {len(N)} rows for {len(P)} points")
    nn = np.linalg.norm(N, axis=1)
    if len(N) and (not np.all(np.isfinite(N)) or nn.min() < 1e-9):
        bad = int(np.flatnonzero(~np.isfinite(nn) | (nn < 1e-9))[0])
        raise InputError(f"directions: point {bad} has no usable direction")
    N = N / nn[:, None] if len(N) else N
    tilt = np.degrees(np.arccos(np.clip(N[:, 2], -1.0, 1.0)))
    c1 = -np.degrees(np.arctan2(N[:, 1], N[:, 0]))
    singular = tilt < machine.singular_deg
    B, C = _branches(tilt, c1, singular, float(start_c))
    blo, bhi = machine.limits[3]
    if len(B) and (B.min() < blo - 1e-9 or B.max() > bhi + 1e-9):
        B, C = _branches_within(tilt, c1, singular, float(start_c), blo, bhi)
    if singular.any():  # C held: the tilt that brings n closest to +z about the held C
        cc, sc = np.cos(np.radians(C[singular])), np.sin(np.radians(C[singular]))
        ns = N[singular]
        B[singular] = -np.degrees(np.arctan2(cc * ns[:, 0] - sc * ns[:, 1], ns[:, 2]))
    R = rotation(B, C)
    cen = machine.centre
    X = np.einsum("nij,nj->ni", R, P - cen) + cen
    M = np.column_stack([X, B, C])
    if check_limits:
        _check_limits(M, machine)
    return M


def _wrap(x):
    return (np.asarray(x) + 180.0) % 360.0 - 180.0


def _branches(tilt, c1, singular, start_c):
    """Both-solution choice by continuity, vectorised: between consecutive points the branch
    flips where ``|dB| + |dC|`` is smaller on the other branch (a pass near +z); then C is
    unwrapped next to ``start_c``. Singular points (C undefined) hold the previous C, B = 0."""
    n = len(tilt)
    if n == 0:
        return np.zeros(0), np.zeros(0)
    c1 = np.where(singular, np.nan, c1)
    idx = np.where(~singular, np.arange(n), -1)
    np.maximum.accumulate(idx, out=idx)
    first = int(np.argmax(~singular)) if (~singular).any() else n
    held = np.where(idx >= 0, c1[np.maximum(idx, 0)], start_c)  # singular: previous C
    held = np.where(np.arange(n) < first, c1[first] if first < n else start_c, held)
    t = np.where(singular, 0.0, tilt)
    same = np.abs(np.diff(t)) + np.abs(_wrap(np.diff(held)))
    flip = (t[1:] + t[:-1]) + np.abs(_wrap(np.diff(held) + 180.0))
    toggle = np.r_[False, flip < same - 1e-12]
    p0 = abs(t[0]) + abs(_wrap(held[0] + 180.0 - start_c)) < abs(t[0]) + abs(
        _wrap(held[0] - start_c)
    )
    parity = (np.cumsum(toggle) + int(p0)) % 2
    B = np.where(parity == 1, t, -t)
    C = held + 180.0 * parity
    C = start_c + _wrap(C[0] - start_c) + np.r_[0.0, np.cumsum(_wrap(np.diff(C)))]
    return B, C


def _branches_within(tilt, c1, singular, start_c, blo, bhi):
    """The same choice point by point, preferring the solution inside the tilt limits."""
    n = len(tilt)
    B = np.empty(n)
    C = np.empty(n)
    pb, pc = 0.0, start_c
    for i in range(n):  # the choice depends on the previous point
        if singular[i]:
            b, c = 0.0, pc
        else:
            best = None
            for bb, cc in ((-tilt[i], c1[i]), (tilt[i], c1[i] + 180.0)):
                cc = cc + 360.0 * round((pc - cc) / 360.0)  # unwrap next to the previous C
                cost = (0 if blo <= bb <= bhi else 1, abs(bb - pb) + abs(cc - pc))
                if best is None or cost < best[0]:
                    best = (cost, bb, cc)
            _, b, c = best
        B[i], C[i] = b, c
        pb, pc = b, c
    return B, C


def _check_limits(M: np.ndarray, machine: TableTable) -> None:
    for k, (lo, hi) in enumerate(machine.limits):
        out = np.flatnonzero((M[:, k] < lo - 1e-9) | (M[:, k] > hi + 1e-9))
        if len(out):
            i = int(out[0])
            raise InputError(
                f"machine limits: {len(out)} points outside {machine.axes[k]} "
                f"[{lo:g}, {hi:g}] (first: point {i}, {machine.axes[k]}={M[i, k]:.4f})"
            )


def forward_kinematics(M, machine: TableTable = TableTable()) -> tuple[np.ndarray, np.ndarray]:
    """Part-frame points and nozzle vectors ``(n,3)`` from machine coordinates ``(n,5)``."""
    M = np.asarray(M, dtype=float).reshape(-1, 5)
    R = rotation(M[:, 3], M[:, 4])
    cen = machine.centre
    P = np.einsum("nji,nj->ni", R, M[:, :3] - cen) + cen  # R^T (X - c) + c
    N = R[:, 2, :]  # R^T z: the third row of R
    return P, N


def toolpath_gcode(
    tp,
    machine: TableTable = TableTable(),
    *,
    print_feed: float = 1200.0,
    travel_feed: float = 3600.0,
    up=(0.0, 0.0, 1.0),
    floor: float = 0.0,
    header: str = "",
) -> str:
    """G-code for a :class:`~curvelab.toolpath.Toolpath`, one move per point.

    The bare writer (no start/end code, no splitting, no C unwinding): between points whose
    rotary axes differ much the interpolated tip leaves the path. Programs meant for a machine
    come from :func:`write_program`, which splits the moves and takes a machine profile.

    Parameters
    ----------
    tp : Toolpath (part frame)
    machine : TableTable
    print_feed, travel_feed : float, tip speed over the part, mm/min
    up, floor : the part's build direction and platform height along it; the part is set on the
        table with :func:`part_to_table` (up -> +z, platform at z = 0) before the kinematics
    header : str, extra comment lines (without the leading ``;``)

    Returns
    -------
    str: ``G21 G90``, ``M82``/``M83``, ``G93``/``G94``, then one ``G0`` (travel) or ``G1``
    (printing) per point; the first point is reached with ``G0``.
    """
    if not (print_feed > 0 and travel_feed > 0):
        raise InputError(f"feeds must be > 0 mm/min, got {print_feed}, {travel_feed}")
    R, t = part_to_table(up, floor)
    M = inverse_kinematics(tp.points @ R.T + t, tp.directions @ R.T, machine)
    n = len(M)
    E = np.asarray(tp.extrusion, dtype=float)
    tr = np.asarray(tp.travel, bool).copy()
    if n:
        tr[0] = True
    ax = machine.axes
    fx, fa = f"{{:.{machine.decimals}f}}", f"{{:.{machine.angle_decimals}f}}"
    lines = [
        f"; {line}"
        for line in (f"curvelab 5-axis G-code, table-table {''.join(ax)}", *header.splitlines())
        if line is not None
    ]
    lines += [
        f"; part frame -> table frame: up {tuple(round(float(v), 9) for v in np.asarray(up))}"
        " -> +z, "
        f"platform {float(floor):.6g} mm -> z = 0",
        f"; rotation centre {tuple(float(v) for v in machine.rotation_centre)} mm; "
        f"feed mode {machine.feed_mode}",
        "G21 ; millimetres",
        "G90 ; absolute axes",
        "M83 ; relative extrusion" if machine.relative_e else "M82 ; absolute extrusion",
        "G93 ; inverse-time feed"
        if machine.feed_mode == "inverse_time"
        else "G94 ; feed per minute",
    ]
    if n == 0:
        return "\n".join(lines) + "\n"
    lines.append(f"G92 {machine.extruder}{E[0]:.6f}")
    tip = np.r_[0.0, np.linalg.norm(np.diff(tp.points, axis=0), axis=1)]
    dM = np.vstack([np.zeros(5), np.diff(M, axis=0)])
    dE = np.r_[0.0, np.diff(E)]
    F = np.where(tr, _feeds(machine, travel_feed, tip, dM), _feeds(machine, print_feed, tip, dM))
    Ew = dE if machine.relative_e else E
    fmt = " ".join(f"{a}{fx if k < 3 else fa}" for k, a in enumerate(ax))
    ex = machine.extruder
    inv = machine.feed_mode == "inverse_time"
    rows = M.tolist()
    for i in range(n):
        coords = fmt.format(*rows[i])
        if tr[i]:
            # rapids need no feed in G93; elsewhere the compensated travel feed
            lines.append(f"G0 {coords}" if i == 0 or inv else f"G0 {coords} F{F[i]:.7g}")
        else:
            lines.append(f"G1 {coords} {ex}{Ew[i]:.6f} F{F[i]:.7g}")
    return "\n".join(lines) + "\n"


def _feeds(
    machine: TableTable, feed: float, tip_len: np.ndarray, dM: np.ndarray, *, unit: float = 1.0
) -> np.ndarray:
    """The F word of each move (see the module docstring); ``dM`` in written units (mm or
    inch, deg), ``unit`` mm per written length unit."""
    rot = np.abs(dM[:, 3:]).max(axis=1)
    minutes = np.maximum(tip_len / feed, rot / machine.rotary_feed)
    if machine.feed_mode == "plain":
        return np.full(len(tip_len), float(feed) / unit)
    moving = minutes > 0
    safe = np.where(moving, minutes, 1.0)
    if machine.feed_mode == "inverse_time":
        return np.where(moving, 1.0 / safe, 1e9)
    return np.where(moving, np.linalg.norm(dM, axis=1) / safe, float(feed))


_WORD = re.compile(r"([A-Z])\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)")


def parse_gcode(text: str, machine: TableTable = TableTable()) -> dict:
    """Read back the moves of G-code written by :func:`write_program` or :func:`toolpath_gcode`.

    Modal: a word missing from a line keeps its last value. Comments (``;`` and ``( )``) are
    skipped. ``G20``/``G21`` switch inch/mm (lengths and E come back in mm), ``M82``/``M83``
    absolute/relative E, ``G92`` sets E and axis positions without motion, ``G28`` (homing)
    makes the position unknown; a move is recorded once every axis has a known position.

    Returns
    -------
    dict of arrays: ``M (n,5)`` machine coordinates at the end of each move (mm, deg),
    ``start (n,5)`` where each move starts (after any ``G92``; NaN where unknown), ``E (n,)``
    accumulated extrusion (relative E summed), ``rapid (n,)`` bool (G0), ``F (n,)`` and
    ``line (n,)`` the 1-based line number of each move.
    """
    ax = machine.axes
    cur = dict.fromkeys(ax, 0.0)
    known: set = set(ax)  # a program that never homes starts at the origin
    e_abs, relative, unit = 0.0, machine.relative_e, 1.0
    rows, starts, Es, rapid, feeds, lines = [], [], [], [], [], []
    f = math.nan
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = re.sub(r"\(.*?\)", "", raw.split(";", 1)[0]).strip().upper()
        if not line:
            continue
        words = _WORD.findall(line)
        codes = [f"{w}{int(float(v))}" for w, v in words if w in "GM"]
        if "G20" in codes:
            unit = 25.4
        if "G21" in codes:
            unit = 1.0
        if "M82" in codes:
            relative = False
        if "M83" in codes:
            relative = True
        if "G28" in codes:
            known = set()
            continue
        if "G92" in codes:
            for w, v in words:
                if w == machine.extruder:
                    e_abs = float(v) * unit
                elif w in cur:
                    cur[w] = float(v) * (unit if ax.index(w) < 3 else 1.0)
                    known.add(w)
            continue
        move = [c for c in codes if c in ("G0", "G1")]
        if not move:
            continue
        before = [cur[a] if a in known else math.nan for a in ax]
        for w, v in words:
            if w in cur:
                cur[w] = float(v) * (unit if ax.index(w) < 3 else 1.0)
                known.add(w)
            elif w == machine.extruder:
                e_abs = e_abs + float(v) * unit if relative else float(v) * unit
            elif w == "F":
                f = float(v)
        if len(known) < 5:
            continue
        if not all(math.isfinite(cur[a]) for a in ax):
            raise InputError(f"line {lineno}: non-finite coordinate")
        rows.append([cur[a] for a in ax])
        starts.append(before)
        Es.append(e_abs)
        rapid.append(move[0] == "G0")
        feeds.append(f)
        lines.append(lineno)
    return {
        "M": np.array(rows, dtype=float).reshape(-1, 5),
        "start": np.array(starts, dtype=float).reshape(-1, 5),
        "E": np.array(Es, dtype=float),
        "rapid": np.array(rapid, dtype=bool),
        "F": np.array(feeds, dtype=float),
        "line": np.array(lines, dtype=np.int64),
    }


def gcode_to_toolpath(
    text: str, machine: TableTable = TableTable(), *, up=(0.0, 0.0, 1.0), floor: float = 0.0
) -> dict:
    """Points, nozzle vectors (part frame), accumulated E and travel flags from G-code.

    Every recorded move becomes a point (for :func:`write_program` output: the split moves
    too). The inverse of :func:`toolpath_gcode` through :func:`forward_kinematics` and
    :func:`part_to_table` (give the same ``up`` and ``floor``); used for the round-trip test
    (points and vectors come back to the written precision).
    """
    g = parse_gcode(text, machine)
    P, N = forward_kinematics(g["M"], machine)
    R, t = part_to_table(up, floor)
    return {
        "points": (P - t) @ R,
        "directions": N @ R,
        "extrusion": g["E"],
        "travel": g["rapid"],
        "M": g["M"],
    }
