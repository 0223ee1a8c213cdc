//! Hardware layer of the concentric tube robot stack.
//!
//! * [`transport`]: the tiny [`CanTransport`] trait (send, receive with timeout, clock) and SocketCAN;
//!   [`socketcand`]: socketcand TCP client and a loopback hub/server; [`sim`]: the simulated EPOS4 network.
//! * [`canopen`]: sans-IO CiA 301/402 state machines fed `(now, frame)`.
//! * [`epos4`]: EPOS4 object indices, the hardware TOML ([`HardwareConfig`]) and SI <-> increments
//!   ([`AxisScale`]).
//! * [`driver`]: the CANopen master helpers and the multi-axis [`Robot`] driver.
//! * [`udp`]: the "CTRP" v1 tip-position datagram, receiver with validation, sender and CSV replay.
//!
//! Conventions: times are `Duration`s since the transport's origin; positions are radians (rotation axes) or
//! metres (translation axes) at the robot side, increments at the drive; CAN frames are classic 11-bit
//! ([`Frame`], `Copy`, never heap-allocated). Nothing on the steady-state command/feedback path
//! ([`Robot::cycle`]) allocates.

#![warn(missing_docs)]

pub mod canopen;
pub mod driver;
pub mod epos4;
pub mod error;
pub mod frame;
pub mod sim;
pub mod socketcand;
pub mod transport;
pub mod udp;

pub use driver::{Robot, StopCause};
pub use epos4::config::{AxisConfig, HardwareConfig, InterfaceConfig};
pub use epos4::scale::{AxisKind, AxisScale};
pub use error::HwError;
pub use frame::Frame;
pub use sim::SimNetwork;
pub use transport::CanTransport;
