"""Fabrication-sequence fields on a tet mesh (paper §2.3, Eq. 3–4; Crane et al. 2013).

Takes a :class:`~curvelab.tetmesh.TetMesh` and its base (heat-source) vertices; gives

* ``H (m,3)``: the per-tet unit heat-flow direction (away from the base),
* ``phi (n,)``: the sequence field, the solution of ``L phi = div(R * H)`` with ``phi = 0`` on
  the base. ``R = 1`` gives the geodesic distance from the base in mm (the "Geodesic" baseline);
  a per-tet RBF weight ``R`` (``curvelab.rbf``) gives the weighted field.

Discretisation: piecewise-linear finite elements. ``G (3m,n)`` is the per-tet gradient,
``L = G^T W G`` the cotangent stiffness (W = tet volumes), ``div X = G^T W X`` its consistent
divergence, ``M`` the lumped mass. :class:`FieldSolver` factorises both systems once; every
further field (the optimiser evaluates hundreds) is one right-hand side and two triangular solves.

The heat step's direction is refined before use (Belyaev & Fayolle 2015, "On variational and
PDE-based distance function approximations"): ``H_{k+1} = grad phi_k / |grad phi_k|`` with
``L phi_k = div H_k``, each step one more solve with the Poisson factorisation already made. The
heat method's direction alone leans away from the true distance gradient by an angle that grows
with ``sqrt(t)`` (the heat of a finite base blurs into that of its centre), and the least-squares
fit of a tilted unit field has ``|grad phi| < 1``: the field then falls below the height above
the base (measured on the peer TetGen kitten, 97k tets: 4.0 % of the vertices more than 1 mm
below their height above the base band, deficit up to 3.0 mm = 2.0 mean edges). The smaller
``t`` that would tilt less fails on real non-Delaunay tet meshes (see :class:`FieldSolver`); the
refinement keeps that ``t`` and converges towards ``|grad phi| = 1`` (0 % there, deficit under one
mean edge on every shared model, see tests/test_field.py).
The factorisation is SciPy's SuperLU on small meshes and CHOLMOD's on large ones when
``cholespy`` is installed (see :data:`SOLVERS`).
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from curvelab.errors import InputError
from curvelab.meshops import _TET_EDGES, mesh_edge_ids, tet_edge_ids
from curvelab.params import BASE_TOL, HEAT_REFINE, T_FACTOR
from curvelab.tetmesh import TetMesh, find_base

__all__ = [
    "REFINE_CG_TOL",
    "REFINE_MAX",
    "REFINE_TOL",
    "SOLVERS",
    "CHOLMOD_MIN_VERTICES",
    "Field",
    "FieldSolver",
    "available_solvers",
    "gradient_operator",
    "geodesic_field",
    "planar_field",
    "weighted_field",
]


@dataclass(frozen=True, eq=False)
class Field:
    """A fabrication-sequence field and the direction field it came from.

    Attributes
    ----------
    phi : (n,) float64 per-vertex field, mm for planar/geodesic (0 on the base)
    H : (m,3) float64 per-tet unit direction field that was integrated
    grad : (m,3) float64 per-tet gradient of phi (the printing direction, not normalised)
    method : str, "planar", "geodesic" or "rbf"
    base : (b,) int64 base vertex ids
    weight : (m,) float64 per-tet weight R that multiplied H (ones for the baselines)
    """

    phi: np.ndarray
    H: np.ndarray
    grad: np.ndarray
    method: str
    base: np.ndarray
    weight: np.ndarray

    @property
    def direction(self) -> np.ndarray:
        """(m,3) unit printing direction per tet (normalised ``grad``)."""
        n = np.linalg.norm(self.grad, axis=1, keepdims=True)
        return self.grad / np.where(n > 0, n, 1.0)


def _barycentric_gradients(V: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradients of the four barycentric (hat) functions of each tet.

    Returns
    -------
    g : (m,4,3) float64, ``g[i, j]`` is the gradient of vertex ``T[i, j]``'s hat function, 1/mm
    vol : (m,) float64 signed tet volumes, mm^3
    """
    x0 = V[T[:, 0]]
    D = np.stack([V[T[:, 1]] - x0, V[T[:, 2]] - x0, V[T[:, 3]] - x0], axis=1)  # (m,3,3) rows
    vol = np.linalg.det(D) / 6.0
    Dinv = np.linalg.inv(D)  # grad(lambda_j), j=1..3, are the columns of D^-1
    g = np.empty((len(T), 4, 3))
    g[:, 1:, :] = np.transpose(Dinv, (0, 2, 1))
    g[:, 0, :] = -g[:, 1:, :].sum(axis=1)
    return g, vol


