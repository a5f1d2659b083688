"""Readers, writers and atomic output (curvelab.io)."""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import meshio
import numpy as np
import pytest

from conftest import box_mesh, shared
from curvelab.errors import InputError
from curvelab.io import (
    atomic_dir,
    atomic_write,
    load_model,
    read_field_vtu,
    read_layers_vtp,
    read_surface,
    read_tet,
    read_volume,
    write_field_vtu,
    write_polydata_vtp,
    write_surface,
    write_tet,
    write_vtm,
)
from curvelab.meshops import boundary_faces
from curvelab.outputs import MARKER

# ---------------------------------------------------------------------------------------------
# .tet


def test_tet_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    V, T = box_mesh(3, 2, 2, size=(30.0, 20.0, 20.0), jitter=0.3)
    V = V + rng.normal(scale=1e-7, size=V.shape)  # digits that a %g format would lose
    path = write_tet(tmp_path / "box.tet", V, T)
    V2, T2 = read_tet(path)
    assert V2.dtype == np.float64 and T2.dtype == np.int64
    assert np.array_equal(V2, V) and np.array_equal(T2, T)
    lines = path.read_text().splitlines()
    assert lines[:2] == [f"{len(V)} vertices", f"{len(T)} tets"]
    assert lines[2 + len(V)].startswith("4 ")
    assert [p.name for p in tmp_path.iterdir()] == ["box.tet"]  # no temp file left


def test_tet_reader_tolerates_trailing_spaces_and_blank_lines(tmp_path):
    text = "4 vertices \n1 tets\n0 0 0 \n1 0 0\n\n0 1 0\n0 0 1\n4 0 1 2 3 \n\n"
    p = tmp_path / "one.tet"
    p.write_text(text)
    V, T = read_tet(p)
    assert V.shape == (4, 3) and T.tolist() == [[0, 1, 2, 3]]


def _slow_layout(text: str) -> str:
    """The same .tet with a double space in its first vertex line: read line by line."""
    lines = text.split("\n")
    lines[2] = lines[2].replace(" ", "  ", 1)
    return "\n".join(lines)


def test_read_tet_plain_fast_path_gives_the_line_by_line_arrays(tmp_path):
    rng = np.random.default_rng(1)
    V, T = box_mesh(3, 3, 2, size=(30.0, 20.0, 20.0), jitter=0.3)
    V = V * 10.0 ** rng.integers(-8, 8, size=V.shape) + rng.normal(scale=1e-7, size=V.shape)
    fast = write_tet(tmp_path / "plain.tet", V, T)
    slow = tmp_path / "spaced.tet"
    slow.write_text(_slow_layout(fast.read_text()))
    Vf, Tf = read_tet(fast)
    Vs, Ts = read_tet(slow)
    assert np.array_equal(Vf, Vs) and np.array_equal(Tf, Ts)
    assert np.array_equal(Vf, V) and np.array_equal(Tf, T)
    assert Vf.flags.c_contiguous and Tf.flags.c_contiguous


@pytest.mark.parametrize(
    "vertex, tet, message",
    [
        ("0 0 0", "4 0 1 2 99999999999999999999", "expected an integer vertex index"),
        ("0 0 1.2.3", "4 0 1 2 3", "expected a number"),
        ("0 0 1e", "4 0 1 2 3", "expected a number"),
        ("0 0 --1", "4 0 1 2 3", "expected a number"),
        ("0 0 0", "5 0 1 2 3", "expected a tet"),
        ("0 0", "4 0 1 2 3", "expected 3 coordinates"),
    ],
)
def test_read_tet_plain_layout_keeps_the_line_by_line_errors(tmp_path, vertex, tet, message):
    # plainly written (single spaces), so the bulk path sees them first and must hand them on
    p = tmp_path / "bad.tet"
    p.write_text(f"4 vertices\n1 tets\n{vertex}\n1 0 0\n0 1 0\n0 0 1\n{tet}\n")
    with pytest.raises(InputError, match=message):
        read_tet(p)


def test_read_tet_shared_models_fast():
    for name, nv, nt in [("YogaNew_genus2.tet", 11000, 52446), ("ring_genus1.tet", 8150, 40064)]:
        times = []
        for _ in range(3):  # best of three: other processes share this machine's two cores
            t0 = time.perf_counter()
            V, T = read_tet(shared(name))
            times.append(time.perf_counter() - t0)
        assert V.shape == (nv, 3) and T.shape == (nt, 4)
        assert T.min() == 0 and T.max() == nv - 1
        # Measured ~0.15 s for the 52k-tet file here when idle; 1 s is the requirement.
        assert min(times) < 1.0, f"read_tet({name}) took {min(times):.2f} s"


