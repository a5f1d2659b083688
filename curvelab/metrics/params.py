"""Parameters of the manufacturability metrics (paper §2.5, §3.1.3; DESIGN.md defaults)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from curvelab import params as P
from curvelab.errors import InputError
from curvelab.remesh import FEATURE_DEG, ITERATIONS

__all__ = ["MetricParams"]


@dataclass(frozen=True, kw_only=True)
class MetricParams:
    """Parameters of the manufacturability metrics (defaults: DESIGN.md and the paper).

    Attributes
    ----------
    remesh : bool
        Remesh layers isotropically before curvature (DESIGN "Remeshing"). False measures the
        layers as sliced (about 4.5x less CPU) and counts H_K as the number of vertices an
        isotropic mesh at ``target_edge`` would have in the high-risk area
        (area / (sqrt(3)/2 e^2)), so that it still does not depend on mesh density. It is
        not the same yardstick: the fit at the sliced vertices (the kinks of the marching-tets
        surface, ~1.5 mm apart) sees more curvature; on the kitten's (refined) geodesic layers
        at 0.5 mm V_U is 5,636 against 1,905 remeshed, S_E 110 against 52, thickness
        violations 202 against 102 (VE 1350.7 against 1349.7 mm^3; CPU 2.0 against 9.2 s).
    target_edge : float
        Remeshing target edge length, mm (DESIGN: the nozzle diameter, 1 mm).
    remesh_iterations : int
        Remesher rounds (2: edge lengths within [0.6, 1.45] x target for 90 % of edges on the
        kitten's layers; more rounds cost time and change H_K by a few per cent).
    remesh_feature_deg : float
        Interior edges with a larger dihedral angle are kept as creases, degrees.
    curvature_length : float
        ``L_ref`` in mm: C_V = L_ref * (RMS principal curvature in 1/mm); see the module notes.
    curvature_radius : float or None
        Radius of the neighbourhood of the curvature fit, mm (vertices within it on the same
        sheet). 3 mm averages out the facets of marching tetrahedra on ~1.5 mm tets and the
        jitter of remeshing at 1 mm, and keeps concave features a few mm wide. None: use the
        ``curvature_ring``-ring instead.
    curvature_ring : int
        k-ring of the curvature fit when ``curvature_radius`` is None.
    curvature_method : str
        ``"quadric"`` (own least-squares height-function fit, vectorised) or ``"igl"``
        (``igl.principal_curvature``; vertices it rejects fall back to the quadric fit).
    planar_tol : float
        RMS curvature (1/mm) below which a point counts as planar (S_V = 0).
    sv_max, cv_min : float
        High-risk vertex: ``S_V < sv_max and C_V > cv_min`` (Eq. 8: 0.2 and 4).
    boundary_spacing : float
        Arc length between samples of the boundary loops in the prism model, mm (§2.5.2).
    max_gap : float
        Boundary samples whose nearest counterpart on the adjacent layer is farther than this
        (mm) form no prism (a layer island that ends, rather than a staircase step).
    overhang_deg : float
        Overhang where the angle between printing direction and outward normal exceeds this,
        degrees (§2.5.3: 135).
    base_tol : float
        Surface vertices within this height of the platform (mm) stand on it and are never
        overhangs (DESIGN "Base vertices": 0.5 mm). Used when the field carries no base.
    h_min, h_max : float
        Admissible local thickness, mm (§3.1.3: 0.1 and 0.9).
    max_high_risk : int
        K1: a layer with more high-risk vertices is erroneous (§3.1.3: 6).
    max_volume_error : float
        K2: a layer with a larger volumetric error is erroneous, mm^3 (§3.1.3: 200).
    """

    remesh: bool = True
    target_edge: float = 1.0  # mm, DESIGN "Remeshing" (nozzle diameter)
    remesh_iterations: int = ITERATIONS  # curvelab.remesh
    remesh_feature_deg: float = FEATURE_DEG  # deg, curvelab.remesh
    curvature_length: float = 46.0  # mm, L_ref of C_V (see module notes)
    curvature_radius: float | None = 3.0  # mm
    curvature_ring: int = 2
    curvature_method: str = "quadric"
    planar_tol: float = 1e-6  # 1/mm
    sv_max: float = 0.2  # Eq. 8
    cv_min: float = 4.0  # Eq. 8
    boundary_spacing: float = 0.5  # mm, §2.5.2
    max_gap: float = 10.0  # mm
    overhang_deg: float = P.OVERHANG_DEG  # deg, §2.5.3
    base_tol: float = P.BASE_TOL  # mm, DESIGN "Base vertices"
    h_min: float = P.H_MIN  # mm, §3.1.3
    h_max: float = P.H_MAX  # mm, §3.1.3
    max_high_risk: int = 6  # K1, §3.1.3
    max_volume_error: float = 200.0  # K2, mm^3, §3.1.3

    def __post_init__(self):
        for name in ("target_edge", "curvature_length", "boundary_spacing", "max_gap", "h_max"):
            P.check(name, getattr(self, name), gt=0)
        if self.curvature_radius is not None:
            P.check("curvature_radius", self.curvature_radius, gt=0, unit="mm")
        P.check("remesh_feature_deg", self.remesh_feature_deg, ge=0, le=180, unit="deg")
        for name in ("remesh_iterations", "curvature_ring"):
            P.check(name, getattr(self, name), ge=1, le=10, integer=True)
        if self.curvature_method not in ("quadric", "igl"):
            raise InputError(
                f"curvature_method: expected 'quadric' or 'igl', got {self.curvature_method!r}"
            )
        P.check("planar_tol", self.planar_tol, ge=0)
        P.check("sv_max", self.sv_max, ge=-1, le=1)
        P.check("cv_min", self.cv_min, ge=0)
        P.check("overhang_deg", self.overhang_deg, ge=90, le=180, unit="deg")
        P.check("base_tol", self.base_tol, ge=0, unit="mm")
        if not (math.isfinite(self.h_min) and 0 <= self.h_min < self.h_max):
            raise InputError(
                f"h_min: must satisfy 0 <= h_min < h_max = {self.h_max}, got {self.h_min!r}"
            )
        if not (isinstance(self.max_high_risk, int) and self.max_high_risk >= 0):
            raise InputError(f"max_high_risk: must be an integer >= 0, got {self.max_high_risk!r}")
        if not (math.isfinite(self.max_volume_error) and self.max_volume_error >= 0):
            raise InputError(
                f"max_volume_error: must be finite and >= 0 mm^3, got {self.max_volume_error!r}"
            )
