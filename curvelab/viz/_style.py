"""One figure style for every picture curvelab draws.

3D scenes (pyvista) take their colour bar from :func:`bar_args` (a vertical bar at the right
edge, its title above it, the unit in the title) or :func:`layer_colouring` (integer layer ticks
over the whole layer range) and get orientation axes from :func:`decorate`; a scene that leaves
layers out says so with :func:`subsample_note`. Matplotlib figures are drawn inside
:func:`mpl_style` so their font sizes agree. Nothing here imports a plotting library at import
time.
"""

from __future__ import annotations

import functools
import math

__all__ = [
    "UNITS",
    "TEXT_SIZE",
    "scalar_title",
    "bar_args",
    "layer_ticks",
    "layer_colouring",
    "decorate",
    "subsample_note",
    "mpl_style",
]

#: Colour-bar titles, with units, for the scalar names the scenes colour by.
UNITS = {
    "layer": "layer",
    "thickness": "thickness (mm)",
    "phi": "phi (mm)",
    "height": "height (mm)",
    "weight": "weight R\n(dimensionless)",
    "R": "weight R\n(dimensionless)",
    "S_V": "S_V\n(dimensionless)",
    "C_V": "C_V\n(dimensionless)",
    "extrusion": "extrusion E (mm)",
    "level": "contour level",
    "tilt": "tilt (deg)",
}

#: Font size (points) of the text written into 3D scenes (titles, notes).
TEXT_SIZE = 11
_BAR_TITLE_SIZE = 16
_BAR_LABEL_SIZE = 14

#: Font sizes of the matplotlib figures (points).
_RC = {
    "font.size": 10,
    "axes.titlesize": 11,
    "axes.labelsize": 10,
    "xtick.labelsize": 9,
    "ytick.labelsize": 9,
    "legend.fontsize": 8.5,
    "figure.titlesize": 12,
}


def scalar_title(name: str) -> str:
    """The colour-bar title of the scalar ``name``, with its unit (``"thickness (mm)"``; a
    dimensionless quantity says so on a second line); unknown names are returned as they
    are."""
    return UNITS.get(name, name)


def bar_args(name: str, *, title: str | None = None, fmt: str = "%.3g", n_labels: int = 5):
    """``scalar_bar_args`` for ``add_mesh``: a vertical bar at the right edge with its title
    above it (clear of the tick labels), ``title`` defaulting to :func:`scalar_title`."""
    # the trailing newline lifts the title clear of the top tick label
    return {
        "title": (title or scalar_title(name)) + "\n",
        "vertical": True,
        "position_x": 0.86,
        "position_y": 0.2,
        "width": 0.05,
        "height": 0.6,
        "n_labels": n_labels,
        "fmt": fmt,
        "title_font_size": _BAR_TITLE_SIZE,
        "label_font_size": _BAR_LABEL_SIZE,
        "color": "black",
    }


_NICE = (1, 2, 5)


def layer_ticks(lo: int, hi: int, most: int = 6) -> tuple[tuple[int, int], int]:
    """An integer colour range holding layers ``lo..hi`` and its label count.

    The range starts at ``lo`` and ends on the first multiple of a 1-2-5 step at or above
    ``hi``, so every label is a whole layer number and the bar spans every layer; at most
    ``most`` labels.

    Returns
    -------
    ((lo, top), n_labels)

    Examples
    --------
    >>> layer_ticks(0, 191)
    ((0, 200), 5)
    >>> layer_ticks(0, 2)
    ((0, 2), 3)
    """
    lo, hi = int(lo), int(hi)
    span = max(hi - lo, 1)
    step = 1
    for decade in range(12):
        step = next(
            (s * 10**decade for s in _NICE if math.ceil(span / (s * 10**decade)) <= most - 1), 0
        )
        if step:
            break
    n_steps = math.ceil(span / step)
    return (lo, lo + n_steps * step), n_steps + 1


def layer_colouring(layer_ids, *, title: str | None = None) -> dict:
    """``add_mesh`` keywords for colouring by layer index: integer ticks, one range over all
    of ``layer_ids`` (any int array), the layer count in the title."""
    import numpy as np

    ids = np.asarray(layer_ids)
    lo, hi = (int(ids.min()), int(ids.max())) if ids.size else (0, 1)
    clim, n_labels = layer_ticks(lo, hi)
    n = len(np.unique(ids)) if ids.size else 0
    title = title or f"layer ({n} layers)"
    return {
        "clim": clim,
        "scalar_bar_args": bar_args("layer", title=title, fmt="%.0f", n_labels=n_labels),
    }


def decorate(p, *, scale_bar: bool = True) -> None:
    """Orientation axes (x, y, z) in the corner of the plotter's current renderer and, once the
    scene holds something, a scale bar in mm along the bottom edge of its bounding box."""
    p.add_axes(line_width=3, labels_off=False)
    if not scale_bar:
        return
    try:
        x0, x1, y0, _, z0, _ = (float(b) for b in p.bounds)
    except (TypeError, ValueError):
        return
    if not all(map(math.isfinite, (x0, x1, y0, z0))) or x1 - x0 <= 0:
        return
    p.add_ruler(
        pointa=[x0, y0, z0],
        pointb=[x1, y0, z0],
        title="mm",
        number_labels=3,
        label_format="%.0f",
        font_size_factor=0.5,
    )


def subsample_note(every: int, n_layers: int) -> str:
    """``"every 3rd of 191 layers shown"`` ("" when every layer is shown)."""
    every = int(every)
    if every <= 1:
        return ""
    suffix = "th" if 10 <= every % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(every % 10, "th")
    return f"every {every}{suffix} of {n_layers} layers shown"


def mpl_style(fn):
    """Decorator: run a matplotlib figure function under the common font sizes."""

    @functools.wraps(fn)
    def styled(*args, **kw):
        import matplotlib.pyplot as plt

        with plt.rc_context(_RC):
            return fn(*args, **kw)

    return styled
