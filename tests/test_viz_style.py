"""The figure style shared by every picture (integer layer ticks over all layers, units in the
colour-bar titles, a note when layers are left out, orientation axes), the robot figure's
decimation, and the package's import contract (no plotting library until something draws)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from curvelab import viz
from curvelab.layers import layer_values, slice_field
from curvelab.tetmesh import TetMesh
from curvelab.viz import _style
from curvelab.viz.layers import run_scene
from curvelab.viz.robot import _envelope


def _texts(p) -> str:
    """All text written into a plotter's scenes (corner annotations and text actors)."""
    out = []
    for actor in p.actors.values():
        if hasattr(actor, "GetInput"):
            out.append(str(actor.GetInput()))
        elif hasattr(actor, "GetText"):
            out += [str(actor.GetText(i)) for i in range(8)]
    return "\n".join(out)


@pytest.fixture(scope="module")
def slab():
    """A 30 x 20 x 40 mm box sliced planar every 2 mm: layers 0..19, one per 2 mm."""
    from curvelab.field import planar_field
    from tests.conftest import box_mesh

    V, T = box_mesh(6, 4, 8, size=(30.0, 20.0, 40.0))
    mesh = TetMesh.from_arrays(V, T, up="+z", source="box")
    f = planar_field(mesh)
    return mesh, slice_field(mesh, f.phi, layer_values(f.phi, 2.0), grad=f.grad)


def test_layer_ticks_are_whole_layers_and_span_every_layer():
    assert _style.layer_ticks(0, 191) == ((0, 200), 5)
    assert _style.layer_ticks(0, 2) == ((0, 2), 3)
    assert _style.layer_ticks(7, 7) == ((7, 8), 2)
    rng = np.random.default_rng(0)
    for lo, span in zip(rng.integers(0, 50, 300), rng.integers(0, 5000, 300), strict=True):
        (a, top), n = _style.layer_ticks(lo, lo + span)
        step = (top - a) / (n - 1)
        assert a == lo and top >= lo + span and 2 <= n <= 6
        assert step == int(step) and int(step) in {s * 10**d for s in (1, 2, 5) for d in range(5)}
        assert top - step < lo + span or span == 0  # no spare tick beyond the last layer


def test_subsample_note_names_the_stride_and_the_count():
    assert _style.subsample_note(1, 191) == ""
    assert _style.subsample_note(3, 191) == "every 3rd of 191 layers shown"
    notes = {k: _style.subsample_note(k, 10) for k in (2, 4, 11, 12, 13, 21, 22, 23, 111)}
    assert [n.split()[1] for n in notes.values()] == [
        "2nd", "4th", "11th", "12th", "13th", "21st", "22nd", "23rd", "111th",
    ]  # fmt: skip


def test_colour_bar_titles_carry_units_and_sit_above_a_vertical_bar():
    for name, unit in [("thickness", "(mm)"), ("phi", "(mm)"), ("height", "(mm)"),
                       ("S_V", "(dimensionless)"), ("C_V", "(dimensionless)"),
                       ("R", "(dimensionless)"), ("tilt", "(deg)")]:  # fmt: skip
        args = _style.bar_args(name)
        assert unit in args["title"] and args["vertical"]
        assert args["position_y"] + args["height"] < 0.9  # room for the title above the bar
    kw = _style.layer_colouring(np.array([3, 3, 4, 9]))
    assert kw["clim"] == (3, 9) and kw["scalar_bar_args"]["fmt"] == "%.0f"
    assert kw["scalar_bar_args"]["title"].startswith("layer (3 layers)")


def test_layer_render_spans_all_layers_and_says_when_it_leaves_some_out(slab):
    mesh, layers = slab
    poly = viz.layers_polydata(layers)
    p = viz.plot_layers(poly, up=mesh.up, every=3)
    assert "every 3rd of 20 layers shown" in _texts(p)
    bar = next(iter(p.scalar_bars.values()))
    lo, hi = bar.GetLookupTable().GetRange()
    assert lo == 0 and hi >= 19 and bar.GetNumberOfLabels() == 5  # 0, 5, 10, 15, 20
    assert "every" not in _texts(viz.plot_layers(poly, up=mesh.up))
    assert p.renderer.axes_widget is not None  # orientation axes in the corner
    p.close()


