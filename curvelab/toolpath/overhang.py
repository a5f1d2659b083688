"""Overhang criterion for the nozzle vectors (Eq. 11 applied to P_V at the boundary)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from curvelab.errors import InputError
from curvelab.meshops import islands
from curvelab.params import BASE_TOL, OVERHANG_DEG
from curvelab.toolpath.orient import nozzle_directions
from curvelab.toolpath.paths import mean_normal
from curvelab.toolpath.types import MEAN_NORMAL_SCOPES

# ----------------------------------------------------------------------------------------------
# Overhang criterion for the nozzle vectors (Eq. 11 applied to P_V)


@dataclass(frozen=True, eq=False)
class OverhangReport:
    """Boundary points where P_V makes more than ``overhang_deg`` with the outward normal.

    Attributes
    ----------
    checked : int, boundary vertices tested (all layers)
    violations : int
    layer : (k,) int64 layer index of each violation
    points : (k,3) float64 where, mm
    angles_deg : (k,) float64 the angle there
    max_angle_deg : float, largest angle over all checked points
    per_layer : dict layer index -> count (layers with violations only)
    overhang_deg : float
    """

    checked: int
    violations: int
    layer: np.ndarray
    points: np.ndarray
    angles_deg: np.ndarray
    max_angle_deg: float
    per_layer: dict
    overhang_deg: float


def surface_without_base(mesh, base_tol: float):
    """The model's boundary triangles without those on the platform (all three vertices within
    ``base_tol`` of it) and their unit outward normals: ``(F (k,3), N (k,3))``."""
    Fb = mesh.boundary_faces
    h = mesh.height
    keep = ~(h[Fb] <= base_tol).all(axis=1)
    Fb = Fb[keep]
    c = np.cross(mesh.V[Fb[:, 1]] - mesh.V[Fb[:, 0]], mesh.V[Fb[:, 2]] - mesh.V[Fb[:, 0]])
    nrm = c / np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-300)
    return Fb, nrm


def overhang_check(
    layers,
    mesh,
    *,
    alpha: float = 0.0,
    beta: float = 1.0,
    mean_normal_scope: str = "layer",
    overhang_deg: float = OVERHANG_DEG,
    base_tol: float = BASE_TOL,
) -> OverhangReport:
    """Test P_V (Eq. 12) at every layer-boundary vertex against the part's outward normal.

    The outward normal is that of the model's boundary triangle nearest to the vertex (faces on
    the platform, all three vertices within ``base_tol`` of it, are left out: the platform holds
    them). A violation is an angle above ``overhang_deg`` (paper: 135 deg).

    Parameters
    ----------
    layers : sequence of Layer; mesh : TetMesh they were cut from
    alpha, beta : float, Eq. 12 weights; mean_normal_scope : "layer" or "island"
    """
    import igl

    if mean_normal_scope not in MEAN_NORMAL_SCOPES:
        raise InputError(f"mean_normal_scope: expected layer or island, got {mean_normal_scope!r}")
    Fb, nrm = surface_without_base(mesh, base_tol)
    pts, pv, lay = [], [], []
    for layer in layers:
        bv = layer.boundary_vertices
        if len(bv) == 0:
            continue
        F = np.asarray(layer.F, np.int64)
        if mean_normal_scope == "island":
            avg = np.zeros((len(layer.V), 3))
            for comp in islands(F):
                Fi = F[comp]
                avg[np.unique(Fi)] = mean_normal(layer.V, Fi)
            A = avg[bv]
        else:
            A = mean_normal(layer.V, F)
        pts.append(layer.V[bv])
        pv.append(nozzle_directions(layer.normals[bv], A, alpha, beta))
        lay.append(np.full(len(bv), layer.index, np.int64))
    if not pts:
        return OverhangReport(
            0,
            0,
            np.zeros(0, np.int64),
            np.zeros((0, 3)),
            np.zeros(0),
            0.0,
            {},
            float(overhang_deg),
        )
    P, D, L = np.vstack(pts), np.vstack(pv), np.concatenate(lay)
    _, fi, _ = igl.point_mesh_squared_distance(P, mesh.V, Fb)
    cosang = np.clip(np.einsum("ij,ij->i", D, nrm[fi]), -1.0, 1.0)
    ang = np.degrees(np.arccos(cosang))
    bad = ang > overhang_deg
    per = {}
    for k, c in zip(*np.unique(L[bad], return_counts=True), strict=True):
        per[int(k)] = int(c)
    return OverhangReport(
        checked=len(P),
        violations=int(bad.sum()),
        layer=L[bad],
        points=P[bad],
        angles_deg=ang[bad],
        max_angle_deg=float(ang.max()),
        per_layer=per,
        overhang_deg=float(overhang_deg),
    )
