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

pytest.importorskip("pyvista")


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
