"""`ctr.simulate`: the closed-loop simulator, checked against `ctr-control sim` on the same
scenario and seed."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import threading
import time
from pathlib import Path
from typing import Any, Dict

import numpy as np
import pytest

import ctr
from conftest import REPO, SCENARIOS, ctr_control_binary

# compute times differ between runs; every other summary number is reproducible
TIMING = {"step_ms_mean", "step_ms_p99", "step_ms_max", "overruns"}
SUMMARY_KEYS = {"scenario", "controller", "horizon", "seed", "samples", "mean_error_mm",
                "rmse_mm", "max_error_mm", "rmse_u", "e_u_max", "violations", "snaps", "holds",
                "step_ms_mean", "step_ms_p99", "step_ms_max", "overruns", "min_stability",
                "steps"}


def same_summary(a: Dict[str, Any], b: Dict[str, Any]) -> None:
    # `ctr-control sim --json` leaves out an empty list of step responses
    a, b = dict({"steps": []}, **a), dict({"steps": []}, **b)
    assert set(a) == set(b) and SUMMARY_KEYS <= set(a)
    for k in set(a) - TIMING:
        va, vb = a[k], b[k]
        if isinstance(va, float):
            assert va == pytest.approx(vb, rel=1e-9, abs=1e-15) or (
                math.isnan(va) and math.isnan(vb)), k
        else:
            assert va == vb, k


@pytest.fixture(scope="module")
def runs(short_scenario: Path) -> Dict[str, ctr.SimResult]:
    return {c: ctr.simulate(short_scenario, controller=c)
            for c in ("mpc", "jacobian", "dls", "mpc-stable")}


def test_time_series_shapes_and_summary(runs: Dict[str, ctr.SimResult]) -> None:
    r = runs["mpc"]
    m = len(r)
    assert m == 10 and r.scenario == "short-linear" and r.controller == "mpc-k5"
    assert r.sample_time == 0.15
    np.testing.assert_allclose(r.t, 0.15 * np.arange(1, 11))
    for name in ("desired", "actual", "measured"):
        a = getattr(r, name)
        assert a.shape == (m, 3) and a.dtype == np.float64, name
    assert r.q.shape == (m, 6) and r.start_q.shape == (6,)
    for name in ("error", "kkt_residual", "bc_residual", "compute_time_s", "stability"):
        assert getattr(r, name).shape == (m,), name
    assert r.iterations.dtype == np.int64 and r.snapped.dtype == np.bool_
    assert r.violation.shape == (m,) and len(r.status) == m
    np.testing.assert_allclose(r.error, np.linalg.norm(r.actual - r.desired, axis=1))
    s = r.summary
    assert SUMMARY_KEYS <= set(s)
    assert s["samples"] == m and s["horizon"] == 5 and s["seed"] == 1
    assert s["mean_error_mm"] == pytest.approx(r.error.mean() * 1e3)
    assert s["max_error_mm"] == pytest.approx(r.error.max() * 1e3)
    assert s["min_stability"] == pytest.approx(r.stability.min())
    b = r.joint_bounds
    assert b.shape == (6, 2)
    assert np.isnan(b[0, 1]) and b[2, 1] < 0 and np.all(np.isfinite(b[:3, 0]))
    # the NMPC tracks the short line more closely than the baselines
    assert s["mean_error_mm"] < runs["jacobian"].summary["mean_error_mm"]
    assert runs["jacobian"].controller == "jacobian" and runs["dls"].controller == "dls"
    assert runs["jacobian"].summary["horizon"] == 1
    assert runs["mpc-stable"].controller == "mpc-k5-stable"
    assert "SimResult(" in repr(r)


def test_agrees_with_the_command_line(short_scenario: Path, runs: Dict[str, ctr.SimResult],
                                      tmp_path: Path) -> None:
    """The same scenario and seed give the same summary and time series as
    `ctr-control sim SCENARIO --controller C --json`."""
    exe = ctr_control_binary()
    if exe is None:
        pytest.skip("no ctr-control binary (cargo build) to compare with")
    newest = max(p.stat().st_mtime for d in ("src", "crates/ctr-mpc/src", "crates/ctr-model/src")
                 for p in (REPO / d).rglob("*.rs"))
    if exe.stat().st_mtime < newest:
        pytest.skip(f"{exe} is older than the Rust sources (cargo build it to compare)")
    for controller in ("mpc", "jacobian", "dls"):
        out = tmp_path / controller
        res = subprocess.run([str(exe), "sim", str(short_scenario), "--controller", controller,
                              "--json", "--quiet", "--out", str(out)],
                             capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stderr
        cli = json.loads(res.stdout.strip().splitlines()[-1])
        ours = runs[controller]
        same_summary(ours.summary, cli)
        # the CSV time series (written with 9 significant digits)
        with (out / f"short-linear-{ours.controller}.csv").open() as f:
            rows = list(csv.DictReader(f))
        assert len(rows) == len(ours)
        cols = np.array([[float(row[c]) for c in ("x_m", "y_m", "z_m")] for row in rows])
        np.testing.assert_allclose(cols, ours.actual, rtol=1e-8, atol=1e-12)
        q = np.array([[float(row[c]) for c in ("beta1_m", "theta3_rad")] for row in rows])
        np.testing.assert_allclose(q, ours.q[:, [0, 5]], rtol=1e-8, atol=1e-12)
        assert [row["status"] for row in rows] == ours.status
    # and the files the module writes are the command line's
    ours = runs["jacobian"]
    ours.write_json(tmp_path / "ours.json")
    ours.write_csv(tmp_path / "ours.csv")
    same_summary(json.loads((tmp_path / "ours.json").read_text()),
                 json.loads((tmp_path / "jacobian" / "short-linear-jacobian.json").read_text()))
    assert (tmp_path / "ours.csv").read_text().splitlines()[0] == (
        tmp_path / "jacobian" / "short-linear-jacobian.csv").read_text().splitlines()[0]


def test_runs_are_reproducible_and_seeded(short_scenario: Path,
                                          runs: Dict[str, ctr.SimResult]) -> None:
    again = ctr.simulate(short_scenario, controller="mpc", seed=1)
    same_summary(again.summary, runs["mpc"].summary)
    np.testing.assert_array_equal(again.actual, runs["mpc"].actual)
    other = ctr.simulate(short_scenario, controller="jacobian", seed=7)
    assert other.summary["seed"] == 7
    assert other.summary["mean_error_mm"] != runs["jacobian"].summary["mean_error_mm"]
    k3 = ctr.simulate(short_scenario, controller="mpc", horizon=3)
    assert k3.controller == "mpc-k3" and k3.summary["horizon"] == 3


def test_scenario_as_dict(short_scenario: Path, runs: Dict[str, ctr.SimResult]) -> None:
    d = ctr.read_scenario(short_scenario)
    assert d["name"] == "short-linear" and Path(d["mpc_settings"]).is_absolute()
    assert d["trajectory"]["type"] == "linear"
    r = ctr.simulate(d, controller="dls")
    same_summary(r.summary, runs["dls"].summary)
    # numpy values inside the dict read as lists and numbers
    dn = dict(d, start_q=np.array(d["start_q"]), sample_time_s=np.float64(0.15))
    same_summary(ctr.simulate(dn, controller="dls").summary, runs["dls"].summary)
    with pytest.raises(ctr.ConfigError, match=r"field `trajectory`: invalid type: string \"up\""):
        ctr.simulate(dict(d, trajectory=dict(d["trajectory"], to_m="up")), controller="dls")
    # changed in Python: a run of half the length
    d["trajectory"]["duration_s"] = 0.75
    d["trajectory"]["to_m"] = [0.00075] * 3
    assert len(ctr.simulate(d, controller="dls")) == 5
    # relative paths of a dict against base_dir
    d["mpc_settings"] = "short-mpc.toml"
    assert ctr.simulate(d, controller="mpc", base_dir=short_scenario.parent).summary["samples"] == 5
    # NMPC settings overridden in Python
    rti = ctr.simulate(short_scenario, controller="mpc", mpc_settings={"mode": "rti"})
    assert set(rti.status) == {"iterated"}
    # a shipped scenario reads and validates
    circle = ctr.read_scenario(SCENARIOS / "paper-circle.toml")
    assert circle["trajectory"]["type"] == "circle" and circle["robot"] is None


def test_simulate_errors(short_scenario: Path, tmp_path: Path,
                         runs: Dict[str, ctr.SimResult]) -> None:
    with pytest.raises(ValueError, match='`controller`: expected "mpc", "mpc-stable"'):
        ctr.simulate(short_scenario, controller="pid")
    with pytest.raises(ValueError, match="`stability_margin`"):
        ctr.simulate(short_scenario, controller="mpc-stable", stability_margin=-1.0)
    with pytest.raises(ctr.ConfigError, match="cannot read"):
        ctr.simulate(tmp_path / "missing.toml")
    with pytest.raises(TypeError, match="`scenario`"):
        ctr.simulate(3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="`base_dir`"):
        ctr.simulate(short_scenario, base_dir=tmp_path)
    d = ctr.read_scenario(short_scenario)
    with pytest.raises(ctr.ConfigError, match="colour"):
        ctr.simulate(dict(d, colour="red"))
    with pytest.raises(ctr.ConfigError, match="plant.moduli_error") as e:
        ctr.simulate(dict(d, plant={"moduli_error": 0.9}))
    assert e.value.field == "plant.moduli_error" and e.value.source == "scenario"
    with pytest.raises(ctr.InvalidStartError, match="scenario start"):
        ctr.simulate(dict(d, start_q=[-0.1, -0.2, -0.3, 0.0, 0.0, 0.0]))
    with pytest.raises(ctr.ConfigError, match="horizon"):
        ctr.simulate(short_scenario, horizon=1)
    with pytest.raises(ctr.ConfigError, match="horizonn"):
        ctr.simulate(short_scenario, mpc_settings={"horizonn": 3})
    with pytest.raises(TypeError, match="`mpc_settings`"):
        ctr.simulate(short_scenario, mpc_settings=[1])  # type: ignore[arg-type]
    path = tmp_path / "bad.toml"
    path.write_text(short_scenario.read_text().replace("seed = 1", "seed = -1"))
    with pytest.raises(ctr.ConfigError, match="line"):
        ctr.simulate(path)
    with pytest.raises(ctr.OutputError, match="cannot write") as o:
        runs["dls"].write_csv(tmp_path / "no" / "such" / "dir.csv")
    assert isinstance(o.value, OSError) and o.value.path.endswith("dir.csv")


def test_simulate_releases_the_gil(short_scenario: Path) -> None:
    done = threading.Event()
    longer = ctr.read_scenario(short_scenario)  # 8 times the short line: 80 samples
    longer["trajectory"].update(duration_s=12.0, to_m=[0.012] * 3)

    def work() -> None:
        ctr.simulate(longer, controller="mpc")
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


def test_controller_study_through_sweep(short_scenario: Path,
                                        runs: Dict[str, ctr.SimResult]) -> None:
    """`ctr.sweep` runs simulations as any other function (threads: the simulator releases the
    GIL)."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(2) as pool:
        out = ctr.sweep(ctr.simulate, {"scenario": [short_scenario],
                                       "controller": ["jacobian", "dls"]}, executor=pool)
    assert [r.controller for r in out] == ["jacobian", "dls"]
    for r in out:
        same_summary(r.summary, runs[r.controller].summary)


