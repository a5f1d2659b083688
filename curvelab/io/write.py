"""Writing: .tet, surfaces, fields on the tet mesh (.vtu), VTK XML PolyData, ParaView multiblock."""

from __future__ import annotations

import base64
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from curvelab.errors import InputError
from curvelab.io._vtk import VTK_TYPES as _VTK_TYPES
from curvelab.outputs import _atomic_path, atomic_write  # re-exported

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
    parts.append(("%r %r %r\n" * len(V)) % tuple(V.ravel().tolist()))  # one format: 2.5x
    parts.append(("4 %d %d %d %d\n" * len(T)) % tuple(T.ravel().tolist()))  # faster than rows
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


#: zlib level of ``field.vtu``: level 1 compresses a 620k-tet field (64 MB of arrays) in 0.9 s
#: CPU to 39.3 MB, meshio's default level 6 in 2.0 s to 38.9 MB.
VTU_ZLIB_LEVEL = 1
_ZLIB_BLOCK = 32768  # bytes per compressed block (VTK's and meshio's default)


def _compressed_array(name: str, a: np.ndarray, indent: str, pool) -> str:
    """A VTK XML ``DataArray`` of ``a``, zlib-compressed in blocks (UInt64 header)."""
    import zlib

    a = np.ascontiguousarray(a)
    a = a.astype(a.dtype.newbyteorder("<"), copy=False)
    vtype = _VTK_TYPES[f"{a.dtype.kind}{a.dtype.itemsize}"]
    ncomp = "" if a.ndim == 1 else f' NumberOfComponents="{a.shape[1]}"'  # (n,) stays (n,)
    raw = memoryview(a.reshape(-1).view(np.uint8))
    chunks = [raw[i : i + _ZLIB_BLOCK] for i in range(0, len(raw), _ZLIB_BLOCK)]
    blocks = list(pool.map(lambda c: zlib.compress(c, VTU_ZLIB_LEVEL), chunks))
    last = len(raw) - (len(chunks) - 1) * _ZLIB_BLOCK if chunks else 0
    header = np.array([len(blocks), _ZLIB_BLOCK, last, *map(len, blocks)], dtype="<u8")
    body = base64.b64encode(header.tobytes()).decode() + base64.b64encode(b"".join(blocks)).decode()
    return (
        f'{indent}<DataArray type="{vtype}" Name={quoteattr(name)}{ncomp} '
        f'format="binary">{body}</DataArray>\n'
    )


def write_field_vtu(
    path, V, T, point_data: dict | None = None, cell_data: dict | None = None
) -> Path:
    """Write a tet mesh with per-vertex and per-tet arrays as VTK ``.vtu`` (XML, inline binary,
    zlib level :data:`VTU_ZLIB_LEVEL` in 32 KiB blocks, compressed on up to 4 threads).

    Parameters
    ----------
    V : (n,3) float64, T : (m,4) int
    point_data : dict name -> (n,) or (n,k) array, e.g. ``{"phi": phi}``
    cell_data : dict name -> (m,) or (m,k) array, e.g. ``{"H": H}``
    """
    from concurrent.futures import ThreadPoolExecutor

    src = str(path)
    V, T = _check_arrays(V, T, 4, "T", src)
    pdata = _check_data(point_data, len(V), "point_data", src)
    cdata = _check_data(cell_data, len(T), "cell_data", src)
    ind = "        "
    with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool:  # zlib frees the GIL
        arr = lambda name, a: _compressed_array(name, a, ind, pool)  # noqa: E731
        out = [
            '<?xml version="1.0"?>\n',
            '<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" '
            'header_type="UInt64" compressor="vtkZLibDataCompressor">\n',
            "  <UnstructuredGrid>\n",
            f'    <Piece NumberOfPoints="{len(V)}" NumberOfCells="{len(T)}">\n',
            "      <Points>\n",
            arr("Points", V),
            "      </Points>\n",
            "      <Cells>\n",
            arr("connectivity", T.reshape(-1)),
            arr("offsets", np.arange(4, 4 * len(T) + 1, 4, dtype=np.int64)),
            arr("types", np.full(len(T), 10, dtype=np.uint8)),  # VTK_TETRA
            "      </Cells>\n",
        ]
        for tag, data in (("PointData", pdata), ("CellData", cdata)):
            if data:
                out.append(f"      <{tag}>\n")
                out.extend(arr(k, v) for k, v in data.items())
                out.append(f"      </{tag}>\n")
    out += ["    </Piece>\n", "  </UnstructuredGrid>\n", "</VTKFile>\n"]
    return atomic_write(path, "".join(out))


