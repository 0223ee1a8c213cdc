//! The run configuration (`config/robot-pc.toml`, `config/sim-pc.toml`): what to load, how the
//! joints map onto the drive axes, the tracker, the safety reactions and the software-in-the-loop
//! simulation. Everything is loaded and checked here, before anything moves.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use ctr_hw::epos4::od::OperationMode;
use ctr_hw::udp::TipReceiverConfig;
use ctr_hw::{AxisKind, HardwareConfig, InterfaceConfig};
use ctr_mpc::{
    ControllerKind, ControllerName, DEFAULT_STABILITY_MARGIN, MpcSettings, Scenario, SolveMode,
};
use serde::{Deserialize, Serialize};

use super::reference::Reference;

/// How the SIL loop reaches the simulated drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum SilTransport {
    /// The simulated EPOS4 network in this process, stepped in real time.
    InProcess,
    /// The simulated network served by a socketcand hub on 127.0.0.1 (the CAN text path).
    Socketcand,
}

/// One joint of `q = [beta_1..beta_N, theta_1..theta_N]` and the axis that moves it:
/// `q_j = offset + (invert ? -1 : 1) * axis_position`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointConfig {
    /// Joint name, `beta1..betaN` then `theta1..thetaN`, in that order.
    pub name: String,
    /// Name of the hardware axis (`axes[].name` of the hardware file).
    pub axis: String,
    /// Joint value at axis position zero (m for a beta, rad for a theta). Default 0. The older
    /// name `offset` is accepted.
    #[serde(default, alias = "offset")]
    pub offset_m_or_rad: f64,
    /// The axis moves against the joint. Default false.
    #[serde(default)]
    pub invert: bool,
}

/// Supervision and reactions (independent of the optimiser).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// A tip sample older than this (receive age plus estimated latency) is stale: the loop holds
    /// the measured joints until fresh samples return (ms). Default 150.
    pub tracker_stale_ms: f64,
    /// Stale for longer than this: the tracker is lost, quick stop and end (ms). Default 1000.
    pub tracker_lost_ms: f64,
    /// Start-up: time allowed for the first valid tip sample (ms). Default 3000.
    pub tracker_startup_ms: f64,
    /// Consecutive samples whose controller step failed (hold status or error) or whose command
    /// the safety check refused before a quick stop ends the run. Default 3.
    pub max_consecutive_holds: u32,
    /// Tolerance of the pre-send limit check (m or rad): at least the encoder resolution.
    /// Default 1e-6.
    #[serde(alias = "limit_tolerance")]
    pub limit_tolerance_m_or_rad: f64,
    /// Start-up: largest distance between the measured tip and the model's tip at the measured
    /// joints (m): a larger one means a wrong registration or joint map. Default 0.01.
    pub start_tip_mismatch_m: f64,
    /// Time given to the quick-stop ramps before the drives are disabled (ms). Default 500.
    pub quick_stop_hold_ms: u32,
    /// The I/O thread quick-stops on its own when the controller has posted no command for this
    /// long (ms); catches a hung or dead controller thread. Default 1000 or 4 sample periods,
    /// whichever is longer.
    pub controller_watchdog_ms: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig {
            tracker_stale_ms: 150.0,
            tracker_lost_ms: 1000.0,
            tracker_startup_ms: 3000.0,
            max_consecutive_holds: 3,
            limit_tolerance_m_or_rad: 1e-6,
            start_tip_mismatch_m: 0.01,
            quick_stop_hold_ms: 500,
            controller_watchdog_ms: 1000.0,
        }
    }
}

/// A fault injected into a software-in-the-loop run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum FaultKind {
    /// The drive raises EMCY 0x2310 (over-current) and goes to Fault.
    DriveFault,
    /// The drive stops producing its heartbeat (0x1017 = 0) while its PDOs go on.
    HeartbeatLoss,
    /// The drive reboots (unexpected boot-up, configuration lost).
    DriveReboot,
    /// The tracker sends nothing for `duration_s`.
    TrackerSilence,
    /// The tracker sends malformed datagrams (bad CRC, short, bad magic) for `duration_s`.
    MalformedDatagrams,
    /// The tracker's datagrams arrive 300 ms late for `duration_s`.
    StaleDatagrams,
    /// The reference becomes NaN (a corrupted trajectory).
    NanReference,
    /// The controller thread panics (a bug in the loop): the run must still de-energise the drives.
    ControllerPanic,
    /// The I/O thread panics: its drop guard must still de-energise the drives.
    IoPanic,
    /// Three CAN sends fail with an I/O error while the bus itself keeps working.
    TransportError,
    /// Attack: one datagram in the tracker's own session (signed with its key, if any) with the
    /// sequence number 100000 ahead and a position 1 m away.
    TipSequenceJump,
    /// Attack: one datagram in the tracker's own session (signed) with a capture time 10 s in the
    /// future.
    TipFutureCapture,
    /// Attack: a second sender session (signed) at the true tip + 5 mm in x: 300 datagrams, 10 with
    /// each tracker frame, from `at_s`.
    TipSecondSession,
    /// Attack: unauthenticated CTRP v1 datagrams in the tracker's session, sequence numbers 1000
    /// ahead, at the true tip + 5 mm in x, one with each tracker frame for `duration_s`.
    TipUnauthenticated,
}

