"""Typed use of every public name of `ctr`, checked by mypy --strict in test_typing.py.
Each annotation states what the stub promises; a wrong stub makes mypy fail."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
from numpy.typing import NDArray

import ctr
import ctr.plot

F64 = NDArray[np.float64]


def tip_of(robot: ctr.Robot, theta: float) -> F64:
    return robot.solve([-0.25, -0.2, -0.1, 0.0, 0.0, theta]).tip


def use_robot(path: str) -> None:
    robot: ctr.Robot = ctr.Robot.from_toml(path, settings={"bvp_tolerance": 1e-10})
    robot = ctr.Robot.from_toml_str(robot.to_toml(), "<text>")
    robot = ctr.Robot.from_dict(robot.config)
    robot = ctr.Robot.khadem2020().with_settings({"max_step_m": 0.05})
    robot = robot.with_scaled_moduli([1.0, 1.0, 1.0], np.ones(3))
    name: str = robot.name
    n: int = robot.n_tubes + robot.n_joints + ctr.MAX_TUBES
    limits: Dict[str, Any] = robot.limits
    tubes: List[Dict[str, Any]] = robot.tubes
    settings: Dict[str, Any] = robot.settings
    robot.check_joints(np.zeros(6))
    q: F64 = robot.sample_joints(10, seed=1)
    robot.check_limits(q[0])
    inside_one: bool = robot.within_limits([-0.25, -0.2, -0.1, 0.3, -0.5, 1.0])
    inside_rows = robot.within_limits(q)
    try:
        robot.check_limits([-0.45, -0.37, -0.30, 0.0, 0.0, 0.0])
    except ctr.JointLimitError as limit_error:
        broken: Optional[str] = limit_error.limit
        print(broken, limit_error.tube, limit_error.value, limit_error.bound,
              limit_error.violation, inside_one, inside_rows)
    print(name, n, limits, tubes, settings, ctr.__version__)

    sol: ctr.Solution = robot.solve(q[0], psi0=None, wrench=np.zeros(6))
    tip: F64 = sol.tip
    rotation: F64 = sol.rotation
    psi: F64 = sol.psi
    residual: float = sol.residual
    converged: bool = sol.converged and sol.is_stable and sol.loaded
    stability: float = sol.stability + sol.stability_det + sol.stability_min_singular_value
    energy: float = sol.energy
    counts: int = sol.iterations + sol.snaps
    status: str = sol.status + sol.start
    backbone: F64 = sol.backbone(1e-3)
    frames: ctr.Backbone = sol.frames(step=2e-3)
    s: F64 = frames.s
    along: F64 = frames.position + frames.torsion.sum() + frames.twist.sum()
    frame_rot: F64 = frames.rotation
    j: F64 = sol.jacobian()
    c: F64 = sol.compliance()
    moved: ctr.Solution = sol.follow(q[1], wrench=None)
    same: ctr.Robot = sol.robot
    print(tip, rotation, psi, residual, converged, stability, energy, counts, status,
          backbone, s, along, frame_rot, j, c, moved, same, len(frames), sol.q, sol.wrench,
          sol.residuals)

    ivp: ctr.IvpResult = robot.solve_ivp(q[0], psi)
    d: ctr.IvpResult = robot.ivp_derivatives(q[0], psi)
    dtip: Optional[F64] = d.dtip
    dres: Optional[F64] = d.dresidual
    e: float = ivp.energy
    print(ivp.tip, ivp.rotation, ivp.residual, dtip, dres, e)
    bb: ctr.Backbone = robot.backbone(q[0], psi, 1e-3)

    jac: F64 = robot.jacobian(q[0])
    comp: F64 = robot.compliance(q[0], wrench=[0.01, 0, 0, 0, 0, 0])
    eqs: List[ctr.Solution] = robot.equilibria(q[0], n_starts=4, psi_range=3.0)
    followed: ctr.SolutionBatch = robot.follow(q, start=sol)
    batch: ctr.SolutionBatch = robot.solve_batch(q, psi0=None, wrench=None)
    first: ctr.Solution = batch[0]
    for item in batch:
        print(item.tip)
    tips: F64 = batch.tip + followed.tip
    arrays: F64 = batch.q + batch.psi.sum() + batch.rotation.sum() + batch.residual.sum()
    more: F64 = batch.stability + batch.energy
    flags: NDArray[np.bool_] = batch.converged | batch.snapped
    snaps: NDArray[np.int64] = batch.snaps + followed.snap_indices.sum()
    statuses: Sequence[str] = batch.status
    ivps: ctr.IvpBatch = robot.solve_ivp_batch(q, batch.psi)
    jb: F64 = robot.jacobian_batch(q)
    cb: F64 = robot.compliance_batch(q)
    par: ctr.SolutionBatch = robot.solve_batch(q, threads=2)
    grid: ctr.SolutionBatch = robot.solve_batch(q, on_error="nan")
    part: ctr.SolutionBatch = grid[1:3]
    good: ctr.SolutionBatch = grid[grid.valid & grid.converged]
    picked: ctr.SolutionBatch = grid[[0, 2]]
    one: ctr.Solution = grid[np.int64(0)]
    reasons: List[Optional[BaseException]] = grid.errors
    table: Dict[str, Any] = grid.to_dict(flat=True)
    jn: F64 = robot.jacobian_batch(q, on_error="nan") + robot.compliance_batch(q, on_error="raise").sum()
    print(part, good, picked, one, reasons, table, jn, grid.wrench, grid.iterations)
    pj: F64 = robot.pose_jacobian(q[0], frame="body") + robot.pose_compliance(q[0]).sum()
    pb: F64 = robot.pose_jacobian_batch(q, frame="spatial") + robot.pose_compliance_batch(q).sum()
    ps: F64 = first.pose_jacobian("body") + first.pose_compliance().sum()
    print(pj, pb, ps)
    print(par.tip, robot.solve_ivp_batch(q, batch.psi, threads=None).tip,
          robot.jacobian_batch(q, threads=1), robot.compliance_batch(q, None, threads=2))
    print(bb, jac, comp, eqs, first, tips, arrays, more, flags, snaps, statuses, len(batch),
          batch.robot, ivps.tip, ivps.rotation, ivps.residual, ivps.energy, len(ivps), jb, cb)

    with ThreadPoolExecutor(2) as pool:
        tips_list: List[F64] = ctr.sweep(tip_of, {"robot": [robot], "theta": [0.0, 1.0]},
                                         executor=pool, chunksize=1)
    print(tips_list)
    ax = ctr.plot.plot_robot(sol, step=1e-3, frame=True)
    ctr.plot.plot_robots([sol, moved], ax=ax)
    ctr.plot.plot_tips(tips, batch.stability, ax=ax, label="stability")


def use_errors() -> None:
    try:
        ctr.Robot.khadem2020().solve([0.0] * 6)
    except ctr.InvalidJointError as e:
        constraint: Optional[str] = e.constraint
        violation: Optional[float] = e.violation
        row: Optional[int] = e.row
        print(constraint, violation, row)
    except ctr.ConfigError as e:
        print(e.field, e.tube, e.value, e.source)
    except ctr.NotFiniteError as e:
        print(e.argument, e.index, e.value)
    except ctr.DimensionError as e:
        print(e.argument, e.expected, e.actual)
    except ctr.CalibrationDataError as e:
        line: Optional[int] = e.line
        print(line, e.source)
    except ctr.CalibrationError as e:
        print(e.label, e.line)
    except ctr.OutputError as e:
        path: Optional[str] = e.path
        print(path)
    except (ctr.InvalidStartError, ctr.SolverError) as e:
        print(e.message)
    except (ctr.ConvergenceError, ctr.CtrError) as e:
        message: str = e.message
        print(message)
    try:
        ctr._ctr._raise_error("mpc.NotFinite")
    except ctr.NotFiniteError as e:
        index: Union[int, Tuple[int, ...], None] = e.index
        value: Union[float, str, None] = ctr.ConfigError("x").value
        print(index, value)


def use_controllers(robot: ctr.Robot, q: F64, x: F64) -> None:
    mpc = ctr.Mpc(robot, {"horizon": 5})
    mpc = ctr.Mpc(robot, "config/controllers/paper.toml")
    mpc = ctr.Mpc(robot)
    k: int = mpc.horizon
    ts: float = mpc.sample_time
    ref = np.tile(x, (k + 1, 1))
    step: ctr.ControlStep = mpc.step(q, x, ref)
    command: F64 = step.command
    status: str = step.status
    reason: Optional[str] = step.hold_reason
    counts: int = step.iterations + step.qp_iterations
    numbers: float = step.kkt_residual + step.bc_residual + step.compute_time_s
    plan: Optional[F64] = step.plan_q
    psi: Optional[F64] = step.plan_psi
    predicted: Optional[F64] = step.predicted_tip
    mpc.prepare()
    mpc.reset()
    d: F64 = mpc.disturbance
    settings: Dict[str, Any] = mpc.settings
    print(ts, command, status, reason, counts, numbers, plan, psi, predicted, d, settings,
          mpc.name, mpc.robot)
    baselines: List[Union[ctr.JacobianController, ctr.DlsController]] = [
        ctr.JacobianController(robot, {"gain_1_s": 2.0}), ctr.DlsController(robot, None)]
    for b in baselines:
        s2: ctr.ControlStep = b.step(q, x, ref[:2])
        b.prepare()
        b.reset()
        print(s2, b.name, b.horizon, b.sample_time, b.settings, b.robot)


def use_simulation(path: str) -> None:
    run: ctr.SimResult = ctr.simulate(path, controller="mpc", horizon=5, seed=1,
                                      stability_margin=None, mpc_settings={"mode": "rti"})
    scenario: Dict[str, Any] = ctr.read_scenario(path)
    run = ctr.simulate(scenario, controller="dls", base_dir=".")
    robot = ctr.Robot.khadem2020()
    rows = np.zeros((5, 4))
    rows[:, 0] = np.arange(5.0)
    run = ctr.simulate(path, controller=ctr.DlsController(robot), robot=robot,
                       plant=robot.to_toml(), trajectory=rows)
    run = ctr.simulate(path, trajectory=(rows[:, 0], rows[:, 1:]), plant=robot.config)
    run = ctr.simulate(path, controller=ctr.Mpc(robot), trajectory=lambda t: [0.0, 0.0, t],
                       duration_s=1.0)
    arrays: F64 = (run.t + run.error + run.kkt_residual + run.bc_residual + run.compute_time_s
                   + run.stability)
    xyz: F64 = run.desired + run.actual + run.measured
    joints: F64 = run.q + run.start_q + run.joint_bounds.sum()
    flags: NDArray[np.bool_] = run.snapped | run.violation
    iterations: NDArray[np.int64] = run.iterations
    statuses: List[str] = run.status
    summary: Dict[str, Any] = run.summary
    names: str = run.scenario + run.controller
    ts: float = run.sample_time
    run.write_csv("out.csv")
    run.write_json("out.json")
    print(arrays, xyz, joints, flags, iterations, statuses, summary, names, ts, len(run))
    ax = ctr.plot.plot_tracking(run, label="dls", color="C1", desired=True)
    ax2 = ctr.plot.plot_tracking_error(run)
    axes: List[Any] = ctr.plot.plot_joints(run, limits=True)
    fig: Any = ctr.plot.plot_simulation([run, run], title="x", labels=["a", "b"])
    labels: List[str] = ctr.plot.joint_names(6)
    print(ax, ax2, axes, fig, labels)


def use_calibration(robot: ctr.Robot, q: F64) -> None:
    data: Dict[str, Any] = ctr.simulate_calibration_data(
        robot, q, force=None, tip_noise_m=2e-4, backbone_points=3, backbone_noise_m=5e-4,
        base_frame={"position_m": [0.0, 0.0, 0.0]}, seed=1)
    fit: ctr.Calibration = robot.calibrate(data, free=["youngs_modulus[2]",
                                                       {"parameter": "curvature", "tube": 1}],
                                           settings={"max_iterations": 10})
    fit = robot.calibrate("data.csv", settings="settings.toml", skip_bad_rows=True)
    values: F64 = fit.values + fit.initial + fit.standard_errors + fit.confidence_intervals[:, 0]
    flags: NDArray[np.bool_] = fit.identifiable & ~fit.at_bound
    names: List[str] = fit.names
    params: List[Dict[str, Any]] = fit.parameters + fit.residuals + fit.rejected_rows
    errors: F64 = fit.tip_errors + fit.initial_tip_errors + fit.base_position_m
    rms: Optional[float] = fit.rms_tip_error_m or fit.initial_rms_tip_error_m
    bb: Optional[float] = fit.rms_backbone_m or fit.initial_rms_backbone_m
    stats: float = fit.residual_scale + fit.degrees_of_freedom + fit.iterations + fit.evaluations
    ident: Dict[str, Any] = fit.identifiability
    ok: bool = fit.is_identifiable
    warnings: List[str] = fit.warnings
    status: str = fit.status
    calibrated: ctr.Robot = fit.robot
    text: str = fit.robot_toml() + fit.report_toml()
    fit.write_toml("calibrated.toml")
    print(values, flags, names, params, errors, rms, bb, stats, ident, ok, warnings, status,
          calibrated, text, fit.base_rotation_rad)
