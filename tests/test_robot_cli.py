"""``curvelab robot plan / run / cell``: plan folder contents, refusals, bad input, the plot."""

import dataclasses
import json
import tomllib

import numpy as np
import pytest
from test_robot_plan import dome_spiral, two_squares

from curvelab.cli import main
from curvelab.folders.plan import read_plan
from curvelab.folders.toolpath import COLUMNS as TOOLPATH_COLUMNS
from curvelab.folders.toolpath import read_toolpath
from curvelab.machine.cell import cell_from_dict, cell_to_toml, default_cell


def write_csv(tp, path):
    cols = np.column_stack(
        [
            tp.points,
            tp.directions,
            tp.extrusion,
            tp.thickness,
            tp.layer,
            tp.island,
            tp.travel.astype(int),
        ]
    )
    np.savetxt(
        path, cols, delimiter=",", header=",".join(TOOLPATH_COLUMNS), comments="", fmt="%.9g"
    )
    return path


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    d = tmp_path_factory.mktemp("robot_cli")
    csv = write_csv(dome_spiral(turns=2), d / "toolpath.csv")
    rc = main(["robot", "plan", str(csv), "--out", str(d / "plan"), "--png"])
    return d, rc


def test_plan_writes_the_plan_folder(planned, capsys):
    d, rc = planned
    assert rc == 0
    out = d / "plan"
    for name in (
        "plan.npz",
        "trajectory.csv",
        "waypoints.csv",
        "program.script",
        "report.json",
        "report.txt",
        "cell.toml",
        "joints.png",
    ):
        assert (out / name).is_file(), name
    plan = read_plan(out)
    assert plan.valid
    report = json.loads((out / "report.json").read_text())
    assert report["valid"] and report["servo_samples"] == len(plan.q)
    traj = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert traj.shape == (len(plan.q), 9)
    np.testing.assert_allclose(traj[:, 1:7], plan.q, atol=1e-8)
    np.testing.assert_allclose(traj[:, 0], plan.times, atol=1e-6)
    wp = np.loadtxt(out / "waypoints.csv", delimiter=",", skiprows=1)
    assert wp.shape == (len(plan.points), 13)
    assert (out / "program.script").read_text().startswith("def curvelab_print():")
    assert cell_from_dict(tomllib.loads((out / "cell.toml").read_text())) == plan.cell
    assert "VALID" in (out / "report.txt").read_text()


