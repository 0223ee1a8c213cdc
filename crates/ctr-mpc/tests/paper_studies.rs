//! The paper's two simulation studies on the perturbed (+-10% moduli) plant, and the
//! determinism of seeded runs.

use std::path::PathBuf;

use ctr_mpc::{ControllerKind, Scenario, SimResult, StepStatus, simulate};

fn scenario(name: &str) -> Scenario {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/scenarios")
        .join(format!("{name}.toml"));
    Scenario::from_file(path).unwrap()
}

fn run(sc: &Scenario, kind: ControllerKind) -> SimResult {
    let mut c = sc.controller(kind).unwrap();
    simulate(sc, c.as_mut(), &mut |_, _| {}).unwrap()
}

#[test]
fn paper_linear_mpc_tracks_within_the_papers_error_and_beats_the_baselines() {
    let sc = scenario("paper-linear");
    let k5 = run(&sc, ControllerKind::Mpc { horizon: 5 }).summary;
    // the paper: MPC K=5 0.080 mm mean error; boundary conditions within 5e-4 1/m
    assert!(k5.mean_error_mm <= 0.08, "{k5:?}");
    assert!(k5.e_u_max <= 5e-4, "{k5:?}");
    assert_eq!((k5.violations, k5.snaps, k5.holds), (0, 0, 0), "{k5:?}");
    // The paper: K=2 tracks worse than K=5 (0.123 vs 0.080 mm). Here, wherever no limit binds,
    // both horizons track the model exactly and the error is what the disturbance estimate's
    // one-sample lag leaves (3.7 um on this line), so on this plant they tie within 10%
    // (K=2 0.0068, K=5 0.0071 mm). Where the rate limits bind they tie too, once the SQP
    // converges: see `k2_recovers_like_k5_where_the_rate_limits_bind_once_the_sqp_converges`.
    let k2 = run(&sc, ControllerKind::Mpc { horizon: 2 }).summary;
    let ratio = k5.mean_error_mm / k2.mean_error_mm;
    assert!((0.9..1.1).contains(&ratio), "{k2:?} vs {k5:?}");
    // the paper: Jacobian 0.203 mm and DLS the same; here both are an order of magnitude
    // behind the NMPC and within a factor 2 of each other
    let mut baselines = Vec::new();
    for kind in [ControllerKind::Jacobian, ControllerKind::Dls] {
        let b = run(&sc, kind).summary;
        assert!(b.mean_error_mm > 5.0 * k5.mean_error_mm, "{b:?} vs {k5:?}");
        assert!(b.e_u_max <= 5e-4, "{b:?}");
        baselines.push(b.mean_error_mm);
    }
    let ratio = baselines[1] / baselines[0];
    assert!((0.5..2.0).contains(&ratio), "DLS / Jacobian {ratio}");
}

/// The plant of seed 4 starts 0.5 mm away from the model's tip, more than one sample's rate
/// limits can take back. Converged, both horizons take it back at the rate limits and are on the
/// line after three samples: a rate-limited recovery is greedy, and the horizon pays only where
/// it previews the reference (`paper_circle`: K=2 0.0081 against K=5 0.0073 mm RMSE on seed 1).
/// Before the SQP's second-order correction, K=2 crept (mean error 0.028 against 0.013 mm): its
/// SQP stalled at the iteration cap, a solver artefact rather than the horizon's.
#[test]
fn k2_recovers_like_k5_where_the_rate_limits_bind_once_the_sqp_converges() {
    let mut sc = scenario("paper-linear");
    let mut cfg = sc.config.clone();
    cfg.plant.seed = 4;
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios");
    sc = Scenario::from_config(cfg, &dir).unwrap();
    let k5 = run(&sc, ControllerKind::Mpc { horizon: 5 });
    let k2 = run(&sc, ControllerKind::Mpc { horizon: 2 });
    assert!(k5.samples[0].error_m > 3e-4, "{:?}", k5.samples[0]);
    // the recovery: both within 10 um after three samples
    assert!(
        k5.samples[3].error_m < 1e-5 && k2.samples[3].error_m < 1e-5,
        "{} {}",
        k5.samples[3].error_m,
        k2.samples[3].error_m
    );
    let ratio = k2.summary.mean_error_mm / k5.summary.mean_error_mm;
    assert!(
        (0.9..1.1).contains(&ratio),
        "{:?} vs {:?}",
        k2.summary,
        k5.summary
    );
    assert_eq!((k5.summary.violations, k2.summary.violations), (0, 0));
    // without the correction K=2 stalls at the cap and creeps
    let mut off = sc.clone();
    off.mpc.second_order_correction = false;
    let k2_off = run(&off, ControllerKind::Mpc { horizon: 2 });
    assert!(
        k2_off.summary.mean_error_mm > 1.5 * k2.summary.mean_error_mm
            && k2_off.samples[3].error_m > 5e-5,
        "{:?} vs {:?}",
        k2_off.summary,
        k2.summary
    );
}

