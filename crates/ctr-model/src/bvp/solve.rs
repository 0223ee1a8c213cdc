//! Cold and warm solves at given joints: input checks, the cold load-free solve by continuation
//! from the aligned configuration (with the alternative windings), the cold loaded solve by
//! continuation in the wrench, warm Newton, and the [`Equilibrium`] a solve reports.

use std::f64::consts::PI;

use nalgebra::{SMatrix, SVector};

use super::continuation::{AtFold, ContOut, continuation};
use super::newton::{Point, Problem, newton, stability_of};
use super::status::{ColdStart, Equilibrium, SolveStatus, Stability};
use crate::error::{ModelError, Result};
use crate::integrator::{Mode, integrate_n};
use crate::ivp::{IvpSolution, MAX_JOINTS, Wrench, controls, solution_of};
use crate::robot::{MAX_TUBES, Robot};
use crate::settings::ModelSettings;

/// Where a solve starts.
#[derive(Debug, Clone, Copy)]
pub(super) enum Start<'a> {
    Cold,
    Guess(&'a [f64]),
}

pub(super) fn check_inputs(robot: &Robot, q: &[f64], wrench: Option<&Wrench>) -> Result<Point> {
    robot.check_joints(q)?;
    let w = wrench.copied().unwrap_or_default();
    w.check()?;
    let mut qq = [0.0; MAX_JOINTS];
    qq[..q.len()].copy_from_slice(q);
    Ok(Point { q: qq, wrench: w })
}

pub(super) fn finish<const D: usize, const N: usize>(
    p: &Problem,
    pt: &Point,
    z: &SVector<f64, D>,
    r: &SVector<f64, D>,
    jac: &SMatrix<f64, D, D>,
    meta: (SolveStatus, ColdStart, usize, usize),
    tip: Option<&IvpSolution>,
) -> Equilibrium {
    let n = p.n();
    let c = &p.robot.consts;
    // the tip state at `z`: integrated here unless Newton's last step did (the same bits)
    let mut tip = match tip {
        Some(t) => *t,
        None => {
            let mode = if p.loaded { Mode::Loaded } else { Mode::Full };
            let x = p.inputs_at(pt, z);
            let y = integrate_n::<_, _, N>(c, &controls(p.settings), mode, &x, None, |_, _| {});
            solution_of(n, &y)
        }
    };
    if p.loaded {
        // e_1 of the loaded problem: tube 1's torsion against the tip moment's twisting part
        let mt = tip.rotation.column(2).dot(&pt.wrench.moment);
        tip.residual[0] -= mt / c.kt[0];
    }
    let mut psi = [0.0; MAX_TUBES];
    psi[..n].copy_from_slice(&z.as_slice()[..n]);
    let moment0 = if p.loaded { [z[n], z[n + 1]] } else { [0.0; 2] };
    let (mut status, start, iterations, snaps) = meta;
    // `amax` skips NaN entries: check finiteness first. An iterate that overflowed is no
    // solution, whatever the solver said, and has neither a residual nor a stability.
    let finite = z.iter().chain(r.iter()).all(|v| v.is_finite()) && tip.non_finite().is_none();
    let (residual_norm, stability) = if !finite {
        status = SolveStatus::NotConverged;
        (
            f64::INFINITY,
            Stability {
                det: f64::NAN,
                min_singular_value: f64::NAN,
            },
        )
    } else if status.is_solution() {
        (r.amax(), stability_of(jac, n, p.loaded))
    } else {
        // a failed solve's last iterate may belong to an intermediate point of a continuation:
        // report the residual at the requested joints too (the distal torsions there)
        let at_target = tip.residual().iter().fold(0.0f64, |m, v| m.max(v.abs()));
        (r.amax().max(at_target), stability_of(jac, n, p.loaded))
    };
    Equilibrium {
        n,
        q: pt.q,
        psi,
        moment0,
        wrench: pt.wrench,
        status,
        start,
        residual_norm,
        iterations,
        snaps,
        tip,
        stability,
    }
}

