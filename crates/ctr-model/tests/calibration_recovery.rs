//! Calibration on synthetic data from a robot with known parameters: the fit recovers them
//! within the confidence it states.
mod common;

use common::*;
use ctr_model::calibrate::{
    BaseFrameConfig, CalibrationSettings, CalibrationStatus, FreeParameter, ParameterKind,
    SimulationOptions, simulate,
};
use ctr_model::*;

/// The factors of the sample data generator (examples/gen_calibration_sample.rs).
const FACTORS: [(f64, f64, f64); 3] = [(1.0, 1.10, 0.95), (1.15, 0.85, 1.08), (0.90, 1.20, 1.10)];

fn truth_value(truth: &Robot, p: &calibrate::FittedParameter) -> f64 {
    let t = &truth.config().tubes[p.tube.unwrap() - 1];
    match p.parameter {
        ParameterKind::YoungsModulus => t.youngs_modulus_pa,
        ParameterKind::ShearModulus => t.shear_modulus_pa,
        ParameterKind::Curvature => t.curvature_x_1_m,
        ParameterKind::StraightLength => t.straight_length_m,
        _ => unreachable!(),
    }
}

/// The small tip-only problem of two tests: E_2 and G_1 free.
fn free_e2_g1() -> Vec<FreeParameter> {
    vec![
        FreeParameter::tube(ParameterKind::YoungsModulus, 2),
        FreeParameter::tube(ParameterKind::ShearModulus, 1),
    ]
}

/// Its start: the truth with E_2 and G_1 at their nominal values (the other parameters at
/// their true values).
fn start_e2_g1(truth: &Robot, nominal: &Robot) -> Robot {
    let mut start = truth.config().clone();
    start.tubes[1].youngs_modulus_pa = nominal.config().tubes[1].youngs_modulus_pa;
    start.tubes[0].shear_modulus_pa = nominal.config().tubes[0].shear_modulus_pa;
    Robot::new(start).unwrap()
}

#[test]
fn recovers_moduli_and_curvatures_from_tips_and_backbone_points() {
    let nominal = Robot::khadem2020();
    let truth = scaled_robot(&FACTORS);
    let mut r = rng(2021);
    let configs: Vec<(Vec<f64>, Option<[f64; 3]>)> = (0..25)
        .map(|_| (random_q(&nominal, &mut r), None))
        .collect();
    let opt = SimulationOptions {
        tip_noise_m: 2e-4,
        backbone_points: 10,
        backbone_noise_m: 5e-4,
        ..Default::default()
    };
    let data = simulate(&truth, &configs, &opt, || normal(&mut r)).unwrap();
    // the weights match the noise, so the residual scale should be about 1
    let settings = CalibrationSettings {
        tip_sigma_m: 2e-4,
        backbone_sigma_m: 5e-4,
        ..Default::default()
    };
    let t0 = std::time::Instant::now();
    let cal = calibrate(&nominal, &data, &settings).unwrap();
    println!(
        "fit: {:?} in {} iterations, {} evaluations, {:.2} s; RMS tip {:.3} -> {:.3} mm, backbone {:.3} -> {:.3} mm, scale {:.3}",
        cal.status,
        cal.iterations,
        cal.evaluations,
        t0.elapsed().as_secs_f64(),
        cal.initial_rms_tip_error_m.unwrap() * 1e3,
        cal.rms_tip_error_m.unwrap() * 1e3,
        cal.initial_rms_backbone_m.unwrap() * 1e3,
        cal.rms_backbone_m.unwrap() * 1e3,
        cal.residual_scale
    );
    assert!(cal.reliable, "{:?}", cal.warnings);
    for c in &cal.residuals {
        println!(
            "{} tip {:.3} -> {:.3} mm, backbone {:.3} -> {:.3} mm, stab {:.3e}",
            c.label,
            c.initial_tip_error_m.unwrap() * 1e3,
            c.tip_error_m.unwrap() * 1e3,
            c.initial_backbone_rms_m.unwrap() * 1e3,
            c.backbone_rms_m.unwrap() * 1e3,
            c.stability
        );
    }
    assert_eq!(
        cal.status,
        CalibrationStatus::Converged,
        "{:?}",
        cal.warnings
    );
    assert!(cal.warnings.is_empty(), "{:?}", cal.warnings);
    assert!(cal.identifiability.is_full_rank());
    assert!(
        (0.85..1.15).contains(&cal.residual_scale),
        "residual scale {}",
        cal.residual_scale
    );
    let mut z2 = 0.0;
    for p in &cal.parameters {
        let truth_v = truth_value(&truth, p);
        let se = p.standard_error.unwrap();
        let [lo, hi] = p.confidence_interval.unwrap();
        let z = (p.value - truth_v) / se;
        println!(
            "{:<18} truth {:.5e} fit {:.5e} +- {:.2e} ({:.3}%), 95% CI [{:.5e}, {:.5e}], z = {z:+.2}",
            p.name,
            truth_v,
            p.value,
            se,
            100.0 * se / truth_v,
            lo,
            hi
        );
        // every parameter within 3.5 standard errors, and the errors are small
        assert!(z.abs() < 3.5, "{}: z = {z}", p.name);
        assert!(
            se / truth_v < 0.02,
            "{}: relative standard error {}",
            p.name,
            se / truth_v
        );
        z2 += z * z;
    }
    // the stated errors are neither far too small nor far too large: sum of z^2 over the 8
    // parameters is chi-square with 8 degrees of freedom (99.9% range [0.86, 26.1])
    assert!((0.86..26.1).contains(&z2), "sum z^2 = {z2}");
    // the calibrated robot reproduces the true tips to the noise level
    let fitted = cal.robot().unwrap();
    let reloaded = Robot::from_toml_str(&cal.robot_toml(), "<calibrated>").unwrap();
    assert_eq!(reloaded.config(), fitted.config());
    let s = ModelSettings::default();
    for (q, _) in configs.iter().take(5) {
        let a = solve(&fitted, &s, q, None).unwrap().tip.position;
        let b = solve(&truth, &s, q, None).unwrap().tip.position;
        assert!((a - b).norm() < 2e-4, "{}", (a - b).norm());
    }
}

