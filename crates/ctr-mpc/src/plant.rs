//! The plant and the tracker as a lab has them: the robot that the controllers steer is not
//! their model, its drives do not follow the commands exactly, its transmissions have play, and
//! its tip is seen by a camera with noise, latency and dropouts, in a frame registered with
//! error. One implementation for the simulator ([`crate::simulate`]) and the robot PC's
//! software-in-the-loop robot and tracker.
//!
//! Every effect is off by default (the paper's idealised plant: moduli +-10%, drives that reach
//! each command within the sample, a perfect instantaneous tracker). Typical values, and where
//! they come from, are in each field's documentation.
//!
//! Drives: each drive follows its command interpolated linearly over the sample (cyclic
//! synchronous position with host interpolation, as the robot PC runs the EPOS4s), through a
//! first-order lag (`drive_lag_s`): a following error of `lag x speed` in motion, settling
//! with that time constant.
//!
//! Transmissions: play between each motor (whose encoder the controller reads) and its tube.
//! A translation stage has backlash `backlash_m`: the carriage stays where it is until the lead
//! screw has taken up the play, `|beta_tube - beta_motor| <= backlash_m / 2`. A rotation stage
//! has a twist deadband `twist_deadband_rad` of the same form. The deadband is the simplest
//! model of the hysteresis that torsional friction and clearance produce between nested tubes
//! (Ha and Dupont, T-RO 2017, measure a rotation-dependent hysteresis of a few degrees from
//! friction along the tube overlaps): it reproduces the part a controller must cope with (the
//! tube does not turn until the base has turned through the deadband after a reversal) without
//! the distributed friction state of their model, which would need a model beyond the
//! quasi-static Cosserat rod of the controllers.

use ctr_model::{Equilibrium, FollowCache, MAX_JOINTS, ModelSettings, Robot, follow_cached, solve};
use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::error::{MpcError, Result, check_range, invalid};

/// The plant of a simulation: the nominal robot with perturbed parameters, its drives and
/// transmissions (`[plant]` of a scenario).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// Largest relative error of every tube's Young's and shear modulus, in [0, 0.5]; each is
    /// drawn uniformly in `[-e, e]` from the seed. Default 0.10 (the paper's +-10%; nitinol's
    /// moduli vary by 10-20% between batches and with temperature).
    pub moduli_error: f64,
    /// Seed of every random draw of the plant and the tracker. Default 1.
    pub seed: u64,
    /// Largest relative error of every tube's precurvature, in [0, 0.5], drawn uniformly in
    /// `[-e, e]` per tube. Default 0. Shape-set nitinol tubes come out within 5-10% of the
    /// mandrel's curvature (measured ones are usually given to about 5%).
    pub precurvature_error: f64,
    /// Largest error of every tube's straight length (m), in [0, 0.01], drawn uniformly in
    /// `[-e, e]` per tube: a tube cut longer or clamped deeper than its description, the same
    /// as an offset of its carriage's zero. Default 0. Typically 0.2-1 mm.
    pub length_error_m: f64,
    /// Time constant of every drive's first-order lag behind its interpolated command (s), in
    /// [0, 1]. Default 0 (the drive is on its command). A position-controlled EPOS4 with a
    /// lead-screw stage follows with 10-50 ms.
    pub drive_lag_s: f64,
    /// Total backlash of every translation stage between motor and carriage (m), in [0, 0.002].
    /// Default 0. Lead-screw stages with anti-backlash nuts: 10-50 um; plain nuts up to 0.2 mm.
    pub backlash_m: f64,
    /// Total twist deadband of every rotation stage between motor and tube (rad), in [0, 0.2].
    /// Default 0. Gear and coupling play plus the tube's torsional friction: 0.5-3 degrees
    /// (0.01-0.05 rad).
    pub twist_deadband_rad: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        PlantConfig {
            moduli_error: 0.10,
            seed: 1,
            precurvature_error: 0.0,
            length_error_m: 0.0,
            drive_lag_s: 0.0,
            backlash_m: 0.0,
            twist_deadband_rad: 0.0,
        }
    }
}

