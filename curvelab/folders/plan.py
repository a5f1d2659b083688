"""The plan folder (``curvelab robot plan``): one UR5 plan, written and read here only.

Layout (format 1)::

    PLAN/
      .curvelab        marker {"kind": "plan"} (curvelab.outputs.atomic_dir)
      summary.json     {"kind": "plan", "format": 1, "checksum": {"sha256": ...}, valid, ...}
      plan.npz         every Plan array (np.savez_compressed; read with allow_pickle=False)
      trajectory.csv   t_s,q1_rad..q6_rad,extruder_on,extruder_rate_mm_s (one row per servo step)
      waypoints.csv    i,t_s,q1_rad..q6_rad,psi_deg,branch,wrist_margin,elbow_margin,
                       shoulder_margin (one row per toolpath point; margins are unitless)
      program.script   URScript (valid plans only); over the controller limit, the parts
                       program_001.script, program_002.script, ... instead (run in order)
      report.json      the dry-run report, with "kind", "format" and the program size
      report.txt       the same as text
      cell.toml        the cell used
      joints.png       with png=True
      run_log.npz      written by ``curvelab robot run --live``

The summary holds the sha256 of the arrays in ``plan.npz`` (:func:`plan_checksum`), which
:func:`read_plan` verifies: a plan changed after planning is refused. A checksum is no
protection against someone who recomputes it; ``robot run`` therefore also re-validates the
trajectory itself (:func:`curvelab.machine.planning.check_trajectory`).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import tomllib
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from curvelab.errors import InputError
from curvelab.machine.cell import cell_from_dict, cell_to_toml
from curvelab.machine.kinematics import singularity_margins
from curvelab.machine.planning import Plan
from curvelab.machine.report import URSCRIPT_LIMIT_BYTES, format_report, program_info
from curvelab.machine.urscript import urscript_parts
from curvelab.outputs import atomic_dir, atomic_write

__all__ = [
    "KIND",
    "FORMAT",
    "PLAN_ARRAYS",
    "plan_to_arrays",
    "plan_from_arrays",
    "plan_checksum",
    "plan_dir",
    "write_plan_files",
    "write_plan",
    "read_plan",
    "read_plan_summary",
    "write_run_log",
]

KIND = "plan"
FORMAT = 1

# Plan fields stored as numeric arrays, with the dtype kind each must have and its shape rule:
# "n" one per waypoint, "k" one per servo sample, "e" one per extruder event.
PLAN_ARRAYS = {
    "plate_from_part": ("f", (4, 4)),
    "points": ("f", ("n", 3)),
    "directions": ("f", ("n", 3)),
    "extrusion": ("f", ("n",)),
    "travel": ("b", ("n",)),
    "layer": ("iu", ("n",)),
    "psi": ("f", ("n",)),
    "branch": ("iu", ("n",)),
    "q_waypoints": ("f", ("n", 6)),
    "waypoint_times": ("f", ("n",)),
    "reachable": ("b", ("n",)),
    "times": ("f", ("k",)),
    "q": ("f", ("k", 6)),
    "segment": ("iu", ("k",)),
    "fraction": ("f", ("k",)),
    "margins": ("f", ("k", 3)),
    "extruder_on": ("b", ("k",)),
    "extruder_rate": ("f", ("k",)),
    "event_index": ("iu", ("e",)),
    "event_on": ("b", ("e",)),
    "event_level": ("f", ("e",)),
    "event_rate": ("f", ("e",)),
}
_TEXT = ("cell_toml", "problems", "report")


def plan_to_arrays(plan: Plan) -> dict:
    """Every plan array by field name, plus ``cell_toml``, ``valid``, ``problems`` and
    ``report`` as 0-d arrays (text as unicode, no pickles); :func:`plan_from_arrays` reads it."""
    d = {k: np.asarray(getattr(plan, k)) for k in PLAN_ARRAYS}
    d["cell_toml"] = np.array(cell_to_toml(plan.cell))
    d["valid"] = np.array(bool(plan.valid))
    d["problems"] = np.array(json.dumps(list(plan.problems)))
    d["report"] = np.array(json.dumps(plan.report))
    return d


def _check_array_shapes(d: dict, source) -> None:
    sizes = {"n": len(np.atleast_1d(d["points"])), "k": len(np.atleast_1d(d["q"]))}
    sizes["e"] = len(np.atleast_1d(d["event_index"]))
    for name, (kinds, rule) in PLAN_ARRAYS.items():
        a = d[name]
        want = tuple(sizes[r] if isinstance(r, str) else r for r in rule)
        if a.dtype.kind not in kinds or a.shape != want:
            raise InputError(
                f"array {name}: expected shape {want} of kind {kinds!r}, "
                f"got {a.shape} {a.dtype.str}",
                source,
            )
    if sizes["n"] < 2 or sizes["k"] < 1:
        raise InputError(f"{sizes['n']} waypoints, {sizes['k']} servo samples: empty plan", source)


def _text(d: dict, name: str, source) -> str:
    a = d[name]
    if a.dtype.kind != "U" or a.shape != ():
        raise InputError(f"array {name}: expected text, got {a.shape} {a.dtype.str}", source)
    return str(a)


def plan_from_arrays(d: dict, source: str | None = None) -> Plan:
    """A :class:`~curvelab.machine.planning.Plan` from the arrays of :func:`plan_to_arrays`.

    Raises
    ------
    InputError
        When an array is missing or has the wrong kind or shape, or the cell, problems or
        report text does not parse.
    """
    missing = [k for k in (*PLAN_ARRAYS, *_TEXT, "valid") if k not in d]
    if missing:
        raise InputError(
            f"not a curvelab robot plan: {len(missing)} arrays missing (first: {missing[0]})",
            source,
        )
    kw = {k: np.asarray(d[k]) for k in PLAN_ARRAYS}
    _check_array_shapes(kw, source)
    try:
        cell_dict = tomllib.loads(_text(d, "cell_toml", source))
        problems = json.loads(_text(d, "problems", source))
        report = json.loads(_text(d, "report", source))
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"plan text does not parse ({type(exc).__name__})", source) from None
    if not isinstance(problems, list) or not isinstance(report, dict):
        raise InputError("plan text: problems must be a list and report an object", source)
    valid = np.asarray(d["valid"])
    if valid.dtype.kind != "b" or valid.shape != ():
        raise InputError(f"array valid: expected a boolean, got {valid.dtype.str}", source)
    cell = cell_from_dict(cell_dict, source)
    return Plan(
        cell=cell, valid=bool(valid), problems=tuple(map(str, problems)), report=report, **kw
    )


def plan_checksum(arrays: dict) -> str:
    """sha256 (hex) of the arrays of a plan: names, dtypes, shapes and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


