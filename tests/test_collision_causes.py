"""What blocks an infeasible point (the platform: a pedestal need; the overhang rule; the
part), the print-order lever, and the before/after repair figure."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import make_toolpath
from curvelab.collision import Nozzle, PrintedPart, check_collisions
from curvelab.errors import InputError
from curvelab.repair import _angle, repair_orientation
from curvelab.toolpath import PathGeometry
from curvelab.toolpath.paths import reorder_print

UP = np.array([0.0, 0.0, 1.0])
SLIM = Nozzle(
    cone_half_angle=10.0, cone_height=10.0, holder_diameter=4.0, holder_height=40.0, body=()
)


def _line(a, b, step=0.5):
    n = int(np.ceil(np.linalg.norm(np.subtract(b, a)) / step)) + 1
    return np.linspace(a, b, n)


def wall_and_line(x_line: float, wall_top: float = 20.0):
    """A wall at x = 0 printed upright (y -10..10, z 0.5..wall_top), then a line on the
    platform at x = ``x_line`` (layer 100), every nozzle vertical."""
    lines = [_line([0, -10, z], [0, 10, z]) for z in np.arange(0.5, wall_top + 1e-9, 0.5)]
    lines.append(_line([x_line, -5, 0.5], [x_line, 5, 0.5]))
    P = np.vstack(lines)
    layer = np.concatenate([np.full(len(ln), k) for k, ln in enumerate(lines[:-1])] +
                           [np.full(len(lines[-1]), 100)])  # fmt: skip
    travel = np.concatenate([np.r_[True, np.zeros(len(ln) - 1, bool)] for ln in lines])
    return make_toolpath(P, np.tile(UP, (len(P), 1)), layer, travel)


def test_a_point_only_the_platform_blocks_needs_a_pedestal_that_tall():
    # the V6 heater block (25.6 mm across, 5 mm above the tip) beside a 20 mm wall 3 mm away:
    # leaning away from the wall far enough to clear it sinks the block below the platform
    tp = wall_and_line(3.0)
    line = np.flatnonzero(tp.layer == 100)
    res = repair_orientation(tp, Nozzle(), floor=0.0)
    assert set(res.infeasible.tolist()) == set(line.tolist())
    assert (res.cause() == "platform").all() and len(res.platform_bound) == len(line)
    depth = res.pedestal
    assert np.isfinite(depth).all() and (depth > 1.0).all() and (depth < 30.0).all()
    s = res.summary()
    assert s["platform_bound"] == len(line) and s["part_bound"] == 0
    assert s["pedestal_mm"] == pytest.approx(depth.max())
    # on a pedestal that tall (plus the tolerance) every point is free
    raised = repair_orientation(tp, Nozzle(), floor=-(depth.max() + 0.2))
    assert raised.hits_after == 0 and len(raised.infeasible) == 0


def test_a_point_the_overhang_rule_alone_blocks_is_overhang_bound():
    # the slim nozzle beside the wall must lean away from it; an outward normal towards the
    # wall with a 90 deg rule allows only upright or wall-ward directions, which all collide
    # (the wall floats: a tilt limit of 90 deg keeps the nozzle from reaching under it)
    tp = wall_and_line(1.5)
    line = np.flatnonzero(tp.layer == 100)
    out = np.full((len(tp), 3), np.nan)
    out[line] = [-1.0, 0.0, 0.0]
    kw = {"platform": False, "outward": out, "tilt_limit_deg": 90.0}
    # upright already breaks a 90 deg rule: without the fallback the rule binds
    res = repair_orientation(tp, SLIM, overhang_deg=90.0, overhang_fallback=False, **kw)
    assert len(res.infeasible) >= len(line) - 2
    assert (res.cause() == "overhang").all() and len(res.part_bound) == 0
    free = repair_orientation(tp, SLIM, overhang_deg=180.0, **kw)
    assert free.hits_after == 0 and len(free.infeasible) == 0


def test_the_overhang_fallback_breaks_the_rule_least_and_never_raises_the_count():
    # as above: every free direction leans away from the wall (+x), against a 90 deg rule
    # towards it. Half the line has an outward normal that upright breaks (-x: 90 deg), the
    # other half one that upright keeps (tilted up by 40 deg)
    tp = wall_and_line(1.5)
    line = np.flatnonzero(tp.layer == 100)
    broken, kept = line[: len(line) // 2], line[len(line) // 2 :]
    out = np.full((len(tp), 3), np.nan)
    out[broken] = [-1.0, 0.0, 0.0]
    t = np.radians(40.0)
    out[kept] = [-np.cos(t), 0.0, np.sin(t)]
    kw = {"platform": False, "outward": out, "overhang_deg": 90.0, "tilt_limit_deg": 90.0}
    res = repair_orientation(tp, SLIM, **kw)
    ang = np.degrees(_angle(res.directions, np.nan_to_num(out)))
    # the points whose upright direction breaks the rule are repaired, breaking it too
    assert set(broken.tolist()) <= set(res.repaired.tolist())
    assert (ang[broken] >= 90).all()
    # the least: a lean 5 deg smaller (the rule broken less) collides at most points
    lean = np.degrees(_angle(res.directions[broken], UP)) - 5.0
    assert (lean > 0).all()
    a = np.radians(lean)
    less = np.stack([np.sin(a), np.zeros(len(a)), np.cos(a)], axis=1)
    part = PrintedPart(tp, platform=False)
    p, _ = part.hits(SLIM, tp.points[broken], less, broken, tp.thickness[broken])
    assert (p >= 0).mean() > 0.8
    # the others keep the rule: repaired within it where a free direction keeps it, never
    # given one that breaks it
    assert (ang[kept] < 90).all()
    assert res.overhang_after <= res.overhang_before == len(broken)
    off = repair_orientation(tp, SLIM, overhang_fallback=False, **kw)
    assert set(broken.tolist()) - set(off.repaired.tolist())  # the fallback freed them
    assert (off.cause() == "overhang").all()


def test_a_point_in_a_slot_is_part_bound():
    h = 1.5
    lines, layer = [], []
    for k, z in enumerate(np.arange(0.5, 10.01, 0.5)):
        lines += [_line([-h, -10, z], [-h, 10, z]), _line([h, 10, z], [h, -10, z])]
        layer += [k, k]
    lines.append(_line([0, -5, 0.5], [0, 5, 0.5]))
    layer.append(100)
    P = np.vstack(lines)
    lay = np.concatenate([np.full(len(ln), k) for ln, k in zip(lines, layer, strict=True)])
    travel = np.concatenate([np.r_[True, np.zeros(len(ln) - 1, bool)] for ln in lines])
    tp = make_toolpath(P, np.tile(UP, (len(P), 1)), lay, travel)
    res = repair_orientation(tp, Nozzle(), floor=0.0)
    assert len(res.infeasible) > 0
    assert (res.cause() == "part").all() and not np.isfinite(res.pedestal).any()


def _two_islands(high_first: bool):
    """One layer of two square loops 8 mm apart, one 9.5 mm higher than the other."""
    loops = []
    for x0, z in ((0.0, 10.0), (8.0, 0.5)) if high_first else ((8.0, 0.5), (0.0, 10.0)):
        c = np.array([[x0, 0, z], [x0 + 2, 0, z], [x0 + 2, 2, z], [x0, 2, z], [x0, 0, z]])
        loops.append(np.vstack([_line(c[i], c[i + 1]) for i in range(4)]))
    P = np.vstack(loops)
    n = len(P)
    isl = np.concatenate([np.full(len(lp), k) for k, lp in enumerate(loops)])
    travel = np.concatenate([np.r_[True, np.zeros(len(lp) - 1, bool)] for lp in loops])
    return PathGeometry(
        points=P, normals=np.tile(UP, (n, 1)), mean_normals=np.tile(UP, (n, 1)),
        thickness=np.full(n, 0.5), layer=np.zeros(n, np.int64), island=isl, travel=travel,
        level=np.zeros(n, np.int64), loop=isl.copy(),
    )  # fmt: skip


def _as_toolpath(g):
    return make_toolpath(g.points, g.normals, g.layer, g.travel)


def test_reorder_print_prints_the_lower_island_first_and_keeps_the_beads():
    g = _two_islands(high_first=True)
    r = reorder_print(g, up=UP)
    assert np.allclose(r.points[0], [8, 0, 0.5]) and r.island[0] == 0 and r.island[-1] == 1
    assert sorted(map(tuple, r.points)) == sorted(map(tuple, g.points))

    def beads(geom):
        P, tr = geom.points, geom.travel
        return sorted(
            tuple(sorted((tuple(P[k - 1]), tuple(P[k])))) for k in range(1, len(P)) if not tr[k]
        )

    io = reorder_print(g, up=UP, contours="inside-out")
    assert beads(r) == beads(g) == beads(io)
    assert io.travel[0] and np.allclose(io.points[0], r.points[np.flatnonzero(r.island == 0)[-1]])
    # the nozzle at the low island meets the high one printed before it, not after
    nz = Nozzle()
    tp_g, tp_r = _as_toolpath(g), _as_toolpath(r)
    assert check_collisions(tp_g, PrintedPart(tp_g, floor=0.0), nz).hits > 0
    assert check_collisions(tp_r, PrintedPart(tp_r, floor=0.0), nz).hits == 0
    with pytest.raises(InputError, match="contours"):
        reorder_print(g, contours="spiral")


def test_the_repair_figure_marks_the_hits_before_and_none_after(tmp_path):
    pytest.importorskip("pyvista")
    import matplotlib.image as mpimg

    from curvelab.viz.collision import repair_figure

    tp = wall_and_line(1.5)
    res = repair_orientation(tp, SLIM, floor=0.0)
    assert res.hits_before > 0 and res.hits_after == 0
    png = repair_figure(res, None, tmp_path / "fig8.png", window_size=(800, 400))
    img = mpimg.imread(png)[..., :3]
    red = (img[..., 0] > 0.7) & (img[..., 1] < 0.25) & (img[..., 2] < 0.3)  # crimson hits
    half = img.shape[1] // 2
    assert red[:, :half].sum() > 20 and red[:, half:].sum() == 0
    assert not list(tmp_path.glob(".*tmp*"))  # written atomically


def test_the_figure_option_goes_with_repair(tmp_path, capsys):
    from curvelab.cli import main

    args = ["toolpath", str(tmp_path), "--alpha", "0.3", "--figure", "--out", str(tmp_path / "o")]
    assert main(args) == 2
    assert "--figure: goes with --repair" in capsys.readouterr().err


def test_the_toolpath_command_prints_the_repair_line(capsys):
    from types import SimpleNamespace

    from curvelab.cli.toolpath import _print_result

    tp = wall_and_line(1.5)
    res = repair_orientation(tp, SLIM, floor=0.0)
    result = SimpleNamespace(
        toolpath=res.toolpath, collision=res.report_after, layers=[0, 1], alpha=0.0, beta=1.0,
        print_time={"total_s": 60.0}, overhang=SimpleNamespace(violations=3), repair=res,
    )  # fmt: skip
    _print_result(result, "wall", "out", None, None)
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 and "3 overhang violations" in out[0]
    s = res.summary()
    assert out[1].startswith(f"repair: {s['hits_before']} -> {s['hits_after']} collision points")
    assert f"{s['infeasible']} proved infeasible" in out[1] and "unproved" in out[1]
    assert "largest turn" in out[1]
