//! The calibration Jacobian (implicit function theorem through dual numbers, analytic base
//! frame, moving nearest points) against central finite differences of the residuals.
mod common;

use common::*;
use ctr_model::calibrate::{
    BaseFrameConfig, CalibrationSettings, FreeParameter, ParameterKind, SimulationOptions,
    linearize, simulate,
};
use ctr_model::*;

#[test]
fn calibration_jacobian_matches_finite_differences() {
    let robot = Robot::khadem2020();
    let mut r = rng(81);
    let base = BaseFrameConfig {
        position_m: [0.01, -0.02, 0.03],
        rotation_rad: [0.2, -0.1, 0.4],
    };
    // three configurations, one with a tip force; tips and backbone points
    let mut configs = Vec::new();
    for k in 0..3 {
        let q = random_q(&robot, &mut r);
        let f = (k == 1).then_some([0.05, -0.03, 0.02]);
        configs.push((q, f));
    }
    let opt = SimulationOptions {
        tip_noise_m: 1e-3,
        backbone_points: 6,
        backbone_noise_m: 2e-3,
        base_frame: base.clone(),
        ..Default::default()
    };
    let data = simulate(&robot, &configs, &opt, || normal(&mut r)).unwrap();
    let free = vec![
        FreeParameter::tube(ParameterKind::YoungsModulus, 1),
        FreeParameter::tube(ParameterKind::YoungsModulus, 2),
        FreeParameter::tube(ParameterKind::ShearModulus, 1),
        FreeParameter::tube(ParameterKind::ShearModulus, 3),
        FreeParameter::tube(ParameterKind::Curvature, 1),
        FreeParameter::tube(ParameterKind::Curvature, 2),
        FreeParameter::tube(ParameterKind::StraightLength, 1),
        FreeParameter::tube(ParameterKind::StraightLength, 3),
        FreeParameter::base(ParameterKind::BasePositionX),
        FreeParameter::base(ParameterKind::BasePositionZ),
        FreeParameter::base(ParameterKind::BaseRotationX),
        FreeParameter::base(ParameterKind::BaseRotationY),
        FreeParameter::base(ParameterKind::BaseRotationZ),
    ];
    let settings = CalibrationSettings {
        free: Some(free),
        base_frame: BaseFrameConfig {
            position_m: [0.012, -0.018, 0.031],
            rotation_rad: [0.21, -0.09, 0.41],
        },
        model: ModelSettings {
            max_step_m: 0.01,
            bvp_tolerance: 1e-13,
            ..ModelSettings::default()
        },
        ..Default::default()
    };
    // a point away from the truth, so that the residuals are not small
    let t = &robot.config().tubes;
    let values = [
        t[0].youngs_modulus_pa * 1.1,
        t[1].youngs_modulus_pa * 0.9,
        t[0].shear_modulus_pa * 0.95,
        t[2].shear_modulus_pa * 1.05,
        t[0].curvature_x_1_m * 1.03,
        t[1].curvature_x_1_m * 0.97,
        t[0].straight_length_m + 0.002,
        t[2].straight_length_m - 0.001,
        0.013,
        0.029,
        0.01,
        -0.02,
        0.015,
    ];
    let lin = linearize(&robot, &data, &settings, &values).unwrap();
    assert_eq!(lin.jacobian.nrows(), 3 * (3 + 3 * 6));
    assert!(
        lin.residuals.amax() > 1.0,
        "residuals are not trivially small"
    );
    for k in 0..values.len() {
        let h = match k {
            0..=3 => 1e-6 * values[k],
            4 | 5 => 1e-6 * values[k],
            _ => 1e-7,
        };
        let mut vp = values;
        vp[k] += h;
        let mut vm = values;
        vm[k] -= h;
        let p = linearize(&robot, &data, &settings, &vp).unwrap().residuals;
        let m = linearize(&robot, &data, &settings, &vm).unwrap().residuals;
        let fd = (p - m) / (2.0 * h);
        let col = lin.jacobian.column(k);
        let scale = fd.amax().max(col.amax());
        let err = (&fd - col).amax();
        println!(
            "{}: column max {scale:.3e}, max error {err:.3e}",
            lin.names[k]
        );
        assert!(
            err < 2e-5 * scale,
            "{}: max |fd - exact| = {err:.3e} (column scale {scale:.3e})",
            lin.names[k]
        );
    }
}