def test_lab_plant_tracker_and_estimator_reach_python() -> None:
    """A lab scenario (the tracker one sample late): the measurement is the plant's tip of one
    sample earlier, the estimator's tip, disturbance and the commands come out as arrays, and
    the summary counts the estimator's measurements and the joint chatter."""
    r = ctr.simulate(SCENARIOS / "lab-delay-1.toml", controller="jacobian")
    m = len(r)
    for name in ("estimated", "disturbance", "disturbance_std"):
        a = getattr(r, name)
        assert a.shape == (m, 3) and np.isfinite(a).all(), name
    assert r.command.shape == (m, 6)
    # ideal drives: the encoders are on the command at the end of the sample
    np.testing.assert_array_equal(r.q, r.command)
    # row j's measurement was captured at the end of row j - 2's sample
    np.testing.assert_allclose(r.measured[2:], r.actual[:-2], rtol=0, atol=1e-15)
    s = r.summary
    assert s["estimator"]["accepted"] >= m - 2 and s["estimator"]["rejected"] == 0
    assert s["chatter_translation_mm"] > 0 and s["iteration_cap_samples"] == 0


# ---- robots, plants, trajectories and controllers from Python (issue 21, point 3) --------------

def test_robot_and_plant_as_objects_dicts_text_or_paths(short_scenario: Path,
                                                        runs: Dict[str, ctr.SimResult]) -> None:
    """The repro: `simulate({... "robot": robot})` raised "'Robot' object is not an instance of
    'str'" and TOML text "File name too long". Every form of the same robot gives the same run
    as the scenario's own robot file."""
    robot = ctr.Robot.from_toml(REPO / "config" / "robots" / "khadem2020.toml")
    d = ctr.read_scenario(short_scenario)
    ref = runs["dls"].summary
    for value in (robot, robot.config, robot.to_toml(), str(REPO / "config" / "robots" / "khadem2020.toml")):
        same_summary(ctr.simulate(dict(d, robot=value), controller="dls").summary, ref)
    same_summary(ctr.simulate(short_scenario, controller="dls", robot=robot).summary, ref)
    with pytest.raises(ValueError, match="`robot`: given twice"):
        ctr.simulate(dict(d, robot=robot), controller="dls", robot=robot)
    with pytest.raises(TypeError, match="`plant`: expected a ctr.Robot, a dict"):
        ctr.simulate(short_scenario, controller="dls", plant=3)  # type: ignore[arg-type]
    # the plant as given, instead of the drawn moduli errors: the nominal robot itself is the
    # scenario without parameter errors
    exact = ctr.simulate(short_scenario, controller="dls", plant=robot)
    same_summary(exact.summary,
                 ctr.simulate(dict(d, plant={"moduli_error": 0.0}), controller="dls").summary)
    stiff = ctr.simulate(short_scenario, controller="dls",
                         plant=robot.with_scaled_moduli([1.2, 1.2, 1.2], [1.0, 1.0, 1.0]))
    assert not np.allclose(stiff.actual, exact.actual, atol=1e-7)
    two = ctr.Robot.from_dict({"tubes": robot.config["tubes"][:2]})
    with pytest.raises(ctr.ConfigError, match="must have the 3 tubes"):
        ctr.simulate(short_scenario, controller="dls", plant=two)


