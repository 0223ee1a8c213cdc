//! The joint constraints of the controller, all linear in `q = [beta (N), theta (N)]`:
//! stroke, entry margin, collar gaps, tip ordering, optional rotation ranges, and the per-sample
//! rate limits. The NMPC puts them into its QPs as inequality rows; the baselines clip to them;
//! every controller's command is checked against them before it leaves.

use ctr_model::{MAX_JOINTS, Robot};
use serde::{Deserialize, Serialize};

/// The outermost tube must pass the entry by at least this much (m), so the model stays defined.
pub const MIN_EXPOSED_OUTER_M: f64 = 1e-3;

/// What a constraint row limits (1-based tube numbers in messages).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RowKind {
    /// `beta_i >= min_base_i`.
    Stroke(usize),
    /// `beta_N <= -entry_margin`.
    Entry,
    /// `beta_N + L_N >= MIN_EXPOSED_OUTER_M`.
    OuterExposed,
    /// `beta_i + collar_gap <= beta_{i+1}`.
    Collar(usize),
    /// `beta_i + L_i >= beta_{i+1} + L_{i+1} + tip_gap`.
    TipOrder(usize),
    /// `theta_i <= max_i`.
    RotationMax(usize),
    /// `theta_i >= min_i`.
    RotationMin(usize),
}

impl std::fmt::Display for RowKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            RowKind::Stroke(i) => write!(f, "stroke: beta_{} >= min_base_{}", i + 1, i + 1),
            RowKind::Entry => write!(f, "entry: outermost beta <= -entry_margin"),
            RowKind::OuterExposed => write!(f, "outermost tube passes the entry"),
            RowKind::Collar(i) => write!(f, "collar gap: beta_{} + gap <= beta_{}", i + 1, i + 2),
            RowKind::TipOrder(i) => write!(
                f,
                "tip order: beta_{a} + L_{a} >= beta_{b} + L_{b} + tip_gap",
                a = i + 1,
                b = i + 2
            ),
            RowKind::RotationMax(i) => write!(f, "rotation range: theta_{} <= max", i + 1),
            RowKind::RotationMin(i) => write!(f, "rotation range: theta_{} >= min", i + 1),
        }
    }
}

/// One row `sum coef_j q_j <= rhs` with at most two entries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// What it limits.
    pub kind: RowKind,
    /// `(joint index, coefficient)`; `len` of them are used.
    pub coef: [(usize, f64); 2],
    /// Used entries of `coef` (1 or 2).
    pub len: usize,
    /// Right-hand side.
    pub rhs: f64,
}

impl Row {
    /// `sum coef_j q_j - rhs` (> 0: violated by that much).
    pub fn excess(&self, q: &[f64]) -> f64 {
        let mut v = -self.rhs;
        for &(j, c) in &self.coef[..self.len] {
            v += c * q[j];
        }
        v
    }
}

/// A broken limit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Violation {
    /// A position limit (row) broken by `amount` (m or rad).
    Position {
        /// The row.
        kind: RowKind,
        /// By how much.
        amount: f64,
    },
    /// A rate limit of joint `joint` (0-based) broken by `amount` per sample.
    Rate {
        /// Joint index in q.
        joint: usize,
        /// By how much (m or rad per sample).
        amount: f64,
    },
    /// A non-finite command.
    NotFinite {
        /// Joint index in q.
        joint: usize,
    },
}

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Violation::Position { kind, amount } => write!(f, "{kind} violated by {amount:.3e}"),
            Violation::Rate { joint, amount } => {
                write!(
                    f,
                    "rate limit of joint {} exceeded by {amount:.3e} per sample",
                    joint + 1
                )
            }
            Violation::NotFinite { joint } => write!(f, "joint {} is not finite", joint + 1),
        }
    }
}

/// Every joint limit of a robot, as linear rows plus rate limits.
#[derive(Debug, Clone, PartialEq)]
pub struct JointConstraints {
    n: usize,
    rows: Vec<Row>,
    rate: [f64; MAX_JOINTS],
}

