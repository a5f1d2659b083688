"""Per-point repair of the nozzle directions: free where a free direction exists, infeasible
where none does, within the turn-rate bound and the overhang rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import make_toolpath
from curvelab.collision import Nozzle, PrintedPart, check_collisions
from curvelab.errors import InputError
from curvelab.repair import (
    _angle,
    cap_directions,
    geometry_index,
    path_frames,
    repair_orientation,
    turn_per_mm,
)
from curvelab.toolpath import PathGeometry, Toolpath, ToolpathParams, build_toolpath

# a long slim nozzle without a body: reaches 2.5 mm sideways at most
SLIM = Nozzle(
    cone_half_angle=10.0, cone_height=10.0, holder_diameter=4.0, holder_height=40.0, body=()
)


_tp = make_toolpath


def _line(a, b, step=0.5):
    n = int(np.ceil(np.linalg.norm(np.subtract(b, a)) / step)) + 1
    return np.linspace(a, b, n)


def _stack(lines, layers, dirs):
    P, L, T, D = [], [], [], []
    for line, k, d in zip(lines, layers, dirs, strict=True):
        P.append(line)
        L.append(np.full(len(line), k))
        t = np.zeros(len(line), bool)
        t[0] = True
        T.append(t)
        D.append(np.broadcast_to(d, line.shape))
    return _tp(np.vstack(P), np.vstack(D), np.concatenate(L), np.concatenate(T))


def wall_then_floor(tilt_deg: float):
    """A 20 mm wall at x = 0 (printed sideways), then a floor line at x = 3 whose nozzle leans
    ``tilt_deg`` into the wall."""
    zs = np.arange(0.5, 20.01, 0.5)
    lines = [_line([0, -10, z], [0, 10, z]) for z in zs] + [_line([3, -5, 0.5], [3, 5, 0.5])]
    a = -math.radians(tilt_deg)
    dirs = [np.array([1.0, 0, 0])] * len(zs) + [np.array([math.sin(a), 0, math.cos(a)])]
    return _stack(lines, list(range(len(zs))) + [100], dirs)


def slot(width: float = 3.0, length: float = 20.0):
    """Two 10 mm walls ``width`` apart (x = -w/2, +w/2) and ``length`` long, then a line along
    the middle half of the slot's bottom."""
    zs = np.arange(0.5, 10.01, 0.5)
    h, e = width / 2, length / 2
    lines, dirs = [], []
    for z in zs:
        lines += [_line([-h, -e, z], [-h, e, z]), _line([h, e, z], [h, -e, z])]
        dirs += [np.array([-1.0, 0, 0]), np.array([1.0, 0, 0])]
    lines.append(_line([0, -e / 2, 0.5], [0, e / 2, 0.5]))
    dirs.append(np.array([0, 0, 1.0]))
    layers = list(np.repeat(np.arange(len(zs)), 2)) + [100]
    return _stack(lines, layers, dirs)


def test_cap_directions_cover_the_cap_evenly():
    C = cap_directions(60, 5)
    assert np.allclose(np.linalg.norm(C, axis=1), 1)
    ang = np.degrees(np.arccos(np.clip(C[:, 2], -1, 1)))
    assert ang.max() == pytest.approx(60) and ang[0] == 0
    # every direction of the cap lies within one step of a sample
    rng = np.random.default_rng(0)
    t = np.radians(rng.uniform(0, 60, 2000))
    p = rng.uniform(0, 2 * np.pi, len(t))
    X = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=1)
    nearest = np.degrees(np.arccos(np.clip(X @ C.T, -1, 1))).min(axis=1)
    assert nearest.max() < 5.0


def test_turn_per_mm_is_the_angle_over_the_length():
    P = np.array([[0, 0, 0], [2.0, 0, 0], [2.0, 0, 0]])
    t = math.radians(10)
    D = np.array([[0, 0, 1.0], [math.sin(t), 0, math.cos(t)], [math.sin(t), 0, math.cos(t)]])
    assert np.allclose(turn_per_mm(P, D), [5.0, 0.0])


