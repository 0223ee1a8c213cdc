//! Synthetic calibration data ([`simulate`]) and the backbone of a loaded or load-free
//! equilibrium ([`equilibrium_backbone`]).

use nalgebra::{Rotation3, Vector3};

use super::data::{CalibrationData, Measurement};
use super::model;
use super::settings::BaseFrameConfig;
use crate::error::{ModelError, Result};
use crate::robot::Robot;
use crate::settings::ModelSettings;

/// How [`simulate`] makes synthetic measurements.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulationOptions {
    /// Standard deviation of the noise on each tip coordinate (m).
    pub tip_noise_m: f64,
    /// Backbone points per configuration, evenly spread over the arc length (0: none).
    pub backbone_points: usize,
    /// Standard deviation of the noise on each backbone point coordinate (m).
    pub backbone_noise_m: f64,
    /// Where the robot is in the measurement frame.
    pub base_frame: BaseFrameConfig,
    /// Model settings of the solves.
    pub model: ModelSettings,
}

impl Default for SimulationOptions {
    /// 0.2 mm tip noise, no backbone points, parallel frames, default model settings.
    fn default() -> Self {
        SimulationOptions {
            tip_noise_m: 2e-4,
            backbone_points: 0,
            backbone_noise_m: 5e-4,
            base_frame: BaseFrameConfig::default(),
            model: ModelSettings::default(),
        }
    }
}

/// Synthetic calibration data: the stable equilibria (cold solves) of `truth` at the given
/// configurations (joints, optional tip force in N, robot frame), seen from the measurement
/// frame of `options.base_frame`, with Gaussian noise from `normal` (standard normal samples:
/// pass a seeded generator). Labels are `c1`, `c2`, ...; backbone points sit at arc lengths
/// `(k + 1/2) / P` of the way from the entry point to the tip. For tests, studies of what a
/// planned experiment can identify, and the shipped sample data. Allocates.
///
/// # Errors
/// Invalid joints ([`ModelError::InvalidData`] with the 1-based configuration index), or a
/// configuration without a stable equilibrium ([`ModelError::CalibrationModel`]).
pub fn simulate(
    truth: &Robot,
    configs: &[(Vec<f64>, Option<[f64; 3]>)],
    options: &SimulationOptions,
    mut normal: impl FnMut() -> f64,
) -> Result<CalibrationData> {
    let r0 = Rotation3::new(Vector3::from(options.base_frame.rotation_rad)).into_inner();
    let t0 = Vector3::from(options.base_frame.position_m);
    let mut noisy = |v: Vector3<f64>, sd: f64| {
        let n = Vector3::new(normal(), normal(), normal());
        let w = r0 * v + t0 + n * sd;
        [w.x, w.y, w.z]
    };
    let mut out = Vec::with_capacity(configs.len());
    for (j, (q, force)) in configs.iter().enumerate() {
        let label = format!("c{}", j + 1);
        truth.check_joints(q).map_err(|e| ModelError::InvalidData {
            source_name: "<simulation>".to_string(),
            line: j + 1,
            message: e.to_string(),
        })?;
        let mut m = Measurement {
            label: label.clone(),
            line: 0,
            q: q.clone(),
            force: *force,
            tip: None,
            backbone: Vec::new(),
        };
        let tip_s = truth.tip_arclength(q);
        let nb = options.backbone_points;
        let at: Vec<f64> = (0..nb)
            .map(|k| tip_s * (k as f64 + 0.5) / nb as f64)
            .collect();
        let (tip, pts) = model::model_points(truth, &options.model, &m, &at).map_err(|e| {
            ModelError::CalibrationModel {
                label,
                line: 0,
                message: e,
            }
        })?;
        m.tip = Some(noisy(tip, options.tip_noise_m));
        m.backbone = pts
            .into_iter()
            .map(|p| noisy(p, options.backbone_noise_m))
            .collect();
        out.push(m);
    }
    Ok(CalibrationData {
        measurements: out,
        rejected: Vec::new(),
    })
}

