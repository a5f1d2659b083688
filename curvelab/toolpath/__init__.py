"""Multi-axis toolpaths on curved layers (paper §3.2, Eq. 12–13).

Contract: a :class:`Toolpath` is a flat, ordered sequence of points in the part (plate) frame,
mm, each with a unit nozzle direction (pointing from the deposited material towards the
nozzle, i.e. along the printing direction), the local layer thickness, the accumulated extrusion
E (mm of filament), its layer and island, and whether the move into it is a travel.

Stage: takes curved :class:`~curvelab.layers.Layer` s (split near their boundary beforehand,
:func:`layers_for_contours`, or remeshed at the line width, :func:`curvelab.remesh.remesh_layers`)
and :class:`ToolpathParams`; gives a :class:`Toolpath`.

1. **Contours.** Each island (connected component of a layer) gets the surface geodesic
   distance from its boundary (``igl.exact_geodesic``, Mitchell–Mount–Papadimitriou; within
   the straight band, near the boundary, the straight distance to the boundary edges where the
   two agree, shown by bounds from shortest edge paths without the exact method wherever they
   can: :func:`boundary_distance`); its iso-lines at ``line_width/2 + k*line_width`` are cut
   by marching triangles (linear interpolation of the distance along edges), chained into
   closed loops (counter-clockwise seen from the printing direction around the island),
   subdivided so that no segment is longer than
   ``max_segment``, and joined outside-in into one path: each loop starts at its point nearest to
   where the previous one ended, so the connectors are about one line width long. Connectors
   longer than ``max_link`` (between loops around different holes) are travels.
2. **Nozzle vectors (Eq. 12).** ``P_V = normalise(alpha * P_avg + beta * P_N)`` with ``P_N``
   the layer's vertex normal interpolated to the point and ``P_avg`` the layer's area-weighted
   mean normal. :func:`overhang_check` tests P_V at the layer boundary against the part's
   outward surface normal (Eq. 11, 135 deg).
3. **Extrusion (Eq. 13).** Per printing move ``mu * l_e * d_n * h / (pi * r_m^2)`` with ``h``
   the mean local thickness of its two ends; E accumulates; travels extrude nothing.

Compute only: the ``*_text`` / ``*_csv`` / ``*_vtp`` functions return strings that the folder
writer (:mod:`curvelab.folders.toolpath`) writes.

Modules, in stage order: :mod:`~curvelab.toolpath.types` (Toolpath, ToolpathParams),
:mod:`~curvelab.toolpath.distance` (boundary distance), :mod:`~curvelab.toolpath.refine`
(layers split near their boundary instead of remeshed), :mod:`~curvelab.toolpath.contours`
(marching triangles), :mod:`~curvelab.toolpath.paths` (one path per island),
:mod:`~curvelab.toolpath.orient` (Eq. 12–13, assembly), :mod:`~curvelab.toolpath.overhang`,
:mod:`~curvelab.toolpath.formats`.
"""

from __future__ import annotations

from curvelab.toolpath.contours import Contour, iso_contours
from curvelab.toolpath.distance import boundary_distance, contour_values, refine_boundary
from curvelab.toolpath.formats import CSV_COLUMNS, toolpath_csv, toolpath_vtp, waypoints_text
from curvelab.toolpath.orient import (
    build_toolpath,
    contour_layers,
    extrusion,
    nozzle_directions,
    plan_geometry,
    plan_toolpath,
    print_time,
)
from curvelab.toolpath.overhang import (
    OverhangReport,
    overhang_check,
    surface_without_base,
)
from curvelab.toolpath.paths import PathGeometry, island_path, layer_paths, mean_normal
from curvelab.toolpath.refine import layers_for_contours, refine_layer, refine_layers
from curvelab.toolpath.types import (
    GOLDEN_ANGLE_DEG,
    MEAN_NORMAL_SCOPES,
    SEAMS,
    Toolpath,
    ToolpathParams,
)

__all__ = [
    "CSV_COLUMNS",
    "GOLDEN_ANGLE_DEG",
    "MEAN_NORMAL_SCOPES",
    "SEAMS",
    "Toolpath",
    "ToolpathParams",
    "PathGeometry",
    "Contour",
    "OverhangReport",
    "boundary_distance",
    "iso_contours",
    "contour_values",
    "refine_boundary",
    "island_path",
    "layer_paths",
    "layers_for_contours",
    "refine_layer",
    "refine_layers",
    "nozzle_directions",
    "extrusion",
    "build_toolpath",
    "plan_geometry",
    "contour_layers",
    "plan_toolpath",
    "print_time",
    "overhang_check",
    "surface_without_base",
    "mean_normal",
    "waypoints_text",
    "toolpath_csv",
    "toolpath_vtp",
]
