"""``curvelab plan``: one command from a model to a report, reusing unchanged stages."""

import json

import numpy as np
import pytest

from conftest import box_file, box_mesh
from curvelab.cli import main
from curvelab.io import write_tet


@pytest.fixture
def part(tmp_path):
    return box_file(tmp_path, "part.tet", 4, 4, 6, (16.0, 16.0, 6.0))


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


def test_no_metrics_skips_the_metrics_stage(part, tmp_path, capsys):
    out = tmp_path / "job"
    assert plan(part, out, "--no-metrics") == 0
    assert not (out / "metrics.json").exists()
    assert "metrics" not in json.loads((out / "job.json").read_text())["stages"]
    assert "[metrics]" not in capsys.readouterr().err


def test_plan_refuses_a_bad_option_before_any_work(part, tmp_path, capsys):
    assert plan(part, tmp_path / "job", "--alpha", "1.5") == 2
    assert "--alpha: must be within [0, 1]" in capsys.readouterr().err
    assert not (tmp_path / "job").exists()
    assert plan(part, tmp_path / "job", "--method", "rbf", "--pop", "0") == 2
    assert not (tmp_path / "job").exists()
    assert plan(part, tmp_path / "job", "--workers", "0") == 2  # before any stage, none kept
    assert not (tmp_path / "job").exists()


def test_gcode_with_collisions_is_refused_unless_allowed(part, tmp_path):
    from curvelab import pipeline
    from curvelab.errors import InputError
    from curvelab.toolpath import ToolpathParams

    mesh = pipeline.load_model(part)
    sliced = pipeline.slice_model(mesh, pipeline.SliceParams(method="planar"))
    tp = pipeline.plan_toolpath(mesh, sliced.layers, ToolpathParams(contours=1), collision=False)
    opts = {"speeds": (20.0, 60.0), "floor": 0.0}
    with pytest.raises(InputError, match="collision"):
        pipeline.gcode_program(tp.toolpath, mesh, collisions=3, **opts)
    text, summary = pipeline.gcode_program(
        tp.toolpath, mesh, collisions=3, allow_collisions=True, verify=True, **opts
    )
    assert summary["verify"]["ok"] and text.count("\n") == summary["lines"]


def test_a_refused_program_leaves_no_toolpath_folder(part, tmp_path, monkeypatch, capsys):
    from curvelab import pipeline
    from curvelab.errors import InputError

    run = tmp_path / "run"
    assert main(["slice", str(part), "--method", "planar", "--out", str(run)]) == 0

    def refuse(*a, **k):
        raise InputError("G-code: the toolpath has 5 collision points (simulated)")

    monkeypatch.setattr(pipeline, "toolpath_gcode", refuse)
    out, g = tmp_path / "tp", tmp_path / "p.gcode"
    argv = ["toolpath", str(run), "--alpha", "0", "--gcode", str(g), "--out", str(out)]
    assert main(argv) == 2
    assert "collision points" in capsys.readouterr().err
    assert not out.exists() and not g.exists()


def test_a_stage_that_fails_keeps_the_finished_ones_for_the_next_run(
    part, tmp_path, monkeypatch, capsys
):
    from curvelab import pipeline
    from curvelab.errors import InputError

    real = pipeline.gcode_program

    def refuse(*a, **k):
        raise InputError("machine limits: 3 moves outside B [-120, 120] (simulated)")

    monkeypatch.setattr(pipeline, "gcode_program", refuse)
    out = tmp_path / "job"
    assert plan(part, out, "--method", "planar") == 2
    err = capsys.readouterr().err
    assert "outside B" in err and "keeps run, metrics, toolpath" in err
    assert err.strip().count("\n") == 3  # three stage lines, then the one-line error
    job = json.loads((out / "job.json").read_text())
    assert set(job["stages"]) == {"run", "metrics", "toolpath"}  # not gcode, not pictures
    assert not (out / "print.gcode").exists() and not (out / "gcode.json").exists()
    assert "stopped_at" in job["numbers"] and "outside B" in (out / "report.md").read_text()
    monkeypatch.setattr(pipeline, "gcode_program", real)
    assert plan(part, out, "--method", "planar") == 0
    err = capsys.readouterr().err
    assert "[run] reused" in err and "[toolpath] reused" in err and "[gcode] done" in err
    assert (out / "print.gcode").is_file()
    assert "stopped_at" not in json.loads((out / "job.json").read_text())["numbers"]


