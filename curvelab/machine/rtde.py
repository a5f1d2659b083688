"""Live robot runs: :class:`RobotSession` over an :class:`Executor` (ur_rtde, or a recording).

Contract: a session plays a validated :class:`~curvelab.machine.planning.Plan` — move to the
start with moveJ, then stream the dense joint trajectory with servoJ at the cell's servo rate
(the executor paces each step with initPeriod/waitPeriod), switch the extruder on/off and set
its rate at the planned samples, report progress, pause and resume, and stop on any error or
lost connection (servoStop, extruder off). Every step logs the planned and the actual joints. A
dry run (the default) sends nothing that moves; an invalid plan, or one whose trajectory fails the
re-validation (:func:`~curvelab.machine.planning.check_trajectory`), is refused before the
executor is touched. Every connection is first checked with a handshake under a timeout
(:func:`handshake`), so a port that accepts but never answers cannot hang a run.

The control path sits behind :class:`Executor`; :class:`RtdeExecutor` drives a real controller
through ur_rtde (``rtde_control``, ``rtde_receive``, ``rtde_io``, imported lazily; RTDE on port
30004), and :class:`RecordingExecutor` records the calls for tests. ur_rtde's control client
uploads its own URScript and waits for it, so it cannot be faked honestly; its receive and IO
clients speak plain RTDE and are tested against a protocol peer (``tests/rtde_peer.py``).
"""

from __future__ import annotations

import importlib
import logging
import socket
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from curvelab.errors import CurvelabError, InputError
from curvelab.machine.planning import check_trajectory, extruder_levels

__all__ = [
    "RTDE_PORT",
    "Executor",
    "RtdeExecutor",
    "RecordingExecutor",
    "RecordingControl",
    "RobotSession",
    "RunLog",
    "probe",
    "handshake",
    "extruder_level",
    "run_on_robot",
    "refuse_live",
    "refuse_unsafe",
]

log = logging.getLogger(__name__)

RTDE_PORT = 30004  # ur_rtde's receive and IO clients connect here; the port is not configurable
SCRIPT_PORT = 30002  # the control client sends its URScript here


@runtime_checkable
class Executor(Protocol):
    """What a robot session needs from a controller. Joint angles in rad, (6,)."""

    def move_to(self, q, *, speed: float, accel: float) -> None:
        """Blocking joint move (moveJ) to ``q``; speed rad/s, accel rad/s^2."""

    def servo(self, q, *, dt: float, lookahead: float, gain: float) -> None:
        """One servoJ step towards ``q`` lasting ``dt`` s (the executor paces it)."""

    def set_extruder(self, on: bool, level: float) -> None:
        """Extruder on/off and its rate as the analog output level (fraction of span, 0..1)."""

    def stop(self) -> None:
        """Stop now: extruder off, servoStop. Idempotent; the executor stays usable."""

    def actual_q(self) -> np.ndarray:
        """The measured joint angles (6,), rad."""


def extruder_level(rate, cell) -> float:
    """Analog output level (0..1) for a filament rate in mm/s, quantised to the cell's step."""
    return float(extruder_levels(rate, cell))


# --------------------------------------------------------------------------- ur_rtde executor


