"""Isotropic remeshing of curved layers (DESIGN.md "Remeshing"; before paper §2.5 and §3.2).

Takes a :class:`curvelab.layers.Layer` (a marching-tetrahedra triangle mesh: slivers, uneven
density) and gives a :class:`Layer` of near-equilateral triangles at a target edge length
(default 1 mm, the nozzle diameter), so that per-vertex counts such as H_K compare between
methods. The remeshed layer keeps:

- its boundary: boundary vertices are put back onto the original boundary polyline
  (:func:`remesh_layer` checks the result against ``boundary_tol``);
- its orientation: faces are flipped, per connected component, to agree with the original
  normals (the printing direction);
- its data: ``thickness`` (mm) is interpolated barycentrically at the closest point of the
  original layer, ``face_tet`` is taken from the original face closest to each new centroid.

Backend: pymeshlab's ``meshing_isotropic_explicit_remeshing`` (Botsch & Kobbelt 2004 through
VCG). Layers too small to remesh (fewer than :data:`MIN_FACES` triangles, or less area than a few
target triangles) and layers the backend rejects are returned unchanged and reported as
degenerate by :func:`remesh_layers`; nothing here raises on a bad layer.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from curvelab.errors import InputError
from curvelab.layers import Layer
from curvelab.meshops import (
    boundary_edges,
    boundary_loops,
    face_islands,
    face_normals,
    unique_ids,
    vertex_normals,
)

__all__ = [
    "MIN_FACES",
    "ITERATIONS",
    "FEATURE_DEG",
    "remesh_layer",
    "remesh_layers",
    "remesh_status",
    "canonical_layer",
    "boundary_deviation",
]

log = logging.getLogger(__name__)

#: Layers with fewer triangles than this are not remeshed (returned as they are, degenerate).
MIN_FACES = 8
#: Remesher rounds: two bring 90 % of the edges within [0.6, 1.45] x target on the kitten's
#: layers and the vertex count to within 2 % of five rounds, at 40 % of their cost. The
#: yardstick moves with them: kitten (refined) geodesic field at 0.5 mm, V_U 2,191 / 1,905 /
#: 1,844 and 205k / 239k / 243k vertices at 1 / 2 / 3 rounds (each round ~2 s CPU there).
ITERATIONS = 2
#: Interior edges with a larger dihedral angle (degrees) are kept as creases.
FEATURE_DEG = 60.0

# A layer whose area is below this many ideal triangles of the target edge is left alone: the
# remesher would collapse it to nothing.
_MIN_TRIANGLES_OF_AREA = 2.0
_EQUILATERAL = np.sqrt(3.0) / 4.0


def boundary_deviation(original: Layer, remeshed: Layer) -> float:
    """Largest distance (mm) from a boundary vertex of ``remeshed`` to the boundary polyline of
    ``original`` (0 when ``remeshed`` has no boundary; inf when only ``remeshed`` has one)."""
    import igl

    B2 = boundary_edges(remeshed.F)
    if len(B2) == 0:
        return 0.0
    B1 = boundary_edges(original.F)
    if len(B1) == 0:
        return float("inf")
    d2, _, _ = igl.point_mesh_squared_distance(
        np.asarray(remeshed.V, float)[unique_ids(B2)], np.asarray(original.V, float), B1
    )
    return float(np.sqrt(d2.max()))


def canonical_layer(layer: Layer, *, loops: bool = True) -> Layer:
    """The same layer with vertices sorted by coordinates (x, then y, then z) and faces sorted,
    each face rotated to start at its smallest id (orientation kept).

    Remeshing and the metrics are run on this form, so that they do not depend on how the input
    happened to be numbered. ``face_tet`` and ``thickness`` follow their faces and vertices;
    ``boundary_loops`` are recomputed (left empty with ``loops=False``).
    """
    V = np.asarray(layer.V, dtype=np.float64)
    F = np.asarray(layer.F, dtype=np.int64).reshape(-1, 3)
    order = np.lexsort((V[:, 2], V[:, 1], V[:, 0])) if len(V) else np.zeros(0, np.int64)
    new_id = np.empty(len(V), dtype=np.int64)
    new_id[order] = np.arange(len(V))
    F2 = new_id[F]
    r = np.argmin(F2, axis=1) if len(F2) else np.zeros(0, np.int64)
    F2 = np.take_along_axis(F2, (r[:, None] + np.arange(3)[None]) % 3, axis=1)
    fo = np.lexsort((F2[:, 2], F2[:, 1], F2[:, 0])) if len(F2) else np.zeros(0, np.int64)
    F2 = F2[fo]
    face_tet = np.asarray(layer.face_tet, dtype=np.int64)
    face_tet = face_tet[fo] if len(face_tet) == len(F) else np.full(len(F2), -1, dtype=np.int64)
    thickness = np.asarray(layer.thickness, dtype=np.float64)
    thickness = thickness[order] if len(thickness) == len(V) else np.full(len(V), np.nan)
    normals = np.asarray(layer.normals, dtype=np.float64)
    normals = normals[order] if normals.shape == V.shape else vertex_normals(V[order], F2)
    return replace(
        layer,
        V=V[order],
        F=F2,
        normals=normals,
        face_tet=face_tet,
        boundary_loops=boundary_loops(F2) if loops else (),
        thickness=thickness,
    )


def remesh_status(layer: Layer, target_edge: float = 1.0) -> str | None:
    """Why ``layer`` would be left unchanged by :func:`remesh_layer` (a short reason), or None."""
    if len(layer.F) < MIN_FACES:
        return f"{len(layer.F)} triangles (< {MIN_FACES})"
    if not np.all(np.isfinite(layer.V)):
        return "non-finite vertex coordinates"
    area = layer.area
    if not area > _MIN_TRIANGLES_OF_AREA * _EQUILATERAL * target_edge**2:
        return f"area {area:.3g} mm^2 below {_MIN_TRIANGLES_OF_AREA:g} target triangles"
    return None


def _check_args(target_edge, iterations, feature_deg):
    if not (np.isfinite(target_edge) and target_edge > 0):
        raise InputError(f"target_edge: must be a finite length > 0 mm, got {target_edge}")
    if int(iterations) != iterations or iterations < 1:
        raise InputError(f"iterations: must be an integer >= 1, got {iterations}")
    if not (0.0 <= feature_deg <= 180.0):
        raise InputError(f"feature_deg: must be in [0, 180] degrees, got {feature_deg}")


def _pymeshlab_remesh(V, F, target_edge, iterations, feature_deg):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F))
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_unreferenced_vertices()
    opts = dict(
        iterations=int(iterations),
        targetlen=pymeshlab.PureValue(float(target_edge)),
        featuredeg=float(feature_deg),
        checksurfdist=False,  # 2x slower; reprojection already keeps vertices on the surface
        reprojectflag=True,
    )
    try:
        ms.meshing_isotropic_explicit_remeshing(**opts)
    except pymeshlab.PyMeshLabException:
        # Non-manifold input (pinched iso-surfaces): repair and try once more.
        ms.meshing_repair_non_manifold_edges()
        ms.meshing_repair_non_manifold_vertices()
        ms.meshing_remove_unreferenced_vertices()
        ms.meshing_isotropic_explicit_remeshing(**opts)
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    return np.array(m.vertex_matrix(), dtype=np.float64), np.array(m.face_matrix(), dtype=np.int64)


def _orient_like(V2, F2, N_orig_at_face):
    """Flip whole connected components of (V2,F2) whose area-weighted normals disagree with the
    original normals sampled at their faces (the remesher keeps a consistent orientation within
    a component; which way it points is checked here). Returns the faces and their island
    labels (:func:`curvelab.meshops.face_islands`, unchanged by the flips)."""

    comp = face_islands(F2)
    c = np.cross(V2[F2[:, 1]] - V2[F2[:, 0]], V2[F2[:, 2]] - V2[F2[:, 0]])
    vote = np.bincount(comp, weights=np.einsum("ij,ij->i", c, N_orig_at_face))
    flip = vote[comp] < 0
    F2 = F2.copy()
    F2[flip] = F2[flip][:, [0, 2, 1]]
    return F2, comp


def _remesh(layer: Layer, target_edge: float, iterations: int, feature_deg: float, boundary_tol):
    """Returns (layer, reason): reason is None on success, else why the input came back as is."""
    out, reason, _ = _remesh_with_islands(layer, target_edge, iterations, feature_deg, boundary_tol)
    return out, reason


def _remesh_with_islands(layer, target_edge, iterations, feature_deg, boundary_tol):
    """:func:`_remesh` and the face island labels of the result when they were computed on the
    way (None otherwise), so that callers that count islands need not walk the faces again."""
    import igl

    layer = canonical_layer(layer, loops=False)
    reason = remesh_status(layer, target_edge)
    if reason is not None:
        return replace(layer, boundary_loops=boundary_loops(layer.F)), reason, None
    V = np.ascontiguousarray(layer.V, dtype=np.float64)
    F = np.ascontiguousarray(layer.F, dtype=np.int64)
    try:
        V2, F2 = _pymeshlab_remesh(V, F, target_edge, iterations, feature_deg)
    except Exception as exc:  # the backend rejects some broken inputs; report, never crash
        layer = replace(layer, boundary_loops=boundary_loops(layer.F))
        return layer, f"remesher failed: {exc}".splitlines()[0], None
    if len(F2) < MIN_FACES:
        layer = replace(layer, boundary_loops=boundary_loops(layer.F))
        return layer, f"remeshing left {len(F2)} triangles", None

    # Boundary back onto the original polyline (VCG smooths boundary vertices along the border
    # and reprojects them onto the surface, which can pull them inside by a sagitta).
    B2 = boundary_edges(F2)
    B1 = boundary_edges(F)
    if len(B2) and len(B1):
        Bv = unique_ids(B2)
        d2, _, Q = igl.point_mesh_squared_distance(V2[Bv], V, B1)
        near = d2 <= (0.5 * target_edge) ** 2
        V2[Bv[near]] = Q[near]

    # Closest original point of every new vertex (data) and centroid (orientation), one query.
    cen = V2[F2].mean(axis=1)
    _, fi_all, C_all = igl.point_mesh_squared_distance(np.concatenate([V2, cen]), V, F)
    vi, fi = fi_all[: len(V2)], fi_all[len(V2) :]
    C = C_all[: len(V2)]
    N_orig, _ = face_normals(V, F)
    F2, islands = _orient_like(V2, F2, N_orig[fi])

    tri = F[vi]
    W = igl.barycentric_coordinates(C, V[tri[:, 0]], V[tri[:, 1]], V[tri[:, 2]])
    W = np.where(np.isfinite(W), W, 1.0 / 3.0)
    W = np.clip(W, 0.0, 1.0)
    W /= np.maximum(W.sum(axis=1, keepdims=True), 1e-300)
    th_tri = np.asarray(layer.thickness, dtype=np.float64)[tri]
    thickness = np.einsum("ij,ij->i", W, th_tri)
    bad = ~np.isfinite(thickness)
    if bad.any():  # a non-finite corner value: take the nearest corner instead of mixing
        thickness[bad] = th_tri[bad, np.argmax(W[bad], axis=1)]

    face_tet = np.asarray(layer.face_tet, dtype=np.int64)
    face_tet = face_tet[fi] if len(face_tet) == len(F) else np.full(len(F2), -1, dtype=np.int64)
    out = replace(
        layer,
        V=V2,
        F=F2,
        normals=vertex_normals(V2, F2),
        face_tet=face_tet,
        boundary_loops=boundary_loops(F2),
        thickness=thickness,
    )
    if boundary_tol is not None:
        dev = boundary_deviation(layer, out)
        if dev > boundary_tol:
            layer = replace(layer, boundary_loops=boundary_loops(layer.F))
            return layer, f"boundary moved {dev:.3g} mm (> {boundary_tol:g})", None
    return out, None, islands


def remesh_layer(
    layer: Layer,
    target_edge: float = 1.0,
    *,
    iterations: int = ITERATIONS,
    feature_deg: float = FEATURE_DEG,
    boundary_tol: float | None = None,
) -> Layer:
    """Isotropically remesh one layer at ``target_edge``, keeping its boundary and orientation.

    Parameters
    ----------
    layer : Layer
        The layer as sliced (any triangle quality). Not modified.
    target_edge : float
        Target edge length, mm (DESIGN: the nozzle diameter, 1 mm).
    iterations : int
        Split / collapse / flip / smooth rounds of the remesher.
    feature_deg : float
        Interior edges with a dihedral angle above this (degrees) are kept as creases.
    boundary_tol : float, optional
        When given, a result whose boundary vertices lie farther than this (mm) from the
        original boundary polyline is rejected and the input comes back unchanged. Boundary
        vertices within ``target_edge / 2`` of it are snapped onto it, so the distance of those
        is at round-off level.

    Returns
    -------
    Layer
        Same ``index`` and ``value``; new ``V``, ``F`` (normals along the original ones), vertex
        ``normals``, ``face_tet``, ``boundary_loops``, and ``thickness`` interpolated from the
        original layer (mm). Layers too small to remesh, or that the remesher rejects, come back
        unchanged (use :func:`remesh_layers` or :func:`remesh_status` to know which).
    """
    _check_args(target_edge, iterations, feature_deg)
    out, reason = _remesh(
        layer, float(target_edge), int(iterations), float(feature_deg), boundary_tol
    )
    if reason is not None:
        log.debug("layer %s not remeshed: %s", layer.index, reason)
    return out


def remesh_layers(
    layers,
    target_edge: float = 1.0,
    *,
    iterations: int = ITERATIONS,
    feature_deg: float = FEATURE_DEG,
    boundary_tol: float | None = None,
    progress=None,
) -> tuple[list[Layer], list[str | None]]:
    """Remesh every layer; see :func:`remesh_layer`.

    Parameters
    ----------
    layers : sequence of Layer
    progress : bool, optional
        Show a progress bar (None: only on a terminal).

    Returns
    -------
    remeshed : list of Layer, same length and order
    reasons : list of (str or None): why each layer was left unchanged (degenerate), or None
    """
    from curvelab.progress import progress as bar

    _check_args(target_edge, iterations, feature_deg)
    out, reasons = [], []
    for layer in bar(layers, total=len(layers), desc="remesh", enabled=progress):
        lay, why = _remesh(
            layer, float(target_edge), int(iterations), float(feature_deg), boundary_tol
        )
        if why is not None:
            log.debug("layer %s not remeshed: %s", layer.index, why)
        out.append(lay)
        reasons.append(why)
    return out, reasons