def gradient_operator(V: np.ndarray, T: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """Per-tet gradient of piecewise-linear vertex functions.

    Returns
    -------
    G : (3m, n) sparse; ``(G @ f).reshape(m, 3)`` is the gradient of ``f`` in tet ``i``
    vol : (m,) tet volumes (positive for positively oriented tets), mm^3
    """
    g, vol = _barycentric_gradients(V, T)
    return _gradient_matrix(g, T, len(V)), vol


def _gradient_matrix(g: np.ndarray, T: np.ndarray, n: int) -> sp.csr_matrix:
    """``G (3m, n)`` from the hat gradients ``g (m,4,3)``, built directly in CSR form."""
    m = len(T)
    # Row 3i+k holds d/dx_k of the four hat functions of tet i: 4 entries per row, in tet order.
    indices = np.repeat(T.astype(np.int64), 3, axis=0).reshape(-1)  # (3m*4,)
    data = np.transpose(g, (0, 2, 1)).reshape(-1)  # (m,3,4) -> row-major per row
    indptr = np.arange(0, 12 * m + 1, 4, dtype=np.int64)
    G = sp.csr_matrix((data, indices, indptr), shape=(3 * m, n))
    G.sum_duplicates()  # a degenerate tet may repeat a vertex
    return G


def _weighted_rows(G: sp.csr_matrix, w: np.ndarray) -> sp.csr_matrix:
    """``diag(w) G`` in CSR form on ``G``'s own index arrays (shared, not copied): each entry one
    product, so its transpose holds the very arrays of ``G.T.multiply(w[None, :]).tocsr()``
    (scipy's broadcasting path: 0.31 vs 0.019 s CPU at the kitten's 97k tets)."""
    data = np.repeat(w, np.diff(G.indptr))
    data *= G.data
    return sp.csr_matrix((data, G.indices, G.indptr), shape=G.shape)


def _edge_sums(g, vol, T, n, edges=None) -> tuple[np.ndarray, np.ndarray]:
    """The cotangent stiffness ``L = G^T W G`` summed per entry: ``off (e,)`` per mesh edge
    (``edges``: the mesh's :func:`~curvelab.meshops.tet_edge_ids`, computed when missing) and
    ``diag (n,)`` per vertex. Each tet adds ``vol g_i . g_j`` to its six edges and ``vol |g_i|^2``
    to its four vertices (two bincounts); :func:`_edge_matrix` lays the matrix out on the edge
    pattern. At 620k tets, 16 COO entries per tet converted to CSC took 5.8 s (cProfile: 1.6 s
    its own, 3.5 s the conversion, mostly fresh pages on the shared VM); the sums and the layout
    take 0.23 s CPU, plus 0.3 s for the edge ids the layers use anyway."""
    E, TE = tet_edge_ids(T) if edges is None else edges
    pair = np.empty((len(T), 6))
    for k, (i, j) in enumerate(_TET_EDGES):
        pair[:, k] = np.einsum("mk,mk->m", g[:, i], g[:, j])
    pair *= vol[:, None]
    off = np.bincount(TE.ravel(), pair.ravel(), minlength=len(E))
    del pair
    diag = np.einsum("mik,mik->mi", g, g)
    diag *= vol[:, None]
    return off, np.bincount(T.ravel(), diag.ravel(), minlength=n)


def _edge_matrix(
    E: np.ndarray, off: np.ndarray, diag: np.ndarray, n: int
) -> tuple[sp.csc_matrix, np.ndarray]:
    """The symmetric ``(n, n)`` matrix with ``off[e]`` at ``E[e]`` and its mirror and ``diag``
    on the diagonal, in canonical form (sorted indices, no duplicates; CSR and CSC arrays are
    the same for a symmetric matrix), and the positions of the diagonal entries in ``data``.
    ``E`` as :func:`~curvelab.meshops.tet_edge_ids` gives it: ``E[:,0] < E[:,1]``, rows in
    lexicographic order (an edge with equal ends is dropped: its entries are the diagonal's)."""
    keep = E[:, 0] != E[:, 1]
    if not keep.all():
        E, off = E[keep], off[keep]
    a, b = E[:, 0], E[:, 1]
    nu = np.bincount(a, minlength=n)  # entries right of the diagonal in each row
    nl = np.bincount(b, minlength=n)  # left of it
    itype = np.int32 if len(E) * 2 + n < 2**31 - 1 else np.int64
    indptr = np.zeros(n + 1, dtype=itype)
    np.cumsum(nl + nu + 1, out=indptr[1:])
    indices = np.empty(int(indptr[-1]), dtype=itype)
    data = np.empty(int(indptr[-1]))
    dpos = indptr[:-1] + nl
    indices[dpos] = np.arange(n)
    data[dpos] = diag
    rank = np.arange(len(E))
    up = dpos[a] + 1 + rank - (np.cumsum(nu) - nu)[a]  # E's order is row a's column order
    indices[up] = b
    data[up] = off
    o = np.argsort(b, kind="stable")  # the mirrored entries by row b, then column a
    bo = b[o]
    lo = indptr[bo] + rank - (np.cumsum(nl) - nl)[bo]
    indices[lo] = a[o]
    data[lo] = off[o]
    M = sp.csc_matrix((data, indices, indptr), shape=(n, n))
    M.has_canonical_format = True
    return M, dpos


#: Linear solvers for the two SPD systems. ``solver="auto"``: SciPy's SuperLU below
#: :data:`CHOLMOD_MIN_VERTICES` mesh vertices, CHOLMOD (``cholespy``) above when it is
#: installed. Measured on the kitten, 2-core machine (A/B in one process, medians): Poisson
#: factorisation SuperLU 0.20 s vs CHOLMOD 0.30 s at 55k tets (14k vertices), 0.24 vs 0.40 s
#: at 97k (23k), 10.5 vs 6.0 s at 281k (52k; RSS of the whole field 1.5 vs 0.57 GB, see
#: bench/bench_scale.py); a solve 3.7 vs 2.3 ms at 55k, 83 vs 43 ms at 281k. ``"amg"`` (pyamg
#: smoothed aggregation + CG, 1e-12 residual) grows about linearly and wins a one-off field at
#: 600k tets (18 s vs 61 s for CHOLMOD, 0.8 vs 2.1 GB) but every further field costs a whole
#: CG solve (4.6 s vs 0.13 s), so ``"auto"``
#: picks it for a one-off field only.
SOLVERS = ("cholmod", "superlu", "amg")
#: Vertex count from which ``solver="auto"`` factorises with CHOLMOD (between the measured 23k,
#: where SuperLU factorises faster, and 52k, where it is 1.8x slower and 2.7x larger).
CHOLMOD_MIN_VERTICES = 35_000
#: Vertex count from which ``solver="auto"`` uses AMG for a *one-off* field (``one_off=True``:
#: one heat solve, the refinement and the field, as ``curvelab slice`` does). Measured with
#: today's AMG (:data:`AMG_THETA`), fresh process per solver, ``FieldSolver(...).field()`` CPU,
#: the kitten, two runs each, load ~5: 97k tets (23k vertices) SuperLU 0.85 / 0.93 s vs AMG
#: 1.20 / 1.26 s; 160k (33k) SuperLU 4.55 / 4.40, CHOLMOD 3.45 / 3.72, AMG 2.67 / 2.23 s (peak
#: 477 / 290 / 204 MB); 281k (53k) CHOLMOD 10.9 / 11.8 vs AMG 3.3 / 4.7 s (538 vs 303 MB); phi
#: within 3.5e-4 mm of the direct solvers'. The crossing lies between the first two: from 28k.
AMG_ONE_OFF_MIN_VERTICES = 28_000
#: Most refinement steps of the heat direction (module notes). Without acceleration the steps
#: shrink about as 1/k; measured on the shared models (fraction of vertices more than 1 mm
#: below their height / largest deficit in mean edges h, after 0, 10, 20, 30 plain steps): peer
#: kitten 10.0 % / 2.0h, 1.8 % / 1.06h, 0.32 % / 0.80h, 0.00 % / 0.64h; peer 3holes x100
#: 12.7 % / 1.0h, 1.5 % / 0.46h, 0.48 % / 0.35h, 0 % / 0.28h. With the Anderson acceleration
#: (:data:`ANDERSON_MEMORY`) :data:`REFINE_TOL` is reached in 5-11 steps on the shared models.
REFINE_MAX = HEAT_REFINE
#: The refinement stops once a step would move no vertex's field by more than this many mean
#: edge lengths (0.02 takes 13-30 steps and lowers the deficits by ~0.1-0.3 h, Yoga's not).
REFINE_TOL = 0.05
#: CG's relative residual in a refinement step with ``"amg"`` (started from the last iterate,
#: the first from the height above the base; the field itself is then solved to 1e-12). A step
#: only has to resolve a REFINE_TOL move. Measured at 620k tets (kitten, one-off field, 11
#: steps, one process, CPU of the refinement and the field): first solve cold at 1e-12 and the
#: steps at 1e-6 7.86 s; from the height 6.43 s (phi within 1.5e-6 mm); steps at 1e-5 5.80 s
#: (within 5.2e-4 mm = 0.0004 mean edges), 1e-4 5.14 s (6.0e-3 mm). The heat solve keeps its
#: 1e-12: at 1e-8 the field moves 0.24 mm, at 1e-6 12 mm (its far end is ~1e-13 of its peak).
REFINE_CG_TOL = 1e-5


def available_solvers() -> tuple[str, ...]:
    """The entries of :data:`SOLVERS` whose packages import here."""
    from importlib.util import find_spec

    out = []
    for name, module in (("cholmod", "cholespy"), ("superlu", "scipy"), ("amg", "pyamg")):
        try:
            found = find_spec(module) is not None  # found, not imported (pyamg takes 0.1 s)
        except (ImportError, ValueError):
            found = False
        if found:
            out.append(name)
    return tuple(out)


def _pick_solver(solver: str, n_vertices: int = 0, one_off: bool = False) -> str:
    if solver not in ("auto",) + SOLVERS:
        raise InputError(f"solver: expected one of auto, {', '.join(SOLVERS)}, got {solver!r}")
    if solver == "auto":
        if one_off and n_vertices >= AMG_ONE_OFF_MIN_VERTICES and "amg" in available_solvers():
            return "amg"  # no factorisation to amortise: CG grows about linearly
        if n_vertices < CHOLMOD_MIN_VERTICES:
            return "superlu"
        return "cholmod" if "cholmod" in available_solvers() else "superlu"
    have = available_solvers()
    if solver not in have:
        raise InputError(f"solver: {solver!r} needs a package that is not installed")
    return solver


class _SuperLU:
    """Sparse LU of an SPD matrix with a symmetric ordering.

    SuperLU in symmetric mode (minimum degree on A^T + A, no off-diagonal pivoting) keeps the
    fill of a Cholesky factor; its default partial pivoting is ~50x slower on these systems.
    """

    def __init__(self, A: sp.spmatrix):
        self._lu = spla.splu(
            A.tocsc(),
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self._lu.solve(np.asarray(b, dtype=float))


class _Cholmod:
    """Supernodal Cholesky factor (CHOLMOD, through ``cholespy``)."""

    def __init__(self, A: sp.spmatrix):
        from cholespy import CholeskySolverD, MatrixType

        A = sp.csr_matrix(A)
        self._n = A.shape[0]
        self._f = CholeskySolverD(
            self._n,
            A.indptr.astype(np.int32),
            A.indices.astype(np.int32),
            np.ascontiguousarray(A.data, dtype=np.float64),
            MatrixType.CSR,
        )

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.ascontiguousarray(b, dtype=np.float64)
        x = np.zeros_like(b)
        self._f.solve(b, x)
        return x


@contextmanager
def _one_blas_thread():
    """Run the block with OpenBLAS on one thread (then as it was).

    pyamg's setup (Arnoldi eigenvalue estimates) and CG (dot products, norms) call BLAS on
    vectors of ~1e5 entries between sparse kernels; OpenBLAS's threads then spin against the
    sparse work. Measured at 620k tets on the 2-core machine (setup + heat + one field, fresh
    processes A B A B): 13.8 / 14.1 s CPU with the default threads, 6.3 / 6.2 s with one.
    """
    from curvelab.executors import _blas_libraries  # every OpenBLAS loaded (numpy's, scipy's)

    libs = _blas_libraries()
    before = [int(get()) for _, get, _ in libs]
    for _, _, put in libs:
        put(1)
    try:
        yield
    finally:
        for (_, _, put), n in zip(libs, before, strict=True):
            put(n)


#: Strength threshold of the AMG aggregation. pyamg's default 0 aggregates the kitten's 109k
#: interior vertices into 4.1k (26x; 41 CG iterations to 1e-12), 0.05 into a finer coarse level
#: (operator complexity 1.11 -> 1.26, 30 iterations). With one forward Gauss-Seidel sweep before
#: and one backward after (the V-cycle stays symmetric; pyamg's default: a symmetric sweep of
#: two each) and every level in CSR (pyamg leaves the coarse ones in BSR with 1x1 blocks, whose
#: Gauss-Seidel kernel is ~2x slower): one cold 1e-12 solve at 620k tets 1.36 -> 0.79 s CPU.
AMG_THETA = 0.05


class _AMG:
    """Smoothed-aggregation AMG as a CG preconditioner (pyamg), relative residual ``tol``."""

    def __init__(self, A: sp.spmatrix, tol: float = 1e-12):
        import pyamg

        with _one_blas_thread():
            ml = pyamg.smoothed_aggregation_solver(
                sp.csr_matrix(A),
                symmetry="symmetric",
                strength=("symmetric", {"theta": AMG_THETA}),
                presmoother=("gauss_seidel", {"sweep": "forward"}),
                postsmoother=("gauss_seidel", {"sweep": "backward"}),
            )
        for level in ml.levels:
            for name in ("A", "P", "R"):
                M = getattr(level, name, None)
                if M is not None and M.format != "csr":
                    setattr(level, name, sp.csr_matrix(M))
        self._ml = ml
        self._tol = tol

    def solve(
        self, b: np.ndarray, x0: np.ndarray | None = None, tol: float | None = None
    ) -> np.ndarray:
        b = np.asarray(b, dtype=float)
        with _one_blas_thread():
            return self._ml.solve(
                b, x0=x0, tol=self._tol if tol is None else tol, accel="cg", maxiter=1000
            )

    def v_cycle(self, b: np.ndarray) -> np.ndarray:
        """One V-cycle from zero (the floor of one preconditioner application)."""
        with _one_blas_thread():
            return self._ml.solve(np.asarray(b, dtype=float), maxiter=1, cycle="V")


def _factor_spd(A: sp.spmatrix, solver: str = "auto"):
    """A solver object with ``.solve(b)`` for the SPD matrix ``A`` (see :data:`SOLVERS`)."""
    kind = _pick_solver(solver)
    return {"cholmod": _Cholmod, "superlu": _SuperLU, "amg": _AMG}[kind](A)


class FieldSolver:
    """Precomputed operators and factorisations for one mesh and one base.

    Parameters
    ----------
    mesh : TetMesh
    base : (b,) int array of base vertex ids (heat sources and ``phi = 0``)
    t_factor : float
        Heat time step ``t = (max(t_factor * h, diag / decay_span))^2`` with h the mean edge
        length and diag the bounding-box diagonal. The plain ``t = h^2`` (t_factor 1) fails the
        "distance >= height" test on real, non-Delaunay tet meshes (15 % of the kitten's
        vertices lie below their height): its heat solution goes negative and, far from the
        base, falls to ~exp(-D / sqrt(t)) ~ 1e-19, below round-off, so its gradient there is
        noise. t_factor 2 passes on the shared models (see tests/test_field.py).
    decay_span : float
        Lower bound ``sqrt(t) >= diag / decay_span`` so that the heat at the far end of the
        part (~exp(-decay_span)) stays well above double round-off on finely meshed parts.
    solver : str
        Linear solver for the heat and Poisson systems: ``"auto"`` (SuperLU on small meshes,
        CHOLMOD from :data:`CHOLMOD_MIN_VERTICES` vertices when ``cholespy`` is installed), or
        one of :data:`SOLVERS`. All give the same ``phi`` to
        round-off (``"amg"`` to its 1e-12 relative residual); see tests/test_field.py.
    one_off : bool
        Only one field will be solved (no factorisation to reuse): ``"auto"`` then takes AMG
        from :data:`AMG_ONE_OFF_MIN_VERTICES` vertices when ``pyamg`` is installed.
    refine : int
        Most refinement steps of the heat direction (module notes; 0: the heat direction as it
        is, which falls below height on the shared models).
    refine_tol : float
        Stop refining once a step moves no vertex by more than ``refine_tol`` mean edge lengths.

    Examples
    --------
    >>> solver = FieldSolver(mesh, base)            # doctest: +SKIP
    >>> phi = solver.poisson(solver.heat_direction())  # geodesic distance, mm  # doctest: +SKIP
    """

    def __init__(
        self,
        mesh: TetMesh,
        base: np.ndarray,
        *,
        t_factor: float = T_FACTOR,
        decay_span: float = 30.0,
        solver: str = "auto",
        one_off: bool = False,
        refine: int = REFINE_MAX,
        refine_tol: float = REFINE_TOL,
    ):
        base = np.unique(np.asarray(base, dtype=np.int64))
        n = mesh.n_vertices
        if len(base) == 0:
            raise InputError("base: no base vertices given", mesh.source)
        if base.min() < 0 or base.max() >= n:
            raise InputError(
                f"base: vertex ids must lie in [0, {n}), got {base.min()}..{base.max()}"
            )
        if not (np.isfinite(t_factor) and t_factor > 0):
            raise InputError(f"t_factor: must be > 0, got {t_factor}")
        if not (np.isfinite(decay_span) and decay_span > 0):
            raise InputError(f"decay_span: must be > 0, got {decay_span}")
        if int(refine) != refine or refine < 0:
            raise InputError(f"refine: must be a whole number of steps >= 0, got {refine}")
        if not (np.isfinite(refine_tol) and refine_tol >= 0):
            raise InputError(f"refine_tol: must be >= 0 mean edge lengths, got {refine_tol}")
        self.refine = int(refine)
        self.refine_tol = float(refine_tol)
        #: refinement steps taken by :meth:`heat_direction` (None before it runs)
        self.refine_steps: int | None = None
        self.solver = _pick_solver(solver, n, one_off)
        self.decay_span = float(decay_span)
        self.mesh = mesh
        self.base = base
        self.t_factor = float(t_factor)
        T = np.asarray(mesh.T, dtype=np.int64)
        g, self.vol = _barycentric_gradients(mesh.V, T)
        self.G = _gradient_matrix(g, T, n)
        self._Wv = np.repeat(self.vol, 3)
        self._Gw = _weighted_rows(self.G, self._Wv)  # div X = Gw^T @ X.ravel()
        edges = mesh_edge_ids(mesh)  # shared with the layers' edge crossings
        off, diag = _edge_sums(g, self.vol, T, n, edges)
        del g
        self.L, self._diag_pos = _edge_matrix(edges[0], off, diag, n)
        self.mass = np.bincount(T.ravel(), np.repeat(self.vol / 4.0, 4), minlength=n)
        self.interior = np.setdiff1d(np.arange(n), base)
        # the interior block L[interior][:, interior] laid out from its own edges (no slicing)
        inner = np.full(n, -1, dtype=np.int64)
        inner[self.interior] = np.arange(len(self.interior))
        Ei = inner[edges[0]]
        both = (Ei >= 0).all(axis=1)
        A, _ = _edge_matrix(Ei[both], off[both], diag[self.interior], len(self.interior))
        del off, diag, Ei, both, inner
        self._heat_lu = None
        self._poisson_lu = _factor_spd(A, self.solver)
        del A
        self._H = None
        self._h = None
        self._phi_refined = None  # interior values of the last refinement step (AMG start)

    # -- heat step ---------------------------------------------------------------------------
    def _mean_edge(self) -> float:
        if self._h is None:
            self._h = float(self.mesh.mean_edge_length)  # over the same edges as L's pattern
        return self._h

    @property
    def t(self) -> float:
        h = self._mean_edge()
        return max(self.t_factor * h, self.mesh.bbox_diagonal() / self.decay_span) ** 2

    def heat(self) -> np.ndarray:
        """Heat after one implicit step from the base, ``(M + t L) u = delta_base``; ``(n,)``."""
        if self._heat_lu is None:  # M + t L on L's pattern (the mass on its diagonal)
            data = self.t * self.L.data
            data[self._diag_pos] += self.mass
            A = sp.csc_matrix((data, self.L.indices, self.L.indptr), shape=self.L.shape)
            A.has_canonical_format = True
            self._heat_lu = _factor_spd(A, self.solver)
            del A, data
        delta = np.zeros(self.mesh.n_vertices)
        delta[self.base] = self.mass[self.base]
        return self._heat_lu.solve(delta)

    def heat_direction(self) -> np.ndarray:
        """Per-tet unit direction pointing away from the base; (m,3).

        The heat step's ``-grad u / |grad u|``, then refined (module notes): up to
        ``refine`` times ``H <- grad phi / |grad phi|`` with ``phi`` the Poisson field of ``H``,
        until a step moves no vertex by more than ``refine_tol`` mean edge lengths.
        Tets where a gradient vanishes (numerically flat) get the mean direction of the mesh so
        that the field stays finite.
        """
        if self._H is None:
            H = _unit_rows(-self.gradient(self.heat()))
            self.refine_steps = 0
            if self.refine:
                with _one_blas_thread():  # sparse work and small BLAS calls (see the helper)
                    H = self._refined(H)
            self._H = H
        return self._H

    def _refined(self, H: np.ndarray) -> np.ndarray:
        """The refinement loop of :meth:`heat_direction`; sets ``refine_steps``."""
        tol = self.refine_tol * self._mean_edge()
        phi = self._poisson_interior(H, x0=self._refine_start(), tol=REFINE_CG_TOL)
        xs, fs = [], []  # the last iterates and their steps (Anderson acceleration)
        steps = 0
        while steps < self.refine:
            H = _unit_rows(self.gradient(self._full(phi)))
            steps += 1
            step = self._poisson_interior(H, x0=phi, tol=REFINE_CG_TOL) - phi
            if len(step) == 0 or float(np.abs(step).max()) <= tol:
                phi = phi + step
                break
            phi = _anderson(xs, fs, phi, step)
        self.refine_steps = steps
        if isinstance(self._poisson_lu, _AMG):
            self._phi_refined = phi  # the geodesic field's solve starts here
        return _unit_rows(self.gradient(self._full(phi)))

    def _refine_start(self) -> np.ndarray | None:
        """AMG's start for the refinement's first field: the height above the platform (the
        distance's lower bound; a factorisation needs none)."""
        if not isinstance(self._poisson_lu, _AMG):
            return None
        return self.mesh.height[self.interior] - float(self.mesh.height[self.base].mean())

    # -- Poisson step ------------------------------------------------------------------------
    def gradient(self, f: np.ndarray) -> np.ndarray:
        """Per-tet gradient of a per-vertex function, ``(m,3)``."""
        return (self.G @ f).reshape(-1, 3)

    @property
    def GtW(self) -> sp.csc_matrix:
        """``G^T W`` (n, 3m): the transpose of the row-scaled ``G`` (a view, no copy)."""
        return self._Gw.T

    def divergence(self, X: np.ndarray) -> np.ndarray:
        """Integrated divergence ``G^T W X`` of a per-tet vector field, ``(n,)``.

        The transposed product of the row-scaled ``G`` adds, for each vertex, the same
        products in the same order as the CSR rows of ``G^T W`` did (the same bits), without
        that 90 MB transpose at 620k tets (and 0.028 -> 0.013 s CPU a product there)."""
        return self._Gw.T @ np.ascontiguousarray(X, dtype=float).reshape(-1)

    def poisson(self, X: np.ndarray) -> np.ndarray:
        """Field whose gradient best fits ``X`` in the least-squares sense, 0 on the base.

        Solves ``L phi = div X`` for the interior vertices; ``X (m,3)``; returns ``phi (n,)``.
        """
        return self._full(self._poisson_interior(X))

    def _poisson_interior(
        self, X: np.ndarray, x0: np.ndarray | None = None, tol: float | None = None
    ) -> np.ndarray:
        """The Poisson field's interior values; ``x0``: a start for the iterative solver,
        which then stops at the relative residual ``tol`` (None: its own, 1e-12)."""
        b = self.divergence(X)[self.interior]
        if x0 is not None and isinstance(self._poisson_lu, _AMG):  # a warm start
            return self._poisson_lu.solve(b, x0=x0, tol=tol)
        return self._poisson_lu.solve(b)

    def _full(self, phi_interior: np.ndarray) -> np.ndarray:
        """Per-vertex values from interior ones, 0 on the base."""
        phi = np.zeros(self.mesh.n_vertices)
        phi[self.interior] = phi_interior
        return phi

    def solve_floor(self, b: np.ndarray) -> np.ndarray:
        """The bare solve of the Poisson system on interior values ``b`` (benchmark floor: two
        triangular solves for a factorisation, the whole CG for ``"amg"``)."""
        return self._poisson_lu.solve(b)

    def field(self, weight: np.ndarray | None = None, method: str | None = None) -> Field:
        """Sequence field for per-tet weights ``weight (m,)`` (None: geodesic)."""
        H = self.heat_direction()
        if weight is None:
            R = np.ones(self.mesh.n_tets)
        else:
            R = np.asarray(weight, dtype=float)
            if R.shape != (self.mesh.n_tets,):
                raise InputError(f"weight: expected shape ({self.mesh.n_tets},), got {R.shape}")
            if not np.all(np.isfinite(R)) or R.min() <= 0:
                raise InputError("weight: must be finite and > 0 in every tet")
        x0 = self._phi_refined if weight is None else None
        phi = self._full(self._poisson_interior(H * R[:, None], x0=x0))
        return Field(
            phi=phi,
            H=H,
            grad=self.gradient(phi),
            method=method or ("geodesic" if weight is None else "rbf"),
            base=self.base,
            weight=R,
        )


#: Iterates that the refinement's Anderson acceleration combines (besides the newest). Measured
#: (steps until no vertex moves 0.05 mean edges; fraction > 1 mm below height / deficit):
#: peer kitten 30 plain (not yet there; 0.00 % / 0.64 h) vs 11 with 4 (0.10 % / 0.73 h), Yoga
#: 30 (0.28 % / 0.51 h) vs 9 (0.21 % / 0.46 h), peer 3holes 21 (0.36 % / 0.34 h) vs 9
#: (0.87 % / 0.37 h); 2 kept iterates take 13-18 steps and overshoot on Yoga.
ANDERSON_MEMORY = 4


def _anderson(xs: list, fs: list, x: np.ndarray, f: np.ndarray) -> np.ndarray:
    """One Anderson-accelerated step of the fixed-point map ``x -> x + f`` (Walker & Ni 2011,
    type II): the combination of the last iterates whose steps cancel best in least squares.
    ``xs``/``fs`` hold the previous iterates and steps and are updated in place."""
    xs.append(x)
    fs.append(f)
    del xs[: -(ANDERSON_MEMORY + 1)], fs[: -(ANDERSON_MEMORY + 1)]
    if len(fs) < 2:
        return x + f
    dF = np.diff(np.asarray(fs), axis=0).T  # (n, k)
    dX = np.diff(np.asarray(xs), axis=0).T
    gamma = np.linalg.lstsq(dF, f, rcond=None)[0]
    return x + f - (dX + dF) @ gamma


def _unit_rows(g: np.ndarray) -> np.ndarray:
    """Rows of ``g (m,3)`` scaled to unit length; zero rows get the mean direction."""
    norm = np.sqrt(np.einsum("ij,ij->i", g, g))
    ok = norm > 1e-300
    H = g / np.where(ok, norm, 1.0)[:, None]
    if not ok.all():
        mean = H[ok].mean(axis=0) if ok.any() else np.zeros(g.shape[1])
        H[~ok] = mean / max(np.linalg.norm(mean), 1e-300)
    return H


def geodesic_field(
    mesh: TetMesh,
    base: np.ndarray | None = None,
    *,
    base_tol: float = BASE_TOL,
    t_factor: float = T_FACTOR,
) -> Field:
    """Heat-geodesic distance from the base, mm (the "Geodesic" method)."""
    if base is None:
        base = find_base(mesh, base_tol)
    return FieldSolver(mesh, base, t_factor=t_factor).field()


def weighted_field(solver: FieldSolver, weight: np.ndarray) -> Field:
    """RBF-weighted sequence field ``L phi = div(R H)`` reusing ``solver``'s factorisation."""
    return solver.field(weight)


def planar_field(
    mesh: TetMesh, base: np.ndarray | None = None, *, base_tol: float = BASE_TOL
) -> Field:
    """Height above the platform along ``mesh.up``, mm (the "Planar" method)."""
    if base is None:
        base = find_base(mesh, base_tol)
    G, _ = gradient_operator(mesh.V, mesh.T)
    up = np.broadcast_to(mesh.up, (mesh.n_tets, 3)).copy()
    phi = mesh.height.copy()
    return Field(
        phi=phi,
        H=up,
        grad=(G @ phi).reshape(-1, 3),
        method="planar",
        base=np.asarray(base, dtype=np.int64),
        weight=np.ones(mesh.n_tets),
    )
