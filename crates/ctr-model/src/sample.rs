//! Seeded sampling of valid joint configurations (for tests, benches and studies).

use std::f64::consts::PI;

use crate::robot::{MAX_TUBES, Robot};

/// Draws a joint vector `q` (2N) that satisfies the robot's joint limits (stroke, entry margin,
/// collar gaps, tip gaps) and hence the kinematic ordering, with rotations in `[-pi, pi)`.
/// `uniform` must return numbers in `[0, 1)`; pass a seeded generator for reproducible
/// samples. Returns `None` when 100 draws found no room (limits that leave no freedom).
pub fn random_valid_q(
    robot: &Robot,
    mut uniform: impl FnMut() -> f64,
) -> Option<[f64; 2 * MAX_TUBES]> {
    let n = robot.n_tubes();
    let lim = robot.limits();
    let len = |i: usize| robot.tubes()[i].length;
    'draw: for _ in 0..100 {
        let mut q = [0.0; 2 * MAX_TUBES];
        for i in (0..n).rev() {
            let (lo, hi) = if i + 1 == n {
                (lim.min_base[i].max(-len(i) + 1e-3), -lim.entry_margin)
            } else {
                let b = q[i + 1];
                (
                    (lim.min_base[i]).max(b + len(i + 1) - len(i) + lim.tip_gap),
                    b - lim.collar_gap,
                )
            };
            if lo > hi || lo.is_nan() || hi.is_nan() {
                continue 'draw;
            }
            q[i] = lo + (hi - lo) * uniform();
        }
        for i in 0..n {
            q[n + i] = -PI + 2.0 * PI * uniform();
        }
        return Some(q);
    }
    None
}
