"""A small RTDE protocol peer (a stand-in controller) for tests.

Speaks Universal Robots' RTDE protocol version 2 over TCP, enough for ur_rtde's receive and IO
clients: every message is ``>HB`` (size including the 3-byte header, type) plus a payload;
types ``V`` REQUEST_PROTOCOL_VERSION, ``v`` GET_URCONTROL_VERSION, ``O`` SETUP_OUTPUTS, ``I``
SETUP_INPUTS, ``S`` START, ``P`` PAUSE, ``U`` DATA_PACKAGE, ``M`` TEXT_MESSAGE. Output recipes are
answered with the real variable types and streamed at the requested frequency once started;
input data packages are decoded by their recipe and written as JSON lines to ``--log`` (one
record per package, with the decoded standard digital/analog outputs). ur_rtde's clients always
use port 30004, so run this on a spare loopback address (``127.0.0.57``).

Run: ``python tests/rtde_peer.py --host 127.0.0.57 --log peer.jsonl`` — prints ``READY host port``
on stdout once listening; stops on SIGTERM, after ``--lifetime`` seconds, or when stdin closes
(``--stdin-lifeline``).
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import socket
import struct
import sys
import threading
import time

PROTOCOL_VERSION = 2
QUICKACK = hasattr(socket, "TCP_QUICKACK")
V, v_, O_, I_, S, P, U, M = (ord(c) for c in "VvOISPUM")

# RTDE variable types (UR's RTDE guide); registers by pattern below
TYPES = {
    "timestamp": "DOUBLE",
    "target_q": "VECTOR6D",
    "target_qd": "VECTOR6D",
    "target_qdd": "VECTOR6D",
    "target_current": "VECTOR6D",
    "target_moment": "VECTOR6D",
    "actual_q": "VECTOR6D",
    "actual_qd": "VECTOR6D",
    "actual_current": "VECTOR6D",
    "actual_current_window": "VECTOR6D",
    "actual_current_as_torque": "VECTOR6D",
    "joint_control_output": "VECTOR6D",
    "actual_TCP_pose": "VECTOR6D",
    "actual_TCP_speed": "VECTOR6D",
    "actual_TCP_force": "VECTOR6D",
    "target_TCP_pose": "VECTOR6D",
    "target_TCP_speed": "VECTOR6D",
    "actual_digital_input_bits": "UINT64",
    "joint_temperatures": "VECTOR6D",
    "actual_execution_time": "DOUBLE",
    "robot_mode": "INT32",
    "joint_mode": "VECTOR6INT32",
    "safety_mode": "INT32",
    "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D",
    "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE",
    "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE",
    "actual_joint_voltage": "VECTOR6D",
    "actual_digital_output_bits": "UINT64",
    "runtime_state": "UINT32",
    "elbow_position": "VECTOR3D",
    "elbow_velocity": "VECTOR3D",
    "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32",
    "analog_io_types": "UINT32",
    "standard_analog_input0": "DOUBLE",
    "standard_analog_input1": "DOUBLE",
    "standard_analog_output0": "DOUBLE",
    "standard_analog_output1": "DOUBLE",
    "io_current": "DOUBLE",
    "euromap67_input_bits": "UINT32",
    "euromap67_output_bits": "UINT32",
    "euromap67_24V_voltage": "DOUBLE",
    "euromap67_24V_current": "DOUBLE",
    "tool_mode": "UINT32",
    "tool_analog_input_types": "UINT32",
    "tool_analog_input0": "DOUBLE",
    "tool_analog_input1": "DOUBLE",
    "tool_output_voltage": "INT32",
    "tool_output_current": "DOUBLE",
    "tool_temperature": "DOUBLE",
    "tcp_force_scalar": "DOUBLE",
    "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "tool_output_mode": "UINT8",
    "tool_digital_output0_mode": "UINT8",
    "tool_digital_output1_mode": "UINT8",
    "payload": "DOUBLE",
    "payload_cog": "VECTOR3D",
    "payload_inertia": "VECTOR6D",
    "script_control_line": "UINT32",
    "ft_raw_wrench": "VECTOR6D",
    "joint_position_deviation_ratio": "DOUBLE",
    "collision_detection_ratio": "DOUBLE",
    "time_scale_source": "UINT32",
    # inputs
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "external_force_torque": "VECTOR6D",
}
_REGISTER = re.compile(r"^(input|output)_(bit|int|double)_register_(\d+)$")
FORMATS = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}


def var_type(name: str) -> str:
    m = _REGISTER.match(name)
    if m:
        return {"bit": "BOOL", "int": "INT32", "double": "DOUBLE"}[m.group(2)]
    return TYPES.get(name, "NOT_FOUND")


def pack(typ, value) -> bytes:
    fmt = FORMATS[typ]
    if fmt[0].isdigit():
        return struct.pack(">" + fmt, *value)
    return struct.pack(">" + fmt, value)


def unpack(types, payload):
    out, off = [], 0
    for typ in types:
        fmt = ">" + FORMATS[typ]
        size = struct.calcsize(fmt)
        vals = struct.unpack_from(fmt, payload, off)
        off += size
        out.append(list(vals) if len(vals) > 1 else vals[0])
    return out, off


def message(typ: int, payload: bytes = b"") -> bytes:
    return struct.pack(">HB", 3 + len(payload), typ) + payload


class Peer:
    def __init__(self, host, port, log_path, q, version, drop_outputs_after=None):
        self.host, self.port = host, port
        self.q = q
        self.version = version
        self.drop_outputs_after = drop_outputs_after
        self.log = open(log_path, "a", buffering=1) if log_path else None
        self.lock = threading.Lock()
        self.srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind((host, port))
        self.srv.listen(8)
        self.n_conn = 0
        self.stopping = threading.Event()

    def record(self, **rec):
        rec["t"] = time.monotonic()
        if self.log:
            with self.lock:
                self.log.write(json.dumps(rec) + "\n")

    def serve(self):
        self.srv.settimeout(0.2)
        while not self.stopping.is_set():
            try:
                conn, _ = self.srv.accept()
            except TimeoutError:
                continue
            except OSError:
                break
            self.n_conn += 1
            threading.Thread(target=self.handle, args=(conn, self.n_conn), daemon=True).start()

    def handle(self, conn, cid):
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        send_lock = threading.Lock()
        inputs, outputs = {}, {}
        started = threading.Event()
        self.record(kind="connect", conn=cid)

        def send(b):
            with send_lock:
                conn.sendall(b)

        def stream():
            t0 = time.monotonic()
            k = 0
            while started.is_set() and not self.stopping.is_set():
                for rid, (names, types, freq) in list(outputs.items()):
                    vals = [self.value(n, t, k / freq) for n, t in zip(names, types, strict=True)]
                    try:
                        send(
                            message(
                                U,
                                bytes([rid])
                                + b"".join(pack(t, x) for t, x in zip(types, vals, strict=True)),
                            )
                        )
                    except OSError:
                        return
                k += 1
                if (
                    self.drop_outputs_after is not None
                    and time.monotonic() - t0 > self.drop_outputs_after
                ):
                    self.record(kind="drop", conn=cid)
                    started.clear()
                    conn.shutdown(socket.SHUT_RDWR)
                    conn.close()
                    return
                freq = max((f for _, _, f in outputs.values()), default=125.0)
                time.sleep(max(0.0, t0 + k / freq - time.monotonic()))

        try:
            while True:
                head = self._recv(conn, 3)
                size, typ = struct.unpack(">HB", head)
                body = self._recv(conn, size - 3)
                if typ == V:
                    (ver,) = struct.unpack(">H", body)
                    self.record(kind="protocol", conn=cid, version=ver)
                    send(message(V, bytes([1 if ver in (1, PROTOCOL_VERSION) else 0])))
                elif typ == v_:
                    self.record(kind="version", conn=cid, version=self.version)
                    send(message(v_, struct.pack(">IIII", *self.version)))
                elif typ == O_:
                    (freq,) = struct.unpack_from(">d", body)
                    names = [n for n in body[8:].decode().split(",") if n]
                    types = [var_type(n) for n in names]
                    rid = len(outputs) + 1
                    if "NOT_FOUND" not in types:
                        outputs[rid] = (names, types, freq)
                    self.record(
                        kind="setup_outputs",
                        conn=cid,
                        recipe=rid,
                        frequency=freq,
                        names=names,
                        types=types,
                    )
                    send(message(O_, bytes([rid]) + ",".join(types).encode()))
                elif typ == I_:
                    names = [n for n in body.decode().split(",") if n]
                    types = [var_type(n) for n in names]
                    rid = len(inputs) + 1
                    inputs[rid] = (names, types)
                    self.record(kind="setup_inputs", conn=cid, recipe=rid, names=names, types=types)
                    send(message(I_, bytes([rid]) + ",".join(types).encode()))
                elif typ == S:
                    self.record(kind="start", conn=cid)
                    send(message(S, b"\x01"))
                    if outputs and not started.is_set():
                        started.set()
                        threading.Thread(target=stream, daemon=True).start()
                elif typ == P:
                    started.clear()
                    self.record(kind="pause", conn=cid)
                    send(message(P, b"\x01"))
                elif typ == U:
                    rid = body[0]
                    names, types = inputs.get(rid, ([], []))
                    values, used = unpack(types, body[1:]) if names else ([], 0)
                    rec = dict(zip(names, values, strict=True))
                    self.record(
                        kind="data",
                        conn=cid,
                        recipe=rid,
                        values=rec,
                        extra_bytes=len(body) - 1 - used,
                    )
                    self.decode_io(cid, rec)
                elif typ == M:
                    n = body[0]
                    self.record(
                        kind="text", conn=cid, message=body[1 : 1 + n].decode(errors="replace")
                    )
                else:
                    self.record(kind="unknown", conn=cid, type=typ)
        except (EOFError, OSError):
            pass
        finally:
            started.clear()
            self.record(kind="disconnect", conn=cid)
            try:
                conn.close()
            except OSError:
                pass

    def decode_io(self, cid, rec):
        """Standard digital / analog output commands in a data package, one record per pin."""
        mask = rec.get("standard_digital_output_mask")
        if mask:
            for pin in range(8):
                if mask >> pin & 1:
                    bit = bool(rec["standard_digital_output"] >> pin & 1)
                    self.record(kind="digital_out", conn=cid, pin=pin, value=bit)
        mask = rec.get("standard_analog_output_mask")
        if mask:
            kinds = rec.get("standard_analog_output_type", 0)
            for pin in range(2):
                if mask >> pin & 1:
                    self.record(
                        kind="analog_out",
                        conn=cid,
                        pin=pin,
                        signal="voltage" if kinds >> pin & 1 else "current",
                        value=rec[f"standard_analog_output_{pin}"],
                    )

    def value(self, name, typ, t):
        if name == "timestamp":
            return t
        if name in ("actual_q", "target_q"):
            return self.q
        if name == "robot_mode":
            return 7  # RUNNING
        if name == "safety_mode":
            return 1  # NORMAL
        if name == "safety_status_bits":
            return 1  # normal mode bit
        if name == "runtime_state":
            return 1
        if name == "speed_scaling":
            return 1.0
        fmt = FORMATS[typ]
        zero = False if typ == "BOOL" else (0.0 if "d" in fmt else 0)
        return [zero] * int(fmt[0]) if fmt[0].isdigit() else zero

    @staticmethod
    def _recv(conn, n):
        buf = b""
        while len(buf) < n:
            chunk = conn.recv(n - len(buf))
            if QUICKACK:
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_QUICKACK, 1)
            if not chunk:
                raise EOFError
            buf += chunk
        return buf


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--host", default="127.0.0.57")
    ap.add_argument("--port", type=int, default=30004)
    ap.add_argument("--log", default=None)
    ap.add_argument(
        "--q", default="0,-1.5708,1.5708,-1.5708,-1.5708,0", help="actual_q to report, rad"
    )
    ap.add_argument(
        "--version", default="3.15.7.0", help="controller version major.minor.bugfix.build"
    )
    ap.add_argument(
        "--drop-outputs-after",
        type=float,
        default=None,
        help="close a streaming connection after S s",
    )
    ap.add_argument("--lifetime", type=float, default=120.0)
    ap.add_argument("--stdin-lifeline", action="store_true", help="exit when stdin closes")
    a = ap.parse_args(argv)
    q = [float(x) for x in a.q.split(",")]
    version = [int(x) for x in a.version.split(".")]
    peer = Peer(a.host, a.port, a.log, q, version, a.drop_outputs_after)
    signal.signal(signal.SIGTERM, lambda *_: peer.stopping.set())
    timer = threading.Timer(a.lifetime, peer.stopping.set)
    timer.daemon = True
    timer.start()
    if a.stdin_lifeline:

        def watch():
            sys.stdin.read()
            peer.stopping.set()

        threading.Thread(target=watch, daemon=True).start()
    print(f"READY {a.host} {a.port}", flush=True)
    peer.serve()
    peer.srv.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
