"""Write the stage notebooks from the cell sources below (outputs empty).

The notebooks are committed; this script is how they are kept consistent. Run it after editing
a notebook's cells here: ``.venv/bin/python tools/make_notebooks.py``.

Cell kinds:

* a plain string: a code cell, written without outputs;
* ``fig(source)``: the notebook's main figure (tagged ``figure``; ``tools/notebook_figures.py``
  saves its image as ``out/figures/<notebook>.png``);
* ``check(source, expected)``: a cell marked ``# NBVAL_CHECK_OUTPUT`` whose stored output is
  ``expected`` (the only stored output in the notebooks): nbval compares the new output with it.
  Use it only for lines that must hold, such as the paper's orderings.
* ``md(text)``: a markdown cell between code cells.
"""

from pathlib import Path

import nbformat

HERE = Path(__file__).resolve().parents[1] / "notebooks"

NOTEBOOKS = {}


class Cell:
    def __init__(self, source, *, kind="code", tags=(), expected=None):
        self.source, self.kind, self.tags, self.expected = source, kind, tuple(tags), expected


def fig(source):
    return Cell(source, tags=("figure",))


def check(source, expected):
    if not source.startswith("# NBVAL_CHECK_OUTPUT"):
        source = "# NBVAL_CHECK_OUTPUT\n" + source
    return Cell(source, expected=expected)


def md(text):
    return Cell(text, kind="markdown")


def notebook(name, title, *cells):
    NOTEBOOKS[name] = (title, cells)


# ------------------------------------------------------------------------------------------------

notebook(
    "00_quick_start",
    "# 00 · Quick start\nThe whole pipeline on the bundled model: load, field, layers, a picture.\n"
    "Parameters first; everything below calls `curvelab` and `curvelab.viz`.",
    "# Parameters\nMODEL = '../data/ring_genus1.tet'\nUP = '+z'\nMETHOD = 'geodesic'\nLAYER_HEIGHT = 1.0",
    "from curvelab import viz\nfrom curvelab.io import load_model\nfrom curvelab.pipeline import SliceParams, slice_model\n\nviz.setup_notebook()",
    "mesh = load_model(MODEL, up=UP)\nmesh.stats()",
    "result = slice_model(mesh, SliceParams(method=METHOD, layer_height=LAYER_HEIGHT))\n"
    "print(len(result.layers), 'layers;', result.timings)",
    fig("viz.plot_layers(viz.layers_polydata(result.layers), up=mesh.up, color='layer').show()"),
    "viz.plot_thickness_histogram(result.layers);",
)

notebook(
    "01_mesh_and_base",
    "# 01 · Mesh and base\nRead a real tetrahedral model, look at its statistics and validation findings, "
    "and choose the base (the heat sources on the platform). Kitten: AIM@SHAPE 'Kitten - merged' "
    "(ter Haar and Veltkamp, SMI 2007).",
    "# Parameters\nMODEL = '../../shared/data/kitten_tet.mesh'\nUP = '+y'\nBASE_TOL = 0.5  # mm",
    "from curvelab import viz\nfrom curvelab.io import load_model\nfrom curvelab.tetmesh import find_base\n\nviz.setup_notebook()",
    "mesh = load_model(MODEL, up=UP)\nprint(mesh.findings or 'no findings')\nmesh.stats()",
    "base = find_base(mesh, BASE_TOL)\nprint(len(base), 'base vertices within', BASE_TOL, 'mm of the platform')",
    fig("viz.show_mesh(mesh, base).show()"),
    "# Move the slider: base vertices within that distance of the platform\n"
    "viz.base_slider(mesh, BASE_TOL)",
)