# ---------------------------------------------------------------------------------------------
# meshio volume formats and the shared models


@pytest.mark.parametrize(
    "name, up, nv, nt",
    [
        ("kitten_tet.mesh", "+y", 14262, 54660),
        ("YogaNew_genus2.tet", "+y", 11000, 52446),
        ("ring_genus1.tet", "+y", 8150, 40064),
    ],
)
def test_load_shared_volume_models(name, up, nv, nt):
    mesh = load_model(shared(name), up=up)
    assert (mesh.n_vertices, mesh.n_tets) == (nv, nt)
    assert mesh.source == name and mesh.findings == ()  # README: all checked clean
    assert np.all(mesh.volumes > 0)
    assert mesh.up.tolist() == [0.0, 1.0, 0.0]
    assert 80 < mesh.height.max() < 150  # millimetres, ~100 mm parts


@pytest.mark.parametrize(
    "name, scale",
    [("eight_genus2.off", 40.0), ("3holes_genus3.off", 100.0), ("kitten_nf20k.off", 46.0)],
)
def test_load_shared_surfaces_tetrahedralised(name, scale):
    Vs, Fs = read_surface(shared(name))
    mesh = load_model(shared(name), scale=scale, target_tets=5000)
    assert mesh.source == name and mesh.scale == scale
    assert np.all(mesh.volumes > 0)
    assert mesh.findings[0].startswith(f"tetrahedralised {len(Fs)} surface triangles")
    # TetGen keeps the surface up to its merging of nearly coplanar facets (dihedral > 179.9
    # deg), which moves it slightly: measured volume changes below 3e-6 relative.
    enclosed = abs(np.einsum("ij,ij->", Vs[Fs[:, 0]], np.cross(Vs[Fs[:, 1]], Vs[Fs[:, 2]])) / 6)
    assert mesh.volumes.sum() == pytest.approx(enclosed * scale**3, rel=2e-5)
    assert len(boundary_faces(mesh.T)) >= len(Fs)


def test_volume_formats_via_meshio(tmp_path):
    V, T = box_mesh(2, 2, 2, size=(10.0, 10.0, 10.0), jitter=0.2)
    m = meshio.Mesh(V, [("triangle", boundary_faces(T)), ("tetra", T)])
    for ext, fmt in [(".mesh", "medit"), (".msh", "gmsh22"), (".vtu", "vtu"), (".vtk", "vtk")]:
        p = tmp_path / f"box{ext}"
        meshio.write(p, m, file_format=fmt)
        V2, T2 = read_volume(p)
        assert np.allclose(V2, V, atol=1e-12) and np.array_equal(T2, T), ext
        mesh = load_model(p, scale=0.5)
        assert mesh.volumes.sum() == pytest.approx(125.0)


def test_load_model_scale_and_target_note(tmp_path):
    V, T = box_mesh(2, 2, 2)
    p = write_tet(tmp_path / "b.tet", V, T)
    mesh = load_model(p, scale=10.0, target_tets=123)
    assert mesh.volumes.sum() == pytest.approx(1000.0)
    assert mesh.findings == ("target_tets=123 ignored: b.tet is already a volume mesh",)


def test_load_model_reports_repairs(tmp_path):
    V, T = box_mesh(2, 2, 2)
    T[4] = T[4, [1, 0, 2, 3]]
    V = np.vstack([V, [[5.0, 5.0, 5.0]]])
    mesh = load_model(write_tet(tmp_path / "r.tet", V, T))
    assert mesh.findings == (
        "T: re-oriented 1 inverted tetrahedra (first: 4)",
        "V: removed 1 unused vertices (first: 27)",
    )


# ---------------------------------------------------------------------------------------------
# surfaces


def _cube():
    V, T = box_mesh(1, 1, 1, size=(2.0, 3.0, 4.0))
    return V, boundary_faces(T)


