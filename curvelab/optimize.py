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

The choice is multi-fidelity (:func:`choose_by_full_metric`), because the estimate does not
rank designs near the optimum (kitten, 24 designs of a 40 x 25 run: Spearman 0.87 on VE, 0.48
on V_U between estimate and full metric): the ``4 k`` best designs of the whole archive by the
estimate are sliced (~1 s each: the printed layers' thickness, which the estimate's volume
fraction does not predict), the first ``k`` that keep the geodesic field's thickness go to the
full metric (~20 s each, in a process pool), and the best of them by the full metric is
reported if it is no worse than the geodesic field on VE and printed-layer thickness (V_O
within tolerance); otherwise the geodesic field is returned and the message says so. The
reported numbers come from the full metric (:func:`~curvelab.design.full_metrics`,
``curvelab.metrics``).

:func:`optimize_model` then runs a full-metric stage (:func:`refine_by_full_metric`,
:class:`RefineParams`): a (mu + lambda) evolution strategy seeded with the re-ranked designs
and the geodesic field that selects on the full metric itself, its children screened by
slicing (V_O, printed-layer thickness, VE estimate, layer budget) before the full metric, until
the run has scored ``full_evals`` (default 100) distinct designs by it. The final choice is the
best of all of them by the same rule; the run also keeps the re-rank's own choice, to say how
far the stage moved it. Every sliced / full evaluation goes through one :class:`FineCache`
(keyed by :meth:`~curvelab.design.Evaluator.design_key`, so a design is scored once) on the
GA's own worker pool, and into the checkpoint after every chunk.

Every evaluated GA vector and its scores are kept (the archive) and answer any later request for
the same vector; so do the sliced and full scores after the GA (the fine archive), which a
resumed run replays in the same way (its budgets count designs asked for, not computed).
Checkpoints (after every generation, atomically) hold the first population, the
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
    CONSTRAINTS,
    LARGE,
    LAYER_MARGIN,
    Evaluator,
    EvaluatorSpec,
    OptimizeParams,
    full_metrics,
    full_scores,
    sliced_scores,
    vo_allowed,
)
from curvelab.errors import InputError
from curvelab.estimate import EstimateParams, Scores
from curvelab.executors import make_executor
from curvelab.field import Field
from curvelab.rbf import RBFDesign, uniform_design
from curvelab.tetmesh import TetMesh

__all__ = [
    "OptimizeResult",
    "FullChoice",
    "full_acceptable",
    "rerank_candidates",
    "full_scores_of",
    "screen_by_slicing",
    "surrogate_check",
    "OptimizeRun",
    "optimize",
    "optimize_model",
    "optimize_rbf",
    "choose_by_full_metric",
    "FineCache",
    "RefineParams",
    "refine_by_full_metric",
    "refine_choice",
    "fine_key",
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
    problem = Problem(
        n_var=ev.n_var, n_obj=p.n_obj, n_ieq_constr=len(CONSTRAINTS), xl=ev.xl, xu=ev.xu
    )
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
    choice : FullChoice or None, the full-metric choice when one was made
        (:func:`optimize_rbf`)
    X0 : (pop_size, n_var) the first population (what a checkpoint of the run starts from)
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
    choice: object = None
    X0: np.ndarray | None = None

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


def _rejection_rates(results: list) -> dict:
    """Fraction of one generation's candidates that each constraint rejects (``rej_<name>``;
    a candidate can fail several) and that could not be scored at all (``rej_failed``)."""
    G = np.array([r[1] for r in results], dtype=float).reshape(len(results), len(CONSTRAINTS))
    failed = np.any(G >= LARGE, axis=1)
    n = max(len(G), 1)
    rates = {f"rej_{c}": float(np.sum((G[:, j] > 0) & ~failed) / n)
             for j, c in enumerate(CONSTRAINTS)}  # fmt: skip
    rates["rej_failed"] = float(np.sum(failed) / n)
    return rates


def _history_row(gen: int, archive: dict, ev: Evaluator, seconds: float, results: list) -> dict:
    """Generation ``gen``'s row: evaluations so far, best feasible VE / V_U, feasible count,
    and the rejection rates of this generation's candidates (:func:`_rejection_rates`)."""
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
            "feasible": best["feasible"], "s": seconds, **_rejection_rates(results)}  # fmt: skip


def run_key(ev: Evaluator) -> str:
    """Content hash of model, base, parameters and objective: what a checkpoint must match
    (``n_gen`` is not part of it, so a resumed run may have a larger budget)."""
    h = hashlib.sha1()
    for a in (ev.mesh.V, ev.mesh.T, ev.base):
        h.update(np.ascontiguousarray(a).tobytes())
    p = ev.params
    h.update(repr((p.rbf, p.nb, p.pop_size, p.seed, p.weights, p.se_penalty, p.thickness_tol,
                   p.base_tol, p.t_factor, p.estimate, ev.objective_name, p.layer_budget,
                   p.vo_tol, p.init_spread)).encode())  # fmt: skip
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

    @classmethod
    def of(cls, executor) -> _LazyExecutor:
        """A started executor seen through this interface (never closed by it)."""
        lazy = cls(None)
        lazy.executor = executor
        lazy.close = lambda: None
        return lazy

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
    executor=None,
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
    executor : a started executor (:func:`~curvelab.executors.make_executor`) or a
        :class:`_LazyExecutor` to evaluate on instead of one made from ``workers`` / ``dask``
        (the caller closes it: :func:`optimize_model` keeps one pool for every stage)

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
    own = executor is None
    if own:
        executor = _LazyExecutor(ev, workers=workers, dask=dask, dask_timeout=dask_timeout)
    elif not isinstance(executor, _LazyExecutor):
        executor = _LazyExecutor.of(executor)
    bar = progress_bar(total=params.n_gen, desc="optimize", enabled=progress)
    try:
        bar.update(min(replay, params.n_gen))
        gen = 0
        while algo.has_next():
            pop = algo.ask()
            if pop is None or len(pop) == 0:
                break
            results = _evaluate(pop.get("X"), archive, ev, executor)
            _tell(algo, pop, results)
            gen += 1
            if gen <= replay:
                continue  # replayed from the checkpoint: its row is already in the history
            row = _history_row(gen, archive, ev, time.perf_counter() - t0, results)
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
        if own:
            executor.close()
    return replace(_result(ev, algo, archive, history, time.perf_counter() - t0), X0=state.X0)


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
    ok = (A[:, 2] <= vo_allowed(ev_b.VO, p.vo_tol)) & (
        A[:, 3] <= max(ev_b.thickness_violation, p.thickness_tol)
    )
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


