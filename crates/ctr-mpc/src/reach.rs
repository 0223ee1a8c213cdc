//! Goal-conditioned reaching: the core of the Python Gymnasium environments (`ctr.envs`,
//! `ctr/Reach-v0`), for learning-based control on the fast model.
//!
//! An episode starts the [`Plant`] at rest at a random stable configuration and draws a goal
//! tip that the plant reaches at a stable equilibrium (see [`ReachConfig::goal_steps`]). Each
//! step takes an action in `[-1, 1]^(2N)`, a joint increment in units of the robot's rate
//! limits over one sample (`a_j * rate_j * sample_time_s`), moves the drives there from where
//! the encoders are, and follows the plant's equilibrium branch (snapping where it ends, like
//! the simulator's plant). An action outside `[-1, 1]`, or an increment that would take the
//! joints past a position limit (stroke, entry, collar gaps, tip order, rotation ranges), is
//! clipped: to the box, then onto the limits of the nominal robot and of the plant
//! (alternating projections; if need be, the largest step towards that point that keeps every
//! limit, for the translations and the rotations apart); [`StepOutcome::clipped`] says so.
//! Non-finite actions are refused.
//!
//! What the agent sees is what a lab sees: the encoders, and the tip through the tracker
//! (Gaussian noise per axis, a delay of whole steps). The plant can differ from the nominal
//! robot (moduli, precurvature, lengths: [`PlantConfig`]), drawn anew at every reset (domain
//! randomisation), and can have drive lag and transmission play.
//!
//! Everything random comes from the reset's seed: an episode is a pure function of its seed
//! and its actions. Nothing allocates in [`ReachEnv::step`].

use ctr_model::{
    MAX_JOINTS, ModelSettings, Robot, SolveStatus, follow_without_snap, sample, solve,
};
use nalgebra::Vector3;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::constraints::JointConstraints;
use crate::error::{MpcError, Result, check_range, invalid};
use crate::plant::{Plant, PlantConfig};

/// The longest tracker delay, in steps.
pub const MAX_DELAY_STEPS: usize = 16;

/// Draws tried for a stable start, and again for a goal, before a reset gives up.
pub const MAX_DRAWS: usize = 200;

/// Sweeps of alternating projections when an increment leaves the position limits.
const PROJECTION_SWEEPS: usize = 32;

/// How the reward is computed from the measured tip's distance `d` to the goal (m).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardKind {
    /// `-d` (m).
    Dense,
    /// `0` within the tolerance, `-1` outside (the hindsight-replay convention).
    Sparse,
}

impl RewardKind {
    /// The reward for distance `d` (m) and tolerance `tol` (m).
    pub fn reward(self, d: f64, tol: f64) -> f64 {
        match self {
            RewardKind::Dense => -d,
            RewardKind::Sparse => {
                if d <= tol {
                    0.0
                } else {
                    -1.0
                }
            }
        }
    }

    /// The name in configurations (`dense`, `sparse`).
    pub fn as_str(self) -> &'static str {
        match self {
            RewardKind::Dense => "dense",
            RewardKind::Sparse => "sparse",
        }
    }
}