impl PlantConfig {
    /// Checks every field against its range and the transmissions' play against the robot's
    /// limits (the play must not take a tube past a limit that its motor respects).
    ///
    /// # Errors
    /// [`MpcError::InvalidSetting`] naming the field (`scenario`, `plant.<field>`).
    pub fn validate(&self, robot: &Robot) -> Result<()> {
        check_range(
            "scenario",
            "plant.moduli_error",
            self.moduli_error,
            0.0,
            0.5,
            "",
        )?;
        check_range(
            "scenario",
            "plant.precurvature_error",
            self.precurvature_error,
            0.0,
            0.5,
            "",
        )?;
        check_range(
            "scenario",
            "plant.length_error_m",
            self.length_error_m,
            0.0,
            0.01,
            " m",
        )?;
        check_range(
            "scenario",
            "plant.drive_lag_s",
            self.drive_lag_s,
            0.0,
            1.0,
            " s",
        )?;
        check_range(
            "scenario",
            "plant.backlash_m",
            self.backlash_m,
            0.0,
            0.002,
            " m",
        )?;
        check_range(
            "scenario",
            "plant.twist_deadband_rad",
            self.twist_deadband_rad,
            0.0,
            0.2,
            " rad",
        )?;
        let lim = robot.limits();
        let room = lim.entry_margin.min(if robot.n_tubes() > 1 {
            lim.collar_gap
        } else {
            f64::INFINITY
        });
        if self.backlash_m / 2.0 > room {
            return Err(invalid(
                "scenario",
                "plant.backlash_m",
                self.backlash_m,
                format!(
                    "half the backlash must fit in the robot's entry margin and collar gap \
                     ({room} m), or a carriage could pass a limit that its motor respects"
                ),
            ));
        }
        Ok(())
    }

    /// The plant's robot: `nominal` with its moduli, precurvatures and straight lengths drawn
    /// from the seed, and the factors drawn: `(E scale, G scale, curvature scale, length
    /// offset m)` per tube.
    ///
    /// # Errors
    /// A perturbed robot that [`Robot::new`] refuses.
    pub fn perturbed(&self, nominal: &Robot) -> Result<(Robot, Perturbation)> {
        let n = nominal.n_tubes();
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut draw = |e: f64| -> Vec<f64> {
            (0..n)
                .map(|_| rng.random_range(-1.0..=1.0) * e)
                .collect::<Vec<f64>>()
        };
        // the moduli first, in the order of the first versions (seeds keep their plants)
        let es: Vec<f64> = draw(self.moduli_error).iter().map(|x| 1.0 + x).collect();
        let gs: Vec<f64> = draw(self.moduli_error).iter().map(|x| 1.0 + x).collect();
        let mut ks = vec![1.0; n];
        let mut ls = vec![0.0; n];
        if self.precurvature_error > 0.0 {
            ks = draw(self.precurvature_error)
                .iter()
                .map(|x| 1.0 + x)
                .collect();
        }
        if self.length_error_m > 0.0 {
            ls = draw(self.length_error_m);
        }
        let scaled = nominal.with_scaled_moduli(&es, &gs)?;
        let mut cfg = scaled.config().clone();
        for (i, t) in cfg.tubes.iter_mut().enumerate() {
            t.curvature_x_1_m *= ks[i];
            t.curvature_y_1_m *= ks[i];
            t.straight_length_m += ls[i];
        }
        let robot = Robot::new(cfg)?;
        Ok((
            robot,
            Perturbation {
                youngs_scale: es,
                shear_scale: gs,
                curvature_scale: ks,
                length_offset_m: ls,
            },
        ))
    }

    /// True when the drives and transmissions are ideal (the tubes are where the motors are,
    /// and the motors on their commands at the end of every sample).
    pub fn ideal_drives(&self) -> bool {
        self.drive_lag_s == 0.0 && self.backlash_m == 0.0 && self.twist_deadband_rad == 0.0
    }
}

