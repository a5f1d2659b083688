"""Procedural test models: deterministic solids of genus 1, 2 and 3 with real overhangs.

Stage contract (DESIGN.md "Data"): each generator returns a :class:`curvelab.tetmesh.TetMesh`
in millimetres, build direction ``+z``, with a flat base on the plane ``z = 0`` (the platform),
so that :func:`curvelab.tetmesh.find_base` finds a flat face. Same arguments, same mesh, bit for
bit (no randomness anywhere; TetGen and pymeshlab are deterministic for a given input).

Models (``size`` is the largest dimension of the solid before its base is cut, mm):

``ring`` (genus 1)
    A torus standing upright (axis along y) on a flat cut through the bottom of its tube.
    The ceiling of the hole and the lower outside of the tube overhang.
``genus2``
    A figure-eight plate (two rings merged at the waist, a smooth union) standing upright in
    the xz plane, thickness along y, rounded edges. Both hole ceilings overhang.
``genus3``
    A bar standing upright with three holes through it, one above the other, rounded edges.
``overhang`` (genus 0)
    An upright T (a square stem under a wide cap), built from exact planes, so its overhang is
    known in closed form: the cap's underside outside the stem, area ``(W - s) * D`` mm^2 with
    outward normal ``-z`` (see :attr:`Shape.overhang_area`).

Method for the curved solids: a smooth signed-distance-like function ``sdf`` of the uncut solid
(``< 0`` inside; smooth unions), sampled on a grid whose cubes are split into six tetrahedra
each (Kuhn / Freudenthal: every cube uses the diagonal from its lowest to its highest corner, so
neighbouring cubes share face diagonals); its zero set is extracted by marching tetrahedra
(:func:`curvelab.layers.extract_isosurface`, normals along ``grad sdf``, i.e. outward), remeshed
isotropically (pymeshlab), projected back onto ``sdf = 0``, then cut by the plane ``z = 0``:
triangles are split exactly at the plane, the points of the cut are moved onto the crease curve
``sdf(x, y, 0) = 0`` and the footprint is filled with a quality planar triangulation (Triangle,
through ``igl.triangle``), so the base is one flat face bounded by a sharp crease. TetGen
(:func:`curvelab.mesher.tetrahedralize`) fills the closed surface.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from curvelab.errors import InputError
from curvelab.mesher import tetrahedralize
from curvelab.tetmesh import TetMesh

__all__ = [
    "Shape",
    "MODELS",
    "SHAPES",
    "shape",
    "make",
    "ring",
    "genus2",
    "genus3",
    "overhang_part",
    "mesh_shape",
    "implicit_surface",
    "sampled_volume",
    "default_model_path",
    "bundled_path",
    "data_dir",
    "BUNDLED",
    "DEFAULT_MODEL",
]

# Sizes accepted by the generators, mm: printable parts (the brief asks for 60-100 mm) and a
# margin either way for tests and bigger machines.
_SIZE_RANGE = (10.0, 500.0)
# Tet counts accepted: below ~500 the thin walls are not resolved; above 2e6 TetGen is slow.
_TETS_RANGE = (500, 2_000_000)
# Output coordinates are rounded to this many decimals (mm).
_DECIMALS = 6


# --------------------------------------------------------------------------------------------
# Shapes: implicit functions with their bounds and, where known, exact figures
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class Shape:
    """A solid standing on the plane ``z = 0``, described by an implicit function, in mm.

    The solid is ``{sdf < 0} ∩ {z >= 0}``; :meth:`f` is its implicit function.

    Attributes
    ----------
    name : str
        Registry name (``"ring"``, ``"genus2"``, ...).
    size : float
        Largest dimension before the base cut, mm.
    sdf : callable
        ``sdf(P (k,3) float64) -> (k,) float64`` of the solid before the base cut: negative
        inside, a signed distance near its surface (unit gradient), mm. Smooth, except for
        :attr:`boxes` solids.
    lo, hi : (3,) float64
        A box containing ``{sdf < 0}`` (``lo[2] < 0`` where the cut removes material), mm.
    genus : int
        Number of handles (through-holes).
    volume : float or None
        Exact volume of the cut solid, mm^3, where known (closed form or 1-D quadrature).
    overhang_area : float or None
        Exact area of the boundary whose outward normal makes more than 135 deg with ``+z``,
        not counting the base face on the platform, mm^2, where known.
    feature : float
        Smallest wall or hole dimension, mm (the surface mesh must resolve it).
    boxes : tuple of (lo (3,), hi (3,))
        Solids made of axis-aligned boxes only: the boxes whose union is the solid (meshed
        exactly, without sampling).
    """

    name: str
    size: float
    sdf: Callable[[np.ndarray], np.ndarray]
    lo: np.ndarray
    hi: np.ndarray
    genus: int
    volume: float | None = None
    overhang_area: float | None = None
    feature: float = 0.0
    boxes: tuple = ()

    def f(self, P: np.ndarray) -> np.ndarray:
        """Implicit function of the cut solid, ``max(sdf, -z)``: ``(k,3) -> (k,)``, mm."""
        P = np.asarray(P, dtype=float)
        return np.maximum(self.sdf(P), -P[:, 2])

    @property
    def cut_lo(self) -> np.ndarray:
        """Lower corner of the cut solid's box (``z = 0``)."""
        return np.array([self.lo[0], self.lo[1], max(self.lo[2], 0.0)])


