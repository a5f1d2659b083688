"""The dry-run report of a robot plan: a strict-JSON dict and its printable text.

Contract: :func:`build_report` turns the plan's arrays and the planner's measurements into one
JSON-ready dict (NaN/inf as ``None``, numpy scalars as Python numbers; angles in degrees,
lengths mm, times s); :func:`format_report` prints it. :func:`program_info` states the size of
a URScript program against :data:`URSCRIPT_LIMIT_BYTES`. Nothing here plans or writes files.
"""

from __future__ import annotations

import numpy as np

from curvelab.machine.kinematics import BRANCH_NAMES

__all__ = [
    "URSCRIPT_LIMIT_BYTES",
    "build_report",
    "plan_report",
    "program_info",
    "format_report",
]

# A working limit, not a published one: Universal Robots documents no maximum URScript program
# size, but a program is sent whole over the secondary interface and parsed before it runs, and
# multi-megabyte programs load slowly or not at all on CB3 controllers. Above this size the
# report tells the user to stream the plan with ``curvelab robot run`` instead.
URSCRIPT_LIMIT_BYTES = 1_000_000


def _json_safe(x):
    """NaN and infinities as None, numpy scalars as Python numbers (strict JSON)."""
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def _raw_accel(q, times):
    """Largest per-step joint acceleration (6,), rad/s^2, without lookahead smoothing."""
    if len(q) < 3:
        return np.zeros(6)
    dt = np.diff(times)
    dt = np.where(dt > 0, dt, np.inf)
    qd = np.diff(q, axis=0) / dt[:, None]
    return np.fmax.reduce(np.abs(np.diff(qd, axis=0) / dt[1:, None]), axis=0)


def _margin_report(kw, cell) -> dict:
    o = cell.planning
    hard = (o.wrist_min, o.elbow_min, o.shoulder_min)
    out = {}
    for j, name in enumerate(("wrist", "elbow", "shoulder")):
        col = kw["margins"][:, j]
        if np.isfinite(col).any():
            i = int(np.nanargmin(col))
            out[name] = {
                "min": float(col[i]),
                "time_s": float(kw["times"][i]),
                "waypoint": int(kw["segment"][i]),
                "hard_min": hard[j],
            }
    return out


def _joint_report(kw, measured, cell) -> dict:
    q_t, qd, qdd = kw["q"], measured["qd"], measured["qdd"]
    mqd = np.fmax.reduce(np.abs(qd), axis=0) if len(qd) else np.zeros(6)
    mqdd = np.fmax.reduce(np.abs(qdd), axis=0) if len(qdd) else np.zeros(6)
    step = np.fmax.reduce(np.abs(np.diff(q_t, axis=0)), axis=0) if len(q_t) > 1 else np.zeros(6)
    deg = np.degrees
    return {
        "max_joint_speed_deg_s": np.round(deg(mqd), 3).tolist(),
        "joint_speed_limit_deg_s": np.round(deg(cell.qd_max), 3).tolist(),
        "max_joint_speed_ratio": float(np.max(mqd / cell.qd_max)),
        "max_joint_accel_deg_s2": np.round(deg(mqdd), 3).tolist(),
        "accel_window_steps": measured["accel_window"],
        "max_step_accel_deg_s2": np.round(deg(_raw_accel(q_t, kw["times"])), 3).tolist(),
        "joint_accel_limit_deg_s2": np.round(deg(cell.qdd_max), 3).tolist(),
        "max_joint_accel_ratio": float(np.max(mqdd / cell.qdd_max)),
        "max_joint_step_deg": np.round(deg(step), 5).tolist(),
        "joint_range_deg": [
            [float(deg(np.fmin.reduce(q_t[:, j]))), float(deg(np.fmax.reduce(q_t[:, j])))]
            for j in range(6)
        ],
    }