/// One scheduled fault.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultConfig {
    /// What.
    pub kind: FaultKind,
    /// When, seconds after the start of the motion.
    pub at_s: f64,
    /// How long (tracker faults), s. Default 1.
    #[serde(default = "one")]
    pub duration_s: f64,
    /// Which drive (drive faults). Default 3.
    #[serde(default = "three")]
    pub node: u8,
}

fn one() -> f64 {
    1.0
}
fn three() -> u8 {
    3
}

/// The software-in-the-loop simulation (used when the hardware interface is `sim` or `--sim`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SilConfig {
    /// How the loop reaches the simulated drives. Default `in-process`.
    pub transport: SilTransport,
    /// Simulated tracker frame rate (Hz), 1..=1000. Default 30 (the paper's cameras).
    pub tracker_rate_hz: f64,
    /// Tracker noise per axis (m, standard deviation), >= 0. Default 2e-5.
    pub tracker_noise_std_m: f64,
    /// Capture-to-send latency of the simulated tracker (ms), >= 0. Default 10.
    pub tracker_latency_ms: f64,
    /// Probability that a frame is lost (no datagram), in [0, 0.9]. Default 0.02.
    pub tracker_dropout: f64,
    /// Rate at which the simulated robot's shape follows the drives (Hz), 10..=1000. Default 100.
    pub plant_rate_hz: f64,
    /// Seed of the tracker noise and dropouts. Default 1.
    pub seed: u64,
    /// The simulated tracker starts sending this long after the SIL starts (ms), in
    /// [0, 60000]: a slow tracker at start-up. Default 0.
    pub tracker_start_delay_ms: f64,
    /// Write every CAN frame of the run (both directions, as the simulated drives see them) to
    /// this file in candump log format at the end. Optional (`--sil-can-trace`).
    pub can_trace: Option<PathBuf>,
    /// Faults to inject.
    pub faults: Vec<FaultConfig>,
}

impl Default for SilConfig {
    fn default() -> Self {
        SilConfig {
            transport: SilTransport::InProcess,
            tracker_rate_hz: 30.0,
            tracker_noise_std_m: 2e-5,
            tracker_latency_ms: 10.0,
            tracker_dropout: 0.02,
            plant_rate_hz: 100.0,
            seed: 1,
            tracker_start_delay_ms: 0.0,
            can_trace: None,
            faults: Vec::new(),
        }
    }
}

/// The run file as written. Paths are relative to the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunFile {
    /// Scenario: robot, controller settings, start joints, reference trajectory (and, for the
    /// software-in-the-loop run, the perturbed plant).
    pub scenario: String,
    /// Hardware description (ctr-hw's TOML: interface, node ids, axis scales, limits).
    pub hardware: String,
    /// Controller. Default `mpc`.
    #[serde(default = "default_controller")]
    pub controller: ControllerName,
    /// NMPC settings file, replacing the scenario's. Optional.
    #[serde(default)]
    pub mpc_settings: Option<String>,
    /// NMPC mode override. Optional.
    #[serde(default)]
    pub mode: Option<SolveMode>,
    /// Sample period (s), a whole multiple of the hardware's SYNC period. Default: the
    /// scenario's.
    #[serde(default)]
    pub sample_time_s: Option<f64>,
    /// CSV of timed tip waypoints (`t_s,x_m,y_m,z_m`, robot base frame) replacing the
    /// scenario's trajectory. Optional.
    #[serde(default)]
    pub reference_csv: Option<String>,
    /// Stop after this much of the reference (s). Default: the whole reference plus settling.
    #[serde(default)]
    pub duration_s: Option<f64>,
    /// Per-sample CSV log. Default `out/run.csv`.
    #[serde(default = "default_log")]
    pub log_csv: String,
    /// Compare each tip sample with the nominal model's tip at the joints of its capture time
    /// (the tracker's frame interval and latency make it several 10 ms samples old): the
    /// estimator's `delay_compensation`. `false` turns it off whatever `[estimator]` says.
    /// Default true.
    #[serde(default = "default_true")]
    pub compensate_tip_delay: bool,
    /// The tip-state estimator (ctr-mpc's `EstimatorSettings`: a Kalman filter of the
    /// model-to-robot tip disturbance, with delay compensation and an innovation gate).
    /// Default: the scenario's `[estimator]`.
    #[serde(default)]
    pub estimator: Option<ctr_mpc::EstimatorSettings>,
    /// The joints in `q` order and their axes.
    pub joints: Vec<JointConfig>,
    /// The UDP tip receiver (ctr-hw's validation settings).
    #[serde(default)]
    pub tracker: TipReceiverConfig,
    /// Supervision and reactions.
    #[serde(default)]
    pub safety: SafetyConfig,
    /// Software in the loop.
    #[serde(default)]
    pub sil: SilConfig,
}

