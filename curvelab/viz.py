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


def _view_direction(up) -> np.ndarray:
    """Unit direction from the part towards the camera of :func:`_camera_for`."""
    up = np.asarray(up, dtype=float)
    # look from a side direction perpendicular to up, a bit from above
    side = np.cross(up, [0.0, 0.0, 1.0]) if abs(up[2]) < 0.9 else np.cross(up, [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    view = side + 0.35 * up + 0.5 * np.cross(up, side)
    return view / np.linalg.norm(view)


def _camera_for(plotter, up):
    up = np.asarray(up, dtype=float)
    view = _view_direction(up)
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


def _alpha_beta_sliders(params):
    """The Eq. 12 alpha and beta sliders, starting at ``params.alpha`` / ``params.beta``."""
    import ipywidgets as widgets

    return tuple(
        widgets.FloatSlider(
            value=getattr(params, name), min=0.0, max=1.0, step=0.01, description=name,
            continuous_update=False,
        )
        for name in ("alpha", "beta")
    )


def setup_notebook(backend: str | None = None) -> str:
    """Pick pyvista's Jupyter backend: ``trame`` live, ``static`` under tests or when asked.

    ``CURVELAB_NOTEBOOK_BACKEND`` overrides (the test command sets it to ``static``).
    """
    import os
    import warnings

    pv = _pv()
    backend = backend or os.environ.get("CURVELAB_NOTEBOOK_BACKEND") or "trame"
    if backend != "static" and "VTK_WASM_DIR_OVERRIDE" not in os.environ:
        # The server-rendered trame view needs no VTK.wasm, but trame-vtklocal (pulled in by
        # trame-pyvista) downloads it when its server starts unless pointed at a local folder;
        # offline that download fails with a traceback in the first 3D cell's output.
        wasm = Path.home() / ".cache" / "curvelab" / "vtk-wasm-none"
        wasm.mkdir(parents=True, exist_ok=True)
        os.environ["VTK_WASM_DIR_OVERRIDE"] = str(wasm)
    try:
        pv.set_jupyter_backend(backend)
    except ImportError as exc:  # trame pieces missing: say so, then fall back to static
        msg = f"pyvista backend {backend!r} unavailable ({exc}); using 'static'"
        warnings.warn(msg, stacklevel=2)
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
        scalar_bar_args={"title": scalars},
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

    slider.observe(_on_main_thread(on_change), names="value")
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

    p = _plotter()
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
    slider.observe(_on_main_thread(lambda ch: (draw(ch["new"]), _refresh(p))), names="value")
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


# ---------------------------------------------------------------------------------------------
# Shared pieces of the interactive scenes


def _refresh(p) -> None:
    """Re-render ``p`` after a widget changed it. The trame views register a render callback on
    the plotter, so this also pushes the new scene to the browser. (Do not create a trame
    viewer here: one made before ``show()`` leaves the view blank.)"""
    p.render()


def _on_main_thread(fn):
    """``fn`` as a widget callback that always runs on the thread that built the scene.

    JupyterLab >= 4.4 sends widget messages to a kernel subshell (a second thread in
    ipykernel >= 7); VTK must render on the thread that owns its OpenGL context, or the trame
    view turns black. A callback arriving on another thread is handed to the kernel's main
    event loop (it runs as soon as the kernel is idle); outside a kernel it runs directly.
    """
    import asyncio
    import threading

    owner = threading.current_thread()
    try:
        loop = asyncio.get_running_loop()
    except RuntimeError:
        loop = None

    def call(*args, **kw):
        if threading.current_thread() is owner or loop is None or not loop.is_running():
            return fn(*args, **kw)
        loop.call_soon_threadsafe(lambda: fn(*args, **kw))
        return None

    return call


def _plotter(plotter=None, window_size=None, **kw):
    """A new plotter (off-screen when there is no display, so ``save`` works headless)."""
    import os

    pv = _pv()
    if plotter is not None:
        return plotter
    if not os.environ.get("DISPLAY"):
        kw.setdefault("off_screen", True)
    if window_size:
        kw["window_size"] = window_size
    return pv.Plotter(**kw)


def _replace(p, state: dict, name: str, actor) -> None:
    """Swap the actor stored under ``name`` in ``state`` for ``actor`` (None: just remove)."""
    old = state.pop(name, None)
    if old is not None:
        p.remove_actor(old)
    if actor is not None:
        state[name] = actor


def _frame(p, P, zoom_out: float = 2.0) -> None:
    """Centre the camera on the points ``P (k,3)``, keeping its direction; the points' extent
    times ``zoom_out`` fills the view."""
    P = np.asarray(P, dtype=float)
    if not len(P):
        return
    lo, hi = P.min(0), P.max(0)
    c = 0.5 * (lo + hi)
    cam = p.camera
    d = np.array(cam.position) - np.array(cam.focal_point)
    d /= max(np.linalg.norm(d), 1e-12)
    size = max(float(np.linalg.norm(hi - lo)), 1e-6) * zoom_out
    dist = 0.5 * size / np.tan(np.radians(cam.view_angle) / 2)
    cam.focal_point = tuple(c)
    cam.position = tuple(c + dist * d)
    p.renderer.ResetCameraClippingRange()


def _cut_normal(up) -> np.ndarray:
    """Normal of a cut through the part, perpendicular to ``up``, facing the camera."""
    up = np.asarray(up, dtype=float)
    v = _view_direction(up)
    v = v - (v @ up) * up
    return v / np.linalg.norm(v)


# ---------------------------------------------------------------------------------------------
# RBF weight field (paper §2.2–2.3)

__all__ += ["show_weight", "rbf_browser", "compare_layers"]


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
            scalar_bar_args={"title": "weight R"},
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
    nb = widgets.IntSlider(
        value=nb0, min=max(1, params.nb_min), max=K, description="N_B", continuous_update=False
    )
    sliders = [
        widgets.FloatLogSlider(
            value=float(v),
            base=10,
            min=lo,
            max=hi,
            step=(hi - lo) / 100,
            description=f"f{i + 1}",
            continuous_update=False,
            readout_format=".2f",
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
    _camera_for(p, mesh.up)
    draw_main = _on_main_thread(draw)
    nb.observe(draw_main, names="value")
    for s in sliders:
        s.observe(draw_main, names="value")
    rows = [widgets.HBox(sliders[i : i + 5]) for i in range(0, len(sliders), 5)]
    return p, widgets.VBox([nb, *rows, info])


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

    ``stacks`` is a list of lists of :class:`~curvelab.layers.Layer`; ``color`` a point array
    of :func:`layers_polydata` (``"thickness"`` or ``"layer"``); one colour range for all.
    """
    n = len(stacks)
    p = _plotter(shape=(1, n), window_size=window_size)
    polys = [layers_polydata(s) for s in stacks]
    if clim is None:
        vals = np.concatenate([q.point_data[color] for q in polys if q.n_points])
        clim = (float(np.nanpercentile(vals, 1)), float(np.nanpercentile(vals, 99)))
    for i, (poly, stack) in enumerate(zip(polys, stacks, strict=True)):
        p.subplot(0, i)
        if every > 1 and poly.n_points:
            poly = poly.extract_points(poly.point_data["layer"] % every == 0, adjacent_cells=False)
        if poly.n_points:
            p.add_mesh(
                poly,
                scalars=color,
                cmap=cmap,
                clim=clim,
                smooth_shading=True,
                scalar_bar_args={"title": f"{color} ({i})"},
            )
        label = titles[i] if titles else f"stack {i}"
        p.add_text(f"{label}: {len(stack)} layers", font_size=10)
        _camera_for(p, up)
    p.link_views()
    return p


# ---------------------------------------------------------------------------------------------
# Layers and metrics (paper §2.5)

__all__ += ["metrics_browser", "plot_layer_metrics", "plot_risk_thresholds"]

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

    n = len(lm.layers)
    if n == 0:
        raise ValueError("metrics_browser: the metrics hold no layers")
    prm = lm.params
    p = _plotter()
    if mesh is not None:
        p.add_mesh(surface_polydata(mesh.V, mesh.boundary_faces), color="white", opacity=0.12)
    up = np.asarray(up if up is not None else (mesh.up if mesh is not None else (0, 0, 1.0)))
    state = {}
    if layer is None:
        layer = int(np.argmax([r.H_K for r in lm.rows]))
    clims = {"S_V": (-1.0, 1.0), "thickness": (0.0, max(prm.h_max, 1e-3))}
    allc = np.concatenate([np.asarray(c, float) for c in lm.curvedness])
    allc = allc[np.isfinite(allc)]
    clims["C_V"] = (0.0, float(max(np.percentile(allc, 99), 2 * prm.cv_min)) if len(allc) else 1.0)
    k_slider = widgets.IntSlider(
        value=int(layer), min=0, max=n - 1, description="layer", continuous_update=False
    )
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
    info = widgets.HTML()

    def draw(*_):
        k = k_slider.value
        lay = lm.layers[k]
        name = which.value
        vals = _metric_arrays(lm, name)[k]
        poly = surface_polydata(lay.V, lay.F, {name: np.asarray(vals, dtype=float)})
        _replace(
            p,
            state,
            "layer",
            p.add_mesh(
                poly,
                scalars=name,
                cmap=_METRIC_CMAPS[name],
                clim=clims[name],
                name="metric-layer",
                show_scalar_bar=True,
                scalar_bar_args={"title": name},
                nan_color="lightgray",
            ),
        )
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
        total = sum(int(_risk_marks(lm, j, sv.value, cv.value).sum()) for j in range(n))
        row = lm.rows[k]
        p.add_text(
            f"layer {row.index} (phi = {row.value:.1f}): {int(marks.sum())} high-risk vertices",
            name="metric-title",
            font_size=10,
        )
        info.value = (
            f"layer {row.index}: {int(marks.sum())} of {len(lay.V)} vertices high-risk at "
            f"S_V &lt; {sv.value:.2f} and C_V &gt; {cv.value:.2f}; all layers: {total} "
            f"(at the metric's S_V &lt; {prm.sv_max}, C_V &gt; {prm.cv_min}: V_U = {lm.V_U}); "
            f"max C_V on this layer {row.max_C_V:.1f}, H_V {row.H_V:.1f} mm^3"
            + (" <b>(degenerate layer)</b>" if row.degenerate else "")
        )
        _refresh(p)

    draw()
    _camera_for(p, up / max(np.linalg.norm(up), 1e-12))
    # frame the first layer shown (with some of the part around it); later moves keep the view
    _frame(p, lm.layers[k_slider.value].V, 2.2)
    for w in (k_slider, which, sv, cv):
        w.observe(_on_main_thread(draw), names="value")
    return p, widgets.VBox([widgets.HBox([k_slider, which]), widgets.HBox([sv, cv]), info])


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
    ax[2].set_ylabel("max C_V")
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
        a.legend(fontsize=8, loc="upper right")
    t = lm.totals()
    ax[0].set_title(
        f"{t['n_layers']} layers: V_U = {t['V_U']}, VE = {t['VE_mm3']:.1f} mm³, V_O = {t['V_O']}, "
        f"S_E = {t['S_E']} (erroneous layers shaded)"
    )
    return fig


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
    ax.set_xlabel("C_V threshold")
    ax.set_ylabel("high-risk vertices (all layers)")
    ax.set_yscale("symlog", linthresh=10)
    ax.legend(fontsize=8)
    return ax


# ---------------------------------------------------------------------------------------------
# Optimisation (paper §3.1)

__all__ += ["plot_pareto", "plot_optimization"]


def plot_pareto(result, *, ax=None):
    """Every evaluated candidate, the Pareto set, the chosen design and the geodesic baseline
    in the (VE, V_U) plane (``result``: an OptimizeResult or its ``pareto_front_data``)."""
    import matplotlib.pyplot as plt

    from curvelab.optimize import pareto_front_data

    d = result if isinstance(result, dict) else pareto_front_data(result)
    if ax is None:
        _, ax = plt.subplots(figsize=(6.5, 4.8), constrained_layout=True)
    ok = np.asarray(d["all_feasible"], bool)
    ax.scatter(
        d["all_VE"][~ok],
        d["all_VU"][~ok],
        s=12,
        c="0.75",
        marker="x",
        label=f"infeasible ({int((~ok).sum())})",
    )
    ax.scatter(
        d["all_VE"][ok],
        d["all_VU"][ok],
        s=14,
        c="steelblue",
        alpha=0.7,
        label=f"feasible ({int(ok.sum())})",
    )
    pv_, pu = np.asarray(d["pareto_VE"]), np.asarray(d["pareto_VU"])
    order = np.argsort(pv_)
    ax.plot(pv_[order], pu[order], "o-", color="crimson", ms=5, lw=1.2, label="Pareto set")
    c = int(d["chosen"])
    ax.plot([pv_[c]], [pu[c]], "*", color="gold", mec="k", ms=16, label="chosen design")
    ax.plot([d["baseline_VE"]], [d["baseline_VU"]], "kP", ms=11, label="geodesic field")
    ax.set_xlabel("total volumetric error VE (mm³)")
    ax.set_ylabel("high-risk vertices V_U")
    ax.set_title(
        f"NSGA-II candidates ({d['source']} scores; Pareto set of the penalised objectives)",
        fontsize=10,
    )
    ax.legend(fontsize=8)
    return ax


def plot_optimization(result, *, figsize=(12, 4.5)):
    """Pareto front (left) and the best feasible VE and V_U per generation (right)."""
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=figsize, constrained_layout=True)
    plot_pareto(result, ax=a)
    h = result.history
    g = [r["gen"] for r in h]
    base = result.baseline
    b.plot(g, [r["best_VE"] / base.VE for r in h], "o-", label="lowest feasible VE / geodesic")
    b.plot(
        g,
        [r["best_VU"] / max(base.VU, 1e-12) for r in h],
        "s-",
        label="lowest feasible V_U / geodesic",
    )
    b.axhline(1.0, color="k", lw=1, ls="--")
    b.set_xlabel("generation")
    b.set_ylabel("relative to the geodesic field")
    b.set_title(f"{result.n_evals} evaluations in {result.seconds:.1f} s")
    b.legend(fontsize=8)
    return fig


# ---------------------------------------------------------------------------------------------
# Paper tables (Table 1 and Table 2), shown beside the paper's values

__all__ += ["PAPER_TABLE1", "PAPER_TABLE2", "tables_beside_paper", "table_orderings", "plot_tables"]

#: The paper's Table 1 (its own meshes): per model and method (V_O, V_U, VE mm^3); planar V_U
#: is not given. Nintendo is not available to this project (DESIGN.md "Data").
PAPER_TABLE1 = {
    "Kitten": {"planar": (435, None, 5.89), "geodesic": (115, 1539, 3.42), "rbf": (86, 900, 2.21)},
    "2-genus": {"planar": (580, None, 6.2), "geodesic": (302, 1150, 4.3), "rbf": (166, 592, 3.8)},
    "3-genus": {"planar": (289, None, 4.12), "geodesic": (153, 1473, 1.8), "rbf": (81, 837, 1.05)},
}
#: The paper's Table 2: per model, (V_O, V_U, VE) for N_B in 2–3, 4–6, 8–10.
PAPER_TABLE2 = {
    "Kitten": ((102, 979, 2.32), (98, 941, 2.29), (86, 900, 2.11)),
    "2-genus": ((252, 744, 5.9), (210, 682, 5.06), (166, 592, 3.8)),
    "3-genus": ((123, 993, 1.58), (112, 941, 1.45), (81, 837, 1.05)),
}
_METHOD_LABEL = {"planar": "Planar", "geodesic": "Geodesic", "rbf": "RBF"}


def _num(v, fmt="{:.1f}"):
    if v is None:
        return "–"
    return fmt.format(v) if isinstance(v, float) else str(v)


def tables_beside_paper(result) -> str:
    """Markdown: our Table 1 and Table 2 rows (``curvelab.tables.run_tables``) next to the
    paper's. Absolute numbers differ (other meshes; quick mode runs on coarse copies); the
    orderings are what compares (:func:`table_orderings`)."""
    mode = result["mode"]
    out = [f"**Table 1** ({mode} mode; ours | paper) — V_O, V_U, VE (mm³)", ""]
    paper_cols = "paper V_O | paper V_U | paper VE |"
    out.append(f"| model | tets (ours) | method | V_O | V_U | VE | {paper_cols}")
    out.append("|---|---|---|---|---|---|---|---|---|")
    for m in result["models"]:
        paper = PAPER_TABLE1.get(m["model"], {})
        for row in m["table1"]:
            meth = row["method"]
            pv_ = paper.get(meth, (None, None, None))
            vu = row["V_U"] if meth != "planar" else None
            out.append(
                f"| {m['model']} | {m['tets']} | {_METHOD_LABEL.get(meth, meth)} | {row['V_O']} | "
                f"{_num(vu)} | {_num(float(row['VE']))} | {_num(pv_[0])} | {_num(pv_[1])} | "
                f"{_num(pv_[2], '{:g}')} |"
            )
    out += ["", f"**Table 2** ({mode} mode; ours | paper) — RBF by number of centres N_B", ""]
    out.append(f"| model | N_B range | N_B used | V_O | V_U | VE | {paper_cols}")
    out.append("|---|---|---|---|---|---|---|---|---|")
    for m in result["models"]:
        paper = PAPER_TABLE2.get(m["model"], ())
        for i, row in enumerate(m["table2"]):
            pv_ = paper[i] if i < len(paper) else (None, None, None)
            rng = row["method"].replace("rbf N_B ", "")
            out.append(
                f"| {m['model']} | {rng} | {row.get('N_B', '')} | {row['V_O']} | {row['V_U']} | "
                f"{_num(float(row['VE']))} | {_num(pv_[0])} | {_num(pv_[1])} | "
                f"{_num(pv_[2], '{:g}')} |"
            )
    return "\n".join(out) + "\n"


_ORDERINGS = {
    # name: list of (left method, right method, metric, relation)
    "geodesic_vs_planar": [("geodesic", "planar", "V_O", "<"), ("geodesic", "planar", "VE", "<")],
    "rbf_vs_geodesic": [
        ("rbf", "geodesic", "V_O", "<="),
        ("rbf", "geodesic", "V_U", "<"),
        ("rbf", "geodesic", "VE", "<"),
    ],
}


def table_orderings(result, which: str = "geodesic_vs_planar") -> str:
    """The paper's orderings as lines ``"Kitten: Geodesic V_O < Planar V_O: True"``.

    ``which``: ``"geodesic_vs_planar"`` (Geodesic beats Planar on V_O and VE),
    ``"rbf_vs_geodesic"`` (RBF no worse on V_O, better on V_U and VE) or ``"nb"`` (Table 2:
    more centres give a smaller V_U and VE). Only booleans, no numbers, so the lines can be a
    checked notebook output.
    """
    lines = []
    for m in result["models"]:
        rows = {r["method"]: r for r in m["table1"]}
        if which == "nb":
            t2 = m["table2"]
            for key in ("V_U", "VE"):
                ok = all(a[key] > b[key] for a, b in zip(t2[:-1], t2[1:], strict=True))
                lines.append(f"{m['model']}: {key} falls as N_B grows: {ok}")
            continue
        if which not in _ORDERINGS:
            raise ValueError(
                f"which: expected geodesic_vs_planar, rbf_vs_geodesic or nb, got {which!r}"
            )
        for a, b, key, rel in _ORDERINGS[which]:
            x, y = rows[a][key], rows[b][key]
            ok = x < y if rel == "<" else x <= y
            lines.append(
                f"{m['model']}: {_METHOD_LABEL[a]} {key} {rel} {_METHOD_LABEL[b]} {key}: {ok}"
            )
    return "\n".join(lines)


def plot_tables(result, *, figsize=(12, 4.2)):
    """Table 1 as ratios, ours against the paper's: V_O and VE of Geodesic and RBF relative
    to Planar, and V_U of RBF relative to Geodesic (below 1: better), one group per model."""
    import matplotlib.pyplot as plt

    models = result["models"]
    fig, axes = plt.subplots(1, 3, figsize=figsize, constrained_layout=True)
    panels = [
        ("V_O", "planar", "V_O relative to Planar"),
        ("VE", "planar", "VE relative to Planar"),
        ("V_U", "geodesic", "V_U relative to Geodesic"),
    ]
    idx = {"V_O": 0, "V_U": 1, "VE": 2}
    for ax, (key, ref, title) in zip(axes, panels, strict=True):
        methods = ("geodesic", "rbf") if ref == "planar" else ("rbf",)
        labels, ours, paper = [], [], []
        for m in models:
            rows = {r["method"]: r for r in m["table1"]}
            pp = PAPER_TABLE1.get(m["model"])
            for meth in methods:
                labels.append(f"{m['model']}\n{_METHOD_LABEL[meth]}")
                den = rows[ref][key]
                ours.append(rows[meth][key] / den if den else np.nan)
                paper.append(pp[meth][idx[key]] / pp[ref][idx[key]] if pp else np.nan)
        x = np.arange(len(labels))
        ax.bar(x - 0.2, ours, 0.4, label=f"ours ({result['mode']})", color="steelblue")
        ax.bar(x + 0.2, paper, 0.4, label="paper", color="lightgray", edgecolor="k")
        ax.axhline(1.0, color="k", lw=1, ls="--")
        ax.set_xticks(x, labels, fontsize=8)
        ax.set_title(title)
        ax.set_ylim(0, max(1.15, float(np.nanmax(ours + paper)) * 1.1))
    h, lab = axes[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="upper right", fontsize=9, ncols=2)
    fig.suptitle("Table 1 as ratios (below the dashed line: better than the reference)", x=0.35)
    return fig


# ---------------------------------------------------------------------------------------------
# Toolpaths, nozzle orientation (paper §3.2, Eq. 12) and collisions

__all__ += [
    "toolpath_polydata",
    "show_toolpath",
    "nozzle_browser",
    "collision_browser",
    "plot_orient_search",
    "plot_collisions_per_layer",
]

_HIT_COLOURS = {0: "lightgray", 1: "orange", 2: "crimson", 3: "royalblue"}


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
        p.add_mesh(
            shown, scalars=color, cmap="viridis", line_width=2, scalar_bar_args={"title": color}
        )
    up = mesh.up if mesh is not None else np.array([0, 0, 1.0])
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


def _layer_choices(layer_ids):
    ids = np.unique(np.asarray(layer_ids))
    return [int(i) for i in ids]


def nozzle_browser(geom, *, params=None, layer=None, layers=None, mesh=None, every=4, scale=4.0):
    """Alpha/beta sliders (Eq. 12, ``P_V = normalise(alpha P_avg + beta P_N)``) re-drawing the
    nozzle vectors along one layer's path; a layer slider picks the layer.

    Parameters
    ----------
    geom : PathGeometry (``curvelab.toolpath.plan_geometry``)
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
                f"; overhang check (P_V vs the outward normal > {rep.threshold_deg:g} deg): "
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
    _camera_for(p, up)
    _frame(p, geom.points[geom.layer == start], 1.6)
    for w in (k_slider, a_slider, b_slider):
        w.observe(_on_main_thread(draw), names="value")
    return p, widgets.VBox([k_slider, widgets.HBox([a_slider, b_slider]), info])


def _nozzle_mesh(nozzle, tip, axis):
    """The nozzle solid (cone and holder) at ``tip`` along ``axis`` as PolyData."""
    pv = _pv()
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    r0 = nozzle.tip_diameter / 2
    r1 = float(nozzle.radius(nozzle.cone_height))
    h = nozzle.cone_height
    # a truncated cone as a surface of revolution of its profile
    prof = np.array([[0.0, 0.0], [r0, 0.0], [r1, h], [0.0, h]])
    cone = _revolve(prof, tip, axis)
    holder = pv.Cylinder(
        center=tuple(tip + axis * (h + nozzle.holder_height / 2)),
        direction=tuple(axis),
        radius=nozzle.holder_diameter / 2,
        height=max(nozzle.holder_height, 1e-3),
        resolution=32,
    )
    return cone.merge(holder)


def _revolve(profile, origin, axis, n=32):
    pv = _pv()
    e1 = np.cross(axis, [1.0, 0, 0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(axis, [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2
    pts = np.concatenate([origin + r * ring + a * axis for r, a in profile])
    faces = []
    for i in range(len(profile) - 1):
        for j in range(n):
            a0, a1 = i * n + j, i * n + (j + 1) % n
            b0, b1 = a0 + n, a1 + n
            faces += [4, a0, a1, b1, b0]
    return pv.PolyData(pts, faces=np.array(faces))


def collision_browser(
    geom, part, nozzle=None, *, params=None, mesh=None, layers=None, show_nozzle=True
):
    """Alpha/beta sliders re-checking the whole toolpath for nozzle collisions
    (``curvelab.collision.check_collisions``) and drawing the hits: orange where the cone
    gouges, red where the holder collides, blue on the platform; the nozzle drawn at the first
    hit of the worst layer.

    Parameters
    ----------
    geom : PathGeometry; part : PrintedPart of that path; nozzle : Nozzle (default)
    params : ToolpathParams (initial alpha, beta, travel lifts)
    mesh : TetMesh (drawn faintly); layers : with ``mesh``, the overhang check is reported too

    Returns
    -------
    (plotter, controls); ``controls.report`` holds the last CollisionReport.
    """
    import ipywidgets as widgets

    from curvelab.collision import KIND_NAMES, Nozzle, check_collisions
    from curvelab.toolpath import ToolpathParams, build_toolpath, overhang_check

    nozzle = nozzle or Nozzle()
    params = params or ToolpathParams()
    p = _plotter()
    if mesh is not None:
        p.add_mesh(surface_polydata(mesh.V, mesh.boundary_faces), color="white", opacity=0.1)
    state = {}
    a_slider, b_slider = _alpha_beta_sliders(params)
    info = widgets.HTML()
    box = widgets.VBox([widgets.HBox([a_slider, b_slider]), info])

    def draw(*_):
        a, b = a_slider.value, b_slider.value
        if a + b <= 0:
            info.value = "alpha and beta are both 0: no direction"
            return
        tp = build_toolpath(geom, params, alpha=a, beta=b)
        rep = check_collisions(tp, part, nozzle)
        box.report = rep
        kinds = np.asarray(rep.kind)
        path = toolpath_polydata(tp.points, tp.travel, {"layer": tp.layer})
        _replace(
            p,
            state,
            "path",
            p.add_mesh(path, color="gray", opacity=0.35, line_width=1, name="col-path"),
        )
        for kind in (1, 2, 3):
            sel = kinds == kind
            act = None
            if sel.any():
                act = p.add_points(
                    tp.points[sel],
                    color=_HIT_COLOURS[kind],
                    point_size=9,
                    render_points_as_spheres=True,
                    name=f"col-hit{kind}",
                )
            else:
                p.remove_actor(f"col-hit{kind}")
            _replace(p, state, f"hit{kind}", act)
        noz = None
        if show_nozzle and rep.hits:
            worst = max(rep.per_layer, key=rep.per_layer.get)
            i = int(np.flatnonzero((kinds > 0) & (tp.layer == worst))[0])
            noz = p.add_mesh(
                _nozzle_mesh(nozzle, tp.points[i], tp.directions[i]),
                color="gold",
                opacity=0.45,
                name="col-nozzle",
            )
        else:
            p.remove_actor("col-nozzle")
        _replace(p, state, "nozzle", noz)
        counts = ", ".join(f"{KIND_NAMES[k]} {int((kinds == k).sum())}" for k in (1, 2, 3))
        text = (
            f"alpha {a:.2f}, beta {b:.2f}: {rep.hits} of {rep.checked} checked points hit "
            f"({counts}) in {len(rep.per_layer)} layers"
        )
        if rep.per_layer:
            worst = max(rep.per_layer, key=rep.per_layer.get)
            text += f"; worst layer {worst} ({rep.per_layer[worst]} points, nozzle drawn there)"
        if layers is not None and mesh is not None:
            ov = overhang_check(layers, mesh, alpha=a, beta=b, mean_normal_scope=params.mean_normal)
            text += f"; overhang violations {ov.violations}"
        info.value = text
        _refresh(p)

    draw()
    up = mesh.up if mesh is not None else np.array([0, 0, 1.0])
    _camera_for(p, up)
    for w in (a_slider, b_slider):
        w.observe(_on_main_thread(draw), names="value")
    return p, box


def plot_orient_search(result, *, ax=None):
    """Collision hits and overhang violations against alpha (beta = 1 - alpha) as evaluated
    by ``curvelab.collision.auto_orient``; the chosen alpha marked.

    Hits are as the search counted them (it may count a subset of the points and stop early:
    those values are drawn as triangles at the top); values that the overhang bound ruled out
    (not collision-checked) as grey crosses at the bottom.
    """
    import matplotlib.pyplot as plt

    ev = sorted(result.evaluated, key=lambda e: e[0])
    a = np.array([e[0] for e in ev], dtype=float)
    hits = np.array([np.nan if e[1] is None else float(e[1]) for e in ev])
    ruled_out = np.array([e[1] is None for e in ev])
    viol = np.array([e[2] for e in ev], dtype=float)
    if ax is None:
        _, ax = plt.subplots(figsize=(6.5, 4), constrained_layout=True)
    fin = np.isfinite(hits)
    ax.plot(a[fin], hits[fin], "o-", color="crimson", label="collision hits (as searched)")
    top = float(np.nanmax(hits[fin])) * 1.1 if fin.any() else 1.0
    stopped = np.isinf(hits)
    if stopped.any():
        ax.plot(
            a[stopped],
            np.full(stopped.sum(), top),
            "^",
            color="crimson",
            mfc="none",
            label="stopped early (more hits)",
        )
    if ruled_out.any():
        ax.plot(
            a[ruled_out],
            np.zeros(ruled_out.sum()),
            "x",
            color="0.5",
            label="ruled out by the overhang bound",
        )
    ax.set_ylim(bottom=-0.05 * top, top=top * 1.08)
    ax.set_xlabel("alpha (beta = 1 - alpha)")
    ax.set_ylabel("toolpath points with a hit")
    ax2 = ax.twinx()
    ax2.plot(a, viol, "s--", color="steelblue", label="overhang violations")
    ax2.axhline(result.baseline_violations, color="steelblue", lw=0.8, ls=":")
    ax2.set_ylabel("overhang violations")
    ax.axvline(result.alpha, color="k", lw=1)
    ax.set_title(
        f"chosen alpha {result.alpha:.3f}, beta {result.beta:.3f}: {result.hits} hits (all "
        f"points), {result.overhang_violations} overhang violations",
        fontsize=10,
    )
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="best")
    return ax


def plot_collisions_per_layer(reports: dict, *, ax=None):
    """Hits per layer for several CollisionReports (``{label: report}``)."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(7, 3.5), constrained_layout=True)
    for label, rep in reports.items():
        ks = sorted(rep.per_layer)
        ax.plot(ks, [rep.per_layer[k] for k in ks], "o-", ms=3, label=f"{label}: {rep.hits}")
    ax.set_xlabel("layer")
    ax.set_ylabel("points with a hit")
    ax.legend(fontsize=8)
    return ax


# ---------------------------------------------------------------------------------------------
# Robot (the UR cell holding the workpiece, paper §4.1)

__all__ += ["plot_robot_plan", "robot_browser"]


def plot_robot_plan(plan, *, title=None):
    """Joint angles, joint speeds and singularity margins over time (grey: extruding); the
    figure of :func:`curvelab.machine.plots.plot_joints`."""
    from curvelab.machine.plots import plot_joints

    return plot_joints(plan, title=title)


def robot_browser(plan, *, every=None):
    """A time slider moving the UR arm along a plan: links as tubes, the fixed nozzle, the
    plate and the path printed so far (in the robot base frame, mm)."""
    import ipywidgets as widgets

    from curvelab.machine.ur import fk_frames

    pv = _pv()
    cell = plan.cell
    n = len(plan.q)
    every = every or max(1, n // 400)
    p = _plotter()
    state = {}
    tip, axis = cell.p_N, cell.u_N
    p.add_mesh(
        pv.Cylinder(center=tuple(tip + axis * 20), direction=tuple(axis), radius=6, height=40),
        color="gold",
    )
    p.add_mesh(
        pv.Plane(center=(0, 0, 0), direction=(0, 0, 1), i_size=300, j_size=300),
        color="lightgray",
        opacity=0.4,
    )
    T_FW = cell.T_FW
    pts_w = np.asarray(plan.points, dtype=float)
    seg_done = np.asarray(plan.segment)
    k_slider = widgets.IntSlider(
        value=n // 2, min=0, max=n - 1, step=every, description="sample", continuous_update=False
    )
    info = widgets.HTML()

    def draw(*_):
        k = k_slider.value
        q = np.asarray(plan.q[k], dtype=float)
        if not np.all(np.isfinite(q)):
            info.value = f"sample {k}: no joint solution"
            return
        F = fk_frames(q, cell.robot)
        joints = np.vstack([[0, 0, 0], F[:, :3, 3]])
        arm = pv.lines_from_points(joints).tube(radius=25)
        _replace(p, state, "arm", p.add_mesh(arm, color="steelblue", name="rb-arm"))
        _replace(
            p,
            state,
            "joints",
            p.add_points(
                joints,
                color="black",
                point_size=12,
                render_points_as_spheres=True,
                name="rb-joints",
            ),
        )
        T_BW = F[5] @ T_FW
        done = pts_w[: int(seg_done[k]) + 2]
        P = done @ T_BW[:3, :3].T + T_BW[:3, 3]
        plate = pv.Disc(
            center=tuple(T_BW[:3, 3]), normal=tuple(T_BW[:3, 2]), inner=0, outer=60, c_res=32
        )
        _replace(p, state, "plate", p.add_mesh(plate, color="tan", opacity=0.8, name="rb-plate"))
        act = None
        if len(P) > 1:
            act = p.add_mesh(pv.lines_from_points(P), color="crimson", line_width=2, name="rb-path")
        _replace(p, state, "path", act)
        m = plan.margins[k]
        info.value = (
            f"t = {plan.times[k]:.2f} s of {plan.duration:.1f} s; joints "
            f"[{', '.join(f'{np.degrees(x):.0f}' for x in q)}] deg; margins wrist {m[0]:.2f}, "
            f"elbow {m[1]:.2f}, shoulder {m[2]:.2f}; extruder "
            f"{'on' if plan.extruder_on[k] else 'off'}"
        )
        _refresh(p)

    draw()
    p.camera_position = "iso"
    p.camera.up = (0, 0, 1)
    p.reset_camera()
    k_slider.observe(_on_main_thread(draw), names="value")
    return p, widgets.VBox([k_slider, info])
