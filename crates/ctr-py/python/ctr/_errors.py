"""The exception hierarchy of ``ctr``.

Every error of the Rust model is raised as a subclass of :class:`CtrError`, with the Rust
message and the error's data as attributes (``None`` where not applicable). ``row`` is the
0-based row of a batch or path the error occurred in.
"""

from __future__ import annotations

from typing import Optional


class CtrError(Exception):
    """Base class of every error raised by the ctr model."""

    row: Optional[int] = None

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class ConfigError(CtrError):
    """A robot description or model settings could not be read, parsed or validated."""

    source: Optional[str] = None
    field: Optional[str] = None
    tube: Optional[int] = None
    value: Optional[float] = None


class InvalidJointError(CtrError, ValueError):
    """A joint configuration breaks the kinematic ordering of the tubes."""

    constraint: Optional[str] = None
    violation: Optional[float] = None


class NotFiniteError(CtrError, ValueError):
    """An input value is NaN or infinite."""

    argument: Optional[str] = None
    index: Optional[int] = None
    value: Optional[float] = None


class DimensionError(CtrError, ValueError):
    """A vector argument has the wrong length for this robot."""

    argument: Optional[str] = None
    expected: Optional[int] = None
    actual: Optional[int] = None


class ConvergenceError(CtrError, RuntimeError):
    """A solve did not converge where a converged solution is required (Jacobian, compliance)."""


__all__ = [
    "CtrError",
    "ConfigError",
    "InvalidJointError",
    "NotFiniteError",
    "DimensionError",
    "ConvergenceError",
]