def _smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (blend radius about ``k``, mm); ``min(a, b)`` when ``k = 0``."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


def _rounded_extrusion(d2: np.ndarray, y: np.ndarray, half: float, rr: float) -> np.ndarray:
    """Extrude a 2-D signed distance ``d2`` along y to ``|y| <= half``, edges rounded by ``rr``."""
    qx = d2 + rr
    qy = np.abs(y) - half + rr
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    return np.minimum(np.maximum(qx, qy), 0.0) + outside - rr


def _check_size(size) -> float:
    if isinstance(size, bool) or not isinstance(size, int | float) or not math.isfinite(size):
        raise InputError(f"size: expected a finite length in mm, got {size!r}")
    if not (_SIZE_RANGE[0] <= size <= _SIZE_RANGE[1]):
        raise InputError(
            f"size: must be in [{_SIZE_RANGE[0]:g}, {_SIZE_RANGE[1]:g}] mm, got {size}"
        )
    return float(size)


def _ring_shape(size: float) -> Shape:
    # Outer diameter = size; tube radius 0.3 of the outer radius; cut a quarter of the tube.
    ro = size / 2
    r = 0.3 * ro
    R = ro - r
    cut = 0.25 * r
    zc = ro - cut

    def sdf(P):
        x, y, z = P[:, 0], P[:, 1], P[:, 2] - zc
        q = np.hypot(x, z) - R
        return np.hypot(q, y) - r

    return Shape(
        name="ring",
        size=size,
        sdf=sdf,
        lo=np.array([-ro, -r, -cut]),
        hi=np.array([ro, r, 2 * ro - cut]),
        genus=1,
        volume=_ring_volume(R, r, zc),
        overhang_area=_ring_overhang_area(R, r, zc),
        feature=2 * r,
    )


# Midpoint-rule nodes for the ring's 1-D integrals: smooth integrands with square-root ends,
# relative error below 1e-6 at this count.
_QUAD_N = 200_000


def _ring_volume(R: float, r: float, zc: float) -> float:
    """Volume of the torus (major R, minor r, axis y, centre height zc) above z = 0, mm^3.

    In polar coordinates (rho, theta) about the axis: the tube's section at radius rho has
    height ``2 sqrt(r^2 - (rho-R)^2)`` in y and keeps the angles with ``zc + rho sin(theta) > 0``,
    an arc of ``pi + 2 asin(min(1, zc/rho))``.
    """
    u = (np.arange(_QUAD_N) + 0.5) / _QUAD_N * np.pi  # rho = R - r cos(u), u in (0, pi)
    rho = R - r * np.cos(u)
    dy = 2 * r * np.sin(u)
    arc = np.pi + 2 * np.arcsin(np.minimum(1.0, zc / rho))
    return float(np.sum(rho * arc * dy * r * np.sin(u)) * np.pi / _QUAD_N)


def _ring_overhang_area(R: float, r: float, zc: float, angle: float = 135.0) -> float:
    """Area of the torus above z = 0 whose outward normal makes more than ``angle`` deg with +z.

    Surface ``((R + r cos p) cos t, r sin p, zc + (R + r cos p) sin t)``, normal z-component
    ``cos p sin t``, area element ``r (R + r cos p) dt dp``; with ``c = cos(angle) < 0`` and
    ``s = -c / |cos p|`` the overhanging arc of t is, for ``|cos p| > -c``:
    outside of the tube (``cos p > 0``, below the axis): ``-a < sin t < -s``, ``a = min(1, zc /
    (R + r cos p))`` (the base cut), an arc ``2 (asin a - asin s)``; inside of the tube
    (``cos p < 0``, the hole's ceiling): ``sin t > s``, an arc ``pi - 2 asin s``.
    """
    c = math.cos(math.radians(angle))
    p = (np.arange(_QUAD_N) + 0.5) / _QUAD_N * 2 * np.pi - np.pi
    cp = np.cos(p)
    rad = R + r * cp
    s_ = np.arcsin(np.minimum(1.0, -c / np.maximum(np.abs(cp), 1e-300)))
    a = np.arcsin(np.minimum(1.0, zc / rad))
    arc = np.where(cp > 0, 2 * np.maximum(0.0, a - s_), np.pi - 2 * s_)
    arc = np.where(np.abs(cp) > -c, arc, 0.0)
    return float(np.sum(r * rad * arc) * 2 * np.pi / _QUAD_N)


