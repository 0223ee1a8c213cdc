//! Simulation scenarios (`config/scenarios/*.toml`): the robot, its start, the perturbed plant,
//! the reference trajectory placed in the workspace, and the controller settings.

use std::path::{Path, PathBuf};

use ctr_model::{ModelSettings, Robot, solve};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{MpcError, Result, invalid, parse_toml, read_file};
use crate::estimator::EstimatorSettings;
pub use crate::plant::PlantConfig;
use crate::plant::{Perturbation, TrackerConfig};
use crate::settings::MpcSettings;
use crate::trajectory::Trajectory;

/// Random point-to-point steps: targets are tips of random valid configurations of the nominal
/// robot (so they are reachable), within `max_distance_m` of the start tip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomSteps {
    /// Number of targets, 1..=100.
    pub count: usize,
    /// Hold time of each target (s), > 0.
    pub hold_s: f64,
    /// Largest distance of a target from the start tip (m), > 0.
    pub max_distance_m: f64,
    /// Seed of the draw.
    #[serde(default)]
    pub seed: u64,
}

/// Where trajectory positions are measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Origin {
    /// The nominal model's tip at the start joints (default).
    #[default]
    StartTip,
    /// The world frame (entry point at the origin, z along the insertion axis).
    World,
}

/// A scenario file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioConfig {
    /// Short name (used for output files).
    pub name: String,
    /// What it shows.
    #[serde(default)]
    pub description: String,
    /// Robot description, relative to the scenario file. Default: the built-in Table I robot.
    #[serde(default)]
    pub robot: Option<String>,
    /// Controller settings file (relative to the scenario file). Default: built-in defaults.
    #[serde(default)]
    pub mpc_settings: Option<String>,
    /// Start joints `[beta (N), theta (N)]` (m, rad), inside every limit.
    pub start_q: Vec<f64>,
    /// Sample period of every controller (s), in (0, 10], giving at most [`MAX_SAMPLES`]
    /// samples over the run. Default 0.15.
    #[serde(default = "default_ts")]
    pub sample_time_s: f64,
    /// Extra simulated time after the trajectory ends (s), in [0, [`MAX_DURATION_S`]].
    /// Default 0.
    #[serde(default)]
    pub settle_s: f64,
    /// Origin of the trajectory's positions. Default `start-tip`.
    #[serde(default)]
    pub origin: Origin,
    /// The plant: parameter errors, drives and transmissions (every effect but the moduli's
    /// +-10% off by default).
    #[serde(default)]
    pub plant: PlantConfig,
    /// The tracker: frame rate, latency, noise, dropouts, registration error (default: perfect
    /// and instantaneous).
    #[serde(default)]
    pub tracker: TrackerConfig,
    /// The tip-state estimator shared by every controller.
    #[serde(default)]
    pub estimator: EstimatorSettings,
    /// The reference (exactly one of `trajectory` and `random_steps`).
    #[serde(default)]
    pub trajectory: Option<Trajectory>,
    /// Random point-to-point steps instead of a trajectory.
    #[serde(default)]
    pub random_steps: Option<RandomSteps>,
    /// Simulate in real time: the converged NMPC stops at its settings' `deadline_s` of
    /// wall-clock time, as on the robot PC, so its iterations (and results) depend on the
    /// machine's speed and load. Default false: the simulator is deterministic (the NMPC
    /// iterates to convergence or `max_iterations`), and samples whose step took longer than
    /// the sample period are counted as overruns. The robot PC's loop always runs in real time.
    #[serde(default)]
    pub realtime: bool,
}

impl ScenarioConfig {
    /// Parses a scenario configuration from TOML text (not validated: see
    /// [`Scenario::from_config`]); `source_name` names it in errors.
    ///
    /// # Errors
    /// [`MpcError::Parse`] with the line and field.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<ScenarioConfig> {
        parse_toml(text, source_name)
    }
}

fn default_ts() -> f64 {
    0.15
}

/// The longest reference trajectory, and the longest `settle_s`, of a scenario (s): one day.
pub const MAX_DURATION_S: f64 = 86_400.0;

