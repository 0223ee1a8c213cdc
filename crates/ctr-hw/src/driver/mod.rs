//! CANopen master helpers and the multi-axis EPOS4 robot driver.

use crate::canopen::cia402::{
    CW_CHANGE_IMMEDIATELY, CW_NEW_SETPOINT, Cia402Sequencer, SW_FOLLOWING_ERROR, SW_SETPOINT_ACK,
    SW_TARGET_REACHED, State402, Target402,
};
use crate::canopen::cob;
use crate::canopen::emcy::Emcy;
use crate::canopen::heartbeat::{HeartbeatConsumer, HeartbeatEvent, HeartbeatProducer};
use crate::canopen::nmt::{NmtCommand, NmtState, nmt_frame};
use crate::canopen::pdo::{MapEntry, PdoConfig, PdoKind, PdoMapping};
use crate::canopen::sdo::{self, SdoClient, SdoStep};
use crate::canopen::sync::SyncProducer;
use crate::epos4::config::HardwareConfig;
use crate::epos4::config::MAX_AXES;
use crate::epos4::od::{self, OperationMode};
use crate::epos4::scale::AxisScale;
use crate::error::HwError;
use crate::frame::Frame;
use crate::transport::CanTransport;
use std::collections::VecDeque;
use std::fmt;
use std::time::Duration;

/// How many times [`Robot::bring_up`] configures the drives before it gives up on one that keeps booting up.
const BRING_UP_CONFIGURE_ROUNDS: usize = 3;

mod end;
pub use end::{Confirmation, NodeEnd, ShutdownReport};

/// Why the robot was stopped.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum StopCause {
    /// The drive reported Fault (or fault reaction).
    Fault {
        /// Statusword.
        statusword: u16,
    },
    /// The drive sent an emergency message.
    Emcy(Emcy),
    /// No heartbeat within the timeout.
    HeartbeatLost {
        /// Silence duration.
        silent_for: Duration,
    },
    /// The drive sent a boot-up message while running (it rebooted).
    UnexpectedBootUp,
    /// The drive reported an unexpected NMT state.
    UnexpectedNmtState(NmtState),
    /// No TPDO feedback for several SYNC cycles.
    FeedbackLost {
        /// Consecutive cycles without feedback.
        missed_cycles: u32,
    },
    /// The CAN controller went bus-off.
    BusOff,
    /// An SDO transfer failed while running.
    SdoFailure,
    /// A stop was requested by the application.
    Requested,
}

impl fmt::Display for StopCause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StopCause::Fault { statusword } => {
                write!(f, "drive fault (statusword 0x{statusword:04X})")
            }
            StopCause::Emcy(e) => write!(f, "{e}"),
            StopCause::HeartbeatLost { silent_for } => {
                write!(f, "heartbeat lost (silent for {silent_for:?})")
            }
            StopCause::UnexpectedBootUp => write!(f, "unexpected boot-up (drive rebooted)"),
            StopCause::UnexpectedNmtState(s) => write!(f, "unexpected NMT state {s:?}"),
            StopCause::FeedbackLost { missed_cycles } => {
                write!(f, "no PDO feedback for {missed_cycles} cycles")
            }
            StopCause::BusOff => write!(f, "CAN bus off"),
            StopCause::SdoFailure => write!(f, "SDO failure while running"),
            StopCause::Requested => write!(f, "stop requested"),
        }
    }
}

/// A background event seen by the [`Master`] while it received frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MasterEvent {
    /// A heartbeat consumer event.
    Heartbeat(HeartbeatEvent),
    /// An emergency message.
    Emcy(Emcy),
}

/// Blocking CANopen master helpers over a transport: NMT, SDO (per node, serialised), heartbeat producer and
/// consumer, EMCY collection. Every wait uses the transport's clock, so it works in virtual time too.
pub struct Master<T: CanTransport> {
    bus: T,
    sdo: Vec<SdoClient>,
    hb_prod: HeartbeatProducer,
    hb: HeartbeatConsumer,
    events: VecDeque<MasterEvent>,
}

impl<T: CanTransport> Master<T> {
    /// A master for `nodes`, producing its own heartbeat as `master_node` every `master_hb` (zero = off),
    /// supervising node heartbeats with `hb_timeout` (once armed), SDO timeout `sdo_timeout`.
    pub fn new(
        bus: T,
        nodes: &[u8],
        master_node: u8,
        master_hb: Duration,
        hb_timeout: Duration,
        sdo_timeout: Duration,
    ) -> Self {
        let now = bus.now();
        Master {
            sdo: nodes
                .iter()
                .map(|&n| SdoClient::new(n, sdo_timeout))
                .collect(),
            hb_prod: HeartbeatProducer::new(master_node, master_hb, now),
            hb: HeartbeatConsumer::new(nodes, hb_timeout),
            events: VecDeque::with_capacity(64),
            bus,
        }
    }

    /// The transport.
    pub fn bus(&self) -> &T {
        &self.bus
    }

    /// The transport, mutably (e.g. for simulator fault injection).
    pub fn bus_mut(&mut self) -> &mut T {
        &mut self.bus
    }

    /// Consumes the master, returning the transport.
    pub fn into_bus(self) -> T {
        self.bus
    }

    /// The transport's time.
    pub fn now(&self) -> Duration {
        self.bus.now()
    }

    /// Sends one frame.
    pub fn send(&mut self, f: &Frame) -> Result<(), HwError> {
        self.bus.send(f)
    }

    /// Sends an NMT command to `node` (0 = all).
    pub fn nmt(&mut self, cmd: NmtCommand, node: u8) -> Result<(), HwError> {
        self.bus.send(&nmt_frame(cmd, node))
    }

    /// Starts heartbeat supervision of all nodes now.
    pub fn arm_heartbeat(&mut self) {
        let now = self.now();
        self.hb.arm(now);
    }

    /// Stops heartbeat supervision.
    pub fn disarm_heartbeat(&mut self) {
        self.hb.disarm();
    }

    /// Takes the oldest pending background event.
    pub fn take_event(&mut self) -> Option<MasterEvent> {
        self.events.pop_front()
    }