def test_run_renders_of_layers_and_thickness_have_their_own_titles(slab, tmp_path):
    mesh, layers = slab
    viz.layers_polydata(layers).save(tmp_path / "layers.vtp")
    summary = {"method": "planar", "model": {"source": "box", "up": [0, 0, 1]},
               "layers": {"count": len(layers)}}  # fmt: skip
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    by_layer = _texts(run_scene(tmp_path, color="layer"))
    by_thickness = _texts(run_scene(tmp_path, color="thickness"))
    assert "20 layers in print order" in by_layer
    assert "local layer thickness" in by_thickness and "print order" not in by_thickness
    p = run_scene(tmp_path, color="thickness")
    assert any("thickness (mm)" in t for t in p.scalar_bars.keys())


def test_compare_layers_bars_name_the_method(slab):
    mesh, layers = slab
    p = viz.compare_layers([layers, layers[::2]], ["geodesic", "RBF"], up=mesh.up)
    titles = list(p.scalar_bars.keys())
    assert len(titles) == 2 and all("thickness (mm)" in t for t in titles)
    assert titles[0].startswith("geodesic") and titles[1].startswith("RBF")
    p.close()


def test_envelope_keeps_every_peak_and_one_value_pair_per_column():
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0.0, 100.0, 50_000))
    y = np.column_stack([np.sin(t * 7.0), rng.standard_normal(len(t))])
    y[123, 1] = np.nan  # a sample without a joint solution is skipped, not propagated
    tm, lo, hi = _envelope(t, y, 400)
    assert len(tm) <= 400 and np.all(np.diff(tm) > 0)
    assert np.all(lo <= hi) and not np.isnan(lo).any()
    assert np.array_equal(np.nanmax(y, 0), hi.max(0)) and np.array_equal(np.nanmin(y, 0), lo.min(0))
    # every bin is a slice of the samples: a bin's extremes are extremes of its samples
    k = np.searchsorted(t, tm[10]) - 1
    assert lo[10, 0] <= y[k, 0] <= hi[10, 0]


class _LongPlan:
    """A plan-like object: 200,000 samples over 2,000 s, one joint-speed spike at t = 1,234 s."""

    class cell:  # noqa: N801 - stands in for a Cell
        qd_max = np.radians(np.full(6, 180.0))

    def plot_data(self):
        t = np.linspace(0.0, 2000.0, 200_000)
        q = np.column_stack([np.sin(2 * np.pi * t / 40.0 + j) for j in range(6)]) * 0.5
        i = np.searchsorted(t, 1234.0)
        q[i:, 2] += np.radians(9.0)  # one step of 9 deg in one 0.01 s sample: 900 deg/s
        return {
            "times": t,
            "q": q,
            "margins": np.full((len(t), 3), 0.5),
            "margin_names": ("wrist", "elbow", "shoulder"),
            "margin_min": (0.1, 0.1, 0.05),
            "extruder_on": (t % 10.0) < 9.0,
            "valid": True,
        }


def test_robot_figure_is_decimated_to_its_width_and_keeps_the_speed_peak(tmp_path):
    fig = viz.plot_robot_plan(_LongPlan(), width_px=500)
    angles, speeds, _ = fig.axes[:3]
    assert max(len(line.get_xdata()) for line in speeds.lines) <= 500
    assert "% of limit" in speeds.get_ylabel()
    dt = 2000.0 / (200_000 - 1)
    peak = 100 * np.radians(9.0) / dt / np.radians(180.0)  # the step's speed, % of the limit
    top = max(np.nanmax(line.get_ydata()) for line in speeds.lines[:6])
    assert top == pytest.approx(peak, rel=0.02)
    assert "not shaded" in angles.get_title()  # 200 stops are too many for 500 columns
    from curvelab.viz import plot_robot_plan

    assert plot_robot_plan(_LongPlan(), tmp_path / "joints.png") is None
    assert (tmp_path / "joints.png").stat().st_size > 10_000