fn default_controller() -> ControllerName {
    ControllerName::Mpc
}
fn default_true() -> bool {
    true
}
fn default_log() -> String {
    "out/run.csv".into()
}

/// Command-line overrides of the run file.
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    /// Run against the simulated drives and tracker whatever the hardware interface says.
    pub sil: bool,
    /// SIL transport.
    pub sil_transport: Option<SilTransport>,
    /// Controller.
    pub controller: Option<ControllerName>,
    /// NMPC mode.
    pub mode: Option<SolveMode>,
    /// EPOS4 operating mode, replacing the hardware file's (`ppm` or `csp`).
    pub drive_mode: Option<OperationMode>,
    /// Sample period (s).
    pub sample_time_s: Option<f64>,
    /// Run length (s).
    pub duration_s: Option<f64>,
    /// CSV log path.
    pub log_csv: Option<PathBuf>,
    /// Reference CSV.
    pub reference_csv: Option<PathBuf>,
    /// Tracker UDP bind address.
    pub tracker_bind: Option<String>,
    /// Extra faults.
    pub faults: Vec<FaultConfig>,
    /// SIL CAN trace file.
    pub sil_can_trace: Option<PathBuf>,
}

/// The joint <-> axis map, validated.
#[derive(Debug, Clone, Copy)]
pub struct JointMap {
    /// Joints (2N).
    pub n_joints: usize,
    /// Axis index of each joint.
    pub axis: [usize; ctr_model::MAX_JOINTS],
    /// Offset per joint.
    pub offset: [f64; ctr_model::MAX_JOINTS],
    /// Sign per joint (+1 or -1).
    pub sign: [f64; ctr_model::MAX_JOINTS],
}

impl JointMap {
    /// Joint value from an axis position.
    pub fn joint(&self, j: usize, axis_pos: f64) -> f64 {
        self.offset[j] + self.sign[j] * axis_pos
    }
    /// Axis position for joint value `q`.
    pub fn axis_pos(&self, j: usize, q: f64) -> f64 {
        (q - self.offset[j]) * self.sign[j]
    }
}

/// Everything the run needs, loaded and checked.
pub struct RunConfig {
    /// The file the run was read from.
    pub path: PathBuf,
    /// As written, after overrides.
    pub file: RunFile,
    /// Scenario (robot, plant, settings, trajectory).
    pub scenario: Scenario,
    /// Hardware.
    pub hardware: HardwareConfig,
    /// Controller kind.
    pub controller: ControllerKind,
    /// Reference.
    pub reference: Reference,
    /// Joint map.
    pub map: JointMap,
    /// Sample period (s).
    pub ts: f64,
    /// SYNC cycles per sample.
    pub syncs_per_sample: u32,
    /// SYNC cycle in which the commands of a sample are due (1 = the first SYNC after the
    /// sample's measurement).
    pub command_syncs: u32,
    /// Samples to run.
    pub n_samples: usize,
    /// True for a software-in-the-loop run.
    pub sil: bool,
    /// Per-sample CSV log path.
    pub log_csv: PathBuf,
    /// The CTRP v2 key of `[tracker] key_file` (path resolved against the run file's folder).
    pub tip_key: Option<ctr_hw::udp::TipKey>,
}

fn resolve(dir: &Path, p: &str) -> PathBuf {
    let p = Path::new(p);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        dir.join(p)
    }
}

/// Reads a TOML file into `T`, with the file, line and field of any error.
fn read_toml<T: serde::de::DeserializeOwned>(path: &Path, what: &str) -> Result<T> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the {what} file {}", path.display()))?;
    toml::from_str(&text).map_err(|e| {
        anyhow!(
            "{}: {}",
            path.display(),
            ctr_model::config::describe_toml_error(&text, &e)
        )
    })
}

