"""RobotSession over the recording executor: refusal of invalid plans, dry runs, the call
sequence of a live run, the extruder timeline, stop on error, pause/resume and abort."""

import dataclasses
import threading

import numpy as np
import pytest
from test_robot_plan import dome_spiral, two_squares

from curvelab.errors import CurvelabError, InputError
from curvelab.machine.cell import default_cell
from curvelab.machine.planning import plan_robot
from curvelab.machine.rtde import (
    Executor,
    RecordingExecutor,
    RobotSession,
    RtdeExecutor,
    extruder_level,
)


@pytest.fixture(scope="module")
def plan():
    p = plan_robot(two_squares(side=10, spacing=1.0), default_cell())
    assert p.valid, p.problems
    return p


@pytest.fixture(scope="module")
def invalid_plan():
    cell = dataclasses.replace(default_cell(), nozzle_tip=(-1500.0, 0.0, 400.0))
    p = plan_robot(two_squares(side=4, spacing=1), cell)
    assert not p.valid
    return p


def test_executors_satisfy_the_protocol():
    assert isinstance(RecordingExecutor(), Executor)
    assert isinstance(RtdeExecutor("127.0.0.1"), Executor)


def test_invalid_plan_sends_no_motion_at_all(invalid_plan):
    ex = RecordingExecutor()
    with pytest.raises(InputError, match="plan is invalid .*no motion sent"):
        RobotSession(invalid_plan, ex, live=True).run()
    assert ex.calls == []
    log = RobotSession(invalid_plan, ex).run()  # a dry run of it touches nothing either
    assert ex.calls == [] and log.error and not log.completed


def test_dry_run_only_reads(plan):
    ex = RecordingExecutor(q0=plan.start_q + 0.1)
    log = RobotSession(plan, ex).run()
    assert ex.names() == ["actual_q"]
    assert log.start_distance == pytest.approx(0.1)
    assert not log.completed and log.index == []
    assert RobotSession(plan, None).run().start_q is None  # no executor at all


def test_live_run_streams_the_plan(plan):
    ex = RecordingExecutor()
    steps = []
    log = RobotSession(plan, ex, live=True, on_step=lambda s, k, n: steps.append(k)).run()
    assert log.completed and log.error is None
    motion = ex.motion_calls()
    # extruder off, then moveJ to the start, then one servo per sample
    assert motion[0] == ("set_extruder", False, 0.0)
    assert motion[1][0] == "move_to"
    np.testing.assert_allclose(motion[1][1], plan.start_q)
    assert motion[1][2] == pytest.approx(plan.cell.move_speed)
    servos = [c for c in motion if c[0] == "servo"]
    assert len(servos) == len(plan.q) - 1
    np.testing.assert_array_equal(np.array([c[1] for c in servos]), plan.q[1:])
    assert all(c[2] == pytest.approx(1 / plan.cell.servo_rate) for c in servos)
    assert ex.calls[-1] == ("stop",)
    assert steps == list(range(1, len(plan.q)))
    # actual vs planned logged every step
    a = log.arrays()
    assert len(a["index"]) == len(plan.q) - 1
    assert log.max_deviation == 0.0


def test_extruder_commands_follow_the_timeline(plan):
    ex = RecordingExecutor()
    RobotSession(plan, ex, live=True).run()
    # each extruder command sits right before the servo of its planned sample
    seq, k = [], 0
    for c in ex.motion_calls():
        if c[0] == "servo":
            k += 1
        elif c[0] == "set_extruder":
            seq.append((k, c[1], c[2]))
    expected = [
        (int(i), bool(o), float(lv))
        for i, o, lv in zip(plan.event_index, plan.event_on, plan.event_level, strict=True)
    ]
    assert seq[0] == (0, False, 0.0)
    assert seq[1:] == expected
    # the levels are the planned rates on the cell's analog scale
    for e in plan.events():
        assert e["level"] == pytest.approx(extruder_level(e["rate"], plan.cell))


def test_lost_connection_stops_and_switches_the_extruder_off(plan):
    fail = int(plan.event_index[1]) + 5  # while extruding
    ex = RecordingExecutor(fail_at=fail)
    session = RobotSession(plan, ex, live=True)
    with pytest.raises(
        CurvelabError,
        match=f"robot run stopped at step {fail} of {len(plan.q) - 1}: .*lost connection",
    ):
        session.run()
    names = ex.names()
    assert names[-2:] == ["servo_failed", "stop"]
    assert names.count("servo") == fail
    assert session.log.error.startswith("ConnectionError")
    assert not session.log.completed


def test_error_in_a_callback_stops_too(plan):
    ex = RecordingExecutor()

    def boom(session, k, n):
        if k == 10:
            raise RuntimeError("operator panic")

    with pytest.raises(CurvelabError, match="operator panic"):
        RobotSession(plan, ex, live=True, on_step=boom).run()
    assert ex.names()[-1] == "stop" and ex.names().count("servo") == 10


def test_pause_and_resume(plan):
    ex = RecordingExecutor()
    resumed = []

    def on_step(session, k, n):
        if k == 40:
            session.pause()
            t = threading.Timer(0.1, lambda: (resumed.append(True), session.resume()))
            t.start()

    log = RobotSession(plan, ex, live=True, on_step=on_step).run()
    assert log.completed and log.pauses == 1 and resumed
    names = ex.names()
    # after the 40th servo: stop (servo stopped, extruder off), then moveJ back to sample 40
    i = [j for j, n in enumerate(names) if n == "servo"][39]
    after = [n for n in names[i + 1 :] if n != "actual_q"]
    assert after[:2] == ["stop", "move_to"]
    np.testing.assert_allclose(ex.calls[names.index("move_to", i)][1], plan.q[40])
    assert names.count("servo") == len(plan.q) - 1
    # the extruder was on at step 40, so it is switched back on at the same level on resume
    on_now = plan.extruder_on[40]
    if on_now:
        k = names.index("move_to", i)
        assert ex.calls[k + 1][0] == "set_extruder" and ex.calls[k + 1][1] is True


def test_abort_while_paused(plan):
    ex = RecordingExecutor()

    def on_step(session, k, n):
        if k == 5:
            session.pause()
            threading.Timer(0.05, session.abort).start()

    log = RobotSession(plan, ex, live=True, on_step=on_step).run()
    assert log.aborted and not log.completed
    assert ex.names().count("servo") == 5 and ex.names()[-1] == "stop"


def test_live_needs_an_executor(plan):
    with pytest.raises(InputError, match="executor"):
        RobotSession(plan, None, live=True).run()


def test_a_long_dome_plan_streams_with_tilting_normals():
    p = plan_robot(dome_spiral(turns=1), default_cell())
    ex = RecordingExecutor()
    log = RobotSession(p, ex, live=True, log_every=10).run()
    assert log.completed and len(log.index) == int(np.ceil((len(p.q) - 1) / 10))