fn wrap_pi(a: f64) -> f64 {
    let mut x = (a + PI).rem_euclid(2.0 * PI) - PI;
    if x <= -PI {
        x += 2.0 * PI;
    }
    x
}

/// Relative rotations `d_i` from the aligned configuration (all precurvatures parallel) to `q`.
fn aligned_offsets(robot: &Robot, q: &[f64]) -> ([f64; MAX_TUBES], [f64; MAX_TUBES]) {
    let n = robot.n_tubes();
    let c = &robot.consts;
    let phi = |i: usize| {
        if c.ux[i] == 0.0 && c.uy[i] == 0.0 {
            0.0
        } else {
            c.uy[i].atan2(c.ux[i])
        }
    };
    let mut aligned = [0.0; MAX_TUBES];
    let mut d = [0.0; MAX_TUBES];
    for i in 0..n {
        aligned[i] = q[n] + phi(0) - phi(i);
        d[i] = if i == 0 {
            0.0
        } else {
            wrap_pi(q[n + i] - aligned[i])
        };
    }
    (aligned, d)
}

/// Load-free cold solve by continuation from the aligned configuration; tries the other
/// winding of each tube when the first way meets a fold.
///
/// First every winding is followed only up to its first fold ([`AtFold::Stop`]): the first one
/// that reaches `target` without a snap is the answer, the one the landing search below would
/// pick too, without searching the branches past the folds of the ones before it (a landing
/// costs about ten times a clean solve: 9 % of random rows of the Table I robot took 1.7 ms
/// against 0.11 ms). Only when every winding meets a fold are they followed through their
/// snaps, and the one with the fewest is taken.
fn cold_free<const D: usize, const N: usize>(
    p: &Problem,
    target: &Point,
) -> (Point, SVector<f64, D>, ContOut<D>, ColdStart) {
    let n = p.n();
    let (aligned, d) = aligned_offsets(p.robot, &target.q);
    let run = |dd: &[f64; MAX_TUBES], at_fold: AtFold| {
        let mut a = *target;
        let mut b = *target;
        for i in 0..n {
            a.q[n + i] = aligned[i];
            b.q[n + i] = aligned[i] + dd[i];
        }
        let out = continuation::<D, N>(p, &a, &b, SVector::zeros(), at_fold);
        (b, out)
    };
    // winding `mask`: any subset of tubes 2..N turned the other way round
    let winding = |mask: usize| {
        let mut dd = d;
        for i in 1..n {
            if mask & (1 << (i - 1)) != 0 {
                dd[i] = if d[i] >= 0.0 {
                    d[i] - 2.0 * PI
                } else {
                    d[i] + 2.0 * PI
                };
            }
        }
        dd
    };
    let how = |mask: usize| {
        if mask == 0 {
            ColdStart::ContinuationFromAligned
        } else {
            ColdStart::AlternativeWinding
        }
    };
    let combos = (1usize << (n - 1)).min(8);
    for mask in 0..combos {
        let (b, out) = run(&winding(mask), AtFold::Stop);
        if out.reached && out.snaps == 0 {
            return (b, out.z, out, how(mask));
        }
    }
    let land = AtFold::Land(cold_dim::<D, N>);
    let (b0, first) = run(&d, land);
    let mut best = (b0, first, ColdStart::ContinuationFromAligned);
    for mask in 1..combos {
        let (b, out) = run(&winding(mask), land);
        let better = match (&best.1, &out) {
            (old, new) if !old.reached => new.reached,
            (old, new) => new.reached && (new.snaps < old.snaps),
        };
        if better {
            best = (b, out, how(mask));
        }
    }
    let (b, out, how) = best;
    (b, out.z, out, how)
}

