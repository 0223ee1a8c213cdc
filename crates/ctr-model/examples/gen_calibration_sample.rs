//! Writes the sample calibration data `config/samples/calibration_khadem2020.csv` and the robot
//! it was measured on, `config/samples/calibration_khadem2020_truth.toml`.
//!
//! The "true" robot is the Table I robot with these factors on its parameters (tube 1's E is
//! kept: without tip loads only ratios of the moduli change shapes):
//! E_2 x1.15, E_3 x0.90, G_1 x1.10, G_2 x0.85, G_3 x1.20, kappa_1 x0.95, kappa_2 x1.08,
//! kappa_3 x1.10. Data: 25 seeded valid configurations (seed 2020, as the paper's 25 camera
//! shots), each with its tip (0.2 mm noise per axis) and 12 backbone points (0.5 mm noise),
//! seen from a tracker whose frame is the robot frame.
//!
//! Run from the repository root:
//! `cargo run --release -p ctr-model --example gen_calibration_sample`
use ctr_model::calibrate::{SimulationOptions, simulate};
use ctr_model::{Robot, RobotConfig, sample::random_valid_q};
use rand::{Rng, SeedableRng};

/// The factors documented above: (E, G, kappa) per tube.
const FACTORS: [(f64, f64, f64); 3] = [(1.0, 1.10, 0.95), (1.15, 0.85, 1.08), (0.90, 1.20, 1.10)];

fn main() {
    let nominal = Robot::khadem2020();
    let mut cfg: RobotConfig = nominal.config().clone();
    cfg.name = Some("khadem2020-truth".to_string());
    for (t, (e, g, k)) in cfg.tubes.iter_mut().zip(FACTORS) {
        t.youngs_modulus_pa *= e;
        t.shear_modulus_pa *= g;
        t.curvature_x_1_m *= k;
    }
    let truth = Robot::new(cfg.clone()).expect("valid truth robot");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2020);
    let configs: Vec<(Vec<f64>, Option<[f64; 3]>)> = (0..25)
        .map(|_| {
            let q = random_valid_q(&nominal, || rng.random::<f64>()).expect("room");
            (q[..6].to_vec(), None)
        })
        .collect();
    let options = SimulationOptions {
        tip_noise_m: 2e-4,
        backbone_points: 12,
        backbone_noise_m: 5e-4,
        ..Default::default()
    };
    let mut normal = || {
        let (u, v): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    };
    let data = simulate(&truth, &configs, &options, &mut normal).expect("simulated data");
    let head = "# Sample calibration data for the Table I robot (config/robots/khadem2020.toml), made by\n\
                # `cargo run --release -p ctr-model --example gen_calibration_sample`: the true robot is\n\
                # config/samples/calibration_khadem2020_truth.toml; tips with 0.2 mm and backbone points\n\
                # with 0.5 mm noise per axis (m, rad; measurement frame = robot frame).\n";
    let csv = format!("{head}{}", data.to_csv_string(3));
    std::fs::write("config/samples/calibration_khadem2020.csv", csv).expect("write the CSV");
    let toml = format!(
        "# The robot the sample calibration data were simulated on (see the generator\n\
         # crates/ctr-model/examples/gen_calibration_sample.rs).\n{}",
        cfg.to_toml_string()
    );
    std::fs::write("config/samples/calibration_khadem2020_truth.toml", toml)
        .expect("write the truth robot");
    eprintln!(
        "wrote {} configurations to config/samples/calibration_khadem2020.csv",
        data.measurements.len()
    );
}