# ----------------------------------------------------------------------------------------------
# The choice, on the full metric


def full_acceptable(f: Scores, baseline: Scores, params: OptimizeParams | None = None) -> bool:
    """Whether full-metric scores ``f`` may replace the geodesic field (``baseline``, also full):
    VE and the printed layers' thickness violations no worse, V_O within the run's tolerance,
    and with ``layer_budget="geodesic+10"`` at most 10 % more layers."""
    params = params or OptimizeParams()
    if not (f.finite and baseline.finite):
        return False
    ok = f.VE <= baseline.VE and f.VO <= vo_allowed(baseline.VO, params.vo_tol)
    nt, bt = f.n_thickness_violations, baseline.n_thickness_violations
    ok = ok and (bt < 0 or 0 <= nt <= bt)  # -1: not measured
    if params.layer_budget == "geodesic+10":
        ok = ok and f.n_layers <= (1.0 + LAYER_MARGIN) * baseline.n_layers
    return bool(ok)


def full_rank_key(f: Scores, baseline: Scores, params: OptimizeParams | None = None) -> tuple:
    """Sort key of full-metric scores: acceptable designs (:func:`full_acceptable`) that also
    beat the geodesic V_U first, then the other acceptable ones, then the rest; within each, by
    ``W1 VE / VE_geo + W2 V_U / V_U_geo`` (W = 1, 1 unless the run sets weights)."""
    params = params or OptimizeParams()
    if not f.finite:
        return (3, math.inf)
    w1, w2 = params.weights or (1.0, 1.0)
    total = w1 * f.VE / max(baseline.VE, 1e-12) + w2 * f.VU / max(baseline.VU, 1.0)
    if not full_acceptable(f, baseline, params):
        return (2, total)
    return (0 if f.VU < baseline.VU else 1, total)


@dataclass(frozen=True, eq=False)
class FullChoice:
    """The design chosen by the full metric (:func:`choose_by_full_metric`, then
    :func:`refine_by_full_metric` in :func:`optimize_model`).

    Attributes
    ----------
    x : (n_var,) GA vector of the chosen design, or None when the geodesic field is returned
    design : RBFDesign (the geodesic field's is uniform, all values 1)
    scores : Scores, full metric of the chosen design
    baseline : Scores, full metric of the geodesic field
    metrics : LayerMetrics of the chosen design (None when not measured: ``measure=False``)
    layers : list of Layer (as sliced) of the chosen design
    field : Field of the chosen design
    candidates : list of dicts, one per design scored by the full metric (the re-rank's in
        in-loop rank order, then the full-metric stage's, ``stage`` says which): its estimate
        and full scores, whether it is acceptable and chosen (the surrogate diagnostic)
    fallback : bool, True when no candidate was acceptable and the geodesic field is returned
    message : str, one line saying what was chosen and why
    index : int, the chosen row of the result's Pareto set, -1 when it is not one of them
    seconds : float, wall time of the re-rank (and of the full-metric stage, when run)
    params : OptimizeParams of the run (the acceptance tolerances)
    screened : int, designs sliced before the full metric (:func:`screen_by_slicing`)
    n_full : int, distinct designs scored by the full metric (the geodesic field not counted)
    rerank : FullChoice or None, the re-rank's own choice, before the full-metric stage
    refine_history : list of dicts, per generation of the full-metric stage
    X : list of the GA vectors scored by the full metric, in the order of ``candidates``
    """

    x: np.ndarray | None
    design: RBFDesign
    scores: Scores
    baseline: Scores
    metrics: object
    layers: list
    field: Field | None
    candidates: list
    fallback: bool
    message: str
    index: int = -1
    seconds: float = 0.0
    params: OptimizeParams | None = None
    screened: int = 0
    n_full: int = 0
    rerank: object = None
    refine_history: list = ()
    X: list = ()

    @property
    def beats_geodesic(self) -> bool:
        return not self.fallback and full_acceptable(self.scores, self.baseline, self.params)


def rerank_candidates(ev: Evaluator, result: OptimizeResult, k: int) -> list[np.ndarray]:
    """The ``k`` feasible evaluated designs (the whole archive, not only the final front) with
    the smallest worst normalised in-loop objective ``max(VE / VE_geo, V_U / V_U_geo)``: those
    the estimate says improve both objectives by the largest common margin. The in-loop choice
    comes first; infeasible designs fill up when too few are feasible; designs that give the
    same field (:meth:`~curvelab.design.Evaluator.design_key`) are taken once."""
    rows = []
    for x, s in result.all_scores:
        F, G = ev.objectives(s)
        if not s.finite:
            continue
        rows.append((0 if np.all(G <= 0) else 1, float(np.max(F)), x))
    rows.sort(key=lambda r: (r[0], r[1]))
    first = result.X[result.best]
    out, seen = [first], {ev.design_key(first)}
    for _, _, x in rows:
        if len(out) >= k:
            break
        key = ev.design_key(x)
        if key not in seen:
            seen.add(key)
            out.append(np.asarray(x, dtype=float))
    return out[: max(k, 1)]


