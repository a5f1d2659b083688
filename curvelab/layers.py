"""Curved layers by marching tetrahedra (paper §2.4, Eq. 5).

Takes a tet mesh and a per-vertex fabrication field ``phi (n,)``; gives, per iso-value, a
:class:`Layer`: a welded triangle mesh whose normals point along ``grad phi``, its boundary
loops, and the local thickness (distance to the previous layer, or to the platform).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Layer"]


@dataclass(frozen=True, eq=False)
class Layer:
    """One curved layer.

    Attributes
    ----------
    index : int, 0 for the first layer above the platform
    value : float, iso-value of phi (mm for geodesic/planar fields)
    V : (k,3) float64 vertices, mm
    F : (f,3) int64 triangles, oriented so that face normals point along grad phi
    normals : (k,3) float64 unit vertex normals (area-weighted face normals, along grad phi)
    face_tet : (f,) int64 id of the tet each triangle was cut from
    boundary_loops : tuple of (l,) int64 arrays, closed loops of vertex ids (first != last)
    thickness : (k,) float64 local thickness at each vertex: distance to the previous layer
        (for the first layer: height above the platform), mm
    """

    index: int
    value: float
    V: np.ndarray
    F: np.ndarray
    normals: np.ndarray
    face_tet: np.ndarray
    boundary_loops: tuple
    thickness: np.ndarray

    @property
    def n_vertices(self) -> int:
        return len(self.V)

    @property
    def area(self) -> float:
        a = self.V[self.F[:, 1]] - self.V[self.F[:, 0]]
        b = self.V[self.F[:, 2]] - self.V[self.F[:, 0]]
        return float(0.5 * np.linalg.norm(np.cross(a, b), axis=1).sum())

    @property
    def boundary_vertices(self) -> np.ndarray:
        if not self.boundary_loops:
            return np.zeros(0, dtype=np.int64)
        return np.concatenate(self.boundary_loops)
