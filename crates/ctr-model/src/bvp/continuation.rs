//! Natural-parameter continuation along a straight path of joints and wrench: Euler predictor
//! along the branch's tangent, monitored Newton corrector, adaptive steps, and the landing on
//! the stable solution past a fold (a snap).

use nalgebra::{SMatrix, SVector};

use super::newton::{
    NewtonOut, Point, Problem, lin_solve, newton, newton_monitored, pad, stability_det,
};
use super::status::Equilibrium;
use crate::ivp::IvpSolution;

pub(super) struct ContOut<const D: usize> {
    pub(super) z: SVector<f64, D>,
    pub(super) r: SVector<f64, D>,
    pub(super) jac: SMatrix<f64, D, D>,
    pub(super) iterations: usize,
    pub(super) snaps: usize,
    pub(super) reached: bool,
    /// The tip state at `z` when the last corrector ended on a loaded final step at exactly the
    /// path's end (see [`NewtonOut::tip`]).
    pub(super) tip: Option<IvpSolution>,
}

/// The cold solve at a point that [`land`] falls back on when no Newton start lands: the
/// solves' cold start for the same number of unknowns (`super::solve::cold_dim`), passed in so
/// that continuation does not depend on the solves built on it.
pub(super) type ColdSolve = fn(&Problem, &Point) -> Equilibrium;

/// What [`continuation`] does where the branch ends (a fold).
#[derive(Clone, Copy)]
pub(super) enum AtFold {
    /// Lands on the stable solution just past the fold (a snap) and goes on, with this cold
    /// solve as the last resort of the landing.
    Land(ColdSolve),
    /// Stops there: not reached, one snap counted (the path meets a fold).
    Stop,
}

/// Residual (1/m) at which the corrector of an intermediate continuation step stops.
const CORRECTOR_TOLERANCE: f64 = 1e-6;

