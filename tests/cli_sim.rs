//! End-to-end tests of `ctr-control sim`.

use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ctr-control"))
}

#[test]
fn sim_writes_outputs_and_prints_the_json_summary() {
    let out = std::env::temp_dir().join(format!("ctr-sim-{}", std::process::id()));
    let o = bin()
        .args([
            "sim",
            "config/scenarios/steps.toml",
            "--controller",
            "mpc",
            "--horizon",
            "2",
        ])
        .args(["--seed", "7", "--json", "--out"])
        .arg(&out)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8(o.stdout).unwrap();
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    for key in [
        "controller",
        "horizon",
        "mean_error_mm",
        "rmse_mm",
        "max_error_mm",
        "rmse_u",
        "e_u_max",
        "violations",
        "snaps",
        "step_ms_mean",
        "step_ms_p99",
        "step_ms_max",
    ] {
        assert!(v.get(key).is_some(), "{key} missing in {text}");
    }
    assert_eq!(v["controller"], "mpc-k2");
    assert_eq!(v["horizon"], 2);
    assert_eq!(v["seed"], 7);
    assert_eq!(v["violations"], 0);
    assert!(
        v["steps"].as_array().is_some_and(|s| s.len() == 4),
        "{text}"
    );
    for ext in ["csv", "json", "svg"] {
        let p = out.join(format!("steps-mpc-k2.{ext}"));
        let meta = std::fs::metadata(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(meta.len() > 100, "{}", p.display());
    }
    let csv = std::fs::read_to_string(out.join("steps-mpc-k2.csv")).unwrap();
    assert!(csv.starts_with("t_s,xd_m,yd_m,zd_m,x_m,y_m,z_m"));
    assert_eq!(csv.lines().count(), 1 + 160);
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn sim_reports_bad_arguments_and_files() {
    let o = bin()
        .args(["sim", "config/scenarios/nope.toml", "--quiet"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("nope.toml"), "{err}");
    let o = bin()
        .args([
            "sim",
            "config/scenarios/steps.toml",
            "--horizon",
            "1",
            "--quiet",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("horizon") && err.contains("2..=50"), "{err}");
}

/// `sample_time_s = 1e-12` or `turns = 1e12` used to abort (exit 134) allocating the time
/// series; the scenario is refused naming the field.
#[test]
fn sim_refuses_runs_with_too_many_samples() {
    let dir = std::env::temp_dir().join(format!("ctr-sim-samples-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let circle = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/scenarios/paper-circle.toml"
    ))
    .unwrap();
    for (name, text, field) in [
        (
            "ts",
            circle.replacen("sample_time_s = 0.15", "sample_time_s = 1e-12", 1),
            "`sample_time_s`",
        ),
        (
            "turns",
            circle.replacen("turns = 1.0", "turns = 1e12", 1),
            "`trajectory.turns`",
        ),
    ] {
        let path = dir.join(format!("{name}.toml"));
        std::fs::write(&path, text).unwrap();
        let o = bin()
            .arg("sim")
            .arg(&path)
            .args(["--quiet", "--out"])
            .arg(dir.join("out"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(err.contains(field) && err.contains("allowed"), "{err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
