//! Bad descriptions and bad joint values are refused with errors that say what and where.
use ctr_model::*;

fn table1() -> RobotConfig {
    RobotConfig::khadem2020()
}

fn err_text(cfg: RobotConfig) -> String {
    Robot::new(cfg).unwrap_err().to_string()
}

#[test]
fn rejected_descriptions_name_tube_field_and_range() {
    let mut c = table1();
    c.tubes[1].outer_radius_m = c.tubes[1].inner_radius_m * 0.9;
    let e = err_text(c);
    assert!(
        e.contains("tube 2") && e.contains("outer_radius_m") && e.contains("must be >"),
        "{e}"
    );

    let mut c = table1();
    c.tubes[2].inner_radius_m = 0.8e-3; // inside tube 2's outer radius 0.9 mm
    let e = err_text(c);
    assert!(e.contains("tube 3") && e.contains("nest"), "{e}");

    let mut c = table1();
    c.tubes[0].youngs_modulus_pa = 0.0;
    assert!(err_text(c).contains("youngs_modulus_pa"));

    let mut c = table1();
    c.tubes[0].shear_modulus_pa = f64::NAN;
    assert!(err_text(c).contains("must be finite"));

    let mut c = table1();
    c.tubes[2].curved_length_m = -0.1;
    assert!(err_text(c).contains("curved_length_m"));

    let mut c = table1();
    c.tubes.clear();
    assert!(matches!(
        Robot::new(c),
        Err(ModelError::TubeCount { count: 0, .. })
    ));

    let mut c = table1();
    let t = c.tubes[2].clone();
    for _ in 0..4 {
        c.tubes.push(t.clone());
    }
    assert!(matches!(
        Robot::new(c),
        Err(ModelError::TubeCount { count: 7, .. })
    ));

    let mut c = table1();
    c.limits.min_base_m = Some(vec![-0.1, -0.2]);
    assert!(err_text(c).contains("min_base_m"));

    let mut c = table1();
    c.limits.max_translation_rate_m_s = -1.0;
    assert!(err_text(c).contains("max_translation_rate_m_s"));
}

#[test]
fn toml_errors_report_line_and_field() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/robots/khadem2020.toml"
    ))
    .unwrap();
    let robot = Robot::from_toml_str(&text, "khadem2020.toml").unwrap();
    assert_eq!(
        robot.config(),
        &RobotConfig::khadem2020(),
        "the shipped file is Table I exactly"
    );
    let bad = text.replacen("outer_radius_m", "outer_radius_mm", 1);
    let e = Robot::from_toml_str(&bad, "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("bad.toml") && e.contains("line") && e.contains("outer_radius_mm"),
        "{e}"
    );
    let bad = text.replacen(
        "youngs_modulus_pa = 10.25e9",
        "youngs_modulus_pa = \"ten\"",
        1,
    );
    let e = Robot::from_toml_str(&bad, "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("line") && e.contains("youngs_modulus_pa"), "{e}");
    // round trip
    let again = Robot::from_toml_str(&robot.config().to_toml_string(), "rt").unwrap();
    assert_eq!(again.config(), robot.config());
}

#[test]
fn joints_that_break_the_ordering_are_errors_not_clamps() {
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let good = [-0.25, -0.2, -0.1, 0.0, 0.0, 0.0];
    assert!(solve(&robot, &s, &good, None).is_ok());
    let cases: [(&[f64], &str); 7] = [
        (&[-0.2, -0.25, -0.1, 0.0, 0.0, 0.0], "beta_1 <= beta_2"),
        (&[-0.2, -0.13, 0.001, 0.0, 0.0, 0.0], "beta_3 <= 0"),
        (
            &[-0.40, -0.2, -0.1, 0.0, 0.0, 0.0],
            "beta_1 + L_1 >= beta_2 + L_2",
        ),
        (&[-0.45, -0.4, -0.32, 0.0, 0.0, 0.0], "beta_3 + L_3 > 0"),
        (&[-0.25, -0.2, -0.1, 0.0, f64::NAN, 0.0], "not finite"),
        (&[-0.25, -0.2, -0.1, 0.0, 0.0], "length 5"),
        (&[-0.25, -0.2, -0.1, 0.0, f64::INFINITY, 0.0], "q[4]"),
    ];
    for (q, what) in cases {
        let e = solve(&robot, &s, q, None).unwrap_err().to_string();
        assert!(e.contains(what), "{q:?}: {e}");
        assert!(ivp(&robot, &s, q, &[0.0; 3]).is_err());
    }
    assert!(
        ivp(&robot, &s, &good, &[0.0, f64::NAN, 0.0])
            .unwrap_err()
            .to_string()
            .contains("psi[1]")
    );
    let w = Wrench::force(nalgebra::Vector3::new(f64::NAN, 0.0, 0.0));
    assert!(
        solve(&robot, &s, &good, Some(&w))
            .unwrap_err()
            .to_string()
            .contains("wrench")
    );
    let bad = ModelSettings {
        max_step_m: 0.0,
        ..s
    };
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("max_step_m")
    );
}

/// Finite, valid inputs far beyond any equilibrium overflow the integration: the IVP is an
/// error (not a NaN tip), a BVP that ends there is no solution, with an infinite residual and
/// no stability (not the NaN-skipping maximum of a NaN residual).
#[test]
fn overflowing_inputs_give_no_nan_results() {
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let good = [-0.25, -0.2, -0.1, 0.0, 0.0, 0.0];
    let e = ivp(&robot, &s, &good, &[1e6, 0.0, 0.0]).unwrap_err();
    assert!(matches!(e, ModelError::Overflow { .. }), "{e}");
    assert!(e.to_string().contains("overflowed"), "{e}");
    let w = Wrench::force(nalgebra::Vector3::new(1e6, 0.0, 0.0));
    let eq = solve(&robot, &s, &good, Some(&w)).unwrap();
    // (the Newton iterates of this solve overflow: its last one has a NaN tip)
    assert!(eq.tip.non_finite().is_some(), "{eq:?}");
    assert_eq!(eq.status, SolveStatus::NotConverged);
    assert_eq!(eq.residual_norm, f64::INFINITY);
    assert!(eq.stability.measure().is_nan() && !eq.stability.is_stable());
}
