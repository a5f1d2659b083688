"""Reruns of the paper's Table 1 (Planar / Geodesic / RBF) and Table 2 (N_B ranges).

Stage contract: takes the shared models (a data folder, :func:`data_root`) and a mode; gives
plain rows (dicts of numbers) for Table 1 (``V_O``, ``V_U``, ``VE`` per method) and Table 2 (the
same for RBF runs with ``N_B`` in 2–3, 4–6, 8–10), and renders them as Markdown and CSV. Every
number in the rows comes from the full metric (``curvelab.metrics.evaluate_layers`` on the sliced
layers), never from the in-loop estimate.

Models (``MODELS``): the kitten (``kitten_tet.mesh``, +y), the genus-2 yoga figure
(``YogaNew_genus2.tet``, +y) and the genus-3 plate (``3holes_genus3.off`` x 100, tetrahedralised,
up +y: it stands upright on its long edge, so its three holes run horizontally and their ceilings
are overhangs that the curved layers must get round; lying flat (+z) its holes are vertical and
the planar slicing has nothing to fix).

Modes:

* ``quick`` (tests): each model scaled by 0.3, its surface decimated to ~1000 triangles and
  re-tetrahedralised (~3000 tets), layers 0.8 mm apart and measured as sliced (no remeshing),
  a GA of 16 x 6 per N_B range, 24 designs re-scored by the (cheap, unremeshed) full metric
  (8 x 3 and 6 sufficed for the single-solve heat field; against the refined geodesic field
  smaller budgets missed one of the nine orderings: the 2-genus part at 12 x 5 / 8, 16 x 6 / 8,
  16 x 8 / 12 and 24 x 8 / 8, the kitten's V_O at 16 x 6 / 12). It exercises the whole path in
  about a minute; its numbers are not results.
* ``full`` (the real run): the models as stored (3holes at ~60k tets), remeshed layers,
  NSGA-II 40 x 25 per N_B range, 96 designs sliced and 24 re-scored by the full metric
  (:func:`curvelab.choice.choose_by_full_metric`; the geodesic field when none is at least
  as good, so an RBF row is never worse than the geodesic one on VE and thickness).

Table 2 runs the N_B ranges in increasing order, nested: each larger range is seeded with the
design chosen for the smaller one, padded with centres whose kernel weights are zero (their
values are the smaller design's interpolant there, never clipped: :func:`pad_design`), which is
the same field. The padded design competes in the range's full-metric choice (rerank > 0, both
modes), which takes the best by :func:`curvelab.choice.full_choice_key`, so a larger range never
reports a worse choice key than the smaller one (tier, then the common gain as a fraction of
the margins, then ``VE / VE_geo + V_U / V_U_geo``): Table 2 prints both numbers per range and
whether the key is monotone. Table 1's RBF
column is the 8–10 run.
"""

from __future__ import annotations

import csv
import io as _io
import logging
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from curvelab.errors import InputError
from curvelab.meshops import unique_ids
from curvelab.tetmesh import TetMesh

__all__ = [
    "DATA_ENV",
    "data_root",
    "ModelSpec",
    "MODELS",
    "NB_RANGES",
    "PAPER_TABLE1",
    "PAPER_TABLE2",
    "TableConfig",
    "table_config",
    "load_table_model",
    "coarsen",
    "pad_design",
    "run_model",
    "run_tables",
    "to_markdown",
    "to_csv",
]

log = logging.getLogger(__name__)
DATA_ENV = "CURVELAB_DATA"  # environment variable naming the folder of the table models
NB_RANGES = ((2, 3), (4, 6), (8, 10))  # paper Table 2
MONOTONE_RTOL = 1e-9  # Table 2: a choice key this fraction worse (round-off) is still monotone
#: The paper's Table 1 (its own meshes): per model and method (V_O, V_U, VE mm^3); planar V_U
#: is not given. Nintendo is not available to this project (DESIGN.md "Data").
PAPER_TABLE1 = {
    "Kitten": {"planar": (435, None, 5.89), "geodesic": (115, 1539, 3.42), "rbf": (86, 900, 2.21)},
    "2-genus": {"planar": (580, None, 6.2), "geodesic": (302, 1150, 4.3), "rbf": (166, 592, 3.8)},
    "3-genus": {"planar": (289, None, 4.12), "geodesic": (153, 1473, 1.8), "rbf": (81, 837, 1.05)},
}
#: The paper's Table 2: per model, (V_O, V_U, VE) for N_B in 2–3, 4–6, 8–10.
PAPER_TABLE2 = {
    "Kitten": ((102, 979, 2.32), (98, 941, 2.29), (86, 900, 2.11)),
    "2-genus": ((252, 744, 5.9), (210, 682, 5.06), (166, 592, 3.8)),
    "3-genus": ((123, 993, 1.58), (112, 941, 1.45), (81, 837, 1.05)),
}