def test_a_nozzle_tilted_into_a_wall_is_found_and_repaired():
    tp = wall_then_floor(60.0)
    floor = tp.layer == 100
    before = check_collisions(tp, PrintedPart(tp, platform=False), SLIM)
    assert before.hit[floor].sum() >= 0.8 * floor.sum() and not before.hit[~floor].any()
    rate = 10.0
    # the wall floats (no platform): a tilt limit of 90 deg keeps the nozzle from reaching
    # under it
    res = repair_orientation(
        tp, SLIM, platform=False, max_turn_deg_per_mm=rate, tilt_limit_deg=90.0
    )
    assert res.hits_before == before.hits and res.hits_after == 0
    assert res.converged and len(res.infeasible) == 0 and len(res.unresolved) == 0
    assert set(res.repaired.tolist()) == set(np.flatnonzero(before.hit).tolist())
    again = check_collisions(res.toolpath, PrintedPart(res.toolpath, platform=False), SLIM)
    assert again.hits == 0
    # the wall is untouched; repaired floor points lean less into the wall than asked
    assert np.allclose(res.directions[~floor], tp.directions[~floor])
    d0 = _angle(tp.directions, np.array([0, 0, 1.0]))
    d1 = _angle(res.directions, np.array([0, 0, 1.0]))
    assert (d1[res.repaired] < d0[res.repaired]).all()
    # nearest the Eq. 12 direction: a little more lean (one step of the cap) collides
    i = res.repaired
    lean = d1[i] + math.radians(5.0)
    more = np.stack([-np.sin(lean), np.zeros(len(i)), np.cos(lean)], axis=1)
    tp_more = Toolpath(**{k: getattr(tp, k).copy() for k in tp.__dataclass_fields__})
    tp_more.directions[i] = more
    hit_more = check_collisions(tp_more, PrintedPart(tp_more, platform=False), SLIM, points=i)
    assert hit_more.hit[i].mean() > 0.5
    # the turn-rate bound holds along the whole path
    assert res.max_turn_deg_per_mm <= rate * (1 + 1e-6)
    tr = turn_per_mm(res.toolpath.points, res.directions)
    assert tr[~res.toolpath.travel[1:]].max() <= rate * (1 + 1e-6)


def test_the_repair_keeps_the_overhang_rule_where_it_binds():
    tp = wall_then_floor(60.0)
    floor = np.flatnonzero(tp.layer == 100)
    up = np.tile([0, 0, 1.0], (len(tp), 1))  # the floor's layer normal; the caps centre there
    kw = {"platform": False, "tilt_limit_deg": 90.0, "normals": up}
    free = repair_orientation(tp, SLIM, **kw)
    assert free.hits_after == 0
    # an outward normal at the floor points that rules out the unconstrained choice: 150 deg
    # from its mean direction, in the x-z plane
    c = free.directions[free.repaired].mean(axis=0)
    c /= np.linalg.norm(c)
    t = math.atan2(c[0], c[2]) + math.radians(150)
    out = np.full((len(tp), 3), np.nan)
    out[floor] = [math.sin(t), 0, math.cos(t)]
    assert (np.degrees(_angle(free.directions[floor], out[floor])) >= 135).any()
    res = repair_orientation(tp, SLIM, outward=out, **kw)
    assert res.hits_after == 0 and len(res.infeasible) == 0
    ang = np.degrees(_angle(res.directions[floor], out[floor]))
    assert (ang < 135).all()
    assert res.overhang_after == 0 and res.max_turn_deg_per_mm <= 10 * (1 + 1e-6)


