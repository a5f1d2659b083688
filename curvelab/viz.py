"""Pictures and interactive scenes. The only module that imports pyvista / matplotlib.

Everything here imports its plotting library lazily, so ``import curvelab`` stays light and
headless. Static functions take ``png=`` to write an off-screen screenshot; the notebook helpers
return pyvista plotters (trame backend under Jupyter, static under tests).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["render_run", "layers_polydata", "plot_layers", "render_layers"]


def _pv():
    import os

    if not os.environ.get("DISPLAY"):
        # headless: EGL directly, instead of a failed X connection and a warning first
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    pv.OFF_SCREEN = True if pv.OFF_SCREEN is None else pv.OFF_SCREEN
    return pv


def layers_polydata(layers):
    """All layers in one ``pyvista.PolyData`` with point arrays ``layer`` and ``thickness``."""
    pv = _pv()
    if not layers:
        return pv.PolyData()
    offs = np.cumsum([0] + [layer.n_vertices for layer in layers])
    V = np.concatenate([layer.V for layer in layers])
    F = np.concatenate([layer.F + o for layer, o in zip(layers, offs, strict=False)])
    faces = np.hstack([np.full((len(F), 1), 3), F]).ravel()
    poly = pv.PolyData(V, faces)
    poly.point_data["layer"] = np.concatenate([np.full(layer.n_vertices, layer.index) for layer in layers])
    poly.point_data["thickness"] = np.concatenate([layer.thickness for layer in layers])
    return poly


def _camera_for(plotter, up):
    up = np.asarray(up, dtype=float)
    # look from a side direction perpendicular to up, a bit from above
    side = np.cross(up, [0.0, 0.0, 1.0]) if abs(up[2]) < 0.9 else np.cross(up, [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    view = side + 0.35 * up + 0.5 * np.cross(up, side)
    plotter.camera_position = "xy"
    plotter.camera.up = tuple(up)
    focal = np.array(plotter.camera.focal_point)
    dist = np.linalg.norm(np.array(plotter.camera.position) - focal)
    plotter.camera.position = tuple(focal + dist * view / np.linalg.norm(view))
    plotter.reset_camera()


def plot_layers(poly, *, up=(0, 0, 1), color="layer", every=1, plotter=None, window_size=(1000, 900),
                title=None, cmap="viridis"):
    """A plotter showing the layer stack coloured by ``color`` (a point array of ``poly``)."""
    pv = _pv()
    p = plotter or pv.Plotter(off_screen=True, window_size=window_size)
    if every > 1 and "layer" in poly.point_data:
        keep = (poly.point_data["layer"] % every) == 0
        poly = poly.extract_points(keep, adjacent_cells=False)
    p.add_mesh(poly, scalars=color, cmap=cmap, smooth_shading=True, show_scalar_bar=True,
               scalar_bar_args={"title": color})
    if title:
        p.add_text(title, font_size=10)
    _camera_for(p, up)
    return p


def render_layers(layers, png, *, up=(0, 0, 1), color="layer", title=None):
    """Draw layers (a list of :class:`~curvelab.layers.Layer`) to ``png`` off-screen."""
    p = plot_layers(layers_polydata(layers), up=up, color=color, title=title)
    p.screenshot(str(png))
    p.close()
    return Path(png)


def render_run(run_dir, png, *, color="layer"):
    """Draw ``layers.vtp`` of a run folder to ``png``; the view is set from its build direction."""
    import json

    pv = _pv()
    run = Path(run_dir)
    poly = pv.read(run / "layers.vtp")
    summary = json.loads((run / "summary.json").read_text())
    up = summary.get("model", {}).get("up", [0, 0, 1])
    n = summary.get("layers", {}).get("count", 0)
    title = f"{summary.get('model', {}).get('source', '')}: {summary.get('method')} - {n} layers"
    every = max(1, n // 60)  # keep individual layers visible in a dense stack
    p = plot_layers(poly, up=up, color=color, every=every, title=title)
    p.screenshot(str(png))
    p.close()
    return Path(png)
