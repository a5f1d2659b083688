"""Tetrahedral meshes: the container every stage takes, geometry helpers, validation, base.

Contract: ``V (n,3) float64`` in mm, ``T (m,4) int64`` positively oriented
(``(b-a) x (c-a) . (d-a) > 0``), every vertex used, one connected component expected.
The build direction ``up`` is a unit vector; the platform is the lowest point along it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from curvelab.errors import InputError
from curvelab.meshops import _TET_EDGES, boundary_faces, cross_rows

# Relative tolerance for degenerate elements: a triangle is degenerate when its area is at most
# _REL_TOL * d^2 and a tet when |volume| <= _REL_TOL * d * l^2 (l its longest edge: flat), d the
# bounding-box diagonal. Far above double-precision round-off (~1e-16 d), far below any
# printable element.
_REL_TOL = 1e-12

__all__ = [
    "TetMesh",
    "MAX_COORD_MM",
    "MIN_EXTENT_MM",
    "MAX_TARGET_TETS",
    "parse_up",
    "check_scale",
    "check_target_tets",
    "check_extent",
    "tet_volumes",
    "mean_edge_length",
    "tet_edges",
    "find_base",
    "check_surface",
    "validate",
]

_AXES = {"x": 0, "y": 1, "z": 2}
_AXIS_RE = re.compile(r"^([+-]?)([xyz])$")

# Bounds on a model's coordinates once scaled to mm (checked by load_model and validate). Beyond
# 1 km a printer has no use for the model and tet volumes (d^3) lose their meaning; below 1 nm
# across, volumes approach round-off and every tet would look degenerate.
MAX_COORD_MM = 1e6
MIN_EXTENT_MM = 1e-6
# Largest tet count TetGen is asked for unless the caller raises ``max_tets`` explicitly:
# ~5e6 tets take several GiB through the field and slicing stages.
MAX_TARGET_TETS = 5_000_000


def _real_array(x, name: str, src=None) -> np.ndarray:
    """``x`` as a float64 array; bools, strings, complex, ragged lists and other objects refused."""
    try:
        a = np.asarray(x)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{name}: expected a rectangular array of numbers", src) from None
    if a.dtype.kind == "O":  # a list holding Python objects: keep it only if it is all numbers
        try:
            a = np.array(a.tolist())
        except (TypeError, ValueError, OverflowError):
            raise InputError(f"{name}: expected a rectangular array of numbers", src) from None
    if a.dtype.kind not in "iuf":
        what = {"b": "bool", "c": "complex", "U": "strings", "S": "bytes", "O": "objects"}
        got = what.get(a.dtype.kind, str(a.dtype))
        raise InputError(f"{name}: expected real coordinates, got {got}", src)
    with np.errstate(over="ignore"):
        return np.array(a, dtype=np.float64)


def parse_up(up) -> np.ndarray:
    """Build direction from an axis name (``"+y"``, ``"-z"``, ``"y"``) or a 3-vector.

    Parameters
    ----------
    up : str or (3,) array_like
        An axis with an optional sign, a vector written ``"x,y,z"`` (commas or spaces), or
        three numbers; any finite non-zero length (it is normalised by its largest component
        first, so ``"1e200,1e200,0"`` gives ``[0.707, 0.707, 0]`` without overflow).

    Returns
    -------
    (3,) float64 unit vector.

    Raises
    ------
    InputError
        Naming ``up``: not an axis or three numbers, a zero, NaN or infinite component.

    Examples
    --------
    >>> parse_up("-y").tolist()
    [0.0, -1.0, 0.0]
    >>> parse_up("0,3,4").tolist()
    [0.0, 0.6, 0.8]
    """
    shown = repr(up)[:60]
    if isinstance(up, str):
        s = up.strip().lower()
        m = _AXIS_RE.match(s)
        if m:
            v = np.zeros(3)
            v[_AXES[m.group(2)]] = -1.0 if m.group(1) == "-" else 1.0
            return v
        try:
            up = [float(c) for c in re.split(r"[\s,]+", s) if c]
        except ValueError:
            raise InputError(
                f"up: expected an axis like +z or -y, or 'x,y,z', got {shown}"
            ) from None
    v = _real_array(up, "up").reshape(-1)
    if v.shape != (3,):
        raise InputError(f"up: expected 3 components, got {v.size} ({shown})")
    if not np.all(np.isfinite(v)):
        raise InputError(f"up: expected finite components, got {shown}")
    big = float(np.abs(v).max())
    if big == 0.0:
        raise InputError(f"up: the build direction is the zero vector ({shown})")
    v = v / big  # largest component +-1: the norm below cannot overflow or underflow
    return v / np.linalg.norm(v)


def check_scale(scale) -> float:
    """``scale`` as a finite float > 0, or :class:`InputError` naming ``scale``."""
    if isinstance(scale, bool | np.bool_) or not isinstance(
        scale, int | float | np.floating | np.integer
    ):
        raise InputError(f"scale: expected a number, got {repr(scale)[:40]}")
    try:
        value = float(scale)
    except OverflowError:  # an int beyond float range
        value = float("inf")
    if not (np.isfinite(value) and value > 0):
        raise InputError(f"scale: expected a finite factor > 0, got {repr(scale)[:40]}")
    return value


def check_target_tets(target_tets, max_tets: int = MAX_TARGET_TETS) -> int | None:
    """``target_tets`` as an int in ``1..max_tets`` (``None`` passes through).

    Raises :class:`InputError` naming ``target_tets``; above ``max_tets`` the message says how
    to raise the limit (``max_tets``), which is a bound on work, not on validity.
    """
    if target_tets is None:
        return None
    ok = not isinstance(target_tets, bool | np.bool_) and isinstance(
        target_tets, int | float | np.integer | np.floating
    )
    if ok and isinstance(target_tets, float | np.floating):
        ok = bool(np.isfinite(target_tets)) and float(target_tets).is_integer()
    if not ok or target_tets < 1:
        raise InputError(f"target_tets: expected a positive integer, got {repr(target_tets)[:40]}")
    n = int(target_tets)
    if n > max_tets:
        raise InputError(
            f"target_tets: {n} is above the limit of {max_tets} tetrahedra "
            "(raise max_tets, --max-tets on the command line, to allow it)"
        )
    return n


def check_extent(V: np.ndarray, *, name: str = "V", src=None) -> None:
    """Refuse coordinates beyond :data:`MAX_COORD_MM` (and, with them, any overflow).

    ``V (n,3)`` float64, mm, already finite. The message names ``name`` (``scale=...`` when the
    caller scaled the model) and the largest coordinate.
    """
    if len(V) == 0:
        return
    big = np.abs(V).max(axis=1)
    i = int(np.argmax(big))
    if big[i] > MAX_COORD_MM:
        raise InputError(
            f"{name}: coordinates reach {big[i]:.3g} mm (vertex {i}), beyond the limit of "
            f"{MAX_COORD_MM:.0e} mm (1 km); is the model in other units?",
            src,
        )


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

    @classmethod
    def from_arrays(cls, V, T, *, up="+z", scale: float = 1.0, source: str = "") -> TetMesh:
        """Validate ``V``, ``T`` with :func:`validate` and wrap them; see :attr:`findings`.

        ``V`` is taken as already scaled (``scale`` is only recorded). Raises
        :class:`InputError` for unusable meshes.
        """
        scale = check_scale(scale)
        up = parse_up(up)
        V, T, findings = validate(V, T, source=source)
        mesh = cls(V=V, T=T, up=up, scale=scale, source=source)
        mesh._cache["findings"] = tuple(findings)
        return mesh

    @property
    def findings(self) -> tuple[str, ...]:
        """What :func:`validate` repaired or noticed when the mesh was built (may be empty)."""
        return self._cache.get("findings", ())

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
            self._cache["sv"] = _unique_ints(self.boundary_faces.ravel())
        return self._cache["sv"]

    @property
    def mean_edge_length(self) -> float:
        if "h" not in self._cache:
            cut = self._cache.get("tet_edge_ids")  # (edges, per-tet ids) once layers were cut
            E = cut[0] if cut is not None else tet_edges(self.T)  # the same sorted edges
            self._cache["h"] = float(
                np.linalg.norm(self.V[E[:, 0]] - self.V[E[:, 1]], axis=1).mean()
            )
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
    return np.einsum("ij,ij->i", cross_rows(b - a, c - a), d - a) / 6.0


def tet_edges(T: np.ndarray) -> np.ndarray:
    """Unique undirected edges ``(e,2)`` with ``E[:,0] < E[:,1]``."""
    E = np.sort(T[:, _TET_EDGES].reshape(-1, 2), axis=1).astype(np.int64)
    if len(E) == 0:
        return E
    n = int(E.max()) + 1
    key = _unique_ints(E[:, 0] * n + E[:, 1])  # integer keys: the rows' order, ~10x faster
    return np.stack(np.divmod(key, n), axis=1)


def _unique_ints(x: np.ndarray) -> np.ndarray:
    """``np.unique(x)`` for a 1-D integer array by sorting: numpy 2.4's hash-based unique takes
    1.3 s on 2.5M int64 here, a sort and a comparison 0.04 s."""
    s = np.sort(x)
    return s[np.r_[True, s[1:] != s[:-1]]] if len(s) else s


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


def _first_pairs(E: np.ndarray, k: int = 3) -> str:
    return ", ".join(f"({int(a)}, {int(b)})" for a, b in E[:k])


def _check_finite(V: np.ndarray, name: str, src) -> None:
    bad = ~np.all(np.isfinite(V), axis=1)
    if bad.any():
        raise InputError(
            f"{name}: {int(bad.sum())} vertices have non-finite coordinates "
            f"(first: {int(np.flatnonzero(bad)[0])})",
            src,
        )


def check_surface(Vs, Fs, *, source: str = "") -> tuple[np.ndarray, np.ndarray]:
    """Check that a triangle surface can be tetrahedralised: finite, in range, closed, manifold.

    Parameters
    ----------
    Vs : (n,3) array_like, vertex positions (any length unit)
    Fs : (k,3) array_like of int, triangles (0-based)
    source : str
        Name used in error messages (file name or argument).

    Returns
    -------
    Vs : (n,3) float64, Fs : (k,3) int64 (copies).

    Raises
    ------
    InputError
        Bad shapes, non-finite coordinates, indices out of range, zero-area triangles, open
        boundary edges (used by one triangle) or non-manifold edges (used by more than two);
        the message gives the count, the first few edges as vertex pairs and what to do.
    """
    src = source or None
    V = _real_array(Vs, "surface vertices", src)
    F = _as_index_array(Fs, "surface triangles", src)
    if V.ndim != 2 or V.shape[1] != 3:
        raise InputError(f"surface vertices: expected shape (n,3), got {V.shape}", src)
    if F.ndim != 2 or F.shape[1] != 3:
        raise InputError(f"surface triangles: expected shape (k,3), got {F.shape}", src)
    if len(V) == 0 or len(F) == 0:
        raise InputError(f"surface is empty ({len(V)} vertices, {len(F)} triangles)", src)
    _check_finite(V, "surface", src)
    check_face_indices(F, len(V), src)
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    bad = area2 / 2 <= _REL_TOL * diag**2
    if bad.any():
        raise InputError(
            f"surface: {int(bad.sum())} triangles have zero area "
            f"(first: triangle {int(np.flatnonzero(bad)[0])}); merge near-coincident vertices, "
            "then remove degenerate faces (pymeshlab: meshing_merge_close_vertices, "
            "meshing_remove_null_faces)",
            src,
        )
    E = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key, cnt = np.unique(E, axis=0, return_counts=True)
    open_e = key[cnt == 1]
    if len(open_e):
        raise InputError(
            f"surface is open: {len(open_e)} boundary edges used by one triangle only "
            f"(first: {_first_pairs(open_e)}); close the surface, "
            "e.g. with pymeshlab's meshing_close_holes, or use --mesher ftetwild "
            "(fTetWild fills open, self-intersecting and non-manifold surfaces)",
            src,
        )
    nm = key[cnt > 2]
    if len(nm):
        raise InputError(
            f"surface is not manifold: {len(nm)} edges used by more than two triangles "
            f"(first: {_first_pairs(nm)}); repair non-manifold edges, "
            "e.g. with pymeshlab's meshing_repair_non_manifold_edges, or use --mesher ftetwild",
            src,
        )
    return V, F


def check_face_indices(F: np.ndarray, n_vertices: int, src) -> None:
    """Raise :class:`InputError` unless every triangle of ``F`` indexes ``0..n_vertices-1``."""
    bad = np.any((F < 0) | (F >= n_vertices), axis=1)
    if bad.any():
        raise InputError(
            f"surface: {int(bad.sum())} triangles have vertex indices outside "
            f"0..{n_vertices - 1} (first: triangle {int(np.flatnonzero(bad)[0])})",
            src,
        )


def _as_index_array(T, name: str, src) -> np.ndarray:
    """``T`` as int64: integer arrays, or floats that hold whole numbers; nothing else."""
    try:
        T = np.asarray(T)
        if T.dtype.kind == "O":  # a list of Python objects: keep it only if it is all numbers
            T = np.array(T.tolist())
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{name}: expected a rectangular array of vertex indices", src) from None
    if T.dtype.kind in "iu":
        if T.dtype.kind == "u" and T.size and T.max() > np.iinfo(np.int64).max:
            raise InputError(f"{name}: vertex indices beyond the int64 range", src)
        return T.astype(np.int64)
    if T.dtype.kind == "f":
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(T) | (T != np.round(T)) | (np.abs(T) > 2.0**62)
        if bad.any():
            rows = np.flatnonzero(bad.reshape(len(T), -1).any(axis=1)) if T.ndim else [0]
            raise InputError(
                f"{name}: {int(bad.sum())} indices are not integers (first: row {int(rows[0])})",
                src,
            )
        return T.astype(np.int64)
    what = {"b": "bool", "c": "complex", "U": "strings", "S": "bytes", "O": "objects"}
    got = what.get(T.dtype.kind, str(T.dtype))
    raise InputError(f"{name}: expected integer vertex indices, got {got}", src)


def _first_of_each_vertex_set(T: np.ndarray) -> np.ndarray:
    """``(m,) bool``: tet i is the first with its vertex set (rows compared sorted; two int64
    keys and a stable sort, ~4x faster than ``np.unique(..., axis=0)``)."""
    S = np.sort(T, axis=1)
    n = int(S.max()) + 1
    k1, k2 = S[:, 0] * n + S[:, 1], S[:, 2] * n + S[:, 3]  # n < 3e9 vertices
    order = np.lexsort((k2, k1))
    a, b = k1[order], k2[order]
    first = np.ones(len(T), dtype=bool)
    first[1:] = (a[1:] != a[:-1]) | (b[1:] != b[:-1])
    keep = np.zeros(len(T), dtype=bool)
    keep[order[first]] = True
    return keep


def _flat_tets(V, T, vol, diag) -> np.ndarray:
    """Tets whose fourth vertex lies within round-off of the others' plane:
    ``|vol| <= _REL_TOL * d * l^2``, ``l`` the tet's longest edge, ``d`` the bounding-box
    diagonal (coordinates of size ``d`` carry ~1e-16 d of round-off). Scaled by the tet's own
    size, so a finely graded mesh's small, well-shaped tets are not flat (a TetGen mesh of a
    54 mm supertoroid has tets of 4e-8 mm^3, 7e-4 of its median: below 1e-12 d^3)."""
    bad = np.abs(vol) <= _REL_TOL * diag**3  # a superset: l <= d
    if bad.any():
        idx = np.flatnonzero(bad)
        P = V[T[idx]]  # (k,4,3)
        l2 = np.max([((P[:, i] - P[:, j]) ** 2).sum(1) for i, j in _TET_EDGES], axis=0)
        bad[idx] = np.abs(vol[idx]) <= _REL_TOL * diag * l2
    return bad


def validate(V, T, *, source: str = "", return_map: bool = False):
    """Check and repair a tetrahedral mesh so that it meets the :class:`TetMesh` contract.

    Errors (raise :class:`InputError`, one line: source, what, how many, first index):
    wrong shapes or dtypes, empty mesh, non-finite coordinates, indices out of range,
    zero-volume tets (``|vol| <= 1e-12 * d * l^2``, d the bounding-box diagonal, l the tet's
    longest edge: flat to round-off).

    Repairs and notes (returned as ``findings``, the mesh stays usable): inverted tets are
    re-oriented (two vertices swapped), duplicate tets (same vertex set) removed, unused
    vertices removed (indices remapped), several connected components reported.

    Parameters
    ----------
    V : (n,3) array_like, float64-convertible, mm
    T : (m,4) array_like, int64-convertible vertex indices (0-based)
    source : str
        Name in messages (file name).
    return_map : bool
        Also return ``vmap (n,) int64``: the new index of each input vertex, -1 if removed.

    Returns
    -------
    V : (n',3) float64, T : (m',4) int64 positively oriented, findings : list of str
    (and ``vmap`` when ``return_map``). Inputs are never modified.

    Examples
    --------
    >>> V = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [5, 5, 5]]
    >>> V2, T2, notes = validate(V, [[0, 2, 1, 3]])
    >>> T2.tolist()
    [[0, 2, 3, 1]]
    >>> for note in notes:
    ...     print(note)
    T: re-oriented 1 inverted tetrahedra (first: 0)
    V: removed 1 unused vertices (first: 4)
    """
    src = source or None
    V = _real_array(V, "V", src)
    T = _as_index_array(T, "T", src)
    if V.ndim != 2 or V.shape[1] != 3:
        raise InputError(f"V: expected shape (n,3), got {V.shape}", src)
    if T.ndim != 2 or T.shape[1] != 4:
        raise InputError(f"T: expected shape (m,4), got {T.shape}", src)
    if len(V) == 0:
        raise InputError("V: mesh has no vertices", src)
    if len(T) == 0:
        raise InputError("T: mesh has no tetrahedra", src)
    _check_finite(V, "V", src)
    check_extent(V, src=src)
    n = len(V)
    bad = np.any((T < 0) | (T >= n), axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"T: {int(bad.sum())} tetrahedra have vertex indices outside 0..{n - 1} "
            f"(first: {i}, {T[i].tolist()})",
            src,
        )
    findings: list[str] = []
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    vol = tet_volumes(V, T)
    bad = _flat_tets(V, T, vol, diag)
    if bad.all():
        raise InputError(
            f"T: all {len(T)} tetrahedra have zero volume (a flat or collapsed mesh)", src
        )
    if bad.any():
        raise InputError(
            f"T: {int(bad.sum())} tetrahedra have zero volume "
            f"(first: {int(np.flatnonzero(bad)[0])})",
            src,
        )
    neg = vol < 0
    if neg.any():
        T[neg] = T[neg][:, [0, 1, 3, 2]]
        findings.append(
            f"T: re-oriented {int(neg.sum())} inverted tetrahedra "
            f"(first: {int(np.flatnonzero(neg)[0])})"
        )
    keep = _first_of_each_vertex_set(T)
    if not keep.all():
        findings.append(
            f"T: removed {int((~keep).sum())} duplicate tetrahedra "
            f"(first: {int(np.flatnonzero(~keep)[0])})"
        )
        T = T[keep]
    used = np.zeros(n, dtype=bool)
    used[T.ravel()] = True
    vmap = np.full(n, -1, dtype=np.int64)
    vmap[used] = np.arange(int(used.sum()))
    if not used.all():
        findings.append(
            f"V: removed {int((~used).sum())} unused vertices "
            f"(first: {int(np.flatnonzero(~used)[0])})"
        )
        V = V[used]
        T = vmap[T]
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rows = np.repeat(T[:, 0], 3)
    cols = T[:, 1:].ravel()
    g = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(len(V), len(V)))
    ncomp, labels = connected_components(g, directed=False)
    if ncomp > 1:
        sizes = np.sort(np.bincount(labels[T[:, 0]], minlength=ncomp))[::-1]
        shown = ", ".join(str(int(k)) for k in sizes[:5]) + (", ..." if ncomp > 5 else "")
        findings.append(f"T: {ncomp} connected components (tets per component: {shown})")
    if return_map:
        return V, T, findings, vmap
    return V, T, findings
