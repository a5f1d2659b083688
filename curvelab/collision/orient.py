"""Automatic alpha/beta (Eq. 12): one alpha for the model, fewest collisions, overhang rule."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from curvelab.collision.check import CollisionReport, check_collisions
from curvelab.collision.nozzle import Nozzle
from curvelab.collision.part import PrintedPart
from curvelab.errors import InputError

# ----------------------------------------------------------------------------------------------
# Automatic alpha/beta


@dataclass(frozen=True, eq=False)
class OrientResult:
    """Outcome of :func:`auto_orient`.

    Attributes
    ----------
    alpha, beta : float, the chosen Eq. 12 weights (beta = 1 - alpha)
    hits : int, toolpath points with a hit at the chosen weights
    overhang_violations : int, at the chosen weights
    baseline_violations : int, with plain normals (alpha = 0): the overhang bound
    evaluated : tuple of (alpha, hits, violations), in evaluation order; hits are counted on
        every ``search_stride``-th point, inf where counting stopped early, None where the
        overhang bound ruled the value out
    report : CollisionReport at the chosen weights
    """

    alpha: float
    beta: float
    hits: int
    overhang_violations: int
    baseline_violations: int
    evaluated: tuple
    report: CollisionReport

    @property
    def excluded(self) -> tuple:
        """``(alpha, violations)`` of the values the overhang bound ruled out, by alpha."""
        return tuple(sorted((a, v) for a, h, v in self.evaluated if h is None))


def auto_orient(
    geom,
    nozzle: Nozzle = Nozzle(),
    *,
    layers=None,
    mesh=None,
    params=None,
    part: PrintedPart | None = None,
    coarse: int = 5,
    refine: int = 2,
    max_violations: int | None = None,
    tolerance: float = 0.1,
    search_stride: int = 4,
    progress=None,
) -> OrientResult:
    """Search alpha in [0, 1] (beta = 1 - alpha) for the fewest collision hits, coarse to fine.

    A grid of ``coarse`` values is evaluated, then ``refine`` times a 5-point grid around the
    best value so far (each a quarter as wide). Best: overhang violations at most
    ``max_violations`` (default: those of plain normals, alpha = 0), then fewest hits, then the
    smallest alpha (the nozzle as close to the layer normal as the part allows). Values that
    break the overhang bound are not collision-checked. The search counts hits on every
    ``search_stride``-th point and stops counting a value once it is worse than the best so
    far; the chosen value is then checked at every point.

    Parameters
    ----------
    geom : PathGeometry from :func:`curvelab.toolpath.plan_geometry`
    nozzle : Nozzle
    layers, mesh : the layers ``geom`` was planned on and their TetMesh, for the overhang check
        (:func:`curvelab.toolpath.overhang_check`); without them the check is skipped
    params : ToolpathParams (travel lift, extrusion, mean-normal scope), optional
    part : PrintedPart of this path, optional (built from it otherwise, with ``mesh.up``)

    Returns
    -------
    OrientResult
    """
    from curvelab.toolpath import ToolpathParams, build_toolpath, overhang_check

    params = ToolpathParams() if params is None else params
    if coarse < 2 or refine < 0:
        raise InputError(f"coarse >= 2 and refine >= 0 expected, got {coarse}, {refine}")
    if part is None:
        tp0 = build_toolpath(geom, params, alpha=0.0, beta=1.0)
        up = None if mesh is None else mesh.up
        floor = None if mesh is None else float((mesh.V @ mesh.up).min())
        part = PrintedPart(tp0, up=up, floor=floor)
    cache = {}
    check = layers is not None and mesh is not None

    def violations(alpha):
        if not check:
            return 0
        return overhang_check(
            layers, mesh, alpha=alpha, beta=1 - alpha, mean_normal_scope=params.mean_normal
        ).violations

    base_v = violations(0.0)
    limit = base_v if max_violations is None else int(max_violations)

    def evaluate(alpha):
        alpha = round(float(alpha), 6)
        if alpha not in cache:
            v = violations(alpha) if alpha > 0 else base_v
            if v > limit:
                cache[alpha] = (None, v, None)
            else:
                tp = build_toolpath(geom, params, alpha=alpha, beta=1 - alpha)
                done = [h for h, _, r in cache.values() if h is not None and r.complete]
                bound = min(done) if done else None  # worse than the best: stop counting
                rep = check_collisions(
                    tp, part, nozzle, tolerance=tolerance, max_hits=bound, stride=search_stride
                )
                cache[alpha] = (rep.hits if rep.complete else np.inf, v, rep)
        return cache[alpha]

    def key(alpha):
        h, v, _ = cache[alpha]
        return (h is None, np.inf if h is None else h, alpha)

    grid = np.linspace(0.0, 1.0, coarse)
    step = float(grid[1] - grid[0])
    todo = list(grid)
    for _ in range(refine):
        todo.append(None)  # marker: refine around the best so far
    it = todo if progress is None else progress(todo, desc="auto-orient")
    for a in it:
        if a is not None:
            evaluate(a)
            continue
        best = min(cache, key=key)
        lo, hi = max(0.0, best - step), min(1.0, best + step)
        step = (hi - lo) / 4
        for b in np.linspace(lo, hi, 5):
            evaluate(b)
    best = min(cache, key=key)
    h, v, rep = cache[best]
    if rep is None:  # nothing met the overhang bound: plain normals, checked anyway
        best, v = 0.0, base_v
    tp = build_toolpath(geom, params, alpha=best, beta=1 - best)
    rep = check_collisions(tp, part, nozzle, tolerance=tolerance)  # every point
    h = rep.hits
    ev = tuple((a, cache[a][0], cache[a][1]) for a in cache)
    return OrientResult(
        alpha=float(best),
        beta=float(1 - best),
        hits=int(h),
        overhang_violations=int(v),
        baseline_violations=int(base_v),
        evaluated=ev,
        report=rep,
    )
