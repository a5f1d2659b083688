"""Mesh input and output: readers, writers and atomic file and folder creation.

Stage contract (DESIGN.md, "input"): a model file becomes a validated :class:`TetMesh`
(``V (n,3) float64`` mm, ``T (m,4) int64`` positively oriented). Volume meshes come from ``.tet``
(own reader), ``.mesh``, ``.msh``, ``.vtu``, ``.vtk`` (meshio); surfaces ``.stl``, ``.obj``,
``.off``, ``.ply`` are tetrahedralised with TetGen. Writers produce ``.tet``, surfaces
(``.ply``, ``.obj``, ``.stl``, ``.vtp``), fields on the tet mesh (``.vtu``) and ParaView
multiblock files (``.vtm``). Every writer is atomic: it writes a temporary file beside the target
and renames it into place, so a failure never leaves a half-written file; :func:`atomic_dir` does
the same for whole output folders.

Run-folder files are read back by :func:`read_field_vtu` (``field.vtu``: per-vertex and per-tet
arrays, lengths and finiteness checked) and :func:`read_layers_vtp` (``layers.vtp`` as
:func:`write_polydata_vtp` writes it, parsed here rather than by VTK so that a damaged file is
one message).

All problems with inputs raise :class:`curvelab.errors.InputError` with a one-line message that
names the file: unopenable names (too long, a NUL byte, not a path), empty, binary, truncated or
corrupt content in every reader (meshio's printing, warnings and exceptions stay inside). At
load, scaled coordinates must stay within ``MAX_COORD_MM`` (1e6 mm) and the model at least
``MIN_EXTENT_MM`` (1e-6 mm) across; ``target_tets`` is bounded by ``max_tets`` (default 5e6).
"""

from __future__ import annotations

import base64
import contextlib
import os
import re
import stat
import warnings
from collections.abc import Sequence
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from curvelab.errors import InputError
from curvelab.outputs import _atomic_path, atomic_dir, atomic_write  # re-exported
from curvelab.tetmesh import (
    MAX_COORD_MM,
    MAX_TARGET_TETS,
    MIN_EXTENT_MM,
    TetMesh,
    check_scale,
    check_target_tets,
    parse_up,
    tetrahedralize,
    validate,
)

__all__ = [
    "VOLUME_EXTENSIONS",
    "SURFACE_EXTENSIONS",
    "atomic_dir",
    "atomic_write",
    "read_tet",
    "write_tet",
    "read_volume",
    "read_surface",
    "load_model",
    "read_field_vtu",
    "read_layers_vtp",
    "write_surface",
    "write_field_vtu",
    "write_polydata_vtp",
    "polydata_xml",
    "write_vtm",
]

VOLUME_EXTENSIONS = (".tet", ".mesh", ".msh", ".vtu", ".vtk")
SURFACE_EXTENSIONS = (".stl", ".obj", ".off", ".ply")
_MESHIO_FORMATS = {
    ".mesh": "medit",
    ".msh": "gmsh",
    ".vtu": "vtu",
    ".vtk": "vtk",
    ".stl": "stl",
    ".ply": "ply",
}


# ----------------------------------------------------------------------------------------------
# Reading


def _one_line(text: str, limit: int = 120) -> str:
    """First line of ``text``, printable characters only, at most ``limit`` characters."""
    lines = str(text).strip().splitlines()
    line = lines[0].strip() if lines else ""
    return "".join(c if c.isprintable() else "?" for c in line)[:limit]


def _input_file(path, what: str = "path") -> Path:
    """Check that ``path`` names an existing, non-empty regular file that can be opened.

    Every problem (a name that is not a path, too long for the file system, missing, a folder,
    unreadable) is one :class:`InputError` naming the file, never an ``OSError``.
    """
    if isinstance(path, bytes):
        path = os.fsdecode(path)
    if not isinstance(path, str | os.PathLike):
        raise InputError(f"{what}: expected a file name, got {type(path).__name__}")
    src = str(path)
    if not src:
        raise InputError(f"{what}: expected a file name, got an empty string")
    p = Path(path)
    try:
        st = p.stat()
    except (FileNotFoundError, NotADirectoryError):
        raise InputError("file not found", src) from None
    except ValueError:  # an embedded NUL byte
        raise InputError("the file name holds a NUL byte", src) from None
    except OSError as exc:  # ENAMETOOLONG, EACCES on a parent folder, ELOOP, ...
        raise InputError(f"cannot open ({exc.strerror or type(exc).__name__})", src) from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError("is a folder, not a mesh file", src)
    if not stat.S_ISREG(st.st_mode):
        raise InputError("is not a regular file", src)
    if st.st_size == 0:
        raise InputError("file is empty", src)
    try:
        with open(p, "rb"):
            pass
    except OSError as exc:
        raise InputError(f"cannot open ({exc.strerror or type(exc).__name__})", src) from None
    return p


def _read_bytes(p: Path, src: str) -> bytes:
    try:
        return p.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror or type(exc).__name__})", src) from None


def _read_text(p: Path, src: str) -> list[str]:
    raw = _read_bytes(p, src)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"not a text file (binary data at byte {exc.start})", src) from None
    if "\0" in text:  # valid UTF-8, but no text format holds NUL bytes
        raise InputError(f"not a text file (binary data at byte {raw.index(0)})", src)
    if not text.strip():
        raise InputError("file has no data (only white space)", src)
    return text.splitlines()


_TET_HEADER = (
    re.compile(r"^\s*(\S+)\s+vert(?:ex|ices|s)?\s*$", re.IGNORECASE),
    re.compile(r"^\s*(\S+)\s+tet(?:s|ra|rahedra|rahedrons)?\s*$", re.IGNORECASE),
)