#[test]
fn confidence_intervals_cover_the_truth_at_their_stated_rate() {
    // 40 noise realisations of a small tip-only problem (E_2 and G_1 free): the 90% intervals
    // must contain the truth about 90% of the time (binomial(80, 0.9): 99.9% in [62, 79])
    let nominal = Robot::khadem2020();
    let truth = scaled_robot(&FACTORS);
    let mut r = rng(7);
    let configs: Vec<(Vec<f64>, Option<[f64; 3]>)> = (0..12)
        .map(|_| (random_q(&nominal, &mut r), None))
        .collect();
    let opt = SimulationOptions {
        tip_noise_m: 5e-4,
        ..Default::default()
    };
    let settings = CalibrationSettings {
        free: Some(free_e2_g1()),
        confidence_level: 0.9,
        ..Default::default()
    };
    let start = start_e2_g1(&truth, &nominal);
    let mut covered = 0;
    let mut total = 0;
    for _ in 0..40 {
        let data = simulate(&truth, &configs, &opt, || normal(&mut r)).unwrap();
        let cal = calibrate(&start, &data, &settings).unwrap();
        for p in &cal.parameters {
            let [lo, hi] = p.confidence_interval.unwrap();
            let t = truth_value(&truth, p);
            covered += (lo <= t && t <= hi) as usize;
            total += 1;
        }
    }
    println!("90% intervals covered the truth {covered}/{total} times");
    assert!((62..=79).contains(&covered), "coverage {covered}/{total}");
}

#[test]
fn recovers_the_base_frame_and_a_length_offset() {
    let nominal = Robot::khadem2020();
    let mut cfg = nominal.config().clone();
    cfg.tubes[0].straight_length_m += 0.003;
    let truth = Robot::new(cfg).unwrap();
    let base = BaseFrameConfig {
        position_m: [0.004, -0.003, 0.010],
        rotation_rad: [0.02, -0.03, 0.05],
    };
    let mut r = rng(5);
    let configs: Vec<(Vec<f64>, Option<[f64; 3]>)> = (0..15)
        .map(|_| (random_q(&nominal, &mut r), None))
        .collect();
    let opt = SimulationOptions {
        tip_noise_m: 1e-4,
        backbone_points: 8,
        backbone_noise_m: 2e-4,
        base_frame: base.clone(),
        ..Default::default()
    };
    let data = simulate(&truth, &configs, &opt, || normal(&mut r)).unwrap();
    let mut free = vec![FreeParameter::tube(ParameterKind::StraightLength, 1)];
    for k in [
        ParameterKind::BasePositionX,
        ParameterKind::BasePositionY,
        ParameterKind::BasePositionZ,
        ParameterKind::BaseRotationX,
        ParameterKind::BaseRotationY,
        ParameterKind::BaseRotationZ,
    ] {
        free.push(FreeParameter::base(k));
    }
    let settings = CalibrationSettings {
        free: Some(free),
        tip_sigma_m: 1e-4,
        backbone_sigma_m: 2e-4,
        ..Default::default()
    };
    let cal = calibrate(&nominal, &data, &settings).unwrap();
    println!(
        "{:?} {} iterations, warnings {:?}",
        cal.status, cal.iterations, cal.warnings
    );
    for p in &cal.parameters {
        println!(
            "{} = {:.6e} +- {:.2e}",
            p.name,
            p.value,
            p.standard_error.unwrap()
        );
    }
    let l = &cal.parameters[0];
    let z = (l.value - truth.config().tubes[0].straight_length_m) / l.standard_error.unwrap();
    assert!(z.abs() < 3.5, "straight length z = {z}");
    for k in 0..3 {
        let p = &cal.parameters[1 + k];
        let z = (p.value - base.position_m[k]) / p.standard_error.unwrap();
        assert!(z.abs() < 3.5, "{}: z = {z}", p.name);
        assert!((cal.base_position_m[k] - base.position_m[k]).abs() < 1e-3);
    }
    let fitted = nalgebra::Rotation3::new(nalgebra::Vector3::from(cal.base_rotation_rad));
    let true_r = nalgebra::Rotation3::new(nalgebra::Vector3::from(base.rotation_rad));
    let angle = fitted.angle_to(&true_r);
    println!("base rotation error {angle:.3e} rad");
    assert!(angle < 2e-3, "base rotation off by {angle} rad");
}

