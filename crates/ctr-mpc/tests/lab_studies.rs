//! The lab studies (`config/scenarios/lab-*.toml`): the NMPC and the baselines on a plant and a
//! tracker as a lab has them, all fed by the same estimator; and what the estimator does
//! against the paper's raw correction on the same runs.

use std::path::PathBuf;

use ctr_mpc::{ControllerKind, EstimatorSettings, Scenario, SimResult, Summary, simulate};

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios")
}

fn scenario(name: &str) -> Scenario {
    Scenario::from_file(dir().join(format!("{name}.toml"))).unwrap()
}

fn with_estimator(sc: &Scenario, e: EstimatorSettings) -> Scenario {
    let mut cfg = sc.config.clone();
    cfg.estimator = e;
    Scenario::from_config(cfg, &dir()).unwrap()
}

fn run(sc: &Scenario, kind: ControllerKind) -> SimResult {
    let mut c = sc.controller(kind).unwrap();
    simulate(sc, c.as_mut(), &mut |_, _| {}).unwrap()
}

const K5: ControllerKind = ControllerKind::Mpc { horizon: 5 };

fn clean(s: &Summary) {
    assert_eq!((s.violations, s.snaps, s.holds), (0, 0, 0), "{s:?}");
}

/// One sample (150 ms) of tracker latency, no noise: the paper's pairing of the late tip with
/// the joints of now rings (0.4 mm RMSE when the issue was filed); compared with the model at
/// its capture time, the NMPC tracks within 0.05 mm, calmly over the second half.
#[test]
fn a_late_tip_does_not_make_the_nmpc_ring() {
    let sc = scenario("lab-delay-1");
    let r = run(&sc, K5);
    clean(&r.summary);
    assert!(r.summary.rmse_mm <= 0.05, "{:?}", r.summary);
    let half = &r.samples[r.samples.len() / 2..];
    let late =
        (half.iter().map(|s| s.error_m * s.error_m).sum::<f64>() / half.len() as f64).sqrt() * 1e3;
    assert!(late <= 0.05, "second half RMSE {late} mm");
    // the raw correction on the same run (the estimator is what the test is about)
    let raw = run(&with_estimator(&sc, EstimatorSettings::raw()), K5).summary;
    assert!(
        raw.rmse_mm > 3.0 * r.summary.rmse_mm,
        "raw {} vs {}",
        raw.rmse_mm,
        r.summary.rmse_mm
    );
}

/// Tip noise of 0.1 mm per axis: the estimator averages it (the raw correction passes
/// sqrt(3) x 0.1 = 0.17 mm into the tip), and the NMPC keeps its lead over the baselines fed by
/// the same estimate.
#[test]
fn tip_noise_is_filtered_and_the_nmpc_keeps_its_lead() {
    let sc = scenario("lab-noise-0.1");
    let k5 = run(&sc, K5).summary;
    clean(&k5);
    assert!(k5.rmse_mm <= 0.08, "{k5:?}");
    let raw = run(&with_estimator(&sc, EstimatorSettings::raw()), K5).summary;
    assert!(raw.rmse_mm >= 1.5 * k5.rmse_mm, "raw {raw:?} vs {k5:?}");
    assert!(
        raw.chatter_translation_mm >= 1.5 * k5.chatter_translation_mm,
        "raw {raw:?} vs {k5:?}"
    );
    for kind in [ControllerKind::Jacobian, ControllerKind::Dls] {
        let b = run(&sc, kind).summary;
        assert!(k5.rmse_mm <= 0.5 * b.rmse_mm, "{b:?} vs {k5:?}");
        // the baselines were fed by the estimator too
        assert!(b.estimator.accepted > 100, "{b:?}");
    }
}

/// Everything together (30 Hz tracker, 0.2 mm noise, 150 ms latency with jitter and dropouts,
/// moduli +-20%, precurvatures +-5%, drive lag, backlash, twist deadband, 3D circle): the
/// paper's hardware experiment had NMPC 0.8 mm against Jacobian 5.3 mm and DLS 4.1 mm.
#[test]
fn everything_together_the_nmpc_stays_within_0_3_mm_and_far_ahead_of_the_baselines() {
    let sc = scenario("lab-all");
    let k5 = run(&sc, K5).summary;
    clean(&k5);
    assert!(k5.rmse_mm <= 0.3, "{k5:?}");
    assert!(k5.estimator.accepted > 500, "{:?}", k5.estimator);
    for kind in [ControllerKind::Jacobian, ControllerKind::Dls] {
        let b = run(&sc, kind).summary;
        assert!(k5.rmse_mm <= 0.5 * b.rmse_mm, "{b:?} vs {k5:?}");
    }
}

/// The default plant and tracker are the paper's idealised ones: the estimator on them leaves
/// the paper-circle result where it was before the lab plant existed (0.0073 mm).
#[test]
fn the_idealised_study_is_unchanged_by_the_lab_machinery() {
    let sc = scenario("paper-circle");
    let k5 = run(&sc, K5).summary;
    clean(&k5);
    assert!(k5.rmse_mm <= 0.0080, "{k5:?}");
}

/// Drive lag and backlash on the paper's steps (lab-drives, its seed 4): without the
/// second-order correction every second full SQP step was cut to 1/16 by the Maratos effect
/// and 112 of the 160 samples ended at the iteration cap (20); with it the converged mode
/// converges (0 at the cap) in a fifth of the iterations (429 against 2381), and tracks as
/// well (RMSE 0.443 against 0.432 mm here; 0.38-0.44 against 0.38-0.66 mm over seeds 1-5).
#[test]
fn the_second_order_correction_lets_the_converged_sqp_converge() {
    let sc = scenario("lab-drives");
    let cap = sc.mpc.max_iterations;
    let at_cap = |r: &SimResult| r.samples.iter().filter(|s| s.iterations >= cap).count();
    let iterations = |r: &SimResult| r.samples.iter().map(|s| s.iterations).sum::<usize>();
    let with = run(&sc, K5);
    let mut off = sc.clone();
    off.mpc.second_order_correction = false;
    let without = run(&off, K5);
    clean(&with.summary);
    let n = with.samples.len();
    assert!(
        at_cap(&with) * 20 < n,
        "{} of {n} at the cap",
        at_cap(&with)
    );
    assert!(
        at_cap(&without) * 2 > n,
        "{} of {n} at the cap",
        at_cap(&without)
    );
    assert!(
        5 * iterations(&with) < 2 * iterations(&without),
        "{} vs {} iterations",
        iterations(&with),
        iterations(&without)
    );
    assert!(
        with.summary.rmse_mm <= 1.05 * without.summary.rmse_mm,
        "{:?} vs {:?}",
        with.summary,
        without.summary
    );
}
