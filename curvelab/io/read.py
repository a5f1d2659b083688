"""Reading model files (.tet by our own parser, .mesh .msh .vtu .vtk, surfaces) into a TetMesh."""

from __future__ import annotations

import contextlib
import os
import re
import stat
import warnings
from pathlib import Path

import numpy as np

from curvelab.errors import InputError
from curvelab.mesher import MESHERS, tetrahedralize, tetrahedralize_robust
from curvelab.tetmesh import (
    MAX_COORD_MM,
    MAX_TARGET_TETS,
    MIN_EXTENT_MM,
    TetMesh,
    check_face_indices,
    check_scale,
    check_target_tets,
    parse_up,
    validate,
)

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


_PLAIN_FLOAT = b"0123456789.-+eE \n"
_PLAIN_INT = b"0123456789 \n"


def _plain_block(lines: list[str], per_line: int, chars: bytes) -> bytes | None:
    """The lines joined when each holds ``per_line`` tokens of ``chars`` split by single spaces
    (no tabs, no leading, trailing or double spaces); None otherwise."""
    text = "\n".join(lines).encode("ascii", "replace")
    if not lines or b"  " in text or b" \n" in text or b"\n " in text:
        return None
    if text.startswith(b" ") or text.endswith(b" ") or text.translate(None, chars):
        return None
    b = np.frombuffer(text, np.uint8)
    ends = np.r_[np.flatnonzero(b == 10), len(b)]
    spaces = np.searchsorted(np.flatnonzero(b == 32), ends)  # spaces before each line end
    if np.any(np.diff(spaces, prepend=0) != per_line - 1):
        return None
    return text


def _tet_body_plain(lines: list[str], n: int, m: int):
    """``V, T`` of a ``.tet`` body written plainly (as :func:`curvelab.io.write_tet` does: one
    space between tokens, no blank lines, nothing after the tets), parsed in C; None for any
    other layout, which the line-by-line reader then checks and reports."""
    if len(lines) != 2 + n + m or n == 0 or m == 0:
        return None
    vt = _plain_block(lines[2 : 2 + n], 3, _PLAIN_FLOAT)
    tt = _plain_block(lines[2 + n :], 5, _PLAIN_INT)
    if vt is None or tt is None:
        return None
    b = np.frombuffer(tt, np.uint8)
    first = np.r_[0, np.flatnonzero(b == 10) + 1]  # each line starts "4 "
    if np.any(b[first] != ord("4")) or np.any(b[first + 1] != ord(" ")):
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            V = np.fromstring(vt.decode("ascii"), dtype=np.float64, sep=" ")
            T = np.fromstring(tt.decode("ascii"), dtype=np.int64, sep=" ")
        except ValueError:  # a malformed number (numpy 2.x raises where 1.x warned)
            return None
    if V.size != 3 * n or T.size != 5 * m or T.max() == np.iinfo(np.int64).max:
        return None  # a malformed number, or an index past int64 (parsed as its maximum)
    return V.reshape(n, 3), np.ascontiguousarray(T.reshape(m, 5)[:, 1:])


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
    fast = _tet_body_plain(lines, n, m)
    if fast is not None:
        return fast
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
    if V.size == 0:
        raise InputError("no points: the file holds no mesh", src)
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
    check_face_indices(F, len(V), src)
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
    mesher: str = "tetgen",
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
    mesher : str
        ``"tetgen"`` (default; keeps the surface triangles, needs a closed manifold surface
        without self-intersections) or ``"ftetwild"`` (fTetWild: accepts broken surfaces, the
        result lies within 1e-3 x the diagonal of the input surface).

    Raises
    ------
    InputError
        Missing file, folder, empty file, unknown extension, malformed content, unusable mesh,
        a bad ``up``, ``scale`` or ``target_tets``; the message names the file or argument.
    """
    if mesher not in MESHERS:
        raise InputError(f"mesher: expected one of {', '.join(MESHERS)}, got {mesher!r}")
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
        if mesher == "ftetwild":
            V, T = tetrahedralize_robust(
                Vs, Fs, target_tets=target_tets, source=src, max_tets=int(max_tets)
            )
        else:
            V, T = tetrahedralize(
                Vs, Fs, target_tets=target_tets, source=src, max_tets=int(max_tets)
            )
        notes.append(
            f"tetrahedralised {len(Fs)} surface triangles into {len(T)} tets "
            f"({'fTetWild' if mesher == 'ftetwild' else 'TetGen'}"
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
