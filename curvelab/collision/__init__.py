"""Nozzle gouging and collision against the part printed so far (DESIGN.md "Collision").

Takes a :class:`~curvelab.toolpath.Toolpath` (points and nozzle vectors P_V, part frame, mm), a
:class:`Nozzle` (an axially symmetric hot end: flat tip, cone, hex, heater block, heat break,
heat sink; E3D V6-class by default, with the default robot cell's extruder body, 70 x 120 mm,
on top) and a :class:`PrintedPart` built once from the toolpath; gives, per toolpath point,
whether the nozzle solid placed there (tip on the point, axis along P_V) meets material printed
before it, which part of the nozzle does (tip or cone: *gouging*; hex, heater block, heat break,
heat sink or extruder body: *collision*; or the platform plane), and one witness point
(:class:`CollisionReport`, with a diagnosis by kind, part, layer and island).

What is printed before point i is what the path has laid down before it: the beads of every
printing move up to i, earlier layers and the same layer alike (the printed shell of g
contours, or the full layer with ``fill``; never material not yet printed). Each bead is its
top centre line (where the tip passed, the side a nozzle meets first), a segment tested
*exactly*: in the nozzle frame its height along the axis is linear and its squared distance
from the axis quadratic in the segment parameter, and every part of the nozzle is a frustum
(radius linear in height), so "deeper than ``tolerance`` inside a part" is the minimum of a
quadratic over an interval. Beads less than ``ignore`` (default: the local layer thickness)
above the tip plane do not count: that is the layer being laid, which the flat tip face irons,
and what lies under it.

Candidates come from a bounding-volume hierarchy over the bead pieces: a binary tree built top
down, a node spanning several layers split at the layer boundary nearest its middle (the upper
nodes are runs of whole layers in print order), a node within one layer at the median along its
longest axis, down to leaves of at most ``leaf`` pieces; each node keeps an axis-aligned box, a
slab along its mean laid direction and the time its first piece was laid. It is walked
breadth first for many points at once (numpy, no Python loop per point); a node is dropped
when it was laid after the point, lies wholly below the point's ignore plane, beyond the
nozzle's height, or farther from its axis than the nozzle is wide over the node's height
range. The bulk of the part lies below the tip
plane, so most nodes go at once. Results do not depend on the search settings (leaf size,
batch); ``method="brute"`` tests every piece laid before each point, for checking.

:func:`auto_orient` searches alpha (beta = 1 - alpha) of Eq. 12 per model for the fewest hits,
preferring the smallest alpha, under the overhang criterion (by default no more violations
than plain normals give). Per-point repair of the directions is
:func:`curvelab.repair.repair_orientation`.
"""

from __future__ import annotations

from curvelab.collision.check import CollisionReport, _lowest, check_collisions, checked_points  # noqa: F401  (_lowest: curvelab.repair)
from curvelab.collision.nozzle import (
    COLLISION,
    EXTRUDER_BODY,
    GOUGE,
    KIND_NAMES,
    METHODS,
    NONE,
    PLATFORM,
    V6_BODY,
    Nozzle,
    nozzle_contains,
)
from curvelab.collision.orient import OrientResult, auto_orient
from curvelab.collision.part import PrintedPart, sample_triangles

__all__ = [
    "METHODS",
    "NONE",
    "GOUGE",
    "COLLISION",
    "PLATFORM",
    "Nozzle",
    "V6_BODY",
    "EXTRUDER_BODY",
    "PrintedPart",
    "CollisionReport",
    "OrientResult",
    "nozzle_contains",
    "sample_triangles",
    "checked_points",
    "check_collisions",
    "auto_orient",
    "KIND_NAMES",
]