# --------------------------------------------------------------------------- writing


def _csv(cols, header: str, fmt) -> str:
    buf = io.StringIO()
    np.savetxt(buf, cols, fmt=fmt, delimiter=",")
    return header + "\n" + buf.getvalue()


def trajectory_csv(plan: Plan) -> str:
    """The servo trajectory, one row per sample: ``t_s, q1_rad..q6_rad, extruder_on (0/1),
    extruder_rate_mm_s``."""
    cols = np.column_stack([plan.times, plan.q, plan.extruder_on.astype(int), plan.extruder_rate])
    head = "t_s," + ",".join(f"q{j}_rad" for j in range(1, 7)) + ",extruder_on,extruder_rate_mm_s"
    return _csv(cols, head, ["%.6f"] + ["%.8f"] * 6 + ["%d", "%.6f"])


def waypoints_csv(plan: Plan) -> str:
    """One row per toolpath point: ``i, t_s, q1_rad..q6_rad, psi_deg, branch`` and the three
    singularity margins (unitless, 0 at the singularity)."""
    m = singularity_margins(plan.q_waypoints, plan.cell.robot)
    idx = np.arange(len(plan.points))
    cols = np.column_stack(
        [idx, plan.waypoint_times, plan.q_waypoints, np.degrees(plan.psi), plan.branch, m]
    )
    head = (
        "i,t_s," + ",".join(f"q{j}_rad" for j in range(1, 7)) + ",psi_deg,branch,"
        "wrist_margin,elbow_margin,shoulder_margin"
    )
    return _csv(cols, head, ["%d", "%.6f"] + ["%.8f"] * 6 + ["%.4f", "%d", "%.5f", "%.5f", "%.5f"])


