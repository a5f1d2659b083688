"""The plan folder (curvelab.folders.plan) and the safety of ``robot run``: format and checksum,
re-validation of an edited plan before any executor call, handshake timeout, damaged inputs,
bounded work."""

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from test_robot_cli import write_csv
from test_robot_plan import dome_spiral, two_squares

from curvelab.cli import main
from curvelab.errors import InputError
from curvelab.folders.plan import (
    FORMAT,
    PLAN_ARRAYS,
    plan_checksum,
    plan_to_arrays,
    read_plan,
    write_plan,
)
from curvelab.machine.cell import cell_to_toml, default_cell, load_cell
from curvelab.machine.planning import check_trajectory, plan_robot
from curvelab.machine.report import URSCRIPT_LIMIT_BYTES, format_report, program_info
from curvelab.machine.rtde import RecordingExecutor, RobotSession
from curvelab.machine.urscript import urscript
from curvelab.outputs import MARKER

HERE = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def plan():
    p = plan_robot(dome_spiral(turns=2), default_cell())
    assert p.valid, p.problems
    return p


@pytest.fixture
def folder(plan, tmp_path):
    write_plan(plan, tmp_path / "plan")
    return tmp_path / "plan"


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_round_trip_is_exact(plan, folder):
    back = read_plan(folder)
    for k in PLAN_ARRAYS:
        a, b = getattr(back, k), np.asarray(getattr(plan, k))
        assert a.dtype == b.dtype and a.shape == b.shape, k
        np.testing.assert_array_equal(a, b, err_msg=k)
    assert back.cell == plan.cell and back.valid and back.report == plan.report
    assert back.problems == plan.problems
    assert read_plan(folder / "plan.npz").q.shape == plan.q.shape  # the npz inside the folder


def test_summary_kind_format_checksum_and_units(plan, folder):
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["kind"] == "plan" and summary["format"] == FORMAT == 1
    assert summary["checksum"]["sha256"] == plan_checksum(plan_to_arrays(plan))
    assert len(summary["checksum"]["sha256"]) == 64
    report = json.loads((folder / "report.json").read_text())
    assert report["kind"] == "plan" and report["format"] == 1
    assert json.loads((folder / MARKER).read_text())["kind"] == "plan"
    head = (folder / "trajectory.csv").read_text().splitlines()[0]
    assert head == "t_s,q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad,extruder_on,extruder_rate_mm_s"
    head = (folder / "waypoints.csv").read_text().splitlines()[0]
    assert head.startswith("i,t_s,q1_rad,") and ",psi_deg,branch," in head
    with np.load(folder / "plan.npz", allow_pickle=False) as d:
        assert set(d.files) == set(PLAN_ARRAYS) | {"cell_toml", "valid", "problems", "report"}
    # compressed: the arrays take less room than raw
    raw = sum(np.asarray(v).nbytes for v in plan_to_arrays(plan).values())
    assert (folder / "plan.npz").stat().st_size < 0.8 * raw


