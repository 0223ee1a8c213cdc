//! Multiple equilibria at one configuration: Newton from the cold solution and from a
//! deterministic low-discrepancy spread of base torsions, without duplicates ([`equilibria`]).

use nalgebra::SVector;

use super::newton::{MAX_UNKNOWNS, Point, Problem, newton};
use super::solve::{Start, by_unknowns, check_inputs, finish, solve_dim};
use super::status::{ColdStart, Equilibrium, SolveStatus};
use crate::error::Result;
use crate::ivp::Wrench;
use crate::robot::{MAX_TUBES, Robot};
use crate::settings::ModelSettings;

fn multi_dim<const D: usize, const N: usize>(
    p: &Problem,
    pt: &Point,
    starts: &[SVector<f64, MAX_UNKNOWNS>],
) -> Vec<Equilibrium> {
    let n = p.n();
    let mut found: Vec<Equilibrium> = Vec::new();
    for s in starts {
        let mut z0 = SVector::<f64, D>::zeros();
        for i in 0..D {
            z0[i] = s[i];
        }
        let out = newton::<D, N>(p, pt, z0, p.settings.max_newton_iterations.max(50));
        if !out.converged {
            continue;
        }
        let dup = found
            .iter()
            .any(|e| (0..n).all(|i| (e.psi[i] - out.z[i]).abs() < 1e-6 * (1.0 + out.z[i].abs())));
        if !dup {
            found.push(finish::<D, N>(
                p,
                pt,
                &out.z,
                &out.r,
                &out.jac,
                (
                    SolveStatus::Converged,
                    ColdStart::MultiStart,
                    out.iterations,
                    0,
                ),
                out.tip.as_ref(),
            ));
        }
    }
    found
}

/// Every equilibrium found at `q` from the cold solve and from `n_starts` further initial
/// guesses (a seeded quasi-random spread of base torsions up to `psi_range` 1/m), without
/// duplicates, each with its stability measure and energy; sorted by energy. Allocates the
/// result.
///
/// # Errors
/// As [`solve`](crate::solve).
pub fn equilibria(
    robot: &Robot,
    settings: &ModelSettings,
    q: &[f64],
    wrench: Option<&Wrench>,
    n_starts: usize,
    psi_range: f64,
) -> Result<Vec<Equilibrium>> {
    let pt = check_inputs(robot, q, wrench)?;
    let n = robot.n_tubes();
    let loaded = !pt.wrench.is_zero();
    let p = Problem {
        robot,
        settings,
        loaded,
        cold_landing: true,
    };
    let cold = by_unknowns!(n, loaded, solve_dim, &p, &pt, Start::Cold);
    let mut starts: Vec<SVector<f64, MAX_UNKNOWNS>> = Vec::with_capacity(n_starts + 1);
    let mut s0 = SVector::<f64, MAX_UNKNOWNS>::zeros();
    s0.as_mut_slice()[..n].copy_from_slice(cold.psi());
    s0[n] = cold.moment0[0];
    s0[n + 1] = cold.moment0[1];
    starts.push(s0);
    // Halton-like low-discrepancy points in [-psi_range, psi_range]^N (deterministic)
    const PRIMES: [u32; MAX_TUBES] = [2, 3, 5, 7, 11, 13];
    for k in 1..=n_starts {
        let mut s = SVector::<f64, MAX_UNKNOWNS>::zeros();
        for i in 0..n {
            let (mut f, mut r, mut idx) = (1.0, 0.0, k as u32);
            while idx > 0 {
                f /= PRIMES[i] as f64;
                r += f * (idx % PRIMES[i]) as f64;
                idx /= PRIMES[i];
            }
            s[i] = (2.0 * r - 1.0) * psi_range;
        }
        starts.push(s);
    }
    let mut all = by_unknowns!(n, loaded, multi_dim, &p, &pt, &starts);
    all.sort_by(|a, b| a.tip.energy.total_cmp(&b.tip.energy));
    Ok(all)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solve;

    const Q0: [f64; 6] = [-0.25, -0.2, -0.1, 0.3, -0.5, 1.0];

    #[test]
    fn distinct_solutions_sorted_by_energy_including_the_cold_one() {
        let robot = Robot::khadem2020();
        let s = ModelSettings::default();
        let all = equilibria(&robot, &s, &Q0, None, 12, 20.0).unwrap();
        assert!(!all.is_empty());
        for e in &all {
            assert_eq!(
                (e.status, e.start),
                (SolveStatus::Converged, ColdStart::MultiStart)
            );
            assert!(e.residual_norm < s.bvp_tolerance);
            assert_eq!(e.q(), &Q0);
        }
        for w in all.windows(2) {
            assert!(w[0].tip.energy <= w[1].tip.energy);
        }
        for (i, a) in all.iter().enumerate() {
            for b in &all[i + 1..] {
                let same =
                    (0..3).all(|k| (a.psi[k] - b.psi[k]).abs() < 1e-6 * (1.0 + b.psi[k].abs()));
                assert!(!same, "duplicate {:?}", a.psi());
            }
        }
        let cold = solve(&robot, &s, &Q0, None).unwrap();
        assert!(
            all.iter()
                .any(|e| (0..3).all(|k| (e.psi[k] - cold.psi[k]).abs() < 1e-8)),
            "the cold solution is missing"
        );
        assert!(equilibria(&robot, &s, &Q0[..4], None, 2, 1.0).is_err());
    }
}
