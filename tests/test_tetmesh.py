"""Tetrahedralisation, surface checks and validation (curvelab.tetmesh)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import CUBE_F, CUBE_V, box_mesh
from curvelab.errors import InputError
from curvelab.mesher import tetrahedralize
from curvelab.tetmesh import (
    TetMesh,
    boundary_faces,
    check_surface,
    find_base,
    parse_up,
    tet_volumes,
    validate,
)

# One positively oriented tet and a spare point.
TET_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)


# ---------------------------------------------------------------------------------------------
# tetrahedralize


def test_tetrahedralize_cube_volume_and_orientation():
    V, T = tetrahedralize(CUBE_V, CUBE_F, target_tets=200)
    assert V.dtype == np.float64 and T.dtype == np.int64
    vol = tet_volumes(V, T)
    assert np.all(vol > 0)
    # The cube is filled exactly: the tets' volumes sum to 1 up to round-off.
    assert vol.sum() == pytest.approx(1.0, abs=1e-12)
    assert 0.8 * 200 <= len(T) <= 1.2 * 200
    # The boundary of the tet mesh is the cube surface: area 6.
    bf = boundary_faces(T)
    area = 0.5 * np.linalg.norm(
        np.cross(V[bf[:, 1]] - V[bf[:, 0]], V[bf[:, 2]] - V[bf[:, 0]]), axis=1
    )
    assert area.sum() == pytest.approx(6.0, abs=1e-12)


def test_tetrahedralize_target_and_max_volume_refine():
    _, T0 = tetrahedralize(CUBE_V, CUBE_F)
    _, T1 = tetrahedralize(CUBE_V, CUBE_F, target_tets=2000)
    _, T2 = tetrahedralize(CUBE_V, CUBE_F, max_volume=1e-3)
    assert len(T0) < 50 < 1600 <= len(T1) <= 2400
    assert len(T2) >= 1000  # tets of at most ~1e-3 fill a unit volume
    V2, T2 = tetrahedralize(CUBE_V, CUBE_F, max_volume=1e-3)
    vol = tet_volumes(V2, T2)
    # TetGen enforces the bound while refining; its final smoothing may grow a few tets a bit.
    assert np.mean(vol <= 1e-3) >= 0.99 and vol.max() <= 1.5e-3


def test_tetrahedralize_unused_surface_vertices_dropped():
    # Stray points outside and inside the cube; neither may become a tet vertex.
    V = np.vstack([[[5.0, 5.0, 5.0]], CUBE_V, [[0.3, 0.4, 0.5]]])
    Vt, T = tetrahedralize(V, CUBE_F + 1)
    assert np.all(Vt.max(0) <= 1.0)
    assert not np.any(np.all(np.isclose(Vt, [0.3, 0.4, 0.5]), axis=1))
    assert tet_volumes(Vt, T).sum() == pytest.approx(1.0)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"target_tets": 0}, "target_tets"),
        ({"target_tets": 2.5}, "target_tets"),
        ({"max_volume": -1.0}, "max_volume"),
        ({"max_volume": float("nan")}, "max_volume"),
    ],
)
def test_tetrahedralize_bad_options(kw, match):
    with pytest.raises(InputError, match=match):
        tetrahedralize(CUBE_V, CUBE_F, **kw)


def test_check_surface_open():
    with pytest.raises(InputError) as e:
        check_surface(CUBE_V, CUBE_F[:-1], source="box.stl")
    msg = str(e.value)
    assert msg.startswith("box.stl: surface is open: 3 boundary edges")
    assert "(3, 4), (3, 7), (4, 7)" in msg and "meshing_close_holes" in msg


def test_check_surface_non_manifold():
    # A fin: one extra triangle on the cube's edge (0,1) plus its mirror makes a closed
    # but non-manifold surface. Simplest closed non-manifold case: a duplicated face.
    F = np.vstack([CUBE_F, CUBE_F[:1], CUBE_F[:1, ::-1]])
    with pytest.raises(InputError, match=r"not manifold: 3 edges used by more than two") as e:
        check_surface(CUBE_V, F, source="fin.off")
    assert "fin.off" in str(e.value) and "non-manifold" in str(e.value)


@pytest.mark.parametrize(
    "V, F, match",
    [
        (np.where(np.arange(24).reshape(8, 3) == 4, np.nan, CUBE_V), CUBE_F,
         r"1 vertices have non-finite coordinates \(first: 1\)"),
        (CUBE_V, np.where(CUBE_F == 7, 8, CUBE_F), "outside 0..7"),
        (CUBE_V, np.vstack([CUBE_F, [[0, 1, 1]], [[0, 1, 1]]]),
         r"2 triangles have zero area \(first: triangle 12\)"),
        (CUBE_V[:, :2], CUBE_F, r"shape \(n,3\)"),
        (CUBE_V, CUBE_F[:, :2], r"shape \(k,3\)"),
        (CUBE_V, CUBE_F + 0.5, "surface triangles: 36 indices are not integers"),
        (CUBE_V[:0], CUBE_F[:0], "empty"),
    ],
)  # fmt: skip
def test_check_surface_errors(V, F, match):
    with pytest.raises(InputError, match=match):
        check_surface(V, F, source="s.stl")


def test_check_surface_accepts_closed_and_does_not_modify():
    V, F = CUBE_V.copy(), CUBE_F.copy()
    V2, F2 = check_surface(V, F)
    assert np.array_equal(V, CUBE_V) and np.array_equal(F, CUBE_F)
    assert V2.dtype == np.float64 and F2.dtype == np.int64


# ---------------------------------------------------------------------------------------------
# validate


def test_validate_clean_box_untouched():
    V, T = box_mesh(3, 3, 3, jitter=0.2)
    V0, T0 = V.copy(), T.copy()
    V2, T2, findings = validate(V, T)
    assert findings == []
    assert np.array_equal(V2, V) and np.array_equal(T2, T)
    assert np.array_equal(V, V0) and np.array_equal(T, T0)  # inputs not modified


def test_validate_reorients_inverted_and_reports():
    V, T = box_mesh(2, 2, 2)
    T_in = T.copy()
    T_in[[3, 7, 9]] = T_in[[3, 7, 9]][:, [1, 0, 2, 3]]
    V2, T2, findings = validate(V, T_in)
    assert findings == ["T: re-oriented 3 inverted tetrahedra (first: 3)"]
    assert np.all(tet_volumes(V2, T2) > 0)
    assert np.array_equal(np.sort(T2, axis=1), np.sort(T, axis=1))
    assert np.all(tet_volumes(V, T_in)[[3, 7, 9]] < 0)  # input left alone


def test_validate_removes_unused_vertices_with_map():
    V = np.vstack([[[9.0, 9, 9]], TET_V, [[7.0, 7, 7]]])
    V2, T2, findings, vmap = validate(V, [[1, 2, 3, 4]], return_map=True)
    assert findings == ["V: removed 2 unused vertices (first: 0)"]
    assert np.array_equal(V2, TET_V) and T2.tolist() == [[0, 1, 2, 3]]
    assert vmap.tolist() == [-1, 0, 1, 2, 3, -1]


def test_validate_removes_duplicates():
    V, T = box_mesh(1, 1, 1)
    T_in = np.vstack([T, T[2:3, [1, 0, 3, 2]]])  # same tet, other vertex order
    _, T2, findings = validate(V, T_in)
    assert findings == ["T: removed 1 duplicate tetrahedra (first: 6)"]
    assert len(T2) == 6


def test_validate_reports_components():
    V, T = box_mesh(1, 1, 1)
    V2 = np.vstack([V, V + [3.0, 0, 0]])
    T2 = np.vstack([T, T + len(V), T[:1] + len(V)])
    _, _, findings = validate(V2, T2)
    assert "T: 2 connected components (tets per component: 6, 6)" in findings


@pytest.mark.parametrize(
    "V, T, match",
    [
        (TET_V[:, :2], [[0, 1, 2, 3]], r"V: expected shape \(n,3\), got \(4, 2\)"),
        (TET_V, [[0, 1, 2]], r"T: expected shape \(m,4\), got \(1, 3\)"),
        (TET_V, [[0, 1, 2, 3.5]], "T: 1 indices are not integers"),
        (TET_V, [["a", "b", "c", "d"]], "T: expected integer vertex indices"),
        ([["x", "y", "z"]], [[0, 0, 0, 0]], "V: expected real coordinates"),
        (TET_V.astype(complex), [[0, 1, 2, 3]], "V: expected real coordinates"),
        (np.zeros((0, 3)), np.zeros((0, 4), int), "V: mesh has no vertices"),
        (TET_V, np.zeros((0, 4), int), "T: mesh has no tetrahedra"),
        (np.where(np.arange(12).reshape(4, 3) == 7, np.inf, TET_V), [[0, 1, 2, 3]],
         r"V: 1 vertices have non-finite coordinates \(first: 2\)"),
        (TET_V, [[0, 1, 2, 3], [0, 1, 2, 4], [-1, 1, 2, 3]],
         r"T: 2 tetrahedra have vertex indices outside 0..3 \(first: 1, \[0, 1, 2, 4\]\)"),
        (TET_V * [1, 1, 0], [[0, 1, 2, 3]], "T: all 1 tetrahedra have zero volume"),
    ],
)  # fmt: skip
def test_validate_errors(V, T, match):
    with pytest.raises(InputError, match=match) as e:
        validate(V, T, source="m.tet")
    assert str(e.value).startswith("m.tet: ")


def test_validate_some_zero_volume_names_count_and_first():
    V, T = box_mesh(2, 2, 2)
    T_in = T.copy()
    T_in[5] = [T[5, 0], T[5, 1], T[5, 1], T[5, 3]]  # repeated vertex
    a, b, c = T[11, :3]
    V_in = np.vstack([V, (V[a] + V[b] + V[c]) / 3])  # a point on a face: flat tet
    T_in[11] = [a, b, c, len(V)]
    with pytest.raises(InputError) as e:
        validate(V_in, T_in, source="kitten.tet")
    assert str(e.value) == "kitten.tet: T: 2 tetrahedra have zero volume (first: 5)"


def test_validate_tolerance_is_relative():
    # A tiny but well-shaped tet (micrometre scale) is not degenerate.
    V2, T2, findings = validate(TET_V * 1e-6, [[0, 1, 2, 3]])
    assert findings == [] and len(T2) == 1


def test_from_arrays_records_findings_and_scale():
    V, T = box_mesh(1, 1, 1)
    T_in = T.copy()
    T_in[0] = T_in[0, [1, 0, 2, 3]]
    mesh = TetMesh.from_arrays(V, T_in, up="-y", scale=2.0, source="box")
    assert mesh.findings == ("T: re-oriented 1 inverted tetrahedra (first: 0)",)
    assert np.all(mesh.volumes > 0) and mesh.scale == 2.0
    assert mesh.up.tolist() == [0.0, -1.0, 0.0]
    with pytest.raises(InputError, match="scale"):
        TetMesh.from_arrays(V, T, scale=0.0)
    assert TetMesh(V, T).findings == ()


# ---------------------------------------------------------------------------------------------
# existing helpers


def test_helpers_on_unit_box():
    V, T = box_mesh(2, 2, 2)
    mesh = TetMesh(V, T)
    assert mesh.volumes.sum() == pytest.approx(1.0)
    assert len(mesh.boundary_faces) == 6 * 2 * 2 * 2
    # Outward orientation: the boundary normals' divergence-theorem volume is +1.
    bf = mesh.boundary_faces
    assert np.einsum("ij,ij->", V[bf[:, 0]], np.cross(V[bf[:, 1]], V[bf[:, 2]])) / 6 == (
        pytest.approx(1.0)
    )
    assert find_base(mesh, tol=0.1).tolist() == np.flatnonzero(V[:, 2] == 0).tolist()


@pytest.mark.parametrize(
    "up, expect",
    [("+y", [0, 1, 0]), ("-z", [0, 0, -1]), ("x", [1, 0, 0]), ([0, 3, 4], [0, 0.6, 0.8])],
)
def test_parse_up(up, expect):
    assert parse_up(up) == pytest.approx(np.array(expect, float))


@pytest.mark.parametrize("up", ["+w", [0, 0, 0], [1, 2], [np.nan, 0, 1]])
def test_parse_up_rejects(up):
    with pytest.raises(InputError, match="up"):
        parse_up(up)


def _two_cubes(offset):
    from conftest import CUBE_F, CUBE_V

    V = np.r_[CUBE_V * 10.0, CUBE_V * 10.0 + offset]
    return V, np.r_[CUBE_F, CUBE_F + 8]


def test_ftetwild_fills_a_self_intersecting_surface_tetgen_refuses(tmp_path, monkeypatch):
    from curvelab.io import write_surface
    from curvelab.mesher import tetrahedralize_robust
    from curvelab.tetmesh import tet_volumes

    V, F = _two_cubes([5.0, 5.0, 5.0])  # overlapping: union volume 2000 - 125 mm^3
    with pytest.raises(InputError, match="--mesher ftetwild"):
        tetrahedralize(V, F)
    monkeypatch.chdir(tmp_path)
    Vt, Tt = tetrahedralize_robust(V, F, target_tets=20000)
    assert list(tmp_path.iterdir()) == []  # fTetWild's scratch file stays out of the folder
    vol = tet_volumes(Vt, Tt)
    assert np.all(vol > 0)  # oriented like TetGen's
    assert vol.sum() == pytest.approx(1875.0, rel=0.01)  # within fTetWild's 1e-3 envelope
    write_surface(tmp_path / "two.obj", V, F)
    from curvelab.io import load_model

    mesh = load_model(tmp_path / "two.obj", mesher="ftetwild", target_tets=20000)
    assert "fTetWild" in " ".join(mesh.findings) and mesh.n_tets > 1000
    with pytest.raises(InputError, match="mesher: expected one of"):
        load_model(tmp_path / "two.obj", mesher="cgal")


def test_broken_surface_errors_name_ftetwild():
    from conftest import CUBE_F, CUBE_V

    with pytest.raises(InputError, match="surface is open.*--mesher ftetwild"):
        tetrahedralize(CUBE_V, CUBE_F[:-1])
