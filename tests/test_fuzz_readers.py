"""Property-based fuzzing of the input side (issue 14): every input gives a valid result or one
:class:`~curvelab.errors.InputError` line, never another exception, a warning or printed text.

Inputs: random bytes in every reader's format, valid-looking ``.tet``/``.off``/``.obj`` text
whose counts, indices and numbers disagree with each other, valid files with random damage
(truncated, bytes flipped, inserted or deleted), NaN injected into field files, edited ``.vtp``
attributes, and random Python objects as API arguments. Deterministic (``derandomize=True``, no
example database) and sized to run in well under 30 s.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import meshio
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import CUBE_F, CUBE_V, box_mesh
from curvelab.errors import InputError
from curvelab.io import (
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
)
from curvelab.tetmesh import MAX_COORD_MM, TetMesh, parse_up

FUZZ = settings(
    max_examples=60,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
EXTENSIONS = [".tet", ".off", ".obj", ".stl", ".ply", ".mesh", ".msh", ".vtu", ".vtk"]


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


def _outcome(call, capfd=None, limit: int = 700):
    """``call()``'s result, or the InputError it raised; anything else fails the test.

    Warnings are errors here (a numpy or meshio warning would reach the user); the InputError
    must be one non-empty printable line, shorter than ``limit``; nothing may be printed.
    """
    if capfd is not None:
        capfd.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            out = call()
        except InputError as e:
            msg = str(e)
            assert msg and msg.isprintable() and len(msg) < limit, repr(msg)
            out = e
    if capfd is not None:
        assert capfd.readouterr() == ("", ""), "a reader printed something"
    return out


def _check_arrays(V, F, k: int) -> None:
    assert isinstance(V, np.ndarray) and V.dtype == np.float64 and V.ndim == 2
    assert V.shape[1] == 3
    assert isinstance(F, np.ndarray) and F.dtype == np.int64 and F.ndim == 2
    assert F.shape[1] == k


def _check_model(mesh) -> None:
    """A :class:`TetMesh` that meets its contract (what load_model promises)."""
    assert isinstance(mesh, TetMesh)
    _check_arrays(mesh.V, mesh.T, 4)
    assert len(mesh.V) and len(mesh.T)
    assert np.all(np.isfinite(mesh.V)) and np.abs(mesh.V).max() <= MAX_COORD_MM
    assert mesh.T.min() >= 0 and mesh.T.max() < len(mesh.V)
    assert np.all(mesh.volumes > 0)
    assert np.linalg.norm(mesh.up) == pytest.approx(1.0)


def _load(path, capfd, **kw):
    out = _outcome(lambda: load_model(path, **kw), capfd, limit=len(str(path)) + 700)
    if not isinstance(out, InputError):
        _check_model(out)
    return out


# ---------------------------------------------------------------------------------------------
# Strategies

TOKEN = st.one_of(
    st.integers(-(10**20), 10**20).map(str),
    st.integers(-3, 12).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(
        ["nan", "inf", "-inf", "4", "3", "0", "-1", "1e308", "1e-320", "1e400", "x", "#", "v",
         "f", "OFF", "vertices", "tets", "1/2/3", "-1//2", "0x10", "1_0", "٣", "+4", "é"]
    ),
    st.text(max_size=4),
)  # fmt: skip
COMMENT = st.sampled_from(["# a comment", "#", "  # 3 1 0", "", "\t"])
LINE = st.lists(TOKEN, max_size=6).map(" ".join) | COMMENT
TEXT = st.lists(LINE, max_size=25).map("\n".join) | st.lists(COMMENT, min_size=1).map("\n".join)
COUNT = st.one_of(st.integers(0, 9), st.integers(-3, 10**15), st.sampled_from(["x", "1.5", ""]))
COORD = st.one_of(
    st.floats(-10, 10, allow_nan=False), st.sampled_from(["nan", "inf", "1e300", "-0", "x"])
)
INDEX = st.one_of(st.integers(-3, 10), st.integers(-(10**20), 10**20))


@st.composite
def mutated(draw, data: bytes) -> bytes:
    """``data`` with 1-4 random edits: truncation, flipped, inserted or deleted bytes."""
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["cut", "flip", "insert", "delete", "set"]))
        i = draw(st.integers(0, max(len(out) - 1, 0)))
        if op == "cut":
            del out[i:]
        elif op == "flip" and out:
            out[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "insert":
            out[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif op == "delete":
            del out[i : i + draw(st.integers(1, 16))]
        elif op == "set" and out:
            out[i] = draw(st.sampled_from(b'0123456789-.e \n<>"/x\x00\xff'))
    return bytes(out)


def _good_file(work: Path, ext: str, ascii: bool = False) -> bytes:
    """A small valid model in each reader's format (bytes, ASCII or binary), checked once."""
    V, T = box_mesh(1, 1, 1, size=(2.0, 3.0, 4.0))
    p = work / f"good{'_ascii' if ascii else ''}{ext}"
    if ext == ".tet":
        write_tet(p, V, T)
    elif ext == ".off":
        body = "".join(f"{x} {y} {z}\n" for x, y, z in CUBE_V)
        body += "".join(f"3 {a} {b} {c}\n" for a, b, c in CUBE_F)
        p.write_text(f"OFF\n# a comment\n8 12 0\n{body}")
    elif ext == ".obj" or (ext in (".stl", ".ply") and not ascii):
        write_surface(p, CUBE_V, CUBE_F)
    elif ext in (".stl", ".ply"):
        meshio.write(p, meshio.Mesh(CUBE_V, [("triangle", CUBE_F)]), binary=False)
    else:
        fmt = {".mesh": "medit", ".msh": "gmsh", ".vtu": "vtu", ".vtk": "vtk"}[ext]
        kw = {".mesh": {}, ".msh": {"binary": not ascii}, ".vtk": {"binary": not ascii}}
        kw[".vtu"] = {"binary": not ascii}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # meshio: "VTK ASCII files are only for debugging"
            meshio.write(p, meshio.Mesh(V, [("tetra", T)]), file_format=fmt, **kw[ext])
    _check_model(load_model(p))
    return p.read_bytes()


