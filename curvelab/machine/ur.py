"""UR5 / UR5e kinematics and workpiece-held motion planning (paper §4.1).

Contract: the robot holds the build plate; the nozzle is fixed. For a toolpath point ``p`` with
nozzle direction ``n`` (part/plate frame W, mm) and a free angle ``psi`` about the nozzle axis,
the plate pose in the robot base frame B is::

    R_BW = Rot(u_N, psi) @ Align(n -> u_N),   t_BW = p_N - R_BW @ p,   T_BF = T_BW @ inv(T_FW)

so that the point sits on the nozzle tip ``p_N`` and its direction lies on the nozzle axis
``u_N`` (both in B). :func:`plan_robot`

1. takes the toolpath into the plate frame (build direction ``up`` -> +z, platform at z = 0);
2. chooses psi and the inverse-kinematics branch by dynamic programming over psi samples x 8
   branches on keyframe waypoints (joint motion + singularity penalties; infeasible states and
   branch changes, which are jumps of the arm, cost 1e6), psi interpolated in between;
3. times the path: per-segment trapezoidal speed profiles (feed rate for deposition, travel rate
   for travels, path acceleration, grbl-style junction speeds, stops where the extruder
   switches) in "generalised mm" ``max(length, rotation_radius * turn)``;
4. samples the servo trajectory at the servo rate with exact IK at every sample (so the tip and
   axis constraints hold at every sample to round-off), checks joint speeds per step and joint
   accelerations with velocities averaged over the servoJ lookahead window (the controller's own
   smoothing; the raw per-step value is reported too), and the extruder's analog full scale, and
   time-scales the offending segments until they pass (or reports them);
5. builds the extruder timeline (filament pushed per servo step -> on/off and a quantised rate).

Lengths are mm, angles rad, times s. Kinematics use the standard DH convention
``T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` with the published UR tables.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter1d

from curvelab.errors import InputError
from curvelab.machine.cell import Cell, cell_to_toml
from curvelab.toolpath import Toolpath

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
    "plan_report",
    "format_report",
    "urscript",
    "adaptive_samples",
    "BRANCH_NAMES",
]

log = logging.getLogger(__name__)

# Published UR DH parameters (m in the UR tables; here mm). alpha = [pi/2, 0, 0, pi/2, -pi/2, 0].
DH = {
    "UR5": {
        "d": (89.159, 0.0, 0.0, 109.15, 94.65, 82.3),
        "a": (0.0, -425.0, -392.25, 0.0, 0.0, 0.0),
    },
    "UR5e": {
        "d": (162.5, 0.0, 0.0, 133.3, 99.7, 99.6),
        "a": (0.0, -425.0, -392.2, 0.0, 0.0, 0.0),
    },
}
ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)

# Branch index b = 4*shoulder + 2*wrist + elbow; bit set = the "minus" root.
BRANCH_NAMES = tuple(
    f"shoulder{'-+'[1 - s]} wrist{'-+'[1 - w]} elbow{'-+'[1 - e]}"
    for s in (0, 1)
    for w in (0, 1)
    for e in (0, 1)
)


def dh_table(robot: str = "UR5"):
    """``(d (6,), a (6,), alpha (6,))`` for ``robot`` ("UR5" or "UR5e"), mm and rad."""
    if robot not in DH:
        raise InputError(f"robot: expected one of {tuple(DH)}, got {robot!r}")
    return np.array(DH[robot]["d"]), np.array(DH[robot]["a"]), np.array(ALPHA)


def _dh_matrices(q, robot):
    d, a, alpha = dh_table(robot)
    q = np.asarray(q, dtype=float)
    ct, st = np.cos(q), np.sin(q)
    ca, sa = np.cos(alpha), np.sin(alpha)
    T = np.zeros(q.shape + (4, 4))
    T[..., 0, 0] = ct
    T[..., 0, 1] = -st * ca
    T[..., 0, 2] = st * sa
    T[..., 0, 3] = a * ct
    T[..., 1, 0] = st
    T[..., 1, 1] = ct * ca
    T[..., 1, 2] = -ct * sa
    T[..., 1, 3] = a * st
    T[..., 2, 1] = sa
    T[..., 2, 2] = ca
    T[..., 2, 3] = d
    T[..., 3, 3] = 1.0
    return T


def fk_frames(q, robot: str = "UR5") -> np.ndarray:
    """Base-frame poses of DH frames 1..6.

    Parameters
    ----------
    q : (..., 6) joint angles, rad

    Returns
    -------
    (..., 6, 4, 4) homogeneous transforms, mm; index 5 is the flange.
    """
    A = _dh_matrices(q, robot)
    out = np.empty_like(A)
    T = A[..., 0, :, :]
    out[..., 0, :, :] = T
    for i in range(1, 6):
        T = T @ A[..., i, :, :]
        out[..., i, :, :] = T
    return out


def fk(q, robot: str = "UR5") -> np.ndarray:
    """Flange pose ``T_BF`` (..., 4, 4), mm, for joint angles ``q`` (..., 6), rad.

    >>> np.round(fk(np.zeros(6))[:3, 3], 2).tolist()
    [-817.25, -191.45, -5.49]
    """
    A = _dh_matrices(q, robot)
    T = A[..., 0, :, :]
    for i in range(1, 6):
        T = T @ A[..., i, :, :]
    return T


def jacobian(q, robot: str = "UR5") -> np.ndarray:
    """Geometric Jacobian (..., 6, 6) of the flange: rows (v mm/rad, omega), base frame."""
    F = fk_frames(q, robot)
    z = np.concatenate(
        [np.broadcast_to([0.0, 0.0, 1.0], F.shape[:-3] + (1, 3)), F[..., :5, :3, 2]], -2
    )
    o = np.concatenate([np.zeros(F.shape[:-3] + (1, 3)), F[..., :5, :3, 3]], -2)
    pe = F[..., 5, :3, 3][..., None, :]
    J = np.empty(F.shape[:-3] + (6, 6))
    J[..., :3, :] = np.swapaxes(np.cross(z, pe - o), -1, -2)
    J[..., 3:, :] = np.swapaxes(z, -1, -2)
    return J


def _wrap(x):
    return (np.asarray(x) + np.pi) % (2 * np.pi) - np.pi


def _ik_signs(T, signs, robot):
    """IK for the sign triple arrays ``signs = (s_shoulder, s_wrist, s_elbow)`` (each ±1)."""
    d, a, _ = dh_table(robot)
    d1, d4, d5, d6 = d[0], d[3], d[4], d[5]
    a2, a3 = a[1], a[2]
    ss, sw, se = signs
    R = T[..., :3, :3]
    p = T[..., :3, 3]
    p05 = p - d6 * R[..., :, 2]
    r2 = p05[..., 0] ** 2 + p05[..., 1] ** 2
    phi = np.arctan2(p05[..., 1], p05[..., 0])
    with np.errstate(invalid="ignore"):
        rho = np.sqrt((np.sqrt(r2) - abs(d4)) * (np.sqrt(r2) + abs(d4)))
    ok = np.isfinite(rho)
    rho = np.where(ok, rho, 0.0)
    q1 = phi + np.arctan2(d4, ss * rho)
    c1, s1 = np.cos(q1), np.sin(q1)
    # M = R01^T R06 = Rz(q234) Ry(-q5) Rz(q6);
    # rows of R01^T: x1 = (c1, s1, 0), y1 = (0, 0, 1), z1 = (s1, -c1, 0)
    M0 = c1[..., None] * R[..., 0, :] + s1[..., None] * R[..., 1, :]
    M1 = R[..., 2, :]
    M2 = s1[..., None] * R[..., 0, :] - c1[..., None] * R[..., 1, :]
    s5 = sw * np.hypot(M0[..., 2], M1[..., 2])
    q5 = np.arctan2(s5, M2[..., 2])
    q6 = np.arctan2(-sw * M2[..., 1], sw * M2[..., 0])
    q234 = np.arctan2(-sw * M1[..., 2], -sw * M0[..., 2])
    # wrist singular (s5 = 0): q6 and q234 are not separable; keep q6 = 0 by convention
    wrist_sing = np.abs(s5) < 1e-12
    q6 = np.where(wrist_sing, 0.0, q6)
    pz = p[..., 2] - d1
    x16 = c1 * p[..., 0] + s1 * p[..., 1]
    y16 = pz
    c234, s234 = np.cos(q234), np.sin(q234)
    u, v = -d6 * s5, -d5
    X = x16 - (c234 * u - s234 * v)
    Y = y16 - (s234 * u + c234 * v)
    c3 = (X * X + Y * Y - a2 * a2 - a3 * a3) / (2 * a2 * a3)
    ok = ok & (np.abs(c3) <= 1.0 + 1e-12)
    c3 = np.clip(c3, -1.0, 1.0)
    s3 = se * np.sqrt((1.0 - c3) * (1.0 + c3))
    q3 = np.arctan2(s3, c3)
    q2 = np.arctan2(Y, X) - np.arctan2(a3 * s3, a2 + a3 * c3)
    q4 = q234 - q2 - q3
    q = _wrap(np.stack([q1, q2, q3, q4, q5, q6], axis=-1))
    q = np.where(ok[..., None], q, np.nan)
    return q, ok


def _branch_signs(branch):
    b = np.asarray(branch)
    return (1 - 2 * ((b >> 2) & 1), 1 - 2 * ((b >> 1) & 1), 1 - 2 * (b & 1))


def ik(T, robot: str = "UR5"):
    """All eight analytic inverse-kinematics solutions of flange poses.

    Parameters
    ----------
    T : (..., 4, 4) flange poses ``T_BF``, mm

    Returns
    -------
    q : (..., 8, 6) joint angles in (-pi, pi], rad; NaN where a branch has no solution.
        Branch ``b = 4*shoulder + 2*wrist + elbow`` (bit set: the negative root), see
        :data:`BRANCH_NAMES`.
    ok : (..., 8) bool, the branch exists (the pose is within reach).
    """
    T = np.asarray(T, dtype=float)
    Tb = T[..., None, :, :]
    signs = tuple(s.astype(float) for s in _branch_signs(np.arange(8)))
    return _ik_signs(Tb, signs, robot)


def ik_branch(T, branch, robot: str = "UR5"):
    """IK for one branch per pose.

    ``T (..., 4, 4)``, ``branch`` int (...,) -> ``(q (..., 6), ok (...,))``.
    """
    T = np.asarray(T, dtype=float)
    signs = tuple(np.broadcast_to(s, T.shape[:-2]).astype(float) for s in _branch_signs(branch))
    return _ik_signs(T, signs, robot)


def singularity_margins(q, robot: str = "UR5") -> np.ndarray:
    """Distance from the three UR singularities, each 0 at the singularity.

    The Jacobian determinant of a UR arm factors as
    ``det J = a2 a3 sin(q3) sin(q5) (a2 c2 + a3 c23 + d5 s234)``; the margins are its factors:

    - wrist ``|sin q5|`` (joint 4 and 6 axes parallel),
    - elbow ``|sin q3|`` (arm stretched or folded),
    - shoulder ``|a2 c2 + a3 c23 + d5 s234| / (|a2| + |a3|)`` (the wrist point on the plane of
      the base axis and the shoulder axis), unitless.

    Parameters
    ----------
    q : (..., 6) rad

    Returns
    -------
    (..., 3) margins (wrist, elbow, shoulder), each in [0, 1].
    """
    d, a, _ = dh_table(robot)
    q = np.asarray(q, dtype=float)
    q2, q3, q4, q5 = q[..., 1], q[..., 2], q[..., 3], q[..., 4]
    sh = a[1] * np.cos(q2) + a[2] * np.cos(q2 + q3) + d[4] * np.sin(q2 + q3 + q4)
    return np.stack(
        [np.abs(np.sin(q5)), np.abs(np.sin(q3)), np.abs(sh) / (abs(a[1]) + abs(a[2]))], axis=-1
    )


# --------------------------------------------------------------------------- frames


def axis_rotation(u, angle) -> np.ndarray:
    """Rotation matrices about unit axis ``u (3,)`` by ``angle (...,)`` rad -> (..., 3, 3)."""
    u = np.asarray(u, dtype=float)
    angle = np.asarray(angle, dtype=float)
    K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def align_rotation(n, u) -> np.ndarray:
    """The smallest rotation taking unit vectors ``n (..., 3)`` onto ``u (3,)`` -> (..., 3, 3).

    Antiparallel inputs turn by pi about an axis perpendicular to ``u``.
    """
    n = np.asarray(n, dtype=float)
    u = np.asarray(u, dtype=float)
    v = np.cross(n, u)
    c = n @ u
    K = np.zeros(n.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    anti = c < -1 + 1e-12
    denom = np.where(anti, 1.0, 1.0 + c)
    R = np.eye(3) + K + (K @ K) / denom[..., None, None]
    if np.any(anti):
        perp = np.cross(u, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(u, [0.0, 1.0, 0.0])
        perp /= np.linalg.norm(perp)
        R[anti] = 2 * np.outer(perp, perp) - np.eye(3)
    return R


def workpiece_poses(points, directions, psi, cell: Cell) -> np.ndarray:
    """Plate poses ``T_BW (..., 4, 4)`` that put ``points`` on the nozzle tip.

    ``R_BW = Rot(u_N, psi) Align(n -> u_N)``, ``t_BW = p_N - R_BW p``.

    Parameters
    ----------
    points : (..., 3) mm, plate frame; directions : (..., 3) unit; psi : (...,) rad
    """
    points = np.asarray(points, dtype=float)
    R = axis_rotation(cell.u_N, psi) @ align_rotation(directions, cell.u_N)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = cell.p_N - np.einsum("...ij,...j->...i", R, points)
    T[..., 3, 3] = 1.0
    return T


def flange_poses(points, directions, psi, cell: Cell) -> np.ndarray:
    """Flange poses ``T_BF = T_BW inv(T_FW)`` (..., 4, 4), mm."""
    return workpiece_poses(points, directions, psi, cell) @ np.linalg.inv(cell.T_FW)


def constraint_errors(q, points, directions, cell: Cell):
    """Tip and axis errors of joint configurations against their toolpath points.

    Returns
    -------
    tip : (...,) mm, ``|T_BF(q) T_FW p - p_N|``
    axis : (...,) unitless, ``|R_BW(q) n - u_N|``
    """
    T = fk(q, cell.robot) @ cell.T_FW
    p = np.einsum("...ij,...j->...i", T[..., :3, :3], points) + T[..., :3, 3]
    nb = np.einsum("...ij,...j->...i", T[..., :3, :3], directions)
    return np.linalg.norm(p - cell.p_N, axis=-1), np.linalg.norm(nb - cell.u_N, axis=-1)


# --------------------------------------------------------------------------- planning

MAX_SLOWDOWN = 50.0  # a segment is never slowed below 1/50 of its feed rate (then reported)
_UNREACHABLE = 1e12  # DP state cost of a pose with no IK solution on that branch
_INFEASIBLE = 1e6  # DP state cost of a state below a hard margin or outside the joint limits


def _slerp(n0, n1, f):
    c = np.clip(np.sum(n0 * n1, axis=-1), -1.0, 1.0)
    th = np.arccos(c)
    s = np.sin(th)
    small = s < 1e-9
    ss = np.where(small, 1.0, s)
    w0 = np.where(small, 1.0 - f, np.sin((1.0 - f) * th) / ss)
    w1 = np.where(small, f, np.sin(f * th) / ss)
    n = w0[..., None] * n0 + w1[..., None] * n1
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def _limits_feasible(q, lo, hi):
    """(…,6) -> (…,) some 2*pi representative of every joint lies within [lo, hi]."""
    k_lo = np.ceil((lo - q) / (2 * np.pi))
    k_hi = np.floor((hi - q) / (2 * np.pi))
    return np.all(k_lo <= k_hi, axis=-1)


def _state_cost(Q, ok, cell: Cell):
    o = cell.planning
    m = singularity_margins(np.where(ok[..., None], Q, 0.0), cell.robot)
    hard = np.array([o.wrist_min, o.elbow_min, o.shoulder_min])
    with np.errstate(divide="ignore"):
        pen = (
            np.maximum(0.0, o.margin_soft / np.maximum(m, 1e-9) - 1.0)
            if o.margin_soft > 0
            else 0 * m
        )
    cost = o.singularity_weight * np.sum(np.minimum(pen, 1e3) ** 2, axis=-1)
    bad = np.any(m < hard, axis=-1) | ~_limits_feasible(
        np.where(ok[..., None], Q, 0.0), cell.q_min, cell.q_max
    )
    cost = cost + np.where(bad, _INFEASIBLE, 0.0)
    return np.where(ok, cost, _UNREACHABLE)


def _choose_psi_branch(points, directions, keys, cell: Cell, progress=None):
    """Dynamic programming over (psi sample, IK branch) at the keyframe waypoints ``keys``."""
    o = cell.planning
    P = int(o.psi_samples)
    grid = (
        np.linspace(o.psi_min, o.psi_max, P) if P > 1 else np.array([0.5 * (o.psi_min + o.psi_max)])
    )
    W = int(o.psi_window)
    pk, nk = points[keys], directions[keys]
    T = flange_poses(
        pk[:, None, :], np.broadcast_to(nk[:, None, :], (len(keys), P, 3)), grid[None, :], cell
    )
    Q, ok = ik(T, cell.robot)  # (k, P, 8, 6)
    C = _state_cost(Q, ok, cell)  # (k, P, 8)
    Qz = np.where(ok[..., None], Q, 0.0)
    nkeys = len(keys)
    # joint motion between states: sum_j 4 sin^2(dq_j / 2) (= dq^2 for small steps, wrap-safe),
    # = 12 - 2 (cos q . cos q' + sin q . sin q'): one small matrix product per keyframe
    F = np.concatenate([np.cos(Qz), np.sin(Qz)], axis=-1)  # (k, P, 8, 12)
    Fpad = np.pad(F, ((0, 0), (W, W), (0, 0), (0, 0)))
    D = 2 * W + 1
    idx = np.arange(P)[None, :] + np.arange(D)[:, None]  # (D, P) into the padded psi axis
    valid_d = (idx >= W) & (idx < P + W)
    dpsi = o.psi_weight * (grid[np.clip(idx - W, 0, P - 1)] - grid[None, :]) ** 2  # (D, P)
    back = np.zeros((nkeys, P, 8), dtype=np.int32)
    cost = C[0].copy()
    costpad = np.full((P + 2 * W, 8), np.inf)
    # away from a singularity the branches never meet, so a branch change is a jump of the arm
    branch_jump = _INFEASIBLE * (1.0 - np.eye(8))
    it = range(1, nkeys)
    if progress is not None:
        it = progress(it, total=nkeys - 1, desc="robot: psi/branch DP")
    for k in it:
        prevF = Fpad[k - 1][idx]  # (D, P, 8c, 12)
        tr = 12.0 - 2.0 * np.matmul(F[k][None], prevF.swapaxes(-1, -2))  # (D, P, 8b, 8c)
        costpad[W : W + P] = cost
        costpad_d = costpad[idx]  # (D, P, 8c)
        tot = (
            tr
            + dpsi[:, :, None, None]
            + branch_jump
            + np.where(valid_d[:, :, None], costpad_d, np.inf)[:, :, None, :]
        )
        tot = tot.transpose(1, 2, 0, 3).reshape(P, 8, D * 8)
        arg = np.argmin(tot, axis=-1)
        best = np.take_along_axis(tot, arg[..., None], -1)[..., 0]
        dsel, csel = np.divmod(arg, 8)
        prev_p = np.arange(P)[:, None] + dsel - W
        cost = best + C[k]
        back[k] = prev_p * 8 + csel
    s = int(np.argmin(cost))
    ps, bs = np.empty(nkeys, dtype=np.int64), np.empty(nkeys, dtype=np.int64)
    ps[-1], bs[-1] = divmod(s, 8)
    for k in range(nkeys - 1, 0, -1):
        ps[k - 1], bs[k - 1] = divmod(int(back[k, ps[k], bs[k]]), 8)
    return grid[ps], bs, float(cost.min())


def _segment_profile(ell, v0, v1, vc, a):  # all (n-1,) arrays
    """Trapezoidal speed profile per segment: returns (vp, ta, tc, td, da, dc)."""
    vp = np.minimum(vc, np.sqrt(np.maximum((2 * a * ell + v0**2 + v1**2) / 2, 0.0)))
    vp = np.maximum(vp, np.maximum(v0, v1))
    da = (vp**2 - v0**2) / (2 * a)
    dd = (vp**2 - v1**2) / (2 * a)
    dc = np.maximum(ell - da - dd, 0.0)
    ta = (vp - v0) / a
    td = (vp - v1) / a
    with np.errstate(divide="ignore", invalid="ignore"):
        tc = np.where(vp > 0, dc / vp, 0.0)
    return vp, ta, tc, td, da, dc


def _timing(seg_len, vcap, acc, stop, deflection, cell: Cell):
    """Junction speeds (forward/backward passes) and per-segment trapezoid parameters.

    ``vcap`` (n-1,) speed caps and ``acc`` (n-1,) accelerations per segment, generalised mm.
    """
    n = len(seg_len) + 1
    vj = np.zeros(n)
    if n > 2:
        cb = np.cos(deflection / 2)
        a_j = np.minimum(acc[:-1], acc[1:])
        with np.errstate(divide="ignore", invalid="ignore"):
            vdev = np.sqrt(a_j * cell.junction_deviation * cb / np.maximum(1 - cb, 1e-300))
        vj[1:-1] = np.minimum(np.minimum(vcap[:-1], vcap[1:]), vdev)
        vj[1:-1] = np.where(stop, 0.0, vj[1:-1])
    reach = 2 * acc * seg_len
    for i in range(1, n):
        vj[i] = min(vj[i], np.sqrt(vj[i - 1] ** 2 + reach[i - 1]))
    for i in range(n - 2, -1, -1):
        vj[i] = min(vj[i], np.sqrt(vj[i + 1] ** 2 + reach[i]))
    v0 = vj[:-1]
    prof = _segment_profile(seg_len, v0, vj[1:], vcap, acc)
    vp, ta, tc, td, da, dc = prof
    return v0, prof, ta + tc + td


def _sample_segments(t, cum, v0, prof, acc, seg_len):
    """Segment index and fraction (0..1) of the path at times ``t``."""
    vp, ta, tc, td, da, dc = prof
    i = np.clip(np.searchsorted(cum, t, side="right") - 1, 0, len(seg_len) - 1)
    tau = np.clip(t - cum[i], 0.0, None)
    ta_, tc_, vp_, v0_, a = ta[i], tc[i], vp[i], v0[i], acc[i]
    s1 = v0_ * tau + 0.5 * a * tau**2
    s2 = da[i] + vp_ * (tau - ta_)
    t3 = np.minimum(tau - ta_ - tc_, td[i])
    s3 = da[i] + dc[i] + vp_ * t3 - 0.5 * a * t3**2
    s = np.where(tau < ta_, s1, np.where(tau < ta_ + tc_, s2, s3))
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(seg_len[i] > 0, np.clip(s / seg_len[i], 0.0, 1.0), 1.0)
    return i, f


def _task_at(points, directions, psi, extrusion, seg, frac):
    p0, p1 = points[seg], points[seg + 1]
    p = p0 + frac[:, None] * (p1 - p0)
    n = _slerp(directions[seg], directions[seg + 1], frac)
    ps = psi[seg] + frac * (psi[seg + 1] - psi[seg])
    e = extrusion[seg] + frac * (extrusion[seg + 1] - extrusion[seg])
    return p, n, ps, e


def _ik_chunked(T, branch, robot, chunk=200_000):
    q = np.empty(T.shape[:-2] + (6,))
    ok = np.empty(T.shape[:-2], dtype=bool)
    for s in range(0, len(T), chunk):
        q[s : s + chunk], ok[s : s + chunk] = ik_branch(
            T[s : s + chunk], branch[s : s + chunk], robot
        )
    return q, ok


def _validate_toolpath(tp: Toolpath):
    pts = np.asarray(tp.points, dtype=float)
    n = len(pts)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"toolpath.points: expected (n,3), got {pts.shape}")
    if n < 2:
        raise InputError(f"toolpath: needs at least 2 points, got {n}")
    dirs = np.asarray(tp.directions, dtype=float)
    if dirs.shape != (n, 3):
        raise InputError(f"toolpath.directions: expected ({n},3), got {dirs.shape}")
    for name, arr in (("points", pts), ("directions", dirs)):
        bad = ~np.all(np.isfinite(arr), axis=1)
        if bad.any():
            raise InputError(
                f"toolpath.{name}: {int(bad.sum())} rows not finite (first: {int(np.argmax(bad))})"
            )
    norm = np.linalg.norm(dirs, axis=1)
    bad = np.abs(norm - 1) > 1e-6
    if bad.any():
        raise InputError(
            f"toolpath.directions: {int(bad.sum())} not unit "
            f"(first: {int(np.argmax(bad))}, |n| = {norm[bad][0]:.6g})"
        )
    dirs = dirs / norm[:, None]
    E = np.asarray(tp.extrusion, dtype=float).reshape(-1)
    travel = np.asarray(tp.travel).reshape(-1).astype(bool)
    if E.shape != (n,) or travel.shape != (n,):
        raise InputError(
            f"toolpath.extrusion/travel: expected ({n},), got {E.shape}/{travel.shape}"
        )
    if not np.all(np.isfinite(E)):
        raise InputError("toolpath.extrusion: not finite")
    dE = np.diff(E)
    if np.any(dE < -1e-9):
        raise InputError(
            f"toolpath.extrusion: decreases at {int(np.sum(dE < -1e-9))} steps "
            f"(first: {int(np.argmax(dE < -1e-9)) + 1})"
        )
    layer = np.asarray(tp.layer).reshape(-1) if tp.layer is not None else np.zeros(n, int)
    return pts, dirs, E, travel, layer


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned robot print: waypoints, a dense servo trajectory and the extruder timeline.

    Attributes
    ----------
    cell : Cell
    plate_from_part : (4,4) the toolpath's part frame -> plate frame (see :func:`plate_transform`)
    points, directions : (n,3) toolpath points (mm, plate frame) and unit nozzle directions
    extrusion : (n,) accumulated E, mm; travel : (n,) bool; layer : (n,) int
    psi : (n,) rad, the chosen rotation about the nozzle axis; branch : (n,) IK branch 0..7
    q_waypoints : (n,6) rad; waypoint_times : (n,) s; reachable : (n,) bool
    times : (k,) s at the servo rate (the last step may be shorter)
    q : (k,6) rad, the servo trajectory (joint-limit consistent, unwrapped)
    segment, fraction : (k,) where each sample lies on the path (segment i goes i -> i+1)
    margins : (k,3) singularity margins (wrist, elbow, shoulder) of each sample
    extruder_on : (k,) bool and extruder_rate : (k,) mm/s of filament during the step k -> k+1
    event_index : (e,) sample index at which the extruder state changes; event_on (e,) bool;
    event_level : (e,) analog output (fraction of span); event_rate : (e,) mm/s
    valid : bool; problems : tuple of one-line strings; report : dict (see :func:`plan_report`)
    """

    cell: Cell
    plate_from_part: np.ndarray
    points: np.ndarray
    directions: np.ndarray
    extrusion: np.ndarray
    travel: np.ndarray
    layer: np.ndarray
    psi: np.ndarray
    branch: np.ndarray
    q_waypoints: np.ndarray
    waypoint_times: np.ndarray
    reachable: np.ndarray
    times: np.ndarray
    q: np.ndarray
    segment: np.ndarray
    fraction: np.ndarray
    margins: np.ndarray
    extruder_on: np.ndarray
    extruder_rate: np.ndarray
    event_index: np.ndarray
    event_on: np.ndarray
    event_level: np.ndarray
    event_rate: np.ndarray
    valid: bool
    problems: tuple
    report: dict

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @property
    def start_q(self) -> np.ndarray:
        return self.q[0].copy()

    @property
    def dt(self) -> float:
        return 1.0 / self.cell.servo_rate

    def events(self):
        """Extruder events as a list of dicts ``{index, time, on, level, rate}``."""
        return [
            {
                "index": int(i),
                "time": float(self.times[i]),
                "on": bool(o),
                "level": float(lv),
                "rate": float(r),
            }
            for i, o, lv, r in zip(
                self.event_index, self.event_on, self.event_level, self.event_rate, strict=True
            )
        ]

    def task_samples(self):
        """Plate-frame point (k,3) and unit direction (k,3) the nozzle is on at each sample."""
        p, n, _, _ = _task_at(
            self.points, self.directions, self.psi, self.extrusion, self.segment, self.fraction
        )
        return p, n

    def plot_data(self) -> dict:
        """Arrays for plotting: ``times (k,)``, ``q (k,6)`` rad, ``margins (k,3)``, thresholds."""
        o = self.cell.planning
        return {
            "times": self.times,
            "q": self.q,
            "margins": self.margins,
            "margin_names": ("wrist |sin q5|", "elbow |sin q3|", "shoulder"),
            "margin_min": (o.wrist_min, o.elbow_min, o.shoulder_min),
            "extruder_on": self.extruder_on,
            "valid": self.valid,
        }

    _ARRAYS = (
        "plate_from_part points directions extrusion travel layer psi branch q_waypoints "
        "waypoint_times reachable "
        "times q segment fraction margins extruder_on extruder_rate "
        "event_index event_on event_level event_rate"
    ).split()

    def to_arrays(self) -> dict:
        """Everything as numpy arrays (for ``np.savez``); :meth:`from_arrays` reads it back."""
        d = {k: np.asarray(getattr(self, k)) for k in self._ARRAYS}
        d["cell_toml"] = np.array(cell_to_toml(self.cell))
        d["valid"] = np.array(bool(self.valid))
        d["problems"] = np.array(json.dumps(list(self.problems)))
        d["report"] = np.array(json.dumps(self.report))
        return d

    @classmethod
    def from_arrays(cls, d, source: str | None = None) -> Plan:
        import tomllib

        from curvelab.machine.cell import cell_from_dict

        missing = [
            k for k in cls._ARRAYS + ["cell_toml", "valid", "problems", "report"] if k not in d
        ]
        if missing:
            raise InputError(
                f"not a curvelab robot plan: {len(missing)} arrays missing (first: {missing[0]})",
                source,
            )
        cell = cell_from_dict(tomllib.loads(str(d["cell_toml"])), source)
        kw = {k: np.asarray(d[k]) for k in cls._ARRAYS}
        return cls(
            cell=cell,
            valid=bool(d["valid"]),
            problems=tuple(json.loads(str(d["problems"]))),
            report=json.loads(str(d["report"])),
            **kw,
        )