def _header_count(lines: list[str], k: int, src: str) -> int:
    what = ("vertices", "tets")[k]
    if len(lines) <= k:
        raise InputError(f"line {k + 1}: missing, expected '<count> {what}'", src)
    m = _TET_HEADER[k].match(lines[k])
    if m is None:
        raise InputError(
            f"line {k + 1}: expected '<count> {what}', got {lines[k].strip()[:40]!r}", src
        )
    try:
        n = int(m.group(1))
    except ValueError:
        n = -1
    if n < 0:
        raise InputError(
            f"line {k + 1}: the {what} count {m.group(1)!r} is not a whole number >= 0", src
        )
    return n


def _bad_token(toks, lines_no, conv, what, src) -> InputError:
    """Locate the first token that ``conv`` rejects (slow path, only after a failure)."""
    for t, no in zip(toks, lines_no, strict=True):
        for x in t:
            try:
                conv(x)
            except ValueError:
                return InputError(f"line {no}: {what}, got {x[:30]!r}", src)
    return InputError(f"{what} somewhere in the file", src)


def read_tet(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a ``.tet`` file (the Manchester multi-axis printing format).

    Layout: line 1 ``<N> vertices``, line 2 ``<M> tets``, N lines ``x y z``, M lines
    ``4 i j k l`` (0-based). Blank lines and trailing spaces are allowed.

    Returns
    -------
    V : (N,3) float64, T : (M,4) int64, as stored (not validated; see :func:`load_model`).

    Raises
    ------
    InputError
        Empty or missing file, bad header counts, truncated file, wrong number of values on a
        line, non-numeric tokens, data after the last tet; with the line number.
    """
    p = _input_file(path)
    src = str(path)
    lines = _read_text(p, src)
    n = _header_count(lines, 0, src)
    m = _header_count(lines, 1, src)
    toks, nos = [], []
    for no, line in enumerate(lines[2:], start=3):
        t = line.split()
        if t:
            toks.append(t)
            nos.append(no)
    vt, vn = toks[:n], nos[:n]
    tt, tn = toks[n : n + m], nos[n : n + m]
    lens = np.fromiter(map(len, vt), dtype=np.int64, count=len(vt))
    if np.any(lens != 3):
        i = int(np.flatnonzero(lens != 3)[0])
        hint = " (is the vertices count on line 1 right?)" if lens[i] == 5 else ""
        raise InputError(f"line {vn[i]}: expected 3 coordinates 'x y z', got {lens[i]}{hint}", src)
    lens = np.fromiter(map(len, tt), dtype=np.int64, count=len(tt))
    bad = lens != 5
    if not bad.any():
        bad = np.fromiter((t[0] != "4" for t in tt), dtype=bool, count=len(tt))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        hint = " (is the vertices count on line 1 right?)" if lens[i] == 3 else ""
        raise InputError(
            f"line {tn[i]}: expected a tet '4 i j k l', got {' '.join(tt[i])[:40]!r}{hint}", src
        )
    if len(toks) < n + m:
        got_v = min(len(toks), n)
        raise InputError(
            f"truncated: the header promises {n} vertices and {m} tets but the file ends at "
            f"line {len(lines)} after {got_v} vertices and {len(toks) - got_v} tets",
            src,
        )
    if len(toks) > n + m:
        raise InputError(
            f"line {nos[n + m]}: unexpected data after the {m} tets the header promises "
            "(is the tets count on line 2 too small?)",
            src,
        )
    try:
        V = np.array([x for t in vt for x in t], dtype=np.float64).reshape(n, 3)
    except ValueError:
        raise _bad_token(vt, vn, float, "expected a number", src) from None
    try:
        T = np.array([x for t in tt for x in t[1:]], dtype=np.int64).reshape(m, 4)
    except (ValueError, OverflowError):
        raise _bad_token(
            [t[1:] for t in tt], tn, int, "expected an integer vertex index", src
        ) from None
    return V, T


def _meshio_read(p: Path, src: str, fmt: str | None = None):
    """Read with meshio's reader for the extension (or ``fmt``); any failure is one InputError.

    meshio's printing (rich console on stderr), its warnings and its exceptions stay inside:
    the message keeps at most the first line of a ``ReadError`` (meshio's explanation) and
    otherwise says what kind of damage the parser hit.
    """
    import io as _io

    import meshio

    fmt = fmt or _MESHIO_FORMATS[p.suffix.lower()]
    # The format's own reader raises ReadError; meshio.read would print it and sys.exit(1).
    reader = getattr(meshio, fmt).read
    noise = _io.StringIO()
    try:
        with (
            warnings.catch_warnings(),
            contextlib.redirect_stdout(noise),
            contextlib.redirect_stderr(noise),
            np.errstate(all="ignore"),
        ):
            warnings.simplefilter("ignore")
            return reader(str(p))
    except (Exception, SystemExit) as exc:  # ReadError, ValueError, IndexError, struct.error...
        if isinstance(exc, meshio.ReadError) and _one_line(exc):
            detail = _one_line(exc)
        elif isinstance(exc, MemoryError):
            detail = "its counts need more memory than there is; corrupt header?"
        elif isinstance(exc, KeyError | IndexError | EOFError):
            detail = f"truncated or corrupt: missing data ({type(exc).__name__})"
        else:
            msg = _one_line(exc, 80)
            detail = f"truncated or corrupt: {msg}" if msg else "truncated or corrupt"
        raise InputError(f"cannot read as a {fmt} file ({detail})", src) from None


def _index_block(data, k: int, what: str, src: str) -> np.ndarray:
    """A meshio cell block as ``(c,k)`` int64 (the first ``k`` columns), or InputError."""
    a = np.asarray(data)
    if a.ndim != 2 or a.shape[1] < max(k, 3) or a.dtype.kind not in "iu":
        raise InputError(
            f"{what} cells: expected integer rows of {k}, got {a.dtype} {a.shape}", src
        )
    return a[:, :k].astype(np.int64)


def _points(mesh, src: str) -> np.ndarray:
    V = np.asarray(mesh.points)
    if V.ndim == 2 and V.shape[1] == 2:
        raise InputError("points are 2-D; a tetrahedral mesh needs x y z", src)
    if V.ndim != 2 or V.shape[1] != 3 or V.dtype.kind not in "iuf":
        raise InputError(f"points: expected (n,3) numbers, got {V.dtype} {V.shape}", src)
    return V.astype(np.float64)


def _cell_summary(mesh) -> str:
    found = ", ".join(f"{c.type} x {len(c.data)}" for c in mesh.cells)
    return found or "no cells"


def read_volume(path) -> tuple[np.ndarray, np.ndarray]:
    """Read the tetrahedra of a ``.tet``, ``.mesh``, ``.msh``, ``.vtu`` or ``.vtk`` file.

    Returns ``V (n,3) float64``, ``T (m,4) int64`` as stored (not validated). For quadratic
    ``tetra10`` cells the four corners are taken. Raises :class:`InputError` when the file cannot
    be read or holds no tetrahedra.
    """
    p = _input_file(path)
    src = str(path)
    ext = p.suffix.lower()
    if ext == ".tet":
        return read_tet(path)
    if ext not in VOLUME_EXTENSIONS:
        raise InputError(
            f"not a volume mesh extension {ext or '(none)'!r}; "
            f"expected one of {' '.join(VOLUME_EXTENSIONS)}",
            src,
        )
    mesh = _meshio_read(p, src)
    blocks = [c for c in mesh.cells if c.type in ("tetra", "tetra10")]
    if not blocks:
        raise InputError(f"no tetrahedra in the file (found: {_cell_summary(mesh)})", src)
    V = _points(mesh, src)
    return V, np.concatenate([_index_block(c.data, 4, c.type, src) for c in blocks])


def _polygons_to_triangles(polys: list[list[int]], src: str) -> np.ndarray:
    """Fan-triangulate polygons ``[i, j, k, ...]`` into ``(t,3)`` int64."""
    tris = [(f[0], f[i], f[i + 1]) for f in polys for i in range(1, len(f) - 1)]
    try:
        return np.array(tris, dtype=np.int64).reshape(-1, 3)
    except OverflowError:
        raise InputError("face vertex indices beyond the int64 range", src) from None


def _read_off(p: Path, src: str) -> tuple[np.ndarray, np.ndarray]:
    lines = _read_text(p, src)
    items = []  # (line number, tokens) without comments and blank lines
    for no, line in enumerate(lines, start=1):
        t = line.split("#", 1)[0].split()
        if t:
            items.append((no, t))
    if not items:
        raise InputError("file has no data (only comments and white space)", src)
    head = items[0][1]
    if not head[0].upper().endswith("OFF"):
        raise InputError(f"line {items[0][0]}: expected 'OFF', got {head[0][:20]!r}", src)
    if head[0].upper() != "OFF":
        raise InputError(f"line {items[0][0]}: {head[0]!r} variant is not supported", src)
    rest = head[1:]
    k = 1
    if not rest:
        if len(items) < 2:
            raise InputError("truncated: no 'V F E' counts line after 'OFF'", src)
        rest = items[1][1]
        k = 2
    cno = items[k - 1][0]
    try:
        nv, nf = int(rest[0]), int(rest[1])
        if nv < 0 or nf < 0:
            raise ValueError
    except (ValueError, IndexError):
        raise InputError(
            f"line {cno}: expected counts 'V F E', got {' '.join(rest)[:40]!r}", src
        ) from None
    body = items[k:]
    if len(body) < nv + nf:
        raise InputError(
            f"truncated: the header promises {nv} vertices and {nf} faces, the file has "
            f"{len(body)} data lines",
            src,
        )
    V = np.empty((nv, 3))
    for i, (no, t) in enumerate(body[:nv]):
        try:
            if len(t) < 3:
                raise ValueError
            V[i] = [float(x) for x in t[:3]]
        except ValueError:
            raise InputError(
                f"line {no}: expected a vertex 'x y z', got {' '.join(t)[:40]!r}", src
            ) from None
    polys = []
    for no, t in body[nv : nv + nf]:
        try:
            c = int(t[0])
            f = [int(x) for x in t[1 : 1 + c]]
            if c < 3 or len(f) != c:
                raise ValueError
        except ValueError:
            raise InputError(
                f"line {no}: expected a face 'n i j k ...', got {' '.join(t)[:40]!r}", src
            ) from None
        polys.append(f)
    if len(body) > nv + nf:
        raise InputError(
            f"line {body[nv + nf][0]}: unexpected data after the {nf} faces the header promises",
            src,
        )
    return V, _polygons_to_triangles(polys, src)


def _read_obj(p: Path, src: str) -> tuple[np.ndarray, np.ndarray]:
    lines = _read_text(p, src)
    verts, polys = [], []
    for no, line in enumerate(lines, start=1):
        t = line.split("#", 1)[0].split()
        if not t:
            continue
        if t[0] == "v":
            try:
                if len(t) < 4:
                    raise ValueError
                verts.append([float(x) for x in t[1:4]])
            except ValueError:
                raise InputError(
                    f"line {no}: expected 'v x y z', got {line.strip()[:40]!r}", src
                ) from None
        elif t[0] == "f":
            try:
                f = [int(x.split("/", 1)[0]) for x in t[1:]]
                if len(f) < 3 or 0 in f:
                    raise ValueError
            except ValueError:
                raise InputError(
                    f"line {no}: expected a face 'f i j k ...', got {line.strip()[:40]!r}", src
                ) from None
            n = len(verts)  # negative indices count back from the last vertex read so far
            polys.append([i - 1 if i > 0 else n + i for i in f])
    if not verts or not polys:
        raise InputError(f"no surface: {len(verts)} vertices and {len(polys)} faces", src)
    return np.array(verts, dtype=np.float64), _polygons_to_triangles(polys, src)


def _check_stl(p: Path, src: str) -> None:
    """Binary STL: 80-byte header, uint32 count, 50 bytes per triangle; else it must be ASCII."""
    size = p.stat().st_size
    with open(p, "rb") as f:
        head = f.read(84)
    if len(head) == 84 and 84 + 50 * int(np.frombuffer(head[80:84], "<u4")[0]) == size:
        return
    if head.lstrip()[:5].lower() == b"solid":
        return
    n = int(np.frombuffer(head[80:84], "<u4")[0]) if len(head) == 84 else 0
    raise InputError(
        f"not an STL file: not ASCII ('solid ...') and not binary ({size} bytes, but a binary "
        f"STL with the {n} triangles its header counts has {84 + 50 * n})",
        src,
    )


_PLY_HEADER_MAX = 1 << 20  # bytes; real headers are a few hundred
_PLY_END = re.compile(rb"(?:^|\n)[ \t]*end_header[ \t]*\r?(?:\n|$)")


def _check_ply(p: Path, src: str) -> None:
    """A PLY header must start with ``ply`` and end with an ``end_header`` line.

    meshio's PLY reader skips blank and comment lines with ``while True: readline()``; on a
    header cut short it reads the empty string at end of file forever (a hang, not an error).
    """
    with open(p, "rb") as f:
        head = f.read(_PLY_HEADER_MAX)
    if head.split(b"\n", 1)[0].strip() != b"ply":
        raise InputError("not a PLY file (the first line is not 'ply')", src)
    if _PLY_END.search(head) is None:
        if len(head) < _PLY_HEADER_MAX:
            raise InputError("truncated: the PLY header has no 'end_header' line", src)
        raise InputError(f"no 'end_header' line in the first {_PLY_HEADER_MAX} bytes", src)


def read_surface(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle surface from ``.stl``, ``.obj``, ``.off`` or ``.ply``.

    Polygons are fan-triangulated; exactly coincident vertices (as in STL) are welded.

    Returns
    -------
    V : (n,3) float64, F : (k,3) int64 (not checked; :func:`curvelab.tetmesh.check_surface`
    does that before tetrahedralising).
    """
    p = _input_file(path)
    src = str(path)
    ext = p.suffix.lower()
    if ext == ".off":
        V, F = _read_off(p, src)
    elif ext == ".obj":
        V, F = _read_obj(p, src)
    elif ext in (".stl", ".ply"):
        if ext == ".stl":
            _check_stl(p, src)
        else:
            _check_ply(p, src)
        mesh = _meshio_read(p, src)
        V = _points(mesh, src)
        blocks = []
        for c in mesh.cells:
            if c.type == "triangle":
                blocks.append(_index_block(c.data, 3, c.type, src))
            elif c.type == "quad" or c.type.startswith("polygon"):
                k = np.asarray(c.data).shape[-1] if np.ndim(c.data) == 2 else 3
                blocks.append(
                    _polygons_to_triangles(_index_block(c.data, k, c.type, src).tolist(), src)
                )
        if not blocks:
            raise InputError(f"no triangles in the file (found: {_cell_summary(mesh)})", src)
        F = np.concatenate(blocks)
    else:
        raise InputError(
            f"not a surface extension {ext or '(none)'!r}; "
            f"expected one of {' '.join(SURFACE_EXTENSIONS)}",
            src,
        )
    if len(F) == 0:
        raise InputError("the surface has no faces", src)
    bad = np.any((F < 0) | (F >= len(V)), axis=1)
    if bad.any():
        raise InputError(
            f"surface: {int(bad.sum())} triangles have vertex indices outside 0..{len(V) - 1} "
            f"(first: triangle {int(np.flatnonzero(bad)[0])})",
            src,
        )
    if len(V):
        U, first, inv = np.unique(V, axis=0, return_index=True, return_inverse=True)
        if len(U) < len(V):  # weld, keeping the first occurrence's order
            order = np.argsort(first)
            rank = np.empty_like(order)
            rank[order] = np.arange(len(order))
            V = U[order]
            F = rank[inv.reshape(-1)][F]
    return V, F


def _apply_scale(V: np.ndarray, scale: float, src: str) -> np.ndarray:
    """``V * scale`` (mm) within ``MAX_COORD_MM`` and at least ``MIN_EXTENT_MM`` across.

    Rows that are already non-finite in the file are left for :func:`validate` to report (a file
    problem, not a scale problem); no numpy warning escapes.
    """
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        W = V * scale
        finite = np.all(np.isfinite(V), axis=1)
        if not finite.any():
            return W
        Vf, Wf = V[finite], W[finite]
        big = float(np.abs(Wf).max())  # inf when the product overflowed
        raw_extent = float((Vf.max(0) - Vf.min(0)).max())  # largest side of the bounding box
        extent = float((Wf.max(0) - Wf.min(0)).max())
    if not np.isfinite(big):
        raise InputError(
            f"scale: {scale:g} makes the coordinates overflow (beyond 1e308 mm); the limit is "
            f"{MAX_COORD_MM:g} mm (1 km)",
            src,
        )
    if big > MAX_COORD_MM:
        raise InputError(
            f"scale: {scale:g} makes the coordinates reach {big:.3g} mm, beyond the limit of "
            f"{MAX_COORD_MM:g} mm (1 km); is the model in other units?",
            src,
        )
    if raw_extent > 0 and not extent >= MIN_EXTENT_MM:
        raise InputError(
            f"scale: {scale:g} makes the model {extent:.3g} mm across, below the limit of "
            f"{MIN_EXTENT_MM:g} mm; is the model in other units?",
            src,
        )
    return W


def load_model(
    path,
    *,
    up="+z",
    scale: float = 1.0,
    target_tets: int | None = None,
    max_tets: int = MAX_TARGET_TETS,
) -> TetMesh:
    """Read a model file into a validated :class:`TetMesh`.

    Volume meshes (``.tet .mesh .msh .vtu .vtk``) are read as they are; surfaces
    (``.stl .obj .off .ply``) are tetrahedralised with TetGen (``target_tets`` sets the
    approximate count). Coordinates are multiplied by ``scale`` (the result is in mm).
    ``mesh.source`` is the file name; ``mesh.findings`` lists what validation repaired or
    noticed.

    Parameters
    ----------
    path : str or os.PathLike
    up : str or (3,) array_like
        Build direction, e.g. ``"+y"`` (see :func:`curvelab.tetmesh.parse_up`).
    scale : float
        Factor applied to the file's coordinates, > 0. The scaled model must lie within
        ``MAX_COORD_MM`` (1e6 mm = 1 km) of the origin and be at least ``MIN_EXTENT_MM``
        (1e-6 mm) across.
    target_tets : int, optional
        Approximate tet count when tetrahedralising a surface, 1 .. ``max_tets``; ignored (with
        a finding) for volume meshes.
    max_tets : int
        Bound on work for TetGen (default ``MAX_TARGET_TETS`` = 5e6); raise it explicitly for
        larger meshes.

    Raises
    ------
    InputError
        Missing file, folder, empty file, unknown extension, malformed content, unusable mesh,
        a bad ``up``, ``scale`` or ``target_tets``; the message names the file or argument.
    """
    up_vec = parse_up(up)
    scale = check_scale(scale)
    if isinstance(max_tets, bool) or not isinstance(max_tets, int | np.integer) or max_tets < 1:
        raise InputError(f"max_tets: expected a positive integer, got {repr(max_tets)[:40]}")
    target_tets = check_target_tets(target_tets, int(max_tets))
    p = _input_file(path)
    src = str(path)
    ext = p.suffix.lower()
    notes = []
    if ext in VOLUME_EXTENSIONS:
        V, T = read_volume(path)
        if target_tets is not None:
            notes.append(f"target_tets={target_tets} ignored: {p.name} is already a volume mesh")
        V = _apply_scale(V, scale, src)
    elif ext in SURFACE_EXTENSIONS:
        Vs, Fs = read_surface(path)
        Vs = _apply_scale(Vs, scale, src)
        V, T = tetrahedralize(Vs, Fs, target_tets=target_tets, source=src, max_tets=int(max_tets))
        notes.append(
            f"tetrahedralised {len(Fs)} surface triangles into {len(T)} tets (TetGen"
            + (f", target {target_tets})" if target_tets else ")")
        )
    else:
        raise InputError(
            f"unknown extension {ext or '(none)'!r}; expected a volume mesh "
            f"({' '.join(VOLUME_EXTENSIONS)}) or a closed surface ({' '.join(SURFACE_EXTENSIONS)})",
            src,
        )
    V, T, findings = validate(V, T, source=src)
    mesh = TetMesh(V=V, T=T, up=up_vec, scale=scale, source=p.name)
    mesh._cache["findings"] = tuple(notes + findings)
    return mesh


# ----------------------------------------------------------------------------------------------
# Reading our own output files back (run folders)


def _finite_array(a, name: str, n: int | None, what: str, src: str) -> np.ndarray:
    """``a`` as float64 ``(n,)`` or ``(n,k)``; wrong type, length or non-finite -> InputError."""
    a = np.asarray(a)
    if a.dtype.kind not in "biuf" or a.ndim not in (1, 2):
        raise InputError(f"{name}: expected {what} numbers, got {a.dtype} {a.shape}", src)
    if n is not None and len(a) != n:
        raise InputError(f"{name}: {len(a)} values, expected {n} ({what})", src)
    a = a.astype(np.float64)
    bad = ~np.isfinite(a) if a.ndim == 1 else ~np.all(np.isfinite(a), axis=1)
    if bad.any():
        raise InputError(
            f"{name} has {int(bad.sum())} non-finite values (first: {int(np.flatnonzero(bad)[0])})",
            src,
        )
    return a


def read_field_vtu(path, *, n_vertices: int | None = None, n_tets: int | None = None) -> dict:
    """Read the per-vertex and per-tet arrays of a field file written by :func:`write_field_vtu`.

    Parameters
    ----------
    path : str or os.PathLike
        A VTK ``.vtu`` file (read as vtu whatever its extension).
    n_vertices : int, optional
        Vertex count of the model the field belongs to; the file's points and every point
        array must have this length.
    n_tets : int, optional
        Tet count of the model; the file's cells must be this many tetrahedra, and every cell
        array must have this length.

    Returns
    -------
    dict with ``"point_data"`` (name -> ``(n,)`` or ``(n,k)`` float64) and ``"cell_data"``
    (name -> ``(m,)`` or ``(m,k)`` float64, the cell blocks concatenated).

    Raises
    ------
    InputError
        Missing, empty, unreadable, truncated or corrupt file; cells other than tetrahedra;
        arrays of the wrong length or type; NaN or infinite values, e.g.
        ``"field.vtu: phi has 12 non-finite values (first: 881)"``.
    """
    p = _input_file(path)
    src = str(path)
    mesh = _meshio_read(p, src, "vtu")
    points = _finite_array(mesh.points, "points", n_vertices, "one per vertex", src)
    other = sorted({c.type for c in mesh.cells} - {"tetra"})
    if other:
        raise InputError(f"cells other than tetrahedra ({', '.join(other)})", src)
    m = sum(len(c.data) for c in mesh.cells)
    if n_tets is not None and m != n_tets:
        raise InputError(f"{m} tetrahedra, expected {n_tets} (one per tet of the model)", src)
    point_data = {
        str(k): _finite_array(a, str(k), len(points), "one per vertex", src)
        for k, a in mesh.point_data.items()
    }
    cell_data = {}
    for k, blocks in mesh.cell_data.items():
        if len(blocks) != len(mesh.cells):
            raise InputError(f"{k}: {len(blocks)} blocks for {len(mesh.cells)} cell blocks", src)
        parts = [np.asarray(b) for b in blocks]
        if len({b.shape[1:] for b in parts}) > 1:
            raise InputError(f"{k}: cell blocks of different widths", src)
        a = np.concatenate(parts) if parts else np.zeros(0)
        cell_data[str(k)] = _finite_array(a, str(k), m, "one per tet", src)
    return {"point_data": point_data, "cell_data": cell_data}


_VTK_MAX_COMPONENTS = 1 << 16  # far above any real array (Normals: 3), bounds the header's claim


def _vtp_int(el, attr: str, src: str, default: str | None = None) -> int:
    raw = el.get(attr, default)
    try:
        n = int(raw)
        if n < 0:
            raise ValueError
    except (TypeError, ValueError):
        raise InputError(f"{el.tag} {attr}={_one_line(repr(raw), 40)}: not a count", src) from None
    return n


def _vtp_array(el, n: int, src: str, byte_order: str, header: str) -> np.ndarray:
    """Decode one inline ``<DataArray>`` into ``(n,)`` or ``(n,c)`` after checking its size."""
    name = el.get("Name", el.tag)
    what = f"DataArray {_one_line(name, 40)!r}"
    vtype = el.get("type", "")
    if vtype not in _VTK_DTYPES:
        raise InputError(f"{what}: unsupported type {_one_line(vtype, 20)!r}", src)
    dtype = np.dtype(_VTK_DTYPES[vtype]).newbyteorder(byte_order)
    ncomp = _vtp_int(el, "NumberOfComponents", src, "1")
    if not 1 <= ncomp <= _VTK_MAX_COMPONENTS:
        raise InputError(f"{what}: NumberOfComponents={ncomp} is out of range", src)
    count = n * ncomp
    fmt = el.get("format", "ascii")
    text = el.text or ""
    if fmt == "ascii":
        toks = text.split()
        if len(toks) != count:
            raise InputError(f"{what}: {len(toks)} values, expected {count} (truncated?)", src)
        try:
            a = np.array(toks, dtype=np.float64 if dtype.kind == "f" else np.int64)
        except (ValueError, OverflowError):
            raise InputError(f"{what}: a value is not a number", src) from None
    elif fmt == "binary":
        import binascii

        try:
            raw = base64.b64decode("".join(text.split()), validate=True)
        except (binascii.Error, ValueError):
            raise InputError(f"{what}: corrupt base64 data (truncated?)", src) from None
        hdt = np.dtype(_VTK_DTYPES[header]).newbyteorder(byte_order)
        if len(raw) < hdt.itemsize:
            raise InputError(f"{what}: truncated (no size header)", src)
        nbytes = int(np.frombuffer(raw[: hdt.itemsize], hdt)[0])
        body = raw[hdt.itemsize :]
        if nbytes != len(body):
            raise InputError(
                f"{what}: truncated ({len(body)} bytes, its header says {nbytes})", src
            )
        if nbytes != count * dtype.itemsize:
            raise InputError(
                f"{what}: {nbytes // dtype.itemsize} values, expected {count} (truncated?)", src
            )
        a = np.frombuffer(body, dtype)
    else:
        raise InputError(
            f"{what}: format {_one_line(fmt, 20)!r} is not supported (ascii or inline binary)",
            src,
        )
    a = a.astype(np.float64 if dtype.kind == "f" else np.int64)
    return a if ncomp == 1 else a.reshape(n, ncomp)


def read_layers_vtp(path) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Read a run's ``layers.vtp`` (or any ``.vtp`` as :func:`write_polydata_vtp` writes it).

    One piece; ascii or inline base64, uncompressed, UInt32 or UInt64 size headers, either byte
    order. Sizes are checked against the data before anything is allocated, so a header that
    claims 1e15 points in a small file costs nothing.

    Returns
    -------
    V : (n,3) float64, mm (finite)
    F : (k,3) int64, indices in ``0..n-1`` (polygons are fan-triangulated)
    point_data : dict name -> (n,) or (n,c) float64 (values may be NaN, e.g. a thickness that
        was not computed)

    Raises
    ------
    InputError
        Missing, empty, truncated or corrupt file (not XML, not PolyData, arrays shorter than
        the counts say, bad base64, indices out of range, non-finite points); one line.
    """
    import xml.etree.ElementTree as ET

    p = _input_file(path)
    src = str(path)
    try:
        root = ET.fromstring(_read_bytes(p, src))
    except ET.ParseError as exc:
        raise InputError(f"not a VTK XML file, or truncated ({_one_line(exc, 80)})", src) from None
    if root.tag != "VTKFile" or root.get("type") != "PolyData":
        raise InputError(
            f"not a VTK PolyData file (root {_one_line(root.tag, 30)!r}, "
            f"type {_one_line(str(root.get('type')), 30)!r})",
            src,
        )
    order = {"LittleEndian": "<", "BigEndian": ">"}.get(root.get("byte_order", "LittleEndian"))
    header = root.get("header_type", "UInt32")
    if order is None or header not in ("UInt32", "UInt64"):
        raise InputError("unsupported byte_order or header_type", src)
    if root.get("compressor"):
        raise InputError("compressed data is not supported (write it uncompressed)", src)
    pieces = root.findall("./PolyData/Piece")
    if len(pieces) != 1:
        raise InputError(f"{len(pieces)} pieces, expected 1", src)
    piece = pieces[0]
    n = _vtp_int(piece, "NumberOfPoints", src)
    k = _vtp_int(piece, "NumberOfPolys", src, "0")
    pts = piece.find("./Points/DataArray")
    if pts is None:
        raise InputError("no <Points> array", src)
    V = _vtp_array(pts, n, src, order, header)
    if V.ndim != 2 or V.shape[1] != 3:
        raise InputError(
            f"Points: {pts.get('NumberOfComponents', '1')} components, expected 3", src
        )
    _finite_array(V, "Points", n, "one per point", src)
    arrays = {a.get("Name"): a for a in piece.findall("./Polys/DataArray")}
    if k == 0:
        F = np.zeros((0, 3), dtype=np.int64)
    else:
        if "connectivity" not in arrays or "offsets" not in arrays:
            raise InputError("<Polys> lacks its connectivity or offsets array", src)
        offsets = _vtp_array(arrays["offsets"], k, src, order, header).reshape(-1)
        sizes = np.diff(offsets, prepend=0)
        if np.any(sizes < 3):
            raise InputError(
                f"Polys: {int((sizes < 3).sum())} polygons with fewer than 3 points", src
            )
        conn = _vtp_array(arrays["connectivity"], int(offsets[-1]), src, order, header)
        conn = conn.reshape(-1)
        bad = (conn < 0) | (conn >= n)
        if bad.any():
            raise InputError(
                f"Polys: {int(bad.sum())} vertex indices outside 0..{n - 1} "
                f"(first: {int(np.flatnonzero(bad)[0])})",
                src,
            )
        if np.all(sizes == 3):
            F = conn.reshape(-1, 3)
        else:
            F = _polygons_to_triangles(np.split(conn, offsets[:-1]), src)
    point_data = {}
    for el in piece.findall("./PointData/DataArray"):
        name = el.get("Name")
        if not name:
            raise InputError("a PointData array has no Name", src)
        if name in point_data:
            raise InputError(f"PointData {_one_line(name, 40)!r} appears twice", src)
        point_data[name] = _vtp_array(el, n, src, order, header).astype(np.float64)
    return V, F, point_data


# ----------------------------------------------------------------------------------------------
# Writing


def _check_arrays(V, F, k: int, fname: str, src: str) -> tuple[np.ndarray, np.ndarray]:
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3:
        raise InputError(f"V: expected shape (n,3), got {V.shape}", src)
    if F.size == 0:
        F = F.reshape(0, k)
    if F.ndim != 2 or F.shape[1] != k or F.dtype.kind not in "iu":
        raise InputError(f"{fname}: expected integer shape (m,{k}), got {F.dtype} {F.shape}", src)
    F = F.astype(np.int64)
    if F.size and (F.min() < 0 or F.max() >= len(V)):
        raise InputError(f"{fname}: indices outside 0..{len(V) - 1}", src)
    return V, F


def _check_data(data: dict | None, n: int, what: str, src: str) -> dict[str, np.ndarray]:
    out = {}
    for name, a in (data or {}).items():
        if a is None:  # an optional array that is absent
            continue
        a = np.asarray(a)
        if a.dtype.kind == "b":
            a = a.astype(np.uint8)
        if a.dtype.kind not in "iuf" or a.ndim not in (1, 2) or len(a) != n:
            raise InputError(
                f"{what} {name!r}: expected {n} numbers or rows, got {a.dtype} {a.shape}", src
            )
        out[str(name)] = a
    return out


def write_tet(path, V, T) -> Path:
    """Write ``V (n,3)``, ``T (m,4)`` as a ``.tet`` file (0-based, shortest exact decimals)."""
    src = str(path)
    V, T = _check_arrays(V, T, 4, "T", src)
    parts = [f"{len(V)} vertices\n{len(T)} tets\n"]
    parts.append("".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in V.tolist()))
    parts.append("".join(f"4 {a} {b} {c} {d}\n" for a, b, c, d in T.tolist()))
    return atomic_write(path, "".join(parts))


def _meshio_write(path, mesh, fmt: str, **kw) -> Path:
    import meshio

    with _atomic_path(path) as tmp:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            meshio.write(tmp, mesh, file_format=fmt, **kw)
    return Path(path)


def write_surface(path, V, F, point_data: dict | None = None) -> Path:
    """Write a triangle surface as ``.ply``, ``.obj``, ``.stl`` or ``.vtp`` (by extension).

    ``point_data`` (name -> (n,) or (n,k) array) is kept in ``.vtp`` and ``.ply`` (there a
    (n,k) array becomes columns ``name_0 .. name_{k-1}``); ``.obj`` and ``.stl`` store geometry
    only.
    """
    import meshio

    src = str(path)
    ext = Path(path).suffix.lower()
    if ext == ".vtp":
        return write_polydata_vtp(path, V, F, point_data=point_data)
    V, F = _check_arrays(V, F, 3, "F", src)
    pdata = _check_data(point_data, len(V), "point_data", src)
    if ext == ".ply":
        flat = {}
        for name, a in pdata.items():
            if a.ndim == 1:
                flat[name] = a
            else:
                flat.update({f"{name}_{i}": a[:, i] for i in range(a.shape[1])})
        return _meshio_write(
            path, meshio.Mesh(V, [("triangle", F)], point_data=flat), "ply", binary=True
        )
    if ext == ".stl":
        return _meshio_write(path, meshio.Mesh(V, [("triangle", F)]), "stl", binary=True)
    if ext == ".obj":
        text = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in V.tolist())
        text += "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F.tolist())
        return atomic_write(path, text)
    raise InputError(f"unknown surface extension {ext or '(none)'!r}; use .ply .obj .stl .vtp", src)


def write_field_vtu(
    path, V, T, point_data: dict | None = None, cell_data: dict | None = None
) -> Path:
    """Write a tet mesh with per-vertex and per-tet arrays as VTK ``.vtu`` (meshio, zlib).

    Parameters
    ----------
    V : (n,3) float64, T : (m,4) int
    point_data : dict name -> (n,) or (n,k) array, e.g. ``{"phi": phi}``
    cell_data : dict name -> (m,) or (m,k) array, e.g. ``{"H": H}``
    """
    import meshio

    src = str(path)
    V, T = _check_arrays(V, T, 4, "T", src)
    pdata = _check_data(point_data, len(V), "point_data", src)
    cdata = {k: [v] for k, v in _check_data(cell_data, len(T), "cell_data", src).items()}
    mesh = meshio.Mesh(V, [("tetra", T)], point_data=pdata, cell_data=cdata)
    return _meshio_write(path, mesh, "vtu")


_VTK_TYPES = {
    "f8": "Float64",
    "f4": "Float32",
    "i8": "Int64",
    "i4": "Int32",
    "i2": "Int16",
    "i1": "Int8",
    "u8": "UInt64",
    "u4": "UInt32",
    "u2": "UInt16",
    "u1": "UInt8",
}
_VTK_DTYPES = {v: k for k, v in _VTK_TYPES.items()}  # "Float64" -> "f8", for the reader


def _data_array(name: str | None, a: np.ndarray, binary: bool, indent: str) -> str:
    a = np.ascontiguousarray(a)
    if a.dtype.kind == "f" and a.dtype.itemsize not in (4, 8):
        a = a.astype(np.float64)
    a = a.astype(a.dtype.newbyteorder("<"), copy=False)
    vtype = _VTK_TYPES[f"{a.dtype.kind}{a.dtype.itemsize}"]
    ncomp = 1 if a.ndim == 1 else a.shape[1]
    attrs = f'type="{vtype}"'
    if name is not None:
        attrs += f" Name={quoteattr(name)}"
    attrs += f' NumberOfComponents="{ncomp}"'
    if binary:
        raw = a.tobytes()
        body = base64.b64encode(np.uint64(len(raw)).tobytes() + raw).decode("ascii")
        return f'{indent}<DataArray {attrs} format="binary">{body}</DataArray>\n'
    if a.dtype.kind == "f":
        body = " ".join(repr(float(x)) for x in a.ravel().tolist())
    else:
        body = " ".join(str(int(x)) for x in a.ravel().tolist())
    return f'{indent}<DataArray {attrs} format="ascii">{body}</DataArray>\n'


def polydata_xml(
    V,
    *,
    polys=None,
    lines=None,
    point_data: dict | None = None,
    cell_data: dict | None = None,
    point_attributes: str = "",
    binary: bool = True,
) -> str:
    """VTK XML PolyData text of points with triangles (``polys (k,3)``) or polylines
    (``lines = (connectivity (c,), offsets (l,))``), and point/cell arrays.

    ``point_attributes``: the PointData tag's attributes (e.g. ``'Vectors="direction"'``); by
    default a 3-component ``Normals`` array is marked as the normals (ParaView shading).
    Binary arrays are inline base64 with a UInt64 size header; ParaView and VTK read both forms.
    """
    ind = "        "
    n_polys = 0 if polys is None else len(polys)
    n_lines = 0 if lines is None else len(lines[1])
    out = [
        '<?xml version="1.0"?>\n',
        '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt64">\n',
        "  <PolyData>\n",
        f'    <Piece NumberOfPoints="{len(V)}" NumberOfVerts="0" NumberOfLines="{n_lines}" '
        f'NumberOfStrips="0" NumberOfPolys="{n_polys}">\n',
        "      <Points>\n",
        _data_array("Points", V, binary, ind),
        "      </Points>\n",
    ]
    if lines is not None:
        conn, offs = lines
        out += ["      <Lines>\n", _data_array("connectivity", conn, binary, ind)]
        out += [_data_array("offsets", offs, binary, ind), "      </Lines>\n"]
    if polys is not None:
        offs = np.arange(3, 3 * n_polys + 1, 3, dtype=np.int64)
        out += ["      <Polys>\n", _data_array("connectivity", polys.reshape(-1), binary, ind)]
        out += [_data_array("offsets", offs, binary, ind), "      </Polys>\n"]
    for tag, data in (("PointData", point_data), ("CellData", cell_data)):
        if data:
            attr = f" {point_attributes}" if tag == "PointData" and point_attributes else ""
            normals = data.get("Normals")
            if not attr and normals is not None and normals.ndim == 2:
                attr = ' Normals="Normals"'
            out.append(f"      <{tag}{attr}>\n")
            out.extend(_data_array(k, v, binary, ind) for k, v in data.items())
            out.append(f"      </{tag}>\n")
    out += ["    </Piece>\n", "  </PolyData>\n", "</VTKFile>\n"]
    return "".join(out)


def write_polydata_vtp(
    path,
    V,
    F,
    point_data: dict | None = None,
    cell_data: dict | None = None,
    *,
    binary: bool = True,
) -> Path:
    """Write a triangle surface as VTK XML PolyData (``.vtp``), readable by ParaView and VTK.

    Parameters
    ----------
    V : (n,3) float64, mm; F : (k,3) int (k may be 0)
    point_data : dict name -> (n,) or (n,c) array (e.g. normals, thickness)
    cell_data : dict name -> (k,) or (k,c) array (e.g. face_tet)
    binary : bool
        Inline base64 with a UInt64 size header (default) or plain ascii.
    """
    src = str(path)
    V, F = _check_arrays(V, F, 3, "F", src)
    pdata = _check_data(point_data, len(V), "point_data", src)
    cdata = _check_data(cell_data, len(F), "cell_data", src)
    text = polydata_xml(V, polys=F, point_data=pdata, cell_data=cdata, binary=binary)
    return atomic_write(path, text)


def write_vtm(path, block_files: Sequence, names: Sequence[str] | None = None) -> Path:
    """Write a VTK multiblock file (``.vtm``) that references per-layer files by relative path.

    Parameters
    ----------
    path : the ``.vtm`` file
    block_files : list of paths (``.vtp`` etc.), relative to the ``.vtm``'s folder or absolute
        (then made relative to it)
    names : optional block names (default: the file stems)
    """
    src = str(path)
    base = Path(path).parent
    files = []
    for f in block_files:
        f = Path(f)
        rel = Path(os.path.relpath(f, base)) if f.is_absolute() else f
        files.append(rel.as_posix())
    if names is None:
        names = [Path(f).stem for f in files]
    if len(names) != len(files):
        raise InputError(f"names: {len(names)} names for {len(files)} blocks", src)
    out = [
        '<?xml version="1.0"?>\n',
        '<VTKFile type="vtkMultiBlockDataSet" version="1.0" byte_order="LittleEndian" '
        'header_type="UInt64">\n',
        "  <vtkMultiBlockDataSet>\n",
    ]
    out += [
        f'    <DataSet index="{i}" name={quoteattr(str(nm))} file={quoteattr(f)}/>\n'
        for i, (nm, f) in enumerate(zip(names, files, strict=True))
    ]
    out += ["  </vtkMultiBlockDataSet>\n", "</VTKFile>\n"]
    return atomic_write(path, "".join(out))