VARIANTS = [(ext, False) for ext in EXTENSIONS] + [
    (ext, True) for ext in (".stl", ".ply", ".msh", ".vtu", ".vtk")
]


@pytest.fixture(scope="module")
def good(work) -> dict[tuple[str, bool], bytes]:
    return {(ext, ascii): _good_file(work, ext, ascii) for ext, ascii in VARIANTS}


# ---------------------------------------------------------------------------------------------
# Every reader: random bytes, random text, damaged valid files


@FUZZ
@given(ext=st.sampled_from(EXTENSIONS), data=st.binary(max_size=400))
def test_random_bytes_every_reader(work, capfd, ext, data):
    p = work / f"random{ext}"
    p.write_bytes(data)
    _load(p, capfd)
    reader = read_volume if ext in (".tet", ".mesh", ".msh", ".vtu", ".vtk") else read_surface
    out = _outcome(lambda: reader(p), capfd)
    if not isinstance(out, InputError):
        _check_arrays(*out, 4 if reader is read_volume else 3)


@FUZZ
@given(ext=st.sampled_from(EXTENSIONS), text=TEXT)
def test_random_text_every_reader(work, capfd, ext, text):
    p = work / f"text{ext}"
    p.write_text(text, encoding="utf-8")
    _load(p, capfd)


@settings(FUZZ, max_examples=200)
@given(data=st.data(), variant=st.sampled_from(VARIANTS))
def test_damaged_valid_file_every_reader(work, capfd, good, data, variant):
    p = work / f"damaged{variant[0]}"
    p.write_bytes(data.draw(mutated(good[variant])))
    _load(p, capfd)


# ---------------------------------------------------------------------------------------------
# Valid-looking headers whose counts disagree with the body


@st.composite
def tet_text(draw) -> tuple[str, object, object]:
    nv, nt = draw(COUNT), draw(COUNT)
    rows = []
    for _ in range(draw(st.integers(0, 9))):
        rows.append(
            " ".join(str(draw(COORD)) for _ in range(draw(st.sampled_from([3, 3, 3, 2, 5]))))
        )
    for _ in range(draw(st.integers(0, 6))):
        k = draw(st.sampled_from([4, 4, 4, 3, 5]))
        rows.append(draw(st.sampled_from(["4", "4", "3", "x"])) + "".join(
            f" {draw(INDEX)}" for _ in range(k)
        ))  # fmt: skip
    if draw(st.booleans()):
        rows.insert(draw(st.integers(0, len(rows))), draw(LINE))
    word = draw(st.sampled_from(["vertices", "vertex", "verts", "tets", "tetrahedra", "points"]))
    head = f"{nv} {word}\n{nt} {draw(st.sampled_from(['tets', 'tet', 'vertices', 'cells']))}\n"
    return head + "\n".join(rows) + "\n", nv, nt