@pytest.mark.parametrize("ext", [".ply", ".obj", ".stl", ".off"])
def test_surface_round_trip_and_tetrahedralise(tmp_path, ext):
    V, F = _cube()
    p = tmp_path / f"cube{ext}"
    if ext == ".off":
        body = "".join(f"{x} {y} {z}\n" for x, y, z in V)
        body += "".join(f"3 {a} {b} {c}\n" for a, b, c in F)
        p.write_text(f"OFF\n# a comment\n{len(V)} {len(F)} 0\n{body}")
    else:
        write_surface(p, V, F)
    V2, F2 = read_surface(p)
    # Same triangles up to vertex numbering (STL stores triangle soups; the reader welds).
    assert len(V2) == len(V) and len(F2) == len(F)
    tri = {tuple(sorted(map(tuple, np.round(V2[f], 6)))) for f in F2}
    assert tri == {tuple(sorted(map(tuple, np.round(V[f], 6)))) for f in F}
    mesh = load_model(p, target_tets=50)
    assert mesh.volumes.sum() == pytest.approx(24.0)


def test_obj_polygons_and_slashes(tmp_path):
    p = tmp_path / "q.obj"
    V, _ = _cube()
    quads = [[1, 3, 4, 2], [5, 6, 8, 7], [1, 2, 6, 5], [3, 7, 8, 4], [1, 5, 7, 3], [2, 4, 8, 6]]
    text = "".join(f"v {x} {y} {z}\n" for x, y, z in V) + "vn 0 0 1\n"
    text += "".join("f " + " ".join(f"{i}//1" for i in q) + "\n" for q in quads)
    p.write_text(text)
    V2, F2 = read_surface(p)
    assert F2.shape == (12, 3)
    assert load_model(p).volumes.sum() == pytest.approx(24.0)


def test_ply_keeps_point_data(tmp_path):
    V, F = _cube()
    p = write_surface(tmp_path / "c.ply", V, F, point_data={"t": np.arange(8.0), "n": V * 2})
    m = meshio.read(p)
    assert np.array_equal(m.point_data["t"], np.arange(8.0))
    assert np.array_equal(m.point_data["n_2"], V[:, 2] * 2)


# ---------------------------------------------------------------------------------------------
# VTK writers, read back with VTK itself (what ParaView uses)


def _vtk_read(path, reader_name):
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    r = getattr(vtk, reader_name)()
    r.SetFileName(str(path))
    r.Update()
    return r.GetOutput(), vtk_to_numpy


@pytest.mark.parametrize("binary", [True, False])
def test_vtp_readable_by_vtk(tmp_path, binary):
    V, F = _cube()
    rng = np.random.default_rng(1)
    nrm = rng.normal(size=(len(V), 3))
    th = rng.uniform(size=len(V))
    ft = np.arange(len(F), dtype=np.int64) * 3
    p = write_polydata_vtp(
        tmp_path / "c.vtp", V, F, point_data={"Normals": nrm, "thickness": th},
        cell_data={"face_tet": ft}, binary=binary,
    )  # fmt: skip
    poly, to_np = _vtk_read(p, "vtkXMLPolyDataReader")
    assert poly.GetNumberOfPoints() == 8 and poly.GetNumberOfCells() == 12
    assert np.array_equal(to_np(poly.GetPoints().GetData()), V)
    conn = to_np(poly.GetPolys().GetConnectivityArray()).reshape(-1, 3)
    assert np.array_equal(conn, F)
    assert np.array_equal(to_np(poly.GetPointData().GetArray("thickness")), th)
    assert np.array_equal(to_np(poly.GetPointData().GetNormals()), nrm)
    assert np.array_equal(to_np(poly.GetCellData().GetArray("face_tet")), ft)


def test_vtp_empty_surface(tmp_path):
    p = write_polydata_vtp(tmp_path / "e.vtp", np.zeros((0, 3)), np.zeros((0, 3), int))
    poly, _ = _vtk_read(p, "vtkXMLPolyDataReader")
    assert poly.GetNumberOfPoints() == 0 and poly.GetNumberOfCells() == 0


def test_vtm_references_layers(tmp_path):
    V, F = _cube()
    (tmp_path / "layers").mkdir()
    files = []
    for k in range(3):
        name = f"layers/layer_{k:04d}.vtp"
        write_surface(tmp_path / name, V + [0, 0, k], F, point_data={"k": np.full(8, k)})
        files.append(name)
    files[2] = tmp_path / files[2]  # absolute paths are made relative
    p = write_vtm(tmp_path / "layers.vtm", files, names=["a", "b & c", "d"])
    assert 'file="layers/layer_0002.vtp"' in p.read_text()
    mb, to_np = _vtk_read(p, "vtkXMLMultiBlockDataReader")
    assert mb.GetNumberOfBlocks() == 3
    for k in range(3):
        blk = mb.GetBlock(k)
        assert blk.GetNumberOfCells() == 12
        assert to_np(blk.GetPoints().GetData())[:, 2].min() == k
    assert mb.GetMetaData(1).Get(mb.NAME()) == "b & c"
    with pytest.raises(InputError, match="2 names for 3 blocks"):
        write_vtm(tmp_path / "x.vtm", files, names=["a", "b"])