def test_a_point_in_a_narrow_slot_is_infeasible_not_repaired():
    tp = slot(3.0)
    bottom = np.flatnonzero(tp.layer == 100)
    res = repair_orientation(tp, Nozzle(), platform=False)
    assert res.hits_before >= len(bottom) - 2
    inf = set(res.infeasible.tolist())
    assert inf and inf <= set(bottom.tolist())
    assert not inf & set(res.repaired.tolist())
    assert res.hits_after == len(res.infeasible) + len(res.unresolved)
    assert np.array_equal(res.infeasible_layer, tp.layer[res.infeasible])
    assert np.allclose(res.infeasible_points, tp.points[res.infeasible])
    assert len(res.unresolved) == 0  # all proved
    # every direction within the tilt limit (120 deg; sampled at 3 deg) of an infeasible
    # point collides
    i = res.infeasible[len(res.infeasible) // 2]
    C = cap_directions(120, 3)
    part = PrintedPart(tp, platform=False)
    p, _ = part.hits(
        Nozzle(),
        np.repeat(tp.points[i : i + 1], len(C), 0),
        C,
        np.full(len(C), i),
        np.full(len(C), tp.thickness[i]),
    )
    assert (p >= 0).all()
    # a wide slot has room: repaired
    wide = repair_orientation(slot(40.0), Nozzle(), platform=False)
    assert len(wide.infeasible) == 0 and wide.hits_after == 0


def test_infeasible_points_are_turned_onto_the_tilt_limit_and_follow_the_smoothing():
    """They collide whatever they take, but the machine must reach them (the G-code refuses a
    direction past its B travel) and follow a smooth path: the slot's bottom leaning 150 deg
    from up (limit 120), its azimuth zig-zagging by +-20 deg every 0.5 mm (about 70 deg/mm on
    the limit), ends within the limit, near it, and within the turn bound."""
    tp = slot(3.0)
    bottom = np.flatnonzero(tp.layer == 100)
    a, phi = math.radians(150.0), np.radians(np.where(np.arange(len(bottom)) % 2, 20.0, -20.0))
    D = np.array(tp.directions, float)
    D[bottom] = np.stack(
        [math.sin(a) * np.cos(phi), math.sin(a) * np.sin(phi), np.full(len(phi), math.cos(a))],
        axis=1,
    )
    pr = np.zeros(len(tp) - 1, bool)  # the moves along the bottom
    pr[bottom[:-1]] = True
    res = repair_orientation(tp_with(tp, D), Nozzle(), platform=False)
    stuck = np.union1d(res.infeasible, res.unproved)
    assert len(stuck) >= len(bottom) - 2 and set(stuck.tolist()) <= set(bottom.tolist())
    assert res.hits_after == len(res.infeasible) + len(res.unresolved)
    assert set(res.unresolved.tolist()) <= set(bottom.tolist())
    tilt = np.degrees(_angle(res.directions, np.array([0, 0, 1.0])))
    assert tilt.max() <= 120 + 1e-6 and tilt[stuck].min() >= 115  # near the limit
    assert res.beyond_tilt_after == 0
    # the zig-zag is gone
    assert (turn_per_mm(tp.points, D)[pr] > 30).all()
    assert turn_per_mm(res.toolpath.points, res.directions)[pr].max() <= 10 * (1 + 1e-6)


def test_the_tilt_limit_is_respected():
    tp = wall_then_floor(60.0)
    res = repair_orientation(tp, SLIM, platform=False, tilt_limit_deg=50.0)
    up_angle = np.degrees(_angle(res.directions, np.array([0, 0, 1.0])))
    changed = res.changed
    assert (up_angle[changed] <= 50 + 1e-6).all()


def test_geometry_index_and_frames_follow_the_lifts():
    n = 12
    P = np.c_[np.arange(n, dtype=float), np.zeros(n), np.full(n, 0.5)]
    N = np.tile([0, 0, 1.0], (n, 1))
    tr = np.zeros(n, bool)
    tr[[0, 6]] = True
    geom = PathGeometry(
        points=P,
        normals=N,
        mean_normals=N,
        thickness=np.full(n, 0.5),
        layer=np.zeros(n, np.int64),
        island=np.zeros(n, np.int64),
        travel=tr,
        level=np.r_[np.zeros(6, np.int64), np.ones(6, np.int64)],
        loop=np.zeros(n, np.int64),
    )
    tp = build_toolpath(geom, ToolpathParams(travel_lift=2.0))
    idx = geometry_index(geom, tp)
    assert len(tp) == n + 2 and np.array_equal(idx[[6, 7]], [5, 6])
    normals, outward = path_frames(geom, tp)
    assert np.allclose(normals, N[idx]) and np.isnan(outward).all()
    short = Toolpath(**{k: getattr(tp, k)[:-1] for k in tp.__dataclass_fields__})
    with pytest.raises(InputError, match="tp: 13 points"):
        geometry_index(geom, short)
    moved = Toolpath(**{k: getattr(tp, k).copy() for k in tp.__dataclass_fields__})
    moved.points[3] += 1.0
    with pytest.raises(InputError, match="not those"):
        geometry_index(geom, moved)


def test_bad_inputs_name_the_argument():
    tp = wall_then_floor(10.0)
    with pytest.raises(InputError, match="max_turn_deg_per_mm"):
        repair_orientation(tp, SLIM, max_turn_deg_per_mm=0)
    with pytest.raises(InputError, match="normals"):
        repair_orientation(tp, SLIM, normals=np.zeros((3, 3)))
    with pytest.raises(InputError, match="max_iter"):
        repair_orientation(tp, SLIM, max_iter=0)
    with pytest.raises(InputError, match="up"):
        repair_orientation(tp, SLIM, up=(0, 0, 0))


def test_the_turn_bound_holds_along_the_whole_path_where_the_normals_kink():
    tp = wall_then_floor(60.0)
    floor = np.flatnonzero(tp.layer == 100)
    D = tp.directions.copy()
    # the wall's directions zig-zag by +-8 deg every 0.5 mm: 32 deg/mm, over a bound of 10
    wall = np.flatnonzero(tp.layer == 5)
    t = np.radians(8.0) * (-1.0) ** np.arange(len(wall))
    D[wall] = np.stack([np.cos(t), np.sin(t), np.zeros(len(t))], axis=1)
    kinked = Toolpath(**{**{k: getattr(tp, k) for k in tp.__dataclass_fields__}, "directions": D})
    kw = {"platform": False, "tilt_limit_deg": 90.0, "max_turn_deg_per_mm": 10.0}
    res = repair_orientation(kinked, SLIM, **kw)
    pr = ~kinked.travel[1:]
    tr = turn_per_mm(res.toolpath.points, res.directions)
    assert res.hits_after == 0 and tr[pr].max() <= 10 * (1 + 1e-6)
    assert (turn_per_mm(kinked.points, D)[pr] > 30).any()
    # bending only near the repaired floor leaves the zig-zag
    near = repair_orientation(kinked, SLIM, smooth="repaired", **kw)
    assert near.hits_after == 0
    assert turn_per_mm(near.toolpath.points, near.directions)[pr].max() > 30
    assert np.allclose(near.directions[wall], D[wall])
    assert len(floor) and set(near.repaired) == set(res.repaired)
    with pytest.raises(InputError, match="smooth"):
        repair_orientation(kinked, SLIM, smooth="all")


def _sequential_smooth(D0, D_fixed, fixed, L, rate, passes=2, project=None):
    """The turn-rate clamp one point after the other (the reference for the fronts), each
    clamped row mapped by ``project`` where given."""
    from curvelab.repair import _clamp

    D = np.where(fixed[:, None], D_fixed, D0)
    lim = rate * L
    p = (lambda k, x: x) if project is None else project
    for _ in range(passes):
        for k in range(1, len(D)):
            if not fixed[k]:
                D[k] = p(np.array([k]), _clamp(D[k : k + 1], D[k - 1 : k], lim[k - 1 : k]))[0]
        for k in range(len(D) - 2, -1, -1):
            if not fixed[k]:
                D[k] = p(np.array([k]), _clamp(D[k : k + 1], D[k + 1 : k + 2], lim[k : k + 1]))[0]
    return D


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_smoothing_fronts_give_the_sequential_clamp(seed):
    from curvelab.repair import _smooth_path

    rng = np.random.default_rng(seed)
    n = 400
    D0 = np.cumsum(rng.normal(size=(n, 3)) * 0.08, axis=0) + [0, 0, 2.0]
    D0 /= np.linalg.norm(D0, axis=1, keepdims=True)
    fixed = rng.random(n) < 0.04
    Df = rng.normal(size=(n, 3))
    Df /= np.linalg.norm(Df, axis=1, keepdims=True)
    L = rng.uniform(0.0, 1.0, n - 1)
    L[rng.random(n - 1) < 0.05] = 0.0
    rate = math.radians(10.0)
    got = _smooth_path(D0, Df, fixed, L, rate)
    assert np.allclose(got, _sequential_smooth(D0, Df, fixed, L, rate), atol=1e-12)
    assert np.allclose(got[fixed], Df[fixed])
    # with a projection of some rows (here: into 30 deg of +z, from their start)
    from curvelab.repair.directions import _towards_admissible

    n = 150
    D0, Df, fixed, L = D0[:n], Df[:n], fixed[:n], L[: n - 1]
    some = rng.random(n) < 0.5
    up, cone = np.array([0, 0, 1.0]), math.radians(30.0)
    start = D0.copy()
    nan = np.full((some.sum(), 3), np.nan)
    start[some] = _towards_admissible(np.tile(up, (some.sum(), 1)), D0[some], up, nan, cone,
                                      0.0, None)  # fmt: skip

    def project(k, x):
        m = some[k]
        x = x.copy()
        x[m] = _towards_admissible(start[k[m]], x[m], up, np.full((m.sum(), 3), np.nan), cone,
                                   0.0, None)  # fmt: skip
        return x

    got = _smooth_path(start, Df, fixed, L, rate, project=project)
    ref = _sequential_smooth(start, Df, fixed, L, rate, project=project)
    assert np.allclose(got, ref, atol=1e-12)
    assert (_angle(got[some & ~fixed], up) <= cone + 1e-12).all()
    plain = _smooth_path(start, Df, fixed, L, rate)  # the projection binds
    assert (_angle(plain[some & ~fixed], up) > cone + 0.01).sum() > 5


def test_the_margin_is_the_depth_over_the_distance_and_keeps_the_point_inside():
    from curvelab.repair import _inside, _margins

    nz = Nozzle()
    tol = 0.1
    tip, axis, lower = np.zeros((1, 3)), np.array([[0.0, 0, 1.0]]), np.array([0.5])
    # on the axis 10 mm up (in the heater block, 5 to 16.5 mm): the nearest edge of the
    # profile is the hex's top corner (a = 5, r = 4.05 - tol)
    m = _margins(nz, tip, axis, np.array([[[0.0, 0.0, 10.0]]]), lower, tol)[0, 0]
    assert m == pytest.approx(math.hypot(5.0, 4.05 - tol) / 10.0, abs=1e-5)
    # outside: none
    assert _margins(nz, tip, axis, np.array([[[20.0, 0.0, 10.0]]]), lower, tol)[0, 0] == 0
    # random points: turning the axis by a little less than the margin keeps every one inside
    rng = np.random.default_rng(0)
    W = rng.uniform([-14, -14, 0], [14, 14, 48], (4000, 3))
    M = _margins(nz, np.zeros((len(W), 3)), np.tile(axis, (len(W), 1)), W[:, None, :],
                 np.full(len(W), 0.5), tol)[:, 0]  # fmt: skip
    ins = M > 0
    assert ins.sum() > 500
    origin, up = np.zeros((len(W), 3)), np.tile(axis, (len(W), 1))
    low = np.full(len(W), 0.5)
    assert np.array_equal(ins, _inside(nz, origin, up, W[:, None, :], low, tol)[0][:, 0])
    for _ in range(4):
        turn = rng.normal(size=(ins.sum(), 3))
        turn -= turn[:, 2:] * [0, 0, 1.0]
        turn /= np.linalg.norm(turn, axis=1, keepdims=True)
        phi = 0.999 * M[ins]
        A = np.cos(phi)[:, None] * [0, 0, 1.0] + np.sin(phi)[:, None] * turn
        still = _inside(nz, np.zeros((len(A), 3)), A, W[ins][:, None, :],
                        np.full(len(A), 0.5), tol)[0][:, 0]  # fmt: skip
        assert still.all()


def wall_and_floor_leaning_in(lean_deg: float = 75.0):
    """A long 20 mm wall at x = 0 (printed sideways), then a floor line at x = 3 whose layer
    normal (and Eq. 12 direction) leans ``lean_deg`` into the wall."""
    zs = np.arange(0.5, 20.01, 0.5)
    lines = [_line([0, -40, z], [0, 40, z], 1.0) for z in zs] + [_line([3, -5, 0.5], [3, 5, 0.5])]
    a = -math.radians(lean_deg)
    dirs = [np.array([1.0, 0, 0])] * len(zs) + [np.array([math.sin(a), 0, math.cos(a)])]
    return _stack(lines, list(range(len(zs))) + [100], dirs)


def test_a_point_needing_more_than_the_cap_is_freed_by_the_wider_search():
    tp = wall_and_floor_leaning_in(75.0)
    floor = np.flatnonzero(tp.layer == 100)
    kw = {"platform": False, "tilt_limit_deg": 90.0}
    # every sampled direction of the 60 deg cap around the normal collides
    i = floor[len(floor) // 2]
    C = cap_directions(60, 5)
    N = tp.directions[i]
    from curvelab.repair import _frame

    u, v = _frame(N[None])
    dirs = C[:, :1] * u + C[:, 1:2] * v + C[:, 2:3] * N
    dirs = dirs[dirs[:, 2] >= 0]  # within the tilt limit
    part = PrintedPart(tp, platform=False)
    p, _ = part.hits(SLIM, np.repeat(tp.points[i : i + 1], len(dirs), 0), dirs,
                     np.full(len(dirs), i), np.full(len(dirs), tp.thickness[i]))  # fmt: skip
    assert (p >= 0).all()
    # the search over the whole admissible set frees the floor: upright is 75 deg away
    res = repair_orientation(tp, SLIM, **kw)
    assert res.hits_after == 0 and len(res.infeasible) == 0 and len(res.unresolved) == 0
    assert set(floor.tolist()) <= set(res.repaired.tolist())
    assert (np.degrees(_angle(res.directions[floor], tp.directions[floor])) > 60).all()
    assert res.max_turn_deg_per_mm <= 10 * (1 + 1e-6)


def _deepest_by_every_point(beads, nozzle, W, when, tips, axes, lower, tol):
    """The deepest bead point near each hit the plain way: every sample of every piece near
    it, margins of all, the first largest (the reference for :meth:`_Beads.deepest`)."""
    from curvelab.repair import _margins

    h = len(W)
    Q = np.concatenate([W[:, None, :], tips[:, None, :] + np.asarray(beads.AXIS)[None, :, None]
                        * axes[:, None, :]], axis=1)  # fmt: skip
    _, j = beads.tree.query(Q.reshape(-1, 3), k=beads.near)
    j = j.reshape(h, -1)
    A, B = beads.start[j], beads.end[j]
    X = A[:, :, None, :] + beads.t[None, None, :, None] * (B - A)[:, :, None, :]
    X[beads.laid[j] > when[:, None]] = np.nan
    X = np.concatenate([W[:, None, :], X.reshape(h, -1, 3)], axis=1)
    M = _margins(nozzle, tips, axes, X, lower, tol)
    best = M.argmax(axis=1)
    r = np.arange(h)
    return M[r, best], X[r, best]


def test_the_deepest_bead_point_is_the_one_every_sample_gives():
    from curvelab.repair.proof import _Beads

    tp = slot(3.0)
    part = PrintedPart(tp)
    nz = Nozzle()
    rng = np.random.default_rng(1)
    q = rng.choice(np.flatnonzero(tp.layer >= 4), 600)
    axes = rng.normal(size=(len(q), 3))
    axes[:, 2] = np.abs(axes[:, 2]) + 0.3
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    tips, lower = tp.points[q], tp.thickness[q]
    p, W = part.hits(nz, tips, axes, q, lower)
    hit = p >= 0
    assert hit.sum() > 200
    beads = _Beads(part)
    args = (nz, W[hit], q[hit], tips[hit], axes[hit], lower[hit], 0.1)
    m, x = beads.deepest(*args)
    m0, x0 = _deepest_by_every_point(beads, *args)
    assert (m0 > 0).sum() > 100
    assert np.array_equal(m, m0) and np.array_equal(x, x0)


def test_a_cell_sunk_under_the_platform_is_so_at_every_tilt_in_it():
    from curvelab.collision import _lowest
    from curvelab.repair.proof import _sunk

    nz = Nozzle()
    rng = np.random.default_rng(2)
    k = 3000
    th0 = rng.uniform(0, math.pi * 2 / 3, k)
    th1 = th0 + rng.uniform(0, 0.3, k)
    height = rng.uniform(0, 6.0, k)
    sunk = _sunk(nz, height, th0, th1, 0.1)
    assert 200 < sunk.sum() < k - 200
    up = np.array([0.0, 0, 1])
    for f in np.linspace(0, 1, 9):
        th = th0 + f * (th1 - th0)
        axes = np.stack([np.sin(th), np.zeros(k), np.cos(th)], axis=1)
        low = _lowest(nz, height[:, None] * up, axes, up)
        assert (low[sunk] < -0.1).all()
    # at a single tilt it is the platform test itself
    axes = np.stack([np.sin(th0), np.zeros(k), np.cos(th0)], axis=1)
    low = _lowest(nz, height[:, None] * up, axes, up)
    assert np.array_equal(_sunk(nz, height, th0, th0, 0.1), low < -0.1)


def test_held_points_of_a_too_fast_turn_share_it_as_far_as_they_stay_free():
    from curvelab.repair import _relax

    tp = wall_then_floor(60.0)
    n = len(tp)
    floor = np.flatnonzero(tp.layer == 100)
    kw = {"platform": False, "tilt_limit_deg": 90.0}
    part = PrintedPart(tp, platform=False)
    lean_in = repair_orientation(tp, SLIM, relax=False, **kw).directions[floor]
    # the floor held in two halves that turn ~40 deg against each other in one 0.5 mm move:
    # leaning 20 deg away from the wall, then into it as far as it is free
    D = tp.directions.copy()
    h = len(floor) // 2
    a = math.radians(20.0)
    D[floor[:h]] = [math.sin(a), 0.0, math.cos(a)]
    D[floor[h:]] = lean_in[h:]
    held = np.zeros(n, bool)
    held[floor] = True
    S = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(tp.points, axis=0), axis=1))]
    params = {"cap": 60.0, "step": 5.0, "tilt": math.radians(90.0), "over": math.radians(135.0)}
    pr = ~tp.travel[1:]
    tr0 = turn_per_mm(tp.points, D)
    assert tr0[floor[h - 1]] > 60 and (tr0[pr] > 10 * (1 + 1e-6)).sum() == 1
    out = D.copy()
    moved = _relax(
        part, SLIM, tp, tp.directions, out, held, held, np.ones(n, bool), S, math.radians(10.0),
        np.array([0, 0, 1.0]), np.full((n, 3), np.nan), params, 0.1, tp.thickness, 10.0,
    )  # fmt: skip
    # the points either side of the move share the turn within the bound, and stay free
    assert len(moved) and set(moved) <= set(floor[h - 8 : h + 8])
    tr = turn_per_mm(tp.points, out)
    assert tr[pr].max() <= 10 * (1 + 1e-6)
    again = check_collisions(tp_with(tp, out), part, SLIM, points=floor)
    assert again.hits == 0


