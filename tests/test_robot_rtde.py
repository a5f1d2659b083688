"""The real ur_rtde receive and IO clients against an RTDE protocol peer (tests/rtde_peer.py).

The peer runs in its own process on a spare loopback address (ur_rtde always uses port 30004);
every ur_rtde client runs in a child process too, under a timeout, so that a client that hangs
(it holds the GIL while it connects) cannot hang the suite. The control client cannot be faked
(it uploads URScript and waits for the controller), so these runs use
:class:`~curvelab.machine.rtde.RecordingControl` for motion and the real clients for state and IO.
Tests against a real controller run only when CURVELAB_ROBOT_HOST is set.
"""

import dataclasses
import json
import os
import random
import select
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rtde_receive  # noqa: F401 — ur_rtde is a project dependency (the 'robot' extra): no skip
from test_robot_plan import two_squares

from curvelab.errors import InputError
from curvelab.folders.plan import plan_to_arrays, write_plan
from curvelab.machine.cell import default_cell
from curvelab.machine.planning import plan_robot
from curvelab.machine.rtde import RTDE_PORT, RtdeExecutor, handshake, probe

HERE = Path(__file__).resolve().parent
PEER = HERE / "rtde_peer.py"
CLIENT_TIMEOUT = 40.0
Q_PEER = [0.1, -1.4, 1.3, -1.5, -1.6, 0.2]


def _free_loopback() -> str:
    """A loopback address with nothing on port 30004 (random, so parallel runs do not clash)."""
    rng = random.Random()
    for _ in range(50):
        host = f"127.57.{rng.randrange(1, 255)}.{rng.randrange(1, 255)}"
        s = socket.socket()
        try:
            s.bind((host, 30004))
            return host
        except OSError:
            continue
        finally:
            s.close()
    raise RuntimeError("no free loopback address for the RTDE peer")


class Peer:
    def __init__(self, tmp_path, *extra):
        self.log = tmp_path / f"peer-{time.monotonic_ns()}.jsonl"
        for _ in range(5):
            self.host = _free_loopback()
            self.proc = subprocess.Popen(
                [
                    sys.executable,
                    str(PEER),
                    "--host",
                    self.host,
                    "--log",
                    str(self.log),
                    "--stdin-lifeline",
                    "--lifetime",
                    "90",
                    "--q",
                    ",".join(map(str, Q_PEER)),
                    *extra,
                ],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            ready, _, _ = select.select([self.proc.stdout], [], [], 10.0)
            line = self.proc.stdout.readline() if ready else ""
            if line.startswith("READY"):
                return
            self.close()
        raise RuntimeError("RTDE peer did not start")

    def records(self, kind=None):
        if not self.log.exists():
            return []
        recs = [json.loads(line) for line in self.log.read_text().splitlines() if line.strip()]
        return [
            r
            for r in recs
            if kind is None or r["kind"] in ((kind,) if isinstance(kind, str) else kind)
        ]

    def close(self):
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
                self.proc.wait(timeout=5)
            except (subprocess.TimeoutExpired, OSError):
                self.proc.kill()
                self.proc.wait()
        for f in (self.proc.stdout, self.proc.stderr):
            if f:
                f.close()


@pytest.fixture
def peer_factory(tmp_path):
    peers = []

    def make(*extra):
        p = Peer(tmp_path, *extra)
        peers.append(p)
        return p

    yield make
    for p in peers:
        p.close()


def run_client(code: str, tmp_path, *args) -> dict:
    """Run ``code`` in a child Python (under a timeout); it writes a JSON result to argv[1]."""
    out = tmp_path / f"client-{time.monotonic_ns()}.json"
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code), str(out), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=CLIENT_TIMEOUT,
        cwd=HERE.parent,
    )
    if not out.exists():
        raise AssertionError(
            f"client failed (rc {proc.returncode}):\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
        )
    return json.loads(out.read_text())