def test_import_draws_nothing_and_the_pipeline_never_imports_viz():
    code = (
        "import sys, curvelab.pipeline; assert 'curvelab.viz' not in sys.modules; "
        "import curvelab.viz as v; "
        "print(sorted(m for m in ('pyvista', 'matplotlib', 'ipywidgets', 'trame') "
        "if m in sys.modules)); "
        "print(all(hasattr(v, n) for n in v.__all__))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["[]", "True"]


def test_viz_has_every_name_the_cli_notebooks_and_tests_use():
    used = {
        "render_run", "render_layers", "layers_polydata", "plot_layers", "setup_notebook", "save",
        "show_mesh", "base_slider", "show_field", "plot_distance_vs_height", "rbf_browser",
        "compare_layers", "plot_thickness_histogram", "metrics_browser", "plot_layer_metrics",
        "plot_risk_thresholds", "plot_optimization", "plot_pareto", "show_weight",
        "nozzle_browser", "show_toolpath", "collision_browser", "plot_orient_search",
        "plot_collisions_per_layer", "plot_robot_plan", "robot_browser", "tables_beside_paper",
        "plot_tables", "table_orderings", "layer_browser", "PAPER_TABLE1", "PAPER_TABLE2",
        "notebook_progress", "gallery",
    }  # fmt: skip
    assert used <= set(viz.__all__)
    assert callable(viz._on_main_thread)


def test_rbf_value_sliders_are_full_width_in_two_columns():
    from tests.conftest import box_mesh

    V, T = box_mesh(3, 3, 3, size=(20.0, 20.0, 20.0))
    mesh = TetMesh.from_arrays(V, T, up="+z", source="box")
    centres = mesh.V[mesh.T].mean(1)[:10]
    _, controls = viz.rbf_browser(mesh, centres, [1.0] * 10, n_centres=4)
    nb, grid, info = controls.children
    assert grid.layout.grid_template_columns == "repeat(2, minmax(0, 1fr))"
    assert len(grid.children) == 10
    for s in (nb, *grid.children):
        assert s.layout.width == "100%" and s.style.description_width == "initial"
    assert [s.disabled for s in grid.children] == [False] * 4 + [True] * 6


def test_notebook_set_up_keeps_trame_vtklocal_quiet(monkeypatch, capsys, tmp_path):
    wasm = pytest.importorskip("trame_vtklocal.module.wasm")
    monkeypatch.setattr(wasm, "print", print, raising=False)  # as the package ships it
    monkeypatch.setenv("VTK_WASM_DIR_OVERRIDE", str(tmp_path))
    wasm.register_wasm(str(tmp_path / "serve"), wasm_bits="wasm32")
    assert "Using wasm_dir" in capsys.readouterr().out  # what every 3D cell showed, twice
    import pyvista as pv

    old = pv.global_theme.jupyter_backend
    try:
        viz.setup_notebook("trame")
    finally:
        pv.set_jupyter_backend(old)
    wasm.register_wasm(str(tmp_path / "serve"), wasm_bits="wasm32")
    wasm.register_wasm(str(tmp_path / "serve"), wasm_bits="wasm64")
    assert capsys.readouterr().out == ""


def test_notebook_progress_always_shows_a_bar(capsys):
    assert list(viz.notebook_progress(range(3), desc="layers")) == [0, 1, 2]
    assert "layers" in capsys.readouterr().err


def test_trame_iframes_get_their_websocket_address(monkeypatch):
    tj = pytest.importorskip("trame_pyvista.jupyter")
    import pyvista as pv

    def shipped(server, *, ui=None, server_proxy_enabled=None, server_proxy_prefix=None,
                host="localhost", protocol="http"):  # fmt: skip
        if server_proxy_enabled:
            return f"{server_proxy_prefix}{server.port}/index.html?ui={ui}&reconnect=auto"
        return f"{protocol}://{host}:{server.port}/index.html?ui={ui}&reconnect=auto"

    monkeypatch.setattr(tj, "build_url", shipped)
    old = pv.global_theme.jupyter_backend
    try:
        viz.setup_notebook("trame")
        viz.setup_notebook("trame")  # a second set-up does not wrap twice
    finally:
        pv.set_jupyter_backend(old)
    server = type("Server", (), {"port": 40123})()
    assert tj.build_url(server, ui="P_1") == (
        "http://localhost:40123/index.html?ui=P_1&reconnect=auto"
        "&sessionURL=ws%3A%2F%2Flocalhost%3A40123%2Fws"
    )
    assert "wss%3A%2F%2Fh%3A40123%2Fws" in tj.build_url(server, host="h", protocol="https")
    proxied = tj.build_url(server, ui="P_1", server_proxy_enabled=True, server_proxy_prefix="/p/")
    assert proxied == "/p/40123/index.html?ui=P_1&reconnect=auto"  # relative: left alone
