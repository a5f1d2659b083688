"""Layer remeshing (curvelab.remesh): edge lengths, boundary, orientation, carried data."""

from __future__ import annotations

import numpy as np
import pytest
from test_metrics import cap, disk, graph_layer, make_layer

from curvelab.errors import InputError
from curvelab.layers import Layer
from curvelab.meshops import boundary_edges, boundary_loops, face_islands, face_normals
from curvelab.remesh import (
    MIN_FACES,
    boundary_deviation,
    canonical_layer,
    remesh_layer,
    remesh_layers,
    remesh_status,
)


def edge_lengths(layer):
    F = layer.F
    return np.linalg.norm(layer.V[F[:, [1, 2, 0]]] - layer.V[F], axis=2).ravel()


def test_boundary_loops_grid_annulus_pinch():
    n = 6
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    V = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)]
    F = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            F += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    F = np.array(F)
    (loop,) = boundary_loops(F)
    assert len(loop) == 4 * (n - 1) and loop[0] == 0
    # counter-clockwise seen from the normal (+z): positive signed area
    P = V[loop]
    assert 0.5 * np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1]) > 0
    # shuffled faces give the same loops
    rng = np.random.default_rng(0)
    (loop2,) = boundary_loops(F[rng.permutation(len(F))])
    np.testing.assert_array_equal(loop, loop2)
    # annulus: drop the middle cell -> two loops
    hole = [k for k, f in enumerate(F) if set(f) <= {14, 15, 20, 21}]
    assert len(boundary_loops(np.delete(F, hole, axis=0))) == 2
    # pinch: two triangles sharing one vertex, one face flipped (inconsistent orientation)
    Fp = np.array([[0, 1, 2], [0, 4, 3]])
    loops = boundary_loops(Fp)
    assert sorted(len(lp) for lp in loops) in ([5], [3, 3])
    assert sum(len(lp) for lp in loops) == 6 - (len(loops) == 1)
    assert boundary_loops(np.zeros((0, 3), int)) == ()
    assert len(boundary_edges(F)) == 4 * (n - 1)


def test_remesh_cap_edges_boundary_orientation():
    lay = cap(2.0, np.random.default_rng(0))  # coarse, jittered input
    out = remesh_layer(lay, 1.0, iterations=3)
    e = edge_lengths(out)
    assert abs(np.median(e) - 1.0) < 0.1
    assert np.mean((e > 0.6) & (e < 1.45)) > 0.9
    # boundary vertices are on the original boundary polyline (snapped: round-off)
    assert boundary_deviation(lay, out) < 1e-9
    assert len(out.boundary_loops) == 1

    # the boundary polyline is the same curve: both lengths within 0.5 %
    def length(L):
        (lp,) = L.boundary_loops
        return np.linalg.norm(L.V[np.roll(lp, -1)] - L.V[lp], axis=1).sum()

    assert abs(length(out) - length(lay)) / length(lay) < 0.005
    # every face normal points up, like the original (the printing direction)
    N, A = face_normals(out.V, out.F)
    assert (N[:, 2] > 0).all()
    assert (
        np.einsum(
            "ij,ij->i", out.normals, out.V / np.linalg.norm(out.V, axis=1, keepdims=True)
        ).min()
        > 0.99
    )
    # all vertices stay on the input's facets, so inside the sphere by at most the depth of the
    # largest input triangle's circumcentre, rho^2 / (2 R) (rho = abc / 4A)
    r = np.linalg.norm(out.V, axis=1)
    e3 = edge_lengths(lay).reshape(-1, 3)
    _, A = face_normals(lay.V, lay.F)
    rho = e3.prod(axis=1) / (4 * A)
    assert np.abs(r - 20.0).max() < rho.max() ** 2 / (2 * 20.0) + 1e-9
    assert abs(out.area - lay.area) / lay.area < 0.01
    assert out.index == lay.index and out.value == lay.value


def test_remesh_flipped_layer_keeps_its_orientation():
    lay = cap(2.0)
    flipped = make_layer(lay.V, lay.F[:, [0, 2, 1]])
    out = remesh_layer(flipped, 1.0)
    N, _ = face_normals(out.V, out.F)
    assert (N[:, 2] < 0).all()