impl JointConstraints {
    /// The rows of `robot.limits()`. Rates are per second.
    pub fn new(robot: &Robot) -> JointConstraints {
        let n = robot.n_tubes();
        let lim = robot.limits();
        let len = |i: usize| robot.tubes()[i].length;
        let mut rows = Vec::new();
        let one = |kind, j: usize, c: f64, rhs| Row {
            kind,
            coef: [(j, c), (0, 0.0)],
            len: 1,
            rhs,
        };
        let two = |kind, a: usize, ca: f64, b: usize, cb: f64, rhs| Row {
            kind,
            coef: [(a, ca), (b, cb)],
            len: 2,
            rhs,
        };
        for i in 0..n {
            rows.push(one(RowKind::Stroke(i), i, -1.0, -lim.min_base[i]));
        }
        rows.push(one(RowKind::Entry, n - 1, 1.0, -lim.entry_margin));
        rows.push(one(
            RowKind::OuterExposed,
            n - 1,
            -1.0,
            len(n - 1) - MIN_EXPOSED_OUTER_M,
        ));
        for i in 0..n - 1 {
            rows.push(two(
                RowKind::Collar(i),
                i,
                1.0,
                i + 1,
                -1.0,
                -lim.collar_gap,
            ));
            rows.push(two(
                RowKind::TipOrder(i),
                i,
                -1.0,
                i + 1,
                1.0,
                len(i) - len(i + 1) - lim.tip_gap,
            ));
        }
        if let Some(range) = &lim.rotation_range {
            for (i, r) in range.iter().enumerate().take(n) {
                rows.push(one(RowKind::RotationMax(i), n + i, 1.0, r[1]));
                rows.push(one(RowKind::RotationMin(i), n + i, -1.0, -r[0]));
            }
        }
        let mut rate = [0.0; MAX_JOINTS];
        for j in 0..n {
            rate[j] = lim.max_translation_rate;
            rate[n + j] = lim.max_rotation_rate;
        }
        JointConstraints { n, rows, rate }
    }

    /// Number of joints (2N).
    pub fn n_joints(&self) -> usize {
        2 * self.n
    }

    /// The position rows.
    pub fn rows(&self) -> &[Row] {
        &self.rows
    }

    /// Rate limit of joint `j` (m/s or rad/s).
    pub fn rate(&self, j: usize) -> f64 {
        self.rate[j]
    }

    /// The first position limit `q` breaks by more than `tol`, if any.
    pub fn position_violation(&self, q: &[f64], tol: f64) -> Option<Violation> {
        for (j, v) in q.iter().enumerate().take(2 * self.n) {
            if !v.is_finite() {
                return Some(Violation::NotFinite { joint: j });
            }
        }
        self.rows.iter().find_map(|r| {
            let e = r.excess(q);
            (e > tol).then_some(Violation::Position {
                kind: r.kind,
                amount: e,
            })
        })
    }

    /// The first limit (position, or rate over one sample of `ts` seconds from `q_prev`) that
    /// `q` breaks by more than `tol`, if any.
    pub fn violation(&self, q_prev: &[f64], q: &[f64], ts: f64, tol: f64) -> Option<Violation> {
        if let Some(v) = self.position_violation(q, tol) {
            return Some(v);
        }
        (0..2 * self.n).find_map(|j| {
            let e = (q[j] - q_prev[j]).abs() - self.rate[j] * ts;
            (e > tol).then_some(Violation::Rate {
                joint: j,
                amount: e,
            })
        })
    }

