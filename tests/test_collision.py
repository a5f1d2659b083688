"""Nozzle collision and gouging against the part printed so far; automatic alpha/beta."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import make_toolpath
from curvelab.collision import (
    COLLISION,
    EXTRUDER_BODY,
    GOUGE,
    V6_BODY,
    Nozzle,
    PrintedPart,
    auto_orient,
    check_collisions,
    checked_points,
    nozzle_contains,
)
from curvelab.errors import InputError
from curvelab.toolpath import PathGeometry, Toolpath, ToolpathParams, build_toolpath

_tp = make_toolpath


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


# a long slim nozzle without a body: reaches 2.5 mm sideways at most
SLIM = Nozzle(
    cone_half_angle=10.0, cone_height=10.0, holder_diameter=4.0, holder_height=40.0, body=()
)


def test_nozzle_solid_analytic():
    nz = Nozzle(
        tip_diameter=2.0,
        cone_half_angle=45.0,
        cone_height=5.0,
        holder_diameter=20.0,
        holder_height=10.0,
        body=(("block", 30.0, 4.0),),
    )
    tip, ax = np.zeros(3), np.array([0, 0, 1.0])
    Q = np.array(
        [
            [0, 0, 2.0],  # on the axis, in the cone
            [2.9, 0, 2.0],  # r = 2.9 < 1 + 2 = 3: inside
            [3.1, 0, 2.0],  # outside the cone
            [9.9, 0, 6.0],  # in the holder
            [0, 0, -0.2],  # under the tip
            [14.9, 0, 18.0],  # in the block (r 15, 15 to 19 mm up)
            [0, 0, 19.1],  # above the block
        ]
    )
    assert nozzle_contains(nz, tip, ax, Q).tolist() == [True, True, False, True, False, True, False]
    assert nozzle_contains(nz, tip, ax, Q[1:2], tolerance=0.2).tolist() == [False]
    assert np.allclose(nz.radius(np.array([0.0, 5.0, 6.0, 16.0])), [1.0, 6.0, 10.0, 15.0])
    assert nz.height == pytest.approx(19.0)
    assert nz.part_names == ("tip", "cone", "hex", "block")


def test_default_nozzle_is_the_documented_v6():
    nz = Nozzle()
    names = nz.part_names
    hot_end = ("tip", "cone", "hex", "heater block", "heat break", "heat sink")
    assert names == hot_end + ("extruder body",)
    assert nz.body == V6_BODY + (EXTRUDER_BODY,)  # the default robot cell's body on top
    assert EXTRUDER_BODY == ("extruder body", 70.0, 120.0)
    # the heater block is the cylinder through the corners of a 16 x 20 mm block
    assert 2 * nz.radius(np.array([nz.parts()[3][1] + 1.0]))[0] == pytest.approx(
        2 * math.hypot(8, 10), abs=0.1
    )
    assert nz.height == pytest.approx(2 + 3 + 11.5 + 2.5 + 26 + 120)
    assert (nz.part_kinds() == [GOUGE, GOUGE] + [COLLISION] * 5).all()
    with pytest.raises(InputError, match=r"body\[0\] diameter"):
        Nozzle(body=(("block", -1.0, 2.0),))
    with pytest.raises(InputError, match="body: stage 0"):
        Nozzle(body=((1.0, 2.0),))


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
    # upright: the heater block (radius 12.8, from 5 mm up) reaches over the wall 3 mm away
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
    ref = check_collisions(tp, PrintedPart(tp, platform=False, leaf=1))
    for kw in ({"batch": 3}, {"batch": 100000}):
        rep = check_collisions(tp, PrintedPart(tp, platform=False), **kw)
        assert np.array_equal(rep.kind, ref.kind), kw
    for leaf in (2, 16, 1000):
        rep = check_collisions(tp, PrintedPart(tp, platform=False, leaf=leaf))
        assert np.array_equal(rep.kind, ref.kind), leaf
    rep = check_collisions(tp, PrintedPart(tp, platform=False, max_piece=0.2))
    assert np.array_equal(rep.kind > 0, ref.kind > 0)


def _random_path(seed: int, n_layers: int = 12):
    """Wavy stacked loops with noisy, often strongly tilted nozzle axes: many hits of every
    part of the nozzle, and many near misses."""
    rng = np.random.default_rng(seed)
    P, L, T = [], [], []
    t = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    for k in range(n_layers):
        for ring in (8.0, 9.0, 10.0):
            r = ring + 0.8 * np.sin(3 * t + k)
            z = 0.5 * (k + 1) + 0.6 * np.cos(2 * t)
            P.append(np.stack([r * np.cos(t), r * np.sin(t), z], axis=1))
            L.append(np.full(len(t), k))
            tr = np.zeros(len(t), bool)
            tr[0] = True
            T.append(tr)
    P = np.vstack(P)
    D = np.array([0, 0, 1.0]) + rng.normal(scale=0.6, size=(len(P), 3))
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    return _tp(P, D, np.concatenate(L), np.concatenate(T))


@pytest.mark.parametrize("seed", [0, 1])
def test_the_tree_agrees_with_the_brute_force_checker(seed):
    tp = _random_path(seed)
    part = PrintedPart(tp, up=(0, 0, 1), floor=-0.5)
    for nz in (Nozzle(), SLIM):
        fast = check_collisions(tp, part, nz)
        brute = check_collisions(tp, part, nz, method="brute")
        assert fast.hits > 50 and fast.hits < fast.checked  # both cases occur
        assert np.array_equal(fast.kind, brute.kind)
        assert np.array_equal(fast.part, brute.part)
        hit = fast.kind > 0
        # witnesses are printed points inside the nozzle part reported, by the tolerance
        i = np.flatnonzero(hit & (fast.kind != 3))
        w = fast.witness[i] - tp.points[i]
        a = np.einsum("ij,ij->i", w, tp.directions[i])
        r = np.sqrt(np.maximum(np.einsum("ij,ij->i", w, w) - a * a, 0))
        pa = np.array([p[1:] for p in nz.parts()])[fast.part[i]]
        assert ((a >= pa[:, 0] - 1e-9) & (a <= pa[:, 1] + 1e-9)).all()
        rp = pa[:, 2] + (pa[:, 3] - pa[:, 2]) * (a - pa[:, 0]) / (pa[:, 1] - pa[:, 0])
        assert (r < rp - 0.1 + 1e-9).all()
    # a sample of points
    sample = checked_points(tp)[::7]
    s = check_collisions(tp, part, Nozzle(), points=sample, method="brute")
    assert s.checked == len(sample)
    assert np.array_equal(s.kind[sample], check_collisions(tp, part, Nozzle()).kind[sample])


def test_the_tree_agrees_with_brute_force_where_laid_directions_cancel():
    # two facing walls printed with opposite directions share tree nodes whose mean laid
    # direction is zero; then lines between them with tilted nozzles
    P, L, T, D = [], [], [], []
    for k, z in enumerate(np.arange(0.5, 8.01, 0.5)):
        for x, d in ((-1.5, -1.0), (1.5, 1.0)):
            line = _line([x, -6, z], [x, 6, z], 0.5)
            P.append(line)
            L.append(np.full(len(line), k))
            t = np.zeros(len(line), bool)
            t[0] = True
            T.append(t)
            D.append(np.tile([d, 0, 0], (len(line), 1)))
    rng = np.random.default_rng(3)
    for j, x in enumerate(np.linspace(-1, 1, 5)):
        line = _line([x, -4, 0.5], [x, 4, 0.5], 0.5)
        P.append(line)
        L.append(np.full(len(line), 100 + j))
        t = np.zeros(len(line), bool)
        t[0] = True
        T.append(t)
        d = np.array([0, 0, 1.0]) + rng.normal(scale=0.5, size=(len(line), 3))
        D.append(d / np.linalg.norm(d, axis=1, keepdims=True))
    tp = _tp(np.vstack(P), np.vstack(D), np.concatenate(L), np.concatenate(T))
    for nz in (Nozzle(), SLIM, Nozzle(tip_diameter=0.5, cone_half_angle=5.0, body=())):
        for leaf in (1, 4):
            part = PrintedPart(tp, platform=False, leaf=leaf)
            fast = check_collisions(tp, part, nz)
            brute = check_collisions(tp, part, nz, method="brute")
            assert np.array_equal(fast.kind, brute.kind) and np.array_equal(fast.part, brute.part)


def test_the_report_diagnoses_kind_part_layer_and_island():
    tp = wall_then_floor(0.0)  # upright: the heater block reaches over the wall 3 mm away
    rep = check_collisions(tp, PrintedPart(tp, platform=False))
    s = rep.summary()
    floor = tp.layer == 100
    assert s["hits"] == int(floor.sum()) == s["by_kind"]["holder"]
    assert s["by_part"]["heater block"] + s["by_part"]["heat sink"] == s["hits"]
    assert s["by_kind"]["tip"] == s["by_kind"]["cone"] == s["by_kind"]["platform"] == 0
    assert s["worst_islands"] == {"layer 100 island 0": s["hits"]}
    assert rep.per_island == {(100, 0): s["hits"]}
    import json

    json.dumps(s)  # the toolpath report writes it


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
    with pytest.raises(InputError, match="leaf"):
        PrintedPart(tp, leaf=0)
    with pytest.raises(InputError, match="method"):
        check_collisions(tp, part, method="kdtree")
    with pytest.raises(InputError, match="points: 1 indices"):
        check_collisions(tp, part, points=[0, len(tp)])
    with pytest.raises(InputError, match="batch"):
        check_collisions(tp, part, batch=0)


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


def test_orient_result_lists_the_alphas_the_overhang_bound_ruled_out():
    from curvelab.collision import OrientResult

    ev = ((0.0, 5, 10), (1.0, None, 40), (0.5, 3, 12), (0.75, None, 30))
    res = OrientResult(
        alpha=0.5,
        beta=0.5,
        hits=3,
        overhang_violations=12,
        baseline_violations=10,
        evaluated=ev,
        report=None,
    )
    assert res.excluded == ((0.75, 30), (1.0, 40))
