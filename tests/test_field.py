"""Fields against analytic truth: gradients of linear functions, geodesic = height on a bar."""

import numpy as np
import pytest
import scipy.sparse as sp

from conftest import box_mesh
from curvelab.errors import InputError
from curvelab.field import (
    FieldSolver,
    available_solvers,
    geodesic_field,
    gradient_operator,
    planar_field,
)
from curvelab.tetmesh import TetMesh, find_base


def test_gradient_of_linear_function_is_exact():
    V, T = box_mesh(4, 3, 5, jitter=0.3)
    a = np.array([0.3, -1.2, 2.5])
    G, vol = gradient_operator(V, T)
    g = (G @ (V @ a + 4.0)).reshape(-1, 3)
    assert np.all(vol > 0)
    np.testing.assert_allclose(g, np.broadcast_to(a, g.shape), atol=1e-12)
    assert vol.sum() == pytest.approx(1.0, rel=1e-12)


def test_poisson_reproduces_a_linear_field():
    V, T = box_mesh(3, 3, 6, size=(10, 10, 20), jitter=0.25)
    mesh = TetMesh(V, T)
    solver = FieldSolver(mesh, find_base(mesh, 1e-9))
    phi = solver.poisson(np.tile([0.0, 0.0, 1.0], (len(T), 1)))
    np.testing.assert_allclose(phi, V[:, 2], atol=1e-9)


def _bar_error(n):
    V, T = box_mesh(n, n, 6 * n, size=(10, 10, 60), jitter=0.2)
    mesh = TetMesh(V, T)
    f = geodesic_field(mesh, base_tol=1e-9)
    return np.abs(f.phi - V[:, 2]).max(), mesh.mean_edge_length


def test_geodesic_on_a_bar_is_the_height_and_converges():
    # The heat method smooths near the source; its error is O(h) and shrinks with refinement.
    e1, h1 = _bar_error(2)
    e2, h2 = _bar_error(4)
    assert e2 < 0.15 * h2, (e2, h2)  # measured 0.12 h on the fine mesh
    assert e2 < 0.75 * e1, (e1, e2)
    # the heat direction alone tilts on the jittered tets: 0.29 h below the height
    V, T = box_mesh(4, 4, 24, size=(10, 10, 60), jitter=0.2)
    mesh = TetMesh(V, T)
    raw = FieldSolver(mesh, find_base(mesh, 1e-9), refine=0).field().phi
    assert np.max(V[:, 2] - raw) > 0.25 * h2


def _l_shape(cell):
    """An L in the xz-plane, 4 mm thick: a column x in [0,10] on the base z = 0 and an arm
    x in [10,30] for z in [14,20] that overhangs; its in-volume distance from the base is z in
    the column and 14 + |p - (10, 14)| past the corner (the path bends at the inner edge)."""
    V, T = box_mesh(int(30 / cell), int(4 / cell), int(20 / cell), size=(30, 4, 20))
    C = V[T].mean(axis=1)
    T = T[(C[:, 0] < 10) | (C[:, 2] > 14)]
    used = np.unique(T)
    new = np.full(len(V), -1)
    new[used] = np.arange(len(used))
    V = V[used]
    x, z = V[:, 0], V[:, 2]
    dist = np.where(x > 10, 14 + np.hypot(x - 10, z - 14), z)
    return TetMesh(V, new[T]), dist


def test_geodesic_around_an_overhang_is_the_in_volume_distance():
    # bounds in mean edges h (1.26 mm): max error 1.25 h, mean 0.45 h, none below the true
    # distance by more than 0.25 h. Measured: refined 1.13 h / 0.38 h / 0.17 h; the heat
    # direction alone 2.6 h / 0.85 h / 0.86 h (fails all three)
    mesh, dist = _l_shape(1.0)
    base = find_base(mesh, 1e-9)
    h = mesh.mean_edge_length

    def ok(phi):
        e = phi - dist
        return np.abs(e).max() < 1.25 * h and np.abs(e).mean() < 0.45 * h and e.min() > -0.25 * h

    assert ok(FieldSolver(mesh, base).field().phi)
    assert not ok(FieldSolver(mesh, base, refine=0).field().phi)


