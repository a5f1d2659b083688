"""Volumetric error H_V between adjacent layers by the oblique-prism model (Eq. 9–10)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from curvelab.errors import InputError
from curvelab.layers import Layer
from curvelab.meshops import boundary_edges

__all__ = ["resample_loop", "volumetric_error", "volumetric_error_detail", "VolumeErrorDetail"]


def resample_loop(P: np.ndarray, spacing: float) -> np.ndarray:
    """Points at equal arc length along the closed polyline ``P (l,3)``.

    The count is ``ceil(length / spacing)`` (at least 3), so the step is at most ``spacing``.
    Sampling starts at the lexicographically smallest vertex (x, then y, then z), so the result
    depends on the geometry, not on vertex numbering. Returns ``(s,3)``; a loop of zero length
    gives its single point.
    """
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    if len(P) == 0:
        return P
    s0 = np.lexsort((P[:, 2], P[:, 1], P[:, 0]))[0]
    P = np.roll(P, -s0, axis=0)
    Q = np.roll(P, -1, axis=0)
    seg = np.linalg.norm(Q - P, axis=1)
    L = seg.sum()
    if not L > 0:
        return P[:1]
    ns = max(3, int(math.ceil(L / spacing - 1e-9)))
    t = np.arange(ns) * (L / ns)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    k = np.clip(np.searchsorted(cum, t, side="right") - 1, 0, len(P) - 1)
    frac = np.divide(t - cum[k], seg[k], out=np.zeros(ns), where=seg[k] > 0)
    return P[k] + frac[:, None] * (Q[k] - P[k])


def _tri_area(a, b, c):
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def _loops_samples(layer: Layer, spacing: float):
    loops = [resample_loop(layer.V[lp], spacing) for lp in layer.boundary_loops if len(lp) >= 2]
    return [s for s in loops if len(s) >= 3]


@dataclass(frozen=True, eq=False)
class VolumeErrorDetail:
    """The cross-sections of the prism model between two layers (see :func:`volumetric_error`).

    ``samples`` are on the boundary with fewer samples; ``partner`` the closest point of the
    other boundary; ``foot`` the third corner; ``area`` mm^2 (0 where unmatched); ``loop`` the
    loop each sample belongs to; ``volume`` the total, mm^3.
    """

    volume: float
    samples: np.ndarray  # (s,3) points on the shorter boundary
    partner: np.ndarray  # (s,3) nearest sample on the other boundary
    foot: np.ndarray  # (s,3) third corner of each cross-section
    area: np.ndarray  # (s,) cross-section areas, mm^2 (0 where unmatched)
    matched: np.ndarray  # (s,) bool
    loop: np.ndarray  # (s,) loop id of each sample


def volumetric_error_detail(
    layer_a: Layer,
    layer_b: Layer,
    spacing: float = 0.5,
    *,
    max_gap: float = 10.0,
    jump: float = 4.0,
) -> VolumeErrorDetail:
    """The prism model of :func:`volumetric_error` with its cross-sections (for tests and plots).

    ``jump``: a prism edge between consecutive partners (or feet) longer than ``jump`` times the
    sample step means the correspondence jumped to another part of the other boundary; that
    edge then counts as long as the step itself.
    """
    import igl

    if not (np.isfinite(spacing) and spacing > 0):
        raise InputError(f"spacing: must be a finite arc length > 0 mm, got {spacing}")
    empty = VolumeErrorDetail(
        0.0, *(np.zeros((0, 3)),) * 3, np.zeros(0), np.zeros(0, bool), np.zeros(0, int)
    )
    sa, sb = _loops_samples(layer_a, spacing), _loops_samples(layer_b, spacing)
    if not sa or not sb or len(layer_a.F) == 0 or len(layer_b.F) == 0:
        return empty
    na, nb = sum(len(s) for s in sa), sum(len(s) for s in sb)
    # Iterate over the boundary with fewer samples (the paper's m < n).
    if nb < na:
        S, sS, L = layer_b, sb, layer_a
    else:
        S, sS, L = layer_a, sa, layer_b
    P = np.concatenate(sS)
    loop = np.concatenate([np.full(len(s), k) for k, s in enumerate(sS)])
    # Partner: the closest point of the other boundary polyline (the limit of the paper's nearest
    # boundary vertex as the sampling gets dense; a nearest *sample* would add up to half a
    # sample step of tangential offset to every cross-section).
    BL = boundary_edges(L.F)
    d2, _, Q = igl.point_mesh_squared_distance(P, np.asarray(L.V, float), BL)
    matched = np.sqrt(d2) <= max_gap
    # Third corner: the foot of the inner boundary point on the other layer. Which of the two
    # boundary points is inner is decided per sample by the larger triangle: projecting the
    # outer point onto the other layer lands on that layer's boundary (next to its partner) and
    # gives a sliver.
    _, _, f1 = igl.point_mesh_squared_distance(P, np.asarray(L.V, float), np.asarray(L.F, np.int64))
    _, _, f2 = igl.point_mesh_squared_distance(Q, np.asarray(S.V, float), np.asarray(S.F, np.int64))
    A1, A2 = _tri_area(P, Q, f1), _tri_area(P, Q, f2)
    use1 = A1 >= A2
    foot = np.where(use1[:, None], f1, f2)
    area = np.where(matched, np.maximum(A1, A2), 0.0)
    vol = 0.0
    start = 0
    for s in sS:
        k = np.arange(start, start + len(s))
        nxt = np.roll(k, -1)
        both = matched[k] & matched[nxt]
        l1 = np.linalg.norm(P[nxt] - P[k], axis=1)
        l2 = np.linalg.norm(Q[nxt] - Q[k], axis=1)
        l3 = np.linalg.norm(foot[nxt] - foot[k], axis=1)
        # Where the nearest-vertex correspondence jumps (to another part of the other boundary),
        # that edge is not a prism edge: use the sample step instead.
        cap = jump * np.maximum(l1, spacing)
        l2 = np.where(l2 > cap, l1, l2)
        l3 = np.where(l3 > cap, l1, l3)
        H = (l1 + l2 + l3) / 3.0
        A = 0.5 * (area[k] + area[nxt])
        vol += float(np.sum(np.where(both, A * H, 0.0)))
        start += len(s)
    return VolumeErrorDetail(vol, P, Q, foot, area, matched, loop)


def volumetric_error(
    layer_a: Layer, layer_b: Layer, spacing: float = 0.5, *, max_gap: float = 10.0
) -> float:
    """Volumetric error H_V between two adjacent layers by the oblique-prism model, mm^3.

    Both layers' boundary loops are resampled every ``spacing`` mm (so the result does not
    depend on mesh density). For each sample ``p`` of the boundary with fewer samples, its
    partner ``q`` is the nearest sample of the other boundary (Euclidean); the cross-section is
    the triangle ``(p, q, f)`` with ``f`` the foot of the inner of the two points on the other
    layer (its height ``|f - q|`` or ``|f - p|`` is the local layer thickness). Consecutive
    cross-sections of a loop bound an oblique prism of volume ``A * (l1 + l2 + l3) / 3``
    (Eq. 9; A the mean of the two areas, l the lengths of its three edges); H_V is their sum
    (Eq. 10).

    Parameters
    ----------
    layer_a, layer_b : Layer
    spacing : float
        Arc length between boundary samples, mm.
    max_gap : float
        Samples whose partner is farther than this (mm) are unmatched and form no prism.

    Returns
    -------
    float, mm^3; 0 when either layer has no boundary.

    Notes
    -----
    For nested planar layers of a solid of revolution the sum is the revolved volume of the
    triangles (Pappus), i.e. the exact volume between the staircase of cylinders at the smaller
    radius and the frusta through consecutive boundary circles; the chord-vs-arc difference to a
    curved profile (sphere) is not counted, so it underestimates there by O(h / R).
    """
    return volumetric_error_detail(layer_a, layer_b, spacing, max_gap=max_gap).volume
