"""Off-screen renders of the viz scenes and plots: each writes a PNG that shows something, the
widgets redraw when moved, and the table helpers report the orderings they are given."""

from __future__ import annotations

import numpy as np
import pytest

from curvelab import viz
from curvelab.field import FieldSolver, planar_field
from curvelab.layers import layer_values, slice_field
from curvelab.metrics import MetricParams, evaluate_layers
from curvelab.rbf import RBFDesign, RBFParams, weight_field
from curvelab.tetmesh import TetMesh, find_base


def _image(png):
    import matplotlib.image as mpimg

    return mpimg.imread(str(png))[..., :3]


def _drawn_fraction(png) -> float:
    """Share of pixels that differ from the corner (background) colour."""
    im = _image(png)
    bg = im[0, 0]
    return float(np.mean(np.abs(im - bg).sum(axis=2) > 0.05))


def _assert_picture(png, least=0.01):
    assert png.is_file() and png.stat().st_size > 1000, png
    frac = _drawn_fraction(png)
    assert frac > least, f"{png.name}: only {frac:.2%} of the pixels drawn"


@pytest.fixture(scope="module")
def part(request):
    from tests.conftest import box_mesh

    V, T = box_mesh(6, 4, 8, size=(30.0, 20.0, 40.0), jitter=0.2)
    mesh = TetMesh.from_arrays(V, T, up="+z", source="box")
    solver = FieldSolver(mesh, find_base(mesh))
    field = solver.field()
    layers = slice_field(mesh, field.phi, layer_values(field.phi, 5.0), grad=field.grad)
    return mesh, solver, field, layers


@pytest.fixture(scope="module")
def metrics(part):
    """Metrics of the planar slicing of the box: flat layers, so S_V = C_V = 0 everywhere."""
    mesh = part[0]
    flat = planar_field(mesh)
    layers = slice_field(mesh, flat.phi, layer_values(flat.phi, 5.0), grad=flat.grad)
    return evaluate_layers(mesh, flat, layers, MetricParams(remesh=False))


def test_static_scenes_draw_the_part(part, tmp_path):
    mesh, _, field, layers = part
    _assert_picture(viz.render_layers(layers, tmp_path / "layers.png", up=mesh.up))
    _assert_picture(viz.save(viz.show_mesh(mesh, find_base(mesh)), tmp_path / "mesh.png"))
    _assert_picture(viz.save(viz.show_field(mesh, field, n_arrows=50), tmp_path / "field.png"))
    two = viz.compare_layers([layers, layers[::2]], ["all", "every other"], up=mesh.up)
    _assert_picture(viz.save(two, tmp_path / "compare.png"))


