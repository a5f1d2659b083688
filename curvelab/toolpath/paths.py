"""Joining contours into one path per island, outside-in, with staggered seams."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from curvelab.errors import InputError
from curvelab.meshops import islands
from curvelab.toolpath.contours import Contour, _subdivide, iso_contours
from curvelab.toolpath.distance import boundary_distance, contour_values, refine_boundary
from curvelab.toolpath.types import GOLDEN_ANGLE_DEG, ToolpathParams

# ----------------------------------------------------------------------------------------------
# Joining contours into one path per island


@dataclass(frozen=True, eq=False)
class PathGeometry:
    """Toolpath positions before orientation: what does not depend on alpha/beta.

    Attributes
    ----------
    points : (n,3) float64, mm
    normals : (n,3) float64 unit layer normal P_N interpolated at each point
    mean_normals : (n,3) float64 unit P_avg of the point's layer (or island)
    thickness : (n,) float64 local layer thickness, mm
    layer : (n,) int64 layer index (``Layer.index``)
    island : (n,) int64 island index within the layer (0 the largest)
    travel : (n,) bool, the move into point i does not extrude (True at each island's start)
    level : (n,) int64 contour number from the boundary (0 outermost)
    loop : (n,) int64 loop number within its island, in printing order
    """

    points: np.ndarray
    normals: np.ndarray
    mean_normals: np.ndarray
    thickness: np.ndarray
    layer: np.ndarray
    island: np.ndarray
    travel: np.ndarray
    level: np.ndarray
    loop: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def _closest_on_loop(c: Contour, q: np.ndarray):
    """Segment id and parameter of the point of closed/open contour ``c`` closest to ``q``."""
    P = c.points
    Q = np.roll(P, -1, axis=0) if c.closed else np.vstack([P[1:], P[-1:]])
    d = Q - P
    dd = np.einsum("ij,ij->i", d, d)
    s = np.clip(np.einsum("ij,ij->i", q - P, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    X = P + s[:, None] * d
    dist = np.linalg.norm(X - q, axis=1)
    j = int(np.argmin(dist))
    return j, float(s[j]), float(dist[j])


def _rotate(c: Contour, j: int, s: float, V, F):
    """Loop ``c`` as a point sequence starting at parameter ``s`` of segment ``j``, closed.

    Returns (face, bary) per path point, the start repeated at the end for closed loops.
    """
    if not c.closed:
        # open line: walk from whichever end is nearer to the chosen point
        face, bary = c.face, c.bary
        if j >= len(c.points) / 2:
            face, bary = face[::-1], bary[::-1]
        return face, bary
    m = len(c.points)
    if s > 1 - 1e-9:
        j, s = (j + 1) % m, 0.0
    order = (j + np.arange(m)) % m
    face = c.face[order]
    bary = c.bary[order]
    if s > 1e-9:
        b_start = c.bary[j] + s * (c.bary_next[j] - c.bary[j])
        # start inside segment j; the segment j's own start goes to the end
        face = np.concatenate([[c.face[j]], c.face[order[1:]], [c.face[j]], [c.face[j]]])
        bary = np.vstack([b_start[None], c.bary[order[1:]], c.bary[j][None], b_start[None]])
    else:
        face = np.append(face, face[0])
        bary = np.vstack([bary, bary[:1]])
    return face, bary


def _seam_direction(avg: np.ndarray, angle_rad: float) -> np.ndarray:
    ref = np.array([1.0, 0.0, 0.0]) if abs(avg[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - (ref @ avg) * avg
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(avg, e1)
    return math.cos(angle_rad) * e1 + math.sin(angle_rad) * e2


def island_path(
    contours: list[Contour], V, F, *, start_dir=None, start_point=None, max_link: float = np.inf
):
    """Join an island's contours into one sequence, outside in.

    Level by level from the boundary; within a level the nearest loop next. The first loop
    starts at its point farthest along ``start_dir`` (the seam), or nearest to ``start_point``;
    every later loop at its point nearest to where the previous one ended.

    Returns
    -------
    face : (p,) int64, bary : (p,3), level : (p,) int64, travel : (p,) bool (True at the first
    point and where a connector is longer than ``max_link``), loop : (p,) int64 (loop number in
    printing order).
    """
    if not contours:
        z = np.zeros(0, np.int64)
        return z, np.zeros((0, 3)), z, np.zeros(0, bool), z
    remaining = sorted(range(len(contours)), key=lambda i: (contours[i].level, -contours[i].length))
    faces, barys, levels, travels, loops = [], [], [], [], []
    end = None
    first = True
    while remaining:
        lvl = contours[remaining[0]].level
        cand = [i for i in remaining if contours[i].level == lvl]
        if first:
            i = cand[0]  # the longest outermost loop
            c = contours[i]
            if start_point is not None:
                j, s, _ = _closest_on_loop(c, np.asarray(start_point, float))
            elif start_dir is not None:
                j, s = int(np.argmax(c.points @ start_dir)), 0.0
            else:
                j, s = 0, 0.0
            dist = 0.0
        else:
            best = None
            for i0 in cand:
                j0, s0, d0 = _closest_on_loop(contours[i0], end)
                if best is None or d0 < best[3]:
                    best = (i0, j0, s0, d0)
            i, j, s, dist = best
            c = contours[i]
        remaining.remove(i)
        f, b = _rotate(c, j, s, V, F)
        t = np.zeros(len(f), bool)
        t[0] = first or dist > max_link
        faces.append(f)
        barys.append(b)
        levels.append(np.full(len(f), c.level, np.int64))
        travels.append(t)
        loops.append(np.full(len(f), len(loops), np.int64))
        end = b[-1] @ V[F[f[-1]]]
        first = False
    return (
        np.concatenate(faces),
        np.vstack(barys),
        np.concatenate(levels),
        np.concatenate(travels),
        np.concatenate(loops),
    )


def _simplify(P, N, h, protect, *, tol: float, max_len: float, passes: int = 6):
    """Indices of points to keep: drop a point whose neighbours' chord passes within ``tol`` of
    it (and of its normal within 2 deg, its thickness within ``tol``) while the chord stays
    no longer than ``max_len``. Alternate candidates per pass, so no two neighbours go at once.
    """
    keep = np.arange(len(P))
    cos_tol = math.cos(math.radians(2.0))
    for _ in range(passes):
        if len(keep) < 3:
            break
        p, q, r = keep[:-2], keep[1:-1], keep[2:]
        d = P[r] - P[p]
        L = np.linalg.norm(d, axis=1)
        u = d / np.maximum(L, 1e-300)[:, None]
        w = P[q] - P[p]
        off = np.linalg.norm(w - np.einsum("ij,ij->i", w, u)[:, None] * u, axis=1)
        nm = N[p] + N[r]
        nm /= np.maximum(np.linalg.norm(nm, axis=1), 1e-300)[:, None]
        ok = (off < tol) & (L <= max_len) & ~protect[q]
        ok &= np.einsum("ij,ij->i", nm, N[q]) > cos_tol
        ok &= np.abs(h[q] - 0.5 * (h[p] + h[r])) < tol
        cand = np.flatnonzero(ok)
        if len(cand) == 0:
            break
        # no two adjacent candidates: keep every other one of each run
        run_start = np.r_[True, np.diff(cand) > 1]
        run_id = np.cumsum(run_start) - 1
        pos = np.arange(len(cand)) - np.flatnonzero(run_start)[run_id]
        drop = cand[pos % 2 == 0] + 1
        mask = np.ones(len(keep), bool)
        mask[drop] = False
        keep = keep[mask]
    return keep


def mean_normal(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted mean unit normal of a triangle mesh ``(3,)`` (zero vector if it cancels)."""
    c = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]).sum(axis=0)
    n = np.linalg.norm(c)
    return c / n if n > 1e-300 else np.zeros(3)