/// Follows the solution `z0` (at `a`) along the straight path `a -> b`.
pub(super) fn continuation<const D: usize, const N: usize>(
    p: &Problem,
    a: &Point,
    b: &Point,
    z0: SVector<f64, D>,
    at_fold: AtFold,
) -> ContOut<D> {
    let n = p.n();
    let st = p.settings;
    let first = newton::<D, N>(p, a, z0, st.max_newton_iterations);
    let mut iterations = first.iterations;
    let mut z = first.z;
    let mut r = first.r;
    let mut jac = first.jac;
    if !first.converged {
        return ContOut {
            z,
            r,
            jac,
            iterations,
            snaps: 0,
            reached: false,
            tip: None,
        };
    }
    let sign0 = stability_det(&jac, n, p.loaded).signum();
    let mut lam = 0.0;
    let mut dl = st.max_continuation_step;
    let mut tangent: Option<SVector<f64, D>> = None;
    let mut snaps = 0;
    let mut tip = None;
    while lam < 1.0 {
        dl = dl.min(1.0 - lam);
        let last = dl >= 1.0 - lam;
        let target = Point::lerp(a, b, if last { 1.0 } else { lam + dl }, n);
        // Points on the way only steer the path: their corrector stops at a looser tolerance (the
        // tangent predictor and the fold test need no more); the end point gets the full one.
        let tol = if last {
            st.bvp_tolerance
        } else {
            st.bvp_tolerance.max(CORRECTOR_TOLERANCE)
        };
        // Euler predictor along the branch's tangent dz/dlam = -(dr/dz)^-1 dr/dlam.
        let t = match tangent {
            Some(t) => t,
            None => {
                let here = Point::lerp(a, b, lam, n);
                let t = lin_solve(&jac, &(-p.path_derivative::<D, N>(&here, &z, a, b)));
                let t = t
                    .filter(|t| t.amax().is_finite())
                    .unwrap_or_else(SVector::zeros);
                tangent = Some(t);
                t
            }
        };
        let z_pred = z + t * dl;
        let out = newton_monitored::<D, N>(
            p,
            &target,
            z_pred,
            8,
            tol,
            true,
            Some((&z, st.max_continuation_move)),
            None,
        );
        iterations += out.iterations;
        let moved = (out.z - z).amax();
        let ok = out.converged
            && moved <= st.max_continuation_move
            && stability_det(&out.jac, n, p.loaded).signum() == sign0;
        if ok {
            tangent = None;
            z = out.z;
            r = out.r;
            jac = out.jac;
            // (the end interpolated is `b` itself, to the bit, on a load ramp at fixed joints)
            let at_b = last && target.q == b.q && target.wrench == b.wrench;
            tip = if at_b { out.tip } else { None };
            lam = if last { 1.0 } else { lam + dl };
            let used = dl;
            if out.iterations <= 3 {
                dl = (dl * 2.0).min(st.max_continuation_step);
            }
            // aim the next step at 80% of the largest move the branch allows
            if moved > 0.0 {
                let fit = used * 0.8 * st.max_continuation_move / moved;
                dl = dl.min(fit.max(4.0 * st.min_continuation_step));
            }
            continue;
        }
        dl *= 0.5;
        if dl >= st.min_continuation_step {
            continue;
        }
        // The branch ends near lam: a fold. Find the stable solution it jumps to just past it.
        let AtFold::Land(cold) = at_fold else {
            return ContOut {
                z,
                r,
                jac,
                iterations,
                snaps: snaps + 1,
                reached: false,
                tip: None,
            };
        };
        let lam_land = (lam + 2.0 * st.min_continuation_step).min(1.0);
        let land_pt = Point::lerp(a, b, lam_land, n);
        match land::<D, N>(p, &land_pt, &z, &jac, sign0, cold) {
            Some(l) => {
                iterations += l.iterations;
                snaps += 1;
                z = l.z;
                r = l.r;
                jac = l.jac;
                tip = None;
                lam = lam_land;
                tangent = None;
                dl = st.max_continuation_step;
            }
            None => {
                return ContOut {
                    z,
                    r,
                    jac,
                    iterations,
                    snaps,
                    reached: false,
                    tip: None,
                };
            }
        }
    }
    ContOut {
        z,
        r,
        jac,
        iterations,
        snaps,
        reached: true,
        tip,
    }
}

