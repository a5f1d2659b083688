"""Manufacturability metrics (curvelab.metrics): analytic layers first, then real models.

Analytic layers are built here: Delaunay triangulations of a disk (jittered), lifted onto a
sphere cap, a cylinder, a bowl, Scherk's minimal surface (a saddle with H = 0 everywhere), or
flat disks for the staircase volumes of a cone, a sphere and an oblique cylinder.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import Delaunay

from curvelab.errors import InputError
from curvelab.layers import Layer
from curvelab.meshops import boundary_loops, tet_gradient, vertex_normals
from curvelab.metrics import (
    MetricParams,
    curvedness,
    evaluate_layers,
    high_risk,
    overhang,
    principal_curvatures,
    resample_loop,
    row_fields,
    shape_index,
    thickness_stats,
    vertex_directions,
    volumetric_error,
    volumetric_error_detail,
)
from curvelab.tetmesh import TetMesh, tet_volumes

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


# ------------------------------------------------------------------------------------------
# Analytic layers


def disk_points(a: float, e: float, rng=None, center=(0.0, 0.0)) -> np.ndarray:
    """Points of a disk of radius a on concentric rings about e apart (boundary on the circle)."""
    pts = [np.zeros((1, 2))]
    nr = max(1, int(round(a / e)))
    for i in range(1, nr + 1):
        r = a * i / nr
        k = max(6, int(round(2 * np.pi * r / e)))
        t = np.arange(k) * 2 * np.pi / k + 0.5 * i
        pts.append(np.c_[r * np.cos(t), r * np.sin(t)])
    P = np.concatenate(pts)
    if rng is not None:
        inner = np.linalg.norm(P, axis=1) < a - 1e-9
        P[inner] += rng.normal(scale=0.15 * e, size=(int(inner.sum()), 2))
    return P + np.asarray(center)


def make_layer(V, F, *, index=0, value=0.0, thickness=0.5) -> Layer:
    V = np.asarray(V, dtype=float)
    F = np.asarray(F, dtype=np.int64)
    th = np.broadcast_to(np.asarray(thickness, dtype=float), (len(V),)).copy()
    return Layer(
        index=index,
        value=value,
        V=V,
        F=F,
        normals=vertex_normals(V, F),
        face_tet=np.arange(len(F), dtype=np.int64),
        boundary_loops=boundary_loops(F),
        thickness=th,
    )


def graph_layer(f, a, e, *, rng=None, center=(0.0, 0.0), **kw) -> Layer:
    """Layer z = f(x, y) over a disk, faces oriented so normals point up (+z)."""
    P = disk_points(a, e, rng, center)
    F = Delaunay(P).simplices.astype(np.int64)
    d1, d2 = P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]]
    neg = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] < 0
    F[neg] = F[neg][:, [0, 2, 1]]
    return make_layer(np.c_[P, f(P[:, 0], P[:, 1])], F, **kw)


R0 = 20.0  # mm, radius of the analytic surfaces


def cap(e=1.0, rng=None, a=12.0):
    return graph_layer(lambda x, y: np.sqrt(R0**2 - x * x - y * y), a, e, rng=rng)


def cylinder(e=1.0, rng=None, a=12.0):
    return graph_layer(lambda x, y: np.sqrt(R0**2 - x * x), a, e, rng=rng)


def bowl(e=1.0, rng=None, a=12.0):
    return graph_layer(lambda x, y: R0 - np.sqrt(R0**2 - x * x - y * y), a, e, rng=rng)


def scherk(e=1.0, rng=None, a=12.0):
    return graph_layer(lambda x, y: R0 * np.log(np.cos(y / R0) / np.cos(x / R0)), a, e, rng=rng)


def interior(layer, margin):
    return (
        np.linalg.norm(layer.V[:, :2], axis=1)
        < np.linalg.norm(layer.V[:, :2], axis=1).max() - margin
    )


def S_C(layer, **kw):
    k1, k2, ok = principal_curvatures(layer.V, layer.F, layer.normals, **kw)
    assert ok.all()
    return shape_index(k1, k2), curvedness(k1, k2, length=R0)


# ------------------------------------------------------------------------------------------
# Shape index and curvedness


def test_shape_index_conventions():
    k1 = np.array([1.0, 0.0, -1.0, -1.0, -1.0, 0.0, 0.0, 0.3])
    k2 = np.array([1.0, 1.0, 1.0, 0.0, -1.0, 0.0, -1.0, 0.1])  # last two given in either order
    S = shape_index(k1, k2)
    np.testing.assert_allclose(S, [1.0, 0.5, 0.0, -0.5, -1.0, 0.0, -0.5, 2 / np.pi * np.arctan(2)])
    np.testing.assert_allclose(curvedness([3.0], [4.0], length=2.0), [2 * np.sqrt(12.5)])
    assert shape_index([1e-9], [1e-9])[0] == 0.0  # planar convention
    assert shape_index([2e-6], [2e-6])[0] == 1.0  # umbilic above planar_tol
    m = high_risk(np.array([-1.0, 0.1, 0.3, -1.0]), np.array([5.0, 4.5, 9.0, 3.9]))
    np.testing.assert_array_equal(m, [True, True, False, False])


@pytest.mark.parametrize(
    "build, S_true, C_true",
    [
        (cap, 1.0, 1.0),
        (cylinder, 0.5, np.sqrt(0.5)),
        (bowl, -1.0, 1.0),
    ],
)
def test_quadrics_raw_mesh(build, S_true, C_true):
    # Jittered Delaunay meshes, curvature in units of 1/R0 (length = R0): quadric fit on the
    # 2-ring. Interior vertices (2 mm from the boundary): within 0.6 % at e = 1 mm.
    lay = build(1.0, np.random.default_rng(0))
    S, C = S_C(lay)
    m = interior(lay, 2.0)
    assert np.abs(S[m] - S_true).max() < 0.01
    assert np.abs(C[m] - C_true).max() < 0.006 * 3
    assert abs(np.median(C[m]) - C_true) < 0.006


def test_saddle_scherk():
    # Scherk's surface is minimal (k1 = -k2 everywhere): S_V = 0.
    lay = scherk(1.0, np.random.default_rng(0))
    S, C = S_C(lay)
    m = interior(lay, 2.0)
    assert np.abs(S[m]).max() < 0.01
    # curvature at the centre is +-1/R0
    c = np.argmin(np.linalg.norm(lay.V[:, :2], axis=1))
    assert abs(C[c] - 1.0) < 0.01


def test_sphere_curvature_converges_with_edge_length():
    # C_V = 1 (R0 * 1/R0) on the cap; the error of the median over interior vertices falls
    # like e^2: about 1.2 %, 0.3 %, 0.07 % at e = 2, 1, 0.5 mm.
    errs = []
    for e in (2.0, 1.0, 0.5):
        lay = cap(e, np.random.default_rng(1))
        S, C = S_C(lay)
        m = interior(lay, 2 * e)
        errs.append(abs(np.median(C[m]) - 1.0))
        assert np.median(S[m]) > 0.995
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.002
    assert errs[0] / errs[2] > 8  # second order


def test_igl_and_quadric_agree():
    lay = cap(1.0, np.random.default_rng(2))
    a = principal_curvatures(lay.V, lay.F, lay.normals, ring=2, method="quadric")
    b = principal_curvatures(lay.V, lay.F, lay.normals, ring=2, method="igl")
    np.testing.assert_allclose(a[0], b[0], atol=1e-8)
    np.testing.assert_allclose(a[1], b[1], atol=1e-8)


def test_sign_follows_printing_direction():
    # The same dome printed from below (normals flipped) is a bowl.
    lay = cap(1.0)
    k1, k2, _ = principal_curvatures(lay.V, lay.F, lay.normals)
    j1, j2, _ = principal_curvatures(lay.V, lay.F[:, [0, 2, 1]], -lay.normals)
    np.testing.assert_allclose(shape_index(j1, j2), -shape_index(k1, k2), atol=1e-12)


def test_radius_fit_on_remeshed_layers():
    # The default pipeline (remesh at 1 mm, fit within 3 mm): S_V = 1 and C_V = 1 (in 1/R0)
    # within 3 % at the median on the cap; the bowl is concave and all high risk once its
    # curvature passes the threshold (R0 = 20 mm, L_ref = 100 mm: C_V = 5 > 4).
    from curvelab.remesh import remesh_layer

    lay = remesh_layer(cap(1.0, np.random.default_rng(3)), 1.0, iterations=2)
    S, C = S_C(lay, radius=3.0)
    m = interior(lay, 3.0)
    assert np.median(S[m]) > 0.97
    assert abs(np.median(C[m]) - 1.0) < 0.03
    b = remesh_layer(bowl(1.0, np.random.default_rng(3)), 1.0, iterations=2)
    k1, k2, _ = principal_curvatures(b.V, b.F, b.normals, radius=3.0)
    risk = high_risk(shape_index(k1, k2), curvedness(k1, k2, length=100.0))
    assert risk[interior(b, 3.0)].mean() > 0.95
    risk_cap = high_risk(*S_C(lay, radius=3.0))  # convex: never high risk
    assert not risk_cap.any()


def test_tiny_meshes_have_no_nan():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.2]], float)
    cases = [
        (np.zeros((0, 3), int), False),
        (np.array([[0, 1, 2]]), False),  # 2 neighbours: no fit
        (np.array([[0, 1, 2], [1, 3, 2]]), True),  # 3 neighbours: the 3-term quadric fits
    ]
    for F, fits in cases:
        for method in ("quadric", "igl"):
            k1, k2, ok = principal_curvatures(V, F, method=method)
            assert np.isfinite(k1).all() and np.isfinite(k2).all()
            used = np.isin(np.arange(4), F)
            assert (ok[used] == fits).all() and not ok[~used].any()
    with pytest.raises(InputError, match="method"):
        principal_curvatures(V, np.array([[0, 1, 2]]), method="bad")
    with pytest.raises(InputError, match="radius"):
        principal_curvatures(V, np.array([[0, 1, 2]]), radius=0.0)


# ------------------------------------------------------------------------------------------
# Volumetric error


def disk(z, r, e=1.0, center=(0.0, 0.0), index=0):
    return graph_layer(lambda x, y: np.full_like(x, z), r, e, center=center, index=index, value=z)


def staircase_prisms(r, h):
    """Exact revolved volume of the triangles between consecutive circles (frustum - cylinder)."""
    r = np.asarray(r)
    a, b = r[:-1], r[1:]
    hi, lo = np.maximum(a, b), np.minimum(a, b)
    return float(np.sum(np.pi * h / 3.0 * (hi - lo) * (hi + 2 * lo)))


def total_ve(layers, spacing=0.5):
    return sum(
        volumetric_error(a, b, spacing) for a, b in zip(layers[:-1], layers[1:], strict=True)
    )


def test_resample_loop():
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    P = np.c_[10 * np.cos(t), 10 * np.sin(t), np.zeros_like(t)]
    S = resample_loop(P, 0.5)
    steps = np.linalg.norm(np.roll(S, -1, 0) - S, axis=1)
    assert len(S) == math.ceil(np.linalg.norm(np.roll(P, -1, 0) - P, axis=1).sum() / 0.5)
    assert steps.max() <= 0.5 + 1e-9 and steps.std() < 1e-3
    # the start is geometric, so renumbering the loop does not move the samples
    np.testing.assert_allclose(resample_loop(np.roll(P, 37, 0), 0.5), S, atol=1e-12)
    assert len(resample_loop(np.zeros((4, 3)), 0.5)) == 1


def test_ve_cone_matches_staircase():
    # Planar layers of a cone r(z) = 20 (1 - z / 20) every 0.5 mm (down to r = 3 mm): the prism
    # model is the revolved triangle between consecutive boundary circles; within 0.5 % of the
    # closed form (measured -0.2 %: boundary polygons are inscribed in the circles).
    h = 0.5
    z = np.arange(0, 17.0, h)
    r = 20 * (1 - z / 20)
    layers = [disk(zk, rk, 1.0, index=k) for k, (zk, rk) in enumerate(zip(z, r, strict=True))]
    ve = total_ve(layers)
    exact = staircase_prisms(r, h)
    assert abs(ve - exact) / exact < 0.005


def test_ve_sphere_matches_staircase():
    # A sphere R = 15 sliced every 0.5 mm (layers with r >= 3 mm). The prism model is within
    # 0.5 % of the frustum-minus-cylinder sum (measured -0.3 %), and under the true staircase
    # volume (the sphere's slab minus the inner cylinder) by the circular segments it ignores:
    # within 5 % here (measured 2.7 %), always below.
    R, h = 15.0, 0.5
    z = np.arange(-R + h, R, h)
    r = np.sqrt(R * R - z * z)
    keep = r >= 3.0
    z, r = z[keep], r[keep]
    layers = [disk(zk, rk, 1.0, index=k) for k, (zk, rk) in enumerate(zip(z, r, strict=True))]
    ve = total_ve(layers)
    prisms = staircase_prisms(r, h)
    assert abs(ve - prisms) / prisms < 0.005

    def cap_vol(zz):  # volume of the ball below height zz
        return np.pi * (zz + R) ** 2 * (3 * R - (zz + R)) / 3.0

    slab = cap_vol(z[1:]) - cap_vol(z[:-1])
    true = float(np.sum(slab - np.pi * h * np.minimum(r[:-1], r[1:]) ** 2))
    assert 0.95 * true < ve < true


def test_ve_oblique_cylinder_both_sides():
    # Disks of radius 10 shifted by 0.3 mm per 0.5 mm layer: on one side the upper layer
    # overhangs, on the other it steps in; both give triangles of area h |delta cos(theta)| / 2,
    # 2 h delta r per pair in total (within 1 %; measured -0.4 %).
    h, d, r = 0.5, 0.3, 10.0
    layers = [disk(k * h, r, 1.0, center=(k * d, 0.0), index=k) for k in range(5)]
    ve = total_ve(layers)
    exact = 4 * 2 * h * d * r
    assert abs(ve - exact) / exact < 0.01
    det = volumetric_error_detail(layers[0], layers[1], 0.5)
    left = det.samples[:, 0] < -5
    right = det.samples[:, 0] > 5
    assert det.area[left].mean() > 0.5 * h * d * 0.8 and det.area[right].mean() > 0.5 * h * d * 0.8


def test_ve_density_independent_and_zero_for_prisms():
    h = 0.5
    z = np.arange(0, 10.0, h)
    r = 20 * (1 - z / 20)
    coarse = total_ve([disk(zk, rk, 1.0) for zk, rk in zip(z, r, strict=True)])
    fine = total_ve([disk(zk, rk, 0.5) for zk, rk in zip(z, r, strict=True)])
    assert abs(coarse - fine) / fine < 0.002  # boundary edges 1 vs 0.5 mm: measured 0.02 %
    # a straight cylinder stacked: no staircase at all
    assert total_ve([disk(k * h, 10.0, 1.0) for k in range(4)]) < 1e-9
    # no boundary on one side: no error
    closed = disk(0, 5.0)
    empty = make_layer(np.zeros((0, 3)), np.zeros((0, 3), int))
    assert volumetric_error(closed, empty) == 0.0
    with pytest.raises(InputError, match="spacing"):
        volumetric_error(closed, closed, 0.0)


def test_ve_of_a_stack_is_the_pairwise_ve():
    # volumetric_errors builds each layer's samples and trees once; the numbers must be those
    # of the pair-by-pair function, exactly, including a closed and an empty layer in the stack
    from curvelab.metrics import volumetric_errors

    h = 0.5
    layers = [disk(k * h, 10.0 - 0.4 * k, 1.0, center=(0.2 * k, 0.0)) for k in range(6)]
    closed = make_layer(np.zeros((0, 3)), np.zeros((0, 3), int))
    layers[3] = closed
    got = volumetric_errors(layers, 0.5, max_gap=10.0)
    want = [volumetric_error(a, b, 0.5) for a, b in zip(layers[:-1], layers[1:], strict=True)]
    assert got == want and len(got) == 5
    assert got[0] > 0 and got[2] == 0.0 and got[3] == 0.0
    assert volumetric_errors([], 0.5) == [] and volumetric_errors(layers[:1], 0.5) == []
    with pytest.raises(InputError, match="spacing"):
        volumetric_errors(layers, -1.0)


def test_ve_unmatched_island_is_ignored():
    # An island with no counterpart within max_gap (a feature that ends) forms no prism.
    a = disk(0.0, 10.0)
    b = disk(0.5, 9.5)
    far = disk(0.0, 2.0, center=(60.0, 0.0))
    both = make_layer(
        np.concatenate([a.V, far.V]), np.concatenate([a.F, far.F + len(a.V)]), thickness=0.5
    )
    v1 = volumetric_error(a, b, 0.5)
    v2 = volumetric_error(both, b, 0.5)
    assert abs(v1 - v2) < 1e-9


# ------------------------------------------------------------------------------------------
# Overhang


def voxel_mesh(cells, h=1.0, up=(0.0, 0.0, 1.0)) -> TetMesh:
    """Tet mesh of unit voxels (Kuhn subdivision, 6 tets per cube), positively oriented."""
    cells = np.asarray(cells, dtype=np.int64)
    corner = np.array([[i, j, k] for k in (0, 1) for j in (0, 1) for i in (0, 1)])
    kuhn = [[0, 1, 3, 7], [0, 3, 2, 7], [0, 2, 6, 7], [0, 6, 4, 7], [0, 4, 5, 7], [0, 5, 1, 7]]
    pts = (cells[:, None, :] + corner[None]).reshape(-1, 3)
    uniq, inv = np.unique(pts, axis=0, return_inverse=True)
    ids = inv.reshape(len(cells), 8)
    T = np.stack([ids[:, k] for k in kuhn], axis=1).reshape(-1, 4)
    V = uniq.astype(float) * h
    neg = tet_volumes(V, T) < 0
    T[neg] = T[neg][:, [0, 2, 1, 3]]
    return TetMesh(V=V, T=T.astype(np.int64), up=np.asarray(up, float), source="voxels")


def mushroom() -> TetMesh:
    stem = [(i, j, k) for i in range(4) for j in range(4) for k in range(4)]
    capc = [(i, j, k) for i in range(-4, 8) for j in range(4) for k in range(4, 6)]
    return voxel_mesh(stem + capc)


def test_overhang_known_face():
    mesh = mushroom()
    ov = overhang(mesh, np.tile([0.0, 0.0, 1.0], (mesh.n_tets, 1)))
    P = mesh.V[ov.vertices]
    under = np.isclose(P[:, 2], 4.0) & ((P[:, 0] < 0) | (P[:, 0] > 4))
    inner = under & (P[:, 1] > 0) & (P[:, 1] < 4) & (P[:, 0] != -4) & (P[:, 0] != 8)
    rim = under & ~inner | (np.isclose(P[:, 2], 4.0) & np.isin(P[:, 0], [0.0, 4.0]))
    assert inner.sum() == 18
    assert ov.mask[inner].all()  # the 18 vertices inside the two underside strips
    assert not ov.mask[~(inner | rim)].any()  # top, sides, stem: never
    assert 18 <= ov.count <= 18 + rim.sum()
    assert 18.0 - 1e-9 <= ov.area <= 32.0 + 1e-9  # 1 mm^2 per inner vertex; strips are 32 mm^2
    # the stem's foot faces down too, but stands on the platform
    foot = np.isclose(P[:, 2], 0.0)
    assert ov.supported[foot].all() and not ov.mask[foot].any()
    # upside down, the cap's top overhangs instead
    flip = overhang(mesh, np.tile([0.0, 0.0, -1.0], (mesh.n_vertices, 1)), base=np.zeros(0, int))
    top = np.isclose(P[:, 2], 6.0) & (P[:, 0] > -4) & (P[:, 0] < 8) & (P[:, 1] > 0) & (P[:, 1] < 4)
    assert flip.mask[top].all()


def test_overhang_sphere_area():
    # Ball R = 10, printed along +z: overhang below 45 deg from the bottom pole, minus the base
    # cap within 0.5 mm of the platform: 2 pi R^2 (1 - cos 45) - 2 pi R 0.5 = 152.6 mm^2
    # (within 2 %, measured 0.3 %: vertex areas straddle the 135 deg circle).
    import igl

    from curvelab.mesher import tetrahedralize

    V, F = igl.icosphere(4) if hasattr(igl, "icosphere") else _icosphere(4)
    V = 10.0 * V / np.linalg.norm(V, axis=1, keepdims=True)
    Vt, T = tetrahedralize(V, F, quality=False)
    mesh = TetMesh(V=Vt, T=T, source="ball")
    ov = overhang(mesh, np.tile([0.0, 0.0, 1.0], (mesh.n_tets, 1)))
    exact = 2 * np.pi * 100 * (1 - np.cos(np.pi / 4)) - 2 * np.pi * 10 * 0.5
    assert abs(ov.area - exact) / exact < 0.02
    ang = ov.angle_deg
    pol = np.degrees(np.arccos(np.clip(mesh.V[ov.vertices, 2] / 10.0, -1, 1)))  # from +z
    np.testing.assert_allclose(ang, pol, atol=3.0)  # outward normal ~ radial


def _icosphere(k):
    t = (1 + 5**0.5) / 2
    V = np.array(
        [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float
    )  # fmt: skip
    F = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    )  # fmt: skip
    for _ in range(k):
        E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uE, inv = np.unique(E, axis=0, return_inverse=True)
        mid = len(V) + inv.reshape(3, -1).T
        V = np.concatenate([V, 0.5 * (V[uE[:, 0]] + V[uE[:, 1]])])
        a, b, c = F.T
        ab, bc, ca = mid.T
        F = np.concatenate(
            [np.c_[a, ab, ca], np.c_[b, bc, ab], np.c_[c, ca, bc], np.c_[ab, bc, ca]]
        )
    return V, F


def test_vertex_directions_and_gradient():
    mesh = mushroom()
    phi = mesh.V @ np.array([0.3, -0.2, 1.0])
    G = tet_gradient(mesh.V, mesh.T, phi)
    np.testing.assert_allclose(G, np.tile([0.3, -0.2, 1.0], (mesh.n_tets, 1)), atol=1e-12)
    D = vertex_directions(mesh, G)
    np.testing.assert_allclose(
        D,
        np.tile([0.3, -0.2, 1.0] / np.linalg.norm([0.3, -0.2, 1.0]), (mesh.n_vertices, 1)),
        atol=1e-12,
    )
    with pytest.raises(InputError, match="direction"):
        vertex_directions(mesh, np.zeros((5, 3)))
    with pytest.raises(InputError, match="direction"):
        vertex_directions(mesh, np.full((mesh.n_tets, 3), np.nan))
    with pytest.raises(InputError, match="overhang_deg"):
        overhang(mesh, G, overhang_deg=45.0)


# ------------------------------------------------------------------------------------------
# Thickness, parameters, the table


def test_thickness_stats():
    t = np.array([0.05, 0.5, 0.5, 0.95, 1.2, np.nan, np.inf])
    s = thickness_stats(t, 0.1, 0.9)
    assert s == dict(min=0.05, median=0.5, max=1.2, n_thin=1, n_thick=2, n_undefined=2)
    assert thickness_stats(np.array([np.nan]))["max"] == 0.0


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(target_edge=0.0), "target_edge"),
        (dict(curvature_length=-1.0), "curvature_length"),
        (dict(curvature_radius=0.0), "curvature_radius"),
        (dict(curvature_ring=0), "curvature_ring"),
        (dict(remesh_iterations=0), "remesh_iterations"),
        (dict(curvature_method="x"), "curvature_method"),
        (dict(sv_max=2.0), "sv_max"),
        (dict(cv_min=-1.0), "cv_min"),
        (dict(boundary_spacing=float("nan")), "boundary_spacing"),
        (dict(max_gap=0.0), "max_gap"),
        (dict(overhang_deg=45.0), "overhang_deg"),
        (dict(base_tol=-1.0), "base_tol"),
        (dict(h_min=1.0, h_max=0.9), "h_min"),
        (dict(max_high_risk=-1), "max_high_risk"),
        (dict(max_volume_error=-5.0), "max_volume_error"),
        (dict(remesh_feature_deg=200.0), "remesh_feature_deg"),
        (dict(planar_tol=-1.0), "planar_tol"),
    ],
)
def test_params_checked(kw, name):
    with pytest.raises(InputError, match=name):
        MetricParams(**kw)


def slab_mesh() -> TetMesh:
    """A 40 x 40 x 12 mm voxel slab standing on z = 0 (the part under the analytic layers)."""
    return voxel_mesh(
        [(i, j, k) for i in range(-5, 5) for j in range(-5, 5) for k in range(3)], h=4.0
    )


def odd_layers():
    """A stack with every awkward case: a normal dome, two islands (one tiny), a one-triangle
    layer, collinear (zero-area) triangles, a pinch (two pairs of triangles sharing one vertex,
    fewer than MIN_FACES), an empty one."""
    lays = []
    dome = cap(1.0, np.random.default_rng(5), a=8.0)
    lays.append(dome)
    small = disk(0.0, 0.3, 0.2, center=(30.0, 0.0))
    big = disk(0.0, 8.0, 1.0)
    lays.append(
        make_layer(np.concatenate([big.V, small.V]), np.concatenate([big.F, small.F + len(big.V)]))
    )
    lays.append(make_layer([[0, 0, 1], [1, 0, 1], [0, 1, 1]], [[0, 1, 2]]))
    lays.append(
        make_layer(
            [[0, 0, 2], [1, 0, 2], [2, 0, 2], [3, 0, 2], [4, 0, 2]],
            [[0, 1, 2], [1, 2, 3], [2, 3, 4], [0, 2, 4], [0, 1, 4]],
        )
    )
    fan = np.array(
        [[0, 0, 3], [1, 0, 3], [0.5, 1, 3], [-1, 0, 3], [-0.5, -1, 3], [1.5, 1, 3], [-1.5, -1, 3]]
    )
    lays.append(make_layer(fan, [[0, 1, 2], [0, 3, 4], [1, 5, 2], [3, 6, 4]]))
    lays.append(make_layer(np.zeros((0, 3)), np.zeros((0, 3), int)))
    th = [np.linspace(0.05, 1.0, len(lay.V)) if len(lay.V) else np.zeros(0) for lay in lays]
    return [
        Layer(index=k, value=float(k), V=lay.V, F=lay.F, normals=lay.normals,
              face_tet=lay.face_tet, boundary_loops=lay.boundary_loops, thickness=t)
        for k, (lay, t) in enumerate(zip(lays, th, strict=True))
    ]  # fmt: skip


def _finite(d):
    for v in d.values():
        if isinstance(v, float):
            assert math.isfinite(v)


def test_evaluate_robust_to_degenerate_layers():
    mesh = slab_mesh()
    layers = odd_layers()
    m = evaluate_layers(mesh, mesh.height, layers)
    rows, tot = m.to_rows(), m.totals()
    assert [r["index"] for r in rows] == list(range(len(layers)))
    assert list(rows[0]) == row_fields()
    for r in rows:
        _finite(r)
    _finite(tot)
    json.dumps({"rows": rows, "totals": tot}, allow_nan=False)
    deg = [r["degenerate"] for r in rows]
    assert deg == [False, False, True, True, True, True]
    assert tot["n_degenerate"] == 4
    assert "degenerate" in rows[3]["flags"] and rows[3]["note"]
    assert rows[1]["n_islands"] == 2
    assert all(r["H_K"] == 0 for r in rows)  # nothing concave at 1/46 mm^-1
    assert rows[0]["thickness_min"] >= 0.05 and rows[0]["n_thin"] > 0 and rows[0]["n_thick"] > 0


def test_evaluate_high_risk_and_erroneous():
    # A bowl of radius 20 mm with L_ref = 100 mm (C_V = 5 > 4, S_V = -1): every interior vertex
    # is high risk and the layer is erroneous (H_K > K1 = 6); the dome is not.
    mesh = slab_mesh()
    layers = [cap(1.0, a=8.0), bowl(1.0, a=8.0)]
    layers = [Layer(index=k, value=float(k), V=x.V, F=x.F, normals=x.normals,
                    face_tet=x.face_tet, boundary_loops=x.boundary_loops,
                    thickness=x.thickness) for k, x in enumerate(layers)]  # fmt: skip
    m = evaluate_layers(mesh, mesh.height, layers, MetricParams(curvature_length=100.0))
    r0, r1 = m.rows
    assert r0.H_K == 0 and not r0.erroneous
    assert r1.H_K > 0.8 * r1.n_vertices and r1.erroneous and "high_risk" in r1.flags
    assert m.V_U == r1.H_K and m.S_E == 1
    assert abs(r1.high_risk_area - r1.area) / r1.area < 0.25
    assert np.all(m.shape_index[1][m.high_risk[1]] < 0.2)
    assert np.all(m.curvedness[1][m.high_risk[1]] > 4.0)
    # the two boundaries are 16.7 mm apart (> max_gap = 10 mm): no prism between them
    assert r0.H_V == 0.0 and r1.H_V == 0.0


def _permuted(layer, rng):
    pv = rng.permutation(len(layer.V))
    inv = np.empty_like(pv)
    inv[pv] = np.arange(len(pv))
    pf = rng.permutation(len(layer.F))
    F = inv[layer.F[pf]]
    F = np.roll(F, 1, axis=1)
    return Layer(index=layer.index, value=layer.value, V=layer.V[pv], F=F,
                 normals=layer.normals[pv], face_tet=layer.face_tet[pf],
                 boundary_loops=boundary_loops(F), thickness=layer.thickness[pv])  # fmt: skip


@pytest.mark.parametrize("remesh", [False, True])
def test_metrics_independent_of_vertex_order(remesh):
    rng = np.random.default_rng(7)
    mesh = slab_mesh()
    layers = []
    for k, z in enumerate([0.0, 0.5, 1.0]):
        lay = graph_layer(lambda x, y, z=z: z + 0.02 * (x * x - 2.0 * y * y), 8.0 - z, 1.0,
                          rng=np.random.default_rng(k), index=k, value=z)  # fmt: skip
        layers.append(lay)
    params = MetricParams(remesh=remesh, curvature_length=200.0)
    a = evaluate_layers(mesh, mesh.height, layers, params)
    b = evaluate_layers(mesh, mesh.height, [_permuted(x, rng) for x in layers], params)
    for ra, rb in zip(a.to_rows(), b.to_rows(), strict=True):
        for key in ra:
            if isinstance(ra[key], float):
                assert ra[key] == pytest.approx(rb[key], rel=1e-9, abs=1e-9), key
            else:
                assert ra[key] == rb[key], key
    assert a.V_U > 0  # the saddle-ish layers do have high-risk vertices at this L_ref


def test_evaluate_checks_inputs():
    mesh = slab_mesh()
    with pytest.raises(InputError, match="phi"):
        evaluate_layers(mesh, np.zeros(3), [])
    with pytest.raises(InputError, match="params"):
        evaluate_layers(mesh, mesh.height, [], params={"remesh": False})
    with pytest.raises(InputError, match="workers"):
        evaluate_layers(mesh, mesh.height, [], workers=0)
    with pytest.raises(InputError, match="layers"):
        evaluate_layers(mesh, mesh.height, ["not a layer"])
    m = evaluate_layers(mesh, mesh.height, [])
    assert m.totals()["n_layers"] == 0 and m.VE == 0.0


def test_workers_give_the_same_result():
    mesh = slab_mesh()
    layers = [disk(0.5 * k, 8.0 - 0.5 * k, 1.0, index=k) for k in range(6)]
    a = evaluate_layers(mesh, mesh.height, layers, MetricParams(remesh=False))
    b = evaluate_layers(mesh, mesh.height, layers, MetricParams(remesh=False), workers=2)
    assert a.to_rows() == b.to_rows()


def test_metric_layers_are_the_toolpath_remeshing():
    # the metrics remesh exactly as remesh_layers does at the same edge length, so a caller that
    # has both (curvelab plan) can hand LayerMetrics.layers to the toolpath instead of
    # remeshing twice
    from curvelab.remesh import remesh_layers

    mesh = slab_mesh()
    layers = [disk(0.5 * k, 8.0 - 0.5 * k, 1.0, index=k) for k in range(4)] + odd_layers()[:2]
    m = evaluate_layers(mesh, mesh.height, layers)
    again, _ = remesh_layers(layers, MetricParams().target_edge)
    assert len(m.layers) == len(again)
    for a, b in zip(m.layers, again, strict=True):
        np.testing.assert_array_equal(a.V, b.V)
        np.testing.assert_array_equal(a.F, b.F)
        np.testing.assert_array_equal(a.thickness, b.thickness)
        np.testing.assert_array_equal(a.face_tet, b.face_tet)
        assert len(a.boundary_loops) == len(b.boundary_loops)
    assert sum(len(x.F) for x in again) > 0


# ------------------------------------------------------------------------------------------
# Command line


@pytest.fixture
def mushroom_file(tmp_path):
    from curvelab.io import write_tet

    m = mushroom()
    path = tmp_path / "mushroom.tet"
    write_tet(path, m.V, m.T)
    return path


def test_cli_compare_writes_table(mushroom_file, tmp_path, capsys):
    from curvelab.cli import main

    out = tmp_path / "cmp"
    args = ["compare", str(mushroom_file), "--methods", "planar,geodesic", "--out", str(out)]
    assert main(args + ["--workers", "1"]) == 0
    text = capsys.readouterr().out
    assert "| method |" in text and "| planar |" in text and "| geodesic |" in text
    for name in (
        "compare.md",
        "compare.csv",
        "compare.json",
        "layers_planar.csv",
        "layers_geodesic.csv",
    ):
        assert (out / name).stat().st_size > 0
    doc = json.loads((out / "compare.json").read_text())
    planar, geodesic = doc["totals"]["planar"], doc["totals"]["geodesic"]
    # the cap's underside overhangs when printed flat; curved layers follow it round
    assert planar["V_O"] >= 18 and geodesic["V_O"] < planar["V_O"]
    assert planar["V_U"] == 0  # flat layers have no curvature
    lines = (out / "compare.csv").read_text().splitlines()
    assert lines[0].startswith("method,n_layers,V_O") and len(lines) == 3
    rows = (out / "layers_planar.csv").read_text().splitlines()
    assert rows[0].split(",") == row_fields() and len(rows) == planar["n_layers"] + 1


def test_cli_metrics_on_a_run_folder(mushroom_file, tmp_path, capsys):
    from curvelab.cli import main

    run = tmp_path / "run"
    assert main(["slice", str(mushroom_file), "--method", "planar", "--out", str(run)]) == 0
    capsys.readouterr()
    assert main(["metrics", str(run), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "V_O" in out and "metrics.csv" in out
    doc = json.loads((run / "metrics" / "metrics.json").read_text())
    assert doc["method"] == "planar" and doc["layer_height_mm"] == 0.5
    assert doc["totals"]["n_layers"] == len(doc["layers"]) == 12
    # a model file sliced on the spot gives the same numbers
    assert main(["metrics", str(mushroom_file), "--method", "planar", "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["V_O"] == doc["totals"]["V_O"] and again["VE_mm3"] == pytest.approx(
        doc["totals"]["VE_mm3"]
    )


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["compare", "{m}", "--methods", "planar,rbf2"], "--methods: unknown method 'rbf2'"),
        (["compare", "{m}", "--methods", ","], "--methods: give at least one"),
        (["compare", "{m}", "--methods", "planar,planar"], "twice"),
        (["metrics", "{m}", "--target-edge", "0"], "target_edge"),
        (["metrics", "{m}", "--workers", "0"], "--workers"),
        (["metrics", "{d}"], "run folder lacks summary.json"),
        (["metrics", "{m}", "--layer-height", "-1"], "layer-height"),
    ],
)
def test_cli_bad_options_exit_2(mushroom_file, tmp_path, capsys, argv, msg):
    from curvelab.cli import main

    empty = tmp_path / "empty_dir"
    empty.mkdir()
    argv = [a.format(m=mushroom_file, d=empty) for a in argv]
    assert main(argv + ["--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("curvelab: error:") and msg in err[0]
    assert not (tmp_path / "o").exists()


def test_unremeshed_high_risk_counts_do_not_depend_on_density():
    # remesh=False counts H_K as vertices of an ideal mesh at target_edge over the high-risk
    # area: a bowl meshed at 1 mm and at 0.5 mm (4x the vertices) gives the same H_K within 5 %.
    mesh = slab_mesh()
    p = MetricParams(remesh=False, curvature_length=100.0)
    coarse = evaluate_layers(mesh, mesh.height, [bowl(1.0, a=8.0)], p).rows[0]
    fine = evaluate_layers(mesh, mesh.height, [bowl(0.5, a=8.0)], p).rows[0]
    assert fine.n_vertices > 3.5 * coarse.n_vertices
    assert abs(fine.H_K - coarse.H_K) / coarse.H_K < 0.05
    ideal = coarse.area / (np.sqrt(3) / 2)  # the whole bowl is high risk
    assert abs(coarse.H_K - ideal) / ideal < 0.05


# ------------------------------------------------------------------------------------------
# Real model


@pytest.mark.slow
def test_kitten_geodesic_beats_planar_on_overhang_and_volume(kitten):
    # Table 1's ordering on the kitten (kitten_tet.mesh, +y): Geodesic has fewer overhang
    # vertices and less volumetric error than Planar; planar layers are flat (V_U = 0). The
    # layers are measured as sliced (remesh=False) to keep the test short: V_O does not use the
    # layers and VE changes by < 1 % with remeshing here.
    from curvelab.pipeline import SliceParams, slice_model

    res = {}
    for method in ("planar", "geodesic"):
        sl = slice_model(kitten, SliceParams(method=method, layer_height=0.5))
        m = evaluate_layers(kitten, sl.field, sl.layers, MetricParams(remesh=False))
        res[method] = m.totals()
        for r in m.to_rows():
            _finite(r)
        _finite(res[method])
    p, g = res["planar"], res["geodesic"]
    assert p["V_U"] == 0 and p["max_C_V"] < 1e-6
    assert g["V_O"] < 0.2 * p["V_O"] and p["V_O"] > 500
    # VE: geodesic below planar, but not by the paper's 0.58: the refined heat direction keeps
    # the field at the height where the part rises straight from the base (layers flat there);
    # the single-solve field's 0.64 came from falling below height (4 % of vertices > 1 mm)
    assert g["VE_mm3"] < 0.97 * p["VE_mm3"]
    assert g["V_U"] > 0 and g["n_degenerate"] <= 3


def test_every_public_name_is_importable_from_the_package():
    # metrics is a package split by job; curvelab.metrics.<name> must keep working
    import importlib

    import curvelab.metrics as M

    parts = ("params", "curvature", "volume", "overhang", "evaluate")
    names = set()
    for part in parts:
        mod = importlib.import_module(f"curvelab.metrics.{part}")
        names |= set(mod.__all__)
        for name in mod.__all__:
            assert getattr(M, name) is getattr(mod, name), name
    assert names == set(M.__all__)


def test_ball_pairs_and_fit_sums_match_the_plain_formulation():
    # the fast (16-bit radix) sort must give the permutation of a stable sort on int64 keys, and
    # the column-wise normal equations the sums of each vertex's own design matrix
    from scipy.spatial import cKDTree

    from curvelab.metrics.curvature import _ball_pairs, _normal_equations, _tangent_frames

    rng = np.random.default_rng(0)
    V = rng.uniform(0, 10, (400, 3))
    V[:, 2] = 0.0
    F = np.zeros((0, 3), dtype=np.int64)  # one component: every pair on the same sheet
    N = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    i, j = _ball_pairs(V, N, F, 1.5)
    P = cKDTree(V).query_pairs(1.5, output_type="ndarray")
    ri, rj = np.concatenate([P[:, 0], P[:, 1]]), np.concatenate([P[:, 1], P[:, 0]])
    o = np.argsort(ri.astype(np.int64), kind="stable")
    np.testing.assert_array_equal(i, ri[o])
    np.testing.assert_array_equal(j, rj[o])
    assert len(i) > 1000

    V[:, 2] = 0.3 * np.sin(V[:, 0]) * np.cos(0.7 * V[:, 1])  # curved, tilted normals
    N = rng.normal(size=V.shape) * 0.2 + [0.3, -0.2, 1.0]
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    Nn, t1, t2, _ = _tangent_frames(N)
    sums, cnt, scale = _normal_equations(V, i, j, Nn, t1, t2)
    iu, ju = np.triu_indices(5)
    for v in rng.choice(len(V), 25, replace=False):
        D = V[j[i == v]] - V[v]
        assert cnt[v] == len(D) and np.isclose(scale[v], np.linalg.norm(D, axis=1).mean())
        u, w_, t = (D @ x[v] / scale[v] for x in (t1, t2, Nn))
        A = np.stack([u * u, u * w_, w_ * w_, u, w_], axis=1)
        want = np.concatenate([(A.T @ A)[iu, ju], A.T @ t])
        np.testing.assert_allclose(sums[v], want, rtol=1e-11, atol=1e-12)


def test_chunks_cover_the_layers_in_order():
    from curvelab.executors import runs_of  # the metrics' (and the toolpath's) chunks

    layers = list(range(23))
    for workers in (1, 2, 3, 8):
        chunks = runs_of(layers, workers)
        assert [x for c in chunks for x in c] == layers
        assert len(chunks) == (1 if workers == 1 else min(23, 4 * workers))
    assert runs_of([], 2) == []
