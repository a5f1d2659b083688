"""Machines: the UR5 / UR5e robot cell that holds the workpiece under a fixed nozzle.

- :mod:`curvelab.machine.cell` — the cell model (:class:`Cell`, TOML file, documented default).
- :mod:`curvelab.machine.ur` — kinematics, all-branch analytic IK, planning (:func:`plan_robot`
  -> :class:`Plan`), dry-run report, URScript.
- :mod:`curvelab.machine.rtde` — :class:`RobotSession` and the executor interface (a real
  ur_rtde executor and a recording executor for tests); ur_rtde is imported only when used.
- :mod:`curvelab.machine.plots` — a joint-angle / singularity-margin figure (matplotlib, lazy).
"""

from curvelab.machine.cell import Cell, PlanOptions, cell_to_toml, default_cell, load_cell
from curvelab.machine.rtde import (
    Executor,
    RecordingExecutor,
    RobotSession,
    RtdeExecutor,
    RunLog,
)
from curvelab.machine.ur import (
    Plan,
    constraint_errors,
    fk,
    flange_poses,
    format_report,
    ik,
    ik_branch,
    plan_robot,
    plate_transform,
    singularity_margins,
    urscript,
)

__all__ = [
    "Cell",
    "PlanOptions",
    "cell_to_toml",
    "default_cell",
    "load_cell",
    "Plan",
    "plan_robot",
    "plate_transform",
    "fk",
    "ik",
    "ik_branch",
    "flange_poses",
    "constraint_errors",
    "singularity_margins",
    "format_report",
    "urscript",
    "Executor",
    "RecordingExecutor",
    "RtdeExecutor",
    "RobotSession",
    "RunLog",
]
