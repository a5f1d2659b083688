"""Malformed input: every kind gives one InputError line that names the file and the problem.

The fixtures are tiny files written to ``tmp_path`` at test time. The CLI-level tests (exit
status 2, no partial output folder) build on these functions.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path

import meshio
import numpy as np
import pytest

from conftest import CUBE_F, CUBE_V, box_mesh
from curvelab.errors import InputError
from curvelab.io import atomic_dir, atomic_write, load_model, write_tet
from curvelab.tetmesh import TetMesh, find_base

GOOD_TET = "4 vertices\n1 tets\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n4 0 1 2 3\n"


def _fails(path, *needles, **kw) -> str:
    """load_model(path) raises one InputError line that starts with the file and has needles."""
    with pytest.raises(InputError) as e:
        load_model(path, **kw)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: "), msg
    for n in needles:
        assert n in msg, msg
    return msg


def _off(path: Path, V, F) -> Path:
    body = "".join(f"{x} {y} {z}\n" for x, y, z in V)
    body += "".join("3 " + " ".join(map(str, f)) + "\n" for f in F)
    path.write_text(f"OFF\n{len(V)} {len(F)} 0\n{body}")
    return path


# 1-2. empty and blank files ------------------------------------------------------------------


@pytest.mark.parametrize("ext", [".tet", ".mesh", ".off", ".stl", ".vtu"])
def test_empty_file(tmp_path, ext):
    p = tmp_path / f"empty{ext}"
    p.write_bytes(b"")
    _fails(p, "file is empty")


def test_blank_file(tmp_path):
    p = tmp_path / "blank.tet"
    p.write_text("  \n\n \t\n")
    _fails(p, "no data")


# 3. unknown extension / no extension ----------------------------------------------------------


@pytest.mark.parametrize("name", ["model.xyz", "model"])
def test_unknown_extension(tmp_path, name):
    p = tmp_path / name
    p.write_text(GOOD_TET)
    _fails(p, "unknown extension", ".tet", ".stl")


# 4. wrong format: content does not match the extension --------------------------------------


def test_wrong_format_off_content_in_tet(tmp_path):
    p = _off(tmp_path / "cube.tet", CUBE_V, CUBE_F)
    _fails(p, "line 1: expected '<count> vertices', got 'OFF'")


def test_wrong_format_binary_tet(tmp_path):
    p = tmp_path / "bin.tet"
    p.write_bytes(b"4 vertices\n\xff\xfe\x00\x01")
    _fails(p, "not a text file")


def test_wrong_format_garbage_mesh(tmp_path, capfd):
    p = tmp_path / "garbage.mesh"
    p.write_text("this is not a medit file\n")
    _fails(p, "cannot read as a medit file (Unknown keyword 'this'.)")
    assert capfd.readouterr() == ("", "")  # meshio's own printing is swallowed


@pytest.mark.parametrize(
    "ext, needle",
    [(".vtu", "cannot read as a vtu"), (".vtk", "cannot read as a vtk"),
     (".msh", "cannot read as a gmsh"), (".ply", "not a PLY file")],
)  # fmt: skip
def test_wrong_format_garbage_meshio(tmp_path, ext, needle):
    p = tmp_path / f"garbage{ext}"
    p.write_bytes(bytes(range(256)) * 2)
    _fails(p, needle)


def test_wrong_format_garbage_stl(tmp_path):
    p = tmp_path / "garbage.stl"
    p.write_bytes(b"\x00\x01" * 50)
    _fails(p, "not an STL file")


def test_ascii_stl_with_no_facets(tmp_path):
    p = tmp_path / "hollow.stl"
    p.write_text("solid x\nendsolid x\n")
    _fails(p, "no points")


def test_wrong_format_off_header(tmp_path):
    p = tmp_path / "bad.off"
    p.write_text("PLY\n3 1 0\n")
    _fails(p, "line 1: expected 'OFF'")


# 5. truncated .tet (and .off) ---------------------------------------------------------------


def test_truncated_tet(tmp_path):
    p = tmp_path / "cut.tet"
    p.write_text(GOOD_TET.rsplit("\n", 2)[0] + "\n")  # the only tet line is gone
    _fails(p, "truncated", "4 vertices and 1 tets", "after 4 vertices and 0 tets")


def test_truncated_tet_in_vertices(tmp_path):
    p = tmp_path / "cut2.tet"
    p.write_text("\n".join(GOOD_TET.splitlines()[:4]))
    _fails(p, "truncated", "after 2 vertices and 0 tets")


def test_truncated_off(tmp_path):
    p = _off(tmp_path / "cut.off", CUBE_V, CUBE_F)
    p.write_text("\n".join(p.read_text().splitlines()[:-3]))
    _fails(p, "truncated", "8 vertices and 12 faces")


# 6. bad counts in the header ----------------------------------------------------------------


@pytest.mark.parametrize(
    "header, needles",
    [
        ("3 vertices\n1 tets\n",
         ["line 6: expected a tet '4 i j k l', got '0 0 1'", "vertices count"]),
        ("5 vertices\n1 tets\n",
         ["line 7: expected 3 coordinates 'x y z', got 5", "vertices count"]),
        ("4 vertices\n0 tets\n", ["line 7: unexpected data after the 0 tets", "tets count"]),
        ("-4 vertices\n1 tets\n", ["line 1: the vertices count '-4' is not a whole number"]),
        ("4.5 vertices\n1 tets\n", ["line 1: the vertices count '4.5'"]),
        ("4 vertices\nmany tets\n", ["line 2: the tets count 'many'"]),
        ("4 vertices\n", ["line 2: expected '<count> tets', got '0 0 0'"]),
    ],
)  # fmt: skip
def test_bad_counts(tmp_path, header, needles):
    p = tmp_path / "counts.tet"
    p.write_text(header + GOOD_TET.split("\n", 2)[2])
    _fails(p, *needles)


def test_bad_off_counts(tmp_path):
    p = tmp_path / "c.off"
    p.write_text("OFF\n8 x 0\n")
    _fails(p, "line 2: expected counts 'V F E'")


# 7. non-numeric tokens ----------------------------------------------------------------------


def test_non_numeric_coordinate(tmp_path):
    p = tmp_path / "nn.tet"
    p.write_text(GOOD_TET.replace("1 0 0\n", "1 zero 0\n"))
    _fails(p, "line 4: expected a number, got 'zero'")


def test_non_integer_index(tmp_path):
    p = tmp_path / "ni.tet"
    p.write_text(GOOD_TET.replace("4 0 1 2 3", "4 0 1 2.0 3"))
    _fails(p, "line 7: expected an integer vertex index, got '2.0'")


def test_non_numeric_off_vertex(tmp_path):
    p = _off(tmp_path / "nn.off", CUBE_V, CUBE_F)
    p.write_text(p.read_text().replace("1.0 1.0 1.0", "1.0 one 1.0"))
    _fails(p, "line 9: expected a vertex 'x y z'")


# 8. NaN coordinate --------------------------------------------------------------------------


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_nan_coordinate(tmp_path, bad):
    p = tmp_path / "nan.tet"
    p.write_text(GOOD_TET.replace("0 1 0\n", f"0 {bad} 0\n"))
    _fails(p, "V: 1 vertices have non-finite coordinates (first: 2)")


def test_nan_coordinate_in_surface(tmp_path):
    V = CUBE_V.copy()
    V[5, 1] = np.nan
    _fails(_off(tmp_path / "nan.off", V, CUBE_F), "surface: 1 vertices have non-finite")


# 9. index out of range ----------------------------------------------------------------------


@pytest.mark.parametrize("tet", ["4 0 1 2 4", "4 -1 1 2 3"])
def test_index_out_of_range(tmp_path, tet):
    p = tmp_path / "range.tet"
    p.write_text(GOOD_TET.replace("4 0 1 2 3", tet))
    _fails(p, "T: 1 tetrahedra have vertex indices outside 0..3 (first: 0,")


def test_index_out_of_range_in_surface(tmp_path):
    p = _off(tmp_path / "range.off", CUBE_V, np.where(CUBE_F == 7, 9, CUBE_F))
    _fails(p, "surface: 4 triangles have vertex indices outside 0..7 (first: triangle 3)")


# 10-11. degenerate tets ---------------------------------------------------------------------


def test_all_tets_degenerate(tmp_path):
    V, T = box_mesh(2, 2, 2)
    V = V.copy()
    V[:, 2] = 0.0  # flattened: every tet has zero volume
    p = write_tet(tmp_path / "flat.tet", V, T)
    _fails(p, f"T: all {len(T)} tetrahedra have zero volume")


def test_some_tets_zero_volume(tmp_path):
    V, T = box_mesh(2, 2, 2)
    T = T.copy()
    T[[7, 30]] = T[[7, 30]][:, [0, 1, 1, 3]]
    p = write_tet(tmp_path / "some.tet", V, T)
    msg = _fails(p)
    assert msg == f"{p}: T: 2 tetrahedra have zero volume (first: 7)"


def test_small_well_shaped_tets_are_not_zero_volume(tmp_path):
    """Flat means flat to round-off for the tet's own size, not small: a 5 um tet (2e-8 mm^3,
    below 1e-12 d^3) on a 20 mm part is kept; a big tet 1e-12 mm thick is refused."""
    from curvelab.tetmesh import validate

    V, T = box_mesh(2, 2, 2, size=(20.0, 20.0, 20.0))
    tiny = np.array([[30, 0, 0], [30.005, 0, 0], [30, 0.005, 0], [30, 0, 0.005]])
    V2, T2 = np.r_[V, tiny], np.r_[T, [np.arange(4) + len(V)]]
    _, T3, notes = validate(V2, T2)
    assert len(T3) == len(T2) and any("components" in n for n in notes)
    flat = np.array([[30, 0, 0], [40, 0, 0], [30, 10, 0], [35, 5, 1e-12]])
    V4, T4 = np.r_[V, flat], np.r_[T, [np.arange(4) + len(V)]]
    with pytest.raises(InputError, match=f"T: 1 tetrahedra have zero volume \\(first: {len(T)}\\)"):
        validate(V4, T4)


# 12. open surface ---------------------------------------------------------------------------


@pytest.mark.parametrize("ext", [".off", ".stl", ".obj"])
def test_open_surface(tmp_path, ext):
    from curvelab.io import write_surface

    p = tmp_path / f"open{ext}"
    if ext == ".off":
        _off(p, CUBE_V, CUBE_F[:-2])  # the x=0 side is missing
    else:
        write_surface(p, CUBE_V, CUBE_F[:-2])
    _fails(p, "surface is open: 4 boundary edges", "(first: ", "meshing_close_holes")


# 13. non-manifold surface -------------------------------------------------------------------


def test_non_manifold_surface(tmp_path):
    # Two cubes sharing one edge: the shared edge (1, 5) is used by four triangles.
    V2 = np.vstack([CUBE_V, CUBE_V + [1.0, -1.0, 0.0]])
    F2 = np.vstack([CUBE_F, CUBE_F + 8])
    _, inv = np.unique(V2, axis=0, return_inverse=True)
    p = _off(tmp_path / "bowtie.off", V2, CUBE_F[:0])  # placeholder, rewritten below
    U = np.unique(V2, axis=0)
    p = _off(p, U, inv.reshape(-1)[F2])
    _fails(p, "surface is not manifold: 1 edges used by more than two triangles", "non-manifold")


def test_self_intersecting_surface(tmp_path):
    V = np.vstack([CUBE_V, CUBE_V + 0.5])  # two closed cubes that cut through each other
    p = _off(tmp_path / "overlap.off", V, np.vstack([CUBE_F, CUBE_F + 8]))
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        _fails(p.name, "TetGen could not tetrahedralise", "self-intersections")
        assert os.getcwd() == str(tmp_path)
    finally:
        os.chdir(cwd)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["overlap.off"]  # no _skipped.*


def test_zero_area_surface_triangle(tmp_path):
    V = np.vstack([CUBE_V, [[0.5, 0.0, 0.0]]])  # midpoint of edge (0, 1)
    F = np.vstack([CUBE_F, [[0, 1, 8]], [[1, 0, 8]]])
    _fails(_off(tmp_path / "sliver.off", V, F), "2 triangles have zero area")


# 14-15. a folder, a missing file ------------------------------------------------------------


def test_directory_instead_of_file(tmp_path):
    d = tmp_path / "model.tet"
    d.mkdir()
    _fails(d, "is a folder, not a mesh file")


def test_missing_file(tmp_path):
    _fails(tmp_path / "nope.mesh", "file not found")


# 16. a volume file with no tetrahedra -------------------------------------------------------


@pytest.mark.parametrize("ext, fmt", [(".mesh", "medit"), (".vtk", "vtk"), (".vtu", "vtu")])
def test_volume_file_without_tetrahedra(tmp_path, ext, fmt):
    p = tmp_path / f"surface_only{ext}"
    meshio.write(p, meshio.Mesh(CUBE_V, [("triangle", CUBE_F)]), file_format=fmt)
    _fails(p, "no tetrahedra in the file (found: triangle x 12)")


# 17. bad options ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"scale": 0.0}, "scale: expected a finite factor > 0"),
        ({"scale": float("nan")}, "scale: expected a finite factor > 0"),
        ({"scale": "2"}, "scale: expected a number"),
        ({"up": "+w"}, "up: expected an axis"),
        ({"target_tets": -5}, "target_tets: expected a positive integer"),
    ],
)
def test_bad_options(tmp_path, kw, needle):
    p = _off(tmp_path / "cube.off", CUBE_V, CUBE_F)
    with pytest.raises(InputError, match=needle.replace("(", r"\(")):
        load_model(p, **kw)


# 18. no base vertices -----------------------------------------------------------------------


def test_no_base_vertices():
    V, T = box_mesh(1, 1, 1)
    mesh = TetMesh(np.vstack([V, [[0.5, 0.5, -3.0]]]), T, source="stray.tet")  # unvalidated
    with pytest.raises(InputError, match=r"^stray.tet: no base vertices"):
        find_base(mesh, tol=0.5)
    with pytest.raises(InputError, match="base_tol"):
        find_base(TetMesh(V, T), tol=-1.0)


# 19. unwritable output folder ---------------------------------------------------------------


def test_output_under_a_regular_file(tmp_path):
    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(InputError, match=r"output folder .*file.txt.* is not"):
        with atomic_dir(f / "run"):
            pytest.fail("the body must not run")
    with pytest.raises(InputError, match=r"output folder .*file.txt.* is not"):
        with atomic_dir(f / "deeper" / "run"):
            pytest.fail("the body must not run")
    with pytest.raises(InputError, match="file.txt"):
        atomic_write(f / "summary.json", "{}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


@pytest.mark.skipif(not Path("/sys").is_dir(), reason="needs Linux /sys")
def test_output_in_a_system_folder():
    # Root may write into a mode-0555 folder, but not into /sys (sysfs refuses new entries).
    with pytest.raises(InputError, match=r"output folder '/sys' is not writable"):
        with atomic_dir("/sys/curvelab-run"):
            pytest.fail("the body must not run")
    assert not Path("/sys/curvelab-run").exists()


def test_output_in_a_read_only_folder():
    # A mode-0555 folder stops everyone but root. When the tests run as root, a forked child
    # drops to the unprivileged user nobody (curvelab is already imported, so it needs no
    # access to the virtual environment) and tries for real: no mock of the refusal.
    base = Path(tempfile.mkdtemp(prefix="curvelab-ro-"))
    try:
        base.chmod(0o755)
        ro = base / "ro"
        ro.mkdir(mode=0o555)
        ro.chmod(0o555)
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:  # child: report the message through the pipe, never return into pytest
            try:
                os.close(r)
                if os.geteuid() == 0:
                    os.setgid(65534)
                    os.setuid(65534)
                try:
                    with atomic_dir(ro / "run"):
                        msg = "the body ran"
                except InputError as e:
                    msg = str(e)
                except BaseException as e:
                    msg = repr(e)
                os.write(w, msg.encode())
            finally:
                os._exit(0)
        os.close(w)
        with os.fdopen(r, "rb") as f:
            msg = f.read().decode()
        os.waitpid(pid, 0)
        assert msg == f"output folder {str(ro)!r} is not writable"
        assert list(ro.iterdir()) == []
    finally:
        (base / "ro").chmod(0o755)
        shutil.rmtree(base)


# 20. issue 14: file names that cannot be opened, readers that must not leak tracebacks ------


def test_off_with_only_a_comment(tmp_path):
    p = tmp_path / "comment.off"
    p.write_text("# just a comment\n")
    _fails(p, "no data (only comments and white space)")


@pytest.mark.parametrize("ext", [".tet", ".off", ".stl", ".vtu"])
def test_file_name_too_long(tmp_path, ext):
    p = tmp_path / ("m" * 300 + ext)
    _fails(p, "cannot open (File name too long)")


@pytest.mark.parametrize(
    "path, needle",
    [
        (None, "path: expected a file name, got NoneType"),
        (3, "path: expected a file name, got int"),
        ("", "path: expected a file name, got an empty string"),
        ("a\0b.tet", "the file name holds a NUL byte"),
    ],
)
def test_path_that_is_not_a_file_name(path, needle):
    with pytest.raises(InputError, match=needle):
        load_model(path)


def test_missing_parent_component_is_not_found(tmp_path):
    f = tmp_path / "file.txt"
    f.write_text("x")
    _fails(f / "model.tet", "file not found")  # ENOTDIR: a file used as a folder


def _valid_model_bytes(tmp_path, ext: str) -> bytes:
    """A small valid model file of each reader's format, as bytes."""
    from curvelab.io import write_surface

    V, T = box_mesh(1, 1, 1)
    p = tmp_path / f"good{ext}"
    if ext == ".tet":
        write_tet(p, V, T)
    elif ext == ".off":
        _off(p, CUBE_V, CUBE_F)
    elif ext in (".obj", ".stl", ".ply"):
        write_surface(p, CUBE_V, CUBE_F)
    else:
        fmt = {".mesh": "medit", ".msh": "gmsh", ".vtu": "vtu", ".vtk": "vtk"}[ext]
        meshio.write(p, meshio.Mesh(V, [("tetra", T)]), file_format=fmt)
    load_model(p)  # the untouched file is good
    return p.read_bytes()