impl SafetyConfig {
    /// Checks every field on its own (what the run file's `[safety]` may hold).
    ///
    /// # Errors
    /// The first field outside its range, named as in the run file.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("safety.tracker_stale_ms", self.tracker_stale_ms),
            ("safety.tracker_lost_ms", self.tracker_lost_ms),
            ("safety.tracker_startup_ms", self.tracker_startup_ms),
            (
                "safety.limit_tolerance_m_or_rad",
                self.limit_tolerance_m_or_rad,
            ),
            ("safety.start_tip_mismatch_m", self.start_tip_mismatch_m),
            ("safety.controller_watchdog_ms", self.controller_watchdog_ms),
        ] {
            finite_pos(name, v)?;
        }
        if self.tracker_lost_ms < self.tracker_stale_ms {
            bail!(
                "safety.tracker_lost_ms = {} must be >= safety.tracker_stale_ms = {}",
                self.tracker_lost_ms,
                self.tracker_stale_ms
            );
        }
        if self.max_consecutive_holds == 0 || self.max_consecutive_holds > 1000 {
            bail!(
                "safety.max_consecutive_holds = {}: must be in 1..=1000",
                self.max_consecutive_holds
            );
        }
        if self.limit_tolerance_m_or_rad > 1e-3 {
            bail!(
                "safety.limit_tolerance_m_or_rad = {}: must be <= 1e-3 (m or rad)",
                self.limit_tolerance_m_or_rad
            );
        }
        if !(10..=10_000).contains(&self.quick_stop_hold_ms) {
            bail!(
                "safety.quick_stop_hold_ms = {}: must be in 10..=10000",
                self.quick_stop_hold_ms
            );
        }
        Ok(())
    }
}

impl SilConfig {
    /// Checks every field on its own (what the run file's `[sil]` may hold); the fault nodes
    /// are checked against the hardware file by [`RunConfig::load`].
    ///
    /// # Errors
    /// The first field outside its range, named as in the run file.
    pub fn validate(&self) -> Result<()> {
        if !(self.tracker_rate_hz >= 1.0 && self.tracker_rate_hz <= 1000.0) {
            bail!(
                "sil.tracker_rate_hz = {}: must be in [1, 1000]",
                self.tracker_rate_hz
            );
        }
        if !(self.plant_rate_hz >= 10.0 && self.plant_rate_hz <= 1000.0) {
            bail!(
                "sil.plant_rate_hz = {}: must be in [10, 1000]",
                self.plant_rate_hz
            );
        }
        if !(self.tracker_noise_std_m >= 0.0 && self.tracker_noise_std_m < 0.01) {
            bail!(
                "sil.tracker_noise_std_m = {}: must be in [0, 0.01)",
                self.tracker_noise_std_m
            );
        }
        if !(self.tracker_latency_ms >= 0.0 && self.tracker_latency_ms <= 1000.0) {
            bail!(
                "sil.tracker_latency_ms = {}: must be in [0, 1000]",
                self.tracker_latency_ms
            );
        }
        if !(self.tracker_start_delay_ms >= 0.0 && self.tracker_start_delay_ms <= 60_000.0) {
            bail!(
                "sil.tracker_start_delay_ms = {}: must be in [0, 60000]",
                self.tracker_start_delay_ms
            );
        }
        if !(self.tracker_dropout >= 0.0 && self.tracker_dropout <= 0.9) {
            bail!(
                "sil.tracker_dropout = {}: must be in [0, 0.9]",
                self.tracker_dropout
            );
        }
        for (i, f) in self.faults.iter().enumerate() {
            if !(f.at_s.is_finite() && f.at_s >= 0.0) {
                bail!("sil.faults[{i}].at_s = {}: must be finite and >= 0", f.at_s);
            }
            finite_pos(&format!("sil.faults[{i}].duration_s"), f.duration_s)?;
        }
        Ok(())
    }
}

fn finite_pos(field: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        bail!("{field} = {v}: must be finite and > 0")
    }
}

impl RunFile {
    /// Reads the run file at `path` (file, line and field of a parse error named).
    ///
    /// # Errors
    /// A missing file or a parse error.
    pub fn read(path: &Path) -> Result<RunFile> {
        read_toml(path, "run configuration")
    }

    /// Applies the command-line overrides; paths of the file are resolved against `dir` (the run
    /// file's folder), paths given on the command line are taken as they are.
    pub fn apply(&mut self, ov: &Overrides, dir: &Path) {
        if let Some(c) = ov.controller {
            self.controller = c;
        }
        if let Some(m) = ov.mode {
            self.mode = Some(m);
        }
        if let Some(t) = ov.sample_time_s {
            self.sample_time_s = Some(t);
        }
        if let Some(d) = ov.duration_s {
            self.duration_s = Some(d);
        }
        if let Some(t) = ov.sil_transport {
            self.sil.transport = t;
        }
        if let Some(b) = &ov.tracker_bind {
            self.tracker.bind = b.clone();
        }
        self.sil.faults.extend(ov.faults.iter().copied());
        if let Some(p) = &ov.sil_can_trace {
            self.sil.can_trace = Some(p.clone());
        } else if let Some(p) = &self.sil.can_trace {
            self.sil.can_trace = Some(dir.join(p));
        }
        if let Some(k) = &self.tracker.key_file {
            self.tracker.key_file = Some(resolve(dir, &k.to_string_lossy()));
        }
    }

