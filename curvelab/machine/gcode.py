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

Tip path (:func:`write_program`). A controller moves all five axes linearly from one line to
the next; the tip then leaves the straight segment between the two intended tip positions
(by ``r (1 - cos(dC/2))`` for a turn dC at distance r from the C axis). Each move is split into
k pieces whose end points lie on the segment, with B and C linear in between, k chosen so that
the interpolated tip (forward kinematics of densely sampled axis values) stays within ``tol``
of the segment and the nozzle turns at most ``max_turn_deg`` per line.
:func:`tip_deviation` measures this for any program, :func:`verify_program` reads a written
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
from dataclasses import dataclass, replace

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
    "tip_deviation",
    "split_moves",
    "write_program",
    "verify_program",
    "FEED_MODES",
    "SINGULAR_DEG",
    "TIP_TOL",
    "MAX_TURN_DEG",
    "PATH_BEGIN",
    "PATH_END",
]

FEED_MODES = ("inverse_time", "effective", "plain")
SINGULAR_DEG = 0.5  # deg: C is held inside this cone about +z (nozzle-vector error below it)
TIP_TOL = 0.05  # mm: largest distance of the interpolated tip from its straight segment
MAX_TURN_DEG = 2.0  # deg: largest nozzle turn within one written move
DEVIATION_SAMPLES = 16  # points per move at which the interpolated tip is checked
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


def _unwind(C: np.ndarray, travel: np.ndarray, turns: float) -> np.ndarray:
    """Multiples of 360 deg added to C from each travel on, so that |C| stays within
    ``turns`` turns at every travel (C unwinds while the nozzle is not printing)."""
    off = np.zeros(len(C))
    shift = 0.0
    for i in np.flatnonzero(travel):
        c = C[i] + shift
        if abs(c) > 360.0 * turns:
            shift -= 360.0 * round(c / 360.0)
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
        off = _unwind(M[:, 4], travel, profile.c_unwind_turns)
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
