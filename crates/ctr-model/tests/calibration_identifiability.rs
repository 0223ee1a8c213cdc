//! Parameters the data cannot determine are reported as such; tip loads make them
//! identifiable. Bad data are refused with their row.
mod common;

use common::*;
use ctr_model::calibrate::{
    CalibrationSettings, FreeParameter, Measurement, ParameterKind, SimulationOptions, simulate,
};
use ctr_model::*;

fn all_moduli() -> Vec<FreeParameter> {
    let mut v = Vec::new();
    for t in 1..=3 {
        v.push(FreeParameter::tube(ParameterKind::YoungsModulus, t));
        v.push(FreeParameter::tube(ParameterKind::ShearModulus, t));
    }
    v
}

#[test]
fn a_common_scale_of_all_moduli_is_not_identifiable_without_tip_loads() {
    let nominal = Robot::khadem2020();
    let truth = scaled_robot(&[(1.0, 1.1, 1.0), (1.1, 0.9, 1.0), (0.9, 1.1, 1.0)]);
    let mut r = rng(31);
    let configs: Vec<(Vec<f64>, Option<[f64; 3]>)> = (0..10)
        .map(|_| (random_q(&nominal, &mut r), None))
        .collect();
    let data = simulate(&truth, &configs, &SimulationOptions::default(), || {
        normal(&mut r)
    })
    .unwrap();
    let settings = CalibrationSettings {
        free: Some(all_moduli()),
        max_iterations: 30,
        ..Default::default()
    };
    let cal = calibrate(&nominal, &data, &settings).unwrap();
    println!("{:?}", cal.identifiability);
    for w in &cal.warnings {
        println!("warning: {w}");
    }
    assert_eq!(cal.identifiability.n_parameters, 6);
    assert_eq!(cal.identifiability.rank, 5);
    let d = &cal.identifiability.null_directions[0];
    assert!(
        d.relative_singular_value < 1e-8,
        "{}",
        d.relative_singular_value
    );
    // the direction is "scale every modulus by the same factor": equal weights
    assert_eq!(d.parameters.len(), 6, "{:?}", d.parameters);
    for (name, w) in &d.parameters {
        assert!((w.abs() - 1.0).abs() < 1e-4, "{name}: {w}");
        assert!(w.signum() == d.parameters[0].1.signum());
    }
    for p in &cal.parameters {
        assert!(!p.identifiable && p.standard_error.is_none(), "{}", p.name);
    }
    assert!(
        cal.warnings.iter().any(|w| w.contains("not identifiable")),
        "{:?}",
        cal.warnings
    );
    // the fit itself still matches the shapes
    assert!(cal.rms_tip_error_m.unwrap() < 5e-4);
    assert!(cal.robot_toml().contains("NOT IDENTIFIABLE"));
}

#[test]
fn tip_loads_make_every_modulus_identifiable() {
    let nominal = Robot::khadem2020();
    let truth = scaled_robot(&[(0.95, 1.1, 1.0), (1.1, 0.9, 1.0), (0.9, 1.1, 1.0)]);
    let mut r = rng(32);
    // every configuration twice: without and with a 0.1 N sideways tip force
    let mut configs: Vec<(Vec<f64>, Option<[f64; 3]>)> = Vec::new();
    for k in 0..8 {
        let q = random_q(&nominal, &mut r);
        let f = if k % 2 == 0 {
            [0.1, 0.0, 0.0]
        } else {
            [0.0, -0.1, 0.0]
        };
        configs.push((q.clone(), None));
        configs.push((q, Some(f)));
    }
    let data = simulate(&truth, &configs, &SimulationOptions::default(), || {
        normal(&mut r)
    })
    .unwrap();
    let settings = CalibrationSettings {
        free: Some(all_moduli()),
        ..Default::default()
    };
    let cal = calibrate(&nominal, &data, &settings).unwrap();
    println!("{:?} {:?}", cal.identifiability, cal.warnings);
    assert!(
        cal.identifiability.is_full_rank(),
        "{:?}",
        cal.identifiability
    );
    for p in &cal.parameters {
        let t = &truth.config().tubes[p.tube.unwrap() - 1];
        let tv = match p.parameter {
            ParameterKind::YoungsModulus => t.youngs_modulus_pa,
            _ => t.shear_modulus_pa,
        };
        let se = p.standard_error.unwrap();
        println!("{} truth {tv:.4e} fit {:.4e} +- {se:.2e}", p.name, p.value);
        assert!(p.identifiable);
        assert!(((p.value - tv) / se).abs() < 3.5, "{}", p.name);
    }
}

#[test]
fn invalid_measurements_are_refused_with_their_index() {
    let robot = Robot::khadem2020();
    let good = Measurement {
        label: "a".into(),
        line: 0,
        q: vec![-0.25, -0.2, -0.1, 0.3, -0.5, 1.0],
        force: None,
        tip: Some([0.0, 0.0, 0.2]),
        backbone: vec![],
    };
    let mut bad_q = good.clone();
    bad_q.q[0] = -0.1; // beta_1 > beta_2
    let e = CalibrationData::new(&robot, vec![good.clone(), bad_q])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("measurement 2 `a`") && e.contains("beta_1 <= beta_2") && !e.contains("line"),
        "{e}"
    );
    let mut nan_tip = good.clone();
    nan_tip.tip = Some([0.0, f64::NAN, 0.2]);
    let e = CalibrationData::new(&robot, vec![nan_tip])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("measurement 1") && e.contains("not finite"),
        "{e}"
    );
    let mut short = good.clone();
    short.q.pop();
    assert!(CalibrationData::new(&robot, vec![short]).is_err());
    // data for another robot are refused by calibrate, not a panic
    let two = random_robot(2, &mut rng(3));
    let d = CalibrationData {
        measurements: vec![good],
        rejected: vec![],
    };
    let e = calibrate(&two, &d, &CalibrationSettings::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("`q` has length 6, expected 4"), "{e}");
}
