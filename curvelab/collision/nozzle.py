"""The nozzle: an axially symmetric hot end (tip, cone, hex, body) and a point-in-nozzle test."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from curvelab.errors import InputError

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

# The extruder body above the heat sink, as one cylinder on the nozzle axis (name, diameter mm,
# height mm): a direct-drive extruder (NEMA 17 motor, 42.3 mm square, 30 mm from its axis to a
# corner) with its mount, bounded by a 35 mm radius, 120 mm tall. These are the robot cell's
# ``[obstacles] body_radius = 35`` and ``body_height = 120`` (``default_cell.toml``);
# :func:`curvelab.machine.clearance.hot_end` builds the same stage from a cell file, so the
# toolpath check, the repair and the robot plan see one nozzle.
EXTRUDER_BODY = ("extruder body", 70.0, 120.0)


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
    (heater block, heat break, heat sink; 40 mm above the hex, its top 45 mm above the tip),
    then the extruder body :data:`EXTRUDER_BODY` (70 mm across, 120 mm tall: the default robot
    cell's body, so the part and the platform are tested against it too). ``body=V6_BODY``
    is the hot end alone; ``body=()`` the plain cone-and-holder nozzle of earlier versions.

    The lowest half of the cone is reported as the *tip*, the rest as the *cone* (both
    gouging, kind 1); the hex and the body as the *holder* (collision, kind 2).
    """

    tip_diameter: float = 1.5  # flat face around the 1.0 mm bore, mm
    cone_half_angle: float = 45.0  # E3D V6 nozzle cone, deg
    cone_height: float = 2.0  # tip face to the hex, mm
    holder_diameter: float = 8.1  # the 7 mm hex across its corners, mm
    holder_height: float = 3.0  # hex height (below the heater block), mm
    body: tuple = V6_BODY + (EXTRUDER_BODY,)  # (name, diameter mm, height mm) above the hex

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
