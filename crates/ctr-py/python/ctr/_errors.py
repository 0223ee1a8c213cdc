"""The exception hierarchy of ``ctr``.

Every error of the Rust crates (model, calibration, controllers, simulator) is raised as a
subclass of :class:`CtrError`, with the Rust message and the error's data as attributes
(``None`` where not applicable). ``row`` is the 0-based row of a batch, path or data array the
error occurred in.
"""

from __future__ import annotations

from typing import Optional, Tuple, Union


class CtrError(Exception):
    """Base class of every error raised by the ctr model."""

    row: Optional[int] = None

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class ConfigError(CtrError):
    """A robot description, scenario or settings (model, controller, calibration) could not be
    read, parsed or validated. ``source``: the file or section, ``field``: the offending field,
    ``value``: its value (a number, or the text of the value for controller and calibration
    settings)."""

    source: Optional[str] = None
    field: Optional[str] = None
    tube: Optional[int] = None
    value: Union[float, str, None] = None


class InvalidJointError(CtrError, ValueError):
    """A joint configuration breaks the kinematic ordering of the tubes."""

    constraint: Optional[str] = None
    violation: Optional[float] = None


class JointLimitError(InvalidJointError):
    """A joint configuration (kinematically valid) breaks a joint limit of the robot's
    actuation unit. ``limit``: the ``[limits]`` field (``min_base_m``, ``entry_margin_m``,
    ``collar_gap_m``, ``tip_gap_m``, ``rotation_range_rad``); ``tube``: the 1-based tube (the
    inner tube of a pair; None for the entry margin); ``value``: the limited quantity (m or
    rad); ``bound``: its bound; ``violation``: by how much (> 0); ``constraint``: the sentence."""

    limit: Optional[str] = None
    tube: Optional[int] = None
    value: Optional[float] = None
    bound: Optional[float] = None


class NotFiniteError(CtrError, ValueError):
    """An input value is NaN or infinite. ``index``: its index in ``argument`` (a tuple for a
    2-D argument such as a controller's ``reference``)."""

    argument: Optional[str] = None
    index: Union[int, Tuple[int, ...], None] = None
    value: Optional[float] = None


class DimensionError(CtrError, ValueError):
    """An argument has the wrong length or shape for this robot: ``argument`` names it; for a
    vector length ``expected`` and ``actual``, for an array's shape ``expected_shape`` (text,
    e.g. ``"(M, 6)"``) and ``actual_shape`` (a tuple)."""

    argument: Optional[str] = None
    expected: Optional[int] = None
    actual: Optional[int] = None
    expected_shape: Optional[str] = None
    actual_shape: Optional[Tuple[int, ...]] = None


class ConvergenceError(CtrError, RuntimeError):
    """A solve did not converge where a converged solution is required (Jacobian, compliance),
    or the integration of the rod equations overflowed for finite inputs (``quantity``: what
    came out non-finite; no NaN result is returned)."""

    quantity: Optional[str] = None


class CalibrationDataError(CtrError, ValueError):
    """A row of calibration data is invalid: ``source`` (the file, or ``<data>``) and ``line``
    (1-based line of the file, header = 1; for data given in code, the 1-based
    measurement)."""

    source: Optional[str] = None
    line: Optional[int] = None


class CalibrationError(CtrError, RuntimeError):
    """The model has no equilibrium for a measured configuration (``label``, ``line``) at the
    initial parameters."""

    label: Optional[str] = None
    line: Optional[int] = None


class CalibrationWarning(UserWarning):
    """A calibration fit is not reliable (``Calibration.reliable`` is False): it did not
    converge, a free parameter is not identifiable or ended at a bound, or the residuals are far
    above the stated measurement noise. Issued once for each of the fit's ``warnings``."""


class InvalidStartError(CtrError, ValueError):
    """The start of a simulation scenario is not a valid, limit-respecting, stable robot
    state."""


class SolverError(CtrError, RuntimeError):
    """The QP solver refused the problem data (a bug in the controller, reported instead of a
    crash)."""


class OutputError(CtrError, OSError):
    """Writing an output file (simulation CSV or JSON) failed; ``path``: the file."""

    path: Optional[str] = None


__all__ = [
    "CtrError",
    "ConfigError",
    "InvalidJointError",
    "JointLimitError",
    "NotFiniteError",
    "DimensionError",
    "ConvergenceError",
    "CalibrationDataError",
    "CalibrationError",
    "CalibrationWarning",
    "InvalidStartError",
    "SolverError",
    "OutputError",
]