/// The most control samples of a simulation (`(trajectory + settle_s) / sample_time_s`):
/// a longer run is refused when the scenario is loaded, naming the field, rather than
/// running out of memory for its time series (about 0.6 kB a sample).
pub const MAX_SAMPLES: usize = 1_000_000;

/// What a caller gives in place of a scenario configuration's entries (the Python module's
/// `robot`, `plant` and `trajectory` arguments of `simulate`). Each `None` keeps the
/// configuration's.
#[derive(Debug, Clone, Default)]
pub struct ScenarioParts {
    /// The controllers' (nominal) robot, instead of the configuration's `robot` file.
    pub robot: Option<Robot>,
    /// The plant's robot as it is: it replaces the drawn parameter errors (`plant.moduli_error`,
    /// `precurvature_error` and `length_error_m` are not applied; [`Scenario::perturbation`]
    /// holds the plant's ratios to the robot). Drives, transmissions, the tracker and the
    /// estimator are as configured. Same number of tubes as the robot.
    pub plant: Option<Robot>,
    /// The reference, instead of `[trajectory]` or `[random_steps]` (which may then be absent).
    pub trajectory: Option<Trajectory>,
}

/// A validated, resolved scenario.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// As written (after overrides).
    pub config: ScenarioConfig,
    /// The controllers' (nominal) robot.
    pub robot: Robot,
    /// The plant's robot: the nominal one with perturbed moduli (and precurvatures and lengths
    /// where configured).
    pub plant: Robot,
    /// The perturbation factors applied to E and G per tube.
    pub moduli_scale: (Vec<f64>, Vec<f64>),
    /// Every parameter the plant was drawn with.
    pub perturbation: Perturbation,
    /// Model settings of both.
    pub model: ModelSettings,
    /// MPC settings (sample time set to the scenario's).
    pub mpc: MpcSettings,
    /// The trajectory (random steps resolved).
    pub trajectory: Trajectory,
    /// World position of the trajectory's origin.
    pub origin: Vector3<f64>,
}

