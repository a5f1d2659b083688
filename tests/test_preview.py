"""``curvelab render`` of a toolpath folder and of a G-code file: the preview of the print."""

import json

import numpy as np
import pytest

from curvelab.cli import main


@pytest.fixture
def toolpath_dir(slab, tmp_path):
    run, tp = tmp_path / "run", tmp_path / "tp"
    assert main(["slice", str(slab), "--method", "planar", "--out", str(run)]) == 0
    argv = ["toolpath", str(run), "--alpha", "0", "--contours", "2", "--out", str(tp)]
    assert main([*argv, "--gcode", str(tmp_path / "p.gcode")]) == 0
    return tp


def test_preview_of_a_toolpath_folder_and_its_gcode(toolpath_dir, tmp_path, capsys):
    from PIL import Image

    from curvelab.viz.preview import preview_data

    data = preview_data(toolpath_dir)
    n = json.loads((toolpath_dir / "summary.json").read_text())["points"]
    assert len(data["points"]) == n and set(data["scalars"]) == {"layer", "tilt", "thickness"}
    assert np.allclose(data["scalars"]["tilt"], 0.0, atol=1e-6)  # flat layers, upright nozzle
    png, gif = tmp_path / "tp.png", tmp_path / "tp.gif"
    argv = ["render", str(toolpath_dir), "--png", str(png), "--animate", str(gif)]
    assert main([*argv, "--color", "tilt"]) == 0
    img = np.asarray(Image.open(png).convert("RGB"))
    assert (img.std(axis=2) > 20).mean() > 0.002  # coloured path pixels, not a blank view
    with Image.open(gif) as g:
        assert g.n_frames == 8  # one frame per layer (8 layers)
    g = preview_data(tmp_path / "p.gcode")
    assert set(g["scalars"]) == {"tilt", "feed", "order"}
    assert len(g["points"]) >= n  # split moves and the approach come back too
    assert main(["render", str(tmp_path / "p.gcode"), "--png", str(tmp_path / "g.png")]) == 0
    assert (tmp_path / "g.png").stat().st_size > 10_000
    capsys.readouterr()
    bad = ["render", str(tmp_path / "p.gcode"), "--png", str(tmp_path / "b.png")]
    assert main([*bad, "--color", "layer"]) == 2
    assert "--color: expected one of tilt, feed, order" in capsys.readouterr().err
    assert main(["render", str(tmp_path / "run"), "--png", str(tmp_path / "r.png"),
                 "--animate", str(tmp_path / "r.gif")]) == 2  # fmt: skip
