"""Pickling of robots and solutions, and `ctr.sweep` through thread pools, process pools and a
real `dask.distributed.LocalCluster`."""

from __future__ import annotations

import pickle
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import ctr
from conftest import DATA, REPO
from ctr._sweep import expand_grid

Q_BASE = np.array([-0.25, -0.2, -0.1, 0.3, -0.5, 1.0])


def tip_at(robot: ctr.Robot, theta3: float, beta1: float = -0.25) -> np.ndarray:
    """A sweep function: the tip when tube 3 is turned to `theta3` (module level: picklable)."""
    q = Q_BASE.copy()
    q[0], q[5] = beta1, theta3
    return robot.solve(q).tip


def solution_at(robot: ctr.Robot, theta3: float) -> ctr.Solution:
    q = Q_BASE.copy()
    q[5] = theta3
    return robot.solve(q)


def perturbed_tip(robot: ctr.Robot, e_scale: float) -> float:
    """Monte-Carlo style: the tip height of a robot with scaled moduli under a tip force."""
    r = robot.with_scaled_moduli([e_scale] * 3, [1.0] * 3)
    return float(r.solve(Q_BASE, wrench=[0.02, 0, 0, 0, 0, 0]).tip[2])


def invalid(robot: ctr.Robot, beta3: float) -> np.ndarray:
    """Valid for beta3 <= 0, else `beta_3 <= 0` is violated."""
    return robot.solve([-0.1, -0.05, beta3, 0, 0, 0]).tip


def test_robot_pickles(robot: ctr.Robot) -> None:
    again = pickle.loads(pickle.dumps(robot))
    assert again == robot and hash(again) == hash(robot)
    custom = robot.with_settings({"bvp_tolerance": 1e-10})
    assert pickle.loads(pickle.dumps(custom)).settings["bvp_tolerance"] == 1e-10


def test_solution_pickles_with_every_field(robot: ctr.Robot) -> None:
    sols = [robot.solve(Q_BASE), robot.solve(Q_BASE, wrench=[0.01, 0.0, 0.02, 0.0, 0.0, 1e-4])]
    snapper = ctr.Robot.from_toml(DATA / "snapper.toml")
    path = np.array([[-0.1, -0.05, 0.0, t] for t in np.linspace(0, 2 * np.pi, 61)])
    followed = snapper.follow(path)
    sols.append(followed[int(followed.snap_indices[0])])
    for s in sols:
        p = pickle.loads(pickle.dumps(s))
        for name in ("q", "psi", "tip", "rotation", "residuals", "wrench"):
            np.testing.assert_array_equal(getattr(p, name), getattr(s, name), name)
        for name in ("residual", "converged", "status", "start", "stability", "stability_det",
                     "stability_min_singular_value", "energy", "iterations", "snaps", "loaded"):
            assert getattr(p, name) == getattr(s, name), name
        np.testing.assert_array_equal(p.jacobian(), s.jacobian())
    assert sols[2].status == "snapped" and sols[2].snaps >= 1


def test_expand_grid() -> None:
    assert expand_grid({"a": [1, 2], "b": ["x", "y"]}) == [
        {"a": 1, "b": "x"}, {"a": 1, "b": "y"}, {"a": 2, "b": "x"}, {"a": 2, "b": "y"}]
    assert expand_grid([{"a": 1}, {"a": 3, "b": 0}]) == [{"a": 1}, {"a": 3, "b": 0}]
    assert expand_grid({}) == [{}]
    with pytest.raises(TypeError, match=r"parameter_grid\['a'\]"):
        expand_grid({"a": 5})
    with pytest.raises(TypeError, match=r"parameter_grid\['a'\]"):
        expand_grid({"a": "abc"})
    with pytest.raises(TypeError, match=r"parameter_grid\[1\]"):
        expand_grid([{"a": 1}, 2])
    with pytest.raises(TypeError, match="parameter_grid"):
        expand_grid(3)  # type: ignore[arg-type]


def test_sweep_argument_checks(robot: ctr.Robot) -> None:
    with pytest.raises(TypeError, match="function"):
        ctr.sweep(3, {"a": [1]})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="chunksize"):
        ctr.sweep(tip_at, {"robot": [robot], "theta3": [0.0]}, chunksize=0)
    with pytest.raises(TypeError, match="executor"):
        ctr.sweep(tip_at, {"robot": [robot], "theta3": [0.0]}, executor="local")  # type: ignore[arg-type]
    assert ctr.sweep(tip_at, [], executor=ThreadPoolExecutor(1)) == []


