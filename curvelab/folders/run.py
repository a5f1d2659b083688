"""The run folder: a sliced model, written by ``curvelab slice`` / ``optimize`` / ``plan``.

Layout (format 1)::

    model.tet       the scaled, validated tet mesh the run was computed on
    field.vtu       phi, height, base per vertex; H, grad, weight per tet (ParaView)
    layers.npz      every layer's arrays (read back by the later stages; no pickle)
    layers/         one file per layer (vtp, ply or obj) for other tools
    layers.vtm      ParaView multiblock of layers/ (vtp only)
    layers.vtp      all layers in one file with their index (ParaView, ``curvelab render``)
    summary.json    {"kind": "run", "format": 1, ...}: parameters, model, counts, timings
    .curvelab       marker: this folder was written by curvelab and may be replaced by it

A run folder is self-contained: the later stages read the mesh, the field and the layers from
it and never slice again.
"""

from __future__ import annotations

import json
import platform
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from curvelab import __version__
from curvelab.errors import InputError
from curvelab.folders._common import get, read_npz, read_summary, stamp
from curvelab.layers import Layer
from curvelab.meshops import boundary_loops

__all__ = [
    "KIND",
    "FORMAT",
    "MODEL",
    "FIELD",
    "SUMMARY",
    "LAYERS",
    "LAYER_FORMATS",
    "Run",
    "write_run",
    "read_run",
    "load_run",
    "read_layers",
]

KIND = "run"
FORMAT = 1
MODEL = "model.tet"
FIELD = "field.vtu"
SUMMARY = "summary.json"
LAYERS = "layers.npz"
LAYER_FORMATS = ("vtp", "ply", "obj")


@dataclass(frozen=True, eq=False)
class Run:
    """A run folder read back: ``mesh``, ``field``, ``summary`` and the folder ``path``."""

    path: Path
    mesh: object
    field: object
    summary: dict

    @property
    def layer_height(self) -> float:
        return float(get(self.summary, "params.layer_height", (int, float), 0.5, str(self.path)))

    def layers(self) -> list[Layer]:
        """The run's layers as sliced (from ``layers.npz``)."""
        return read_layers(self.path, self.mesh, self.field, self.layer_height)


# ----------------------------------------------------------------------------------------------
# Writing


def _layer_arrays(layers) -> dict[str, np.ndarray]:
    from curvelab.io.write import ids_int32

    nv = np.array([len(layer.V) for layer in layers], dtype=np.int64)
    nf = np.array([len(layer.F) for layer in layers], dtype=np.int64)
    cat = lambda name, shape, dt: (  # noqa: E731
        np.concatenate([getattr(layer, name) for layer in layers]).astype(dt)
        if layers
        else np.zeros(shape, dt)
    )
    return {
        "index": np.array([layer.index for layer in layers], dtype=np.int64),
        "value": np.array([layer.value for layer in layers], dtype=np.float64),
        "n_vertices": nv,
        "n_faces": nf,
        "V": cat("V", (0, 3), np.float64),
        # ids as Int32 where they fit (read back as int64): 27 % fewer bytes to write at scale
        "F": ids_int32(cat("F", (0, 3), np.int64)),  # per-layer vertex ids
        "normals": cat("normals", (0, 3), np.float64),
        "thickness": cat("thickness", (0,), np.float64),
        "face_tet": ids_int32(cat("face_tet", (0,), np.int64)),
    }


def _write_layer_files(folder: Path, layers, layer_format: str) -> None:
    from curvelab.io import write_polydata_vtp, write_surface, write_vtm

    (folder / "layers").mkdir()
    names = []
    for layer in layers:
        name = f"layers/layer_{layer.index:04d}.{layer_format}"
        data = {"Normals": layer.normals, "thickness": layer.thickness}
        write_surface(folder / name, layer.V, layer.F, point_data=data)
        names.append(name)
    if layer_format == "vtp":
        write_vtm(folder / "layers.vtm", names, names=[f"layer {k}" for k in range(len(names))])
    if not layers:
        return
    # one combined file: every layer with its index, for ParaView and `curvelab render`
    offs = np.cumsum([0] + [layer.n_vertices for layer in layers])
    write_polydata_vtp(
        folder / "layers.vtp",
        np.concatenate([layer.V for layer in layers]),
        np.concatenate([layer.F + o for layer, o in zip(layers, offs, strict=False)]),
        point_data={
            "layer": np.concatenate(
                [np.full(layer.n_vertices, layer.index, np.int32) for layer in layers]
            ),
            "thickness": np.concatenate([layer.thickness for layer in layers]),
            "Normals": np.concatenate([layer.normals for layer in layers]),
        },
    )


