//! The cyclic step: RPDO commands, SYNC, TPDO feedback, and the detection of faults, EMCY, heartbeat loss,
//! boot-ups and lost feedback that quick-stop all axes.

use super::{ALL, Drives, Ppm};
use crate::canopen::cia402::{
    CW_CHANGE_IMMEDIATELY, CW_NEW_SETPOINT, SW_SETPOINT_ACK, State402, Target402,
};
use crate::canopen::cob;
use crate::canopen::heartbeat::HeartbeatEvent;
use crate::canopen::nmt::NmtState;
use crate::driver::master::MasterEvent;
use crate::driver::status::{AxisFeedback, CycleStatus, StopCause};
use crate::epos4::od::OperationMode;
use crate::error::HwError;
use crate::frame::Frame;
use crate::transport::CanTransport;
use std::time::Duration;

impl<T: CanTransport> Drives<T> {
    /// One control cycle (call every SYNC period): waits for the SYNC deadline while handling incoming frames,
    /// sends every axis's RPDO1 (controlword + target), the SYNC, then collects the TPDO1 feedback of every axis.
    /// Checks faults, EMCY, heartbeats, boot-ups and missing feedback; on any of them all axes are quick-stopped.
    ///
    /// Returns the status; feedback is in [`Drives::feedback`]. Errors only for transport failures (bus-off,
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
}