    fn push_event(&mut self, e: MasterEvent) {
        if self.events.len() == self.events.capacity() {
            self.events.pop_front();
        }
        self.events.push_back(e);
    }

    /// Sends the master heartbeat if due and checks heartbeat timeouts. Does not allocate.
    pub fn service(&mut self) -> Result<(), HwError> {
        let now = self.now();
        if let Some(f) = self.hb_prod.poll(now) {
            self.bus.send(&f)?;
        }
        while let Some(e) = self.hb.poll(now) {
            self.push_event(MasterEvent::Heartbeat(e));
        }
        Ok(())
    }

    /// Receives one frame (waiting at most `timeout`, bounded by the master's own deadlines), records heartbeat
    /// and EMCY events, and returns the frame. Does not allocate.
    pub fn poll_frame(&mut self, timeout: Duration) -> Result<Option<Frame>, HwError> {
        self.service()?;
        let now = self.now();
        let mut wait = timeout;
        if let Some(d) = self.hb_prod.deadline() {
            wait = wait.min(d.saturating_sub(now));
        }
        if let Some(d) = self.hb.deadline() {
            wait = wait.min(d.saturating_sub(now) + Duration::from_millis(1));
        }
        let f = self.bus.recv(wait)?;
        let now = self.now();
        if let Some(f) = &f {
            if let Some(e) = self.hb.on_frame(now, f) {
                self.push_event(MasterEvent::Heartbeat(e));
            } else if let Some(e) = Emcy::decode(f) {
                self.push_event(MasterEvent::Emcy(e));
            }
        }
        Ok(f)
    }

    /// Waits until `t`, handling background frames.
    pub fn pump_until(&mut self, t: Duration) -> Result<(), HwError> {
        loop {
            let now = self.now();
            if now >= t {
                return self.service();
            }
            self.poll_frame(t - now)?;
        }
    }

    /// Waits for a boot-up message from each of `nodes` (events for them are consumed), up to `timeout`.
    pub fn wait_boot_up(&mut self, nodes: &[u8], timeout: Duration) -> Result<(), HwError> {
        let end = self.now() + timeout;
        let mut seen = [false; 16];
        loop {
            while let Some(e) = self.take_event() {
                if let MasterEvent::Heartbeat(HeartbeatEvent::BootUp { node }) = e
                    && let Some(i) = nodes.iter().position(|&n| n == node)
                {
                    seen[i.min(15)] = true;
                }
            }
            if let Some(i) = (0..nodes.len().min(16)).find(|&i| !seen[i]) {
                let now = self.now();
                if now >= end {
                    return Err(HwError::Timeout {
                        node: nodes[i],
                        what: "boot-up",
                        timeout,
                    });
                }
                self.poll_frame(end - now)?;
            } else {
                return Ok(());
            }
        }
    }

    /// Receives and records every frame already waiting in the transport, without blocking, then drops the
    /// pending events: what was said before this point (old boot-ups, beats) cannot be mistaken for an answer.
    pub fn flush(&mut self) -> Result<(), HwError> {
        while self.poll_frame(Duration::ZERO)?.is_some() {}
        self.events.clear();
        Ok(())
    }

    fn client(&mut self, node: u8) -> Result<usize, HwError> {
        self.sdo
            .iter()
            .position(|c| c.node() == node)
            .ok_or(HwError::InvalidConfig {
                field: "node".to_owned(),
                value: node.to_string(),
                constraint: "node is not managed by this master",
            })
    }

    /// Runs one SDO transfer to its end. A transport error cancels it locally (the client is free
    /// for the next transfer; the server times out on its own) and is returned.
    fn transfer(&mut self, i: usize, first: Frame) -> Result<(), HwError> {
        let r = self.transfer_inner(i, first);
        if r.is_err() {
            // Nothing to send: the bus just failed, and the server's own timeout ends its side.
            let _ = self.sdo[i].cancel(sdo::ABORT_TIMEOUT);
        }
        r
    }

    fn transfer_inner(&mut self, i: usize, first: Frame) -> Result<(), HwError> {
        self.bus.send(&first)?;
        loop {
            let now = self.now();
            let step = self.sdo[i].poll(now);
            let step = match step {
                SdoStep::Idle => {
                    let wait = self.sdo[i].deadline().unwrap_or(now).saturating_sub(now);
                    match self.poll_frame(wait)? {
                        Some(f) => {
                            let now = self.now();
                            self.sdo[i].on_frame(now, &f)
                        }
                        None => continue,
                    }
                }
                s => s,
            };
            match step {
                SdoStep::Idle => {}
                SdoStep::Send(f) => self.bus.send(&f)?,
                SdoStep::Done => return Ok(()),
                SdoStep::Failed { error, abort } => {
                    if let Some(a) = abort {
                        self.bus.send(&a)?;
                    }
                    return Err(error);
                }
            }
        }
    }

    /// Reads `index:sub` of `node` (expedited or segmented); returns the bytes.
    pub fn sdo_read(&mut self, node: u8, index: u16, sub: u8) -> Result<Vec<u8>, HwError> {
        let i = self.client(node)?;
        let now = self.now();
        let f = self.sdo[i].upload(now, index, sub)?;
        self.transfer(i, f)?;
        Ok(self.sdo[i].data().to_vec())
    }

    /// Writes `data` to `index:sub` of `node` (expedited for 1..=4 bytes, segmented otherwise).
    pub fn sdo_write(&mut self, node: u8, index: u16, sub: u8, data: &[u8]) -> Result<(), HwError> {
        let i = self.client(node)?;
        let now = self.now();
        let f = self.sdo[i].download(now, index, sub, data)?;
        self.transfer(i, f)
    }

    /// Reads an integer object of `n` bytes (1, 2 or 4), sign-extended when `signed`.
    pub fn read_int(
        &mut self,
        node: u8,
        index: u16,
        sub: u8,
        n: usize,
        signed: bool,
    ) -> Result<i64, HwError> {
        let d = self.sdo_read(node, index, sub)?;
        if d.len() != n {
            return Err(HwError::SdoProtocol {
                node,
                index,
                sub,
                detail: "unexpected data length",
            });
        }
        let mut b = [0u8; 8];
        b[..n].copy_from_slice(&d);
        let raw = u64::from_le_bytes(b);
        Ok(if signed {
            let sh = 64 - 8 * n as u32;
            ((raw << sh) as i64) >> sh
        } else {
            raw as i64
        })
    }

