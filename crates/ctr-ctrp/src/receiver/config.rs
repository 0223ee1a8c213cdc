//! The validated receiver configuration: [`TipReceiverConfig`], its defaults and its checks.

use crate::error::CtrpError;
use serde::{Deserialize, Serialize};
use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;

/// Receiver configuration (part of the hardware/scenario TOML).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TipReceiverConfig {
    /// Local address to bind. Default `127.0.0.1:47800`.
    pub bind: String,
    /// Allowed source IPs (empty = any). Default empty.
    pub allowed_sources: Vec<IpAddr>,
    /// Maximum latency (receive minus capture, after clock-offset estimation) in ms. Default 50.
    pub max_latency_ms: f64,
    /// The tracker counts as lost when no valid sample arrived for this long, in ms. Default 100.
    pub lost_after_ms: f64,
    /// Workspace box lower corner in the robot base frame, metres. Default [-0.1, -0.1, -0.05].
    pub workspace_min_m: [f64; 3],
    /// Workspace box upper corner in the robot base frame, metres. Default [0.1, 0.1, 0.3].
    pub workspace_max_m: [f64; 3],
    /// Speed gate: maximum plausible tip speed in m/s. Default 0.5.
    pub max_speed_m_s: f64,
    /// Accept a sample anyway after this many consecutive speed-gate rejections (re-acquisition). Default 5.
    pub reacquire_after: u32,
    /// Rotation tracker -> base, row-major. Default identity.
    pub tracker_to_base_rotation: [[f64; 3]; 3],
    /// Translation tracker -> base in metres. Default zero.
    pub tracker_to_base_translation_m: [f64; 3],
    /// Capture times ahead of the receiver's clock (plus the offset estimated from the session's
    /// earlier samples) by more than the larger of this and `max_latency_ms` are rejected, never
    /// adopted into the offset estimate, in ms. (A genuine sample can look early by as much as the
    /// samples the estimate came from were late, and those were at most `max_latency_ms` late.) Only
    /// `reacquire_after` consecutive ones consistent with each other (no sample accepted in between)
    /// make the receiver re-estimate the offset (its first samples were very late). Default 20.
    pub max_future_ms: f64,
    /// CTRP v2 key file (hex, see [`crate::auth`]); when set, unauthenticated (v1) datagrams are rejected.
    /// A relative path is resolved by the application against its config file's folder. Default none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub key_file: Option<PathBuf>,
    /// Key id of `key_file` (the id the senders put in their datagrams). Default 0.
    pub key_id: u32,
}

impl Default for TipReceiverConfig {
    fn default() -> Self {
        TipReceiverConfig {
            bind: "127.0.0.1:47800".to_owned(),
            allowed_sources: Vec::new(),
            max_latency_ms: 50.0,
            lost_after_ms: 100.0,
            workspace_min_m: [-0.1, -0.1, -0.05],
            workspace_max_m: [0.1, 0.1, 0.3],
            max_speed_m_s: 0.5,
            reacquire_after: 5,
            tracker_to_base_rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            tracker_to_base_translation_m: [0.0; 3],
            max_future_ms: 20.0,
            key_file: None,
            key_id: 0,
        }
    }
}

impl TipReceiverConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), CtrpError> {
        let bad = |field: &str, value: String, constraint: &'static str| CtrpError::InvalidConfig {
            field: format!("tip_receiver.{field}"),
            value,
            constraint,
        };
        self.bind
            .parse::<SocketAddr>()
            .map_err(|_| bad("bind", self.bind.clone(), "an IP:port socket address"))?;
        for (name, v) in [
            ("max_latency_ms", self.max_latency_ms),
            ("lost_after_ms", self.lost_after_ms),
            ("max_speed_m_s", self.max_speed_m_s),
            ("max_future_ms", self.max_future_ms),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(name, v.to_string(), "finite and > 0"));
            }
        }
        for i in 0..3 {
            let (lo, hi) = (self.workspace_min_m[i], self.workspace_max_m[i]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(bad(
                    "workspace_min_m",
                    format!("{lo}..{hi}"),
                    "finite with min < max per axis",
                ));
            }
        }
        if self.reacquire_after == 0 {
            return Err(bad("reacquire_after", "0".into(), ">= 1"));
        }
        let r = &self.tracker_to_base_rotation;
        let t = &self.tracker_to_base_translation_m;
        if r.iter().flatten().chain(t.iter()).any(|v| !v.is_finite()) {
            return Err(bad(
                "tracker_to_base_rotation",
                format!("{r:?}"),
                "finite values",
            ));
        }
        // Orthonormality within 1e-6.
        for i in 0..3 {
            for j in 0..3 {
                let d: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                let e = if i == j { 1.0 } else { 0.0 };
                if (d - e).abs() > 1e-6 {
                    return Err(bad(
                        "tracker_to_base_rotation",
                        format!("{r:?}"),
                        "an orthonormal rotation matrix",
                    ));
                }
            }
        }
        Ok(())
    }
}
