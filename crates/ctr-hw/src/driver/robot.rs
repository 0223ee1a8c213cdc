//! The multi-axis EPOS4 drive group: its state, construction, accessors and the helpers its parts share.
//!
//! The rest of its `impl` lives beside it by concern: `bring_up` (reset, configure, enable), `command`
//! (targets), `cycle` (the SYNC cycle and stop detection), `homing`, and `end` (quick stop, disable, leave the
//! bus).

use super::interpolator::CspInterpolator;
use super::master::Master;
use super::status::{AxisFeedback, StopCause, StopEvent};
use crate::canopen::cia402::{Cia402Sequencer, State402};
use crate::canopen::pdo::{MapEntry, PdoMapping};
use crate::canopen::sync::SyncProducer;
use crate::epos4::config::HardwareConfig;
use crate::epos4::od;
use crate::epos4::scale::AxisScale;
use crate::error::HwError;
use crate::transport::CanTransport;
use std::time::Duration;

#[cfg(doc)]
use super::status::CycleStatus; // named by the docs of `Drives`

mod bring_up;
mod command;
mod cycle;
pub(super) mod end;
mod homing;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Ppm {
    Idle,
    Pending(i32),
    Asserted(i32),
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
/// Typical use: [`Drives::new`], [`Drives::bring_up`] (reset, configure, start, enable all together), then call
/// [`Drives::cycle`] every SYNC period after setting targets with [`Drives::command_position`] (PPM) or
/// [`Drives::push_waypoint`] (CSP). Any fault, EMCY, heartbeat loss, unexpected boot-up or lost feedback on one axis
/// quick-stops all axes; [`Drives::cycle`] then returns [`CycleStatus::Stopped`] naming the axis and cause.
pub struct Drives<T: CanTransport> {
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

impl Drives<Box<dyn CanTransport + Send>> {
    /// Builds the driver on the transport named by `cfg.interface` (see [`crate::transport::open_transport`]).
    /// Nothing is sent until [`Drives::bring_up`].
    pub fn open(cfg: HardwareConfig) -> Result<Self, HwError> {
        let bus = crate::transport::open_transport(&cfg)?;
        Drives::new(cfg, bus)
    }
}

impl<T: CanTransport> Drives<T> {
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
                min_inc: scale.to_inc(i, a.position_min_m_or_rad)?,
                max_inc: scale.to_inc(i, a.position_max_m_or_rad)?,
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
        Ok(Drives {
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

    /// Time from now (the transport's clock) to the next SYNC of the schedule (zero when it is
    /// due): a thread that prepares the next cycle wakes on it, not on the time of the last
    /// SYNC sent, which would carry every late cycle's delay into the next.
    pub fn until_next_sync(&self) -> Duration {
        self.sync.deadline().saturating_sub(self.m.now())
    }

    /// SYNC grid points left out so far because a cycle came a period or more late.
    pub fn sync_skipped(&self) -> u64 {
        self.sync.skipped()
    }

    /// The latest feedback of every axis.
    pub fn feedback(&self) -> &[AxisFeedback] {
        &self.fb
    }

    /// True from the moment [`Drives::bring_up`] starts the PDO cycle that enables the drives until the end
    /// ([`Drives::shutdown`] / [`Drives::quick_stop_and_shutdown`]): the drives may be energised.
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

    fn axis_of(&self, node: u8) -> Option<usize> {
        self.axes.iter().position(|a| a.node == node)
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