@contextlib.contextmanager
def plan_dir(out, *, inputs=(), overwrite: bool = False) -> Iterator[Path]:
    """The temporary folder of a new plan folder ``out`` (see :func:`curvelab.outputs.atomic_dir`):
    the name is checked before any work; the folder appears only when the block succeeds."""
    with atomic_dir(out, kind=KIND, inputs=inputs, overwrite=overwrite) as tmp:
        yield tmp


def write_plan_files(
    folder,
    plan: Plan,
    *,
    script_mode="servoj",
    script_sampling="adaptive",
    script_limit_bytes=URSCRIPT_LIMIT_BYTES,
    png=False,
) -> dict:
    """Write every file of a plan folder into ``folder`` (an existing, empty folder: the one
    :func:`plan_dir` yields). Returns the report as written to ``report.json`` (the plan's
    report with ``kind``, ``format`` and the URScript ``program`` size).

    A program over ``script_limit_bytes`` is written as the parts ``program_001.script``, ...
    (:func:`~curvelab.machine.urscript.urscript_parts`, each within the limit, run in order)
    instead of ``program.script``."""
    folder = Path(folder)
    arrays = plan_to_arrays(plan)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write(folder / "plan.npz", buf.getvalue())
    parts = None
    if plan.valid:
        parts = urscript_parts(
            plan, limit_bytes=script_limit_bytes, mode=script_mode, sampling=script_sampling
        )
    program = program_info(
        parts, mode=script_mode, sampling=script_sampling, limit_bytes=script_limit_bytes
    )
    for text, f in zip(parts or [], program.get("files", []), strict=True):
        atomic_write(folder / f["file"], text)
    report = {"kind": KIND, "format": FORMAT, **plan.report, "program": program}
    summary = {
        "kind": KIND,
        "format": FORMAT,
        "checksum": {"sha256": plan_checksum(arrays), "of": "plan.npz arrays"},
        "valid": bool(plan.valid),
        "problems": len(plan.problems),
        "robot": plan.cell.robot,
        "waypoints": len(plan.points),
        "servo_samples": len(plan.q),
        "duration_s": plan.duration,
        "program": program,
    }
    atomic_write(folder / "trajectory.csv", trajectory_csv(plan))
    atomic_write(folder / "waypoints.csv", waypoints_csv(plan))
    atomic_write(folder / "report.json", json.dumps(report, indent=2) + "\n")
    atomic_write(folder / "report.txt", format_report(report) + "\n")
    atomic_write(folder / "cell.toml", cell_to_toml(plan.cell))
    atomic_write(folder / "summary.json", json.dumps(summary, indent=2) + "\n")
    if png:
        from curvelab.viz import plot_robot_plan  # matplotlib, only when asked

        plot_robot_plan(plan, folder / "joints.png")
    return report


