"""The tip path of written 5-axis programs: splitting, the near-vertical region, profiles,
limits, C unwinding, and the read-back verification (issue 15 items 1, 2, 5)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from curvelab.errors import InputError
from curvelab.machine.gcode import (
    TableTable,
    forward_kinematics,
    gcode_to_toolpath,
    inverse_kinematics,
    parse_gcode,
)
from curvelab.machine.profile import default_profile, load_profile, profile_from_dict
from curvelab.machine.program import (
    PATH_BEGIN,
    PATH_END,
    split_moves,
    tip_deviation,
    verify_program,
    write_program,
)
from curvelab.toolpath import Toolpath

TOL = 0.05  # mm, the default tip tolerance


def _tp(P, N, travel=None, E=None):
    n = len(P)
    travel = np.zeros(n, bool) if travel is None else np.asarray(travel, bool)
    travel[0] = True
    if E is None:
        le = np.r_[0.0, np.linalg.norm(np.diff(P, axis=0), axis=1)]
        E = np.cumsum(np.where(travel, 0.0, 0.03 * le))
    N = np.asarray(N, float)
    return Toolpath(
        points=np.asarray(P, float),
        directions=N / np.linalg.norm(N, axis=1, keepdims=True),
        thickness=np.full(n, 0.5),
        extrusion=np.asarray(E, float),
        layer=np.zeros(n, np.int64),
        island=np.zeros(n, np.int64),
        travel=travel,
    )


def _profile(**machine):
    """The default profile with open XYZ/C limits and the rotation centre at the origin."""
    p = default_profile()
    m = replace(
        p.machine,
        rotation_centre=(0.0, 0.0, 0.0),
        limits=((-1e4, 1e4),) * 3 + ((-120.0, 120.0), (-1e6, 1e6)),
        **machine,
    )
    return replace(p, machine=m, c_unwind="none")


def _independent_deviation(text, machine, samples=64):
    """Worst tip distance from the segment between written moves, by the matrix forward
    kinematics (not the writer's own code path), at ``samples`` points per move."""
    g = parse_gcode(text, machine)
    lines = text.splitlines()
    keep = (g["line"] > lines.index(PATH_BEGIN) + 1) & (g["line"] < lines.index(PATH_END) + 1)
    M = g["M"][keep]
    t = np.linspace(0.0, 1.0, samples + 1)
    worst = 0.0
    for a, b in zip(M[:-1], M[1:], strict=True):
        P, _ = forward_kinematics(a + t[:, None] * (b - a), machine)
        d = P[-1] - P[0]
        u = np.clip((P - P[0]) @ d / max(d @ d, 1e-300), 0, 1)
        worst = max(worst, float(np.linalg.norm(P - P[0] - u[:, None] * d, axis=1).max()))
    return worst


def _wobble_line(n=41, wobble_deg=1.0, y=30.0):
    """A straight line along x at distance ``y`` from the C axis; the nozzle tilts in the xz
    plane from -10 to +10 deg and wobbles by ``wobble_deg`` in y, so it passes within about
    ``wobble_deg`` of +z and C turns by about 180 deg in a few points."""
    s = np.linspace(-1.0, 1.0, n)
    P = np.c_[20 * s, np.full(n, y), np.full(n, 5.0)]
    a, w = np.radians(10 * s), np.radians(wobble_deg) * np.cos(3 * np.pi * s)
    N = np.c_[np.sin(a), np.sin(w), np.cos(a) * np.cos(w)]
    return _tp(P, N)


def test_a_line_through_the_singular_direction_stays_on_its_path_only_when_split():
    tp = _wobble_line()
    prof = _profile()
    M = inverse_kinematics(tp.points, tp.directions, prof.machine)
    assert np.ptp(M[:, 4]) > 90  # the wobble swings C: the case the issue reports
    raw, s0 = write_program(tp, prof, split=False)
    assert s0["worst_tip_deviation_mm"] > 10 * TOL  # one move per point: far off the path
    assert _independent_deviation(raw, prof.machine) > 10 * TOL
    text, s = write_program(tp, prof)
    assert s["worst_tip_deviation_mm"] <= TOL and s["worst_turn_deg"] <= 2.0
    assert s["moves_split"] > 0 and s["moves"] == s["points"] + 2 + s["moves_split"]
    assert _independent_deviation(text, prof.machine) <= TOL  # 64 samples, not the 16 used
    v = verify_program(text, tp, prof)
    assert v["ok"], v
    assert not verify_program(raw, tp, prof)["ok"]


def test_inside_the_singular_cone_c_is_held_and_the_vector_error_is_below_it():
    # the nozzle passes exactly through +z (no wobble): C stays, B passes through 0
    tp = _wobble_line(wobble_deg=0.0)
    M = inverse_kinematics(tp.points, tp.directions, _profile().machine)
    assert np.ptp(M[:, 4]) < 1e-9
    # a wobble inside the 0.5 deg cone: C held there, nozzle vector within the cone
    tp2 = _wobble_line(n=201, wobble_deg=0.3)
    m = _profile().machine
    M2 = inverse_kinematics(tp2.points, tp2.directions, m)
    tilt = np.degrees(np.arccos(tp2.directions[:, 2]))
    inside = tilt < m.singular_deg
    assert inside.sum() >= 3 and np.ptp(M2[inside, 4]) < 1e-9
    _, N = forward_kinematics(M2, m)
    err = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", N, tp2.directions), -1, 1)))
    assert err.max() < m.singular_deg and err[~inside].max() < 1e-5  # arccos near 1: 1e-6 deg
    # with the old, vanishing cone the same path swings C by about 180 deg
    M3 = inverse_kinematics(tp2.points, tp2.directions, replace(m, singular_deg=1e-6))
    assert np.ptp(M3[:, 4]) > 90


def test_a_constant_tilt_circle_gives_the_sagitta_unsplit_and_the_tolerance_split():
    r, step, tilt = 20.0, 10.0, 30.0  # mm, deg between points, deg outward
    phi = np.radians(np.arange(0.0, 360.0 + step / 2, step))
    P = np.c_[r * np.cos(phi), r * np.sin(phi), np.full_like(phi, 5.0)]
    t = math.radians(tilt)
    N = np.c_[math.sin(t) * np.cos(phi), math.sin(t) * np.sin(phi), np.full_like(phi, math.cos(t))]
    tp = _tp(P, N)
    prof = _profile()
    M = inverse_kinematics(P, N, prof.machine)
    assert np.allclose(M[:, :3], M[0, :3]) and np.allclose(M[:, 3], M[0, 3])  # only C turns
    # unsplit, the tip follows the circle: the sagitta r (1 - cos(step/2)) off each chord
    dev, turn = tip_deviation(M[:-1], M[1:], prof.machine)
    sagitta = r * (1 - math.cos(math.radians(step / 2)))
    assert np.allclose(dev, sagitta, rtol=1e-9)  # the midpoint is one of the samples
    # the nozzle sweeps the 30 deg cone: step * sin(tilt) of arc per move
    assert np.allclose(turn, step * math.sin(t), rtol=1e-3)
    assert sagitta > TOL
    text, s = write_program(tp, prof)
    assert s["worst_tip_deviation_mm"] <= TOL and s["worst_turn_deg"] <= 2.0
    # 5 deg of turn per segment needs at least 3 moves at 2 deg; splitting adds no more than 4
    per_segment = s["moves"] / (len(P) - 1)
    assert 3.0 <= per_segment <= 4.1
    assert verify_program(text, tp, prof)["ok"]


@pytest.mark.parametrize("mode", ["effective", "inverse_time", "plain"])
@pytest.mark.parametrize("relative", [False, True])
@pytest.mark.parametrize("units", ["mm", "inch"])
def test_round_trip_points_directions_and_e_within_the_tolerance(mode, relative, units):
    rng = np.random.default_rng(1)
    n = 300
    u = np.linspace(0, 4 * np.pi, n)
    P = np.c_[25 * np.cos(u), 15 * np.sin(u), np.linspace(0.5, 20, n)] + rng.normal(0, 0.05, (n, 3))
    tilt = np.radians(35 * (0.5 + 0.5 * np.sin(2 * u)))  # through the near-vertical region
    N = np.c_[np.sin(tilt) * np.cos(3 * u), np.sin(tilt) * np.sin(3 * u), np.cos(tilt)]
    travel = np.zeros(n, bool)
    travel[[0, 90, 91, 200]] = True
    tp = _tp(P, N, travel)
    prof = replace(_profile(feed_mode=mode, relative_e=relative), units=units)
    text, s = write_program(tp, prof, up=(0, 0, 1), floor=0.0)
    assert ("G20" in text) == (units == "inch") and ("M83" in text) == relative
    v = verify_program(text, tp, prof)
    assert v["ok"], v
    assert v["unmatched_points"] == 0 and v["max_point_error_mm"] < 1e-3
    assert v["max_direction_error_deg"] <= prof.machine.singular_deg + 1e-6
    assert v["max_extrusion_error_mm"] < 1e-4 and v["travel_mismatches"] == 0
    assert v["worst_tip_deviation_mm"] == pytest.approx(s["worst_tip_deviation_mm"], abs=1e-4)
    # the project's parser gives the toolpath points back as a subsequence of the moves
    back = gcode_to_toolpath(text, prof.machine)
    assert len(back["points"]) == s["moves"] + 1  # + the retract in the end code
    assert np.abs(back["points"][-3] - P[-1]).max() < 1e-3  # then departure and retract


def test_verify_catches_a_corrupted_program():
    tp = _wobble_line()
    prof = _profile()
    text, _ = write_program(tp, prof)
    lines = text.splitlines()
    i = lines.index(PATH_BEGIN) + 40
    words = lines[i].split()
    x = float(words[1][1:])
    lines[i] = " ".join([words[0], f"X{x + 0.5:.4f}", *words[2:]])  # one move 0.5 mm off
    v = verify_program("\n".join(lines) + "\n", tp, prof)
    assert not v["ok"]
    assert v["worst_tip_deviation_mm"] > TOL or v["split_moves_off_segment"] > 0
    # an E word off by 1 mm
    lines = text.splitlines()
    j = max(q for q in range(lines.index(PATH_END)) if lines[q].startswith("G1 "))
    words = lines[j].split()
    k = next(q for q, w in enumerate(words) if w.startswith("E"))
    words[k] = f"E{float(words[k][1:]) + 1.0:.6f}"
    lines[j] = " ".join(words)
    v2 = verify_program("\n".join(lines) + "\n", tp, prof)
    assert not v2["ok"] and v2["max_extrusion_error_mm"] > 0.5


def test_start_and_end_code_come_from_the_profile():
    tp = _wobble_line()
    prof = replace(_profile(), nozzle_temp=225.0, bed_temp=70.0)
    text, s = write_program(tp, prof, header="hello")
    lines = text.splitlines()
    begin, end = lines.index(PATH_BEGIN), lines.index(PATH_END)
    head, tail = "\n".join(lines[:begin]), "\n".join(lines[end:])
    for word in ("G21", "G90", "M82", "G28", "M104 S225", "M109 S225", "M190 S70", "G1 E5"):
        assert word in head
    for word in ("E-2", "M104 S0", "M30"):
        assert word in tail
    assert lines[-1].startswith("M30") and s["lines"] == len(lines)
    assert "; hello" in head


@pytest.mark.parametrize("approach", [0.0, 10.0])
def test_the_path_is_entered_and_left_along_the_nozzle_axis(approach):
    tp = _wobble_line()
    prof = replace(_profile(), approach_mm=approach)
    text, s = write_program(tp, prof)
    back = gcode_to_toolpath(text, prof.machine)
    P, N = back["points"], back["directions"]
    k = 1 if approach else 0
    assert np.abs(P[k] - tp.points[0]).max() < 1e-3
    assert np.abs(P[0] - (tp.points[0] + approach * N[0])).max() < 1e-3
    last = -2 - k  # before the departure and the retract in the end code
    assert np.abs(P[last] - tp.points[-1]).max() < 1e-3
    assert np.abs(P[-2] - (tp.points[-1] + approach * N[-2])).max() < 1e-3
    assert back["travel"][0] and (back["travel"][-2] or not approach)
    assert s["moves"] == s["points"] + 2 * k + s["moves_split"]
    v = verify_program(text, tp, prof)
    assert v["ok"] and v["approach_moves"] == 2 * k
    # a stray move before the first point (not on its axis) is caught
    lines = text.splitlines()
    i = lines.index(PATH_BEGIN) + 3
    lines.insert(i, "G0 X0 Y0 Z50 B0 C0")
    assert not verify_program("\n".join(lines), tp, prof)["ok"]


def test_collisions_are_refused_unless_allowed():
    tp = _wobble_line()
    with pytest.raises(InputError, match=r"3 collision points.*allow_collisions"):
        write_program(tp, _profile(), collisions=3)
    text, s = write_program(tp, _profile(), collisions=3, allow_collisions=True)
    assert s["collisions"] == 3 and PATH_END in text


def test_a_program_leaving_a_limit_is_refused_naming_axis_limit_and_line():
    tp = _wobble_line()
    prof = _profile()
    text, _ = write_program(tp, prof)
    g = parse_gcode(text, prof.machine)
    lines = text.splitlines()
    keep = (g["line"] > lines.index(PATH_BEGIN) + 1) & (g["line"] < lines.index(PATH_END) + 1)
    M, line = g["M"][keep], g["line"][keep]
    out = np.flatnonzero(M[:, 2] > 7.0)
    assert len(out)  # the case is real
    lim = list(prof.machine.limits)
    lim[2] = (-1e4, 7.0)
    tight = replace(prof, machine=replace(prof.machine, limits=tuple(lim)))
    with pytest.raises(
        InputError,
        match=rf"^machine limits: {len(out)} moves outside Z \[-10000, 7\] \(first: line "
        rf"{line[out[0]]}, toolpath point \d+, Z=",
    ):
        write_program(tp, tight)
    # tilt: the nozzle reaches 10 deg, neither solution fits +-5 deg
    lim = list(prof.machine.limits)
    lim[3] = (-5.0, 5.0)
    with pytest.raises(InputError, match=r"outside B \[-5, 5\] \(first: line \d+, toolpath point"):
        write_program(tp, replace(prof, machine=replace(prof.machine, limits=tuple(lim))))


def _helix(turns=8, per_turn=36, lift=2.0):
    """Loops at a 30 deg outward tilt (C turns once per loop), a lifted travel between loops."""
    rows, travel = [], []
    for k in range(turns):
        phi = np.radians(np.linspace(0, 360, per_turn, endpoint=False))
        for j, f in enumerate(phi):
            rows.append([20 * math.cos(f), 20 * math.sin(f), 1.0 + k, f])
            travel.append(j == 0)
        rows.append([20 * math.cos(phi[0]), 20 * math.sin(phi[0]), 1.0 + k + lift, phi[0]])
        travel.append(True)
    A = np.array(rows)
    t = math.radians(30)
    N = np.c_[
        math.sin(t) * np.cos(A[:, 3]), math.sin(t) * np.sin(A[:, 3]), np.full(len(A), math.cos(t))
    ]
    return _tp(A[:, :3], N, np.array(travel))


@pytest.mark.parametrize("mode", ["rotate", "reset"])
def test_c_is_unwound_during_travels(mode):
    tp = _helix()
    prof = replace(_profile(), c_unwind="none")
    _, s_none = write_program(tp, prof)
    assert s_none["c_turns"] > 6.5  # about one turn per loop
    prof_u = replace(prof, c_unwind=mode, c_unwind_turns=2.0)
    text, s = write_program(tp, prof_u)
    assert s["c_unwinds"] >= 2 and s["c_turns"] <= 3.01  # 2 turns + at most one loop
    assert ("G92 C" in text) == (mode == "reset")
    assert s["worst_tip_deviation_mm"] <= TOL  # the unwinding turn is split as well
    v = verify_program(text, tp, prof_u)
    assert v["ok"], v
    # C limited to +-4 turns: without unwinding the program is refused, with it written
    lim = list(prof.machine.limits)
    lim[4] = (-1440.0, 1440.0)
    with pytest.raises(InputError, match=r"outside C \[-1440, 1440\]"):
        write_program(tp, replace(prof, machine=replace(prof.machine, limits=tuple(lim))))
    write_program(tp, replace(prof_u, machine=replace(prof.machine, limits=tuple(lim))))


def test_a_run_winding_several_turns_starts_centred_in_the_c_limits():
    # one printing run of 4.5 loops (C winds 1620 deg while printing, no travel to unwind at)
    # under C limits of +-4 turns: from C = 0 it would leave them, started 2 turns back it fits
    per_turn, loops = 36, 4.5
    f = np.radians(np.linspace(0, 360 * loops, int(per_turn * loops), endpoint=False))
    P = np.c_[20 * np.cos(f), 20 * np.sin(f), 1.0 + f / (2 * math.pi)]
    t = math.radians(30)
    N = np.c_[math.sin(t) * np.cos(f), math.sin(t) * np.sin(f), np.full(len(f), math.cos(t))]
    travel = np.zeros(len(f), bool)
    travel[0] = True
    tp = _tp(P, N, travel)
    prof = replace(_profile(), c_unwind="rotate", c_unwind_turns=2.0)
    lim = list(prof.machine.limits)
    lim[4] = (-1440.0, 1440.0)
    prof = replace(prof, machine=replace(prof.machine, limits=tuple(lim)))
    text, s = write_program(tp, prof)
    assert s["c_unwinds"] == 0 and verify_program(text, tp, prof)["ok"]
    moves = [line.split(";")[0] for line in text.splitlines() if line.startswith(("G0 ", "G1 "))]
    C = [float(w[1:]) for m in moves for w in m.split() if w.startswith("C")]
    assert -1440 <= min(C) and max(C) <= 1440 and max(C) - min(C) > 1500


# ----------------------------------------------------------------------------------------------
# Profiles


def test_the_default_profile_is_documented_and_consistent():
    p = default_profile()
    assert p.machine.axes == ("X", "Y", "Z", "B", "C")
    assert p.machine.singular_deg == 0.5 and p.units == "mm" and p.c_unwind == "rotate"
    assert all(np.isfinite(lim).all() for lim in p.machine.limits)  # every axis is limited
    assert any("G28" in line for line in p.start_lines())
    assert p.end_lines()[-1].startswith("M30")
    assert load_profile(None) == p


def test_a_profile_file_overrides_defaults(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text(
        '[machine]\naxes = "XYZUV"\nunits = "inch"\n[temperatures]\nnozzle = 240\n'
        "[limits]\nz = [-10, 300]\n"
    )
    p = load_profile(f)
    assert p.machine.axes == ("X", "Y", "Z", "U", "V") and p.units == "inch"
    assert p.nozzle_temp == 240.0 and p.machine.limits[2] == (-10.0, 300.0)
    assert p.bed_temp == default_profile().bed_temp


@pytest.mark.parametrize(
    "toml, needle",
    [
        ("[machine]\ncolour = 1\n", r"unknown key 'colour' in \[machine\]"),
        ("[spindle]\nrpm = 1\n", r"unknown section \[spindle\]"),
        ("[temperatures]\nnozzle = 900\n", r"temperatures.nozzle: must be in \[0, 500\]"),
        ('[temperatures]\nnozzle = "hot"\n', r"nozzle: expected a number"),
        ("[limits]\nz = [5, 1]\n", "limits"),
        ("[limits]\nz = [0, 1, 2]\n", r"z: expected a list of 2 numbers"),
        ('[rotary]\nunwind = "twist"\n', "rotary.unwind"),
        ('[machine]\nunits = "cm"\n', "machine.units"),
        ('[gcode]\nend = "M104 S0"\n', "M2 or M30"),
        ('[gcode]\nstart = "M104 S{hot}"\n', r"unknown placeholder \{hot\}"),
        ("[feeds]\nprint = 0\n", "feeds.print"),
        ("[machine\n", "not TOML"),
        ("[machine]\nrelative_e = 1\n", "relative_e: expected true or false"),
        ("[machine]\ndecimals = 2.5\n", "decimals: expected an integer"),
        ('[machine]\naxes = "XYZB"\n', "axes: expected 5"),
        ("[rotary]\nunwind_turns = 0\n", "rotary.unwind_turns"),
    ],
)
def test_bad_profiles_name_the_key(tmp_path, toml, needle):
    f = tmp_path / "bad.toml"
    f.write_text(toml)
    with pytest.raises(InputError, match=needle) as e:
        load_profile(f)
    assert str(e.value).startswith(str(f)) and "\n" not in str(e.value)


def test_profile_files_are_size_checked(tmp_path):
    f = tmp_path / "big.toml"
    f.write_text("# " + "x" * (1 << 20) + "\n")
    with pytest.raises(InputError, match="bytes"):
        load_profile(f)
    with pytest.raises(InputError, match="no such profile"):
        load_profile(tmp_path / "missing.toml")
    with pytest.raises(InputError, match=r"\[machine\] must be a table"):
        profile_from_dict({"machine": 3})


def test_tolerance_settings_are_checked():
    tp = _wobble_line()
    with pytest.raises(InputError, match="tol"):
        write_program(tp, _profile(), tol=0.0)
    with pytest.raises(InputError, match="tol"):
        write_program(tp, _profile(), tol=1e-5)  # below the written digits
    empty = _tp(np.zeros((1, 3)), [[0, 0, 1.0]])
    empty = replace(empty, points=np.zeros((0, 3)), directions=np.zeros((0, 3)))
    with pytest.raises(InputError, match="toolpath: no points"):
        write_program(empty, _profile())
    with pytest.raises(InputError, match="samples"):
        tip_deviation(np.zeros((1, 5)), np.zeros((1, 5)), TableTable(), samples=1)


def test_split_moves_checks_its_input_and_gives_up_loudly():
    tp = _wobble_line()
    m = _profile().machine
    M = inverse_kinematics(tp.points, tp.directions, m)
    with pytest.raises(InputError, match="M: 40 poses for 41 points"):
        split_moves(tp.points, M[:-1], m)
    with pytest.raises(InputError, match=r"after 1 rounds of splitting \(first: point \d+\)"):
        split_moves(tp.points, M, m, max_rounds=1)
    with pytest.raises(InputError, match="end: 2 moves for 1 starts"):
        tip_deviation(np.zeros((1, 5)), np.zeros((2, 5)), m)
    out = split_moves(tp.points, M, m)
    assert out["deviation"].max() <= TOL and out["pieces"].sum() == len(out["M"])


@pytest.mark.parametrize("mode", ["effective", "inverse_time"])
def test_print_time_counts_the_tip_path_and_the_rotation(mode):
    # 10 mm at 1200 mm/min (0.5 s), then a 90 deg turn of C on the spot at 3600 deg/min (1.5 s)
    t = math.radians(30)
    N = np.array(
        [
            [math.sin(t), 0, math.cos(t)],
            [math.sin(t), 0, math.cos(t)],
            [0, math.sin(t), math.cos(t)],
        ]
    )
    P = np.array([[0.0, 0, 0], [10.0, 0, 0], [10.0, 0, 0]])
    tp = _tp(P, N, E=np.array([0.0, 0.3, 0.3]))
    prof = replace(_profile(feed_mode=mode), approach_mm=0.0)
    assert (prof.print_feed, prof.machine.rotary_feed) == (1200.0, 3600.0)
    text, s = write_program(tp, prof)
    assert s["moves_split"] > 0  # the turn on the spot is split: the point is 10 mm off axis
    assert s["print_time_s"] == pytest.approx(2.0, rel=1e-4)
    assert s["print_time_tip_only_s"] == pytest.approx(0.5, rel=1e-6)
    assert verify_program(text, tp, prof)["ok"]
