"""Marching tetrahedra: exact on linear fields, watertight through vertices on the iso-value."""

import igl
import numpy as np
import pytest

from conftest import box_mesh
from curvelab.errors import InputError
from curvelab.field import geodesic_field, planar_field
from curvelab.layers import extract_isosurface, layer_values, slice_field
from curvelab.meshops import boundary_loops
from curvelab.tetmesh import TetMesh


def _edge_use(F):
    he = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, cnt = np.unique(he[:, 0] * (F.max() + 1) + he[:, 1], return_counts=True)
    return cnt


def _components(F, n):
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    A = sp.coo_matrix((np.ones(3 * len(F)), (F.ravel(), np.roll(F, 1, axis=1).ravel())), (n, n))
    return connected_components(A, directed=False)[0]


def test_linear_field_is_cut_exactly():
    V, T = box_mesh(4, 4, 4, size=(2, 3, 4), jitter=0.3, seed=1)
    a = np.array([0.2, 0.5, 1.0])
    phi = V @ a
    P, F = extract_isosurface(V, T, phi, 2.0)
    np.testing.assert_allclose(P @ a, 2.0, atol=1e-12)
    normals = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]])
    assert np.all(normals @ a > 0), "triangles must face along grad phi"
    # plane z = 2 - 0.2x - 0.5y: area of the part of the plane inside the box
    area = 0.5 * np.linalg.norm(normals, axis=1).sum()
    xs = np.linspace(0, 2, 401)
    ys = np.linspace(0, 3, 601)
    X, Y = np.meshgrid(xs, ys)
    Z = 2 - 0.2 * X - 0.5 * Y
    inside = ((Z >= 0) & (Z <= 4)).mean() * 6.0
    assert area == pytest.approx(inside * np.linalg.norm(a) / a[2], rel=5e-3)


def test_slab_planar_gives_height_over_h_layers_at_the_right_heights():
    V, T = box_mesh(3, 3, 10, size=(6, 6, 5.0))
    mesh = TetMesh(V, T)
    f = planar_field(mesh)
    values = layer_values(f.phi, 0.5)
    layers = slice_field(mesh, f.phi, values)
    assert len(layers) == 10  # 5 mm / 0.5 mm
    for k, layer in enumerate(layers):
        np.testing.assert_allclose(layer.V[:, 2], 0.5 * (k + 1), atol=1e-12)
        assert layer.area == pytest.approx(36.0, rel=1e-12)
        np.testing.assert_allclose(layer.thickness, 0.5, atol=1e-12)
        np.testing.assert_allclose(
            layer.normals, np.tile([0, 0, 1], (layer.n_vertices, 1)), atol=1e-12
        )


def test_iso_value_through_vertices_has_no_holes_or_duplicates():
    # Grid vertices lie exactly on every iso-value: the snapped case on every tet.
    V, T = box_mesh(4, 4, 4, size=(4, 4, 4))
    mesh = TetMesh(V, T)
    for value in (1.0, 2.0, 3.0, 4.0):
        P, F = extract_isosurface(V, T, V[:, 2], value)
        assert len(np.unique(np.round(P, 12), axis=0)) == len(P), "duplicated points"
        assert _edge_use(F).max() <= 2, "non-manifold edge"
        assert _components(F, len(P)) == 1
        chi = (
            len(P)
            - len(
                np.unique(
                    np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1),
                    axis=0,
                )
            )
            + len(F)
        )
        assert chi == 1, "a layer across the box is a disk"
        assert 0.5 * np.linalg.norm(
            np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]]), axis=1
        ).sum() == pytest.approx(16.0)
    # a diagonal field through vertices: phi = x + y + z at integer values
    phi = V.sum(axis=1)
    P, F = extract_isosurface(V, T, phi, 6.0)
    assert _edge_use(F).max() <= 2
    assert _components(F, len(P)) == 1
    np.testing.assert_allclose(P.sum(axis=1), 6.0, atol=1e-12)
    assert len(mesh.T) == 6 * 64


def test_boundary_loops_of_a_square_and_an_annulus():
    V, T = box_mesh(4, 4, 2, size=(4, 4, 2))
    P, F = extract_isosurface(V, T, V[:, 2], 0.7)
    loops = boundary_loops(F)
    # each side cell contributes its vertical edge and its face diagonal: 2 points x 16 cells
    assert len(loops) == 1 and len(loops[0]) == 32
    # an annulus: two loops
    keep = np.linalg.norm(P[F].mean(axis=1)[:, :2] - 2.0, axis=1) > 1.0
    loops = boundary_loops(F[keep])
    assert sorted(len(loop) for loop in loops)[0] >= 4 and len(loops) == 2


def test_bad_arguments():
    V, T = box_mesh(2, 2, 2)
    mesh = TetMesh(V, T)
    with pytest.raises(InputError, match="phi: expected shape"):
        slice_field(mesh, np.zeros(3), [0.5])
    phi = V[:, 2].copy()
    phi[0] = np.nan
    with pytest.raises(InputError, match="phi: 1 values are not finite"):
        slice_field(mesh, phi, [0.5])
    with pytest.raises(InputError, match="values"):
        slice_field(mesh, V[:, 2], [0.5, 0.2])
    with pytest.raises(InputError, match="layer_height"):
        layer_values(V[:, 2], 0.0)


