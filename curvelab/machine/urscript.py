"""URScript programs that run a robot plan on the controller (instead of streaming it).

Contract: :func:`urscript` turns a valid :class:`~curvelab.machine.planning.Plan` into the text
of one URScript program (``servoj`` or ``movej`` steps, the extruder on the standard digital and
analog outputs); :func:`adaptive_samples` picks the fewest servo samples that keep the nozzle
within a tolerance (mm) of the path under joint-linear motion. Joints rad, times s, lengths mm.
Long prints make long programs (see :func:`curvelab.machine.report.program_info` for the size
against the controller limit): :func:`urscript_parts` cuts one into complete programs, each
within a byte limit, that run one after the other; streaming
(:class:`~curvelab.machine.rtde.RobotSession`) has no such limit.
"""

from __future__ import annotations

import numpy as np

from curvelab.errors import InputError
from curvelab.machine.kinematics import point_under_nozzle
from curvelab.machine.planning import Plan, extruder_levels
from curvelab.machine.report import URSCRIPT_LIMIT_BYTES

__all__ = ["adaptive_samples", "urscript", "urscript_parts"]


def _ur_list(q):
    return "[" + ", ".join(f"{float(x):.7f}" for x in q) + "]"


def adaptive_samples(plan: Plan, tol: float = 0.05) -> np.ndarray:
    """Servo-sample indices such that moving linearly in joint space from one to the next keeps
    the nozzle within ``tol`` mm of the path (checked at every servo sample in between).

    Always includes the first and last samples and every extruder event, so the extruder
    switches exactly where planned. Greedy: from each kept sample, the farthest next one that
    still meets ``tol`` (exponential then binary search).
    """
    if not tol > 0:
        raise InputError(f"tol: must be > 0 mm, got {tol!r}")
    q = plan.q
    p_task, _ = plan.task_samples()
    K = len(q) - 1
    must = np.unique(np.concatenate([[0, K], plan.event_index[plan.event_index <= K]]))

    def ok(i, j):
        if j <= i + 1:
            return True
        k = np.arange(i + 1, j)
        f = ((k - i) / (j - i))[:, None]
        under = point_under_nozzle(q[i] + f * (q[j] - q[i]), plan.cell)
        return bool(np.max(np.linalg.norm(under - p_task[k], axis=1)) <= tol)

    out = [0]
    i = 0
    while i < K:
        limit = int(must[np.searchsorted(must, i, side="right")])
        good, step = i + 1, 1
        while good < limit:
            j = min(i + 2 * step, limit)
            if not ok(i, j):
                lo, hi = good, j  # ok(lo), not ok(hi)
                while hi - lo > 1:
                    mid = (lo + hi) // 2
                    lo, hi = (mid, hi) if ok(i, mid) else (lo, mid)
                good = lo
                break
            good, step = j, step * 2
        out.append(good)
        i = good
    return np.asarray(out, dtype=np.int64)


def urscript(
    plan: Plan,
    *,
    mode: str = "servoj",
    sampling: str = "adaptive",
    tol: float = 0.05,
    name: str = "curvelab_print",
) -> str:
    """A URScript program that runs the plan on the controller (instead of streaming it).

    Parameters
    ----------
    mode : "servoj" (``servoj(q, 0, 0, t, lookahead, gain)`` per step, blocking for t) or
        "movej" (``movej(q, t=t)`` per step, the fallback for controllers without servoj tuning).
    sampling : "adaptive" (the fewest servo samples that keep the nozzle within ``tol`` mm of
        the path under joint-linear motion, see :func:`adaptive_samples`), "waypoints" (one step
        per toolpath segment: joint-linear between waypoints deviates from the path, see the
        report's ``max_deviation_between_waypoints_mm``) or "dense" (every servo sample).
    tol : float, mm — for "adaptive".

    The extruder is driven by ``set_standard_digital_out`` (on/off) and
    ``set_standard_analog_out`` (rate as a fraction of full scale) before the step it applies to.
    Long prints make long programs; streaming (:class:`~curvelab.machine.rtde.RobotSession`)
    has no such limit.
    """
    _check_args(plan, mode, sampling)
    qs, durs, on, lvl = _program_steps(plan, sampling, tol)
    c = plan.cell
    blocks = _motion_blocks(qs, durs, on, lvl, mode, c, (False, 0.0))
    return _program(name, _comment(plan), qs[0], (False, 0.0), blocks, mode, c)