@pytest.mark.parametrize("version, rate", [("3.15.7.0", 125.0), ("5.11.1.0", 500.0)])
def test_receive_client_reads_the_peer(peer_factory, tmp_path, version, rate):
    peer = peer_factory("--version", version)
    res = run_client(
        """
        import json, sys, time
        import rtde_receive
        host = sys.argv[2]
        r = rtde_receive.RTDEReceiveInterface(host, 125.0, ["timestamp", "actual_q"])
        time.sleep(0.3)
        t1 = r.getTimestamp(); q = r.getActualQ(); time.sleep(0.1); t2 = r.getTimestamp()
        r.disconnect()
        from curvelab.machine.rtde import RtdeExecutor
        ex = RtdeExecutor(host, servo_rate=float(sys.argv[3])).connect(control=False)
        time.sleep(0.2)
        q2 = ex.actual_q().tolist()
        stopped = ex.receive.isProtectiveStopped() or ex.receive.isEmergencyStopped()
        ex.close()
        d = rtde_receive.RTDEReceiveInterface(host)  # default frequency: chosen by controller
        time.sleep(0.1)
        d.disconnect()
        out = dict(q=list(q), t1=t1, t2=t2, q2=q2, stopped=stopped)
        json.dump(out, open(sys.argv[1], "w"))
        """,
        tmp_path,
        peer.host,
        rate,
    )
    np.testing.assert_allclose(res["q"], Q_PEER, atol=0)
    np.testing.assert_allclose(res["q2"], Q_PEER, atol=0)
    assert res["t2"] > res["t1"] > 0  # the peer streams at the requested frequency
    assert res["stopped"] is False  # safety_status_bits decoded: normal mode
    proto = peer.records("protocol")
    # three ur_rtde clients, plus RtdeExecutor's own handshake (with a timeout) before its one
    assert len(proto) == 4 and all(p["version"] == 2 for p in proto)
    outs = peer.records("setup_outputs")
    assert outs[0]["names"] == ["timestamp", "actual_q"] and outs[0]["frequency"] == 125.0
    assert "safety_status_bits" in outs[1]["names"] and outs[1]["frequency"] == rate
    # ur_rtde's default frequency follows the controller generation: 125 Hz CB3, 500 Hz e-Series
    assert outs[2]["frequency"] == rate and len(outs[2]["names"]) > 40
    assert all("NOT_FOUND" not in o["types"] for o in outs)
    assert peer.records("version")  # the receive client asks for the controller version


CELL_CHANNELS = dict(extruder_digital_out=2, extruder_analog_out=1)


def _expected_io(plan):
    """The digital/analog commands RtdeExecutor sends for a plan's extruder timeline."""
    seq = []
    state = (None, None)

    def set_(on, level):
        nonlocal state
        old_on, old_level = state
        if on and level != old_level:
            seq.append(("analog_out", level))
        if on != old_on:
            seq.append(("digital_out", on))
        if not on and level != old_level:
            seq.append(("analog_out", level))
        state = (on, level)

    set_(False, 0.0)
    index = [None, None]
    for e in plan.events():
        before = len(seq)
        set_(e["on"], e["level"])
        index += [e["index"]] * (len(seq) - before)
    seq += [("digital_out", False), ("analog_out", 0.0)]  # stop()
    index += [None, None]
    return seq, index