@settings(FUZZ, max_examples=120)
@given(case=tet_text())
def test_tet_reader_valid_looking_headers(work, capfd, case):
    text, nv, nt = case
    p = work / "fuzz.tet"
    p.write_text(text)
    out = _outcome(lambda: read_tet(p), capfd)
    if not isinstance(out, InputError):
        V, T = out
        _check_arrays(V, T, 4)
        assert V.shape == (int(nv), 3) and T.shape == (int(nt), 4)  # exactly what the header says
    _load(p, capfd)


@settings(FUZZ, max_examples=80)
@given(data=st.data())
def test_tet_reader_edited_valid_file(work, capfd, good, data):
    """The valid box with one line replaced, a count changed, or a NaN coordinate."""
    lines = good[".tet", False].decode().splitlines()
    i = data.draw(st.integers(0, len(lines) - 1))
    edit = data.draw(st.sampled_from(["line", "count", "nan", "index", "none"]))
    if edit == "line":
        lines[i] = data.draw(LINE)
    elif edit == "count":
        k = data.draw(st.integers(0, 1))
        n = int(lines[k].split()[0]) + data.draw(st.integers(-3, 3) | st.just(10**18))
        lines[k] = f"{n} {lines[k].split()[1]}"
    elif edit == "nan":
        lines[2 + i % 8] = "0 nan 1" if i % 2 else "inf 0 0"
    elif edit == "index":
        lines[-1 - i % 6] = "4 " + " ".join(str(data.draw(INDEX)) for _ in range(4))
    p = work / "edited.tet"
    p.write_text("\n".join(lines) + "\n")
    _load(p, capfd)


@st.composite
def off_text(draw) -> str:
    nv, nf = draw(COUNT), draw(COUNT)
    rows = []
    for _ in range(draw(st.integers(0, 10))):
        rows.append(" ".join(str(draw(COORD)) for _ in range(draw(st.sampled_from([3, 3, 2, 4])))))
    for _ in range(draw(st.integers(0, 14))):
        c = draw(st.sampled_from([3, 3, 3, 4, 2, 0, -1, 10**12]))
        rows.append(f"{c}" + "".join(f" {draw(INDEX)}" for _ in range(draw(st.integers(0, 5)))))
    if draw(st.booleans()):
        rows.insert(draw(st.integers(0, len(rows))), draw(LINE))
    head = draw(st.sampled_from(["OFF\n", "OFF ", "COFF\n", "off\n", "# c\nOFF\n", "OFF\n#\n"]))
    if draw(st.integers(0, 9)) == 0:  # a header and nothing else, or only comments
        return draw(st.sampled_from(["OFF\n", "# OFF\n", "#\n# 8 12 0\n", "OFF # 8 12 0\n"]))
    return f"{head}{nv} {nf} {draw(COUNT)}\n" + "\n".join(rows) + "\n"


@st.composite
def near_cube(draw, kind: str) -> str:
    """The unit cube as ``.off`` or ``.obj`` text with 0-3 entries spoilt (a coordinate, an
    index, a count, a line dropped or added)."""
    V = [[repr(float(x)) for x in row] for row in CUBE_V]
    F = [[int(i) for i in row] for row in CUBE_F]
    counts = [8, 12, 0]
    for _ in range(draw(st.integers(0, 3))):
        what = draw(st.sampled_from(["coord", "index", "count", "drop", "add"]))
        if what == "coord":
            V[draw(st.integers(0, 7))][draw(st.integers(0, 2))] = str(draw(COORD))
        elif what == "index":
            f = F[draw(st.integers(0, len(F) - 1))]
            f[draw(st.integers(0, len(f) - 1))] = draw(INDEX)
        elif what == "count":
            counts[draw(st.integers(0, 2))] += draw(st.integers(-2, 2) | st.just(10**18))
        elif what == "drop" and len(F) > 1:
            del F[draw(st.integers(0, len(F) - 1))]
        elif what == "add":
            F.append([draw(INDEX) for _ in range(draw(st.integers(1, 4)))])
    if kind == "off":
        body = "".join(" ".join(r) + "\n" for r in V)
        body += "".join(f"{len(f)} " + " ".join(map(str, f)) + "\n" for f in F)
        return "OFF\n{} {} {}\n".format(*counts) + body
    body = "".join("v " + " ".join(r) + "\n" for r in V)
    return body + "".join("f " + " ".join(str(i + 1 if i >= 0 else i) for i in f) + "\n" for f in F)


