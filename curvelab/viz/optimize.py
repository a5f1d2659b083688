"""The optimisation (paper §3.1): NSGA-II candidates and the Pareto set in the (VE mm³, V_U)
plane, and the best feasible scores per generation.

Input: a :class:`curvelab.optimize.OptimizeResult` or its ``pareto_front_data``; output:
matplotlib axes and figures.
"""

from __future__ import annotations

import numpy as np

from curvelab.viz._style import mpl_style

__all__ = ["plot_pareto", "plot_optimization"]


@mpl_style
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
    )
    ax.legend()
    return ax


@mpl_style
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
    b.legend()
    return fig