def _extruder_report(kw, cell) -> dict:
    on = kw["event_on"]
    return {
        "events": len(kw["event_index"]),
        "switch_on": int(np.sum(on & ~np.concatenate([[False], on[:-1]]))),
        "total_filament_mm": float(kw["extrusion"][-1] - kw["extrusion"][0]),
        "max_rate_mm_s": float(kw["extruder_rate"].max(initial=0)),
        "digital_out": cell.extruder_digital_out,
        "analog_out": cell.extruder_analog_out,
        "full_scale_mm_s": cell.extruder_full_scale,
    }


def build_report(kw: dict, measured: dict, problems: list, planning_time_s: float) -> dict:
    """The dry-run report of a plan as a strict-JSON dict.

    Parameters
    ----------
    kw : dict
        The plan's arrays by :class:`~curvelab.machine.planning.Plan` field name, and ``cell``.
    measured : dict
        The planner's numbers: ``qd (k-1,6)`` rad/s, ``qdd (k-2,6)`` rad/s^2 (lookahead
        smoothed), ``accel_window``, ``keyframes``, ``slowdown_passes``, ``segments_slowed``,
        ``max_tip_error_mm``, ``max_axis_error``, the three ``max_deviation_*_mm``, and the
        print-time model of ``curvelab.machine.timing._time_breakdown``
        (``feed_time_s``, ``feed_rates_mm_s``, ``time_added_s``).
    problems : list of str
        Why the plan is invalid (empty: valid).
    planning_time_s : float
        Wall time of the planning, s.
    """
    cell, pts, times = kw["cell"], kw["points"], kw["times"]
    report = {
        "robot": cell.robot,
        "servo_rate_hz": cell.servo_rate,
        "waypoints": len(pts),
        "reachable_waypoints": int(kw["reachable"].sum()),
        "servo_samples": len(times),
        "duration_s": float(times[-1]),
        "feed_time_s": measured["feed_time_s"],
        "feed_rates_mm_s": measured["feed_rates_mm_s"],
        "time_added_s": measured["time_added_s"],
        "path_length_mm": float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))),
        "keyframes": measured["keyframes"],
        "psi_range_deg": [float(np.degrees(kw["psi"].min())), float(np.degrees(kw["psi"].max()))],
        "branches_used": sorted({BRANCH_NAMES[int(b)] for b in np.unique(kw["branch"])}),
        "branch_changes": int(np.sum(np.diff(kw["branch"]) != 0)),
        "min_margin": _margin_report(kw, cell),
        **_joint_report(kw, measured, cell),
        "slowdown_passes": measured["slowdown_passes"],
        "segments_slowed": measured["segments_slowed"],
        "retimed": dict(measured.get("retimed") or {"stretches": 0, "passes": 0, "added_s": 0.0}),
    }
    for key in (
        "max_tip_error_mm",
        "max_axis_error",
        "max_deviation_between_samples_mm",
        "max_deviation_between_waypoints_mm",
        "max_deviation_between_waypoints_travel_mm",
    ):
        report[key] = measured[key]
    if "clearance" in measured:
        report["clearance"] = measured["clearance"]
    report["extruder"] = _extruder_report(kw, cell)
    report["valid"] = not problems
    report["problems"] = list(problems)
    report["planning_time_s"] = round(planning_time_s, 3)
    return _json_safe(report)


def plan_report(plan) -> dict:
    """The dry-run report of a plan (a JSON-ready dict; a copy of ``plan.report``)."""
    return dict(plan.report)