@dataclass(frozen=True, kw_only=True)
class ModelSpec:
    """One table model: file, build direction, scale, tet target (surfaces only)."""

    name: str
    file: str
    up: str
    scale: float = 1.0
    target_tets: int | None = None
    label: str = ""


MODELS = {
    "kitten": ModelSpec(name="kitten", file="kitten_tet.mesh", up="+y", label="Kitten"),
    "genus2": ModelSpec(name="genus2", file="YogaNew_genus2.tet", up="+y", label="2-genus"),
    "genus3": ModelSpec(
        name="genus3",
        file="3holes_genus3.off",
        up="+y",
        scale=100.0,
        target_tets=60000,
        label="3-genus",
    ),  # fmt: skip
}


@dataclass(frozen=True, kw_only=True)
class TableConfig:
    """Settings of one table run (see the module notes for the two modes)."""

    quick: bool
    pop_size: int
    n_gen: int
    rerank: int
    screen: int | None = None  # designs sliced before the full metric (None: 4 x rerank)
    layer_height: float = 0.5  # mm (quick mode: 0.8)
    quick_scale: float = 0.3
    quick_faces: int = 1000
    quick_tets: int = 3000
    workers: int = 1
    seed: int = 0


def data_root(data=None) -> Path:
    """The folder holding the table models.

    Parameters
    ----------
    data : str or os.PathLike, optional
        The folder (``curvelab tables --data DIR``). Without it: the environment variable
        ``CURVELAB_DATA``; without either, an error says to give one.

    Raises
    ------
    InputError
        When the folder given does not exist, or none is given and there is no default.
    """
    if data is None:
        data = os.environ.get(DATA_ENV) or None
        src = DATA_ENV
    else:
        src = "--data"
    if data is None:
        raise InputError(f"table models: no data folder; pass --data DIR or set {DATA_ENV}")
    path = Path(data)
    if not path.is_dir():
        raise InputError(f"{src}: {str(path)!r} is not a folder")
    return path


def table_config(quick: bool, **kw) -> TableConfig:
    if quick:
        base = TableConfig(quick=True, pop_size=16, n_gen=6, rerank=24, screen=0, layer_height=0.8)
    else:
        base = TableConfig(quick=False, pop_size=40, n_gen=25, rerank=24)
    return replace(base, **kw)


def _decimated_tets(V, F, *, faces: int, tets: int, up, scale_rec: float, source: str):
    import pymeshlab

    from curvelab.mesher import tetrahedralize
    from curvelab.tetmesh import validate

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(V, float), np.asarray(F, np.int32)))
    if len(F) > faces:
        ms.meshing_decimation_quadric_edge_collapse(
            targetfacenum=int(faces), preservetopology=True, preservenormal=True, qualitythr=0.5
        )
    m = ms.current_mesh()
    Vt, Tt = tetrahedralize(m.vertex_matrix(), m.face_matrix(), target_tets=tets, source=source)
    Vt, Tt, _ = validate(Vt, Tt, source=source)
    return TetMesh(V=Vt, T=Tt, up=up, scale=scale_rec, source=source)


def coarsen(mesh: TetMesh, *, scale: float, faces: int, tets: int) -> TetMesh:
    """A coarse copy of ``mesh``: its surface scaled, decimated (quadric edge collapse, genus
    kept) to about ``faces`` triangles and re-tetrahedralised to about ``tets`` tets."""
    F = mesh.boundary_faces
    used = unique_ids(F)
    remap = np.full(mesh.n_vertices, -1)
    remap[used] = np.arange(len(used))
    return _decimated_tets(
        mesh.V[used] * scale, remap[F], faces=faces, tets=tets, up=mesh.up,
        scale_rec=mesh.scale * scale, source=mesh.source,
    )  # fmt: skip


