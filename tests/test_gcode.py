"""5-axis table–table G-code: kinematics, both solutions, unwrapped C, limits, feeds, round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from curvelab.errors import InputError
from curvelab.machine.gcode import (
    FEED_MODES,
    TableTable,
    forward_kinematics,
    gcode_to_toolpath,
    inverse_kinematics,
    parse_gcode,
    part_to_table,
    rotation,
    toolpath_gcode,
)
from curvelab.toolpath import Toolpath


def _toolpath(n=400, seed=0, max_tilt=80.0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 6 * np.pi, n)
    P = np.c_[30 * np.cos(t), 20 * np.sin(t), np.linspace(0.5, 40, n)]
    P = P + rng.normal(0, 0.1, (n, 3))
    tilt = np.radians(max_tilt) * (0.52 + 0.48 * np.sin(3 * t))  # clear of the held-C cone
    az = 2 * t
    N = np.c_[np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)]
    travel = np.zeros(n, bool)
    travel[[0, 100, 250]] = True
    E = np.cumsum(np.where(travel, 0.0, rng.uniform(0.01, 0.05, n)))
    E -= E[0]
    return Toolpath(
        points=P,
        directions=N,
        thickness=np.full(n, 0.5),
        extrusion=E,
        layer=np.repeat(np.arange(4), n // 4),
        island=np.zeros(n, np.int64),
        travel=travel,
    )


def test_the_table_turns_each_nozzle_vector_onto_the_tool_axis():
    tp = _toolpath()
    m = TableTable(rotation_centre=(5.0, -3.0, 20.0))
    M = inverse_kinematics(tp.points, tp.directions, m)
    R = rotation(M[:, 3], M[:, 4])
    assert np.allclose(np.einsum("nij,nj->ni", R, tp.directions), [0, 0, 1], atol=1e-9)
    # DESIGN.md: B = -acos(n_z), C = -atan2(n_y, n_x), or the second solution (-B, C + 180)
    B1 = -np.degrees(np.arccos(tp.directions[:, 2]))
    C1 = -np.degrees(np.arctan2(tp.directions[:, 1], tp.directions[:, 0]))
    first = np.isclose(M[:, 3], B1)
    second = np.isclose(M[:, 3], -B1)
    assert np.all(first | second)
    dc = np.where(first, M[:, 4] - C1, M[:, 4] - C1 - 180.0)
    assert np.allclose((dc + 180) % 360 - 180, 0, atol=1e-9)
    P, N = forward_kinematics(M, m)
    assert np.abs(P - tp.points).max() < 1e-10 and np.abs(N - tp.directions).max() < 1e-9


def test_near_the_singular_direction_the_continuous_solution_is_taken():
    # nozzle vectors sweep through +z in the xz plane: B passes through 0 with C fixed
    t = np.radians(np.linspace(-30, 30, 121))
    N = np.c_[np.sin(t), np.zeros_like(t), np.cos(t)]
    P = np.zeros_like(N)
    M = inverse_kinematics(P, N, TableTable())
    assert np.abs(np.diff(M[:, 3])).max() < 0.6  # 0.5 deg steps, no flip
    assert np.ptp(M[:, 4]) < 1e-9
    assert np.allclose(np.abs(M[:, 3]), np.abs(np.degrees(t)))
    # exactly on +z: B = 0, C keeps its value
    N2 = np.array(
        [[math.sin(0.3), 0, math.cos(0.3)], [0, 0, 1.0], [0, math.sin(0.3), math.cos(0.3)]]
    )
    M2 = inverse_kinematics(np.zeros((3, 3)), N2, TableTable())
    assert M2[1, 3] == 0 and M2[1, 4] == M2[0, 4]


def test_c_is_unwrapped():
    phi = np.radians(np.linspace(0, 720, 500))
    s = math.sin(math.radians(30))
    N = np.c_[s * np.cos(phi), s * np.sin(phi), np.full_like(phi, math.cos(math.radians(30)))]
    M = inverse_kinematics(np.zeros_like(N), N, TableTable())
    dC = np.diff(M[:, 4])
    assert np.abs(dC).max() < 2.0  # no 360 deg jumps
    assert abs(M[-1, 4] - M[0, 4]) == pytest.approx(720, abs=1e-6)
    assert np.allclose(np.abs(M[:, 3]), 30.0)


def test_limits_name_the_first_point_out_of_range():
    tp = _toolpath(max_tilt=80.0)
    m = TableTable(limits=((-1e9, 1e9),) * 3 + ((-45.0, 45.0), (-1e9, 1e9)))
    tilt = np.degrees(np.arccos(tp.directions[:, 2]))
    first = int(np.flatnonzero(tilt > 45.0 + 1e-9)[0])
    with pytest.raises(InputError, match=rf"B \[-45, 45\] \(first: point {first},"):
        inverse_kinematics(tp.points, tp.directions, m)
    mz = TableTable(limits=((-1e9, 1e9), (-1e9, 1e9), (-1e9, 30.0), (-120, 120), (-1e9, 1e9)))
    with pytest.raises(InputError, match="outside Z"):
        toolpath_gcode(tp, mz)


@pytest.mark.parametrize("mode", FEED_MODES)
@pytest.mark.parametrize("relative", [False, True])
def test_gcode_round_trip_reproduces_points_and_directions(mode, relative):
    tp = _toolpath()
    up = np.array([0.0, 1.0, 0.0])  # a part standing on +y, as the shared models do
    swap = [0, 2, 1]
    tp_y = Toolpath(
        points=tp.points[:, swap] * [1, 1, -1],
        directions=tp.directions[:, swap] * [1, 1, -1],
        thickness=tp.thickness,
        extrusion=tp.extrusion,
        layer=tp.layer,
        island=tp.island,
        travel=tp.travel,
    )
    m = TableTable(
        axes=("X", "Y", "Z", "U", "V"),
        rotation_centre=(2.0, -1.0, 15.0),
        feed_mode=mode,
        relative_e=relative,
    )
    text = toolpath_gcode(tp_y, m, up=up, floor=-40.0)
    assert " U" in text and " V" in text and " B" not in text
    back = gcode_to_toolpath(text, m, up=up, floor=-40.0)
    assert np.abs(back["points"] - tp_y.points).max() < 1e-6
    assert np.abs(back["directions"] - tp_y.directions).max() < 1e-6
    assert np.abs(back["extrusion"] - tp_y.extrusion).max() < 1e-5
    assert np.array_equal(back["travel"], tp_y.travel)
    assert ("G93" in text) == (mode == "inverse_time")
    assert ("M83" in text) == relative


def test_part_to_table_sets_up_on_plus_z():
    R, t = part_to_table((0, 1, 0), floor=-2.0)
    assert np.allclose(R @ [0, 1, 0], [0, 0, 1]) and np.allclose(R @ R.T, np.eye(3))
    assert np.allclose(R @ [0, -2.0, 0] + t, [0, 0, 0])
    R2, _ = part_to_table((0, 0, -1))
    assert np.allclose(R2 @ [0, 0, -1], [0, 0, 1])


def test_feed_compensation():
    # a 10 mm straight move with a 30 deg tilt change, then a pure rotation
    P = np.array([[0, 0, 0], [10, 0, 0], [10, 0, 0]], float)
    N = np.array(
        [
            [0, 0, 1.0],
            [math.sin(math.radians(30)), 0, math.cos(math.radians(30))],
            [math.sin(math.radians(60)), 0, math.cos(math.radians(60))],
        ]
    )
    tp = Toolpath(
        points=P,
        directions=N,
        thickness=np.full(3, 0.5),
        extrusion=np.array([0, 1.0, 1.0]),
        layer=np.zeros(3, np.int64),
        island=np.zeros(3, np.int64),
        travel=np.array([True, False, False]),
    )
    feed = 600.0  # mm/min
    inv = parse_gcode(
        toolpath_gcode(tp, TableTable(feed_mode="inverse_time"), print_feed=feed), TableTable()
    )
    assert inv["F"][1] == pytest.approx(feed / 10.0)  # 1 / minutes, minutes = 10 mm / feed
    rot = 30.0 / TableTable().rotary_feed  # the pure rotation: its angle at the rotary feed
    assert inv["F"][2] == pytest.approx(1.0 / rot)
    m = TableTable(feed_mode="effective")
    g = parse_gcode(toolpath_gcode(tp, m, print_feed=feed), m)
    d = np.linalg.norm(np.diff(g["M"], axis=0), axis=1)  # combined axis distance (mm and deg)
    assert d[0] / g["F"][1] == pytest.approx(10.0 / feed, rel=1e-6)  # the controller: 10 mm / feed
    plain = parse_gcode(toolpath_gcode(tp, TableTable(feed_mode="plain"), print_feed=feed))
    assert np.allclose(plain["F"][1:], feed)


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"axes": ("X", "Y", "Z", "B")}, "axes"),
        ({"axes": ("X", "Y", "Z", "E", "C")}, "extruder"),
        ({"axes": ("X", "Y", "Z", "F", "C")}, "axes"),
        ({"feed_mode": "fast"}, "feed_mode"),
        ({"limits": ((0, -1),) * 5}, "limits"),
        ({"rotation_centre": (0, 0)}, "rotation_centre"),
    ],
)
def test_bad_machine_settings_name_the_argument(kw, needle):
    with pytest.raises(InputError, match=needle):
        TableTable(**kw)


def test_vectorised_branch_choice_matches_the_point_by_point_one():
    from curvelab.machine.gcode import _branches_within

    tp = _toolpath(n=3000, seed=3)
    N = tp.directions
    tilt = np.degrees(np.arccos(np.clip(N[:, 2], -1, 1)))
    c1 = -np.degrees(np.arctan2(N[:, 1], N[:, 0]))
    M = inverse_kinematics(tp.points, N, TableTable())
    B, C = _branches_within(tilt, c1, tilt < 1e-6, 0.0, -120.0, 120.0)
    assert np.abs(M[:, 3] - B).max() < 1e-6 and np.abs(M[:, 4] - C).max() < 1e-6


def test_tilt_limits_pick_the_other_solution():
    tp = _toolpath(n=500, seed=4)
    m = TableTable(limits=((-1e9, 1e9),) * 3 + ((0.0, 120.0), (-1e9, 1e9)))
    M = inverse_kinematics(tp.points, tp.directions, m)
    assert M[:, 3].min() >= 0
    R = rotation(M[:, 3], M[:, 4])
    assert np.allclose(np.einsum("nij,nj->ni", R, tp.directions), [0, 0, 1], atol=1e-9)
    assert np.abs(np.diff(M[:, 4])).max() < 180
