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
    fig("viz.show_field(mesh, field, scalars='phi', n_arrows=800).show()"),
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
    "06_toolpath",
    "# 06 · Toolpath and nozzle orientation\nParallel contours on each remeshed layer (paper §3.2: exact "
    "surface geodesic distance from the layer boundary, iso-lines one line width apart, joined into one "
    "path per island) and the nozzle vectors of Eq. 12, `P_V = normalise(alpha * P_avg + beta * P_N)` "
    "(P_N the layer normal, P_avg the layer's mean normal). Move alpha and beta: the vectors are redrawn "
    "and checked against the overhang criterion at the layer boundaries (red: violations).",
    "# Parameters\nMODEL = '../data/ring_genus1.tet'\nUP = '+z'\nLAYER_HEIGHT = 1.5  # mm (coarse, for speed)\n"
    "CONTOURS = 2  # g parallel contours per island (paper: 5)\nLINE_WIDTH = 1.0  # mm\n"
    "ALPHA, BETA = 0.35, 0.65  # Eq. 12 (paper, kitten)",
    "from curvelab import viz\nfrom curvelab.io import load_model\nfrom curvelab.pipeline import SliceParams, slice_model\n"
    "from curvelab.remesh import remesh_layers\n"
    "from curvelab.toolpath import ToolpathParams, build_toolpath, overhang_check, plan_geometry, print_time\n\n"
    "viz.setup_notebook()",
    "mesh = load_model(MODEL, up=UP)\nresult = slice_model(mesh, SliceParams(layer_height=LAYER_HEIGHT))\n"
    "layers, degenerate = remesh_layers(result.layers, LINE_WIDTH)\n"
    "params = ToolpathParams(line_width=LINE_WIDTH, contours=CONTOURS, alpha=ALPHA, beta=BETA)\n"
    "geom, report = plan_geometry(layers, params)\ntoolpath = build_toolpath(geom, params)\n"
    "print(len(layers), 'layers,', len(toolpath), 'toolpath points;', report)\nprint_time(toolpath, params)",
    "# alpha, beta and the layer: nozzle vectors along the path, overhang violations in red\n"
    "plotter, controls = viz.nozzle_browser(geom, params=params, layers=layers, mesh=mesh)\ncontrols",
    fig("plotter.show()"),
    "plain = overhang_check(layers, mesh, alpha=0.0, beta=1.0)\n"
    "blended = overhang_check(layers, mesh, alpha=ALPHA, beta=BETA)\n"
    "print('overhang violations: plain normals', plain.violations, '| alpha/beta', blended.violations, "
    "'of', blended.checked, 'boundary points')",
    "viz.show_toolpath(toolpath, mesh=mesh, color='layer').show()",
)

notebook(
    "07_collision",
    "# 07 · Collision\nThe nozzle (flat tip, cone, cylindrical holder) placed at every toolpath point and tested "
    "against what is printed before it (`curvelab.collision`): orange where the cone gouges, red where the "
    "holder collides, blue on the platform. Move alpha/beta to see the hits change (each move re-checks "
    "the whole path: a few seconds); below, the automatic search for alpha (beta = 1 - alpha) with the "
    "fewest hits under the overhang criterion.",
    "# Parameters\nMODEL = '../data/ring_genus1.tet'\nUP = '+z'\nLAYER_HEIGHT = 1.5  # mm (coarse, for speed)\n"
    "CONTOURS = 2\nLINE_WIDTH = 1.0  # mm\nALPHA, BETA = 0.35, 0.65\n"
    "MAX_VIOLATIONS = None  # overhang violations allowed in the search (None: those of plain normals)",
    "from curvelab import viz\nfrom curvelab.collision import Nozzle, PrintedPart, auto_orient, check_collisions\n"
    "from curvelab.io import load_model\nfrom curvelab.pipeline import SliceParams, slice_model\n"
    "from curvelab.remesh import remesh_layers\nfrom curvelab.toolpath import ToolpathParams, build_toolpath, plan_geometry\n\n"
    "viz.setup_notebook()",
    "mesh = load_model(MODEL, up=UP)\nresult = slice_model(mesh, SliceParams(layer_height=LAYER_HEIGHT))\n"
    "layers, degenerate = remesh_layers(result.layers, LINE_WIDTH)\n"
    "params = ToolpathParams(line_width=LINE_WIDTH, contours=CONTOURS, alpha=ALPHA, beta=BETA)\n"
    "geom, report = plan_geometry(layers, params)\nnozzle = Nozzle()\n"
    "part = PrintedPart(build_toolpath(geom, params), up=mesh.up)\nprint(len(geom), 'points;', nozzle)",
    "# alpha and beta: the whole path re-checked, hits drawn, the nozzle shown at the worst layer\n"
    "plotter, controls = viz.collision_browser(geom, part, nozzle, params=params, mesh=mesh, layers=layers)\n"
    "controls",
    fig("plotter.show()"),
    "orient = auto_orient(geom, nozzle, layers=layers, mesh=mesh, params=params, part=part, "
    "max_violations=MAX_VIOLATIONS)\n"
    "print(f'chosen alpha {orient.alpha:.3f}, beta {orient.beta:.3f}: {orient.hits} hits, '\n"
    "      f'{orient.overhang_violations} overhang violations (plain normals: {orient.baseline_violations})')",
    "viz.plot_orient_search(orient);",
    "given = check_collisions(build_toolpath(geom, params), part, nozzle)\n"
    "viz.plot_collisions_per_layer({f'alpha {ALPHA}': given, f'auto alpha {orient.alpha:.3f}': orient.report});",
)