def plate_transform(points, up=(0.0, 0.0, 1.0), *, center: bool = True) -> np.ndarray:
    """The (4,4) transform from the part frame of a toolpath to the plate frame W.

    The plate frame has +z along the build direction ``up`` (the smallest rotation taking
    ``up`` to +z), the platform (the lowest toolpath point along ``up``) at z = 0 and, with
    ``center``, the centre of the toolpath's bounding box in x and y at the origin.
    """
    up = np.asarray(up, dtype=float)
    if up.shape != (3,) or not np.linalg.norm(up) > 0:
        raise InputError(f"up: expected a non-zero 3-vector, got {up.tolist()!r}")
    R = align_rotation(up / np.linalg.norm(up), np.array([0.0, 0.0, 1.0]))
    p = np.asarray(points, dtype=float) @ R.T
    lo, hi = p.min(axis=0), p.max(axis=0)
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    if not center:
        shift[:2] = 0.0
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = shift
    return T


def plan_robot(
    toolpath: Toolpath, cell: Cell, *, up=(0.0, 0.0, 1.0), center: bool = True, progress=None
) -> Plan:
    """Plan a toolpath for a robot cell (see the module docstring for the method).

    Parameters
    ----------
    toolpath : Toolpath — points (n,3) mm in the part frame, unit directions, E, travel flags.
    cell : Cell
    up : (3,) the toolpath's build direction (for example +y for the multi-axis models that
        stand on +y). The toolpath is taken into the plate frame by :func:`plate_transform`
        (up -> +z, platform at z = 0, centred); ``plan.plate_from_part`` records it and
        ``plan.points`` / ``plan.directions`` are in the plate frame.
    center : bool — centre the toolpath's footprint on the plate origin.
    progress : callable, optional — ``curvelab.progress.progress``-like wrapper for the DP loop.

    Returns
    -------
    Plan — always returned; ``plan.valid`` is False (with ``plan.problems``) when a waypoint is
    out of reach, a margin is below its hard minimum, a joint leaves its limits, the joint speed
    or acceleration limits still fail after the slow-down passes, or the extruder saturates.
    """
    t_start = time.perf_counter()
    pts, dirs, E, travel, layer = _validate_toolpath(toolpath)
    plate_from_part = plate_transform(pts, up, center=center)
    pts = pts @ plate_from_part[:3, :3].T + plate_from_part[:3, 3]
    dirs = dirs @ plate_from_part[:3, :3].T
    n = len(pts)
    o = cell.planning
    robot = cell.robot

    # 1. psi and IK branch by DP on keyframes, then per waypoint
    step = max(1, int(np.ceil(n / o.max_keyframes)))
    keys = np.unique(np.concatenate([np.arange(0, n, step), [n - 1]]))
    psi_k, br_k, dp_cost = _choose_psi_branch(pts, dirs, keys, cell, progress)
    psi = np.interp(np.arange(n), keys, psi_k)
    branch = br_k[np.searchsorted(keys, np.arange(n), side="right") - 1]
    Tw = flange_poses(pts, dirs, psi, cell)
    q_wp, reach = ik_branch(Tw, branch, robot)

    # 2. segment lengths in "generalised mm" (position, nozzle-axis turn and psi turn)
    dp = np.diff(pts, axis=0)
    L = np.linalg.norm(dp, axis=1)
    theta = np.arccos(np.clip(np.sum(dirs[:-1] * dirs[1:], axis=1), -1, 1))
    ell = np.maximum.reduce(
        [
            L,
            cell.rotation_radius * theta,
            cell.rotation_radius * np.abs(np.diff(psi)),
            np.full(n - 1, 1e-9),
        ]
    )
    extruding = ~travel[1:]
    vnom = np.where(extruding, cell.feed_rate, cell.travel_rate)
    tan = np.where(L[:, None] > 1e-9, dp / np.maximum(L, 1e-300)[:, None], 0.0)
    if n > 2:
        cosb = np.clip(np.sum(tan[:-1] * tan[1:], axis=1), -1, 1)
        deflection = np.where((L[:-1] > 1e-9) & (L[1:] > 1e-9), np.arccos(cosb), np.pi)
        stop = extruding[:-1] != extruding[1:]
    else:
        deflection = np.zeros(0)
        stop = np.zeros(0, dtype=bool)

    dwell = (np.diff(E) > 1e-12) & (ell <= 1e-6)
    slow = np.ones(n - 1)
    rate = cell.servo_rate
    passes = 0
    while True:
        acc = cell.path_accel / slow**2
        v0, prof, dur = _timing(ell, vnom / slow, acc, stop, deflection, cell)
        cum = np.concatenate([[0.0], np.cumsum(dur)])
        total = float(cum[-1])
        k = int(np.ceil(total * rate - 1e-9))
        times = np.minimum(np.arange(k + 1) / rate, total)
        seg, frac = _sample_segments(times, cum, v0, prof, acc, ell)
        p_t, n_t, psi_t, e_t = _task_at(pts, dirs, psi, E, seg, frac)
        q_t, ok_t = _ik_chunked(flange_poses(p_t, n_t, psi_t, cell), branch[seg], robot)
        q_t = np.where(ok_t[:, None], q_t, np.nan)
        q_t = _unwrap_nan(q_t)
        dts = np.diff(times)
        dts = np.where(dts > 0, dts, 1.0 / rate)
        qd = np.diff(q_t, axis=0) / dts[:, None]
        qdd = _smoothed_accel(qd, dts, cell)
        rv = np.fmax.reduce(np.abs(qd) / cell.qd_max, axis=1) if len(qd) else np.zeros(0)
        ra = np.fmax.reduce(np.abs(qdd) / cell.qdd_max, axis=1) if len(qdd) else np.zeros(0)
        # time-scale offending segments (and their neighbours, so the change is gradual) by
        # k = max(speed ratio, sqrt(accel ratio)): speed cap / k, path acceleration / k^2
        fac = np.ones(n - 1)
        if len(rv):
            np.maximum.at(fac, seg[:-1], np.nan_to_num(rv, nan=1.0))
        if len(ra):
            # accel ~ 1/k^2 for a smooth path, ~ 1/k at a polyline vertex (a velocity jump in
            # one servo step): the first passes assume the former, later ones the latter
            expo = 0.5 if passes < 3 else 1.0
            np.maximum.at(fac, seg[1:-1], np.nan_to_num(ra, nan=1.0) ** expo)
        # the extruder's rate (peak of each segment: dE/ell at the segment's top speed) must
        # stay within its analog full scale
        with np.errstate(divide="ignore", invalid="ignore"):
            lev = np.where(dwell, 0.0, np.diff(E) / ell * prof[0] / cell.extruder_full_scale)
        fac = np.maximum(fac, lev)
        over = fac > 1.0 + 1e-9
        if not over.any() or passes >= o.max_slowdown_passes:
            break
        # segments through a hard singularity or out of reach are reported, not slowed
        hard = np.array([o.wrist_min, o.elbow_min, o.shoulder_min])
        bad_t = ~ok_t | np.any(singularity_margins(q_t, robot) < hard, axis=1)
        bad_seg = dwell.copy()  # extruding in place: slowing cannot help
        bad_seg[seg[bad_t]] = True
        over &= ~bad_seg
        if not over.any():
            break
        fac = np.clip(np.where(over, fac * 1.02, 1.0), 1.0, 4.0)
        fac = maximum_filter1d(fac, size=5, mode="nearest")
        slow = np.minimum(slow * fac, MAX_SLOWDOWN)
        passes += 1

    # 3. joint-limit offsets (2*pi per joint) for the whole trajectory
    q_t, limit_bad = _fit_limits(q_t, cell.q_min, cell.q_max)
    nearest = np.clip(np.searchsorted(times, cum, side="left"), 0, len(times) - 1)
    q_wp = np.where(reach[:, None], q_t[nearest] + _wrap(q_wp - q_t[nearest]), np.nan)
    margins = singularity_margins(q_t, robot)

    # 4. extruder timeline: the filament pushed during each servo step
    de = np.diff(e_t)
    on = np.zeros(len(times), dtype=bool)
    rate_e = np.zeros(len(times))
    on[:-1] = de > 1e-12  # the step pushes filament (a step may straddle a travel/print switch)
    rate_e[:-1] = np.where(on[:-1], de / dts, 0.0)
    level_raw = rate_e / cell.extruder_full_scale
    step_l = cell.extruder_rate_step
    level = np.where(on, np.clip(np.round(level_raw / step_l) * step_l, step_l, 1.0), 0.0)
    prev_on = np.concatenate([[False], on[:-1]])
    prev_level = np.concatenate([[0.0], level[:-1]])
    ev = np.flatnonzero((on != prev_on) | (np.abs(level - prev_level) > 0.5 * step_l))
    plan_kw = dict(
        cell=cell,
        plate_from_part=plate_from_part,
        points=pts,
        directions=dirs,
        extrusion=E,
        travel=travel,
        layer=np.asarray(layer),
        psi=psi,
        branch=branch.astype(np.int64),
        q_waypoints=q_wp,
        waypoint_times=cum,
        reachable=reach,
        times=times,
        q=q_t,
        segment=seg.astype(np.int64),
        fraction=frac,
        margins=margins,
        extruder_on=on,
        extruder_rate=rate_e,
        event_index=ev.astype(np.int64),
        event_on=on[ev],
        event_level=level[ev],
        event_rate=rate_e[ev],
    )
    stats = {
        "qd": qd,
        "qdd": qdd,
        "ok_t": ok_t,
        "slowdown_passes": passes,
        "segments_slowed": int(np.sum(slow > 1)),
        "remaining_over": fac,
        "limit_bad": limit_bad,
        "level_raw": level_raw,
        "dp_cost": dp_cost,
        "dwell": dwell,
        "keyframes": len(keys),
        "ell": ell,
        "sample": lambda t: _sample_segments(t, cum, v0, prof, acc, ell),
    }
    report, problems = _evaluate(plan_kw, stats, cell)
    report["planning_time_s"] = round(time.perf_counter() - t_start, 3)
    report = _json_safe(report)
    return Plan(valid=not problems, problems=tuple(problems), report=report, **plan_kw)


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


