//! The hardware TOML configuration: CAN interface, timing, and the axes with their scales and limits.

use super::od::OperationMode;
use super::scale::{AxisKind, AxisScale};
use crate::error::HwError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Most axes a hardware configuration may have ([`HardwareConfig::validate`] refuses more).
pub const MAX_AXES: usize = 16;

/// How the driver reaches the CAN bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum InterfaceConfig {
    /// Linux SocketCAN interface.
    Socketcan {
        /// Interface name, e.g. `can0`.
        name: String,
    },
    /// A socketcand server over TCP.
    Socketcand {
        /// Server address, e.g. `127.0.0.1:29536`.
        address: String,
        /// Bus name on the server, e.g. `can0`.
        channel: String,
    },
    /// The in-process simulated EPOS4 network.
    Sim,
}

impl Default for InterfaceConfig {
    fn default() -> Self {
        InterfaceConfig::Socketcan {
            name: "can0".to_owned(),
        }
    }
}

/// One motor axis (one EPOS4). Positions, speeds and accelerations are at the tube side, in the
/// axis's SI unit: rad for a rotation axis, m for a translation axis (hence `_m_or_rad` in their
/// names). Files written before the names carried units (`position_min`, `max_speed`, ...) still
/// load: the old names are accepted as aliases.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AxisConfig {
    /// Human-readable name, e.g. `tube1_rotation`. Default `axis`.
    pub name: String,
    /// CANopen node id, 1..=127. Default 1.
    pub node_id: u8,
    /// Rotation (rad) or translation (m). Default rotation.
    pub kind: AxisKind,
    /// Encoder increments per motor revolution (quadrature counts, = 0x3000:05). Default 4096.
    pub encoder_inc_per_rev: u32,
    /// Motor revolutions per output (rotation) or lead-screw/pulley (translation) revolution. Default 1.
    pub gear_ratio: f64,
    /// Travel per lead-screw or pulley revolution in metres (translation only). Default 0.002.
    pub lead_m_per_rev: f64,
    /// Lower software position limit in SI units (rad or m). Default -3.0.
    #[serde(alias = "position_min")]
    pub position_min_m_or_rad: f64,
    /// Upper software position limit in SI units (rad or m). Default 3.0.
    #[serde(alias = "position_max")]
    pub position_max_m_or_rad: f64,
    /// Profile (and maximum) speed in SI units per second. Default 1.0.
    #[serde(alias = "max_speed")]
    pub max_speed_m_or_rad_per_s: f64,
    /// Profile acceleration and deceleration in SI units per second squared. Default 5.0.
    #[serde(alias = "max_acceleration")]
    pub max_acceleration_m_or_rad_per_s2: f64,
    /// Quick-stop deceleration in SI units per second squared. Default 20.0.
    #[serde(alias = "quick_stop_deceleration")]
    pub quick_stop_deceleration_m_or_rad_per_s2: f64,
    /// Following-error window in SI units. Default 0.05.
    #[serde(alias = "following_error_window")]
    pub following_error_window_m_or_rad: f64,
}

impl Default for AxisConfig {
    fn default() -> Self {
        AxisConfig {
            name: "axis".to_owned(),
            node_id: 1,
            kind: AxisKind::Rotation,
            encoder_inc_per_rev: 4096,
            gear_ratio: 1.0,
            lead_m_per_rev: 0.002,
            position_min_m_or_rad: -3.0,
            position_max_m_or_rad: 3.0,
            max_speed_m_or_rad_per_s: 1.0,
            max_acceleration_m_or_rad_per_s2: 5.0,
            quick_stop_deceleration_m_or_rad_per_s2: 20.0,
            following_error_window_m_or_rad: 0.05,
        }
    }
}

impl AxisConfig {
    /// The axis scale (validated).
    pub fn scale(&self) -> Result<AxisScale, HwError> {
        match self.kind {
            AxisKind::Rotation => AxisScale::rotation(self.encoder_inc_per_rev, self.gear_ratio),
            AxisKind::Translation => AxisScale::translation(
                self.encoder_inc_per_rev,
                self.gear_ratio,
                self.lead_m_per_rev,
            ),
        }
    }
}

