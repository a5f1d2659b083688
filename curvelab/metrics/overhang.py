"""Overhang V_O at the boundary-surface vertices of the tet mesh (Eq. 11, §2.5.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from curvelab.errors import InputError
from curvelab.params import BASE_TOL, OVERHANG_DEG
from curvelab.tetmesh import TetMesh, find_base

__all__ = ["vertex_directions", "surface_normals", "Overhang", "overhang"]


def vertex_directions(mesh: TetMesh, direction: np.ndarray) -> np.ndarray:
    """Unit printing direction per vertex ``(n,3)`` from a per-tet or per-vertex field.

    A per-tet field ``(m,3)`` is normalised per tet and averaged into each vertex with tet-volume
    weights; a per-vertex field ``(n,3)`` is just normalised (a mesh with as many tets as vertices
    takes it as per-vertex). Vertices with a zero result get ``mesh.up``.
    """
    D = np.asarray(direction, dtype=np.float64)
    n, m = mesh.n_vertices, mesh.n_tets
    if D.ndim != 2 or D.shape[1] != 3 or D.shape[0] not in (n, m):
        raise InputError(
            f"direction: expected shape ({n},3) per vertex or ({m},3) per tet, got {D.shape}"
        )
    if not np.all(np.isfinite(D)):
        raise InputError(f"direction: {int((~np.isfinite(D)).any(1).sum())} rows are not finite")
    if D.shape[0] != n:
        nd = np.linalg.norm(D, axis=1, keepdims=True)
        U = np.divide(D, nd, out=np.zeros_like(D), where=nd > 0) * np.abs(mesh.volumes)[:, None]
        D = np.zeros((n, 3))
        for c in range(4):
            np.add.at(D, mesh.T[:, c], U)
    nd = np.linalg.norm(D, axis=1, keepdims=True)
    return np.where(nd > 0, D / np.where(nd > 0, nd, 1.0), mesh.up[None, :])


def surface_normals(mesh: TetMesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Outward unit normals and areas at the boundary-surface vertices.

    Returns
    -------
    ids : (s,) int64 ``mesh.surface_vertices``
    normals : (s,3) area-weighted unit outward normals
    area : (s,) vertex areas (a third of the incident boundary triangles' area), mm^2
    """
    BF = mesh.boundary_faces
    ids = mesh.surface_vertices
    c = np.cross(mesh.V[BF[:, 1]] - mesh.V[BF[:, 0]], mesh.V[BF[:, 2]] - mesh.V[BF[:, 0]])
    N = np.zeros((mesh.n_vertices, 3))
    A = np.zeros(mesh.n_vertices)
    a = 0.5 * np.linalg.norm(c, axis=1) / 3.0
    for k in range(3):
        np.add.at(N, BF[:, k], c)
        np.add.at(A, BF[:, k], a)
    N = N[ids]
    nn = np.linalg.norm(N, axis=1, keepdims=True)
    return ids, np.divide(N, nn, out=np.zeros_like(N), where=nn > 0), A[ids]


@dataclass(frozen=True, eq=False)
class Overhang:
    """Overhang at the part's boundary-surface vertices (§2.5.3).

    Attributes
    ----------
    vertices : (s,) int64 surface vertex ids (``mesh.surface_vertices``)
    angle_deg : (s,) angle between printing direction and outward normal, degrees
    supported : (s,) bool, vertices standing on the platform (never overhangs)
    mask : (s,) bool, overhanging vertices (angle > threshold and not supported)
    count : int, V_O
    area : float, overhanging area (vertex areas of the overhanging vertices), mm^2
    """

    vertices: np.ndarray
    angle_deg: np.ndarray
    supported: np.ndarray
    mask: np.ndarray
    count: int
    area: float


def overhang(
    mesh: TetMesh,
    direction: np.ndarray,
    *,
    overhang_deg: float = OVERHANG_DEG,
    base: np.ndarray | None = None,
    base_tol: float = BASE_TOL,
) -> Overhang:
    """Overhanging boundary-surface vertices, V_O (Eq. 11 with the 135 deg criterion).

    Parameters
    ----------
    mesh : TetMesh
    direction : (n,3) per-vertex or (m,3) per-tet printing direction (grad phi, any length)
    overhang_deg : float
        A vertex overhangs where angle(direction, outward normal) > this, degrees.
    base : (b,) int64, optional
        Vertices standing on the platform (the field's base); default: :func:`find_base`
        with ``base_tol``.
    base_tol : float
        mm, used only when ``base`` is None.

    Returns
    -------
    Overhang
    """
    if not (90.0 <= overhang_deg <= 180.0):
        raise InputError(f"overhang_deg: must be in [90, 180] degrees, got {overhang_deg}")
    D = vertex_directions(mesh, direction)
    ids, N, A = surface_normals(mesh)
    cosang = np.clip(np.einsum("ij,ij->i", D[ids], N), -1.0, 1.0)
    ang = np.degrees(np.arccos(cosang))
    if base is None:
        base = find_base(mesh, base_tol)
    on_base = np.zeros(mesh.n_vertices, dtype=bool)
    on_base[np.asarray(base, dtype=np.int64)] = True
    supported = on_base[ids]
    mask = (ang > overhang_deg) & ~supported & (np.linalg.norm(N, axis=1) > 0)
    return Overhang(
        vertices=ids,
        angle_deg=ang,
        supported=supported,
        mask=mask,
        count=int(mask.sum()),
        area=float(A[mask].sum()),
    )