def load_table_model(
    spec: ModelSpec, *, quick: bool, cfg: TableConfig | None = None, data=None
) -> TetMesh:
    """The mesh a table row is computed on (coarse in quick mode); ``data``: the folder of the
    table models (:func:`data_root`)."""
    from curvelab.io import SURFACE_EXTENSIONS, load_model, read_surface
    from curvelab.tetmesh import parse_up

    path = data_root(data) / spec.file
    if not path.is_file():
        raise InputError(f"table model missing: {str(path)!r}")
    if not quick:
        return load_model(path, up=spec.up, scale=spec.scale, target_tets=spec.target_tets)
    cfg = cfg or table_config(True)
    if path.suffix.lower() in SURFACE_EXTENSIONS:  # decimate the surface, tetrahedralise once
        V, F = read_surface(path)
        s = spec.scale * cfg.quick_scale
        return _decimated_tets(
            V * s, F, faces=cfg.quick_faces, tets=cfg.quick_tets, up=parse_up(spec.up),
            scale_rec=s, source=path.name,
        )  # fmt: skip
    mesh = load_model(path, up=spec.up, scale=spec.scale)
    return coarsen(mesh, scale=cfg.quick_scale, faces=cfg.quick_faces, tets=cfg.quick_tets)


def pad_design(ev, design, k: int, rng: np.random.Generator):
    """``design`` with ``k - N_B`` extra centres at random tet centroids whose values are the
    design's own interpolant there (unclamped), so the field does not change: the old
    interpolant lies in the span of the new kernels and meets the new interpolation conditions,
    so by uniqueness it is the new interpolant (each new centre's kernel weight is zero; seeding
    larger N_B runs). The new centres are drawn among the tets where the interpolant lies within
    the GA's value bounds (a value clipped to them would change the field), and off the design's
    own centres; only when too few such tets exist do the others fill up, clipped."""
    from curvelab.rbf import RBFDesign, weight_field

    extra = k - design.n_centres
    if extra <= 0:
        return design
    rbf = replace(ev.params.rbf, nb_max=max(k, ev.params.rbf.nb_max))
    R = weight_field(ev.mesh, replace(design, scale=1.0), rbf, check_inside=False, raw=True)
    inside = (R >= rbf.r_min) & (R <= rbf.r_max)
    inside[ev._tree.query(design.centres)[1]] = False  # not on a centre already
    tets = rng.choice(ev.mesh.n_tets, size=extra, replace=False)
    bad = ~inside[tets]
    if bad.any():  # redrawn among the tets left inside the bounds (the random stream is the
        # same as before this check whenever nothing needs redrawing)
        free = np.flatnonzero(inside)
        free = free[~np.isin(free, tets)]
        n = min(int(bad.sum()), len(free))
        tets[np.flatnonzero(bad)[:n]] = rng.choice(free, size=n, replace=False)
    eps = design.eps
    if isinstance(eps, np.ndarray):  # new centres get the median width
        eps = np.concatenate([eps, np.full(extra, float(np.median(eps)))])
    return RBFDesign(
        centres=np.vstack([design.centres, ev.mesh.centroids[tets]]),
        values=np.concatenate([design.values, np.clip(R[tets], rbf.r_min, rbf.r_max)]),
        eps=eps, kernel=design.kernel,
    )  # fmt: skip


def _metric_params(cfg: TableConfig):
    from curvelab.metrics import MetricParams

    return MetricParams(remesh=not cfg.quick)


def _row(model: str, method: str, s, extra: dict | None = None, lm=None) -> dict:
    """One table row; ``lm`` (the LayerMetrics) adds the layer vertex count, so that V_U is
    also given as a percentage of the layer vertices."""
    d = {
        "model": model,
        "method": method,
        "V_O": int(s.VO),
        "V_U": int(s.VU),
        "VE": float(s.VE),
        "S_E": int(s.SE),
        "layers": int(s.n_layers),
        "VE_per_layer": float(s.VE) / max(int(s.n_layers), 1),
        "thickness_violations": int(s.n_thickness_violations),
    }
    if lm is not None:
        n = int(lm.totals()["n_vertices"])
        d["layer_vertices"] = n
        d["V_U_pct"] = 100.0 * float(s.VU) / max(n, 1)
    d.update(extra or {})
    return d