/// Settings of a reaching task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReachConfig {
    /// Duration of one step (s), in (0, 10]. Default 0.15 (the paper's sample period).
    pub sample_time_s: f64,
    /// Steps after which an episode is truncated, 1..=1e6. Default 100.
    pub max_steps: usize,
    /// A goal counts as reached when the measured tip is within this distance (m), in
    /// (0, 0.1]. Default 0.001.
    pub tolerance_m: f64,
    /// Reward. Default dense.
    pub reward: RewardKind,
    /// Goals are drawn in joint space within this many steps of the start at the rate limits
    /// (each joint uniformly within `goal_steps * rate_j * sample_time_s`), at a configuration
    /// inside every limit that the plant reaches from the start along the straight joint path
    /// without a snap, at a stable equilibrium farther than twice the tolerance from the start's
    /// tip: a goal the plant can reach within the episode (moving every joint straight to the
    /// goal's joints at most at its rate limit takes `goal_steps` steps, fewer than the
    /// episode's `max_steps` unless set otherwise; drive lag makes the plant slower). Start and
    /// goal are inside the limits of the nominal robot and of the plant (whose tube lengths may
    /// differ). In (0, 1e6]. Default 30.
    pub goal_steps: f64,
    /// End the episode (terminated) when the goal is reached. Default false (the
    /// goal-conditioned convention: episodes end at a snap or by truncation).
    pub terminate_on_success: bool,
    /// The plant: parameter errors (drawn anew at every reset), drive lag, transmission play.
    /// Default: the nominal robot with ideal drives (`moduli_error = 0`; its `seed` is not
    /// used: the reset's seed draws the plant).
    pub plant: PlantConfig,
    /// Standard deviation of the tracker's noise per axis (m), in [0, 0.01]. Default 0.
    pub noise_std_m: f64,
    /// Tracker delay in whole steps, 0..=16 (the tip observed after step k is the tip after
    /// step k - delay). Default 0.
    pub delay_steps: usize,
}

impl Default for ReachConfig {
    fn default() -> Self {
        ReachConfig {
            sample_time_s: 0.15,
            max_steps: 100,
            tolerance_m: 0.001,
            reward: RewardKind::Dense,
            goal_steps: 30.0,
            terminate_on_success: false,
            plant: PlantConfig {
                moduli_error: 0.0,
                ..PlantConfig::default()
            },
            noise_std_m: 0.0,
            delay_steps: 0,
        }
    }
}

impl ReachConfig {
    /// Checks every field against its range, and the plant's against `robot`.
    ///
    /// # Errors
    /// [`MpcError::InvalidSetting`] naming the field (`reach`, `<field>`).
    pub fn validate(&self, robot: &Robot) -> Result<()> {
        positive_up_to("sample_time_s", self.sample_time_s, 10.0, " s")?;
        if !(1..=1_000_000).contains(&self.max_steps) {
            return Err(invalid(
                "reach",
                "max_steps",
                self.max_steps,
                "must be in 1..=1000000",
            ));
        }
        positive_up_to("tolerance_m", self.tolerance_m, 0.1, " m")?;
        positive_up_to("goal_steps", self.goal_steps, 1e6, "")?;
        check_range("reach", "noise_std_m", self.noise_std_m, 0.0, 0.01, " m")?;
        if self.delay_steps > MAX_DELAY_STEPS {
            return Err(invalid(
                "reach",
                "delay_steps",
                self.delay_steps,
                format!("must be in 0..={MAX_DELAY_STEPS}"),
            ));
        }
        self.plant.validate(robot)
    }

    /// True when the plant's parameters are drawn (some parameter error is set).
    pub fn perturbs_plant(&self) -> bool {
        self.plant.moduli_error > 0.0
            || self.plant.precurvature_error > 0.0
            || self.plant.length_error_m > 0.0
    }
}

/// `v` finite and in `(0, hi]`, or [`MpcError::InvalidSetting`] naming `reach.<field>`.
fn positive_up_to(field: &str, v: f64, hi: f64, unit: &str) -> Result<()> {
    if v.is_finite() && v > 0.0 && v <= hi {
        Ok(())
    } else {
        Err(invalid(
            "reach",
            field,
            v,
            format!("must be in (0, {hi}]{unit}"),
        ))
    }
}

/// What the agent observes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReachObservation {
    /// The encoders: joints `[beta (N), theta (N)]` (m, rad); entries past 2N are 0.
    pub joints: [f64; MAX_JOINTS],
    /// The tip as the tracker reports it (m): noisy and delayed when so configured.
    pub tip: [f64; 3],
    /// The goal (m).
    pub goal: [f64; 3],
}