/// A configuration whose tip was measured 20 mm off (a bad measurement) is left out of the fit
/// and reported; the fit on the others still recovers the truth.
#[test]
fn a_bad_measurement_is_left_out_and_reported() {
    let nominal = Robot::khadem2020();
    let truth = scaled_robot(&FACTORS);
    let mut r = rng(11);
    let configs: Vec<(Vec<f64>, Option<[f64; 3]>)> = (0..14)
        .map(|_| (random_q(&nominal, &mut r), None))
        .collect();
    let opt = SimulationOptions {
        tip_noise_m: 2e-4,
        ..Default::default()
    };
    let mut data = simulate(&truth, &configs, &opt, || normal(&mut r)).unwrap();
    let bad = 6;
    data.measurements[bad].tip.as_mut().unwrap()[1] += 0.020;
    let settings = CalibrationSettings {
        free: Some(free_e2_g1()),
        tip_sigma_m: 2e-4,
        ..Default::default()
    };
    let start = start_e2_g1(&truth, &nominal);
    let cal = calibrate(&start, &data, &settings).unwrap();
    let label = &data.measurements[bad].label;
    let left: Vec<&str> = cal
        .residuals
        .iter()
        .filter(|c| !c.used)
        .map(|c| c.label.as_str())
        .collect();
    assert_eq!(left, [label.as_str()], "{:?}", cal.warnings);
    let w = cal
        .warnings
        .iter()
        .find(|w| w.contains("left out of the fit"))
        .expect("a warning");
    assert!(
        w.contains(&format!("`{label}`")) && !w.contains("(line"),
        "{w}"
    );
    assert_eq!(
        cal.status,
        CalibrationStatus::Converged,
        "{:?}",
        cal.warnings
    );
    for p in &cal.parameters {
        let z = (p.value - truth_value(&truth, p)) / p.standard_error.unwrap();
        assert!(z.abs() < 3.5, "{}: z = {z}", p.name);
    }
}

/// A fit that cannot explain its data (the repro: only E_2 and the curvature of tube 1
/// free, from the nominal robot, on data of a robot whose other moduli differ too) converges,
/// but is not `reliable`, with warnings that say the residuals are far above the noise. The
/// same data with the right parameters free gives a reliable fit without those warnings.
#[test]
fn a_fit_that_does_not_explain_the_data_is_not_reliable() {
    let nominal = Robot::khadem2020();
    let truth = scaled_robot(&FACTORS);
    let mut r = rng(12);
    let configs: Vec<(Vec<f64>, Option<[f64; 3]>)> = (0..12)
        .map(|_| (random_q(&nominal, &mut r), None))
        .collect();
    let opt = SimulationOptions {
        tip_noise_m: 2e-4,
        ..Default::default()
    };
    let data = simulate(&truth, &configs, &opt, || normal(&mut r)).unwrap();
    let few = CalibrationSettings {
        free: Some(vec![
            FreeParameter::tube(ParameterKind::YoungsModulus, 2),
            FreeParameter::tube(ParameterKind::Curvature, 1),
        ]),
        tip_sigma_m: 2e-4,
        ..Default::default()
    };
    let poor = calibrate(&nominal, &data, &few).unwrap();
    println!(
        "poor fit: {:?}, scale {:.2}, tip RMS {:?}",
        poor.status, poor.residual_scale, poor.rms_tip_error_m
    );
    assert!(poor.identifiability.is_full_rank());
    assert!(poor.residual_scale > few.max_residual_scale);
    assert!(!poor.reliable, "{:?}", poor.warnings);
    let said = |c: &calibrate::Calibration, what: &str| c.warnings.iter().any(|w| w.contains(what));
    assert!(
        said(&poor, "the model does not explain the data"),
        "{:?}",
        poor.warnings
    );
    assert!(said(&poor, "times the"), "{:?}", poor.warnings);
    assert!(poor.report_toml().contains("reliable = false"));
    // the right parameters free, from the start that holds the others at the truth
    let good = calibrate(
        &start_e2_g1(&truth, &nominal),
        &data,
        &CalibrationSettings {
            free: Some(free_e2_g1()),
            ..few.clone()
        },
    )
    .unwrap();
    assert!(good.reliable, "{:?}", good.warnings);
    assert!(!said(&good, "does not explain"), "{:?}", good.warnings);
    assert!(good.residual_scale < 1.5, "{}", good.residual_scale);
    // a generous limit accepts the poor fit's scale (the setting is what decides)
    let lax = calibrate(
        &nominal,
        &data,
        &CalibrationSettings {
            max_residual_scale: 1e3,
            ..few
        },
    )
    .unwrap();
    assert!(
        lax.reliable && !said(&lax, "does not explain"),
        "{:?}",
        lax.warnings
    );
}
