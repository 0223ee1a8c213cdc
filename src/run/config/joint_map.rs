//! The joint <-> axis map of a run, checked against the robot and the hardware.

use anyhow::{Result, bail};
use ctr_hw::{AxisKind, HardwareConfig};
use ctr_mpc::Scenario;

use super::file::JointConfig;

/// The joint <-> axis map, validated.
#[derive(Debug, Clone, Copy)]
pub struct JointMap {
    /// Joints (2N).
    pub n_joints: usize,
    /// Axis index of each joint.
    pub axis: [usize; ctr_model::MAX_JOINTS],
    /// Offset per joint.
    pub offset: [f64; ctr_model::MAX_JOINTS],
    /// Sign per joint (+1 or -1).
    pub sign: [f64; ctr_model::MAX_JOINTS],
}

impl JointMap {
    /// Joint value from an axis position.
    pub fn joint(&self, j: usize, axis_pos: f64) -> f64 {
        self.offset[j] + self.sign[j] * axis_pos
    }
    /// Axis position for joint value `q`.
    pub fn axis_pos(&self, j: usize, q: f64) -> f64 {
        (q - self.offset[j]) * self.sign[j]
    }
}

/// Per-joint box of the robot's joint limits (m or rad; infinite where unbounded): the
/// strokes, the entry margin and the carriage gaps give each `beta_i` a range.
pub fn robot_joint_box(robot: &ctr_model::Robot) -> Vec<(f64, f64)> {
    let n = robot.n_tubes();
    let lim = robot.limits();
    let mut b = Vec::with_capacity(2 * n);
    for i in 0..n {
        let hi = -lim.entry_margin - (n - 1 - i) as f64 * lim.collar_gap;
        b.push((lim.min_base[i], hi));
    }
    for i in 0..n {
        match &lim.rotation_range {
            Some(r) => b.push((r[i][0], r[i][1])),
            None => b.push((f64::NEG_INFINITY, f64::INFINITY)),
        }
    }
    b
}

/// The joint map of the run file against the robot and the hardware: names in `q` order, one
/// axis of the right kind per joint, axis travel containing the robot's joint limits and the
/// start, axis speed above the robot's rate limits.
pub(super) fn check_joint_map(
    joints: &[JointConfig],
    hw: &HardwareConfig,
    sc: &Scenario,
) -> Result<JointMap> {
    let robot = &sc.robot;
    let n = robot.n_tubes();
    let nj = 2 * n;
    if joints.len() != nj {
        bail!(
            "joints: {} entries, the robot has {nj} joints (beta1..beta{n}, theta1..theta{n})",
            joints.len()
        );
    }
    if hw.axes.len() != nj {
        bail!(
            "hardware axes: {} axes, the robot has {nj} joints: every joint needs exactly one axis",
            hw.axes.len()
        );
    }
    let mut map = JointMap {
        n_joints: nj,
        axis: [0; ctr_model::MAX_JOINTS],
        offset: [0.0; ctr_model::MAX_JOINTS],
        sign: [1.0; ctr_model::MAX_JOINTS],
    };
    let bx = robot_joint_box(robot);
    let lim = robot.limits();
    for (j, jc) in joints.iter().enumerate() {
        let want = if j < n {
            format!("beta{}", j + 1)
        } else {
            format!("theta{}", j - n + 1)
        };
        if jc.name != want {
            bail!(
                "joints[{j}].name = {:?}: expected {want:?} (joints in q order: beta1..beta{n}, theta1..theta{n})",
                jc.name
            );
        }
        let Some(ai) = hw.axes.iter().position(|a| a.name == jc.axis) else {
            let names: Vec<&str> = hw.axes.iter().map(|a| a.name.as_str()).collect();
            bail!(
                "joints[{j}].axis = {:?}: no such axis in the hardware file (axes: {})",
                jc.axis,
                names.join(", ")
            );
        };
        if let Some(k) = joints[..j].iter().position(|o| o.axis == jc.axis) {
            bail!(
                "joints[{j}].axis = {:?}: already used by joints[{k}]",
                jc.axis
            );
        }
        let a = &hw.axes[ai];
        let kind_ok = if j < n {
            a.kind == AxisKind::Translation
        } else {
            a.kind == AxisKind::Rotation
        };
        if !kind_ok {
            bail!(
                "joints[{j}] ({want}) is driven by axis {:?} of kind {:?}: {want} needs a {} axis",
                a.name,
                a.kind,
                if j < n { "translation" } else { "rotation" }
            );
        }
        map.axis[j] = ai;
        map.offset[j] = jc.offset_m_or_rad;
        map.sign[j] = if jc.invert { -1.0 } else { 1.0 };
        // The axis travel, in joint units, must contain every value the robot allows.
        let (p, q) = (
            map.joint(j, a.position_min_m_or_rad),
            map.joint(j, a.position_max_m_or_rad),
        );
        let (lo, hi) = (p.min(q), p.max(q));
        let (rlo, rhi) = bx[j];
        let tol = 1e-9;
        if (rlo < lo - tol || rhi > hi + tol) && rlo.is_finite() && rhi.is_finite() {
            bail!(
                "hardware axis {:?} (axes[{ai}]) covers {want} in [{lo:.6}, {hi:.6}], but the robot allows {want} in [{rlo:.6}, {rhi:.6}]: the axis limits must contain the robot's joint limits (or narrow the robot's limits)",
                a.name
            );
        }
        let start = sc.config.start_q[j];
        if start < lo || start > hi {
            bail!(
                "scenario start_q[{j}] ({want}) = {start}: outside the travel [{lo:.6}, {hi:.6}] of axis {:?}",
                a.name
            );
        }
        let rate = if j < n {
            lim.max_translation_rate
        } else {
            lim.max_rotation_rate
        };
        if a.max_speed_m_or_rad_per_s < rate {
            bail!(
                "hardware axis {:?}: max_speed_m_or_rad_per_s = {} is below the robot's rate limit {rate} for {want}: the drive could not follow the controller",
                a.name,
                a.max_speed_m_or_rad_per_s
            );
        }
    }
    Ok(map)
}