    /// Checks every field on its own, before any other file is read; the checks against the
    /// scenario, the robot and the hardware are [`RunConfig::load`]'s.
    ///
    /// # Errors
    /// The first field outside its range, named as in the run file (`path` names the file).
    pub fn validate(&self, path: &Path) -> Result<()> {
        if let Some(ts) = self.sample_time_s {
            finite_pos("sample_time_s", ts)?;
        }
        if let Some(d) = self.duration_s {
            finite_pos("duration_s", d)?;
        }
        if let Some(e) = &self.estimator {
            e.validate().context("[estimator]")?;
        }
        self.tracker
            .validate()
            .map_err(|e| anyhow!("[tracker] of {}: {e}", path.display()))?;
        self.safety.validate()?;
        self.sil.validate()?;
        for (j, jc) in self.joints.iter().enumerate() {
            if !jc.offset_m_or_rad.is_finite() {
                bail!(
                    "joints[{j}].offset_m_or_rad = {}: must be finite",
                    jc.offset_m_or_rad
                );
            }
        }
        Ok(())
    }
}

/// The scenario of a run file with the run's sample period, NMPC settings, mode and estimator.
fn load_scenario(file: &RunFile, dir: &Path) -> Result<Scenario> {
    let sc_path = resolve(dir, &file.scenario);
    let mut scenario = Scenario::from_file(&sc_path)
        .with_context(|| format!("loading the scenario {}", sc_path.display()))?;
    // the sample period the NMPC's step weights were written for
    let mut ts_weights = scenario.config.sample_time_s;
    if let Some(ts) = file.sample_time_s {
        let mut cfg = scenario.config.clone();
        cfg.sample_time_s = ts;
        let sdir = sc_path.parent().map(Path::to_path_buf).unwrap_or_default();
        scenario = Scenario::from_config(cfg, &sdir)
            .with_context(|| format!("scenario {} with sample_time_s = {ts}", sc_path.display()))?;
    }
    let ts = scenario.config.sample_time_s;
    // the robot PC's loop is real time: the converged NMPC stops at its deadline
    scenario.config.realtime = true;
    if let Some(p) = &file.mpc_settings {
        let p = resolve(dir, p);
        let mut s = MpcSettings::from_toml_file(&p)
            .with_context(|| format!("loading the NMPC settings {}", p.display()))?;
        ts_weights = s.sample_time_s;
        s.sample_time_s = ts;
        scenario.mpc = s;
    }
    if let Some(m) = file.mode {
        scenario.mpc.mode = m;
    }
    scenario.mpc.sample_time_s = ts;
    if let Some(e) = &file.estimator {
        scenario.config.estimator = e.clone();
    }
    if !file.compensate_tip_delay {
        scenario.config.estimator.delay_compensation = false;
    }
    // R weighs the joint step of one sample: at another sample period the same weight would
    // weigh joint speed (ts_weights / ts)^2 times less (225 times from 150 ms to 10 ms) and
    // leave the fast loop undamped. Keep the penalty on joint speed.
    if (ts - ts_weights).abs() > 1e-12 * ts_weights {
        let f = (ts_weights / ts).powi(2);
        scenario.mpc.translation_step_weight_1_m2 *= f;
        scenario.mpc.rotation_step_weight_1_rad2 *= f;
        tracing::info!(
            from_s = ts_weights,
            to_s = ts,
            factor = f,
            translation_step_weight_1_m2 = scenario.mpc.translation_step_weight_1_m2,
            rotation_step_weight_1_rad2 = scenario.mpc.rotation_step_weight_1_rad2,
            "NMPC step weights scaled to the run's sample period (same penalty on joint speed)"
        );
    }
    scenario
        .mpc
        .validate()
        .context("NMPC settings of the run")?;
    Ok(scenario)
}

/// The hardware file of a run file with the drive-mode override, validated; the flag is true
/// for a software-in-the-loop run (then the interface is the simulated network).
fn load_hardware(file: &RunFile, dir: &Path, ov: &Overrides) -> Result<(HardwareConfig, bool)> {
    let hw_path = resolve(dir, &file.hardware);
    let mut hardware: HardwareConfig = read_toml(&hw_path, "hardware")?;
    if let Some(m) = ov.drive_mode {
        hardware.mode = m;
    }
    hardware
        .validate()
        .with_context(|| format!("hardware file {}", hw_path.display()))?;
    let sil = ov.sil || hardware.interface == InterfaceConfig::Sim;
    if sil {
        hardware.interface = InterfaceConfig::Sim;
    }
    Ok((hardware, sil))
}

