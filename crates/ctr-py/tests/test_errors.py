"""Every error path: Rust errors arrive as `ctr.CtrError` subclasses with the Rust message
and data; wrong shapes and dtypes as ValueError/TypeError naming the argument and the shape.
No input makes the Rust side panic (a PanicException derives from BaseException, so it would
escape every `pytest.raises(Exception subclass)` below and fail the test)."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest

import ctr
from conftest import REPO, ROBOT_TOML

GOOD_TUBE = {"inner_radius_m": 0.3e-3, "outer_radius_m": 0.5e-3, "straight_length_m": 0.2,
             "curved_length_m": 0.05, "curvature_x_1_m": 10.0, "youngs_modulus_pa": 50e9,
             "shear_modulus_pa": 20e9}


def test_hierarchy() -> None:
    for cls in (ctr.ConfigError, ctr.InvalidJointError, ctr.NotFiniteError, ctr.DimensionError,
                ctr.ConvergenceError):
        assert issubclass(cls, ctr.CtrError)
    for cls in (ctr.InvalidJointError, ctr.NotFiniteError, ctr.DimensionError):
        assert issubclass(cls, ValueError)
    assert issubclass(ctr.ConvergenceError, RuntimeError)
    assert not issubclass(ctr.ConfigError, ValueError)


# ---- descriptions and settings -------------------------------------------------------------

def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(ctr.ConfigError, match="cannot read robot description") as e:
        ctr.Robot.from_toml(path)
    assert e.value.source == str(path)


def test_toml_syntax_error_names_the_line(tmp_path: Path) -> None:
    text = ROBOT_TOML.read_text().replace("curved_length_m = 0.113", "curved_length_m = = 0.113")
    path = tmp_path / "bad.toml"
    path.write_text(text)
    line = text.splitlines().index("curved_length_m = = 0.113") + 1
    with pytest.raises(ctr.ConfigError, match=f"line {line}") as e:
        ctr.Robot.from_toml(path)
    assert str(path) in str(e.value)


def test_unknown_field_in_toml_and_dict() -> None:
    text = ROBOT_TOML.read_text().replace("tip_gap_m = 0.001", "tip_gap_mm = 1")
    with pytest.raises(ctr.ConfigError, match="tip_gap_mm"):
        ctr.Robot.from_toml_str(text)
    with pytest.raises(ctr.ConfigError, match="colour"):
        ctr.Robot.from_dict({"tubes": [dict(GOOD_TUBE, colour="red")]})


def test_dict_with_wrong_types() -> None:
    # the message names the field, with its place in the description
    with pytest.raises(ctr.ConfigError, match=r"<dict>.*field `tubes\[1\]\.outer_radius_m`"):
        ctr.Robot.from_dict({"tubes": [GOOD_TUBE, dict(GOOD_TUBE, outer_radius_m="thick")]})
    with pytest.raises(ctr.ConfigError, match=r"field `limits\.collar_gap_m`"):
        ctr.Robot.from_dict({"tubes": [GOOD_TUBE], "limits": {"collar_gap_m": [1.0]}})
    with pytest.raises(ctr.ConfigError, match=r"settings.*field `bvp_tolerance`"):
        ctr.Robot.from_dict({"tubes": [GOOD_TUBE]}, settings={"bvp_tolerance": "tight"})
    with pytest.raises(ctr.ConfigError, match="tubes"):
        ctr.Robot.from_dict({"name": "no tubes"})
    with pytest.raises(ctr.ConfigError):
        ctr.Robot.from_dict([1, 2, 3])  # type: ignore[arg-type]


@pytest.mark.parametrize("count", [0, 7])
def test_tube_count(count: int) -> None:
    tubes = []
    r = 0.1e-3
    for _ in range(count):
        tubes.append(dict(GOOD_TUBE, inner_radius_m=r, outer_radius_m=r + 0.1e-3))
        r += 0.2e-3
    with pytest.raises(ctr.ConfigError, match=f"1 to 6 tubes, this description has {count}") as e:
        ctr.Robot.from_dict({"tubes": tubes})
    assert e.value.field == "tubes"


def test_invalid_tube_names_tube_field_and_value() -> None:
    bad = dict(GOOD_TUBE, outer_radius_m=0.2e-3)
    with pytest.raises(ctr.ConfigError, match="outer_radius_m") as e:
        ctr.Robot.from_dict({"tubes": [GOOD_TUBE, dict(bad, name="second")]})
    assert e.value.tube == 2 and e.value.field == "outer_radius_m"
    assert e.value.value == pytest.approx(0.2e-3)
    assert "second" in str(e.value)
    with pytest.raises(ctr.ConfigError, match="must nest"):
        ctr.Robot.from_dict({"tubes": [GOOD_TUBE, GOOD_TUBE]})
    with pytest.raises(ctr.ConfigError, match="must be finite"):
        ctr.Robot.from_dict({"tubes": [dict(GOOD_TUBE, youngs_modulus_pa=math.inf)]})


def test_invalid_limits() -> None:
    with pytest.raises(ctr.ConfigError, match="one entry per tube") as e:
        ctr.Robot.from_dict({"tubes": [GOOD_TUBE], "limits": {"min_base_m": [-0.1, -0.1]}})
    assert e.value.field == "min_base_m"
    with pytest.raises(ctr.ConfigError, match="collar_gap_m"):
        ctr.Robot.from_dict({"tubes": [GOOD_TUBE], "limits": {"collar_gap_m": -1.0}})


def test_invalid_settings(robot: ctr.Robot) -> None:
    with pytest.raises(ctr.ConfigError, match="bvp_tolerance") as e:
        robot.with_settings({"bvp_tolerance": 1.0})
    assert e.value.field == "bvp_tolerance" and e.value.value == 1.0
    with pytest.raises(ctr.ConfigError, match="max_step"):
        ctr.Robot.khadem2020(settings={"max_step": 0.1})
    with pytest.raises(ctr.ConfigError, match="settings"):
        ctr.Robot.from_toml(ROBOT_TOML, settings={"extrapolation_columns": -2})
    with pytest.raises(ctr.ConfigError):
        ctr.Robot.khadem2020(settings=3)  # type: ignore[arg-type]


# ---- joints and values -----------------------------------------------------------------------

def test_invalid_joint_names_the_inequality(robot: ctr.Robot) -> None:
    q = [-0.2, -0.25, -0.1, 0, 0, 0]
    with pytest.raises(ctr.InvalidJointError, match=r"beta_1 <= beta_2") as e:
        robot.solve(q)
    assert e.value.constraint == "beta_1 <= beta_2"
    assert e.value.violation == pytest.approx(0.05)
    assert e.value.row is None
    with pytest.raises(ValueError):
        robot.jacobian(q)
    with pytest.raises(ctr.InvalidJointError, match="beta_3 <= 0"):
        robot.check_joints([-0.1, -0.05, 0.01, 0, 0, 0])
    with pytest.raises(ctr.InvalidJointError, match="outermost tube must pass the entry"):
        robot.solve_ivp([-0.45, -0.4, -0.35, 0, 0, 0], [0, 0, 0])
    robot.check_joints([-0.25, -0.2, -0.1, 0, 0, 0])


def test_not_finite_names_argument_and_index(robot: ctr.Robot, q0: np.ndarray) -> None:
    q = q0.copy()
    q[4] = math.nan
    with pytest.raises(ctr.NotFiniteError, match=r"`q\[4\]` is not finite") as e:
        robot.solve(q)
    assert e.value.argument == "q" and e.value.index == 4
    with pytest.raises(ctr.NotFiniteError, match="wrench"):
        robot.solve(q0, wrench=[0, 0, math.inf, 0, 0, 0])
    with pytest.raises(ctr.NotFiniteError, match="psi"):
        robot.solve_ivp(q0, [0, math.nan, 0])
    with pytest.raises(ctr.NotFiniteError, match=r"`psi0\[1\]`") as e:
        robot.solve(q0, psi0=[0, math.nan, 0])
    assert e.value.argument == "psi0"


def test_batch_errors_name_the_row(robot: ctr.Robot) -> None:
    q = robot.sample_joints(6, seed=3)
    q[3, :3] = [-0.1, -0.2, -0.3]
    with pytest.raises(ctr.InvalidJointError, match=r"^row 3: invalid joint configuration") as e:
        robot.solve_batch(q)
    assert e.value.row == 3
    q[3] = robot.sample_joints(1, seed=4)[0]
    q[5, 5] = math.nan
    for call in (robot.solve_batch, robot.jacobian_batch, robot.compliance_batch, robot.follow):
        with pytest.raises(ctr.NotFiniteError, match="^row 5:") as e:
            call(q)
        assert e.value.row == 5


def test_convergence_error(robot: ctr.Robot, q0: np.ndarray) -> None:
    # a tolerance below rounding: the solver reports not converged, as a value
    hopeless = robot.with_settings({"bvp_tolerance": 1e-300, "max_newton_iterations": 3})
    sol = hopeless.solve(q0)
    assert not sol.converged and sol.status == "not_converged"
    with pytest.raises(ctr.ConvergenceError, match="did not converge"):
        sol.jacobian()
    with pytest.raises(ctr.ConvergenceError):
        sol.compliance()
    with pytest.raises(ctr.ConvergenceError):
        hopeless.jacobian(q0)
    with pytest.raises(ctr.ConvergenceError, match="^row 0:") as e:
        hopeless.compliance_batch(np.tile(q0, (2, 1)))
    assert e.value.row == 0
    batch = hopeless.solve_batch(np.tile(q0, (2, 1)))
    assert not batch.converged.any()
    # nothing to follow from an unconverged solution: a cold solve (as Robot.follow does)
    moved = sol.follow(q0)
    assert moved.start != "continuation" and moved.status == "not_converged"


# ---- shapes and dtypes -----------------------------------------------------------------------

@pytest.mark.parametrize("q, err, msg", [
    ([0.0] * 5, ValueError, r"`q`: expected a float64 array of shape \(6,\), got shape \(5,\)"),
    (np.zeros((1, 6)), ValueError, r"shape \(6,\), got shape \(1, 6\)"),
    (np.float64(1.0), ValueError, r"got shape \(\)"),
    ("abcdef", TypeError, r"`q`: expected a float64 array of shape \(6,\), got dtype"),
    (None, TypeError, "got None"),
    (np.zeros(6, dtype=complex), TypeError, "complex128"),
    (np.zeros(6, dtype=bool), TypeError, "bool"),
    ([object()] * 6, TypeError, "object"),
    ([[1.0, 2.0], [3.0]], ValueError, "`q`"),
    (np.full(6, -0.1, dtype=np.float16), TypeError, "float16"),
    (np.ma.masked_array([-0.25, -0.2, -0.1, 0, 0, 0], mask=[0, 0, 1, 0, 0, 0]), ValueError,
     "`q`: .* masked entries"),
])
def test_wrong_q(robot: ctr.Robot, q: object, err: type, msg: str) -> None:
    with pytest.raises(err, match=msg):
        robot.solve(q)  # type: ignore[arg-type]


def test_float32_and_unmasked_arrays_are_accepted(robot: ctr.Robot, q0: np.ndarray) -> None:
    tip = robot.solve(q0).tip
    q32 = q0.astype(np.float32)
    np.testing.assert_array_equal(robot.solve(q32).tip, robot.solve(q32.astype(float)).tip)
    np.testing.assert_array_equal(robot.solve(np.ma.masked_array(q0, mask=False)).tip, tip)


def test_wrong_shapes_of_other_arguments(robot: ctr.Robot, q0: np.ndarray) -> None:
    with pytest.raises(ValueError, match=r"`psi`: expected a float64 array of shape \(3,\)"):
        robot.solve_ivp(q0, [0.0, 0.0])
    with pytest.raises(ValueError, match=r"`psi0`: .* shape \(3,\)"):
        robot.solve(q0, psi0=[0.0] * 5)
    with pytest.raises(ValueError, match=r"`psi0`: .* shape \(3,\) or \(5,\)"):
        robot.solve(q0, psi0=[0.0] * 4, wrench=[0.01, 0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match=r"`wrench`: .* shape \(6,\), got shape \(3,\)"):
        robot.solve(q0, wrench=[0.01, 0, 0])
    with pytest.raises(ValueError, match=r"`q`: .* shape \(M, 6\), got shape \(6,\)"):
        robot.solve_batch(q0)
    with pytest.raises(ValueError, match=r"`q_path`: .* shape \(M, 6\)"):
        robot.follow(np.zeros((4, 5)))
    with pytest.raises(ValueError, match=r"`wrench`: .* shape \(6,\) or \(2, 6\), got shape \(3, 6\)"):
        robot.solve_batch(np.tile(q0, (2, 1)), wrench=np.zeros((3, 6)))
    with pytest.raises(ValueError, match=r"`psi`: .* shape \(2, 3\)"):
        robot.solve_ivp_batch(np.tile(q0, (2, 1)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"`e_scale`: .* shape \(3,\)"):
        robot.with_scaled_moduli([1.0, 1.0], [1.0, 1.0, 1.0])
    with pytest.raises(ctr.ConfigError, match="youngs_modulus_pa"):
        robot.with_scaled_moduli([1.0, -1.0, 1.0], [1.0, 1.0, 1.0])
    with pytest.raises(TypeError):
        robot.solve_batch([["a"] * 6])


def test_backbone_step(robot: ctr.Robot, q0: np.ndarray) -> None:
    sol = robot.solve(q0)
    for step in (0.0, -1e-3, math.nan, math.inf):
        with pytest.raises(ValueError, match="`step`: expected a finite length > 0"):
            sol.backbone(step)
    with pytest.raises(ValueError, match="more than 1000000"):
        sol.frames(1e-12)
    with pytest.raises(ValueError, match="`step`"):
        robot.backbone(q0, sol.psi, 0.0)
    with pytest.raises(ctr.InvalidJointError):
        robot.backbone([-0.1, -0.2, -0.3, 0, 0, 0], sol.psi, 1e-3)
    loaded = robot.solve(q0, wrench=[0.01, 0, 0, 0, 0, 0])
    for step in (0.0, math.nan):
        with pytest.raises(ValueError, match="`step`"):
            loaded.backbone(step)


def test_other_argument_checks(robot: ctr.Robot, q0: np.ndarray) -> None:
    with pytest.raises(ValueError, match="psi_range"):
        robot.equilibria(q0, psi_range=-1.0)
    with pytest.raises(ValueError, match="n_starts"):
        robot.equilibria(q0, n_starts=10**9)
    # integer arguments: named, ValueError for a negative one, TypeError for a non-integer
    with pytest.raises(ValueError, match=r"`m`: expected an integer >= 0, got -1"):
        robot.sample_joints(-1)
    with pytest.raises(TypeError, match="`m`: expected an integer >= 0, got float"):
        robot.sample_joints(2.5)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="`seed`: expected an integer >= 0, got bool"):
        robot.sample_joints(2, seed=True)
    with pytest.raises(ValueError, match="`seed`"):
        robot.sample_joints(2, seed=2**64)
    assert robot.sample_joints(np.int64(3), seed=np.uint64(2**63)).shape == (3, 6)
    with pytest.raises(ValueError, match="`n_starts`: expected an integer"):
        robot.equilibria(q0, n_starts=-3)
    with pytest.raises(ValueError, match="`backbone_points`"):
        ctr.simulate_calibration_data(robot, q0[None, :], backbone_points=-1)
    with pytest.raises(ValueError, match="`horizon`"):
        ctr.simulate(REPO / "config" / "scenarios" / "paper-linear.toml", horizon=-5)
    with pytest.raises(TypeError, match="`seed`"):
        ctr.simulate(REPO / "config" / "scenarios" / "paper-linear.toml", seed="one")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="`m`: expected at most 10000000"):
        robot.sample_joints(10**15)
    batch = robot.solve_batch(np.tile(q0, (2, 1)))
    with pytest.raises(IndexError, match="out of range"):
        batch[2]
    assert batch[-1].tip[0] == batch[1].tip[0]
    other = ctr.Robot.from_dict({"tubes": [GOOD_TUBE]})
    with pytest.raises(ValueError, match="`start`: a solution of another robot"):
        robot.follow(np.tile(q0, (2, 1)), start=other.solve([-0.05, 0.0]))
    with pytest.raises(ValueError, match="not the pickled state"):
        ctr._ctr._solution_from_state(robot, "converged", "warm", [0.0] * 3)
    with pytest.raises(ValueError, match="not the pickled state"):
        ctr._ctr._solution_from_state(robot, "sideways", "warm", [0.0] * 38)


def test_no_panic_on_wild_inputs(robot: ctr.Robot) -> None:
    """Seeded junk (huge, tiny, negative, out-of-order values): invalid joints raise CtrError,
    finite wrenches and initial guesses at valid joints give a solution value (converged or
    not); nothing panics."""
    rng = np.random.default_rng(11)
    scales = [1e-300, 1e-3, 1.0, 1e3, 1e300]
    valid = np.array([-0.25, -0.2, -0.1, 0.3, -0.5, 1.0])
    errors = overflows = 0
    for _ in range(40):
        q = rng.standard_normal(6) * rng.choice(scales)
        psi = rng.standard_normal(3) * rng.choice(scales)
        try:
            robot.solve(q)
        except ctr.CtrError:
            errors += 1
        try:
            robot.solve_ivp(q, psi)
        except ctr.CtrError:
            pass
        w = rng.standard_normal(6) * rng.choice(scales[:3])
        assert isinstance(robot.solve(valid, wrench=w).converged, bool)
        assert isinstance(robot.solve(valid, psi0=psi).converged, bool)
        # finite base torsions beyond the integrable (1e300) overflow: an error, never a NaN
        try:
            assert math.isfinite(robot.solve_ivp(valid, psi).energy)
        except ctr.ConvergenceError as e:
            assert "overflowed" in str(e) and e.quantity is not None
            overflows += 1
    assert errors > 0 and overflows > 0


# ---- the mapping of every Rust error variant (calibration, controllers, simulator) ----------

def test_new_classes_in_the_hierarchy() -> None:
    for cls in (ctr.CalibrationDataError, ctr.CalibrationError, ctr.InvalidStartError,
                ctr.SolverError, ctr.OutputError):
        assert issubclass(cls, ctr.CtrError)
    assert issubclass(ctr.CalibrationDataError, ValueError)
    assert issubclass(ctr.InvalidStartError, ValueError)
    assert issubclass(ctr.CalibrationError, RuntimeError)
    assert issubclass(ctr.SolverError, RuntimeError)
    assert issubclass(ctr.OutputError, OSError)


MAPPING = [
    ("model.InvalidCalibrationSetting", ctr.ConfigError,
     {"field": "free[0].max", "value": "1", "source": "calibration settings"},
     "calibration settings: `free[0].max` = 1 is invalid: must be > min"),
    ("model.InvalidData", ctr.CalibrationDataError, {"source": "data.csv", "line": 7},
     "calibration data data.csv, line 7: column `x`: not a number"),
    ("model.CalibrationModel", ctr.CalibrationError, {"label": "c3", "line": 9},
     "calibration: configuration `c3` (line 9): no equilibrium"),
    ("model.Overflow", ctr.ConvergenceError, {"quantity": "position"},
     "the integration of the rod equations overflowed (non-finite tip position) at "
     "q = [-0.25, -0.2, -0.1, 0.0, 0.0, 0.0], psi = [1000000.0, 0.0, 0.0]: these inputs are "
     "beyond what the model can integrate"),
    ("mpc.Model", ctr.NotFiniteError, {"argument": "q", "index": 2},
     "`q[2]` is not finite (NaN)"),
    ("mpc.Parse", ctr.ConfigError, {"source": "s.toml", "field": None}, "s.toml: line 1"),
    ("mpc.Io", ctr.ConfigError, {"source": "s.toml"}, "cannot read s.toml: not found"),
    ("mpc.InvalidSetting", ctr.ConfigError,
     {"source": "mpc", "field": "horizon", "value": "1"},
     "mpc: field `horizon` = 1 is invalid: must be in 2..=50"),
    ("mpc.Dimension", ctr.DimensionError,
     {"argument": "q_meas", "expected": 6, "actual": 5}, "`q_meas` has length 5, expected 6"),
    ("mpc.NotFinite", ctr.NotFiniteError, {"argument": "reference", "index": (3, 1)},
     "`reference[3][1]` is not finite (inf)"),
    ("mpc.InvalidStart", ctr.InvalidStartError, {},
     "scenario start: start_q breaks a joint limit"),
    ("mpc.Qp", ctr.SolverError, {}, "QP solver setup failed: bad pattern"),
    ("mpc.Output", ctr.OutputError, {"path": "/out/x.csv"}, "cannot write /out/x.csv: denied"),
]


@pytest.mark.parametrize(("variant", "cls", "attrs", "message"), MAPPING,
                         ids=[m[0] for m in MAPPING])
def test_every_variant_maps_to_its_class(variant: str, cls: type, attrs: dict,
                                         message: str) -> None:
    with pytest.raises(cls) as e:
        ctr._ctr._raise_error(variant)
    assert str(e.value) == message and e.value.message == message
    assert type(e.value) is cls
    for k, v in attrs.items():
        assert getattr(e.value, k) == v, k
    assert e.value.row is None


def test_raise_error_rejects_unknown_variants() -> None:
    with pytest.raises(ValueError, match="unknown error variant"):
        ctr._ctr._raise_error("mpc.Nope")


def test_shape_errors_are_dimension_errors_of_the_ctr_hierarchy() -> None:
    """Issue 21, point 2: a wrong shape is a ctr.DimensionError (still a ValueError) naming the
    argument, the allowed shape and the given one."""
    r = ctr.Robot.khadem2020()
    q = np.array([-0.25, -0.2, -0.1, 0.3, -0.5, 1.0])
    with pytest.raises(ctr.DimensionError) as e:
        r.solve(q[:5])
    assert isinstance(e.value, ctr.CtrError) and isinstance(e.value, ValueError)
    assert (e.value.argument, e.value.expected_shape, e.value.actual_shape) == ("q", "(6,)", (5,))
    tip = r.solve(q).tip
    mpc = ctr.Mpc(r)
    ref = np.tile(tip, (mpc.horizon + 1, 1))
    with pytest.raises(ctr.DimensionError) as e:
        mpc.step(q, tip, ref[:5])
    assert e.value.argument == "reference" and e.value.actual_shape == (5, 3), str(e.value)
    with pytest.raises(ctr.DimensionError) as e:
        r.solve_batch(np.zeros((3, 5)))
    assert e.value.actual_shape == (3, 5) and "(M, 6)" in str(e.value)


def test_parse_errors_name_the_field_they_are_about(tmp_path: Path) -> None:
    """Issue 21, point 2: ConfigError.field names an unknown or mistyped field, from a dict (its
    path) and from a TOML file; a syntax error names none."""
    r = ctr.Robot.khadem2020()
    with pytest.raises(ctr.ConfigError) as e:
        ctr.Mpc(r, {"horizn": 5})
    assert e.value.field == "horizn" and "unknown field" in str(e.value)
    with pytest.raises(ctr.ConfigError) as e:
        ctr.Mpc(r, {"horizon": "x"})
    assert e.value.field == "horizon"
    with pytest.raises(ctr.ConfigError) as e:
        ctr.Robot.from_dict({"name": "x", "tubes": [{"inner_radius_mm": 1.0}]})
    assert e.value.field == "tubes[0].inner_radius_mm"
    toml = tmp_path / "mpc.toml"
    toml.write_text("horizon = 5\nhorizn = 3\n")
    with pytest.raises(ctr.ConfigError) as e:
        ctr.Mpc(r, str(toml))
    assert e.value.field == "horizn" and e.value.source == str(toml)
    toml.write_text("horizon = \n")
    with pytest.raises(ctr.ConfigError) as e:
        ctr.Mpc(r, str(toml))
    assert e.value.field is None


def test_no_rust_spelling_in_messages_and_reprs() -> None:
    """Issue 21, point 2: messages name the argument in Python terms, never Rust's."""
    r = ctr.Robot.khadem2020()
    with pytest.raises(TypeError, match=r"`robot`: expected a ctr.Robot .*from_toml.*got str"):
        ctr.Mpc("robot.toml")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"`robot`: expected a ctr.Robot .*got dict"):
        ctr.JacobianController({"name": "x"})  # type: ignore[arg-type]
    with pytest.raises(ValueError) as e:
        r.sample_joints(-1)
    assert str(e.value) == "`m`: expected an integer >= 0, got -1"
    with pytest.raises(ValueError) as e:
        r.sample_joints(2**70)
    assert "below 2**64" in str(e.value) and "18446744073709551615" not in str(e.value)


def test_a_modulus_written_in_gpa_is_refused_with_the_plausible_range() -> None:
    """Issue 21, point 2: `youngs_modulus_pa = 10.25` (GPa meant) was accepted. The moduli
    must lie in the documented plausible range 1e7..1e12 Pa, which holds the paper's tubes
    (E = 10.25 GPa for tube 1 up to 68.6 GPa); the error names the tube, field and range."""
    base = ctr.Robot.khadem2020().config
    for field, value in [("youngs_modulus_pa", 10.25), ("shear_modulus_pa", 29.5),
                         ("youngs_modulus_pa", 5e12)]:
        d = copy.deepcopy(base)
        d["tubes"][1][field] = value
        with pytest.raises(ctr.ConfigError, match=r"\[1e7, 1e12\] Pa") as info:
            ctr.Robot.from_dict(d)
        assert info.value.field == field and info.value.tube == 2 and info.value.value == value
    for tube in base["tubes"]:  # the paper's own values are inside
        assert 1e7 <= tube["youngs_modulus_pa"] <= 1e12
