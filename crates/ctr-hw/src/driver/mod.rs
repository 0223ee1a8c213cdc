//! CANopen master helpers and the multi-axis EPOS4 robot driver.
//!
//! One concern a file: `master` holds the generic CANopen [`Master`] and its [`MasterEvent`]s (nothing
//! EPOS4-specific), `status` the stop causes, cycle outcome and per-axis feedback, `interpolator` the host-side
//! [`CspInterpolator`], and `robot` the EPOS4 drive group [`Drives`] (its bring-up, commands, cycle, homing and
//! end beside it in `robot/`).

mod interpolator;
mod master;
mod robot;
mod status;

pub use interpolator::CspInterpolator;
pub use master::{Master, MasterEvent};
pub use robot::Drives;
pub use robot::end::{Confirmation, NodeEnd, ShutdownReport};
pub use status::{AxisFeedback, CycleStatus, StopCause, StopEvent};
