"""Nozzle collision and gouging against the part printed so far; automatic alpha/beta."""

from __future__ import annotations

import math

import numpy as np
import pytest

from curvelab.collision import (
    COLLISION,
    GOUGE,
    Nozzle,
    PrintedPart,
    _ball_plan,
    auto_orient,
    check_collisions,
    nozzle_contains,
)
from curvelab.errors import InputError
from curvelab.toolpath import PathGeometry, Toolpath, ToolpathParams, build_toolpath


def _tp(points, dirs, layer, travel, h=0.5):
    n = len(points)
    return Toolpath(
        points=np.asarray(points, float),
        directions=np.asarray(dirs, float),
        thickness=np.full(n, h),
        extrusion=np.zeros(n),
        layer=np.asarray(layer, np.int64),
        island=np.zeros(n, np.int64),
        travel=np.asarray(travel, bool),
    )


def _line(a, b, step):
    n = int(np.ceil(np.linalg.norm(np.subtract(b, a)) / step)) + 1
    return np.linspace(a, b, n)


def plate_path(layers=4, h=0.5, size=10.0, spacing=1.0, tilt_deg=0.0):
    """Stacked flat layers of parallel lines (x from 0 to size) at y = 0, 1, ... size."""
    P, L, T = [], [], []
    for k in range(layers):
        for j, y in enumerate(np.arange(0, size + 1e-9, spacing)):
            xs = _line([0, y, h * (k + 1)], [size, y, h * (k + 1)], 0.5)
            if j % 2:
                xs = xs[::-1]
            P.append(xs)
            L.append(np.full(len(xs), k))
            t = np.zeros(len(xs), bool)
            t[0] = True
            T.append(t)
    P = np.vstack(P)
    t = math.radians(tilt_deg)
    D = np.tile([math.sin(t), 0, math.cos(t)], (len(P), 1))
    return _tp(P, D, np.concatenate(L), np.concatenate(T), h=h)


def wall_then_floor(tilt_deg: float, toward_wall: bool = True):
    """A 20 mm tall wall at x = 0 (printed first), then a floor line at x = 3, z = 0.5."""
    P, L, T = [], [], []
    for k, z in enumerate(np.arange(0.5, 20.01, 0.5)):
        line = _line([0, -10, z], [0, 10, z], 0.5)
        P.append(line)
        L.append(np.full(len(line), k))
        t = np.zeros(len(line), bool)
        t[0] = True
        T.append(t)
    floor = _line([3, -5, 0.5], [3, 5, 0.5], 0.5)
    P.append(floor)
    L.append(np.full(len(floor), 100))
    t = np.zeros(len(floor), bool)
    t[0] = True
    T.append(t)
    P = np.vstack(P)
    a = math.radians(tilt_deg) * (-1 if toward_wall else 1)
    D = np.tile([0, 0, 1.0], (len(P), 1))
    D[-len(floor) :] = [math.sin(a), 0, math.cos(a)]
    D[: -len(floor)] = [1.0, 0, 0]  # the wall was printed sideways (its normal)
    return _tp(P, D, np.concatenate(L), np.concatenate(T))


SLIM = Nozzle(holder_diameter=4.0, cone_half_angle=10.0)  # reaches 2.5 mm sideways at most


def test_nozzle_solid_analytic():
    nz = Nozzle(
        tip_diameter=2.0,
        cone_half_angle=45.0,
        cone_height=5.0,
        holder_diameter=20.0,
        holder_height=10.0,
    )
    tip, ax = np.zeros(3), np.array([0, 0, 1.0])
    Q = np.array(
        [
            [0, 0, 2.0],  # on the axis, in the cone
            [2.9, 0, 2.0],  # r = 2.9 < 1 + 2 = 3: inside
            [3.1, 0, 2.0],  # outside the cone
            [9.9, 0, 6.0],  # in the holder
            [0, 0, -0.2],  # under the tip
            [0, 0, 15.1],  # above the holder
        ]
    )
    assert nozzle_contains(nz, tip, ax, Q).tolist() == [True, True, False, True, False, False]
    assert nozzle_contains(nz, tip, ax, Q[1:2], tolerance=0.2).tolist() == [False]
    assert np.allclose(nz.radius(np.array([0.0, 5.0, 6.0])), [1.0, 6.0, 10.0])


def test_ball_plan_covers_the_nozzle():
    nz = Nozzle()
    plan = _ball_plan(nz, 0.1)
    rng = np.random.default_rng(0)
    a = rng.uniform(0.1, nz.height, 20000)
    r = np.sqrt(rng.uniform(0, 1, len(a))) * nz.radius(a)
    covered = np.zeros(len(a), bool)
    for c, R, _ in plan:
        covered |= (a - c) ** 2 + r**2 <= R**2 * (1 + 1e-12)
    assert covered.all()
    # every ball except the tip's stays at or above the tip plane
    assert sum(c - R < -1e-9 for c, R, _ in plan) == 1


def test_flat_plate_has_no_hits():
    tp = plate_path()
    part = PrintedPart(tp)
    rep = check_collisions(tp, part, Nozzle(), tolerance=0.1)
    assert rep.hits == 0 and rep.complete
    printing = ~tp.travel
    ends = printing.copy()
    ends[:-1] |= printing[1:]  # start points of printing moves are tested too
    assert rep.checked == int(ends.sum())


