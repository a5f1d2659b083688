"""The RBF weight field (paper §2.2-2.3): the per-tet weight ``R (m,)`` (dimensionless) on a
clipped view with its centres, and sliders for the number of centres and their values.
"""

from __future__ import annotations

import numpy as np

from curvelab.viz._scene import (
    _camera_for,
    _cut_normal,
    _on_main_thread,
    _plotter,
    _pv,
    _refresh,
    _replace,
    surface_polydata,
    tet_grid,
)
from curvelab.viz._style import bar_args, decorate

__all__ = ["show_weight", "rbf_browser"]


def _weight_actors(p, mesh, weight, centres, values, *, clim, clip, state):
    pv = _pv()
    grid = tet_grid(mesh, cell_data={"R": np.asarray(weight, dtype=float)})
    shown = grid
    if clip:
        # cut away the half facing the camera, so the weight inside the part shows
        shown = grid.clip(normal=_cut_normal(mesh.up), origin=mesh.V.mean(0))
    _replace(
        p,
        state,
        "field",
        p.add_mesh(
            shown,
            scalars="R",
            cmap="RdYlBu_r",
            clim=clim,
            log_scale=clim[0] > 0,
            ambient=0.4,
            diffuse=0.6,
            show_scalar_bar=True,
            scalar_bar_args=bar_args("R"),
            name="weight-field",
        ),
    )
    _replace(
        p,
        state,
        "context",
        p.add_mesh(
            surface_polydata(mesh.V, mesh.boundary_faces),
            color="white",
            opacity=0.12,
            name="weight-context",
        ),
    )
    if centres is not None and len(centres):
        pts = pv.PolyData(np.asarray(centres, dtype=float))
        labels = [f"C{i + 1}" for i in range(len(pts.points))]
        if values is not None:
            labels = [f"C{i + 1}: {v:.2f}" for i, v in enumerate(np.asarray(values))]
        _replace(
            p,
            state,
            "centres",
            p.add_point_labels(
                pts,
                labels,
                point_color="crimson",
                point_size=14,
                render_points_as_spheres=True,
                font_size=12,
                shape_opacity=0.6,
                always_visible=True,
                name="weight-centres",
            ),
        )
    else:
        _replace(p, state, "centres", None)


def _log_clim(w, least: float = 2.0):
    """A colour range symmetric about 1 on a log scale that holds ``w`` (at least 1/2..2)."""
    w = np.asarray(w, dtype=float)
    c = max(least, float(np.max(w)), 1.0 / max(float(np.min(w)), 1e-12))
    return (1.0 / c, c)


def show_weight(
    mesh, weight, centres=None, values=None, *, design=None, clip=True, plotter=None, clim=None
):
    """The per-tet RBF weight ``R (m,)`` on a clipped view of the part, with the centres.

    Parameters
    ----------
    mesh : TetMesh
    weight : (m,) per-tet weight (``curvelab.rbf.weight_field`` or ``Field.weight``)
    centres : (k,3) RBF centres, mm, drawn as red points labelled with ``values`` (k,)
    design : RBFDesign, optional: its centres, labelled with their values times its
        ``scale`` (the weight the field really has there, before clamping)
    clim : (lo, hi) colour range (default: log-symmetric about 1, at least 1/2..2)
    """
    if design is not None:
        centres, values = design.centres, np.asarray(design.values) * design.scale
    p = _plotter(plotter)
    w = np.asarray(weight, dtype=float)
    clim = clim or _log_clim(w)
    _weight_actors(p, mesh, w, centres, values, clim=clim, clip=clip, state={})
    decorate(p)
    _camera_for(p, mesh.up)
    return p


def rbf_browser(mesh, centres, values=None, *, n_centres=None, params=None, eps=10.0, clip=True):
    """Sliders for the number of centres N_B and each centre value, redrawing the weight R.

    Parameters
    ----------
    mesh : TetMesh
    centres : (K,3) pool of centre positions, mm; the first ``N_B`` are active
    values : (K,) initial centre values (default 1: the geodesic field)
    n_centres : initial N_B (default K)
    params : RBFParams (clamp range, allowed N_B); eps : multiquadric shape parameter

    Returns
    -------
    (plotter, controls): an ipywidgets box with the N_B slider, one log slider per centre
    value within the clamp range (inactive ones disabled) and a line with the weight's range;
    the plotter shows the weight field (one colour range, set from the initial values) and the
    active centres.
    """
    import ipywidgets as widgets

    from curvelab.rbf import RBFDesign, RBFParams, weight_field

    params = params or RBFParams()
    C = np.asarray(centres, dtype=float).reshape(-1, 3)
    K = min(len(C), params.nb_max)
    C = C[:K]
    f0 = np.ones(K) if values is None else np.asarray(values, dtype=float).reshape(-1)[:K]
    if len(f0) < K:
        f0 = np.concatenate([f0, np.ones(K - len(f0))])
    f0 = np.clip(f0, params.r_min, params.r_max)
    nb0 = K if n_centres is None else int(np.clip(n_centres, max(1, params.nb_min), K))
    p = _plotter()
    state = {}
    info = widgets.HTML()
    clim = _log_clim(f0)
    lo, hi = np.log10(params.r_min), np.log10(params.r_max)
    wide = {"layout": widgets.Layout(width="100%"), "style": {"description_width": "initial"}}
    nb = widgets.IntSlider(
        value=nb0,
        min=max(1, params.nb_min),
        max=K,
        description="N_B (active centres)",
        continuous_update=False,
        **wide,
    )
    sliders = [
        widgets.FloatLogSlider(
            value=float(v),
            base=10,
            min=lo,
            max=hi,
            step=(hi - lo) / 100,
            description=f"f{i + 1} (C{i + 1})",
            continuous_update=False,
            readout_format=".2f",
            **wide,
        )
        for i, v in enumerate(f0)
    ]

    def draw(*_):
        k = nb.value
        for i, s in enumerate(sliders):
            s.disabled = i >= k
        vals = np.array([s.value for s in sliders[:k]])
        design = RBFDesign(centres=C[:k], values=vals, eps=eps)
        R = weight_field(mesh, design, params, check_inside=False)
        raw = weight_field(mesh, design, params, check_inside=False, raw=True)
        _weight_actors(p, mesh, R, C[:k], vals, clim=clim, clip=clip, state=state)
        clamped = float(np.mean((raw < params.r_min) | (raw > params.r_max)))
        info.value = (
            f"N_B = {k}: R from {R.min():.2f} to {R.max():.2f} (clamped to "
            f"[{params.r_min:.2f}, {params.r_max:.2f}] in {clamped:.1%} of the tets); "
            f"local layer thickness about dF / R = {params.layer_height / R.max():.2f} to "
            f"{params.layer_height / R.min():.2f} mm"
        )
        _refresh(p)

    draw()
    decorate(p)
    _camera_for(p, mesh.up)
    draw_main = _on_main_thread(draw)
    nb.observe(draw_main, names="value")
    for s in sliders:
        s.observe(draw_main, names="value")
    # two columns of full-width sliders (five per row left each a bare handle with no track)
    values_grid = widgets.GridBox(
        sliders,
        layout=widgets.Layout(
            grid_template_columns="repeat(2, minmax(0, 1fr))", grid_gap="2px 24px", width="100%"
        ),
    )
    return p, widgets.VBox([nb, values_grid, info], layout=widgets.Layout(width="100%"))