class FineCache:
    """The sliced and full-metric scores of a run after its GA, one entry per distinct design.

    Keyed by objective and :meth:`~curvelab.design.Evaluator.design_key` (GA vectors that give
    the same field are scored once: copies in a batch, designs seen before, and every
    all-ones design, which is the geodesic field and answered by the baseline). Misses go to
    ``executor`` (:meth:`~curvelab.executors.SerialExecutor.scores`: the run's one pool), and
    ``on_new(entries)`` is called after each batch that scored something (the checkpoint;
    full-metric batches go in chunks of ``2 * workers``, so a kill loses at most one chunk).

    ``entries``: ``(x, Scores)`` in evaluation order (what a checkpoint stores, and what a resumed
    run starts from). ``requested``: per objective, the distinct non-geodesic designs asked for
    so far, whether answered from the cache or not: budgets count these, so a resumed run takes
    the same decisions as the uninterrupted one.
    """

    def __init__(self, ev: Evaluator, executor, entries=(), on_new=None, workers: int = 1):
        self.ev, self.executor, self.on_new, self.workers = ev, executor, on_new, workers
        self.entries: list = []
        self._scores: dict = {}
        self.requested = {"sliced": set(), "full": set()}
        self.computed = {"sliced": 0, "full": 0}
        for x, sc in entries:
            self._put(np.asarray(x, dtype=float), sc)

    @classmethod
    def on_pool(cls, ev: Evaluator, workers: int = 1, dask=None) -> FineCache:
        """A cache on a pool of its own (started on first use, closed by :meth:`close`)."""
        lazy = _LazyExecutor(ev, workers=workers, dask=dask)
        cache = cls(ev, lazy, workers=workers)
        cache._own = lazy
        return cache

    def close(self) -> None:
        """Close the pool of a cache made by :meth:`on_pool` (a given executor is left open)."""
        own = getattr(self, "_own", None)
        if own is not None:
            own.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def set_baseline(self, full: Scores) -> None:
        """Record the geodesic field's full scores when known already (not measured again)."""
        if self.known(self.geodesic_x(), "full") is None and full.finite:
            self._put(self.geodesic_x(), replace(full, source="full"))

    def _put(self, x: np.ndarray, sc: Scores) -> None:
        self._scores[(sc.source, self.ev.design_key(x))] = sc
        self.entries.append((x, sc))

    def geodesic_x(self) -> np.ndarray:
        x = self.ev.xl.copy()
        x[self.ev.value_genes] = 0.0
        return x

    def baseline(self, objective: str) -> Scores:
        """The geodesic field's scores by ``objective`` (computed once, in this process for
        "sliced", on the executor for "full")."""
        return self.scores([self.geodesic_x()], objective)[0]

    def known(self, x: np.ndarray, objective: str) -> Scores | None:
        return self._scores.get((objective, self.ev.design_key(x)))

    def scores(self, X: list, objective: str) -> list:
        """Scores of each row of ``X`` by ``objective`` ("sliced" or "full")."""
        keys = [self.ev.design_key(x) for x in X]
        todo, seen = [], set()
        for i, k in enumerate(keys):
            if k != b"geodesic":
                self.requested[objective].add(k)
            if (objective, k) not in self._scores and k not in seen:
                seen.add(k)
                todo.append(i)
        if todo:
            geo = [i for i in todo if keys[i] == b"geodesic"]
            rest = [i for i in todo if keys[i] != b"geodesic"]
            new = []
            if geo:  # the geodesic field itself, here (the metric's own workers)
                fld = self.ev.geodesic
                if objective == "sliced":
                    new.append((geo[0], sliced_scores(self.ev, fld)))
                else:
                    new.append((geo[0], full_metrics(self.ev, fld, workers=self.workers)[0]))
            for i, sc in new:
                self._put(np.asarray(X[i], dtype=float), replace(sc, source=objective))
            # the slow designs in chunks, each kept (on_new: the checkpoint) when it is done
            step = len(rest) if objective != "full" else max(2 * self.workers, 2)
            for a in range(0, len(rest), max(step, 1)):
                part = rest[a : a + step]
                out = self.executor().scores(np.asarray([X[i] for i in part]), objective)
                self.computed[objective] += len(part)
                for i, sc in zip(part, out, strict=True):
                    self._put(np.asarray(X[i], dtype=float), replace(sc, source=objective))
                if self.on_new is not None:
                    self.on_new(self.entries)
            if geo and not rest and self.on_new is not None:
                self.on_new(self.entries)
        return [self._scores[(objective, k)] for k in keys]

    def n_requested(self, objective: str) -> int:
        return len(self.requested[objective])


def _cache_for(ev: Evaluator, cache, workers: int):
    """``(cache, close)``: the given cache, or one on a pool of its own (closed by ``close``)."""
    if cache is not None:
        return cache, (lambda: None)
    cache = FineCache.on_pool(ev, workers)
    return cache, cache.close


def full_scores_of(ev: Evaluator, X: list, baseline: Scores | None = None, *, workers: int = 1,
                   objective: str = "full", cache: FineCache | None = None) -> list:  # fmt: skip
    """:class:`Scores` of GA vectors ``X`` by ``objective`` ("full" or "sliced"): through
    ``cache`` (the run's pool and its earlier answers), else in this process or a pool of
    ``workers`` processes made for this call (one evaluator each). ``baseline`` is not needed
    any more (kept for callers that pass it)."""
    cache, close = _cache_for(ev, cache, workers)
    try:
        return cache.scores(list(X), objective)
    finally:
        close()