def test_trajectories_as_arrays_pairs_dicts_and_callables(short_scenario: Path,
                                                          runs: Dict[str, ctr.SimResult]) -> None:
    """The scenario's line (1.5 mm along the diagonal in 1.5 s), given as an array, a pair, a
    callable and a dict, runs as the scenario does (linear interpolation is exact on a line)."""
    ref = runs["dls"]
    t = np.linspace(0.0, 1.5, 7)
    xyz = np.outer(t, [0.001, 0.001, 0.001])
    forms = [np.column_stack([t, xyz]), (t, xyz),
             {"type": "linear", "to_m": [0.0015] * 3, "duration_s": 1.5}]
    for form in forms:
        r = ctr.simulate(short_scenario, controller="dls", trajectory=form)
        np.testing.assert_allclose(r.desired, ref.desired, atol=1e-15)
        np.testing.assert_allclose(r.actual, ref.actual, atol=1e-12)
    calls = []

    def line(time: float) -> list[float]:
        calls.append(time)
        return [0.001 * time] * 3

    r = ctr.simulate(short_scenario, controller="dls", trajectory=line, duration_s=1.5)
    np.testing.assert_allclose(r.desired, ref.desired, atol=1e-15)
    assert len(calls) == 101 and calls[0] == 0.0 and calls[-1] == 1.5  # every Ts / 10
    # a circle the scenario file does not have
    circle = ctr.simulate(short_scenario, controller="dls", trajectory={
        "type": "circle", "centre_m": [0.002, 0.0, 0.0], "radius_m": 0.002, "period_s": 1.5,
        "phase_rad": math.pi})
    assert np.linalg.norm(circle.desired[-1] - circle.desired[0]) < 2e-3
    with pytest.raises(ValueError, match="`duration_s`: needed with a callable"):
        ctr.simulate(short_scenario, controller="dls", trajectory=line)
    with pytest.raises(ValueError, match="`duration_s`: only with a callable"):
        ctr.simulate(short_scenario, controller="dls", trajectory=forms[0], duration_s=1.0)
    bad = np.column_stack([t, xyz])
    bad[3, 0] = bad[2, 0]
    with pytest.raises(ctr.ConfigError, match=r"t_s\[3\].*increase strictly") as e:
        ctr.simulate(short_scenario, controller="dls", trajectory=bad)
    assert e.value.field == "t_s[3]"
    with pytest.raises(ctr.DimensionError, match=r"`trajectory`: expected .* \(T, 4\)"):
        ctr.simulate(short_scenario, controller="dls", trajectory=xyz)
    with pytest.raises(ctr.DimensionError, match=r"trajectory\[1\]"):
        ctr.simulate(short_scenario, controller="dls", trajectory=(t, xyz[:3]))
    with pytest.raises(ctr.DimensionError, match=r"trajectory\(t=0.0\)"):
        ctr.simulate(short_scenario, controller="dls", trajectory=lambda s: [s, s],
                     duration_s=1.0)
    with pytest.raises(ZeroDivisionError):  # the callable's own error comes through
        ctr.simulate(short_scenario, controller="dls", trajectory=lambda s: 1 / 0,
                     duration_s=1.0)


