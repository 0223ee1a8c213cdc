"""The tip's orientation (issue 21, point 7): the 6 x 2N pose Jacobian and the 6 x 6
compliance, in world ("spatial", the hybrid convention) and tip ("body") coordinates, checked
against finite differences of warm BVP solves, against the 3-D Jacobian and compliance they
extend, and between frames; batches equal the loops."""

from __future__ import annotations

import numpy as np
import pytest

import ctr


def skew_vector(a: np.ndarray) -> np.ndarray:
    """The w with [w]x = (a - a^T) / 2."""
    s = 0.5 * (a - a.T)
    return np.array([s[2, 1], s[0, 2], s[1, 0]])


def blockdiag(r: np.ndarray) -> np.ndarray:
    b = np.zeros((6, 6))
    b[:3, :3] = r
    b[3:, 3:] = r
    return b


def fd_twist(sol_plus: ctr.Solution, sol_minus: ctr.Solution, h: float) -> np.ndarray:
    """Central difference of (tip, rotation) as a world-frame twist (v, omega)."""
    dp = (sol_plus.tip - sol_minus.tip) / (2 * h)
    r = 0.5 * (sol_plus.rotation + sol_minus.rotation)
    dr = (sol_plus.rotation - sol_minus.rotation) / (2 * h)
    return np.concatenate([dp, skew_vector(dr @ r.T)])


@pytest.mark.parametrize("wrench", [None, [0.05, -0.08, 0.02, 0.002, 0.0, -0.001]])
def test_pose_jacobian_matches_finite_differences_in_both_frames(
        robot: ctr.Robot, wrench: list[float] | None) -> None:
    q = np.array([-0.25, -0.2, -0.1, 0.3, -0.5, 1.0])
    sol = robot.solve(q, wrench=wrench)
    assert sol.converged and sol.is_stable
    j = robot.pose_jacobian(q, wrench=wrench)
    assert j.shape == (6, 6) and np.isfinite(j).all()
    np.testing.assert_array_equal(j, sol.pose_jacobian())
    # rows 0..3 are the 3-D Jacobian
    np.testing.assert_allclose(j[:3], robot.jacobian(q, wrench=wrench), rtol=0, atol=1e-12)
    h = 1e-6
    for col in range(6):
        dq = np.zeros(6)
        dq[col] = h
        plus = robot.solve(q + dq, psi0=sol.psi, wrench=wrench)
        minus = robot.solve(q - dq, psi0=sol.psi, wrench=wrench)
        fd = fd_twist(plus, minus, h)
        assert np.abs(fd - j[:, col]).max() < 1e-5 * (1 + np.abs(fd).max()), (col, fd, j[:, col])
    # the body frame: the same twist in tip coordinates
    body = sol.pose_jacobian(frame="body")
    np.testing.assert_allclose(body, blockdiag(sol.rotation.T) @ j, rtol=0, atol=1e-7)
    assert np.abs(j[3:]).max() > 1.0  # rotations do move the tip frame


def test_pose_compliance_extends_the_compliance_and_matches_differences(
        robot: ctr.Robot) -> None:
    q = np.array([-0.25, -0.2, -0.1, 0.3, -0.5, 1.0])
    w0 = np.array([0.03, 0.02, -0.01, 0.0, 0.0, 0.0])
    sol = robot.solve(q, wrench=w0)
    c = robot.pose_compliance(q, wrench=w0)
    assert c.shape == (6, 6) and np.isfinite(c).all()
    np.testing.assert_allclose(c[:3, :3], robot.compliance(q, wrench=w0), rtol=1e-10, atol=1e-15)
    np.testing.assert_array_equal(c, sol.pose_compliance())
    for k, h in [(0, 1e-4), (4, 1e-6)]:  # a force and a moment column
        dw = np.zeros(6)
        dw[k] = h
        plus = robot.solve(q, psi0=sol.psi, wrench=w0 + dw)
        minus = robot.solve(q, psi0=sol.psi, wrench=w0 - dw)
        fd = fd_twist(plus, minus, h)
        assert np.abs(fd - c[:, k]).max() < 1e-4 * np.abs(fd).max(), (k, fd, c[:, k])
    # no tip moment: the compliance of an elastic rod under a dead load is symmetric (that of
    # the discrete model to its integration error: 3.9e-6 of the largest entry at the default
    # steps, 2e-14 with steps of at most 0.01 rad of bending)
    np.testing.assert_allclose(c, c.T, rtol=0, atol=1e-5 * np.abs(c).max())
    fine = robot.with_settings({"max_step_angle_rad": 0.01})
    cf = fine.pose_compliance(q, wrench=w0)
    np.testing.assert_allclose(cf, cf.T, rtol=0, atol=1e-11 * np.abs(cf).max())
    # with a tip moment it is not (a dead moment has no potential): C - C^T = C_w [M]x C_w^T
    wm = w0 + np.array([0.0, 0.0, 0.0, 0.004, -0.002, 0.001])
    cm = fine.pose_compliance(q, wrench=wm)
    m = wm[3:]
    mx = np.array([[0, -m[2], m[1]], [m[2], 0, -m[0]], [-m[1], m[0], 0]])
    cw = cm[:, 3:]
    np.testing.assert_allclose(cm - cm.T, cw @ mx @ cw.T, rtol=0, atol=1e-9 * np.abs(cm).max())
    assert np.abs(cm - cm.T).max() > 1e-3 * np.abs(cm).max()
    body = sol.pose_compliance(frame="body")
    b = blockdiag(sol.rotation.T)
    # to the integrator's loss of orthogonality of R (the frames are computed each from dR)
    np.testing.assert_allclose(body, b @ c @ b.T, rtol=0, atol=1e-6 * np.abs(c).max())


def test_pose_batches_equal_the_loops_and_bad_frames_are_named(robot: ctr.Robot) -> None:
    q = robot.sample_joints(4, seed=51)
    j = robot.pose_jacobian_batch(q, frame="body")
    c = robot.pose_compliance_batch(q)
    assert j.shape == (4, 6, 6) and c.shape == (4, 6, 6)
    for i in range(4):
        np.testing.assert_array_equal(j[i], robot.pose_jacobian(q[i], frame="body"))
        np.testing.assert_array_equal(c[i], robot.pose_compliance(q[i]))
    bad = q.copy()
    bad[2, 1] = bad[2, 0] - 0.01
    nan = robot.pose_jacobian_batch(bad, on_error="nan")
    assert np.isnan(nan[2]).all() and np.isfinite(nan[[0, 1, 3]]).all()
    with pytest.raises(ValueError, match=r'`frame`: expected "spatial" .* or "body"'):
        robot.pose_jacobian(q[0], frame="world")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="`frame`"):
        robot.solve(q[0]).pose_compliance(frame="tip")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="`frame`: expected \"spatial\" or \"body\", got int"):
        robot.pose_jacobian(q[0], frame=1)  # type: ignore[arg-type]