/// Searches the stable solution nearest to `z` at `pt` (just past a fold of the branch through
/// `z`), starting Newton along the null direction of the singular Jacobian.
fn land<const D: usize, const N: usize>(
    p: &Problem,
    pt: &Point,
    z: &SVector<f64, D>,
    jac: &SMatrix<f64, D, D>,
    sign0: f64,
    cold: ColdSolve,
) -> Option<NewtonOut<D>> {
    let n = p.n();
    let svd = pad(jac).svd(false, true);
    let v_t = svd.v_t?;
    // padding singular values are 1; the smallest one belongs to the D x D block near a fold
    let (imin, _) = svd.singular_values.argmin();
    let mut v = SVector::<f64, D>::zeros();
    for i in 0..D {
        v[i] = v_t[(imin, i)];
    }
    let v = v / v.amax().max(1e-300);
    let scale = 1.0 + z.amax();
    let mut best: Option<NewtonOut<D>> = None;
    let mut best_dist = f64::INFINITY;
    // First with monitored Newton, which drops a start as soon as its steps stop contracting
    // (most starts slide back to the fold, where there is no solution, and an unmonitored Newton
    // spends its whole budget there); then, if no start got anywhere, unmonitored.
    'passes: for monitor in [true, false] {
        for t in [0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2] {
            for sgn in [1.0, -1.0] {
                let z0 = z + v * (sgn * t * scale);
                let out = newton_monitored::<D, N>(
                    p,
                    pt,
                    z0,
                    p.settings.max_newton_iterations,
                    p.settings.bvp_tolerance,
                    monitor,
                    None,
                    None,
                );
                if !out.converged || stability_det(&out.jac, n, p.loaded).signum() != sign0 {
                    continue;
                }
                let d = (out.z - z).amax();
                if d < best_dist {
                    best_dist = d;
                    best = Some(out);
                }
            }
            if best.is_some() {
                break 'passes;
            }
        }
    }
    if best.is_none() && p.cold_landing {
        // last resort: the cold solution at the landing point (stable by construction)
        let inner = Problem {
            cold_landing: false,
            ..*p
        };
        let e = cold(&inner, pt);
        if e.status.is_solution() && e.stability.is_stable() {
            let mut z0 = SVector::<f64, D>::zeros();
            for i in 0..n {
                z0[i] = e.psi[i];
            }
            if p.loaded {
                z0[n] = e.moment0[0];
                z0[n + 1] = e.moment0[1];
            }
            let out = newton::<D, N>(p, pt, z0, p.settings.max_newton_iterations);
            if out.converged {
                best = Some(out);
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ivp::{MAX_JOINTS, Wrench};
    use crate::robot::Robot;
    use crate::settings::ModelSettings;
    use crate::{SolveStatus, solve};

    const Q0: [f64; 6] = [-0.25, -0.2, -0.1, 0.3, -0.5, 1.0];

    fn point(q: &[f64], wrench: Wrench) -> Point {
        let mut qq = [0.0; MAX_JOINTS];
        qq[..q.len()].copy_from_slice(q);
        Point { q: qq, wrench }
    }

    /// A fold-free path must never need the cold fallback.
    fn no_cold(_: &Problem, _: &Point) -> Equilibrium {
        panic!("continuation fell back on a cold solve")
    }

    #[test]
    fn follows_a_fold_free_rotation_to_the_solution_at_its_end() {
        let robot = Robot::khadem2020();
        let settings = ModelSettings::default();
        let p = Problem {
            robot: &robot,
            settings: &settings,
            loaded: false,
            cold_landing: true,
        };
        let from = solve(&robot, &settings, &Q0, None).unwrap();
        let mut q1 = Q0;
        q1[4] += 0.3;
        q1[5] -= 0.2;
        let to = solve(&robot, &settings, &q1, None).unwrap();
        assert_eq!(to.status, SolveStatus::Converged);
        let z0 = SVector::<f64, 3>::from_column_slice(from.psi());
        let a = point(&Q0, Wrench::default());
        let b = point(&q1, Wrench::default());
        let out = continuation::<3, 3>(&p, &a, &b, z0, AtFold::Land(no_cold));
        assert!(out.reached && out.snaps == 0);
        assert!(out.r.amax() < settings.bvp_tolerance);
        let psi_b = SVector::<f64, 3>::from_column_slice(to.psi());
        assert!((out.z - psi_b).amax() < 1e-7, "{}", out.z - psi_b);
    }

    #[test]
    fn ramps_a_tip_force_from_the_load_free_solution() {
        let robot = Robot::khadem2020();
        let settings = ModelSettings::default();
        let p = Problem {
            robot: &robot,
            settings: &settings,
            loaded: true,
            cold_landing: true,
        };
        let free = solve(&robot, &settings, &Q0, None).unwrap();
        let w = Wrench::force(nalgebra::Vector3::new(0.05, 0.0, -0.02));
        let mut z0 = SVector::<f64, 5>::zeros();
        z0.as_mut_slice()[..3].copy_from_slice(free.psi());
        let out = continuation::<5, 3>(
            &p,
            &point(&Q0, Wrench::default()),
            &point(&Q0, w),
            z0,
            AtFold::Land(no_cold),
        );
        assert!(out.reached && out.snaps == 0);
        assert!(out.r.amax() < settings.bvp_tolerance);
        // the load bends the robot: the entry moment is no longer zero
        assert!(out.z[3].abs() + out.z[4].abs() > 1e-6, "{}", out.z);
        let loaded = solve(&robot, &settings, &Q0, Some(&w)).unwrap();
        assert!((out.z[0] - loaded.psi[0]).abs() < 1e-7);
        assert!((out.z[3] - loaded.moment0[0]).abs() < 1e-7);
    }
}
