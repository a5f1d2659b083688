"""Layer stacks (paper §2.4): one PolyData for a stack, static renders, side-by-side stacks,
a layer slider, the thickness histogram and per-layer curves.

Input: lists of :class:`curvelab.layers.Layer` (``V (n,3)`` mm, ``thickness (n,)`` mm) or a run
folder (``layers.vtp`` and ``summary.json``); output: plotters, PNGs, matplotlib axes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from curvelab.viz._scene import (
    _camera_for,
    _on_main_thread,
    _plotter,
    _pv,
    surface_polydata,
)
from curvelab.viz._style import (
    TEXT_SIZE,
    bar_args,
    decorate,
    layer_colouring,
    mpl_style,
    scalar_title,
    subsample_note,
)

__all__ = [
    "layers_polydata",
    "plot_layers",
    "render_layers",
    "render_run",
    "run_scene",
    "compare_layers",
    "layer_browser",
    "plot_thickness_histogram",
    "plot_layer_curves",
]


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


def _colouring(poly, color, title=None) -> dict:
    """``add_mesh`` keywords for colouring ``poly`` by its point array ``color``: integer ticks
    over every layer for ``"layer"``, else a bar titled with the unit."""
    if color == "layer" and "layer" in poly.point_data:
        return layer_colouring(poly.point_data["layer"], title=title)
    vals = np.asarray(poly.point_data[color], dtype=float) if poly.n_points else np.zeros(1)
    # 1st to 99th percentile: a few slivers at a layer's rim would take the whole range
    clim = (float(np.nanpercentile(vals, 1)), float(np.nanpercentile(vals, 99)))
    return {"clim": clim, "scalar_bar_args": bar_args(color, title=title)}


def _every_nth_layer(poly, every: int):
    """``poly`` keeping the layers whose index is a multiple of ``every``, and the note that
    says so in the picture ("" when all are kept)."""
    if every <= 1 or "layer" not in poly.point_data or not poly.n_points:
        return poly, ""
    ids = poly.point_data["layer"]
    note = subsample_note(every, len(np.unique(ids)))
    return poly.extract_points(ids % every == 0, adjacent_cells=False), note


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
    """A plotter showing the layer stack coloured by ``color`` (a point array of ``poly``).

    Parameters
    ----------
    poly : pyvista.PolyData of :func:`layers_polydata` (point arrays ``layer``, ``thickness``)
    up : (3,) build direction, the camera's up
    color : ``"layer"`` (integer ticks over all layers) or ``"thickness"`` (mm)
    every : draw only every ``every``-th layer; the picture then says so
    title : text at the top left
    """
    p = plotter or _plotter(window_size=window_size, off_screen=True)
    kw = _colouring(poly, color)  # the colour range spans every layer, drawn or not
    poly, note = _every_nth_layer(poly, every)
    p.add_mesh(poly, scalars=color, cmap=cmap, smooth_shading=True, show_scalar_bar=True, **kw)
    if title:
        p.add_text(title, font_size=TEXT_SIZE, name="title")
    if note:
        p.add_text(note, position="lower_left", font_size=TEXT_SIZE - 2, name="note")
    decorate(p)
    _camera_for(p, up)
    return p


_RENDER_TITLES = {"layer": "{n} layers in print order", "thickness": "local layer thickness"}


def render_layers(layers, png, *, up=(0, 0, 1), color="layer", title=None):
    """Draw layers (a list of :class:`~curvelab.layers.Layer`) to ``png`` off-screen."""
    if title is None:
        title = _RENDER_TITLES.get(color, color).format(n=len(layers))
    p = plot_layers(layers_polydata(layers), up=up, color=color, title=title)
    p.screenshot(str(png))
    p.close()
    return Path(png)


def run_scene(run_dir, *, color="layer", every=1, window_size=(1000, 900)):
    """A plotter showing ``layers.vtp`` of a run folder, viewed from its build direction.

    The title names the model, the field and what the colour shows (``color``: ``"layer"`` or
    ``"thickness"``); ``every`` > 1 draws only every ``every``-th layer and says so.
    """
    import json

    pv = _pv()
    run = Path(run_dir)
    poly = pv.read(run / "layers.vtp")
    summary = json.loads((run / "summary.json").read_text())
    model = summary.get("model", {})
    up = model.get("up", [0, 0, 1])
    n = summary.get("layers", {}).get("count", 0)
    what = _RENDER_TITLES.get(color, color).format(n=n)
    title = f"{model.get('source', '')}, {summary.get('method')} field: {what}"
    if color != "layer":
        title += f" ({n} layers)"
    return plot_layers(poly, up=up, color=color, every=every, title=title, window_size=window_size)


def render_run(run_dir, png, *, color="layer", every=1):
    """Draw ``layers.vtp`` of a run folder to ``png`` off-screen (:func:`run_scene`)."""
    p = run_scene(run_dir, color=color, every=every)
    p.screenshot(str(png))
    p.close()
    return Path(png)


def compare_layers(
    stacks,
    titles=None,
    *,
    up=(0, 0, 1),
    color="thickness",
    every=1,
    window_size=(1400, 650),
    clim=None,
    cmap="viridis",
):
    """Layer stacks side by side (linked cameras), e.g. geodesic against RBF.

    ``stacks`` is a list of lists of :class:`~curvelab.layers.Layer`; ``titles`` names each
    (its method, shown above it and in its colour-bar title); ``color`` a point array of
    :func:`layers_polydata` (``"thickness"`` or ``"layer"``); one colour range for all.
    """
    n = len(stacks)
    p = _plotter(shape=(1, n), window_size=window_size)
    polys = [layers_polydata(s) for s in stacks]
    labels = list(titles) if titles else [f"stack {i + 1}" for i in range(n)]
    if clim is None and color != "layer":
        vals = np.concatenate([q.point_data[color] for q in polys if q.n_points])
        clim = (float(np.nanpercentile(vals, 1)), float(np.nanpercentile(vals, 99)))
    ids = np.concatenate([q.point_data["layer"] for q in polys if q.n_points] or [[0]])
    for i, (poly, stack, label) in enumerate(zip(polys, stacks, labels, strict=True)):
        p.subplot(0, i)
        # pyvista merges bars of one title, so each stack's bar is named after its method
        if color == "layer":
            kw = layer_colouring(ids, title=f"{label}\nlayer ({len(np.unique(ids))} layers)")
        else:
            kw = {
                "clim": clim,
                "scalar_bar_args": bar_args(color, title=f"{label}\n{scalar_title(color)}"),
            }
        poly, note = _every_nth_layer(poly, every)
        if poly.n_points:
            p.add_mesh(poly, scalars=color, cmap=cmap, smooth_shading=True, **kw)
        head = f"{label}: {len(stack)} layers" + (f" ({note})" if note else "")
        p.add_text(head, font_size=TEXT_SIZE)
        decorate(p)
        _camera_for(p, up)
    p.link_views()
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

    p = _plotter()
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
            scalar_bar_args=bar_args(scalars),
        )
        ids = (marks or {}).get(k)
        if ids is not None and len(ids):
            state["marks"] = p.add_points(
                layer.V[ids], color="black", point_size=9, render_points_as_spheres=True
            )
        p.add_text(
            f"layer {layer.index} of {len(layers)} (phi = {layer.value:.2f} mm)",
            name="title",
            font_size=TEXT_SIZE,
        )

    slider = widgets.IntSlider(
        value=len(layers) // 2,
        min=0,
        max=max(len(layers) - 1, 0),
        description="layer",
        continuous_update=False,
    )
    decorate(p)
    if layers:
        draw(slider.value)
        up = layers[slider.value].normals.mean(0)
        _camera_for(p, up / max(np.linalg.norm(up), 1e-12))

    def on_change(change):
        draw(change["new"])
        p.render()

    slider.observe(_on_main_thread(on_change), names="value")
    return p, slider


@mpl_style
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


@mpl_style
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