def test_an_interrupted_toolpath_keeps_the_layers_and_metrics(part, tmp_path, monkeypatch):
    from curvelab import pipeline

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "plan_toolpath", interrupt)
    out = tmp_path / "job"
    assert plan(part, out, "--method", "planar") == 130  # the command line's "interrupted"
    assert set(json.loads((out / "job.json").read_text())["stages"]) == {"run", "metrics"}
    assert not (out / "toolpath").exists()
    assert "interrupted" in (out / "report.md").read_text()


def test_toolpath_repair_reports_in_the_summary(part, tmp_path):
    run, out = tmp_path / "run", tmp_path / "tp"
    assert main(["slice", str(part), "--method", "planar", "--out", str(run)]) == 0
    argv = ["toolpath", str(run), "--alpha", "0", "--contours", "1", "--repair", "--out", str(out)]
    assert main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    rep = s["repair"]
    assert rep["hits_after"] == s["collision"]["hits"] == 0 and rep["infeasible"] == 0
    assert "repair_s" in s["timings_s"]
    both = ["toolpath", str(run), "--auto-orient", "--repair", "--out", str(tmp_path / "x")]
    assert main(both) == 2 and not (tmp_path / "x").exists()


def test_toolpath_nozzle_from_a_cell_file(part, tmp_path, capsys):
    # one nozzle model: the cell's hot end and extruder body are what the toolpath is checked with
    from importlib import resources

    text = resources.files("curvelab.machine").joinpath("default_cell.toml").read_text()
    assert "body_radius = 35.0" in text
    cell = tmp_path / "cell.toml"
    cell.write_text(text.replace("body_radius = 35.0", "body_radius = 20.0"))
    run, out = tmp_path / "run", tmp_path / "tp"
    assert main(["slice", str(part), "--method", "planar", "--out", str(run)]) == 0
    argv = ["toolpath", str(run), "--alpha", "0", "--contours", "1", "--no-collision"]
    assert main(argv + ["--cell", str(cell), "--out", str(out)]) == 0
    body = json.loads((out / "summary.json").read_text())["nozzle"]["body"]
    assert body[-1] == ["extruder body", 40.0, 120.0]
    capsys.readouterr()
    bad = argv + ["--cell", str(cell), "--cone-angle", "30", "--out", str(tmp_path / "x")]
    assert main(bad) == 2 and not (tmp_path / "x").exists()
    err = capsys.readouterr().err
    assert "--cone-angle" in err and "--cell" in err and "\n" not in err.strip()


def test_toolpath_on_two_workers_is_the_same_bit_for_bit(part):
    from curvelab import pipeline
    from curvelab.errors import InputError
    from curvelab.toolpath import ToolpathParams

    mesh = pipeline.load_model(part)
    layers = pipeline.slice_model(mesh, pipeline.SliceParams(method="geodesic")).layers
    params = ToolpathParams(contours=2)
    one = pipeline.plan_toolpath(mesh, layers, params, collision=False)
    two = pipeline.plan_toolpath(mesh, layers, params, collision=False, workers=2)
    assert "split_contours_s" in two.timings and "split_s" in one.timings
    for name in ("points", "normals", "mean_normals", "thickness", "layer", "island", "travel"):
        assert np.array_equal(getattr(one.geometry, name), getattr(two.geometry, name)), name
    assert one.report == two.report
    assert [len(a.F) for a in one.layers] == [len(b.F) for b in two.layers]
    assert len(one.toolpath) > 100
    with pytest.raises(InputError, match="workers"):
        pipeline.plan_toolpath(mesh, layers, params, collision=False, workers=0)