def write_run(
    folder, result, *, model_path, layer_format: str = "vtp", extra: dict | None = None
) -> dict:
    """Write a :class:`curvelab.pipeline.SliceResult` into ``folder`` (an empty, usually
    temporary, folder: the caller swaps it into place with :func:`curvelab.outputs.atomic_dir`).

    Returns the summary written to ``summary.json``.
    """
    from curvelab.io import atomic_write, write_field_vtu, write_tet

    if layer_format not in LAYER_FORMATS:
        raise InputError(f"layer-format: expected one of {', '.join(LAYER_FORMATS)}")
    t0 = time.perf_counter()
    mesh, f, layers = result.mesh, result.field, result.layers
    folder = Path(folder)
    base = np.zeros(mesh.n_vertices)
    base[f.base] = 1.0
    jobs = [
        lambda: write_tet(folder / MODEL, mesh.V, mesh.T),
        lambda: write_field_vtu(
            folder / FIELD,
            mesh.V,
            mesh.T,
            point_data={"phi": f.phi, "height": mesh.height, "base": base},
            cell_data={"H": f.H, "grad": f.grad, "weight": f.weight},
        ),
        lambda: np.savez(folder / LAYERS, **_layer_arrays(layers)),
        lambda: _write_layer_files(folder, layers, layer_format),
    ]
    # On two threads: most of a large run's write time is the kernel finding fresh pages for
    # the files (write() releases the GIL), so two files fill at once.
    with ThreadPoolExecutor(max_workers=2) as pool:
        for job in [pool.submit(j) for j in jobs]:
            job.result()
    result.timings["write_s"] = time.perf_counter() - t0
    summary = {
        **stamp(KIND, FORMAT),
        "curvelab": __version__,
        "python": platform.python_version(),
        "method": f.method,
        "params": {k: getattr(result.params, k) for k in result.params.__dataclass_fields__},
        "model": {
            **mesh.stats(),
            "path": str(Path(model_path).resolve()),
            "findings": list(mesh.findings),
        },
        "base_vertex_count": int(len(f.base)),
        "field": {"min": float(f.phi.min()), "max": float(f.phi.max())},
        "layers": {
            "count": len(layers),
            "first_value": layers[0].value if layers else None,
            "last_value": layers[-1].value if layers else None,
            "vertices": int(sum(layer.n_vertices for layer in layers)),
            "triangles": int(sum(len(layer.F) for layer in layers)),
            "boundary_loops": int(sum(len(layer.boundary_loops) for layer in layers)),
            "format": layer_format,
        },
        "thickness": result.thickness_stats(),
        "timings_s": {k: round(v, 4) for k, v in result.timings.items()},
        "files": {
            "model": MODEL,
            "field": FIELD,
            "layers": "layers/",
            "arrays": LAYERS,
            "combined": "layers.vtp",
        },
    }
    if extra:
        summary.update(extra)
    atomic_write(folder / SUMMARY, json.dumps(summary, indent=2))
    return summary


# ----------------------------------------------------------------------------------------------
# Reading