impl Scenario {
    /// Reads a scenario file; relative paths inside it are relative to its folder.
    ///
    /// # Errors
    /// I/O, parse (with line and field) and validation errors.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Scenario> {
        let path = path.as_ref();
        let text = read_file(path)?;
        let cfg: ScenarioConfig = parse_toml(&text, &path.display().to_string())?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Scenario::from_config(cfg, &dir)
    }

    /// Parses a scenario from TOML text (relative paths against `dir`).
    ///
    /// # Errors
    /// As [`Scenario::from_file`].
    pub fn from_toml_str(text: &str, dir: &Path) -> Result<Scenario> {
        let cfg: ScenarioConfig = parse_toml(text, "<scenario>")?;
        Scenario::from_config(cfg, dir)
    }

    /// Validates and resolves a configuration.
    ///
    /// # Errors
    /// Invalid fields (named), a start outside the limits or without a stable equilibrium, a
    /// trajectory longer than [`MAX_DURATION_S`], a run of more than [`MAX_SAMPLES`] samples.
    pub fn from_config(cfg: ScenarioConfig, dir: &Path) -> Result<Scenario> {
        Scenario::from_parts(cfg, dir, ScenarioParts::default())
    }

    /// Validates and resolves a configuration, with the parts a caller gives in place of the
    /// configuration's (see [`ScenarioParts`]).
    ///
    /// # Errors
    /// As [`Scenario::from_config`]; a plant with another number of tubes than the robot.
    pub fn from_parts(cfg: ScenarioConfig, dir: &Path, parts: ScenarioParts) -> Result<Scenario> {
        let resolve = |p: &str| -> PathBuf {
            let p = Path::new(p);
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                dir.join(p)
            }
        };
        let robot = match (parts.robot, &cfg.robot) {
            (Some(r), _) => r,
            (None, Some(p)) => Robot::from_toml_file(resolve(p))?,
            (None, None) => Robot::khadem2020(),
        };
        let mut mpc = match &cfg.mpc_settings {
            Some(p) => MpcSettings::from_toml_file(resolve(p))?,
            None => MpcSettings::default(),
        };
        cfg.plant.validate(&robot)?;
        cfg.tracker.validate()?;
        cfg.estimator.validate()?;
        if !(cfg.sample_time_s > 0.0 && cfg.sample_time_s <= 10.0) {
            return Err(invalid(
                "scenario",
                "sample_time_s",
                cfg.sample_time_s,
                "must be in (0, 10] s",
            ));
        }
        if !(cfg.settle_s >= 0.0 && cfg.settle_s <= MAX_DURATION_S) {
            return Err(invalid(
                "scenario",
                "settle_s",
                cfg.settle_s,
                format!("must be in [0, {MAX_DURATION_S}] s"),
            ));
        }
        mpc.sample_time_s = cfg.sample_time_s;
        mpc.validate()?;
        robot
            .check_joints(&cfg.start_q)
            .map_err(|e| MpcError::InvalidStart(e.to_string()))?;
        let limits = crate::constraints::JointConstraints::new(&robot);
        if let Some(v) = limits.position_violation(&cfg.start_q, 0.0) {
            return Err(MpcError::InvalidStart(format!(
                "start_q breaks a joint limit: {v}"
            )));
        }
        let model = ModelSettings::default();
        let start = solve(&robot, &model, &cfg.start_q, None)?;
        if !start.status.is_solution() || !start.stability.is_stable() {
            return Err(MpcError::InvalidStart(
                "the nominal model has no stable equilibrium at start_q".into(),
            ));
        }
        let (plant, perturbation) = match parts.plant {
            None => cfg.plant.perturbed(&robot)?,
            Some(plant) => {
                let perturbation = Perturbation::between(&robot, &plant).ok_or_else(|| {
                    invalid(
                        "scenario",
                        "plant",
                        format!("a robot of {} tubes", plant.n_tubes()),
                        format!(
                            "must have the {} tubes of the controllers' robot",
                            robot.n_tubes()
                        ),
                    )
                })?;
                (plant, perturbation)
            }
        };
        let (es, gs) = (
            perturbation.youngs_scale.clone(),
            perturbation.shear_scale.clone(),
        );
        let origin = match cfg.origin {
            Origin::StartTip => start.tip.position,
            Origin::World => Vector3::zeros(),
        };
        let trajectory = match (parts.trajectory, &cfg.trajectory, &cfg.random_steps) {
            (Some(t), _, _) => t,
            (None, Some(t), None) => t.clone(),
            (None, None, Some(rs)) => random_targets(
                &robot,
                &model,
                &cfg.start_q,
                &start.tip.position,
                origin,
                rs,
            )?,
            _ => {
                return Err(invalid(
                    "scenario",
                    "trajectory / random_steps",
                    "both or neither",
                    "give exactly one of [trajectory] and [random_steps]",
                ));
            }
        };
        trajectory.validate()?;
        let lasts = trajectory.duration();
        if lasts > MAX_DURATION_S {
            let (field, value) = trajectory.duration_field();
            let section = if cfg.random_steps.is_some() {
                "random_steps"
            } else {
                "trajectory"
            };
            return Err(invalid(
                "scenario",
                format!("{section}.{field}"),
                value,
                format!(
                    "the trajectory would last {lasts:e} s, more than the {MAX_DURATION_S} s \
                     allowed"
                ),
            ));
        }
        check_sample_count(lasts + cfg.settle_s, cfg.sample_time_s)?;
        Ok(Scenario {
            config: cfg,
            robot,
            plant,
            moduli_scale: (es, gs),
            perturbation,
            model,
            mpc,
            trajectory,
            origin,
        })
    }

    /// The desired tip (world frame) at time `t`.
    pub fn desired(&self, t: f64) -> Vector3<f64> {
        self.origin + self.trajectory.position(t)
    }

    /// Simulated time (s): the trajectory plus the settling time.
    pub fn duration(&self) -> f64 {
        self.trajectory.duration() + self.config.settle_s
    }

    /// Number of control samples (at most [`MAX_SAMPLES`] for a scenario made by
    /// [`Scenario::from_config`]).
    pub fn n_samples(&self) -> usize {
        (self.duration() / self.config.sample_time_s).round() as usize
    }
}