/// Backbone samples of an equilibrium of `robot`, with or without a tip wrench: from the entry
/// point (s = 0) to the tip, at most `step` metres apart and at every segment boundary, with
/// the frame of tube 1 and every tube's torsion and twist (as [`crate::backbone`], which
/// covers the load-free case from `(q, psi)` only). With a wrench, the integration carries the
/// internal moment from the solution's entry moment [`Equilibrium::moment0`](crate::Equilibrium::moment0), as the loaded
/// BVP and the calibration's point-to-curve residuals do; the last sample is the tip of `eq`
/// (with a wrench, to the integrator's accuracy: the samples split its steps).
/// Clears `out` and appends; allocates only if `out` lacks capacity.
///
/// # Errors
/// [`ModelError::Dimension`] for a solution of a robot with another number of tubes, the
/// joint checks of [`Robot::check_joints`], and [`ModelError::InvalidSetting`] for a step that
/// is not finite and > 0.
pub fn equilibrium_backbone(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &crate::Equilibrium,
    step: f64,
    out: &mut Vec<crate::BackbonePoint>,
) -> Result<()> {
    let n = robot.n_tubes();
    if eq.n != n {
        return Err(ModelError::Dimension {
            argument: "equilibrium tubes",
            expected: n,
            actual: eq.n,
        });
    }
    robot.check_joints(eq.q())?;
    crate::ivp::check_backbone_step(step, robot.tip_arclength(eq.q()))?;
    let mut x = crate::integrator::Inputs::zeros();
    x.beta[..n].copy_from_slice(&eq.q()[..n]);
    x.theta[..n].copy_from_slice(&eq.q()[n..2 * n]);
    x.psi[..n].copy_from_slice(eq.psi());
    let mode = if eq.loaded() {
        x.m0 = eq.moment0;
        for k in 0..3 {
            x.force[k] = eq.wrench.force[k];
            x.moment[k] = eq.wrench.moment[k];
        }
        crate::integrator::Mode::Loaded
    } else {
        crate::integrator::Mode::Full
    };
    out.clear();
    crate::integrator::integrate(
        &robot.consts,
        &crate::ivp::controls(settings),
        mode,
        &x,
        Some(step),
        |s, y| out.push(crate::ivp::point(crate::integrator::re(s), y)),
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RobotConfig;

    #[test]
    fn equilibrium_backbone_load_free_and_loaded() {
        let robot = Robot::khadem2020();
        let ms = ModelSettings::default();
        let q = [-0.25, -0.2, -0.1, 0.3, -0.5, 1.0];
        // load-free: the samples of `backbone` from (q, psi)
        let eq = crate::solve(&robot, &ms, &q, None).unwrap();
        let mut a = Vec::new();
        equilibrium_backbone(&robot, &ms, &eq, 2e-3, &mut a).unwrap();
        let mut b = Vec::new();
        crate::backbone(&robot, &ms, &q, eq.psi(), 2e-3, &mut b).unwrap();
        assert_eq!(a, b);
        // loaded: ends at the loaded tip, and a tiny load barely moves the curve
        let w = crate::Wrench {
            force: Vector3::new(0.05, -0.03, 0.02),
            moment: Vector3::new(0.0, 0.0, 1e-4),
        };
        let eq = crate::solve(&robot, &ms, &q, Some(&w)).unwrap();
        assert!(eq.status.is_solution() && eq.loaded());
        equilibrium_backbone(&robot, &ms, &eq, 2e-3, &mut a).unwrap();
        let last = a.last().unwrap();
        // (to the integrator's accuracy: the samples are extra step boundaries)
        assert!((last.position - eq.tip.position).norm() < 1e-6, "{last:?}");
        assert!((last.rotation - eq.tip.rotation).norm() < 1e-5);
        assert_eq!(a[0].s, 0.0);
        assert!(
            a.windows(2)
                .all(|p| p[1].s > p[0].s && p[1].s - p[0].s <= 2e-3 + 1e-12)
        );
        let free_tip = b.last().unwrap().position;
        assert!(
            (last.position - free_tip).norm() > 1e-4,
            "the load moves the tip"
        );
        let tiny = crate::Wrench::force(Vector3::new(1e-7, 0.0, 0.0));
        let eq = crate::solve(&robot, &ms, &q, Some(&tiny)).unwrap();
        equilibrium_backbone(&robot, &ms, &eq, 2e-3, &mut a).unwrap();
        assert_eq!(a.len(), b.len());
        for (p, r) in a.iter().zip(&b) {
            assert!((p.position - r.position).norm() < 1e-6);
        }
        // errors: another robot's solution, a bad step
        let e = equilibrium_backbone(&robot, &ms, &eq, 0.0, &mut a).unwrap_err();
        assert!(e.to_string().contains("backbone_step"), "{e}");
        let two = Robot::new(RobotConfig {
            tubes: robot.config().tubes[..2].to_vec(),
            ..robot.config().clone()
        });
        if let Ok(two) = two {
            let e = equilibrium_backbone(&two, &ms, &eq, 1e-3, &mut a).unwrap_err();
            assert!(matches!(e, ModelError::Dimension { .. }), "{e}");
        }
    }
}