impl ReachObservation {
    /// Length of [`ReachObservation::features`] for `n_tubes` tubes: `3 N + 3`.
    pub fn feature_len(n_tubes: usize) -> usize {
        3 * n_tubes + 3
    }

    /// The observation vector of the Gymnasium environments: `[beta (N), cos theta (N),
    /// sin theta (N), tip (3)]` (rotations as cosine and sine, so that the vector is continuous
    /// across a full turn), into `out` (`3 N + 3` entries).
    pub fn features(&self, n_tubes: usize, out: &mut [f64]) {
        let n = n_tubes;
        for i in 0..n {
            out[i] = self.joints[i];
            let (s, c) = self.joints[n + i].sin_cos();
            out[n + i] = c;
            out[2 * n + i] = s;
        }
        out[3 * n..3 * n + 3].copy_from_slice(&self.tip);
    }
}

/// The result of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// The reward ([`ReachConfig::reward`] of the measured distance).
    pub reward: f64,
    /// The episode ended: the plant snapped, or (with `terminate_on_success`) the goal was
    /// reached.
    pub terminated: bool,
    /// The episode reached `max_steps` without terminating.
    pub truncated: bool,
    /// The measured tip is within the tolerance of the goal.
    pub is_success: bool,
    /// The plant snapped during the step.
    pub snapped: bool,
    /// The action was clipped (outside `[-1, 1]`, or onto a position limit).
    pub clipped: bool,
    /// Distance of the measured tip to the goal (m).
    pub distance_m: f64,
    /// Distance of the true tip to the goal (m).
    pub true_distance_m: f64,
}

/// One reaching environment (the Rust core of `ctr.envs.ReachEnv`; a vector of them is
/// `ctr.envs.ReachVectorEnv`).
#[derive(Debug, Clone)]
pub struct ReachEnv {
    nominal: Robot,
    model: ModelSettings,
    cfg: ReachConfig,
    limits: JointConstraints,
    /// The plant's own limits (its tube lengths may differ from the nominal ones).
    plant_limits: JointConstraints,
    n: usize,
    rng: ChaCha8Rng,
    plant: Option<Plant>,
    goal: Vector3<f64>,
    goal_joints: [f64; MAX_JOINTS],
    /// True tips after the last `delay + 1` steps, newest at `head`.
    history: [Vector3<f64>; MAX_DELAY_STEPS + 1],
    head: usize,
    measured: Vector3<f64>,
    steps: usize,
    t: f64,
    /// The stream of episode seeds ([`ReachEnv::reset_next`]).
    episodes: Option<ChaCha8Rng>,
}

impl ReachEnv {
    /// A reaching task on `robot`. Call [`ReachEnv::reset`] before stepping.
    ///
    /// # Errors
    /// Settings outside their ranges ([`ReachConfig::validate`]).
    pub fn new(robot: Robot, model: ModelSettings, cfg: ReachConfig) -> Result<ReachEnv> {
        cfg.validate(&robot)?;
        model.validate()?;
        let limits = JointConstraints::new(&robot);
        let n = robot.n_joints();
        Ok(ReachEnv {
            nominal: robot,
            model,
            cfg,
            plant_limits: limits.clone(),
            limits,
            n,
            rng: ChaCha8Rng::seed_from_u64(0),
            plant: None,
            goal: Vector3::zeros(),
            goal_joints: [0.0; MAX_JOINTS],
            history: [Vector3::zeros(); MAX_DELAY_STEPS + 1],
            head: 0,
            measured: Vector3::zeros(),
            steps: 0,
            t: 0.0,
            episodes: None,
        })
    }

    /// The settings.
    pub fn config(&self) -> &ReachConfig {
        &self.cfg
    }

    /// The nominal robot (the plant's description before its parameter errors).
    pub fn robot(&self) -> &Robot {
        &self.nominal
    }

    /// Number of joints (2N): the action's length.
    pub fn n_joints(&self) -> usize {
        self.n
    }