def test_a_nozzle_tilted_into_a_wall_collides_and_away_from_it_does_not():
    tp = wall_then_floor(60.0, toward_wall=True)
    part = PrintedPart(tp, platform=False)
    rep = check_collisions(tp, part)
    floor = tp.layer == 100
    assert rep.hit[floor].sum() >= 0.8 * floor.sum()
    assert not rep.hit[~floor].any()  # the wall itself is fine
    assert rep.per_layer == {100: int(rep.hit.sum())}
    w = rep.witness[rep.hit]
    assert np.allclose(w[:, 0], 0.0, atol=1e-9)  # the material hit is the wall
    assert set(np.unique(rep.kind[rep.hit])) <= {GOUGE, COLLISION}
    # tilted the other way: clear
    tp2 = wall_then_floor(60.0, toward_wall=False)
    assert check_collisions(tp2, PrintedPart(tp2, platform=False)).hits == 0
    # upright: the 20 mm holder (radius 10) reaches over the wall 3 mm away
    tp3 = wall_then_floor(0.0)
    rep3 = check_collisions(tp3, PrintedPart(tp3, platform=False))
    assert rep3.hit[floor].all() and (rep3.kind[floor] == COLLISION).all()
    assert check_collisions(tp3, PrintedPart(tp3, platform=False), SLIM).hits == 0


def test_the_platform_counts_when_the_nozzle_leans_over_it():
    tp = plate_path(layers=1, tilt_deg=60.0, spacing=100.0)  # one line along +x, leaning ahead
    rep = check_collisions(tp, PrintedPart(tp, up=(0, 0, 1), floor=0.0))
    assert rep.counts()["platform"] == rep.hits == rep.checked
    assert np.allclose(rep.witness[rep.hit][:, 2], 0.0)
    upright = plate_path(layers=1, spacing=100.0)
    assert check_collisions(upright, PrintedPart(upright, up=(0, 0, 1), floor=0.0)).hits == 0


def test_results_do_not_depend_on_the_search_settings():
    tp = wall_then_floor(35.0)
    ref = check_collisions(tp, PrintedPart(tp, platform=False, chords=()))
    for kw in ({"cluster": 3}, {"batch": 16}, {"batch": 100000}):
        rep = check_collisions(tp, PrintedPart(tp, platform=False), **kw)
        assert np.array_equal(rep.kind > 0, ref.kind > 0), kw
    rep = check_collisions(tp, PrintedPart(tp, platform=False, max_piece=0.2))
    assert np.array_equal(rep.kind > 0, ref.kind > 0)


def test_only_beads_laid_before_count():
    # the same wall printed *after* the floor (its nozzle facing away from the floor): nothing
    # is there yet when the floor is printed
    tp = wall_then_floor(60.0)
    n_floor = int((tp.layer == 100).sum())
    order = np.r_[np.arange(len(tp) - n_floor, len(tp)), np.arange(len(tp) - n_floor)]
    tp2 = Toolpath(**{k: getattr(tp, k)[order] for k in tp.__dataclass_fields__})
    tp2.directions[n_floor:] = [-1.0, 0, 0]
    rep = check_collisions(tp2, PrintedPart(tp2, platform=False))
    assert rep.hits == 0


def test_max_hits_and_stride_stop_early():
    tp = wall_then_floor(0.0)
    part = PrintedPart(tp, platform=False)
    full = check_collisions(tp, part)
    part_rep = check_collisions(tp, part, max_hits=0)
    assert not part_rep.complete and part_rep.hits <= full.hits
    quick = check_collisions(tp, part, stride=3)
    assert quick.checked == pytest.approx(full.checked / 3, abs=1)


def test_bad_inputs_name_the_argument():
    tp = plate_path(layers=1)
    part = PrintedPart(tp)
    with pytest.raises(InputError, match="tolerance"):
        check_collisions(tp, part, tolerance=-1)
    with pytest.raises(InputError, match="part"):
        check_collisions(plate_path(layers=2), part)
    with pytest.raises(InputError, match="cone_half_angle"):
        Nozzle(cone_half_angle=95)
    with pytest.raises(InputError, match="max_piece"):
        PrintedPart(tp, max_piece=0)


def _facing_geometry():
    """A wall (layer 0) and a floor line (layer 1) whose local normals lean 50 deg into the
    wall while the layer's mean normal is upright: plain normals collide, a blend does not."""
    tp = wall_then_floor(50.0)
    n = len(tp)
    avg = np.tile([0, 0, 1.0], (n, 1))
    avg[tp.layer < 100] = [1.0, 0, 0]
    return PathGeometry(
        points=tp.points,
        normals=tp.directions,
        mean_normals=avg,
        thickness=tp.thickness,
        layer=tp.layer,
        island=tp.island,
        travel=tp.travel,
        level=np.zeros(n, np.int64),
        loop=np.zeros(n, np.int64),
    )


def test_auto_orient_finds_the_smallest_alpha_without_hits():
    geom = _facing_geometry()
    params = ToolpathParams(travel_lift=0.0)
    part = PrintedPart(build_toolpath(geom, params), platform=False)
    slim = SLIM
    plain = check_collisions(build_toolpath(geom, params, alpha=0, beta=1), part, slim)
    assert plain.hits > 0
    res = auto_orient(geom, slim, params=params, part=part, search_stride=1)
    assert res.hits == 0 and 0 < res.alpha < 1 and res.beta == pytest.approx(1 - res.alpha)
    # smallest: a little less alpha collides again
    below = max(0.0, res.alpha - 0.07)
    tp = build_toolpath(geom, params, alpha=below, beta=1 - below)
    assert check_collisions(tp, part, slim).hits > 0
    assert res.evaluated[0][0] == 0.0 and len(res.evaluated) <= 5 + 2 * 5
