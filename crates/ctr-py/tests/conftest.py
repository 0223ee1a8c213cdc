"""Shared fixtures of the Python tests of `ctr`."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

import ctr

REPO = Path(__file__).resolve().parents[3]
DATA = Path(__file__).resolve().parent / "data"
ROBOT_TOML = REPO / "config" / "robots" / "khadem2020.toml"
# a valid configuration of the Table I robot, used across the tests (as in the Rust docs)
Q0 = np.array([-0.25, -0.2, -0.1, 0.3, -0.5, 1.0])


@pytest.fixture(scope="session")
def robot() -> ctr.Robot:
    return ctr.Robot.from_toml(ROBOT_TOML)


@pytest.fixture(scope="session")
def q0() -> np.ndarray:
    return Q0.copy()


def read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a CSV file."""
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], [r for r in rows[1:] if r]