    /// Writes the low `n` bytes (1, 2 or 4) of `v`.
    pub fn write_int(
        &mut self,
        node: u8,
        index: u16,
        sub: u8,
        n: usize,
        v: i64,
    ) -> Result<(), HwError> {
        let b = v.to_le_bytes();
        self.sdo_write(node, index, sub, &b[..n.clamp(1, 8)])
    }

    /// Writes then reads back an integer object; errors with [`HwError::ReadBackMismatch`].
    pub fn write_verify(
        &mut self,
        node: u8,
        index: u16,
        sub: u8,
        n: usize,
        signed: bool,
        v: i64,
    ) -> Result<(), HwError> {
        self.write_int(node, index, sub, n, v)?;
        let r = self.read_int(node, index, sub, n, signed)?;
        let mask = if n >= 8 { -1i64 } else { (1i64 << (8 * n)) - 1 };
        if (r & mask) != (v & mask) {
            return Err(HwError::ReadBackMismatch {
                node,
                index,
                sub,
                written: v,
                read: r,
            });
        }
        Ok(())
    }
}

/// Where a stop came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopEvent {
    /// Axis index (into the config's `axes`).
    pub axis: usize,
    /// Node id.
    pub node: u8,
    /// Why.
    pub cause: StopCause,
    /// When (transport time).
    pub at: Duration,
}

/// The outcome of one control cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CycleStatus {
    /// All axes running.
    Running,
    /// The robot is stopped (all axes quick-stopped); the first cause is given.
    Stopped(StopEvent),
}

/// Latest feedback of one axis (from TPDO1 = statusword + position actual).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisFeedback {
    /// Position actual in SI units (rad or m).
    pub position: f64,
    /// Position actual in increments.
    pub position_inc: i32,
    /// Statusword.
    pub statusword: u16,
    /// Decoded CiA 402 state.
    pub state: State402,
    /// True when this cycle's TPDO arrived.
    pub fresh: bool,
}

