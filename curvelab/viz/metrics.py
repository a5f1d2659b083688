"""Layer metrics (paper §2.5): a layer browser coloured by S_V, C_V (both dimensionless) or
thickness (mm) with the high-risk vertices of Eq. 8 marked, the per-layer metric curves and the
risk-threshold sweep.

Input: a :class:`curvelab.metrics.LayerMetrics`; output: plotters, widgets, matplotlib figures.
"""

from __future__ import annotations

import numpy as np

from curvelab.viz._scene import (
    _camera_for,
    _frame,
    _on_main_thread,
    _plotter,
    _refresh,
    _replace,
    surface_polydata,
)
from curvelab.viz._style import TEXT_SIZE, bar_args, decorate, mpl_style

__all__ = ["metrics_browser", "plot_layer_metrics", "plot_risk_thresholds"]

_METRIC_CMAPS = {"S_V": "coolwarm", "C_V": "magma", "thickness": "viridis"}


def _metric_arrays(lm, name):
    if name == "S_V":
        return list(lm.shape_index)
    if name == "C_V":
        return list(lm.curvedness)
    return [np.asarray(lay.thickness, dtype=float) for lay in lm.layers]


def _risk_marks(lm, k, sv_max, cv_min):
    if lm.rows[k].degenerate:
        return np.zeros(len(lm.layers[k].V), dtype=bool)
    S, C = np.asarray(lm.shape_index[k]), np.asarray(lm.curvedness[k])
    with np.errstate(invalid="ignore"):
        return np.isfinite(S) & np.isfinite(C) & (S < sv_max) & (C > cv_min)


def _metric_clims(lm) -> dict:
    """One colour range per colouring, fixed for the whole browser: S_V over [-1, 1],
    thickness 0..h_max mm, C_V 0..its 99th percentile (at least twice the threshold)."""
    prm = lm.params
    clims = {"S_V": (-1.0, 1.0), "thickness": (0.0, max(prm.h_max, 1e-3))}
    allc = np.concatenate([np.asarray(c, float) for c in lm.curvedness])
    allc = allc[np.isfinite(allc)]
    clims["C_V"] = (0.0, float(max(np.percentile(allc, 99), 2 * prm.cv_min)) if len(allc) else 1.0)
    return clims


def _metric_controls(lm, scalars: str, layer: int):
    """The layer slider, the colouring buttons and the two Eq. 8 threshold sliders."""
    import ipywidgets as widgets

    prm = lm.params
    k_slider = widgets.IntSlider(
        value=int(layer), min=0, max=len(lm.layers) - 1, description="layer",
        continuous_update=False,
    )  # fmt: skip
    which = widgets.ToggleButtons(
        options=["S_V", "C_V", "thickness"], value=scalars, description="colour"
    )
    sv = widgets.FloatSlider(
        value=prm.sv_max, min=-1.0, max=1.0, step=0.05, description="S_V <", continuous_update=False
    )
    cv = widgets.FloatSlider(
        value=prm.cv_min,
        min=0.0,
        max=max(20.0, 3 * prm.cv_min),
        step=0.25,
        description="C_V >",
        continuous_update=False,
    )
    return k_slider, which, sv, cv


def _metric_info(lm, k: int, n_marked: int, sv_max: float, cv_min: float) -> str:
    """The count line under the metric browser (HTML)."""
    prm, row = lm.params, lm.rows[k]
    total = sum(int(_risk_marks(lm, j, sv_max, cv_min).sum()) for j in range(len(lm.layers)))
    return (
        f"layer {row.index}: {n_marked} of {len(lm.layers[k].V)} vertices high-risk at "
        f"S_V &lt; {sv_max:.2f} and C_V &gt; {cv_min:.2f}; all layers: {total} "
        f"(at the metric's S_V &lt; {prm.sv_max}, C_V &gt; {prm.cv_min}: V_U = {lm.V_U}); "
        f"max C_V on this layer {row.max_C_V:.1f}, H_V {row.H_V:.1f} mm^3"
        + (" <b>(degenerate layer)</b>" if row.degenerate else "")
    )


