"""Kept for compatibility: the UR code now lives in one module per job.

- :mod:`curvelab.machine.kinematics` — DH tables, FK, all-branch IK, Jacobian, singularity
  margins, rotations and the workpiece/flange poses;
- :mod:`curvelab.machine.planning` — the psi x branch search, timing, :class:`Plan`,
  :func:`plan_robot`, :func:`check_trajectory`;
- :mod:`curvelab.machine.urscript` — adaptive sampling and the URScript program;
- :mod:`curvelab.machine.report` — the dry-run report and its text;
- :mod:`curvelab.folders.plan` — the plan folder (arrays, CSVs, checksum).

New code imports from those modules; this one only re-exports their names.
"""

from curvelab.machine.kinematics import (
    BRANCH_NAMES,
    DH,
    align_rotation,
    axis_rotation,
    constraint_errors,
    dh_table,
    fk,
    fk_frames,
    flange_poses,
    ik,
    ik_branch,
    jacobian,
    plate_transform,
    singularity_margins,
    workpiece_poses,
)
from curvelab.machine.planning import Plan, accel_window, check_trajectory, plan_robot
from curvelab.machine.report import format_report, plan_report
from curvelab.machine.urscript import adaptive_samples, urscript

__all__ = [
    "DH",
    "dh_table",
    "fk",
    "fk_frames",
    "jacobian",
    "ik",
    "ik_branch",
    "singularity_margins",
    "align_rotation",
    "axis_rotation",
    "workpiece_poses",
    "flange_poses",
    "plate_transform",
    "accel_window",
    "constraint_errors",
    "Plan",
    "plan_robot",
    "check_trajectory",
    "plan_report",
    "format_report",
    "urscript",
    "adaptive_samples",
    "BRANCH_NAMES",
]