def screen_by_slicing(ev: Evaluator, X: list, k: int, *, workers: int = 1,
                      cache: FineCache | None = None):  # fmt: skip
    """The middle fidelity: slice every design of ``X`` (:func:`~curvelab.design.sliced_scores`,
    ~1 s each) and keep, in the order given, the first ``k`` whose sliced layers have no more
    thickness violations than the geodesic field's; the least violating fill up when fewer pass.

    Returns
    -------
    kept : list of GA vectors (at most ``k``)
    sliced : dict ``x.tobytes() -> Scores`` (source "sliced") of every screened design
    baseline : Scores, the geodesic field's sliced scores
    """
    cache, close = _cache_for(ev, cache, workers)
    try:
        base = cache.baseline("sliced")
        S = cache.scores(list(X), "sliced")
    finally:
        close()
    limit = base.n_thickness_violations
    ok = [i for i, s in enumerate(S) if s.finite and s.n_thickness_violations <= limit]
    rest = sorted((i for i in range(len(X)) if i not in set(ok) and S[i].finite),
                  key=lambda i: S[i].n_thickness_violations)  # fmt: skip
    kept = [X[i] for i in (ok + rest)[:k]]
    return kept, {x.tobytes(): s for x, s in zip(X, S, strict=True)}, base


def surrogate_check(candidates: list) -> dict:
    """How the estimate ranked the re-scored designs against the full metric (is the surrogate
    exploited?): Spearman rank correlation of estimate and full VE and V_U over the candidate
    rows of a :class:`FullChoice`, the median full / estimate ratios, and how many were
    acceptable."""
    from scipy.stats import spearmanr

    rows = [r for r in candidates if np.isfinite(r["VE_full"]) and np.isfinite(r["VE_est"])]
    out = {"n": len(rows), "acceptable": int(sum(r["acceptable"] for r in candidates))}
    for key in ("VE", "VU"):
        e = np.array([r[f"{key}_est"] for r in rows])
        f = np.array([r[f"{key}_full"] for r in rows])
        rho = spearmanr(e, f).statistic if len(rows) >= 3 and np.ptp(e) > 0 else math.nan
        out[f"spearman_{key}"] = float(rho)
        ok = e > 0  # an estimate of 0 (no high-risk vertex expected) has no ratio
        ratio = float(np.median(f[ok] / e[ok])) if ok.any() else math.nan
        out[f"median_full_over_est_{key}"] = ratio
    return out


def _candidate_row(rank: int, est: Scores, full: Scores, ok: bool, stage: str = "rerank") -> dict:
    return {"rank": rank, "stage": stage, "VE_est": est.VE, "VU_est": est.VU, "VO_est": est.VO,
            "thickness_violation_est": est.thickness_violation, "layers_est": est.n_layers,
            "VE_full": full.VE, "VU_full": full.VU, "VO_full": full.VO, "SE_full": full.SE,
            "thickness_violations_full": full.n_thickness_violations,
            "layers_full": full.n_layers, "acceptable": ok, "chosen": False}  # fmt: skip


def _geodesic_design(ev: Evaluator) -> RBFDesign:
    return uniform_design(ev.mesh, ev.params.nb[0], eps=ev.params.rbf.eps)


def _choice_message(f: Scores, b: Scores, fallback: bool, n: int) -> str:
    if fallback:
        return (f"no RBF design of {n} scored by the full metric is at least as good as the "
                "geodesic field on VE and printed-layer thickness (V_O within tolerance): "
                "the geodesic field is returned")  # fmt: skip
    return (f"RBF design chosen among {n} by the full metric: VE {f.VE / b.VE - 1:+.1%}, "
            f"V_U {f.VU / max(b.VU, 1) - 1:+.1%}, V_O {int(f.VO)} vs {int(b.VO)}, "
            f"thickness violations {int(f.n_thickness_violations)} vs "
            f"{int(b.n_thickness_violations)}, layers {f.n_layers} vs {b.n_layers}")  # fmt: skip


def _choose_among(ev: Evaluator, result: OptimizeResult, X: list, full: list, rows: list,
                  base_full: Scores, *, workers: int, measure: bool, t0: float,
                  **extra) -> FullChoice:  # fmt: skip
    """The best of ``X`` by :func:`full_rank_key` if acceptable, else the geodesic field; its
    layers and metrics measured again when ``measure`` (the run folder needs them)."""
    p = ev.params
    keys = [full_rank_key(f, base_full, p) for f in full]
    best = min(range(len(X)), key=lambda i: keys[i]) if X else -1
    # the geodesic field itself (all values 1) chosen: nothing scored beats it
    fallback = best < 0 or not rows[best]["acceptable"] or ev.design_key(X[best]) == b"geodesic"
    if fallback:
        x, design, fld = None, _geodesic_design(ev), ev.geodesic
        sc = base_full
    else:
        x, design = X[best], ev.decode(X[best])
        fld = ev.field_of(X[best]) if measure else None
        rows[best]["chosen"] = True
        sc = full[best]
    lm, layers = None, []
    if measure:
        sc_m, lm, layers = full_metrics(ev, fld, workers=workers)
        if not fallback:
            sc = sc_m
    pareto = {xx.tobytes(): i for i, xx in enumerate(result.X)}
    return FullChoice(
        x=x, design=design, scores=sc, baseline=base_full, metrics=lm, layers=layers, field=fld,
        candidates=rows, fallback=fallback,
        message=_choice_message(sc, base_full, fallback, len(X)),
        index=pareto.get(x.tobytes(), -1) if x is not None else -1,
        seconds=time.perf_counter() - t0, params=p, X=list(X), **extra,
    )  # fmt: skip


