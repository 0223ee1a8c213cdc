//! End-to-end: `ctr-control calibrate` on the shipped sample data, and on bad data.
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ctr-control"))
}

fn root() -> &'static str {
    env!("CARGO_MANIFEST_DIR")
}

/// `ctr-control calibrate` of the Table I robot on `data`, writing `dir/out.toml`.
fn calibrate(
    data: &std::path::Path,
    dir: &std::path::Path,
    extra: &[&str],
) -> std::process::Output {
    bin()
        .arg("calibrate")
        .args([
            "--robot",
            &format!("{}/config/robots/khadem2020.toml", root()),
        ])
        .args(["--data", data.to_str().unwrap()])
        .args(["--out", dir.join("out.toml").to_str().unwrap()])
        .args(extra)
        .output()
        .unwrap()
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("ctr-cal-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn calibrates_the_sample_data_close_to_the_robot_they_came_from() {
    let dir = tmp("sample");
    let out = dir.join("calibrated.toml");
    let o = bin()
        .arg("calibrate")
        .args([
            "--robot",
            &format!("{}/config/robots/khadem2020.toml", root()),
        ])
        .args([
            "--data",
            &format!("{}/config/samples/calibration_khadem2020.csv", root()),
        ])
        .args([
            "--settings",
            &format!("{}/config/samples/calibration_settings.toml", root()),
        ])
        .args(["--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    println!("{err}");
    assert!(o.status.success(), "{err}");
    assert!(err.contains("converged"), "{err}");
    assert!(!err.contains("NOT RELIABLE"), "{err}");
    // the calibrated description loads and is close to the truth of the generator
    let fitted = ctr_model::Robot::from_toml_file(&out).unwrap();
    let truth = ctr_model::Robot::from_toml_file(format!(
        "{}/config/samples/calibration_khadem2020_truth.toml",
        root()
    ))
    .unwrap();
    let nominal = ctr_model::Robot::khadem2020();
    for i in 0..3 {
        let (f, t, n) = (
            &fitted.config().tubes[i],
            &truth.config().tubes[i],
            &nominal.config().tubes[i],
        );
        for (name, a, b, c) in [
            (
                "E",
                f.youngs_modulus_pa,
                t.youngs_modulus_pa,
                n.youngs_modulus_pa,
            ),
            (
                "G",
                f.shear_modulus_pa,
                t.shear_modulus_pa,
                n.shear_modulus_pa,
            ),
            (
                "kappa",
                f.curvature_x_1_m,
                t.curvature_x_1_m,
                n.curvature_x_1_m,
            ),
        ] {
            let rel = (a - b).abs() / b;
            println!(
                "tube {} {name}: fitted {a:.5e} truth {b:.5e} nominal {c:.5e}",
                i + 1
            );
            assert!(rel < 0.03, "tube {} {name}: {rel}", i + 1);
        }
    }
    let report = std::fs::read_to_string(dir.join("calibrated.report.toml")).unwrap();
    assert!(report.contains("[[parameters]]") && report.contains("standard_error"));
    assert!(report.contains("[[residuals]]"));
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(text.starts_with("# Calibrated robot description"), "{text}");
    // ready for the controller: a simulation runs on it (the first 0.9 s of paper-linear)
    let scenario = dir.join("on-calibrated.toml");
    std::fs::write(
        &scenario,
        format!(
            "name = \"on-calibrated\"\nrobot = {:?}\nmpc_settings = {:?}\n\
             start_q = [-0.330, -0.250, -0.120, 0.300, -0.200, 0.100]\n\
             [trajectory]\ntype = \"linear\"\nto_m = [0.0009, 0.0009, 0.0009]\nduration_s = 0.9\n",
            out.display().to_string(),
            format!("{}/config/controllers/paper.toml", root()),
        ),
    )
    .unwrap();
    let o = bin()
        .args(["sim", scenario.to_str().unwrap(), "--json", "--out"])
        .arg(dir.join("sim"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(summary["samples"], 6, "{summary}");
    assert_eq!(summary["violations"], 0, "{summary}");
    assert!(
        summary["mean_error_mm"].as_f64().unwrap() < 0.5,
        "{summary}"
    );
}

#[test]
fn bad_rows_stop_the_run_with_their_line_or_are_left_out() {
    let dir = tmp("bad");
    let data = dir.join("bad.csv");
    std::fs::write(
        &data,
        "config,kind,beta1,beta2,beta3,theta1,theta2,theta3,x,y,z\n\
         a,tip,-0.25,-0.2,-0.1,0.3,-0.5,1.0,-0.0184,0.0243,0.2627\n\
         b,tip,-0.25,-0.2,-0.1,NaN,-0.5,1.0,0.01,0.02,0.2\n\
         c,tip,-0.1,-0.2,-0.1,0.3,-0.5,1.0,0.01,0.02,0.2\n\
         d,tip,-0.3,-0.25,-0.15,0.0,0.0,0.0,0.0,-0.03,0.2\n",
    )
    .unwrap();
    let run = |extra: &[&str]| calibrate(&data, &dir, extra);
    let o = run(&[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("line 3") && err.contains("theta1") && err.contains("not finite"),
        "{err}"
    );
    let o = run(&["--skip-bad-rows"]);
    let err = String::from_utf8_lossy(&o.stderr);
    // two tips cannot identify the eight default parameters: written, but exit status 2
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("NOT RELIABLE"), "{err}");
    assert!(
        err.contains("left out line 3") && err.contains("left out line 4"),
        "{err}"
    );
    assert!(err.contains("beta_1 <= beta_2"), "{err}");
    let report = std::fs::read_to_string(dir.join("out.report.toml")).unwrap();
    assert!(
        report.contains("[[rejected_rows]]") && report.contains("line = 4"),
        "{report}"
    );
}

/// A coordinate of 1e300 m used to be accepted: its configuration was left out of the fit but
/// the report's RMS errors came out infinite. It is refused with its line and column.
#[test]
fn absurd_coordinates_are_refused_and_never_reach_the_report() {
    let dir = tmp("absurd");
    let data = dir.join("absurd.csv");
    std::fs::write(
        &data,
        "config,kind,beta1,beta2,beta3,theta1,theta2,theta3,x,y,z\n\
         a,tip,-0.25,-0.2,-0.1,0.3,-0.5,1.0,-0.0184,0.0243,0.2627\n\
         d,tip,-0.3,-0.25,-0.15,0.0,0.0,0.0,0.0,-0.03,0.2\n\
         e,tip,-0.28,-0.22,-0.12,0.1,0.2,0.3,1e300,0.01,0.2\n",
    )
    .unwrap();
    let run = |extra: &[&str]| calibrate(&data, &dir, extra);
    let o = run(&[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("line 4") && err.contains("column x") && err.contains("+-10 m"),
        "{err}"
    );
    let o = run(&["--skip-bad-rows"]);
    let err = String::from_utf8_lossy(&o.stderr);
    // two tips cannot identify the eight default parameters: written, but exit status 2
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("left out line 4"), "{err}");
    let report = std::fs::read_to_string(dir.join("out.report.toml")).unwrap();
    let lower = report.to_lowercase();
    assert!(!lower.contains("inf") && !lower.contains("nan"), "{report}");
}

/// Outputs that would overwrite an input or each other, or cannot be written, are refused
/// before the fit, and the inputs stay as they were.
#[test]
fn outputs_that_would_lose_an_input_are_refused_up_front() {
    let dir = tmp("outputs");
    let robot = dir.join("robot.toml");
    std::fs::copy(format!("{}/config/robots/khadem2020.toml", root()), &robot).unwrap();
    let before = std::fs::read_to_string(&robot).unwrap();
    let data = format!("{}/config/samples/calibration_khadem2020.csv", root());
    let run = |out: &std::path::Path, extra: &[&str]| {
        let o = bin()
            .arg("calibrate")
            .args(["--robot", robot.to_str().unwrap(), "--data", &data])
            .args(["--out", out.to_str().unwrap()])
            .args(extra)
            .output()
            .unwrap();
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let err = run(&robot, &[]);
    assert!(err.contains("is the --robot input"), "{err}");
    assert_eq!(std::fs::read_to_string(&robot).unwrap(), before);
    let out = dir.join("cal.toml");
    let err = run(&out, &["--report", out.to_str().unwrap()]);
    assert!(err.contains("is the --out file"), "{err}");
    let err = run(&out, &["--report", &data]);
    assert!(
        err.contains("--report") && err.contains("is the --data input"),
        "{err}"
    );
    // an unwritable place fails before the fit (no "calibrate:" progress line)
    let err = run(std::path::Path::new("/proc/ctr-nope/cal.toml"), &[]);
    assert!(err.contains("/proc/ctr-nope"), "{err}");
    assert!(!err.contains("configurations ("), "{err}");
    // bad settings are refused before the data are read
    let settings = dir.join("bad-settings.toml");
    std::fs::write(&settings, "tip_sigma_m = -1.0\n").unwrap();
    let err = run(&out, &["--settings", settings.to_str().unwrap()]);
    assert!(err.contains("tip_sigma_m"), "{err}");
    assert!(!err.contains("configurations ("), "{err}");
}

/// The repro: only E_2 and the curvature of tube 1 free on the sample data converged
/// with exit status 0 and no warning at residual scale 5.6 and a 12 mm tip RMS. The fit is
/// still written, with its warnings, but the exit status is 2 (0 with --accept-unreliable).
#[test]
fn a_fit_that_does_not_explain_the_data_exits_2_with_its_warnings() {
    let dir = tmp("unreliable");
    let settings = dir.join("few.toml");
    std::fs::write(
        &settings,
        "[[free]]\nparameter = \"youngs_modulus\"\ntube = 2\n\n\
         [[free]]\nparameter = \"curvature\"\ntube = 1\n",
    )
    .unwrap();
    let data = std::path::PathBuf::from(format!(
        "{}/config/samples/calibration_khadem2020.csv",
        root()
    ));
    let s = settings.to_str().unwrap();
    let o = calibrate(&data, &dir, &["--settings", s]);
    let err = String::from_utf8_lossy(&o.stderr);
    println!("{err}");
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("the model does not explain the data"), "{err}");
    assert!(
        err.contains("NOT RELIABLE") && err.contains("--accept-unreliable"),
        "{err}"
    );
    let written = std::fs::read_to_string(dir.join("out.toml")).unwrap();
    assert!(
        written.contains("# WARNING: this fit is NOT RELIABLE"),
        "{written}"
    );
    let report = std::fs::read_to_string(dir.join("out.report.toml")).unwrap();
    assert!(report.contains("reliable = false"), "{report}");
    let o = calibrate(&data, &dir, &["--settings", s, "--accept-unreliable"]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
