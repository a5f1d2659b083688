"""Shared fixtures: analytic tet grids and the shared real models."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from curvelab.tetmesh import TetMesh, tet_volumes

# Unit cube surface, outward triangles.
CUBE_V = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
    dtype=float,
)
CUBE_F = np.array(
    [
        [0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
        [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7],
    ]
)  # fmt: skip

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
# The table models live in ../shared/data beside the checkout; curvelab itself takes that
# folder from --data or CURVELAB_DATA (the notebooks' kernels inherit it from this process).
os.environ.setdefault("CURVELAB_DATA", str(SHARED))

# Kuhn subdivision of the unit cube into 6 positively oriented tets along the 0-7 diagonal.
_CUBE = np.array(
    [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1], [1, 1, 1]]
)
_KUHN = np.array(
    [[0, 1, 3, 7], [0, 3, 2, 7], [0, 2, 6, 7], [0, 6, 4, 7], [0, 4, 5, 7], [0, 5, 1, 7]]
)


def box_mesh(nx: int, ny: int, nz: int, size=(1.0, 1.0, 1.0), jitter: float = 0.0, seed: int = 0):
    """Structured tet mesh of a box ``[0,sx] x [0,sy] x [0,sz]``, 6 Kuhn tets per cell.

    ``jitter`` moves interior vertices by up to that fraction of a cell (seeded), so tests see
    irregular tets while the box keeps its faces.
    """
    gx, gy, gz = (np.linspace(0, s, k + 1) for s, k in zip(size, (nx, ny, nz), strict=True))
    X, Y, Z = np.meshgrid(gx, gy, gz, indexing="ij")
    V = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)

    def vid(i, j, k):
        return (i * (ny + 1) + j) * (nz + 1) + k

    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    i, j, k = i.ravel(), j.ravel(), k.ravel()
    corners = np.stack([vid(i + a, j + b, k + c) for a, b, c in _CUBE], axis=1)
    T = corners[:, _KUHN].reshape(-1, 4)
    if jitter:
        rng = np.random.default_rng(seed)
        h = np.array(size) / np.array([nx, ny, nz])
        inner = np.all((V > 1e-12) & (V < np.array(size) - 1e-12), axis=1)
        V[inner] += rng.uniform(-jitter, jitter, (inner.sum(), 3)) * h
    vol = tet_volumes(V, T)
    T[vol < 0] = T[vol < 0][:, [0, 2, 1, 3]]
    return V, T.astype(np.int64)


@pytest.fixture
def box():
    return box_mesh


def shared(name: str) -> Path:
    path = SHARED / name
    if not path.exists():
        pytest.fail(f"shared model missing: {path} (tests read ../shared/data beside the repo)")
    return path


@pytest.fixture(scope="session")
def kitten() -> TetMesh:
    import meshio

    from curvelab.tetmesh import parse_up

    m = meshio.read(shared("kitten_tet.mesh"))
    return TetMesh(
        m.points.astype(float),
        m.cells_dict["tetra"].astype(np.int64),
        up=parse_up("+y"),
        source="kitten_tet.mesh",
    )


def box_file(folder: Path, name: str, nx: int, ny: int, nz: int, size) -> Path:
    """A box tet mesh written as ``folder/name`` (.tet)."""
    from curvelab.io import write_tet

    V, T = box_mesh(nx, ny, nz, size=size)
    path = Path(folder) / name
    write_tet(path, V, T)
    return path


@pytest.fixture
def slab(tmp_path) -> Path:
    """A 6 x 6 x 4 mm box as a .tet file (8 planar layers at 0.5 mm)."""
    return box_file(tmp_path, "slab.tet", 3, 3, 8, (6.0, 6.0, 4.0))


def make_toolpath(points, dirs, layer, travel, h=0.5):
    """A :class:`curvelab.toolpath.Toolpath` from plain lists (no extrusion, one island)."""
    from curvelab.toolpath import Toolpath

    n = len(points)
    return Toolpath(
        points=np.asarray(points, float),
        directions=np.asarray(dirs, float),
        thickness=np.full(n, h),
        extrusion=np.zeros(n),
        layer=np.asarray(layer, np.int64),
        island=np.zeros(n, np.int64),
        travel=np.asarray(travel, bool),
    )
