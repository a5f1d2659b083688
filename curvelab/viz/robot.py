"""The UR cell holding the workpiece (paper §4.1): the joint figure of a plan and a time
slider moving the arm along it (robot base frame, mm).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from curvelab.viz._scene import _on_main_thread, _plotter, _pv, _refresh, _replace
from curvelab.viz._style import decorate, mpl_style

__all__ = ["plot_robot_plan", "robot_browser"]


def _envelope(t, y, n_bins: int):
    """Decimate samples to ``n_bins`` equal time bins keeping every peak.

    Parameters
    ----------
    t : (k,) increasing times, s
    y : (k,) or (k,c) values (NaN ignored)
    n_bins : number of bins (the figure's pixel columns)

    Returns
    -------
    t_mid : (b,) bin centres, s (empty bins left out)
    lo, hi : (b,) or (b,c) smallest and largest value in each bin
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if len(t) == 0:
        return t, y, y
    edges = np.linspace(t[0], t[-1], int(n_bins) + 1)[:-1]
    starts = np.unique(np.searchsorted(t, edges, side="left"))
    starts = starts[starts < len(t)]
    ends = np.append(starts[1:], len(t)) - 1
    with np.errstate(invalid="ignore"):
        lo = np.fmin.reduceat(y, starts, axis=0)
        hi = np.fmax.reduceat(y, starts, axis=0)
    return 0.5 * (t[starts] + t[ends]), lo, hi


def _draw_band(ax, t, lo, hi, raw: bool, **kw):
    """A line when ``raw`` (lo is hi), else the filled min..max band."""
    if raw:
        ax.plot(t, lo, lw=1.1, **kw)
    else:
        ax.fill_between(t, lo, hi, alpha=0.5, lw=0.8, edgecolor=kw.get("color"), **kw)


def _joint_speeds(t, q, limit):
    """|dq/dt| per sample (k-1, 6), deg/s, or in % of the joint limits ``limit (6,)`` rad/s."""
    dt = np.diff(t)
    qd = np.abs(np.diff(q, axis=0)) / np.where(dt > 0, dt, np.inf)[:, None]
    return 100.0 * qd / limit if limit is not None else np.degrees(qd)


def _shade_extruding(axes, t, on, n_bins: int) -> str:
    """Grey where the extruder is on, when its switches are few enough to see at ``n_bins``
    columns; else no shading and the share of extruding time for the title."""
    switches = int(np.count_nonzero(np.diff(on.astype(np.int8)))) if len(on) else 0
    if on.any() and switches <= n_bins // 4:
        for ax in axes:
            ax.fill_between(
                t, 0, 1, where=on, transform=ax.get_xaxis_transform(), color="0.9", lw=0, zorder=0
            )
        return "grey: extruding"
    share = float(np.mean(on)) if len(on) else 0.0
    return f"extruding {share:.0%} of the time ({switches // 2} stops, not shaded)"


@mpl_style
def plot_robot_plan(plan, png=None, *, title=None, t_range=None, width_px: int | None = None):
    """Joint angles, peak joint speeds and singularity margins of a plan over time.

    Long plans are decimated to the figure's pixel width: each column shows the smallest and
    largest value of its time span (a band), so no peak is lost; joint speeds are the peak
    ``|dq/dt|`` per column, in % of the cell's joint-speed limits when the plan has a cell.

    Parameters
    ----------
    plan : curvelab.machine Plan (or any object with ``plot_data()``; ``plan.cell.qd_max``
        (6,) rad/s, when present, scales the speeds)
    png : path, optional — write the figure there (Agg backend) and close it
    title : str, optional
    t_range : (t0, t1) s, optional — plot only this time window
    width_px : int, optional — columns to decimate to (default: the figure's width in pixels)

    Returns
    -------
    matplotlib Figure (``None`` when written to ``png``).
    """
    import matplotlib

    if png is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    d = plan.plot_data()
    t, q, m = (np.asarray(d[k], dtype=float) for k in ("times", "q", "margins"))
    on = np.asarray(d["extruder_on"], bool)
    if t_range is not None:
        sel = (t >= t_range[0]) & (t <= t_range[1])
        t, q, m, on = t[sel], q[sel], m[sel], on[sel]
    limit = getattr(getattr(plan, "cell", None), "qd_max", None)
    fig, axes = plt.subplots(3, 1, figsize=(10, 8.5), sharex=True, constrained_layout=True)
    n_bins = int(width_px or fig.get_figwidth() * fig.dpi)
    raw = len(t) <= 2 * n_bins
    speeds = _joint_speeds(t, q, limit)
    tq, qlo, qhi = _envelope(t, np.degrees(q), n_bins)
    ts, _, shi = _envelope(t[1:], speeds, n_bins)
    tm, mlo, mhi = _envelope(t, m, n_bins)
    for j in range(q.shape[1]):
        c = f"C{j}"
        _draw_band(axes[0], tq, qlo[:, j], qhi[:, j], raw, color=c, label=f"q{j + 1}")
        axes[1].plot(ts, shi[:, j], lw=0.9, color=c, label=f"q{j + 1}")
    axes[0].set_ylabel("joint angle (deg)")
    axes[0].legend(ncol=6, loc="upper right")
    if limit is not None:
        axes[1].axhline(100.0, color="k", ls="--", lw=1, label="limit")
        axes[1].set_ylabel("peak joint speed (% of limit)")
        axes[1].set_ylim(0, max(105.0, float(np.nanmax(shi, initial=0.0)) * 1.05))
    else:
        axes[1].set_ylabel("peak joint speed (deg/s)")
        axes[1].set_ylim(bottom=0)
    axes[1].legend(ncol=7, loc="upper right")
    colors = ("tab:red", "tab:blue", "tab:green")
    for k, (name, lo) in enumerate(zip(d["margin_names"], d["margin_min"], strict=True)):
        _draw_band(axes[2], tm, mlo[:, k], mhi[:, k], raw, color=colors[k], label=name)
        axes[2].axhline(lo, color=colors[k], ls=":", lw=1)
    axes[2].set_ylim(0, 1.05)
    axes[2].set_ylabel("singularity margin (dimensionless)")
    axes[2].set_xlabel("time (s)")
    axes[2].legend(loc="lower right")
    shade = _shade_extruding(axes, t, on, n_bins)
    status = "valid" if d["valid"] else "INVALID"
    span = float(t[-1] - t[0]) if len(t) else 0.0
    band = "" if raw else f"bands: min..max per {span / n_bins:.1f} s; "
    axes[0].set_title(
        title or f"robot plan ({status}): {len(t):,} samples over {span:.0f} s\n{band}{shade}"
    )
    if png is None:
        return fig
    fig.savefig(Path(png), dpi=110)
    plt.close(fig)
    return None


def robot_browser(plan, *, every=None):
    """A time slider moving the UR arm along a plan: links as tubes, the fixed nozzle, the
    plate and the path printed so far (in the robot base frame, mm)."""
    import ipywidgets as widgets

    from curvelab.machine.kinematics import fk_frames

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
    decorate(p)
    p.camera_position = "iso"
    p.camera.up = (0, 0, 1)
    p.reset_camera()
    k_slider.observe(_on_main_thread(draw), names="value")
    return p, widgets.VBox([k_slider, info])
