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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from curvelab.errors import InputError
from curvelab.tetmesh import TetMesh, find_base

__all__ = [
    "Field",
    "FieldSolver",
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


def gradient_operator(V: np.ndarray, T: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """Per-tet gradient of piecewise-linear vertex functions.

    Returns
    -------
    G : (3m, n) sparse; ``(G @ f).reshape(m, 3)`` is the gradient of ``f`` in tet ``i``
    vol : (m,) tet volumes (positive for positively oriented tets), mm^3
    """
    x0 = V[T[:, 0]]
    D = np.stack([V[T[:, 1]] - x0, V[T[:, 2]] - x0, V[T[:, 3]] - x0], axis=1)  # (m,3,3) rows
    vol = np.linalg.det(D) / 6.0
    Dinv = np.linalg.inv(D)  # grad(lambda_j), j=1..3, are the columns of D^-1
    g = np.empty((len(T), 4, 3))
    g[:, 1:, :] = np.transpose(Dinv, (0, 2, 1))
    g[:, 0, :] = -g[:, 1:, :].sum(axis=1)
    m = len(T)
    rows = (3 * np.arange(m)[:, None, None] + np.arange(3)[None, None, :]).repeat(4, axis=1)
    cols = np.broadcast_to(T[:, :, None], (m, 4, 3))
    G = sp.csr_matrix((g.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * m, len(V)))
    return G, vol


def _factor_spd(A: sp.spmatrix):
    """Sparse LU of a symmetric positive definite matrix with a symmetric ordering.

    SuperLU in symmetric mode (minimum degree on A^T + A, no off-diagonal pivoting) keeps the
    fill of a Cholesky factor; its default partial pivoting is ~50x slower on these systems.
    """
    return spla.splu(
        A.tocsc(),
        permc_spec="MMD_AT_PLUS_A",
        diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )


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

    Examples
    --------
    >>> solver = FieldSolver(mesh, base)            # doctest: +SKIP
    >>> phi = solver.poisson(solver.heat_direction())  # geodesic distance, mm  # doctest: +SKIP
    """

    def __init__(
        self, mesh: TetMesh, base: np.ndarray, *, t_factor: float = 2.0, decay_span: float = 30.0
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
        self.decay_span = float(decay_span)
        self.mesh = mesh
        self.base = base
        self.t_factor = float(t_factor)
        self.G, self.vol = gradient_operator(mesh.V, mesh.T)
        self._Wv = np.repeat(self.vol, 3)
        self.GtW = (self.G.T.multiply(self._Wv[None, :])).tocsr()  # div X = GtW @ X.ravel()
        self.L = (self.GtW @ self.G).tocsc()
        self.mass = np.bincount(mesh.T.ravel(), np.repeat(self.vol / 4.0, 4), minlength=n)
        self.interior = np.setdiff1d(np.arange(n), base)
        self._heat_lu = None
        self._poisson_lu = _factor_spd(self.L[self.interior][:, self.interior])
        self._H = None

    # -- heat step ---------------------------------------------------------------------------
    @property
    def t(self) -> float:
        h = self.mesh.mean_edge_length
        return max(self.t_factor * h, self.mesh.bbox_diagonal() / self.decay_span) ** 2

    def heat(self) -> np.ndarray:
        """Heat after one implicit step from the base, ``(M + t L) u = delta_base``; ``(n,)``."""
        if self._heat_lu is None:
            A = (sp.diags(self.mass) + self.t * self.L).tocsc()
            self._heat_lu = _factor_spd(A)
        delta = np.zeros(self.mesh.n_vertices)
        delta[self.base] = self.mass[self.base]
        return self._heat_lu.solve(delta)

    def heat_direction(self) -> np.ndarray:
        """Per-tet unit direction ``H = -grad u / |grad u|`` pointing away from the base; (m,3).

        Tets where the heat gradient vanishes (numerically flat) get the mean direction of the
        mesh so that the field stays finite.
        """
        if self._H is None:
            g = -self.gradient(self.heat())
            norm = np.linalg.norm(g, axis=1)
            ok = norm > 1e-300
            H = np.zeros_like(g)
            H[ok] = g[ok] / norm[ok, None]
            if not ok.all():
                mean = H[ok].mean(axis=0)
                H[~ok] = mean / max(np.linalg.norm(mean), 1e-300)
            self._H = H
        return self._H

    # -- Poisson step ------------------------------------------------------------------------
    def gradient(self, f: np.ndarray) -> np.ndarray:
        """Per-tet gradient of a per-vertex function, ``(m,3)``."""
        return (self.G @ f).reshape(-1, 3)

    def divergence(self, X: np.ndarray) -> np.ndarray:
        """Integrated divergence ``G^T W X`` of a per-tet vector field, ``(n,)``."""
        return self.GtW @ np.ascontiguousarray(X, dtype=float).reshape(-1)

    def poisson(self, X: np.ndarray) -> np.ndarray:
        """Field whose gradient best fits ``X`` in the least-squares sense, 0 on the base.

        Solves ``L phi = div X`` for the interior vertices; ``X (m,3)``; returns ``phi (n,)``.
        """
        b = self.divergence(X)
        phi = np.zeros(self.mesh.n_vertices)
        phi[self.interior] = self._poisson_lu.solve(b[self.interior])
        return phi

    def solve_floor(self, b: np.ndarray) -> np.ndarray:
        """The bare triangular solves of the Poisson factorisation (benchmark floor)."""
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
        phi = self.poisson(H * R[:, None])
        return Field(
            phi=phi,
            H=H,
            grad=self.gradient(phi),
            method=method or ("geodesic" if weight is None else "rbf"),
            base=self.base,
            weight=R,
        )


def geodesic_field(
    mesh: TetMesh, base: np.ndarray | None = None, *, base_tol: float = 0.5, t_factor: float = 2.0
) -> Field:
    """Heat-geodesic distance from the base, mm (the "Geodesic" method)."""
    if base is None:
        base = find_base(mesh, base_tol)
    return FieldSolver(mesh, base, t_factor=t_factor).field()


def weighted_field(solver: FieldSolver, weight: np.ndarray) -> Field:
    """RBF-weighted sequence field ``L phi = div(R H)`` reusing ``solver``'s factorisation."""
    return solver.field(weight)


def planar_field(mesh: TetMesh, base: np.ndarray | None = None, *, base_tol: float = 0.5) -> Field:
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