def test_planar_field_is_height_along_up():
    V, T = box_mesh(2, 3, 2, size=(4, 6, 3))
    mesh = TetMesh(V, T, up=np.array([0.0, 1.0, 0.0]))
    f = planar_field(mesh)
    np.testing.assert_allclose(f.phi, V[:, 1])
    np.testing.assert_allclose(f.direction, np.tile([0, 1, 0], (len(T), 1)), atol=1e-12)


def test_weight_validation():
    V, T = box_mesh(2, 2, 2)
    mesh = TetMesh(V, T)
    solver = FieldSolver(mesh, find_base(mesh, 1e-9))
    with pytest.raises(InputError, match="weight: expected shape"):
        solver.field(np.ones(3))
    with pytest.raises(InputError, match="weight: must be finite"):
        solver.field(np.full(len(T), np.nan))
    with pytest.raises(InputError, match="base"):
        FieldSolver(mesh, [])
    with pytest.raises(InputError, match="t_factor"):
        FieldSolver(mesh, [0], t_factor=-1)
    with pytest.raises(InputError, match="refine:"):
        FieldSolver(mesh, [0], refine=1.5)
    with pytest.raises(InputError, match="refine_tol"):
        FieldSolver(mesh, [0], refine_tol=-1)


def test_uniform_weight_scales_the_field():
    V, T = box_mesh(2, 2, 4, size=(5, 5, 10))
    mesh = TetMesh(V, T)
    solver = FieldSolver(mesh, find_base(mesh, 1e-9))
    f1 = solver.field()
    f2 = solver.field(np.full(len(T), 2.0))
    np.testing.assert_allclose(f2.phi, 2 * f1.phi, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, up",
    [("kitten_tet.mesh", "+y"), ("YogaNew_genus2.tet", "+y"), ("ring_genus1.tet", "+y")],
)
def test_real_geodesic_never_below_height(name, up):
    # DESIGN.md's invariant: a distance from the base is never shorter than the height above it,
    # here to within one mean edge length (measured: 0.59 h kitten, 0.50 h Yoga, 0.14 h ring;
    # the heat direction without refinement: 1.41 h on the kitten)
    from conftest import shared
    from curvelab.io import load_model

    mesh = load_model(shared(name), up=up)
    f = geodesic_field(mesh)
    tol = mesh.mean_edge_length
    below = f.phi < mesh.height - tol
    assert np.all(np.isfinite(f.phi))
    assert below.sum() == 0, f"{below.mean():.2%} of vertices below their height"
    assert f.phi.max() >= mesh.height.max() - tol
    # and never longer than the shortest path along tet edges (a path inside the part), to
    # within two mean edges: where two fronts meet (the ring's top) the least-squares field
    # rounds the ridge over (measured 1.2 h at 0.3 % of the ring's vertices; the heat direction
    # alone: 3.8 h at 32 %)
    above = f.phi > _edge_path_distance(mesh, f.base) + 2 * tol
    assert above.sum() == 0, f"{above.mean():.2%} of vertices beyond the edge-path distance"


def _edge_path_distance(mesh, base):
    """Shortest distance from the base along the mesh's edges (Dijkstra): an upper bound of the
    in-volume distance."""
    from scipy.sparse.csgraph import dijkstra

    T = np.asarray(mesh.T)
    E = np.unique(
        np.sort(np.vstack([T[:, [i, j]] for i in range(4) for j in range(i + 1, 4)]), 1), axis=0
    )
    w = np.linalg.norm(mesh.V[E[:, 0]] - mesh.V[E[:, 1]], axis=1)
    n = mesh.n_vertices
    A = sp.coo_matrix((w, (E[:, 0], E[:, 1])), shape=(n, n)).tocsr()
    return dijkstra(A, directed=False, indices=base, min_only=True)