def _genus2_shape(size: float) -> Shape:
    # A plate shaped like an "8": two discs of radius Ro (centres D apart, vertical), blended,
    # minus two holes of radius Ri; thickness t along y, edges rounded by rr.
    Ro = 0.27 * size
    Ri = 0.13 * size
    D = size - 2 * Ro
    t = 0.2 * size
    rr = 0.06 * size
    blend = 0.12 * size
    cut = rr
    z1 = Ro - cut
    z2 = z1 + D

    def sdf(P):
        x, y, z = P[:, 0], P[:, 1], P[:, 2]
        c1 = np.hypot(x, z - z1)
        c2 = np.hypot(x, z - z2)
        outer = _smin(c1 - Ro, c2 - Ro, blend)
        d2 = np.maximum(outer, np.maximum(Ri - c1, Ri - c2))
        return _rounded_extrusion(d2, y, t / 2, rr)

    wmax = Ro  # the blend only widens the waist (to ~0.7 Ro), never the loops
    return Shape(
        name="genus2",
        size=size,
        sdf=sdf,
        lo=np.array([-wmax, -t / 2, -cut]),
        hi=np.array([wmax, t / 2, size - cut]),
        genus=2,
        feature=min(Ro - Ri, D - 2 * Ri, t),
    )


def _genus3_shape(size: float) -> Shape:
    # An upright bar (width w, height = size, corner radius rc) with three round holes of radius
    # rh at heights size * (0.5 -+ 0.28, 0.5); thickness t along y, edges rounded by rr.
    w = 0.4 * size
    rc = 0.12 * size
    rh = 0.09 * size
    pitch = 0.28 * size
    t = 0.2 * size
    rr = 0.05 * size
    cut = 0.5 * rr
    zm = size / 2 - cut
    holes = (zm - pitch, zm, zm + pitch)

    def sdf(P):
        x, y, z = P[:, 0], P[:, 1], P[:, 2]
        # rounded rectangle |x| <= w/2, |z - zm| <= size/2, corners rc
        qx = np.abs(x) - (w / 2 - rc)
        qz = np.abs(z - zm) - (size / 2 - rc)
        box = (
            np.hypot(np.maximum(qx, 0.0), np.maximum(qz, 0.0))
            + np.minimum(np.maximum(qx, qz), 0.0)
            - rc
        )
        d2 = box
        for zh in holes:
            d2 = np.maximum(d2, rh - np.hypot(x, z - zh))
        return _rounded_extrusion(d2, y, t / 2, rr)

    return Shape(
        name="genus3",
        size=size,
        sdf=sdf,
        lo=np.array([-w / 2, -t / 2, -cut]),
        hi=np.array([w / 2, t / 2, size - cut]),
        genus=3,
        feature=min(w / 2 - rh, pitch - 2 * rh, t),
    )


def _overhang_shape(size: float) -> Shape:
    # Upright T: stem s x D x hs on the platform, cap W x D x hc on top, W = size.
    W = size
    s = 0.25 * size
    D = 0.25 * size
    hs = 0.5 * size
    hc = 0.2 * size
    stem = (np.array([-s / 2, -D / 2, 0.0]), np.array([s / 2, D / 2, hs]))
    cap = (np.array([-W / 2, -D / 2, hs]), np.array([W / 2, D / 2, hs + hc]))

    def box_sdf(P, lo, hi):
        c, e = (lo + hi) / 2, (hi - lo) / 2
        q = np.abs(P - c) - e
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)

    def sdf(P):
        return np.minimum(box_sdf(P, *stem), box_sdf(P, *cap))

    return Shape(
        name="overhang",
        size=size,
        sdf=sdf,
        lo=np.array([-W / 2, -D / 2, 0.0]),
        hi=np.array([W / 2, D / 2, hs + hc]),
        genus=0,
        volume=D * (s * hs + W * hc),
        overhang_area=(W - s) * D,
        feature=min(s, D, hc),
        boxes=(stem, cap),
    )