def test_field_vtu_round_trip(tmp_path):
    V, T = box_mesh(2, 2, 2, jitter=0.1)
    phi = V[:, 2] * 3.0
    H = np.tile([0.0, 0.0, 1.0], (len(T), 1))
    p = write_field_vtu(
        tmp_path / "f.vtu", V, T, point_data={"phi": phi}, cell_data={"H": H, "w": None}
    )
    m = meshio.read(p)
    assert np.array_equal(m.points, V) and np.array_equal(m.cells_dict["tetra"], T)
    assert np.array_equal(m.point_data["phi"], phi)
    assert np.array_equal(m.cell_data["H"][0], H) and "w" not in m.cell_data
    grid, to_np = _vtk_read(p, "vtkXMLUnstructuredGridReader")
    assert grid.GetNumberOfCells() == len(T)
    with pytest.raises(InputError, match="point_data 'phi': expected 27"):
        write_field_vtu(tmp_path / "g.vtu", V, T, point_data={"phi": phi[:-1]})
    assert not (tmp_path / "g.vtu").exists()


def test_writers_reject_bad_arrays(tmp_path):
    V, F = _cube()
    with pytest.raises(InputError, match=r"F: indices outside 0..7"):
        write_surface(tmp_path / "a.ply", V, F + 1)
    with pytest.raises(InputError, match=r"V: expected shape \(n,3\)"):
        write_tet(tmp_path / "a.tet", V[:, :2], [[0, 1, 2, 3]])
    with pytest.raises(InputError, match="unknown surface extension"):
        write_surface(tmp_path / "a.xyz", V, F)
    with pytest.raises(InputError, match="does not exist"):
        write_surface(tmp_path / "no" / "a.ply", V, F)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------
# atomic output


def test_atomic_write_replaces_and_leaves_nothing_else(tmp_path):
    p = tmp_path / "s.json"
    atomic_write(p, "old")
    atomic_write(p, b"new")
    assert p.read_bytes() == b"new"
    assert [x.name for x in tmp_path.iterdir()] == ["s.json"]
    assert oct(p.stat().st_mode & 0o777) == oct(0o666 & ~_umask())
    atomic_write(p, [b"ne", memoryview(b"west")])  # pieces are written in order
    assert p.read_bytes() == b"newest"
    for bad in (3, [b"a", "b"]):
        with pytest.raises(InputError, match="bytes, str or a list of bytes"):
            atomic_write(p, bad)
    assert p.read_bytes() == b"newest"


def _umask():
    m = os.umask(0)
    os.umask(m)
    return m


def test_atomic_dir_creates_and_replaces(tmp_path):
    out = tmp_path / "run"
    with atomic_dir(out) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".run.tmp-")
        assert not out.exists()
        (tmp / "a.txt").write_text("1")
    assert (out / "a.txt").read_text() == "1"
    assert oct(out.stat().st_mode & 0o777) == oct(0o777 & ~_umask())
    with atomic_dir(out) as tmp:
        (tmp / "b.txt").write_text("2")
        assert (out / "a.txt").exists()  # the old folder stays until the new one is complete
    assert sorted(x.name for x in out.iterdir()) == sorted([MARKER, "b.txt"])
    assert [x.name for x in tmp_path.iterdir()] == ["run"]


def test_atomic_dir_error_leaves_old_output_and_no_temp(tmp_path):
    out = tmp_path / "run"
    with atomic_dir(out) as tmp:  # an earlier curvelab output, which atomic_dir may replace
        (tmp / "keep.txt").write_text("old")
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_dir(out) as tmp:
            (tmp / "partial.txt").write_text("x")
            raise RuntimeError("boom")
    assert [x.name for x in tmp_path.iterdir()] == ["run"]
    assert sorted(x.name for x in out.iterdir()) == sorted([MARKER, "keep.txt"])


def test_atomic_dir_creates_parents_and_removes_them_on_error(tmp_path):
    out = tmp_path / "a" / "b" / "run"
    with pytest.raises(KeyError):
        with atomic_dir(out):
            raise KeyError("x")
    assert list(tmp_path.iterdir()) == []
    with atomic_dir(out) as tmp:
        (tmp / "x").write_text("")
    assert (out / "x").exists()


