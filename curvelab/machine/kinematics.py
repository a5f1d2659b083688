"""UR5 / UR5e kinematics and the frames of a workpiece-held print (paper §4.1).

Contract: plain functions over arrays. Forward kinematics, all eight analytic inverse-kinematics
branches, the geometric Jacobian and the three singularity margins of a UR arm from its
published DH table (standard convention ``T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``); the
rotations and poses that put a toolpath point on the fixed nozzle:

    R_BW = Rot(u_N, psi) @ Align(n -> u_N),   t_BW = p_N - R_BW @ p,   T_BF = T_BW @ inv(T_FW)

Inputs: joint angles ``q (..., 6)`` rad; poses ``(..., 4, 4)`` mm; toolpath points ``(..., 3)``
mm in the plate frame W and unit nozzle directions ``(..., 3)``; a
:class:`~curvelab.machine.cell.Cell` for the nozzle and the plate-on-flange transform.
Lengths are mm, angles rad.
"""

from __future__ import annotations

import numpy as np

from curvelab.errors import InputError
from curvelab.machine.cell import Cell

__all__ = [
    "DH",
    "ALPHA",
    "BRANCH_NAMES",
    "dh_table",
    "fk",
    "fk_frames",
    "jacobian",
    "ik",
    "ik_branch",
    "wrap_angle",
    "singularity_margins",
    "axis_rotation",
    "align_rotation",
    "workpiece_poses",
    "flange_poses",
    "constraint_errors",
    "point_under_nozzle",
    "plate_transform",
]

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


def wrap_angle(x):
    """Angles wrapped to [-pi, pi), same shape as ``x``."""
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
    q = wrap_angle(np.stack([q1, q2, q3, q4, q5, q6], axis=-1))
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


def point_under_nozzle(q, cell: Cell) -> np.ndarray:
    """The plate-frame point (..., 3), mm, that sits on the nozzle tip at joints ``q (..., 6)``.

    ``inv(T_BF(q) T_FW) p_N``: where the tip touches the part. Equal to the toolpath point
    wherever the constraints of :func:`workpiece_poses` hold.
    """
    T = fk(q, cell.robot) @ cell.T_FW
    return np.einsum("...ji,...j->...i", T[..., :3, :3], cell.p_N - T[..., :3, 3])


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
