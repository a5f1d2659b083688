"""Figures for robot plans: :func:`plot_joints` is :func:`curvelab.viz.plot_robot_plan`
(matplotlib, imported lazily), kept under this name for the ``robot --png`` command."""

from __future__ import annotations

__all__ = ["plot_joints"]


def plot_joints(plan, png=None, *, title=None, t_range=None, width_px: int | None = None):
    """Joint angles, peak joint speeds and singularity margins of a plan over time; see
    :func:`curvelab.viz.plot_robot_plan` (same parameters, same figure)."""
    from curvelab.viz.robot import plot_robot_plan

    return plot_robot_plan(plan, png, title=title, t_range=t_range, width_px=width_px)
