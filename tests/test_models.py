"""Tests for curvelab.models: topology, volume, flat base, overhangs, determinism, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from curvelab import io, models
from curvelab.errors import InputError
from curvelab.tetmesh import (
    TetMesh,
    boundary_faces,
    check_surface,
    find_base,
    tet_volumes,
    validate,
)

OVERHANG_COS = math.cos(math.radians(135.0))


@pytest.fixture(scope="module")
def meshes() -> dict[str, TetMesh]:
    """Every model once, with the options of its bundled file (shared by the tests below)."""
    out = {}
    for fname, (name, kw) in models.BUNDLED.items():
        out[name] = models.make(name, **kw)
        out[name]._cache["bundled"] = fname
    return out


def _face_geometry(V, F):
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    area2 = np.linalg.norm(n, axis=1)
    return area2 / 2, n / area2[:, None]


def _base_faces(V, F):
    return np.all(V[F][:, :, 2] == 0.0, axis=1)


def _overhang(V, F):
    """(area, mask) of boundary faces more than 135 deg from +z, base faces excluded."""
    area, n = _face_geometry(V, F)
    mask = (n[:, 2] < OVERHANG_COS) & ~_base_faces(V, F)
    return float(area[mask].sum()), mask


def _components(C, n):
    """Connected components of the graph whose cells (rows of C) join consecutive vertices."""
    E = np.stack([C.ravel(), np.roll(C, -1, axis=1).ravel()], axis=1)
    A = coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n))
    return connected_components(A, directed=False)[0]


# ------------------------------------------------------------------------------------------
# Every model: closed, one component, genus, valid, flat base, outward, volume
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(models.MODELS))
def test_closed_one_component_and_genus(meshes, name):
    m = meshes[name]
    F = m.boundary_faces
    check_surface(m.V, F)  # closed and edge-manifold, no zero-area triangles
    used = np.unique(F)
    assert _components(F, m.n_vertices) == 1 + (m.n_vertices - len(used))  # one surface
    assert _components(m.T, m.n_vertices) == 1  # one solid
    n_edges = len(F) * 3 // 2  # closed: every edge in two triangles
    chi = len(used) - n_edges + len(F)
    assert chi == 2 - 2 * models.shape(name).genus


@pytest.mark.parametrize("name", list(models.MODELS))
def test_validates_without_repairs_and_is_positive(meshes, name):
    m = meshes[name]
    V2, T2, findings = validate(m.V, m.T)
    assert findings == []
    assert np.array_equal(T2, m.T) and np.array_equal(V2, m.V)
    assert tet_volumes(m.V, m.T).min() > 0
    assert m.source.startswith(f"curvelab.models:{name}(")
    assert np.array_equal(m.up, [0.0, 0.0, 1.0])


@pytest.mark.parametrize("name", list(models.MODELS))
def test_size_and_flat_base_on_the_platform(meshes, name):
    m, sh = meshes[name], models.shape(name)
    lo, hi = m.V.min(0), m.V.max(0)
    assert lo[2] == 0.0
    assert 60.0 <= (hi - lo).max() <= 100.0  # printable size
    # the bounding box of the mesh is the shape's, to the surface chord error (< 0.5 mm here)
    np.testing.assert_allclose(lo, sh.cut_lo, atol=0.5)
    np.testing.assert_allclose(hi, sh.hi, atol=0.5)
    F = m.boundary_faces
    base = _base_faces(m.V, F)
    area, n = _face_geometry(m.V, F)
    assert np.all(n[base] == [0.0, 0.0, -1.0])  # exactly flat, facing the platform
    # nothing else is near the plane but the crease: surface points with 0 < z < 1e-3 mm
    z = m.V[m.surface_vertices, 2]
    assert not np.any((z > 0) & (z < 1e-3))
    # footprint area against the implicit footprint, sampled on a 0.1 mm grid
    step = 0.1
    xs = np.arange(sh.lo[0] + step / 2, sh.hi[0], step)
    ys = np.arange(sh.lo[1] + step / 2, sh.hi[1], step)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    Q = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, 1e-9)])  # just above the plane
    footprint = np.count_nonzero(sh.sdf(Q) < 0) * step**2
    # the base polygon is inscribed in the crease curve: a little smaller, within 3 %
    assert footprint * 0.97 < area[base].sum() <= footprint * 1.005
    # base detection finds the flat face and nothing far from it
    b = find_base(m, tol=0.5)
    assert set(np.unique(F[base]).tolist()) <= set(b.tolist())
    assert m.V[b, 2].max() <= 0.5


@pytest.mark.parametrize("name", list(models.MODELS))
def test_outward_normals_agree_with_the_implicit_gradient(meshes, name):
    m, sh = meshes[name], models.shape(name)
    F = m.boundary_faces
    c = m.V[F].mean(axis=1)
    _, n = _face_geometry(m.V, F)
    fd = 1e-4
    g = np.stack([(sh.f(c + e) - sh.f(c - e)) / (2 * fd) for e in np.eye(3) * fd], axis=1)
    cosang = np.einsum("ij,ij->i", n, g) / np.linalg.norm(g, axis=1)
    assert cosang.min() > 0.9  # within 25 deg everywhere (chords of curved parts)
    # surface points lie on the implicit surface: within the chord error of a 3 mm edge
    assert np.abs(sh.f(m.V[m.surface_vertices])).max() < 0.5


@pytest.mark.parametrize("name", list(models.MODELS))
def test_volume_matches_the_implicit_volume(meshes, name):
    m, sh = meshes[name], models.shape(name)
    exact = sh.volume if sh.volume is not None else models.sampled_volume(sh, step=0.25)
    vol = float(m.volumes.sum())
    # inscribed chords lose volume: ~1 % at a 2.5-3.6 mm edge; never more than 2.5 %, never more
    # than the true volume (a convex-ish surface of chords lies inside) by round-off
    assert exact * 0.975 < vol <= exact * (1 + 1e-9)


def test_overhang_part_is_exact(meshes):
    m, sh = meshes["overhang"], models.shape("overhang")
    assert sh.volume == pytest.approx(0.25 * 80 * (0.25 * 80 * 0.5 * 80 + 80 * 0.2 * 80))
    assert float(m.volumes.sum()) == pytest.approx(sh.volume, rel=1e-12)
    area, mask = _overhang(m.V, m.boundary_faces)
    assert sh.overhang_area == pytest.approx(60.0 * 20.0)
    assert area == pytest.approx(sh.overhang_area, rel=1e-12)
    # the overhanging faces are exactly the cap's underside at z = 40
    assert np.all(m.V[m.boundary_faces[mask]][:, :, 2] == 40.0)
    assert np.all(np.abs(sh.sdf(m.V[m.surface_vertices])) < 1e-9)


def test_ring_overhang_area_matches_its_quadrature(meshes):
    m, sh = meshes["ring"], models.shape("ring")
    area, _ = _overhang(m.V, m.boundary_faces)
    # faceted normals blur the 135 deg boundary: measured 899 mm^2 vs 922.7 (-2.6 %)
    assert area == pytest.approx(sh.overhang_area, rel=0.05)


@pytest.mark.parametrize("name", ["ring", "genus2", "genus3"])
def test_hole_ceilings_overhang(meshes, name):
    """The overhangs are real: downward faces well above the base (the holes' ceilings)."""
    m = meshes[name]
    F = m.boundary_faces
    area, mask = _overhang(m.V, F)
    a, _ = _face_geometry(m.V, F)
    high = m.V[F].mean(axis=1)[:, 2] > 0.3 * m.V[:, 2].max()
    genus = models.shape(name).genus
    assert a[mask & high].sum() > 50.0 * genus  # > 50 mm^2 per hole ceiling (~100-300 here)


# ------------------------------------------------------------------------------------------
# Analytic pieces
# ------------------------------------------------------------------------------------------


def test_ring_quadratures_against_closed_forms_and_brute_force():
    R, r = 28.0, 12.0
    # no cut (centre high enough): Pappus, 2 pi^2 R r^2
    assert models._ring_volume(R, r, R + r) == pytest.approx(2 * math.pi**2 * R * r**2, rel=1e-8)
    # the cut ring: brute-force 2-D midpoint quadrature over the torus parameters
    sh = models.shape("ring")
    zc = sh.hi[2] - 40.0
    n = 1500
    t = (np.arange(n) + 0.5) * 2 * np.pi / n
    T, Pp = np.meshgrid(t, t, indexing="ij")
    nz = np.cos(Pp) * np.sin(T)
    z = zc + (R + r * np.cos(Pp)) * np.sin(T)
    dA = r * (R + r * np.cos(Pp)) * (2 * np.pi / n) ** 2
    assert sh.overhang_area == pytest.approx(dA[(nz < OVERHANG_COS) & (z > 0)].sum(), rel=2e-3)
    # the cut ring's volume against dense sampling of its implicit function
    assert models.sampled_volume(sh, step=0.25) == pytest.approx(sh.volume, rel=2e-3)


def test_kuhn_split_is_conforming_and_fills_the_cubes():
    cells = np.argwhere(np.ones((2, 2, 2), bool))
    T = models._kuhn_tets((3, 3, 3), cells)
    axes = [np.arange(3.0)] * 3
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    G = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    vol = tet_volumes(G, T)
    assert np.allclose(np.abs(vol), 1 / 6)
    assert np.abs(vol).sum() == pytest.approx(8.0)
    # conforming: only the block's outer squares (6 sides x 4 squares x 2 triangles) are free
    T = T.copy()
    T[vol < 0] = T[vol < 0][:, [0, 1, 3, 2]]
    assert len(boundary_faces(T)) == 48


def test_implicit_surface_of_a_sphere():
    r = 10.0
    P, F = models.implicit_surface(
        lambda Q: np.linalg.norm(Q, axis=1) - r, [-r] * 3, [r] * 3, step=1.0
    )
    check_surface(P, F)
    assert len(P) - len(F) // 2 == 2  # chi = V - E + F with E = 3F/2
    vol = float(np.einsum("ij,ij->", P[F[:, 0]], np.cross(P[F[:, 1]], P[F[:, 2]]))) / 6
    # positive: outward along grad f; inscribed, so a little less than 4/3 pi r^3
    assert 0.98 < vol / (4 / 3 * math.pi * r**3) < 1.0
    np.testing.assert_allclose(np.linalg.norm(P, axis=1), r, atol=0.05)


def test_sampled_volume_of_the_tee_is_exact():
    sh = models.shape("overhang")
    assert models.sampled_volume(sh, step=0.5) == pytest.approx(sh.volume, rel=1e-9)


# ------------------------------------------------------------------------------------------
# Determinism and the bundled files
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fname", list(models.BUNDLED))
def test_bundled_file_is_what_the_code_makes(meshes, fname, tmp_path):
    name, _ = models.BUNDLED[fname]
    path = models.bundled_path(fname)
    assert path.is_file(), f"{path} missing: regenerate it (see models.BUNDLED)"
    assert path.stat().st_size < 1.5e6
    m = meshes[name]
    out = io.write_tet(tmp_path / fname, m.V, m.T)
    assert out.read_bytes() == path.read_bytes(), f"{fname} differs from a fresh generation"


def test_regenerating_gives_the_same_mesh(meshes):
    again = models.ring()
    assert np.array_equal(again.V, meshes["ring"].V)
    assert np.array_equal(again.T, meshes["ring"].T)


def test_default_model_path_and_contents():
    p = models.default_model_path()
    assert p.name == "ring_genus1.tet" and p.parent == models.data_dir()
    V, T = io.read_tet(p)
    m = TetMesh.from_arrays(V, T)
    assert m.findings == ()
    assert V[:, 2].min() == 0.0 and len(find_base(m)) > 20


def test_make_matches_the_named_generator(meshes):
    m = models.make("overhang", size=80.0, target_tets=20000)
    assert np.array_equal(m.V, meshes["overhang"].V) and np.array_equal(m.T, meshes["overhang"].T)
    assert set(models.MODELS) == set(models.SHAPES)
    assert {name for name, _ in models.BUNDLED.values()} == set(models.MODELS)


def test_target_tets_is_honoured_roughly():
    small = models.overhang_part(size=60.0, target_tets=3000)
    assert 0.7 * 3000 < small.n_tets < 1.3 * 3000
    assert float(small.volumes.sum()) == pytest.approx(models.shape("overhang", size=60).volume)


def test_coarse_ring_keeps_its_topology():
    m = models.ring(size=60.0, target_tets=500)
    F = m.boundary_faces
    assert len(np.unique(F)) - len(F) // 2 == 0  # genus 1
    assert m.V[:, 2].min() == 0.0


# ------------------------------------------------------------------------------------------
# Bad input
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: models.make("donut"), "model: unknown name 'donut'"),
        (lambda: models.shape("donut"), "model: unknown name 'donut'"),
        (lambda: models.make("ring", colour="red"), "unknown option"),
        (lambda: models.ring(size=5.0), r"size: must be in \[10, 500\] mm, got 5.0"),
        (lambda: models.ring(size=float("nan")), "size: expected a finite length"),
        (lambda: models.ring(size="80"), "size: expected a finite length"),
        (lambda: models.ring(size=True), "size: expected a finite length"),
        (lambda: models.ring(target_tets=10), r"target_tets: must be in \[500, 2000000\]"),
        (lambda: models.ring(target_tets=2.5e4), "target_tets: expected an integer"),
        (lambda: models.ring(target_tets=True), "target_tets: expected an integer"),
        (
            lambda: models.mesh_shape(models.shape("ring"), step=-1.0),
            "step: expected a grid step",
        ),
        (lambda: models.bundled_path("x.tet"), "bundled model: unknown file 'x.tet'"),
        (
            lambda: models.implicit_surface(lambda Q: np.ones(len(Q)), [0] * 3, [1] * 3, step=0.5),
            "no grid cube crosses f = 0",
        ),
        (
            lambda: models.implicit_surface(lambda Q: Q[:, 0], [0] * 3, [1] * 3, step=0.0),
            "step: expected a grid step > 0",
        ),
    ],
)
def test_bad_input_is_named(call, match):
    with pytest.raises(InputError, match=match):
        call()