def run_model(spec: ModelSpec, cfg: TableConfig, *, progress=None, data=None) -> dict:
    """Table 1 and Table 2 rows of one model (full-metric numbers); ``data`` as for
    :func:`data_root`."""
    from curvelab.choice import choose_by_full_metric, full_choice_key, margin_fraction
    from curvelab.design import Evaluator, OptimizeParams, full_metrics
    from curvelab.estimate import EstimateParams
    from curvelab.field import planar_field
    from curvelab.optimize import optimize
    from curvelab.rbf import RBFParams

    t0 = time.perf_counter()
    mesh = load_table_model(spec, quick=cfg.quick, cfg=cfg, data=data)
    mp = _metric_params(cfg)
    rows1, rows2 = [], []
    base_params = OptimizeParams(
        rbf=RBFParams(layer_height=cfg.layer_height, h_min=mp.h_min, h_max=mp.h_max),
        nb=NB_RANGES[0],
        pop_size=cfg.pop_size,
        n_gen=cfg.n_gen,
        seed=cfg.seed,
        estimate=EstimateParams.from_metric_params(mp),
    )
    ev0 = Evaluator(mesh, base_params, metric_params=mp)
    planar = planar_field(mesh, ev0.base)
    s_pl, lm_pl, _ = full_metrics(ev0, planar, workers=cfg.workers)
    s_geo, lm_geo, _ = full_metrics(ev0, ev0.geodesic, workers=cfg.workers)
    log.info("tables: %s planar %s, geodesic %s", spec.name, s_pl, s_geo)
    rows1.append(_row(spec.label, "planar", s_pl, lm=lm_pl))
    rows1.append(_row(spec.label, "geodesic", s_geo, lm=lm_geo))
    rng = np.random.default_rng(cfg.seed)
    prev = None
    best_rbf = None
    for lo, hi in NB_RANGES:
        params = replace(base_params, nb=(lo, hi))
        ev = Evaluator(mesh, params, base=ev0.base, metric_params=mp)
        seeds = [pad_design(ev, prev, lo, rng)] if prev is not None else None
        t = time.perf_counter()
        res = optimize(ev, workers=cfg.workers, seeds=seeds, progress=progress)
        if cfg.rerank > 0:
            # the smaller range's design (padded) competes too: a larger N_B never loses it
            extra = [ev.encode(seeds[0])] if seeds else None
            ch = choose_by_full_metric(ev, res, cfg.rerank, workers=cfg.workers, baseline=s_geo,
                                       extra=extra, screen=cfg.screen)  # fmt: skip
            s, chosen, lm = ch.scores, ch.design, ch.metrics
        else:
            s, lm, _ = full_metrics(ev, ev.field_of(res.X[res.best]), workers=cfg.workers)
            chosen = res.designs[res.best]
        prev = chosen
        key = full_choice_key(s, s_geo, params)
        tier, total = key[0], key[2]
        log.info("tables: %s N_B %d-%d: %s", spec.name, lo, hi, s)
        rows2.append(
            _row(spec.label, f"rbf N_B {lo}-{hi}", s,
                 {"N_B": prev.n_centres, "evals": res.n_evals, "objective": float(total),
                  "margins": margin_fraction(s, s_geo), "tier": int(tier),
                  "choice_key": [float(v) for v in key],
                  "run_s": round(time.perf_counter() - t, 1)}, lm=lm)
        )  # fmt: skip
        best_rbf = (s, prev, res, lm)
    s, design, res, lm = best_rbf
    rows1.append(_row(spec.label, "rbf", s, {"N_B": design.n_centres}, lm=lm))
    keys = [r["choice_key"] for r in rows2 if "choice_key" in r]
    monotone = all(_not_worse(b, a) for a, b in zip(keys, keys[1:], strict=False))
    return {
        "model": spec.label,
        "table2_monotone": monotone,
        "tets": mesh.n_tets,
        "vertices": mesh.n_vertices,
        "table1": rows1,
        "table2": rows2,
        "design": design.to_dict(),
        "seconds": round(time.perf_counter() - t0, 1),
    }


def run_tables(models=None, *, quick: bool = True, progress=None, data=None, **kw) -> dict:
    """Both tables on the given model names (default: all three).

    ``data``: the folder of the table models (:func:`data_root`: ``--data``, else
    ``$CURVELAB_DATA``); ``**kw`` override
    :class:`TableConfig` fields (``workers``, ``seed``, ...).
    """
    cfg = table_config(quick, **kw)
    names = list(models or MODELS)
    for n in names:
        if n not in MODELS:
            raise InputError(f"model: expected one of {sorted(MODELS)}, got {n!r}")
    root = data_root(data)
    from curvelab.progress import progress as bar

    out = {"mode": "quick" if quick else "full", "models": []}
    for n in bar(names, total=len(names), desc="tables", enabled=progress):
        out["models"].append(run_model(MODELS[n], cfg, progress=progress, data=root))
        log.info("tables: %s done in %.0f s", n, out["models"][-1]["seconds"])
    return out


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.1f}"
    return str(v)


def _ratio(a, b) -> str:
    if a is None or b is None or not b:
        return "-"
    return f"{a / b:.2f}"


