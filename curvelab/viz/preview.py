"""A preview of what will be printed: a toolpath folder or a G-code file drawn as its path.

Toolpath folders (:mod:`curvelab.folders.toolpath`) are coloured by ``layer``, ``tilt`` (angle
of the nozzle vector from the build direction, deg) or ``thickness`` (mm), with the collision
points (``collisions.csv``) in red and the overhang violations (``overhang.csv``) in orange.
G-code files are read back with :func:`curvelab.machine.gcode.gcode_to_toolpath` (part frame)
and coloured by ``tilt`` (|B|, deg), ``feed`` (F, mm/min or 1/min in inverse-time mode) or
``order`` (move number). Travels are thin grey lines. ``animate`` writes a GIF that builds the
print up layer by layer (toolpath) or in equal chunks of moves (G-code).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from curvelab.errors import InputError
from curvelab.viz._scene import _camera_for, _pv
from curvelab.viz._style import bar_args, decorate, layer_colouring

__all__ = ["TOOLPATH_COLORS", "GCODE_COLORS", "preview_data", "render_preview"]

TOOLPATH_COLORS = ("layer", "tilt", "thickness")
GCODE_COLORS = ("tilt", "feed", "order")
GCODE_SUFFIXES = (".gcode", ".nc", ".ngc", ".g")
MAX_FRAMES = 40


def _tilt(directions, up) -> np.ndarray:
    c = np.clip(np.asarray(directions, float) @ np.asarray(up, float), -1.0, 1.0)
    return np.degrees(np.arccos(c))


def _csv_columns(path: Path, cols) -> np.ndarray:
    """``(rows, len(cols))`` floats of a CSV with a header line; a header alone gives 0 rows
    (no collisions: not worth numpy's "no data" warning on the user's terminal)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "loadtxt: input contained no data", UserWarning)
        a = np.loadtxt(path, delimiter=",", skiprows=1, usecols=cols, ndmin=2)
    return a.reshape(-1, len(cols))


def _from_toolpath_folder(folder: Path, up) -> dict:
    from curvelab.folders.toolpath import read_toolpath, toolpath_up

    tp = read_toolpath(folder)
    up = toolpath_up(folder, up)
    marks = {}
    coll = folder / "collisions.csv"
    if coll.is_file():
        rows = _csv_columns(coll, (0,)).ravel()
        idx = rows.astype(np.int64)
        marks["collision"] = tp.points[idx[(idx >= 0) & (idx < len(tp))]]
    over = folder / "overhang.csv"
    if over.is_file():
        marks["overhang"] = _csv_columns(over, (1, 2, 3))
    return {
        "points": tp.points,
        "travel": np.asarray(tp.travel, bool),
        "group": np.asarray(tp.layer, np.int64),
        "scalars": {
            "layer": np.asarray(tp.layer, float),
            "tilt": _tilt(tp.directions, up),
            "thickness": np.asarray(tp.thickness, float),
        },
        "marks": marks,
        "up": np.asarray(up, float),
        "title": f"{folder.name}: {len(tp)} points, {len(np.unique(tp.layer))} layers",
    }