#[test]
fn paper_circle_mpc_keeps_every_limit_and_tracks_far_better_than_the_baselines() {
    // The paper reports joint-limit violations and snapping of both Jacobian controllers on its
    // circle near the limits. On this plant and circle they do not appear (0 violations,
    // 0 snaps; RMSE 0.16 and 0.22 mm, see the closing note of the MPC issue); the scenario is
    // not tuned until they do. What holds: the NMPC keeps every limit, never snaps and tracks
    // with a fraction of their error.
    let sc = scenario("paper-circle");
    let k5 = run(&sc, ControllerKind::Mpc { horizon: 5 }).summary;
    assert_eq!((k5.violations, k5.snaps, k5.holds), (0, 0, 0), "{k5:?}");
    assert!(k5.rmse_mm <= 0.5, "{k5:?}");
    for kind in [ControllerKind::Jacobian, ControllerKind::Dls] {
        let b = run(&sc, kind).summary;
        assert!(b.rmse_mm > 5.0 * k5.rmse_mm, "{b:?} vs {k5:?}");
    }
}

#[test]
fn seeded_runs_are_deterministic() {
    let sc = scenario("steps");
    assert!(!sc.config.realtime);
    // not in real time, the converged NMPC ignores its wall-clock deadline: a deadline no step
    // can meet changes nothing
    let mut cut = sc.clone();
    cut.mpc.deadline_s = 1e-7;
    for kind in [ControllerKind::Mpc { horizon: 2 }, ControllerKind::Dls] {
        let a = run(&sc, kind);
        let b = run(&cut, kind);
        assert_eq!(a.samples.len(), b.samples.len());
        for (x, y) in a.samples.iter().zip(&b.samples) {
            assert_eq!(
                (x.actual, x.q.clone(), &x.status),
                (y.actual, y.q.clone(), &y.status)
            );
        }
        assert!(!a.summary.steps.is_empty());
    }
    // in real time the deadline cuts every step that has not converged after one iteration
    let full = run(&sc, ControllerKind::Mpc { horizon: 2 });
    assert!(full.samples.iter().any(|s| s.iterations > 1));
    cut.config.realtime = true;
    let rt = run(&cut, ControllerKind::Mpc { horizon: 2 });
    assert!(rt.samples.iter().all(|s| s.iterations == 1));
    assert!(rt.samples.iter().any(|s| s.status == StepStatus::Deadline));
    // another seed perturbs the plant differently
    let mut cfg = sc.config.clone();
    cfg.plant.seed += 1;
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios");
    let other = Scenario::from_config(cfg, &dir).unwrap();
    assert_ne!(other.moduli_scale, sc.moduli_scale);
}

#[test]
fn noise_and_delay_reach_the_controller() {
    let mut cfg = scenario("paper-linear").config;
    cfg.tracker.noise_std_m = 1e-4;
    cfg.tracker.latency_s = 0.3;
    cfg.robot = None;
    cfg.mpc_settings = None;
    let sc = Scenario::from_config(cfg, std::path::Path::new(".")).unwrap();
    let r = run(&sc, ControllerKind::Mpc { horizon: 2 });
    // the measurement of sample 40 is the plant's tip two samples earlier (recorded after the
    // command of sample 37), plus noise
    let s = &r.samples[40];
    let lagged = &r.samples[37];
    let d: f64 = (0..3)
        .map(|i| (s.measured[i] - lagged.actual[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(d > 1e-6 && d < 1e-3, "{d}");
    assert_eq!(r.summary.violations, 0);
    assert!(
        r.samples
            .iter()
            .all(|s| s.measured.iter().all(|v| v.is_finite()))
    );
}

/// Beyond the paper: the stability margin. The snapping-prone pair of config/robots/snapper.toml
/// is stepped along its model's tip path towards the fold where its relative rotation makes it
/// snap (config/scenarios/snap-steps.toml, plant seed 4, whose fold lies before the model's).
/// The plain NMPC drives the plant through its fold: it snaps (3 times; mean error 14.4 mm), the
/// NMPC with the margin on the model's stability measure stops short and never snaps (0.70 mm).
#[test]
fn the_stability_margin_keeps_the_plant_from_snapping() {
    let sc = scenario("snap-steps");
    let plain = run(&sc, ControllerKind::Mpc { horizon: 5 }).summary;
    let stable = run(
        &sc,
        ControllerKind::MpcStable {
            horizon: 5,
            margin: 0.3,
        },
    )
    .summary;
    assert!(plain.snaps > 0, "{plain:?}");
    assert_eq!(stable.snaps, 0, "{stable:?}");
    assert!(
        stable.mean_error_mm < 0.2 * plain.mean_error_mm,
        "{stable:?} vs {plain:?}"
    );
    assert_eq!((plain.violations, stable.violations), (0, 0));
}