def test_plan_png_looks_like_a_figure(planned):
    d, _ = planned
    png = (d / "plan" / "joints.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_toolpath_reader_round_trips(tmp_path):
    tp = two_squares(side=5)
    back = read_toolpath(write_csv(tp, tmp_path / "toolpath.csv"))
    np.testing.assert_allclose(back.points, tp.points, atol=1e-7)
    np.testing.assert_array_equal(back.travel, tp.travel)
    np.testing.assert_array_equal(back.layer, tp.layer)
    assert read_toolpath(tmp_path).points.shape == tp.points.shape  # a folder holding toolpath.csv
    np.savez(tmp_path / "tp.npz", **{f.name: getattr(tp, f.name) for f in dataclasses.fields(tp)})
    np.testing.assert_array_equal(read_toolpath(tmp_path / "tp.npz").extrusion, tp.extrusion)


def test_invalid_plan_exits_1_and_live_run_is_refused(tmp_path, capsys):
    cell = dataclasses.replace(default_cell(), nozzle_tip=(-1500.0, 0.0, 400.0))
    (tmp_path / "far.toml").write_text(cell_to_toml(cell))
    csv = write_csv(two_squares(side=4), tmp_path / "toolpath.csv")
    rc = main(
        [
            "robot",
            "plan",
            str(csv),
            "--cell",
            str(tmp_path / "far.toml"),
            "--out",
            str(tmp_path / "plan"),
        ]
    )
    assert rc == 1
    assert not (tmp_path / "plan" / "program.script").exists()
    capsys.readouterr()
    rc = main(["robot", "run", str(tmp_path / "plan"), "--host", "127.0.0.1", "--live"])
    err = capsys.readouterr().err
    assert (
        rc == 2
        and "plan is invalid" in err
        and "no motion sent" in err
        and len(err.strip().splitlines()) == 1
    )


def test_run_dry_without_host(planned, capsys):
    d, _ = planned
    assert main(["robot", "run", str(d / "plan")]) == 0
    assert "dry run: no robot contacted" in capsys.readouterr().out
    assert main(["robot", "run", str(d / "plan" / "plan.npz"), "--live"]) == 2
    assert "--live needs --host" in capsys.readouterr().err


def test_run_refused_connection_is_one_line(planned, capsys):
    d, _ = planned
    rc = main(["robot", "run", str(d / "plan"), "--host", "127.57.254.254"])
    err = capsys.readouterr().err.strip()
    assert (
        rc == 2
        and err
        == "curvelab: error: cannot connect to the robot at 127.57.254.254:30004: "
        "Connection refused"
    )


@pytest.mark.parametrize(
    "content, message",
    [
        ("a,b,c\n1,2,3\n", "header must be x,y,z,nx,ny,nz,E,h,layer,island,travel"),
        (",".join(TOOLPATH_COLUMNS) + "\n1,2,3,0,0,1,0,0.3,0,0,1\n", "needs at least 2 points"),
        (
            ",".join(TOOLPATH_COLUMNS) + "\n1,2,3,0,0,1,0,0.3,0,0,1\n1,2,x,0,0,1,0,0.3,0,0,0\n",
            "not a numeric CSV",
        ),
        (
            ",".join(TOOLPATH_COLUMNS) + "\n1,2,3,0,0,2,0,0.3,0,0,1\n1,2,4,0,0,1,0,0.3,0,0,0\n",
            "not unit",
        ),
    ],
)
def test_bad_toolpath_files(tmp_path, capsys, content, message):
    f = tmp_path / "bad.csv"
    f.write_text(content)
    assert main(["robot", "plan", str(f), "--out", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "p").exists()


def test_missing_inputs(tmp_path, capsys):
    assert main(["robot", "plan", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "p")]) == 2
    assert "toolpath file not found" in capsys.readouterr().err
    assert main(["robot", "plan", str(tmp_path), "--out", str(tmp_path / "p")]) == 2
    assert "no toolpath.csv" in capsys.readouterr().err
    assert main(["robot", "run", str(tmp_path)]) == 2
    assert "plan not found" in capsys.readouterr().err


def test_build_direction_from_the_run_summary(tmp_path, capsys):
    from curvelab.folders.toolpath import toolpath_up

    run = tmp_path / "run"
    (run / "toolpath").mkdir(parents=True)
    (run / "summary.json").write_text(json.dumps({"model": {"up": [0.0, 1.0, 0.0]}}))
    # the squares stood up on +y (points and nozzle directions), as a +y model's toolpath is
    tp = two_squares(side=5)
    R = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # +z -> +y
    tp = dataclasses.replace(tp, points=tp.points @ R.T, directions=tp.directions @ R.T)
    csv = write_csv(tp, run / "toolpath" / "toolpath.csv")
    np.testing.assert_allclose(toolpath_up(csv), [0, 1, 0])
    np.testing.assert_allclose(toolpath_up(run), [0, 1, 0])
    np.testing.assert_allclose(toolpath_up(csv, "-x"), [-1, 0, 0])
    np.testing.assert_allclose(toolpath_up(tmp_path / "elsewhere.csv"), [0, 0, 1])
    assert main(["robot", "plan", str(run), "--out", str(tmp_path / "p")]) == 0
    T = read_plan(tmp_path / "p").plate_from_part
    np.testing.assert_allclose(T[:3, :3] @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    capsys.readouterr()


def test_cell_command_prints_the_default(tmp_path, capsys):
    assert main(["robot", "cell"]) == 0
    text = capsys.readouterr().out
    assert cell_from_dict(tomllib.loads(text)) == default_cell()
    assert main(["robot", "cell", "--out", str(tmp_path / "c.toml")]) == 0
    assert (tmp_path / "c.toml").read_text() == text


def test_plan_warns_when_the_toolpath_was_checked_with_another_nozzle(tmp_path, capsys):
    folder = tmp_path / "tp"
    folder.mkdir()
    nozzle = {"tip_diameter": 1.5, "cone_half_angle": 45.0, "cone_height": 2.0}
    nozzle.update(holder_diameter=8.1, holder_height=3.0, body=[])  # the bare cone
    (folder / "summary.json").write_text(json.dumps({"nozzle": nozzle}))
    write_csv(two_squares(side=4), folder / "toolpath.csv")
    main(["robot", "plan", str(folder), "--out", str(tmp_path / "p")])
    assert "checked with another nozzle than the cell's hot end ('v6')" in capsys.readouterr().err
    cell = dataclasses.replace(default_cell(), hot_end="cone")
    (tmp_path / "cone.toml").write_text(cell_to_toml(cell))
    main(
        [
            "robot",
            "plan",
            str(folder),
            "--cell",
            str(tmp_path / "cone.toml"),
            "--out",
            str(tmp_path / "q"),
        ]
    )
    # the bare cone lacks the cell's extruder body: another nozzle for the "cone" cell too
    assert "another nozzle" in capsys.readouterr().err
    nozzle["body"] = [["extruder body", 70.0, 120.0]]  # the cone with the cell's body on top
    (folder / "summary.json").write_text(json.dumps({"nozzle": nozzle}))
    main(["robot", "plan", str(folder), "--cell", str(tmp_path / "cone.toml")]
         + ["--out", str(tmp_path / "r")])  # fmt: skip
    assert "another nozzle" not in capsys.readouterr().err