def test_atomic_dir_refuses_a_file(tmp_path):
    f = tmp_path / "run"
    f.write_text("not a folder")
    with pytest.raises(InputError, match="exists and is not a folder"):
        with atomic_dir(f):
            pass
    assert f.read_text() == "not a folder"


def test_shared_data_untouched():
    # The readers never write beside their input.
    names = sorted(p.name for p in Path(shared("README.md")).parent.iterdir())
    assert names == sorted(
        [
            "3holes_genus3.off", "README.md", "YogaNew_genus2.tet", "eight_genus2.off",
            "kitten_nf20k.off", "kitten_tet.mesh", "ring_genus1.tet",
        ]
    )  # fmt: skip


# ---------------------------------------------------------------------------------------------
# Reading our own field and layer files back


def _field_file(tmp_path, name="field.vtu", phi=None):
    V, T = box_mesh(2, 2, 2, jitter=0.1)
    phi = V[:, 2] * 3.0 if phi is None else phi
    H = np.tile([0.0, 0.0, 1.0], (len(T), 1))
    base = (V[:, 2] == 0).astype(float)
    p = write_field_vtu(
        tmp_path / name, V, T, point_data={"phi": phi, "base": base},
        cell_data={"H": H, "weight": np.arange(len(T), dtype=float)},
    )  # fmt: skip
    return p, V, T


def test_read_field_vtu_round_trip_is_exact(tmp_path):
    p, V, T = _field_file(tmp_path)
    d = read_field_vtu(p, n_vertices=len(V), n_tets=len(T))
    assert sorted(d["point_data"]) == ["base", "phi"] and sorted(d["cell_data"]) == ["H", "weight"]
    assert np.array_equal(d["point_data"]["phi"], V[:, 2] * 3.0)
    assert np.array_equal(d["cell_data"]["H"], np.tile([0.0, 0.0, 1.0], (len(T), 1)))
    assert np.array_equal(d["cell_data"]["weight"], np.arange(len(T), dtype=float))
    assert all(a.dtype == np.float64 for a in d["point_data"].values())


def test_read_field_vtu_names_non_finite_values(tmp_path):
    V, _ = box_mesh(2, 2, 2, jitter=0.1)
    phi = V[:, 2].copy()
    phi[[5, 9, 20]] = [np.nan, np.inf, -np.inf]
    p, _, _ = _field_file(tmp_path, phi=phi)
    with pytest.raises(InputError) as e:
        read_field_vtu(p)
    assert str(e.value) == f"{p}: phi has 3 non-finite values (first: 5)"


def test_read_field_vtu_checks_counts(tmp_path):
    p, V, T = _field_file(tmp_path)
    with pytest.raises(InputError, match=f"points: {len(V)} values, expected {len(V) + 1}"):
        read_field_vtu(p, n_vertices=len(V) + 1)
    with pytest.raises(InputError, match=f"{len(T)} tetrahedra, expected {len(T) - 1}"):
        read_field_vtu(p, n_tets=len(T) - 1)
    q = tmp_path / "tri.vtu"
    meshio.write(q, meshio.Mesh(V, [("triangle", [[0, 1, 2]])]))
    with pytest.raises(InputError, match=r"cells other than tetrahedra \(triangle\)"):
        read_field_vtu(q)


@pytest.mark.parametrize("cut", [0.0, 0.1, 0.5, 0.9, 0.99])
def test_read_field_vtu_truncated_is_one_line(tmp_path, capfd, cut):
    p, _, _ = _field_file(tmp_path)
    data = p.read_bytes()
    p.write_bytes(data[: int(cut * len(data))])
    capfd.readouterr()
    with pytest.raises(InputError) as e:
        read_field_vtu(p)
    assert "\n" not in str(e.value) and str(e.value).startswith(f"{p}: ")
    assert capfd.readouterr() == ("", "")


@pytest.mark.parametrize("binary", [True, False])
def test_read_layers_vtp_round_trip_is_exact(tmp_path, binary):
    V, F = _cube()
    rng = np.random.default_rng(2)
    data = {
        "layer": np.repeat([0.0, 1.0], 4),
        "thickness": np.where(np.arange(8) == 3, np.nan, rng.uniform(size=8)),  # NaN allowed
        "Normals": rng.normal(size=(8, 3)),
    }
    p = write_polydata_vtp(tmp_path / "layers.vtp", V, F, point_data=data, binary=binary)
    V2, F2, pd = read_layers_vtp(p)
    assert V2.dtype == np.float64 and F2.dtype == np.int64
    assert np.array_equal(V2, V) and np.array_equal(F2, F)
    assert sorted(pd) == sorted(data)
    for k, a in data.items():
        assert np.array_equal(pd[k], a, equal_nan=True), k