/// The parameters a plant was drawn with (per tube).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Perturbation {
    /// Factors on Young's moduli.
    pub youngs_scale: Vec<f64>,
    /// Factors on the shear moduli.
    pub shear_scale: Vec<f64>,
    /// Factors on the precurvatures.
    pub curvature_scale: Vec<f64>,
    /// Offsets of the straight lengths (m).
    pub length_offset_m: Vec<f64>,
}

impl Perturbation {
    /// The parameters of `plant` relative to `nominal` (ratios of E, G and the precurvature
    /// magnitude, straight-length offsets), or None for robots of different tube counts.
    pub fn between(nominal: &Robot, plant: &Robot) -> Option<Perturbation> {
        if nominal.n_tubes() != plant.n_tubes() {
            return None;
        }
        let pairs = || nominal.config().tubes.iter().zip(&plant.config().tubes);
        let ratio = |a: f64, b: f64| if a != 0.0 { b / a } else { f64::NAN };
        Some(Perturbation {
            youngs_scale: pairs()
                .map(|(a, b)| ratio(a.youngs_modulus_pa, b.youngs_modulus_pa))
                .collect(),
            shear_scale: pairs()
                .map(|(a, b)| ratio(a.shear_modulus_pa, b.shear_modulus_pa))
                .collect(),
            curvature_scale: pairs()
                .map(|(a, b)| {
                    ratio(
                        a.curvature_x_1_m.hypot(a.curvature_y_1_m),
                        b.curvature_x_1_m.hypot(b.curvature_y_1_m),
                    )
                })
                .collect(),
            length_offset_m: pairs()
                .map(|(a, b)| b.straight_length_m - a.straight_length_m)
                .collect(),
        })
    }
}

/// The simulated robot: the perturbed robot following its equilibrium branch (snapping where it
/// ends), moved by drives with a lag through transmissions with play. Does not allocate after
/// [`Plant::new`].
#[derive(Debug, Clone)]
pub struct Plant {
    robot: Robot,
    model: ModelSettings,
    n: usize,
    lag_s: f64,
    backlash_m: f64,
    deadband_rad: f64,
    /// Motor positions (what the encoders report).
    motor: [f64; MAX_JOINTS],
    /// The tubes' joints (after the transmissions' play).
    tube: [f64; MAX_JOINTS],
    /// The drives' interpolated command: from `from` at `t0` to `to` at `t0 + span`.
    from: [f64; MAX_JOINTS],
    to: [f64; MAX_JOINTS],
    t0: f64,
    span: f64,
    /// Time of the state.
    t: f64,
    eq: Equilibrium,
    /// What the next follow from `eq` reuses.
    cache: FollowCache,
    snaps: usize,
}

impl Plant {
    /// The plant `robot` (already perturbed) at rest at `q_start` at time 0, with the drives
    /// and transmissions of `cfg` (the play centred).
    ///
    /// # Errors
    /// No stable equilibrium at `q_start`.
    pub fn new(
        robot: Robot,
        model: ModelSettings,
        cfg: &PlantConfig,
        q_start: &[f64],
    ) -> Result<Plant> {
        let n = robot.n_joints();
        if q_start.len() != n {
            return Err(MpcError::Dimension {
                argument: "q_start",
                expected: n,
                actual: q_start.len(),
            });
        }
        let eq = solve(&robot, &model, q_start, None)?;
        Plant::at(robot, model, cfg, eq)
    }