pub(super) fn solve_dim<const D: usize, const N: usize>(
    p: &Problem,
    target: &Point,
    start: Start,
) -> Equilibrium {
    let n = p.n();
    let st = p.settings;
    match start {
        Start::Guess(g) => {
            let mut z0 = SVector::<f64, D>::zeros();
            for (i, v) in g.iter().enumerate().take(D) {
                z0[i] = *v;
            }
            let out = newton::<D, N>(p, target, z0, st.max_newton_iterations);
            if out.converged {
                return finish::<D, N>(
                    p,
                    target,
                    &out.z,
                    &out.r,
                    &out.jac,
                    (SolveStatus::Converged, ColdStart::Warm, out.iterations, 0),
                    out.tip.as_ref(),
                );
            }
            // fall back to a cold solve, and say so in `start`
            let mut e = solve_dim::<D, N>(p, target, Start::Cold);
            e.iterations += out.iterations;
            e
        }
        Start::Cold if !p.loaded => {
            // the continuation ends at `target` up to whole turns of the tubes, which change
            // nothing: report the solution at the caller's joints
            let (_, z, out, how) = cold_free::<D, N>(p, target);
            let status = match (out.reached, out.snaps) {
                (false, _) => SolveStatus::NotConverged,
                _ => SolveStatus::Converged,
            };
            // a cold solve jumps nowhere: snaps on the way from the aligned state are only how it
            // got here, the solution itself is a stable equilibrium at `target`
            finish::<D, N>(
                p,
                target,
                &z,
                &out.r,
                &out.jac,
                (status, how, out.iterations, 0),
                None,
            )
        }
        Start::Cold => {
            // loaded: the load-free cold solution, then continuation in the wrench 0 -> 1
            let free = Problem {
                loaded: false,
                ..*p
            };
            let mut unloaded = *target;
            unloaded.wrench = Wrench::default();
            let e0 = match n {
                1 => solve_dim::<1, 1>(&free, &unloaded, Start::Cold),
                2 => solve_dim::<2, 2>(&free, &unloaded, Start::Cold),
                3 => solve_dim::<3, 3>(&free, &unloaded, Start::Cold),
                4 => solve_dim::<4, 4>(&free, &unloaded, Start::Cold),
                5 => solve_dim::<5, 5>(&free, &unloaded, Start::Cold),
                _ => solve_dim::<6, 6>(&free, &unloaded, Start::Cold),
            };
            let mut z0 = SVector::<f64, D>::zeros();
            for i in 0..n {
                z0[i] = e0.psi[i];
            }
            let out =
                continuation::<D, N>(p, &unloaded, target, z0, AtFold::Land(cold_dim::<D, N>));
            // As for the load-free cold solve, a fold on the load ramp is how the solve got
            // here, not a jump of the robot (it has no previous state): the answer is a stable
            // equilibrium under the load. `snaps` keeps the count (another branch than the
            // unloaded robot's continues to).
            let status = if out.reached {
                SolveStatus::Converged
            } else {
                SolveStatus::NotConverged
            };
            finish::<D, N>(
                p,
                target,
                &out.z,
                &out.r,
                &out.jac,
                (status, e0.start, e0.iterations + out.iterations, out.snaps),
                out.tip.as_ref(),
            )
        }
    }
}

/// A cold solve: what [`continuation`] falls back on when no Newton start lands past a fold.
pub(super) fn cold_dim<const D: usize, const N: usize>(p: &Problem, pt: &Point) -> Equilibrium {
    solve_dim::<D, N>(p, pt, Start::Cold)
}

/// Calls `$f::<D, N>` for the number of unknowns D of `$n` tubes (load-free or loaded).
macro_rules! by_unknowns {
    ($n:expr, $loaded:expr, $f:ident, $($arg:expr),*) => {
        match ($n, $loaded) {
            (1, false) => $f::<1, 1>($($arg),*),
            (2, false) => $f::<2, 2>($($arg),*),
            (3, false) => $f::<3, 3>($($arg),*),
            (4, false) => $f::<4, 4>($($arg),*),
            (5, false) => $f::<5, 5>($($arg),*),
            (_, false) => $f::<6, 6>($($arg),*),
            (1, true) => $f::<3, 1>($($arg),*),
            (2, true) => $f::<4, 2>($($arg),*),
            (3, true) => $f::<5, 3>($($arg),*),
            (4, true) => $f::<6, 4>($($arg),*),
            (5, true) => $f::<7, 5>($($arg),*),
            (_, true) => $f::<8, 6>($($arg),*),
        }
    };
}
pub(super) use by_unknowns;