notebook(
    "08_robot",
    "# 08 · Robot\nThe UR5 cell holding the workpiece under a fixed nozzle (paper §4.1): plan the first layers' "
    "toolpath for the default cell (psi about the nozzle axis and the IK branch chosen along the path, a "
    "dense servo trajectory timed from the feed rate), validate it, and rehearse the run on a recording "
    "executor — nothing moves. A real run needs both `ROBOT_HOST` and `LIVE = True` (and a valid plan); "
    "it moves the robot.",
    "# Parameters\nMODEL = '../data/ring_genus1.tet'\nUP = '+z'\nLAYER_HEIGHT = 1.5  # mm\n"
    "FIRST_LAYERS = 3  # layers planned (a short demonstration path)\nCONTOURS = 2\nALPHA, BETA = 0.35, 0.65\n"
    "ROBOT_HOST = None  # controller address (RTDE port 30004), e.g. '192.168.1.10'\n"
    "LIVE = False  # True and a ROBOT_HOST: the robot really moves",
    "from curvelab import viz\nfrom curvelab.io import load_model\n"
    "from curvelab.machine import RecordingExecutor, RobotSession, RtdeExecutor, default_cell, format_report, plan_robot\n"
    "from curvelab.pipeline import SliceParams, slice_model\nfrom curvelab.remesh import remesh_layers\n"
    "from curvelab.toolpath import ToolpathParams, plan_toolpath\n\nviz.setup_notebook()",
    "mesh = load_model(MODEL, up=UP)\nresult = slice_model(mesh, SliceParams(layer_height=LAYER_HEIGHT))\n"
    "layers, degenerate = remesh_layers(result.layers[:FIRST_LAYERS])\n"
    "toolpath = plan_toolpath(layers, ToolpathParams(contours=CONTOURS, alpha=ALPHA, beta=BETA))\n"
    "print(len(toolpath), 'toolpath points in', FIRST_LAYERS, 'layers')",
    "cell = default_cell()\nplan = plan_robot(toolpath, cell, up=mesh.up)\nprint(format_report(plan.report))",
    fig("viz.plot_robot_plan(plan);"),
    "# the time slider moves the arm along the plan (base frame, mm)\nplotter, controls = viz.robot_browser(plan)\ncontrols",
    "plotter.show()",
    "# rehearsal: the whole run sent to a recording executor (nothing moves)\n"
    "rehearsal = RobotSession(plan, RecordingExecutor(plan.start_q), live=True).run()\nrehearsal.summary()",
    "# the real run: only with LIVE = True and a ROBOT_HOST (RobotSession refuses an invalid plan)\n"
    "executor = RtdeExecutor.from_cell(ROBOT_HOST, cell).connect(control=True) if LIVE else None\n"
    "live_log = RobotSession(plan, executor, live=True).run() if LIVE else None\n"
    "executor.close() if LIVE else print('dry run only: set ROBOT_HOST and LIVE = True to move the robot')",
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
        "more centres) are printed, not checked: in quick mode (a GA of 8 x 3 on coarse copies) they are "
        "not reliable — some hold, some do not, and small margins move when the optimiser is tuned. "
        "They are what the full run (`QUICK = False`) is for."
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
