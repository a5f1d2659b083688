"""Figures for robot plans (matplotlib, imported lazily; to be folded into ``curvelab.viz``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_joints"]


def plot_joints(plan, png=None, *, title=None, t_range=None, max_points: int = 20000):
    """Joint angles, joint speeds and singularity margins of a plan over time.

    Parameters
    ----------
    plan : curvelab.machine.ur.Plan (or any object with ``plot_data()``)
    png : path, optional — write the figure there (Agg backend) and close it.
    t_range : (t0, t1) s, optional — plot only this time window.
    max_points : int — plot at most this many samples per curve (evenly strided).

    Returns
    -------
    matplotlib Figure (``None`` when written to ``png``).
    """
    import matplotlib

    if png is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    d = plan.plot_data()
    t, q, m = d["times"], d["q"], d["margins"]
    on = np.asarray(d["extruder_on"], bool)
    if t_range is not None:
        sel = (t >= t_range[0]) & (t <= t_range[1])
        t, q, m, on = t[sel], q[sel], m[sel], on[sel]
    stride = max(1, int(np.ceil(len(t) / max_points)))
    ts, qs, ms = t[::stride], q[::stride], m[::stride]
    dt = np.diff(t)
    qd = np.diff(q, axis=0) / np.where(dt > 0, dt, np.inf)[:, None]
    fig, axes = plt.subplots(3, 1, figsize=(10, 8.5), sharex=True, constrained_layout=True)
    for j in range(6):
        axes[0].plot(ts, np.degrees(qs[:, j]), lw=1.2, label=f"q{j + 1}")
    axes[0].set_ylabel("joint angle (deg)")
    axes[0].legend(ncol=6, fontsize=8, loc="upper right")
    for j in range(6):
        axes[1].plot(t[:-1][::stride], np.degrees(qd[::stride, j]), lw=0.8, label=f"q{j + 1}")
    axes[1].set_ylabel("joint speed (deg/s)")
    colors = ("tab:red", "tab:blue", "tab:green")
    for k, (name, lo) in enumerate(zip(d["margin_names"], d["margin_min"], strict=True)):
        axes[2].plot(ts, ms[:, k], color=colors[k], lw=1.2, label=name)
        axes[2].axhline(lo, color=colors[k], ls=":", lw=1)
    axes[2].set_ylim(0, 1.05)
    axes[2].set_ylabel("singularity margin")
    axes[2].set_xlabel("time (s)")
    axes[2].legend(fontsize=8, loc="lower right")
    if on.any():
        for ax in axes:
            ax.fill_between(
                t, 0, 1, where=on, transform=ax.get_xaxis_transform(), color="0.9", lw=0, zorder=0
            )
    status = "valid" if d["valid"] else "INVALID"
    axes[0].set_title(
        title or f"robot plan ({status}): joints, speeds, singularity margins (grey: extruding)"
    )
    if png is None:
        return fig
    fig.savefig(Path(png), dpi=110)
    plt.close(fig)
    return None
