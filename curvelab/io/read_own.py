"""Reading curvelab's own output files back: the field (.vtu) and the layer stack (.vtp)."""

from __future__ import annotations

import base64

import numpy as np

from curvelab.errors import InputError
from curvelab.io._vtk import VTK_DTYPES as _VTK_DTYPES
from curvelab.io.read import (
    _input_file,
    _meshio_read,
    _one_line,
    _polygons_to_triangles,
    _read_bytes,
)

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