/// How the control sample sits on the SYNC grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Timing {
    /// SYNC cycles per sample.
    syncs_per_sample: u32,
    /// SYNC cycle in which a sample's commands are due.
    command_syncs: u32,
}

impl Timing {
    /// Checks that the sample period `ts` is a whole multiple of the SYNC period and places the
    /// commands: the converged NMPC's after its deadline, every other controller's on the first
    /// SYNC.
    fn new(
        ts: f64,
        hardware: &HardwareConfig,
        hw_file: &Path,
        controller: ControllerKind,
        mpc: &MpcSettings,
    ) -> Result<Timing> {
        let sync_s = f64::from(hardware.sync_period_ms) * 1e-3;
        let ratio = ts / sync_s;
        if (ratio - ratio.round()).abs() > 1e-6 || ratio.round() < 1.0 {
            bail!(
                "sample_time_s = {ts} s is not a whole multiple of the hardware's sync_period_ms = {} ms",
                hardware.sync_period_ms
            );
        }
        let syncs_per_sample = ratio.round() as u32;
        if hardware.mode == OperationMode::Ppm && syncs_per_sample < 2 {
            // set point on one SYNC, acknowledge cleared on the next: a target every second SYNC
            tracing::warn!(
                sample_time_s = ts,
                sync_period_ms = hardware.sync_period_ms,
                "PPM takes a new target every second SYNC (new-set-point handshake): with one \
                 SYNC per sample every other command is superseded before it goes out; use \
                 mode = \"csp\" in {} (or --drive-mode csp) below two SYNC periods per sample",
                hw_file.display()
            );
        }
        let command_syncs = match (controller, mpc.mode) {
            (
                ControllerKind::Mpc { .. } | ControllerKind::MpcStable { .. },
                SolveMode::Converged,
            ) => (((mpc.deadline_s + 0.005) / sync_s).ceil() as u32 + 1).clamp(1, syncs_per_sample),
            _ => 1,
        };
        Ok(Timing {
            syncs_per_sample,
            command_syncs,
        })
    }
}

impl RunConfig {
    /// The earliest time (after the start of the motion) of an injected SIL fault of `kind`.
    pub fn fault_at(&self, kind: FaultKind) -> Option<Duration> {
        self.file
            .sil
            .faults
            .iter()
            .filter(|f| f.kind == kind)
            .map(|f| f.at_s)
            .min_by(f64::total_cmp)
            .map(Duration::from_secs_f64)
    }

    /// Loads the run file at `path`, applies `ov`, loads and checks everything it names: the
    /// run file's own fields first ([`RunFile::validate`]), then the scenario and the NMPC
    /// settings, the hardware file, the timing, and last what ties them together (fault nodes,
    /// joint map and limits, the reference).
    ///
    /// # Errors
    /// Missing files, parse errors (file, line, field), invalid values (field and allowed
    /// range), hardware limits that contradict the robot's, a joint map that does not fit the
    /// robot or the axes, a sample period that is no multiple of the SYNC period.
    pub fn load(path: &Path, ov: &Overrides) -> Result<RunConfig> {
        let mut file = RunFile::read(path)?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        file.apply(ov, &dir);
        file.validate(path)?;
        let log_csv = match &ov.log_csv {
            Some(p) => p.clone(),
            None => resolve(&dir, &file.log_csv),
        };
        let scenario = load_scenario(&file, &dir)?;
        let ts = scenario.config.sample_time_s;
        let margin = if scenario.mpc.stability_margin > 0.0 {
            scenario.mpc.stability_margin
        } else {
            DEFAULT_STABILITY_MARGIN
        };
        let controller = file.controller.kind(scenario.mpc.horizon, margin);
        let (hardware, sil) = load_hardware(&file, &dir, ov)?;
        let timing = Timing::new(
            ts,
            &hardware,
            &resolve(&dir, &file.hardware),
            controller,
            &scenario.mpc,
        )?;
        // The CTRP v2 key, read once here so that a bad key file is refused before anything
        // moves; the SIL's simulated tracker signs with it.
        let tip_key = match &file.tracker.key_file {
            Some(k) => Some(
                ctr_hw::udp::TipKey::from_file(file.tracker.key_id, k)
                    .map_err(|e| anyhow!("[tracker] key_file of {}: {e}", path.display()))?,
            ),
            None => None,
        };
        check_faults(&file.sil, &hardware, sil)?;
        let map = check_joint_map(&file.joints, &hardware, &scenario)?;
        let reference = match ov
            .reference_csv
            .clone()
            .or_else(|| file.reference_csv.as_ref().map(|p| resolve(&dir, p)))
        {
            Some(p) => Reference::from_csv(&p)?,
            None => Reference::Scenario,
        };
        let full = match &reference {
            Reference::Scenario => scenario.duration(),
            Reference::Waypoints(w) => w.duration(),
        };
        let duration = file.duration_s.map_or(full, |d| d.min(full));
        let n_samples = ((duration / ts).round() as usize).max(1);
        Ok(RunConfig {
            path: path.to_path_buf(),
            file,
            scenario,
            hardware,
            controller,
            reference,
            map,
            ts,
            syncs_per_sample: timing.syncs_per_sample,
            command_syncs: timing.command_syncs,
            n_samples,
            sil,
            log_csv,
            tip_key,
        })
    }

