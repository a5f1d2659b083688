"""Nozzle vectors (Eq. 12), extrusion (Eq. 13) and the assembled toolpath."""

from __future__ import annotations

import math

import numpy as np

from curvelab.errors import InputError
from curvelab.toolpath.paths import PathGeometry, layer_paths
from curvelab.toolpath.types import Toolpath, ToolpathParams

# ----------------------------------------------------------------------------------------------
# Orientation, extrusion, assembly


def nozzle_directions(
    normals: np.ndarray, mean_normals: np.ndarray, alpha: float, beta: float
) -> np.ndarray:
    """Eq. 12: ``P_V = normalise(alpha * P_avg + beta * P_N)``, row-wise.

    Parameters
    ----------
    normals : (n,3) unit P_N; mean_normals : (n,3) or (3,) unit P_avg; alpha, beta : float >= 0

    Returns
    -------
    (n,3) unit vectors. Where the blend cancels (P_avg opposite P_N) the normal P_N is used.
    """
    N = np.asarray(normals, dtype=float)
    A = np.broadcast_to(np.asarray(mean_normals, dtype=float), N.shape)
    P = alpha * A + beta * N
    n = np.linalg.norm(P, axis=1, keepdims=True)
    bad = n[:, 0] < 1e-9
    P = P / np.where(n > 0, n, 1.0)
    if bad.any():
        P[bad] = N[bad]
    return P


def extrusion(
    points: np.ndarray,
    thickness: np.ndarray,
    travel: np.ndarray,
    params: ToolpathParams = ToolpathParams(),
) -> np.ndarray:
    """Accumulated filament E (Eq. 13), mm, ``(n,)``; E[0] = 0.

    Each printing move i-1 -> i adds ``mu * l_e * d_n * h / (pi * r_m^2)`` with ``l_e`` its
    length and ``h`` the mean thickness of its ends; travel moves add nothing.
    """
    P = np.asarray(points, dtype=float)
    if len(P) == 0:
        return np.zeros(0)
    le = np.linalg.norm(np.diff(P, axis=0), axis=1)
    h = 0.5 * (thickness[1:] + thickness[:-1])
    r_m = params.filament_diameter / 2
    f = params.mu * le * params.nozzle_diameter * h / (math.pi * r_m**2)
    f[np.asarray(travel[1:], bool)] = 0.0
    return np.concatenate([[0.0], np.cumsum(f)])


def build_toolpath(
    geom: PathGeometry,
    params: ToolpathParams = ToolpathParams(),
    *,
    alpha: float | None = None,
    beta: float | None = None,
) -> Toolpath:
    """Orient (Eq. 12), add travel lifts, and extrude (Eq. 13) a :class:`PathGeometry`.

    ``alpha``/``beta`` override ``params``. With ``params.travel_lift > 0`` every travel into
    point i (i > 0) becomes three moves: up along P_V from point i-1, across, and down onto i.
    """
    a = params.alpha if alpha is None else float(alpha)
    b = params.beta if beta is None else float(beta)
    if not (a >= 0 and b >= 0 and a + b > 0):
        raise InputError(f"alpha, beta: must be >= 0 and not both 0, got {a}, {b}")
    d = nozzle_directions(geom.normals, geom.mean_normals, a, b)
    P, h, lay, isl, tr = geom.points, geom.thickness, geom.layer, geom.island, geom.travel.copy()
    if len(P):
        tr[0] = True
    lift = params.travel_lift
    if lift > 0 and len(P) > 1:
        j = np.flatnonzero(tr[1:]) + 1  # travel into j
        if len(j):
            n = len(P)
            # new index of each original point after inserting 2 per travel
            shift = np.zeros(n, np.int64)
            shift[j] = 2
            pos = np.arange(n) + np.cumsum(shift)
            m = n + 2 * len(j)
            P2 = np.empty((m, 3))
            d2 = np.empty((m, 3))
            h2 = np.empty(m)
            lay2 = np.empty(m, np.int64)
            isl2 = np.empty(m, np.int64)
            tr2 = np.zeros(m, bool)
            P2[pos], d2[pos], h2[pos], lay2[pos], isl2[pos], tr2[pos] = P, d, h, lay, isl, tr
            up1, up2 = pos[j] - 2, pos[j] - 1
            P2[up1] = P[j - 1] + lift * d[j - 1]
            d2[up1], h2[up1], lay2[up1], isl2[up1] = d[j - 1], h[j - 1], lay[j - 1], isl[j - 1]
            P2[up2] = P[j] + lift * d[j]
            d2[up2], h2[up2], lay2[up2], isl2[up2] = d[j], h[j], lay[j], isl[j]
            tr2[up1] = tr2[up2] = True
            P, d, h, lay, isl, tr = P2, d2, h2, lay2, isl2, tr2
    E = extrusion(P, h, tr, params)
    return Toolpath(
        points=P, directions=d, thickness=h, extrusion=E, layer=lay, island=isl, travel=tr
    )