#: name -> shape builder ``(size) -> Shape``
SHAPES: dict[str, Callable[[float], Shape]] = {
    "ring": _ring_shape,
    "genus2": _genus2_shape,
    "genus3": _genus3_shape,
    "overhang": _overhang_shape,
}


def shape(name: str, *, size: float = 80.0) -> Shape:
    """The implicit description of model ``name`` at ``size`` mm (see :data:`SHAPES`)."""
    if name not in SHAPES:
        raise InputError(f"model: unknown name {name!r}; choose one of {', '.join(SHAPES)}")
    return SHAPES[name](_check_size(size))


# --------------------------------------------------------------------------------------------
# Implicit -> surface -> tets
# --------------------------------------------------------------------------------------------

# Kuhn (Freudenthal) split of the unit cube: corner c = dx + 2 dy + 4 dz; each tet walks from
# corner 0 to corner 7 along one permutation of the axes.
_KUHN = np.array(
    [
        [0, 1, 3, 7],
        [0, 1, 5, 7],
        [0, 2, 3, 7],
        [0, 2, 6, 7],
        [0, 4, 5, 7],
        [0, 4, 6, 7],
    ]
)


def _grid_axes(lo: np.ndarray, hi: np.ndarray, step: float) -> list[np.ndarray]:
    """Node coordinates per axis: nodes at ``(k + 1/2) * step`` (so never on a symmetry plane
    through 0), one spare cell beyond the box on each side."""
    axes = []
    for a, b in zip(lo, hi, strict=True):
        k0 = math.floor(a / step - 0.5) - 1
        k1 = math.ceil(b / step - 0.5) + 1
        axes.append((np.arange(k0, k1 + 1) + 0.5) * step)
    return axes


def _kuhn_tets(shape3: tuple[int, int, int], cells: np.ndarray) -> np.ndarray:
    """Tets ``(6c,4)`` of the cubes ``cells (c,3)`` (lowest-corner node indices) of a node grid
    of shape ``shape3`` (C order)."""
    nx, ny, nz = shape3
    base = (cells[:, 0] * ny + cells[:, 1]) * nz + cells[:, 2]
    offs = np.array(
        [dx * ny * nz + dy * nz + dz for dz in (0, 1) for dy in (0, 1) for dx in (0, 1)]
    )
    corners = base[:, None] + offs[None, :]  # (c, 8), corner c = dx + 2 dy + 4 dz
    return corners[:, _KUHN].reshape(-1, 4)


def implicit_surface(
    f: Callable[[np.ndarray], np.ndarray], lo, hi, *, step: float
) -> tuple[np.ndarray, np.ndarray]:
    """Closed triangle surface ``f = 0`` by marching tetrahedra on a Kuhn-split grid.

    Parameters
    ----------
    f : callable ``(k,3) -> (k,)``, negative inside, mm
    lo, hi : (3,) box containing the solid, mm
    step : float
        Grid step, mm. Only cubes whose corners change sign are split into tets.

    Returns
    -------
    P : (p,3) float64 mm, F : (t,3) int64, welded, oriented outward (along ``grad f``).
    """
    from curvelab.layers import extract_isosurface

    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    if not (np.isfinite(step) and step > 0):
        raise InputError(f"step: expected a grid step > 0 mm, got {step!r}")
    axes = _grid_axes(lo, hi, step)
    shape3 = tuple(len(a) for a in axes)
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    G = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    phi = np.asarray(f(G), dtype=float)
    inside = (phi < 0).reshape(shape3)
    cnt = np.zeros(tuple(n - 1 for n in shape3), dtype=np.int8)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                cnt += inside[
                    dx : shape3[0] - 1 + dx, dy : shape3[1] - 1 + dy, dz : shape3[2] - 1 + dz
                ]
    cells = np.argwhere((cnt > 0) & (cnt < 8))
    if len(cells) == 0:
        raise InputError("implicit surface: no grid cube crosses f = 0 (empty or too fine?)")
    T = _kuhn_tets(shape3, cells)
    used, Tc = np.unique(T, return_inverse=True)
    Tc = Tc.reshape(-1, 4)
    return extract_isosurface(G[used], Tc, phi[used], 0.0)