def metrics_browser(lm, *, scalars="S_V", layer=None, mesh=None, up=None):
    """Scroll through the measured layers coloured by S_V, C_V or thickness, with the
    high-risk vertices (``S_V < sv_max and C_V > cv_min``, Eq. 8) marked in black.

    Parameters
    ----------
    lm : curvelab.metrics.LayerMetrics (its remeshed layers and per-vertex S_V, C_V)
    scalars : initial colouring, "S_V", "C_V" or "thickness"
    layer : initial layer position (default: the layer with the most high-risk vertices)
    mesh : TetMesh, optional, drawn faintly around the layer
    up : camera up (default ``mesh.up`` or +z)

    Returns
    -------
    (plotter, controls): controls hold the layer slider, the colouring, the two risk-threshold
    sliders (defaults: the metric's own thresholds) and a line with the counts.
    """
    import ipywidgets as widgets

    if len(lm.layers) == 0:
        raise ValueError("metrics_browser: the metrics hold no layers")
    p = _plotter()
    if mesh is not None:
        p.add_mesh(surface_polydata(mesh.V, mesh.boundary_faces), color="white", opacity=0.12)
    up = np.asarray(up if up is not None else (mesh.up if mesh is not None else (0, 0, 1.0)))
    state = {}
    if layer is None:
        layer = int(np.argmax([r.H_K for r in lm.rows]))
    clims = _metric_clims(lm)
    k_slider, which, sv, cv = _metric_controls(lm, scalars, layer)
    info = widgets.HTML()

    def draw(*_):
        k, name = k_slider.value, which.value
        lay = lm.layers[k]
        vals = np.asarray(_metric_arrays(lm, name)[k], dtype=float)
        layer_actor = p.add_mesh(
            surface_polydata(lay.V, lay.F, {name: vals}),
            scalars=name,
            cmap=_METRIC_CMAPS[name],
            clim=clims[name],
            name="metric-layer",
            show_scalar_bar=True,
            scalar_bar_args=bar_args(name),
            nan_color="lightgray",
        )
        _replace(p, state, "layer", layer_actor)
        marks = _risk_marks(lm, k, sv.value, cv.value)
        pts = None
        if marks.any():
            pts = p.add_points(
                lay.V[marks],
                color="black",
                point_size=8,
                render_points_as_spheres=True,
                name="metric-risk",
            )
        else:
            p.remove_actor("metric-risk")
        _replace(p, state, "marks", pts)
        row = lm.rows[k]
        p.add_text(
            f"layer {row.index} (phi = {row.value:.1f} mm): {int(marks.sum())} high-risk vertices",
            name="metric-title",
            font_size=TEXT_SIZE,
        )
        info.value = _metric_info(lm, k, int(marks.sum()), sv.value, cv.value)
        _refresh(p)

    draw()
    decorate(p)
    _camera_for(p, up / max(np.linalg.norm(up), 1e-12))
    # frame the first layer shown (with some of the part around it); later moves keep the view
    _frame(p, lm.layers[k_slider.value].V, 2.2)
    for w in (k_slider, which, sv, cv):
        w.observe(_on_main_thread(draw), names="value")
    return p, widgets.VBox([widgets.HBox([k_slider, which]), widgets.HBox([sv, cv]), info])


