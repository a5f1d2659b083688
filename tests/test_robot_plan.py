"""Robot planning on synthetic toolpaths: constraints, limits, timing, extruder timeline,
singular and unreachable inputs, cell files, plan files, URScript."""

import dataclasses
import re
import time
import tomllib

import numpy as np
import pytest

from curvelab.errors import InputError
from curvelab.folders.plan import PLAN_ARRAYS, plan_from_arrays, plan_to_arrays
from curvelab.machine.cell import (
    Cell,
    PlanOptions,
    cell_from_dict,
    cell_to_toml,
    default_cell,
    load_cell,
)
from curvelab.machine.kinematics import constraint_errors, dh_table, fk
from curvelab.machine.planning import plan_robot
from curvelab.machine.report import format_report
from curvelab.machine.urscript import adaptive_samples, urscript
from curvelab.toolpath import Toolpath, ToolpathParams, print_time

FILAMENT_PER_MM = 0.7 * 1.0 * 0.3 / (np.pi * 0.875**2)  # Eq. 13 at h = 0.3 mm


def dome_spiral(radius=20.0, max_tilt_deg=50.0, turns=4, spacing=0.5, travel_in=True, lift=12.0):
    """A spiral on a spherical cap; nozzle directions are the sphere normals (tilting from
    ``max_tilt_deg`` at the rim to 0 at the top). With ``travel_in`` the path starts with a
    travel move from the plate, 10 mm out and ``lift`` mm below the rim: the cap stands on a
    pedestal, so that the hot end, tilted at the rim, stays above the plate."""
    tilt = np.radians(max_tilt_deg)
    length = turns * 2 * np.pi * radius * np.sin(tilt) * 0.6 + radius * tilt
    n = max(int(length / spacing), 10)
    s = np.linspace(0, 1, n)
    pol = tilt * (1 - s)
    az = 2 * np.pi * turns * s
    d = np.stack([np.sin(pol) * np.cos(az), np.sin(pol) * np.sin(az), np.cos(pol)], 1)
    p = radius * d
    p[:, 2] -= radius * np.cos(tilt)
    E = np.concatenate(
        [[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1) * FILAMENT_PER_MM)]
    )
    travel = np.zeros(n, bool)
    travel[0] = True
    if travel_in:
        p = np.vstack([p[0] + [10, 0, -lift], p])
        d = np.vstack([[0, 0, 1.0], d])
        E = np.concatenate([[0], E])
        travel = np.concatenate([[True], travel])
    m = len(p)
    return Toolpath(
        points=p,
        directions=d,
        thickness=np.full(m, 0.3),
        extrusion=E,
        layer=np.zeros(m, np.int64),
        island=np.zeros(m, np.int64),
        travel=travel,
    )


def two_squares(side=20.0, spacing=1.0, height=0.5):
    """Two square perimeters (layers 0 and 1) with vertical nozzle, a travel between them."""
    t = np.arange(0, 4 * side, spacing)
    u = t % side
    k = (t // side).astype(int)
    xy = np.select(
        [k[:, None] == 0, k[:, None] == 1, k[:, None] == 2, k[:, None] == 3],
        [
            np.stack([u, 0 * u], 1),
            np.stack([side + 0 * u, u], 1),
            np.stack([side - u, side + 0 * u], 1),
            np.stack([0 * u, side - u], 1),
        ],
    )
    xy = np.vstack([xy, xy[:1]]) - side / 2
    pts = np.vstack(
        [
            np.column_stack([xy, np.full(len(xy), height)]),
            np.column_stack([xy, np.full(len(xy), 2 * height)]),
        ]
    )
    n = len(xy)
    travel = np.zeros(2 * n, bool)
    travel[0] = travel[n] = True
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1) * ~travel[1:]
    E = np.concatenate([[0], np.cumsum(seg * FILAMENT_PER_MM)])
    return Toolpath(
        points=pts,
        directions=np.tile([0.0, 0.0, 1.0], (2 * n, 1)),
        thickness=np.full(2 * n, height),
        extrusion=E,
        layer=np.repeat([0, 1], n),
        island=np.zeros(2 * n, np.int64),
        travel=travel,
    )


@pytest.fixture(scope="module")
def dome_plan():
    return plan_robot(dome_spiral(), default_cell())