def probe(host: str, port: int = RTDE_PORT, timeout: float = 3.0) -> None:
    """Raise :class:`InputError` (one line, naming host and port) unless a TCP connect succeeds."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        if isinstance(exc, TimeoutError | socket.timeout):
            reason = f"no answer within {timeout:g} s"
        raise InputError(f"cannot connect to the robot at {host}:{port}: {reason}") from None


def _unanswered(host, port, timeout, what) -> InputError:
    return InputError(
        f"cannot connect to the robot at {host}:{port}: no {what} within {timeout:g} s "
        "(the port accepts connections but does not answer; see --timeout)"
    )


def handshake(host: str, port: int = RTDE_PORT, timeout: float = 3.0) -> None:
    """Raise :class:`InputError` unless ``host:port`` answers within ``timeout`` s.

    On the RTDE port: send REQUEST_PROTOCOL_VERSION (version 2) and wait for the controller's
    reply (``>HB`` header, type ``V``). On any other port (the URScript port 30002): wait for
    the first bytes, which a UR controller sends on connect (its robot-state messages). ur_rtde
    has no timeout of its own on these waits and would block forever on a port that accepts
    the connection but never answers; this runs first, with one.
    """
    try:
        with socket.create_connection((host, port), timeout=timeout) as s:
            if port == RTDE_PORT:
                s.sendall(struct.pack(">HBH", 5, ord("V"), 2))
            head = s.recv(3)
    except TimeoutError:
        what = "RTDE answer" if port == RTDE_PORT else "data"
        raise _unanswered(host, port, timeout, what) from None
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise InputError(f"cannot connect to the robot at {host}:{port}: {reason}") from None
    if not head or (port == RTDE_PORT and (len(head) < 3 or head[2] != ord("V"))):
        raise InputError(
            f"cannot connect to the robot at {host}:{port}: the peer does not speak RTDE "
            f"(reply {head[:3]!r})"
        )


def _ur_rtde(module: str):
    try:
        return importlib.import_module(module)
    except ImportError:
        raise CurvelabError(
            f"{module}: ur_rtde is not installed (pip install ur-rtde, the 'robot' extra)"
        ) from None


class RecordingControl:
    """Stands in for ``rtde_control.RTDEControlInterface`` and records the calls it gets.

    The real control client uploads URScript to the controller and cannot run without one;
    this recording stand-in lets the rest of :class:`RtdeExecutor` (its real receive and IO
    clients) run against an RTDE peer. ``initPeriod``/``waitPeriod`` pace in real time.
    """

    def __init__(self, period: float = 0.008):
        self.period = period
        self.calls: list[tuple] = []
        self.connected = True

    def moveJ(self, q, speed=1.05, acceleration=1.4, asynchronous=False):
        self.calls.append(("moveJ", tuple(q), speed, acceleration))
        return True

    def servoJ(self, q, speed, acceleration, time_, lookahead_time, gain):
        self.calls.append(("servoJ", tuple(q), time_, lookahead_time, gain, time.monotonic()))
        return True

    def servoStop(self, a=10.0):
        self.calls.append(("servoStop",))
        return True

    def stopScript(self):
        self.calls.append(("stopScript",))

    def initPeriod(self):
        return time.perf_counter()

    def waitPeriod(self, t0):
        # like ur_rtde: sleep most of the rest of the period, spin the last millisecond
        deadline = t0 + self.period
        rest = deadline - time.perf_counter()
        if rest > 0.0015:
            time.sleep(rest - 0.001)
        while time.perf_counter() < deadline:
            pass

    def isConnected(self):
        return self.connected

    def disconnect(self):
        self.connected = False


class RtdeExecutor:
    """Drive a UR controller through ur_rtde.

    Parameters
    ----------
    host : str — the controller's address (RTDE on port 30004, URScript on 30002).
    servo_rate : float, Hz — RTDE frequency and servo period (125 CB3, 500 e-Series).
    digital_out, analog_out : int — the extruder's standard digital and analog outputs.
    control, receive, io : optional ready-made interfaces (for example :class:`RecordingControl`
        in tests); the missing ones are created by :meth:`connect`.
    connect_timeout : float, s — connect and handshake timeout before each ur_rtde client is
        built (:func:`handshake`; ur_rtde itself blocks for the operating system's connect
        timeout on an unreachable host, and forever on a port that never answers).
    """

    def __init__(
        self,
        host: str,
        *,
        servo_rate: float = 125.0,
        digital_out: int = 0,
        analog_out: int = 0,
        control=None,
        receive=None,
        io=None,
        connect_timeout: float = 3.0,
    ):
        self.host = host
        self.servo_rate = float(servo_rate)
        self.digital_out = int(digital_out)
        self.analog_out = int(analog_out)
        self.control, self.receive, self.io = control, receive, io
        self.connect_timeout = connect_timeout
        self._extruder = None
        self._period_start = None

    @classmethod
    def from_cell(cls, host: str, cell, **kw) -> RtdeExecutor:
        return cls(
            host,
            servo_rate=cell.servo_rate,
            digital_out=cell.extruder_digital_out,
            analog_out=cell.extruder_analog_out,
            **kw,
        )

    def _build(self, what, factory, port=RTDE_PORT):
        handshake(self.host, port, self.connect_timeout)
        try:
            return factory()
        except RuntimeError as exc:
            msg = " ".join(str(exc).split())
            raise InputError(
                f"cannot connect to the robot at {self.host}:{port} ({what}): {msg}"
            ) from None

    def connect(self, *, control: bool = True) -> RtdeExecutor:
        """Create the receive, IO and (unless ``control=False``: read-only) control clients."""
        if self.receive is None:
            rr = _ur_rtde("rtde_receive")
            variables = [
                "timestamp",
                "actual_q",
                "robot_mode",
                "safety_status_bits",
                "runtime_state",
            ]
            self.receive = self._build(
                "RTDE receive interface",
                lambda: rr.RTDEReceiveInterface(self.host, self.servo_rate, variables),
            )
        if control and self.io is None:
            rio = _ur_rtde("rtde_io")
            self.io = self._build("RTDE IO interface", lambda: rio.RTDEIOInterface(self.host))
        if control and self.control is None:
            rc = _ur_rtde("rtde_control")
            handshake(self.host, SCRIPT_PORT, self.connect_timeout)
            self.control = self._build(
                "RTDE control interface",
                lambda: rc.RTDEControlInterface(self.host, self.servo_rate),
            )
        return self

    def _check(self):
        if self.receive is not None and not self.receive.isConnected():
            raise ConnectionError(f"lost the RTDE receive connection to {self.host}:{RTDE_PORT}")
        if self.control is not None and not self.control.isConnected():
            raise ConnectionError(f"lost the RTDE control connection to {self.host}")
        if self.receive is not None:
            if self.receive.isProtectiveStopped():
                raise CurvelabError(f"robot at {self.host} is protective-stopped")
            if self.receive.isEmergencyStopped():
                raise CurvelabError(f"robot at {self.host} is emergency-stopped")

    def move_to(self, q, *, speed, accel):
        self._check()
        self._period_start = None
        if not self.control.moveJ([float(x) for x in q], float(speed), float(accel)):
            raise CurvelabError(f"moveJ refused by the controller at {self.host}")

    def servo(self, q, *, dt, lookahead, gain):
        # one control period runs from one servo call to the next, so the caller's work between
        # steps (logging, extruder commands) is inside the period and the stream does not drift
        if self._period_start is not None:
            self.control.waitPeriod(self._period_start)
        self._period_start = self.control.initPeriod()
        q = [float(x) for x in q]
        ok = self.control.servoJ(q, 0.0, 0.0, float(dt), float(lookahead), float(gain))
        if not ok:
            raise CurvelabError(f"servoJ refused by the controller at {self.host}")
        self._check()

    def set_extruder(self, on, level):
        """Send only the channels that change (the rate before switching on, the switch before
        zeroing the rate): ur_rtde's IO client writes each command as a small TCP packet, and
        two back to back can wait for a delayed ACK (~40 ms seen on Linux loopback)."""
        if self.io is None:
            raise CurvelabError("RtdeExecutor: not connected (no IO interface)")
        on, level = bool(on), float(level)
        old_on, old_level = self._extruder if self._extruder is not None else (None, None)
        steps = []
        if on and level != old_level:
            steps.append("analog")
        if on != old_on:
            steps.append("digital")
        if not on and level != old_level:
            steps.append("analog")
        for step in steps:
            if step == "digital" and not self.io.setStandardDigitalOut(self.digital_out, on):
                raise CurvelabError(
                    f"setStandardDigitalOut({self.digital_out}) failed at {self.host}"
                )
            if step == "analog" and not self.io.setAnalogOutputVoltage(self.analog_out, level):
                raise CurvelabError(
                    f"setAnalogOutputVoltage({self.analog_out}) failed at {self.host}"
                )
        self._extruder = (on, level)

    def stop(self):
        errors = []
        if self.io is not None:
            try:
                self.io.setStandardDigitalOut(self.digital_out, False)
                self.io.setAnalogOutputVoltage(self.analog_out, 0.0)
                self._extruder = (False, 0.0)
            except Exception as exc:  # noqa: BLE001 — stopping must try every channel
                errors.append(f"extruder off: {exc}")
        self._period_start = None
        if self.control is not None:
            try:
                self.control.servoStop()
            except Exception as exc:  # noqa: BLE001
                errors.append(f"servoStop: {exc}")
        if errors:
            log.error("stop at %s: %s", self.host, "; ".join(errors))

    def actual_q(self):
        if self.receive is None:
            raise CurvelabError("RtdeExecutor: not connected (no receive interface)")
        if not self.receive.isConnected():
            raise ConnectionError(f"lost the RTDE receive connection to {self.host}:{RTDE_PORT}")
        q = np.asarray(self.receive.getActualQ(), dtype=float)
        return q if q.shape == (6,) else np.full(6, np.nan)

    def close(self):
        for name in ("control", "io", "receive"):
            obj = getattr(self, name)
            if obj is None:
                continue
            try:
                if name == "control":
                    obj.stopScript()
                obj.disconnect()
            except Exception as exc:  # noqa: BLE001
                log.warning("closing %s: %s", name, exc)


# --------------------------------------------------------------------------- recording executor


class RecordingExecutor:
    """Records every executor call (for tests); never moves anything.

    ``calls`` holds ``(name, args...)`` tuples. ``actual_q`` returns the last commanded joints
    plus ``offset``. ``fail_at``: raise ``ConnectionError`` on that servo call (0-based), to test
    stopping on a lost connection.
    """

    def __init__(self, q0=None, *, offset=0.0, fail_at: int | None = None):
        self.calls: list[tuple] = []
        self._q = np.zeros(6) if q0 is None else np.asarray(q0, dtype=float).copy()
        self.offset = offset
        self.fail_at = fail_at
        self._servos = 0

    def move_to(self, q, *, speed, accel):
        self.calls.append(("move_to", tuple(map(float, q)), float(speed), float(accel)))
        self._q = np.asarray(q, dtype=float).copy()

    def servo(self, q, *, dt, lookahead, gain):
        if self.fail_at is not None and self._servos == self.fail_at:
            self.calls.append(("servo_failed", tuple(map(float, q))))
            raise ConnectionError("recording executor: simulated lost connection")
        self._servos += 1
        self.calls.append(("servo", tuple(map(float, q)), float(dt)))
        self._q = np.asarray(q, dtype=float).copy()

    def set_extruder(self, on, level):
        self.calls.append(("set_extruder", bool(on), float(level)))

    def stop(self):
        self.calls.append(("stop",))

    def actual_q(self):
        self.calls.append(("actual_q",))
        return self._q + self.offset

    def names(self) -> list[str]:
        return [c[0] for c in self.calls]

    def motion_calls(self) -> list[tuple]:
        return [c for c in self.calls if c[0] in ("move_to", "servo", "set_extruder")]


# --------------------------------------------------------------------------- session


@dataclass
class RunLog:
    """What a session did. Arrays grow with the run; ``index`` are plan sample indices."""

    live: bool
    index: list = field(default_factory=list)
    planned: list = field(default_factory=list)
    actual: list = field(default_factory=list)
    wall: list = field(default_factory=list)
    extruder: list = field(default_factory=list)  # (sample index, on, level)
    start_q: np.ndarray | None = None
    start_distance: float | None = None
    completed: bool = False
    aborted: bool = False
    pauses: int = 0
    error: str | None = None

    def arrays(self) -> dict:
        return {
            "index": np.asarray(self.index, dtype=np.int64),
            "planned": np.asarray(self.planned, dtype=float).reshape(-1, 6),
            "actual": np.asarray(self.actual, dtype=float).reshape(-1, 6),
            "wall": np.asarray(self.wall, dtype=float),
        }

    @property
    def max_deviation(self) -> float:
        a = self.arrays()
        if not len(a["index"]):
            return 0.0
        return float(np.nanmax(np.abs(a["actual"] - a["planned"]), initial=0.0))

    def summary(self) -> dict:
        return {
            "live": self.live,
            "samples_sent": len(self.index),
            "completed": self.completed,
            "aborted": self.aborted,
            "pauses": self.pauses,
            "error": self.error,
            "extruder_commands": len(self.extruder),
            "max_joint_deviation_rad": self.max_deviation,
            "start_distance_rad": self.start_distance,
        }


class RobotSession:
    """Play a plan on an executor.

    Parameters
    ----------
    plan : Plan
    executor : Executor or None — None allowed for a dry run.
    live : bool — False (default): dry run, nothing that moves is sent (only ``actual_q`` is read
        when an executor is given). True: the plan must be valid.
    on_step : callable(session, k, n), optional — called after every servo step (progress).
    log_every : int — log planned/actual joints every this many steps.
    revalidate : bool — a live run re-checks the trajectory it is about to send
        (:func:`~curvelab.machine.planning.check_trajectory`) before touching the executor,
        whatever the plan's stored ``valid`` flag says. Only a caller that has just run that
        check itself (:func:`run_on_robot`) passes False.
    """

    def __init__(
        self,
        plan,
        executor: Executor | None = None,
        *,
        live: bool = False,
        on_step=None,
        log_every: int = 1,
        revalidate: bool = True,
    ):
        self.plan = plan
        self.revalidate = bool(revalidate)
        self.executor = executor
        self.live = bool(live)
        self.on_step = on_step
        self.log_every = max(1, int(log_every))
        self._pause = threading.Event()
        self._resume = threading.Event()
        self._abort = threading.Event()
        self.log = RunLog(live=self.live)
        self.step = 0

    # thread-safe controls
    def pause(self):
        self._resume.clear()
        self._pause.set()

    def resume(self):
        self._pause.clear()
        self._resume.set()

    def abort(self):
        self._abort.set()
        self._resume.set()

    def _check_plan(self):
        plan = self.plan
        if not plan.valid:
            first = plan.problems[0] if plan.problems else "not validated"
            raise InputError(
                f"plan is invalid ({len(plan.problems)} problems, first: {first}); no motion sent"
            )
        if len(plan.q) < 2 or not np.all(np.isfinite(plan.q)):
            raise InputError("plan has no finite servo trajectory; no motion sent")
        if self.revalidate:
            refuse_unsafe(check_trajectory(plan))

    def run(self) -> RunLog:
        """Dry run or live run (see the class docstring). Raises on refusal or on a stop."""
        plan, ex, cell = self.plan, self.executor, self.plan.cell
        if not self.live and not plan.valid:
            self.log.error = f"plan is invalid ({len(plan.problems)} problems)"
            return self.log  # a dry run of an invalid plan touches nothing
        self._check_plan()
        if ex is not None:
            q_now = np.asarray(ex.actual_q(), dtype=float)
            self.log.start_q = q_now
            self.log.start_distance = float(np.nanmax(np.abs(q_now - plan.start_q)))
        if not self.live:
            return self.log
        if ex is None:
            raise InputError("live run needs an executor")
        events = {
            int(i): (bool(o), float(lv))
            for i, o, lv in zip(plan.event_index, plan.event_on, plan.event_level, strict=True)
        }
        n = len(plan.q) - 1
        dt = 1.0 / cell.servo_rate
        state = (False, 0.0)
        k = 0
        try:
            ex.set_extruder(False, 0.0)
            ex.move_to(plan.start_q, speed=cell.move_speed, accel=cell.move_accel)
            t0 = time.perf_counter()
            for k in range(n):
                self.step = k
                if self._pause.is_set():
                    self._hold(k, state)
                if self._abort.is_set():
                    self.log.aborted = True
                    break
                if k in events and events[k] != state:
                    state = events[k]
                    ex.set_extruder(*state)
                    self.log.extruder.append((k, *state))
                ex.servo(plan.q[k + 1], dt=dt, lookahead=cell.lookahead_time, gain=cell.gain)
                if (k + 1) % self.log_every == 0 or k + 1 == n:
                    self.log.index.append(k + 1)
                    self.log.planned.append(plan.q[k + 1].copy())
                    self.log.actual.append(np.asarray(ex.actual_q(), dtype=float))
                    self.log.wall.append(time.perf_counter() - t0)
                if self.on_step is not None:
                    self.on_step(self, k + 1, n)
            else:
                if n in events and events[n] != state:  # the switch-off after the last step
                    state = events[n]
                    ex.set_extruder(*state)
                    self.log.extruder.append((n, *state))
                self.log.completed = True
            ex.stop()
        except BaseException as exc:
            self.log.error = f"{type(exc).__name__}: {exc}"
            try:
                ex.stop()
            except Exception as stop_exc:  # noqa: BLE001 — report the first error, log this one
                log.error("stop after error failed: %s", stop_exc)
            if isinstance(exc, KeyboardInterrupt):
                raise
            raise CurvelabError(
                f"robot run stopped at step {k} of {n}: {' '.join(str(exc).split())}"
            ) from exc
        return self.log

    def _hold(self, k, state):
        """Paused: extruder off and servo stopped until resumed (or aborted)."""
        ex, cell = self.executor, self.plan.cell
        self.log.pauses += 1
        ex.stop()
        while not self._resume.wait(0.05):
            pass
        if self._abort.is_set():
            return
        ex.move_to(self.plan.q[k], speed=cell.move_speed, accel=cell.move_accel)
        if state != (False, 0.0):
            ex.set_extruder(*state)
            self.log.extruder.append((k, *state))


def refuse_live(plan, problems) -> None:
    """Raise :class:`InputError` (one line) unless ``plan`` may be run live: it must be valid
    and its trajectory must pass the re-validation (``problems``: the result of
    :func:`~curvelab.machine.planning.check_trajectory`)."""
    if not plan.valid:
        first = plan.problems[0] if plan.problems else "not validated"
        raise InputError(
            f"plan is invalid ({len(plan.problems)} problems, first: {first}); no motion sent"
        )
    refuse_unsafe(problems)


def refuse_unsafe(problems) -> None:
    """Raise :class:`InputError` (one line) when the re-validation found ``problems``."""
    if problems:
        raise InputError(
            f"plan refused: the trajectory to send fails re-validation ({len(problems)} "
            f"problems, first: {problems[0]}); no motion sent"
        )


def run_on_robot(
    plan,
    host: str,
    *,
    live: bool = False,
    connect_timeout: float = 3.0,
    log_every: int = 1,
    on_step=None,
    on_exit=None,
    problems=None,
) -> RunLog:
    """Connect to the controller at ``host`` and play ``plan`` (``live``) or only read its
    joints (a dry run: read-only, no IO or control client).

    A live run is refused before any connection when the plan is invalid or its trajectory
    fails :func:`~curvelab.machine.planning.check_trajectory` (``problems``: that check's
    result when the caller has just run it). ``on_exit(log)`` is called after a live run,
    also after a stop or an error (to keep the log). Raises :class:`InputError` for a refusal
    or a connection that fails or does not answer within ``connect_timeout`` s,
    :class:`CurvelabError` when the run stops.
    """
    if live:
        refuse_live(plan, check_trajectory(plan) if problems is None else problems)
    executor = RtdeExecutor.from_cell(host, plan.cell, connect_timeout=connect_timeout)
    session = RobotSession(
        plan, executor, live=live, on_step=on_step, log_every=log_every, revalidate=False
    )
    connected = False
    try:
        executor.connect(control=live)
        connected = True
        session.run()
    finally:
        executor.close()
        if live and connected and on_exit is not None:
            on_exit(session.log)
    return session.log