impl AxisFeedback {
    /// Statusword bit 10 (target reached).
    pub fn target_reached(&self) -> bool {
        self.statusword & SW_TARGET_REACHED != 0
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Ppm {
    Idle,
    Pending(i32),
    Asserted(i32),
}

/// Host-side CSP interpolator: timed waypoints (fixed capacity 64), linearly interpolated at each SYNC.
#[derive(Debug, Clone)]
pub struct CspInterpolator {
    pts: [(Duration, f64); 64],
    len: usize,
}

impl Default for CspInterpolator {
    fn default() -> Self {
        CspInterpolator {
            pts: [(Duration::ZERO, 0.0); 64],
            len: 0,
        }
    }
}

impl CspInterpolator {
    /// Clears all waypoints.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Adds a waypoint (position in increments) at time `t`; later waypoints are discarded first (a new
    /// horizon replaces the old one from `t` on). When full, the oldest is dropped. No allocation.
    pub fn push(&mut self, t: Duration, inc: f64) {
        while self.len > 0 && self.pts[self.len - 1].0 >= t {
            self.len -= 1;
        }
        if self.len == self.pts.len() {
            self.pts.copy_within(1.., 0);
            self.len -= 1;
        }
        self.pts[self.len] = (t, inc);
        self.len += 1;
    }

    /// The interpolated position at `t` (holds the first/last waypoint outside the range); `None` when empty.
    /// Drops waypoints that are no longer needed.
    pub fn sample(&mut self, t: Duration) -> Option<f64> {
        if self.len == 0 {
            return None;
        }
        // Keep one waypoint at or before t.
        let mut k = 0;
        while k + 1 < self.len && self.pts[k + 1].0 <= t {
            k += 1;
        }
        if k > 0 {
            self.pts.copy_within(k..self.len, 0);
            self.len -= k;
        }
        let (t0, p0) = self.pts[0];
        if t <= t0 || self.len == 1 {
            return Some(p0);
        }
        let (t1, p1) = self.pts[1];
        let a = (t - t0).as_secs_f64() / (t1 - t0).as_secs_f64().max(1e-9);
        Some(p0 + (p1 - p0) * a.clamp(0.0, 1.0))
    }
}

struct AxisRt {
    node: u8,
    scale: AxisScale,
    min_inc: i32,
    max_inc: i32,
    seq: Cia402Sequencer,
    cmd_inc: i32,
    ppm: Ppm,
    csp: CspInterpolator,
    missed: u32,
    homing: bool,
    bit4: bool,
}

/// The multi-axis EPOS4 driver (six axes on the robot).
///
/// Typical use: [`Robot::new`], [`Robot::bring_up`] (reset, configure, start, enable all together), then call
/// [`Robot::cycle`] every SYNC period after setting targets with [`Robot::command_position`] (PPM) or
/// [`Robot::push_waypoint`] (CSP). Any fault, EMCY, heartbeat loss, unexpected boot-up or lost feedback on one axis
/// quick-stops all axes; [`Robot::cycle`] then returns [`CycleStatus::Stopped`] naming the axis and cause.
pub struct Robot<T: CanTransport> {
    m: Master<T>,
    cfg: HardwareConfig,
    axes: Vec<AxisRt>,
    fb: Vec<AxisFeedback>,
    sync: SyncProducer,
    rpdo: PdoMapping,
    tpdo: PdoMapping,
    stop: Option<StopEvent>,
    running: bool,
    enabling: bool,
    disabling: bool,
    max_missed: u32,
}

const ALL: usize = usize::MAX;

impl Robot<Box<dyn CanTransport + Send>> {
    /// Builds the driver on the transport named by `cfg.interface` (see [`crate::transport::open_transport`]).
    /// Nothing is sent until [`Robot::bring_up`].
    pub fn open(cfg: HardwareConfig) -> Result<Self, HwError> {
        let bus = crate::transport::open_transport(&cfg)?;
        Robot::new(cfg, bus)
    }
}

impl<T: CanTransport> Robot<T> {
    /// Validates `cfg` and builds the driver on `bus` (no frames are sent yet).
    pub fn new(cfg: HardwareConfig, bus: T) -> Result<Self, HwError> {
        cfg.validate()?;
        let nodes: Vec<u8> = cfg.axes.iter().map(|a| a.node_id).collect();
        let ms = |v: u64| Duration::from_millis(v);
        let m = Master::new(
            bus,
            &nodes,
            cfg.master_node_id,
            ms(u64::from(cfg.master_heartbeat_ms)),
            ms(u64::from(cfg.heartbeat_timeout_ms)),
            ms(u64::from(cfg.sdo_timeout_ms)),
        );
        let mut axes = Vec::new();
        for (i, a) in cfg.axes.iter().enumerate() {
            let scale = a.scale()?;
            axes.push(AxisRt {
                node: a.node_id,
                scale,
                min_inc: scale.to_inc(i, a.position_min)?,
                max_inc: scale.to_inc(i, a.position_max)?,
                seq: Cia402Sequencer::new(ms(2), ms(200)),
                cmd_inc: 0,
                ppm: Ppm::Idle,
                csp: CspInterpolator::default(),
                missed: 0,
                homing: false,
                bit4: false,
            });
        }
        let fb = vec![
            AxisFeedback {
                position: 0.0,
                position_inc: 0,
                statusword: 0,
                state: State402::Unknown,
                fresh: false,
            };
            axes.len()
        ];
        let now = m.now();
        Ok(Robot {
            max_missed: cfg.max_missed_feedback,
            sync: SyncProducer::new(ms(u64::from(cfg.sync_period_ms)), now),
            rpdo: PdoMapping::new(&[
                MapEntry::new(od::CONTROLWORD, 0, 16),
                MapEntry::new(od::TARGET_POSITION, 0, 32),
            ])?,
            tpdo: PdoMapping::new(&[
                MapEntry::new(od::STATUSWORD, 0, 16),
                MapEntry::new(od::POSITION_ACTUAL, 0, 32),
            ])?,
            m,
            cfg,
            axes,
            fb,
            stop: None,
            running: false,
            enabling: false,
            disabling: false,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &HardwareConfig {
        &self.cfg
    }

    /// The CANopen master (SDO access, transport).
    pub fn master(&mut self) -> &mut Master<T> {
        &mut self.m
    }

    /// The transport (e.g. the simulator, for fault injection).
    pub fn bus_mut(&mut self) -> &mut T {
        self.m.bus_mut()
    }

    /// The transport.
    pub fn bus(&self) -> &T {
        self.m.bus()
    }

    /// The latest feedback of every axis.
    pub fn feedback(&self) -> &[AxisFeedback] {
        &self.fb
    }

    /// True from the moment [`Robot::bring_up`] starts the PDO cycle that enables the drives until the end
    /// ([`Robot::shutdown`] / [`Robot::quick_stop_and_shutdown`]): the drives may be energised.
    pub fn enable_attempted(&self) -> bool {
        self.running
    }

    /// The first stop event since the last bring-up, if any.
    pub fn stop_event(&self) -> Option<StopEvent> {
        self.stop
    }

    /// The scale of axis `axis`.
    pub fn scale(&self, axis: usize) -> Option<AxisScale> {
        self.axes.get(axis).map(|a| a.scale)
    }

    /// Full bring-up of all axes (also the recovery after any stop, e.g. a drive that rebooted and lost its
    /// configuration): NMT reset communication, wait for every boot-up, configure each drive by SDO
    /// (heartbeats, software limits read back, following-error window, profile, mode, PDO remap read back;
    /// a drive that boots up again meanwhile is configured again), NMT start, wait until every drive's
    /// heartbeat says operational, then enable all axes together through the PDO cycle.
    ///
    /// Errors: SDO aborts/timeouts, boot-up, operational or enable timeouts, read-back mismatches,
    /// [`HwError::UnexpectedBootUp`] for a drive that keeps resetting, or [`HwError::Stopped`] when an axis
    /// fails during enabling. Allocates (configuration path).
    pub fn bring_up(&mut self) -> Result<(), HwError> {
        self.running = false;
        self.disabling = false;
        self.stop = None;
        self.m.disarm_heartbeat();
        self.m.flush()?;
        let nodes: Vec<u8> = self.axes.iter().map(|a| a.node).collect();
        for &n in &nodes {
            self.m.nmt(NmtCommand::ResetCommunication, n)?;
        }
        let t = Duration::from_millis(u64::from(self.cfg.bringup_timeout_ms));
        self.m.wait_boot_up(&nodes, t)?;
        // As a CiA 302 boot master does: a node that boots up (again) after its boot-up was counted is
        // configured and started again. This covers boot-ups still in flight from before the reset (they can
        // satisfy the wait above while the reset's own boot-up is yet to come) and drives that reset during
        // configuration. Supervision starts once every drive says it is operational: a beat sent before a drive
        // processed its start (pre-operational) is not a fault, but a drive that never gets there is.
        let n_axes = self.axes.len();
        let mut todo: Vec<usize> = (0..n_axes).collect();
        let mut operational = vec![false; n_axes];
        for _ in 0..BRING_UP_CONFIGURE_ROUNDS {
            for &i in &todo {
                self.configure(i)?;
            }
            for &i in &todo {
                operational[i] = false;
                self.m.nmt(NmtCommand::Start, self.axes[i].node)?;
            }
            todo.clear();
            let end = self.m.now() + t;
            loop {
                while let Some(e) = self.m.take_event() {
                    let MasterEvent::Heartbeat(hb) = e else {
                        continue;
                    };
                    match hb {
                        HeartbeatEvent::State {
                            node,
                            state: NmtState::Operational,
                        } => {
                            if let Some(i) = self.axis_of(node) {
                                operational[i] = true;
                            }
                        }
                        HeartbeatEvent::BootUp { node } => {
                            if let Some(i) = self.axis_of(node)
                                && !todo.contains(&i)
                            {
                                todo.push(i);
                            }
                        }
                        _ => {}
                    }
                }
                if !todo.is_empty() || operational.iter().all(|&o| o) {
                    break;
                }
                let now = self.m.now();
                if now >= end {
                    let i = operational.iter().position(|&o| !o).unwrap_or(0);
                    return Err(HwError::Timeout {
                        node: self.axes[i].node,
                        what: "an operational heartbeat after NMT start",
                        timeout: t,
                    });
                }
                self.m.poll_frame(end - now)?;
            }
            if todo.is_empty() {
                break;
            }
        }
        if let Some(&i) = todo.first() {
            return Err(HwError::UnexpectedBootUp {
                node: self.axes[i].node,
                during: "the drive configuration (it kept resetting)",
            });
        }
        while self.m.take_event().is_some() {}
        self.m.arm_heartbeat();
        let now = self.m.now();
        self.sync = SyncProducer::new(self.sync.period(), now);
        self.running = true;
        self.enable_all()
    }

    fn configure(&mut self, i: usize) -> Result<(), HwError> {
        let a = self.cfg.axes[i].clone();
        let n = a.node_id;
        let s = self.axes[i].scale;
        let m = &mut self.m;
        let res = m.read_int(n, od::SENSOR_CONFIG, 5, 4, false)?;
        if res != i64::from(a.encoder_inc_per_rev) {
            return Err(HwError::ReadBackMismatch {
                node: n,
                index: od::SENSOR_CONFIG,
                sub: 5,
                written: i64::from(a.encoder_inc_per_rev),
                read: res,
            });
        }
        m.write_verify(
            n,
            od::PRODUCER_HEARTBEAT,
            0,
            2,
            false,
            i64::from(self.cfg.drive_heartbeat_ms),
        )?;
        let consumer =
            (i64::from(self.cfg.master_node_id) << 16) | i64::from(self.cfg.heartbeat_timeout_ms);
        m.write_verify(n, od::CONSUMER_HEARTBEAT, 1, 4, false, consumer)?;
        m.write_verify(
            n,
            od::SOFTWARE_LIMIT,
            1,
            4,
            true,
            i64::from(self.axes[i].min_inc),
        )?;
        m.write_verify(
            n,
            od::SOFTWARE_LIMIT,
            2,
            4,
            true,
            i64::from(self.axes[i].max_inc),
        )?;
        m.write_verify(
            n,
            od::FOLLOWING_ERROR_WINDOW,
            0,
            4,
            false,
            i64::from(s.following_error_inc(a.following_error_window)),
        )?;
        let v = i64::from(s.to_rpm(i, a.max_speed)?);
        m.write_verify(n, od::MAX_PROFILE_VELOCITY, 0, 4, false, v)?;
        m.write_verify(n, od::PROFILE_VELOCITY, 0, 4, false, v)?;
        let acc = i64::from(s.to_rpm_per_s(i, a.max_acceleration)?);
        m.write_verify(n, od::PROFILE_ACCELERATION, 0, 4, false, acc)?;
        m.write_verify(n, od::PROFILE_DECELERATION, 0, 4, false, acc)?;
        let qs = i64::from(s.to_rpm_per_s(i, a.quick_stop_deceleration)?);
        m.write_verify(n, od::QUICK_STOP_DECELERATION, 0, 4, false, qs)?;
        m.write_verify(n, od::QUICK_STOP_OPTION, 0, 2, true, 6)?;
        m.write_verify(n, od::ABORT_CONNECTION_OPTION, 0, 2, true, 3)?;
        let mode = i64::from(self.cfg.mode.code());
        m.write_int(n, od::MODES_OF_OPERATION, 0, 1, mode)?;
        let disp = m.read_int(n, od::MODES_DISPLAY, 0, 1, true)?;
        if disp != mode {
            return Err(HwError::ReadBackMismatch {
                node: n,
                index: od::MODES_DISPLAY,
                sub: 0,
                written: mode,
                read: disp,
            });
        }
        if self.cfg.mode == OperationMode::Csp {
            m.write_verify(
                n,
                od::INTERPOLATION_PERIOD,
                1,
                1,
                false,
                i64::from(self.cfg.sync_period_ms),
            )?;
            m.write_verify(n, od::INTERPOLATION_PERIOD, 2, 1, true, -3)?;
        }
        for p in 1..4u16 {
            m.write_int(
                n,
                0x1400 + p,
                1,
                4,
                0x8000_0000 | i64::from(cob::RPDO[p as usize] + u16::from(n)),
            )?;
            m.write_int(
                n,
                0x1800 + p,
                1,
                4,
                0xC000_0000 | i64::from(cob::TPDO[p as usize] + u16::from(n)),
            )?;
        }
        for (kind, mapping) in [(PdoKind::Rpdo, self.rpdo), (PdoKind::Tpdo, self.tpdo)] {
            let pc = PdoConfig {
                kind,
                number: 1,
                node: n,
                transmission_type: 1,
                inhibit_100us: None,
                mapping,
            };
            for w in pc.remap_sequence() {
                m.sdo_write(n, w.index, w.sub, w.bytes())?;
            }
            let k = m.read_int(n, pc.map_index(), 0, 1, false)?;
            if k != mapping.entries().len() as i64 {
                return Err(HwError::ReadBackMismatch {
                    node: n,
                    index: pc.map_index(),
                    sub: 0,
                    written: mapping.entries().len() as i64,
                    read: k,
                });
            }
            for (j, e) in mapping.entries().iter().enumerate() {
                let r = m.read_int(n, pc.map_index(), j as u8 + 1, 4, false)?;
                if r != i64::from(e.raw()) {
                    return Err(HwError::ReadBackMismatch {
                        node: n,
                        index: pc.map_index(),
                        sub: j as u8 + 1,
                        written: i64::from(e.raw()),
                        read: r,
                    });
                }
            }
            let c = m.read_int(n, pc.comm_index(), 1, 4, false)?;
            if c != i64::from(pc.cob_value()) {
                return Err(HwError::ReadBackMismatch {
                    node: n,
                    index: pc.comm_index(),
                    sub: 1,
                    written: i64::from(pc.cob_value()),
                    read: c,
                });
            }
        }
        let pos = m.read_int(n, od::POSITION_ACTUAL, 0, 4, true)? as i32;
        let ax = &mut self.axes[i];
        ax.cmd_inc = pos;
        ax.ppm = Ppm::Idle;
        ax.csp.clear();
        ax.missed = 0;
        ax.homing = false;
        self.fb[i] = AxisFeedback {
            position: ax.scale.from_inc(pos),
            position_inc: pos,
            statusword: 0,
            state: State402::Unknown,
            fresh: false,
        };
        Ok(())
    }

    /// Runs PDO cycles until every axis is in Operation enabled (all together), up to the bring-up timeout.
    pub fn enable_all(&mut self) -> Result<(), HwError> {
        self.enabling = true;
        let r = self.enable_inner();
        self.enabling = false;
        r
    }

    fn enable_inner(&mut self) -> Result<(), HwError> {
        let timeout = Duration::from_millis(u64::from(self.cfg.bringup_timeout_ms));
        let end = self.m.now() + timeout;
        loop {
            if let CycleStatus::Stopped(e) = self.cycle()? {
                return Err(HwError::Stopped {
                    axis: e.axis,
                    node: e.node,
                    cause: e.cause,
                });
            }
            if let Some(i) = self
                .fb
                .iter()
                .position(|f| f.state != State402::OperationEnabled)
            {
                if self.m.now() >= end {
                    return Err(HwError::Timeout {
                        node: self.axes[i].node,
                        what: "operation enabled",
                        timeout,
                    });
                }
            } else {
                for (a, f) in self.axes.iter_mut().zip(&self.fb) {
                    a.cmd_inc = f.position_inc;
                    a.ppm = Ppm::Idle;
                    a.csp.clear();
                }
                return Ok(());
            }
        }
    }

    /// Requests a quick stop of all axes (reported as [`StopCause::Requested`] on axis 0).
    pub fn request_stop(&mut self) {
        let now = self.m.now();
        self.set_stop(0, StopCause::Requested, now);
    }

    fn set_stop(&mut self, axis: usize, cause: StopCause, at: Duration) {
        if self.stop.is_none() {
            let axis = if axis == ALL { 0 } else { axis };
            self.stop = Some(StopEvent {
                axis,
                node: self.axes.get(axis).map_or(0, |a| a.node),
                cause,
                at,
            });
        }
    }

    /// One target per axis, each valid: their increments (the configuration has at most
    /// [`MAX_AXES`] axes).
    fn check_targets(&self, positions: &[f64]) -> Result<[i32; MAX_AXES], HwError> {
        if positions.len() != self.axes.len() {
            return Err(HwError::InvalidCommand {
                axis: positions.len(),
                value: f64::NAN,
                reason: "one position per axis required",
            });
        }
        let mut inc = [0; MAX_AXES];
        for (i, &p) in positions.iter().enumerate() {
            inc[i] = self.check_target(i, p)?;
        }
        Ok(inc)
    }

    fn check_target(&self, axis: usize, position: f64) -> Result<i32, HwError> {
        let a = self.axes.get(axis).ok_or(HwError::InvalidCommand {
            axis,
            value: position,
            reason: "no such axis",
        })?;
        let inc = a.scale.to_inc(axis, position)?;
        if inc < a.min_inc || inc > a.max_inc {
            return Err(HwError::InvalidCommand {
                axis,
                value: position,
                reason: "outside the configured position limits",
            });
        }
        Ok(inc)
    }

    /// PPM: sets a new absolute target (rad or m) for `axis`, started with change-set-immediately through the
    /// new-set-point handshake over the next cycles. CSP: adds a waypoint one SYNC period ahead. Errors for
    /// non-finite or out-of-limit values (nothing is changed). No allocation.
    pub fn command_position(&mut self, axis: usize, position: f64) -> Result<(), HwError> {
        let inc = self.check_target(axis, position)?;
        match self.cfg.mode {
            OperationMode::Csp => {
                let t = self.m.now() + self.sync.period();
                self.axes[axis].csp.push(t, f64::from(inc));
            }
            _ => {
                self.axes[axis].ppm = Ppm::Pending(inc);
            }
        }
        Ok(())
    }

    /// Sets targets for all axes at once (validated together: either all are accepted or none).
    pub fn command_positions(&mut self, positions: &[f64]) -> Result<(), HwError> {
        self.check_targets(positions)?;
        for (i, &p) in positions.iter().enumerate() {
            self.command_position(i, p)?;
        }
        Ok(())
    }

    /// Sets targets for all axes (validated together: either all are accepted or none), to be reached at the
    /// `syncs`-th SYNC from now on (`syncs` >= 1). CSP: a linear ramp per axis from the position sent at the last
    /// SYNC to the target: the host-side interpolation of a control sample that spans `syncs` SYNC periods
    /// (`syncs = 1`: the target goes out with the next SYNC). Waypoints from an earlier call that lie ahead are
    /// replaced. PPM: as [`Robot::command_positions`] (the drive's profile plans the motion). No allocation.
    pub fn command_positions_over(&mut self, positions: &[f64], syncs: u32) -> Result<(), HwError> {
        if self.cfg.mode != OperationMode::Csp {
            return self.command_positions(positions);
        }
        let inc = self.check_targets(positions)?;
        let period = self.sync.period();
        let next = self.sync.deadline();
        let end = next + period * (syncs.max(1) - 1);
        for (a, &target) in self.axes.iter_mut().zip(&inc) {
            a.csp
                .push(next.saturating_sub(period), f64::from(a.cmd_inc));
            a.csp.push(end, f64::from(target));
        }
        Ok(())
    }

    /// CSP: adds a timed waypoint (transport time `at`, position in rad or m) to the host-side interpolator of
    /// `axis`; waypoints at or after `at` are replaced. Errors for non-finite or out-of-limit values.
    pub fn push_waypoint(
        &mut self,
        axis: usize,
        at: Duration,
        position: f64,
    ) -> Result<(), HwError> {
        let inc = self.check_target(axis, position)?;
        self.axes[axis].csp.push(at, f64::from(inc));
        Ok(())
    }

    /// One control cycle (call every SYNC period): waits for the SYNC deadline while handling incoming frames,
    /// sends every axis's RPDO1 (controlword + target), the SYNC, then collects the TPDO1 feedback of every axis.
    /// Checks faults, EMCY, heartbeats, boot-ups and missing feedback; on any of them all axes are quick-stopped.
    ///
    /// Returns the status; feedback is in [`Robot::feedback`]. Errors only for transport failures (bus-off,
    /// I/O), after recording the stop. Does not allocate.
    pub fn cycle(&mut self) -> Result<CycleStatus, HwError> {
        match self.cycle_inner() {
            Ok(()) => Ok(self.stop.map_or(CycleStatus::Running, CycleStatus::Stopped)),
            Err(HwError::NotBroughtUp) => Err(HwError::NotBroughtUp),
            Err(e) => {
                let now = self.m.now();
                let cause = if matches!(e, HwError::BusOff) {
                    StopCause::BusOff
                } else {
                    StopCause::SdoFailure
                };
                self.set_stop(ALL, cause, now);
                Err(e)
            }
        }
    }

    fn cycle_inner(&mut self) -> Result<(), HwError> {
        if !self.running {
            return Err(HwError::NotBroughtUp);
        }
        let deadline = self.sync.deadline();
        self.receive_until(deadline, false)?;
        self.handle_events();
        let now = self.m.now();
        // Commands.
        for i in 0..self.axes.len() {
            // Disabling wins over a stop: the end of a run must cut the power stage (see `end`).
            let target = if self.disabling {
                Target402::Disabled
            } else if self.stop.is_some() {
                Target402::QuickStop
            } else {
                Target402::OperationEnabled
            };
            let fb = self.fb[i];
            let mode = self.cfg.mode;
            let a = &mut self.axes[i];
            let mut bits = 0;
            if fb.state == State402::OperationEnabled && target == Target402::OperationEnabled {
                if a.homing {
                    bits = CW_NEW_SETPOINT;
                } else if mode == OperationMode::Csp {
                    if let Some(p) = a.csp.sample(now) {
                        a.cmd_inc = p.round() as i32;
                    }
                } else {
                    let ack = fb.statusword & SW_SETPOINT_ACK != 0;
                    a.ppm = match a.ppm {
                        Ppm::Pending(t) if !a.bit4 && !ack => {
                            a.cmd_inc = t;
                            a.bit4 = true;
                            Ppm::Asserted(t)
                        }
                        Ppm::Pending(t) => {
                            a.bit4 = false;
                            Ppm::Pending(t)
                        }
                        Ppm::Asserted(_) if ack => {
                            a.bit4 = false;
                            Ppm::Idle
                        }
                        Ppm::Asserted(t) => Ppm::Asserted(t),
                        Ppm::Idle => {
                            a.bit4 = false;
                            Ppm::Idle
                        }
                    };
                    bits = CW_CHANGE_IMMEDIATELY | if a.bit4 { CW_NEW_SETPOINT } else { 0 };
                }
            } else if fb.fresh && fb.state != State402::OperationEnabled {
                // Not enabled: hold the actual position so that enabling never jumps.
                a.cmd_inc = fb.position_inc;
            }
            let cw = a.seq.next(now, fb.state, target, bits);
            let f = self.rpdo.pack(
                cob::RPDO[0] + u16::from(a.node),
                &[u32::from(cw), a.cmd_inc as u32],
            )?;
            self.m.send(&f)?;
        }
        if let Some(s) = self.sync.poll(now) {
            self.m.send(&s)?;
        }
        for f in &mut self.fb {
            f.fresh = false;
        }
        // Feedback.
        let wait = Duration::from_millis(u64::from(self.cfg.feedback_wait_ms));
        let end = self.m.now() + wait;
        self.receive_until(end, true)?;
        self.handle_events();
        let now = self.m.now();
        for i in 0..self.axes.len() {
            if self.fb[i].fresh {
                self.axes[i].missed = 0;
                let st = self.fb[i].state;
                if st.is_fault() && self.running && !self.enabling {
                    let sw = self.fb[i].statusword;
                    self.set_stop(i, StopCause::Fault { statusword: sw }, now);
                }
            } else if self.running {
                self.axes[i].missed += 1;
                if self.axes[i].missed >= self.max_missed {
                    let missed_cycles = self.axes[i].missed;
                    self.set_stop(i, StopCause::FeedbackLost { missed_cycles }, now);
                }
            }
        }
        Ok(())
    }

    fn axis_of(&self, node: u8) -> Option<usize> {
        self.axes.iter().position(|a| a.node == node)
    }

    /// Receives and records frames until `end` (or, with `until_all_fresh`, as soon as every axis
    /// has sent fresh feedback). Does not allocate.
    fn receive_until(&mut self, end: Duration, until_all_fresh: bool) -> Result<(), HwError> {
        while !(until_all_fresh && self.fb.iter().all(|f| f.fresh)) {
            let now = self.m.now();
            if now >= end {
                break;
            }
            if let Some(f) = self.m.poll_frame(end - now)? {
                self.on_frame(&f);
            }
        }
        Ok(())
    }

    fn on_frame(&mut self, f: &Frame) {
        if f.function() != cob::TPDO[0] {
            return;
        }
        if let Some(i) = self.axis_of(f.node())
            && let Some(v) = self.tpdo.unpack(f)
        {
            let sw = v[0] as u16;
            let pos = v[1] as i32;
            self.fb[i] = AxisFeedback {
                position: self.axes[i].scale.from_inc(pos),
                position_inc: pos,
                statusword: sw,
                state: State402::from_statusword(sw),
                fresh: true,
            };
        }
    }

    fn handle_events(&mut self) {
        let now = self.m.now();
        while let Some(e) = self.m.take_event() {
            if !self.running {
                continue;
            }
            let (node, cause) = match e {
                MasterEvent::Emcy(e) if e.is_reset() => continue,
                MasterEvent::Emcy(e) => (e.node, StopCause::Emcy(e)),
                MasterEvent::Heartbeat(HeartbeatEvent::BootUp { node }) => {
                    (node, StopCause::UnexpectedBootUp)
                }
                MasterEvent::Heartbeat(HeartbeatEvent::Lost { node, silent_for }) => {
                    (node, StopCause::HeartbeatLost { silent_for })
                }
                MasterEvent::Heartbeat(HeartbeatEvent::State {
                    state: NmtState::Operational,
                    ..
                }) => continue,
                MasterEvent::Heartbeat(HeartbeatEvent::State { node, state }) => {
                    (node, StopCause::UnexpectedNmtState(state))
                }
            };
            if let Some(i) = self.axis_of(node) {
                self.set_stop(i, cause, now);
            }
        }
    }

    /// Runs cycles for `duration` (or until stopped); returns the final status.
    pub fn run_for(&mut self, duration: Duration) -> Result<CycleStatus, HwError> {
        let end = self.m.now() + duration;
        loop {
            let s = self.cycle()?;
            if matches!(s, CycleStatus::Stopped(_)) || self.m.now() >= end {
                return Ok(s);
            }
        }
    }

    /// Runs cycles for `duration` whatever happens (e.g. to let the quick-stop ramps finish); returns the final
    /// status. Transport errors end it early.
    pub fn hold_for(&mut self, duration: Duration) -> Result<CycleStatus, HwError> {
        let end = self.m.now() + duration;
        loop {
            let s = self.cycle()?;
            if self.m.now() >= end {
                return Ok(s);
            }
        }
    }

    /// Homing of `axis` with EPOS4 method `method` (37 = define the current position), setting the home to
    /// `home_position` (rad or m; written to 0x30B0). Switches to HMM by SDO, starts homing through the
    /// controlword, waits for "homing attained" (statusword bit 12) up to `timeout`, and switches back to the
    /// configured mode. The robot must be enabled and not stopped.
    pub fn home(
        &mut self,
        axis: usize,
        method: i8,
        home_position: f64,
        timeout: Duration,
    ) -> Result<(), HwError> {
        let home_inc = self.axes.get(axis).ok_or(HwError::InvalidCommand {
            axis,
            value: home_position,
            reason: "no such axis",
        })?;
        let home_inc = home_inc.scale.to_inc(axis, home_position)?;
        let node = self.axes[axis].node;
        if let Some(e) = self.stop {
            return Err(HwError::Stopped {
                axis: e.axis,
                node: e.node,
                cause: e.cause,
            });
        }
        let m = &mut self.m;
        m.write_verify(node, od::HOMING_METHOD, 0, 1, true, i64::from(method))?;
        m.write_verify(node, od::HOME_POSITION, 0, 4, true, i64::from(home_inc))?;
        m.write_int(
            node,
            od::MODES_OF_OPERATION,
            0,
            1,
            i64::from(OperationMode::Hmm.code()),
        )?;
        if m.read_int(node, od::MODES_DISPLAY, 0, 1, true)? != i64::from(OperationMode::Hmm.code())
        {
            return Err(HwError::WrongState {
                axis,
                node,
                state: self.fb[axis].state,
                what: "drive did not switch to homing mode",
            });
        }
        // One cycle with bit 4 low, then assert it.
        self.cycle()?;
        self.axes[axis].homing = true;
        let end = self.m.now() + timeout;
        let result = loop {
            if let CycleStatus::Stopped(e) = self.cycle()? {
                break Err(HwError::Stopped {
                    axis: e.axis,
                    node: e.node,
                    cause: e.cause,
                });
            }
            let sw = self.fb[axis].statusword;
            if self.fb[axis].fresh && sw & SW_FOLLOWING_ERROR != 0 {
                break Err(HwError::WrongState {
                    axis,
                    node,
                    state: self.fb[axis].state,
                    what: "homing error",
                });
            }
            if self.fb[axis].fresh && sw & SW_SETPOINT_ACK != 0 && sw & SW_TARGET_REACHED != 0 {
                break Ok(());
            }
            if self.m.now() >= end {
                break Err(HwError::Timeout {
                    node,
                    what: "homing attained",
                    timeout,
                });
            }
        };
        self.axes[axis].homing = false;
        self.cycle()?;
        let mode = i64::from(self.cfg.mode.code());
        self.m.write_int(node, od::MODES_OF_OPERATION, 0, 1, mode)?;
        let pos = self.m.read_int(node, od::POSITION_ACTUAL, 0, 4, true)? as i32;
        let a = &mut self.axes[axis];
        a.cmd_inc = pos;
        a.ppm = Ppm::Idle;
        a.csp.clear();
        result
    }

    /// Define-home: the current position becomes `position` (homing method 37).
    pub fn define_home(&mut self, axis: usize, position: f64) -> Result<(), HwError> {
        self.home(axis, 37, position, Duration::from_millis(500))
    }

    /// Reads the position actual value of `axis` by SDO (rad or m).
    pub fn read_position(&mut self, axis: usize) -> Result<f64, HwError> {
        let a = self.axes.get(axis).ok_or(HwError::InvalidCommand {
            axis,
            value: f64::NAN,
            reason: "no such axis",
        })?;
        let (node, scale) = (a.node, a.scale);
        let inc = self.m.read_int(node, od::POSITION_ACTUAL, 0, 4, true)? as i32;
        Ok(scale.from_inc(inc))
    }

    /// Reads the statusword of `axis` by SDO.
    pub fn read_statusword(&mut self, axis: usize) -> Result<u16, HwError> {
        let node = self
            .axes
            .get(axis)
            .map(|a| a.node)
            .ok_or(HwError::InvalidCommand {
                axis,
                value: f64::NAN,
                reason: "no such axis",
            })?;
        Ok(self.m.read_int(node, od::STATUSWORD, 0, 2, false)? as u16)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolator_is_linear_and_holds() {
        let ms = Duration::from_millis;
        let mut c = CspInterpolator::default();
        assert_eq!(c.sample(ms(0)), None);
        c.push(ms(0), 0.0);
        c.push(ms(150), 150.0);
        c.push(ms(300), 0.0);
        assert_eq!(c.sample(ms(0)), Some(0.0));
        assert!((c.sample(ms(10)).unwrap() - 10.0).abs() < 1e-9);
        assert!((c.sample(ms(200)).unwrap() - 100.0).abs() < 1e-9);
        assert_eq!(c.sample(ms(400)), Some(0.0));
        // A new horizon replaces later points.
        c.push(ms(400), 5.0);
        c.push(ms(350), 7.0);
        assert_eq!(c.sample(ms(1000)), Some(7.0));
        for k in 0..100 {
            c.push(ms(1000 + k), k as f64);
        }
        assert_eq!(c.sample(ms(5000)), Some(99.0));
    }
}