notebook(
    "02_heat_field",
    "# 02 · Heat-geodesic field\nThe heat method from the base (Crane et al. 2013) on the tet mesh, its unit "
    "direction field H, and the geodesic distance. The check that matters: a distance from the base "
    "is never shorter than the height above it.",
    "# Parameters\nMODEL = '../../shared/data/kitten_tet.mesh'\nUP = '+y'\nT_FACTOR = 2.0",
    "from curvelab import viz\nfrom curvelab.field import FieldSolver\nfrom curvelab.io import load_model\n"
    "from curvelab.tetmesh import find_base\n\nviz.setup_notebook()",
    "mesh = load_model(MODEL, up=UP)\nsolver = FieldSolver(mesh, find_base(mesh), t_factor=T_FACTOR)\n"
    "field = solver.field()\nprint(f'heat time step t = {solver.t:.2f} mm^2, phi max = {field.phi.max():.1f} mm')",
    "viz.plot_distance_vs_height(mesh, field);",
    fig("viz.show_field(mesh, field, scalars='phi').show()"),
)

notebook(
    "03_rbf_weight_field",
    "# 03 · RBF weight field\nThe weight `R` (paper §2.2–2.3) multiplies the heat direction before the "
    "Poisson solve, so the local layer thickness is about `dF / R`. It is a multiquadric interpolant of "
    "values `f_k` at `N_B` centres inside the part (constant-augmented: equal values give a uniform "
    "weight, i.e. the geodesic field), clamped to the range that keeps the thickness within "
    "[h_min, h_max]. Move the sliders: `N_B` takes the first centres of a fixed pool, one slider per "
    "centre value.",
    "# Parameters\nMODEL = '../data/ring_genus1.tet'  # bundled; kitten: '../../shared/data/kitten_tet.mesh', UP = '+y'\n"
    "UP = '+z'\nN_B = 4  # active centres, 1..10\n"
    "VALUES = [1.8, 0.7, 1.3, 0.8, 1.5, 1.0, 0.6, 1.2, 0.9, 1.1]  # f_k per centre (1 everywhere: geodesic)\n"
    "EPS = 10.0  # multiquadric shape parameter on bbox-diagonal coordinates (see curvelab.rbf)\n"
    "LAYER_HEIGHT = 0.5  # dF, mm, in [h_min, h_max] = [0.1, 0.9]; R is clamped to [dF/h_max, dF/h_min]",
    "from curvelab import viz\nfrom curvelab.field import FieldSolver\nfrom curvelab.io import load_model\n"
    "from curvelab.layers import layer_values, slice_field\n"
    "from curvelab.rbf import RBFDesign, RBFParams, uniform_design, weight_field\n"
    "from curvelab.tetmesh import find_base\n\nviz.setup_notebook()",
    "mesh = load_model(MODEL, up=UP)\npool = uniform_design(mesh, 10, eps=EPS)  # 10 candidate centres (tet centroids)\n"
    "params = RBFParams(layer_height=LAYER_HEIGHT)\n"
    "print(f'clamp range R in [{params.r_min:.2f}, {params.r_max:.2f}]')\npool.centres.round(1)",
    "# N_B and the centre values: the weight field on a cut through the part, centres in red\n"
    "plotter, controls = viz.rbf_browser(mesh, pool.centres, VALUES, n_centres=N_B, params=params, eps=EPS)\n"
    "controls",
    fig("plotter.show()"),
    md(
        "The cells below use the parameters (not the sliders): the weighted field against the geodesic "
        "one, sliced at the same `dF`."
    ),
    "design = RBFDesign(centres=pool.centres[:N_B], values=VALUES[:N_B], eps=EPS)\n"
    "solver = FieldSolver(mesh, find_base(mesh))\ngeodesic = solver.field()\n"
    "rbf = solver.field(weight_field(mesh, design, params))\n"
    "geo_layers = slice_field(mesh, geodesic.phi, layer_values(geodesic.phi, LAYER_HEIGHT), grad=geodesic.grad)\n"
    "rbf_layers = slice_field(mesh, rbf.phi, layer_values(rbf.phi, LAYER_HEIGHT), grad=rbf.grad)\n"
    "print(len(geo_layers), 'geodesic layers,', len(rbf_layers), 'RBF layers')",
    "viz.compare_layers([geo_layers, rbf_layers], ['geodesic', f'RBF, N_B = {N_B}'], up=mesh.up).show()",
    "viz.plot_thickness_histogram(rbf_layers);",
)