    /// As [`Plant::new`], at rest at the equilibrium `start` of `robot` (a load-free solve of
    /// this robot and model the caller already has: not solved again).
    ///
    /// # Errors
    /// `start` is not a stable load-free solution with one value per tube of `robot`.
    pub fn at(
        robot: Robot,
        model: ModelSettings,
        cfg: &PlantConfig,
        start: Equilibrium,
    ) -> Result<Plant> {
        let n = robot.n_joints();
        if start.n != robot.n_tubes() {
            return Err(MpcError::Dimension {
                argument: "start.psi",
                expected: robot.n_tubes(),
                actual: start.n,
            });
        }
        if start.loaded() {
            return Err(MpcError::InvalidStart(
                "the plant's start is an equilibrium under a tip load; the plant starts load-free"
                    .into(),
            ));
        }
        if !start.status.is_solution() || !start.stability.is_stable() {
            return Err(MpcError::InvalidStart(
                "the perturbed plant has no stable equilibrium at start_q".into(),
            ));
        }
        let q = start.q;
        Ok(Plant {
            robot,
            model,
            n,
            lag_s: cfg.drive_lag_s,
            backlash_m: cfg.backlash_m,
            deadband_rad: cfg.twist_deadband_rad,
            motor: q,
            tube: q,
            from: q,
            to: q,
            t0: 0.0,
            span: 1.0,
            t: 0.0,
            eq: start,
            cache: FollowCache::default(),
            snaps: 0,
        })
    }

    /// The plant's robot.
    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    /// What the encoders report: the motors' positions (2N).
    pub fn encoders(&self) -> &[f64] {
        &self.motor[..self.n]
    }

    /// The tubes' joints (2N).
    pub fn tube_joints(&self) -> &[f64] {
        &self.tube[..self.n]
    }

    /// The current equilibrium.
    pub fn equilibrium(&self) -> &Equilibrium {
        &self.eq
    }

    /// The true tip (m).
    pub fn tip(&self) -> Vector3<f64> {
        self.eq.tip.position
    }

    /// Snaps so far.
    pub fn snaps(&self) -> usize {
        self.snaps
    }

    /// A new command at time `t` (s): the drives interpolate from their last command to it
    /// over `span_s` (the sample period).
    pub fn command(&mut self, t: f64, q: &[f64], span_s: f64) {
        let n = self.n;
        self.from = self.to;
        self.to[..n].copy_from_slice(&q[..n]);
        self.t0 = t;
        self.span = span_s.max(1e-12);
    }

    /// Drives simulated elsewhere (the robot PC's software-in-the-loop EPOS4s): the motors are
    /// at `motor` (2N) now; the tubes follow through the transmissions' play. Returns the
    /// snaps on the way.
    ///
    /// # Errors
    /// As [`Plant::advance_to`].
    pub fn set_motors(&mut self, motor: &[f64]) -> Result<usize> {
        let n = self.n;
        self.motor[..n].copy_from_slice(&motor[..n]);
        self.to = self.motor;
        self.from = self.motor;
        self.transmit()
    }

    /// The tubes through the play from the motors, and the robot's equilibrium there.
    fn transmit(&mut self) -> Result<usize> {
        let n = self.n;
        let nt = n / 2;
        for j in 0..n {
            let half = if j < nt {
                self.backlash_m / 2.0
            } else {
                self.deadband_rad / 2.0
            };
            let m = self.motor[j];
            self.tube[j] = self.tube[j].clamp(m - half, m + half);
        }
        let next = follow_cached(
            &self.robot,
            &self.model,
            &self.eq,
            &self.tube[..n],
            None,
            &mut self.cache,
        )?;
        self.eq = next;
        self.snaps += next.snaps;
        Ok(next.snaps)
    }

