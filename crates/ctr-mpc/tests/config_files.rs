//! Every scenario and controller file the project ships parses and validates, and bad files
//! are reported with the field.

use std::path::PathBuf;

use ctr_mpc::{MpcSettings, Scenario};

fn config_dir(sub: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../config")
        .join(sub)
}

#[test]
fn shipped_scenarios_and_controllers_load() {
    let mut n = 0;
    for entry in std::fs::read_dir(config_dir("scenarios")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let sc =
                Scenario::from_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(sc.n_samples() > 10, "{}", path.display());
            n += 1;
        }
    }
    assert!(n >= 6, "{n} scenarios");
    for entry in std::fs::read_dir(config_dir("controllers")).unwrap() {
        let path = entry.unwrap().path();
        MpcSettings::from_toml_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    }
}

#[test]
fn bad_scenarios_name_the_problem() {
    let dir = config_dir("scenarios");
    let base = std::fs::read_to_string(dir.join("steps.toml")).unwrap();
    let cases = [
        (base.replace("seed = 4", "seed = 4\nnoise = 1"), "noise"),
        (
            base.replace("moduli_error = 0.10", "moduli_error = 0.9"),
            "plant.moduli_error",
        ),
        (base.replace("hold_s = 6.0", "hold_s = -1.0"), "hold_s"),
        (
            base.replace(
                "start_q = [-0.330, -0.250, -0.120",
                "start_q = [-0.120, -0.100, -0.003",
            ),
            "entry",
        ),
        (
            base.replace(
                "[trajectory]",
                "[random_steps]\ncount = 2\nhold_s = 1.0\nmax_distance_m = 0.01\n[trajectory]",
            ),
            "exactly one",
        ),
    ];
    for (text, want) in cases {
        let e = Scenario::from_toml_str(&text, &dir)
            .unwrap_err()
            .to_string();
        assert!(e.contains(want), "{want}: {e}");
    }
}