notebook(
    "04_layers",
    "# 04 · Curved layers and their metrics\nMarching tetrahedra on the geodesic field, then the "
    "manufacturability metrics of paper §2.5 on the remeshed layers: shape index S_V and curvedness C_V "
    "per vertex (a vertex is high-risk when S_V < 0.2 and C_V > 4, Eq. 8), the volumetric error H_V "
    "between adjacent layers, overhang V_O and the local thickness. Scroll through the layers, switch the "
    "colouring and move the two risk thresholds.",
    "# Parameters\nMODEL = '../data/ring_genus1.tet'  # bundled; kitten: '../../shared/data/kitten_tet.mesh', UP = '+y' (slow)\n"
    "UP = '+z'\nMETHOD = 'geodesic'  # or 'planar'\nLAYER_HEIGHT = 0.8  # mm\n"
    "REMESH = True  # isotropic remeshing before curvature (DESIGN 'Remeshing'); False: faster, noisier C_V",
    "from curvelab import viz\nfrom curvelab.io import load_model\nfrom curvelab.metrics import MetricParams, evaluate_layers\n"
    "from curvelab.pipeline import SliceParams, slice_model\n\nviz.setup_notebook()",
    "mesh = load_model(MODEL, up=UP)\nresult = slice_model(mesh, SliceParams(method=METHOD, layer_height=LAYER_HEIGHT))\n"
    "print(len(result.layers), 'layers', result.thickness_stats())",
    "metrics = evaluate_layers(mesh, result.field, result.layers, MetricParams(remesh=REMESH))\nmetrics.totals()",
    "# layer slider, colouring (S_V, C_V, thickness) and the risk thresholds; black: high-risk vertices\n"
    "plotter, controls = viz.metrics_browser(metrics, scalars='S_V', mesh=mesh)\ncontrols",
    fig("plotter.show()"),
    "viz.plot_layer_metrics(metrics);",
    "viz.plot_risk_thresholds(metrics);",
    "viz.plot_thickness_histogram(result.layers);",
)

notebook(
    "05_optimization",
    "# 05 · Optimisation\nA small seeded NSGA-II run (paper §3.1) over RBF designs on a coarse model: "
    "N_B, centre locations and values; objectives total VE and V_U (the fast in-loop estimates, "
    "normalised by the geodesic field); constraints V_O and the thickness range. The run is "
    "reproducible (SEED). Larger budgets: POP_SIZE, N_GEN; RERANK > 0 re-scores the best Pareto designs "
    "with the full metric.",
    "# Parameters\nMODEL = '../data/ring_genus1.tet'\nUP = '+z'\nNB = (2, 6)  # N_B range searched\n"
    "POP_SIZE = 12\nN_GEN = 6\nSEED = 0\nLAYER_HEIGHT = 0.5  # dF, mm\nWORKERS = 1\n"
    "RERANK = 0  # > 0: re-score that many Pareto designs with the full metric (slow)",
    "from curvelab import viz\nfrom curvelab.io import load_model\nfrom curvelab.layers import layer_values, slice_field\n"
    "from curvelab.optimize import OptimizeParams, optimize_rbf\nfrom curvelab.pipeline import SliceParams, slice_model\n"
    "from curvelab.rbf import RBFParams\n\nviz.setup_notebook()",
    "mesh = load_model(MODEL, up=UP)\n"
    "params = OptimizeParams(rbf=RBFParams(layer_height=LAYER_HEIGHT), nb=NB, pop_size=POP_SIZE, n_gen=N_GEN, seed=SEED)\n"
    "design, field, result = optimize_rbf(mesh, params, rerank=RERANK, workers=WORKERS, progress=False)\n"
    "print(result.n_evals, 'evaluations in', round(result.seconds, 1), 's; chosen N_B =', design.n_centres)\n"
    "print('geodesic:', result.baseline.as_dict())\nprint('chosen:  ', result.best_scores.as_dict())",
    fig("viz.plot_optimization(result);"),
    "# the chosen design's weight field (labels: centre values times the layer-budget scale)\n"
    "viz.show_weight(mesh, field.weight, design=design).show()",
    "print(design.to_json())",
    "geo_layers = slice_model(mesh, SliceParams(layer_height=LAYER_HEIGHT)).layers\n"
    "rbf_layers = slice_field(mesh, field.phi, layer_values(field.phi, LAYER_HEIGHT), grad=field.grad)\n"
    "viz.compare_layers([geo_layers, rbf_layers], ['geodesic', 'optimised RBF'], up=mesh.up, every=2).show()",
)