def program_info(
    text: str | list[str] | None,
    *,
    mode: str,
    sampling: str,
    limit_bytes: int = URSCRIPT_LIMIT_BYTES,
) -> dict:
    """Size of a URScript program against a controller limit (default
    :data:`URSCRIPT_LIMIT_BYTES`).

    ``text`` is the program, or the list of its parts from
    :func:`~curvelab.machine.urscript.urscript_parts` (one part: ``program.script``; more:
    ``program_001.script``, ... each listed with its size), or None: none written (the plan is
    invalid). ``over_limit`` is True when the program, or any part, is over ``limit_bytes``.
    """
    if text is None:
        return {"written": False, "mode": mode, "sampling": sampling}
    texts = [text] if isinstance(text, str) else list(text)
    names = (
        ["program.script"]
        if len(texts) == 1
        else [f"program_{k:03d}.script" for k in range(1, len(texts) + 1)]
    )
    sizes = [len(t.encode("utf-8")) for t in texts]
    lines = [t.count("\n") for t in texts]
    out = {
        "written": True,
        "mode": mode,
        "sampling": sampling,
        "bytes": sum(sizes),
        "lines": sum(lines),
        "limit_bytes": limit_bytes,
        "over_limit": max(sizes) > limit_bytes,
        "files": [
            {"file": f, "bytes": b, "lines": n} for f, b, n in zip(names, sizes, lines, strict=True)
        ],
    }
    return out


class _Num:
    """Formats like a number, prints "n/a" for None (a NaN in the strict-JSON report)."""

    def __init__(self, v):
        self.v = v

    def __format__(self, spec):
        return "n/a" if self.v is None else format(self.v, spec)