@mpl_style
def plot_layer_metrics(lm, *, figsize=(9, 8.5)):
    """Per-layer curves of a :class:`~curvelab.metrics.LayerMetrics`: high-risk vertices H_K,
    volumetric error H_V, largest C_V and the local thickness, with the limits (K1, K2,
    the C_V threshold, [h_min, h_max]) dashed and erroneous layers shaded."""
    import matplotlib.pyplot as plt

    rows = lm.rows
    prm = lm.params
    idx = np.array([r.index for r in rows])
    fig, ax = plt.subplots(4, 1, figsize=figsize, sharex=True, constrained_layout=True)
    ax[0].bar(idx, [r.H_K for r in rows], width=1.0, color="indianred")
    ax[0].axhline(prm.max_high_risk, color="k", ls="--", lw=1, label=f"K1 = {prm.max_high_risk}")
    ax[0].set_ylabel("H_K (vertices)")
    ax[1].bar(idx, [r.H_V for r in rows], width=1.0, color="steelblue")
    ax[1].axhline(
        prm.max_volume_error, color="k", ls="--", lw=1, label=f"K2 = {prm.max_volume_error:g} mm³"
    )
    ax[1].set_ylabel("H_V (mm³)")
    ax[2].plot(idx, [r.max_C_V for r in rows], color="purple")
    ax[2].axhline(prm.cv_min, color="k", ls="--", lw=1, label=f"C_V threshold {prm.cv_min:g}")
    ax[2].set_ylabel("max C_V (dimensionless)")
    ax[3].fill_between(
        idx,
        [r.thickness_min for r in rows],
        [r.thickness_max for r in rows],
        color="seagreen",
        alpha=0.3,
        label="min..max",
    )
    ax[3].plot(idx, [r.thickness_median for r in rows], color="seagreen", label="median")
    for h in (prm.h_min, prm.h_max):
        ax[3].axhline(h, color="k", ls="--", lw=1)
    ax[3].set_ylabel("thickness (mm)")
    ax[3].set_xlabel("layer")
    bad = [r.index for r in rows if r.erroneous]
    for a in ax:
        for b in bad:
            a.axvspan(b - 0.5, b + 0.5, color="orange", alpha=0.15, lw=0)
        a.legend(loc="upper right")
    t = lm.totals()
    ax[0].set_title(
        f"{t['n_layers']} layers: V_U = {t['V_U']}, VE = {t['VE_mm3']:.1f} mm³, V_O = {t['V_O']}, "
        f"S_E = {t['S_E']} (erroneous layers shaded)"
    )
    return fig


@mpl_style
def plot_risk_thresholds(lm, *, sv_values=(0.0, 0.2, 0.4), cv_range=None, ax=None):
    """High-risk vertex count over all layers against the C_V threshold, one curve per S_V
    threshold; the metric's own thresholds (Eq. 8) marked."""
    import matplotlib.pyplot as plt

    prm = lm.params
    ok = [not r.degenerate for r in lm.rows]
    S = np.concatenate([np.asarray(s, float) for s, o in zip(lm.shape_index, ok, strict=True) if o])
    C = np.concatenate([np.asarray(c, float) for c, o in zip(lm.curvedness, ok, strict=True) if o])
    fin = np.isfinite(S) & np.isfinite(C)
    S, C = S[fin], C[fin]
    if cv_range is None:
        cv_range = (0.0, max(3 * prm.cv_min, float(np.percentile(C, 99)) if len(C) else 1.0))
    cvs = np.linspace(*cv_range, 60)
    if ax is None:
        _, ax = plt.subplots(figsize=(6.5, 3.8), constrained_layout=True)
    for s in sorted(set(sv_values) | {prm.sv_max}):
        counts = [int(np.sum((S < s) & (C > c))) for c in cvs]
        ax.plot(cvs, counts, lw=2 if s == prm.sv_max else 1, label=f"S_V < {s:g}")
    ax.axvline(prm.cv_min, color="k", ls="--", lw=1)
    ax.plot([prm.cv_min], [lm.V_U], "ko", label=f"V_U = {lm.V_U} (metric)")
    ax.set_xlabel("C_V threshold (dimensionless)")
    ax.set_ylabel("high-risk vertices (all layers)")
    ax.set_yscale("symlog", linthresh=10)
    ax.legend()
    return ax