def test_dome_plan_is_valid_and_constraints_hold_to_1e9(dome_plan):
    plan = dome_plan
    assert plan.valid, plan.problems
    assert plan.reachable.all()
    # independent check at every servo sample: the path point is on the nozzle tip, its direction
    # on the nozzle axis (exact IK per sample, so to round-off)
    p, n = plan.task_samples()
    tip, axis = constraint_errors(plan.q, p, n, plan.cell)
    assert tip.max() < 1e-9, tip.max()  # mm; measured ~5e-13
    assert axis.max() < 1e-9, axis.max()
    tip_w, axis_w = constraint_errors(plan.q_waypoints, plan.points, plan.directions, plan.cell)
    assert tip_w.max() < 1e-9 and axis_w.max() < 1e-9
    assert plan.report["max_tip_error_mm"] < 1e-9
    # the samples hit the waypoints: waypoint i is reached at waypoint_times[i]
    assert abs(plan.duration - plan.waypoint_times[-1]) < 1e-12
    np.testing.assert_allclose(fk(plan.q[-1]), fk(plan.q_waypoints[-1]), atol=1e-9)


def test_joint_steps_speeds_and_accels_under_limits(dome_plan):
    plan, c = dome_plan, dome_plan.cell
    dt = np.diff(plan.times)
    assert np.all(dt > 0) and np.all(dt <= 1 / c.servo_rate + 1e-12)
    step = np.abs(np.diff(plan.q, axis=0))
    assert np.all(
        step <= c.qd_max * dt[:, None] * (1 + 1e-9)
    )  # per-step joint motion under the limit
    qd = np.diff(plan.q, axis=0) / dt[:, None]
    # accelerations as the controller runs them: velocities averaged over the servoJ lookahead
    m = int(round(c.lookahead_time * c.servo_rate))
    assert m == plan.report["accel_window_steps"] == 12
    qd_avg = np.stack([np.convolve(qd[:, j], np.ones(m) / m, mode="valid") for j in range(6)], 1)
    qdd = np.diff(qd_avg, axis=0) / dt[0]
    assert np.all(np.abs(qdd) <= c.qdd_max * (1 + 1e-9))
    # the raw per-step difference quotient is larger (vertex kinks) and reported as such
    raw = np.abs(np.diff(qd, axis=0) / dt[1:, None]).max(axis=0)
    np.testing.assert_allclose(np.radians(plan.report["max_step_accel_deg_s2"]), raw, rtol=1e-4)
    r = plan.report
    assert r["max_joint_speed_ratio"] <= 1 + 1e-9 and r["max_joint_accel_ratio"] <= 1 + 1e-9
    # joints stay within limits and the trajectory starts and ends at rest
    assert np.all(plan.q >= c.q_min) and np.all(plan.q <= c.q_max)
    assert np.abs(qd[0]).max() < 0.05 and np.abs(qd[-1]).max() < 0.05


def test_deposition_speed_follows_the_feed_rate(dome_plan):
    plan, c = dome_plan, dome_plan.cell
    p, _ = plan.task_samples()
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(plan.times)
    on = plan.extruder_on[:-1]
    assert v[on].max() <= c.feed_rate * (1 + 1e-6)
    assert v[~on].max() <= c.travel_rate * (1 + 1e-6)
    length = plan.report["path_length_mm"]
    assert plan.duration >= length / c.travel_rate
    assert plan.waypoint_times[1] > 0  # the travel in takes time


def test_extruder_timeline_matches_extrusion(dome_plan):
    plan, c = dome_plan, dome_plan.cell
    dt = np.diff(plan.times)
    pushed = np.sum(plan.extruder_rate[:-1] * dt)
    np.testing.assert_allclose(pushed, plan.extrusion[-1] - plan.extrusion[0], rtol=1e-9)
    arrive = np.searchsorted(plan.times, plan.waypoint_times[1])
    assert not plan.extruder_on[: arrive - 1].any()  # nothing during the travel in
    ev = plan.events()
    assert ev[0]["on"] and ev[-1]["on"] is False and ev[-1]["level"] == 0.0
    assert sum(1 for e in ev if e["on"]) >= 1
    lv = np.array([e["level"] for e in ev])
    np.testing.assert_allclose(
        lv / c.extruder_rate_step, np.round(lv / c.extruder_rate_step), atol=1e-9
    )
    # between events the quantised level is constant and equals the event's
    idx = plan.event_index
    assert (
        np.all(np.diff(idx) > 0) and plan.times[idx[0]] >= plan.waypoint_times[1] - 1 / c.servo_rate
    )