def choose_by_full_metric(
    ev: Evaluator,
    result: OptimizeResult,
    k: int = 5,
    *,
    workers: int = 1,
    baseline: Scores | None = None,
    extra: list | None = None,
    screen: int | None = None,
    cache: FineCache | None = None,
    measure: bool = True,
) -> FullChoice:
    """Re-score ``k`` designs by the full metric and choose one, never worse than the geodesic
    field: the multi-fidelity step (the estimate ranks, the full metric chooses).

    Candidates: the ``screen`` best designs by the estimate (:func:`rerank_candidates`; default
    ``4 k``) are sliced (:func:`screen_by_slicing`, ~1 s each) and the first ``k``
    whose sliced layers are no thicker out of range than the geodesic field's go to the full
    metric (~20 s each), with the GA vectors in ``extra``; ``screen=0`` skips the slicing and
    sends the first ``k`` by the estimate. Choice: the best
    by :func:`full_rank_key` if it is acceptable (:func:`full_acceptable`: VE and printed-layer
    thickness violations no worse than the geodesic field's, V_O within tolerance); otherwise
    the geodesic field itself, with ``fallback=True`` and a message saying so.

    ``baseline``: the geodesic field's full scores when already known (else computed).
    ``workers``: processes for the full metric (one evaluator each), unless ``cache`` (a
    :class:`FineCache` on the run's pool) is given. ``measure=False`` skips measuring the
    chosen design's layers again (``metrics`` None, ``layers`` empty).
    """
    t0 = time.perf_counter()
    cache, close = _cache_for(ev, cache, workers)
    try:
        if baseline is not None:
            cache.set_baseline(baseline)
        base_full = baseline if baseline is not None else cache.baseline("full")
        screen = 4 * k if screen is None else int(screen)
        sliced = {}
        if screen > 0:
            X, sliced, _ = screen_by_slicing(ev, rerank_candidates(ev, result, max(screen, k)), k,
                                             cache=cache)  # fmt: skip
        else:
            X = rerank_candidates(ev, result, k)
        X = X + [np.asarray(x, float) for x in (extra or [])]
        full = cache.scores(X, "full")
    finally:
        close()
    est = {x.tobytes(): s for x, s in result.all_scores}
    p = ev.params
    rows = []
    for r, (x, f) in enumerate(zip(X, full, strict=True)):
        e = est.get(x.tobytes()) or ev.evaluate(x)[2]
        row = _candidate_row(r, e, f, full_acceptable(f, base_full, p))
        sl = sliced.get(x.tobytes())
        row["thickness_violations_sliced"] = sl.n_thickness_violations if sl else -1.0
        rows.append(row)
    return _choose_among(ev, result, X, full, rows, base_full, workers=workers, measure=measure,
                         t0=t0, screened=len(sliced), n_full=len(X))  # fmt: skip


# ----------------------------------------------------------------------------------------------
# The full-metric stage