def write_plan(
    plan: Plan,
    out,
    *,
    inputs=(),
    overwrite: bool = False,
    script_mode: str = "servoj",
    script_sampling: str = "adaptive",
    script_limit_bytes: int = URSCRIPT_LIMIT_BYTES,
    png: bool = False,
) -> dict:
    """Write the plan folder ``out`` atomically (see the module docstring); returns the report
    as written (see :func:`write_plan_files`). ``inputs`` and ``overwrite`` as in
    :func:`curvelab.outputs.atomic_dir`."""
    with plan_dir(out, inputs=inputs, overwrite=overwrite) as tmp:
        return write_plan_files(
            tmp,
            plan,
            script_mode=script_mode,
            script_sampling=script_sampling,
            script_limit_bytes=script_limit_bytes,
            png=png,
        )


# --------------------------------------------------------------------------- reading


def _locate(path) -> tuple[Path, Path]:
    """(folder, plan.npz) for a plan folder or a ``plan.npz`` inside one."""
    path = Path(path)
    folder, npz = (path, path / "plan.npz") if path.is_dir() else (path.parent, path)
    if not npz.is_file():
        raise InputError("plan not found (expected a plan folder or plan.npz)", str(path))
    return folder, npz


def read_plan_summary(folder) -> dict:
    """The checked ``summary.json`` of a plan folder (kind "plan", format 1)."""
    f = Path(folder) / "summary.json"
    if not f.is_file():
        raise InputError("no summary.json: not a curvelab plan folder (re-plan it)", str(f.parent))
    try:
        summary = json.loads(f.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise InputError("not a JSON file", str(f)) from None
    kind = summary.get("kind") if isinstance(summary, dict) else None
    if kind != KIND:
        raise InputError(f"kind {kind!r}: not a plan folder", str(f))
    fmt = summary.get("format")
    if fmt != FORMAT or isinstance(fmt, bool):
        raise InputError(f"plan folder format {fmt!r}: this curvelab reads format {FORMAT}", str(f))
    digest = summary.get("checksum", {})
    if not isinstance(digest, dict) or not isinstance(digest.get("sha256"), str):
        raise InputError("no checksum.sha256", str(f))
    return summary


def _load_npz(npz: Path) -> dict:
    errors = (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)
    try:
        d = np.load(npz, allow_pickle=False)
    except errors as exc:
        why = " ".join(str(exc).split())[:80]
        raise InputError(f"not a numpy .npz plan archive ({why})", str(npz)) from None
    if not isinstance(d, np.lib.npyio.NpzFile):
        raise InputError("not a numpy .npz plan archive (a single array)", str(npz))
    try:
        with d:
            return {k: d[k] for k in d.files}
    except errors as exc:
        why = " ".join(str(exc).split())[:80]
        raise InputError(f"damaged .npz plan archive ({why})", str(npz)) from None


def read_plan(path) -> Plan:
    """Read a plan folder (or the ``plan.npz`` inside one) back as a
    :class:`~curvelab.machine.planning.Plan`, after checking the summary's kind and format
    and the arrays' checksum.

    Raises
    ------
    InputError
        One line naming the file: not found, not a plan folder, another format, not an npz
        archive, arrays missing or malformed, or changed after planning (checksum).
    """
    folder, npz = _locate(path)
    summary = read_plan_summary(folder)
    arrays = _load_npz(npz)
    if plan_checksum(arrays) != summary["checksum"]["sha256"]:
        raise InputError(
            "arrays do not match the checksum in summary.json (changed after planning); re-plan it",
            str(npz),
        )
    return plan_from_arrays(arrays, str(npz))


def write_run_log(log, plan_path, out=None) -> Path:
    """Write a robot run's log (:class:`~curvelab.machine.rtde.RunLog`) as ``.npz``: to ``out``,
    or ``run_log.npz`` in the plan folder of ``plan_path``. Returns the path written."""
    plan_path = Path(plan_path)
    if out is None:
        out = (plan_path if plan_path.is_dir() else plan_path.parent) / "run_log.npz"
    buf = io.BytesIO()
    np.savez_compressed(buf, **log.arrays(), summary=np.array(json.dumps(log.summary())))
    return atomic_write(out, buf.getvalue())
