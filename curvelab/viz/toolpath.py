"""Toolpaths and nozzle orientation (paper §3.2, Eq. 12): a path as PolyData lines, the
toolpath scene, and the alpha/beta nozzle-vector browser with its overhang check.

Input: :class:`curvelab.toolpath.Toolpath` / ``PathGeometry`` (points mm, unit directions);
output: plotters and widgets.
"""

from __future__ import annotations

import numpy as np

from curvelab.viz._scene import (
    _alpha_beta_sliders,
    _camera_for,
    _frame,
    _on_main_thread,
    _plotter,
    _pv,
    _refresh,
    _replace,
    surface_polydata,
)
from curvelab.viz._style import bar_args, decorate, layer_colouring

__all__ = ["toolpath_polydata", "show_toolpath", "nozzle_browser"]


def toolpath_polydata(points, travel=None, point_data: dict | None = None):
    """A toolpath as ``pyvista.PolyData`` lines, one segment per printing move (travels left
    out when ``travel (n,)`` is given)."""
    pv = _pv()
    P = np.asarray(points, dtype=float)
    n = len(P)
    seg = np.arange(1, n)
    if travel is not None:
        seg = seg[~np.asarray(travel, bool)[1:]]
    lines = np.column_stack([np.full(len(seg), 2), seg - 1, seg]).ravel()
    poly = pv.PolyData(P, lines=lines if len(seg) else None)
    for k, v in (point_data or {}).items():
        poly.point_data[k] = v
    return poly


def show_toolpath(tp, *, layers=None, color="layer", mesh=None, plotter=None, tube=False):
    """The toolpath's printing moves coloured by ``color`` (``"layer"``, ``"thickness"`` or
    ``"extrusion"``); ``layers`` (lo, hi) keeps those layer indices only."""
    p = _plotter(plotter)
    keep = np.ones(len(tp), bool)
    if layers is not None:
        keep = (tp.layer >= layers[0]) & (tp.layer <= layers[1])
    idx = np.flatnonzero(keep)
    data = {"layer": tp.layer[idx], "thickness": tp.thickness[idx], "extrusion": tp.extrusion[idx]}
    tr = np.asarray(tp.travel, bool)[idx].copy()
    if len(idx):
        tr[1:] |= np.diff(idx) != 1  # a gap between kept points is no move
    poly = toolpath_polydata(tp.points[idx], tr, data)
    if mesh is not None:
        p.add_mesh(surface_polydata(mesh.V, mesh.boundary_faces), color="white", opacity=0.1)
    if poly.n_cells:
        shown = poly.tube(radius=0.3) if tube else poly
        if color == "layer":
            kw = layer_colouring(data["layer"])
        else:
            kw = {"scalar_bar_args": bar_args(color)}
        p.add_mesh(shown, scalars=color, cmap="viridis", line_width=2, **kw)
    up = mesh.up if mesh is not None else np.array([0, 0, 1.0])
    decorate(p)
    _camera_for(p, up)
    return p


def _arrow_glyphs(P, D, scale):
    pv = _pv()
    pts = pv.PolyData(np.asarray(P, dtype=float))
    pts["d"] = np.asarray(D, dtype=float)
    return pts.glyph(
        orient="d",
        scale=False,
        factor=scale,
        geom=pv.Arrow(shaft_radius=0.04, tip_radius=0.1, tip_length=0.3),
    )


def _unpack_result(geom, params, layers):
    """``(geometry, params, layers)`` of a ``curvelab.pipeline.ToolpathResult`` given in place
    of a PathGeometry (explicit ``params`` / ``layers`` win); a PathGeometry passes through."""
    if hasattr(geom, "geometry") and hasattr(geom, "toolpath"):
        params = geom.params if params is None else params
        layers = geom.layers if layers is None else layers
        geom = geom.geometry
    return geom, params, layers


def _layer_choices(layer_ids):
    ids = np.unique(np.asarray(layer_ids))
    return [int(i) for i in ids]