/// Cold BVP solve at joints `q` with an optional tip wrench.
///
/// Load-free: continuation in the relative tube rotations from the aligned configuration (the
/// unique stable solution `psi = 0`), so the result is the stable equilibrium connected to it;
/// if that path meets a fold, the other winding of the tubes is tried ([`ColdStart`] says which
/// was used). With a wrench: the load-free solution, then continuation in the wrench.
/// Never panics on bad input; an unsolved BVP is a [`SolveStatus::NotConverged`] value.
/// Does not allocate.
///
/// # Errors
/// Invalid `q` (length, non-finite, kinematic ordering) or a non-finite wrench.
///
/// ```
/// use ctr_model::{Robot, ModelSettings, solve, SolveStatus};
/// let robot = Robot::khadem2020();
/// let q = [-0.25, -0.2, -0.1, 0.3, -0.5, 1.0];
/// let eq = solve(&robot, &ModelSettings::default(), &q, None).unwrap();
/// assert_eq!(eq.status, SolveStatus::Converged);
/// assert!(eq.residual_norm < 1e-9 && eq.stability.is_stable());
/// ```
pub fn solve(
    robot: &Robot,
    settings: &ModelSettings,
    q: &[f64],
    wrench: Option<&Wrench>,
) -> Result<Equilibrium> {
    let pt = check_inputs(robot, q, wrench)?;
    let p = Problem {
        robot,
        settings,
        loaded: !pt.wrench.is_zero(),
        cold_landing: true,
    };
    Ok(by_unknowns!(
        robot.n_tubes(),
        p.loaded,
        solve_dim,
        &p,
        &pt,
        Start::Cold
    ))
}

