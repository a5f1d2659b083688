"""Directions for the repair: the sampled cap, angles, frames, the turn rate along a path and
its smoothing, and the admissibility and ranking of candidate directions."""

from __future__ import annotations

import math

import numpy as np

CAP_DEG = 60.0  # first search cap around the local layer normal, deg (not from the paper; the
# proof search covers the rest of the admissible set)
STEP_DEG = 5.0  # angular spacing of the sampled directions, deg


def _unit(X: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(X, axis=-1, keepdims=True)
    return X / np.where(n > 0, n, 1.0)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between unit rows, radians (atan2 form: exact near 0 and pi)."""
    c = np.einsum("...j,...j->...", a, b)
    s = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.arctan2(s, c)


def _frame(N: np.ndarray):
    """Two unit vectors ``(k,3)`` completing each unit row of ``N`` to a right-handed frame."""
    helper = np.where(np.abs(N[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    u = _unit(np.cross(N, helper))
    return u, np.cross(N, u)


def cap_directions(cap_deg: float = CAP_DEG, step_deg: float = STEP_DEG) -> np.ndarray:
    """Sampled directions of a cap around +z: rings every ``step_deg`` up to ``cap_deg``, each
    with points about ``step_deg`` apart, ``(k,3)`` unit, the pole first.

    >>> cap_directions(10, 5).shape
    (20, 3)
    """
    out = [np.array([[0.0, 0.0, 1.0]])]
    for th in np.arange(step_deg, cap_deg + 1e-9, step_deg):
        t = math.radians(th)
        m = max(1, round(2 * math.pi * math.sin(t) / math.radians(step_deg)))
        ph = 2 * math.pi * np.arange(m) / m
        out.append(
            np.stack(
                [math.sin(t) * np.cos(ph), math.sin(t) * np.sin(ph), np.full(m, math.cos(t))],
                axis=1,
            )
        )
    return np.vstack(out)


def turn_per_mm(points: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Direction change per mm of path between consecutive points, deg/mm, ``(n-1,)``; moves
    shorter than 1e-9 mm give inf where the direction changes and 0 where it does not."""
    L = np.linalg.norm(np.diff(points, axis=0), axis=1)
    ang = np.degrees(_angle(directions[1:], directions[:-1]))
    with np.errstate(divide="ignore", invalid="ignore"):
        r = ang / L
    return np.where(L > 1e-9, r, np.where(ang > 1e-9, np.inf, 0.0))


def _clamp(d: np.ndarray, c: np.ndarray, ang: np.ndarray) -> np.ndarray:
    """Rows of ``d`` rotated towards ``c`` until within ``ang`` (radians) of it."""
    th = _angle(d, c)
    over = th > ang
    if not over.any():
        return d
    out = d.copy()
    dd, cc, aa = d[over], c[over], ang[over]
    u = dd - np.einsum("ij,ij->i", dd, cc)[:, None] * cc
    nu = np.linalg.norm(u, axis=1)
    fallback = _frame(cc)[0]
    u = np.where((nu > 1e-12)[:, None], u / np.where(nu > 1e-12, nu, 1.0)[:, None], fallback)
    out[over] = np.cos(aa)[:, None] * cc + np.sin(aa)[:, None] * u
    return out


def _smooth(D0, D_fixed, fixed, S, rate, rounds: int = 4):
    """Directions ``D0`` bent towards the fixed ones: each free point is clamped into the cones
    ``rate * path distance`` (radians) around the nearest fixed point before and after it."""
    n = len(D0)
    D = D0.copy()
    D[fixed] = D_fixed[fixed]
    if not fixed.any():
        return D
    ar = np.arange(n)
    prev = np.maximum.accumulate(np.where(fixed, ar, -1))
    nxt = np.minimum.accumulate(np.where(fixed, ar, n)[::-1])[::-1]
    free = ~fixed
    hp = free & (prev >= 0)
    hn = free & (nxt < n)
    ap = np.where(hp, rate * (S - S[np.maximum(prev, 0)]), np.inf)
    an = np.where(hn, rate * (S[np.minimum(nxt, n - 1)] - S), np.inf)
    cp = D[np.maximum(prev, 0)]
    cn = D[np.minimum(nxt, n - 1)]
    near = (ap < math.pi) | (an < math.pi)
    idx = np.flatnonzero(near)
    d = D[idx]
    for _ in range(rounds):
        d = _clamp(d, cn[idx], an[idx])
        d = _clamp(d, cp[idx], ap[idx])
    D[idx] = d
    return D


def _clamp_pass(D, fixed, lim, project=None):
    """One forward clamp of the rows of ``D`` in place: each free row ``k`` into the cone of
    half-angle ``lim[k-1]`` around row ``k-1`` as it stands after the clamp (a recurrence),
    then, with ``project(rows, dirs) -> dirs``, mapped by it (e.g. into its admissible set).

    Only fronts move: a row changes only where the move into it breaks the bound, and a change
    travels on while it changes the next row. All fronts advance together, one row a step;
    a front running into rows another front already set recomputes them from their values at
    the start of the pass, so the result is that of the sequential recurrence.
    """
    n = len(D)
    if n < 2:
        return D
    init = D.copy()
    k = np.arange(1, n)
    k = k[~fixed[k]]
    k = k[_angle(init[k], init[k - 1]) > lim[k - 1]]
    while len(k):
        new = _clamp(init[k], D[k - 1], lim[k - 1])
        if project is not None:
            new = project(k, new)
        moved = (new != D[k]).any(axis=1)
        D[k] = new
        k = k[moved] + 1
        k = k[k < n]
        k = k[~fixed[k]]
    return D


def _smooth_path(D0, D_fixed, fixed, L, rate, passes: int = 2, project=None):
    """Directions ``D0`` clamped along the whole path so that each move ``k -> k+1`` of length
    ``L[k]`` turns by at most ``rate * L[k]`` (radians), forward then backward, the fixed
    points held at ``D_fixed``; each clamped row mapped by ``project`` where given (see
    :func:`_clamp_pass`; rows numbered along the path)."""
    D = np.where(fixed[:, None], D_fixed, D0)
    lim = rate * np.asarray(L, float)
    n = len(D)
    back = None if project is None else (lambda k, x: project(n - 1 - k, x))
    for _ in range(passes):
        D = _clamp_pass(D, fixed, lim, project)
        D = _clamp_pass(D[::-1].copy(), fixed[::-1], lim[::-1], back)[::-1].copy()
    return D


def _admissible(dirs, up, outward, tilt_rad, over_rad, waive=None):
    """(k, m) admissibility of candidate directions ``dirs (k,m,3)``: within the tilt limit
    and, at a boundary point whose rule is not waived (``waive (k,)``), the overhang rule."""
    ok = _angle(dirs, up[None, None, :]) <= tilt_rad + 1e-12
    has = np.isfinite(outward[:, 0])
    if waive is not None:
        has &= ~np.asarray(waive, bool)
    if has.any():
        ang = _angle(dirs[has], outward[has][:, None, :])
        ok[has] &= ang < over_rad
    return ok


def _rank(dirs, target, outward, over_rad):
    """(k, m) search order of candidates: those that keep the overhang rule by their angle to
    ``target``, then those that break it (admissible only where the rule is waived) by how far
    they break it (their angle to the outward normal over the bound) plus their angle to
    ``target`` (of two that break it alike, the one that turns less)."""
    cost = _angle(dirs, target[:, None, :])
    has = np.isfinite(outward[:, 0])
    if has.any():
        ang = _angle(dirs[has], outward[has][:, None, :])
        cost[has] = np.where(ang < over_rad, cost[has], 2 * math.pi + ang - over_rad + cost[has])
    return cost


def _towards_admissible(lo, hi, up, outward, tilt_rad, over_rad, waive, steps: int = 8):
    """Per row, ``hi`` where it is admissible (:func:`_admissible`), else the farthest
    direction from ``lo`` (admissible) towards ``hi`` along the great circle between them
    that bisection (``steps`` halvings) finds admissible, ``(k,3)``."""
    ok = _admissible(hi[:, None, :], up, outward, tilt_rad, over_rad, waive)[:, 0]
    out = np.where(ok[:, None], hi, lo)
    idx = np.flatnonzero(~ok)
    a, b = lo[idx].copy(), hi[idx].copy()
    for _ in range(steps):
        s = a + b
        ns = np.linalg.norm(s, axis=1)
        mid = np.where((ns > 1e-9)[:, None], s / np.where(ns > 1e-9, ns, 1.0)[:, None], a)
        w = None if waive is None else waive[idx]
        m = _admissible(mid[:, None, :], up, outward[idx], tilt_rad, over_rad, w)[:, 0]
        a[m] = mid[m]
        b[~m] = mid[~m]
    out[idx] = a
    return out


def _nearest_admissible(x, start, up, outward, tilt_rad, over_rad, waive, rounds: int = 4):
    """Per row, ``x`` where it is admissible (:func:`_admissible`), else a nearby admissible
    direction: ``x`` turned onto the tilt limit (towards ``up``) and onto the overhang bound
    (towards the outward normal, where the rule holds), in turns (``rounds``); where that
    is still not admissible, :func:`_towards_admissible` from ``start`` (admissible), ``(k,3)``."""
    out = x.copy()
    idx = np.flatnonzero(~_admissible(x[:, None, :], up, outward, tilt_rad, over_rad, waive)[:, 0])
    if not len(idx):
        return out
    y = x[idx]
    o = outward[idx]
    rule = np.isfinite(o[:, 0]) & (True if waive is None else ~np.asarray(waive, bool)[idx])
    k = len(idx)
    for _ in range(rounds):
        y = _clamp(y, np.broadcast_to(up, (k, 3)), np.full(k, tilt_rad))
        if rule.any():
            y[rule] = _clamp(y[rule], o[rule], np.full(int(rule.sum()), over_rad - 1e-9))
    w = None if waive is None else np.asarray(waive, bool)[idx]
    good = _admissible(y[:, None, :], up, o, tilt_rad, over_rad, w)[:, 0]
    out[idx[good]] = y[good]
    b = idx[~good]
    wb = None if waive is None else np.asarray(waive, bool)[b]
    out[b] = _towards_admissible(start[b], x[b], up, outward[b], tilt_rad, over_rad, wb)
    return out


def _smooth_following(smoother, start, D, held, follow, up, outward, tilt_rad, over_rad, waive):
    """``smoother(start, D, held, project)`` (:func:`_smooth_path`) with the points ``follow``
    (indices, not held; ``start`` admissible there) smoothed like the others but kept
    admissible (``waive``: rows whose overhang rule is set aside): each clamp of one of them
    is mapped into its admissible set, near the clamped direction (:func:`_nearest_admissible`),
    so that its neighbours follow it there. A smoother that ignores ``project``
    (:func:`_smooth`) has its followers moved in after."""
    isf = np.zeros(len(start), bool)
    isf[follow] = True

    def project(k, x):
        m = isf[k]
        if not m.any():
            return x
        i = k[m]
        x = x.copy()
        x[m] = _nearest_admissible(x[m], start[i], up, outward[i], tilt_rad, over_rad, waive[i])
        return x

    out = smoother(start, D, held, project)
    ok = _admissible(out[follow][:, None, :], up, outward[follow], tilt_rad, over_rad,
                     waive[follow])[:, 0]  # fmt: skip
    b = follow[~ok]
    out[b] = _nearest_admissible(out[b], start[b], up, outward[b], tilt_rad, over_rad, waive[b])
    return out