    /// The plant of the episode (None before the first reset).
    pub fn plant(&self) -> Option<&Plant> {
        self.plant.as_ref()
    }

    /// The joints at which the plant has the goal tip.
    pub fn goal_joints(&self) -> &[f64] {
        &self.goal_joints[..self.n]
    }

    /// Steps taken in the episode.
    ///
    /// After an error of [`ReachEnv::step`] or [`ReachEnv::reset`] (the model failing on the
    /// plant's path), start a new episode: the plant's state is not defined.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Largest joint increment per step of each joint (m or rad): rate limit times the step.
    pub fn max_increment(&self, j: usize) -> f64 {
        self.limits.rate(j) * self.cfg.sample_time_s
    }

    /// Starts an episode from `seed`: a plant (parameters drawn when configured), a stable
    /// start, a goal.
    ///
    /// # Errors
    /// [`MpcError::InvalidStart`] when [`MAX_DRAWS`] draws found no stable start or no goal (a
    /// robot whose limits leave almost no stable configurations), or a perturbed robot that
    /// the model refuses.
    pub fn reset(&mut self, seed: u64) -> Result<ReachObservation> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        let robot = if self.cfg.perturbs_plant() {
            let mut pc = self.cfg.plant.clone();
            pc.seed = self.rng.next_u64();
            pc.perturbed(&self.nominal)?.0
        } else {
            self.nominal.clone()
        };
        let n = self.n;
        let mut start = None;
        for _ in 0..MAX_DRAWS {
            let Some(q) = sample::random_valid_q(&robot, || self.rng.random::<f64>()) else {
                break;
            };
            // inside the nominal limits too (the ones the actions are held to), and a model
            // failure is a rejected draw
            if self.nominal.check_limits(&q[..n]).is_err() {
                continue;
            }
            if let Ok(eq) = solve(&robot, &self.model, &q[..n], None)
                && eq.status.is_solution()
                && eq.stability.is_stable()
            {
                start = Some((q, eq));
                break;
            }
        }
        let Some((q0, eq0)) = start else {
            return Err(MpcError::InvalidStart(format!(
                "no stable start configuration in {MAX_DRAWS} draws within the robot's limits"
            )));
        };
        let tip0 = eq0.tip.position;
        let mut goal = None;
        for _ in 0..MAX_DRAWS {
            let mut qg = [0.0; MAX_JOINTS];
            for j in 0..n {
                let reach = self.cfg.goal_steps * self.max_increment(j);
                qg[j] = q0[j] + reach * self.rng.random_range(-1.0..=1.0);
            }
            if robot.check_limits(&qg[..n]).is_err() || self.nominal.check_limits(&qg[..n]).is_err()
            {
                continue;
            }
            // along the straight joint path from the start: a goal on the start's branch
            if let Ok(Some(eq)) = follow_without_snap(&robot, &self.model, &eq0, &qg[..n], None)
                && eq.status == SolveStatus::Converged
                && eq.stability.is_stable()
                && (eq.tip.position - tip0).norm() > 2.0 * self.cfg.tolerance_m
            {
                goal = Some((qg, eq.tip.position));
                break;
            }
        }
        let Some((qg, tip_goal)) = goal else {
            return Err(MpcError::InvalidStart(format!(
                "no reachable goal in {MAX_DRAWS} draws within goal_steps = {} steps of the start",
                self.cfg.goal_steps
            )));
        };
        self.plant_limits = JointConstraints::new(&robot);
        let plant = Plant::at(robot, self.model, &self.cfg.plant, eq0)?;
        self.goal = tip_goal;
        self.goal_joints = qg;
        self.history = [plant.tip(); MAX_DELAY_STEPS + 1];
        self.head = 0;
        self.plant = Some(plant);
        self.steps = 0;
        self.t = 0.0;
        self.measured = self.observe();
        Ok(self.observation())
    }

    /// Starts the next episode of this environment's stream of episode seeds (Gymnasium's
    /// `reset(seed=...)` semantics): `Some(seed)` restarts the stream from `seed`, `None`
    /// continues it (a stream never started starts from seed 0). The episode is
    /// [`ReachEnv::reset`] with the stream's next seed, so one seed fixes every episode after it.
    ///
    /// # Errors
    /// As [`ReachEnv::reset`].
    pub fn reset_next(&mut self, seed: Option<u64>) -> Result<ReachObservation> {
        if let Some(s) = seed {
            self.episodes = Some(ChaCha8Rng::seed_from_u64(s));
        }
        let episode = self
            .episodes
            .get_or_insert_with(|| ChaCha8Rng::seed_from_u64(0))
            .next_u64();
        self.reset(episode)
    }

    /// True once the stream of episode seeds was started ([`ReachEnv::reset_next`]).
    pub fn has_seed_stream(&self) -> bool {
        self.episodes.is_some()
    }

    /// The tip the tracker reports now: the tip `delay_steps` ago, with noise.
    fn observe(&mut self) -> Vector3<f64> {
        let len = MAX_DELAY_STEPS + 1;
        let at = (self.head + len - self.cfg.delay_steps) % len;
        let mut x = self.history[at];
        if self.cfg.noise_std_m > 0.0 {
            for v in x.iter_mut() {
                let z: f64 = StandardNormal.sample(&mut self.rng);
                *v += self.cfg.noise_std_m * z;
            }
        }
        x
    }

    /// The current observation (after a reset or a step).
    pub fn observation(&self) -> ReachObservation {
        let mut joints = [0.0; MAX_JOINTS];
        if let Some(p) = &self.plant {
            joints[..self.n].copy_from_slice(p.encoders());
        }
        ReachObservation {
            joints,
            tip: self.measured.into(),
            goal: self.goal.into(),
        }
    }

    /// One step with `action` (2N, each in [-1, 1]; see the module docs). Stepping on after the
    /// episode ended continues it (the Python environments reset instead).
    ///
    /// # Errors
    /// No reset yet ([`MpcError::InvalidStart`]); an action of the wrong length
    /// ([`MpcError::Dimension`]) or not finite ([`MpcError::NotFinite`], nothing moved); the
    /// model failing on the plant's path.
    pub fn step(&mut self, action: &[f64]) -> Result<(ReachObservation, StepOutcome)> {
        let n = self.n;
        if action.len() != n {
            return Err(MpcError::Dimension {
                argument: "action",
                expected: n,
                actual: action.len(),
            });
        }
        if let Some((j, v)) = action.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(MpcError::NotFinite {
                argument: format!("action[{j}]"),
                value: *v,
            });
        }
        let Some(plant) = self.plant.as_mut() else {
            return Err(MpcError::InvalidStart(
                "step before the first reset: call reset first".into(),
            ));
        };
        let dt = self.cfg.sample_time_s;
        let mut q = [0.0; MAX_JOINTS];
        q[..n].copy_from_slice(plant.encoders());
        let mut clipped = false;
        let mut target = [0.0; MAX_JOINTS];
        let mut lo = [0.0; MAX_JOINTS];
        let mut hi = [0.0; MAX_JOINTS];
        for j in 0..n {
            let a = action[j].clamp(-1.0, 1.0);
            clipped |= a != action[j];
            let m = self.limits.rate(j) * dt;
            target[j] = q[j] + a * m;
            lo[j] = q[j] - m;
            hi[j] = q[j] + m;
        }
        let sets = [&self.limits, &self.plant_limits];
        clipped |= project_onto_limits(sets, &q[..n], &lo[..n], &hi[..n], &mut target);
        plant.command(self.t, &target[..n], dt);
        let snaps = plant.advance_to(self.t + dt)?;
        self.t += dt;
        let tip = plant.tip();
        self.head = (self.head + 1) % (MAX_DELAY_STEPS + 1);
        self.history[self.head] = tip;
        self.steps += 1;
        self.measured = self.observe();
        let distance_m = (self.measured - self.goal).norm();
        let true_distance_m = (tip - self.goal).norm();
        let is_success = distance_m <= self.cfg.tolerance_m;
        let snapped = snaps > 0;
        let terminated = snapped || (self.cfg.terminate_on_success && is_success);
        let out = StepOutcome {
            reward: self.cfg.reward.reward(distance_m, self.cfg.tolerance_m),
            terminated,
            truncated: !terminated && self.steps >= self.cfg.max_steps,
            is_success,
            snapped,
            clipped,
            distance_m,
            true_distance_m,
        };
        Ok((self.observation(), out))
    }
}

