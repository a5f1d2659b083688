"""The mesh primitives every stage shares: analytic cases, and the one rule for loops/islands."""

import numpy as np
import pytest

from curvelab.meshops import (
    boundary_edges,
    boundary_faces,
    boundary_loops,
    boundary_vertices,
    cross_rows,
    face_islands,
    face_normals,
    islands,
    tet_gradient,
    vertex_normals,
)


def grid(n=4, offset=(0.0, 0.0)):
    """(n x n) vertex grid in the z = 0 plane, triangulated counter-clockwise (normals +z)."""
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    V = np.c_[x.ravel() + offset[0], y.ravel() + offset[1], np.zeros(n * n)]
    F = []
    for j in range(n - 1):
        for i in range(n - 1):
            a, b, c, d = j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i
            F += [[a, b, c], [a, c, d]]
    return V, np.asarray(F, dtype=np.int64)


def test_square_loop_runs_counter_clockwise_from_smallest_id():
    V, F = grid(4)
    (loop,) = boundary_loops(F)
    assert loop[0] == 0 and len(loop) == 12
    # counter-clockwise seen from +z: signed area of the loop polygon is positive
    P = V[loop, :2]
    area = 0.5 * np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])
    assert area == pytest.approx(9.0)
    assert set(boundary_vertices(F).tolist()) == set(loop.tolist())
    assert len(boundary_edges(F)) == 12


def test_loops_do_not_depend_on_face_order_or_orientation_noise():
    V, F = grid(5)
    rng = np.random.default_rng(0)
    ref = boundary_loops(F)
    G = F[rng.permutation(len(F))]
    assert all(np.array_equal(a, b) for a, b in zip(ref, boundary_loops(G), strict=True))
    G = F.copy()
    G[3] = G[3][[0, 2, 1]]  # one face flipped: the walk still closes, majority direction kept
    (loop,) = boundary_loops(G)
    assert sorted(loop.tolist()) == sorted(ref[0].tolist())


def test_pinch_vertex_gives_two_loops_and_two_islands():
    # two squares touching at one corner (vertex 4 of the first is vertex 0 of the second)
    V1, F1 = grid(2)
    V2, F2 = grid(2, offset=(1.0, 1.0))
    V = np.r_[V1, V2[1:]]
    remap = np.r_[3, np.arange(4, 7)]  # grid(2) corner 0 of the second square = corner 3 of first
    F = np.r_[F1, remap[F2]]
    loops = boundary_loops(F)
    assert len(loops) == 2 and all(len(lp) == 4 for lp in loops)
    # the island rule: faces sharing an edge; a point contact does not join islands
    assert [len(c) for c in islands(F)] == [2, 2]
    assert face_islands(F).tolist() == [0, 0, 1, 1]
    assert V.shape == (7, 3)


def test_islands_largest_first_and_empty():
    V1, F1 = grid(3)
    V2, F2 = grid(2, offset=(10.0, 0.0))
    F = np.r_[F2 + len(V1), F1]
    comps = islands(F)
    assert [len(c) for c in comps] == [8, 2]
    assert islands(np.zeros((0, 3), np.int64)) == []
    assert boundary_loops(np.zeros((0, 3), np.int64)) == ()


def test_normals_of_a_flat_grid():
    V, F = grid(3)
    N, A = face_normals(V, F)
    assert np.allclose(N, [0, 0, 1]) and A.sum() == pytest.approx(4.0)
    assert np.allclose(vertex_normals(V, F), [0, 0, 1])
    Vx = np.r_[V, [[9.0, 9.0, 9.0]]]  # an unused vertex gets a zero normal
    assert np.allclose(vertex_normals(Vx, F)[-1], 0.0)


def test_cross_rows_and_vertex_normals_match_numpy_bit_for_bit():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(500, 3)), rng.normal(size=(500, 3)) * 1e3
    assert np.array_equal(cross_rows(a, b), np.cross(a, b))
    V = rng.normal(size=(60, 3))
    F = rng.integers(0, 50, size=(200, 3))  # vertices 50..59 unused
    c = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    N = np.zeros((len(V), 3))
    for i in range(3):  # the corner order the bincount must keep
        np.add.at(N, F[:, i], c)
    d = np.linalg.norm(N, axis=1)
    want = np.divide(N, d[:, None], out=np.zeros_like(N), where=d[:, None] > 0)
    assert np.array_equal(vertex_normals(V, F), want)
    assert np.all(vertex_normals(V, F)[50:] == 0.0)
    assert vertex_normals(V, F[:0]).shape == (60, 3)


def cube_tets():
    """The unit cube as six positively oriented tets around the diagonal 0-6."""
    V = np.array(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
        float,
    )
    T = np.array(
        [[0, 1, 2, 6], [0, 2, 3, 6], [0, 3, 7, 6], [0, 7, 4, 6], [0, 4, 5, 6], [0, 5, 1, 6]]
    )
    x0 = V[T[:, 0]]
    vol = np.linalg.det(np.stack([V[T[:, i]] - x0 for i in (1, 2, 3)], axis=1))
    T[vol < 0] = T[vol < 0][:, [0, 2, 1, 3]]
    return V, T


def test_boundary_faces_of_a_cube_point_outward():
    V, T = cube_tets()
    F, tet = boundary_faces(T, with_tets=True)
    assert len(F) == 12 and np.array_equal(boundary_faces(T), F)
    N, A = face_normals(V, F)
    centre = V[F].mean(axis=1) - 0.5
    assert np.all(np.einsum("ij,ij->i", N, centre) > 0)  # outward
    assert A.sum() == pytest.approx(6.0)
    assert all(set(f) <= set(T[t]) for f, t in zip(F.tolist(), tet.tolist(), strict=True))


def test_tet_gradient_of_a_linear_function_is_exact():
    V, T = cube_tets()
    rng = np.random.default_rng(0)
    V = V + 0.05 * rng.standard_normal(V.shape)
    g = np.array([0.3, -1.2, 2.5])
    phi = V @ g + 4.0
    assert np.allclose(tet_gradient(V, T, phi), g, atol=1e-12)
    assert np.allclose(tet_gradient(V, T, phi, np.array([2, 4])), g, atol=1e-12)
