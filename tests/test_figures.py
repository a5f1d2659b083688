"""The paper-figure gallery (curvelab.viz.figures) and ``curvelab figures``: sections against
the exact cut of a box, layer curves at the sliced iso-values, the Eq. 8 marks, the worst
layer of Fig. 8, print resolution and byte-stable SVG, the command's folder and its errors."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from conftest import box_mesh
from curvelab.cli import main
from curvelab.errors import InputError
from curvelab.field import planar_field
from curvelab.layers import layer_values
from curvelab.tetmesh import TetMesh
from curvelab.viz import figures as G

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")


@pytest.fixture(scope="module")
def box():
    V, T = box_mesh(6, 4, 8, size=(30.0, 20.0, 40.0))
    return TetMesh.from_arrays(V, T, up="+z", source="box")


def _tri_area(uv, tri):
    a, b, c = (uv[tri[:, i]] for i in range(3))
    d, e = b - a, c - a
    return 0.5 * np.abs(d[:, 0] * e[:, 1] - d[:, 1] * e[:, 0]).sum()


def test_section_of_a_box_is_its_exact_cross_section(box):
    # the plane x = 12.5 (between grid planes): a 20 x 40 mm rectangle
    sec = G.section(box, point_data={"z": box.V[:, 2]}, normal=(1, 0, 0), origin=(12.5, 10, 20))
    assert _tri_area(sec["uv"], sec["tri"]) == pytest.approx(800.0, rel=1e-9)
    assert sec["uv"][:, 0].min() == pytest.approx(-10.0) and sec["uv"][:, 0].max() == pytest.approx(
        10.0
    )
    assert sec["uv"][:, 1].min() == pytest.approx(0.0) and sec["uv"][:, 1].max() == pytest.approx(
        40.0
    )
    # a linear function is interpolated exactly: z on the cut is the height coordinate
    np.testing.assert_allclose(sec["point"]["z"], sec["uv"][:, 1], atol=1e-9)


def test_section_that_misses_the_part_is_an_input_error(box):
    with pytest.raises(InputError, match="section"):
        G.section(box, normal=(1, 0, 0), origin=(100.0, 0, 0))


def test_layer_curves_sit_at_the_sliced_iso_values(box):
    flat = planar_field(box)
    fig = G.fig_layers_section(box, {"planar": flat}, 5.0)
    ax = fig.axes[0]
    levels = layer_values(flat.phi, 5.0)
    assert f"{len(levels)} layers" in ax.get_title()
    heights = set()
    for coll in ax.collections:
        if hasattr(coll, "levels"):
            for path in coll.get_paths():
                heights.update(np.round(path.vertices[:, 1], 9))
    # planar field on a box with its floor at z = 0: layer k is the line v = its iso-value
    np.testing.assert_allclose(sorted(heights), sorted(levels), atol=1e-9)


def test_weight_field_checks_its_weight_and_places_the_centres(box):
    with pytest.raises(InputError, match="weight: expected 1152"):
        G.fig_weight_field(box, np.ones(3))
    w = np.linspace(0.5, 2.0, box.n_tets)
    centre = np.array([[15.0, 10.0, 30.0]])  # on the section through the centroid
    fig = G.fig_weight_field(box, w, centre, [1.7])
    ax = fig.axes[0]
    from matplotlib.collections import PathCollection

    pts = [c for c in ax.collections if isinstance(c, PathCollection)]
    np.testing.assert_allclose(pts[0].get_offsets()[0], [0.0, 30.0], atol=1e-9)
    assert any(t.get_text() == "C1: 1.70" for t in ax.texts)
    # the colour range is centred on R = 1 and holds the whole weight
    norm = ax.collections[0].norm
    assert norm.vcenter == 1.0 and norm.vmin <= 0.5 and norm.vmax >= 2.0


def _fake_metrics():
    """Two layers; layer 1 has three vertices with S_V < 0.2 and C_V > 4 (Eq. 8)."""
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.1]], float) * 10
    F = np.array([[0, 1, 2], [1, 3, 2]])
    lay = SimpleNamespace(V=V, F=F)
    S = [np.full(4, 0.5), np.array([0.1, -0.3, 0.19, 0.5])]
    C = [np.zeros(4), np.array([5.0, 9.0, 4.5, 9.0])]
    rows = [SimpleNamespace(index=7, H_K=0), SimpleNamespace(index=8, H_K=3)]
    params = SimpleNamespace(sv_max=0.2, cv_min=4.0)
    return SimpleNamespace(rows=rows, layers=[lay, lay], shape_index=S, curvedness=C, params=params)


def test_layer_risk_marks_the_eq8_vertices_of_the_riskiest_layer():
    fig = G.fig_layer_risk(_fake_metrics())
    assert "Layer 8" in fig._suptitle.get_text()
    labels = [t.get_text() for ax in fig.axes for lg in [ax.get_legend()] if lg for t in lg.texts]
    assert labels == ["high risk (3)", "high risk (3)"]
    with pytest.raises(InputError, match="layer: 5"):
        G.fig_layer_risk(_fake_metrics(), layer=5)


def _fake_toolpath(kinds, alpha, beta):
    n = len(kinds)
    t = np.linspace(0, 2 * np.pi, n)
    P = np.column_stack([np.cos(t), np.sin(t), np.repeat([0.0, 1.0], n // 2)]) * 10
    D = np.tile([0.0, 0.0, 1.0], (n, 1))
    tp = SimpleNamespace(points=P, directions=D, layer=np.repeat([0, 1], n // 2))
    kind = np.asarray(kinds, dtype=np.int8)
    coll = SimpleNamespace(kind=kind, hit=kind > 0, hits=int((kind > 0).sum()))
    return SimpleNamespace(
        toolpath=tp, collision=coll, overhang=SimpleNamespace(violations=2), alpha=alpha, beta=beta
    )


def test_nozzle_figure_draws_the_layer_with_the_most_hits():
    # layer 0: one hit; layer 1: three (cone, holder, platform)
    before = _fake_toolpath([1, 0, 0, 0, 1, 2, 3, 0], 0.0, 1.0)
    after = _fake_toolpath([0, 0, 0, 0, 0, 2, 0, 0], 0.35, 0.65)
    fig = G.fig_nozzle_vectors(before, after)
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert "layer 1: 3 of 4 points hit" in titles[0] and "alpha 0.00" in titles[0]
    assert "layer 1: 1 of 4 points hit" in titles[1] and "alpha 0.35" in titles[1]
    with pytest.raises(InputError, match="layer: 5"):
        G.fig_nozzle_vectors(before, after, layer=5)


def _tables():
    t2 = [
        {"method": "rbf N_B 1-4", "V_U": 100.0, "VE": 50.0},
        {"method": "rbf N_B 5-8", "V_U": 80.0, "VE": 45.0},
    ]
    return {"mode": "quick", "models": [{"model": "Made-up", "table1": [], "table2": t2}]}


def test_table2_bars_are_ratios_to_the_first_range():
    fig = G.fig_table2(_tables())
    ours = [p.get_height() for p in fig.axes[0].patches[:2]]
    np.testing.assert_allclose(ours, [1.0, 0.8])
    np.testing.assert_allclose([p.get_height() for p in fig.axes[1].patches[:2]], [1.0, 0.9])
    with pytest.raises(InputError, match="Table 2"):
        G.fig_table2({"models": [{"model": "x", "table2": []}]})


def test_save_figure_writes_print_resolution_and_stable_svg(tmp_path, box):
    import matplotlib.image as mpimg

    sizes = {}
    for dpi in (100, 200):
        fig = G.fig_layers_section(box, {"planar": planar_field(box)}, 5.0)
        png, svg = G.save_figure(fig, tmp_path / str(dpi), "f", dpi=dpi)
        sizes[dpi] = mpimg.imread(png).shape[1]
        assert svg.read_text().lstrip().startswith("<?xml")
    assert sizes[200] / sizes[100] == pytest.approx(2.0, rel=0.02)
    fig = G.fig_layers_section(box, {"planar": planar_field(box)}, 5.0)
    (again,) = G.save_figure(fig, tmp_path / "again", "f", formats=("svg",), dpi=200)
    assert again.read_bytes() == (tmp_path / "200" / "f.svg").read_bytes()
    with pytest.raises(InputError, match="formats"):
        G.save_figure(fig, tmp_path, "f", formats=("gif",))
    with pytest.raises(InputError, match="dpi"):
        G.save_figure(fig, tmp_path, "f", dpi=10)


def test_gallery_says_what_it_skipped(tmp_path, box):
    out = G.gallery(tmp_path, mesh=box, geodesic=planar_field(box), layer_height=5.0, dpi=60)
    assert sorted(p.name for p in out["fig12_layers_section"]) == [
        "fig12_layers_section.png",
        "fig12_layers_section.svg",
    ]
    assert set(out["skipped"]) == set(G.FIGURES) - {"fig12_layers_section"}


@pytest.fixture(scope="module")
def ring_run(tmp_path_factory):
    from pathlib import Path

    root = tmp_path_factory.mktemp("figs")
    model = Path(__file__).resolve().parents[1] / "data" / "ring_genus1.tet"
    run = root / "run"
    rc = main(["slice", str(model), "--layer-height", "8", "--out", str(run)])
    assert rc == 0
    return root, run


def test_figures_command_writes_the_gallery_folder(ring_run, capsys):
    root, run = ring_run
    out = root / "figs"
    rc = main(["figures", str(run), "--metric-layers", "3", "--dpi", "60", "--out", str(out)])
    assert rc == 0
    names = sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
    assert names == [
        f"{stem}.{ext}"
        for stem in ("fig08_nozzle_vectors", "fig11_layer_risk", "fig12_layers_section")
        for ext in ("png", "svg")
    ]
    text = capsys.readouterr().out
    assert "fig10_weight_field: skipped (no RBF field given)" in text
    assert "3 figures ->" in text
    # written by curvelab as a figures folder: a second run replaces it
    rc = main(["figures", str(run), "--no-toolpath", "--metric-layers", "2", "--formats", "png",
               "--dpi", "60", "--out", str(out)])  # fmt: skip
    assert rc == 0
    assert sorted(p.suffix for p in out.iterdir() if not p.name.startswith(".")) == [".png"] * 2


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--formats", "png,gif"], "--formats"),
        (["--dpi", "5"], "--dpi"),
        (["--metric-layers", "0"], "--metric-layers"),
        (["--tables", "."], "no tables.json"),
        (["--rbf", "."], "run folder"),
    ],
)
def test_figures_command_refuses_bad_options(ring_run, capsys, extra, message):
    root, run = ring_run
    out = root / "refused"
    rc = main(["figures", str(run), "--no-toolpath", *extra, "--out", str(out)])
    assert rc != 0
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_layer_difference_panel_shows_the_shift_between_two_fields(box):
    flat = planar_field(box)
    shifted = SimpleNamespace(phi=flat.phi + 0.25)  # every layer 0.25 mm later
    fig = G.fig_layers_section(box, {"planar": flat, "shifted": shifted}, 5.0)
    assert len([ax for ax in fig.axes if ax.get_title()]) == 3
    diff = fig.axes[2].collections[-1].get_array()
    np.testing.assert_allclose(diff, 0.25, atol=1e-9)
    assert fig.axes[0].get_ylim() == fig.axes[2].get_ylim()
    fig = G.fig_layers_section(box, {"planar": flat, "shifted": shifted}, 5.0, difference=False)
    assert len([ax for ax in fig.axes if ax.get_title()]) == 2