notebook(
    "09_paper_tables",
    "# 09 · The paper's tables\nTable 1 (Planar / Geodesic / RBF) and Table 2 (RBF by N_B range) rerun "
    "with `curvelab.tables` and shown beside the paper's values. Every number is the full metric of the "
    "sliced layers. Quick mode (default) runs coarse copies (a few thousand tets, layers measured as "
    "sliced, a GA of 8 x 3): it exercises the whole path in about a minute and its numbers are not "
    "results. `QUICK = False` is the real run (the models as stored, remeshed layers, NSGA-II 40 x 25 per "
    "N_B range: hours). Our meshes differ from the paper's, so only the orderings compare.",
    "# Parameters\nMODELS = ['kitten', 'genus2', 'genus3']\nQUICK = True  # False: the full run (hours)\nWORKERS = 1",
    "from IPython.display import Markdown\n\nfrom curvelab import viz\nfrom curvelab.tables import run_tables\n\n"
    "viz.setup_notebook()",
    "result = run_tables(MODELS, quick=QUICK, workers=WORKERS, progress=False)\nprint(result['mode'], 'mode')",
    "Markdown(viz.tables_beside_paper(result))",
    fig("viz.plot_tables(result);"),
    md(
        "The orderings that must hold — Geodesic beats Planar on overhang and volumetric error — are "
        "checked by nbval (this cell's output is compared with the stored one; with other `MODELS` the "
        "comparison fails by design):"
    ),
    check(
        "print(viz.table_orderings(result, 'geodesic_vs_planar'))",
        "Kitten: Geodesic V_O < Planar V_O: True\nKitten: Geodesic VE < Planar VE: True\n"
        "2-genus: Geodesic V_O < Planar V_O: True\n2-genus: Geodesic VE < Planar VE: True\n"
        "3-genus: Geodesic V_O < Planar V_O: True\n3-genus: Geodesic VE < Planar VE: True\n",
    ),
    md(
        "The RBF orderings (RBF no worse than Geodesic on V_O, better on V_U and VE; Table 2: better with "
        "more centres) are printed, not checked: in quick mode (a GA of 8 x 3 on coarse copies, scored by "
        "its estimates) they do not hold; they are what the full run is for."
    ),
    "print(viz.table_orderings(result, 'rbf_vs_geodesic'))\nprint(viz.table_orderings(result, 'nb'))",
)


def _cell(name, i, c):
    if isinstance(c, str):
        c = Cell(c)
    if c.kind == "markdown":
        cell = nbformat.v4.new_markdown_cell(c.source)
    else:
        cell = nbformat.v4.new_code_cell(c.source)
        if c.expected is not None:
            cell.execution_count = 1
            cell.outputs = [nbformat.v4.new_output("stream", name="stdout", text=c.expected)]
    if c.tags:
        cell.metadata["tags"] = list(c.tags)
    cell["id"] = f"{name[:2]}-{i:02d}"
    return cell


def main(argv=None):
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="notebooks to write (default: all), e.g. 04_layers")
    ap.add_argument("--out", default=str(HERE), help="folder (default: notebooks/)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    unknown = set(args.names) - set(NOTEBOOKS)
    if unknown:
        ap.error(f"unknown notebooks: {', '.join(sorted(unknown))}")
    for name, (title, cells) in NOTEBOOKS.items():
        if args.names and name not in args.names:
            continue
        nb = nbformat.v4.new_notebook()
        nb.metadata["kernelspec"] = {
            "name": "python3",
            "display_name": "Python 3",
            "language": "python",
        }
        nb.cells = [nbformat.v4.new_markdown_cell(title)]
        nb.cells[0]["id"] = f"{name[:2]}-00"
        nb.cells += [_cell(name, i + 1, c) for i, c in enumerate(cells)]
        nbformat.validate(nb)
        nbformat.write(nb, out / f"{name}.ipynb")
        print("wrote", out / f"{name}.ipynb")


if __name__ == "__main__":
    main()
