//! Hardware layer of the concentric tube robot stack.
//!
//! * [`transport`]: the tiny [`CanTransport`] trait (send, receive with timeout, clock) and SocketCAN;
//!   [`socketcand`]: socketcand TCP client and a loopback hub/server; [`sim_drives`]: the simulated EPOS4 network
//!   ([`SimNetwork`]).
//! * [`canopen`]: sans-IO CiA 301/402 state machines fed `(now, frame)`.
//! * [`epos4`]: EPOS4 object indices, the hardware TOML ([`HardwareConfig`]) and SI <-> increments
//!   ([`AxisScale`]).
//! * [`driver`]: the CANopen master helpers and the multi-axis [`Drives`] driver.
//! * [`udp`]: the "CTRP" v1/v2 tip-position datagram, receiver with validation, sender and CSV replay: the
//!   `ctr-ctrp` crate, re-exported (a tracker depends on `ctr-ctrp` alone).
//!
//! Conventions: times are `Duration`s since the transport's origin; positions are radians (rotation axes) or
//! metres (translation axes) at the robot side, increments at the drive; CAN frames are classic 11-bit
//! ([`Frame`], `Copy`, never heap-allocated). Nothing on the steady-state command/feedback path
//! ([`Drives::cycle`]) allocates with the simulated and SocketCAN transports (the socketcand client formats text).
//!
//! # Example: six simulated drives
//! ```
//! use ctr_hw::driver::CycleStatus;
//! use ctr_hw::{HardwareConfig, InterfaceConfig, Drives};
//!
//! let cfg = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
//! let mut robot = Drives::open(cfg)?; // SocketCAN / socketcand / sim, from the TOML's [interface]
//! robot.bring_up()?; // reset, configure, NMT start, enable all axes together
//! robot.command_position(0, 0.5)?; // rad on tube 1's rotation (PPM, change set immediately)
//! for _ in 0..200 {
//!     assert_eq!(robot.cycle()?, CycleStatus::Running); // one 10 ms SYNC cycle
//! }
//! assert!((robot.feedback()[0].position - 0.5).abs() < 1e-3);
//! # Ok::<(), ctr_hw::HwError>(())
//! ```

#![warn(missing_docs)]

pub mod canopen;
pub mod driver;
pub mod epos4;
pub mod error;
pub mod frame;
pub mod sim_drives;
pub mod socketcand;
pub mod transport;
pub use ctr_ctrp as udp;

pub use driver::{Drives, StopCause};
pub use epos4::config::{AxisConfig, HardwareConfig, InterfaceConfig};
pub use epos4::scale::{AxisKind, AxisScale};
pub use error::HwError;
pub use frame::Frame;
pub use sim_drives::SimNetwork;
pub use transport::CanTransport;
