"""Concentric tube robot kinematics (Khadem et al., T-RO 2020) from Rust, with numpy in and out.

Conventions (as the Rust crate ``ctr-model``): SI units; tube 1 is the innermost; joints
``q = [beta_1..beta_N, theta_1..theta_N]`` (m, rad); tip wrenches
``[fx, fy, fz, mx, my, mz]`` (N, N m) in the world frame (origin at the entry point, z along
the insertion axis). Arrays are float64.

>>> import ctr
>>> robot = ctr.Robot.khadem2020()
>>> sol = robot.solve([-0.25, -0.2, -0.1, 0.3, -0.5, 1.0])
>>> sol.converged, sol.tip.shape
(True, (3,))
"""

from __future__ import annotations

from ._errors import (
    ConfigError,
    ConvergenceError,
    CtrError,
    DimensionError,
    InvalidJointError,
    NotFiniteError,
)
from ._ctr import (
    MAX_TUBES,
    Backbone,
    IvpBatch,
    IvpResult,
    Robot,
    Solution,
    SolutionBatch,
    __version__,
)
from ._sweep import sweep

__all__ = [
    "MAX_TUBES",
    "Backbone",
    "ConfigError",
    "ConvergenceError",
    "CtrError",
    "DimensionError",
    "InvalidJointError",
    "IvpBatch",
    "IvpResult",
    "NotFiniteError",
    "Robot",
    "Solution",
    "SolutionBatch",
    "__version__",
    "sweep",
]