def test_planned_extruder_timeline_arrives_at_the_peer(peer_factory, tmp_path):
    cell = dataclasses.replace(default_cell(), **CELL_CHANNELS)
    plan = plan_robot(two_squares(side=6, spacing=1.0), cell)
    assert plan.valid and len(plan.event_index) >= 4
    np.savez(tmp_path / "plan.npz", **plan_to_arrays(plan))
    peer = peer_factory()
    res = run_client(
        """
        import json, sys, time
        import numpy as np
        from curvelab.machine.rtde import RecordingControl, RobotSession, RtdeExecutor
        from curvelab.folders.plan import plan_from_arrays
        with np.load(sys.argv[3]) as d:
            plan = plan_from_arrays({k: d[k] for k in d.files})
        control = RecordingControl(1 / plan.cell.servo_rate)
        ex = RtdeExecutor.from_cell(sys.argv[2], plan.cell, control=control).connect()
        t0 = time.monotonic()
        log = RobotSession(plan, ex, live=True).run()
        wall = time.monotonic() - t0
        ex.close()
        names = [c[0] for c in control.calls]
        sent = [c[-1] for c in control.calls if c[0] == "servoJ"]
        json.dump(dict(summary=log.summary(), wall=wall, servo=names.count("servoJ"), sent=sent,
                       movej=names.count("moveJ"), servostop=names.count("servoStop")),
                  open(sys.argv[1], "w"))
        """,
        tmp_path,
        peer.host,
        tmp_path / "plan.npz",
    )
    assert res["summary"]["completed"] and res["servo"] == len(plan.q) - 1 and res["movej"] == 1
    assert res["wall"] >= 0.9 * plan.duration  # paced in real time by initPeriod/waitPeriod
    got = peer.records(("digital_out", "analog_out"))
    expected, planned_k = _expected_io(plan)
    assert [(r["kind"], r["value"]) for r in got] == expected  # exact values, exact order
    assert {r["pin"] for r in got if r["kind"] == "digital_out"} == {2}
    assert {r["pin"] for r in got if r["kind"] == "analog_out"} == {1}
    assert {r["signal"] for r in got if r["kind"] == "analog_out"} == {"voltage"}
    # timing: each command reaches the peer with the servo step it belongs to: the event at
    # sample k is sent just before the servoJ towards sample k + 1 (both paced one period apart)
    period = 1 / plan.cell.servo_rate
    sent = np.array(res["sent"])
    lag = [
        got[i]["t"] - sent[min(k, len(sent) - 1)] for i, k in enumerate(planned_k) if k is not None
    ]
    print(
        f"extruder commands: {len(got)}, arrival - servo send: "
        f"{min(lag) * 1e3:.2f} .. {max(lag) * 1e3:.2f} ms; "
        f"stream {res['wall']:.2f} s for {plan.duration:.2f} s planned"
    )
    # typical lag within one period; a loaded machine may stall a process now and then
    lag = np.array(lag)
    assert -period - 0.003 < np.median(lag) < 0.003, np.median(lag)
    assert np.mean(np.abs(lag) < period + 0.005) > 0.8
    assert np.abs(lag).max() < 0.5
    assert res["wall"] < 3 * plan.duration + 2  # paced, not stalled
    # every data package decoded completely with the recipe the client set up
    assert all(r["extra_bytes"] == 0 for r in peer.records("data"))


def test_lost_connection_stops_the_run_and_the_extruder(peer_factory, tmp_path):
    plan = plan_robot(two_squares(side=10, spacing=1.0), default_cell())
    np.savez(tmp_path / "plan.npz", **plan_to_arrays(plan))
    peer = peer_factory("--drop-outputs-after", "0.8")
    res = run_client(
        """
        import json, sys
        import numpy as np
        from curvelab.errors import CurvelabError
        from curvelab.machine.rtde import RecordingControl, RobotSession, RtdeExecutor
        from curvelab.folders.plan import plan_from_arrays
        with np.load(sys.argv[3]) as d:
            plan = plan_from_arrays({k: d[k] for k in d.files})
        control = RecordingControl(1 / plan.cell.servo_rate)
        ex = RtdeExecutor.from_cell(sys.argv[2], plan.cell, control=control).connect()
        session = RobotSession(plan, ex, live=True)
        try:
            session.run(); err = None
        except CurvelabError as exc:
            err = str(exc)
        names = [c[0] for c in control.calls]
        json.dump(dict(error=err, step=session.step, n=len(plan.q) - 1,
                       servostop=names.count("servoStop"),
                       last=names[-1]), open(sys.argv[1], "w"))
        ex.close()
        """,
        tmp_path,
        peer.host,
        tmp_path / "plan.npz",
    )
    assert res["error"] and "lost the RTDE receive connection" in res["error"], res
    assert res["step"] < res["n"] and res["servostop"] >= 1
    assert peer.records("drop")
    io = peer.records(("digital_out", "analog_out"))
    assert [(r["kind"], r["value"]) for r in io[-2:]] == [
        ("digital_out", False),
        ("analog_out", 0.0),
    ]


def _one_shot_server(host, port, reply: bytes | None):
    """A server that accepts one connection and sends ``reply`` (None: never answers)."""
    srv = socket.socket()
    srv.bind((host, port))
    srv.listen(1)

    def serve():
        conn, _ = srv.accept()
        if reply is not None:
            conn.sendall(reply)
        time.sleep(2.0)
        conn.close()
        srv.close()

    threading.Thread(target=serve, daemon=True).start()
    return srv


