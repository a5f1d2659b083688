"""The paper's Table 1 and Table 2 numbers, and our tables beside them (Markdown, orderings as
booleans, a ratio bar chart).

Input: the result dict of ``curvelab.tables.run_tables``; output: text and a matplotlib figure.
"""

from __future__ import annotations

import numpy as np

from curvelab.tables import PAPER_TABLE1, PAPER_TABLE2
from curvelab.viz._style import mpl_style

__all__ = ["PAPER_TABLE1", "PAPER_TABLE2", "tables_beside_paper", "table_orderings", "plot_tables"]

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
    ``"rbf_vs_geodesic"`` (RBF no worse on V_O, better on V_U and VE), ``"nb"`` (Table 2:
    more centres give a smaller V_U and VE) or ``"nb_objective"`` (Table 2: the choice's own
    key, tier, then the common gain as a fraction of the margins (up to 1), then
    ``VE/VE_geo + V_U/V_U_geo``, is not worse with more centres: the
    model's ``table2_monotone``; ``VE/VE_geo + V_U/V_U_geo`` for a result without it). Only
    booleans, no numbers, so the lines can be a checked notebook output.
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
        if which == "nb_objective":
            ok = m.get("table2_monotone")
            if ok is None:  # a result without the choice's own flag: the plain score
                g = rows["geodesic"]
                obj = [r["VE"] / g["VE"] + r["V_U"] / max(g["V_U"], 1) for r in m["table2"]]
                ok = all(b <= a for a, b in zip(obj[:-1], obj[1:], strict=True))
            lines.append(f"{m['model']}: best objective not worse as N_B grows: {ok}")
            continue
        if which not in _ORDERINGS:
            raise ValueError(
                "which: expected geodesic_vs_planar, rbf_vs_geodesic, nb or nb_objective, "
                f"got {which!r}"
            )
        for a, b, key, rel in _ORDERINGS[which]:
            x, y = rows[a][key], rows[b][key]
            ok = x < y if rel == "<" else x <= y
            lines.append(
                f"{m['model']}: {_METHOD_LABEL[a]} {key} {rel} {_METHOD_LABEL[b]} {key}: {ok}"
            )
    return "\n".join(lines)


@mpl_style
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
        ax.set_xticks(x, labels)
        ax.set_title(title)
        ax.set_ylim(0, max(1.15, float(np.nanmax(ours + paper)) * 1.1))
    h, lab = axes[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="upper right", ncols=2)
    fig.suptitle("Table 1 as ratios (below the dashed line: better than the reference)", x=0.35)
    return fig