def test_controllers_as_objects(short_scenario: Path, runs: Dict[str, ctr.SimResult]) -> None:
    """A configured controller object runs as its name does with the same settings (a fresh
    copy: the object itself is not stepped)."""
    robot = ctr.Robot.from_toml(REPO / "config" / "robots" / "khadem2020.toml")
    dls = ctr.DlsController(robot, {"sample_time_s": 0.15})
    same_summary(ctr.simulate(short_scenario, controller=dls).summary, runs["dls"].summary)
    jac = ctr.JacobianController(robot, {"sample_time_s": 0.15})
    same_summary(ctr.simulate(short_scenario, controller=jac).summary, runs["jacobian"].summary)
    mpc = ctr.Mpc(robot, short_scenario.parent / "short-mpc.toml", realtime=False)
    r = ctr.simulate(short_scenario, controller=mpc)
    assert r.controller == "mpc-k5"
    same_summary(r.summary, runs["mpc"].summary)
    np.testing.assert_array_equal(mpc.disturbance, [0.0, 0.0, 0.0])  # not stepped
    # a scenario without a robot takes the controller's
    d = ctr.read_scenario(short_scenario)
    del d["robot"]
    same_summary(ctr.simulate(d, controller=dls).summary, runs["dls"].summary)
    with pytest.raises(ValueError, match="its sample time 0.1 s is not the scenario's"):
        ctr.simulate(short_scenario, controller=ctr.DlsController(robot, {"sample_time_s": 0.1}))
    other = robot.with_scaled_moduli([1.1, 1.0, 1.0], [1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match=r"its robot is not the scenario's \(tube 1 differs\)"):
        ctr.simulate(short_scenario, controller=ctr.DlsController(other, {"sample_time_s": 0.15}))
    with pytest.raises(ValueError, match="`horizon`: not with a controller object"):
        ctr.simulate(short_scenario, controller=mpc, horizon=3)
    with pytest.raises(TypeError, match="`controller`: expected \"mpc\".* or a controller object"):
        ctr.simulate(short_scenario, controller=3)  # type: ignore[arg-type]


def test_scenario_as_toml_text(short_scenario: Path, runs: Dict[str, ctr.SimResult]) -> None:
    text = short_scenario.read_text()
    r = ctr.simulate(text, controller="dls", base_dir=short_scenario.parent)
    same_summary(r.summary, runs["dls"].summary)
    with pytest.raises(ctr.ConfigError, match="scenario <TOML text>"):
        ctr.simulate(text + "\ncolour = 1\n", controller="dls")
    # one-line TOML is text, not a path; a missing path is still a missing file
    with pytest.raises(ctr.ConfigError, match="scenario <TOML text>"):
        ctr.simulate('name = "x"', controller="dls")
    with pytest.raises(ctr.ConfigError, match="cannot read"):
        ctr.simulate("no/such/scenario.toml", controller="dls")
    # a tuple of two (t, x, y, z) rows is rows, not a (t, xyz) pair
    r = ctr.simulate(short_scenario, controller="dls",
                     trajectory=((0.0, 0.0, 0.0, 0.0), (1.5, 0.0015, 0.0015, 0.0015)))
    np.testing.assert_allclose(r.desired, runs["dls"].desired, atol=1e-15)
