"""Joint limits from Python (issue 21, point 1): one check for a joint vector and a batch, the
same implementation as `ctr-control fk`'s row check; samples inside every limit; the NMPC names
the limit an infeasible start breaks."""

from __future__ import annotations

import numpy as np
import pytest

import ctr

PAPER = ctr.Robot.khadem2020()


def two_tube(rotation_range: list[list[float]] | None = None) -> ctr.Robot:
    limits: dict[str, object] = {
        "min_base_m": [-0.30, -0.20],
        "entry_margin_m": 0.002,
        "collar_gap_m": 0.01,
        "tip_gap_m": 0.005,
        "max_translation_rate_m_s": 0.01,
        "max_rotation_rate_rad_s": 1.0,
    }
    if rotation_range is not None:
        limits["rotation_range_rad"] = rotation_range
    tube = {
        "inner_radius_m": 0.35e-3, "outer_radius_m": 0.55e-3, "straight_length_m": 0.25,
        "curved_length_m": 0.1, "curvature_x_1_m": 15.0, "youngs_modulus_pa": 50e9,
        "shear_modulus_pa": 20e9,
    }
    outer = dict(tube, inner_radius_m=0.7e-3, outer_radius_m=0.9e-3, straight_length_m=0.15,
                 curvature_x_1_m=5.0)
    return ctr.Robot.from_dict({"name": "two", "tubes": [tube, outer], "limits": limits})


def test_the_issue_repro_is_refused_naming_min_base_of_tube_3() -> None:
    q = [-0.45, -0.37, -0.30, 0.0, 0.0, 0.0]
    PAPER.check_joints(q)  # kinematically valid: the ordering holds
    with pytest.raises(ctr.JointLimitError) as e:
        PAPER.check_limits(q)
    assert isinstance(e.value, ctr.InvalidJointError) and isinstance(e.value, ctr.CtrError)
    assert e.value.limit == "min_base_m" and e.value.tube == 3
    assert e.value.value == pytest.approx(-0.30) and e.value.violation > 0
    assert "beta_3" in str(e.value) and "min_base_m[3]" in str(e.value)
    assert not PAPER.within_limits(q)


def test_collar_gap_and_entry_margin_violations_are_named() -> None:
    r = two_tube()
    ok = [-0.10, -0.05, 0.0, 0.0]
    r.check_limits(ok)
    with pytest.raises(ctr.JointLimitError) as e:
        r.check_limits([-0.10, -0.001, 0.0, 0.0])  # past -entry_margin
    assert e.value.limit == "entry_margin_m"
    with pytest.raises(ctr.JointLimitError) as e:
        r.check_limits([-0.10, -0.095, 0.0, 0.0])  # carriages 5 mm apart, 10 mm needed
    assert e.value.limit == "collar_gap_m" and e.value.tube == 1


def test_ordering_errors_stay_invalid_joint_errors_and_shapes_are_checked() -> None:
    with pytest.raises(ctr.InvalidJointError) as e:
        PAPER.check_limits([-0.1, -0.2, -0.3, 0, 0, 0])
    assert not isinstance(e.value, ctr.JointLimitError)
    with pytest.raises(ctr.DimensionError, match=r"`q`: expected .*\(6,\), got shape \(5,\)"):
        PAPER.check_limits([0.0] * 5)
    with pytest.raises(ctr.DimensionError, match=r"`q`: expected .*got shape \(4, 5\)") as e:
        PAPER.within_limits(np.zeros((4, 5)))
    assert e.value.argument == "q" and e.value.actual_shape == (4, 5)


def test_within_limits_is_check_limits_row_by_row() -> None:
    rng = np.random.default_rng(3)
    qs = PAPER.sample_joints(200, seed=5)
    # push some rows outside: stroke, ordering, rotation, non-finite
    bad = qs.copy()
    bad[::4, 2] = -0.30
    bad[1::4, 0] = bad[1::4, 1] + 0.01
    bad[2::8, 3] = np.nan
    both = np.vstack([qs, bad, rng.uniform(-0.5, 0.0, (50, 6))])
    mask = PAPER.within_limits(both)
    assert mask.dtype == np.bool_ and mask.shape == (both.shape[0],)
    for q, m in zip(both, mask):
        try:
            PAPER.check_limits(q)
            expected = True
        except ctr.CtrError:
            expected = False
        assert m == expected
    assert mask[:200].all() and not mask[200::4][:50].any()
    assert PAPER.within_limits(qs[0]) is True


def test_sample_joints_respect_every_limit_including_rotation_ranges() -> None:
    r = two_tube(rotation_range=[[-0.5, 0.5], [1.0, 2.0]])
    qs = r.sample_joints(500, seed=1)
    assert r.within_limits(qs).all()
    assert qs[:, 2].min() >= -0.5 and qs[:, 2].max() <= 0.5
    assert qs[:, 3].min() >= 1.0 and qs[:, 3].max() <= 2.0
    # without a rotation range: the whole circle, as before
    q0 = PAPER.sample_joints(500, seed=1)
    assert PAPER.within_limits(q0).all()
    assert q0[:, 3:].min() < -2.5 and q0[:, 3:].max() > 2.5


def test_mpc_names_the_limit_an_infeasible_start_breaks() -> None:
    q = np.array([-0.45, -0.37, -0.30, 0.0, 0.0, 0.0])
    tip = PAPER.solve(q).tip
    mpc = ctr.Mpc(PAPER)
    ref = np.tile(tip, (mpc.horizon + 1, 1))
    step = mpc.step(q, tip, ref)
    assert step.status == "hold"
    assert step.hold_reason is not None and "stroke" in step.hold_reason, step.hold_reason
    assert "beta_3" in step.hold_reason
    np.testing.assert_array_equal(step.command, q)