def test_remesh_carries_thickness_and_face_tet():
    # A plane with a linear thickness: barycentric interpolation at the closest point is exact.
    lay = graph_layer(lambda x, y: 0.0 * x, 10.0, 2.0, rng=np.random.default_rng(1))
    th = 0.3 + 0.02 * lay.V[:, 0] - 0.01 * lay.V[:, 1]
    lay = Layer(index=3, value=1.5, V=lay.V, F=lay.F, normals=lay.normals,
                face_tet=np.arange(100, 100 + len(lay.F)), boundary_loops=lay.boundary_loops,
                thickness=th)  # fmt: skip
    out = remesh_layer(lay, 1.0)
    np.testing.assert_allclose(
        out.thickness, 0.3 + 0.02 * out.V[:, 0] - 0.01 * out.V[:, 1], atol=1e-9
    )
    # each new face's tet is the one of the original face under its centroid
    import igl

    c = out.V[out.F].mean(axis=1)
    k = out.face_tet - 100
    assert k.min() >= 0 and k.max() < len(lay.F)
    d2, _, _ = igl.point_mesh_squared_distance(c, lay.V, lay.F[k][:, :])
    own = np.array([
        igl.point_mesh_squared_distance(c[i : i + 1], lay.V, lay.F[k[i] : k[i] + 1])[0][0]
        for i in range(len(c))
    ])  # fmt: skip
    assert own.max() < 1e-18
    # non-finite thickness on the input never spreads into a mix
    th2 = th.copy()
    th2[::7] = np.nan
    out2 = remesh_layer(Layer(index=0, value=0.0, V=lay.V, F=lay.F, normals=lay.normals,
                              face_tet=lay.face_tet, boundary_loops=lay.boundary_loops,
                              thickness=th2), 1.0)  # fmt: skip
    fin = np.isfinite(out2.thickness)
    assert fin.mean() > 0.5
    assert np.nanmax(out2.thickness) <= np.nanmax(th2) + 1e-12


def test_remesh_islands_and_tiny_layers():
    a = disk(0.0, 6.0, 1.5)
    b = disk(0.0, 4.0, 1.5, center=(20.0, 0.0))
    two = make_layer(np.concatenate([a.V, b.V]), np.concatenate([a.F, b.F + len(a.V)]))
    out = remesh_layer(two, 1.0)
    assert len(out.boundary_loops) == 2

    assert face_islands(out.F).max() + 1 == 2
    tiny = make_layer([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    small = disk(0.0, 0.45, 0.2)  # ~0.6 mm^2: under two target triangles (0.87 mm^2)
    empty = make_layer(np.zeros((0, 3)), np.zeros((0, 3), int))
    outs, why = remesh_layers([tiny, small, empty, a], 1.0)
    assert why[0] and "triangles" in why[0]
    assert why[1] and "area" in why[1]
    assert why[2] and why[3] is None
    for o, i in zip(outs[:3], (tiny, small, empty), strict=True):
        assert o.F.shape == i.F.shape  # unchanged (in canonical order)
    assert remesh_status(a) is None and len(tiny.F) < MIN_FACES


def test_remesh_non_manifold_input_does_not_crash():
    # A disk with a fin: three triangles on one edge (the remesher repairs or rejects it).
    a = disk(0.0, 5.0, 1.0)
    e = a.F[0, :2]
    V = np.concatenate([a.V, [[a.V[e].mean(0)[0], a.V[e].mean(0)[1], 2.0]]])
    F = np.concatenate([a.F, [[e[0], e[1], len(a.V)]]])
    out, why = remesh_layers([make_layer(V, F)], 1.0)
    assert np.isfinite(out[0].V).all() and len(out[0].F) >= MIN_FACES


def test_remesh_independent_of_numbering():
    lay = cap(1.5, np.random.default_rng(4))
    rng = np.random.default_rng(5)
    pv = rng.permutation(len(lay.V))
    inv = np.empty_like(pv)
    inv[pv] = np.arange(len(pv))
    F = inv[lay.F[rng.permutation(len(lay.F))]]
    perm = make_layer(lay.V[pv], np.roll(F, 1, axis=1))
    a, b = remesh_layer(lay, 1.0), remesh_layer(perm, 1.0)
    np.testing.assert_array_equal(a.V, b.V)
    np.testing.assert_array_equal(a.F, b.F)
    c = canonical_layer(perm)
    np.testing.assert_array_equal(c.V, canonical_layer(lay).V)


def test_remesh_checks_arguments_and_boundary_tol():
    lay = cap(2.0)
    with pytest.raises(InputError, match="target_edge"):
        remesh_layer(lay, 0.0)
    with pytest.raises(InputError, match="iterations"):
        remesh_layer(lay, 1.0, iterations=0)
    with pytest.raises(InputError, match="feature_deg"):
        remesh_layer(lay, 1.0, feature_deg=200)
    # a boundary tolerance that cannot be met returns the input unchanged
    out, why = remesh_layers([lay], 1.0, boundary_tol=-1.0)
    assert why[0] and "boundary" in why[0]