@settings(FUZZ, max_examples=120)
@given(text=off_text() | near_cube("off"))
def test_off_reader_valid_looking_headers(work, capfd, text):
    p = work / "fuzz.off"
    p.write_text(text)
    out = _outcome(lambda: read_surface(p), capfd)
    if not isinstance(out, InputError):
        V, F = out
        _check_arrays(V, F, 3)
        assert len(F) and F.min() >= 0 and F.max() < len(V)
    _load(p, capfd)


@st.composite
def obj_text(draw) -> str:
    rows = []
    for _ in range(draw(st.integers(0, 20))):
        kind = draw(st.sampled_from(["v", "v", "f", "f", "vn", "#", "o", "x"]))
        if kind == "v":
            rows.append("v " + " ".join(str(draw(COORD)) for _ in range(draw(st.integers(0, 4)))))
        elif kind == "f":
            sep = draw(st.sampled_from(["", "/1", "//2", "/"]))
            k = draw(st.integers(0, 5))
            rows.append("f" + "".join(f" {draw(INDEX)}{sep}" for _ in range(k)))
        else:
            rows.append(f"{kind} {draw(LINE)}")
    return "\n".join(rows) + "\n"


@settings(FUZZ, max_examples=120)
@given(text=obj_text() | near_cube("obj"))
def test_obj_reader_random_lines(work, capfd, text):
    p = work / "fuzz.obj"
    p.write_text(text)
    out = _outcome(lambda: read_surface(p), capfd)
    if not isinstance(out, InputError):
        V, F = out
        _check_arrays(V, F, 3)
        assert len(F) and F.min() >= 0 and F.max() < len(V)
    _load(p, capfd)


# ---------------------------------------------------------------------------------------------
# Run-folder files: field.vtu and layers.vtp


@pytest.fixture(scope="module")
def field(work):
    V, T = box_mesh(2, 2, 1)
    p = write_field_vtu(
        work / "field_good.vtu", V, T, point_data={"phi": V[:, 2], "base": V[:, 2] == 0},
        cell_data={"H": np.tile([0.0, 0.0, 1.0], (len(T), 1)), "weight": np.ones(len(T))},
    )  # fmt: skip
    return V, T, p.read_bytes()


def _check_field(out, n: int, m: int) -> None:
    if isinstance(out, InputError):
        return
    assert set(out) == {"point_data", "cell_data"}
    for group, length in (("point_data", n), ("cell_data", m)):
        for a in out[group].values():
            assert a.dtype == np.float64 and a.ndim in (1, 2) and len(a) == length
            assert np.all(np.isfinite(a))


@settings(FUZZ, max_examples=100)
@given(data=st.data())
def test_field_vtu_damaged(work, capfd, field, data):
    V, T, raw = field
    p = work / "field.vtu"
    p.write_bytes(data.draw(mutated(raw)))
    n = data.draw(st.sampled_from([None, len(V), len(V) + 1]))
    m = data.draw(st.sampled_from([None, len(T), 0]))
    _check_field(_outcome(lambda: read_field_vtu(p, n_vertices=n, n_tets=m), capfd), len(V), len(T))


@FUZZ
@given(
    bad=st.lists(st.integers(0, 17), min_size=1, max_size=6, unique=True),
    value=st.sampled_from([np.nan, np.inf, -np.inf]),
)
def test_field_vtu_non_finite_named(work, capfd, bad, value):  # fmt: skip
    V, T = box_mesh(2, 2, 1)
    phi = V[:, 2].copy()
    phi[bad] = value
    p = write_field_vtu(work / "nan.vtu", V, T, point_data={"phi": phi})
    out = _outcome(lambda: read_field_vtu(p, n_vertices=len(V), n_tets=len(T)), capfd)
    assert str(out) == f"{p}: phi has {len(bad)} non-finite values (first: {min(bad)})"


@pytest.fixture(scope="module")
def layers(work):
    V, F = CUBE_V * 2.0, CUBE_F
    data = {"layer": np.repeat([0.0, 1.0], 4), "thickness": np.full(8, 0.5), "Normals": V - 1}
    out = {}
    for binary in (True, False):
        p = work / f"layers_good_{binary}.vtp"
        out[binary] = write_polydata_vtp(p, V, F, point_data=data, binary=binary).read_bytes()
    return out


