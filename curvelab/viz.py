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
    poly.point_data["layer"] = np.concatenate(
        [np.full(layer.n_vertices, layer.index) for layer in layers]
    )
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


def plot_layers(
    poly,
    *,
    up=(0, 0, 1),
    color="layer",
    every=1,
    plotter=None,
    window_size=(1000, 900),
    title=None,
    cmap="viridis",
):
    """A plotter showing the layer stack coloured by ``color`` (a point array of ``poly``)."""
    pv = _pv()
    p = plotter or pv.Plotter(off_screen=True, window_size=window_size)
    if every > 1 and "layer" in poly.point_data:
        keep = (poly.point_data["layer"] % every) == 0
        poly = poly.extract_points(keep, adjacent_cells=False)
    p.add_mesh(
        poly,
        scalars=color,
        cmap=cmap,
        smooth_shading=True,
        show_scalar_bar=True,
        scalar_bar_args={"title": color},
    )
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


# ---------------------------------------------------------------------------------------------
# Notebook scenes: trame backend when run live in Jupyter, static PNGs under tests (nbval).

__all__ += [
    "setup_notebook",
    "tet_grid",
    "surface_polydata",
    "show_mesh",
    "show_field",
    "layer_browser",
    "plot_thickness_histogram",
    "plot_layer_curves",
    "save",
]


def setup_notebook(backend: str | None = None) -> str:
    """Pick pyvista's Jupyter backend: ``trame`` live, ``static`` under tests or when asked.

    ``CURVELAB_NOTEBOOK_BACKEND`` overrides (the test command sets it to ``static``).
    """
    import os

    pv = _pv()
    backend = backend or os.environ.get("CURVELAB_NOTEBOOK_BACKEND") or "trame"
    try:
        pv.set_jupyter_backend(backend)
    except Exception:  # trame pieces missing: fall back rather than fail the notebook
        backend = "static"
        pv.set_jupyter_backend(backend)
    pv.global_theme.window_size = [900, 700]
    return backend


def tet_grid(mesh, point_data: dict | None = None, cell_data: dict | None = None):
    """The tet mesh as a ``pyvista.UnstructuredGrid`` with optional arrays."""
    pv = _pv()
    cells = np.hstack([np.full((mesh.n_tets, 1), 4), mesh.T]).ravel()
    celltypes = np.full(mesh.n_tets, 10, dtype=np.uint8)  # VTK_TETRA
    grid = pv.UnstructuredGrid(cells, celltypes, mesh.V)
    for k, v in (point_data or {}).items():
        grid.point_data[k] = v
    for k, v in (cell_data or {}).items():
        grid.cell_data[k] = v
    return grid


def surface_polydata(V, F, point_data: dict | None = None):
    pv = _pv()
    poly = pv.PolyData(np.asarray(V, float), np.hstack([np.full((len(F), 1), 3), F]).ravel())
    for k, v in (point_data or {}).items():
        poly.point_data[k] = v
    return poly


def show_mesh(mesh, base=None, *, plotter=None, show_edges=True):
    """The part's boundary surface, with the base (heat-source) vertices in red."""
    pv = _pv()
    p = plotter or pv.Plotter()
    sv = mesh.boundary_faces
    p.add_mesh(
        surface_polydata(mesh.V, sv),
        color="lightsteelblue",
        show_edges=show_edges,
        edge_color="gray",
        opacity=1.0,
    )
    if base is not None and len(base):
        p.add_points(mesh.V[base], color="red", point_size=8, render_points_as_spheres=True)
    _camera_for(p, mesh.up)
    return p


def show_field(
    mesh, field, *, scalars="phi", arrows=True, n_arrows=1500, clip=True, plotter=None, seed=0
):
    """The field on a clipped view of the part, with the unit direction field as arrows.

    ``scalars`` is ``"phi"`` (per vertex), ``"weight"`` (the RBF weight R per tet) or
    ``"height"``.
    """
    pv = _pv()
    p = plotter or pv.Plotter()
    grid = tet_grid(
        mesh, {"phi": field.phi, "height": mesh.height}, {"weight": field.weight, "H": field.H}
    )
    shown = grid
    if clip:
        side = np.cross(mesh.up, [0, 0, 1.0]) if abs(mesh.up[2]) < 0.9 else np.array([1.0, 0, 0])
        shown = grid.clip(normal=side / np.linalg.norm(side), origin=mesh.V.mean(0), crinkle=True)
    p.add_mesh(
        shown,
        scalars=scalars,
        cmap="turbo",
        show_scalar_bar=True,
        scalar_bar_args={"title": scalars},
    )
    if arrows:
        rng = np.random.default_rng(seed)
        pick = rng.choice(mesh.n_tets, size=min(n_arrows, mesh.n_tets), replace=False)
        pts = pv.PolyData(mesh.centroids[pick])
        pts["H"] = field.direction[pick]
        glyphs = pts.glyph(orient="H", scale=False, factor=0.03 * mesh.bbox_diagonal())
        p.add_mesh(glyphs, color="black")
    _camera_for(p, mesh.up)
    return p


