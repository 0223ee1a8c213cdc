//! EPOS4 specifics: object indices, the hardware configuration, and SI <-> increments scaling.

pub mod config;
pub mod od;
pub mod scale;