def test_handshake_needs_an_answer_within_the_timeout(peer_factory):
    peer = peer_factory()
    handshake(peer.host, RTDE_PORT, 2.0)  # the RTDE peer answers REQUEST_PROTOCOL_VERSION
    assert [r["version"] for r in peer.records("protocol")] == [2]
    host = _free_loopback()
    _one_shot_server(host, RTDE_PORT, None)
    t0 = time.monotonic()
    with pytest.raises(InputError, match=rf"{host}:30004: no RTDE answer within 0.5 s"):
        handshake(host, RTDE_PORT, 0.5)
    assert time.monotonic() - t0 < 2.0
    host = _free_loopback()
    _one_shot_server(host, RTDE_PORT, b"HTTP/1.1 400\r\n")
    with pytest.raises(InputError, match="does not speak RTDE"):
        handshake(host, RTDE_PORT, 1.0)
    # the URScript port: a controller sends its state messages on connect; silence times out
    host = _free_loopback()
    _one_shot_server(host, 30002, b"\x00\x00\x00\x37\x14")
    handshake(host, 30002, 1.0)
    host = _free_loopback()
    _one_shot_server(host, 30002, None)
    with pytest.raises(InputError, match=rf"{host}:30002: no data within 0.5 s"):
        handshake(host, 30002, 0.5)


def test_connection_refused_is_one_clear_line(tmp_path):
    host = _free_loopback()
    with pytest.raises(
        InputError, match=rf"^cannot connect to the robot at {host}:30004: Connection refused$"
    ):
        probe(host)
    with pytest.raises(InputError, match=rf"cannot connect to the robot at {host}:30004"):
        RtdeExecutor(host).connect(control=False)
    # and ur_rtde's own refusal (no probe first) is mapped to the same kind of message
    res = run_client(
        """
        import json, sys
        from curvelab.errors import InputError
        import curvelab.machine.rtde as r
        r.handshake = lambda *a, **k: None
        out = {}
        for what in ("receive", "io"):
            try:
                ex = r.RtdeExecutor(sys.argv[2])
                if what == "receive":
                    ex.connect(control=False)
                else:
                    ex.receive = object(); ex.connect(control=True)
            except InputError as exc:
                out[what] = str(exc)
            except Exception as exc:
                out[what] = "other: " + repr(exc)
        json.dump(out, open(sys.argv[1], "w"))
        """,
        tmp_path,
        host,
    )
    for what, text in (("receive", "RTDE receive interface"), ("io", "RTDE IO interface")):
        msg = res[what]
        assert (
            msg.startswith(f"cannot connect to the robot at {host}:30004 ({text}): ")
            and "\n" not in msg
        ), msg


def test_cli_dry_run_reads_the_robot_joints(peer_factory, tmp_path):
    plan = plan_robot(two_squares(side=6, spacing=1.0), default_cell())
    write_plan(plan, tmp_path / "plan")
    peer = peer_factory()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "curvelab",
            "robot",
            "run",
            str(tmp_path / "plan"),
            "--host",
            peer.host,
        ],
        capture_output=True,
        text=True,
        timeout=CLIENT_TIMEOUT,
        cwd=HERE.parent,
    )
    assert proc.returncode == 0, proc.stderr
    shown = ", ".join(f"{np.degrees(x):.2f}" for x in Q_PEER)
    assert f"joints [{shown}] deg" in proc.stdout
    assert "dry run: nothing sent" in proc.stdout
    assert not peer.records(
        ("digital_out", "analog_out", "setup_inputs")
    )  # read-only: no IO client


@pytest.mark.robot
@pytest.mark.skipif(
    not os.environ.get("CURVELAB_ROBOT_HOST"),
    reason="needs a real UR controller: set CURVELAB_ROBOT_HOST",
)
def test_real_controller_read_only(tmp_path):
    host = os.environ["CURVELAB_ROBOT_HOST"]
    res = run_client(
        """
        import json, sys, time
        from curvelab.machine.rtde import RtdeExecutor
        ex = RtdeExecutor(sys.argv[2]).connect(control=False)
        time.sleep(0.2)
        q = ex.actual_q().tolist()
        ex.close()
        json.dump(dict(q=q), open(sys.argv[1], "w"))
        """,
        tmp_path,
        host,
    )
    assert len(res["q"]) == 6 and np.all(np.isfinite(res["q"]))
