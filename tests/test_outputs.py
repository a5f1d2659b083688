"""Output folders: only what curvelab wrote is replaced, never an input, nothing left behind."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import box_mesh
from curvelab.cli import main
from curvelab.errors import InputError
from curvelab.io import write_tet
from curvelab.outputs import MARKER, atomic_dir, check_output_path, folder_kind


def slice_cmd(model, out, *extra):
    return ["slice", str(model), "--method", "planar", "--out", str(out), *extra]


@pytest.mark.parametrize("name", ["runs/.", "runs/./", "runs/..", ".", "..", ""])
def test_names_that_normalise_away_are_refused(tmp_path, name):
    with pytest.raises(InputError, match="give a folder name"):
        check_output_path(name)


def test_dot_suffix_does_not_replace_the_folder(slab, tmp_path, capsys):
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / "notes.txt").write_text("keep")
    assert main(slice_cmd(slab, f"{runs}/.")) == 2
    assert (runs / "notes.txt").read_text() == "keep"
    assert "give a folder name" in capsys.readouterr().err


def test_a_folder_curvelab_did_not_write_is_never_replaced(slab, tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("keep")
    assert main(slice_cmd(slab, mine)) == 2
    assert "not written by curvelab" in capsys.readouterr().err
    assert (mine / "thesis.tex").read_text() == "keep"
    # an explicit --overwrite replaces it
    assert main(slice_cmd(slab, mine, "--overwrite")) == 0
    assert not (mine / "thesis.tex").exists() and folder_kind(mine) == "run"
    assert [p.name for p in tmp_path.iterdir() if ".old-" in p.name or ".tmp-" in p.name] == []


def test_a_run_replaces_its_own_kind_only(slab, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(slice_cmd(slab, run)) == 0
    assert main(slice_cmd(slab, run)) == 0  # same kind: replaced
    assert json.loads((run / MARKER).read_text()) == {"kind": "run"}
    # the toolpath command may not replace the run it reads, nor a folder of another kind
    assert main(["toolpath", str(run), "--alpha", "0", "--out", str(run)]) == 2
    assert "input" in capsys.readouterr().err
    assert (run / "summary.json").is_file()
    with pytest.raises(InputError, match="not a toolpath folder"):
        with atomic_dir(run, kind="toolpath"):
            pass


def test_the_inputs_folder_is_never_the_output(tmp_path, capsys):
    p = tmp_path / "p"
    p.mkdir()
    V, T = box_mesh(3, 3, 8, size=(6.0, 6.0, 4.0))
    write_tet(p / "m.tet", V, T)
    (p / MARKER).write_text(json.dumps({"kind": "run"}))  # even one that looks like ours
    assert main(slice_cmd(p / "m.tet", p, "--overwrite")) == 2
    assert (p / "m.tet").is_file()
    assert "input" in capsys.readouterr().err


def test_a_failed_run_keeps_the_old_output(slab, tmp_path, capsys):
    run = tmp_path / "r"
    assert main(slice_cmd(slab, run)) == 0
    before = (run / "summary.json").read_text()
    # the picture's folder does not exist: refused before any work, old run untouched
    assert main(slice_cmd(slab, run, "--png", str(tmp_path / "nodir" / "x.png"))) == 2
    assert (run / "summary.json").read_text() == before
    assert main(slice_cmd(slab, run, "--png", str(tmp_path))) == 2  # a folder, not a file
    assert "is a folder" in capsys.readouterr().err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_leave_no_temporary_folder(tmp_path, sig):
    # a long slice (many layers of a bigger box) killed while it works
    V, T = box_mesh(12, 12, 40, size=(20.0, 20.0, 60.0))
    write_tet(tmp_path / "box.tet", V, T)
    cmd = [sys.executable, "-m", "curvelab", "slice", str(tmp_path / "box.tet")]
    cmd += ["--layer-height", "0.05", "--out", str(tmp_path / "out")]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and not any(".tmp-" in p.name for p in tmp_path.iterdir()):
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    if proc.poll() is None:
        os.kill(proc.pid, sig)
    rc = proc.wait(60)
    assert rc == 128 + sig  # killed while writing its temporary folder
    assert [p.name for p in tmp_path.iterdir() if ".tmp-" in p.name] == []
    assert not (tmp_path / "out").exists()


def test_render_of_a_truncated_layers_file_is_one_line(slab, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(slice_cmd(slab, run)) == 0
    capsys.readouterr()
    data = (run / "layers.vtp").read_bytes()
    (run / "layers.vtp").write_bytes(data[: len(data) // 2])
    assert main(["render", str(run), "--png", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("curvelab: error:") and "layers.vtp" in err and "\n" not in err
    assert not (tmp_path / "x.png").exists()