def _nums(d):
    if isinstance(d, dict):
        return {k: _nums(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_nums(v) for v in d]
    return _Num(d) if d is None or isinstance(d, int | float) and not isinstance(d, bool) else d


def _percent(x):
    return _Num(None if x is None else 100 * x)


def _program_lines(p: dict) -> list[str]:
    if not p.get("written"):
        return ["  program          none written (the plan is invalid)"]
    files = p.get("files") or [{"file": "program.script", "bytes": p["bytes"]}]
    how = f"({p['mode']}, {p['sampling']}); controller limit {p['limit_bytes'] / 1e6:.2f} MB"
    if len(files) == 1:
        line = (
            f"  program          {files[0]['file']} {p['bytes'] / 1e6:.2f} MB, {p['lines']} lines "
        )
    else:
        largest = max(f["bytes"] for f in files)
        line = (
            f"  program          {len(files)} parts {files[0]['file']} .. {files[-1]['file']}, "
            f"{p['bytes'] / 1e6:.2f} MB in all (largest {largest / 1e6:.2f} MB), run in order "
        )
    line += how
    if not p["over_limit"]:
        return [line]
    return [
        line,
        "  warning: the program is over the controller limit; stream the plan with "
        "`curvelab robot run PLAN --host IP --live` instead of loading the program",
    ]


def _print_time_line(r) -> str:
    """``print time: toolpath model X h (feed rates), robot plan Y h: +a h ...`` (seconds for
    a plan under 0.1 h)."""
    f, a = r["feed_rates_mm_s"], r["time_added_s"]
    scale, unit = (3600.0, "h") if r["duration_s"].v >= 360 else (1.0, "s")
    fmt = ".2f" if unit == "h" else ".1f"

    def t(x, sign=""):
        return f"{x.v / scale:{sign}{fmt}} {unit}"

    return (
        f"  print time       toolpath model {t(r['feed_time_s'])} (feed rates "
        f"{f['print']:g}/{f['travel']:g} mm/s, the {f['from']}'s), robot plan "
        f"{t(r['duration_s'])}: {t(a['accelerations'], '+')} accelerations, "
        f"{t(a['nozzle_turns'], '+')} nozzle turns, {t(a['joint_limits'], '+')} joint limits, "
        f"{t(a['extruder'], '+')} extruder"
    )


def _clearance_line(c: dict) -> str:
    """``collisions  none (... checked samples ...)`` or the hits per moving body."""
    hits = {k: v for k, v in c["hits"].items() if v}
    mins = {k: v for k, v in c["min_clearance_mm"].items() if v is not None}
    tight = min(mins, key=mins.get) if mins else None
    what = (
        "none"
        if not hits
        else ", ".join(f"{k} {v} ({c['first_hit'][k]['obstacle']})" for k, v in hits.items())
    )
    line = (
        f"  collisions       {what}: links, plate and part against hot end, extruder body and "
        f"table at {c['checked_samples']['arm']} (arm) / {c['checked_samples']['tool']} (tool) "
        f"of {c['samples']} samples (sweep <= "
        f"{_Num(c['largest_sweep_mm']):.2f} mm, clearance {c['clearance_mm']:g} mm)"
    )
    if tight is not None:
        line += f"; tightest {tight} {mins[tight]:.1f} mm"
    plat = c.get("platform") or {}
    if plat.get("samples"):
        line += (
            f"; hot end under the plate's top at {plat['samples']} samples (up to "
            f"{_Num(plat['deepest_mm']):.2f} mm: the toolpath's platform collisions)"
        )
    return line


def _retimed_text(ret) -> str:
    """``", 3 stretches retimed (+1.20 s)"`` when the stretch retiming slowed any (else "")."""
    if not isinstance(ret, dict) or not ret.get("stretches"):
        return ""
    return f", {ret['stretches']} stretches retimed (+{float(ret.get('added_s', 0.0)):.2f} s)"


def format_report(report: dict) -> str:
    """A printable dry-run report (the dict from :func:`build_report`, optionally with a
    ``"program"`` entry from :func:`program_info`)."""
    r = _nums(report)
    valid = "VALID" if report["valid"] else "INVALID"
    lines = [
        f"robot plan ({r['robot']}, {r['servo_rate_hz']:g} Hz): {valid}",
        f"  waypoints        {r['reachable_waypoints']} of {r['waypoints']} reachable, "
        f"{r['path_length_mm']:.1f} mm of path, {r['keyframes']} DP keyframes",
        f"  duration         {r['duration_s']:.2f} s, {r['servo_samples']} servo samples, "
        f"{r['slowdown_passes']} slow-down passes ({r['segments_slowed']} segments slowed)"
        + _retimed_text(report.get("retimed")),
        f"  psi              {r['psi_range_deg'][0]:.1f} .. {r['psi_range_deg'][1]:.1f} deg; "
        f"branches {', '.join(report['branches_used'])} ({r['branch_changes']} changes)",
    ]
    if "feed_time_s" in report:
        lines.append(_print_time_line(r))
    for name, m in r["min_margin"].items():
        lines.append(
            f"  {name:<9} margin {m['min']:.4f} (hard minimum {m['hard_min']}) "
            f"at t = {m['time_s']:.2f} s, waypoint {m['waypoint']}"
        )
    sp = ", ".join(f"{v:.1f}" for v in r["max_joint_speed_deg_s"])
    ac = ", ".join(f"{v:.1f}" for v in r["max_joint_accel_deg_s2"])
    vr, ar = _percent(report["max_joint_speed_ratio"]), _percent(report["max_joint_accel_ratio"])
    lines += [
        f"  max joint speed  [{sp}] deg/s ({vr:.0f}% of limit)",
        f"  max joint accel  [{ac}] deg/s^2 ({ar:.0f}% of limit; velocities averaged over "
        f"{r['accel_window_steps']} servo steps = the servoJ lookahead)",
        f"  constraints      tip {r['max_tip_error_mm']:.2e} mm, axis {r['max_axis_error']:.2e}; "
        f"between samples {r['max_deviation_between_samples_mm']:.2e} mm, "
        f"between waypoints (joint-linear) {r['max_deviation_between_waypoints_mm']:.2e} mm "
        f"printing, {r['max_deviation_between_waypoints_travel_mm']:.2e} mm travelling",
    ]
    if "clearance" in report:
        lines.append(_clearance_line(report["clearance"]))
    e = r["extruder"]
    lines.append(
        f"  extruder         {e['events']} events ({e['switch_on']} switch-on), "
        f"{e['total_filament_mm']:.1f} mm filament, max {e['max_rate_mm_s']:.3f} mm/s "
        f"(DO{e['digital_out']}, AO{e['analog_out']}, full scale {e['full_scale_mm_s']} mm/s)"
    )
    if "program" in report:
        lines += _program_lines(report["program"])
    for p in report["problems"]:
        lines.append(f"  problem: {p}")
    return "\n".join(lines)