_INT32_MAX = np.iinfo(np.int32).max


def ids_int32(a: np.ndarray) -> np.ndarray:
    """Ids (connectivity, offsets, face and tet indices) as Int32 where every value fits: half
    the bytes to write; other arrays as they are."""
    a = np.asarray(a)
    if a.dtype.kind in "iu" and (a.size == 0 or (a.min() >= 0 and a.max() <= _INT32_MAX)):
        return a.astype(np.int32)
    return a


def _data_array(name: str | None, a: np.ndarray, binary: bool, indent: str) -> list[bytes]:
    """One VTK XML ``DataArray`` as byte pieces. Binary is inline base64 of a UInt64 size header
    and the little-endian values, encoded from one buffer: a layer stack of 800k vertices is
    written without the five copies a str round trip makes."""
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
        buf = np.empty(8 + a.nbytes, np.uint8)
        buf[:8] = np.frombuffer(np.uint64(a.nbytes).astype("<u8").tobytes(), np.uint8)
        buf[8:] = a.reshape(-1).view(np.uint8)
        head = f'{indent}<DataArray {attrs} format="binary">'.encode()
        return [head, base64.b64encode(buf), b"</DataArray>\n"]
    if a.dtype.kind == "f":
        body = " ".join(repr(float(x)) for x in a.ravel().tolist())
    else:
        body = " ".join(str(int(x)) for x in a.ravel().tolist())
    return [f'{indent}<DataArray {attrs} format="ascii">{body}</DataArray>\n'.encode()]


def _polydata_pieces(
    V,
    *,
    polys=None,
    lines=None,
    point_data: dict | None = None,
    cell_data: dict | None = None,
    point_attributes: str = "",
    binary: bool = True,
) -> list[bytes]:
    ind = "        "
    n_polys = 0 if polys is None else len(polys)
    n_lines = 0 if lines is None else len(lines[1])
    out = [
        b'<?xml version="1.0"?>\n',
        b'<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt64">\n',
        b"  <PolyData>\n",
        f'    <Piece NumberOfPoints="{len(V)}" NumberOfVerts="0" NumberOfLines="{n_lines}" '
        f'NumberOfStrips="0" NumberOfPolys="{n_polys}">\n'.encode(),
        b"      <Points>\n",
        *_data_array("Points", V, binary, ind),
        b"      </Points>\n",
    ]
    if lines is not None:
        conn, offs = lines
        out += [b"      <Lines>\n", *_data_array("connectivity", ids_int32(conn), binary, ind)]
        out += [*_data_array("offsets", ids_int32(offs), binary, ind), b"      </Lines>\n"]
    if polys is not None:
        offs = np.arange(3, 3 * n_polys + 1, 3, dtype=np.int64)
        conn = ids_int32(np.asarray(polys).reshape(-1))
        out += [b"      <Polys>\n", *_data_array("connectivity", conn, binary, ind)]
        out += [*_data_array("offsets", ids_int32(offs), binary, ind), b"      </Polys>\n"]
    for tag, data in (("PointData", point_data), ("CellData", cell_data)):
        if data:
            attr = f" {point_attributes}" if tag == "PointData" and point_attributes else ""
            normals = data.get("Normals")
            if not attr and normals is not None and normals.ndim == 2:
                attr = ' Normals="Normals"'
            out.append(f"      <{tag}{attr}>\n".encode())
            for k, v in data.items():
                out += _data_array(k, v, binary, ind)
            out.append(f"      </{tag}>\n".encode())
    out += [b"    </Piece>\n", b"  </PolyData>\n", b"</VTKFile>\n"]
    return out


def polydata_xml(V, **kw) -> str:
    """VTK XML PolyData text of points with triangles (``polys (k,3)``) or polylines
    (``lines = (connectivity (c,), offsets (l,))``), and point/cell arrays (keywords
    ``polys``, ``lines``, ``point_data``, ``cell_data``, ``point_attributes``, ``binary``).

    ``point_attributes``: the PointData tag's attributes (e.g. ``'Vectors="direction"'``); by
    default a 3-component ``Normals`` array is marked as the normals (ParaView shading).
    Binary arrays are inline base64 with a UInt64 size header; ParaView and VTK read both forms.
    Connectivity and offsets are Int32 where they fit.
    """
    return b"".join(_polydata_pieces(V, **kw)).decode("utf-8")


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
    pieces = _polydata_pieces(V, polys=F, point_data=pdata, cell_data=cdata, binary=binary)
    return atomic_write(path, pieces)  # the pieces go to the file as they are, not joined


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
