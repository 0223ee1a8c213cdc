//! Position targets: PPM set points, CSP waypoints and ramps, validated against the configured limits.

use super::{Drives, Ppm};
use crate::epos4::config::MAX_AXES;
use crate::epos4::od::OperationMode;
use crate::error::HwError;
use crate::transport::CanTransport;
use std::time::Duration;

impl<T: CanTransport> Drives<T> {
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
    /// replaced. PPM: as [`Drives::command_positions`] (the drive's profile plans the motion). No allocation.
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
}
