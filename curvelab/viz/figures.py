"""The paper's figures as matplotlib figures, saved as PNG and SVG at print resolution.

=============================  ==============================================================
function                       paper figure
=============================  ==============================================================
:func:`fig_nozzle_vectors`     Fig. 8: nozzle vectors on one layer before / after a change of
                               alpha and beta (Eq. 12), collision points marked
:func:`fig_weight_field`       Fig. 10: the RBF weight R on a section, the centres on it
:func:`fig_layer_risk`         Fig. 11: S_V and C_V on one layer, the Eq. 8 risk vertices
:func:`fig_layers_section`     Fig. 12: geodesic against RBF layers on the same section
:func:`fig_table1`             Table 1 as bars (``curvelab.viz.paper.plot_tables``)
:func:`fig_table2`             Table 2 as bars: V_U and VE per N_B range, ours and the paper's
=============================  ==============================================================

Each function takes the stage objects (``TetMesh``, ``Field``, ``Layer`` lists,
``LayerMetrics``, ``ToolpathResult``, the ``run_tables`` result) and returns a figure; it
computes nothing but the picture. :func:`gallery` draws the ones its inputs allow and writes
them with :func:`save_figure`. Sections are planar cuts through the part's centroid, parallel
to the build direction ``up`` and facing the camera of the 3D scenes; their axes are mm.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from curvelab.errors import InputError
from curvelab.viz._scene import _cut_normal, tet_grid
from curvelab.viz._style import mpl_style, scalar_title

__all__ = [
    "FIGURES",
    "FORMATS",
    "section",
    "fig_nozzle_vectors",
    "fig_weight_field",
    "fig_layer_risk",
    "fig_layers_section",
    "fig_table1",
    "fig_table2",
    "save_figure",
    "gallery",
]

#: Gallery file stems, in the paper's order.
FIGURES = (
    "fig08_nozzle_vectors",
    "fig10_weight_field",
    "fig11_layer_risk",
    "fig12_layers_section",
    "table1_bars",
    "table2_bars",
)

#: File formats :func:`save_figure` writes (png raster at its dpi; svg and pdf vector).
FORMATS = ("png", "svg", "pdf")


# ----------------------------------------------------------------------------------------------
# Sections


def section(mesh, point_data=None, cell_data=None, *, normal=None, origin=None):
    """The planar cut of ``mesh`` through ``origin`` with ``normal``, in plane coordinates.

    Parameters
    ----------
    mesh : TetMesh
    point_data : dict name -> (n,) per-vertex arrays, interpolated onto the cut
    cell_data : dict name -> (m,) per-tet arrays, carried to the cut triangles
    normal : (3,) plane normal (default: perpendicular to ``mesh.up``, facing the camera)
    origin : (3,) a point of the plane, mm (default: the vertex centroid)

    Returns
    -------
    dict with ``uv (k,2)`` mm (u across, v along ``up`` from the platform), ``tri (t,3)``,
    ``point`` and ``cell`` dicts of the cut's arrays, ``basis (2,3)`` (the u and v axes),
    ``origin (3,)``, ``normal (3,)``.
    """
    up = np.asarray(mesh.up, dtype=float)
    normal = _cut_normal(up) if normal is None else np.asarray(normal, dtype=float)
    normal = normal / np.linalg.norm(normal)
    origin = mesh.V.mean(0) if origin is None else np.asarray(origin, dtype=float)
    grid = tet_grid(mesh, point_data=point_data, cell_data=cell_data)
    cut = grid.slice(normal=tuple(normal), origin=tuple(origin)).triangulate()
    if cut.n_cells == 0:
        raise InputError("section: the plane misses the part")
    tri = np.asarray(cut.faces).reshape(-1, 4)[:, 1:]
    e_u = np.cross(up, normal)
    e_u /= np.linalg.norm(e_u)
    floor = float((mesh.V @ up).min())
    P = np.asarray(cut.points, dtype=float)
    uv = np.column_stack([(P - origin) @ e_u, P @ up - floor])
    return {
        "uv": uv,
        "tri": tri,
        "point": {k: np.asarray(cut.point_data[k]) for k in (point_data or {})},
        "cell": {k: np.asarray(cut.cell_data[k]) for k in (cell_data or {})},
        "basis": np.array([e_u, up]),
        "origin": origin,
        "normal": normal,
        "floor": floor,
    }


def _section_axes(ax, sec, *, title):
    import matplotlib.tri as mtri

    t = mtri.Triangulation(sec["uv"][:, 0], sec["uv"][:, 1], sec["tri"])
    lo, hi = sec["uv"].min(0), sec["uv"].max(0)
    pad = 0.02 * float(np.max(hi - lo))
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("across the section (mm)")
    ax.set_ylabel("height above the platform (mm)")
    ax.set_title(title)
    return t


# ----------------------------------------------------------------------------------------------
# Fig. 8


def _worst_layer(result) -> int:
    """The layer with the most collision points (else the most overhang violations, else the
    middle one) of a ToolpathResult."""
    tp = result.toolpath
    if result.collision is not None and result.collision.hits:
        layers, counts = np.unique(tp.layer[result.collision.hit], return_counts=True)
        return int(layers[np.argmax(counts)])
    ids = np.unique(tp.layer)
    return int(ids[len(ids) // 2])


@mpl_style
def fig_nozzle_vectors(before, after, *, layer=None, every=None, scale=None, figsize=(11, 5.2)):
    """Fig. 8: the nozzle vectors P_V along one layer's path before and after a change of
    alpha and beta, points where the nozzle hits printed material marked.

    Parameters
    ----------
    before, after : curvelab.pipeline.ToolpathResult of the same layers with two alpha/beta
        (collisions checked: ``collision=True``)
    layer : layer index to draw (default: the one with the most hits in ``before``)
    every : draw every ``every``-th vector (default: about 150 vectors)
    scale : arrow length, mm (default: a tenth of the layer's extent)
    """
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    layer = _worst_layer(before) if layer is None else int(layer)
    fig = plt.figure(figsize=figsize, constrained_layout=True)
    colours = {1: "orange", 2: "crimson", 3: "royalblue"}
    names = {1: "cone / tip gouges", 2: "holder collides", 3: "platform"}
    for i, (res, tag) in enumerate(((before, "before"), (after, "after"))):
        tp = res.toolpath
        sel = np.flatnonzero(tp.layer == layer)
        if not len(sel):
            raise InputError(f"layer: {layer} has no toolpath point in the {tag} result")
        P, D = tp.points[sel], tp.directions[sel]
        ext = float(np.linalg.norm(P.max(0) - P.min(0))) or 1.0
        k = max(1, len(sel) // 150) if every is None else max(1, int(every))
        s = 0.1 * ext if scale is None else float(scale)
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        ax.plot(*P.T, color="0.55", lw=0.6)
        q = P[::k]
        ax.quiver(*q.T, *(D[::k] * s).T, color="steelblue", lw=0.7, arrow_length_ratio=0.25)
        hits = 0
        if res.collision is not None:
            kind = res.collision.kind[sel]
            hits = int((kind > 0).sum())
            for kd, c in colours.items():
                m = kind == kd
                if m.any():
                    ax.scatter(*P[m].T, color=c, s=10, depthshade=False)
        ax.set_box_aspect(np.ptp(np.vstack([P, P + D * s]), axis=0) + 1e-9)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        ax.tick_params(labelsize=7)
        ax.view_init(elev=25, azim=-60)
        over = res.overhang.violations if res.overhang is not None else 0
        ax.set_title(
            f"{tag}: alpha {res.alpha:.2f}, beta {res.beta:.2f}\n"
            f"layer {layer}: {hits} of {len(sel)} points hit, "
            f"{over} overhang violations (all layers)"
        )
    handles = [Line2D([], [], color="steelblue", label="nozzle vector P_V")]
    handles += [
        Line2D([], [], color=c, marker="o", ls="", label=names[kd]) for kd, c in colours.items()
    ]
    fig.legend(handles=handles, loc="lower center", ncols=4, frameon=False)
    fig.suptitle("Nozzle orientation (Eq. 12) before and after a change of alpha, beta")
    return fig


# ----------------------------------------------------------------------------------------------
# Fig. 10


@mpl_style
def fig_weight_field(mesh, weight, centres=None, values=None, *, design=None, figsize=(7, 6)):
    """Fig. 10: the RBF weight ``R (m,)`` on a section through the part, the centres
    projected onto it (red; labels: centre values, times the design's layer-budget scale
    when ``design`` is given).

    Parameters
    ----------
    mesh : TetMesh
    weight : (m,) per-tet weight (``Field.weight``), dimensionless
    centres : (k,3) centres, mm; values : (k,)
    design : RBFDesign, optional, in place of ``centres`` and ``values``
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    if design is not None:
        centres, values = design.centres, np.asarray(design.values) * design.scale
    w = np.asarray(weight, dtype=float)
    if w.shape != (mesh.n_tets,):
        raise InputError(f"weight: expected {mesh.n_tets} per-tet values, got {w.shape}")
    sec = section(mesh, cell_data={"R": w})
    fig, ax = plt.subplots(figsize=figsize, constrained_layout=True)
    t = _section_axes(ax, sec, title="RBF weight field R on a section through the part")
    c = max(1.05, float(w.max()), 1.0 / max(float(w.min()), 1e-12))
    # white at R = 1 (the geodesic field), red where layers get thinner, blue thicker
    norm = TwoSlopeNorm(vmin=1 / c, vcenter=1.0, vmax=c)
    pc = ax.tripcolor(t, facecolors=sec["cell"]["R"], cmap="RdBu_r", norm=norm)
    fig.colorbar(pc, ax=ax, shrink=0.8, label=scalar_title("R").replace("\n", " "))
    if centres is not None and len(centres):
        C = np.asarray(centres, dtype=float).reshape(-1, 3)
        uv = np.column_stack([(C - sec["origin"]) @ sec["basis"][0], C @ sec["basis"][1]])
        uv[:, 1] -= sec["floor"]
        ax.scatter(*uv.T, s=60, color="crimson", edgecolor="k", zorder=3, label="RBF centres")
        for i, (u, v) in enumerate(uv):
            text = f"C{i + 1}" if values is None else f"C{i + 1}: {np.asarray(values)[i]:.2f}"
            ax.annotate(text, (u, v), xytext=(5, 5), textcoords="offset points", fontsize=8)
        ax.legend(loc="upper right", title="projected onto the section", title_fontsize=8)
    return fig


# ----------------------------------------------------------------------------------------------
# Fig. 11


def _layer_plane(V):
    """Orthonormal in-plane axes (2,3) of a layer's vertices ``V (k,3)``: its two principal
    directions."""
    X = V - V.mean(0)
    _, _, vt = np.linalg.svd(X, full_matrices=False)
    return vt[:2]


@mpl_style
def fig_layer_risk(metrics, layer=None, *, figsize=(11, 4.8)):
    """Fig. 11: shape index S_V and curvedness C_V on one layer, the high-risk vertices of
    Eq. 8 (S_V < sv_max and C_V > cv_min) in black; the layer seen along its mean normal.

    Parameters
    ----------
    metrics : curvelab.metrics.LayerMetrics
    layer : position in ``metrics.rows`` (default: the one with the most high-risk vertices)
    """
    import matplotlib.pyplot as plt
    import matplotlib.tri as mtri

    rows = metrics.rows
    if not rows:
        raise InputError("metrics: no layer to draw")
    k = int(np.argmax([r.H_K for r in rows])) if layer is None else int(layer)
    if not 0 <= k < len(rows):
        raise InputError(f"layer: {k} is outside 0..{len(rows) - 1}")
    lay = metrics.layers[k]
    prm = metrics.params
    S = np.asarray(metrics.shape_index[k], dtype=float)
    C = np.asarray(metrics.curvedness[k], dtype=float)
    uv = (lay.V - lay.V.mean(0)) @ _layer_plane(lay.V).T
    t = mtri.Triangulation(uv[:, 0], uv[:, 1], lay.F)
    with np.errstate(invalid="ignore"):
        risk = np.isfinite(S) & np.isfinite(C) & (S < prm.sv_max) & (C > prm.cv_min)
    finite_c = C[np.isfinite(C)]
    c_hi = float(max(np.percentile(finite_c, 99), 2 * prm.cv_min)) if len(finite_c) else 1.0
    fig, axes = plt.subplots(1, 2, figsize=figsize, constrained_layout=True)
    panels = (
        ("S_V", np.nan_to_num(S), "coolwarm", (-1.0, 1.0)),
        ("C_V", np.nan_to_num(C), "magma", (0.0, c_hi)),
    )
    for ax, (name, x, cmap, (lo, hi)) in zip(axes, panels, strict=True):
        pc = ax.tripcolor(t, x, cmap=cmap, vmin=lo, vmax=hi, shading="gouraud")
        fig.colorbar(pc, ax=ax, shrink=0.85, label=scalar_title(name).replace("\n", " "))
        ax.scatter(*uv[risk].T, s=9, color="black", label=f"high risk ({int(risk.sum())})")
        ax.set_aspect("equal")
        ax.set_xlabel("in the layer (mm)")
        ax.set_title(name)
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_ylabel("in the layer (mm)")
    fig.suptitle(
        f"Layer {rows[k].index}: S_V and C_V, high risk where S_V < {prm.sv_max:g} and "
        f"C_V > {prm.cv_min:g} (Eq. 8)"
    )
    return fig


# ----------------------------------------------------------------------------------------------
# Fig. 12


@mpl_style
def fig_layers_section(mesh, fields, layer_height, *, difference=True, figsize=None):
    """Fig. 12: the layers of each field where they cross the same section: curves one
    ``layer_height`` of phi apart (the iso-values ``curvelab.layers.layer_values`` slices at).

    Parameters
    ----------
    mesh : TetMesh
    fields : dict label -> Field (e.g. ``{"geodesic": f0, "RBF, N_B = 4": f1}``)
    layer_height : float or dict label -> float, dF, mm
    difference : bool, with two fields a third panel shows ``phi_2 - phi_1`` on the section,
        mm (where the second field's layers run ahead of or behind the first's; readable when
        the two stacks of curves look alike)
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    from curvelab.layers import layer_values

    if not fields:
        raise InputError("fields: no field to draw")
    diff = difference and len(fields) == 2
    n = len(fields) + int(diff)
    fig, axes = plt.subplots(1, n, figsize=figsize or (5.2 * n, 5.6), constrained_layout=True)
    axes = np.atleast_1d(axes)
    phis = {label: np.asarray(f.phi, dtype=float) for label, f in fields.items()}
    sec = section(mesh, point_data={f"phi{i}": p for i, p in enumerate(phis.values())})
    for i, (ax, (label, phi)) in enumerate(zip(axes, phis.items(), strict=False)):
        h = layer_height[label] if isinstance(layer_height, dict) else layer_height
        levels = layer_values(phi, h)
        t = _section_axes(ax, sec, title=f"{label}: {len(levels)} layers every {h:g} mm")
        fill = np.full(len(sec["tri"]), 0.15)  # the part's section in light grey
        ax.tripcolor(t, facecolors=fill, cmap="Greys", vmin=0.0, vmax=1.0)
        lw = 0.8 if len(levels) <= 60 else 0.45
        ax.tricontour(t, sec["point"][f"phi{i}"], levels=np.sort(levels), colors="k", linewidths=lw)
    if diff:
        (a, b), ax = phis.keys(), axes[-1]
        d = sec["point"]["phi1"] - sec["point"]["phi0"]
        t = _section_axes(ax, sec, title=f"phi of {b} minus phi of {a}")
        top = max(float(np.abs(d).max()), 1e-9)
        pc = ax.tripcolor(t, d, cmap="RdBu_r", norm=TwoSlopeNorm(0.0, -top, top), shading="gouraud")
        fig.colorbar(pc, ax=ax, shrink=0.8, label="phi difference (mm)")
    fig.suptitle("Curved layers crossing one section (each line: one layer)")
    return fig


# ----------------------------------------------------------------------------------------------
# Tables 1 and 2


def fig_table1(result):
    """Table 1 as bars, ours beside the paper's (see :func:`curvelab.viz.paper.plot_tables`)."""
    from curvelab.viz.paper import plot_tables

    return plot_tables(result)


@mpl_style
def fig_table2(result, *, figsize=(11, 4.2)):
    """Table 2 as bars: V_U and VE of the RBF field per N_B range, relative to the first range
    of each model (below 1: better with more centres), ours beside the paper's."""
    import matplotlib.pyplot as plt

    from curvelab.viz.paper import PAPER_TABLE2

    models = [m for m in result["models"] if m.get("table2")]
    if not models:
        raise InputError("tables: the result holds no Table 2 rows")
    fig, axes = plt.subplots(1, 2, figsize=figsize, constrained_layout=True)
    for ax, (key, j) in zip(axes, (("V_U", 1), ("VE", 2)), strict=True):
        labels, ours, paper = [], [], []
        for m in models:
            t2 = m["table2"]
            pp = PAPER_TABLE2.get(m["model"], ())
            ref = float(t2[0][key]) or np.nan
            pref = float(pp[0][j]) if pp else np.nan
            for i, row in enumerate(t2):
                labels.append(f"{m['model']}\n{row['method'].replace('rbf N_B ', 'N_B ')}")
                ours.append(float(row[key]) / ref)
                paper.append(float(pp[i][j]) / pref if i < len(pp) else np.nan)
        x = np.arange(len(labels))
        ax.bar(x - 0.2, ours, 0.4, label=f"ours ({result.get('mode', '')})", color="steelblue")
        ax.bar(x + 0.2, paper, 0.4, label="paper", color="lightgray", edgecolor="k")
        ax.axhline(1.0, color="k", lw=1, ls="--")
        ax.set_xticks(x, labels, fontsize=7)
        ax.set_title(f"{key} relative to the first N_B range")
        top = np.nanmax(np.r_[ours, paper, 1.0])
        ax.set_ylim(0, max(1.15, float(top) * 1.1))
    h, lab = axes[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="upper right", ncols=2)
    fig.suptitle("Table 2 as ratios (below the dashed line: better than the first range)", x=0.4)
    return fig


# ----------------------------------------------------------------------------------------------
# Writing


def save_figure(fig, out, stem: str, *, formats=("png", "svg"), dpi: int = 300) -> list[Path]:
    """Write ``fig`` as ``out/stem.<format>`` for each format (png at ``dpi``; svg and pdf
    vector) and close it. Returns the paths."""
    import matplotlib.pyplot as plt

    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise InputError(f"formats: expected some of {', '.join(FORMATS)}, got {list(formats)}")
    if not (isinstance(dpi, int | float) and 50 <= dpi <= 2400):
        raise InputError(f"dpi: expected 50 to 2400, got {dpi!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    # a fixed salt for the svg element ids: the same figure writes the same bytes
    with plt.rc_context({"svg.hashsalt": "curvelab"}):
        for f in formats:
            p = out / f"{stem}.{f}"
            fig.savefig(p, dpi=dpi, bbox_inches="tight", metadata=_metadata(f))
            paths.append(p)
    plt.close(fig)
    return paths


def _metadata(fmt: str) -> dict:
    # no creation date in svg/pdf, so the same inputs write the same files
    if fmt == "svg":
        return {"Date": None}
    if fmt == "pdf":
        return {"CreationDate": None}
    return {}


def gallery(
    out,
    *,
    mesh=None,
    geodesic=None,
    rbf=None,
    layer_height=None,
    design=None,
    metrics=None,
    toolpaths=None,
    tables=None,
    formats=("png", "svg"),
    dpi: int = 300,
) -> dict:
    """Draw every figure the inputs allow and write it to ``out`` (see :data:`FIGURES`).

    Parameters
    ----------
    out : folder written into
    mesh : TetMesh (Figs. 10, 12)
    geodesic, rbf : Field of the geodesic and the RBF-weighted field (Fig. 12 needs both or
        either; Fig. 10 needs ``rbf``)
    layer_height : dF, mm, or dict {"geodesic": .., "rbf": ..} (Fig. 12)
    design : RBFDesign of ``rbf`` (Fig. 10: its centres)
    metrics : LayerMetrics (Fig. 11)
    toolpaths : (before, after) ToolpathResults (Fig. 8)
    tables : the ``curvelab.tables.run_tables`` result (Tables 1 and 2)
    formats, dpi : as for :func:`save_figure`

    Returns
    -------
    dict stem -> list of Paths written, and ``"skipped"`` -> {stem: why}
    """
    written, skipped = {}, {}

    def put(stem, make, why):
        if why:
            skipped[stem] = why
            return
        written[stem] = save_figure(make(), out, stem, formats=formats, dpi=dpi)

    put(
        "fig08_nozzle_vectors",
        lambda: fig_nozzle_vectors(*toolpaths),
        None if toolpaths is not None else "no toolpaths given",
    )
    put(
        "fig10_weight_field",
        lambda: fig_weight_field(mesh, rbf.weight, design=design),
        None if mesh is not None and rbf is not None else "no RBF field given",
    )
    put(
        "fig11_layer_risk",
        lambda: fig_layer_risk(metrics),
        None if metrics is not None else "no metrics given",
    )
    fields = {}
    heights = {}
    for label, f, key in (("geodesic", geodesic, "geodesic"), ("RBF", rbf, "rbf")):
        if f is not None:
            fields[label] = f
            h = layer_height.get(key) if isinstance(layer_height, dict) else layer_height
            heights[label] = h
    if design is not None and "RBF" in fields:
        fields[f"RBF, N_B = {design.n_centres}"] = fields.pop("RBF")
        heights[f"RBF, N_B = {design.n_centres}"] = heights.pop("RBF")
    put(
        "fig12_layers_section",
        lambda: fig_layers_section(mesh, fields, heights),
        None
        if mesh is not None and fields and all(h for h in heights.values())
        else "no field or layer height given",
    )
    put("table1_bars", lambda: fig_table1(tables), None if tables else "no tables result given")
    has_t2 = bool(tables) and any(m.get("table2") for m in tables.get("models", ()))
    put("table2_bars", lambda: fig_table2(tables), None if has_t2 else "no Table 2 rows given")
    return {**written, "skipped": skipped}