def layer_paths(layer, params: ToolpathParams, *, seam_index: int | None = None):
    """The contour path of one layer, every island, as arrays (see :class:`PathGeometry`).

    Parameters
    ----------
    layer : Layer (remeshed at about the line width for regular contours)
    params : ToolpathParams
    seam_index : int, optional, the seam turns by the golden angle per index (default: the
        layer's index); ignored when ``params.seam == "aligned"``.

    Returns
    -------
    dict of arrays ``points, normals, mean_normals, thickness, island, travel, level, loop``, plus
    ``islands`` (number of islands) and ``skipped`` (islands too narrow for one contour).
    """
    V, F = layer.V, np.asarray(layer.F, dtype=np.int64)
    avg_layer = mean_normal(V, F)
    k = layer.index if seam_index is None else seam_index
    angle = 0.0 if params.seam == "aligned" else math.radians(GOLDEN_ANGLE_DEG) * k
    out = {
        key: []
        for key in (
            "points",
            "normals",
            "mean_normals",
            "thickness",
            "island",
            "travel",
            "level",
            "loop",
        )
    }
    skipped = 0
    comps = islands(F)
    end = None
    order = []
    paths = []
    for comp in comps:
        Fi = F[comp]
        vid, Fl = np.unique(Fi, return_inverse=True)
        Vi, Fl, att, bnd = refine_boundary(
            V[vid],
            Fl.reshape(-1, 3),
            {"normals": layer.normals[vid], "thickness": layer.thickness[vid]},
            params.step,
        )
        # the outermost level bounds where the distance is needed (all of it to fill)
        reach = None if params.fill else params.line_width * (params.contours - 0.5)
        D = boundary_distance(Vi, Fl, np.flatnonzero(bnd), band=params.band, reach=reach)
        values = contour_values(D, params.line_width, None if params.fill else params.contours)
        cs = []
        for lvl, val in enumerate(values):
            for c in iso_contours(Vi, Fl, D, float(val), lvl):
                if c.length >= params.shortest_loop:
                    cs.append(_subdivide(c, Vi, Fl, params.segment))
        if not cs:
            skipped += 1
            continue
        avg = mean_normal(Vi, Fl) if params.mean_normal == "island" else avg_layer
        if not np.any(avg):
            avg = avg_layer if np.any(avg_layer) else np.array([0.0, 0.0, 1.0])
        paths.append((att, Fl, Vi, cs, avg))
    # islands in order: largest first, then the nearest to where the previous ended
    todo = list(range(len(paths)))
    while todo:
        if end is None:
            i = todo[0]
        else:
            dists = [np.min(np.linalg.norm(paths[t][3][0].points - end, axis=1)) for t in todo]
            i = todo[int(np.argmin(dists))]
        todo.remove(i)
        att, Fl, Vi, cs, avg = paths[i]
        sd = _seam_direction(avg, angle + 0.5 * len(order)) if end is None else None
        f, b, lv, tr, lp = island_path(
            cs, Vi, Fl, start_dir=sd, start_point=end, max_link=params.link
        )
        tri = Fl[f]
        P = np.einsum("pi,pij->pj", b, Vi[tri])
        N = np.einsum("pi,pij->pj", b, att["normals"][tri])
        nn = np.linalg.norm(N, axis=1, keepdims=True)
        N = N / np.where(nn > 0, nn, 1.0)
        h = np.einsum("pi,pi->p", b, att["thickness"][tri])
        protect = tr.copy()
        change = np.flatnonzero(np.diff(lp) != 0)
        protect[change] = True  # a loop's last point
        protect[change + 1] = True  # and the next one's first
        protect[-1] = True
        if params.simplify_tol > 0:
            k = _simplify(P, N, h, protect, tol=params.simplify_tol, max_len=params.segment)
            P, N, h, lv, tr, lp = P[k], N[k], h[k], lv[k], tr[k], lp[k]
        out["points"].append(P)
        out["normals"].append(N)
        out["mean_normals"].append(np.broadcast_to(avg, P.shape))
        out["thickness"].append(h)
        out["island"].append(np.full(len(P), len(order), np.int64))
        out["travel"].append(tr)
        out["level"].append(lv)
        out["loop"].append(lp)
        order.append(i)
        end = P[-1]
    res = {}
    for key, arrs in out.items():
        if arrs:
            res[key] = np.concatenate(arrs)
        else:
            res[key] = np.zeros(
                (0, 3) if key in ("points", "normals", "mean_normals") else 0,
                dtype=bool
                if key == "travel"
                else (np.int64 if key in ("island", "level", "loop") else float),
            )
    res["islands"] = len(comps)
    res["skipped"] = skipped
    return res


