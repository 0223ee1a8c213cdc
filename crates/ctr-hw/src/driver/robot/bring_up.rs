//! Bring-up of the drive group: NMT reset, boot-up, SDO configuration of each drive, NMT start, and enabling all
//! axes together through the PDO cycle.

use super::{Drives, Ppm};
use crate::canopen::cia402::State402;
use crate::canopen::cob;
use crate::canopen::heartbeat::HeartbeatEvent;
use crate::canopen::nmt::{NmtCommand, NmtState};
use crate::canopen::pdo::{PdoConfig, PdoKind};
use crate::canopen::sync::SyncProducer;
use crate::driver::master::MasterEvent;
use crate::driver::status::{AxisFeedback, CycleStatus};
use crate::epos4::od::{self, OperationMode};
use crate::error::HwError;
use crate::transport::CanTransport;
use std::time::Duration;

/// How many times [`Drives::bring_up`] configures the drives before it gives up on one that keeps booting up.
const BRING_UP_CONFIGURE_ROUNDS: usize = 3;

impl<T: CanTransport> Drives<T> {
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
            i64::from(s.following_error_inc(a.following_error_window_m_or_rad)),
        )?;
        let v = i64::from(s.to_rpm(i, a.max_speed_m_or_rad_per_s)?);
        m.write_verify(n, od::MAX_PROFILE_VELOCITY, 0, 4, false, v)?;
        m.write_verify(n, od::PROFILE_VELOCITY, 0, 4, false, v)?;
        let acc = i64::from(s.to_rpm_per_s(i, a.max_acceleration_m_or_rad_per_s2)?);
        m.write_verify(n, od::PROFILE_ACCELERATION, 0, 4, false, acc)?;
        m.write_verify(n, od::PROFILE_DECELERATION, 0, 4, false, acc)?;
        let qs = i64::from(s.to_rpm_per_s(i, a.quick_stop_deceleration_m_or_rad_per_s2)?);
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
}