    /// Clips a raw command `q` (in place) to every limit, as a user of a resolved-rate controller
    /// would: per-joint rate clipping around `q_prev`, then cyclic projection onto the position
    /// rows, and if that still leaves a violation, the point of the segment `q_prev -> q` that
    /// is feasible (bisection; `q_prev` must be feasible). Returns true when anything was
    /// clipped. Does not allocate.
    pub fn clip(&self, q_prev: &[f64], q: &mut [f64], ts: f64) -> bool {
        let nj = 2 * self.n;
        let mut clipped = false;
        for j in 0..nj {
            if !q[j].is_finite() {
                q[j] = q_prev[j];
                clipped = true;
            }
        }
        if self.violation(q_prev, q, ts, 0.0).is_none() {
            return clipped;
        }
        for _sweep in 0..50 {
            for j in 0..nj {
                let m = self.rate[j] * ts;
                q[j] = q[j].clamp(q_prev[j] - m, q_prev[j] + m);
            }
            for r in &self.rows {
                let e = r.excess(q);
                if e > 0.0 {
                    let norm2: f64 = r.coef[..r.len].iter().map(|c| c.1 * c.1).sum();
                    for &(j, c) in &r.coef[..r.len] {
                        q[j] -= e * c / norm2;
                    }
                }
            }
            if self.violation(q_prev, q, ts, 0.0).is_none() {
                return true;
            }
        }
        // convex feasible set and a feasible q_prev: bisect on the segment
        let mut cand = [0.0; MAX_JOINTS];
        let (mut lo, mut hi) = (0.0, 1.0);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            for j in 0..nj {
                cand[j] = q_prev[j] + mid * (q[j] - q_prev[j]);
            }
            if self.violation(q_prev, &cand[..nj], ts, 0.0).is_none() {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        for j in 0..nj {
            q[j] = q_prev[j] + lo * (q[j] - q_prev[j]);
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_match_the_table_i_limits() {
        let robot = Robot::khadem2020();
        let c = JointConstraints::new(&robot);
        // 3 stroke + entry + exposed + 2 collar + 2 tip order
        assert_eq!(c.rows().len(), 9);
        let ok = [-0.31, -0.26, -0.2, 0.0, 0.0, 0.0];
        assert!(c.position_violation(&ok, 0.0).is_none());
        let mut bad = ok;
        bad[2] = -0.001; // entry margin 5 mm
        assert!(matches!(
            c.position_violation(&bad, 0.0),
            Some(Violation::Position {
                kind: RowKind::Entry,
                ..
            })
        ));
        let mut bad = ok;
        bad[2] = -0.255; // collar gap 10 mm from beta_2 = -0.26
        assert!(matches!(
            c.position_violation(&bad, 0.0),
            Some(Violation::Position {
                kind: RowKind::Collar(1),
                ..
            })
        ));
        let mut bad = ok;
        bad[0] = -0.6;
        assert!(matches!(
            c.position_violation(&bad, 0.0),
            Some(Violation::Position {
                kind: RowKind::Stroke(0),
                ..
            })
        ));
        // rate: 0.01 m/s over 0.15 s = 1.5 mm per sample
        let mut fast = ok;
        fast[0] -= 0.002;
        assert!(matches!(
            c.violation(&ok, &fast, 0.15, 0.0),
            Some(Violation::Rate { joint: 0, .. })
        ));
    }

    #[test]
    fn clip_always_lands_inside_and_reports_it() {
        let robot = Robot::khadem2020();
        let c = JointConstraints::new(&robot);
        let prev = [-0.31, -0.26, -0.2, 0.0, 0.0, 0.0];
        let mut inside = [-0.3105, -0.2605, -0.2004, 0.1, -0.1, 0.05];
        assert!(!c.clip(&prev, &mut inside, 0.15));
        for raw in [
            [-0.2, -0.1, 0.1, 3.0, -2.0, 0.0],
            [-1.0, -1.0, -1.0, 0.0, 0.0, 0.0],
            [-0.25, -0.27, -0.19, f64::NAN, 0.0, 0.0],
        ] {
            let mut q = raw;
            assert!(c.clip(&prev, &mut q, 0.15));
            assert!(c.violation(&prev, &q, 0.15, 0.0).is_none(), "{q:?}");
        }
    }
}