def test_read_layers_vtp_empty_and_polygons(tmp_path):
    p = write_polydata_vtp(tmp_path / "e.vtp", np.zeros((0, 3)), np.zeros((0, 3), int))
    V, F, pd = read_layers_vtp(p)
    assert V.shape == (0, 3) and F.shape == (0, 3) and pd == {}
    # A quad written by hand (ascii): fan-triangulated into two triangles.
    q = tmp_path / "quad.vtp"
    q.write_text(
        '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian">'
        '<PolyData><Piece NumberOfPoints="4" NumberOfPolys="1"><Points>'
        '<DataArray type="Float32" NumberOfComponents="3" format="ascii">'
        "0 0 0 1 0 0 1 1 0 0 1 0</DataArray></Points><Polys>"
        '<DataArray type="Int32" Name="connectivity" format="ascii">0 1 2 3</DataArray>'
        '<DataArray type="Int32" Name="offsets" format="ascii">4</DataArray>'
        "</Polys></Piece></PolyData></VTKFile>"
    )
    V, F, _ = read_layers_vtp(q)
    assert F.tolist() == [[0, 1, 2], [0, 2, 3]] and V[2].tolist() == [1.0, 1.0, 0.0]


def _edit(p: Path, old: str, new: str) -> Path:
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, 1))
    return p


@pytest.mark.parametrize(
    "old, new, needle",
    [
        ('NumberOfPoints="8"', 'NumberOfPoints="9"', "DataArray 'Points': 24 values, expected 27"),
        ('NumberOfPoints="8"', 'NumberOfPoints="-8"', "Piece NumberOfPoints='-8': not a count"),
        ('NumberOfPolys="12"', 'NumberOfPolys="99999999999999"', "DataArray 'offsets'"),
        ('type="PolyData"', 'type="UnstructuredGrid"', "not a VTK PolyData file"),
        ('Name="thickness"', 'Name="layer"', "PointData 'layer' appears twice"),
        ('type="Float64" Name="thickness"', 'type="Float128" Name="thickness"',
         "unsupported type 'Float128'"),
        ('format="binary"', 'format="appended"', "format 'appended' is not supported"),
        ("</VTKFile>", "", "not a VTK XML file, or truncated"),
    ],
)  # fmt: skip
def test_read_layers_vtp_damage(tmp_path, capfd, old, new, needle):
    V, F = _cube()
    data = {"layer": np.zeros(8), "thickness": np.ones(8)}
    p = _edit(write_polydata_vtp(tmp_path / "layers.vtp", V, F, point_data=data), old, new)
    with pytest.raises(InputError, match=re.escape(needle)) as e:
        read_layers_vtp(p)
    assert str(e.value).startswith(f"{p}: ") and "\n" not in str(e.value)
    assert capfd.readouterr() == ("", "")


def test_read_layers_vtp_bad_indices_and_points(tmp_path):
    V, F = _cube()
    p = write_polydata_vtp(tmp_path / "a.vtp", V, F, binary=False)
    text = p.read_text()
    conn = " ".join(map(str, F.reshape(-1)))
    p.write_text(text.replace(conn, conn.replace("7", "8")))
    with pytest.raises(InputError, match=r"Polys: 6 vertex indices outside 0..7 \(first: "):
        read_layers_vtp(p)
    Vn = V.copy()
    Vn[6, 1] = np.nan
    q = write_polydata_vtp(tmp_path / "b.vtp", Vn, F)
    with pytest.raises(InputError, match=r"Points has 1 non-finite values \(first: 6\)"):
        read_layers_vtp(q)


def test_writers_unchanged_bytes(tmp_path):
    # The readers were added beside the writers; the writers' output stays what it was.
    V, F = _cube()
    p = write_polydata_vtp(tmp_path / "c.vtp", V, F, point_data={"t": np.arange(8.0)})
    text = p.read_text()
    assert text.startswith('<?xml version="1.0"?>\n<VTKFile type="PolyData" version="1.0" ')
    assert 'header_type="UInt64"' in text and text.count("<DataArray ") == 4
