"""The robot side of collision safety (curvelab.machine.clearance): capsule distances against
analytic truth, link capsules on the UR5's published geometry, a forearm through the nozzle
found and a clear pose not, the sampling bound, and the check inside a plan."""

import dataclasses

import numpy as np
import pytest
from test_robot_plan import dome_spiral

from curvelab.errors import InputError
from curvelab.machine.cell import default_cell
from curvelab.machine.clearance import (
    LINK_NAMES,
    check_clearance,
    hot_end,
    hot_end_capsules,
    link_capsules,
    link_clearance,
    segment_distance,
    sweep_samples,
)
from curvelab.machine.planning import plan_robot


def test_segment_distance_analytic_cases():
    # crossing perpendicular segments 3 mm apart (skew lines): the gap along z
    assert segment_distance([-1, 0, 0], [1, 0, 0], [0, -1, 3], [0, 1, 3]) == pytest.approx(3.0)
    # parallel, overlapping: the offset between the lines
    assert segment_distance([0, 0, 0], [10, 0, 0], [5, 4, 0], [15, 4, 0]) == pytest.approx(4.0)
    # parallel, disjoint along their line: end to end
    assert segment_distance([0, 0, 0], [1, 0, 0], [4, 0, 0], [6, 0, 0]) == pytest.approx(3.0)
    # collinear end-to-end gap with an offset: hypot(2, 1)
    assert segment_distance([0, 0, 0], [1, 0, 0], [3, 1, 0], [5, 1, 0]) == pytest.approx(5**0.5)
    # a point (zero-length segment) against a segment; two points
    assert segment_distance([5, 2, 0], [5, 2, 0], [0, 0, 0], [10, 0, 0]) == pytest.approx(2.0)
    assert segment_distance([0, 0, 0], [0, 0, 0], [3, 4, 0], [3, 4, 0]) == pytest.approx(5.0)
    # the closest points are ends: the T whose stem stops 2 mm short of the bar
    assert segment_distance([0, 2, 0], [0, 9, 0], [-5, 0, 0], [5, 0, 0]) == pytest.approx(2.0)
    # intersecting segments: 0
    assert segment_distance([-1, -1, 0], [1, 1, 0], [-1, 1, 0], [1, -1, 0]) == pytest.approx(0.0)


def test_segment_distance_matches_dense_sampling():
    rng = np.random.default_rng(0)
    a0, a1, b0, b1 = (rng.normal(size=(200, 3)) * 10 for _ in range(4))
    d = segment_distance(a0, a1, b0, b1)
    u = np.linspace(0, 1, 801)[:, None]
    for i in range(0, 200, 20):
        pa = a0[i] + u * (a1[i] - a0[i])
        pb = b0[i] + u * (b1[i] - b0[i])
        dense = np.min(np.linalg.norm(pa[:, None] - pb[None], axis=-1))
        # the true minimum is below any sampled pair, and within the sampling step of it
        assert d[i] <= dense + 1e-9
        assert dense - d[i] < 0.05 * (np.linalg.norm(a1[i] - a0[i]) + np.linalg.norm(b1[i] - b0[i]))


def test_link_capsules_at_zero_follow_the_ur5_geometry():
    c = default_cell()
    ends, r = link_capsules(np.zeros(6), c)
    assert ends.shape == (8, 2, 3) and r.shape == (8,)
    # the upper arm tube lies 135.85 mm off the DH line along the shoulder axis (-y at q = 0),
    # the forearm 16.15 mm, wrist 1 ends on the wrist axis 109.15 mm off (d4)
    np.testing.assert_allclose(ends[2], [[0, -135.85, 89.159], [-425, -135.85, 89.159]])
    np.testing.assert_allclose(ends[4], [[-425, -16.15, 89.159], [-817.25, -16.15, 89.159]])
    np.testing.assert_allclose(ends[5, 1], [-817.25, -109.15, 89.159])
    # wrist 3 stops one radius short of the flange (at -191.45 along y: the published flange)
    np.testing.assert_allclose(ends[7, 1], [-817.25, -191.45 + r[7], -5.491], atol=1e-9)