ALL_EXTENSIONS = [".tet", ".off", ".obj", ".stl", ".ply", ".mesh", ".msh", ".vtu", ".vtk"]


@pytest.mark.parametrize("damage", ["empty", "half", "last-third", "garbage", "zeros"])
@pytest.mark.parametrize("ext", ALL_EXTENSIONS)
def test_damaged_file_in_every_reader(tmp_path, capfd, ext, damage):
    good = _valid_model_bytes(tmp_path, ext)
    data = {
        "empty": b"",
        "half": good[: len(good) // 2],
        "last-third": good[: 2 * len(good) // 3],
        "garbage": bytes(np.random.default_rng(len(good)).integers(0, 256, 700, dtype=np.uint8)),
        "zeros": b"\0" * 300,
    }[damage]
    p = tmp_path / f"bad{ext}"
    p.write_bytes(data)
    capfd.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # meshio's warnings must not reach the user either
        msg = _fails(p)
    assert capfd.readouterr() == ("", ""), "a reader printed something"
    assert "Traceback" not in msg and len(msg) < len(str(p)) + 200


# 21. issue 14: bounds on work and on coordinates at model load ------------------------------


@pytest.mark.parametrize(
    "scale, needle",
    [
        (1e9, "scale: 1e+09 makes the coordinates reach 1e+09 mm, beyond the limit of 1e+06 mm"),
        (1e300, "scale: 1e+300 makes the coordinates reach 1e+300 mm"),
        (1e308, "scale: 1e+308 makes the coordinates reach 1e+308 mm"),
        (1e-300, "scale: 1e-300 makes the model 1e-300 mm across, below the limit of 1e-06 mm"),
        (1e-7, "scale: 1e-07 makes the model 1e-07 mm across"),
    ],
)
@pytest.mark.parametrize("ext", [".tet", ".off"])
def test_scale_out_of_bounds(tmp_path, capfd, scale, needle, ext):
    p = tmp_path / f"cube{ext}"
    if ext == ".tet":
        write_tet(p, *box_mesh(1, 1, 1))
    else:
        _off(p, CUBE_V, CUBE_F)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy overflow/underflow warnings
        _fails(p, needle, scale=scale)
    assert capfd.readouterr() == ("", "")


def test_scale_bound_applies_to_the_file_too(tmp_path):
    V, T = box_mesh(1, 1, 1)
    p = write_tet(tmp_path / "km.tet", V * 2e6, T)
    _fails(p, "scale: 1 makes the coordinates reach 2e+06 mm", "other units")
    assert load_model(p, scale=1e-3).bbox_diagonal() == pytest.approx(2e3 * np.sqrt(3))


def test_scale_does_not_hide_non_finite_coordinates(tmp_path):
    p = tmp_path / "nan.tet"
    p.write_text(GOOD_TET.replace("0 1 0\n", "0 nan 0\n"))
    _fails(p, "V: 1 vertices have non-finite coordinates (first: 2)", scale=10.0)


def test_scale_overflow(tmp_path, capfd):
    V, T = box_mesh(1, 1, 1)
    p = write_tet(tmp_path / "m.tet", V * 1000.0, T)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _fails(p, "scale: 1e+306 makes the coordinates overflow", scale=1e306)
    assert capfd.readouterr() == ("", "")


def test_target_tets_limit(tmp_path):
    from curvelab.tetmesh import MAX_TARGET_TETS

    p = _off(tmp_path / "cube.off", CUBE_V, CUBE_F)
    with pytest.raises(
        InputError, match=f"target_tets: 6000000 is above the limit of {MAX_TARGET_TETS}"
    ):
        load_model(p, target_tets=6_000_000)  # refused before TetGen runs
    with pytest.raises(InputError, match="target_tets: 200 is above the limit of 100"):
        load_model(p, target_tets=200, max_tets=100)
    mesh = load_model(p, target_tets=200, max_tets=1000)  # the limit raised explicitly
    assert 100 < mesh.n_tets < 400
    with pytest.raises(InputError, match="max_tets: expected a positive integer"):
        load_model(p, max_tets=0)


def test_max_volume_bounded_by_the_tet_limit():
    from curvelab.mesher import tetrahedralize

    with pytest.raises(InputError, match=r"max_volume: 1e-09 would need about 1e\+09 tetrahedra"):
        tetrahedralize(CUBE_V, CUBE_F, max_volume=1e-9)


# 22. issue 14: API arguments of the wrong type ----------------------------------------------


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"target_tets": "x"}, "target_tets: expected a positive integer, got 'x'"),
        ({"target_tets": 2.5}, "target_tets: expected a positive integer"),
        ({"target_tets": True}, "target_tets: expected a positive integer"),
        ({"target_tets": float("inf")}, "target_tets: expected a positive integer"),
        ({"scale": "x"}, "scale: expected a number, got 'x'"),
        ({"scale": True}, "scale: expected a number"),
        ({"scale": None}, "scale: expected a number"),
        ({"scale": 10**400}, "scale: expected a finite factor > 0"),
        ({"up": None}, "up: "),
        ({"up": [True, False, False]}, "up: expected real coordinates, got bool"),
        ({"up": "1e200,1e200"}, "up: expected 3 components, got 2"),
    ],
)
def test_bad_option_types_on_a_volume_mesh(tmp_path, kw, needle):
    p = write_tet(tmp_path / "box.tet", *box_mesh(1, 1, 1))  # target_tets is checked even here
    with pytest.raises(InputError, match=needle.replace("(", r"\(").replace("+", r"\+")):
        load_model(p, **kw)


