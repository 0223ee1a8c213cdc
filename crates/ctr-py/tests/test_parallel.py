"""The batch calls run their rows in parallel (`threads`): the results are in row order and the
same, bit for bit, for every thread count; an error names the first failing row, as row after
row would; bad `threads` values are refused. `Solution.follow` follows however far the step."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import ctr

THREADS = (2, 3, None)
BATCH_ARRAYS = ("q", "psi", "tip", "rotation", "residual", "stability", "energy", "converged",
                "snapped", "snaps", "snap_indices")


def assert_same_batch(a: ctr.SolutionBatch, b: ctr.SolutionBatch, what: str) -> None:
    assert len(a) == len(b), what
    for name in BATCH_ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), f"{what}: {name}")
    assert a.status == b.status, what
    assert [s.start for s in a] == [s.start for s in b], what
    for s, t in zip(a, b):
        np.testing.assert_array_equal(s.wrench, t.wrench, what)


def loads(m: int) -> np.ndarray:
    """Tip wrenches on some rows: forces up to 0.1 N on every fifth, a moment on every seventh."""
    w = np.zeros((m, 6))
    w[::5, 0] = np.linspace(0.0, 0.1, len(w[::5]))
    w[::5, 2] = -0.02
    w[::7, 4] = 0.002
    return w


def test_solve_batch_is_the_same_for_every_thread_count(robot: ctr.Robot) -> None:
    q = robot.sample_joints(300, seed=41)
    one = robot.solve_batch(q, threads=1)
    assert one.converged.mean() > 0.9
    psi0 = one.psi + 0.01
    cases: list[tuple[str, dict[str, Any]]] = [
        ("cold", {}), ("loaded", {"wrench": loads(300)}), ("one load", {"wrench": loads(1)[0]}),
        ("warm", {"psi0": psi0}),
    ]
    for what, kwargs in cases:
        ref = robot.solve_batch(q, threads=1, **kwargs)
        for threads in THREADS:
            assert_same_batch(ref, robot.solve_batch(q, threads=threads, **kwargs),
                              f"{what}, threads={threads}")
    # and one thread is the loop over single solves
    w = loads(300)
    for i in (0, 5, 7, 299):
        s = robot.solve(q[i], wrench=w[i])
        np.testing.assert_array_equal(robot.solve_batch(q, wrench=w, threads=2).tip[i], s.tip)


def test_ivp_jacobian_and_compliance_batches_are_the_same_for_every_thread_count(
    robot: ctr.Robot,
) -> None:
    q = robot.sample_joints(300, seed=42)
    psi = robot.solve_batch(q).psi
    w = [0.02, 0.0, -0.01, 0.0, 0.0, 0.0]
    ivp = robot.solve_ivp_batch(q, psi, threads=1)
    jac = robot.jacobian_batch(q, threads=1)
    jac_w = robot.jacobian_batch(q, wrench=w, threads=1)
    comp = robot.compliance_batch(q, threads=1)
    for threads in THREADS:
        other = robot.solve_ivp_batch(q, psi, threads=threads)
        assert len(other) == len(ivp)
        for name in ("tip", "rotation", "residual", "energy"):
            np.testing.assert_array_equal(getattr(other, name), getattr(ivp, name), name)
        np.testing.assert_array_equal(robot.jacobian_batch(q, threads=threads), jac)
        np.testing.assert_array_equal(robot.jacobian_batch(q, wrench=w, threads=threads), jac_w)
        np.testing.assert_array_equal(robot.compliance_batch(q, threads=threads), comp)
    np.testing.assert_array_equal(jac[17], robot.jacobian(q[17]))
    np.testing.assert_array_equal(comp[123], robot.compliance(q[123]))


def test_empty_batches_on_every_thread_count(robot: ctr.Robot) -> None:
    empty = np.zeros((0, 6))
    for threads in (1, 2, None):
        assert len(robot.solve_batch(empty, threads=threads)) == 0
        assert len(robot.solve_ivp_batch(empty, np.zeros((0, 3)), threads=threads)) == 0
        assert robot.jacobian_batch(empty, threads=threads).shape == (0, 3, 6)
        assert robot.compliance_batch(empty, threads=threads).shape == (0, 3, 3)


def test_the_first_failing_row_is_reported(robot: ctr.Robot) -> None:
    """Rows 57 and 201 are not valid configurations (tube 1's base ahead of tube 2's): every
    thread count reports row 57, as the loop over the rows would."""
    q = robot.sample_joints(300, seed=43)
    for bad in (57, 201):
        q[bad, 0] = q[bad, 1] + 0.01
    for threads in (1, *THREADS):
        with pytest.raises(ctr.InvalidJointError) as e:
            robot.solve_batch(q, threads=threads)
        assert e.value.row == 57, threads
        with pytest.raises(ctr.InvalidJointError) as e:
            robot.jacobian_batch(q, threads=threads)
        assert e.value.row == 57, threads
        with pytest.raises(ctr.InvalidJointError) as e:
            robot.solve_ivp_batch(q, np.zeros((300, 3)), threads=threads)
        assert e.value.row == 57, threads


def unreachable_tolerance(robot: ctr.Robot) -> tuple[ctr.Robot, np.ndarray, np.ndarray]:
    """The robot with a BVP tolerance below the rounding error (5e-16 1/m; at 1e-15 Newton's
    final steps reach it on every row), 120 random rows and the rows it leaves unconverged
    (found row after row)."""
    strict = robot.with_settings({"bvp_tolerance": 5e-16})
    q = robot.sample_joints(120, seed=44)
    failed = np.flatnonzero(~strict.solve_batch(q, threads=1).converged)
    assert len(failed) >= 2, f"this test needs unconverged rows: {failed}"
    return strict, q, failed


def test_the_first_unconverged_row_is_reported(robot: ctr.Robot) -> None:
    """The Jacobian and the compliance batches name the first unconverged row for every thread
    count, as row after row would."""
    strict, q, failed = unreachable_tolerance(robot)
    for threads in (1, *THREADS):
        for call in (strict.jacobian_batch, strict.compliance_batch):
            with pytest.raises(ctr.ConvergenceError) as e:
                call(q, threads=threads)
            assert e.value.row == failed[0], (call, threads)
            assert str(e.value).startswith(f"row {failed[0]}:")


@pytest.mark.parametrize("call", ["solve_batch", "solve_ivp_batch", "jacobian_batch",
                                  "compliance_batch"])
def test_bad_thread_counts_are_refused(robot: ctr.Robot, call: str) -> None:
    q = robot.sample_joints(3, seed=45)
    args: tuple[Any, ...] = (q, np.zeros((3, 3))) if call == "solve_ivp_batch" else (q,)
    fn = getattr(robot, call)
    for bad in (0, -1, 1025, 2**70, np.int64(0)):
        with pytest.raises(ValueError, match=r"`threads`: expected None \(one thread per core\) "
                                             r"or an integer from 1 to 1024, got"):
            fn(*args, threads=bad)
    for bad in ("2", 2.0, True, [2]):
        with pytest.raises(TypeError, match=r"`threads`: expected None .* from 1 to 1024"):
            fn(*args, threads=bad)
    # accepted: None, ints and numpy ints, and the largest count
    for good in (None, 1, np.int64(2), 1024):
        fn(*args, threads=good)


def test_threads_is_keyword_only(robot: ctr.Robot) -> None:
    q = robot.sample_joints(2, seed=46)
    with pytest.raises(TypeError):
        robot.solve_batch(q, None, None, 2)  # type: ignore[misc]


def test_solution_follow_follows_a_far_step(robot: ctr.Robot) -> None:
    """`sol.follow(q)` follows the branch however far `q` is, while `Robot.follow` solves a row
    beyond `PATH_STEP` (here 2 rad of tube 3) cold, as `ctr-control fk` does."""
    q0 = np.array([-0.25, -0.2, -0.1, 0.3, -0.5, 1.0])
    q1 = q0 + [0.0, 0.0, 0.0, 0.0, 0.0, 2.0]
    sol = robot.solve(q0)
    far = sol.follow(q1)
    assert far.start == "continuation" and far.converged
    path = robot.follow(np.array([q0, q1]))
    assert path[1].start != "continuation"
    np.testing.assert_array_equal(path[1].tip, robot.solve(q1).tip)
    # a near step: the same from either
    q2 = q0 + [0.0, 0.0, 0.0, 0.0, 0.0, 0.1]
    np.testing.assert_array_equal(sol.follow(q2).tip, robot.follow(np.array([q0, q2]))[1].tip)
    # from an unconverged solution there is no branch: a cold solve
    strict, q, failed = unreachable_tolerance(robot)
    stuck = strict.solve(q[failed[0]])
    assert not stuck.converged
    near = stuck.q + [0.0, 0.0, 0.0, 0.0, 0.0, 0.1]
    np.testing.assert_array_equal(stuck.follow(near).tip, strict.solve(near).tip)
    assert stuck.follow(near).start != "continuation"