def _cell_with_nozzle_at(point, axis=(0.0, 0.0, 1.0), lift=20.0):
    """The default cell with the nozzle tip ``lift`` mm below ``point`` along ``axis``, so
    the heater block and heat sink run through it."""
    axis = np.asarray(axis) / np.linalg.norm(axis)
    tip = np.asarray(point) - lift * axis
    return dataclasses.replace(default_cell(), nozzle_tip=tuple(tip), nozzle_axis=tuple(axis))


def test_forearm_through_the_nozzle_is_found():
    q = np.radians([10.0, -80.0, 70.0, -80.0, -90.0, 0.0])
    ends, _ = link_capsules(q, default_cell())
    mid = ends[4].mean(axis=0)  # the forearm's middle
    cell = _cell_with_nozzle_at(mid)
    gaps = link_clearance(q, cell)
    # the hot end's axis runs through the forearm's axis: the gap is -(forearm r + body r)
    assert gaps["forearm"][0] < -(cell.link_radius[4] + 10)
    names, obs, _ = hot_end_capsules(cell)
    assert names[-1] == "extruder body" and np.allclose(obs[0, 0], cell.nozzle_tip)


def test_a_clear_pose_is_not_found():
    q = np.radians([10.0, -80.0, 70.0, -80.0, -90.0, 0.0])
    ends, r = link_capsules(q, default_cell())
    mid = ends[4].mean(axis=0)
    # the nozzle 300 mm above the forearm's middle, pointing down at it: every link clears
    cell = _cell_with_nozzle_at(mid + [0, 0, 300.0], lift=0.0)
    gaps = link_clearance(q, cell)
    assert set(gaps) == set(LINK_NAMES)
    assert min(float(g[0]) for g in gaps.values()) > cell.clearance
    # the tip is 300 mm from the forearm's middle: the forearm's gap is at most that less the
    # forearm's and the tip capsule's radii (the table may be nearer)
    names, _, ro = hot_end_capsules(cell)
    assert gaps["forearm"][0] <= 300.0 - r[4] - ro[0] + 1e-9


def test_table_is_checked_for_every_link_but_the_base():
    # shoulder lift down: the upper arm and forearm point at the floor
    q = np.radians([0.0, 60.0, 0.0, 0.0, -90.0, 0.0])
    gaps = link_clearance(q, default_cell())
    assert gaps["forearm"][0] < 0 and gaps["base"][0] > 0


def test_sweep_samples_bound_the_motion():
    move = np.array([0.5] * 10 + [7.0] + [0.1] * 5)
    idx, half = sweep_samples(move, 2.0)
    assert idx[0] == 0 and idx[-1] == len(move)
    cum = np.concatenate([[0], np.cumsum(move)])
    gaps = np.diff(cum[idx])
    # consecutive checked samples are within the step, except around the one long step,
    # whose both ends are checked and whose bound is the step itself
    assert np.all((gaps <= 2.0 + 1e-12) | np.isclose(gaps, 7.0))
    assert {10, 11} <= set(idx.tolist())
    assert half.max() == pytest.approx(3.5)
    with pytest.raises(InputError, match="sweep_step"):
        sweep_samples(move, 0.0)


def test_plan_reports_no_link_hits_for_the_dome():
    plan = plan_robot(dome_spiral(turns=1), default_cell())
    c = plan.report["clearance"]
    assert plan.valid, plan.problems
    assert sum(c["hits"].values()) == 0
    assert set(c["hits"]) == set(LINK_NAMES) | {"plate", "part"}
    assert min(c["checked_samples"].values()) >= 2 and c["largest_sweep_mm"] > 0
    # every sampled link pose clears by at least the clearance (dense check, no sampling)
    gaps = link_clearance(plan.q, plan.cell)
    assert min(float(g.min()) for g in gaps.values()) >= plan.cell.clearance