    /// The desired tip (robot base frame) at time `t` of the run.
    pub fn desired(&self, t: f64) -> nalgebra::Vector3<f64> {
        match &self.reference {
            Reference::Scenario => self.scenario.desired(t),
            Reference::Waypoints(w) => w.position(t),
        }
    }
}

/// Per-joint box of the robot's joint limits (m or rad; infinite where unbounded): the
/// strokes, the entry margin and the carriage gaps give each `beta_i` a range.
pub fn robot_joint_box(robot: &ctr_model::Robot) -> Vec<(f64, f64)> {
    let n = robot.n_tubes();
    let lim = robot.limits();
    let mut b = Vec::with_capacity(2 * n);
    for i in 0..n {
        let hi = -lim.entry_margin - (n - 1 - i) as f64 * lim.collar_gap;
        b.push((lim.min_base[i], hi));
    }
    for i in 0..n {
        match &lim.rotation_range {
            Some(r) => b.push((r[i][0], r[i][1])),
            None => b.push((f64::NEG_INFINITY, f64::INFINITY)),
        }
    }
    b
}

/// The SIL faults against the hardware file: every fault names a node of it, and faults only in
/// a software-in-the-loop run.
fn check_faults(sil_cfg: &SilConfig, hardware: &HardwareConfig, sil: bool) -> Result<()> {
    for (i, f) in sil_cfg.faults.iter().enumerate() {
        if !hardware.axes.iter().any(|a| a.node_id == f.node) {
            bail!(
                "sil.faults[{i}].node = {}: not a node of the hardware file",
                f.node
            );
        }
    }
    if !sil_cfg.faults.is_empty() && !sil {
        bail!(
            "sil.faults are only allowed in a software-in-the-loop run (--sim or interface kind = \"sim\")"
        );
    }
    Ok(())
}

