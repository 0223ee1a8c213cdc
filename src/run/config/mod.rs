//! The run configuration (`config/robot-pc.toml`, `config/sim-pc.toml`): what to load, how the
//! joints map onto the drive axes, the tracker, the safety reactions and the software-in-the-loop
//! simulation. Everything is loaded and checked here, before anything moves.
//!
//! - [`file`](mod@file): the run file as written (`RunFile` and its sections), the command-line
//!   [`Overrides`], and the checks of each field on its own.
//! - [`joint_map`]: the joint <-> axis map, checked against the robot and the hardware.
//! - [`load`]: [`RunConfig`], everything the run needs: the scenario, the hardware, the timing
//!   and the reference, loaded and checked together.
//!
//! Imports go one way: load -> joint_map -> file.

pub mod file;
pub mod joint_map;
pub mod load;

pub use file::{FaultConfig, FaultKind, Overrides, SilTransport, Trigger};
pub use joint_map::JointMap;
pub use load::RunConfig;
