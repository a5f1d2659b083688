"""UR kinematics: forward kinematics against the published tables, all-branch IK round trips,
the Jacobian determinant's factorisation, singularity margins, frame helpers."""

import numpy as np
import pytest

from curvelab.errors import InputError
from curvelab.machine.kinematics import (
    BRANCH_NAMES,
    align_rotation,
    axis_rotation,
    dh_table,
    fk,
    fk_frames,
    ik,
    ik_branch,
    jacobian,
    singularity_margins,
    wrap_angle,
)


def test_fk_ur5_at_zero_matches_published():
    # DESIGN.md / UR: UR5 at q = 0 puts the flange at (-0.81725, -0.19145, -0.00549) m
    T = fk(np.zeros(6), "UR5")
    np.testing.assert_allclose(
        T[:3, 3], [-817.25, -191.45, -5.49], atol=0.006
    )  # published to 0.01 mm
    # exact from the table: (a2 + a3, -(d4 + d6), d1 - d5)
    np.testing.assert_allclose(T[:3, 3], [-817.25, -191.45, 89.159 - 94.65], atol=1e-12)
    # flange axis at q = 0 points along -y of the base
    np.testing.assert_allclose(T[:3, 2], [0, -1, 0], atol=1e-15)


def test_fk_ur5e_at_zero_matches_table():
    T = fk(np.zeros(6), "UR5e")
    np.testing.assert_allclose(T[:3, 3], [-425 - 392.2, -(133.3 + 99.6), 162.5 - 99.7], atol=1e-12)


def test_fk_frames_last_is_flange_and_batches():
    rng = np.random.default_rng(1)
    q = rng.uniform(-np.pi, np.pi, (4, 3, 6))
    F = fk_frames(q)
    assert F.shape == (4, 3, 6, 4, 4)
    np.testing.assert_allclose(F[..., 5, :, :], fk(q), atol=1e-12)
    R = fk(q)[..., :3, :3]
    np.testing.assert_allclose(
        R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-13
    )


def test_unknown_robot_is_an_input_error():
    with pytest.raises(InputError, match="robot"):
        dh_table("UR10")


@pytest.mark.parametrize("robot", ["UR5", "UR5e"])
def test_ik_fk_round_trip_all_branches(robot):
    rng = np.random.default_rng(0)
    q = rng.uniform(-np.pi, np.pi, (3000, 6))
    T = fk(q, robot)
    Q, ok = ik(T, robot)
    assert Q.shape == (3000, 8, 6) and ok.shape == (3000, 8)
    # every solution that exists reproduces the pose
    err = np.abs(fk(Q[ok], robot) - np.repeat(T, 8, axis=0)[ok.ravel()]).max(axis=(-1, -2))
    assert err.max() < 1e-9  # mm; measured ~1e-12
    # the configuration we started from is one of the eight
    d = np.nanmin(np.abs(wrap_angle(Q - q[:, None])).max(-1), axis=1)
    assert np.percentile(d, 99) < 1e-9
    assert d.max() < 1e-6  # a few samples sit within 1e-6 of a singularity
    # a pose from FK has at least its own elbow-up/down pair; most have all eight
    assert ok.sum(axis=1).min() >= 2
    assert ok.all(axis=1).mean() > 0.5
    # branches are distinct where they exist
    i = np.flatnonzero(ok.all(axis=1))[0]
    assert len({tuple(np.round(s, 6)) for s in Q[i]}) == 8


def test_ik_branch_matches_ik_and_names():
    rng = np.random.default_rng(2)
    T = fk(rng.uniform(-np.pi, np.pi, (200, 6)))
    Q, ok = ik(T)
    b = rng.integers(0, 8, 200)
    q1, ok1 = ik_branch(T, b)
    np.testing.assert_array_equal(ok1, ok[np.arange(200), b])
    np.testing.assert_allclose(q1[ok1], Q[np.arange(200), b][ok1], atol=0)
    assert len(BRANCH_NAMES) == 8 and BRANCH_NAMES[0] == "shoulder+ wrist+ elbow+"