def layer_browser(
    layers,
    *,
    scalars="thickness",
    data: dict | None = None,
    marks: dict | None = None,
    clim=None,
    context=None,
):
    """An ipywidgets slider scrolling through the layers, coloured by ``scalars``.

    ``data`` maps a scalar name to a list of per-layer per-vertex arrays (e.g. ``"S_V"``);
    ``marks`` maps a layer index to vertex ids drawn as black points (e.g. high-risk vertices).
    Returns ``(plotter, slider)``; under the static backend the plotter shows the current layer.
    """
    import ipywidgets as widgets

    pv = _pv()
    p = pv.Plotter()
    if context is not None:
        p.add_mesh(context, color="white", opacity=0.15)
    state = {}

    def arrays(k):
        if data and scalars in data:
            return data[scalars][k]
        return layers[k].thickness

    if clim is None:
        allv = np.concatenate([arrays(k) for k in range(len(layers))]) if layers else np.zeros(1)
        clim = (float(np.nanpercentile(allv, 1)), float(np.nanpercentile(allv, 99)))

    def draw(k):
        layer = layers[k]
        poly = surface_polydata(layer.V, layer.F, {scalars: arrays(k)})
        for name in ("layer", "marks"):
            if name in state:
                p.remove_actor(state.pop(name))
        state["layer"] = p.add_mesh(
            poly,
            scalars=scalars,
            cmap="coolwarm",
            clim=clim,
            show_scalar_bar=True,
            scalar_bar_args={"title": scalars},
        )
        ids = (marks or {}).get(k)
        if ids is not None and len(ids):
            state["marks"] = p.add_points(
                layer.V[ids], color="black", point_size=9, render_points_as_spheres=True
            )
        p.add_text(f"layer {layer.index}  (phi = {layer.value:.2f})", name="title", font_size=10)

    slider = widgets.IntSlider(
        value=len(layers) // 2,
        min=0,
        max=max(len(layers) - 1, 0),
        description="layer",
        continuous_update=False,
    )
    if layers:
        draw(slider.value)
        up = layers[slider.value].normals.mean(0)
        _camera_for(p, up / max(np.linalg.norm(up), 1e-12))

    def on_change(change):
        draw(change["new"])
        p.render()

    slider.observe(on_change, names="value")
    return p, slider


def plot_thickness_histogram(layers, *, h_min=0.1, h_max=0.9, ax=None):
    """Histogram of the local layer thickness with the allowed range marked."""
    import matplotlib.pyplot as plt

    th = np.concatenate([layer.thickness for layer in layers]) if layers else np.zeros(0)
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3.5))
    ax.hist(th, bins=80, color="steelblue")
    for x in (h_min, h_max):
        ax.axvline(x, color="crimson", ls="--")
    ax.set_xlabel("local thickness (mm)")
    ax.set_ylabel("layer vertices")
    out = np.mean((th < h_min) | (th > h_max)) if len(th) else 0.0
    ax.set_title(f"{len(layers)} layers, {out:.1%} of points outside [{h_min}, {h_max}] mm")
    return ax


def plot_layer_curves(rows, columns, *, ax=None, title=None):
    """Per-layer curves: ``rows`` a list of dicts (one per layer), ``columns`` the keys to plot."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(7, 3.5))
    idx = [r.get("index", i) for i, r in enumerate(rows)]
    for c in columns:
        ax.plot(idx, [r[c] for r in rows], label=c)
    ax.set_xlabel("layer")
    ax.legend()
    if title:
        ax.set_title(title)
    return ax


def save(obj, png):
    """Save a pyvista plotter or a matplotlib axes/figure to ``png`` (off-screen)."""
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    if hasattr(obj, "screenshot"):
        obj.screenshot(str(png))
    else:
        fig = obj.figure if hasattr(obj, "figure") else obj
        fig.savefig(png, dpi=110, bbox_inches="tight")
    return png


__all__ += ["base_slider", "plot_distance_vs_height"]


def base_slider(mesh, base_tol=0.5, *, max_tol=None):
    """A slider for the base tolerance (mm) redrawing the base vertices on the part."""
    import ipywidgets as widgets

    from curvelab.tetmesh import find_base

    pv = _pv()
    p = pv.Plotter()
    p.add_mesh(surface_polydata(mesh.V, mesh.boundary_faces), color="lightsteelblue")
    _camera_for(p, mesh.up)
    state = {}
    label = widgets.Label()

    def draw(tol):
        if "pts" in state:
            p.remove_actor(state.pop("pts"))
        base = find_base(mesh, tol)
        state["pts"] = p.add_points(
            mesh.V[base], color="red", point_size=8, render_points_as_spheres=True
        )
        label.value = f"{len(base)} base vertices within {tol:.2f} mm"

    max_tol = max_tol or max(5 * base_tol, 0.05 * float(mesh.height.max()))
    slider = widgets.FloatSlider(
        value=base_tol,
        min=0.0,
        max=max_tol,
        step=max_tol / 100,
        description="base tol",
        continuous_update=False,
    )
    draw(base_tol)
    slider.observe(lambda ch: (draw(ch["new"]), p.render()), names="value")
    return widgets.VBox(
        [slider, label, p.show(return_viewer=True) if _live() else widgets.Label("")]
    )


def _live() -> bool:
    pv = _pv()
    return pv.global_theme.jupyter_backend not in ("static", "none", None)


def plot_distance_vs_height(mesh, field, *, ax=None):
    """Geodesic distance against height per vertex: no point may lie far below the diagonal."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(5, 5))
    h = mesh.height
    ax.scatter(h, field.phi, s=1, alpha=0.3)
    top = max(h.max(), field.phi.max())
    ax.plot([0, top], [0, top], color="crimson", lw=1, label="phi = height")
    tol = 2 * mesh.mean_edge_length
    below = np.mean(field.phi < h - tol)
    ax.set_xlabel("height above platform (mm)")
    ax.set_ylabel(f"{field.method} field phi (mm)")
    ax.set_title(f"{below:.2%} of vertices more than {tol:.1f} mm below their height")
    ax.legend()
    return ax
