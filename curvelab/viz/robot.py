"""The UR cell holding the workpiece (paper §4.1): the joint figure of a plan and a time
slider moving the arm along it (robot base frame, mm).
"""

from __future__ import annotations

import numpy as np

from curvelab.viz._scene import _on_main_thread, _plotter, _pv, _refresh, _replace
from curvelab.viz._style import decorate

__all__ = ["plot_robot_plan", "robot_browser"]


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
    decorate(p)
    p.camera_position = "iso"
    p.camera.up = (0, 0, 1)
    p.reset_camera()
    k_slider.observe(_on_main_thread(draw), names="value")
    return p, widgets.VBox([k_slider, info])