def test_ik_out_of_reach_has_no_solution():
    T = np.eye(4)
    T[:3, 3] = [2000.0, 0, 0]  # 2 m: beyond a UR5's 0.85 m
    Q, ok = ik(T)
    assert not ok.any() and np.isnan(Q).all()
    T[:3, 3] = [0.0, 50.0, 300.0]  # wrist point inside the shoulder cylinder |r| < d4
    assert not ik(T)[1].any()


def test_jacobian_determinant_factorises_into_margins():
    rng = np.random.default_rng(3)
    q = rng.uniform(-np.pi, np.pi, (500, 6))
    d, a, _ = dh_table()
    q2, q3, q4, q5 = q[:, 1], q[:, 2], q[:, 3], q[:, 4]
    expect = (
        a[1]
        * a[2]
        * np.sin(q3)
        * np.sin(q5)
        * (a[1] * np.cos(q2) + a[2] * np.cos(q2 + q3) + d[4] * np.sin(q2 + q3 + q4))
    )
    det = np.linalg.det(jacobian(q))
    np.testing.assert_allclose(det, expect, atol=1e-9 * np.abs(expect).max())
    m = singularity_margins(q)
    np.testing.assert_allclose(
        np.abs(det),
        np.abs(a[1] * a[2]) * m[:, 0] * m[:, 1] * m[:, 2] * (abs(a[1]) + abs(a[2])),
        rtol=1e-9,
    )


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(4)
    q = rng.uniform(-np.pi, np.pi, 6)
    J = jacobian(q)
    h = 1e-6
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        dp = (fk(q + dq)[:3, 3] - fk(q - dq)[:3, 3]) / (2 * h)
        np.testing.assert_allclose(J[:3, j], dp, atol=1e-5)


def test_singular_configurations_have_zero_margin():
    q = np.array([0.3, -1.2, 1.0, -0.5, 0.0, 0.2])  # q5 = 0: wrist
    assert singularity_margins(q)[0] < 1e-15
    q = np.array([0.3, -1.2, 0.0, -0.5, 1.0, 0.2])  # q3 = 0: elbow stretched
    assert singularity_margins(q)[1] < 1e-15
    # shoulder: the wrist point on the plane of the base and shoulder axes
    d, a, _ = dh_table()
    q2, q3 = -1.0, 1.4
    # choose q4 so that a2 c2 + a3 c23 + d5 s234 = 0
    s234 = -(a[1] * np.cos(q2) + a[2] * np.cos(q2 + q3)) / d[4]
    if abs(s234) <= 1:
        q4 = np.arcsin(s234) - q2 - q3
        q = np.array([0.0, q2, q3, q4, 1.0, 0.0])
        assert singularity_margins(q)[2] < 1e-12
        assert abs(np.linalg.det(jacobian(q))) < 1e-6
    # and a generic pose is well away from all three
    assert singularity_margins(np.array([0, -1.2, 1.3, -1.6, -1.57, 0])).min() > 0.3


def test_align_and_axis_rotation():
    rng = np.random.default_rng(5)
    n = rng.normal(size=(100, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    u = np.array([0.0, 0.0, 1.0])
    R = align_rotation(n, u)
    np.testing.assert_allclose(
        np.einsum("kij,kj->ki", R, n), np.broadcast_to(u, n.shape), atol=1e-14
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-13)
    # the smallest rotation: its axis is perpendicular to both
    Ra = align_rotation(np.array([-1e-17, 0.0, -1.0]), u)  # antiparallel
    np.testing.assert_allclose(Ra @ [0, 0, -1.0], u, atol=1e-14)
    np.testing.assert_allclose(align_rotation(u, u), np.eye(3), atol=1e-15)
    A = axis_rotation(u, np.pi / 2)
    np.testing.assert_allclose(A @ [1.0, 0, 0], [0, 1, 0], atol=1e-15)
