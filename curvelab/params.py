"""Defaults stated once, and the one validator every parameter dataclass uses.

Each default carries its unit and where it comes from. Stage parameter classes refer to these
names instead of repeating the numbers; their ``__post_init__`` calls :func:`check`.
"""

from __future__ import annotations

import math
import numbers

from curvelab.errors import InputError

__all__ = [
    "LAYER_HEIGHT",
    "BASE_TOL",
    "OVERHANG_DEG",
    "H_MIN",
    "H_MAX",
    "T_FACTOR",
    "HEAT_REFINE",
    "MAX_LAYERS",
    "check",
    "check_choice",
]

LAYER_HEIGHT = 0.5  # mm, nominal layer height dF (DESIGN "Defaults")
BASE_TOL = 0.5  # mm, base = surface vertices this close to the platform (DESIGN "Base vertices")
OVERHANG_DEG = 135.0  # deg, theta_B: printing direction vs outward normal (paper §2.5.3, Eq. 11)
H_MIN = 0.1  # mm, thinnest printable layer (paper §3.1.3)
H_MAX = 0.9  # mm, thickest printable layer (paper §3.1.3)
T_FACTOR = 2.0  # heat step t = (T_FACTOR * mean edge)^2 (field.py explains the choice)
HEAT_REFINE = 30  # most refinement steps of the heat direction (field.REFINE_MAX; 0: one solve)
MAX_LAYERS = 20_000  # refuse to slice into more layers unless raised explicitly


def check(
    name: str,
    value,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    integer: bool = False,
    unit: str = "",
):
    """Return ``value`` if it is a finite real number (an integer with ``integer``) within the
    bounds, else raise :class:`InputError` naming ``name``.

    >>> check("layer-height", 0.5, gt=0, unit="mm")
    0.5
    """
    kind = "an integer" if integer else "a number"
    ok_type = isinstance(value, numbers.Integral if integer else numbers.Real)
    if not ok_type or isinstance(value, bool):
        raise InputError(f"{name}: expected {kind}, got {value!r}")
    if not math.isfinite(float(value)):
        raise InputError(f"{name}: expected a finite number, got {value!r}")
    u = f" {unit}" if unit else ""
    for bound, fails, word in (
        (gt, lambda v, b: v <= b, ">"),
        (ge, lambda v, b: v < b, ">="),
        (lt, lambda v, b: v >= b, "<"),
        (le, lambda v, b: v > b, "<="),
    ):
        if bound is not None and fails(value, bound):
            raise InputError(f"{name}: must be {word} {bound:g}{u}, got {value:g}{u}")
    return value


def check_choice(name: str, value, choices) -> str:
    """Return ``value`` if it is one of ``choices``, else raise :class:`InputError`."""
    if value not in choices:
        raise InputError(f"{name}: expected one of {', '.join(map(str, choices))}, got {value!r}")
    return value