def _project(f, P, fd: float, *, axes=(0, 1, 2), iterations: int = 3, max_move: float):
    """Move points onto ``f = 0`` by Newton steps along the central-difference gradient.

    Only the coordinates in ``axes`` change (``(0, 1)``: stay in the horizontal plane). A point
    that would move more than ``max_move`` in total keeps its place (its nearest sheet of the
    surface is ambiguous); ``fd`` is the finite-difference step, mm.
    """
    Q = P.copy()
    for _ in range(iterations):
        g = np.zeros_like(Q)
        for d in axes:
            e = np.zeros(3)
            e[d] = fd
            g[:, d] = (f(Q + e) - f(Q - e)) / (2 * fd)
        g2 = np.einsum("ij,ij->i", g, g)
        ok = g2 > 1e-12
        Q[ok] -= (f(Q[ok]) / g2[ok])[:, None] * g[ok]
    far = np.linalg.norm(Q - P, axis=1) > max_move
    Q[far] = P[far]
    return Q


def _remesh(P, F, edge: float, iterations: int = 6):
    """Isotropic remeshing (pymeshlab, Botsch-Kobbelt) to edge length ``edge`` mm, no creases
    kept (the surfaces are smooth before the base cut)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=P, face_matrix=F.astype(np.int32)))
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_null_faces()
    ms.meshing_isotropic_explicit_remeshing(
        iterations=int(iterations),
        targetlen=pymeshlab.PureValue(float(edge)),
        featuredeg=180.0,
        checksurfdist=False,
        reprojectflag=True,
    )
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    return np.array(m.vertex_matrix(), dtype=np.float64), np.array(m.face_matrix(), dtype=np.int64)


# Surface vertices closer than this many edge lengths to the cut plane are put on it, so that
# no cut triangle is thin (0.15 leaves minimum angles near 3 deg after TetGen, 0.4 near 15 deg).
# Never more than half the depth of the cut, so no whole triangle is flattened into the plane.
_SNAP = 0.4


# Crease edges shorter than this many edge lengths are collapsed (thin triangles otherwise).
_MIN_CREASE_EDGE = 0.5


def _collapse_short_loop_edges(P, F, min_len: float, sdf, edge: float):
    """Collapse boundary-loop edges shorter than ``min_len`` (in place on ``P``; returns ``F``).

    The merged point goes to the edge's midpoint, then onto the crease ``sdf(x, y, 0) = 0``. An
    edge is collapsed only when its end points share exactly one neighbour (the link condition,
    so the surface stays manifold) and its loop keeps at least four points.
    """
    from curvelab.meshops import boundary_loops

    rejected: set[tuple[int, int]] = set()
    while True:
        best = None
        for lp in boundary_loops(F):
            if len(lp) <= 4:
                continue
            nxt = np.roll(lp, -1)
            length = np.linalg.norm(P[lp] - P[nxt], axis=1)
            for k in np.argsort(length, kind="stable"):
                if length[k] >= min_len:
                    break
                e = (int(lp[k]), int(nxt[k]))
                if e not in rejected:
                    if best is None or length[k] < best[0]:
                        best = (length[k], e)
                    break
        if best is None:
            return F
        a, b = best[1]
        fa, fb = np.any(F == a, axis=1), np.any(F == b, axis=1)
        common = (set(F[fa].ravel().tolist()) - {a}) & (set(F[fb].ravel().tolist()) - {b})
        if len(common) != 1:
            rejected.add((a, b))
            continue
        F = F[~(fa & fb)]
        F[F == b] = a
        mid = (P[a] + P[b]) / 2
        P[a] = _project(sdf, mid[None], 0.01 * edge, axes=(0, 1), max_move=edge)[0]


def _cut_and_cap(P, F, sdf, edge: float, depth: float, source: str):
    """Cut a closed outward surface by the plane ``z = 0``, keep ``z >= 0`` and close it with a
    flat triangulated base (outward normal ``-z``).

    Returns ``(P (p,3), F (t,3))``; every base point has ``z == 0.0`` exactly and every point of
    the cut lies on the crease ``sdf(x, y, 0) = 0`` (Newton in the plane). ``depth``: how far
    the surface reaches below the plane, mm.
    """
    import igl.triangle

    from curvelab.meshops import boundary_loops

    P = P.copy()
    P[np.abs(P[:, 2]) < min(_SNAP * edge, 0.5 * depth), 2] = 0.0
    sgn = np.sign(P[:, 2]).astype(np.int8)
    sf = sgn[F]
    pos, neg = (sf > 0).any(axis=1), (sf < 0).any(axis=1)
    faces = [F[pos & ~neg]]
    new_pts: list[np.ndarray] = []
    cross: dict[tuple[int, int], int] = {}

    def x(a: int, b: int) -> int:  # point of edge (a above, b below) on the plane
        key = (min(a, b), max(a, b))
        if key not in cross:
            t = P[a, 2] / (P[a, 2] - P[b, 2])
            q = P[a] + t * (P[b] - P[a])
            q[2] = 0.0
            cross[key] = len(P) + len(new_pts)
            new_pts.append(q)
        return cross[key]

    out = []
    for tri in F[pos & neg].tolist():
        sg = [int(sgn[v]) for v in tri]
        if sg.count(1) == 1:
            i = sg.index(1)
            a, b, c = tri[i], tri[(i + 1) % 3], tri[(i + 2) % 3]
            pb = b if sgn[b] == 0 else x(a, b)
            pc = c if sgn[c] == 0 else x(a, c)
            out.append((a, pb, pc))
        else:  # two above, one below
            i = sg.index(-1)
            c, a, b = tri[i], tri[(i + 1) % 3], tri[(i + 2) % 3]
            pbc, pca = x(b, c), x(a, c)
            out += [(a, b, pbc), (a, pbc, pca)]
    if out:
        faces.append(np.array(out, dtype=np.int64))
    if new_pts:
        P = np.vstack([P, np.array(new_pts)])
    F = np.concatenate(faces)
    loops = boundary_loops(F)
    if not loops:
        raise InputError("model surface does not reach the plane z = 0 (no base)", source)
    ring_ids = np.concatenate(loops)
    if np.any(P[ring_ids, 2] != 0.0) or len(np.unique(ring_ids)) < len(ring_ids):
        raise InputError(
            "model surface: the cut at z = 0 is not a set of simple loops in the plane "
            f"({len(loops)} loops, {len(ring_ids)} points); try another target_tets",
            source,
        )
    # the cut's points onto the true crease curve sdf(x, y, 0) = 0, then no short crease edges
    P[ring_ids] = _project(sdf, P[ring_ids], 0.01 * edge, axes=(0, 1), max_move=edge)
    F = _collapse_short_loop_edges(P, F, _MIN_CREASE_EDGE * edge, sdf, edge)
    loops = boundary_loops(F)
    ring_ids = np.concatenate(loops)
    # flat base: a constrained quality triangulation of the footprint, no points added on its
    # boundary (Triangle's -Y), so it shares the cut's edges exactly
    local = {int(v): k for k, v in enumerate(ring_ids.tolist())}
    E = np.array(
        [
            (local[int(lp[k])], local[int(lp[(k + 1) % len(lp)])])
            for lp in loops
            for k in range(len(lp))
        ],
        dtype=np.int64,
    )
    area = math.sqrt(3.0) / 4.0 * edge**2
    V2, F2 = igl.triangle.triangulate(
        P[ring_ids, :2].copy(), E, np.zeros((0, 2)), flags=f"pYQq25a{area:.6g}"
    )[:2]
    if len(V2) < len(ring_ids) or np.any(V2[: len(ring_ids)] != P[ring_ids, :2]):
        raise InputError("model base: the footprint triangulation moved its boundary", source)
    ids = np.concatenate([ring_ids, len(P) + np.arange(len(V2) - len(ring_ids))])
    P = np.vstack([P, np.column_stack([V2[len(ring_ids) :], np.zeros(len(V2) - len(ring_ids))])])
    cap = ids[F2]
    up = np.cross(P[cap[:, 1]] - P[cap[:, 0]], P[cap[:, 2]] - P[cap[:, 0]])[:, 2] > 0
    cap[up] = cap[up][:, ::-1]  # base faces look down, out of the solid
    F = np.concatenate([F, cap])
    used = np.zeros(len(P), bool)
    used[F.ravel()] = True
    remap = np.cumsum(used) - 1
    return P[used], remap[F]


def _box_union_surface(boxes, edge: float):
    """Exact boundary of a union of axis-aligned boxes, triangulated on a grid of step <= edge.

    The grid lines include every box face, so the surface is exactly the union's boundary.
    """
    from curvelab.meshops import boundary_faces

    axes = []
    for d in range(3):
        br = np.unique(np.concatenate([[b[0][d], b[1][d]] for b in boxes]))
        pts = [br[:1]]
        for a, b in zip(br[:-1], br[1:], strict=True):
            n = max(1, math.ceil((b - a) / edge - 1e-9))
            pts.append(a + (b - a) * np.arange(1, n + 1) / n)
        axes.append(np.concatenate(pts))
    shape3 = tuple(len(a) for a in axes)
    lo_cell = np.stack(np.meshgrid(*[a[:-1] for a in axes], indexing="ij"), axis=-1).reshape(-1, 3)
    hi_cell = np.stack(np.meshgrid(*[a[1:] for a in axes], indexing="ij"), axis=-1).reshape(-1, 3)
    mid = (lo_cell + hi_cell) / 2
    inside = np.zeros(len(mid), bool)
    for blo, bhi in boxes:
        inside |= np.all((mid > blo) & (mid < bhi), axis=1)
    idx = np.argwhere(inside.reshape(tuple(n - 1 for n in shape3)))
    T = _kuhn_tets(shape3, idx)
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    G = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    from curvelab.tetmesh import tet_volumes

    neg = tet_volumes(G, T) < 0
    T[neg] = T[neg][:, [0, 1, 3, 2]]
    Fb = boundary_faces(T)
    used, Fc = np.unique(Fb, return_inverse=True)
    return G[used], Fc.reshape(-1, 3)


def _surface_edge(volume: float, target_tets: int) -> float:
    """Edge length of a regular tet of volume ``volume / target_tets``, mm."""
    return (6.0 * math.sqrt(2.0) * volume / target_tets) ** (1.0 / 3.0)


def mesh_shape(
    sh: Shape,
    *,
    target_tets: int = 20000,
    step: float | None = None,
) -> TetMesh:
    """Tetrahedral mesh of a :class:`Shape`.

    Parameters
    ----------
    sh : Shape
    target_tets : int
        Approximate number of tets (TetGen's volume bound is tuned to it, within ~20 %).
    step : float, optional
        Marching grid step, mm; default half the remeshing edge length (the edge of a regular
        tet of volume ``volume / target_tets``, at most a third of the thinnest wall):
        about 1.6 mm for the 80 mm ring at 20000 tets.

    Returns
    -------
    TetMesh with ``up = +z``, base on ``z = 0``, ``source = "curvelab.models:<name>(...)"``.
    """
    if isinstance(target_tets, bool) or not isinstance(target_tets, int | np.integer):
        raise InputError(f"target_tets: expected an integer, got {target_tets!r}")
    if not (_TETS_RANGE[0] <= target_tets <= _TETS_RANGE[1]):
        raise InputError(
            f"target_tets: must be in [{_TETS_RANGE[0]}, {_TETS_RANGE[1]}], got {target_tets}"
        )
    target_tets = int(target_tets)
    if step is not None and not (
        isinstance(step, int | float) and math.isfinite(step) and step >= sh.size / 1000
    ):
        raise InputError(f"step: expected a grid step >= size/1000 mm, got {step!r}")
    source = f"curvelab.models:{sh.name}(size={sh.size:g}, target_tets={target_tets})"
    vol_est = sh.volume if sh.volume is not None else float(np.prod(sh.hi - sh.cut_lo)) * 0.5
    edge = min(_surface_edge(vol_est, target_tets), 0.35 * sh.feature)
    if step is None:
        step = edge / 2
    if sh.boxes:
        P, F = _box_union_surface(sh.boxes, edge)
    else:
        P, F = implicit_surface(sh.sdf, sh.lo, sh.hi, step=float(step))
        # Remesh first, project after: projecting the raw marching surface flips its slivers
        # (areas ~1e-7 mm^2). Then cut the base.
        P, F = _remesh(P, F, edge)
        P = _project(sh.sdf, P, 0.01 * edge, max_move=0.25 * edge)
        P, F = _cut_and_cap(P, F, sh.sdf, edge, -float(sh.lo[2]), source)
    V, T = tetrahedralize(P, F, target_tets=target_tets, source=source)
    # 1e-6 mm is far below any tet here (volumes > 1e-3 mm^3) and keeps files short and stable
    V = np.round(V, _DECIMALS) + 0.0  # + 0.0: no negative zeros
    return TetMesh.from_arrays(V, T, up="+z", source=source)


def sampled_volume(sh: Shape, *, step: float = 0.4) -> float:
    """Volume of ``{f < 0}`` by midpoint sampling on a grid of spacing ``step`` mm, mm^3.

    The relative error is about ``step * area / volume / 10`` at most (cells cut by the surface
    count whole or not at all, errors of both signs cancel); ~1e-3 at 0.4 mm on these models.
    """
    axes = [np.arange(a + step / 2, b, step) for a, b in zip(sh.cut_lo, sh.hi, strict=True)]
    X, Y = np.meshgrid(axes[0], axes[1], indexing="ij")
    XY = np.stack([X.ravel(), Y.ravel()], axis=1)
    count = 0
    for z in axes[2]:
        P = np.column_stack([XY, np.full(len(XY), z)])
        count += int(np.count_nonzero(sh.f(P) < 0))
    return count * step**3


# --------------------------------------------------------------------------------------------
# Public generators
# --------------------------------------------------------------------------------------------


def ring(*, size: float = 80.0, target_tets: int = 20000) -> TetMesh:
    """Genus-1 ring: a torus standing upright (axis along y) on a flat cut, ``size`` = outer
    diameter, mm. Tube radius ``0.15 size``; the cut is a quarter of the tube radius deep
    (footprint about 31 x 16 mm at 80 mm). Exact volume and overhang area: :func:`shape`."""
    return mesh_shape(shape("ring", size=size), target_tets=target_tets)


def genus2(*, size: float = 80.0, target_tets: int = 20000) -> TetMesh:
    """Genus-2 figure-eight plate standing upright, ``size`` = height before the cut, mm
    (width ``0.54 size``, thickness ``0.2 size``, holes of diameter ``0.26 size``, edges rounded
    by ``0.06 size``, cut ``0.06 size`` deep)."""
    return mesh_shape(shape("genus2", size=size), target_tets=target_tets)


def genus3(*, size: float = 80.0, target_tets: int = 20000) -> TetMesh:
    """Genus-3 bar standing upright with three holes one above the other, ``size`` = height
    before the cut, mm (width ``0.4 size``, thickness ``0.2 size``, holes of diameter
    ``0.18 size`` at a pitch of ``0.28 size``, edges rounded by ``0.05 size``, cut
    ``0.025 size`` deep)."""
    return mesh_shape(shape("genus3", size=size), target_tets=target_tets)


def overhang_part(*, size: float = 80.0, target_tets: int = 20000) -> TetMesh:
    """Upright T with an exactly known overhang: cap width ``W = size``, stem ``0.25 size``
    square and ``0.5 size`` tall, cap ``0.2 size`` thick, depth ``D = 0.25 size``. The cap's
    underside outside the stem, area ``0.75 * 0.25 * size^2`` (1200 mm^2 at 80 mm), faces
    straight down."""
    return mesh_shape(shape("overhang", size=size), target_tets=target_tets)


#: name -> generator ``(*, size, target_tets) -> TetMesh``
MODELS: dict[str, Callable[..., TetMesh]] = {
    "ring": ring,
    "genus2": genus2,
    "genus3": genus3,
    "overhang": overhang_part,
}


def make(name: str, **kw) -> TetMesh:
    """Generate model ``name`` (a key of :data:`MODELS`) with keyword options ``size``,
    ``target_tets``."""
    if name not in MODELS:
        raise InputError(f"model: unknown name {name!r}; choose one of {', '.join(MODELS)}")
    bad = sorted(set(kw) - {"size", "target_tets"})
    if bad:
        raise InputError(f"model {name}: unknown option(s) {', '.join(bad)}")
    return MODELS[name](**kw)


#: the project's bundled models: file name under ``data/`` -> (model name, options). Regenerate
#: with ``curvelab.io.write_tet(bundled_path(f), m.V, m.T)`` for ``m = make(name, **options)``;
#: ``tests/test_models.py`` checks that each file is exactly what the code makes.
BUNDLED: dict[str, tuple[str, dict]] = {
    "ring_genus1.tet": ("ring", {"size": 80.0, "target_tets": 20000}),
    "genus2_eight.tet": ("genus2", {"size": 80.0, "target_tets": 20000}),
    "genus3_bar.tet": ("genus3", {"size": 80.0, "target_tets": 20000}),
    "overhang_tee.tet": ("overhang", {"size": 80.0, "target_tets": 20000}),
}

#: the bundled default model (``make demo``)
DEFAULT_MODEL = "ring_genus1.tet"


def data_dir(root=None) -> Path:
    """The folder of the bundled models: ``root`` when given, else ``./data`` when it holds them
    (run from a source checkout's root). An installed curvelab has no data folder of its own:
    the models are regenerated byte for byte with ``curvelab model bundled --data DIR``.
    """
    if root is not None:
        return Path(root)
    here = Path("data")
    if (here / DEFAULT_MODEL).is_file():
        return here
    raise InputError(
        "bundled models: no data/ folder here; pass --data DIR (or run from a source checkout)"
    )


def bundled_path(filename: str, root=None) -> Path:
    """Path of a bundled model file (a key of :data:`BUNDLED`) under :func:`data_dir`."""
    if filename not in BUNDLED:
        raise InputError(
            f"bundled model: unknown file {filename!r}; choose one of {', '.join(BUNDLED)}"
        )
    return data_dir(root) / filename


def default_model_path(root=None) -> Path:
    """Path of the bundled default model, ``data/ring_genus1.tet``
    (``ring(size=80, target_tets=20000)``, written with :func:`curvelab.io.write_tet`)."""
    return bundled_path(DEFAULT_MODEL, root)