def read_run(run_dir) -> Run:
    """Mesh, field and summary of a run folder (the layers on demand: :meth:`Run.layers`).

    Raises
    ------
    InputError
        When the folder is missing, of another kind or a newer format, or any of its files is
        missing, unreadable, of the wrong type or holds non-finite values.
    """
    from curvelab.field import Field, gradient_operator
    from curvelab.io import read_field_vtu, read_tet
    from curvelab.tetmesh import TetMesh, parse_up

    run = Path(run_dir)
    if not run.is_dir():
        raise InputError(
            "not a run folder (expected a folder written by 'curvelab slice')", str(run)
        )
    for name in (SUMMARY, MODEL, FIELD):
        if not (run / name).is_file():
            raise InputError(f"run folder lacks {name}", str(run))
    summary = read_summary(run / SUMMARY, KIND, FORMAT, what="run folder")
    src = str(run / SUMMARY)
    up = get(summary, "model.up", (str, list), "+z", src)
    scale = get(summary, "model.scale", (int, float), 1.0, src)
    source = get(summary, "model.source", str, MODEL, src)
    method = get(summary, "method", str, "geodesic", src)
    get(summary, "params.layer_height", (int, float), 0.5, src)
    V, T = read_tet(run / MODEL)
    try:
        up_vec = parse_up(up)
    except InputError as exc:
        raise InputError(f"model.up: {exc.detail}", src) from None
    mesh = TetMesh(V=V, T=T, up=up_vec, scale=float(scale), source=source)
    fd = read_field_vtu(run / FIELD, n_vertices=mesh.n_vertices, n_tets=mesh.n_tets)
    pd, cd = fd["point_data"], fd["cell_data"]
    if "phi" not in pd:
        raise InputError("field.vtu has no 'phi' point data matching model.tet", str(run))
    phi = np.asarray(pd["phi"], dtype=float)
    grad = np.asarray(cd["grad"], float) if "grad" in cd else None
    if grad is None or grad.shape != (mesh.n_tets, 3):  # written before grad was stored
        G, _ = gradient_operator(mesh.V, mesh.T)
        grad = (G @ phi).reshape(-1, 3)
    field = Field(
        phi=phi,
        H=np.asarray(cd["H"], float) if "H" in cd else np.zeros((mesh.n_tets, 3)),
        grad=grad,
        method=method,
        base=np.flatnonzero(np.asarray(pd.get("base", np.zeros(len(phi))))).astype(np.int64),
        weight=np.asarray(cd["weight"], float) if "weight" in cd else np.ones(mesh.n_tets),
    )
    return Run(path=run, mesh=mesh, field=field, summary=summary)


def load_run(run_dir):
    """``(mesh, field, summary)`` of a run folder (see :func:`read_run`)."""
    run = read_run(run_dir)
    return run.mesh, run.field, run.summary


def read_layers(run_dir, mesh, field, layer_height: float) -> list[Layer]:
    """The layers stored in ``layers.npz``; a run written before that file existed (format 0)
    is sliced again from its field."""
    path = Path(run_dir) / LAYERS
    if not path.exists():
        from curvelab.pipeline import layers_of

        return layers_of(mesh, field, layer_height)
    need = {"index": 1, "value": 1, "n_vertices": 1, "n_faces": 1, "V": 2, "F": 2}
    need |= {"normals": 2, "thickness": 1, "face_tet": 1}
    a = read_npz(path, need, what="run folder")
    nv, nf = a["n_vertices"], a["n_faces"]
    k = len(a["index"])
    sizes_ok = (
        all(len(a[n]) == k for n in ("value", "n_vertices", "n_faces"))
        and np.all(nv >= 0)
        and np.all(nf >= 0)
        and len(a["V"]) == len(a["normals"]) == len(a["thickness"]) == int(nv.sum())
        and len(a["F"]) == len(a["face_tet"]) == int(nf.sum())
        and a["V"].shape[1:] == (3,)
        and a["F"].shape[1:] == (3,)
    )
    if not sizes_ok:
        raise InputError("layer arrays disagree in length", str(path))
    ov, of = np.r_[0, np.cumsum(nv)], np.r_[0, np.cumsum(nf)]
    layers = []
    for i in range(k):
        F = a["F"][of[i] : of[i + 1]].astype(np.int64)
        if len(F) and (F.min() < 0 or F.max() >= nv[i]):
            raise InputError(f"layer {int(a['index'][i])}: face index out of range", str(path))
        if np.any(a["face_tet"][of[i] : of[i + 1]] >= mesh.n_tets):
            raise InputError(f"layer {int(a['index'][i])}: tet index out of range", str(path))
        layers.append(
            Layer(
                index=int(a["index"][i]),
                value=float(a["value"][i]),
                V=a["V"][ov[i] : ov[i + 1]],
                F=F,
                normals=a["normals"][ov[i] : ov[i + 1]],
                face_tet=a["face_tet"][of[i] : of[i + 1]].astype(np.int64),
                boundary_loops=boundary_loops(F),
                thickness=a["thickness"][ov[i] : ov[i + 1]],
            )
        )
    return layers