def _table1_rows(m: dict) -> list[list]:
    """One model's Table 1, a row per method: ours, ratios to planar and to geodesic, then the
    paper's values and its ratios to geodesic."""
    r = {row["method"]: row for row in m["table1"]}
    paper = PAPER_TABLE1.get(m["model"], {})
    pl, ge = r["planar"], r["geodesic"]
    pg = paper.get("geodesic", (None,) * 3)
    rows = []
    for method in ("planar", "geodesic", "rbf"):
        x = r[method]
        pv = paper.get(method, (None,) * 3)
        vu_pct = x.get("V_U_pct")
        rows.append(
            [m["model"], method, x["layers"], x["V_O"], x["V_U"],
             "-" if vu_pct is None else f"{vu_pct:.1f}", _fmt(x["VE"]), f"{x['VE_per_layer']:.2f}",
             x.get("thickness_violations", "-"), _ratio(x["V_O"], pl["V_O"]),
             _ratio(x["VE"], pl["VE"]), _ratio(x["V_O"], ge["V_O"]),
             _ratio(x["V_U"], ge["V_U"]) if method != "planar" else "-", _ratio(x["VE"], ge["VE"])]
            + ["-" if v is None else v for v in pv]
            + [_ratio(pv[0], pg[0]), _ratio(pv[1], pg[1]) if method != "planar" else "-",
               _ratio(pv[2], pg[2])]
        )  # fmt: skip
    return rows


def _not_worse(b, a) -> bool:
    """Whether choice key ``b`` (:func:`curvelab.choice.full_choice_key`) is not worse than
    ``a``: lexicographic, the numbers equal within :data:`MONOTONE_RTOL` (a larger range's
    seed is the same field, measured again: equal to round-off, ~1e-16)."""
    if b[0] != a[0]:
        return b[0] < a[0]
    for x, y in zip(b[1:], a[1:], strict=True):
        tol = MONOTONE_RTOL * max(1.0, abs(y))
        if x < y - tol:
            return True
        if x > y + tol:
            return False
    return True


def _objective(row: dict) -> str:
    """Table 2's objective cell: the common gain as a fraction of the margins (the full-metric
    choice's rank within its tier, :func:`curvelab.choice.margin_fraction`) and ``VE / VE_geo +
    V_U / V_U_geo``, with a mark where the design is not acceptable (tier 2)."""
    if "objective" not in row:
        return "-"
    m = row.get("margins")
    head = "" if m is None else f"{m:.3f} of margins, "
    return (head + f"sum {row['objective']:.3f}"
            + (" (not acceptable)" if row.get("tier") == 2 else ""))  # fmt: skip


def to_markdown(result: dict) -> str:
    """Table 1 (side by side with the paper's) and Table 2 as Markdown (full-metric numbers)."""
    from curvelab.folders._common import markdown_table

    head1 = ["model", "method", "layers", "V_O", "V_U", "V_U % of layer vertices", "VE",
             "VE / layer", "thickness viol.", "V_O / planar", "VE / planar", "V_O / geo",
             "V_U / geo", "VE / geo", "paper V_O", "paper V_U", "paper VE", "paper V_O / geo",
             "paper V_U / geo", "paper VE / geo"]  # fmt: skip
    rows1 = [row for m in result["models"] for row in _table1_rows(m)]
    head2 = ["model"] + [f"N_B {lo}-{hi} {q}" for lo, hi in NB_RANGES
                         for q in ("V_O", "V_U", "VE", "objective")] + ["monotone"]  # fmt: skip
    rows2 = [
        [m["model"]]
        + [v for row in m["table2"]
           for v in (row["V_O"], row["V_U"], _fmt(row["VE"]), _objective(row))]
        + [{True: "yes", False: "no"}.get(m.get("table2_monotone"), "-")]
        for m in result["models"]
    ]  # fmt: skip
    mode = result["mode"]
    return (
        f"## Table 1 ({mode} mode): V_O, V_U, VE (mm^3) by method\n\n"
        + markdown_table(head1, rows1, right=())
        + f"\n## Table 2 ({mode} mode): RBF by number of centres N_B\n\n"
        + markdown_table(head2, rows2, right=())
    )


def to_csv(result: dict) -> str:
    """All rows of both tables, one CSV (column ``table`` says which)."""
    cols = ["table", "model", "method", "N_B", "V_O", "V_U", "VE", "S_E", "layers", "evals"]
    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for m in result["models"]:
        for t in ("table1", "table2"):
            for row in m[t]:
                w.writerow({"table": t[-1], **row})
    return buf.getvalue()
