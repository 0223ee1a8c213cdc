"""`ctr.plot`: robot shapes in 3-D (matplotlib, Agg backend)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ctr

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import ctr.plot  # noqa: E402


def test_plot_robot_draws_each_tube_along_the_backbone(robot: ctr.Robot, q0: np.ndarray,
                                                       tmp_path: Path) -> None:
    sol = robot.solve(q0)
    ax = ctr.plot.plot_robot(sol, step=1e-3, frame=True)
    lines = ax.get_lines()
    tube_lines = [ln for ln in lines if ln.get_label().startswith("tube")]
    assert [ln.get_label() for ln in tube_lines] == [
        "tube 1 (inner)", "tube 2 (middle)", "tube 3 (outer)"]
    # the three parts together are the backbone, joined end to start
    bb = sol.backbone(1e-3)
    parts = [np.array(ln.get_data_3d()).T for ln in tube_lines]
    np.testing.assert_allclose(parts[2][0], bb[0], atol=1e-15)      # outer tube from the entry
    np.testing.assert_allclose(parts[0][-1], sol.tip, atol=1e-15)   # inner tube to the tip
    for a, b in zip(parts[::-1][:-1], parts[::-1][1:]):
        np.testing.assert_allclose(a[-1], b[0], atol=1e-15)
    assert sum(len(p) for p in parts) == len(bb) + 2
    # the outer tube's part ends where tube 3 ends (beta_3 + L_3 along s)
    s = sol.frames(1e-3).s
    end3 = q0[2] + robot.tubes[2]["length_m"]
    assert len(parts[2]) == int(np.sum(s <= end3 + 1e-12))
    # widths grow with the radius; the tip frame is three more lines
    widths = [ln.get_linewidth() for ln in tube_lines]
    assert widths[0] < widths[1] < widths[2]
    assert len(lines) == 6
    path = tmp_path / "robot.png"
    ax.figure.savefig(path)
    assert path.stat().st_size > 1000
    plt.close("all")


def test_plot_robot_from_robot_and_q_and_errors(robot: ctr.Robot, q0: np.ndarray) -> None:
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    assert ctr.plot.plot_robot(robot, q0, ax=ax) is ax
    with pytest.raises(TypeError, match="`q`"):
        ctr.plot.plot_robot(robot)
    with pytest.raises(TypeError, match="`solution`"):
        ctr.plot.plot_robot("robot")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="3-D axes"):
        ctr.plot.plot_robot(robot, q0, ax=plt.figure().add_subplot())  # type: ignore[arg-type]
    # a loaded solution draws its loaded backbone, ending at its tip
    loaded = robot.solve(q0, wrench=[0.01, 0, 0, 0, 0, 0])
    ax = ctr.plot.plot_robot(loaded)
    inner = [ln for ln in ax.get_lines() if ln.get_label().startswith("tube 1")][0]
    np.testing.assert_allclose(np.array(inner.get_data_3d()).T[-1], loaded.tip, atol=1e-6)
    with pytest.raises(ValueError, match="`colors`"):
        ctr.plot.plot_robot(robot, q0, colors=["r"])
    plt.close("all")


def test_two_robots_in_one_axes_stay_in_view(robot: ctr.Robot) -> None:
    a = robot.solve([-0.25, -0.2, -0.1, 0.0, 0.0, 0.0])
    b = robot.solve([-0.45, -0.4, -0.28, 0.0, 3.0, 0.0])
    ax = ctr.plot.plot_robot(a)
    ctr.plot.plot_robot(b, ax=ax, label="b", colors=["C3", "C4", "C5"])
    for p in (a.backbone(), b.backbone()):
        for k, (lo, hi) in enumerate((ax.get_xlim(), ax.get_ylim(), ax.get_zlim())):
            assert lo <= p[:, k].min() and p[:, k].max() <= hi
    labels = ax.get_legend_handles_labels()[1]
    assert labels.count("entry") == 1 and "b: tube 3" in labels
    assert ax.get_lines()[-1].get_color() == "C5"
    plt.close("all")


def test_plot_robots_and_tips(robot: ctr.Robot) -> None:
    q = robot.sample_joints(5, seed=1)
    batch = robot.solve_batch(q)
    ax = ctr.plot.plot_robots(list(batch))
    assert len(ax.get_lines()) == 5
    ax = ctr.plot.plot_tips(batch.tip, batch.stability, label="stability")
    offsets = ax.collections[0]._offsets3d  # type: ignore[attr-defined]
    np.testing.assert_allclose(np.array(offsets).T, batch.tip)
    with pytest.raises(ValueError, match="`tips`"):
        ctr.plot.plot_tips(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="`values`"):
        ctr.plot.plot_tips(batch.tip, np.zeros(4))
    plt.close("all")


# ---- tracking results (Figs. 5 and 6 of the paper) ------------------------------------------

@pytest.fixture(scope="module")
def sims(short_scenario: Path) -> list[ctr.SimResult]:
    return [ctr.simulate(short_scenario, controller=c) for c in ("mpc", "jacobian")]


def test_plot_tracking_and_error(sims: list[ctr.SimResult], tmp_path: Path) -> None:
    r = sims[0]
    ax = ctr.plot.plot_tracking(r)
    ctr.plot.plot_tracking(sims[1], ax=ax)
    labels = [ln.get_label() for ln in ax.get_lines()]
    assert labels == ["desired", "mpc-k5", "jacobian"]  # the desired path drawn once
    np.testing.assert_allclose(np.array(ax.get_lines()[1].get_data_3d()).T, r.actual * 1e3)
    np.testing.assert_allclose(np.array(ax.get_lines()[0].get_data_3d()).T, r.desired * 1e3)
    assert ax.get_xlabel() == "x (mm)"
    ax2 = ctr.plot.plot_tracking_error(r, label="K = 5")
    line = ax2.get_lines()[0]
    np.testing.assert_allclose(line.get_ydata(), r.error * 1e3)
    np.testing.assert_allclose(line.get_xdata(), r.t)
    assert line.get_label() == "K = 5" and ax2.get_ylabel() == "tip error (mm)"
    ax.figure.savefig(tmp_path / "track.png")
    assert (tmp_path / "track.png").stat().st_size > 5000
    with pytest.raises(TypeError, match="`result`"):
        ctr.plot.plot_tracking("run")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="2-D axes"):
        ctr.plot.plot_tracking_error(r, ax=ax)
    plt.close("all")


def test_plot_joints_with_limits(sims: list[ctr.SimResult]) -> None:
    r = sims[0]
    axes = ctr.plot.plot_joints(r)
    assert len(axes) == 6
    assert [a.get_ylabel() for a in axes] == ctr.plot.joint_names(6)
    data = axes[0].get_lines()[0]
    np.testing.assert_allclose(data.get_xdata(), np.concatenate([[0.0], r.t]))
    np.testing.assert_allclose(data.get_ydata(),
                               np.concatenate([[r.start_q[0]], r.q[:, 0]]) * 1e3)
    np.testing.assert_allclose(axes[5].get_lines()[0].get_ydata()[1:], np.degrees(r.q[:, 5]))
    # limits: the lower bound of every translation, the entry margin of the outer tube
    b = r.joint_bounds
    lim0 = [ln.get_ydata()[0] for ln in axes[0].get_lines()[1:]]
    assert lim0 == [pytest.approx(b[0, 0] * 1e3)]
    lim2 = sorted(ln.get_ydata()[0] for ln in axes[2].get_lines()[1:])
    assert lim2 == [pytest.approx(b[2, 0] * 1e3), pytest.approx(b[2, 1] * 1e3)]
    # a second run into the same axes adds its line, not the limits again
    ctr.plot.plot_joints(sims[1], axes=axes)
    assert len(axes[2].get_lines()) == 4
    with pytest.raises(ValueError, match="`axes`"):
        ctr.plot.plot_joints(r, axes=axes[:3])
    plt.close("all")


def test_plot_simulation_figure(sims: list[ctr.SimResult], tmp_path: Path) -> None:
    fig = ctr.plot.plot_simulation(sims, labels=["NMPC", "Jacobian"])
    assert len(fig.axes) == 2 + 6
    assert fig.axes[0].name == "3d"
    fig.savefig(tmp_path / "sim.png")
    assert (tmp_path / "sim.png").stat().st_size > 20000
    with pytest.raises(ValueError, match="`labels`"):
        ctr.plot.plot_simulation(sims, labels=["one"])
    with pytest.raises(ValueError, match="at least one"):
        ctr.plot.plot_simulation([])
    with pytest.raises(TypeError, match=r"`results\[1\]`"):
        ctr.plot.plot_simulation([sims[0], "x"])  # type: ignore[list-item]
    plt.close("all")


def test_plot_is_reachable_after_a_plain_import() -> None:
    # `import ctr` alone: `ctr.plot` loads on first use (as the README writes it)
    code = ("import sys, ctr; assert 'ctr.plot' not in sys.modules; "
            "print(ctr.plot.plot_robot.__name__)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "MPLBACKEND": "Agg"})
    assert res.returncode == 0 and res.stdout.strip() == "plot_robot", res.stderr
    with pytest.raises(AttributeError, match="no attribute 'plots'"):
        ctr.plots  # type: ignore[attr-defined]  # noqa: B018