/// Warm BVP solve: damped Newton from the initial guess `guess` (`psi`, N entries; for a loaded
/// solve optionally followed by the 2 moment unknowns of [`Equilibrium::moment0`]). Falls back to
/// a cold solve when Newton fails ([`Equilibrium::start`] then is not `Warm`). Does not allocate.
///
/// # Errors
/// As [`solve`], and a guess of the wrong length or with non-finite entries.
pub fn solve_from(
    robot: &Robot,
    settings: &ModelSettings,
    q: &[f64],
    guess: &[f64],
    wrench: Option<&Wrench>,
) -> Result<Equilibrium> {
    let pt = check_inputs(robot, q, wrench)?;
    let n = robot.n_tubes();
    let loaded = !pt.wrench.is_zero();
    let ok_len = guess.len() == n || (loaded && guess.len() == n + 2);
    if !ok_len {
        return Err(ModelError::Dimension {
            argument: "guess",
            expected: n,
            actual: guess.len(),
        });
    }
    crate::robot::check_finite("guess", guess)?;
    let p = Problem {
        robot,
        settings,
        loaded,
        cold_landing: true,
    };
    Ok(by_unknowns!(
        n,
        loaded,
        solve_dim,
        &p,
        &pt,
        Start::Guess(guess)
    ))
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::super::newton::tests::problem;
    use super::*;

    const Q0: [f64; 6] = [-0.25, -0.2, -0.1, 0.3, -0.5, 1.0];

    #[test]
    fn wrap_pi_lands_in_the_half_open_range_by_whole_turns() {
        for k in -400..=400 {
            let a = 0.05 * k as f64 + 0.001;
            let w = wrap_pi(a);
            assert!(w > -PI && w <= PI, "{a} -> {w}");
            let turns = (a - w) / (2.0 * PI);
            assert!((turns - turns.round()).abs() < 1e-9, "{a} -> {w}");
            if a > -PI && a <= PI {
                assert!((w - a).abs() < 1e-12, "{a} -> {w}");
            }
        }
        assert_eq!(wrap_pi(PI), PI);
        assert_eq!(wrap_pi(-PI), PI);
        assert_eq!(wrap_pi(0.0), 0.0);
    }

    #[test]
    fn aligned_offsets_vanish_in_the_aligned_configuration() {
        let robot = Robot::khadem2020();
        let (aligned, d) = aligned_offsets(&robot, &Q0);
        assert_eq!(d[0], 0.0);
        for i in 0..3 {
            assert!(d[i].abs() <= PI);
            assert!((wrap_pi(Q0[3 + i] - aligned[i] - d[i])).abs() < 1e-12);
        }
        let mut q = Q0;
        q[3..6].copy_from_slice(&aligned[..3]);
        let (again, d) = aligned_offsets(&robot, &q);
        assert_eq!(again[..3], aligned[..3]);
        assert!(d.iter().all(|v| v.abs() < 1e-12), "{d:?}");
    }

    #[test]
    fn solve_then_solve_from_round_trip() {
        let robot = Robot::khadem2020();
        let s = ModelSettings::default();
        let cold = solve(&robot, &s, &Q0, None).unwrap();
        assert_eq!(cold.status, SolveStatus::Converged);
        assert_ne!(cold.start, ColdStart::Warm);
        assert_eq!(cold.q(), &Q0);
        assert!(cold.residual_norm < s.bvp_tolerance && cold.stability.is_stable());
        let warm = solve_from(&robot, &s, &Q0, cold.psi(), None).unwrap();
        assert_eq!(warm.status, SolveStatus::Converged);
        assert_eq!(warm.start, ColdStart::Warm);
        assert!(warm.iterations <= 2, "{}", warm.iterations);
        for i in 0..3 {
            assert!((warm.psi[i] - cold.psi[i]).abs() < 1e-9);
        }
        assert!((warm.tip.position - cold.tip.position).amax() < 1e-12);
        // loaded: the guess may carry the entry moment too
        let w = Wrench::force(Vector3::new(0.02, 0.01, 0.0));
        let cold = solve(&robot, &s, &Q0, Some(&w)).unwrap();
        assert_eq!(cold.status, SolveStatus::Converged);
        assert!(cold.loaded() && cold.moment0 != [0.0; 2]);
        let guess = [
            cold.psi[0],
            cold.psi[1],
            cold.psi[2],
            cold.moment0[0],
            cold.moment0[1],
        ];
        let warm = solve_from(&robot, &s, &Q0, &guess, Some(&w)).unwrap();
        assert_eq!(warm.start, ColdStart::Warm);
        assert!((warm.moment0[1] - cold.moment0[1]).abs() < 1e-9);
    }

    #[test]
    fn bad_guesses_and_joints_are_errors() {
        let robot = Robot::khadem2020();
        let s = ModelSettings::default();
        match solve_from(&robot, &s, &Q0, &[0.0, 0.0], None) {
            Err(ModelError::Dimension {
                argument: "guess",
                expected: 3,
                actual: 2,
            }) => {}
            other => panic!("{other:?}"),
        }
        // the moment unknowns are only for a loaded solve
        assert!(solve_from(&robot, &s, &Q0, &[0.0; 5], None).is_err());
        assert!(solve_from(&robot, &s, &Q0, &[0.0, f64::NAN, 0.0], None).is_err());
        assert!(solve(&robot, &s, &Q0[..5], None).is_err());
        let bad = Wrench::force(Vector3::new(f64::INFINITY, 0.0, 0.0));
        assert!(solve(&robot, &s, &Q0, Some(&bad)).is_err());
        let pt = check_inputs(&robot, &Q0, None).unwrap();
        assert_eq!(pt.q[..6], Q0);
        assert!(pt.q[6..].iter().all(|v| *v == 0.0) && pt.wrench.is_zero());
    }

    #[test]
    fn finish_reports_an_overflowed_iterate_as_no_solution() {
        let (robot, s) = (Robot::khadem2020(), ModelSettings::default());
        let p = problem(&robot, &s, false);
        let pt = check_inputs(&robot, &Q0, None).unwrap();
        let z = SVector::<f64, 3>::new(f64::NAN, 0.0, 0.0);
        let e = finish::<3, 3>(
            &p,
            &pt,
            &z,
            &SVector::zeros(),
            &SMatrix::identity(),
            (SolveStatus::Converged, ColdStart::Warm, 4, 0),
            None,
        );
        assert_eq!(e.status, SolveStatus::NotConverged);
        assert_eq!(e.residual_norm, f64::INFINITY);
        assert!(e.stability.det.is_nan() && e.stability.min_singular_value.is_nan());
        assert_eq!((e.start, e.iterations), (ColdStart::Warm, 4));
    }

    /// The search that followed every winding through its snaps, in winding order, and took
    /// the first one without a snap (else the one with the fewest): what `cold_free` must
    /// still return.
    fn cold_free_landing_every_winding(
        p: &Problem,
        target: &Point,
    ) -> (Point, SVector<f64, 3>, ContOut<3>, ColdStart) {
        let n = p.n();
        let (aligned, d) = aligned_offsets(p.robot, &target.q);
        let mut best: Option<(Point, ContOut<3>, ColdStart)> = None;
        for mask in 0..(1usize << (n - 1)).min(8) {
            let (mut a, mut b) = (*target, *target);
            for i in 0..n {
                let turn = match (i > 0 && mask & (1 << (i - 1)) != 0, d[i] >= 0.0) {
                    (false, _) => 0.0,
                    (true, true) => -2.0 * PI,
                    (true, false) => 2.0 * PI,
                };
                a.q[n + i] = aligned[i];
                b.q[n + i] = aligned[i] + d[i] + turn;
            }
            let out =
                continuation::<3, 3>(p, &a, &b, SVector::zeros(), AtFold::Land(cold_dim::<3, 3>));
            let how = if mask == 0 {
                ColdStart::ContinuationFromAligned
            } else {
                ColdStart::AlternativeWinding
            };
            let better = match &best {
                None => true,
                Some((_, old, _)) if !old.reached => out.reached,
                Some((_, old, _)) => out.reached && out.snaps < old.snaps,
            };
            if better {
                best = Some((b, out, how));
            }
            if best
                .as_ref()
                .is_some_and(|(_, o, _)| o.reached && o.snaps == 0)
            {
                break;
            }
        }
        let (b, out, how) = best.unwrap();
        (b, out.z, out, how)
    }

    #[test]
    fn cold_free_returns_what_landing_on_every_winding_in_turn_returns() {
        use rand::{Rng, SeedableRng};
        let (robot, s) = (Robot::khadem2020(), ModelSettings::default());
        let p = problem(&robot, &s, false);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut alternative = 0;
        for row in 0..240 {
            let q = crate::sample::random_valid_q(&robot, || rng.random::<f64>()).unwrap();
            let pt = check_inputs(&robot, &q[..6], None).unwrap();
            let (b, z, out, how) = cold_free::<3, 3>(&p, &pt);
            let (b_ref, z_ref, out_ref, how_ref) = cold_free_landing_every_winding(&p, &pt);
            assert_eq!(how, how_ref, "row {row}: {q:?}");
            assert_eq!(b.q, b_ref.q, "row {row}: the winding");
            assert_eq!(z, z_ref, "row {row}: the solution");
            assert_eq!(
                (out.reached, out.snaps, out.iterations),
                (out_ref.reached, out_ref.snaps, out_ref.iterations),
                "row {row}"
            );
            alternative += usize::from(how == ColdStart::AlternativeWinding);
        }
        // the rows the change is about: the aligned winding meets a fold
        assert!(alternative >= 10, "{alternative} rows on another winding");
    }
}
