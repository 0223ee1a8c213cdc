"""Concentric tube robot kinematics, calibration, control and simulation (Khadem et al.,
T-RO 2020) from Rust, with numpy in and out.

Conventions (as the Rust crate ``ctr-model``): SI units; tube 1 is the innermost; joints
``q = [beta_1..beta_N, theta_1..theta_N]`` (m, rad); tip wrenches
``[fx, fy, fz, mx, my, mz]`` (N, N m) in the world frame (origin at the entry point, z along
the insertion axis). Arrays are float64.

Example: the paper's robot, one equilibrium, its tip Jacobian and one NMPC step toward a tip
1 mm away (``tests/test_doctests.py`` runs this):

>>> import numpy as np
>>> import ctr
>>> robot = ctr.Robot.khadem2020()
>>> q = [-0.25, -0.2, -0.1, 0.3, -0.5, 1.0]
>>> sol = robot.solve(q)
>>> sol.converged, sol.tip.shape
(True, (3,))
>>> robot.jacobian(q).shape  # d tip / d q, m per m or rad
(3, 6)
>>> mpc = ctr.Mpc(robot)
>>> reference = np.tile(sol.tip + [1e-3, 0.0, 0.0], (mpc.horizon + 1, 1))
>>> step = mpc.step(q, sol.tip, reference)
>>> step.status, step.command.shape  # within every joint and rate limit
('converged', (6,))
"""

from __future__ import annotations

import importlib
from types import ModuleType

from ._errors import (
    CalibrationDataError,
    CalibrationError,
    CalibrationWarning,
    ConfigError,
    ConvergenceError,
    CtrError,
    DimensionError,
    InvalidJointError,
    InvalidStartError,
    JointLimitError,
    NotFiniteError,
    OutputError,
    SolverError,
)
from ._ctr import (
    CALIBRATION_STATUSES,
    CONTROLLER_NAMES,
    MAX_TUBES,
    SOLVE_STATUSES,
    Backbone,
    Calibration,
    ControlStep,
    DlsController,
    IvpBatch,
    IvpResult,
    JacobianController,
    Mpc,
    Robot,
    SimResult,
    Solution,
    SolutionBatch,
    __version__,
    read_scenario,
    simulate,
    simulate_calibration_data,
)
from ._sweep import sweep

__all__ = [
    "CALIBRATION_STATUSES",
    "CONTROLLER_NAMES",
    "MAX_TUBES",
    "SOLVE_STATUSES",
    "Backbone",
    "Calibration",
    "CalibrationDataError",
    "CalibrationError",
    "CalibrationWarning",
    "ConfigError",
    "ControlStep",
    "ConvergenceError",
    "CtrError",
    "DimensionError",
    "DlsController",
    "InvalidJointError",
    "InvalidStartError",
    "IvpBatch",
    "IvpResult",
    "JacobianController",
    "JointLimitError",
    "Mpc",
    "NotFiniteError",
    "OutputError",
    "Robot",
    "SimResult",
    "Solution",
    "SolutionBatch",
    "SolverError",
    "__version__",
    "read_scenario",
    "simulate",
    "simulate_calibration_data",
    "sweep",
]


def __getattr__(name: str) -> ModuleType:
    # `ctr.plot` (matplotlib, an optional dependency) is imported on first use
    if name == "plot":
        return importlib.import_module(".plot", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
