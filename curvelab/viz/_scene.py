"""Plotter creation and notebook set-up shared by every scene.

``_pv`` imports pyvista (EGL off-screen when there is no display); ``_plotter`` makes a plotter
that ``save`` can screenshot headless; ``setup_notebook`` picks the Jupyter backend (trame live,
static under tests). The camera helpers look at a part from the side, a bit from above, with its
build direction up. Widget callbacks go through ``_on_main_thread`` (VTK renders on the thread
that owns its OpenGL context).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["setup_notebook", "notebook_progress", "tet_grid", "surface_polydata", "save"]


def _pv():
    import os

    if not os.environ.get("DISPLAY"):
        # headless: EGL directly, instead of a failed X connection and a warning first
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    pv.OFF_SCREEN = True if pv.OFF_SCREEN is None else pv.OFF_SCREEN
    return pv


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


def _cut_normal(up) -> np.ndarray:
    """Normal of a cut through the part, perpendicular to ``up``, facing the camera."""
    up = np.asarray(up, dtype=float)
    v = _view_direction(up)
    v = v - (v @ up) * up
    return v / np.linalg.norm(v)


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


def _live() -> bool:
    pv = _pv()
    return pv.global_theme.jupyter_backend not in ("static", "none", None)


def _alpha_beta_sliders(params):
    """The Eq. 12 alpha and beta sliders, starting at ``params.alpha`` / ``params.beta``."""
    import ipywidgets as widgets

    return tuple(
        widgets.FloatSlider(
            value=getattr(params, name),
            min=0.0,
            max=1.0,
            step=0.01,
            description=name,
            continuous_update=False,
        )
        for name in ("alpha", "beta")
    )


def _quiet_trame_vtklocal() -> None:
    """Send trame-vtklocal's ``print`` lines to the debug log.

    With ``VTK_WASM_DIR_OVERRIDE`` set, ``trame_vtklocal.module.wasm.register_wasm`` prints
    ``Using wasm_dir: ...`` once per WebAssembly flavour (wasm32, wasm64) each time a trame
    server starts, i.e. twice into every 3D cell's output. The module looks ``print`` up in
    its own globals first, so a module-level name replaces it there and nowhere else.
    """
    import logging

    try:
        from trame_vtklocal.module import wasm
    except ImportError:  # trame-vtklocal absent or changed: nothing to quiet
        return
    log = logging.getLogger("trame_vtklocal")

    def quiet_print(*args, **kw):
        log.debug(" ".join(str(a) for a in args))

    wasm.print = quiet_print


def _direct_session_url() -> None:
    """Give pyvista's trame iframes their websocket address, so the trame client connects
    straight away instead of first POSTing to ``<base>/paraview/``.

    With no ``sessionURL`` the trame client first asks a ParaViewWeb launcher at
    ``<base>/paraview/``; trame's own server has none and answers ``405 Method Not Allowed``
    (a console error in every 3D cell) before the client falls back to ``ws://<host>/ws``.
    The client reads ``sessionURL`` from its page's query string, so the iframe address built by
    ``trame_pyvista.jupyter.build_url`` gets that same fallback address appended. Addresses
    through a server proxy (relative, no host) are left as they are.
    """
    from urllib.parse import quote, urlsplit

    try:
        from trame_pyvista import jupyter as tj
    except ImportError:
        return
    build = getattr(tj, "build_url", None)
    if build is None or getattr(build, "_curvelab_session_url", False):
        return

    def build_url(*args, **kw):
        src = build(*args, **kw)
        u = urlsplit(src)
        if u.scheme in ("http", "https") and u.netloc and "sessionURL=" not in u.query:
            ws = f"{'wss' if u.scheme == 'https' else 'ws'}://{u.netloc}/ws"
            src += ("&" if u.query else "?") + "sessionURL=" + quote(ws, safe="")
        return src

    build_url._curvelab_session_url = True
    tj.build_url = build_url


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
    if backend != "static":
        _quiet_trame_vtklocal()
        _direct_session_url()
    try:
        pv.set_jupyter_backend(backend)
    except ImportError as exc:  # trame pieces missing: say so, then fall back to static
        msg = f"pyvista backend {backend!r} unavailable ({exc}); using 'static'"
        warnings.warn(msg, stacklevel=2)
        backend = "static"
        pv.set_jupyter_backend(backend)
    pv.global_theme.window_size = [900, 700]
    return backend


def notebook_progress(iterable=None, *, desc=None, total=None, **kw):
    """``progress(iterable, desc=...)`` for the pipeline's ``progress=`` arguments in a notebook:
    always shown (tqdm's notebook bar under Jupyter, a text bar elsewhere), removed when done.

    The pipeline's own helper (:func:`curvelab.progress.progress`) shows its bar only on a
    terminal; a notebook's stderr is not one, so the notebooks pass this instead.
    """
    from curvelab.progress import progress

    return progress(iterable, desc=desc, total=total, enabled=True, **kw)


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