@dataclass(frozen=True, kw_only=True)
class RefineParams:
    """The full-metric stage after the GA (:func:`refine_by_full_metric`): a (mu + lambda)
    evolution strategy that selects on the full metric itself.

    Attributes
    ----------
    full_evals : int >= 0, distinct designs the run scores by the full metric in all, the
        re-rank's included (the geodesic field not counted); 0: no stage after the re-rank
    children : int >= 1, full-metric evaluations per generation (lambda)
    parents : int >= 1, designs children are made from (mu: the best by the full metric)
    sigma : float > 0, first step of the log centre values (and log widths); 0.15: weights
        move by about 16 %
    sigma_pos : float >= 0, first step of the centre location genes (unit box)
    sigma_min, sigma_max : bounds of the adapted step (x 1.25 after a generation that improved
        the best design, x 0.7 otherwise)
    ve_screen : float, a child goes to the full metric only if its estimated VE is at most
        this factor of the geodesic field's estimate (the VE estimate is within a few per cent
        of the full metric; the V_U estimate is not used: it is what the GA exploited)
    screen_per_full : int >= 1, at most this many sliced screens per full evaluation
    keep_level : bool, value steps have zero mean over a child's active centres, so a step
        changes the field's shape, not its level: a uniform change of all weights only trades
        VE against V_U through the layer count (kitten, free layer budget, 24 children of plain
        steps: 19 had more layers, lower VE and higher V_U, none better by the sum)
    """

    full_evals: int = 100
    children: int = 12
    parents: int = 6
    sigma: float = 0.15
    sigma_pos: float = 0.03
    sigma_min: float = 0.02
    sigma_max: float = 0.6
    ve_screen: float = 1.02
    screen_per_full: int = 4
    keep_level: bool = True

    def __post_init__(self):
        for name, least in (("full_evals", 0), ("children", 1), ("parents", 1),
                            ("screen_per_full", 1)):  # fmt: skip
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < least:
                raise InputError(f"{name}: expected an integer >= {least}, got {v!r}")
        for name in ("sigma", "sigma_min", "sigma_max", "ve_screen"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{name}: must be > 0, got {v!r}")
        if not (np.isfinite(self.sigma_pos) and self.sigma_pos >= 0):
            raise InputError(f"sigma_pos: must be >= 0, got {self.sigma_pos!r}")
        if not self.sigma_min <= self.sigma_max:
            raise InputError(f"sigma_min: {self.sigma_min} is above sigma_max {self.sigma_max}")


def _children(ev: Evaluator, parents: list, n: int, sigma: float, sigma_pos: float,
              rng: np.random.Generator, keep_level: bool = False) -> np.ndarray:  # fmt: skip
    """``n`` children of ``parents`` (best first): a parent drawn with weight ``mu - rank``,
    half of the time crossed slot by slot with another one (a centre keeps its location, value
    and width together), then Gaussian steps on every value / width gene (``keep_level``: the
    value steps less their mean over the active centres) and, with probability 1/4 per slot, on
    the centre's location; clipped to the bounds."""
    mu = len(parents)
    w = np.arange(mu, 0, -1, dtype=float)
    w /= w.sum()
    off = 1 if ev._has_nb_gene else 0
    slot = ev._slot
    n_slots = (ev.n_var - off) // slot
    out = np.empty((n, ev.n_var))
    vals = ev.value_genes
    for j in range(n):
        x = np.array(parents[rng.choice(mu, p=w)], dtype=float)
        if mu > 1 and rng.random() < 0.5:
            y = parents[rng.choice(mu, p=w)]
            take = np.repeat(rng.random(n_slots) < 0.5, slot)
            x[off:] = np.where(take, y[off:], x[off:])
        step = sigma * rng.standard_normal(len(vals))
        if keep_level:
            k = ev.n_centres(x)
            step[:k] -= step[:k].mean()
        x[vals] += step
        if slot == 5:
            x[vals + 1] += sigma * rng.standard_normal(len(vals))
        move = rng.random(n_slots) < 0.25
        for s_i in np.flatnonzero(move):
            a = off + slot * s_i
            x[a : a + 3] += sigma_pos * rng.standard_normal(3)
        out[j] = np.clip(x, ev.xl, ev.xu)
    return out


def _passes_screen(s: Scores, base_sliced: Scores, base_full: Scores, ev: Evaluator,
                   rp: RefineParams) -> bool:  # fmt: skip
    """Whether a child's sliced scores leave it a chance of being acceptable by the full metric:
    V_O (exact in the estimate) within tolerance, the sliced layers' thickness violations no
    more than the geodesic field's, VE estimate within ``ve_screen`` of the geodesic
    estimate, and (``geodesic+10``) the layer count within the budget."""
    p = ev.params
    if not s.finite:
        return False
    ok = s.VO <= vo_allowed(base_full.VO, p.vo_tol)
    ok = ok and s.n_thickness_violations <= base_sliced.n_thickness_violations
    ok = ok and s.VE <= rp.ve_screen * base_sliced.VE
    if p.layer_budget == "geodesic+10":
        ok = ok and s.n_layers <= (1.0 + LAYER_MARGIN) * base_full.n_layers
    return bool(ok)


def refine_by_full_metric(
    ev: Evaluator,
    cache: FineCache,
    seeds: list,
    rp: RefineParams | None = None,
    *,
    progress: bool | None = None,
    history: list | None = None,
    on_generation=None,
) -> tuple[list, list, list]:
    """The full-metric stage: a (mu + lambda) evolution strategy on the full metric, started
    from ``seeds`` (GA vectors already scored by the full metric: the re-rank's designs) and the
    geodesic field (all values 1), selecting by :func:`full_rank_key` (acceptable designs that
    beat the geodesic V_U first, then by ``W1 VE / VE_geo + W2 V_U / V_U_geo``).

    Each generation makes children (:func:`_children`), slices them first (``cache``, sliced
    objective, ~1 s each) and sends the first ``children`` that pass the screen
    (:func:`_passes_screen`) to the full metric; the step grows after a generation that
    improved the best design and shrinks otherwise. It stops when the run has asked the full
    metric for ``rp.full_evals`` distinct designs (:attr:`FineCache.requested`, the re-rank's
    included) or the sliced screens allowed (``screen_per_full`` per full evaluation left at
    its start) are spent. Seeded from ``ev.params.seed``; every score comes through ``cache``,
    so a resumed run replays to the same designs.

    Returns
    -------
    X : list of GA vectors the stage scored by the full metric, in order
    full : list of their full Scores
    history : list of dicts with :data:`curvelab.checkpoint.FINE_HISTORY_KEYS`
    """
    rp = rp or RefineParams()
    t0 = time.perf_counter()
    p = ev.params
    base_full = cache.baseline("full")
    base_sliced = cache.baseline("sliced")
    rng = np.random.default_rng([p.seed, 7919])
    pool = [(np.asarray(x, float), f) for x, f in zip(seeds, cache.scores(list(seeds), "full"),
                                                       strict=True)]  # fmt: skip
    pool.append((cache.geodesic_x(), base_full))

    def key(item):
        return full_rank_key(item[1], base_full, p)

    def best_of(items):
        return min(items, key=key)

    sigma, ratio = rp.sigma, rp.sigma_pos / rp.sigma
    X_out, F_out, rows = [], [], []
    old = list(history or [])
    limit_sliced = cache.n_requested("sliced") + rp.screen_per_full * max(
        rp.full_evals - cache.n_requested("full"), 0
    )
    gen = 0
    bar_total = max(rp.full_evals - cache.n_requested("full"), 0)
    from curvelab.progress import progress as progress_bar

    bar = progress_bar(total=bar_total, desc="full metric", enabled=progress)
    try:
        while True:
            left = rp.full_evals - cache.n_requested("full")
            if left <= 0 or cache.n_requested("sliced") >= limit_sliced:
                break
            want = min(rp.children, left)
            before = key(best_of(pool))
            parents = [x for x, _ in sorted(pool, key=key)[: rp.parents]]
            chosen = []
            for _ in range(3):  # up to three screening rounds per generation
                cand = _children(ev, parents, 2 * want, sigma, sigma * ratio, rng,
                                 rp.keep_level)  # fmt: skip
                seen = {ev.design_key(c) for c in chosen}
                fresh = []
                for c in cand:
                    k = ev.design_key(c)
                    if k in seen or k == b"geodesic" or k in cache.requested["full"]:
                        continue
                    seen.add(k)
                    fresh.append(c)
                room = limit_sliced - cache.n_requested("sliced")
                fresh = fresh[: max(room, 0)]
                if not fresh:
                    break
                S = cache.scores(fresh, "sliced")
                chosen += [c for c, s in zip(fresh, S, strict=True)
                           if _passes_screen(s, base_sliced, base_full, ev, rp)]  # fmt: skip
                if len(chosen) >= want:
                    break
            chosen = chosen[:want]
            gen += 1
            if chosen:
                full = cache.scores(chosen, "full")
                X_out += chosen
                F_out += full
                pool += list(zip(chosen, full, strict=True))
                bar.update(len(chosen))
            improved = key(best_of(pool)) < before
            sigma = float(np.clip(sigma * (1.25 if improved else 0.7), rp.sigma_min,
                                  rp.sigma_max))  # fmt: skip
            b = best_of(pool)[1]
            row = {"gen": gen, "full_evals": cache.n_requested("full"),
                   "sliced_evals": cache.n_requested("sliced"),
                   "best_total": float(key(best_of(pool))[1]), "best_VE": float(b.VE),
                   "best_VU": float(b.VU), "sigma": sigma,
                   "s": time.perf_counter() - t0}  # fmt: skip
            rows.append(old[gen - 1] if gen <= len(old) else row)
            if on_generation is not None:
                on_generation(rows)
            if not chosen and sigma <= rp.sigma_min:
                break  # nothing passes the screen even with the smallest step
    finally:
        bar.close()
    return X_out, F_out, rows


def refine_choice(
    ev: Evaluator,
    result: OptimizeResult,
    first: FullChoice,
    cache: FineCache | None = None,
    refine: RefineParams | None = None,
    *,
    workers: int = 1,
    progress: bool | None = None,
    history: list | None = None,
    on_generation=None,
) -> FullChoice:
    """The full-metric stage after a re-rank (``first``, from :func:`choose_by_full_metric`
    with the same ``cache``), and the final choice among every design either scored: the best
    by :func:`full_rank_key` if acceptable, else the geodesic field. ``first`` is kept as the
    result's ``rerank``; the chosen design's layers and metrics are measured.

    ``cache``: the run's :class:`FineCache` (None: one on a pool of ``workers`` processes made
    for this call; a re-rank made with another cache is scored again, from that cache's answers
    only if it is the same). What ``curvelab tables`` needs after its re-rank.
    """
    refine = refine or RefineParams()
    t1 = time.perf_counter()
    cache, close = _cache_for(ev, cache, workers)
    try:
        X0 = list(first.X)
        cache.set_baseline(first.baseline)
        Xs, Fs, hist = refine_by_full_metric(ev, cache, X0, refine, progress=progress,
                                             history=history,
                                             on_generation=on_generation)  # fmt: skip
        X_all = X0 + Xs
        F_all = cache.scores(X_all, "full")
        base_full = first.baseline
        p = ev.params
        rr = [dict(r) for r in first.candidates]
        for i, (x, f) in enumerate(zip(Xs, Fs, strict=True)):
            s = cache.known(x, "sliced") or ev.evaluate(x)[2]
            row = _candidate_row(len(X0) + i, s, f, full_acceptable(f, base_full, p), "full")
            row["thickness_violations_sliced"] = s.n_thickness_violations
            rr.append(row)
        for row in rr:
            row["chosen"] = False
        return _choose_among(ev, result, X_all, F_all, rr, base_full, workers=workers,
                             measure=True, t0=t1, screened=first.screened,
                             n_full=cache.n_requested("full"), rerank=first,
                             refine_history=hist)  # fmt: skip
    finally:
        close()


def _moved(ev: Evaluator, a: FullChoice, b: FullChoice) -> dict:
    """How far choice ``b`` (after the full-metric stage) moved from choice ``a`` (the re-rank
    alone): full-metric ratios, and the RMS over tets of the change of the log weight the
    field uses (layer-budget scale included)."""

    def logw(c):
        if c.x is None:
            return np.zeros(ev.mesh.n_tets)
        return np.log(np.asarray(ev.field_of(c.x).weight, dtype=float).reshape(-1))

    d = logw(b) - logw(a)
    return {"VE_over_rerank": b.scores.VE / a.scores.VE,
            "VU_over_rerank": b.scores.VU / max(a.scores.VU, 1.0),
            "rms_dlog_weight": float(np.sqrt(np.mean(d**2))),
            "same_design": bool((a.x is None and b.x is None) or (
                a.x is not None and b.x is not None
                and ev.design_key(a.x) == ev.design_key(b.x)))}  # fmt: skip


@dataclass(frozen=True, eq=False)
class OptimizeRun:
    """One optimisation of a model, its design chosen and measured by the full metric
    (:func:`optimize_model`; what ``curvelab optimize`` writes).

    Attributes
    ----------
    mesh : TetMesh
    params : OptimizeParams
    result : OptimizeResult of the GA (its ``best`` is the in-loop choice)
    choice : FullChoice, the full-metric choice (the geodesic field when nothing beats it),
        after the full-metric stage; ``choice.rerank`` is the re-rank's own choice
    seconds_optimize : float, s, wall time of the GA
    rerank : int, how many designs the re-rank scored by the full metric
    resumed : bool
    refine : RefineParams of the full-metric stage
    seconds_refine : float, s, wall time of the full-metric stage
    moved : dict, how far the stage moved the choice from the re-rank's (:func:`_moved`)
    """

    mesh: TetMesh
    params: OptimizeParams
    result: OptimizeResult
    choice: FullChoice
    seconds_optimize: float
    rerank: int
    resumed: bool
    refine: RefineParams | None = None
    seconds_refine: float = 0.0
    moved: dict | None = None

    @property
    def design(self) -> RBFDesign:
        return self.choice.design

    @property
    def chosen(self) -> int:
        """Row of the chosen design in the result's Pareto set (-1: not in it, or geodesic)."""
        return self.choice.index

    @property
    def field(self) -> Field:
        return self.choice.field

    @property
    def layers(self) -> list:
        return self.choice.layers

    @property
    def metrics(self):
        return self.choice.metrics

    @property
    def baseline_full(self) -> Scores:
        return self.choice.baseline

    @property
    def beats_geodesic(self) -> dict:
        """Whether the chosen design beats the geodesic field, by the full metric."""
        f, b = self.choice.scores, self.baseline_full
        return {"VE": f.VE < b.VE, "V_U": f.VU < b.VU,
                "V_O_within_tolerance": f.VO <= vo_allowed(b.VO, self.params.vo_tol),
                "thickness_no_worse": f.n_thickness_violations <= b.n_thickness_violations,
                "fallback_to_geodesic": self.choice.fallback}  # fmt: skip


def _check_rerank(rerank) -> int:
    if isinstance(rerank, bool) or int(rerank) != rerank or rerank < 0:
        raise InputError(f"rerank: expected an integer >= 0, got {rerank!r}")
    return max(int(rerank), 1)


def fine_key(ev: Evaluator) -> str:
    """Content hash of what the sliced and full scores depend on beyond :func:`run_key`: the
    metric's parameters."""
    return hashlib.sha1(repr((run_key(ev), ev.metric_params)).encode()).hexdigest()


def _fine_state(ev: Evaluator, checkpoint, resume) -> Checkpoint | None:
    """The checkpoint a resumed run's fine stages start from (None: not resuming), checked."""
    if not resume:
        return None
    source = Path(checkpoint) if resume is True else Path(resume)
    state = _resume_state(ev, source, run_key(ev))
    if state.fine and state.fine_key != fine_key(ev):
        raise InputError(
            f"checkpoint {str(source)!r}: its full-metric scores were written with other metric "
            "parameters"
        )
    return state


def optimize_model(
    mesh: TetMesh,
    params: OptimizeParams | None = None,
    *,
    metric_params=None,
    rerank: int = 24,
    refine: RefineParams | int | None = None,
    workers: int = 1,
    dask=None,
    checkpoint=None,
    resume=False,
    progress: bool | None = None,
) -> OptimizeRun:
    """Optimise ``mesh`` (:func:`optimize`), choose a design by the full metric, improve it on
    the full metric and measure it.

    Parameters
    ----------
    mesh : TetMesh
    params : OptimizeParams
    metric_params : curvelab.metrics.MetricParams of the full metric
    rerank : int >= 0, re-score this many designs with the full metric and choose among them
        (:func:`choose_by_full_metric`); 0 or 1 checks the in-loop choice alone. Either way
        the result is never worse than the geodesic field (it is returned instead).
    refine : RefineParams of the full-metric stage (:func:`refine_by_full_metric`), or an int:
        ``RefineParams(full_evals=N)``; default 100 full-metric evaluations in all. The final
        choice is the best by the full metric of every design it scored (re-rank and stage),
        with the same acceptance rule.
    workers, dask, checkpoint, resume, progress : as for :func:`optimize`; one pool serves
        the GA, the slicing screen and the full metric. The checkpoint also keeps every
        sliced / full evaluation (after every batch), so a killed run resumes in any stage.

    Returns
    -------
    OptimizeRun
    """
    k = _check_rerank(rerank)
    if refine is None or isinstance(refine, int | np.integer) and not isinstance(refine, bool):
        refine = RefineParams(full_evals=100 if refine is None else int(refine))
    if not isinstance(refine, RefineParams):
        raise InputError(f"refine: expected RefineParams or an integer, got {refine!r}")
    t0 = time.perf_counter()
    ev = Evaluator(mesh, params, metric_params=metric_params)
    fine0 = _fine_state(ev, checkpoint, resume)
    executor = _LazyExecutor(ev, workers=workers, dask=dask)
    try:
        result = optimize(ev, workers=workers, dask=dask, checkpoint=checkpoint, resume=resume,
                          progress=progress, executor=executor)  # fmt: skip
        seconds = time.perf_counter() - t0
        archive = {np.asarray(x, float).tobytes(): sc for x, sc in result.all_scores}
        ga_state = Checkpoint(key=run_key(ev), X0=result.X0, archive=archive,
                              history=list(result.history))  # fmt: skip
        fhist = list(fine0.fine_history) if fine0 is not None else []
        ckpt = Path(checkpoint) if checkpoint is not None else None

        def save(entries, rows=None):
            if ckpt is not None:
                rows = rows if rows is not None else fhist
                state = replace(ga_state, fine=list(entries), fine_key=fine_key(ev),
                                fine_history=rows)  # fmt: skip
                save_checkpoint(ckpt, state)

        cache = FineCache(ev, executor, fine0.fine if fine0 is not None else (), on_new=save,
                          workers=workers)  # fmt: skip
        first = choose_by_full_metric(ev, result, k, workers=workers, cache=cache,
                                      measure=refine.full_evals <= 0)  # fmt: skip
        if refine.full_evals <= 0:
            return OptimizeRun(mesh=mesh, params=ev.params, result=result, choice=first,
                               seconds_optimize=seconds, rerank=k, resumed=bool(resume),
                               refine=refine)  # fmt: skip
        t1 = time.perf_counter()

        def on_gen(rows):
            fhist[:] = rows
            save(cache.entries, rows)

        choice = refine_choice(ev, result, first, cache, refine, workers=workers,
                               progress=progress, history=fhist, on_generation=on_gen)  # fmt: skip
        return OptimizeRun(mesh=mesh, params=ev.params, result=result, choice=choice,
                           seconds_optimize=seconds, rerank=k, resumed=bool(resume),
                           refine=refine, seconds_refine=time.perf_counter() - t1,
                           moved=_moved(ev, first, choice))  # fmt: skip
    finally:
        executor.close()


def optimize_rbf(
    mesh: TetMesh,
    params: OptimizeParams | None = None,
    *,
    base: np.ndarray | None = None,
    metric_params=None,
    rerank: int = 0,
    **kw,
) -> tuple[RBFDesign, Field, OptimizeResult]:
    """Optimise and return ``(design, field, result)`` — the entry point for ``compare``: with
    ``rerank > 0`` the design is chosen by the full metric among ``rerank`` designs
    (:func:`choose_by_full_metric`; ``result.choice`` holds it), the geodesic field's when none
    is at least as good; ``rerank=0`` (the default, for quick looks) keeps the in-loop choice
    unchecked (``result.choice`` is None: no full metric is run).

    Parameters
    ----------
    mesh : TetMesh
    params : OptimizeParams
    base : base vertex ids (default from ``params.base_tol``)
    metric_params : parameters for ``curvelab.metrics``
    rerank : int, designs re-scored by the full metric (0: the in-loop choice, unchecked)
    **kw : passed to :func:`optimize` (workers, dask, checkpoint, resume, seeds, progress)
    """
    k = _check_rerank(rerank)
    ev = Evaluator(mesh, params, base=base, metric_params=metric_params)
    result = optimize(ev, **kw)
    if rerank == 0:
        return result.best_design, ev.field_of(result.X[result.best]), result
    choice = choose_by_full_metric(ev, result, k, workers=kw.get("workers", 1))
    result = replace(result, choice=choice, best=choice.index if choice.index >= 0 else result.best)
    return choice.design, choice.field, result
