"""The command line: run folders, one-line errors with exit status 2, nothing partial left."""

import json
import platform

import numpy as np
import pytest

from conftest import box_mesh, shared
from curvelab.cli import main
from curvelab.folders.run import load_run
from curvelab.io import write_tet


def test_slice_planar_slab_writes_a_complete_run(slab, tmp_path, capsys):
    out = tmp_path / "run"
    assert (
        main(["slice", str(slab), "--method", "planar", "--layer-height", "0.5", "--out", str(out)])
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["layers"]["count"] == 8
    assert summary["thickness"]["min_mm"] == pytest.approx(0.5)
    assert summary["thickness"]["max_mm"] == pytest.approx(0.5)
    assert len(list((out / "layers").glob("layer_*.vtp"))) == 8
    for name in ("field.vtu", "layers.vtp", "layers.vtm", "model.tet"):
        assert (out / name).stat().st_size > 0
    mesh, field, _ = load_run(out)
    np.testing.assert_allclose(field.phi, mesh.V[:, 2], atol=1e-9)
    assert "8 layers" in capsys.readouterr().out
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_slice_replaces_an_existing_run_and_info_prints_stats(slab, tmp_path, capsys):
    out = tmp_path / "run"
    for h in ("1.0", "0.5"):
        assert (
            main(
                [
                    "slice",
                    str(slab),
                    "--layer-height",
                    h,
                    "--out",
                    str(out),
                    "--layer-format",
                    "ply",
                ]
            )
            == 0
        )
    assert (
        len(list((out / "layers").glob("*.ply")))
        == json.loads((out / "summary.json").read_text())["layers"]["count"]
    )
    capsys.readouterr()
    assert main(["info", str(slab), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    # 16 vertices on the bottom face plus the 12 surface vertices of the grid level at 0.5 mm
    assert info["tets"] == 6 * 72 and info["base_vertices"] == 28
    assert main(["info", str(slab)]) == 0
    text = capsys.readouterr().out
    assert "tets" in text and "base_vertices" in text


def test_render_draws_a_png(slab, tmp_path):
    out = tmp_path / "run"
    png = tmp_path / "stack.png"
    assert main(["slice", str(slab), "--out", str(out), "--png", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000


def _bad_files(tmp_path):
    def write(name, text):
        p = tmp_path / name
        p.write_text(text)
        return str(p)

    V, T = box_mesh(1, 1, 1)
    good = "\n".join(
        [f"{len(V)} vertices", f"{len(T)} tets"]
        + [" ".join(map(str, v)) for v in V]
        + ["4 " + " ".join(map(str, t)) for t in T]
    )
    lines = good.splitlines()
    nan = lines.copy()
    nan[3] = "nan 0 0"
    oor = lines.copy()
    oor[-1] = "4 0 1 2 99"
    flat = ["4 vertices", "1 tets", "0 0 0", "1 0 0", "2 0 0", "3 0 0", "4 0 1 2 3"]
    open_box = "OFF\n4 3 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n"
    (tmp_path / "folder.tet").mkdir()
    return {
        "empty file": (write("empty.tet", ""), "empty"),
        "unknown extension": (write("model.xyz", "1 2 3"), "extension"),
        "truncated .tet": (write("trunc.tet", "\n".join(lines[:-3])), "trunc.tet"),
        "NaN coordinate": (write("nan.tet", "\n".join(nan)), "finite"),
        "index out of range": (write("oor.tet", "\n".join(oor)), "outside"),
        "all-degenerate tets": (write("flat.tet", "\n".join(flat)), "zero volume"),
        "open surface": (write("open.off", open_box), "open"),
        "missing file": (str(tmp_path / "nope.tet"), "nope.tet"),
        "folder as model": (str(tmp_path / "folder.tet"), "folder.tet"),
        "garbage .mesh": (write("bad.mesh", "this is not a mesh\n"), "bad.mesh"),
    }


@pytest.mark.parametrize(
    "kind",
    [
        "empty file",
        "unknown extension",
        "truncated .tet",
        "NaN coordinate",
        "index out of range",
        "all-degenerate tets",
        "open surface",
        "missing file",
        "folder as model",
        "garbage .mesh",
    ],
)
def test_bad_model_files_exit_2_with_one_line_and_no_output(kind, tmp_path, capsys):
    path, needle = _bad_files(tmp_path)[kind]
    out = tmp_path / "out" / "run"
    assert main(["slice", path, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("curvelab: error:"), err
    assert needle.lower() in err.lower(), err
    assert not out.exists() and not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--layer-height", "0"], "layer-height"),
        (["--layer-height", "nan"], "layer-height"),
        (["--base-tol", "-1"], "base"),
        (["--up", "sideways"], "up"),
        (["--scale", "-2"], "scale"),
        (["--t-factor", "0"], "t-factor"),
        (["--heat-refine", "-1"], "heat-refine"),
    ],
)
def test_bad_options_exit_2(slab, tmp_path, capsys, args, needle):
    out = tmp_path / "run"
    assert main(["slice", str(slab), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("curvelab: error:") and needle in err, err
    assert not out.exists()


def test_heat_refine_zero_is_the_single_heat_solve(tmp_path):
    # --heat-refine 0: the field of the heat step's own direction; the default refines it
    from curvelab.field import FieldSolver
    from curvelab.tetmesh import TetMesh, find_base

    V, T = box_mesh(3, 3, 12, size=(10, 10, 40), jitter=0.2)
    write_tet(tmp_path / "bar.tet", V, T)
    phi = {}
    for k in ("0", "30"):
        out = tmp_path / f"run{k}"
        argv = ["slice", str(tmp_path / "bar.tet"), "--heat-refine", k, "--out", str(out)]
        assert main(argv) == 0
        phi[k] = load_run(out)[1].phi
    mesh = TetMesh(V, T)
    single = FieldSolver(mesh, find_base(mesh, 0.5), refine=0).field().phi
    np.testing.assert_allclose(phi["0"], single, atol=1e-9)
    assert np.abs(phi["30"] - phi["0"]).max() > 1e-3
    # the refined field is the nearer to the height (the exact distance from the base here)
    assert np.abs(phi["30"] - V[:, 2]).max() < np.abs(phi["0"] - V[:, 2]).max()


def test_unwritable_output_folder(slab, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["slice", str(slab), "--out", str(blocker / "run")]) == 2
    err = capsys.readouterr().err
    assert "file" in err and err.startswith("curvelab: error:")


def test_a_failure_while_writing_leaves_no_partial_folder(slab, tmp_path, monkeypatch, capsys):
    import curvelab.folders.run as cli_slice
    from curvelab.errors import InputError

    def boom(*a, **k):
        raise InputError("disk full (simulated)")

    monkeypatch.setattr(cli_slice, "write_run", boom)
    out = tmp_path / "run"
    assert main(["slice", str(slab), "--out", str(out)]) == 2
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [slab]


@pytest.mark.slow
def test_kitten_geodesic_run(tmp_path):
    out = tmp_path / "kitten"
    assert main(["slice", str(shared("kitten_tet.mesh")), "--up", "+y", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert abs(s["layers"]["count"] - s["field"]["max"] / 0.5) <= 1
    assert s["model"]["tets"] == 54660


def test_model_command_writes_a_tet_file(tmp_path, capsys):
    from curvelab.io import load_model

    out = tmp_path / "tee.tet"
    assert main(["model", "overhang", "--size", "40", "--tets", "2000", "--out", str(out)]) == 0
    mesh = load_model(out)
    assert mesh.n_tets > 500 and mesh.height.max() > 20
    assert main(["model", "pretzel", "--out", str(out)]) == 2
    assert "unknown name" in capsys.readouterr().err


def test_compare_adds_an_rbf_column(slab, tmp_path, capsys):
    out = tmp_path / "cmp"
    args = [
        "compare",
        str(slab),
        "--methods",
        "geodesic,rbf",
        "--nb",
        "2",
        "--pop",
        "4",
        "--gens",
        "1",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    table = (out / "compare.md").read_text()
    assert "| geodesic |" in table and "| rbf |" in table
    assert main(["compare", str(slab), "--methods", "rbf,voronoi", "--out", str(out)]) == 2
    assert "unknown method 'voronoi'" in capsys.readouterr().err


def test_hints_for_a_unit_scale_part_and_an_unprintable_layer_height(tmp_path, capsys):
    V, T = box_mesh(3, 3, 3, size=(2.0, 2.0, 2.0))  # a 2 mm part: metres or unit scale?
    write_tet(tmp_path / "tiny.tet", V, T)
    assert main(["slice", str(tmp_path / "tiny.tet"), "--out", str(tmp_path / "r")]) == 0
    err = capsys.readouterr().err
    assert "only 2 mm tall" in err and "--scale" in err
    V, T = box_mesh(3, 3, 8, size=(6.0, 6.0, 40.0))  # 27 layers of 1.5 mm: no scale hint
    write_tet(tmp_path / "tall.tet", V, T)
    argv = [
        "slice",
        str(tmp_path / "tall.tet"),
        "--layer-height",
        "1.5",
        "--out",
        str(tmp_path / "t"),
    ]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "outside the printable range [0.1, 0.9]" in err and "only" not in err


def test_alpha_out_of_range_names_alpha(tmp_path, capsys):
    V, T = box_mesh(3, 3, 8, size=(6.0, 6.0, 4.0))
    write_tet(tmp_path / "m.tet", V, T)
    assert main(["slice", str(tmp_path / "m.tet"), "--out", str(tmp_path / "r")]) == 0
    argv = ["toolpath", str(tmp_path / "r"), "--alpha", "1.5", "--out", str(tmp_path / "tp")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--alpha: must be within [0, 1]" in err and "beta" not in err.split("(")[0]


def test_up_minus_z_as_the_help_writes_it(tmp_path, capsys):
    V, T = box_mesh(3, 3, 8, size=(6.0, 6.0, 4.0))
    write_tet(tmp_path / "m.tet", V, T)
    argv = ["slice", str(tmp_path / "m.tet"), "--up", "-z", "--method", "planar"]
    assert main([*argv, "--out", str(tmp_path / "r")]) == 0
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["model"]["up"] == [0, 0, -1]


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_command_line_keeps_freed_buffers_for_reuse():
    # glibc takes both settings; it refuses (returns 0 for) an mmap threshold above 32 MB
    from curvelab.cli import _reuse_freed_memory

    assert _reuse_freed_memory() is True
