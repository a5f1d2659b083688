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
    "from curvelab import pipeline, viz\nfrom curvelab.pipeline import SliceParams\n\nviz.setup_notebook()",
    "mesh = pipeline.load_model(MODEL, up=UP)\nmesh.stats()",
    "result = pipeline.slice_model(\n"
    "    mesh, SliceParams(method=METHOD, layer_height=LAYER_HEIGHT), progress=viz.notebook_progress\n)\n"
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
    "from curvelab import pipeline, viz\nfrom curvelab.tetmesh import find_base\n\nviz.setup_notebook()",
    "mesh = pipeline.load_model(MODEL, up=UP)\nprint(mesh.findings or 'no findings')\nmesh.stats()",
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
    "from curvelab import pipeline, viz\nfrom curvelab.field import FieldSolver\n"
    "from curvelab.tetmesh import find_base\n\nviz.setup_notebook()",
    "mesh = pipeline.load_model(MODEL, up=UP)\nsolver = FieldSolver(mesh, find_base(mesh), t_factor=T_FACTOR)\n"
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
    "from curvelab import pipeline, viz\nfrom curvelab.field import FieldSolver\n"
    "from curvelab.pipeline import SliceParams\n"
    "from curvelab.rbf import RBFDesign, RBFParams, uniform_design, weight_field\n\nviz.setup_notebook()",
    "mesh = pipeline.load_model(MODEL, up=UP)\npool = uniform_design(mesh, 10, eps=EPS)  # 10 candidate centres (tet centroids)\n"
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
    "geodesic = pipeline.slice_model(mesh, SliceParams(layer_height=LAYER_HEIGHT), progress=viz.notebook_progress)\n"
    "geo_layers = geodesic.layers\n"
    "rbf = FieldSolver(mesh, geodesic.field.base).field(weight_field(mesh, design, params))\n"
    "rbf_layers = pipeline.layers_of(mesh, rbf, LAYER_HEIGHT, progress=viz.notebook_progress)\n"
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
    "from curvelab import pipeline, viz\nfrom curvelab.metrics import MetricParams\n"
    "from curvelab.pipeline import SliceParams\n\nviz.setup_notebook()",
    "mesh = pipeline.load_model(MODEL, up=UP)\n"
    "result = pipeline.slice_model(\n"
    "    mesh, SliceParams(method=METHOD, layer_height=LAYER_HEIGHT), progress=viz.notebook_progress\n)\n"
    "print(len(result.layers), 'layers', result.thickness_stats())",
    "metrics = pipeline.evaluate_metrics(\n"
    "    mesh, result.field, result.layers, MetricParams(remesh=REMESH), progress=True\n)\n"
    "metrics.totals()",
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
    "from curvelab import pipeline, viz\n"
    "from curvelab.optimize import OptimizeParams, optimize_rbf\nfrom curvelab.pipeline import SliceParams\n"
    "from curvelab.rbf import RBFParams\n\nviz.setup_notebook()",
    "mesh = pipeline.load_model(MODEL, up=UP)\n"
    "params = OptimizeParams(rbf=RBFParams(layer_height=LAYER_HEIGHT), nb=NB, pop_size=POP_SIZE, n_gen=N_GEN, seed=SEED)\n"
    "design, field, result = optimize_rbf(mesh, params, rerank=RERANK, workers=WORKERS, progress=True)\n"
    "print(result.n_evals, 'evaluations in', round(result.seconds, 1), 's; chosen N_B =', design.n_centres)\n"
    "print('geodesic:', result.baseline.as_dict())\nprint('chosen:  ', result.best_scores.as_dict())",
    fig("viz.plot_optimization(result);"),
    "# the chosen design's weight field (labels: centre values times the layer-budget scale)\n"
    "viz.show_weight(mesh, field.weight, design=design).show()",
    "print(design.to_json())",
    "geo_layers = pipeline.slice_model(mesh, SliceParams(layer_height=LAYER_HEIGHT), progress=viz.notebook_progress).layers\n"
    "rbf_layers = pipeline.layers_of(mesh, field, LAYER_HEIGHT, progress=viz.notebook_progress)\n"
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
    "from curvelab import pipeline, viz\nfrom curvelab.pipeline import SliceParams\n"
    "from curvelab.toolpath import ToolpathParams, overhang_check\n\nviz.setup_notebook()",
    "mesh = pipeline.load_model(MODEL, up=UP)\n"
    "sliced = pipeline.slice_model(mesh, SliceParams(layer_height=LAYER_HEIGHT), progress=viz.notebook_progress)\n"
    "params = ToolpathParams(line_width=LINE_WIDTH, contours=CONTOURS, alpha=ALPHA, beta=BETA)\n"
    "tp = pipeline.plan_toolpath(mesh, sliced.layers, params, collision=False, progress=viz.notebook_progress)\n"
    "print(len(tp.layers), 'layers,', len(tp.toolpath), 'toolpath points;', tp.report)\ntp.print_time",
    "# alpha, beta and the layer: nozzle vectors along the path, overhang violations in red\n"
    "plotter, controls = viz.nozzle_browser(tp, mesh=mesh)\ncontrols",
    fig("plotter.show()"),
    "plain = overhang_check(tp.layers, mesh, alpha=0.0, beta=1.0)  # the layer normals alone\n"
    "print('overhang violations: plain normals', plain.violations, '| alpha/beta', tp.overhang.violations, "
    "'of', tp.overhang.checked, 'boundary points')",
    "viz.show_toolpath(tp.toolpath, mesh=mesh, color='layer').show()",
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
    "MAX_VIOLATIONS = None  # overhang violations allowed in the search (None: those of plain normals)\n"
    "REPAIR_FIGURE = '../out/figures/07_collision_repair.png'  # Fig. 8 style before/after, written here",
    "from pathlib import Path\n\nfrom IPython.display import Image\n\nfrom curvelab import pipeline, viz\n"
    "from curvelab.collision import Nozzle\n"
    "from curvelab.pipeline import SliceParams\nfrom curvelab.toolpath import ToolpathParams\n\nviz.setup_notebook()",
    "mesh = pipeline.load_model(MODEL, up=UP)\n"
    "sliced = pipeline.slice_model(mesh, SliceParams(layer_height=LAYER_HEIGHT), progress=viz.notebook_progress)\n"
    "params = ToolpathParams(line_width=LINE_WIDTH, contours=CONTOURS, alpha=ALPHA, beta=BETA)\n"
    "tp = pipeline.plan_toolpath(mesh, sliced.layers, params, nozzle=Nozzle(), progress=viz.notebook_progress)\n"
    "print(len(tp.toolpath), 'points;', tp.nozzle)\nprint(tp.collision.hits, 'hits:', tp.collision.counts())",
    "# alpha and beta: the whole path re-checked, hits drawn, the nozzle shown at the worst layer\n"
    "plotter, controls = viz.collision_browser(tp, mesh=mesh)\ncontrols",
    fig("plotter.show()"),
    "auto = pipeline.plan_toolpath(\n"
    "    mesh, sliced.layers, params, nozzle=tp.nozzle, orient='auto', max_violations=MAX_VIOLATIONS,\n"
    "    progress=viz.notebook_progress,\n)\norient = auto.orient\n"
    "print(f'chosen alpha {orient.alpha:.3f}, beta {orient.beta:.3f}: {orient.hits} hits, '\n"
    "      f'{orient.overhang_violations} overhang violations (plain normals: {orient.baseline_violations})')",
    "viz.plot_orient_search(orient);",
    "viz.plot_collisions_per_layer({f'alpha {ALPHA}': tp.collision, f'auto alpha {orient.alpha:.3f}': auto.collision});",
    md(
        "## Per-point repair\nEvery colliding point gets the collision-free direction nearest its Eq. 12 "
        "direction within the tilt limit and the overhang rule, smoothed along the path under a turn-rate "
        "bound; a point with no free direction is reported infeasible with its cause (platform: the "
        "pedestal height that frees it; overhang rule; the part itself)."
    ),
    "fixed = pipeline.plan_toolpath(\n"
    "    mesh, sliced.layers, params, nozzle=tp.nozzle, orient='repair', progress=viz.notebook_progress\n)\n"
    "print(fixed.repair.summary())",
    "Path(REPAIR_FIGURE).parent.mkdir(parents=True, exist_ok=True)\n"
    "viz.repair_figure(fixed.repair, None, Path(REPAIR_FIGURE), mesh=mesh)\nImage(filename=REPAIR_FIGURE, width=900)",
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
    "from curvelab import pipeline, viz\n"
    "from curvelab.machine import RecordingExecutor, RobotSession, RtdeExecutor, default_cell, format_report, plan_robot\n"
    "from curvelab.pipeline import SliceParams\nfrom curvelab.toolpath import ToolpathParams\n\nviz.setup_notebook()",
    "mesh = pipeline.load_model(MODEL, up=UP)\n"
    "sliced = pipeline.slice_model(mesh, SliceParams(layer_height=LAYER_HEIGHT), progress=viz.notebook_progress)\n"
    "params = ToolpathParams(contours=CONTOURS, alpha=ALPHA, beta=BETA)\n"
    "# repaired against the cell's hot end: a tilted nozzle on the first layers would dip into the plate,\n"
    "# which makes a robot plan invalid (plan_robot(..., allow_collisions=True) plans it anyway)\n"
    "planned = pipeline.plan_toolpath(mesh, sliced.layers[:FIRST_LAYERS], params, orient='repair')\n"
    "toolpath = planned.toolpath\n"
    "print(len(toolpath), 'toolpath points in', FIRST_LAYERS, 'layers;', planned.collision.hits, 'collision points')",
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
    "N_B range: hours). Our meshes differ from the paper's, so only the orderings compare. At the end, "
    "the paper's figures (Figs. 8, 10, 11, 12 and the table bars) are written as PNG and SVG at print "
    "resolution (the same gallery as `curvelab figures`).",
    "# Parameters\nMODELS = ['kitten', 'genus2', 'genus3']\nQUICK = True  # False: the full run (hours)\nWORKERS = 1\n"
    "DATA = '../../shared/data'  # folder of the table models (kitten_tet.mesh, YogaNew_genus2.tet, ...)\n"
    "FIG_MODEL = '../data/ring_genus1.tet'  # the figures' model (bundled)\nFIG_UP = '+z'\n"
    "FIG_LAYER_HEIGHT = 0.5  # dF of Fig. 12 and the RBF field, mm\n"
    "TOOLPATH_LAYER_HEIGHT = 2.0  # mm, the slicing of Figs. 8 and 11 (coarse, for speed)\n"
    "ALPHA, BETA = 0.35, 0.65  # Fig. 8 'after' (Eq. 12; 'before' is alpha 0, beta 1)\n"
    "FIGURES_OUT = '../out/figures/gallery'  # PNG + SVG written here\nDPI = 300",
    "from IPython.display import Image, Markdown\n\nfrom curvelab import pipeline, viz\n"
    "from curvelab.optimize import OptimizeParams, optimize_rbf\nfrom curvelab.pipeline import SliceParams\n"
    "from curvelab.rbf import RBFParams\nfrom curvelab.tables import run_tables\n"
    "from curvelab.toolpath import ToolpathParams\n\nviz.setup_notebook()",
    "result = run_tables(MODELS, quick=QUICK, workers=WORKERS, data=DATA, progress=True)\nprint(result['mode'], 'mode')",
    "Markdown(viz.tables_beside_paper(result))",
    fig("viz.plot_tables(result);"),
    md(
        "The orderings that must hold are checked by nbval (this cell's output is compared with the "
        "stored one; with other `MODELS` the comparison fails by design): Geodesic beats Planar on "
        "overhang and volumetric error, RBF is no worse than Geodesic on V_O and better on V_U and "
        "VE, and Table 2's best objective is not worse with more centres. The RBF design is chosen by the full metric among the GA's best designs and is never worse "
        "than Geodesic on VE and thickness violations (else the Geodesic field is returned and said so; "
        "that fallback would fail the strict RBF lines by design)."
    ),
    check(
        "print(viz.table_orderings(result, 'geodesic_vs_planar'))\n"
        "print(viz.table_orderings(result, 'rbf_vs_geodesic'))\n"
        "print(viz.table_orderings(result, 'nb_objective'))",
        "Kitten: Geodesic V_O < Planar V_O: True\nKitten: Geodesic VE < Planar VE: True\n"
        "2-genus: Geodesic V_O < Planar V_O: True\n2-genus: Geodesic VE < Planar VE: True\n"
        "3-genus: Geodesic V_O < Planar V_O: True\n3-genus: Geodesic VE < Planar VE: True\n"
        "Kitten: RBF V_O <= Geodesic V_O: True\nKitten: RBF V_U < Geodesic V_U: True\n"
        "Kitten: RBF VE < Geodesic VE: True\n2-genus: RBF V_O <= Geodesic V_O: True\n"
        "2-genus: RBF V_U < Geodesic V_U: True\n2-genus: RBF VE < Geodesic VE: True\n"
        "3-genus: RBF V_O <= Geodesic V_O: True\n3-genus: RBF V_U < Geodesic V_U: True\n"
        "3-genus: RBF VE < Geodesic VE: True\n"
        "Kitten: best objective not worse as N_B grows: True\n"
        "2-genus: best objective not worse as N_B grows: True\n"
        "3-genus: best objective not worse as N_B grows: True\n",
    ),
    md(
        "Table 2 runs the N_B ranges nested: each range starts from the smaller range's chosen design "
        "plus zero-weight centres (the same field), and that design competes in its choice, so the best "
        "objective (the choice's own score) cannot get worse as N_B grows: checked above. V_U and VE one "
        "by one need not both fall (the choice trades them); they are printed."
    ),
    "print(viz.table_orderings(result, 'nb'))",
    md(
        "## The paper's figures\nOn the bundled ring: Fig. 8 (nozzle vectors on the layer with the most "
        "collisions, plain layer normals against `ALPHA`/`BETA`), Fig. 10 (the weight field of a small "
        "seeded GA run and its centres), Fig. 11 (S_V and C_V on the riskiest of a dozen measured layers), "
        "Fig. 12 (geodesic against RBF layers on one section) and the Table 1/2 bars of the run above. "
        "A GA of 8 x 3 moves the weights little, so the two stacks of Fig. 12 look alike (its third panel "
        "shows by how many mm the RBF layers moved); a longer run (`curvelab optimize`, then "
        "`curvelab figures RUN --rbf OPT --out DIR`) separates them."
    ),
    "mesh = pipeline.load_model(FIG_MODEL, up=FIG_UP)\n"
    "geo = pipeline.slice_model(mesh, SliceParams(layer_height=FIG_LAYER_HEIGHT), progress=viz.notebook_progress)\n"
    "opt = OptimizeParams(rbf=RBFParams(layer_height=FIG_LAYER_HEIGHT), nb=(4, 4), pop_size=8, n_gen=3, seed=0)\n"
    "design, rbf_field, _ = optimize_rbf(mesh, opt, progress=True)\n"
    "coarse = pipeline.slice_model(mesh, SliceParams(layer_height=TOOLPATH_LAYER_HEIGHT))\n"
    "sample = coarse.layers[:: max(1, len(coarse.layers) // 12)]  # a dozen layers, evenly spread\n"
    "metrics = pipeline.evaluate_metrics(mesh, coarse.field, sample, progress=True)\n"
    "before = pipeline.plan_toolpath(\n"
    "    mesh, coarse.layers, ToolpathParams(alpha=0.0, beta=1.0), progress=viz.notebook_progress\n)\n"
    "after = pipeline.plan_toolpath(\n"
    "    mesh, coarse.layers, ToolpathParams(alpha=ALPHA, beta=BETA), progress=viz.notebook_progress\n)",
    "written = viz.gallery(\n    FIGURES_OUT, mesh=mesh, geodesic=geo.field, rbf=rbf_field, layer_height=FIG_LAYER_HEIGHT,\n"
    "    design=design, metrics=metrics, toolpaths=(before, after), tables=result, dpi=DPI,\n)\n"
    "print('written to', FIGURES_OUT, ':', sorted(written.keys() - {'skipped'}))\n"
    "print('skipped:', written['skipped'] or 'none')",
    "Image(filename=f'{FIGURES_OUT}/fig08_nozzle_vectors.png', width=900)",
    "Image(filename=f'{FIGURES_OUT}/fig12_layers_section.png', width=900)",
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