def _check_layers(out) -> None:
    if isinstance(out, InputError):
        return
    V, F, pd = out
    _check_arrays(V, F, 3)
    assert np.all(np.isfinite(V))
    assert len(F) == 0 or (F.min() >= 0 and F.max() < len(V))
    for a in pd.values():
        assert a.dtype == np.float64 and a.ndim in (1, 2) and len(a) == len(V)


@settings(FUZZ, max_examples=150)
@given(data=st.data(), binary=st.booleans())
def test_layers_vtp_damaged(work, capfd, layers, data, binary):
    p = work / "layers.vtp"
    p.write_bytes(data.draw(mutated(layers[binary])))
    _check_layers(_outcome(lambda: read_layers_vtp(p), capfd))


@settings(FUZZ, max_examples=80)
@given(
    binary=st.booleans(),
    attr=st.sampled_from(
        ["NumberOfPoints", "NumberOfPolys", "NumberOfComponents", "header_type", "type", "format"]
    ),
    value=st.one_of(COUNT.map(str), st.sampled_from(["UInt32", "Int64", "Float32", "ascii"])),
)
def test_layers_vtp_edited_attribute(work, capfd, layers, binary, attr, value):
    text = layers[binary].decode()
    i = text.find(f' {attr}="')
    j = text.index('"', i + len(attr) + 3)
    p = work / "edited.vtp"
    p.write_text(text[: i + len(attr) + 3] + value + text[j:])
    _check_layers(_outcome(lambda: read_layers_vtp(p), capfd))


# ---------------------------------------------------------------------------------------------
# API arguments and file names

ANY = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**400), 10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.lists(st.one_of(st.floats(), st.integers(-5, 5), st.text(max_size=2)), max_size=4),
    st.just(np.array(1.0)),
    st.just(np.array([True, False, True])),
    st.just({"x": 1}),
)


UP = st.sampled_from(["+z", "-y", "x", [1, 1, 0], "1e200,1e200,0", "0 0 -5e-300"])
SCALE = st.sampled_from([1, 0.001, 25.4, np.float32(2.0), 1e5])
TARGET = st.sampled_from([None, 100, 5_000_000, 5_000_001, 1e300])


@settings(FUZZ, max_examples=150)
@given(
    up=UP | ANY | st.lists(st.floats(allow_nan=True), min_size=3, max_size=3),
    scale=SCALE | ANY,
    target=TARGET | ANY,
)
def test_load_model_random_arguments(work, capfd, up, scale, target):
    p = work / "api.tet"
    if not p.exists():
        write_tet(p, *box_mesh(1, 1, 1))
    _load(p, capfd, up=up, scale=scale, target_tets=target)


ARRAY = st.one_of(
    ANY,
    st.lists(st.lists(st.one_of(st.floats(-5, 5), st.integers(-2, 6)), max_size=5), max_size=6),
    st.integers(0, 3).map(lambda k: np.zeros((k, 3), dtype=bool)),
    st.integers(0, 3).map(lambda k: np.full((k, 4), "1")),
    st.just(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=object)),
)
TET_V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])


@settings(FUZZ, max_examples=150)
@given(
    V=st.just(TET_V) | ARRAY,
    T=st.sampled_from([[[0, 1, 2, 3]], [[0, 2, 1, 3]], np.array([[3, 2, 1, 0]], np.uint8)]) | ARRAY,
    scale=SCALE | ANY,
)
def test_from_arrays_random_arguments(V, T, scale):
    out = _outcome(lambda: TetMesh.from_arrays(V, T, scale=scale))
    if not isinstance(out, InputError):
        _check_model(out)


@settings(FUZZ, max_examples=150)
@given(up=ANY | st.text(alphabet="+-xyz0123456789.,e naif", max_size=20))
def test_parse_up_random(up):
    out = _outcome(lambda: parse_up(up))
    if not isinstance(out, InputError):
        assert out.shape == (3,) and out.dtype == np.float64 and np.all(np.isfinite(out))
        assert np.linalg.norm(out) == pytest.approx(1.0)


@FUZZ
@given(
    name=st.text(min_size=1, max_size=40) | st.integers(250, 4200).map(lambda k: "n" * k),
    ext=st.sampled_from(EXTENSIONS + [""]),
)
def test_random_file_names(work, capfd, name, ext):
    folder = work / "names"  # empty: only a name like '../good' reaches a file
    folder.mkdir(exist_ok=True)
    _load(str(folder) + "/" + name + ext, capfd)
