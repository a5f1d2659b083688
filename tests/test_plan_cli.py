"""``curvelab plan``: one command from a model to a report, reusing unchanged stages."""

import json

import pytest

from conftest import box_mesh
from curvelab.cli import main
from curvelab.io import write_tet


@pytest.fixture
def part(tmp_path):
    V, T = box_mesh(4, 4, 6, size=(16.0, 16.0, 6.0))
    path = tmp_path / "part.tet"
    write_tet(path, V, T)
    return path


def plan(part, out, *extra):
    return main(["plan", str(part), "--contours", "2", "--gcode", "--out", str(out), *extra])


def test_plan_writes_every_stage_and_a_report(part, tmp_path, capsys):
    out = tmp_path / "job"
    assert plan(part, out, "--method", "planar") == 0
    for name in ("run/summary.json", "metrics.json", "toolpath/summary.json", "print.gcode"):
        assert (out / name).is_file(), name
    report = (out / "report.md").read_text()
    job = json.loads((out / "job.json").read_text())
    assert job["kind"] == "job" and set(job["stages"]) >= {"run", "metrics", "toolpath", "gcode"}
    n = job["numbers"]
    assert n["layers"] == 12  # 6 mm at 0.5 mm
    assert f"| layers | {n['layers']} |" in report and "| V_O |" in report
    assert n["gcode_lines"] > n["toolpath_points"]
    err = capsys.readouterr().err
    assert "[run] done" in err and "[toolpath] done" in err


def test_unchanged_stages_are_reused_and_changed_ones_recomputed(part, tmp_path, capsys):
    out = tmp_path / "job"
    assert plan(part, out) == 0
    gcode = (out / "print.gcode").read_text()
    capsys.readouterr()
    assert plan(part, out) == 0
    err = capsys.readouterr().err
    assert "[run] reused" in err and "[toolpath] reused" in err and "[gcode] reused" in err
    assert (out / "print.gcode").read_text() == gcode
    # a toolpath parameter changes: the run and metrics are reused, the toolpath is not
    assert plan(part, out, "--alpha", "0.3") == 0
    err = capsys.readouterr().err
    assert "[run] reused" in err and "[metrics] reused" in err
    assert "[toolpath] done" in err and "[gcode] done" in err
    assert json.loads((out / "toolpath" / "summary.json").read_text())["alpha"] == 0.3
    # the model changes: everything is recomputed
    V, T = box_mesh(4, 4, 6, size=(16.0, 16.0, 7.0))
    write_tet(part, V, T)
    assert plan(part, out, "--alpha", "0.3") == 0
    assert "[run] done" in capsys.readouterr().err


def test_plan_refuses_a_bad_option_before_any_work(part, tmp_path, capsys):
    assert plan(part, tmp_path / "job", "--alpha", "1.5") == 2
    assert "--alpha: must be within [0, 1]" in capsys.readouterr().err
    assert not (tmp_path / "job").exists()
    assert plan(part, tmp_path / "job", "--method", "rbf", "--pop", "0") == 2
    assert not (tmp_path / "job").exists()