/// The hardware configuration (`config/hardware.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HardwareConfig {
    /// How to reach the bus. Default SocketCAN `can0`.
    pub interface: InterfaceConfig,
    /// Operating mode of all axes (`ppm` or `csp`). Default `ppm`.
    pub mode: OperationMode,
    /// SYNC period in ms, 1..=100 (also the CSP interpolation period). Default 10.
    pub sync_period_ms: u32,
    /// The master's own node id for its heartbeat, 1..=127. Default 127.
    pub master_node_id: u8,
    /// Master heartbeat period in ms, 10..=1000. Default 50.
    pub master_heartbeat_ms: u32,
    /// Drive heartbeat period in ms (0x1017), 10..=1000. Default 100.
    pub drive_heartbeat_ms: u16,
    /// Heartbeat consumer timeout in ms, both directions; must exceed both periods. Default 250.
    pub heartbeat_timeout_ms: u16,
    /// SDO response timeout in ms, 10..=5000. Default 200.
    pub sdo_timeout_ms: u32,
    /// Time allowed for boot-up and for enabling, in ms. Default 2000.
    pub bringup_timeout_ms: u32,
    /// How long a cycle waits for the TPDO feedback after SYNC, in ms (1..=sync_period_ms). Default 5.
    pub feedback_wait_ms: u32,
    /// Consecutive cycles without feedback from an axis before the robot is stopped, 1..=100. Default 3.
    pub max_missed_feedback: u32,
    /// At the end of a run: how long the drives get to report their power stage off through the PDOs after the
    /// first disable command, in ms (10..=5000), before the driver falls back to SDO. Default 200.
    pub disable_timeout_ms: u32,
    /// The axes (1..=16; six on the robot).
    pub axes: Vec<AxisConfig>,
}

impl Default for HardwareConfig {
    fn default() -> Self {
        HardwareConfig {
            interface: InterfaceConfig::default(),
            mode: OperationMode::Ppm,
            sync_period_ms: 10,
            master_node_id: 127,
            master_heartbeat_ms: 50,
            drive_heartbeat_ms: 100,
            heartbeat_timeout_ms: 250,
            sdo_timeout_ms: 200,
            bringup_timeout_ms: 2000,
            feedback_wait_ms: 5,
            max_missed_feedback: 3,
            disable_timeout_ms: 200,
            axes: Vec::new(),
        }
    }
}

fn bad(field: impl Into<String>, value: impl ToString, constraint: &'static str) -> HwError {
    HwError::InvalidConfig {
        field: field.into(),
        value: value.to_string(),
        constraint,
    }
}

impl HardwareConfig {
    /// A six-axis robot (three tubes, rotation + translation each) on nodes 1..=6 with the given interface.
    pub fn six_axis_example(interface: InterfaceConfig) -> Self {
        let mut axes = Vec::new();
        for tube in 0..3u8 {
            axes.push(AxisConfig {
                name: format!("tube{}_rotation", tube + 1),
                node_id: 2 * tube + 1,
                kind: AxisKind::Rotation,
                gear_ratio: 10.0,
                ..AxisConfig::default()
            });
            axes.push(AxisConfig {
                name: format!("tube{}_translation", tube + 1),
                node_id: 2 * tube + 2,
                kind: AxisKind::Translation,
                gear_ratio: 1.0,
                lead_m_per_rev: 0.002,
                position_min_m_or_rad: -0.01,
                position_max_m_or_rad: 0.1,
                max_speed_m_or_rad_per_s: 0.01,
                max_acceleration_m_or_rad_per_s2: 0.05,
                quick_stop_deceleration_m_or_rad_per_s2: 0.2,
                following_error_window_m_or_rad: 0.002,
                ..AxisConfig::default()
            });
        }
        HardwareConfig {
            interface,
            axes,
            ..HardwareConfig::default()
        }
    }