    /// Moves the drives and the robot on to time `t` (s; no-op if not later than the state).
    /// Returns the snaps on the way.
    ///
    /// # Errors
    /// The robot's joints (after the play) left the model's valid range, or the model failed.
    pub fn advance_to(&mut self, t: f64) -> Result<usize> {
        if t <= self.t {
            return Ok(0);
        }
        let n = self.n;
        let t_ramp_end = self.t0 + self.span;
        let tau = self.lag_s;
        // exact response of y' = (r - y) / tau over dt to r = r0 + slope (s - s0)
        let respond = |y: f64, r0: f64, slope: f64, dt: f64| {
            if tau > 0.0 {
                let r1 = r0 + slope * dt;
                r1 - slope * tau + (y - r0 + slope * tau) * (-dt / tau).exp()
            } else {
                r0 + slope * dt
            }
        };
        for j in 0..n {
            let slope = (self.to[j] - self.from[j]) / self.span;
            if tau == 0.0 {
                // on the interpolated command (exactly on it at the end)
                self.motor[j] = if t >= t_ramp_end {
                    self.to[j]
                } else {
                    self.from[j] + slope * (t - self.t0)
                };
                continue;
            }
            let mut y = self.motor[j];
            let mut s = self.t;
            // on the interpolated command, then holding at its end
            if s < t_ramp_end {
                let e = t.min(t_ramp_end);
                y = respond(y, self.from[j] + slope * (s - self.t0), slope, e - s);
                s = e;
            }
            if s < t {
                y = respond(y, self.to[j], 0.0, t - s);
            }
            self.motor[j] = y;
        }
        self.t = t;
        self.transmit()
    }
}

/// The tracker that sees the tip (`[tracker]` of a scenario). Default: a perfect tracker that
/// captures the tip at the end of every control sample and delivers it at once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// Frame rate (Hz), 0 or in [1, 1000]; 0 (default): one frame at every control sample,
    /// independent rates otherwise. Stereo cameras: 30-60 Hz; EM trackers (NDI Aurora): 40 Hz;
    /// optical (Polaris): 60 Hz.
    pub rate_hz: f64,
    /// Latency from capture to arrival at the controller (s), in [0, 10]. Default 0. Stereo
    /// tracking with image processing: 30-40 ms; EM trackers through PLUS: 20-50 ms.
    pub latency_s: f64,
    /// Standard deviation of the latency's jitter (s), in [0, 1]; the arrival is never before
    /// the capture. Default 0. A few milliseconds on a loaded PC.
    pub jitter_s: f64,
    /// Standard deviation of the tip noise per axis (m), in [0, 0.01]. Default 0. The project's
    /// stereo tracker: 0.1-0.3 mm; NDI Aurora: 0.5 mm RMS (its data sheet); Polaris: 0.1 mm.
    pub noise_std_m: f64,
    /// Probability that a frame is lost, in [0, 0.9]. Default 0.
    pub dropout: f64,
    /// Registration error: the tracker's frame is offset from where the robot believes it by
    /// this translation (m, each in [-0.01, 0.01]). Default 0. Point-based registration of a
    /// stereo rig: 0.2-0.5 mm.
    pub registration_offset_m: [f64; 3],
    /// Registration error: and rotated by this rotation vector (rad, each in [-0.1, 0.1]).
    /// Default 0. Typically 2-10 mrad.
    pub registration_rotation_rad: [f64; 3],
    /// The measurements carry their noise's standard deviation, as CTRP datagrams carry a
    /// covariance (the estimator uses it when its own `measurement_std_m` is not set).
    /// Default true.
    pub reports_std: bool,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig {
            rate_hz: 0.0,
            latency_s: 0.0,
            jitter_s: 0.0,
            noise_std_m: 0.0,
            dropout: 0.0,
            registration_offset_m: [0.0; 3],
            registration_rotation_rad: [0.0; 3],
            reports_std: true,
        }
    }
}