def test_the_search_routes_the_arm_around_a_nozzle_in_its_way():
    # move the nozzle to where the default plan's wrist 2 was half-way: that trajectory would
    # now hit it; the planner chooses psi and branch so that the arm clears it
    base = plan_robot(dome_spiral(turns=1), default_cell())
    mid = link_capsules(base.q[len(base.q) // 2], base.cell)[0][6].mean(axis=0)  # wrist 2
    cell = _cell_with_nozzle_at(mid)
    old = link_clearance(base.q, cell)
    assert min(float(g.min()) for g in old.values()) < 0
    plan = plan_robot(dome_spiral(turns=1), cell)
    assert plan.valid, plan.problems
    new = link_clearance(plan.q, cell)
    assert min(float(g.min()) for g in new.values()) >= cell.clearance


def test_a_plan_that_cannot_clear_is_invalid_and_says_which_link():
    # links as fat as the arm is long: no psi or branch clears the nozzle
    fat = dataclasses.replace(
        default_cell(), link_radius=(75.0, 60.0, 55.0, 50.0, 400.0) + (45.0,) * 3
    )
    plan = plan_robot(dome_spiral(turns=1), fat)
    assert not plan.valid
    hits = [p for p in plan.problems if p.startswith("collision: forearm")]
    assert hits, plan.problems
    assert plan.report["clearance"]["hits"]["forearm"] > 0


def test_hot_end_under_the_plate_is_reported_as_the_toolpaths_platform_collision():
    # the dome without its pedestal: the hot end tilted 50 deg at the rim dips under the plate;
    # the toolpath's collision check owns that (platform) and the plan reports it apart
    plan = plan_robot(dome_spiral(turns=1, travel_in=False), default_cell())
    plat = plan.report["clearance"]["platform"]
    # analytic: the heater block's lower outer edge, 5 mm up the axis and 12.8 mm out, tilted
    # 50 deg at the rim (z = 0, the plate's top 0.3 mm below): 5 cos 50 - 12.8 sin 50 + 0.3
    deepest = -(5 * np.cos(np.radians(50)) - 12.8 * np.sin(np.radians(50)) + 0.3)
    assert plat["samples"] > 0 and plat["deepest_mm"] == pytest.approx(deepest, abs=0.05)
    assert not any("plate meets the hot end" in p for p in plan.problems)
    # the extruder body's rim, 45 cos 50 - 35 sin 50 + 0.3 = 2.4 mm over the plate's top
    # there: above it, so no hit (the body against the plate is the toolpath's platform test,
    # at contact tolerance, measured at every sample)
    body = 45 * np.cos(np.radians(50)) - 35 * np.sin(np.radians(50)) + 0.3
    clear = plan.report["clearance"]
    assert clear["hits"]["plate"] == 0 and "plate" not in clear["first_hit"]
    assert clear["min_clearance_mm"]["plate"] == pytest.approx(body, abs=0.05)
    # with the pedestal, none
    plan = plan_robot(dome_spiral(turns=1), default_cell())
    assert plan.report["clearance"]["platform"]["samples"] == 0


# --------------------------------------------------------------------------- joint 6 laps


def _wound_search_cost(steps_deg, n_keys):
    """Final cost of the psi/branch search over keyframes where joint 6 turns by
    ``steps_deg`` per keyframe (one psi sample, one reachable branch)."""
    from curvelab.machine.search import _DP

    c = default_cell()
    c = dataclasses.replace(c, planning=dataclasses.replace(c.planning, psi_samples=1))
    q6 = np.radians(steps_deg) * np.arange(n_keys)
    Q = np.zeros((n_keys, 1, 8, 6))
    Q[:, 0, :, 5] = (q6[:, None] + np.pi) % (2 * np.pi) - np.pi  # IK angles are wrapped
    Q[:, 0, :, 4] = np.pi / 2  # away from the wrist singularity
    ok = np.zeros((n_keys, 1, 8), bool)
    ok[:, 0, 0] = True
    dp = _DP(Q, ok, np.zeros(1), c)
    cost = np.where(ok[0][:, :, None, None], 0.0, 1e12) + dp.lap_cost(0)
    for k in range(1, n_keys):
        best, _ = dp.step(k, cost)
        cost = best + np.where(ok[k][:, :, None, None], 0.0, 1e12) + dp.lap_cost(k)
    return float(cost.min())


def test_the_search_counts_the_laps_of_joint_6():
    # 100 deg per keyframe: the wrapped IK angle hides the winding; after 4 keyframes joint 6
    # has turned 300 deg (fits -360..360 from some start), after 9 it has turned 800 (no start
    # fits): the search must see that as infeasible
    assert _wound_search_cost(100.0, 4) < 1e6
    assert _wound_search_cost(100.0, 9) >= 1e6
    # turning back and forth never accumulates
    assert _wound_search_cost(0.0, 9) < 1e-9
    # the keyframes keep joint 6 5 deg inside its limits (the waypoints between may run past
    # them): from 0 (or -360, 360), 4 steps of 88 deg end at 352 (within 355), 4 of 90 deg
    # end at 360 or start at -360 (on the limits, not inside)
    assert _wound_search_cost(88.0, 5) < 1e6
    assert _wound_search_cost(90.0, 5) >= 1e6


def test_check_trajectory_before_a_run_repeats_the_collision_check():
    from curvelab.machine.planning import check_trajectory

    plan = plan_robot(dome_spiral(turns=1), default_cell())
    assert check_trajectory(plan) == []
    # the same trajectory with a forearm as fat as the arm is long: refused before sending
    c = plan.cell
    fat = dataclasses.replace(c, link_radius=c.link_radius[:4] + (400.0,) + c.link_radius[5:])
    problems = check_trajectory(dataclasses.replace(plan, cell=fat))
    assert any(p.startswith("collision: forearm") for p in problems), problems


def test_cylinder_gap_of_points_against_analytic_truth():
    from curvelab.machine.clearance import _cylinder_gap

    n = np.array([0.0, 0.0, 1.0])  # body from 45 to 165 mm up the axis, radius 35
    w = np.array([[0, 0, 30], [40, 0, 60], [10, 0, 100], [0, 0, 175], [38, 0, 30], [0, 35, 45]])
    gap = _cylinder_gap(w.astype(float), n, 45.0, 165.0, 35.0)
    np.testing.assert_allclose(gap, [15.0, 5.0, -25.0, 10.0, np.hypot(15, 3), 0.0], atol=1e-12)


def test_printed_part_under_a_tilted_body_is_not_a_hit_until_it_is_inside():
    from curvelab.machine.clearance import _part_vs_body

    c, noz = default_cell(), hot_end(default_cell())
    # tip at the origin, axis +z; printed points 40 mm up the axis (5 mm below the body's
    # bottom face at 45 mm) and 30 mm off it: within the covering spheres (which would call it
    # a hit), 5 mm clear of the cylinder itself, less the 1 mm bead allowance
    pts = np.array([[30.0, 0, 40], [0, 30, 40], [-30, 0, 40]])
    p, nn = np.zeros((2, 3)), np.tile([0.0, 0, 1], (2, 1))
    gap = _part_vs_body(p, nn, np.array([3, 3]), pts, np.zeros(3, int), c, noz, np.zeros(2))
    np.testing.assert_allclose(gap, 5.0 - 1.0)
    # far from the body: no point within reach, clear (inf)
    far = _part_vs_body(p, nn, np.array([3, 3]), pts - [0, 0, 40], np.zeros(3, int), c, noz, 0.0)
    assert np.all(np.isinf(far))
    # one more point inside the body, printed only at the second sample
    pts = np.vstack([pts, [0.0, 10, 80]])
    gap = _part_vs_body(p, nn, np.array([3, 4]), pts, np.zeros(4, int), c, noz, np.zeros(2))
    assert gap[0] == pytest.approx(4.0) and gap[1] == pytest.approx(10 - 35 - 1.0)


def test_the_hot_end_under_the_plate_makes_the_plan_invalid_unless_allowed():
    from curvelab.machine.clearance import ClearanceReport

    names = ("forearm",)
    clear = ClearanceReport(
        samples=10, checked=(10, 10), largest_sweep_mm=1.0, clearance_mm=5.0,
        hits={n: 0 for n in names}, min_clearance_mm={n: 9.0 for n in names}, first_hit={},
        platform={"samples": 3, "deepest_mm": 1.25},
    )  # fmt: skip
    assert clear.ok  # no link hit ...
    (line,) = clear.problems()  # ... but the hot end dips into the plate: a problem
    assert "under the plate's top face at 3 samples, 1.25 mm deep" in line
    assert clear.problems(allow_platform=True) == []
    clean = dataclasses.replace(clear, platform={"samples": 0, "deepest_mm": 0.0})
    assert clean.problems() == []


# ------------------------------------------------------------------- the search's link terms


def test_tool_and_table_clearance_split_the_link_clearance():
    from curvelab.machine.clearance import tool_and_table_clearance

    c = default_cell()
    rng = np.random.default_rng(3)
    q = rng.uniform(-np.pi, np.pi, size=(50, 6))
    tool, table = tool_and_table_clearance(q, c)
    both = link_clearance(q, c)
    for i, name in enumerate(LINK_NAMES):
        np.testing.assert_allclose(np.minimum(tool[:, i], table[:, i]), both[name])
    # analytic: the shoulder capsule lies at the base's height d1 = 89.159 mm whatever q, so
    # its table clearance is d1 less its radius; the base stands on the table
    np.testing.assert_allclose(table[:, 1], 89.159 - c.link_radius[1])
    assert np.all(np.isinf(table[:, 0]))


def test_the_nearness_cost_follows_the_tool_not_the_table():
    from curvelab.machine.search import _LINK_SOFT_MM, _link_penalty, _link_room

    c = default_cell()
    q = np.radians([10.0, -80.0, 70.0, -80.0, -90.0, 0.0])[None]  # forearm through the nozzle
    tool, room = _link_room(q, np.ones(1, bool), c)
    assert tool[0] < 0 and room[0] == pytest.approx(tool[0])
    # the same pose under a nozzle 300 mm above the forearm: the shoulder's fixed height over
    # the table (29.2 mm, 24.2 beyond the clearance) bounds the room; the tool's is the arm's
    mid = link_capsules(q[0], c)[0][4].mean(axis=0)
    far = _cell_with_nozzle_at(mid + [0, 0, 300.0], lift=0.0)
    tool, room = _link_room(q, np.ones(1, bool), far, near=np.inf)
    assert room[0] == pytest.approx(89.159 - c.link_radius[1] - c.clearance)
    _, _, ro = hot_end_capsules(far)
    assert room[0] < tool[0] <= 300.0 - c.link_radius[4] - ro[0] - c.clearance + 1e-9
    # the penalty: the singularity penalty's form, zero from the soft room on, capped
    assert _link_penalty(np.array([_LINK_SOFT_MM, 2 * _LINK_SOFT_MM, np.inf])).tolist() == [0, 0, 0]
    assert _link_penalty(np.array([_LINK_SOFT_MM / 6]))[0] == pytest.approx(25.0)
    r = np.linspace(1.0, _LINK_SOFT_MM, 50)
    assert np.all(np.diff(_link_penalty(r)) < 0)
    assert np.isfinite(_link_penalty(np.array([0.0, -10.0]))).all()


def test_sharp_turns_get_keyframes_at_both_ends():
    from curvelab.machine.search import _initial_keys

    c = default_cell()
    c = dataclasses.replace(c, planning=dataclasses.replace(c.planning, max_keyframes=10))
    n = 1000
    tilt = np.zeros(n)
    tilt[338:] = np.radians(60.0)  # one 60 deg step: 337 -> 338
    tilt[651:] += np.radians(10.0)  # a 10 deg step (650 -> 651): under the threshold
    d = np.stack([np.sin(tilt), np.zeros(n), np.cos(tilt)], axis=1)
    keys = _initial_keys(d, c)
    assert {0, 337, 338, n - 1} <= set(keys.tolist())
    assert 650 not in keys and 651 not in keys
    assert len(keys) == 10 + 2 + 1  # every 100th, the last, the turn's two ends


def test_the_nozzles_lowest_points_over_the_plate_against_dense_sampling():
    from curvelab.machine.clearance import BODY, _plate_vs_nozzle, body_of

    c = default_cell()
    nz = hot_end(c)
    h0, h1, R = body_of(nz)
    assert (h0, h1, R) == (45.0, 165.0, 35.0)  # on the V6's heat sink, the cell's 35 x 120 mm
    # upright, 10 mm over the plate's top: the tip is lowest, the body's bottom face h0 + 10
    hot, body = _plate_vs_nozzle(np.array([[0.0, 0.0, 10.0]]), np.array([[0.0, 0, 1]]), nz, 0.0)
    assert hot[0] == pytest.approx(10.0) and body[0] == pytest.approx(h0 + 10.0)
    # tilted 60..110 deg over a tall part's rim: the lowest point of each solid's surface
    rng = np.random.default_rng(5)
    th = np.radians(rng.uniform(60, 110, 40))
    az = rng.uniform(0, 2 * np.pi, 40)
    n = np.stack([np.sin(th) * np.cos(az), np.sin(th) * np.sin(az), np.cos(th)], axis=1)
    p = np.column_stack([rng.uniform(-40, 40, (40, 2)), rng.uniform(20, 70, 40)])
    hot, body = _plate_vs_nozzle(p, n, nz, -0.5)
    f = np.linspace(0, 2 * np.pi, 3601)
    for k in range(40):
        u = np.cross(n[k], [1.0, 0, 0] if abs(n[k, 0]) < 0.9 else [0, 1.0, 0])
        u /= np.linalg.norm(u)
        v = np.cross(n[k], u)
        lows = {}
        for name, a0, a1, r0, r1 in nz.parts():  # the rims of every part's end faces
            z = [
                p[k, 2] + a * n[k, 2] + r * (np.cos(f) * u[2] + np.sin(f) * v[2])
                for a, r in ((a0, r0), (a1, r1))
            ]
            lows[name] = float(np.min(z)) + 0.5
        want_body = lows.pop(BODY)
        assert body[k] <= want_body + 1e-9 and body[k] == pytest.approx(want_body, abs=1e-3)
        assert hot[k] == pytest.approx(min(lows.values()), abs=1e-3)


def test_a_body_under_the_plates_top_is_a_hit_at_contact_tolerance():
    from curvelab.machine.clearance import PLATFORM_TOL_MM

    # a straight line along x at height z, the nozzle tilted 70 deg about y: the body's lowest
    # rim point is z + 45 cos 70 - 35 sin 70 = z - 17.5 over the plate's top
    cell = default_cell()
    k = 50
    drop = 45 * np.cos(np.radians(70)) - 35 * np.sin(np.radians(70))
    n = np.tile([np.sin(np.radians(70)), 0.0, np.cos(np.radians(70))], (k, 1))
    q = np.zeros((k, 6))
    up = np.eye(4)
    up[2, 3] = 1000.0  # the plate far over the table

    def pose(idx):
        return np.tile(up, (len(idx), 1, 1))

    for z, hit in ((-drop + 2 * PLATFORM_TOL_MM, False), (-drop - 2 * PLATFORM_TOL_MM, True)):
        p = np.column_stack([np.linspace(-5, 5, k), np.zeros(k), np.full(k, z)])
        rep = check_clearance(
            q,
            p,
            n,
            pose,
            cell,
            part_points=np.zeros((0, 3)),
            part_layer=np.zeros(0, int),
            printed_upto=np.zeros(k, int),
        )
        assert (rep.hits["plate"] == k) is hit and (rep.hits["plate"] == 0) is not hit
        if hit:
            assert rep.first_hit["plate"] == {"sample": 0, "obstacle": "extruder body"}
        assert rep.platform["samples"] == 0  # the hot end itself stays over the plate


def test_one_nozzle_the_toolpath_check_and_the_cell_share_its_body():
    from curvelab.collision import Nozzle
    from curvelab.machine.clearance import BODY, body_of

    # the toolpath's default nozzle is the default cell's, the extruder body included
    assert hot_end(default_cell()) == Nozzle()
    assert Nozzle().part_names[-1] == BODY and body_of(Nozzle()) == (45.0, 165.0, 35.0)
    # the cell file's body is the stage: 40 x 90 mm gives that cylinder, on the "cone" hot end
    # from the hex's top (5 mm up), and the capsules the links are checked against follow it
    c = dataclasses.replace(default_cell(), hot_end="cone", body_radius=40.0, body_height=90.0)
    assert body_of(hot_end(c)) == (5.0, 95.0, 40.0)
    names, ends, radii = hot_end_capsules(c)
    assert names[-1] == BODY and radii[-1] == 40.0
    assert np.allclose(ends[-1], [c.p_N + 5.0 * c.u_N, c.p_N + 95.0 * c.u_N])
    with pytest.raises(InputError, match="no 'extruder body' stage"):
        body_of(Nozzle(body=()))