def reference(robot: ctr.Robot, thetas: np.ndarray) -> np.ndarray:
    return np.array([tip_at(robot, t) for t in thetas])


def test_sweep_on_a_thread_pool(robot: ctr.Robot) -> None:
    thetas = np.linspace(-3, 3, 9)
    with ThreadPoolExecutor(max_workers=2) as pool:
        out = ctr.sweep(tip_at, {"robot": [robot], "theta3": thetas}, executor=pool, chunksize=4)
    np.testing.assert_array_equal(np.array(out), reference(robot, thetas))


def test_sweep_on_the_default_process_pool(robot: ctr.Robot) -> None:
    thetas = np.linspace(-3, 3, 6)
    out = ctr.sweep(solution_at, {"robot": [robot], "theta3": thetas}, max_workers=2)
    assert all(isinstance(s, ctr.Solution) for s in out)
    np.testing.assert_array_equal(np.array([s.tip for s in out]), reference(robot, thetas))
    # grid order: the last name varies fastest
    grid = {"robot": [robot], "beta1": [-0.25, -0.2], "theta3": [0.0, 1.0]}
    tips = ctr.sweep(tip_at, grid, max_workers=2, chunksize=3)
    np.testing.assert_array_equal(tips[1], tip_at(robot, 1.0, -0.25))
    np.testing.assert_array_equal(tips[2], tip_at(robot, 0.0, -0.2))


def test_sweep_reraises_the_first_error(robot: ctr.Robot) -> None:
    with pytest.raises(ctr.InvalidJointError, match="beta_3 <= 0"):
        ctr.sweep(invalid, {"robot": [robot], "beta3": [0.0, 0.01, 0.02]}, max_workers=2)


def test_sweep_on_a_dask_local_cluster(robot: ctr.Robot) -> None:
    distributed = pytest.importorskip("distributed")
    import cloudpickle

    import test_sweep

    # the workers are new processes: ship this test module's functions by value
    cloudpickle.register_pickle_by_value(test_sweep)
    try:
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                      host="127.0.0.1", dashboard_address=None) as cluster, \
                distributed.Client(cluster) as client:
            scales = [0.8, 0.9, 1.0, 1.1, 1.2]
            out = ctr.sweep(perturbed_tip, {"robot": [robot], "e_scale": scales}, executor=client)
            assert out == [perturbed_tip(robot, s) for s in scales]
            # softer tubes bend further under the same force: the tip height changes monotonically
            assert np.all(np.diff(out) != 0) and len(set(np.sign(np.diff(out)))) == 1
            thetas = np.linspace(-2, 2, 8)
            sols = ctr.sweep(solution_at, {"robot": [robot], "theta3": thetas},
                             executor=client.get_executor(), chunksize=3)
            np.testing.assert_array_equal(np.array([s.tip for s in sols]),
                                          reference(robot, thetas))
            with pytest.raises(ctr.InvalidJointError):
                ctr.sweep(invalid, {"robot": [robot], "beta3": [0.01]}, executor=client)
    finally:
        cloudpickle.unregister_pickle_by_value(test_sweep)


def test_sim_result_pickles_and_a_study_runs_on_a_process_pool() -> None:
    """Controller studies through `sweep`: a `SimResult` pickles with every series and its
    summary (process pools and Dask workers return them)."""
    scenario = REPO / "config" / "scenarios" / "paper-linear.toml"
    run = ctr.simulate(scenario, controller="dls")
    again = pickle.loads(pickle.dumps(run))
    assert isinstance(again, ctr.SimResult) and len(again) == len(run)
    for name in ("t", "desired", "actual", "measured", "q", "error", "iterations",
                 "kkt_residual", "bc_residual", "compute_time_s", "snapped", "violation",
                 "stability", "joint_bounds"):
        np.testing.assert_array_equal(getattr(again, name), getattr(run, name), err_msg=name)
    assert again.summary == run.summary and again.status == run.status
    assert again.sample_time == run.sample_time
    np.testing.assert_array_equal(again.start_q, run.start_q)
    with pytest.raises(ValueError, match="not the pickled state of a SimResult"):
        ctr._ctr._sim_result_from_state({"samples": 3})
    results = ctr.sweep(ctr.simulate, {"scenario": [scenario],
                                       "controller": ["jacobian", "dls"]}, max_workers=2)
    assert [r.controller for r in results] == ["jacobian", "dls"]
    assert results[1].summary["mean_error_mm"] == run.summary["mean_error_mm"]
