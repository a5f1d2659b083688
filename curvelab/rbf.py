"""RBF weight field over a tet mesh (paper §2.2–2.3, Eq. 1–3).

Stage contract: takes a :class:`~curvelab.tetmesh.TetMesh` and an :class:`RBFDesign` (centres
``C (k,3)`` mm inside the part, values ``f (k,)``, shape parameter ``eps``); gives the per-tet
weight ``R (m,)`` that multiplies the heat direction, ``H_W = R * H`` (Eq. 3), before the Poisson
solve of :meth:`curvelab.field.FieldSolver.field`.

Choices where the paper leaves room (DESIGN.md, "RBF weight field"):

* **Kernel.** Multiquadric ``Phi(r) = sqrt(1 + (eps r)^2)`` (Eq. 2) with the Euclidean ``r``
  (Eq. 1 says L1, Eq. 2 Euclidean) measured on coordinates divided by the model's bounding-box
  diagonal ``D``, so a given ``eps`` means the same on a 1 mm and a 1 m model.
* **Shape parameter: default eps = 10, not the paper's 1.** On diagonal-scaled coordinates
  ``eps r <= 1`` everywhere, the flat limit of the multiquadric: for 8 random centres in the
  kitten the augmented matrix has condition number ~2e5 (median) and the interpolant's range is
  4.4x the range of the centre values (median; up to 37x: values in [0.9, 1.1] give weights from
  -6 to 6), so the weight follows round-off more than the design. The paper's ``eps = 1`` was
  most likely on millimetre coordinates of ~100 mm models, i.e. ``eps ~ D / 1 mm ~ 100`` here,
  where the kernel is a cone ``eps r`` rounded within ~1 mm of each centre (kinks in the weight,
  and so in the layers). ``eps = 10`` sits between: condition ~2e2, interpolant range 1.4x the
  values' range (median; 2.7x at the 90th percentile), weight rounded over ~D/10 (12 mm on the
  kitten). Measured in tests/test_rbf.py; ``RBFParams(eps=...)`` / ``--eps`` change it.
* **Kernels beyond the paper (issue 11).** ``kernel="wendland"``: Wendland's compactly
  supported C2 function ``Phi(r) = (1 - eps r)_+^4 (4 eps r + 1)`` (support radius ``1/eps``
  on the same diagonal-scaled coordinates; positive definite in 3D), so a centre changes the
  weight only within ``D / eps`` of it and the field stays geodesic elsewhere; the multiquadric
  is global (every centre moves the weight everywhere, through the interpolant's constant).
  ``eps`` may be one value or one per centre (the optimiser's per-centre width gene); the
  kernel matrix then has column ``j`` at centre ``j``'s width.
* **Interpolation.** The design variables are values ``f_k`` at the centres; the weights
  ``W_k`` of Eq. 1 and a constant ``c`` solve the augmented system
  ``[[A, 1], [1^T, 0]] [W; c] = [f; 0]`` with ``A_ij = Phi(|C_i - C_j| / D)``. The multiquadric
  is conditionally positive definite of order 1, so the system is uniquely solvable for
  distinct centres, and equal values ``f_k = v`` give ``W = 0, c = v``: a uniform weight. With
  ``v = 1`` the weighted field is exactly the geodesic field, so the geodesic baseline is one
  point of the design space. Centres that coincide are merged (their values averaged).
* **Clamping.** ``phi`` is the least-squares integral of ``R * H`` with ``|H| = 1``, so
  ``|grad phi| ~ R`` and iso-values spaced ``dF`` apart lie ``dF / |grad phi| ~ dF / R`` apart:
  a weight ``R`` divides the local layer thickness by ``R``. Keeping the thickness in
  ``[h_min, h_max]`` (§3.1.3) therefore asks for ``R in [dF / h_max, dF / h_min]``; the
  interpolant is clamped to that range (it can overshoot the centre values between centres).
  ``dF`` must lie in ``[h_min, h_max]`` so that ``R = 1`` (the geodesic field) is allowed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from curvelab import params as P
from curvelab.errors import InputError
from curvelab.tetmesh import TetMesh

__all__ = [
    "RBFParams",
    "RBFDesign",
    "KERNELS",
    "kernel_values",
    "multiquadric",
    "wendland",
    "rbf_coefficients",
    "rbf_evaluate",
    "weight_field",
    "check_centres_inside",
    "uniform_design",
]


@dataclass(frozen=True, kw_only=True)
class RBFParams:
    """Parameters of the RBF weight field.

    Attributes
    ----------
    layer_height : float
        Iso-value spacing ``dF`` of the sequence field, mm (DESIGN: the nominal layer height).
    h_min, h_max : float
        Allowed local layer thickness, mm (§3.1.3: 0.1 and 0.9).
    nb_min, nb_max : int
        Allowed number of RBF centres N_B (§3.1.3: at most 10).
    eps : float
        Multiquadric shape parameter on diagonal-scaled coordinates (default 10; §2.3's 1 is the
        flat, ill-conditioned limit in these units, see the module notes).
    kernel : str, one of :data:`KERNELS` ("multiquadric", the paper's; "wendland")
    eps_range : (lo, hi) or None. Given: each centre has its own ``eps`` in this range (a GA
        gene, log scale); None: every centre has ``eps``.
    """

    layer_height: float = P.LAYER_HEIGHT  # dF, mm (DESIGN "Iso-values and thickness")
    h_min: float = P.H_MIN  # mm, §3.1.3
    h_max: float = P.H_MAX  # mm, §3.1.3
    nb_min: int = 1  # §3.1.3
    nb_max: int = 10  # §3.1.3
    eps: float = 10.0  # on coordinates / bbox diagonal (§2.3 says 1: see the module notes)
    kernel: str = "multiquadric"  # §2.3
    eps_range: tuple[float, float] | None = None

    def __post_init__(self):
        if self.kernel not in KERNELS:
            raise InputError(f"kernel: expected one of {', '.join(KERNELS)}, got {self.kernel!r}")
        if self.eps_range is not None:
            try:
                lo, hi = (float(v) for v in self.eps_range)
            except (TypeError, ValueError):
                raise InputError(f"eps_range: expected (lo, hi), got {self.eps_range!r}") from None
            if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
                raise InputError(f"eps_range: need 0 < lo < hi, got {self.eps_range!r}")
            object.__setattr__(self, "eps_range", (lo, hi))
        for name in ("layer_height", "h_min", "h_max", "eps"):
            P.check(name, getattr(self, name), gt=0)
        if not self.h_min < self.h_max:
            raise InputError(
                f"thickness bounds: need h_min < h_max, got [{self.h_min}, {self.h_max}] mm"
            )
        if not self.h_min <= self.layer_height <= self.h_max:
            raise InputError(
                f"layer_height: {self.layer_height} mm lies outside the thickness bounds "
                f"[{self.h_min}, {self.h_max}] mm"
            )
        for name in ("nb_min", "nb_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise InputError(f"{name}: expected an integer >= 1, got {v!r}")
        if self.nb_min > self.nb_max:
            raise InputError(
                f"N_B bounds: need nb_min <= nb_max, got {self.nb_min} > {self.nb_max}"
            )

    @property
    def r_min(self) -> float:
        """Smallest weight, ``dF / h_max`` (thickest allowed layer)."""
        return self.layer_height / self.h_max

    @property
    def r_max(self) -> float:
        """Largest weight, ``dF / h_min`` (thinnest allowed layer)."""
        return self.layer_height / self.h_min


@dataclass(frozen=True, kw_only=True, eq=False)
class RBFDesign:
    """One RBF weight-field design.

    Attributes
    ----------
    centres : (k,3) float64 centre positions, mm (tet centroids inside the part)
    values : (k,) float64 weight value at each centre (dimensionless, > 0)
    eps : float or (k,) float64, shape parameter on coordinates / bbox diagonal (one per centre
        when an array)
    kernel : str, one of :data:`KERNELS`
    scale : float, > 0, constant factor applied after clamping: the weight is
        ``scale * clamp(interpolant)``. The optimiser sets it so that the field keeps the
        geodesic field's height (its layer budget, see ``curvelab.optimize``); 1 otherwise.
    """

    centres: np.ndarray
    values: np.ndarray
    eps: float = 10.0
    kernel: str = field(default="multiquadric")
    scale: float = 1.0

    def __post_init__(self):
        C = np.array(self.centres, dtype=np.float64, copy=True)
        f = np.array(self.values, dtype=np.float64, copy=True).reshape(-1)
        if C.ndim != 2 or C.shape[1] != 3:
            raise InputError(f"centres: expected shape (k,3), got {C.shape}")
        if len(C) == 0:
            raise InputError("centres: a design needs at least one centre, got 0")
        if f.shape != (len(C),):
            raise InputError(f"values: expected {len(C)} values (one per centre), got {f.size}")
        if not np.all(np.isfinite(C)):
            raise InputError(f"centres: {int((~np.isfinite(C)).any(axis=1).sum())} are not finite")
        bad = ~(np.isfinite(f) & (f > 0))
        if bad.any():
            raise InputError(
                f"values: {int(bad.sum())} of {len(f)} are not finite and > 0 "
                f"(first: {int(np.argmax(bad))})"
            )
        eps = np.array(self.eps, dtype=np.float64, copy=True)
        if eps.ndim == 0:
            eps = float(eps)
        elif eps.shape != (len(C),):
            raise InputError(
                f"eps: expected one value or {len(C)} (one per centre), got {eps.size}"
            )
        if not np.all(np.isfinite(eps) & (np.asarray(eps) > 0)):
            raise InputError(f"eps: must be finite and > 0, got {self.eps!r}")
        if self.kernel not in KERNELS:
            raise InputError(f"kernel: expected one of {', '.join(KERNELS)}, got {self.kernel!r}")
        C.setflags(write=False)
        f.setflags(write=False)
        if isinstance(eps, np.ndarray):
            eps.setflags(write=False)
        object.__setattr__(self, "centres", C)
        object.__setattr__(self, "values", f)
        object.__setattr__(self, "eps", eps)
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise InputError(f"scale: must be finite and > 0, got {self.scale!r}")
        object.__setattr__(self, "scale", float(self.scale))

    @property
    def n_centres(self) -> int:
        return len(self.centres)

    def to_dict(self) -> dict:
        return {
            "kernel": self.kernel,
            "kernel_formula": KERNEL_FORMULAS[self.kernel],
            "eps": self.eps.tolist() if isinstance(self.eps, np.ndarray) else self.eps,
            "centres_mm": self.centres.tolist(),
            "values": self.values.tolist(),
            "scale": self.scale,
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_dict(cls, d: dict) -> RBFDesign:
        try:
            return cls(
                centres=np.asarray(d["centres_mm"], dtype=float),
                values=np.asarray(d["values"], dtype=float),
                eps=np.asarray(d.get("eps", 10.0), dtype=float),
                scale=float(d.get("scale", 1.0)),
                kernel=d.get("kernel", "multiquadric"),
            )
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(
                f"design: malformed RBF design ({type(exc).__name__}: {exc})"
            ) from None

    @classmethod
    def from_json(cls, text: str) -> RBFDesign:
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"design: not valid JSON ({exc.msg} at line {exc.lineno})") from None
        if not isinstance(d, dict):
            raise InputError(f"design: expected a JSON object, got {type(d).__name__}")
        return cls.from_dict(d)


def uniform_design(mesh: TetMesh, n_centres: int = 1, value: float = 1.0, eps: float = 10.0):
    """A design with all values equal (``value = 1``: the geodesic field), centres spread
    over the part (tet centroids picked at equal steps in tet order)."""
    m = mesh.n_tets
    idx = np.linspace(0, m - 1, n_centres).round().astype(np.int64)
    return RBFDesign(centres=mesh.centroids[idx], values=np.full(n_centres, float(value)), eps=eps)


def multiquadric(r: np.ndarray, eps) -> np.ndarray:
    """``sqrt(1 + (eps r)^2)`` (Eq. 2), ``r`` dimensionless (already divided by D)."""
    return np.sqrt(1.0 + (eps * r) ** 2)


def wendland(r: np.ndarray, eps) -> np.ndarray:
    """Wendland's C2 function ``(1 - eps r)_+^4 (4 eps r + 1)``: support radius ``1/eps``."""
    q = np.minimum(eps * r, 1.0)
    return (1.0 - q) ** 4 * (4.0 * q + 1.0)


KERNELS = ("multiquadric", "wendland")
KERNEL_FORMULAS = {
    "multiquadric": "Phi(r) = sqrt(1 + (eps * r / D)^2), D = bbox diagonal",
    "wendland": "Phi(r) = (1 - eps r / D)_+^4 (4 eps r / D + 1), D = bbox diagonal",
}


def kernel_values(r: np.ndarray, eps, kernel: str = "multiquadric") -> np.ndarray:
    """The kernel at distances ``r`` (dimensionless); ``eps`` scalar or one per column."""
    return (wendland if kernel == "wendland" else multiquadric)(r, eps)


def _merge_duplicates(Cs: np.ndarray, f: np.ndarray, *more, tol: float = 1e-9):
    """Merge centres closer than ``tol`` (scaled units), averaging their values (and each
    per-centre array of ``more``)."""
    if len(Cs) < 2:
        return (Cs, f, *more)
    key = np.round(Cs / tol).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    if len(first) == len(Cs):
        return (Cs, f, *more)
    inv = inv.ravel()
    n = np.bincount(inv)
    return (Cs[first], *(np.bincount(inv, a) / n for a in (f, *more)))


def rbf_coefficients(
    Cs: np.ndarray, f: np.ndarray, eps, kernel: str = "multiquadric"
) -> tuple[np.ndarray, float]:
    """Weights ``W (k,)`` and constant ``c`` of the interpolant ``sum W_k Phi(|x - C_k|) + c``.

    Parameters
    ----------
    Cs : (k,3) distinct centres, scaled coordinates (mm / D)
    f : (k,) values to interpolate
    eps : float or (k,), shape parameter (per centre: column j of the matrix at centre j's)
    kernel : str, one of :data:`KERNELS`

    The augmented system ``[[A, 1], [1^T, 0]]`` is solved directly; ``sum W = 0`` makes equal
    values give ``W = 0`` exactly (the solve is then exact up to round-off).
    """
    k = len(Cs)
    r = np.linalg.norm(Cs[:, None, :] - Cs[None, :, :], axis=2)
    A = np.zeros((k + 1, k + 1))
    A[:k, :k] = kernel_values(r, np.broadcast_to(eps, (k,))[None, :], kernel)
    A[:k, k] = 1.0
    A[k, :k] = 1.0
    rhs = np.concatenate([f, [0.0]])
    # Subtract the mean first so that equal values give W = 0 to round-off, c = mean exactly.
    mean = float(f.mean())
    rhs[:k] -= mean
    try:
        sol = np.linalg.solve(A, rhs)
    except np.linalg.LinAlgError:
        sol = np.linalg.lstsq(A, rhs, rcond=None)[0]
    return sol[:k], float(sol[k] + mean)


def rbf_evaluate(
    P: np.ndarray, Cs: np.ndarray, W: np.ndarray, c: float, eps, kernel: str = "multiquadric"
) -> np.ndarray:
    """Interpolant ``sum_k W_k Phi(|P - C_k|) + c`` at points ``P (p,3)`` (scaled coords);
    ``eps`` scalar or one per centre.

    One centre at a time, coordinate by coordinate, into two ``(p,)`` buffers: no BLAS call
    (``P @ C.T`` with an inner dimension of 3 ran OpenBLAS's threads for nothing: kitten,
    54,660 points x 8 centres, 32 ms CPU before, 2.7 ms now) and no ``(p, k)`` temporaries.
    """
    P = np.asarray(P, dtype=float)
    keep = W != 0.0
    if not keep.any():
        return np.full(len(P), float(c))
    e = np.broadcast_to(np.asarray(eps, dtype=float), (len(W),))[keep]
    Cs, W = np.asarray(Cs, dtype=float)[keep], W[keep]
    out = np.full(len(P), float(c))
    d2, t = np.empty(len(P)), np.empty(len(P))
    for k in range(len(W)):
        np.subtract(P[:, 0], Cs[k, 0], out=d2)
        d2 *= d2
        for j in (1, 2):
            np.subtract(P[:, j], Cs[k, j], out=t)
            t *= t
            d2 += t
        if kernel == "wendland":
            out += W[k] * kernel_values(np.sqrt(d2), e[k], kernel)
        else:
            d2 *= e[k] * e[k]
            d2 += 1.0
            np.sqrt(d2, out=d2)
            d2 *= W[k]
            out += d2
    return out


def check_centres_inside(mesh: TetMesh, centres: np.ndarray) -> np.ndarray:
    """Boolean ``(k,)``: which centres lie inside the part (generalised winding number > 1/2).

    Raises :class:`InputError` when none does (a design for another model, or a unit mismatch).
    """
    import igl

    C = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    F = mesh.boundary_faces
    w = igl.winding_number(mesh.V, F.astype(np.int64), C)
    inside = np.asarray(w).reshape(-1) > 0.5
    if not inside.any():
        lo, hi = mesh.V.min(0), mesh.V.max(0)
        raise InputError(
            f"design: none of its {len(C)} centres lies inside the part "
            f"(bbox {np.round(lo, 2).tolist()}..{np.round(hi, 2).tolist()} mm)",
            mesh.source or None,
        )
    return inside


def _scale(mesh: TetMesh) -> tuple[np.ndarray, float]:
    lo = mesh.V.min(axis=0)
    D = mesh.bbox_diagonal()
    if not D > 0:
        raise InputError("mesh: bounding-box diagonal is zero", mesh.source or None)
    return lo, D


def weight_field(
    mesh: TetMesh,
    design: RBFDesign,
    params: RBFParams | None = None,
    *,
    check_inside: bool = True,
    raw: bool = False,
) -> np.ndarray:
    """Per-tet RBF weight ``R (m,)`` at the tet centroids, clamped to ``[r_min, r_max]``.

    Parameters
    ----------
    mesh : TetMesh
    design : RBFDesign, ``N_B`` centres within ``[params.nb_min, params.nb_max]``
    params : RBFParams (defaults when None): thickness bounds give the clamp range
    check_inside : bool
        Check that every centre lies inside the part (winding number). The optimiser skips it:
        its centres are tet centroids by construction.
    raw : bool
        Return the unclamped interpolant (for tests and plots).

    Returns
    -------
    R : (m,) float64, dimensionless, ``design.scale * clamp(interpolant)`` (``raw``: the bare
        interpolant); uniform ``v * scale`` when all values equal ``v``.

    Raises
    ------
    InputError
        N_B out of range; a centre outside the part (none inside, or how many are outside).
    """
    params = params or RBFParams()
    k = design.n_centres
    if not params.nb_min <= k <= params.nb_max:
        raise InputError(
            f"N_B: the design has {k} centres, allowed {params.nb_min}..{params.nb_max}"
        )
    if check_inside:
        inside = check_centres_inside(mesh, design.centres)
        if not inside.all():
            bad = np.flatnonzero(~inside)
            raise InputError(
                f"design: {len(bad)} of {k} centres lie outside the part (first: centre "
                f"{int(bad[0])} at {np.round(design.centres[bad[0]], 3).tolist()} mm)",
                mesh.source or None,
            )
    lo, D = _scale(mesh)
    Cs = (design.centres - lo) / D
    eps = design.eps
    if isinstance(eps, np.ndarray):
        Cs, f, eps = _merge_duplicates(Cs, design.values, eps)
    else:
        Cs, f = _merge_duplicates(Cs, design.values)
    W, c = rbf_coefficients(Cs, f, eps, design.kernel)
    P = (mesh.centroids - lo) / D
    R = rbf_evaluate(P, Cs, W, c, eps, design.kernel)
    if raw:
        return R
    R = np.clip(R, params.r_min, params.r_max)
    return R * design.scale if design.scale != 1.0 else R