/// Refuses a run of `duration` s at `ts` s a sample with more than [`MAX_SAMPLES`] samples.
pub(crate) fn check_sample_count(duration: f64, ts: f64) -> Result<()> {
    let count = duration / ts;
    if count.round() > MAX_SAMPLES as f64 {
        return Err(invalid(
            "scenario",
            "sample_time_s",
            ts,
            format!(
                "a run of {duration} s would take {count:.3e} samples, more than the \
                 {MAX_SAMPLES} allowed: sample_time_s must be >= {:.3e} s for this run",
                duration / MAX_SAMPLES as f64
            ),
        ));
    }
    Ok(())
}

fn random_targets(
    robot: &Robot,
    model: &ModelSettings,
    start_q: &[f64],
    start_tip: &Vector3<f64>,
    origin: Vector3<f64>,
    rs: &RandomSteps,
) -> Result<Trajectory> {
    if !(1..=100).contains(&rs.count) {
        return Err(invalid(
            "scenario",
            "random_steps.count",
            rs.count,
            "must be in 1..=100",
        ));
    }
    if !(rs.max_distance_m > 0.0 && rs.max_distance_m.is_finite()) {
        return Err(invalid(
            "scenario",
            "random_steps.max_distance_m",
            rs.max_distance_m,
            "must be > 0",
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(rs.seed);
    let mut points = Vec::new();
    let n = robot.n_tubes();
    let limits = crate::constraints::JointConstraints::new(robot);
    // joints drawn around the start, so that the targets lie in the start's neighbourhood
    let span = |j: usize| if j < n { 0.02 } else { 1.0 };
    for _ in 0..5000 {
        if points.len() == rs.count {
            break;
        }
        let q: Vec<f64> = (0..2 * n)
            .map(|j| start_q[j] + span(j) * rng.random_range(-1.0..1.0))
            .collect();
        if limits.position_violation(&q, 0.0).is_some() {
            continue;
        }
        let eq = solve(robot, model, &q, None)?;
        if !eq.status.is_solution() || !eq.stability.is_stable() {
            continue;
        }
        let p = eq.tip.position;
        if (p - start_tip).norm() <= rs.max_distance_m {
            let rel = p - origin;
            points.push([rel.x, rel.y, rel.z]);
        }
    }
    if points.len() < rs.count {
        return Err(invalid(
            "scenario",
            "random_steps.max_distance_m",
            rs.max_distance_m,
            format!(
                "only {} reachable targets found within this distance",
                points.len()
            ),
        ));
    }
    Ok(Trajectory::Steps {
        points_m: points,
        hold_s: rs.hold_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const CIRCLE: &str = include_str!("../../../config/scenarios/paper-circle.toml");

    fn refused(text: &str) -> String {
        Scenario::from_toml_str(text, Path::new("."))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn runs_longer_than_the_sample_bound_are_refused_naming_the_field() {
        Scenario::from_toml_str(CIRCLE, Path::new(".")).unwrap();
        // 40 s at 1e-12 s: 4e13 samples (the simulator used to abort allocating them)
        let e = refused(&CIRCLE.replacen("sample_time_s = 0.15", "sample_time_s = 1e-12", 1));
        assert!(
            e.contains("`sample_time_s` = 0.000000000001") && e.contains("1000000 allowed"),
            "{e}"
        );
        let e = refused(&CIRCLE.replacen("turns = 1.0", "turns = 1e12", 1));
        assert!(
            e.contains("`trajectory.turns` = 1000000000000") && e.contains("86400 s"),
            "{e}"
        );
        let e = refused(&CIRCLE.replacen("period_s = 40.0", "period_s = 1e300", 1));
        assert!(e.contains("`trajectory.period_s`"), "{e}");
        let e = refused(&format!("settle_s = 1e9\n{CIRCLE}"));
        assert!(
            e.contains("`settle_s`") && e.contains("[0, 86400] s"),
            "{e}"
        );
        // 86400 s is allowed as a trajectory, but not at 0.01 s a sample
        let long = CIRCLE
            .replacen("period_s = 40.0", "period_s = 86400.0", 1)
            .replacen("sample_time_s = 0.15", "sample_time_s = 0.01", 1);
        let e = refused(&long);
        assert!(
            e.contains("`sample_time_s`") && e.contains("must be >= 8.640e-2 s"),
            "{e}"
        );
    }
}
