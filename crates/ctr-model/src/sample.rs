//! Seeded sampling of valid joint configurations (for tests, benches and studies).

use std::f64::consts::PI;

use crate::robot::{MAX_TUBES, Robot};

/// Draws a joint vector `q` (2N) that satisfies every joint limit of the robot (stroke, entry
/// margin, collar gaps, tip gaps, and so the kinematic ordering; [`Robot::check_limits`] accepts
/// it), with rotations uniform in the robot's `rotation_range_rad` or, without one, in
/// `[-pi, pi)`.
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
            // inside the rotation range where the robot has one, else the whole circle
            let (lo, hi) = match &lim.rotation_range {
                Some(r) => (r[i][0], r[i][1]),
                None => (-PI, PI),
            };
            q[n + i] = lo + (hi - lo) * uniform();
        }
        return Some(q);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn draws(robot: &Robot, m: usize) -> Vec<[f64; 2 * MAX_TUBES]> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        (0..m)
            .map(|_| random_valid_q(robot, || rng.random::<f64>()).unwrap())
            .collect()
    }

    #[test]
    fn samples_pass_the_limit_check_with_and_without_rotation_ranges() {
        let paper = Robot::khadem2020();
        let n = paper.n_tubes();
        let all = draws(&paper, 500);
        for q in &all {
            paper.check_limits(&q[..2 * n]).unwrap();
        }
        // no range: the whole circle is used
        let th = all.iter().map(|q| q[n]);
        assert!(th.clone().fold(f64::INFINITY, f64::min) < -3.0);
        assert!(th.fold(f64::NEG_INFINITY, f64::max) > 3.0);

        let mut cfg = paper.config().clone();
        let ranges = vec![[-0.5, 0.5], [1.0, 2.0], [-3.0, -2.5]];
        cfg.limits.rotation_range_rad = Some(ranges.clone());
        let ranged = Robot::new(cfg).unwrap();
        for q in draws(&ranged, 500) {
            ranged.check_limits(&q[..2 * n]).unwrap();
            for (i, r) in ranges.iter().enumerate() {
                assert!(q[n + i] >= r[0] && q[n + i] <= r[1], "theta_{}", i + 1);
            }
        }
    }
}
