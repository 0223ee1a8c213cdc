//! Homing of one axis through the EPOS4 homing mode (HMM), and define-home.

use super::{Drives, Ppm};
use crate::canopen::cia402::{SW_FOLLOWING_ERROR, SW_SETPOINT_ACK, SW_TARGET_REACHED};
use crate::driver::status::CycleStatus;
use crate::epos4::od::{self, OperationMode};
use crate::error::HwError;
use crate::transport::CanTransport;
use std::time::Duration;

impl<T: CanTransport> Drives<T> {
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
}