TET_V = [[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]


@pytest.mark.parametrize(
    "V, T, kw, needle",
    [
        ([[0, 0, 0], [1, 0]], [[0, 1, 2, 3]], {}, "V: expected a rectangular array"),
        (TET_V, [[0, 1, 2, 3], [0, 1]], {}, "T: expected a rectangular array"),
        (None, [[0, 1, 2, 3]], {}, "V: expected real coordinates, got objects"),
        (TET_V, None, {}, "T: expected integer vertex indices, got objects"),
        (np.ones((4, 3), bool), [[0, 1, 2, 3]], {}, "V: expected real coordinates, got bool"),
        (TET_V, np.ones((1, 4), bool), {}, "T: expected integer vertex indices, got bool"),
        (np.array(TET_V, dtype=object), [[0, 1, 2, 3]], {}, None),  # numbers in objects: fine
        (np.array([[0, "a", 0]] * 4, dtype=object), [[0, 1, 2, 3]], {}, "got strings"),
        (TET_V, np.array([[0, 1, 2, 3.5]], dtype=object), {}, "T: 1 indices are not integers"),
        (np.float64(1.0), [[0, 1, 2, 3]], {}, r"V: expected shape \(n,3\), got \(\)"),
        (TET_V, np.int64(3), {}, r"T: expected shape \(m,4\), got \(\)"),
        (TET_V, [[0, 1, 2, 3]], {"scale": "x"}, "scale: expected a number"),
        (TET_V, [[0, 1, 2, 3]], {"up": "1e200,1e200,0"}, None),
        (TET_V, [[0, 1, 2, 3]], {"up": [0, 0, 0]}, "up: the build direction is the zero vector"),
        (np.array(TET_V) * 1e7, [[0, 1, 2, 3]], {}, "V: coordinates reach 1e+07 mm"),
    ],
)  # fmt: skip
def test_from_arrays_bad_arguments(V, T, kw, needle):
    if needle is None:
        mesh = TetMesh.from_arrays(V, T, **kw)
        assert mesh.V.dtype == np.float64 and mesh.T.dtype == np.int64
        assert np.all(np.isfinite(mesh.up)) and np.linalg.norm(mesh.up) == pytest.approx(1.0)
        return
    with pytest.raises(InputError, match=re.escape(needle) if "+" in needle else needle):
        TetMesh.from_arrays(V, T, **kw)


@pytest.mark.parametrize("ext", [".obj", ".off"])
def test_face_index_beyond_int64(tmp_path, ext):
    # Found by tests/test_fuzz_readers.py: an index past int64 overflowed numpy (OverflowError).
    p = tmp_path / f"huge{ext}"
    if ext == ".obj":
        body = "".join(f"v {x} {y} {z}\n" for x, y, z in CUBE_V)
        p.write_text(body + "f 1 2 3\nf 1 1 9223372036854775809\n")
    else:
        _off(p, CUBE_V, CUBE_F)
        p.write_text(p.read_text().replace("3 0 2 1\n", "3 0 2 99999999999999999999\n"))
    _fails(p, "face vertex indices beyond the int64 range")


def test_ply_header_cut_short_does_not_hang(tmp_path):
    # meshio's PLY reader loops forever at end of file inside the header; checked first here.
    from curvelab.io import write_surface

    p = write_surface(tmp_path / "cut.ply", CUBE_V, CUBE_F)
    data = p.read_bytes()
    p.write_bytes(data[: data.index(b"element face")])
    _fails(p, "truncated: the PLY header has no 'end_header' line")
    p.write_bytes(data.replace(b"end_header", b"comment end_header"))
    _fails(p, "truncated: the PLY header has no 'end_header' line")
    p.write_bytes(b"plx\n" + data[4:])
    _fails(p, "not a PLY file")


def test_tetgen_crash_is_one_error_not_an_abort(tmp_path):
    # A cube with one corner pulled through the opposite face: on this surface TetGen corrupts
    # its heap ("free(): invalid next size", SIGABRT). It runs in a forked child, so the caller
    # gets one InputError and goes on; checked in a fresh interpreter, whose exit status shows
    # an abort that a crash at exit would otherwise hide.
    import subprocess
    import sys

    V = CUBE_V.copy()
    V[5] = [1.0, 30.0, 1.0]
    p = _off(tmp_path / "pulled.off", V, CUBE_F)
    code = (
        "from curvelab.errors import InputError\n"
        "from curvelab.io import load_model\n"
        "try:\n"
        f"    load_model({str(p)!r})\n"
        "except InputError as e:\n"
        "    print(e)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-500:]
    assert r.stderr == ""
    assert r.stdout.startswith(f"{p}: TetGen could not tetrahedralise the surface (")
    assert "self-intersections" in r.stdout and r.stdout.count("\n") == 1
