"""Multi-axis toolpaths on curved layers (paper §3.2, Eq. 12–13).

Contract: a :class:`Toolpath` is a flat, ordered sequence of points in the part (plate) frame,
mm, each with a unit nozzle direction (pointing from the deposited material towards the
nozzle, i.e. along the printing direction), the local layer thickness, the accumulated extrusion
E (mm of filament), its layer and island, and whether the move into it is a travel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Toolpath"]


@dataclass(frozen=True, eq=False)
class Toolpath:
    """An ordered multi-axis toolpath.

    Attributes
    ----------
    points : (n,3) float64, mm, part frame
    directions : (n,3) float64 unit nozzle vectors P_V (material -> nozzle)
    thickness : (n,) float64 local layer thickness h, mm
    extrusion : (n,) float64 accumulated filament length E, mm (non-decreasing)
    layer : (n,) int64 layer index
    island : (n,) int64 island index within the layer
    travel : (n,) bool, True where the move *into* point i does not extrude
        (always True for point 0)
    """

    points: np.ndarray
    directions: np.ndarray
    thickness: np.ndarray
    extrusion: np.ndarray
    layer: np.ndarray
    island: np.ndarray
    travel: np.ndarray

    def __len__(self) -> int:
        return len(self.points)