/// Moves `target` (inside the box `[lo, hi]` around `q`) onto the position limits of every
/// set in `sets` when it leaves them: alternating projections onto each violated row (tightened
/// by a rounding margin, so that the point lands inside) and the box; if rows are still broken
/// after [`PROJECTION_SWEEPS`] sweeps, the largest step from `q` (inside the limits) towards that
/// point that keeps them, taken separately for the translations and the rotations (no row mixes
/// the two, so a tube held at a translation limit still turns). True when `target` changed.
/// Does not allocate.
fn project_onto_limits(
    sets: [&JointConstraints; 2],
    q: &[f64],
    lo: &[f64],
    hi: &[f64],
    target: &mut [f64; MAX_JOINTS],
) -> bool {
    const MARGIN: f64 = 1e-12;
    let rows = || sets.iter().flat_map(|c| c.rows().iter());
    if rows().all(|r| r.excess(target) <= 0.0) {
        return false;
    }
    let n = q.len();
    let nt = n / 2;
    for _ in 0..PROJECTION_SWEEPS {
        for r in rows() {
            let e = r.excess(target) + MARGIN;
            if e > 0.0 {
                let norm2: f64 = r.coef[..r.len].iter().map(|(_, c)| c * c).sum();
                for &(j, c) in &r.coef[..r.len] {
                    target[j] -= e * c / norm2;
                }
            }
        }
        for j in 0..n {
            target[j] = target[j].clamp(lo[j], hi[j]);
        }
        if rows().all(|r| r.excess(target) <= 0.0) {
            return true;
        }
    }
    // still outside: per group (translations, rotations), keep the part of q -> target inside
    // every row of that group that the target breaks (q is inside, up to round-off)
    let mut t = [1.0f64; 2];
    for r in rows() {
        if r.excess(target) <= 0.0 {
            continue;
        }
        let g = usize::from(r.coef[0].0 >= nt);
        let mut slope = 0.0;
        for &(j, c) in &r.coef[..r.len] {
            slope += c * (target[j] - q[j]);
        }
        if slope > 0.0 {
            let room = -r.excess(q);
            t[g] = t[g].min((room / slope).max(0.0));
        }
    }
    for j in 0..n {
        let g = usize::from(j >= nt);
        if t[g] < 1.0 {
            target[j] = q[j] + t[g] * (target[j] - q[j]);
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(cfg: ReachConfig) -> ReachEnv {
        ReachEnv::new(Robot::khadem2020(), ModelSettings::default(), cfg).unwrap()
    }

    /// Along the straight joint path to the goal's joints, at most at the rate limits (the
    /// path the goal sampler checked).
    fn towards(e: &ReachEnv, obs: &ReachObservation) -> Vec<f64> {
        let d: Vec<f64> = (0..e.n_joints())
            .map(|j| (e.goal_joints()[j] - obs.joints[j]) / e.max_increment(j))
            .collect();
        let most = d.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        d.iter().map(|v| v / most).collect()
    }

    #[test]
    fn episodes_are_functions_of_seed_and_actions() {
        let cfg = ReachConfig {
            noise_std_m: 2e-4,
            delay_steps: 2,
            plant: PlantConfig {
                moduli_error: 0.1,
                ..ReachConfig::default().plant
            },
            ..ReachConfig::default()
        };
        let run = |seed: u64| {
            let mut e = env(cfg.clone());
            let mut obs = vec![e.reset(seed).unwrap()];
            for k in 0..12 {
                let a: Vec<f64> = (0..6)
                    .map(|j| ((k * 7 + j * 3) % 5) as f64 / 2.0 - 1.0)
                    .collect();
                obs.push(e.step(&a).unwrap().0);
            }
            obs
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5)[0], run(6)[0]);
    }

    #[test]
    fn a_joint_space_policy_reaches_the_goal_and_the_goal_is_where_the_plant_puts_the_tip() {
        let mut e = env(ReachConfig::default());
        for seed in 0..20 {
            let mut obs = e.reset(seed).unwrap();
            let mut last = None;
            for _ in 0..e.config().max_steps {
                let a = towards(&e, &obs);
                let (o, s) = e.step(&a).unwrap();
                obs = o;
                assert!(!s.snapped, "seed {seed}");
                last = Some(s);
                if s.is_success {
                    break;
                }
            }
            let s = last.unwrap();
            assert!(
                s.is_success,
                "seed {seed}: {:.2e} m from the goal",
                s.distance_m
            );
            assert_eq!(s.distance_m, s.true_distance_m, "no noise, no delay");
        }
    }

    #[test]
    fn actions_are_clipped_to_the_box_and_the_limits_and_say_so() {
        let mut e = env(ReachConfig::default());
        let obs = e.reset(3).unwrap();
        let n = e.n_joints();
        let q0 = obs.joints;
        // inside the box, far from limits: not clipped
        let (o, s) = e.step(&vec![0.01; n]).unwrap();
        assert!(!s.clipped);
        for j in 0..n {
            assert!((o.joints[j] - q0[j] - 0.01 * e.max_increment(j)).abs() < 1e-12);
        }
        // outside the box: clipped to the rate limit
        let q1 = o.joints;
        let (o, s) = e.step(&vec![3.0; n]).unwrap();
        assert!(s.clipped);
        for j in 0..n {
            assert!(o.joints[j] - q1[j] <= e.max_increment(j) + 1e-12);
        }
        // push the outer tube out until a limit (entry or tip order) holds it: every command
        // stays inside
        let lim = JointConstraints::new(e.robot());
        let mut pushed = false;
        for _ in 0..400 {
            let mut a = vec![0.0; n];
            a[2] = 1.0;
            let (o, s) = e.step(&a).unwrap();
            assert!(
                lim.position_violation(&o.joints[..n], 1e-12).is_none(),
                "{:?}",
                lim.position_violation(&o.joints[..n], 1e-12)
            );
            pushed |= s.clipped;
        }
        assert!(pushed, "no limit ever clipped");
        // held on a limit: some row is active
        let q = e.observation().joints;
        let active = lim
            .rows()
            .iter()
            .map(|r| r.excess(&q))
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(active.abs() < 1e-9, "largest row excess {active:e}");
    }

    /// Pressed into two-joint limits (tip order), the tubes still turn: a translation limit
    /// never stops the rotations (review finding: every joint froze).
    #[test]
    fn a_tube_held_at_a_limit_still_turns() {
        let mut e = env(ReachConfig {
            max_steps: 1000,
            ..ReachConfig::default()
        });
        e.reset(1).unwrap();
        let lim = JointConstraints::new(e.robot());
        let n = e.n_joints();
        for _ in 0..200 {
            e.step(&[-1.0, -1.0, 1.0, 0.01, 0.01, 0.01]).unwrap();
        }
        for a in [
            [-1.0, 0.0, 0.0, 1.0, 1.0, 1.0],
            [0.0, 0.0, 1.0, 1.0, 1.0, 1.0],
        ] {
            let q0 = e.observation().joints;
            let (o, _) = e.step(&a).unwrap();
            for j in 3..6 {
                let moved = (o.joints[j] - q0[j]) / e.max_increment(j);
                assert!(
                    (moved - 1.0).abs() < 1e-9,
                    "joint {j} moved {moved} of its rate"
                );
            }
            assert!(lim.position_violation(&o.joints[..n], 1e-12).is_none());
        }
    }

    #[test]
    fn bad_actions_and_settings_are_refused_naming_them() {
        let mut e = env(ReachConfig::default());
        assert!(matches!(e.step(&[0.0; 6]), Err(MpcError::InvalidStart(_))));
        e.reset(1).unwrap();
        let before = e.observation();
        assert!(matches!(e.step(&[0.0; 5]), Err(MpcError::Dimension { .. })));
        let mut a = [0.0; 6];
        a[4] = f64::NAN;
        let err = e.step(&a).unwrap_err().to_string();
        assert!(err.contains("action[4]"), "{err}");
        assert_eq!(e.observation(), before, "nothing moved");
        for (cfg, field) in [
            (
                ReachConfig {
                    sample_time_s: 0.0,
                    ..ReachConfig::default()
                },
                "sample_time_s",
            ),
            (
                ReachConfig {
                    delay_steps: 17,
                    ..ReachConfig::default()
                },
                "delay_steps",
            ),
            (
                ReachConfig {
                    tolerance_m: f64::NAN,
                    ..ReachConfig::default()
                },
                "tolerance_m",
            ),
            (
                ReachConfig {
                    max_steps: 0,
                    ..ReachConfig::default()
                },
                "max_steps",
            ),
        ] {
            let err = ReachEnv::new(Robot::khadem2020(), ModelSettings::default(), cfg)
                .unwrap_err()
                .to_string();
            assert!(err.contains(field), "{err}");
        }
    }

    #[test]
    fn delay_shows_the_tip_of_earlier_steps_and_truncation_ends_the_episode() {
        let cfg = ReachConfig {
            delay_steps: 2,
            max_steps: 5,
            ..ReachConfig::default()
        };
        let mut e = env(cfg);
        e.reset(2).unwrap();
        let mut true_tips = vec![e.plant().unwrap().tip()];
        let mut seen = vec![];
        let mut ends = vec![];
        for _ in 0..5 {
            let (o, s) = e.step(&[0.5, 0.5, 0.5, 0.3, -0.2, 0.1]).unwrap();
            true_tips.push(e.plant().unwrap().tip());
            seen.push(Vector3::from(o.tip));
            ends.push(s.truncated);
        }
        for k in 0..5 {
            let expect = true_tips[(k + 1usize).saturating_sub(2)];
            assert_eq!(seen[k], expect, "step {k}");
        }
        assert_eq!(ends, [false, false, false, false, true]);
    }

    #[test]
    fn a_seed_fixes_every_later_episode() {
        let mut a = env(ReachConfig::default());
        let mut b = env(ReachConfig::default());
        let first = a.reset_next(Some(9)).unwrap();
        assert_eq!(b.reset_next(Some(9)).unwrap(), first);
        let second = a.reset_next(None).unwrap();
        assert_eq!(b.reset_next(None).unwrap(), second);
        assert_ne!(first, second);
        let mut f = [0.0; 12];
        first.features(3, &mut f);
        assert_eq!(f[..3], first.joints[..3]);
        assert!(
            (f[3] - first.joints[3].cos()).abs() < 1e-15
                && (f[6] - first.joints[3].sin()).abs() < 1e-15
        );
        assert_eq!(f[9..], first.tip);
    }

    #[test]
    fn sparse_and_dense_rewards() {
        assert_eq!(RewardKind::Dense.reward(0.002, 0.001), -0.002);
        assert_eq!(RewardKind::Sparse.reward(0.002, 0.001), -1.0);
        assert_eq!(RewardKind::Sparse.reward(0.001, 0.001), 0.0);
    }
}
