"""The optimisation folder, written by ``curvelab optimize``: a run folder of the chosen RBF
field (:mod:`curvelab.folders.run`, so ``curvelab toolpath`` reads it as it is) plus the GA's
record.

Layout (format 1): everything of a run folder, and ``design.json`` (the chosen RBF design),
``pareto.csv`` (the final front), ``evaluations.csv`` (every evaluated design),
``fullmetric.csv`` (the designs scored by the full metric, the re-rank's and the full-metric
stage's: estimate beside full metric, which were acceptable and which was chosen),
``fullstage.csv`` (per generation of the full-metric stage), ``history.csv`` (per generation,
with the rejection rate of each constraint), ``checkpoint.npz`` (data only, for ``--resume``);
``summary.json`` has ``"kind": "run"`` with the optimiser's parameters, timings and the choice
under ``optimize``.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

__all__ = ["write_optimize_folder"]


def _csv(rows: list[dict], cols: list[str] | None = None) -> str:
    buf = io.StringIO()
    if not rows:
        return ""
    cols = cols or list(rows[0])
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue()


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _pareto_rows(run) -> list[dict]:
    res = run.result
    rows = []
    for i, (d, s) in enumerate(zip(res.designs, res.scores, strict=True)):
        rows.append(
            {"index": i, "N_B": d.n_centres, "VE_est": s.VE, "VU_est": s.VU, "VO": s.VO,
             "SE_est": s.SE, "thickness_violation": s.thickness_violation,
             "layers_est": s.n_layers, "feasible": bool(res.feasible[i]),
             "chosen": i == run.chosen}
        )  # fmt: skip
    return rows


def _evaluation_rows(result) -> list[dict]:
    return [
        {"VE_est": s.VE, "VU_est": s.VU, "VO": s.VO, "SE_est": s.SE,
         "thickness_violation": s.thickness_violation}
        for _, s in result.all_scores
    ]  # fmt: skip


def _rerank_alone(run) -> dict | None:
    """The re-rank's own choice (before the full-metric stage): its message and full scores."""
    r = run.choice.rerank
    if r is None:
        return None
    return {"message": r.message, "fallback_to_geodesic": r.fallback, "full": r.scores.as_dict()}


def _summary_extra(run, *, workers: int, dask) -> dict:
    from curvelab.choice import surrogate_check

    params, res = run.params, run.result
    p = asdict(params)
    p["nb"] = list(params.nb)
    return {
        "optimize": {
            "params": p,
            "n_evals": res.n_evals,
            "generations": len(res.history),
            "seconds_optimize": round(run.seconds_optimize, 2),
            "workers": workers,
            "dask": dask,
            "resumed": run.resumed,
            "chosen_index": int(run.chosen),
            "chosen_by": f"full metric among {run.rerank} designs",
            "fallback_to_geodesic": run.choice.fallback,
            "message": run.choice.message,
            "seconds_rerank": round(run.choice.seconds, 2),
            "screened_by_slicing": run.choice.screened,
            "full_evals": run.choice.n_full,
            "seconds_full_stage": round(run.seconds_refine, 2),
            "full_stage": asdict(run.refine) if run.refine is not None else None,
            "rerank_alone": _rerank_alone(run),
            "moved_by_full_stage": run.moved,
            "thickness_response": run.response,
            "surrogate": surrogate_check(run.choice.candidates),
            "N_B": run.design.n_centres,
        },
        "metrics_full": {"rbf": run.metrics.totals(), "geodesic": run.baseline_full.as_dict()},
        "metrics_estimate": {
            "rbf": res.scores[run.chosen].as_dict() if run.chosen >= 0 else None,
            "geodesic": res.baseline.as_dict(),
        },
        "beats_geodesic": run.beats_geodesic,
    }


def write_optimize_folder(folder, run, *, model_path, workers: int = 1, dask=None) -> None:
    """Write an :class:`curvelab.optimize.OptimizeRun` into ``folder`` (empty, temporary): the
    run folder of the chosen field plus ``design.json``, ``metrics.csv``, ``pareto.csv``,
    ``evaluations.csv``, ``history.csv`` and ``pareto.json``."""
    from curvelab.folders.run import write_run
    from curvelab.optimize import pareto_front_data
    from curvelab.outputs import atomic_write
    from curvelab.pipeline import SliceResult

    folder, mesh, params = Path(folder), run.mesh, run.params
    fields = {"method": "rbf", "layer_height": params.rbf.layer_height,
              "base_tol": params.base_tol, "t_factor": params.t_factor,
              "heat_refine": params.heat_refine}  # fmt: skip
    slice_result = SliceResult(
        mesh=mesh, field=run.field, layers=run.layers, params=_RunParams(**fields),
        timings={"optimize_s": run.seconds_optimize},
    )  # fmt: skip
    extra = _summary_extra(run, workers=workers, dask=dask)
    write_run(folder, slice_result, model_path=model_path, extra=extra)
    design = run.design
    design_doc = {
        **design.to_dict(),
        "N_B": design.n_centres,
        "model": {"source": mesh.source, "up": mesh.up.tolist(), "scale": mesh.scale},
        "rbf_params": asdict(params.rbf),
        "weight_range": [params.rbf.r_min, params.rbf.r_max],
    }
    front = {k: _jsonable(v) for k, v in pareto_front_data(run.result).items()}
    atomic_write(folder / "design.json", json.dumps(design_doc, indent=2))
    atomic_write(folder / "metrics.csv", _csv(run.metrics.to_rows()))
    atomic_write(folder / "pareto.csv", _csv(_pareto_rows(run)))
    atomic_write(folder / "evaluations.csv", _csv(_evaluation_rows(run.result)))
    atomic_write(folder / "history.csv", _csv(run.result.history))
    atomic_write(folder / "fullmetric.csv", _csv(run.choice.candidates))
    atomic_write(folder / "fullstage.csv", _csv(list(run.choice.refine_history)))
    atomic_write(folder / "pareto.json", json.dumps(front, indent=1))


@dataclass(frozen=True)
class _RunParams:
    """The slice parameters a run folder records."""

    method: str
    layer_height: float  # mm
    base_tol: float  # mm
    t_factor: float
    heat_refine: int  # refinement steps of the heat direction (0: the single heat solve)