def plan_geometry(layers, params: ToolpathParams = ToolpathParams(), *, progress=None):
    """Contour paths of every layer, concatenated (:class:`PathGeometry`) plus a small report.

    Returns
    -------
    geom : PathGeometry
    report : dict with ``islands``, ``skipped_islands`` (too narrow for one contour) and
        ``empty_layers`` (layer indices with no path).
    """
    it = layers if progress is None else progress(layers, desc="toolpath")
    return _assemble([(layer, layer_paths(layer, params)) for layer in it])


def contour_layers(layers, params: ToolpathParams, *, split: bool, workers: int = 1,
                   progress=None):  # fmt: skip
    """``(layers, geom, report)``: the layers split where the contours run (``split``, see
    :func:`~curvelab.toolpath.layers_for_contours`; as given otherwise) and their
    :func:`plan_geometry`, layer by layer in ``workers`` processes (each layer is independent:
    the same paths, bit for bit, on any number of workers)."""
    from curvelab.executors import check_workers, map_runs, runs_of

    runs = runs_of(list(layers), check_workers(workers))
    done = map_runs(_split_and_contour, runs, params, split, workers=workers, progress=progress,
                    desc="toolpath")  # fmt: skip
    pairs = [pair for run in done for pair in run]
    geom, report = _assemble(pairs)
    return [layer for layer, _ in pairs], geom, report


def _split_and_contour(layers, params: ToolpathParams, split: bool) -> list:
    from curvelab.toolpath.refine import layers_for_contours

    layers = layers_for_contours(layers, params) if split else layers
    return [(layer, layer_paths(layer, params)) for layer in layers]


def _assemble(pairs) -> tuple[PathGeometry, dict]:
    """One :class:`PathGeometry` and the report from ``(layer, layer_paths(layer))`` pairs."""
    parts = []
    islands = skipped = 0
    empty = []
    for layer, r in pairs:
        islands += r["islands"]
        skipped += r["skipped"]
        if len(r["points"]) == 0:
            empty.append(int(layer.index))
            continue
        r["layer"] = np.full(len(r["points"]), layer.index, np.int64)
        parts.append(r)
    keys = (
        "points",
        "normals",
        "mean_normals",
        "thickness",
        "layer",
        "island",
        "travel",
        "level",
        "loop",
    )
    if parts:
        cat = {k: np.concatenate([p[k] for p in parts]) for k in keys}
    else:
        cat = {
            k: np.zeros((0, 3))
            if k in ("points", "normals", "mean_normals")
            else np.zeros(0, bool if k == "travel" else (float if k == "thickness" else np.int64))
            for k in keys
        }
    geom = PathGeometry(**{k: np.ascontiguousarray(v) for k, v in cat.items()})
    return geom, {"islands": islands, "skipped_islands": skipped, "empty_layers": empty}


def plan_toolpath(layers, params: ToolpathParams = ToolpathParams(), *, progress=None) -> Toolpath:
    """Toolpath over all ``layers`` in order (:func:`plan_geometry` then :func:`build_toolpath`).

    Parameters
    ----------
    layers : sequence of Layer, in printing order (remeshed at the line width for regular
        contours, see :func:`curvelab.remesh.remesh_layers`)
    params : ToolpathParams
    progress : callable wrapping an iterable, ``progress(iterable, desc=...)``, optional
        (e.g. :func:`curvelab.progress.progress`)
    """
    geom, _ = plan_geometry(layers, params, progress=progress)
    return build_toolpath(geom, params)


def print_time(tp: Toolpath, params: ToolpathParams = ToolpathParams()) -> dict:
    """Print-time estimate from the feed rates: seconds printing, travelling, and in total.

    Only path length counts (no acceleration, no rotary-axis limits), so it is a lower bound.
    """
    if len(tp) < 2:
        return {"print_s": 0.0, "travel_s": 0.0, "total_s": 0.0, "print_mm": 0.0, "travel_mm": 0.0}
    le = np.linalg.norm(np.diff(tp.points, axis=0), axis=1)
    tr = np.asarray(tp.travel[1:], bool)
    pm, tm = float(le[~tr].sum()), float(le[tr].sum())
    ps, ts = pm / params.print_speed, tm / params.travel_speed
    return {"print_s": ps, "travel_s": ts, "total_s": ps + ts, "print_mm": pm, "travel_mm": tm}