def tp_with(tp, D):
    return Toolpath(**{**{k: getattr(tp, k) for k in tp.__dataclass_fields__}, "directions": D})


def leaning_past_the_limit(lean0=100.0, lean1=150.0):
    """A free 20 mm line (nothing printed near it) whose Eq. 12 direction leans, in the x-z
    plane, from ``lean0`` to ``lean1`` deg from up along it (2.5 deg/mm: within the bound)."""
    line = _line([0, -10, 0.5], [0, 10, 0.5])
    a = np.radians(np.linspace(lean0, lean1, len(line)))
    D = np.stack([np.sin(a), np.zeros(len(a)), np.cos(a)], axis=1)
    T = np.zeros(len(line), bool)
    T[0] = True
    return _tp(line, D, np.zeros(len(line), np.int64), T)


def test_a_free_point_beyond_the_tilt_limit_is_repaired_within_it():
    """It meets nothing, but the machine cannot reach it: it is searched as a hit is, to the
    nearest free admissible direction (here on the limit, in its own plane)."""
    tp = leaning_past_the_limit()
    up = np.array([0, 0, 1.0])
    tilt0 = np.degrees(_angle(tp.directions, up))
    past = np.flatnonzero(tilt0 > 120)
    assert 10 < len(past) < len(tp) - 10
    assert check_collisions(tp, PrintedPart(tp, platform=False), Nozzle()).hits == 0
    res = repair_orientation(tp, Nozzle(), platform=False)
    tilt = np.degrees(_angle(res.directions, up))
    assert tilt.max() <= 120 + 1e-6 and res.beyond_tilt_after == 0
    assert res.beyond_tilt_before == len(past) and np.array_equal(res.tilted, past)
    assert res.hits_after == 0 and len(res.infeasible) == 0 and len(res.unresolved) == 0
    again = check_collisions(res.toolpath, PrintedPart(res.toolpath, platform=False), Nozzle())
    assert again.hits == 0
    # the nearest admissible direction: on the limit, in the point's own plane
    assert tilt[past].min() >= 119.5
    assert np.abs(res.directions[past, 1]).max() < math.sin(math.radians(0.5))
    # the points within the limit keep theirs; the bound holds
    assert np.allclose(res.directions[tilt0 <= 120], tp.directions[tilt0 <= 120])
    assert res.max_turn_deg_per_mm <= 10 * (1 + 1e-6)


