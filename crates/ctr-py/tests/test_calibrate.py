"""`Robot.calibrate`: fits to synthetic data with noise recover the known parameters within the
stated confidence; unidentifiable parameter sets are reported; bad rows are rejected with their
row (arrays) or line (CSV)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict

import numpy as np
import pytest

import ctr
from conftest import REPO

SAMPLES = REPO / "config" / "samples"
E_SCALE = np.array([1.0, 1.12, 0.9])
G_SCALE = np.array([1.0, 0.93, 1.0])
FREE = ["youngs_modulus[2]", "youngs_modulus[3]", "shear_modulus[2]", "curvature[1]"]


def stable_configs(robot: ctr.Robot, m: int, seed: int) -> np.ndarray:
    q = robot.sample_joints(4 * m, seed=seed)
    keep = [row for row in q if robot.solve(row).is_stable][:m]
    assert len(keep) == m
    return np.array(keep)


@pytest.fixture(scope="module")
def truth(robot: ctr.Robot) -> ctr.Robot:
    return robot.with_scaled_moduli(E_SCALE, G_SCALE)


@pytest.fixture(scope="module")
def data(truth: ctr.Robot) -> Dict[str, Any]:
    q = stable_configs(truth, 14, seed=8)
    return ctr.simulate_calibration_data(truth, q, tip_noise_m=2e-4, backbone_points=4,
                                         backbone_noise_m=5e-4, seed=3)


@pytest.fixture(scope="module")
def fit(robot: ctr.Robot, data: Dict[str, Any]) -> ctr.Calibration:
    # the weights match the noise of the data
    return robot.calibrate(data, free=FREE,
                           settings={"tip_sigma_m": 2e-4, "backbone_sigma_m": 5e-4})


def true_values(truth: ctr.Robot) -> np.ndarray:
    t = truth.config["tubes"]
    k1 = np.hypot(t[0]["curvature_x_1_m"], t[0].get("curvature_y_1_m", 0.0))
    return np.array([t[1]["youngs_modulus_pa"], t[2]["youngs_modulus_pa"],
                     t[1]["shear_modulus_pa"], k1])


def test_synthetic_data(data: Dict[str, Any], truth: ctr.Robot) -> None:
    assert data["q"].shape == (14, 6) and data["tip"].shape == (14, 3)
    assert data["backbone"].shape == (14, 4, 3) and data["force"] is None
    assert data["labels"][:2] == ["c1", "c2"]
    # noise-free, the tips are the truth's
    clean = ctr.simulate_calibration_data(truth, data["q"][:3], tip_noise_m=0.0)
    np.testing.assert_allclose(clean["tip"], truth.solve_batch(data["q"][:3]).tip, atol=1e-12)
    again = ctr.simulate_calibration_data(truth, data["q"][:3], seed=3, backbone_points=4)
    assert not np.array_equal(again["tip"], clean["tip"])
    with pytest.raises(ValueError, match="`tip_noise_m`"):
        ctr.simulate_calibration_data(truth, data["q"], tip_noise_m=-1.0)


def test_fit_recovers_the_parameters_within_the_confidence(
        fit: ctr.Calibration, truth: ctr.Robot, robot: ctr.Robot) -> None:
    assert fit.status == "converged", fit.warnings
    assert fit.names == FREE
    assert fit.is_identifiable and fit.identifiable.all() and not fit.at_bound.any()
    true = true_values(truth)
    se, ci = fit.standard_errors, fit.confidence_intervals
    assert se.shape == (4,) and ci.shape == (4, 2) and np.all(se > 0)
    # within the 95% intervals, and the errors are a few standard errors at most
    assert np.all((ci[:, 0] <= true) & (true <= ci[:, 1])), (fit.values, true, ci)
    assert np.all(np.abs(fit.values - true) < 4 * se)
    # the nominal values are far outside: the data did move them
    assert np.sum(np.abs(fit.initial - true) > 4 * se) >= 3
    np.testing.assert_allclose(fit.initial[:3], [robot.config["tubes"][1]["youngs_modulus_pa"],
                                                 robot.config["tubes"][2]["youngs_modulus_pa"],
                                                 robot.config["tubes"][1]["shear_modulus_pa"]])
    # residuals near the noise: 0.2 mm per coordinate is ~0.35 mm per tip
    assert fit.rms_tip_error_m is not None and fit.initial_rms_tip_error_m is not None
    assert fit.rms_tip_error_m < 6e-4 < fit.initial_rms_tip_error_m
    assert fit.rms_backbone_m is not None and fit.rms_backbone_m < 1e-3
    assert fit.tip_errors.shape == (14,) and fit.initial_tip_errors.shape == (14,)
    assert len(fit.residuals) == 14 and fit.residuals[0]["label"] == "c1"
    assert all(r["used"] for r in fit.residuals)
    assert 0.5 < fit.residual_scale < 2.0 and fit.degrees_of_freedom > 50
    p = fit.parameters[0]
    assert p["name"] == "youngs_modulus[2]" and p["unit"] == "Pa" and p["tube"] == 2
    ident = fit.identifiability
    assert ident["rank"] == ident["n_parameters"] == 4 and ident["null_directions"] == []
    assert fit.iterations >= 1 and fit.evaluations >= fit.iterations
    np.testing.assert_array_equal(fit.base_position_m, np.zeros(3))
    np.testing.assert_array_equal(fit.base_rotation_rad, np.zeros(3))
    assert "Calibration(" in repr(fit) and fit.rejected_rows == []
    # Python's spelling of the value (issue 21, point 2: it was `Some(0.000291...)`)
    assert f"rms_tip_error_m={fit.rms_tip_error_m!r}" in repr(fit) and "Some(" not in repr(fit)


def test_calibrated_robot_and_its_toml(fit: ctr.Calibration, tmp_path: Path) -> None:
    cal = fit.robot
    assert isinstance(cal, ctr.Robot)
    tubes = cal.config["tubes"]
    assert tubes[1]["youngs_modulus_pa"] == fit.values[0]
    assert tubes[2]["youngs_modulus_pa"] == fit.values[1]
    assert tubes[1]["shear_modulus_pa"] == fit.values[2]
    path = tmp_path / "calibrated.toml"
    fit.write_toml(path)
    text = path.read_text()
    assert text == fit.robot_toml() and text.startswith("# Calibrated robot description")
    assert ctr.Robot.from_toml(path) == cal
    assert "parameters" in fit.report_toml()
    with pytest.raises(ctr.OutputError):
        fit.write_toml(tmp_path / "no" / "dir" / "x.toml")


def test_unidentifiable_parameters_are_reported(robot: ctr.Robot,
                                                data: Dict[str, Any]) -> None:
    """Without tip loads only ratios of the moduli change shapes: a common scale of every E
    and G cannot be identified."""
    few = {k: (v[:6] if k != "labels" else v[:6]) for k, v in data.items() if v is not None}
    free = [f"{p}[{t}]" for t in (1, 2, 3) for p in ("youngs_modulus", "shear_modulus")]
    with pytest.warns(ctr.CalibrationWarning, match="not identifiable"):
        fit = robot.calibrate(few, free=free, settings={"max_iterations": 15})
    assert not fit.is_identifiable and not fit.reliable
    assert not fit.identifiable.all()
    assert np.isnan(fit.standard_errors[~fit.identifiable]).all()
    ident = fit.identifiability
    assert ident["rank"] < ident["n_parameters"] and ident["null_directions"]
    assert any("not identifiable" in w for w in fit.warnings)


def test_data_from_csv_equals_arrays(robot: ctr.Robot, data: Dict[str, Any],
                                     tmp_path: Path) -> None:
    sub = {"q": data["q"][:5], "tip": data["tip"][:5]}
    lines = ["config,kind,beta1,beta2,beta3,theta1,theta2,theta3,x,y,z"]
    for j in range(5):
        q = ",".join(repr(float(v)) for v in sub["q"][j])
        x = ",".join(repr(float(v)) for v in sub["tip"][j])
        lines.append(f"row {j},tip,{q},{x}")
    path = tmp_path / "d.csv"
    path.write_text("\n".join(lines) + "\n")
    settings = {"max_iterations": 20}
    a = robot.calibrate(path, free=["youngs_modulus[2]"], settings=settings)
    b = robot.calibrate(sub, free=["youngs_modulus[2]"], settings=settings)
    np.testing.assert_array_equal(a.values, b.values)
    assert [r["line"] for r in a.residuals] == [2, 3, 4, 5, 6]
    assert [r["line"] for r in b.residuals] == [0] * 5
    # the shipped sample data and settings (as `ctr-control calibrate` reads them)
    sample = robot.calibrate(SAMPLES / "calibration_khadem2020.csv",
                             free=[{"parameter": "curvature", "tube": 3, "max": 20.0}],
                             settings=SAMPLES / "calibration_settings.toml")
    assert sample.names == ["curvature[3]"] and sample.status == "converged"


def test_bad_rows_are_rejected_with_their_row(robot: ctr.Robot, data: Dict[str, Any],
                                              tmp_path: Path) -> None:
    sub = {"q": data["q"][:5].copy(), "tip": data["tip"][:5].copy()}
    bad = {"q": sub["q"], "tip": sub["tip"].copy()}
    bad["tip"][3, 1] = np.nan
    with pytest.raises(ctr.NotFiniteError, match="row 3") as e:
        robot.calibrate(bad)
    assert (e.value.row, e.value.argument, e.value.index) == (3, "tip", 1)
    bad = {"q": sub["q"].copy(), "tip": sub["tip"]}
    bad["q"][2, :3] = [-0.1, -0.2, -0.3]  # tube order broken
    with pytest.raises(ctr.InvalidJointError, match="row 2") as j:
        robot.calibrate(bad)
    assert j.value.row == 2
    bb = [np.zeros((2, 3)) for _ in range(5)]
    bb[4][1, 2] = np.inf
    with pytest.raises(ctr.NotFiniteError, match="row 4"):
        robot.calibrate({"q": sub["q"], "backbone": bb})
    # CSV: the line and the column
    header = "config,kind,beta1,beta2,beta3,theta1,theta2,theta3,x,y,z"
    good = ",".join(repr(float(v)) for v in sub["q"][0])
    rows = [header, "# a comment", f"a,tip,{good},0.01,0.0,0.1", f"b,tip,{good},nan,0.0,0.1",
            f"c,tip,{good},0.01,0.0,0.1"]
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(ctr.CalibrationDataError, match="line 4") as c:
        robot.calibrate(path)
    assert c.value.line == 4 and c.value.source == str(path)
    assert isinstance(c.value, ValueError) and "column x is not finite" in str(c.value)
    fit = robot.calibrate(path, free=["curvature[1]"], skip_bad_rows=True,
                          settings={"max_iterations": 3})
    assert [r["line"] for r in fit.rejected_rows] == [4]


def test_calibration_argument_errors(robot: ctr.Robot, data: Dict[str, Any],
                                     tmp_path: Path) -> None:
    sub = {"q": data["q"][:3], "tip": data["tip"][:3]}
    with pytest.raises(ctr.ConfigError, match="free\\[0\\].tube") as e:
        robot.calibrate(sub, free=["shear_modulus[4]"])
    assert e.value.field == "free[0].tube"
    with pytest.raises(ctr.ConfigError, match="free\\[0\\]"):
        robot.calibrate(sub, free=["stiffness[1]"])
    with pytest.raises(ValueError, match="`free\\[1\\]`"):
        robot.calibrate(sub, free=["curvature[1]", "curvature[x]"])
    with pytest.raises(TypeError, match="`free\\[0\\]`"):
        robot.calibrate(sub, free=[3])  # type: ignore[list-item]
    with pytest.raises(TypeError, match="`free`"):
        robot.calibrate(sub, free="curvature[1]")
    with pytest.raises(ctr.ConfigError, match="free\\[1\\].parameter"):
        robot.calibrate(sub, free=["curvature[1]", "curvature[1]"])
    with pytest.raises(ctr.ConfigError, match="tip_sigma_m"):
        robot.calibrate(sub, settings={"tip_sigma_m": 0.0})
    with pytest.raises(ctr.ConfigError, match="tip_sigma"):
        robot.calibrate(sub, settings={"tip_sigma": 1.0})
    # each message says what was being read
    with pytest.raises(ctr.ConfigError, match="cannot read calibration settings .*missing.toml"):
        robot.calibrate(sub, settings=tmp_path / "missing.toml")
    with pytest.raises(ctr.ConfigError, match="cannot read calibration data .*missing.csv"):
        robot.calibrate(tmp_path / "missing.csv")
    with pytest.raises(ctr.ConfigError, match="^calibration settings free\\[0\\]"):
        robot.calibrate(sub, free=["stiffness[1]"])
    with pytest.raises(ctr.ConfigError, match="^model settings <dict>: field `bvp_tolerance`"):
        ctr.Robot.khadem2020(settings={"bvp_tolerance": "tight"})
    with pytest.raises(ValueError, match='unknown key "tips"'):
        robot.calibrate({"q": sub["q"], "tips": sub["tip"]})
    with pytest.raises(ValueError, match="needs `q`"):
        robot.calibrate({"tip": sub["tip"]})
    with pytest.raises(ValueError, match=r"`data\['tip'\]`: expected a float64 array of shape \(3, 3\)"):
        robot.calibrate({"q": sub["q"], "tip": sub["tip"][:2]})
    with pytest.raises(ValueError, match=r"`data\['q'\]`.*\(M, 6\)"):
        robot.calibrate({"q": sub["q"][:, :5], "tip": sub["tip"]})
    with pytest.raises(TypeError, match=r"`data\['q'\]`"):
        robot.calibrate({"q": [["a"] * 6] * 3, "tip": sub["tip"]})
    with pytest.raises(ValueError, match="no measured point"):
        robot.calibrate({"q": sub["q"]})
    with pytest.raises(ValueError, match="labels"):
        robot.calibrate(dict(sub, labels=["a"]))
    with pytest.raises(ValueError, match="`skip_bad_rows`"):
        robot.calibrate(sub, skip_bad_rows=True)
    with pytest.raises(TypeError, match="`data`"):
        robot.calibrate(42)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"`data\['backbone'\]`"):
        robot.calibrate(dict(sub, backbone=[np.zeros((2, 3))]))


def test_a_fit_that_does_not_explain_the_data_warns(robot: ctr.Robot) -> None:
    """Issue 21, point 5: the README's own example (E_2 and the curvature of tube 1 free, on
    the shipped sample) converged without a word at residual scale 5.6 and a 12 mm tip RMS.
    It now is not `reliable` and says why, as `ctr.CalibrationWarning`s; the sample's own
    settings give a reliable fit and no warning at all."""
    import warnings

    sample = SAMPLES / "calibration_khadem2020.csv"
    with pytest.warns(ctr.CalibrationWarning) as caught:
        poor = robot.calibrate(sample, free=["youngs_modulus[2]", "curvature[1]"])
    assert poor.status == "converged" and not poor.reliable and poor.residual_scale > 2
    messages = [str(w.message) for w in caught]
    assert any("the model does not explain the data" in m for m in messages), messages
    assert any("from the measured ones (RMS)" in m for m in messages), messages
    assert len(messages) == len(poor.warnings)
    assert "reliable=False" in repr(poor)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        good = robot.calibrate(sample, settings=SAMPLES / "calibration_settings.toml")
    assert good.reliable and good.warnings == [] and 0.8 < good.residual_scale < 1.3
    # the limit is a setting: a generous one accepts the poor fit's scale
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lax = robot.calibrate(sample, free=["youngs_modulus[2]", "curvature[1]"],
                              settings={"max_residual_scale": 100.0})
    assert lax.reliable
    with pytest.raises(ctr.ConfigError, match="max_residual_scale"):
        robot.calibrate(sample, settings={"max_residual_scale": 0.5})


def test_a_fit_without_redundancy_is_not_reliable(robot: ctr.Robot) -> None:
    """One configuration (3 tip residuals) and 3 free parameters: no degrees of freedom, so
    the residual scale is NaN and nothing says the data are explained (it used to come out
    reliable, NaN > limit being false)."""
    sample = SAMPLES / "calibration_khadem2020.csv"
    data = robot.calibrate(sample, settings=SAMPLES / "calibration_settings.toml")
    assert data.reliable
    q = robot.sample_joints(1, seed=3)
    one = {"q": q, "tip": np.array([robot.solve(q[0]).tip + 1e-4])}
    with pytest.warns(ctr.CalibrationWarning, match="no redundancy"):
        fit = robot.calibrate(one, free=["youngs_modulus[2]", "shear_modulus[2]", "curvature[1]"])
    assert fit.degrees_of_freedom == 0 and not fit.reliable
