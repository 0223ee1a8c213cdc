"""The model API: shapes, dtypes and values (against closed forms, finite differences and
the independent Rust reference data)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import ctr
from conftest import DATA, REPO, ROBOT_TOML, read_csv

REFERENCE = REPO / "crates" / "ctr-model" / "tests" / "data" / "khadem2020_reference.csv"


def test_robot_from_toml_describes_table_1(robot: ctr.Robot) -> None:
    assert robot.name == "khadem2020"
    assert robot.n_tubes == 3 and robot.n_joints == 6
    assert [t["name"] for t in robot.tubes] == ["inner", "middle", "outer"]
    inner = robot.tubes[0]
    assert inner["length_m"] == pytest.approx(0.431 + 0.103)
    np.testing.assert_array_equal(inner["curvature_1_m"], [21.3, 0.0])
    # E I for a tube of radii 0.35/0.55 mm and E = 10.25 GPa
    ei = 10.25e9 * math.pi * (0.55e-3**4 - 0.35e-3**4) / 4
    assert inner["bending_stiffness_n_m2"] == pytest.approx(ei, rel=1e-12)
    lim = robot.limits
    np.testing.assert_array_equal(lim["min_base_m"], [-0.5, -0.4, -0.28])
    assert lim["min_base_m"].dtype == np.float64
    assert lim["entry_margin_m"] == 0.005 and lim["collar_gap_m"] == 0.010
    assert lim["rotation_range_rad"] is None
    assert robot == ctr.Robot.khadem2020()


def test_from_dict_and_toml_round_trip(robot: ctr.Robot) -> None:
    d = robot.config
    assert d["tubes"][1]["youngs_modulus_pa"] == 68.6e9
    again = ctr.Robot.from_dict(d)
    assert again == robot
    assert ctr.Robot.from_toml_str(robot.to_toml()) == robot
    # defaults of the description fill in: no limits table, unnamed tubes
    d2 = {"tubes": [dict(t) for t in d["tubes"]]}
    for t in d2["tubes"]:
        del t["name"]
    r2 = ctr.Robot.from_dict(d2)
    assert [t["name"] for t in r2.tubes] == ["tube1", "tube2", "tube3"]
    np.testing.assert_allclose(r2.limits["min_base_m"], [-t["length_m"] for t in r2.tubes])


def test_numpy_values_inside_a_description(robot: ctr.Robot) -> None:
    # what the module returns (numpy arrays and scalars) goes back in
    d = robot.config
    d["limits"] = robot.limits
    d["tubes"][0]["youngs_modulus_pa"] = np.float64(d["tubes"][0]["youngs_modulus_pa"])
    assert ctr.Robot.from_dict(d) == robot
    d["limits"]["min_base_m"] = np.array([-0.3, -0.2, -0.1])
    np.testing.assert_array_equal(ctr.Robot.from_dict(d).limits["min_base_m"], [-0.3, -0.2, -0.1])
    # a masked entry is a missing number, not a silent value
    d["limits"]["min_base_m"] = np.ma.masked_array([-0.3, -0.2, -0.1], mask=[0, 1, 0])
    with pytest.raises(ctr.ConfigError, match=r"field `limits\.min_base_m\[1\]`"):
        ctr.Robot.from_dict(d)


def test_rotation_range_limit_is_an_array() -> None:
    d = ctr.Robot.khadem2020().config
    d["limits"]["rotation_range_rad"] = [[-1.0, 1.0], [-2.0, 2.0], [-3.0, 3.0]]
    lim = ctr.Robot.from_dict(d).limits
    assert lim["rotation_range_rad"].shape == (3, 2)
    np.testing.assert_array_equal(lim["rotation_range_rad"][2], [-3.0, 3.0])


def test_settings_are_a_dict_of_model_settings(robot: ctr.Robot) -> None:
    s = robot.settings
    assert s["bvp_tolerance"] == 1e-9 and s["max_newton_iterations"] == 30
    coarse = robot.with_settings({"max_step_m": 0.2, "extrapolation_columns": 2})
    assert coarse.settings["max_step_m"] == 0.2 and coarse.settings["bvp_tolerance"] == 1e-9
    assert coarse != robot
    r = ctr.Robot.from_toml(ROBOT_TOML, settings={"bvp_tolerance": 1e-11})
    assert r.solve([-0.25, -0.2, -0.1, 0.3, -0.5, 1.0]).residual < 1e-11


def test_solve_shapes_dtypes_and_physics(robot: ctr.Robot, q0: np.ndarray) -> None:
    sol = robot.solve(q0)
    assert sol.converged and sol.status == "converged" and sol.is_stable
    assert sol.start in ("continuation_from_aligned", "alternative_winding")
    for name, shape in [("q", (6,)), ("psi", (3,)), ("tip", (3,)), ("rotation", (3, 3)),
                        ("residuals", (3,)), ("wrench", (6,))]:
        a = getattr(sol, name)
        assert isinstance(a, np.ndarray) and a.dtype == np.float64 and a.shape == shape, name
    np.testing.assert_array_equal(sol.q, q0)
    # the residuals come from the final pass through the integrator, the norm from the solver's
    # last Newton evaluation: equal up to round-off (1e-13 1/m) when converged to 1e-15
    assert sol.residual < 1e-9 and np.abs(sol.residuals).max() <= sol.residual * 1.0001 + 1e-13
    assert sol.stability > 0 and sol.stability == pytest.approx(sol.stability_min_singular_value)
    assert sol.energy > 0 and not sol.loaded and sol.iterations > 0 and sol.snaps == 0
    r = sol.rotation
    # orthonormal up to the integration accuracy (the integrator does not re-orthonormalise)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-8)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-8)
    # the tip lies on the backbone, which ends there; the backbone has the tip arc length
    bb = sol.frames(1e-3)
    np.testing.assert_allclose(bb.position[-1], sol.tip, atol=1e-12)
    np.testing.assert_allclose(bb.rotation[-1], r, atol=1e-12)
    assert bb.s[0] == 0.0 and bb.s[-1] == pytest.approx(q0[0] + robot.tubes[0]["length_m"])
    np.testing.assert_array_equal(bb.position, sol.backbone(1e-3))
    assert bb.torsion.shape == (len(bb), 3) and bb.twist.shape == (len(bb), 3)
    steps = np.linalg.norm(np.diff(bb.position, axis=0), axis=1)
    assert steps.max() <= 1e-3 + 1e-12
    # torsion at s = 0 is psi; after a tube's end it keeps its (zero) distal value
    np.testing.assert_allclose(bb.torsion[0], sol.psi, atol=1e-12)
    assert abs(bb.torsion[-1, 2]) < 1e-8


def test_aligned_untwisted_robot_bends_in_a_plane(robot: ctr.Robot) -> None:
    """All tubes at theta = 0: psi = 0 is the solution and the robot bends in the y-z plane
    (closed form of the Rust docs)."""
    sol = robot.solve([-0.25, -0.2, -0.1, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(sol.psi, 0.0, atol=1e-12)
    assert abs(sol.tip[0]) < 1e-12 and sol.tip[2] > 0.2
    ivp = robot.solve_ivp([-0.25, -0.2, -0.1, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(ivp.residual, 0.0, atol=1e-12)
    np.testing.assert_allclose(ivp.tip, sol.tip, atol=1e-14)


def test_one_straight_tube_is_a_straight_line() -> None:
    tube = {"inner_radius_m": 0.3e-3, "outer_radius_m": 0.5e-3, "straight_length_m": 0.2,
            "curved_length_m": 0.0, "youngs_modulus_pa": 50e9, "shear_modulus_pa": 20e9}
    r = ctr.Robot.from_dict({"tubes": [tube]})
    sol = r.solve([-0.05, 0.7])
    np.testing.assert_allclose(sol.tip, [0.0, 0.0, 0.15], atol=1e-12)
    c = sol.compliance()
    # a cantilever of length l: lateral compliance l^3 / (3 E I), axially rigid
    ei = 50e9 * math.pi * (0.5e-3**4 - 0.3e-3**4) / 4
    assert c[0, 0] == pytest.approx(0.15**3 / (3 * ei), rel=1e-6)
    assert c[1, 1] == pytest.approx(c[0, 0], rel=1e-9) and abs(c[2, 2]) < 1e-12


def test_matches_the_independent_reference_solutions(robot: ctr.Robot) -> None:
    """crates/ctr-model/tests/data: RK4 with a fixed 20 um step and finite-difference Newton,
    an independent method; same tolerances as the Rust test."""
    header, rows = read_csv(REFERENCE)
    assert header[:6] == ["beta1", "beta2", "beta3", "theta1", "theta2", "theta3"]
    data = np.array(rows, dtype=np.float64)
    q, psi, tip = data[:, 0:6], data[:, 6:9], data[:, 9:12]
    for i in range(len(data)):
        sol = robot.solve(q[i], psi0=psi[i])
        assert sol.converged
        np.testing.assert_allclose(sol.psi, psi[i], atol=1e-5)
        assert np.linalg.norm(sol.tip - tip[i]) < 1e-6
    batch = robot.solve_batch(q, psi0=psi)
    assert np.linalg.norm(batch.tip - tip, axis=1).max() < 1e-6


def test_ivp_at_the_bvp_solution_reproduces_it(robot: ctr.Robot, q0: np.ndarray) -> None:
    sol = robot.solve(q0)
    ivp = robot.solve_ivp(q0, sol.psi)
    assert ivp.dtip is None and ivp.dresidual is None
    np.testing.assert_array_equal(ivp.tip, sol.tip)
    np.testing.assert_array_equal(ivp.rotation, sol.rotation)
    assert ivp.energy == sol.energy
    # the solver's own residual comes from its derivative pass: equal up to rounding
    assert np.abs(ivp.residual).max() == pytest.approx(sol.residual, abs=1e-13)


def test_ivp_derivatives_match_finite_differences(robot: ctr.Robot, q0: np.ndarray) -> None:
    psi = np.array([0.4, -0.3, 0.2])
    d = robot.ivp_derivatives(q0, psi)
    assert d.dtip is not None and d.dresidual is not None
    assert d.dtip.shape == (3, 9) and d.dresidual.shape == (3, 9)
    x = np.concatenate([q0, psi])
    h = 1e-6
    for k in range(9):
        xp, xm = x.copy(), x.copy()
        xp[k] += h
        xm[k] -= h
        a, b = robot.solve_ivp(xp[:6], xp[6:]), robot.solve_ivp(xm[:6], xm[6:])
        np.testing.assert_allclose(d.dtip[:, k], (a.tip - b.tip) / (2 * h), atol=2e-6)
        np.testing.assert_allclose(d.dresidual[:, k], (a.residual - b.residual) / (2 * h),
                                   atol=2e-4, rtol=1e-5)


def test_jacobian_matches_finite_differences_of_solves(robot: ctr.Robot, q0: np.ndarray) -> None:
    j = robot.jacobian(q0)
    assert j.shape == (3, 6) and j.dtype == np.float64
    np.testing.assert_array_equal(j, robot.solve(q0).jacobian())
    h = 1e-6
    base = robot.solve(q0)
    for k in range(6):
        qp, qm = q0.copy(), q0.copy()
        qp[k] += h
        qm[k] -= h
        fd = (robot.solve(qp, psi0=base.psi).tip - robot.solve(qm, psi0=base.psi).tip) / (2 * h)
        np.testing.assert_allclose(j[:, k], fd, atol=1e-5, rtol=1e-5)


def test_compliance_matches_a_small_tip_force(robot: ctr.Robot, q0: np.ndarray) -> None:
    c = robot.compliance(q0)
    assert c.shape == (3, 3)
    base = robot.solve(q0)
    f = 1e-3
    for k in range(3):
        w = np.zeros(6)
        w[k] = f
        loaded = robot.solve(q0, wrench=w)
        assert loaded.converged and loaded.loaded
        np.testing.assert_array_equal(loaded.wrench, w)
        np.testing.assert_allclose((loaded.tip - base.tip) / f, c[:, k], rtol=2e-2, atol=1e-6)
    # compliance of a loaded solution too, and a zero wrench is the load-free solution
    assert robot.compliance(q0, wrench=[0.01, 0, 0, 0, 0, 0]).shape == (3, 3)
    zero = robot.solve(q0, wrench=np.zeros(6))
    assert not zero.loaded
    np.testing.assert_array_equal(zero.tip, base.tip)


def test_warm_start_from_psi0(robot: ctr.Robot, q0: np.ndarray) -> None:
    cold = robot.solve(q0)
    warm = robot.solve(q0, psi0=cold.psi + 1e-3)
    assert warm.start == "warm" and warm.converged
    np.testing.assert_allclose(warm.tip, cold.tip, atol=1e-9)
    # with a wrench, psi0 may also carry the two moment unknowns
    w = [0.01, 0.0, 0.0, 0.0, 0.0, 0.0]
    loaded = robot.solve(q0, wrench=w)
    again = robot.solve(q0, psi0=np.concatenate([loaded.psi, [0.0, 0.0]]), wrench=w)
    np.testing.assert_allclose(again.tip, loaded.tip, atol=1e-9)


def test_inputs_may_be_lists_ints_float32_or_strided_views(robot: ctr.Robot) -> None:
    q = [-0.25, -0.2, -0.1, 0.3, -0.5, 1.0]
    a = robot.solve(q)
    b = robot.solve(np.array(q, dtype=np.float32))
    np.testing.assert_allclose(a.tip, b.tip, atol=1e-6)
    strided = np.zeros((6, 3))
    strided[:, 1] = q
    assert not strided[:, 1].flags["C_CONTIGUOUS"]
    np.testing.assert_array_equal(robot.solve(strided[:, 1]).tip, a.tip)
    batch = robot.solve_batch(np.asfortranarray(np.tile(q, (3, 1))))
    np.testing.assert_array_equal(batch.tip, np.tile(a.tip, (3, 1)))
    ints = robot.solve_ivp(np.array([0, 0, 0, 0, 0, 0]), np.array([0, 0, 0]))
    assert ints.tip.dtype == np.float64


def test_equilibria_are_sorted_by_energy(robot: ctr.Robot, q0: np.ndarray) -> None:
    all_eq = robot.equilibria(q0, n_starts=8)
    assert len(all_eq) >= 1
    energies = [e.energy for e in all_eq]
    assert energies == sorted(energies)
    assert all(e.converged and e.residual < 1e-9 for e in all_eq)
    cold = robot.solve(q0)
    assert any(np.allclose(e.psi, cold.psi, atol=1e-6) for e in all_eq)


def test_scaled_moduli(robot: ctr.Robot, q0: np.ndarray) -> None:
    stiff = robot.with_scaled_moduli([2.0, 2.0, 2.0], [2.0, 2.0, 2.0])
    assert stiff.tubes[0]["bending_stiffness_n_m2"] == pytest.approx(
        2 * robot.tubes[0]["bending_stiffness_n_m2"])
    # scaling all moduli together leaves the load-free shape unchanged, halves the compliance
    np.testing.assert_allclose(stiff.solve(q0).tip, robot.solve(q0).tip, atol=1e-9)
    np.testing.assert_allclose(stiff.compliance(q0), robot.compliance(q0) / 2, rtol=1e-6,
                               atol=1e-9)


def test_sample_joints_is_seeded_and_valid(robot: ctr.Robot) -> None:
    a = robot.sample_joints(50, seed=7)
    assert a.shape == (50, 6) and a.dtype == np.float64
    np.testing.assert_array_equal(a, robot.sample_joints(50, seed=7))
    assert not np.array_equal(a, robot.sample_joints(50, seed=8))
    lim = robot.limits
    for q in a:
        robot.check_joints(q)
        assert np.all(q[:3] >= lim["min_base_m"]) and q[2] <= -lim["entry_margin_m"]
        assert np.all(np.abs(q[3:]) <= math.pi)
    assert robot.sample_joints(0).shape == (0, 6)


def test_the_native_module_is_an_abi3_extension() -> None:
    import sys

    if sys.platform.startswith("linux"):
        assert ctr._ctr.__file__ is not None and ctr._ctr.__file__.endswith(".abi3.so")


def test_module_constants() -> None:
    assert ctr.MAX_TUBES == 6
    assert isinstance(ctr.__version__, str) and ctr.__version__.count(".") == 2
    assert DATA.is_dir()


def test_backbone_of_a_loaded_solution(robot: ctr.Robot, q0: np.ndarray) -> None:
    """`Solution.backbone` / `frames` of a solution with a tip wrench sample the loaded
    equilibrium (ctr_model::calibrate::equilibrium_backbone): from the entry to the loaded tip."""
    free = robot.solve(q0)
    w = np.array([0.05, -0.03, 0.02, 0.0, 0.0, 1e-4])
    loaded = robot.solve(q0, wrench=w)
    assert loaded.converged and loaded.loaded
    b = loaded.frames(2e-3)
    p = b.position
    np.testing.assert_allclose(p[0], np.zeros(3), atol=1e-15)
    # to the integrator's accuracy (the samples are extra step boundaries)
    np.testing.assert_allclose(p[-1], loaded.tip, atol=1e-6)
    np.testing.assert_allclose(b.rotation[-1], loaded.rotation, atol=1e-5)
    assert np.all(np.diff(b.s) > 0) and np.all(np.diff(b.s) <= 2e-3 + 1e-12)
    assert b.torsion.shape == (len(b), 3) and b.twist.shape == (len(b), 3)
    np.testing.assert_array_equal(loaded.backbone(2e-3), p)
    assert np.linalg.norm(p[-1] - free.tip) > 1e-4  # the load bends the robot
    # a vanishing load gives the load-free backbone
    tiny = robot.solve(q0, wrench=[1e-7, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(tiny.backbone(2e-3), free.backbone(2e-3), atol=1e-6)