@pytest.mark.slow
def test_kitten_geodesic_layers_cover_the_part_and_end_on_its_surface(kitten):
    f = geodesic_field(kitten)
    h = 0.5
    layers = slice_field(kitten, f.phi, layer_values(f.phi, h), grad=f.grad)
    assert abs(len(layers) - f.phi.max() / h) <= 1
    surf = kitten.boundary_faces
    for layer in layers:
        assert np.all(np.isfinite(layer.V)) and np.all(np.isfinite(layer.thickness))
        assert np.all(np.isfinite(layer.normals))
        assert _edge_use(layer.F).max() <= 2
    B = np.concatenate([layer.V[layer.boundary_vertices] for layer in layers])
    d2, _, _ = igl.point_mesh_squared_distance(B, kitten.V, surf)
    worst = float(np.sqrt(d2.max()))
    # boundary points are interpolated on boundary faces: on the surface up to round-off
    assert worst < 1e-9 * kitten.bbox_diagonal()
    inner = np.concatenate([layer.thickness for layer in layers[1:]])
    assert 0.2 < np.median(inner) < 0.8


def _march_one_tet_at_a_time(V, T, phi, value, grad):
    """Plain reference: each tet cut on its own (points not welded), collapsed triangles
    dropped, oriented along ``grad``, a repeated one kept as its first tet gives it; triangles
    as corner coordinates from the smallest corner on."""
    from curvelab.layers import _CASE_TRIS, _EDGES

    tris = {}
    for t, tet in enumerate(T):
        p = phi[tet]
        case = int(sum(1 << i for i in range(4) if p[i] >= value))
        for le in _CASE_TRIS[case]:
            if le[0] < 0:
                continue
            pts = []
            for e in le:
                a, b = tet[_EDGES[e]]
                lo, hi = (a, b) if phi[a] < phi[b] else (b, a)
                s = (value - phi[lo]) / (phi[hi] - phi[lo])
                pts.append(V[hi] if phi[hi] == value else V[lo] + s * (V[hi] - V[lo]))
            key = [tuple(np.round(q, 9)) for q in pts]
            if len(set(key)) < 3:
                continue
            if np.dot(np.cross(pts[1] - pts[0], pts[2] - pts[0]), grad[t]) < 0:
                key = [key[0], key[2], key[1]]
            k = key.index(min(key))  # the rotation that starts at the smallest corner
            tris.setdefault(tuple(sorted(key)), tuple(key[k:] + key[:k]))
    return set(tris.values())


@pytest.mark.parametrize("kind", ["smooth", "quantised", "ridge"])
def test_vectorised_march_matches_one_tet_at_a_time(kind):
    # Every layer at once, points welded along edges, against a per-tet loop. Quantised
    # values put many vertices exactly on iso-values (the snapped case); the ridge puts whole
    # tet faces on the top value with both their tets below (each would give the face).
    from curvelab.field import gradient_operator
    from curvelab.layers import _march

    V, T = box_mesh(4, 3, 2, size=(4.0, 3.0, 3.0), jitter=0.15 if kind != "ridge" else 0.0)
    phi = V @ [0.3, 0.5, 0.8] + 0.2 * np.sin(3 * V[:, 0])
    if kind == "quantised":
        phi = np.round(phi * 4) / 4
    if kind == "ridge":
        phi = 3.0 - np.abs(V[:, 2] - 1.5)
    G, _ = gradient_operator(V, T)
    grad = (G @ phi).reshape(-1, 3)
    values = layer_values(phi, 0.25)
    raw = _march(V, T, phi, values, grad=grad, pairs=10**9)
    snapped, faces = 0, 0
    for value, (P, F, _) in zip(values, raw, strict=True):
        assert len(np.unique(np.round(P, 9), axis=0)) == len(P), "a point welded twice"
        got = set()
        for f in F:
            key = [tuple(np.round(P[i], 9)) for i in f]
            k = key.index(min(key))
            got.add(tuple(key[k:] + key[:k]))
        assert len(got) == len(F), "a repeated triangle"
        assert got == _march_one_tet_at_a_time(V, T, phi, value, grad)
        on_vertex = np.isin(np.round(P, 9), np.round(V, 9)).all(axis=1)
        snapped += int(on_vertex.sum())
        faces += int(on_vertex[F].all(axis=1).sum())
    assert (snapped > 50) == (kind != "smooth")
    assert (faces > 10) == (kind == "ridge")
    # marched in groups of a few (tet, layer) pairs: the same arrays as in one pass
    for pairs in (1, 37):
        for (P, F, t), (P2, F2, t2) in zip(raw, _march(V, T, phi, values, grad=grad, pairs=pairs),
                                           strict=True):  # fmt: skip
            assert np.array_equal(P, P2) and np.array_equal(F, F2) and np.array_equal(t, t2)
