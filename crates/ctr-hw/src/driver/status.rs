//! Why and where the robot stopped, the outcome of a control cycle and the per-axis feedback.

use crate::canopen::cia402::{SW_TARGET_REACHED, State402};
use crate::canopen::emcy::Emcy;
use crate::canopen::nmt::NmtState;
use std::fmt;
use std::time::Duration;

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
