"""Multi-objective optimisation of the RBF-weighted sequence field (paper §3.1).

Stage contract: takes a :class:`~curvelab.tetmesh.TetMesh` (or a ready
:class:`~curvelab.design.Evaluator`) and :class:`~curvelab.design.OptimizeParams` (bounds,
budget, weights W1/W2, seed); gives an :class:`OptimizeResult`: the Pareto set of RBF designs
(:class:`~curvelab.rbf.RBFDesign`) with their scores, the chosen design, the geodesic baseline
and the per-generation history; :func:`optimize_model` adds the full-metric choice, the chosen
design's field, layers and metrics (what ``curvelab optimize`` writes).

Where the parts live:

* :mod:`curvelab.design`: the GA encoding (N_B, centres snapped to tet centroids, log values),
  the layer budget, objectives and constraints (§3.1.1–3.1.3), the full metric of one field;
* :mod:`curvelab.estimate`: the in-loop estimates of VE, V_U, S_E and the exact V_O
  (milliseconds per field, ranked against the full metric in its notes);
* :mod:`curvelab.executors`: serial, local-process and Dask evaluation;
* :mod:`curvelab.checkpoint`: the data-only checkpoint format;
* here: NSGA-II (pymoo, ask/tell), resuming, the final Pareto set and the full-metric choice.

The first population holds the geodesic design and designs near it (``init_spread``); NSGA-II
is elitist, so the final Pareto set never loses to the geodesic field in the in-loop objectives.
The design reported is chosen among the best few Pareto designs by the full metric
(:func:`choose_by_full_metric`); the reported numbers come from the full metric
(:func:`~curvelab.design.full_metrics`, ``curvelab.metrics``).

Every evaluated GA vector and its scores are kept (the archive) and answer any later request for
the same vector. Checkpoints (after every generation, atomically) hold the first population, the
archive and the history; resuming replays the run from the first population with every
evaluation answered from the archive, which reproduces the uninterrupted run exactly, then goes
on evaluating. Results do not depend on the executor. A script that calls :func:`optimize` with
``workers > 1`` needs an ``if __name__ == "__main__":`` guard (workers start with "spawn").
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from curvelab.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from curvelab.design import (
    Evaluator,
    EvaluatorSpec,
    OptimizeParams,
    full_metrics,
    full_scores,
)
from curvelab.errors import InputError
from curvelab.estimate import EstimateParams, Scores
from curvelab.executors import make_executor
from curvelab.field import Field
from curvelab.rbf import RBFDesign
from curvelab.tetmesh import TetMesh

__all__ = [
    "OptimizeResult",
    "FullChoice",
    "OptimizeRun",
    "optimize",
    "optimize_model",
    "optimize_rbf",
    "choose_by_full_metric",
    "full_rank_key",
    "pareto_front_data",
    "initial_population",
    "run_key",
    # defined in curvelab.design / estimate / checkpoint, kept importable from here
    "EstimateParams",
    "OptimizeParams",
    "Scores",
    "Evaluator",
    "EvaluatorSpec",
    "full_metrics",
    "full_scores",
    "load_checkpoint",
]


# ----------------------------------------------------------------------------------------------
# The GA


def initial_population(
    ev: Evaluator, params: OptimizeParams, seeds: list[RBFDesign] | None = None
) -> np.ndarray:
    """The first population ``(pop_size, n_var)``: the geodesic design first, then ``seeds``,
    then designs with centres anywhere and log values within ``+-init_spread`` (seeded)."""
    rng = np.random.default_rng(params.seed)
    X = rng.uniform(ev.xl, ev.xu, size=(params.pop_size, ev.n_var))
    vals = ev.value_genes
    X[:, vals] = np.clip(
        rng.uniform(-params.init_spread, params.init_spread, size=(params.pop_size, len(vals))),
        ev.xl[vals],
        ev.xu[vals],
    )
    X[0] = ev.geodesic_x(rng)  # the geodesic field is always in the first population
    for i, d in enumerate(seeds or []):
        if i + 1 < params.pop_size:
            X[i + 1] = ev.encode(d, rng)
    return X


def _make_algorithm(ev: Evaluator, X0: np.ndarray, n_gen: int):
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.core.population import Population
    from pymoo.core.problem import Problem
    from pymoo.termination import get_termination

    p = ev.params
    problem = Problem(n_var=ev.n_var, n_obj=p.n_obj, n_ieq_constr=2, xl=ev.xl, xu=ev.xu)
    algo = NSGA2(pop_size=p.pop_size, sampling=Population.new("X", X0), eliminate_duplicates=True)
    algo.setup(problem, termination=get_termination("n_gen", n_gen), seed=p.seed)
    return algo


def _evaluate(X: np.ndarray, archive: dict, ev: Evaluator, executor) -> list:
    """``(F, G, scores)`` per row of ``X``; rows already in ``archive`` are not evaluated again,
    the others go to ``executor()`` and into ``archive``."""
    keys = [np.asarray(x, dtype=float).tobytes() for x in X]
    todo = [i for i, k in enumerate(keys) if k not in archive]
    if todo:
        for i, r in zip(todo, executor().map(X[todo]), strict=True):
            archive[keys[i]] = r[2]
    return [ev.objectives(archive[k]) for k in keys]


def _tell(algo, pop, results) -> None:
    from pymoo.core.evaluator import Evaluator as PymooEvaluator
    from pymoo.problems.static import StaticProblem

    F = np.array([r[0] for r in results])
    G = np.array([r[1] for r in results])
    PymooEvaluator().eval(StaticProblem(algo.problem, F=F, G=G), pop)
    algo.tell(infills=pop)


@dataclass(frozen=True, eq=False)
class OptimizeResult:
    """Outcome of :func:`optimize`.

    Attributes
    ----------
    X : (p, n_var) GA vectors of the final Pareto set (feasible non-dominated; the least
        infeasible one when none is feasible)
    F : (p, n_obj) their GA objectives (normalised by the geodesic baseline)
    designs : list of RBFDesign, one per row of X
    scores : list of Scores (the in-loop objective's), one per row of X
    feasible : (p,) bool
    best : int, index of the chosen design (smallest ``W1 VE + W2 V_U`` on normalised values)
    baseline : Scores of the geodesic field
    history : list of dicts, per generation (gen, evals, best VE / V_U so far, feasible, s)
    all_scores : list of (x, Scores) of every evaluated candidate
    n_evals : int
    seconds : float, wall time of this call (not of resumed earlier parts)
    params : OptimizeParams
    """

    X: np.ndarray
    F: np.ndarray
    designs: list
    scores: list
    feasible: np.ndarray
    best: int
    baseline: Scores
    history: list
    all_scores: list
    n_evals: int
    seconds: float
    params: OptimizeParams

    @property
    def best_design(self) -> RBFDesign:
        return self.designs[self.best]

    @property
    def best_scores(self) -> Scores:
        return self.scores[self.best]


def _choose(F: np.ndarray, feasible: np.ndarray, weights) -> int:
    w = np.ones(F.shape[1]) if weights is None or F.shape[1] == 1 else np.asarray(weights)
    s = F @ w if F.shape[1] > 1 else F[:, 0]
    s = np.where(feasible, s, np.inf) if feasible.any() else s
    return int(np.argmin(s))


def _history_row(gen: int, archive: dict, ev: Evaluator, seconds: float) -> dict:
    """Generation ``gen``'s row: evaluations so far, best feasible VE / V_U, feasible count."""
    best = {"VE": math.inf, "VU": math.inf, "feasible": 0}
    for s in archive.values():
        if not s.finite:
            continue
        _, G = ev.objectives(s)
        if np.all(G <= 0):
            best["feasible"] += 1
            best["VE"] = min(best["VE"], s.VE)
            best["VU"] = min(best["VU"], s.VU)
    return {"gen": gen, "evals": len(archive), "best_VE": best["VE"], "best_VU": best["VU"],
            "feasible": best["feasible"], "s": seconds}  # fmt: skip


def run_key(ev: Evaluator) -> str:
    """Content hash of model, base, parameters and objective: what a checkpoint must match
    (``n_gen`` is not part of it, so a resumed run may have a larger budget)."""
    h = hashlib.sha1()
    for a in (ev.mesh.V, ev.mesh.T, ev.base):
        h.update(np.ascontiguousarray(a).tobytes())
    p = ev.params
    h.update(repr((p.rbf, p.nb, p.pop_size, p.seed, p.weights, p.se_penalty, p.thickness_tol,
                   p.base_tol, p.t_factor, p.estimate, ev.objective_name)).encode())  # fmt: skip
    return h.hexdigest()


def _resume_state(ev: Evaluator, path: Path, key: str) -> Checkpoint:
    """The checkpoint at ``path``, checked against this run (nothing is written)."""
    state = load_checkpoint(path)
    if state.key != key:
        raise InputError(
            f"checkpoint {str(path)!r} was written for another model or other parameters"
        )
    if state.X0.shape != (ev.params.pop_size, ev.n_var):
        raise InputError(
            f"checkpoint {str(path)!r}: X0 has shape {state.X0.shape}, this run needs "
            f"({ev.params.pop_size}, {ev.n_var})"
        )
    return state


def _start(ev: Evaluator, checkpoint, resume, seeds) -> tuple[Path | None, Checkpoint]:
    """``(checkpoint path, state to start from)``: a checked checkpoint when resuming, else the
    first population."""
    ckpt = Path(checkpoint) if checkpoint is not None else None
    if resume is True and ckpt is None:
        raise InputError("resume: needs a checkpoint path")
    source = ckpt if resume is True else (Path(resume) if resume else None)
    key = run_key(ev)
    if source is not None:
        return ckpt, _resume_state(ev, source, key)
    return ckpt, Checkpoint(key=key, X0=initial_population(ev, ev.params, seeds))


def _as_evaluator(mesh_or_evaluator, params: OptimizeParams | None) -> Evaluator:
    if not isinstance(mesh_or_evaluator, Evaluator):
        return Evaluator(mesh_or_evaluator, params)
    ev = mesh_or_evaluator
    if params is not None and params != ev.params:
        ev = Evaluator(ev.mesh, params, base=ev.base, objective=ev._objective,
                       metric_params=ev.metric_params)  # fmt: skip
    return ev


class _LazyExecutor:
    """Starts the executor on first use (a fully replayed run starts none) and closes it."""

    def __init__(self, ev: Evaluator, **kw):
        self.ev, self.kw, self.executor = ev, kw, None

    def __call__(self):
        if self.executor is None:
            self.executor = make_executor(self.ev, **self.kw)
        return self.executor

    def close(self) -> None:
        if self.executor is not None:
            self.executor.close()


def optimize(
    mesh_or_evaluator,
    params: OptimizeParams | None = None,
    *,
    workers: int = 1,
    dask=None,
    dask_timeout: float = 5.0,
    checkpoint=None,
    resume=False,
    seeds: list[RBFDesign] | None = None,
    progress: bool | None = None,
    callback=None,
) -> OptimizeResult:
    """NSGA-II over RBF designs (§3.1), seeded, checkpointed, resumable, parallel.

    Parameters
    ----------
    mesh_or_evaluator : TetMesh or Evaluator (reuse one to skip the factorisation)
    params : OptimizeParams
    workers : int, local worker processes (1: evaluate in this process)
    dask : str address of an existing Dask scheduler (or a ``distributed.Client``); overrides
        ``workers``. A scheduler that does not answer within ``dask_timeout`` s raises
        :class:`InputError`.
    checkpoint : path of the checkpoint file (``.npz``), written atomically after every
        generation
    resume : False; True to continue from ``checkpoint``; or the path of another checkpoint to
        continue from (new checkpoints still go to ``checkpoint``). It must match model and
        parameters; it is read and checked before anything is written.
    seeds : designs put into the first population (besides the geodesic one, always there)
    progress : show a progress bar with the best VE / V_U so far (None: when on a terminal)
    callback : ``callback(gen, history_row)`` after each generation's checkpoint; raising
        from it stops the run (the checkpoint stays)

    Returns
    -------
    OptimizeResult
    """
    from curvelab.progress import progress as progress_bar

    t0 = time.perf_counter()
    ev = _as_evaluator(mesh_or_evaluator, params)
    params = ev.params
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise InputError(f"workers: expected an integer >= 1, got {workers!r}")
    ckpt, state = _start(ev, checkpoint, resume, seeds)
    archive, history = dict(state.archive), list(state.history)
    replay = len(history)
    algo = _make_algorithm(ev, state.X0, max(params.n_gen, replay))
    executor = _LazyExecutor(ev, workers=workers, dask=dask, dask_timeout=dask_timeout)
    bar = progress_bar(total=params.n_gen, desc="optimize", enabled=progress)
    try:
        bar.update(min(replay, params.n_gen))
        gen = 0
        while algo.has_next():
            pop = algo.ask()
            if pop is None or len(pop) == 0:
                break
            _tell(algo, pop, _evaluate(pop.get("X"), archive, ev, executor))
            gen += 1
            if gen <= replay:
                continue  # replayed from the checkpoint: its row is already in the history
            row = _history_row(gen, archive, ev, time.perf_counter() - t0)
            history.append(row)
            if ckpt is not None:
                save_checkpoint(ckpt, replace(state, archive=archive, history=history))
            bar.update(1)
            bar.set_postfix(VE=f"{row['best_VE']:.4g}", VU=f"{row['best_VU']:.4g}",
                            ok=row["feasible"])  # fmt: skip
            if callback is not None:
                callback(row["gen"], row)
    finally:
        bar.close()
        executor.close()
    return _result(ev, algo, archive, history, time.perf_counter() - t0)


def _result(ev: Evaluator, algo, archive: dict, history: list, seconds: float) -> OptimizeResult:
    opt = algo.opt if algo.opt is not None and len(algo.opt) else algo.pop
    X = np.asarray(opt.get("X"), dtype=float)
    F = np.asarray(opt.get("F"), dtype=float)
    CV = np.asarray(opt.get("CV"), dtype=float).reshape(-1)
    order = np.lexsort(F.T[::-1])
    X, F, CV = X[order], F[order], CV[order]
    feasible = CV <= 0
    scores = [archive[x.tobytes()] for x in X]
    designs = [ev.decode(x) for x in X]
    return OptimizeResult(
        X=X,
        F=F,
        designs=designs,
        scores=scores,
        feasible=feasible,
        best=_choose(F, feasible, ev.params.weights),
        baseline=ev.baseline,
        history=list(history),
        all_scores=[(np.frombuffer(k), s) for k, s in archive.items()],
        n_evals=len(archive),
        seconds=seconds,
        params=ev.params,
    )


def pareto_front_data(result: OptimizeResult) -> dict:
    """Plot-ready arrays of a run (for ``curvelab.viz``): every evaluated candidate, the Pareto
    set, the chosen design and the geodesic baseline, in raw units (VE mm^3, V_U count).

    Returns
    -------
    dict with ``all_VE, all_VU (c,)``, ``all_feasible (c,) bool``, ``pareto_VE, pareto_VU
    (p,)``, ``pareto_feasible (p,)``, ``chosen`` (index into pareto), ``baseline_VE``,
    ``baseline_VU``, ``source`` ("estimate" or "full").
    """
    ev_b = result.baseline
    allv = [(s.VE, s.VU, s.VO, s.thickness_violation) for _, s in result.all_scores if s.finite]
    A = np.array(allv, dtype=float).reshape(-1, 4)
    p = result.params
    ok = (A[:, 2] <= ev_b.VO) & (A[:, 3] <= max(ev_b.thickness_violation, p.thickness_tol))
    return {
        "all_VE": A[:, 0],
        "all_VU": A[:, 1],
        "all_feasible": ok,
        "pareto_VE": np.array([s.VE for s in result.scores]),
        "pareto_VU": np.array([s.VU for s in result.scores]),
        "pareto_feasible": result.feasible.copy(),
        "chosen": int(result.best),
        "baseline_VE": ev_b.VE,
        "baseline_VU": ev_b.VU,
        "source": ev_b.source,
    }


@dataclass(frozen=True, eq=False)
class OptimizeRun:
    """One optimisation of a model, its chosen design measured by the full metric
    (:func:`optimize_model`; what ``curvelab optimize`` writes).

    Attributes
    ----------
    mesh : TetMesh
    params : OptimizeParams
    result : OptimizeResult of the GA (its ``best`` is the in-loop choice)
    chosen : int, the reported row of ``result`` (the full-metric choice when ``rerank > 0``)
    field : Field of the chosen design
    layers : list of Layer, the chosen field sliced at ``dF``
    metrics : curvelab.metrics.LayerMetrics of those layers
    full : dict row -> Scores (full metric) of the re-scored rows (empty without re-ranking)
    baseline_full : Scores, full metric of the geodesic field
    seconds_optimize : float, s, wall time of the GA
    rerank : int, how many Pareto designs the full metric re-scored
    resumed : bool
    """

    mesh: TetMesh
    params: OptimizeParams
    result: OptimizeResult
    chosen: int
    field: Field
    layers: list
    metrics: object
    full: dict
    baseline_full: Scores
    seconds_optimize: float
    rerank: int
    resumed: bool

    @property
    def design(self) -> RBFDesign:
        return self.result.designs[self.chosen]

    @property
    def beats_geodesic(self) -> dict:
        """Whether the chosen design beats the geodesic field, by the full metric."""
        t, b = self.metrics.totals(), self.baseline_full
        return {"VE": t["VE_mm3"] < b.VE, "V_U": t["V_U"] < b.VU, "V_O_no_worse": t["V_O"] <= b.VO}


def optimize_model(
    mesh: TetMesh,
    params: OptimizeParams | None = None,
    *,
    metric_params=None,
    rerank: int = 3,
    workers: int = 1,
    dask=None,
    checkpoint=None,
    resume=False,
    progress: bool | None = None,
) -> OptimizeRun:
    """Optimise ``mesh`` (:func:`optimize`), choose a design and measure it by the full metric.

    Parameters
    ----------
    mesh : TetMesh
    params : OptimizeParams
    metric_params : curvelab.metrics.MetricParams of the full metric
    rerank : int >= 0, re-score this many Pareto designs with the full metric and choose among
        them (:func:`choose_by_full_metric`); 0 keeps the in-loop choice
    workers, dask, checkpoint, resume, progress : as for :func:`optimize` (``workers`` also
        parallelises the full metric)

    Returns
    -------
    OptimizeRun
    """
    if isinstance(rerank, bool) or int(rerank) != rerank or rerank < 0:
        raise InputError(f"rerank: expected an integer >= 0, got {rerank!r}")
    t0 = time.perf_counter()
    ev = Evaluator(mesh, params, metric_params=metric_params)
    result = optimize(ev, workers=workers, dask=dask, checkpoint=checkpoint, resume=resume,
                      progress=progress)  # fmt: skip
    seconds = time.perf_counter() - t0
    full = {}
    if rerank > 0:
        ch = choose_by_full_metric(ev, result, rerank, workers=workers)
        chosen, full, base_full = ch.index, ch.scores, ch.baseline
        fld, layers, lm = ch.field, ch.layers, ch.metrics
    else:
        chosen = result.best
        base_full = full_metrics(ev, ev.geodesic, workers=workers)[0]
        fld = ev.field_of(result.X[chosen])
        _, lm, layers = full_metrics(ev, fld, workers=workers)
    return OptimizeRun(
        mesh=mesh, params=ev.params, result=result, chosen=chosen, field=fld, layers=layers,
        metrics=lm, full=full, baseline_full=base_full, seconds_optimize=seconds,
        rerank=int(rerank), resumed=bool(resume),
    )  # fmt: skip


def optimize_rbf(
    mesh: TetMesh,
    params: OptimizeParams | None = None,
    *,
    base: np.ndarray | None = None,
    metric_params=None,
    rerank: int = 0,
    **kw,
) -> tuple[RBFDesign, Field, OptimizeResult]:
    """Optimise and return ``(design, field, result)`` — the entry point for ``compare``.

    Parameters
    ----------
    mesh : TetMesh
    params : OptimizeParams
    base : base vertex ids (default from ``params.base_tol``)
    metric_params : parameters for ``curvelab.metrics`` (used when ``rerank > 0``)
    rerank : int, re-score up to this many Pareto designs with the full metric and choose
        among them (prefer designs that beat the geodesic field on both VE and V_U with V_O no
        worse, then the smallest normalised sum); 0 keeps the in-loop choice
    **kw : passed to :func:`optimize` (workers, dask, checkpoint, resume, seeds, progress)
    """
    ev = Evaluator(mesh, params, base=base, metric_params=metric_params)
    result = optimize(ev, **kw)
    best = result.best
    if rerank > 0:
        best = choose_by_full_metric(ev, result, rerank).index
        result = replace(result, best=best)
    design = result.designs[best]
    return design, ev.field_of(result.X[best]), result


def full_rank_key(f: Scores, baseline: Scores) -> tuple:
    """Sort key of full-metric scores: designs that beat ``baseline`` on VE and V_U with V_O
    no worse first, then by ``VE / VE_base + V_U / V_U_base``; rejected designs last."""
    if not f.finite:
        return (2, math.inf)
    beats = f.VE < baseline.VE and f.VU < baseline.VU and f.VO <= baseline.VO
    return (0 if beats else 1, f.VE / max(baseline.VE, 1e-12) + f.VU / max(baseline.VU, 1.0))


@dataclass(frozen=True, eq=False)
class FullChoice:
    """Pareto designs re-scored by the full metric (:func:`choose_by_full_metric`).

    Attributes
    ----------
    index : int, the chosen row of the result
    scores : dict row -> Scores (full metric) of the re-scored rows
    baseline : Scores, full metric of the geodesic field
    metrics : LayerMetrics of the chosen design
    layers : list of Layer (as sliced) of the chosen design
    field : Field of the chosen design
    """

    index: int
    scores: dict
    baseline: Scores
    metrics: object
    layers: list
    field: Field

    @property
    def beats_geodesic(self) -> bool:
        f, b = self.scores[self.index], self.baseline
        return f.finite and f.VE < b.VE and f.VU < b.VU and f.VO <= b.VO


def choose_by_full_metric(
    ev: Evaluator,
    result: OptimizeResult,
    k: int = 5,
    *,
    workers: int = 1,
    baseline: Scores | None = None,
) -> FullChoice:
    """Score ``k`` Pareto designs by the full metric and choose one.

    Candidates: the feasible Pareto designs with the smallest worst normalised objective
    ``max(VE / VE_geo, V_U / V_U_geo)`` (in-loop values), i.e. those that improve on the
    geodesic field in both objectives by the largest common margin; the sum would favour
    lopsided designs that trade one objective for the other. Choice among them: first those
    that beat the geodesic field's full scores on VE and V_U with V_O no worse, then the
    smallest ``VE / VE_geo + V_U / V_U_geo`` (:func:`full_rank_key`).

    ``baseline``: the geodesic field's full scores when already known (else computed).
    """
    base_full = (
        baseline if baseline is not None else full_metrics(ev, ev.geodesic, workers=workers)[0]
    )
    F = result.F
    s = F.max(axis=1)
    s = np.where(result.feasible, s, np.inf) if result.feasible.any() else s
    cand = [int(i) for i in np.argsort(s, kind="stable")[: max(1, k)]]
    full, detail = {}, {}
    for i in cand:
        fld = ev.field_of(result.X[i])
        sc, lm, layers = full_metrics(ev, fld, workers=workers)
        full[i] = sc
        detail[i] = (lm, layers, fld)

    best = min(cand, key=lambda i: full_rank_key(full[i], base_full))
    lm, layers, fld = detail[best]
    return FullChoice(
        index=best, scores=full, baseline=base_full, metrics=lm, layers=layers, field=fld
    )