@pytest.mark.parametrize(
    "summary, message",
    [
        ({"kind": "toolpath", "format": 1}, "kind 'toolpath': not a plan folder"),
        ({"kind": "plan", "format": 2}, "plan folder format 2: this curvelab reads format 1"),
        ({"kind": "plan", "format": True}, "plan folder format True"),
        ({"kind": "plan", "format": 1}, "no checksum.sha256"),
        ([1], "kind None: not a plan folder"),
    ],
)
def test_reading_refuses_other_kinds_and_formats(folder, summary, message):
    (folder / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(InputError, match=message):
        read_plan(folder)


def test_reading_refuses_missing_or_binary_summary(folder):
    (folder / "summary.json").write_bytes(b"\xff\x00\x93binary")
    with pytest.raises(InputError, match="summary.json: not a JSON file$"):
        read_plan(folder)
    (folder / "summary.json").unlink()
    with pytest.raises(InputError, match="no summary.json: not a curvelab plan folder"):
        read_plan(folder)


@pytest.mark.parametrize("damage", ["random", "truncated", "npy", "empty"])
def test_damaged_plan_npz_is_one_input_error(folder, capsys, damage):
    npz = folder / "plan.npz"
    data = npz.read_bytes()
    rng = np.random.default_rng(0)
    if damage == "random":
        npz.write_bytes(rng.bytes(4096))
    elif damage == "truncated":
        npz.write_bytes(data[: len(data) // 2])
    elif damage == "npy":
        np.save(npz.with_suffix(".tmp.npy"), np.zeros(3))
        npz.write_bytes(npz.with_suffix(".tmp.npy").read_bytes())
    else:
        npz.write_bytes(b"")
    with pytest.raises(InputError, match="plan.npz: (not a numpy|damaged)"):
        read_plan(folder)
    assert main(["robot", "run", str(folder)]) == 2
    assert "plan.npz" in one_line_error(capsys)


def test_an_array_of_the_wrong_shape_is_refused_even_with_a_fresh_checksum(folder):
    with np.load(folder / "plan.npz", allow_pickle=False) as d:
        arrays = {k: d[k] for k in d.files}
    arrays["q"] = arrays["q"][:, :5]
    _save_with_checksum(folder, arrays)
    with pytest.raises(InputError, match=r"array q: expected shape \(\d+, 6\)"):
        read_plan(folder)


def _edited(folder, *, recompute: bool):
    """The issue-14 edit: joint 1 + 3 rad from mid-plan on; optionally a fresh checksum."""
    with np.load(folder / "plan.npz", allow_pickle=False) as d:
        arrays = {k: d[k] for k in d.files}
    q = arrays["q"].copy()
    q[len(q) // 2 :, 0] += 3.0
    arrays["q"] = q
    if recompute:
        _save_with_checksum(folder, arrays)
    else:
        np.savez_compressed(folder / "plan.npz", **arrays)
    return arrays


def _save_with_checksum(folder, arrays):
    np.savez_compressed(folder / "plan.npz", **arrays)
    summary = json.loads((folder / "summary.json").read_text())
    summary["checksum"]["sha256"] = plan_checksum(arrays)
    (folder / "summary.json").write_text(json.dumps(summary))


class Listener:
    """A loopback TCP server on port 30004 that records connections; it never answers."""

    def __init__(self):
        self.sock, self.host = _bind_loopback(30004)
        self.sock.listen(8)
        self.accepted = []
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        self.sock.settimeout(0.05)
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            self.accepted.append(conn)  # kept open, never written to

    def close(self):
        self._stop.set()
        self.thread.join(2)
        for c in self.accepted:
            c.close()
        self.sock.close()


def _bind_loopback(port):
    rng = np.random.default_rng(os.getpid() + time.monotonic_ns() % 1000)
    for _ in range(50):
        host = f"127.58.{rng.integers(1, 255)}.{rng.integers(1, 255)}"
        s = socket.socket()
        try:
            s.bind((host, port))
            return s, host
        except OSError:
            s.close()
    raise RuntimeError("no free loopback address")


@pytest.fixture
def listener():
    srv = Listener()
    yield srv
    srv.close()


def test_edited_plan_is_refused_by_its_checksum(folder, capsys, listener):
    _edited(folder, recompute=False)
    with pytest.raises(InputError, match="do not match the checksum in summary.json"):
        read_plan(folder)
    assert main(["robot", "run", str(folder), "--host", listener.host, "--live"]) == 2
    assert "checksum" in one_line_error(capsys)
    time.sleep(0.1)
    assert listener.accepted == []  # refused before any connection


def test_edited_plan_with_a_recomputed_checksum_is_refused_by_revalidation(
    folder, capsys, listener
):
    _edited(folder, recompute=True)
    plan = read_plan(folder)  # the checksum passes: the attacker recomputed it
    assert plan.valid  # and the stored flag still says valid
    problems = check_trajectory(plan)
    assert any(
        "joint speed over the limit in the streamed trajectory: joint 1" in p for p in problems
    )
    assert any("nozzle tip off the path" in p for p in problems)
    capsys.readouterr()
    assert main(["robot", "run", str(folder), "--host", listener.host, "--live"]) == 2
    err = one_line_error(capsys)
    assert "fails re-validation" in err and "no motion sent" in err
    time.sleep(0.1)
    assert listener.accepted == []  # refused before the executor was even created
    # the session itself refuses too (API users who skip the CLI), before any executor call
    ex = RecordingExecutor()
    with pytest.raises(InputError, match="fails re-validation"):
        RobotSession(plan, ex, live=True).run()
    assert ex.calls == []
    # a dry run says so and exits 1
    assert main(["robot", "run", str(folder)]) == 1
    assert "re-validation of the trajectory to send: 3 problems" in capsys.readouterr().out


def test_check_trajectory_passes_a_valid_plan_and_names_each_failure(plan):
    import dataclasses

    assert check_trajectory(plan) == []
    # at the sample where joint 6 moves slowest, a step of half its speed limit x period is
    # fine for speed and far over for acceleration
    rate = plan.cell.servo_rate
    speed = np.abs(np.diff(plan.q[:, 5])) * rate
    k = int(np.argmin(speed[:-1] + speed[1:])) + 1
    assert speed[k - 1] < 0.4 * plan.cell.qd_max[5]
    q = plan.q.copy()
    q[k:, 5] += 0.5 * plan.cell.qd_max[5] / rate
    out = check_trajectory(dataclasses.replace(plan, q=q))
    assert not any("speed" in p for p in out)
    assert any(
        "joint acceleration over the limit in the streamed trajectory: joint 6" in p for p in out
    )
    # a joint pushed outside its limits
    q = plan.q.copy()
    q[:, 2] += plan.cell.q_max[2] - q[:, 2].min() + 0.1
    assert any(
        p.startswith("joint 3 range") for p in check_trajectory(dataclasses.replace(plan, q=q))
    )
    q = plan.q.copy()
    q[3, 1] = np.nan
    assert check_trajectory(dataclasses.replace(plan, q=q)) == [
        "servo trajectory: 1 samples not finite (first: 3)"
    ]


def test_run_against_a_silent_port_times_out(folder, listener):
    t0 = time.monotonic()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "curvelab",
            "robot",
            "run",
            str(folder),
            "--host",
            listener.host,
            "--timeout",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=HERE.parent,
    )
    wall = time.monotonic() - t0
    err = proc.stderr.strip()
    assert proc.returncode == 2 and len(err.splitlines()) == 1, proc.stderr
    assert err == (
        f"curvelab: error: cannot connect to the robot at {listener.host}:30004: no RTDE answer "
        "within 1 s (the port accepts connections but does not answer; see --timeout)"
    )
    assert len(listener.accepted) == 1  # it did connect: the wait was for the handshake
    assert wall < 20, wall


def test_timeout_option_is_checked(folder, capsys):
    with pytest.raises(SystemExit):
        main(["robot", "run", str(folder), "--timeout", "0"])
    assert "expected seconds in (0, 600]" in capsys.readouterr().err


def test_random_bytes_toolpath_and_binary_cell_are_one_line(tmp_path, capsys):
    rng = np.random.default_rng(1)
    bad = tmp_path / "toolpath.npz"
    bad.write_bytes(rng.bytes(2048))
    assert main(["robot", "plan", str(bad), "--out", str(tmp_path / "p")]) == 2
    assert "toolpath.npz: not a readable toolpath file" in one_line_error(capsys)
    csv = write_csv(two_squares(side=4), tmp_path / "tp.csv")
    cell = tmp_path / "cell.toml"
    cell.write_bytes(rng.bytes(512))
    assert main(["robot", "plan", str(csv), "--cell", str(cell), "--out", str(tmp_path / "p")]) == 2
    assert "cell.toml: not a TOML text file (not UTF-8)" in one_line_error(capsys)
    cell.write_bytes(b"[planning]\npsi_samples = 1\x00\n")
    assert main(["robot", "plan", str(csv), "--cell", str(cell), "--out", str(tmp_path / "p")]) == 2
    assert "not valid TOML" in one_line_error(capsys)
    assert not (tmp_path / "p").exists()


@pytest.mark.parametrize(
    "table, message",
    [
        ("psi_samples = 100000000", "planning.psi_samples = 100000000"),
        ("max_keyframes = 100000000", "max_keyframes = 100000000"),
        ("psi_samples = 2000\npsi_window = 1999", "psi_window 1999"),
        ("max_slowdown_passes = 100000000", "planning.max_slowdown_passes: at most 1000"),
        ('psi_samples = "many"', "planning.psi_samples: expected a number"),
        ("psi_samples = 2.5", "planning.psi_samples: expected a whole number"),
        ('psi_min = "x"', "planning.psi_min: not a number"),
        ("max_memory_mb = 0", "planning.max_memory_mb: must be > 0"),
    ],
)
def test_cell_sizes_are_bounded_before_allocating(tmp_path, capsys, table, message):
    cell = tmp_path / "cell.toml"
    cell.write_text(f"[planning]\n{table}\n")
    with pytest.raises(InputError, match=message):
        load_cell(cell)
    csv = write_csv(two_squares(side=4), tmp_path / "tp.csv")
    assert main(["robot", "plan", str(csv), "--cell", str(cell), "--out", str(tmp_path / "p")]) == 2
    assert message in one_line_error(capsys)


def test_a_huge_psi_search_is_allowed_when_the_limit_is_raised(tmp_path):
    # the bound is an estimate the user may raise: the same table with a larger max_memory_mb
    cell = tmp_path / "cell.toml"
    cell.write_text("[planning]\npsi_samples = 2000\nmax_keyframes = 1000\n")
    # 1000 keyframes x 2000 psi samples x 3 kB + (2 * 2 + 1) x 2000 x 2.3 kB = 6023 MB > 4000
    with pytest.raises(InputError, match="needs up to ~6023 MB"):
        load_cell(cell)
    cell.write_text("[planning]\npsi_samples = 2000\nmax_keyframes = 1000\nmax_memory_mb = 7000\n")
    assert load_cell(cell).planning.psi_samples == 2000


def test_servo_samples_are_bounded_before_allocating(tmp_path, capsys):
    import dataclasses

    cell = dataclasses.replace(default_cell(), servo_rate=1e9)
    with pytest.raises(
        InputError, match=r"servo samples, ~\d+ MB to plan, over planning.max_memory_mb"
    ):
        plan_robot(two_squares(side=4), cell)
    (tmp_path / "fast.toml").write_text(cell_to_toml(cell))
    csv = write_csv(two_squares(side=4), tmp_path / "tp.csv")
    args = ["robot", "plan", str(csv), "--cell", str(tmp_path / "fast.toml")]
    assert main([*args, "--out", str(tmp_path / "p")]) == 2
    assert "servo samples" in one_line_error(capsys)


def test_overwrite_and_inputs(tmp_path, capsys):
    csv = write_csv(two_squares(side=4), tmp_path / "tp.csv")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    assert main(["robot", "plan", str(csv), "--out", str(mine)]) == 2
    assert "was not written by curvelab" in one_line_error(capsys)
    assert (mine / "notes.txt").read_text() == "keep"
    assert main(["robot", "plan", str(csv), "--out", str(mine), "--overwrite"]) == 0
    assert not (mine / "notes.txt").exists() and (mine / "summary.json").is_file()
    capsys.readouterr()
    assert main(["robot", "plan", str(csv), "--out", str(mine)]) == 0  # a plan folder: replaced
    capsys.readouterr()
    assert main(["robot", "plan", str(tmp_path), "--out", str(tmp_path), "--overwrite"]) == 2
    assert "holds this command's input" in one_line_error(capsys)


def test_program_size_is_stated_and_a_big_program_is_warned(plan, folder, capsys):
    report = json.loads((folder / "report.json").read_text())
    prog = report["program"]
    size = (folder / "program.script").stat().st_size
    assert prog["bytes"] == size and prog["limit_bytes"] == URSCRIPT_LIMIT_BYTES
    assert prog["over_limit"] is False
    assert "program.script" in (folder / "report.txt").read_text()
    big = program_info("x" * (URSCRIPT_LIMIT_BYTES + 1), mode="servoj", sampling="dense")
    assert big["over_limit"] is True
    text = format_report({**plan.report, "program": big})
    assert "over the controller limit; stream the plan with `curvelab robot run" in text
    small = program_info("x" * URSCRIPT_LIMIT_BYTES, mode="servoj", sampling="dense")
    assert small["over_limit"] is False
    assert "warning" not in format_report({**plan.report, "program": small})


def test_a_program_over_the_limit_is_written_in_parts(plan, tmp_path):
    whole = urscript(plan, sampling="dense")
    limit = len(whole.encode()) // 3
    report = write_plan(plan, tmp_path / "p", script_sampling="dense", script_limit_bytes=limit)
    folder = tmp_path / "p"
    prog = report["program"]
    assert not (folder / "program.script").exists()
    files = sorted(f.name for f in folder.glob("program_*.script"))
    assert files == [f["file"] for f in prog["files"]] and len(files) >= 3
    assert files[0] == "program_001.script"
    sizes = [(folder / f).stat().st_size for f in files]
    assert sizes == [f["bytes"] for f in prog["files"]] and max(sizes) <= limit
    assert prog["limit_bytes"] == limit and prog["over_limit"] is False
    assert prog["bytes"] == sum(sizes)
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["program"] == prog
    text = (folder / "report.txt").read_text()
    assert f"{len(files)} parts program_001.script .. {files[-1]}" in text
    assert "warning" not in text


def test_cli_plan_prints_the_program_size(tmp_path, capsys):
    csv = write_csv(two_squares(side=4), tmp_path / "tp.csv")
    assert main(["robot", "plan", str(csv), "--out", str(tmp_path / "p")]) == 0
    out = capsys.readouterr().out
    assert "program          program.script" in out and "controller limit 1.00 MB" in out


@pytest.mark.parametrize(
    "field, value, message",
    [
        (
            "points",
            lambda n: np.array(["a"] * n),
            "toolpath.points: expected real numbers, got dtype <U1",
        ),
        ("points", lambda n: np.zeros((n, 3), complex), "toolpath.points: expected real numbers"),
        ("layer", lambda n: np.zeros(n), "toolpath.layer: expected"),
    ],
)
def test_toolpath_npz_of_the_wrong_types_is_one_line(tmp_path, capsys, field, value, message):
    import dataclasses

    tp = two_squares(side=4)
    arrays = {f.name: np.asarray(getattr(tp, f.name)) for f in dataclasses.fields(tp)}
    arrays[field] = value(len(tp.points))
    np.savez(tmp_path / "tp.npz", **arrays)
    assert main(["robot", "plan", str(tmp_path / "tp.npz"), "--out", str(tmp_path / "p")]) == 2
    assert message in one_line_error(capsys)
    assert not (tmp_path / "p").exists()


def test_run_log_is_written_into_the_plan_folder_without_pickles(plan, folder):
    from curvelab.folders.plan import write_run_log

    log = RobotSession(plan, RecordingExecutor(plan.start_q), live=True, log_every=10).run()
    out = write_run_log(log, folder / "plan.npz")
    assert out == folder / "run_log.npz"
    with np.load(out, allow_pickle=False) as d:
        assert json.loads(str(d["summary"]))["completed"] is True
        np.testing.assert_array_equal(d["planned"], plan.q[d["index"]])
    assert write_run_log(log, folder, folder / "other.npz") == folder / "other.npz"
