"""The controllers: `ctr.Mpc`, `ctr.JacobianController`, `ctr.DlsController` (one step at a
time, as a control loop calls them)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

import ctr
from conftest import CONTROLLERS

Q = np.array([-0.330, -0.250, -0.120, 0.300, -0.200, 0.100])


def reference(robot: ctr.Robot, rows: int, step_m: float = 2e-4) -> np.ndarray:
    """A reference moving from the tip at Q along the diagonal."""
    tip = robot.solve(Q).tip
    return tip + step_m * np.arange(rows)[:, None] * np.ones(3)


def test_mpc_step_returns_command_plan_and_status(robot: ctr.Robot) -> None:
    mpc = ctr.Mpc(robot)
    assert (mpc.horizon, mpc.sample_time, mpc.name) == (5, 0.15, "mpc-k5")
    assert mpc.settings["mode"] == "converged" and mpc.robot == robot
    tip = robot.solve(Q).tip
    st = mpc.step(Q, tip, reference(robot, 6))
    assert isinstance(st, ctr.ControlStep)
    assert st.command.shape == (6,) and st.command.dtype == np.float64
    assert st.status in ("converged", "max_iterations", "deadline", "no_progress")
    assert st.hold_reason is None
    assert st.iterations >= 1 and st.qp_iterations >= 1
    assert st.kkt_residual >= 0 and st.bc_residual >= 0 and st.compute_time_s > 0
    assert st.plan_q is not None and st.plan_psi is not None and st.predicted_tip is not None
    assert st.plan_q.shape == (5, 6) and st.plan_psi.shape == (5, 3)
    assert st.predicted_tip.shape == (5, 3)
    np.testing.assert_array_equal(st.plan_q[0], st.command)
    # the plan moves towards the reference and keeps the kinematic ordering
    for q in st.plan_q:
        robot.check_joints(q)
    assert not np.array_equal(st.command, Q)
    np.testing.assert_allclose(mpc.disturbance, np.zeros(3), atol=1e-12)
    # the next sample: prepare, then feed back the new state
    mpc.prepare()
    sol = robot.solve(st.command)
    st2 = mpc.step(st.command, sol.tip, reference(robot, 6) + 2e-4)
    assert st2.status != "hold"
    mpc.reset()
    assert mpc.step(Q, tip, reference(robot, 6)).status != "hold"
    assert "mpc-k5" in repr(mpc) and "ControlStep(" in repr(st)


def test_mpc_realtime_deadline_is_optional(robot: ctr.Robot) -> None:
    # a deadline no step can meet: in real time (the default) every step that has not
    # converged after one iteration is cut; without it the SQP iterates as far as it needs
    settings = {"deadline_s": 1e-7, "max_iterations": 20}
    rt = ctr.Mpc(robot, settings)
    free = ctr.Mpc(robot, settings, realtime=False)
    assert rt.realtime and not free.realtime
    tip = robot.solve(Q).tip
    ref = reference(robot, 6, step_m=1e-3)
    a, b = rt.step(Q, tip, ref), free.step(Q, tip, ref)
    assert (a.status, a.iterations) == ("deadline", 1), a
    assert b.status == "converged" and b.iterations > 1, b
    again = ctr.Mpc(robot, settings, realtime=False).step(Q, tip, ref)
    np.testing.assert_array_equal(again.command, b.command)


def test_mpc_settings_from_dict_and_toml(robot: ctr.Robot, tmp_path: Path) -> None:
    mpc = ctr.Mpc(robot, {"horizon": 3, "mode": "rti"})
    assert mpc.horizon == 3 and mpc.settings["mode"] == "rti"
    assert mpc.settings["sample_time_s"] == 0.15  # the other fields keep their defaults
    st = mpc.step(Q, robot.solve(Q).tip, reference(robot, 4))
    assert st.status == "iterated" and st.iterations == 1
    paper = ctr.Mpc(robot, CONTROLLERS / "paper.toml")
    assert paper.settings["deadline_s"] == 0.1 and paper.horizon == 5
    assert ctr.Mpc(robot, str(CONTROLLERS / "paper.toml")).horizon == 5
    path = tmp_path / "m.toml"
    path.write_text("horizon = 4\nstability_margin = 0.2\n")
    m = ctr.Mpc(robot, path)
    assert (m.horizon, m.name) == (4, "mpc-k4-stable")


def test_baselines(robot: ctr.Robot, tmp_path: Path) -> None:
    jac = ctr.JacobianController(robot)
    dls = ctr.DlsController(robot)
    assert (jac.name, dls.name, jac.horizon, dls.horizon) == ("jacobian", "dls", 1, 1)
    assert dls.settings["damping"] == 0.45 and dls.settings["law"] == "damped-least-squares"
    assert jac.settings["law"] == "pseudo-inverse" and jac.sample_time == 0.15
    tip = robot.solve(Q).tip
    ref = reference(robot, 2)
    a, b = jac.step(Q, tip, ref), dls.step(Q, tip, ref)
    for st in (a, b):
        assert st.status in ("ok", "clipped") and st.command.shape == (6,)
        assert st.plan_q is None and st.plan_psi is None and st.predicted_tip is None
        assert st.iterations == 0 and st.bc_residual < 1e-6
    assert not np.allclose(a.command, b.command)
    # the resolved-rate law: J dq = Ts (xdot + Kp (x_d - x)) for the pseudo-inverse
    j = robot.jacobian(Q)
    v = (ref[1] - ref[0]) / 0.15
    np.testing.assert_allclose(j @ (a.command - Q), 0.15 * v, rtol=1e-6, atol=1e-12)
    jac.prepare()
    jac.reset()
    # settings: dict over the defaults, TOML over the DLS defaults
    assert ctr.JacobianController(robot, {"gain_1_s": 3.0}).settings["gain_1_s"] == 3.0
    path = tmp_path / "d.toml"
    path.write_text("gain_1_s = 1.0\n")
    d = ctr.DlsController(robot, path)
    assert d.settings["gain_1_s"] == 1.0 and d.settings["law"] == "damped-least-squares"
    assert "DlsController(" in repr(d)


def test_controller_errors(robot: ctr.Robot, tmp_path: Path) -> None:
    mpc = ctr.Mpc(robot)
    tip = robot.solve(Q).tip
    ref = reference(robot, 6)
    with pytest.raises(ValueError, match=r"`reference`: expected a float64 array of shape \(6, 3\), got shape \(5, 3\)"):
        mpc.step(Q, tip, ref[:5])
    with pytest.raises(ValueError, match=r"`q_meas`.*\(6,\)"):
        mpc.step(Q[:5], tip, ref)
    with pytest.raises(ValueError, match=r"`x_meas`.*\(3,\)"):
        mpc.step(Q, tip[:2], ref)
    with pytest.raises(TypeError, match="`x_meas`"):
        mpc.step(Q, ["a", "b", "c"], ref)
    bad = Q.copy()
    bad[2] = np.nan
    with pytest.raises(ctr.NotFiniteError) as e:
        mpc.step(bad, tip, ref)
    assert (e.value.argument, e.value.index) == ("q_meas", 2)
    r = ref.copy()
    r[3, 1] = np.inf
    with pytest.raises(ctr.NotFiniteError) as e:
        mpc.step(Q, tip, r)
    assert (e.value.argument, e.value.index) == ("reference", (3, 1))
    assert "reference[3][1]" in str(e.value)
    with pytest.raises(ctr.InvalidJointError):
        mpc.step(np.array([-0.1, -0.2, -0.3, 0, 0, 0]), tip, ref)
    with pytest.raises(ctr.ConfigError, match="horizon") as c:
        ctr.Mpc(robot, {"horizon": 1})
    assert c.value.field == "horizon" and c.value.value == "1" and c.value.source == "mpc"
    with pytest.raises(ctr.ConfigError, match="horizonn"):
        ctr.Mpc(robot, {"horizonn": 3})
    with pytest.raises(ctr.ConfigError, match="mode"):
        ctr.Mpc(robot, {"mode": "fast"})
    with pytest.raises(ctr.ConfigError, match="cannot read"):
        ctr.Mpc(robot, tmp_path / "missing.toml")
    path = tmp_path / "bad.toml"
    path.write_text("horizon = 5\nhorizon = 6\n")
    with pytest.raises(ctr.ConfigError, match="line 2") as c:
        ctr.Mpc(robot, path)
    assert c.value.source == str(path)
    with pytest.raises(TypeError, match="`settings`"):
        ctr.Mpc(robot, 5)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        ctr.Mpc("robot")  # type: ignore[arg-type]
    with pytest.raises(ctr.ConfigError, match="law"):
        ctr.DlsController(robot, {"law": "pseudo-inverse"})
    with pytest.raises(ctr.ConfigError, match="law"):
        ctr.JacobianController(robot, {"law": "damped-least-squares"})
    with pytest.raises(ctr.ConfigError, match="damping") as c:
        ctr.DlsController(robot, {"damping": 0.0})
    assert c.value.field == "damping"
    path.write_text("\ngain = 2.0\n")
    with pytest.raises(ctr.ConfigError, match="line 2"):
        ctr.JacobianController(robot, path)
    jac = ctr.JacobianController(robot)
    with pytest.raises(ValueError, match=r"`reference`.*\(2, 3\)"):
        jac.step(Q, tip, ref)


def test_step_releases_the_gil(robot: ctr.Robot) -> None:
    """While one thread is stepping a controller, the main thread keeps running Python code
    (if `step` held the GIL, the main thread could wake only between the steps)."""
    mpc = ctr.Mpc(robot)
    tip = robot.solve(Q).tip
    ref = reference(robot, 6, step_m=1e-3)
    done = threading.Event()

    def work() -> None:
        # at least 8 steps and 0.2 s (every step a cold one: BVP from scratch, QP set-up)
        t_start, k = time.perf_counter(), 0
        while k < 8 or time.perf_counter() - t_start < 0.2:
            mpc.reset()
            mpc.step(Q, tip, ref)
            k += 1
        done.set()

    t = threading.Thread(target=work)
    t0 = time.perf_counter()
    t.start()
    ticks = 0
    while not done.is_set():
        ticks += 1
        time.sleep(0.0005)
    t.join()
    elapsed = time.perf_counter() - t0
    assert elapsed > 0.05, f"workload too small to tell ({elapsed:.3f} s)"
    assert ticks > 0.2 * elapsed / 0.0005, (ticks, elapsed)
