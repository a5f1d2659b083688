"""Tetrahedral meshes: the container every stage takes, geometry helpers, validation, base.

Contract: ``V (n,3) float64`` in mm, ``T (m,4) int64`` positively oriented
(``(b-a) x (c-a) . (d-a) > 0``), every vertex used, one connected component expected.
The build direction ``up`` is a unit vector; the platform is the lowest point along it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from curvelab.errors import InputError

__all__ = [
    "TetMesh",
    "parse_up",
    "tet_volumes",
    "boundary_faces",
    "mean_edge_length",
    "tet_edges",
    "find_base",
]

_AXES = {"x": 0, "y": 1, "z": 2}


def parse_up(up) -> np.ndarray:
    """Build direction from an axis name (``"+y"``, ``"-z"``, ``"y"``) or a 3-vector.

    Returns a unit ``(3,)`` float64 vector; raises :class:`InputError` naming ``up``.
    """
    if isinstance(up, str):
        s = up.strip().lower()
        sign = -1.0 if s.startswith("-") else 1.0
        s = s.lstrip("+-")
        if s in _AXES:
            v = np.zeros(3)
            v[_AXES[s]] = sign
            return v
        try:
            up = [float(c) for c in s.replace(" ", "").split(",")]
            up = [sign * c for c in up[:1]] + up[1:]
        except ValueError:
            raise InputError(f"up: expected an axis like +z or -y, or 'x,y,z', got {up!r}") from None
    v = np.asarray(up, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise InputError(f"up: expected a non-zero finite 3-vector, got {up!r}")
    return v / np.linalg.norm(v)


@dataclass(frozen=True, eq=False)
class TetMesh:
    """A validated tetrahedral mesh with its build direction.

    Attributes
    ----------
    V : (n,3) float64 array, mm
    T : (m,4) int64 array, positively oriented
    up : (3,) float64 unit build direction (default +z)
    scale : float, factor already applied to the file's coordinates
    source : str, where it came from (file name or generator)
    """

    V: np.ndarray
    T: np.ndarray
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    scale: float = 1.0
    source: str = ""
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_vertices(self) -> int:
        return len(self.V)

    @property
    def n_tets(self) -> int:
        return len(self.T)

    @property
    def height(self) -> np.ndarray:
        """(n,) height of each vertex above the platform along ``up``, mm."""
        if "height" not in self._cache:
            h = self.V @ self.up
            self._cache["height"] = h - h.min()
        return self._cache["height"]

    @property
    def volumes(self) -> np.ndarray:
        """(m,) tet volumes, mm^3."""
        if "vol" not in self._cache:
            self._cache["vol"] = tet_volumes(self.V, self.T)
        return self._cache["vol"]

    @property
    def boundary_faces(self) -> np.ndarray:
        """(k,3) outward-oriented boundary triangles."""
        if "bf" not in self._cache:
            self._cache["bf"] = boundary_faces(self.T)
        return self._cache["bf"]

    @property
    def surface_vertices(self) -> np.ndarray:
        """Sorted ids of the vertices on the boundary surface."""
        if "sv" not in self._cache:
            self._cache["sv"] = np.unique(self.boundary_faces)
        return self._cache["sv"]

    @property
    def mean_edge_length(self) -> float:
        if "h" not in self._cache:
            self._cache["h"] = mean_edge_length(self.V, self.T)
        return self._cache["h"]

    @property
    def centroids(self) -> np.ndarray:
        """(m,3) tet centroids, mm."""
        if "cen" not in self._cache:
            self._cache["cen"] = self.V[self.T].mean(axis=1)
        return self._cache["cen"]

    def bbox_diagonal(self) -> float:
        return float(np.linalg.norm(self.V.max(0) - self.V.min(0)))

    def stats(self) -> dict:
        """Plain-number summary for reports and ``summary.json``."""
        lo, hi = self.V.min(0), self.V.max(0)
        return {
            "source": self.source,
            "vertices": int(self.n_vertices),
            "tets": int(self.n_tets),
            "surface_triangles": int(len(self.boundary_faces)),
            "surface_vertices": int(len(self.surface_vertices)),
            "volume_mm3": float(self.volumes.sum()),
            "bbox_min_mm": lo.tolist(),
            "bbox_max_mm": hi.tolist(),
            "height_mm": float(self.height.max()),
            "mean_edge_mm": float(self.mean_edge_length),
            "up": self.up.tolist(),
            "scale": float(self.scale),
        }


def tet_volumes(V: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Signed volumes ``(b-a) x (c-a) . (d-a) / 6`` of each tet, ``(m,)``."""
    a, b, c, d = (V[T[:, i]] for i in range(4))
    return np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) / 6.0


# Faces of tet (0,1,2,3) oriented outward for a positively oriented tet.
_TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
_TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


def boundary_faces(T: np.ndarray) -> np.ndarray:
    """Faces used by exactly one tet, oriented outward, ``(k,3)`` int64."""
    F = T[:, _TET_FACES].reshape(-1, 3)
    key = np.sort(F, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return F[cnt[inv.ravel()] == 1].astype(np.int64)


def tet_edges(T: np.ndarray) -> np.ndarray:
    """Unique undirected edges ``(e,2)`` with ``E[:,0] < E[:,1]``."""
    E = np.sort(T[:, _TET_EDGES].reshape(-1, 2), axis=1)
    return np.unique(E, axis=0)


def mean_edge_length(V: np.ndarray, T: np.ndarray) -> float:
    E = tet_edges(T)
    return float(np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).mean())


def find_base(mesh: TetMesh, tol: float = 0.5) -> np.ndarray:
    """Base (heat-source) vertices: boundary-surface vertices within ``tol`` mm of the platform.

    Parameters
    ----------
    mesh : TetMesh
    tol : float
        Distance above the lowest point along ``mesh.up``, mm (DESIGN: ``base_tol`` = 0.5).

    Returns
    -------
    (b,) int64 sorted vertex ids. Raises :class:`InputError` when none is found.
    """
    if not np.isfinite(tol) or tol < 0:
        raise InputError(f"base_tol: must be a finite distance >= 0 mm, got {tol}")
    sv = mesh.surface_vertices
    base = sv[mesh.height[sv] <= tol]
    if len(base) == 0:
        raise InputError(
            f"no base vertices: no surface vertex within {tol} mm of the platform", mesh.source
        )
    return base.astype(np.int64)