def test_the_heat_direction_alone_falls_below_height_on_the_kitten(kitten):
    # the reasons for the defaults: with t = h^2 the heat far from the base is round-off noise;
    # with the default t the heat direction's field lies more than one mean edge below the
    # height (1.41 h); the refined field stays within 0.75 h (0.59 h)
    base = find_base(kitten)
    h = kitten.mean_edge_length
    plain = FieldSolver(kitten, base, t_factor=1.0, decay_span=1e9, refine=0).field().phi
    assert np.mean(plain < kitten.height - 2 * h) > 0.05
    raw = FieldSolver(kitten, base, refine=0).field().phi
    ref = FieldSolver(kitten, base).field().phi
    assert np.max(kitten.height - raw) > 1.2 * h
    assert np.max(kitten.height - ref) < 0.75 * h


def test_stiffness_is_the_product_of_the_operators():
    # L is assembled from element matrices; it must be G^T W G (its definition) to round-off
    V, T = box_mesh(3, 4, 5, jitter=0.3)
    G, vol = gradient_operator(V, T)
    L = FieldSolver(TetMesh(V, T), [0]).L
    W = sp.diags(np.repeat(vol, 3))
    ref = (G.T @ W @ G).toarray()
    np.testing.assert_allclose(L.toarray(), ref, atol=1e-13 * np.abs(ref).max())
    np.testing.assert_allclose(L.toarray(), L.toarray().T, atol=1e-15 * np.abs(ref).max())


def test_divergence_operator_is_the_broadcast_product_bit_for_bit():
    # FieldSolver.GtW is built by scaling G's rows; it must hold the very arrays of
    # G^T diag(w) as scipy's broadcasting multiply gives them (the optimiser's fields rely on it)
    from curvelab.field import _weighted_rows

    V, T = box_mesh(4, 3, 5, jitter=0.3)
    G, vol = gradient_operator(V, T)
    w = np.repeat(vol, 3)
    ref = G.T.multiply(w[None, :]).tocsr()
    got = _weighted_rows(G, w).T.tocsr()
    assert got.shape == ref.shape and got.nnz == ref.nnz > 0
    for a, b in ((got.indptr, ref.indptr), (got.indices, ref.indices), (got.data, ref.data)):
        assert np.array_equal(a, b)
    # FieldSolver.divergence: the transposed product of the row-scaled G, the same bits
    X = np.random.default_rng(3).normal(size=(len(T), 3))
    div = FieldSolver(TetMesh(V, T), [0]).divergence(X)
    assert np.array_equal(div, ref @ X.reshape(-1))


@pytest.mark.parametrize("solver", available_solvers())
def test_every_solver_gives_the_superlu_field(solver):
    # SuperLU is today's solver; CHOLMOD agrees to round-off, AMG-CG to the residual of its
    # refinement steps (REFINE_CG_TOL 1e-6: measured 1.1e-6 mm on this 20 mm field)
    from curvelab.field import REFINE_CG_TOL

    V, T = box_mesh(4, 4, 8, size=(10, 10, 20), jitter=0.25)
    mesh = TetMesh(V, T)
    base = find_base(mesh, 1e-9)
    ref = FieldSolver(mesh, base, solver="superlu").field()
    f = FieldSolver(mesh, base, solver=solver).field()
    scale = np.abs(ref.phi).max()
    tol = 1e-9 if solver != "amg" else 2 * REFINE_CG_TOL
    np.testing.assert_allclose(f.phi, ref.phi, atol=tol * scale)
    w = np.random.default_rng(0).uniform(0.5, 2.0, len(T))
    np.testing.assert_allclose(
        FieldSolver(mesh, base, solver=solver).field(w).phi,
        FieldSolver(mesh, base, solver="superlu").field(w).phi,
        atol=tol * scale,
    )


def test_solver_choice_is_checked():
    V, T = box_mesh(2, 2, 2)
    mesh = TetMesh(V, T)
    with pytest.raises(InputError, match="solver: expected one of"):
        FieldSolver(mesh, [0], solver="lapack")
    assert FieldSolver(mesh, [0]).solver == "superlu"  # small mesh: SuperLU factorises faster
    from curvelab.field import CHOLMOD_MIN_VERTICES, _pick_solver

    big = _pick_solver("auto", CHOLMOD_MIN_VERTICES)
    assert big == ("cholmod" if "cholmod" in available_solvers() else "superlu")