/// The joint map of the run file against the robot and the hardware: names in `q` order, one
/// axis of the right kind per joint, axis travel containing the robot's joint limits and the
/// start, axis speed above the robot's rate limits.
fn check_joint_map(joints: &[JointConfig], hw: &HardwareConfig, sc: &Scenario) -> Result<JointMap> {
    let robot = &sc.robot;
    let n = robot.n_tubes();
    let nj = 2 * n;
    if joints.len() != nj {
        bail!(
            "joints: {} entries, the robot has {nj} joints (beta1..beta{n}, theta1..theta{n})",
            joints.len()
        );
    }
    if hw.axes.len() != nj {
        bail!(
            "hardware axes: {} axes, the robot has {nj} joints: every joint needs exactly one axis",
            hw.axes.len()
        );
    }
    let mut map = JointMap {
        n_joints: nj,
        axis: [0; ctr_model::MAX_JOINTS],
        offset: [0.0; ctr_model::MAX_JOINTS],
        sign: [1.0; ctr_model::MAX_JOINTS],
    };
    let bx = robot_joint_box(robot);
    let lim = robot.limits();
    for (j, jc) in joints.iter().enumerate() {
        let want = if j < n {
            format!("beta{}", j + 1)
        } else {
            format!("theta{}", j - n + 1)
        };
        if jc.name != want {
            bail!(
                "joints[{j}].name = {:?}: expected {want:?} (joints in q order: beta1..beta{n}, theta1..theta{n})",
                jc.name
            );
        }
        let Some(ai) = hw.axes.iter().position(|a| a.name == jc.axis) else {
            let names: Vec<&str> = hw.axes.iter().map(|a| a.name.as_str()).collect();
            bail!(
                "joints[{j}].axis = {:?}: no such axis in the hardware file (axes: {})",
                jc.axis,
                names.join(", ")
            );
        };
        if let Some(k) = joints[..j].iter().position(|o| o.axis == jc.axis) {
            bail!(
                "joints[{j}].axis = {:?}: already used by joints[{k}]",
                jc.axis
            );
        }
        let a = &hw.axes[ai];
        let kind_ok = if j < n {
            a.kind == AxisKind::Translation
        } else {
            a.kind == AxisKind::Rotation
        };
        if !kind_ok {
            bail!(
                "joints[{j}] ({want}) is driven by axis {:?} of kind {:?}: {want} needs a {} axis",
                a.name,
                a.kind,
                if j < n { "translation" } else { "rotation" }
            );
        }
        map.axis[j] = ai;
        map.offset[j] = jc.offset_m_or_rad;
        map.sign[j] = if jc.invert { -1.0 } else { 1.0 };
        // The axis travel, in joint units, must contain every value the robot allows.
        let (p, q) = (
            map.joint(j, a.position_min_m_or_rad),
            map.joint(j, a.position_max_m_or_rad),
        );
        let (lo, hi) = (p.min(q), p.max(q));
        let (rlo, rhi) = bx[j];
        let tol = 1e-9;
        if (rlo < lo - tol || rhi > hi + tol) && rlo.is_finite() && rhi.is_finite() {
            bail!(
                "hardware axis {:?} (axes[{ai}]) covers {want} in [{lo:.6}, {hi:.6}], but the robot allows {want} in [{rlo:.6}, {rhi:.6}]: the axis limits must contain the robot's joint limits (or narrow the robot's limits)",
                a.name
            );
        }
        let start = sc.config.start_q[j];
        if start < lo || start > hi {
            bail!(
                "scenario start_q[{j}] ({want}) = {start}: outside the travel [{lo:.6}, {hi:.6}] of axis {:?}",
                a.name
            );
        }
        let rate = if j < n {
            lim.max_translation_rate
        } else {
            lim.max_rotation_rate
        };
        if a.max_speed_m_or_rad_per_s < rate {
            bail!(
                "hardware axis {:?}: max_speed_m_or_rad_per_s = {} is below the robot's rate limit {rate} for {want}: the drive could not follow the controller",
                a.name,
                a.max_speed_m_or_rad_per_s
            );
        }
    }
    Ok(map)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_errors_name_the_file_line_and_column_of_the_toml_parser() {
        let dir = std::env::temp_dir().join(format!("ctr-run-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("run.toml");
        // the unknown field starts at column 1 of line 3
        std::fs::write(
            &p,
            "scenario = \"s.toml\"\nhardware = \"h.toml\"\njoitns = []\n",
        )
        .unwrap();
        let e = format!("{:#}", RunFile::read(&p).unwrap_err());
        std::fs::remove_dir_all(&dir).ok();
        assert!(e.contains("TOML parse error at line 3, column 1"), "{e}");
        assert!(e.contains("run.toml") && e.contains("joitns"), "{e}");
    }

    #[test]
    fn run_file_fields_are_checked_before_any_other_file_is_read() {
        // the scenario and hardware files do not exist: the bad field is named first
        let mut f: RunFile = toml::from_str(
            "scenario = \"missing.toml\"\nhardware = \"missing.toml\"\njoints = []\n",
        )
        .unwrap();
        f.validate(Path::new("run.toml")).unwrap();
        f.duration_s = Some(-1.0);
        let e = f.validate(Path::new("run.toml")).unwrap_err().to_string();
        assert!(e.contains("duration_s = -1"), "{e}");
        f.duration_s = None;
        f.joints.push(JointConfig {
            name: "beta1".into(),
            axis: "a".into(),
            offset_m_or_rad: f64::INFINITY,
            invert: false,
        });
        let e = f.validate(Path::new("run.toml")).unwrap_err().to_string();
        assert!(e.contains("joints[0].offset_m_or_rad = inf"), "{e}");
    }

    #[test]
    fn fields_written_without_units_still_load() {
        let with = |offset: &str, tol: &str| -> RunFile {
            toml::from_str(&format!(
                "scenario = \"s.toml\"\nhardware = \"h.toml\"\n\
                 [[joints]]\nname = \"beta1\"\naxis = \"a\"\n{offset} = -0.5\n\
                 [safety]\n{tol} = 2e-6\n"
            ))
            .unwrap()
        };
        let old = with("offset", "limit_tolerance");
        let new = with("offset_m_or_rad", "limit_tolerance_m_or_rad");
        assert_eq!(old, new);
        assert_eq!(new.joints[0].offset_m_or_rad, -0.5);
        assert_eq!(new.safety.limit_tolerance_m_or_rad, 2e-6);
    }

    #[test]
    fn safety_and_sil_defaults_are_valid_and_bad_fields_are_named() {
        SafetyConfig::default().validate().unwrap();
        SilConfig::default().validate().unwrap();
        let s = SafetyConfig {
            tracker_lost_ms: 1.0,
            tracker_stale_ms: 2.0,
            ..SafetyConfig::default()
        };
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("safety.tracker_lost_ms"), "{e}");
        let s = SafetyConfig {
            controller_watchdog_ms: f64::NAN,
            ..SafetyConfig::default()
        };
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("safety.controller_watchdog_ms = NaN"), "{e}");
        let sl = SilConfig {
            tracker_dropout: 0.95,
            ..SilConfig::default()
        };
        let e = sl.validate().unwrap_err().to_string();
        assert!(e.contains("sil.tracker_dropout = 0.95"), "{e}");
    }
}
