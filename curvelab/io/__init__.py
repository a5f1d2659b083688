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

Modules: :mod:`~curvelab.io.read` (model files), :mod:`~curvelab.io.read_own` (our own field
and layer files), :mod:`~curvelab.io.write` (every writer); the atomic helpers live in
:mod:`curvelab.outputs`.
"""

from __future__ import annotations

from curvelab.io.read import (
    SURFACE_EXTENSIONS,
    VOLUME_EXTENSIONS,
    load_model,
    read_surface,
    read_tet,
    read_volume,
)
from curvelab.io.read_own import read_field_vtu, read_layers_vtp
from curvelab.io.write import (
    polydata_xml,
    write_field_vtu,
    write_polydata_vtp,
    write_surface,
    write_tet,
    write_vtm,
)
from curvelab.outputs import _atomic_path, atomic_dir, atomic_write  # noqa: F401 (re-exported)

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