impl TrackerConfig {
    /// Checks every field against its range.
    ///
    /// # Errors
    /// [`MpcError::InvalidSetting`] naming the field (`scenario`, `tracker.<field>`).
    pub fn validate(&self) -> Result<()> {
        if !(self.rate_hz == 0.0 || (self.rate_hz >= 1.0 && self.rate_hz <= 1000.0)) {
            return Err(invalid(
                "scenario",
                "tracker.rate_hz",
                self.rate_hz,
                "must be 0 (a frame every control sample) or in [1, 1000] Hz",
            ));
        }
        check_range(
            "scenario",
            "tracker.latency_s",
            self.latency_s,
            0.0,
            10.0,
            " s",
        )?;
        check_range(
            "scenario",
            "tracker.jitter_s",
            self.jitter_s,
            0.0,
            1.0,
            " s",
        )?;
        check_range(
            "scenario",
            "tracker.noise_std_m",
            self.noise_std_m,
            0.0,
            0.01,
            " m",
        )?;
        check_range("scenario", "tracker.dropout", self.dropout, 0.0, 0.9, "")?;
        for (i, v) in self.registration_offset_m.iter().enumerate() {
            check_range(
                "scenario",
                &format!("tracker.registration_offset_m[{i}]"),
                *v,
                -0.01,
                0.01,
                " m",
            )?;
        }
        for (i, v) in self.registration_rotation_rad.iter().enumerate() {
            check_range(
                "scenario",
                &format!("tracker.registration_rotation_rad[{i}]"),
                *v,
                -0.1,
                0.1,
                " rad",
            )?;
        }
        Ok(())
    }
}

/// One tip measurement as it reaches the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Capture time (s, the clock of the joints' history).
    pub captured_s: f64,
    /// Measured tip in the robot's frame (m).
    pub position: Vector3<f64>,
    /// Standard deviation of the measurement per axis (m), when the tracker reports one.
    pub std_m: Option<[f64; 3]>,
}

/// The simulated tracker: frame times, noise, latency with jitter, dropouts, registration
/// error. Does not allocate.
#[derive(Debug, Clone)]
pub struct Tracker {
    cfg: TrackerConfig,
    rng: ChaCha8Rng,
    noise: Option<Normal<f64>>,
    jitter: Option<Normal<f64>>,
    rotation: Rotation3<f64>,
    next_frame_s: f64,
}