def _from_gcode(path: Path, up, profile) -> dict:
    from curvelab.machine.gcode import gcode_to_toolpath, parse_gcode
    from curvelab.machine.profile import load_profile

    prof = load_profile(profile)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError("not a text G-code file", str(path)) from None
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float)
    g = gcode_to_toolpath(text, prof.machine, up=up)
    n = len(g["points"])
    if n < 2:
        raise InputError(f"G-code holds {n} five-axis moves; nothing to draw", str(path))
    F = parse_gcode(text, prof.machine)["F"]
    chunks = np.minimum(np.arange(n) * MAX_FRAMES // n, MAX_FRAMES - 1)
    return {
        "points": g["points"],
        "travel": np.asarray(g["travel"], bool),
        "group": chunks.astype(np.int64),
        "scalars": {
            "tilt": np.abs(g["M"][:, 3]),
            "feed": np.nan_to_num(np.asarray(F, float)),
            "order": np.arange(n, dtype=float),
        },
        "marks": {},
        "up": up,
        "title": f"{path.name}: {n} moves",
    }


def preview_data(source, *, up=None, profile=None) -> dict:
    """Points, travel flags, groups (layers or move chunks), per-point scalars and marks of a
    toolpath folder or a G-code file (see the module docstring)."""
    src = Path(source)
    if src.is_dir():
        return _from_toolpath_folder(src, up)
    if src.is_file() and src.suffix.lower() in GCODE_SUFFIXES:
        return _from_gcode(src, up, profile)
    raise InputError(
        "expected a toolpath folder or a G-code file (.gcode .nc .ngc .g)", str(source)
    )


def _lines(points, travel, keep) -> tuple[np.ndarray, np.ndarray]:
    """Segments (2-point lines) of printing moves and of travels among the points ``keep``."""
    seg = np.arange(1, len(points))
    seg = seg[keep[seg] & keep[seg - 1]]
    tr = travel[seg]
    return seg[~tr], seg[tr]


def _draw(p, data: dict, color: str, keep: np.ndarray, *, clim) -> None:
    pv = _pv()
    P = np.asarray(data["points"], float)
    prn, trv = _lines(P, data["travel"], keep)
    if len(prn):
        cells = np.column_stack([np.full(len(prn), 2), prn - 1, prn]).ravel()
        poly = pv.PolyData(P, lines=cells)
        poly.point_data[color] = data["scalars"][color]
        if color == "layer":
            kw = layer_colouring(data["scalars"]["layer"])
        else:
            kw = {"scalar_bar_args": bar_args(color), "clim": clim}
        p.add_mesh(poly, scalars=color, cmap="viridis", line_width=2, **kw)
    if len(trv):
        cells = np.column_stack([np.full(len(trv), 2), trv - 1, trv]).ravel()
        p.add_mesh(pv.PolyData(P, lines=cells), color="#9a9a9a", line_width=1, opacity=0.5)
    for name, colour in (("collision", "red"), ("overhang", "orange")):
        pts = data["marks"].get(name)
        if pts is not None and len(pts):
            label = f"{name} points ({len(pts)})"
            p.add_points(pts, color=colour, point_size=7, render_points_as_spheres=True,
                         label=label)  # fmt: skip
    if any(len(v) for v in data["marks"].values()):
        p.add_legend(bcolor="white", face="circle", loc="lower center", size=(0.42, 0.09))


def render_preview(source, png, *, color=None, up=None, profile=None, animate=None,
                   window_size=(1000, 900)):  # fmt: skip
    """Draw a toolpath folder or a G-code file to ``png`` off-screen; with ``animate`` (a
    ``.gif`` path) also the print built up group by group. Returns ``Path(png)``."""
    pv = _pv()
    data = preview_data(source, up=up, profile=profile)
    choices = tuple(data["scalars"])
    color = choices[0] if color is None else color
    if color not in choices:
        raise InputError(f"--color: expected one of {', '.join(choices)} here, got {color!r}")
    s = data["scalars"][color]
    clim = (float(np.nanmin(s)), float(np.nanmax(s)) if np.nanmax(s) > np.nanmin(s) else 1.0)
    every = np.ones(len(data["points"]), bool)
    p = pv.Plotter(off_screen=True, window_size=list(window_size))
    _draw(p, data, color, every, clim=clim)
    p.add_text(data["title"], font_size=10)
    decorate(p)
    _camera_for(p, data["up"])
    p.screenshot(str(png))
    camera = p.camera_position
    p.close()
    if animate is not None:
        _animate(data, color, clim, camera, animate, window_size)
    return Path(png)


def _animate(data, color, clim, camera, gif, window_size) -> None:
    pv = _pv()
    groups = np.unique(data["group"])
    step = max(1, int(np.ceil(len(groups) / MAX_FRAMES)))
    p = pv.Plotter(off_screen=True, window_size=list(window_size))
    p.open_gif(str(gif))
    for last in groups[step - 1 :: step].tolist() + ([groups[-1]] if len(groups) % step else []):
        p.clear_actors()
        keep = data["group"] <= last
        _draw(p, data, color, keep, clim=clim)
        p.add_text(f"{data['title']} (up to {last})", font_size=10)
        p.camera_position = camera
        p.write_frame()
    p.close()