def nozzle_browser(geom, *, params=None, layer=None, layers=None, mesh=None, every=4, scale=4.0):
    """Alpha/beta sliders (Eq. 12, ``P_V = normalise(alpha P_avg + beta P_N)``) re-drawing the
    nozzle vectors along one layer's path; a layer slider picks the layer.

    Parameters
    ----------
    geom : PathGeometry (``curvelab.toolpath.plan_geometry``), or the ToolpathResult of
        ``curvelab.pipeline.plan_toolpath`` (its geometry, params and layers)
    params : ToolpathParams (initial alpha, beta)
    layer : initial layer index (default: the one with the most overhang violations when
        ``layers`` and ``mesh`` are given, else the middle one)
    layers, mesh : the layers ``geom`` was planned on and their TetMesh: the overhang check of
        the nozzle vectors at the layer boundaries (``curvelab.toolpath.overhang_check``) is
        reported for every alpha/beta, its violations drawn in red
    every : draw every ``every``-th vector; scale : arrow length, mm

    Returns
    -------
    (plotter, controls)
    """
    import ipywidgets as widgets

    from curvelab.toolpath import ToolpathParams, nozzle_directions, overhang_check

    geom, params, layers = _unpack_result(geom, params, layers)
    params = params or ToolpathParams()
    ids = _layer_choices(geom.layer)
    if not ids:
        raise ValueError("nozzle_browser: the path geometry is empty")
    start = ids[len(ids) // 2] if layer is None else int(layer)
    if layer is None and layers is not None and mesh is not None:
        # start on the layer with the most overhang violations at the initial weights
        rep0 = overhang_check(
            layers, mesh, alpha=params.alpha, beta=params.beta, mean_normal_scope=params.mean_normal
        )
        if rep0.per_layer:
            start = max(rep0.per_layer, key=rep0.per_layer.get)
            start = start if start in ids else ids[len(ids) // 2]
    p = _plotter()
    if mesh is not None:
        p.add_mesh(surface_polydata(mesh.V, mesh.boundary_faces), color="white", opacity=0.12)
    state = {}
    k_slider = widgets.SelectionSlider(
        options=ids, value=start, description="layer", continuous_update=False
    )
    a_slider, b_slider = _alpha_beta_sliders(params)
    info = widgets.HTML()

    def draw(*_):
        k = k_slider.value
        a, b = a_slider.value, b_slider.value
        m = np.flatnonzero(geom.layer == k)
        P = geom.points[m]
        if a + b <= 0:
            info.value = "alpha and beta are both 0: no direction"
            return
        D = nozzle_directions(geom.normals[m], geom.mean_normals[m], a, b)
        path = toolpath_polydata(P, geom.travel[m], {"level": geom.level[m]})
        _replace(p, state, "path", p.add_mesh(path, color="black", line_width=2, name="nz-path"))
        pick = np.arange(0, len(m), max(1, int(every)))
        _replace(
            p,
            state,
            "arrows",
            p.add_mesh(_arrow_glyphs(P[pick], D[pick], scale), color="teal", name="nz-arrows"),
        )
        tilt = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", D, geom.normals[m]), -1, 1)))
        text = (
            f"layer {k}: {len(m)} points; nozzle tilt from the layer normal "
            f"median {np.median(tilt):.1f} deg, max {tilt.max():.1f} deg"
        )
        bad = None
        if layers is not None and mesh is not None:
            rep = overhang_check(
                layers, mesh, alpha=a, beta=b, mean_normal_scope=params.mean_normal
            )
            here = rep.layer == k
            text += (
                f"; overhang check (P_V vs the outward normal > {rep.overhang_deg:g} deg): "
                f"{rep.violations} violations in all layers, {int(here.sum())} on this one"
            )
            if here.any():
                bad = p.add_points(
                    rep.points[here],
                    color="red",
                    point_size=10,
                    render_points_as_spheres=True,
                    name="nz-overhang",
                )
        if bad is None:
            p.remove_actor("nz-overhang")
        _replace(p, state, "bad", bad)
        info.value = text
        _refresh(p)

    draw()
    up = mesh.up if mesh is not None else np.array([0, 0, 1.0])
    decorate(p)
    _camera_for(p, up)
    _frame(p, geom.points[geom.layer == start], 1.6)
    for w in (k_slider, a_slider, b_slider):
        w.observe(_on_main_thread(draw), names="value")
    return p, widgets.VBox([k_slider, widgets.HBox([a_slider, b_slider]), info])
