"""The example scripts under examples/ run and produce what they promise."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ctr
from conftest import REPO

pytest.importorskip("matplotlib")


def test_workspace_map_example(tmp_path: Path, robot: ctr.Robot) -> None:
    script = REPO / "examples" / "workspace_map.py"
    res = subprocess.run([sys.executable, str(script), "--samples", "120", "--grid", "9",
                          "--output", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["samples"] == 120 and summary["converged"] == 120
    for name in ("workspace.png", "stability_map.png", "shapes.png"):
        assert (tmp_path / name).stat().st_size > 5000, name
    data = np.load(tmp_path / "workspace_map.npz")
    assert data["stability_map"].shape == (9, 9)
    # the saved results are the module's: recompute a few
    q = data["q"]
    np.testing.assert_array_equal(q, robot.sample_joints(120, seed=2020))
    for i in (0, 57, 119):
        sol = robot.solve(q[i])
        np.testing.assert_array_equal(data["tips"][i], sol.tip)
        assert data["stability"][i] == sol.stability
    betas = data["betas"]
    angles = data["angles"]
    row = robot.follow(np.array([[*betas, 0.0, angles[4], t] for t in angles]))
    np.testing.assert_array_equal(data["stability_map"][4], row.stability)
    assert summary["min_stability"] == pytest.approx(float(data["stability"].min()))


def test_paper_simulation_example(tmp_path: Path) -> None:
    """The paper's simulation figures (paper-linear and paper-circle, whole trajectories; NMPC,
    Jacobian, DLS): the NMPC tracks within the paper's figures and far ahead of both baselines,
    and the summaries are those of `ctr.simulate`."""
    script = REPO / "examples" / "paper_simulation.py"
    res = subprocess.run([sys.executable, str(script), "--output", str(tmp_path)],
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["quick"] is False
    samples = {"paper-linear": 133, "paper-circle": 267}
    for name in ("paper-linear", "paper-circle"):
        assert (tmp_path / f"{name}.png").stat().st_size > 20000, name
        runs = out["summaries"][name]
        assert [r["controller"] for r in runs] == ["mpc-k5", "jacobian", "dls"]
        assert all(r["samples"] == samples[name] for r in runs), [r["samples"] for r in runs]
        assert json.loads((tmp_path / f"{name}.json").read_text()) == runs
        mpc, jac, dls = runs
        assert (mpc["violations"], mpc["snaps"], mpc["holds"]) == (0, 0, 0), mpc
        assert mpc["e_u_max"] <= 5e-4, mpc
        for b in (jac, dls):
            assert b["rmse_mm"] > 5.0 * mpc["rmse_mm"], (b, mpc)
    # the paper's figures: NMPC mean error <= 0.08 mm on the line, RMSE <= 0.5 mm on the circle
    assert out["summaries"]["paper-linear"][0]["mean_error_mm"] <= 0.08
    assert out["summaries"]["paper-circle"][0]["rmse_mm"] <= 0.5
    # the Jacobian run of the line, again through the module
    again = ctr.simulate(REPO / "config" / "scenarios" / "paper-linear.toml",
                         controller="jacobian").summary
    ours = out["summaries"]["paper-linear"][1]
    for k in ("mean_error_mm", "max_error_mm", "rmse_u", "violations", "snaps"):
        assert again[k] == pytest.approx(ours[k], rel=1e-12), k


def test_gym_reach_example() -> None:
    """The controllers as policies in ctr/Reach-v0: the NMPC with its stability margin reaches
    at least 95% of 40 sampled goals within 1 mm; every policy meets the same goals."""
    pytest.importorskip("gymnasium")
    script = REPO / "examples" / "gym_reach.py"
    res = subprocess.run([sys.executable, str(script), "--episodes", "40"],
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["episodes"] == 40 and out["tolerance_m"] == 1e-3
    assert out["mpc-stable"]["success_rate"] >= 0.95, out["mpc-stable"]
    for name in ("mpc-stable", "mpc", "jacobian"):
        r = out[name]
        assert 0.0 <= r["success_rate"] <= 1.0 and r["snaps"] <= 40 * (1 - r["success_rate"]) + 1e-9
    # the NMPC is ahead of the resolved-rate baseline on the same goals
    assert out["mpc-stable"]["success_rate"] > out["jacobian"]["success_rate"]
