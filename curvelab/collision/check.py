"""The collision check of a toolpath: the points that meet printed material or the platform."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from curvelab.collision.nozzle import KIND_NAMES, METHODS, NONE, PLATFORM, Nozzle
from curvelab.collision.part import PrintedPart
from curvelab.errors import InputError


@dataclass(frozen=True, eq=False)
class CollisionReport:
    """Per-point collision results.

    Attributes
    ----------
    kind : (n,) int8, 0 none, 1 cone or tip (gouging), 2 holder (collision), 3 platform
    witness : (n,3) float64 a printed point inside the nozzle (NaN where none), mm
    per_layer : dict layer index -> number of points with a hit
    checked : int, toolpath points tested (printing moves and their endpoints)
    complete : bool, False when the check stopped early at ``max_hits``
    part : (n,) int8 index into ``nozzle.part_names`` of the highest part hit (-1: none or
        the platform)
    per_island : dict (layer, island) -> number of points with a hit
    """

    kind: np.ndarray
    witness: np.ndarray
    per_layer: dict
    checked: int
    nozzle: Nozzle = field(repr=False, default=None)
    complete: bool = True
    part: np.ndarray | None = field(repr=False, default=None)
    per_island: dict = field(default_factory=dict)

    @property
    def hit(self) -> np.ndarray:
        return self.kind > 0

    @property
    def hits(self) -> int:
        return int((self.kind > 0).sum())

    def counts(self) -> dict:
        """Points per hit kind: ``{"cone": .., "holder": .., "platform": ..}`` (cone: gouging,
        the tip included)."""
        return {name: int((self.kind == k).sum()) for k, name in KIND_NAMES.items()}

    def by_part(self) -> dict:
        """Points per nozzle part hit (the highest one per point), then ``platform``."""
        names = self.nozzle.part_names if self.nozzle is not None else ()
        out = {}
        if self.part is not None:
            for j, name in enumerate(names):
                out[name] = int((self.part == j).sum())
        out["platform"] = int((self.kind == PLATFORM).sum())
        return out

    def by_kind(self) -> dict:
        """Points per kind with the tip apart: ``{"tip", "cone", "holder", "platform"}``."""
        tip = self.by_part().get("tip", 0)
        c = self.counts()
        return {
            "tip": tip,
            "cone": c["cone"] - tip,
            "holder": c["holder"],
            "platform": c["platform"],
        }

    def summary(self) -> dict:
        """Counts for the toolpath report: hits by kind and by nozzle part, the checked points,
        the layers and islands with hits and the five worst of each (JSON-ready)."""
        worst = sorted(self.per_layer.items(), key=lambda kv: -kv[1])[:5]
        worst_i = sorted(self.per_island.items(), key=lambda kv: -kv[1])[:5]
        return {
            "hits": self.hits,
            **self.counts(),
            "by_kind": self.by_kind(),
            "by_part": self.by_part(),
            "checked": self.checked,
            "layers_with_hits": len(self.per_layer),
            "worst_layers": dict(worst),
            "islands_with_hits": len(self.per_island),
            "worst_islands": {f"layer {a} island {b}": c for (a, b), c in worst_i},
            "complete": self.complete,
        }


def checked_points(tp, *, include_travel: bool = False) -> np.ndarray:
    """Indices of the points :func:`check_collisions` tests: the ends of printing moves (every
    point with ``include_travel``), ``(k,)`` int64 ascending."""
    n = len(tp)
    tr = np.asarray(tp.travel, bool)
    test = ~tr
    if n:
        test[:-1] |= ~tr[1:]
    if include_travel:
        test[:] = True
    return np.flatnonzero(test)


def check_collisions(
    tp,
    part: PrintedPart,
    nozzle: Nozzle = Nozzle(),
    *,
    tolerance: float = 0.1,
    ignore: float | None = None,
    include_travel: bool = False,
    batch: int = 1024,
    max_hits: int | None = None,
    stride: int = 1,
    points: np.ndarray | None = None,
    method: str = "bvh",
    progress=None,
) -> CollisionReport:
    """Test the nozzle at every toolpath point against the beads printed before it.

    Parameters
    ----------
    tp : Toolpath (the one ``part`` was built from, or the same path oriented differently)
    part : PrintedPart
    nozzle : Nozzle
    tolerance : float, mm: a bead must reach deeper than this into the nozzle to count
    ignore : float, optional, mm: beads less than this above the tip plane are the layer being
        laid, which the flat tip face irons, and what lies under it (default: each point's local
        layer thickness); higher ones count wherever they meet the nozzle
    include_travel : bool, also test travel-only points (lifts); off by default
    batch : int, points per tree walk (speed and memory only)
    max_hits : int, optional: stop once more points than this have hits (the report then has
        ``complete = False`` and counts only the points checked so far)
    stride : int, test every stride-th point only (a quick estimate; 1 = every point)
    points : (k,) int, optional: test these point indices instead (``stride`` then applies
        to them)
    method : "bvh" (default) or "brute" (every bead laid before each point; slow, for checking)
    progress : callable wrapping an iterable, optional

    Returns
    -------
    CollisionReport
    """
    n = len(tp)
    if part.n_points != n:
        raise InputError(f"part: built from a toolpath of {part.n_points} points, this one has {n}")
    if not (math.isfinite(tolerance) and tolerance >= 0):
        raise InputError(f"tolerance: must be >= 0 mm, got {tolerance!r}")
    if not (isinstance(stride, int | np.integer) and stride >= 1):
        raise InputError(f"stride: must be an integer >= 1, got {stride!r}")
    if not (isinstance(batch, int | np.integer) and batch >= 1):
        raise InputError(f"batch: must be an integer >= 1, got {batch!r}")
    if method not in METHODS:
        raise InputError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    if points is None:
        idx = checked_points(tp, include_travel=include_travel)
    else:
        idx = np.unique(np.asarray(points, np.int64))
        if len(idx) and (idx[0] < 0 or idx[-1] >= n):
            bad = int(((idx < 0) | (idx >= n)).sum())
            raise InputError(f"points: {bad} indices outside [0, {n})")
    idx = idx[::stride]
    tips = np.asarray(tp.points, float)[idx]
    axes = np.asarray(tp.directions, float)[idx]
    lower = tp.thickness[idx] if ignore is None else np.full(len(idx), float(ignore))
    found = np.full(len(idx), -1, np.int64)
    wit = np.full((len(idx), 3), np.nan)
    chunks = list(range(0, len(idx), int(batch)))
    it = chunks if progress is None else progress(chunks, desc="collision")
    complete = True
    done = len(idx)
    for s0 in it:
        s = slice(s0, s0 + int(batch))
        found[s], wit[s] = part.hits(
            nozzle, tips[s], axes[s], idx[s], lower[s], tolerance=tolerance, method=method
        )
        if max_hits is not None and int((found[: s0 + int(batch)] >= 0).sum()) > max_hits:
            complete = False
            done = min(len(idx), s0 + int(batch))
            break
    kinds = nozzle.part_kinds()
    code = np.where(found >= 0, kinds[np.maximum(found, 0)], NONE).astype(np.int8)
    code[done:] = NONE
    found[done:] = -1
    if part.platform and done:
        low = _lowest(nozzle, tips[:done], axes[:done], part.up) - part.floor
        plat = np.flatnonzero((low < -tolerance) & (code[:done] == NONE))
        code[plat] = PLATFORM
        wit[plat] = tips[plat] - (tips[plat] @ part.up - part.floor)[:, None] * part.up
    kind = np.zeros(n, np.int8)
    witness = np.full((n, 3), np.nan)
    part_hit = np.full(n, -1, np.int8)
    kind[idx] = code
    witness[idx] = np.where((code > 0)[:, None], wit, np.nan)
    part_hit[idx] = found
    per, per_isl = {}, {}
    if n and kind.any():
        hk, hc = np.unique(tp.layer[kind > 0], return_counts=True)
        per = {int(a): int(b) for a, b in zip(hk, hc, strict=True)}
        li = np.stack([tp.layer[kind > 0], tp.island[kind > 0]], axis=1)
        pk, pc = np.unique(li, axis=0, return_counts=True)
        per_isl = {(int(a), int(b)): int(c) for (a, b), c in zip(pk, pc, strict=True)}
    return CollisionReport(
        kind=kind,
        witness=witness,
        per_layer=per,
        checked=int(min(done, len(idx))),
        nozzle=nozzle,
        complete=complete,
        part=part_hit,
        per_island=per_isl,
    )


def _lowest(nozzle: Nozzle, tips, axes, up):
    """Lowest height along ``up`` of the nozzle solid at each tip (exact for frustums)."""
    c = np.clip(axes @ up, -1.0, 1.0)
    s = np.sqrt(np.maximum(0.0, 1.0 - c * c))
    h0 = tips @ up
    best = np.full(len(tips), np.inf)
    for _, a0, a1, r0, r1 in nozzle.parts():
        for a, r in ((a0, r0), (a1, r1)):
            best = np.minimum(best, h0 + a * c - r * s)
    return best
