"""The part and its fabrication field (paper §2.1): the boundary surface with the base, the
field on a clipped view with its direction arrows, the base-tolerance slider and the
distance-against-height check.

Input: a :class:`curvelab.tetmesh.TetMesh` (``V (n,3)`` mm) and a field (``phi (n,)`` mm, per-tet
``direction (m,3)``); output: plotters, widgets, matplotlib axes.
"""

from __future__ import annotations

import numpy as np

from curvelab.viz._scene import (
    _camera_for,
    _cut_normal,
    _live,
    _on_main_thread,
    _plotter,
    _pv,
    _refresh,
    surface_polydata,
    tet_grid,
)
from curvelab.viz._style import bar_args, decorate, mpl_style

__all__ = ["show_mesh", "show_field", "base_slider", "plot_distance_vs_height"]


def show_mesh(mesh, base=None, *, plotter=None, show_edges=True):
    """The part's boundary surface, with the base (heat-source) vertices in red."""
    p = _plotter(plotter)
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
    decorate(p)
    _camera_for(p, mesh.up)
    return p


def show_field(
    mesh, field, *, scalars="phi", arrows=True, n_arrows=1500, clip=True, plotter=None, seed=0
):
    """The field on a clipped view of the part, with the unit direction field as arrows.

    ``scalars`` is ``"phi"`` (per vertex), ``"weight"`` (the RBF weight R per tet) or
    ``"height"``. With ``clip`` the half of the part facing the camera is cut away (a plane
    through the centre, containing the build direction) and the arrows are drawn in the kept
    half only, on the cut.
    """
    pv = _pv()
    p = _plotter(plotter)
    grid = tet_grid(
        mesh, {"phi": field.phi, "height": mesh.height}, {"weight": field.weight, "H": field.H}
    )
    shown = grid
    origin = mesh.V.mean(0)
    normal = _cut_normal(mesh.up)
    if clip:
        shown = grid.clip(normal=normal, origin=origin)
    p.add_mesh(
        shown,
        scalars=scalars,
        cmap="turbo",
        ambient=0.3,
        diffuse=0.7,
        show_scalar_bar=True,
        scalar_bar_args=bar_args(scalars),
    )
    if arrows:
        rng = np.random.default_rng(seed)
        cand = np.arange(mesh.n_tets)
        C = mesh.centroids
        if clip:  # tets near the cut, arrows drawn on it (just in front, towards the camera)
            h = mesh.mean_edge_length
            d = (C - origin) @ normal
            cand = cand[(d < 0) & (d > -2 * h)]
            C = C - np.outer(d - 0.3 * h, normal)
        w = mesh.volumes[cand]  # by volume: evenly spread where tets are graded
        pick = rng.choice(cand, size=min(n_arrows, len(cand)), replace=False, p=w / w.sum())
        pts = pv.PolyData(C[pick])
        pts["H"] = field.direction[pick]
        glyphs = pts.glyph(orient="H", scale=False, factor=0.03 * mesh.bbox_diagonal())
        p.add_mesh(glyphs, color="black")
    decorate(p)
    _camera_for(p, mesh.up)
    return p


def base_slider(mesh, base_tol=0.5, *, max_tol=None):
    """A slider for the base tolerance (mm) redrawing the base vertices on the part."""
    import ipywidgets as widgets

    from curvelab.tetmesh import find_base

    p = _plotter()
    p.add_mesh(surface_polydata(mesh.V, mesh.boundary_faces), color="lightsteelblue")
    decorate(p)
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
    slider.observe(_on_main_thread(lambda ch: (draw(ch["new"]), _refresh(p))), names="value")
    return widgets.VBox(
        [slider, label, p.show(return_viewer=True) if _live() else widgets.Label("")]
    )


@mpl_style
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