    /// Parses TOML text; `file` names the source in errors (line and field are in the message).
    pub fn from_toml_str(text: &str, file: &str) -> Result<Self, HwError> {
        let cfg: HardwareConfig = toml::from_str(text).map_err(|e| HwError::ConfigParse {
            file: file.to_owned(),
            // the toml crate's report (line, column, the line with a caret, the message)
            message: e.to_string().trim_end().to_owned(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads and validates a TOML file.
    pub fn load(path: &Path) -> Result<Self, HwError> {
        let text = std::fs::read_to_string(path).map_err(|e| HwError::ConfigParse {
            file: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Checks every field; the error names the field and the allowed range.
    pub fn validate(&self) -> Result<(), HwError> {
        if !(1..=100).contains(&self.sync_period_ms) {
            return Err(bad(
                "sync_period_ms",
                self.sync_period_ms,
                "1..=100 (EPOS4 interpolation period limit)",
            ));
        }
        if !(1..=127).contains(&self.master_node_id) {
            return Err(bad("master_node_id", self.master_node_id, "1..=127"));
        }
        if !(10..=1000).contains(&self.master_heartbeat_ms) {
            return Err(bad(
                "master_heartbeat_ms",
                self.master_heartbeat_ms,
                "10..=1000",
            ));
        }
        if !(10..=1000).contains(&self.drive_heartbeat_ms) {
            return Err(bad(
                "drive_heartbeat_ms",
                self.drive_heartbeat_ms,
                "10..=1000",
            ));
        }
        let hb = u32::from(self.heartbeat_timeout_ms);
        if hb <= self.master_heartbeat_ms || hb <= u32::from(self.drive_heartbeat_ms) {
            return Err(bad(
                "heartbeat_timeout_ms",
                hb,
                "must exceed master_heartbeat_ms and drive_heartbeat_ms",
            ));
        }
        if !(10..=5000).contains(&self.sdo_timeout_ms) {
            return Err(bad("sdo_timeout_ms", self.sdo_timeout_ms, "10..=5000"));
        }
        if !(10..=5000).contains(&self.disable_timeout_ms) {
            return Err(bad(
                "disable_timeout_ms",
                self.disable_timeout_ms,
                "10..=5000",
            ));
        }
        if !(100..=60000).contains(&self.bringup_timeout_ms) {
            return Err(bad(
                "bringup_timeout_ms",
                self.bringup_timeout_ms,
                "100..=60000",
            ));
        }
        if !(1..=self.sync_period_ms).contains(&self.feedback_wait_ms) {
            return Err(bad(
                "feedback_wait_ms",
                self.feedback_wait_ms,
                "1..=sync_period_ms",
            ));
        }
        if !(1..=100).contains(&self.max_missed_feedback) {
            return Err(bad(
                "max_missed_feedback",
                self.max_missed_feedback,
                "1..=100",
            ));
        }
        if self.mode == OperationMode::Hmm {
            return Err(bad(
                "mode",
                "hmm",
                "ppm or csp (homing is a separate operation)",
            ));
        }
        if self.axes.is_empty() || self.axes.len() > MAX_AXES {
            return Err(bad("axes", self.axes.len(), "1..=16 axes"));
        }
        for (i, a) in self.axes.iter().enumerate() {
            let f = |name: &str| format!("axes[{i}].{name}");
            if !(1..=127).contains(&a.node_id) || a.node_id == self.master_node_id {
                return Err(bad(
                    f("node_id"),
                    a.node_id,
                    "1..=127 and not master_node_id",
                ));
            }
            if self.axes[..i].iter().any(|b| b.node_id == a.node_id) {
                return Err(bad(f("node_id"), a.node_id, "node ids must be unique"));
            }
            if a.encoder_inc_per_rev == 0 {
                return Err(bad(f("encoder_inc_per_rev"), 0, "> 0"));
            }
            for (name, v) in [
                ("gear_ratio", a.gear_ratio),
                ("lead_m_per_rev", a.lead_m_per_rev),
                ("max_speed_m_or_rad_per_s", a.max_speed_m_or_rad_per_s),
                (
                    "max_acceleration_m_or_rad_per_s2",
                    a.max_acceleration_m_or_rad_per_s2,
                ),
                (
                    "quick_stop_deceleration_m_or_rad_per_s2",
                    a.quick_stop_deceleration_m_or_rad_per_s2,
                ),
                (
                    "following_error_window_m_or_rad",
                    a.following_error_window_m_or_rad,
                ),
            ] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(bad(f(name), v, "finite and > 0"));
                }
            }
            if !(a.position_min_m_or_rad.is_finite()
                && a.position_max_m_or_rad.is_finite()
                && a.position_min_m_or_rad < a.position_max_m_or_rad)
            {
                return Err(bad(
                    f("position_min_m_or_rad"),
                    format!("{}..{}", a.position_min_m_or_rad, a.position_max_m_or_rad),
                    "finite with position_min_m_or_rad < position_max_m_or_rad",
                ));
            }
            let s = a.scale()?;
            for (name, v) in [
                ("position_min_m_or_rad", a.position_min_m_or_rad),
                ("position_max_m_or_rad", a.position_max_m_or_rad),
            ] {
                s.to_inc(i, v)
                    .map_err(|_| bad(f(name), v, "within the 32-bit increment range"))?;
            }
            if s.to_rpm(i, a.max_speed_m_or_rad_per_s)? == 0 {
                return Err(bad(
                    f("max_speed_m_or_rad_per_s"),
                    a.max_speed_m_or_rad_per_s,
                    "at least 1 motor rpm",
                ));
            }
            if s.following_error_inc(a.following_error_window_m_or_rad) == 0 {
                return Err(bad(
                    f("following_error_window_m_or_rad"),
                    a.following_error_window_m_or_rad,
                    "at least 1 increment",
                ));
            }
        }
        Ok(())
    }
}

impl AxisScale {
    /// A following-error window in increments (saturating, at least 0).
    pub fn following_error_inc(&self, window: f64) -> u32 {
        (window.abs() * self.inc_per_unit())
            .round()
            .min(f64::from(u32::MAX)) as u32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn example_is_valid_and_round_trips_through_toml() {
        let c = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
        c.validate().unwrap();
        let text = toml::to_string(&c).unwrap();
        let back = HardwareConfig::from_toml_str(&text, "<mem>").unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn errors_name_the_field() {
        let mut c = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
        c.axes[2].gear_ratio = f64::NAN;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("axes[2].gear_ratio")
        );
        let mut c = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
        c.axes[1].node_id = 1;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("axes[1].node_id")
        );
        let mut c = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
        c.sync_period_ms = 150;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("sync_period_ms")
        );
        let e = HardwareConfig::from_toml_str("sync_period_ms = 10\nbogus = 1\n", "hw.toml")
            .unwrap_err();
        let s = e.to_string();
        assert!(
            s.contains("hw.toml") && s.contains("bogus") && s.contains("line 2"),
            "{s}"
        );
    }
}
