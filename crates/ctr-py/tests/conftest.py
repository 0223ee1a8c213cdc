"""Shared fixtures of the Python tests of `ctr`."""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Optional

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


SCENARIOS = REPO / "config" / "scenarios"
CONTROLLERS = REPO / "config" / "controllers"

# A short version of the paper's linear scenario (1.5 s, 10 samples: 1.5 mm along the same
# diagonal at the same 1 mm/s), with the paper's NMPC settings; deterministic (the scenarios'
# default: the converged NMPC is not cut at its wall-clock deadline).
SHORT_SCENARIO = """
name = "short-linear"
description = "paper-linear, first 1.5 s"
robot = "{robot}"
mpc_settings = "short-mpc.toml"
start_q = [-0.330, -0.250, -0.120, 0.300, -0.200, 0.100]
sample_time_s = 0.15

[plant]
moduli_error = 0.10
seed = 1

[trajectory]
type = "linear"
to_m = [0.0015, 0.0015, 0.0015]
duration_s = 1.5
"""


@pytest.fixture(scope="session")
def short_scenario(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("scenario")
    (d / "short-mpc.toml").write_text((CONTROLLERS / "paper.toml").read_text())
    path = d / "short-linear.toml"
    path.write_text(SHORT_SCENARIO.format(robot=ROBOT_TOML.as_posix()))
    return path


def ctr_control_binary() -> Optional[Path]:
    """The `ctr-control` binary built from this tree: $CTR_CONTROL, else the newest of the
    release and debug builds in $CARGO_TARGET_DIR and ./target (`scripts/test` builds the
    debug one by `cargo test` before it runs pytest)."""
    if os.environ.get("CTR_CONTROL"):
        return Path(os.environ["CTR_CONTROL"])
    targets = {Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target")), REPO / "target"}
    found = [t / profile / "ctr-control" for t in targets for profile in ("release", "debug")
             if (t / profile / "ctr-control").is_file()]
    return max(found, key=lambda p: p.stat().st_mtime) if found else None