def accel_window(cell: Cell) -> int:
    """Servo steps over which joint accelerations are measured: the servoJ lookahead time."""
    return max(1, int(round(cell.lookahead_time * cell.servo_rate)))


def _smoothed_accel(qd, dts, cell: Cell):
    """Joint accelerations (k-2, 6) of the servo stream as the controller executes it.

    servoJ smooths its targets over ``lookahead_time``; a polyline toolpath has a velocity jump
    at every vertex, whose per-step difference quotient (jump / servo period) is no motion the
    arm makes. The velocities are averaged over the lookahead window (a centred moving average)
    before differencing, so a jump dv counts as dv / lookahead_time, while smooth accelerations
    are unchanged. The raw per-step value is reported as well (``max_step_accel_deg_s2``).
    """
    if len(qd) < 2:
        return np.zeros((0, 6))
    m = accel_window(cell)
    if m > 1 and len(qd) > m:
        c = np.cumsum(np.vstack([np.zeros((1, 6)), np.nan_to_num(qd)]), axis=0)
        lo = np.clip(np.arange(len(qd)) - m // 2, 0, len(qd))
        hi = np.clip(lo + m, 0, len(qd))
        lo = hi - m
        qd = (c[hi] - c[lo]) / m
    return np.diff(qd, axis=0) / dts[1:, None]


def _raw_accel(q, times):
    if len(q) < 3:
        return np.zeros(6)
    dt = np.diff(times)
    dt = np.where(dt > 0, dt, np.inf)
    qd = np.diff(q, axis=0) / dt[:, None]
    return np.fmax.reduce(np.abs(np.diff(qd, axis=0) / dt[1:, None]), axis=0)


def _unwrap_nan(q):
    out = q.copy()
    good = np.all(np.isfinite(q), axis=1)
    if good.any():
        out[good] = np.unwrap(q[good], axis=0)
    return out


def _fit_limits(q, lo, hi):
    """Shift each joint by a multiple of 2*pi to fit [lo, hi]; returns (q, joints that don't)."""
    q = q.copy()
    bad = []
    for j in range(6):
        col = q[:, j]
        if not np.isfinite(col).any():
            continue
        a, b = np.fmin.reduce(col), np.fmax.reduce(col)
        ks = np.arange(-3, 4)
        viol = np.maximum(0, lo[j] - (a + 2 * np.pi * ks)) + np.maximum(
            0, (b + 2 * np.pi * ks) - hi[j]
        )
        centre = np.abs((a + b) / 2 + 2 * np.pi * ks - (lo[j] + hi[j]) / 2)
        best = ks[np.lexsort((centre, viol))[0]]
        q[:, j] = col + 2 * np.pi * best
        if viol.min() > 1e-12:
            bad.append(j)
    return q, bad


def _evaluate(kw, stats, cell: Cell):
    """Validation and the dry-run numbers."""
    o = cell.planning
    problems = []
    n = len(kw["points"])
    reach = kw["reachable"]
    q_t = kw["q"]
    times = kw["times"]
    if not reach.all():
        problems.append(
            f"{int((~reach).sum())} of {n} waypoints out of reach (first: {int(np.argmax(~reach))})"
        )
    ok_t = stats["ok_t"]
    if not ok_t.all():
        problems.append(f"{int((~ok_t).sum())} of {len(ok_t)} servo samples out of reach")
    m = kw["margins"]
    names = ("wrist", "elbow", "shoulder")
    hard = (o.wrist_min, o.elbow_min, o.shoulder_min)
    margin_rep = {}
    for j, name in enumerate(names):
        col = m[:, j]
        if np.isfinite(col).any():
            i = int(np.nanargmin(col))
            margin_rep[name] = {
                "min": float(col[i]),
                "time_s": float(times[i]),
                "waypoint": int(kw["segment"][i]),
                "hard_min": hard[j],
            }
            if col[i] < hard[j]:
                problems.append(
                    f"{name} singularity: margin {col[i]:.4f} < {hard[j]} at t = {times[i]:.2f} s "
                    f"(waypoint {int(kw['segment'][i])}, {int(np.sum(col < hard[j]))} samples)"
                )
    qd, qdd = stats["qd"], stats["qdd"]
    mqd = np.fmax.reduce(np.abs(qd), axis=0) if len(qd) else np.zeros(6)
    mqdd = np.fmax.reduce(np.abs(qdd), axis=0) if len(qdd) else np.zeros(6)
    if np.any(mqd > cell.qd_max * (1 + 1e-6)):
        j = int(np.argmax(mqd / cell.qd_max))
        problems.append(
            f"joint speed over the limit after {stats['slowdown_passes']} slow-down passes: "
            f"joint {j + 1} "
            f"{np.degrees(mqd[j]):.1f} > {np.degrees(cell.qd_max[j]):.1f} deg/s"
        )
    if np.any(mqdd > cell.qdd_max * (1 + 1e-6)):
        j = int(np.argmax(mqdd / cell.qdd_max))
        problems.append(
            f"joint acceleration over the limit after {stats['slowdown_passes']} slow-down passes: "
            f"joint {j + 1} "
            f"{np.degrees(mqdd[j]):.1f} > {np.degrees(cell.qdd_max[j]):.1f} deg/s^2"
        )
    for j in stats["limit_bad"]:
        problems.append(
            f"joint {j + 1} range {np.degrees(np.fmin.reduce(q_t[:, j])):.1f}.."
            f"{np.degrees(np.fmax.reduce(q_t[:, j])):.1f} deg does not fit its limits "
            f"{np.degrees(cell.q_min[j]):.1f}..{np.degrees(cell.q_max[j]):.1f}"
        )
    dwell = stats["dwell"]
    if dwell.any():
        problems.append(
            f"toolpath extrudes without moving at {int(dwell.sum())} segments "
            f"(first: {int(np.argmax(dwell))})"
        )
    sat = int(np.sum(stats["level_raw"] > 1.0 + 0.5 * cell.extruder_rate_step))
    if sat:
        problems.append(
            f"extruder rate over full scale ({cell.extruder_full_scale} mm/s) "
            f"during {sat} servo steps"
        )
    # constraints at waypoints and at every servo sample
    good = reach
    tip_w, ax_w = constraint_errors(
        kw["q_waypoints"][good], kw["points"][good], kw["directions"][good], cell
    )
    p_t, n_t, _, _ = _task_at(
        kw["points"], kw["directions"], kw["psi"], kw["extrusion"], kw["segment"], kw["fraction"]
    )
    gt = np.all(np.isfinite(q_t), axis=1)
    tip_t, ax_t = constraint_errors(q_t[gt], p_t[gt], n_t[gt], cell)
    dev_servo = _midpoint_deviation(q_t, times, kw, cell, stats["sample"])
    dev_wp, dev_wp_travel = _waypoint_chord_deviation(kw, cell)
    events = len(kw["event_index"])
    n_on = int(np.sum(kw["event_on"] & ~np.concatenate([[False], kw["event_on"][:-1]])))
    report = {
        "robot": cell.robot,
        "servo_rate_hz": cell.servo_rate,
        "waypoints": n,
        "reachable_waypoints": int(reach.sum()),
        "servo_samples": len(times),
        "duration_s": float(times[-1]),
        "path_length_mm": float(np.sum(np.linalg.norm(np.diff(kw["points"], axis=0), axis=1))),
        "keyframes": stats["keyframes"],
        "psi_range_deg": [float(np.degrees(kw["psi"].min())), float(np.degrees(kw["psi"].max()))],
        "branches_used": sorted({BRANCH_NAMES[int(b)] for b in np.unique(kw["branch"])}),
        "branch_changes": int(np.sum(np.diff(kw["branch"]) != 0)),
        "min_margin": margin_rep,
        "max_joint_speed_deg_s": np.round(np.degrees(mqd), 3).tolist(),
        "joint_speed_limit_deg_s": np.round(np.degrees(cell.qd_max), 3).tolist(),
        "max_joint_speed_ratio": float(np.max(mqd / cell.qd_max)),
        "max_joint_accel_deg_s2": np.round(np.degrees(mqdd), 3).tolist(),
        "accel_window_steps": accel_window(cell),
        "max_step_accel_deg_s2": np.round(np.degrees(_raw_accel(q_t, times)), 3).tolist(),
        "joint_accel_limit_deg_s2": np.round(np.degrees(cell.qdd_max), 3).tolist(),
        "max_joint_accel_ratio": float(np.max(mqdd / cell.qdd_max)),
        "max_joint_step_deg": np.round(
            np.degrees(np.fmax.reduce(np.abs(np.diff(q_t, axis=0)), axis=0)), 5
        ).tolist()
        if len(q_t) > 1
        else [0.0] * 6,
        "joint_range_deg": [
            [
                float(np.degrees(np.fmin.reduce(q_t[:, j]))),
                float(np.degrees(np.fmax.reduce(q_t[:, j]))),
            ]
            for j in range(6)
        ],
        "slowdown_passes": stats["slowdown_passes"],
        "segments_slowed": stats["segments_slowed"],
        "max_tip_error_mm": float(max(tip_w.max(initial=0), tip_t.max(initial=0))),
        "max_axis_error": float(max(ax_w.max(initial=0), ax_t.max(initial=0))),
        "max_deviation_between_samples_mm": dev_servo,
        "max_deviation_between_waypoints_mm": dev_wp,
        "max_deviation_between_waypoints_travel_mm": dev_wp_travel,
        "extruder": {
            "events": events,
            "switch_on": n_on,
            "total_filament_mm": float(kw["extrusion"][-1] - kw["extrusion"][0]),
            "max_rate_mm_s": float(kw["extruder_rate"].max(initial=0)),
            "digital_out": cell.extruder_digital_out,
            "analog_out": cell.extruder_analog_out,
            "full_scale_mm_s": cell.extruder_full_scale,
        },
        "valid": not problems,
        "problems": problems,
    }
    return report, problems


def _waypoint_chord_deviation(kw, cell: Cell) -> tuple[float, float]:
    """Largest distance (mm, plate frame) between the path and the point under the nozzle
    midway between waypoints when the joints move linearly from waypoint to waypoint (what the
    waypoint-level URScript program does), over printing and over travel segments."""
    q = kw["q_waypoints"]
    if len(q) < 2:
        return 0.0, 0.0
    qm = 0.5 * (q[1:] + q[:-1])
    good = np.all(np.isfinite(qm), axis=1)
    if not good.any():
        return float("nan"), float("nan")
    pm = 0.5 * (kw["points"][1:] + kw["points"][:-1])[good]
    T = fk(qm[good], cell.robot) @ cell.T_FW
    under = np.einsum("kji,kj->ki", T[:, :3, :3], cell.p_N - T[:, :3, 3])
    dev = np.linalg.norm(under - pm, axis=1)
    printing = ~kw["travel"][1:][good]
    return float(dev[printing].max(initial=0.0)), float(dev[~printing].max(initial=0.0))


def _midpoint_deviation(q_t, times, kw, cell: Cell, sample) -> float:
    """Largest distance (mm, plate frame) between the path and the point under the nozzle when
    the controller moves linearly in joint space between consecutive servo samples."""
    if len(q_t) < 2:
        return 0.0
    qm = 0.5 * (q_t[1:] + q_t[:-1])
    good = np.all(np.isfinite(qm), axis=1)
    if not good.any():
        return float("nan")
    tm = 0.5 * (times[1:] + times[:-1])[good]
    sm, fm = sample(tm)
    pm, _, _, _ = _task_at(kw["points"], kw["directions"], kw["psi"], kw["extrusion"], sm, fm)
    T = fk(qm[good], cell.robot) @ cell.T_FW
    under = np.einsum("kji,kj->ki", T[:, :3, :3], cell.p_N - T[:, :3, 3])
    return float(np.max(np.linalg.norm(under - pm, axis=1)))


# --------------------------------------------------------------------------- outputs


def plan_report(plan: Plan) -> dict:
    """The dry-run report of a plan (a JSON-ready dict; the same as ``plan.report``)."""
    return dict(plan.report)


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


def format_report(report: dict) -> str:
    """A printable dry-run report (the dict from :func:`plan_report`)."""
    r = _nums(report)
    valid = "VALID" if report["valid"] else "INVALID"
    lines = [
        f"robot plan ({r['robot']}, {r['servo_rate_hz']:g} Hz): {valid}",
        f"  waypoints        {r['reachable_waypoints']} of {r['waypoints']} reachable, "
        f"{r['path_length_mm']:.1f} mm of path, {r['keyframes']} DP keyframes",
        f"  duration         {r['duration_s']:.2f} s, {r['servo_samples']} servo samples, "
        f"{r['slowdown_passes']} slow-down passes ({r['segments_slowed']} segments slowed)",
        f"  psi              {r['psi_range_deg'][0]:.1f} .. {r['psi_range_deg'][1]:.1f} deg; "
        f"branches {', '.join(report['branches_used'])} ({r['branch_changes']} changes)",
    ]
    for name, m in r["min_margin"].items():
        lines.append(
            f"  {name:<9} margin {m['min']:.4f} (hard minimum {m['hard_min']}) "
            f"at t = {m['time_s']:.2f} s, waypoint {m['waypoint']}"
        )
    sp = ", ".join(f"{v:.1f}" for v in r["max_joint_speed_deg_s"])
    ac = ", ".join(f"{v:.1f}" for v in r["max_joint_accel_deg_s2"])
    vr = _Num(
        None if report["max_joint_speed_ratio"] is None else 100 * report["max_joint_speed_ratio"]
    )
    ar = _Num(
        None if report["max_joint_accel_ratio"] is None else 100 * report["max_joint_accel_ratio"]
    )
    lines += [
        f"  max joint speed  [{sp}] deg/s ({vr:.0f}% of limit)",
        f"  max joint accel  [{ac}] deg/s^2 ({ar:.0f}% of limit; velocities averaged over "
        f"{r['accel_window_steps']} servo steps = the servoJ lookahead)",
        f"  constraints      tip {r['max_tip_error_mm']:.2e} mm, axis {r['max_axis_error']:.2e}; "
        f"between samples {r['max_deviation_between_samples_mm']:.2e} mm, "
        f"between waypoints (joint-linear) {r['max_deviation_between_waypoints_mm']:.2e} mm "
        f"printing, {r['max_deviation_between_waypoints_travel_mm']:.2e} mm travelling",
    ]
    e = r["extruder"]
    lines.append(
        f"  extruder         {e['events']} events ({e['switch_on']} switch-on), "
        f"{e['total_filament_mm']:.1f} mm filament, max {e['max_rate_mm_s']:.3f} mm/s "
        f"(DO{e['digital_out']}, AO{e['analog_out']}, full scale {e['full_scale_mm_s']} mm/s)"
    )
    for p in report["problems"]:
        lines.append(f"  problem: {p}")
    return "\n".join(lines)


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
    TFW = plan.cell.T_FW

    def ok(i, j):
        if j <= i + 1:
            return True
        k = np.arange(i + 1, j)
        f = ((k - i) / (j - i))[:, None]
        T = fk(q[i] + f * (q[j] - q[i]), plan.cell.robot) @ TFW
        under = np.einsum("kji,kj->ki", T[:, :3, :3], plan.cell.p_N - T[:, :3, 3])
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
    if mode not in ("servoj", "movej"):
        raise InputError(f"mode: expected 'servoj' or 'movej', got {mode!r}")
    if sampling not in ("adaptive", "waypoints", "dense"):
        raise InputError(f"sampling: expected 'adaptive', 'waypoints' or 'dense', got {sampling!r}")
    if not plan.valid:
        raise InputError(f"plan is invalid ({len(plan.problems)} problems: {plan.problems[0]})")
    c = plan.cell
    do, ao = c.extruder_digital_out, c.extruder_analog_out
    min_t = 1.0 / c.servo_rate
    if sampling in ("dense", "adaptive"):
        idx = np.arange(len(plan.q)) if sampling == "dense" else adaptive_samples(plan, tol)
        qs = plan.q[idx]
        durs = np.diff(plan.times[idx])
        # extruder state at each sample: the latest event at or before it
        ev = np.searchsorted(plan.event_index, idx[:-1], side="right") - 1
        on = np.where(ev >= 0, plan.event_on[np.maximum(ev, 0)], False)
        lvl = np.where(ev >= 0, plan.event_level[np.maximum(ev, 0)], 0.0)
    else:
        qs = plan.q_waypoints
        durs = np.diff(plan.waypoint_times)
        dE = np.diff(plan.extrusion)
        on = ~plan.travel[1:] & (dE > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(durs > 0, dE / durs, 0.0)
        step = c.extruder_rate_step
        lvl = np.where(
            on, np.clip(np.round(r / c.extruder_full_scale / step) * step, step, 1.0), 0.0
        )
    lines = [
        f"def {name}():",
        f"  # generated by curvelab: {plan.report['waypoints']} waypoints, "
        f"{plan.duration:.2f} s planned, {c.robot}",
        f"  set_standard_digital_out({do}, False)",
        f"  set_standard_analog_out({ao}, 0.0)",
        f"  movej({_ur_list(qs[0])}, a={c.move_accel:.4f}, v={c.move_speed:.4f})",
    ]
    state = (False, 0.0)
    for i in range(len(durs)):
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
