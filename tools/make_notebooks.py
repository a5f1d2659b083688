"""Write the stage notebooks from the cell sources below (outputs empty).

The notebooks are committed; this script is how they are kept consistent. Run it after editing
a notebook's cells here: ``.venv/bin/python tools/make_notebooks.py``.
"""

from pathlib import Path

import nbformat

HERE = Path(__file__).resolve().parents[1] / "notebooks"

NOTEBOOKS = {}


def notebook(name, title, *cells):
    NOTEBOOKS[name] = (title, cells)


notebook(
    "00_quick_start",
    "# 00 · Quick start\nThe whole pipeline on the bundled model: load, field, layers, a picture.\n"
    "Parameters first; everything below calls `curvelab` and `curvelab.viz`.",
    "# Parameters\nMODEL = '../data/ring_genus1.tet'\nUP = '+z'\nMETHOD = 'geodesic'\nLAYER_HEIGHT = 1.0",
    "from curvelab import viz\nfrom curvelab.io import load_model\nfrom curvelab.pipeline import SliceParams, slice_model\n\nviz.setup_notebook()",
    "mesh = load_model(MODEL, up=UP)\nmesh.stats()",
    "result = slice_model(mesh, SliceParams(method=METHOD, layer_height=LAYER_HEIGHT))\n"
    "print(len(result.layers), 'layers;', result.timings)",
    "viz.plot_layers(viz.layers_polydata(result.layers), up=mesh.up, color='layer').show()",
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
    "viz.show_mesh(mesh, base).show()",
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
    "viz.show_field(mesh, field, scalars='phi').show()",
)

notebook(
    "04_layers",
    "# 04 · Curved layers\nMarching tetrahedra on the geodesic field; scroll through the layers coloured "
    "by local thickness (distance to the previous layer).",
    "# Parameters\nMODEL = '../../shared/data/kitten_tet.mesh'\nUP = '+y'\nLAYER_HEIGHT = 0.5",
    "from curvelab import viz\nfrom curvelab.io import load_model\nfrom curvelab.pipeline import SliceParams, slice_model\n\nviz.setup_notebook()",
    "mesh = load_model(MODEL, up=UP)\nresult = slice_model(mesh, SliceParams(layer_height=LAYER_HEIGHT))\n"
    "print(len(result.layers), 'layers', result.thickness_stats())",
    "plotter, slider = viz.layer_browser(result.layers, scalars='thickness')\nslider",
    "plotter.show()",
    "viz.plot_thickness_histogram(result.layers);",
)


def main():
    HERE.mkdir(exist_ok=True)
    for name, (title, cells) in NOTEBOOKS.items():
        nb = nbformat.v4.new_notebook()
        nb.metadata["kernelspec"] = {
            "name": "python3",
            "display_name": "Python 3",
            "language": "python",
        }
        nb.cells = [nbformat.v4.new_markdown_cell(title)] + [
            nbformat.v4.new_code_cell(c) for c in cells
        ]
        for i, c in enumerate(nb.cells):
            c["id"] = f"{name[:2]}-{i:02d}"
        nbformat.write(nb, HERE / f"{name}.ipynb")
        print("wrote", HERE / f"{name}.ipynb")


if __name__ == "__main__":
    main()