def test_weight_field_scene_and_its_sliders(part, tmp_path):
    mesh, _, _, _ = part
    params = RBFParams(layer_height=0.5)
    pool = mesh.centroids[[0, len(mesh.T) // 2, len(mesh.T) - 1]]
    design = RBFDesign(centres=pool, values=[1.5, 0.7, 1.0])
    R = weight_field(mesh, design, params)
    _assert_picture(viz.save(viz.show_weight(mesh, R, design=design), tmp_path / "w.png"))

    p, controls = viz.rbf_browser(mesh, pool, [1.5, 0.7, 1.0], n_centres=2, params=params)
    nb, sliders, info = controls.children[0], controls.children[1].children, controls.children[-1]
    assert nb.value == 2 and sliders[2].disabled and not sliders[1].disabled
    assert "N_B = 2" in info.value
    viz.save(p, tmp_path / "b0.png")
    _assert_picture(tmp_path / "b0.png")
    before = info.value
    sliders[0].value = 3.0  # a larger centre value: the weight's maximum grows
    assert info.value != before

    def r_max(text):
        return float(text.split(" to ")[1].split(" ")[0])

    assert r_max(info.value) > r_max(before) + 0.5
    viz.save(p, tmp_path / "b1.png")
    assert np.abs(_image(tmp_path / "b0.png") - _image(tmp_path / "b1.png")).max() > 0.1
    nb.value = 3
    assert not sliders[2].disabled and "N_B = 3" in info.value


def test_metrics_browser_marks_follow_the_thresholds(part, metrics, tmp_path):
    mesh = part[0]
    assert max(r.max_C_V for r in metrics.rows) < 1e-6
    p, controls = viz.metrics_browser(metrics, mesh=mesh)
    (k, colour), (sv, cv) = (c.children for c in controls.children[:2])
    info = controls.children[2]
    viz.save(p, tmp_path / "m.png")
    _assert_picture(tmp_path / "m.png")
    # flat layers: S_V = 0 and C_V = 0, so no vertex is high-risk at any threshold pair
    assert "all layers: 0" in info.value
    cv.value = 0.0
    sv.value = 0.5  # S_V < 0.5 holds everywhere, but C_V > 0 nowhere
    assert "all layers: 0" in info.value
    colour.value = "thickness"
    k.value = len(metrics.layers) - 1
    assert f"layer {metrics.rows[-1].index}:" in info.value
    viz.save(p, tmp_path / "m2.png")
    _assert_picture(tmp_path / "m2.png")


def test_metrics_browser_counts_with_the_thresholds(metrics):
    """Per-vertex S_V, C_V set by hand on one layer: the marks follow both sliders."""
    from dataclasses import replace

    j = len(metrics.layers) // 2
    assert not metrics.rows[j].degenerate
    n = len(metrics.layers[j].V)
    S = [np.zeros(len(lay.V)) for lay in metrics.layers]
    C = [np.zeros(len(lay.V)) for lay in metrics.layers]
    S[j] = np.where(np.arange(n) % 2 == 0, -1.0, 0.5)  # half bowl-like, half ridge-like
    C[j] = np.full(n, 10.0)
    lm = replace(metrics, shape_index=tuple(S), curvedness=tuple(C))
    _, controls = viz.metrics_browser(lm, layer=j)
    (_, _), (sv, cv) = (c.children for c in controls.children[:2])
    info = controls.children[2]
    half = (n + 1) // 2
    assert f"{half} of {n} vertices high-risk" in info.value
    sv.value = 0.6  # the ridge-like half joins
    assert f"{n} of {n} vertices high-risk" in info.value and f"all layers: {n} " in info.value
    cv.value = 12.0  # C_V = 10 is no longer curved enough
    assert f"0 of {n} vertices high-risk" in info.value


def test_layer_browser_and_base_slider_draw(part, tmp_path):
    mesh, _, _, layers = part
    p, slider = viz.layer_browser(layers)
    slider.value = 1
    _assert_picture(viz.save(p, tmp_path / "lb.png"))
    box = viz.base_slider(mesh, 0.5)
    assert "base vertices" in box.children[1].value


def test_matplotlib_figures(part, metrics, tmp_path):
    mesh, _, field, layers = part
    for name, obj in [
        ("hist", viz.plot_thickness_histogram(layers)),
        ("dist", viz.plot_distance_vs_height(mesh, field)),
        ("lm", viz.plot_layer_metrics(metrics)),
        ("risk", viz.plot_risk_thresholds(metrics)),
    ]:
        _assert_picture(viz.save(obj, tmp_path / f"{name}.png"))


def test_pareto_plot_from_front_data(tmp_path):
    data = {
        "all_VE": np.array([10.0, 9.0, 11.0, 8.5]),
        "all_VU": np.array([100.0, 90.0, 80.0, 120.0]),
        "all_feasible": np.array([True, True, False, True]),
        "pareto_VE": np.array([9.0, 8.5]),
        "pareto_VU": np.array([90.0, 120.0]),
        "pareto_feasible": np.array([True, True]),
        "chosen": 0,
        "baseline_VE": 10.0,
        "baseline_VU": 100.0,
        "source": "estimate",
    }
    ax = viz.plot_pareto(data)
    assert ax.get_legend() is not None
    _assert_picture(viz.save(ax, tmp_path / "pareto.png"))


def _result(planar, geodesic, rbf, nb):
    def row(method, t):
        return {"method": method, "V_O": t[0], "V_U": t[1], "VE": t[2], "N_B": 3}

    t2 = [row(f"rbf N_B {r}", t) for r, t in zip(("2-3", "4-6", "8-10"), nb, strict=True)]
    m = {
        "model": "Kitten",
        "tets": 100,
        "table1": [row("planar", planar), row("geodesic", geodesic), row("rbf", rbf)],
        "table2": t2,
    }
    return {"mode": "quick", "models": [m]}


def test_table_helpers_report_the_orderings_given(tmp_path):
    good = _result((435, 0, 5.9), (115, 1539, 3.4), (86, 900, 2.2),
                   [(102, 979, 2.3), (98, 941, 2.29), (86, 900, 2.11)])  # fmt: skip
    assert viz.table_orderings(good) == (
        "Kitten: Geodesic V_O < Planar V_O: True\nKitten: Geodesic VE < Planar VE: True"
    )
    assert "False" not in viz.table_orderings(good, "rbf_vs_geodesic")
    assert viz.table_orderings(good, "nb").count("True") == 2
    bad = _result((100, 0, 3.0), (115, 1539, 3.4), (120, 1600, 2.2),
                  [(1, 900, 2.0), (1, 950, 2.5), (1, 940, 2.1)])  # fmt: skip
    assert viz.table_orderings(bad).count("False") == 2
    assert viz.table_orderings(bad, "rbf_vs_geodesic").splitlines() == [
        "Kitten: RBF V_O <= Geodesic V_O: False",
        "Kitten: RBF V_U < Geodesic V_U: False",
        "Kitten: RBF VE < Geodesic VE: True",
    ]
    assert "False" in viz.table_orderings(bad, "nb")
    with pytest.raises(ValueError, match="which"):
        viz.table_orderings(good, "nonsense")
    md = viz.tables_beside_paper(good)
    assert "| Kitten | 100 | Geodesic | 115 | 1539 | 3.4 | 115 | 1539 | 3.42 |" in md
    assert "| Kitten | 8-10 | 3 | 86 | 900 | 2.1 | 86 | 900 | 2.11 |" in md
    _assert_picture(viz.save(viz.plot_tables(good), tmp_path / "tables.png"))


def _square_toolpath(side=20.0, step=1.0, height=0.3, layers=2):
    """Square perimeters stacked ``height`` apart, nozzle vertical; a travel between layers."""
    from curvelab.toolpath import Toolpath

    t = np.arange(0.0, 4 * side, step)
    u, k = t % side, (t // side).astype(int)
    x = np.select([k == 0, k == 1, k == 2, k == 3], [u, side + 0 * u, side - u, 0 * u])
    y = np.select([k == 0, k == 1, k == 2, k == 3], [0 * u, u, side + 0 * u, side - u])
    P = np.concatenate(
        [np.column_stack([x - side / 2, y - side / 2, np.full(len(t), (j + 1) * height)])
         for j in range(layers)]
    )  # fmt: skip
    n = len(P)
    travel = np.zeros(n, bool)
    travel[:: len(t)] = True
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1) * ~travel[1:]
    E = np.concatenate([[0.0], np.cumsum(seg * 0.7 * height / (np.pi * 0.875**2))])
    return Toolpath(
        points=P,
        directions=np.tile([0.0, 0.0, 1.0], (n, 1)),
        thickness=np.full(n, height),
        extrusion=E,
        layer=np.repeat(np.arange(layers), len(t)),
        island=np.zeros(n, np.int64),
        travel=travel,
    )


def test_robot_plan_figure_and_arm_browser(tmp_path):
    from curvelab.machine import default_cell, plan_robot

    plan = plan_robot(_square_toolpath(), default_cell())
    assert plan.valid, plan.problems
    _assert_picture(viz.save(viz.plot_robot_plan(plan), tmp_path / "joints.png"))
    p, controls = viz.robot_browser(plan)
    slider, info = controls.children
    viz.save(p, tmp_path / "arm0.png")
    _assert_picture(tmp_path / "arm0.png")
    before = info.value
    slider.value = slider.max  # the last sample: another pose, the whole path printed
    assert info.value != before and f"t = {plan.times[-1]:.2f} s" in info.value
    viz.save(p, tmp_path / "arm1.png")
    assert np.abs(_image(tmp_path / "arm0.png") - _image(tmp_path / "arm1.png")).max() > 0.1


def _square_geometry(side_normal=(1.0, 0.0, 0.0)):
    """Two stacked square perimeters whose layer normal P_N lies sideways (``side_normal``) and
    whose mean normal P_avg is vertical: alpha = 1 gives a vertical nozzle, beta = 1 a sideways
    one that lies in the beads printed before."""
    from curvelab.toolpath import PathGeometry

    tp = _square_toolpath()
    n = len(tp)
    return PathGeometry(
        points=tp.points,
        normals=np.tile(side_normal, (n, 1)),
        mean_normals=np.tile([0.0, 0.0, 1.0], (n, 1)),
        thickness=tp.thickness,
        layer=tp.layer,
        island=tp.island,
        travel=tp.travel,
        level=np.zeros(n, np.int64),
        loop=tp.layer.copy(),
    )


def test_nozzle_browser_follows_alpha_and_beta(tmp_path):
    from curvelab.toolpath import ToolpathParams

    geom = _square_geometry()
    p, controls = viz.nozzle_browser(geom, params=ToolpathParams(alpha=1.0, beta=0.0), layer=1)
    k, (a, b), info = controls.children[0], controls.children[1].children, controls.children[2]
    assert "median 90.0 deg" in info.value  # P_V = P_avg: vertical, 90 deg from the side normal
    _assert_picture(viz.save(p, tmp_path / "n0.png"))
    a.value, b.value = 0.0, 1.0  # P_V = P_N
    assert "median 0.0 deg" in info.value and "max 0.0 deg" in info.value
    a.value = 1.0  # equal weights: 45 deg between the two
    assert "median 45.0 deg" in info.value
    k.value = 0
    assert info.value.startswith("layer 0:")


def test_collision_browser_hits_follow_the_orientation(tmp_path):
    from curvelab.collision import PrintedPart
    from curvelab.toolpath import ToolpathParams, build_toolpath

    geom = _square_geometry()
    params = ToolpathParams(alpha=1.0, beta=0.0, travel_lift=0.0)
    part = PrintedPart(build_toolpath(geom, params), up=(0, 0, 1))
    p, controls = viz.collision_browser(geom, part, params=params)
    (a, b), info = controls.children[0].children, controls.children[1]
    assert controls.report.hits == 0 and ": 0 of" in info.value  # vertical nozzle: clear
    a.value, b.value = 0.0, 1.0  # sideways nozzle: through the beads below and the platform
    assert controls.report.hits > 0 and "worst layer" in info.value
    _assert_picture(viz.save(p, tmp_path / "c1.png"))


def test_widget_callbacks_run_on_the_thread_that_built_the_scene():
    """A callback fired from another thread (a kernel subshell) waits for the owner's event
    loop; without a running loop it runs at once."""
    import asyncio
    import threading

    seen = []

    async def kernel_like():
        cb = viz._on_main_thread(lambda: seen.append(threading.current_thread()))
        t = threading.Thread(target=cb)
        t.start()
        t.join()
        assert seen == []  # handed over, not run on the other thread
        await asyncio.sleep(0.05)

    asyncio.run(kernel_like())
    assert seen == [threading.main_thread()]
    direct = viz._on_main_thread(lambda: seen.append("direct"))
    threading.Thread(target=direct).start()
    for _ in range(100):
        if "direct" in seen:
            break
        threading.Event().wait(0.01)
    assert seen[-1] == "direct"