def urscript_parts(
    plan: Plan,
    *,
    limit_bytes: int = URSCRIPT_LIMIT_BYTES,
    mode: str = "servoj",
    sampling: str = "adaptive",
    tol: float = 0.05,
    name: str = "curvelab_print",
) -> list[str]:
    """The program of :func:`urscript` cut into parts of at most ``limit_bytes`` bytes each.

    One part (the text of :func:`urscript`) when the whole program fits. Otherwise each part is
    a complete program ``{name}_001``, ``{name}_002``, ...: it moves (``movej`` at the cell's
    ``move_speed`` / ``move_accel``) to the joint position where the previous part ended,
    restores the extruder outputs that were set there, runs its share of the steps, stops and
    switches the extruder off. Parts are cut between motion steps (where the extruder state is
    the one set before the next step), preferring a step boundary where the extruder is off
    when one lies in the second half of the part.

    Returns
    -------
    list of str
        The program texts, in running order; concatenating their motion steps (without each
        later part's first ``movej``, which goes where the robot already is) gives the motion
        and extruder state sequence of :func:`urscript`.

    Raises
    ------
    InputError
        For the arguments of :func:`urscript`, a ``limit_bytes`` < 1, or a limit too small for
        a part with one step.
    """
    if not limit_bytes >= 1:
        raise InputError(f"limit_bytes: must be >= 1, got {limit_bytes!r}")
    _check_args(plan, mode, sampling)
    qs, durs, on, lvl = _program_steps(plan, sampling, tol)
    c = plan.cell
    m = len(durs)
    # each step's text depends only on the state before it, so one pass serves every part
    blocks = _motion_blocks(qs, durs, on, lvl, mode, c, (False, 0.0))
    whole = _program(name, _comment(plan), qs[0], (False, 0.0), blocks, mode, c)
    if len(whole.encode("utf-8")) <= limit_bytes:
        return [whole]
    del whole
    # the extruder state in force before step i (after the lines of step i - 1)
    before = [(False, 0.0)] + [(bool(o), float(v)) for o, v in zip(on, lvl, strict=True)]
    end = np.concatenate([[0], np.cumsum([len(b.encode("utf-8")) + 1 for b in blocks])])
    parts, i = [], 0
    while i < m:
        k = len(parts) + 1
        comment = f"part {k:03d}, steps {i}.., {c.robot}"
        fixed = _program(f"{name}_{k:03d}", comment, qs[i], before[i], [], mode, c)
        budget = limit_bytes - len(fixed.encode("utf-8"))
        n_fit = int(np.searchsorted(end, end[i] + budget, side="right")) - 1 - i
        if n_fit <= 0:
            raise InputError(
                f"limit_bytes: {limit_bytes} is too small for a URScript part with one step "
                f"(needs {len(fixed.encode('utf-8')) + int(end[i + 1] - end[i])} bytes)"
            )
        n_fit = min(n_fit, m - i)
        if i + n_fit < m:
            off = [j for j in range(max(1, n_fit // 2), n_fit + 1) if not before[i + j][0]]
            n_fit = off[-1] if off else n_fit
        parts.append(
            _program(f"{name}_{k:03d}", comment, qs[i], before[i], blocks[i : i + n_fit], mode, c)
        )
        i += n_fit
    return parts


def _comment(plan: Plan) -> str:
    return f"{plan.report['waypoints']} waypoints, {plan.duration:.2f} s planned, {plan.cell.robot}"


def _check_args(plan: Plan, mode: str, sampling: str) -> None:
    if mode not in ("servoj", "movej"):
        raise InputError(f"mode: expected 'servoj' or 'movej', got {mode!r}")
    if sampling not in ("adaptive", "waypoints", "dense"):
        raise InputError(f"sampling: expected 'adaptive', 'waypoints' or 'dense', got {sampling!r}")
    if not plan.valid:
        raise InputError(f"plan is invalid ({len(plan.problems)} problems: {plan.problems[0]})")


def _program(name, comment, q0, state, blocks, mode, c) -> str:
    """A complete program: extruder off, ``movej`` to ``q0``, the extruder ``state`` (on,
    level) restored, the motion ``blocks``, stop, extruder off."""
    do, ao = c.extruder_digital_out, c.extruder_analog_out
    lines = [
        f"def {name}():",
        f"  # generated by curvelab: {comment}",
        f"  set_standard_digital_out({do}, False)",
        f"  set_standard_analog_out({ao}, 0.0)",
        f"  movej({_ur_list(q0)}, a={c.move_accel:.4f}, v={c.move_speed:.4f})",
    ]
    if state[1] != 0.0:
        lines.append(f"  set_standard_analog_out({ao}, {state[1]:.4f})")
    if state[0]:
        lines.append(f"  set_standard_digital_out({do}, True)")
    lines += blocks
    if mode == "servoj":
        lines.append("  stopj(2.0)")
    lines += [
        f"  set_standard_digital_out({do}, False)",
        f"  set_standard_analog_out({ao}, 0.0)",
        "end",
        f"{name}()",
        "",
    ]
    return "\n".join(lines)


def _program_steps(plan: Plan, sampling: str, tol: float):
    """Joint targets ``qs (m+1, 6)``, step durations ``(m,)`` s and the extruder state (on,
    level) during each step."""
    c = plan.cell
    if sampling in ("dense", "adaptive"):
        idx = np.arange(len(plan.q)) if sampling == "dense" else adaptive_samples(plan, tol)
        # extruder state at each sample: the latest event at or before it
        ev = np.searchsorted(plan.event_index, idx[:-1], side="right") - 1
        on = np.where(ev >= 0, plan.event_on[np.maximum(ev, 0)], False)
        lvl = np.where(ev >= 0, plan.event_level[np.maximum(ev, 0)], 0.0)
        return plan.q[idx], np.diff(plan.times[idx]), on, lvl
    durs = np.diff(plan.waypoint_times)
    dE = np.diff(plan.extrusion)
    on = ~plan.travel[1:] & (dE > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(durs > 0, dE / durs, 0.0)
    lvl = np.where(on, extruder_levels(r, c), 0.0)
    return plan.q_waypoints, durs, on, lvl


def _motion_blocks(qs, durs, on, lvl, mode, c, state) -> list[str]:
    """The text of each step (its extruder output lines, then one motion line; joined by
    newlines), starting from the extruder ``state`` (on, level)."""
    do, ao = c.extruder_digital_out, c.extruder_analog_out
    min_t = 1.0 / c.servo_rate
    blocks = []
    for i in range(len(durs)):
        lines = []
        s = (bool(on[i]), float(lvl[i]))
        if s != state:
            if s[1] != state[1]:
                lines.append(f"  set_standard_analog_out({ao}, {s[1]:.4f})")
            if s[0] != state[0]:
                lines.append(f"  set_standard_digital_out({do}, {'True' if s[0] else 'False'})")
            state = s
        t = max(float(durs[i]), min_t)
        if mode == "servoj":
            lines.append(
                f"  servoj({_ur_list(qs[i + 1])}, 0, 0, {t:.5f}, "
                f"{c.lookahead_time:.3f}, {c.gain:.0f})"
            )
        else:
            lines.append(f"  movej({_ur_list(qs[i + 1])}, t={t:.5f})")
        blocks.append("\n".join(lines))
    return blocks