def test_a_one_off_field_on_a_large_mesh_takes_amg():
    from curvelab.field import AMG_ONE_OFF_MIN_VERTICES, CHOLMOD_MIN_VERTICES, _pick_solver

    have = available_solvers()
    n = AMG_ONE_OFF_MIN_VERTICES
    factor = "cholmod" if "cholmod" in have and n >= CHOLMOD_MIN_VERTICES else "superlu"
    assert _pick_solver("auto", n, one_off=True) == ("amg" if "amg" in have else factor)
    assert _pick_solver("auto", n) == factor  # many fields (the GA): the factorisation pays
    big = max(n, CHOLMOD_MIN_VERTICES)
    assert _pick_solver("auto", big) == ("cholmod" if "cholmod" in have else "superlu")
    assert _pick_solver("auto", big, one_off=True) == (
        "amg" if "amg" in have else _pick_solver("auto", big)
    )
    assert _pick_solver("auto", n - 1, one_off=True) == "superlu"  # SuperLU's range below
    assert _pick_solver("superlu", n, one_off=True) == "superlu"  # an explicit choice stands


def test_missing_optional_solver_falls_back_to_superlu(monkeypatch):
    import importlib.util

    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a: None if name == "cholespy" else real_find_spec(name, *a),
    )
    V, T = box_mesh(2, 2, 2)
    mesh = TetMesh(V, T)
    from curvelab.field import CHOLMOD_MIN_VERTICES, _pick_solver

    assert "cholmod" not in available_solvers()
    assert _pick_solver("auto", CHOLMOD_MIN_VERTICES) == "superlu"
    with pytest.raises(InputError, match="not installed"):
        FieldSolver(mesh, [0], solver="cholmod")


@pytest.mark.slow
def test_kitten_field_is_the_same_with_every_solver(kitten):
    base = find_base(kitten)
    ref = FieldSolver(kitten, base, solver="superlu").field().phi
    # direct solvers: round-off; AMG-CG: its 1e-12 residual does not resolve the heat far from
    # the base (~1e-13 of its peak), so the direction there moves, and its refinement steps
    # stop at a 1e-5 residual (REFINE_CG_TOL): measured 1.55e-6 of the 94 mm field
    tol = {"cholmod": 1e-10, "superlu": 0.0, "amg": 4e-6}
    for solver in available_solvers():
        phi = FieldSolver(kitten, base, solver=solver).field().phi
        assert np.abs(phi - ref).max() <= tol[solver] * np.abs(ref).max(), solver


def test_heat_step_uses_the_tetmesh_mean_edge_length():
    # t comes from the mesh's mean edge length (the same edges as L's pattern)
    from curvelab.tetmesh import mean_edge_length as reference

    for jitter in (0.0, 0.3):  # a regular box has edges of zero cotan weight: kept in L
        V, T = box_mesh(3, 4, 2, jitter=jitter)
        solver = FieldSolver(TetMesh(V, T), [0])
        h = solver._mean_edge()
        assert h == pytest.approx(reference(V, T), rel=1e-14)
    assert solver.t == pytest.approx(
        max(2.0 * reference(V, T), solver.mesh.bbox_diagonal() / 30.0) ** 2, rel=1e-13
    )


def test_amg_runs_blas_on_one_thread_and_restores_it():
    from curvelab.executors import _blas_libraries, blas_threads
    from curvelab.field import _one_blas_thread

    libs = _blas_libraries()
    if not libs:  # another BLAS: the block runs unchanged
        with _one_blas_thread():
            pass
        return
    before = blas_threads()
    for _, _, put in libs:
        put(2)
    try:
        with _one_blas_thread():
            assert blas_threads() == [1] * len(libs)
        assert blas_threads() == [2] * len(libs)
        with pytest.raises(RuntimeError), _one_blas_thread():
            raise RuntimeError
        assert blas_threads() == [2] * len(libs)
    finally:
        for (_, _, put), n in zip(libs, before, strict=True):
            put(n)