impl Tracker {
    /// A tracker (validated `cfg`) whose random draws start from `seed`.
    pub fn new(cfg: &TrackerConfig, seed: u64) -> Tracker {
        let normal = |s: f64| (s > 0.0).then(|| Normal::new(0.0, s).ok()).flatten();
        Tracker {
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15),
            noise: normal(cfg.noise_std_m),
            jitter: normal(cfg.jitter_s),
            rotation: Rotation3::new(Vector3::from(cfg.registration_rotation_rad)),
            next_frame_s: 0.0,
            cfg: cfg.clone(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &TrackerConfig {
        &self.cfg
    }

    /// The next capture time in `(after, until]` (s), or `None`: at `until` for a tracker that
    /// captures every control sample (`rate_hz = 0`), on its own frame clock otherwise.
    pub fn next_capture(&mut self, after: f64, until: f64) -> Option<f64> {
        if self.cfg.rate_hz == 0.0 {
            return (until > after).then_some(until);
        }
        let period = 1.0 / self.cfg.rate_hz;
        while self.next_frame_s <= after + 1e-12 {
            self.next_frame_s += period;
        }
        if self.next_frame_s <= until + 1e-12 {
            let t = self.next_frame_s;
            self.next_frame_s += period;
            Some(t)
        } else {
            None
        }
    }

    /// The frame captured at `t` of the true tip `tip`: `None` when it is lost, otherwise the
    /// measurement and its arrival time (s).
    pub fn measure(&mut self, t: f64, tip: &Vector3<f64>) -> Option<(f64, Measurement)> {
        let lost = self.cfg.dropout > 0.0 && self.rng.random::<f64>() < self.cfg.dropout;
        let mut p = self.rotation * tip + Vector3::from(self.cfg.registration_offset_m);
        if let Some(nd) = &self.noise {
            for r in 0..3 {
                p[r] += nd.sample(&mut self.rng);
            }
        }
        let jitter = self
            .jitter
            .as_ref()
            .map(|j| j.sample(&mut self.rng))
            .unwrap_or(0.0);
        if lost {
            return None;
        }
        let arrival = t + (self.cfg.latency_s + jitter).max(0.0);
        let s = self.cfg.noise_std_m;
        Some((
            arrival,
            Measurement {
                captured_s: t,
                position: p,
                std_m: self.cfg.reports_std.then_some([s; 3]),
            },
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plant(cfg: &PlantConfig) -> Plant {
        let robot = Robot::khadem2020();
        let q = [-0.33, -0.25, -0.12, 0.3, -0.2, 0.1];
        Plant::new(robot, ModelSettings::default(), cfg, &q).unwrap()
    }

    #[test]
    fn a_plant_at_a_solved_start_is_the_plant_solved_there() {
        let robot = Robot::khadem2020();
        let s = ModelSettings::default();
        let cfg = PlantConfig::default();
        let q = [-0.33, -0.25, -0.12, 0.3, -0.2, 0.1];
        let eq = solve(&robot, &s, &q, None).unwrap();
        let a = Plant::at(robot.clone(), s, &cfg, eq).unwrap();
        let b = Plant::new(robot.clone(), s, &cfg, &q).unwrap();
        assert_eq!((a.tip(), a.encoders()), (b.tip(), b.encoders()));
        // what a plant cannot start from
        let loaded = solve(
            &robot,
            &s,
            &q,
            Some(&ctr_model::Wrench::force(Vector3::new(0.1, 0.0, 0.0))),
        )
        .unwrap();
        let e = Plant::at(robot.clone(), s, &cfg, loaded).unwrap_err();
        assert!(e.to_string().contains("tip load"), "{e}");
        let mut unstable = eq;
        unstable.stability.det = -1.0;
        assert!(matches!(
            Plant::at(robot.clone(), s, &cfg, unstable),
            Err(MpcError::InvalidStart(_))
        ));
        let mut failed = eq;
        failed.status = ctr_model::SolveStatus::NotConverged;
        assert!(Plant::at(robot.clone(), s, &cfg, failed).is_err());
        let mut other = eq;
        other.n = 2;
        assert!(matches!(
            Plant::at(robot, s, &cfg, other),
            Err(MpcError::Dimension { .. })
        ));
    }

    /// A first-order lag behind a ramp: the following error tends to `speed x lag`, and the
    /// motor settles on the command with the lag's time constant after the ramp.
    #[test]
    fn a_lagging_drive_follows_a_ramp_with_the_closed_form_error() {
        let cfg = PlantConfig {
            drive_lag_s: 0.02,
            ..PlantConfig::default()
        };
        let mut p = plant(&cfg);
        let mut q: Vec<f64> = p.encoders().to_vec();
        let ts = 0.15;
        // 1 mm per sample on beta_1 for 4 samples, then hold
        for k in 0..4 {
            q[0] += 1e-3;
            p.command(k as f64 * ts, &q, ts);
            p.advance_to((k + 1) as f64 * ts).unwrap();
        }
        let speed = 1e-3 / ts;
        let err = q[0] - p.encoders()[0];
        assert!((err - speed * 0.02).abs() < 1e-9, "{err}");
        p.command(4.0 * ts, &q, ts);
        p.advance_to(4.0 * ts + 0.02).unwrap();
        let err2 = q[0] - p.encoders()[0];
        assert!(
            (err2 - speed * 0.02 * (-1.0f64).exp()).abs() < 1e-9,
            "{err2}"
        );
        // the ideal drive is on its interpolated command
        let mut ideal = plant(&PlantConfig::default());
        let mut q2: Vec<f64> = ideal.encoders().to_vec();
        q2[3] += 0.1;
        ideal.command(0.0, &q2, ts);
        ideal.advance_to(ts / 2.0).unwrap();
        assert!((ideal.encoders()[3] - (q2[3] - 0.05)).abs() < 1e-12);
        ideal.advance_to(ts).unwrap();
        assert_eq!(ideal.encoders(), &q2[..]);
    }

    /// Backlash: after a reversal the carriage does not move until the motor has crossed the
    /// whole play; the tube then lags the motor by half the play.
    #[test]
    fn backlash_and_twist_deadband_hold_the_tube_until_the_play_is_taken_up() {
        let cfg = PlantConfig {
            backlash_m: 1e-4,
            twist_deadband_rad: 0.02,
            ..PlantConfig::default()
        };
        let mut p = plant(&cfg);
        let start: Vec<f64> = p.encoders().to_vec();
        let mut q = start.clone();
        let mut t = 0.0;
        let mut go = |p: &mut Plant, q: &[f64]| {
            p.command(t, q, 0.1);
            t += 0.1;
            p.advance_to(t).unwrap();
        };
        // forward by 1 mm and 0.1 rad: the tube trails by half the play
        q[0] += 1e-3;
        q[3] += 0.1;
        go(&mut p, &q);
        assert!((p.tube_joints()[0] - (q[0] - 5e-5)).abs() < 1e-12);
        assert!((p.tube_joints()[3] - (q[3] - 0.01)).abs() < 1e-12);
        // back by less than the play: the tube stays
        let held = p.tube_joints().to_vec();
        q[0] -= 8e-5;
        q[3] -= 0.015;
        go(&mut p, &q);
        assert_eq!(p.tube_joints()[0], held[0]);
        assert_eq!(p.tube_joints()[3], held[3]);
        // back further: it follows, half the play ahead of the motor
        q[0] -= 1e-4;
        q[3] -= 0.02;
        go(&mut p, &q);
        assert!((p.tube_joints()[0] - (q[0] + 5e-5)).abs() < 1e-12);
        assert!((p.tube_joints()[3] - (q[3] + 0.01)).abs() < 1e-12);
        // the encoders report the motors
        assert_eq!(p.encoders(), &q[..]);
    }

    #[test]
    fn a_play_that_could_pass_the_limits_is_refused_naming_the_field() {
        let robot = Robot::khadem2020();
        let e = PlantConfig {
            backlash_m: 0.002,
            ..PlantConfig::default()
        }
        .validate(&robot);
        assert!(e.is_ok(), "{e:?}");
        let e = PlantConfig {
            drive_lag_s: -1.0,
            ..PlantConfig::default()
        }
        .validate(&robot)
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("plant.drive_lag_s") && e.contains("[0, 1] s"),
            "{e}"
        );
        let e = TrackerConfig {
            rate_hz: 0.5,
            ..TrackerConfig::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("tracker.rate_hz"), "{e}");
    }

    /// Frames on their own clock, the latency and the registration error as configured, and
    /// the noise's standard deviation reported with each frame.
    #[test]
    fn the_tracker_captures_on_its_own_clock_with_latency_and_registration_error() {
        let cfg = TrackerConfig {
            rate_hz: 30.0,
            latency_s: 0.035,
            registration_offset_m: [1e-3, 0.0, 0.0],
            registration_rotation_rad: [0.0, 0.0, 0.01],
            ..TrackerConfig::default()
        };
        cfg.validate().unwrap();
        let mut tr = Tracker::new(&cfg, 1);
        let mut frames = Vec::new();
        let mut t = 0.0;
        for _ in 0..10 {
            while let Some(c) = tr.next_capture(t, t + 0.15) {
                frames.push(c);
            }
            t += 0.15;
        }
        assert_eq!(frames.len(), 45);
        for w in frames.windows(2) {
            assert!((w[1] - w[0] - 1.0 / 30.0).abs() < 1e-9);
        }
        let tip = Vector3::new(0.01, 0.02, 0.1);
        let (arrival, m) = tr.measure(0.5, &tip).unwrap();
        assert!((arrival - 0.535).abs() < 1e-12);
        let want =
            Rotation3::new(Vector3::new(0.0, 0.0, 0.01)) * tip + Vector3::new(1e-3, 0.0, 0.0);
        assert!((m.position - want).norm() < 1e-15);
        assert_eq!(m.std_m, Some([0.0; 3]));
        // the default tracker: one frame at the end of each sample
        let mut d = Tracker::new(&TrackerConfig::default(), 1);
        assert_eq!(d.next_capture(0.0, 0.15), Some(0.15));
        assert_eq!(d.next_capture(0.15, 0.15), None);
    }
}