# ----------------------------------------------------------------------------------------------
# Print order (a collision lever)

PRINT_ORDERS = ("outside-in", "inside-out")


def _reversed_block(travel: np.ndarray) -> np.ndarray:
    """Travel flags of a point block walked backwards: the move into new point k is the old
    move into point m - k (the same segment), and the block starts with a travel."""
    m = len(travel)
    out = np.empty(m, bool)
    out[0] = True
    out[1:] = travel[m - 1 : 0 : -1]
    return out


def reorder_print(geom: PathGeometry, *, up=(0.0, 0.0, 1.0), contours: str = "outside-in"):
    """The same beads in another print order: within every layer the islands lowest first
    (by their lowest point along ``up``), so the nozzle at a later island never stands
    beside a taller island already printed; each island outside-in as planned or, with
    ``contours="inside-out"``, walked backwards (innermost loop first).

    Returns a new :class:`PathGeometry` (``island`` renumbered in the new order, ``loop``
    renumbered in printing order); the points, normals and thicknesses are unchanged.
    """
    if contours not in PRINT_ORDERS:
        raise InputError(f"contours: expected one of {', '.join(PRINT_ORDERS)}, got {contours!r}")
    up = np.asarray(up, float) / np.linalg.norm(up)
    n = len(geom)
    if n == 0:
        return geom
    key = np.asarray(geom.layer, np.int64) * (int(np.max(geom.island)) + 1) + geom.island
    start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    stop = np.r_[start[1:], n]
    height = np.asarray(geom.points, float) @ up
    low = np.array([height[a:b].min() for a, b in zip(start, stop, strict=True)])
    lay = np.asarray(geom.layer)[start]
    # the layers in their own order, within each the lowest island first
    first_of_layer: dict = {}
    for b, k in enumerate(lay.tolist()):
        first_of_layer.setdefault(k, b)
    blocks = sorted(range(len(start)), key=lambda b: (first_of_layer[lay[b]], low[b]))
    idx, travel, island, loop = [], [], [], []
    isl_of_layer: dict = {}
    for b in blocks:
        a, e = int(start[b]), int(stop[b])
        sel = np.arange(a, e)
        tr = np.asarray(geom.travel[a:e], bool).copy()
        tr[0] = True
        if contours == "inside-out":
            sel, tr = sel[::-1], _reversed_block(tr)
        lp = np.asarray(geom.loop)[sel]
        loop.append(np.cumsum(np.r_[0, lp[1:] != lp[:-1]]))
        k = int(lay[b])
        island.append(np.full(e - a, isl_of_layer.setdefault(k, 0), np.int64))
        isl_of_layer[k] += 1
        idx.append(sel)
        travel.append(tr)
    idx = np.concatenate(idx)
    return PathGeometry(
        points=np.asarray(geom.points)[idx],
        normals=np.asarray(geom.normals)[idx],
        mean_normals=np.asarray(geom.mean_normals)[idx],
        thickness=np.asarray(geom.thickness)[idx],
        layer=np.asarray(geom.layer)[idx],
        island=np.concatenate(island),
        travel=np.concatenate(travel),
        level=np.asarray(geom.level)[idx],
        loop=np.concatenate(loop),
    )