def test_followers_keep_their_overhang_rule_and_their_neighbours_follow_them():
    """A held point tilted 60 deg to +x, then free points upright whose outward normal, 100 deg
    from up towards -x, allows them 35 deg towards +x at most: each is clamped into its rule
    (from where it starts) and the next follows it from there, within the bound."""
    from curvelab.repair.directions import _smooth_following, _smooth_path

    n = 20
    up = np.array([0, 0, 1.0])
    t = math.radians(60.0)
    D = np.tile(up, (n, 1))
    D[0] = [math.sin(t), 0, math.cos(t)]
    held = np.zeros(n, bool)
    held[0] = True
    o = math.radians(100.0)
    out = np.tile([-math.sin(o), 0, math.cos(o)], (n, 1))
    L = np.full(n - 1, 0.5)
    rate = math.radians(10.0)
    follow = np.arange(1, n)
    got = _smooth_following(
        lambda a, b, h, project=None: _smooth_path(a, b, h, L, rate, project=project),
        D, D, held, follow, up, out, math.radians(120.0), math.radians(135.0), np.zeros(n, bool),
    )  # fmt: skip
    tilt = np.degrees(_angle(got, up))
    assert tilt[1] == pytest.approx(35.0, abs=0.5)  # on its rule's bound
    assert (np.degrees(_angle(got[1:], out[1:])) < 135).all()
    assert np.allclose(tilt[2:8], tilt[1] - 5.0 * np.arange(1, 7)) and np.allclose(tilt[8:], 0)
    assert turn_per_mm(np.c_[np.arange(n) * 0.5, np.zeros((n, 2))], got)[1:].max() <= 10 + 1e-6
    # without the rule the followers ramp down from the held point
    free = _smooth_path(D, D, held, L, rate)
    assert np.degrees(_angle(free[1], up)) == pytest.approx(55.0)
