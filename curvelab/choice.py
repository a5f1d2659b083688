"""The choice of an RBF design on the full metric, and the full-metric search after the GA.

:func:`choose_by_full_metric` re-ranks the GA's archive (estimate rank, then slicing, then the
full metric of the best) and accepts a design only when it is no worse than the geodesic field
(:func:`full_acceptable`); :func:`refine_by_full_metric` / :func:`refine_choice` search
on from the re-ranked designs with the full metric ((mu+lambda), :class:`RefineParams`).
The search ranks its parents by :func:`full_rank_key` (the sum of the two ratios); the choice
among everything scored is by :func:`full_choice_key` (both gains at once, each against its
margin, :data:`CHOICE_MARGINS`).
:class:`FineCache` keeps every sliced / full-metric evaluation once per design. The GA itself
is :mod:`curvelab.optimize`, which calls these from :func:`~curvelab.optimize.optimize_model`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from curvelab.design import (
    LAYER_MARGIN,
    Evaluator,
    OptimizeParams,
    full_metrics,
    sliced_scores,
    vo_allowed,
)
from curvelab.errors import InputError
from curvelab.estimate import Scores
from curvelab.field import Field
from curvelab.optimize import OptimizeResult, _LazyExecutor
from curvelab.rbf import RBFDesign, uniform_design

__all__ = [
    "FullChoice",
    "full_acceptable",
    "full_rank_key",
    "CHOICE_MARGINS",
    "margin_fraction",
    "full_choice_key",
    "rerank_candidates",
    "full_scores_of",
    "screen_by_slicing",
    "surrogate_check",
    "choose_by_full_metric",
    "FineCache",
    "RefineParams",
    "refine_by_full_metric",
    "refine_choice",
]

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
    """Sort key of full-metric scores in the full-metric search (its parents and step size):
    acceptable designs (:func:`full_acceptable`) that also beat the geodesic V_U first, then
    the other acceptable ones, then the rest; within each, by ``W1 VE / VE_geo + W2 V_U /
    V_U_geo`` (W = 1, 1 unless the run sets weights). The choice itself is
    :func:`full_choice_key`."""
    params = params or OptimizeParams()
    if not f.finite:
        return (3, math.inf)
    w1, w2 = params.weights or (1.0, 1.0)
    total = w1 * f.VE / max(baseline.VE, 1e-12) + w2 * f.VU / max(baseline.VU, 1.0)
    if not full_acceptable(f, baseline, params):
        return (2, total)
    return (0 if f.VU < baseline.VU else 1, total)


#: The relative gains over the geodesic field that the choice asks of VE and of V_U at once
#: (issue 11's Table 1 margins: VE -15 %, V_U -25 %; the paper's Table 1 has VE -12..-42 %,
#: V_U -23..-49 %). They only weigh the two gains against each other in the choice.
CHOICE_MARGINS = (0.15, 0.25)


def margin_fraction(f: Scores, baseline: Scores, margins=CHOICE_MARGINS) -> float:
    """The smaller of the two full-metric gains over the geodesic field, each as a fraction of
    its margin: ``min((1 - VE / VE_geo) / m_VE, (1 - V_U / V_U_geo) / m_VU)``; 1 when both
    margins are reached, below 0 when one objective is worse than the geodesic field's."""
    g_ve = 1.0 - f.VE / max(baseline.VE, 1e-12)
    g_vu = 1.0 - f.VU / max(baseline.VU, 1.0)
    return float(min(g_ve / margins[0], g_vu / margins[1]))


def full_choice_key(f: Scores, baseline: Scores, params: OptimizeParams | None = None) -> tuple:
    """Sort key of the choice among full-metric scores: the tiers of :func:`full_rank_key`, then
    the largest common gain, each objective's gain as a fraction of its margin
    (:func:`margin_fraction`, larger first) up to 1 (both margins reached), then
    ``VE / VE_geo + V_U / V_U_geo``. With the run's weights set, the weighted sum alone (what
    the user asked for).

    Why not the sum alone: it lets a large V_U gain pay for a small VE gain (YogaNew, 40 x 25
    and 100 full-metric designs, geodesic+10: the sum chose V_U -54.6 %, VE -11.8 % where V_U
    -47.9 %, VE -14.2 % was scored). Why the margins and not the plain relative gains: the
    plain max-min follows the objective that moves least and takes a design 0.02 % better on
    VE for 29 points less V_U (the same run: V_U -18.9 %, VE -14.2 %). Why up to 1: past both
    margins they ask nothing more, and the sum decides (YogaNew, free layer count: without the
    cap V_U -58.9 %, VE -43.1 % over the sum's V_U -52.3 %, VE -50.2 %)."""
    params = params or OptimizeParams()
    tier, total = full_rank_key(f, baseline, params)
    if params.weights is not None or not f.finite:
        return (tier, total, total)
    return (tier, -min(margin_fraction(f, baseline), 1.0), total)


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
    a batch's full-metric designs are all handed to the workers at once and kept in order,
    ``on_new`` after every ``2 * workers`` of them, so a kill loses what was in flight only).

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
            # the slow designs all handed out at once, one task each (no worker waits at a chunk
            # end); kept in order, on_new (the checkpoint) after every 2 * workers of them
            step = len(rest) if objective != "full" else max(2 * self.workers, 2)
            rows = np.asarray([X[i] for i in rest], dtype=float)
            jobs = self.executor().submit_scores(rows, objective) if rest else []
            for n, (i, job) in enumerate(zip(rest, jobs, strict=True), 1):
                self.computed[objective] += 1
                self._put(np.asarray(X[i], dtype=float), replace(job.result(), source=objective))
                if self.on_new is not None and (n % step == 0 or n == len(rest)):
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
    """The best of ``X`` by :func:`full_choice_key` if acceptable, else the geodesic field; its
    layers and metrics measured again when ``measure`` (the run folder needs them)."""
    p = ev.params
    keys = [full_choice_key(f, base_full, p) for f in full]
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
    by :func:`full_choice_key` if it is acceptable (:func:`full_acceptable`: VE and printed-layer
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
    beat the geodesic V_U first, then by ``W1 VE / VE_geo + W2 V_U / V_U_geo``). The designs it
    scores do not depend on the choice rule (:func:`full_choice_key`), which is applied after.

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
    by :func:`full_choice_key` if acceptable, else the geodesic field. ``first`` is kept as the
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
