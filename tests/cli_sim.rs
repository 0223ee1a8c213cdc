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
