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
on evaluating. Results do not depend on the executor.

Parallel runs (:mod:`curvelab.executors`): the pool starts once per run, on Linux by forking
workers that share this process's evaluator; a generation's rows go out in decreasing chunks,
and the previous generation's checkpoint is written while they evaluate; the final Pareto set is
decoded on the workers. Off Linux workers start with "spawn", so a script that calls
:func:`optimize` with ``workers > 1`` there needs an ``if __name__ == "__main__":`` guard.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from curvelab.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from curvelab.design import (
    CONSTRAINTS,
    LARGE,
    Evaluator,
    EvaluatorSpec,
    OptimizeParams,
    full_metrics,
    full_scores,
    thickness_response,
    vo_allowed,
)
from curvelab.errors import InputError
from curvelab.estimate import EstimateParams, Scores
from curvelab.executors import check_workers, make_executor
from curvelab.field import Field
from curvelab.rbf import RBFDesign
from curvelab.tetmesh import TetMesh

if TYPE_CHECKING:
    from curvelab.choice import FullChoice, RefineParams

__all__ = [
    "OptimizeResult",
    "OptimizeRun",
    "optimize",
    "optimize_model",
    "optimize_rbf",
    "fine_key",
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


def _submit(X: np.ndarray, archive: dict, ev: Evaluator, executor):
    """Start evaluating the rows of ``X`` not in ``archive`` on ``executor()``; the returned
    ``finish()`` waits for them, puts them into ``archive`` and gives ``(F, G, scores)`` per row
    of ``X``. Between the two the caller's serial work overlaps the workers' evaluations."""
    keys = [np.asarray(x, dtype=float).tobytes() for x in X]
    todo = [i for i, k in enumerate(keys) if k not in archive]
    job = executor().submit(X[todo]) if todo else None

    def finish() -> list:
        if job is not None:
            for i, r in zip(todo, job.result(), strict=True):
                archive[keys[i]] = r[2]
        return [ev.objectives(archive[k]) for k in keys]

    return finish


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


class _Best:
    """Best feasible VE and V_U and the feasible count over an archive that only grows (in
    insertion order): each entry is looked at once, not once per generation."""

    def __init__(self, ev: Evaluator):
        self.ev, self.seen = ev, 0
        self.best = {"VE": math.inf, "VU": math.inf, "feasible": 0}

    def update(self, archive: dict) -> dict:
        if len(archive) > self.seen:
            for s in itertools.islice(archive.values(), self.seen, None):
                if not s.finite:
                    continue
                _, G = self.ev.objectives(s)
                if np.all(G <= 0):
                    self.best["feasible"] += 1
                    self.best["VE"] = min(self.best["VE"], s.VE)
                    self.best["VU"] = min(self.best["VU"], s.VU)
            self.seen = len(archive)
        return self.best


def _history_row(gen: int, archive: dict, ev: Evaluator, seconds: float, results: list,
                 best: _Best | None = None) -> dict:  # fmt: skip
    """Generation ``gen``'s row: evaluations so far, best feasible VE / V_U, feasible count,
    and the rejection rates of this generation's candidates (:func:`_rejection_rates`)."""
    b = (best or _Best(ev)).update(archive)
    return {"gen": gen, "evals": len(archive), "best_VE": b["VE"], "best_VU": b["VU"],
            "feasible": b["feasible"], "s": seconds, **_rejection_rates(results)}  # fmt: skip


def run_key(ev: Evaluator) -> str:
    """Content hash of model, base, parameters and objective: what a checkpoint must match
    (``n_gen`` is not part of it, so a resumed run may have a larger budget)."""
    h = hashlib.sha1()
    for a in (ev.mesh.V, ev.mesh.T, ev.base):
        h.update(np.ascontiguousarray(a).tobytes())
    p = ev.params
    h.update(repr((p.rbf, p.nb, p.pop_size, p.seed, p.weights, p.se_penalty, p.thickness_tol,
                   p.base_tol, p.t_factor, p.estimate, ev.objective_name, p.layer_budget,
                   p.vo_tol, p.init_spread, p.heat_refine)).encode())  # fmt: skip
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
    check_workers(workers)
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
    best = _Best(ev)

    def report(row: dict) -> None:  # generation row["gen"]'s checkpoint, bar and callback
        if ckpt is not None:
            save_checkpoint(ckpt, replace(state, archive=archive, history=history))
        bar.update(1)
        bar.set_postfix(VE=f"{row['best_VE']:.4g}", VU=f"{row['best_VU']:.4g}",
                        ok=row["feasible"])  # fmt: skip
        if callback is not None:
            callback(row["gen"], row)

    try:
        bar.update(min(replay, params.n_gen))
        gen, pending = 0, None
        while algo.has_next():
            pop = algo.ask()
            if pop is None or len(pop) == 0:
                break
            finish = _submit(pop.get("X"), archive, ev, executor)
            if pending is not None:  # the last generation's report, while this one evaluates
                report(pending)
                pending = None
            results = finish()
            _tell(algo, pop, results)
            gen += 1
            if gen <= replay:
                continue  # replayed from the checkpoint: its row is already in the history
            pending = _history_row(gen, archive, ev, time.perf_counter() - t0, results, best)
            history.append(pending)
        if pending is not None:
            report(pending)
        out = _result(ev, algo, archive, history, time.perf_counter() - t0, executor)
    finally:
        bar.close()
        if own:
            executor.close()
    return replace(out, X0=state.X0)


def _result(ev: Evaluator, algo, archive: dict, history: list, seconds: float,
            executor=None) -> OptimizeResult:  # fmt: skip
    """The final Pareto set; its designs are decoded on the run's workers when it has any
    (with the geodesic layer budget each takes a Poisson solve)."""
    opt = algo.opt if algo.opt is not None and len(algo.opt) else algo.pop
    X = np.asarray(opt.get("X"), dtype=float)
    F = np.asarray(opt.get("F"), dtype=float)
    CV = np.asarray(opt.get("CV"), dtype=float).reshape(-1)
    order = np.lexsort(F.T[::-1])
    X, F, CV = X[order], F[order], CV[order]
    feasible = CV <= 0
    scores = [archive[x.tobytes()] for x in X]
    started = getattr(executor, "executor", None)
    designs = started.designs(X) if started is not None else [ev.decode(x) for x in X]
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
    response : dict, the chosen field's realised against intended change of layer thickness
        (:func:`~curvelab.design.thickness_response`; None for the geodesic field)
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
    response: dict | None = None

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


def _response(ev: Evaluator, choice) -> dict | None:
    """The chosen field's thickness response (:func:`~curvelab.design.thickness_response`),
    None when the geodesic field is returned or the field was not made."""
    if choice.fallback or choice.field is None:
        return None
    return thickness_response(ev, choice.field)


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
    from curvelab.choice import (
        FineCache,
        RefineParams,
        _moved,
        choose_by_full_metric,
        refine_choice,
    )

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
                               refine=refine, response=_response(ev, first))  # fmt: skip
        t1 = time.perf_counter()

        def on_gen(rows):
            fhist[:] = rows
            save(cache.entries, rows)

        choice = refine_choice(ev, result, first, cache, refine, workers=workers,
                               progress=progress, history=fhist, on_generation=on_gen)  # fmt: skip
        return OptimizeRun(mesh=mesh, params=ev.params, result=result, choice=choice,
                           seconds_optimize=seconds, rerank=k, resumed=bool(resume),
                           refine=refine, seconds_refine=time.perf_counter() - t1,
                           moved=_moved(ev, first, choice),
                           response=_response(ev, choice))  # fmt: skip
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
    from curvelab.choice import choose_by_full_metric

    k = _check_rerank(rerank)
    ev = Evaluator(mesh, params, base=base, metric_params=metric_params)
    result = optimize(ev, **kw)
    if rerank == 0:
        return result.best_design, ev.field_of(result.X[result.best]), result
    choice = choose_by_full_metric(ev, result, k, workers=kw.get("workers", 1))
    result = replace(result, choice=choice, best=choice.index if choice.index >= 0 else result.best)
    return choice.design, choice.field, result


# the full-metric choice and stage live in curvelab.choice; their names stay importable here
def __getattr__(name: str):  # PEP 562: only names this module does not define
    from curvelab import choice

    try:
        return getattr(choice, name)
    except AttributeError:
        raise AttributeError(f"module 'curvelab.optimize' has no attribute {name!r}") from None