def test_branch_and_psi_are_continuous(dome_plan):
    r = dome_plan.report
    assert r["branch_changes"] == 0
    assert np.all(np.abs(np.diff(dome_plan.psi)) < np.radians(30))


def test_build_direction_and_plate_frame():
    tp = dome_spiral(turns=1)
    z_up = plan_robot(tp, default_cell())
    # the same part standing on +y: rotate the toolpath, tell the planner
    R = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # z -> y
    ty = dataclasses.replace(
        tp, points=tp.points @ R.T + [5, 7, -3], directions=tp.directions @ R.T
    )
    y_up = plan_robot(ty, default_cell(), up=(0, 1, 0))
    np.testing.assert_allclose(y_up.points, z_up.points, atol=1e-12)
    np.testing.assert_allclose(y_up.q, z_up.q, atol=1e-9)
    T = y_up.plate_from_part
    np.testing.assert_allclose(T[:3, :3] @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    # plate frame: platform at z = 0, footprint centred
    assert abs(z_up.points[:, 2].min()) < 1e-12
    np.testing.assert_allclose((z_up.points.min(0) + z_up.points.max(0))[:2], 0, atol=1e-12)
    # wrongly up (+x): the part lies on its side and the plan says so or differs
    assert not np.allclose(plan_robot(ty, default_cell()).q[:5], y_up.q[:5])


def test_extruder_full_scale_slows_the_path():
    cell = dataclasses.replace(default_cell(), extruder_full_scale=1.0)
    plan = plan_robot(dome_spiral(turns=1), cell)
    assert plan.valid, plan.problems
    assert plan.extruder_rate.max() <= 1.0 * (1 + 1e-6)
    p, _ = plan.task_samples()
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(plan.times)
    v = v[plan.extruder_on[:-1]]
    assert v.max() < cell.feed_rate  # 1 mm/s of filament = 1/FILAMENT_PER_MM ~ 11.5 mm/s
    assert v.max() <= 1.0 / FILAMENT_PER_MM * (1 + 1e-3)


def test_two_layers_with_travel_stop_at_switches():
    plan = plan_robot(two_squares(), default_cell())
    assert plan.valid, plan.problems
    on = plan.extruder_on
    switches = np.flatnonzero(np.diff(on.astype(int)) != 0)
    assert len(switches) == 3  # on, off before the travel, on again
    p, _ = plan.task_samples()
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(plan.times)
    for s in switches:  # the path comes to rest where the extruder switches
        assert v[s - 1 : s + 2].min() < 5.0
    # corners of the square slow the path down (junction deviation)
    assert v[on[:-1]].min() < 0.5 * plan.cell.feed_rate


def test_shoulder_singular_input_is_detected():
    d, _, _ = dh_table("UR5")
    d4 = d[3]
    # nozzle tip placed so that the wrist point of the waypoint p = 0 sits on the shoulder
    # singularity (at distance d4 from the base axis, the path tangent to that cylinder)
    s = np.concatenate([np.arange(-5.0, 0, 0.5), np.arange(0.25, 5.0, 0.5)])
    pts = np.column_stack([s, 0 * s, 0 * s])
    m = len(s)
    tp = Toolpath(
        points=pts,
        directions=np.tile([0.0, 0.0, 1.0], (m, 1)),
        thickness=np.full(m, 0.3),
        extrusion=np.linspace(0, 1, m),
        layer=np.zeros(m, np.int64),
        island=np.zeros(m, np.int64),
        travel=np.r_[True, np.zeros(m - 1, bool)],
    )
    cell = dataclasses.replace(default_cell(), nozzle_tip=(0.0, -d4, 300.0))
    plan = plan_robot(tp, cell)
    assert not plan.valid
    assert any(p.startswith("shoulder singularity") for p in plan.problems), plan.problems
    assert plan.report["min_margin"]["shoulder"]["min"] < 1e-3
    assert "INVALID" in format_report(plan.report)


def test_unreachable_input_is_detected():
    cell = dataclasses.replace(default_cell(), nozzle_tip=(-1500.0, 0.0, 400.0))
    plan = plan_robot(two_squares(side=4, spacing=1), cell)
    assert not plan.valid
    assert not plan.reachable.any()
    assert any("out of reach" in p for p in plan.problems)


def test_joint_limits_are_enforced():
    lo = list(default_cell().joint_min)
    hi = list(default_cell().joint_max)
    lo[0], hi[0] = 0.0, np.radians(1.0)  # base joint nearly locked
    cell = dataclasses.replace(default_cell(), joint_min=tuple(lo), joint_max=tuple(hi))
    plan = plan_robot(two_squares(side=4, spacing=1), cell)
    assert not plan.valid


def test_slow_joints_slow_the_path_down(dome_plan):
    slow = dataclasses.replace(default_cell(), joint_speed=tuple(np.radians([15.0] * 6)))
    plan = plan_robot(dome_spiral(), slow)
    assert plan.valid, plan.problems
    assert plan.report["segments_slowed"] > dome_plan.report["segments_slowed"]
    assert plan.duration > dome_plan.duration
    qd = np.diff(plan.q, axis=0) / np.diff(plan.times)[:, None]
    assert np.abs(qd).max() <= np.radians(15.0) * (1 + 1e-9)


def test_limits_the_local_passes_leave_over_are_met_by_retiming_whole_stretches():
    # joint accelerations capped at 60 deg/s^2 and two local slow-down passes: the dome at its
    # feed rate is far over and two passes do not bring it under (the loop stops at its
    # pass limit); the stretch retiming slows the stretch between its stops instead of
    # returning an invalid plan, and says what it cost
    base = default_cell()
    cell = dataclasses.replace(
        base,
        joint_accel=tuple(np.radians([60.0] * 6)),
        planning=dataclasses.replace(base.planning, max_slowdown_passes=2),
    )
    plan = plan_robot(dome_spiral(), cell)
    r = plan.report
    assert r["slowdown_passes"] == 2  # the local passes ran out with a limit still over
    assert plan.valid, plan.problems
    ret = r["retimed"]
    assert ret["stretches"] >= 1 and 1 <= ret["passes"] <= 5 and ret["added_s"] > 0
    assert r["max_joint_accel_ratio"] <= 1 + 1e-6 and r["max_joint_speed_ratio"] <= 1 + 1e-6
    assert "stretches retimed (+" in format_report({**r, "valid": True})
    # the same motion, slower: the tip stays on the path
    assert r["max_tip_error_mm"] < 1e-6


def test_ur5e_at_500_hz():
    cell = dataclasses.replace(default_cell(), robot="UR5e", servo_rate=500.0)
    plan = plan_robot(dome_spiral(turns=1), cell)
    assert plan.valid, plan.problems
    assert np.allclose(np.diff(plan.times)[:-1], 1 / 500)
    p, n = plan.task_samples()
    assert constraint_errors(plan.q, p, n, cell)[0].max() < 1e-9


def test_plan_arrays_round_trip(dome_plan):
    d = plan_to_arrays(dome_plan)
    back = plan_from_arrays(d)
    for k in PLAN_ARRAYS:
        np.testing.assert_array_equal(getattr(back, k), getattr(dome_plan, k))
    assert back.cell == dome_plan.cell and back.valid == dome_plan.valid
    assert back.report == dome_plan.report
    with pytest.raises(InputError, match="missing"):
        plan_from_arrays({"q": d["q"]})


def test_urscript_program(dome_plan):
    text = urscript(dome_plan, sampling="waypoints")
    lines = text.splitlines()
    assert lines[0] == "def curvelab_print():" and lines[-1] == "curvelab_print()"
    assert sum(line.strip().startswith("servoj(") for line in lines) == len(dome_plan.points) - 1
    first_on = next(
        i for i, line in enumerate(lines) if "set_standard_digital_out(0, True)" in line
    )
    assert any("movej(" in line for line in lines[:first_on])
    assert "set_standard_digital_out(0, False)" in lines[-4]
    mj = urscript(dome_plan, mode="movej", sampling="dense")
    assert sum(line.strip().startswith("movej(") for line in mj.splitlines()) == len(dome_plan.q)
    with pytest.raises(InputError, match="mode"):
        urscript(dome_plan, mode="speedj")


def test_adaptive_urscript_keeps_the_nozzle_on_the_path(dome_plan):
    plan = dome_plan
    tol = 0.05
    idx = adaptive_samples(plan, tol)
    assert idx[0] == 0 and idx[-1] == len(plan.q) - 1 and np.all(np.diff(idx) > 0)
    assert set(plan.event_index.tolist()) <= set(idx.tolist())  # switches where planned
    assert len(idx) < len(plan.points)  # fewer steps than waypoints on this path
    # joint-linear motion between kept samples, checked at every servo sample in between
    p, _ = plan.task_samples()
    worst = 0.0
    for a, b in zip(idx[:-1], idx[1:], strict=True):
        k = np.arange(a, b + 1)
        f = ((k - a) / (b - a))[:, None]
        T = fk(plan.q[a] + f * (plan.q[b] - plan.q[a])) @ plan.cell.T_FW
        under = np.einsum("kji,kj->ki", T[:, :3, :3], plan.cell.p_N - T[:, :3, 3])
        worst = max(worst, np.linalg.norm(under - p[k], axis=1).max())
    assert worst <= tol
    assert adaptive_samples(plan, 1e-4).size > len(idx)  # a tighter tolerance keeps more
    text = urscript(plan)  # adaptive is the default
    steps = [line for line in text.splitlines() if line.strip().startswith("servoj(")]
    assert len(steps) == len(idx) - 1
    assert text.count("set_standard_digital_out(0, True)") == int(
        np.sum(plan.event_on & ~np.r_[False, plan.event_on[:-1]])
    )


def test_invalid_plan_gives_no_urscript():
    cell = dataclasses.replace(default_cell(), nozzle_tip=(-1500.0, 0.0, 400.0))
    plan = plan_robot(two_squares(side=4, spacing=1), cell)
    with pytest.raises(InputError, match="invalid"):
        urscript(plan)


def test_planning_time_scales():
    tp = dome_spiral(turns=12, spacing=0.3)
    t0 = time.perf_counter()
    plan = plan_robot(tp, default_cell())
    elapsed = time.perf_counter() - t0
    assert len(tp) > 2000 and plan.valid
    # a bound on work, not a speed target (bench/ has those): measured 21-27 s for ~2400 points
    # at load 6-8 on the shared 2-core machine (the search now carries the laps of joints 4
    # and 6 and the link clearance of every state)
    assert elapsed < 90.0


# --------------------------------------------------------------------------- cell file


def test_default_cell_file_matches_dataclass_defaults():
    assert default_cell() == Cell()


def test_cell_toml_round_trip():
    c = dataclasses.replace(
        default_cell(), robot="UR5e", servo_rate=500.0, plate_rpy=(0.1, -0.2, 0.3)
    )
    back = cell_from_dict(tomllib.loads(cell_to_toml(c)))
    for f in dataclasses.fields(Cell):
        a, b = getattr(c, f.name), getattr(back, f.name)
        if isinstance(a, tuple):
            np.testing.assert_allclose(a, b, atol=1e-12)
        elif isinstance(a, PlanOptions):
            assert dataclasses.astuple(a) == pytest.approx(dataclasses.astuple(b))
        else:
            assert a == b


def test_cell_file_errors(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[robot]\nmodle = 'UR5'\n")
    with pytest.raises(InputError, match=r"c\.toml: unknown key robot\.modle"):
        load_cell(f)
    f.write_text("[robot]\nmodel = 'UR10'\n")
    with pytest.raises(InputError, match="robot.model"):
        load_cell(f)
    f.write_text("[nozzle]\ntip = [1, 2]\n")
    with pytest.raises(InputError, match="nozzle_tip: expected 3"):
        load_cell(f)
    f.write_text("[servo]\nlookahead_time = 0.5\n")
    with pytest.raises(InputError, match="lookahead_time"):
        load_cell(f)
    f.write_text("[planning]\npsi_min = 10\npsi_max = 0\n")
    with pytest.raises(InputError, match="psi_max"):
        load_cell(f)
    f.write_text("[limits]\njoint_min = [0, 0, 0, 0, 0, 0]\njoint_max = [0, 1, 1, 1, 1, 1]\n")
    with pytest.raises(InputError, match="joint_max <= joint_min for 1 joints"):
        load_cell(f)
    f.write_text("[robot\n")
    with pytest.raises(InputError, match="not valid TOML"):
        load_cell(f)
    with pytest.raises(InputError, match="not found"):
        load_cell(tmp_path / "missing.toml")
    f.write_text("[extruder]\ndigital_out = 9\n")
    with pytest.raises(InputError, match="digital_out"):
        load_cell(f)
    f.write_text('[obstacles]\nbody_radius = "35"\n')  # quoted: a string, not a number
    with pytest.raises(InputError, match="c.toml: body_radius: expected a number, got '35'"):
        load_cell(f)
    f.write_text("[obstacles]\nclearance = true\n")  # TOML's true is not 1 mm
    with pytest.raises(InputError, match="obstacles.clearance: not a number"):
        load_cell(f)


def test_cell_file_units(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[limits]\njoint_speed = [90, 90, 90, 90, 90, 90]\n[plate]\nrpy = [0, 0, 90]\n")
    c = load_cell(f)
    np.testing.assert_allclose(c.qd_max, np.pi / 2)
    np.testing.assert_allclose(c.T_FW[:3, :3] @ [1.0, 0, 0], [0, 1, 0], atol=1e-15)
    assert c.nozzle_tip == Cell().nozzle_tip  # the rest keeps its defaults


# --------------------------------------------------------------------------- toolpath checks


def test_bad_toolpaths_are_rejected():
    tp = dome_spiral(turns=1)
    bad_dir = dataclasses.replace(tp, directions=tp.directions * 2)
    with pytest.raises(InputError, match="directions: .* not unit"):
        plan_robot(bad_dir, default_cell())
    E = tp.extrusion.copy()
    E[5] = -1
    with pytest.raises(InputError, match="extrusion: decreases"):
        plan_robot(dataclasses.replace(tp, extrusion=E), default_cell())
    P = tp.points.copy()
    P[3, 1] = np.nan
    with pytest.raises(InputError, match=r"points: 1 rows not finite \(first: 3\)"):
        plan_robot(dataclasses.replace(tp, points=P), default_cell())
    with pytest.raises(InputError, match="at least 2"):
        plan_robot(dataclasses.replace(tp, points=tp.points[:1]), default_cell())


def _line(P, D=None, travel=None, E=None):
    P = np.asarray(P, float)
    n = len(P)
    return Toolpath(
        points=P,
        directions=np.tile([0, 0, 1.0], (n, 1)) if D is None else np.asarray(D, float),
        thickness=np.full(n, 0.3),
        extrusion=np.linspace(0, 1, n) if E is None else np.asarray(E, float),
        layer=np.zeros(n, np.int64),
        island=np.zeros(n, np.int64),
        travel=np.r_[True, np.zeros(n - 1, bool)] if travel is None else np.asarray(travel),
    )


def test_small_and_degenerate_paths():
    c = default_cell()
    two = plan_robot(_line([[0, 0, 0], [10, 0, 0]]), c)
    assert two.valid and two.extruder_on.any()
    # a pure re-orientation (same point, the nozzle axis turns 0.5 rad) takes rotation_radius time;
    # 20 mm above the plate (a travel from there first), so that the tilted hot end clears it
    up, tilt = [0, 0, 1], [np.sin(0.5), 0, np.cos(0.5)]
    turn = plan_robot(
        _line([[0, 0, -20], [0, 0, 0], [0, 0, 0]], D=[up, up, tilt], travel=[1, 1, 0], E=[0, 0, 1]),
        c,
    )
    assert turn.valid and turn.duration >= 0.5 * c.rotation_radius / c.feed_rate
    p, n = turn.task_samples()
    assert constraint_errors(turn.q, p, n, c)[1].max() < 1e-9
    travel = plan_robot(
        _line([[0, 0, 0], [10, 0, 0], [10, 10, 0]], travel=[1, 1, 1], E=[0, 0, 0]), c
    )
    assert travel.valid and len(travel.event_index) == 0 and not travel.extruder_on.any()
    one_psi = dataclasses.replace(
        c, planning=dataclasses.replace(c.planning, psi_samples=1, psi_min=0.3, psi_max=0.3)
    )
    assert np.all(plan_robot(_line([[0, 0, 0], [10, 0, 0]]), one_psi).psi == 0.3)


def test_extruding_in_place_is_reported_not_slowed():
    P = [[0, 0, 0], [0, 0, 0], [5, 0, 0], [5, 0, 0], [10, 0, 0]]
    plan = plan_robot(_line(P), default_cell())
    assert not plan.valid
    assert plan.problems[0] == "toolpath extrudes without moving at 2 segments (first: 0)"
    assert plan.duration < 2.0  # 10 mm at 20 mm/s with two stops, not slowed down 50 times


def straight_line(length=20.0, spacing=1.0):
    """A straight printing line along +x on the plate, nozzle vertical."""
    n = int(round(length / spacing)) + 1
    p = np.zeros((n, 3))
    p[:, 0] = np.linspace(-length / 2, length / 2, n)
    travel = np.zeros(n, bool)
    travel[0] = True
    return Toolpath(
        points=p,
        directions=np.tile([0.0, 0.0, 1.0], (n, 1)),
        thickness=np.full(n, 0.3),
        extrusion=np.linspace(0, length * FILAMENT_PER_MM, n),
        layer=np.zeros(n, np.int64),
        island=np.zeros(n, np.int64),
        travel=travel,
    )


def test_print_time_of_a_straight_line_is_feed_time_plus_one_ramp():
    """One straight line from rest to rest: L / v + v / a (accelerating and braking at a)."""
    cell, tp = default_cell(), straight_line()
    plan = plan_robot(tp, cell)
    assert plan.valid, plan.problems
    r = plan.report
    ref = print_time(tp, ToolpathParams(print_speed=cell.feed_rate, travel_speed=cell.travel_rate))
    assert r["feed_time_s"] == pytest.approx(ref["total_s"], rel=1e-12)
    assert r["feed_time_s"] == pytest.approx(20.0 / cell.feed_rate, rel=1e-12)
    assert r["feed_rates_mm_s"] == {
        "print": cell.feed_rate,
        "travel": cell.travel_rate,
        "from": "cell",
    }
    added = r["time_added_s"]
    assert added["accelerations"] == pytest.approx(cell.feed_rate / cell.path_accel, abs=1e-6)
    assert added["nozzle_turns"] == 0 and added["extruder"] == 0
    assert r["feed_time_s"] + sum(added.values()) == pytest.approx(r["duration_s"], abs=1e-5)


def test_print_time_extruder_and_joint_limit_shares():
    tp = straight_line()
    cell = dataclasses.replace(default_cell(), extruder_full_scale=1.0)
    r = plan_robot(tp, cell).report
    v, a = 1.0 / FILAMENT_PER_MM, cell.path_accel  # the extruder's speed cap, mm/s
    extra = (20.0 / v + v / a) - (20.0 / cell.feed_rate + cell.feed_rate / a)
    assert r["time_added_s"]["extruder"] == pytest.approx(extra, abs=1e-5)
    assert r["feed_time_s"] + sum(r["time_added_s"].values()) == pytest.approx(
        r["duration_s"], abs=1e-5
    )
    fast = plan_robot(dome_spiral(turns=1), default_cell()).report
    slow_cell = dataclasses.replace(default_cell(), joint_speed=tuple(np.radians([15.0] * 6)))
    slow = plan_robot(dome_spiral(turns=1), slow_cell).report
    assert slow["feed_time_s"] == fast["feed_time_s"]
    assert slow["time_added_s"]["joint_limits"] > fast["time_added_s"]["joint_limits"] + 1.0
    assert slow["time_added_s"]["accelerations"] == fast["time_added_s"]["accelerations"]


def test_format_report_prints_the_print_time_line():
    r = plan_robot(straight_line(), default_cell()).report
    line = [x for x in format_report(r).splitlines() if "print time" in x]
    assert len(line) == 1
    nums = [float(x) for x in re.findall(r"[-+]?\d+\.\d+(?= s)", line[0])]
    a = r["time_added_s"]
    want = [r["feed_time_s"], r["duration_s"], a["accelerations"], a["nozzle_turns"]]
    want += [a["joint_limits"], a["extruder"]]
    assert nums == pytest.approx(want, abs=0.05)
    assert "toolpath model" in line[0] and "(feed rates 20/50 mm/s, the cell's)" in line[0]
    long = {**r, "duration_s": 7200.0, "feed_time_s": 3600.0}
    assert "toolpath model 1.00 h" in format_report(long)
    assert "robot plan 2.00 h" in format_report(long)
