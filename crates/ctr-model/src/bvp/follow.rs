//! Branch following along a joint path ([`follow`]), the step limits that tell a move of the
//! robot from a jump to another configuration ([`PathStep`], [`PATH_STEP`]), and the per-row
//! choice between following and a cold solve ([`follow_or_solve`]).

use nalgebra::{SMatrix, SVector};

use super::continuation::{AtFold, continuation};
use super::newton::{MAX_UNKNOWNS, Point, Problem, newton_monitored, stability_det};
use super::solve::{by_unknowns, check_inputs, cold_dim, finish, solve};
use super::status::{ColdStart, Equilibrium, SolveStatus};
use crate::error::{ModelError, Result};
use crate::ivp::{MAX_JOINTS, Wrench};
use crate::robot::{MAX_TUBES, Robot};
use crate::settings::ModelSettings;

fn follow_dim<const D: usize, const N: usize>(
    p: &Problem,
    from: &Equilibrium,
    to: &Point,
    land: bool,
    cache: Option<&mut FollowCache>,
) -> Equilibrium {
    let n = p.n();
    let a = Point {
        q: from.q,
        wrench: from.wrench,
    };
    let mut z0 = SVector::<f64, D>::zeros();
    for i in 0..n {
        z0[i] = from.psi[i];
    }
    if p.loaded {
        z0[n] = from.moment0[0];
        z0[n + 1] = from.moment0[1];
    }
    let jac0 = cache
        .as_deref()
        .and_then(|c| c.jacobian::<D>(from, p.loaded));
    let (e, jac) = match one_step::<D, N>(p, from, to, &z0, jac0.as_ref()) {
        Some(done) => done,
        None => {
            let at_fold = if land {
                AtFold::Land(cold_dim::<D, N>)
            } else {
                AtFold::Stop
            };
            let out = continuation::<D, N>(p, &a, to, z0, at_fold);
            let status = match (out.reached, out.snaps) {
                (false, _) => SolveStatus::NotConverged,
                (true, 0) => SolveStatus::Converged,
                _ => SolveStatus::Snapped,
            };
            let e = finish::<D, N>(
                p,
                to,
                &out.z,
                &out.r,
                &out.jac,
                (status, ColdStart::Continuation, out.iterations, out.snaps),
                None,
            );
            (e, out.jac)
        }
    };
    if let Some(c) = cache {
        c.store(&e, p.loaded, &jac);
    }
    e
}

/// What [`follow_cached`] keeps of the last equilibrium it returned: the Jacobian of the BVP's
/// residuals with respect to the unknowns there. The next follow from that equilibrium takes
/// its first Newton step with it and the residual alone, instead of integrating the
/// derivatives at the start (a robot's next sample: two integrations with derivatives instead
/// of three). It is used only when the `from` given is exactly the equilibrium it was kept for
/// (joints, base torsions, entry moment, wrench), and is refreshed by every call; a new cache
/// (`FollowCache::default()`) is empty. Fixed size, no allocation.
#[derive(Debug, Clone, Copy, Default)]
pub struct FollowCache {
    kept: Option<Kept>,
}

#[derive(Debug, Clone, Copy)]
struct Kept {
    n: usize,
    loaded: bool,
    q: [f64; MAX_JOINTS],
    psi: [f64; MAX_TUBES],
    moment0: [f64; 2],
    wrench: Wrench,
    /// Row-major, `D x D` used.
    jac: [f64; MAX_UNKNOWNS * MAX_UNKNOWNS],
}

impl FollowCache {
    /// Empties the cache (the next follow starts as [`follow`] does).
    pub fn clear(&mut self) {
        self.kept = None;
    }

    fn store<const D: usize>(&mut self, e: &Equilibrium, loaded: bool, jac: &SMatrix<f64, D, D>) {
        if !e.status.is_solution() || !jac.iter().all(|v| v.is_finite()) {
            self.kept = None;
            return;
        }
        let mut m = [0.0; MAX_UNKNOWNS * MAX_UNKNOWNS];
        for i in 0..D {
            for j in 0..D {
                m[i * D + j] = jac[(i, j)];
            }
        }
        self.kept = Some(Kept {
            n: e.n,
            loaded,
            q: e.q,
            psi: e.psi,
            moment0: e.moment0,
            wrench: e.wrench,
            jac: m,
        });
    }

    /// The kept Jacobian, if it was kept for exactly `from` (and the same formulation).
    fn jacobian<const D: usize>(
        &self,
        from: &Equilibrium,
        loaded: bool,
    ) -> Option<SMatrix<f64, D, D>> {
        let k = self.kept.as_ref()?;
        let same = k.n == from.n
            && k.loaded == loaded
            && k.q == from.q
            && k.psi == from.psi
            && k.moment0 == from.moment0
            && k.wrench == from.wrench;
        same.then(|| SMatrix::<f64, D, D>::from_fn(|i, j| k.jac[i * D + j]))
    }
}

/// Newton iterations the one-step path of [`follow`] may take (as a continuation step's
/// corrector).
const ONE_STEP_ITERATIONS: usize = 8;

/// The short path of [`follow`]: Newton at `to` straight from the solution `z0` of `from`,
/// monitored (it stops as soon as its steps stop contracting) and tethered to `z0`. Taken only
/// when it converges, the unknowns move at most `max_continuation_step * max_continuation_move`
/// end to end (half of what one continuation step may move by default, so the branch is far
/// from a fold, where it moves fast) and the stability determinant keeps the sign of `from`'s.
/// Otherwise `None`, and the caller follows the path by continuation. A robot's next sample
/// (a control step, an environment step) costs one corrector instead of the continuation's
/// re-check of `from`, two steps and their tangents.
fn one_step<const D: usize, const N: usize>(
    p: &Problem,
    from: &Equilibrium,
    to: &Point,
    z0: &SVector<f64, D>,
    jac0: Option<&SMatrix<f64, D, D>>,
) -> Option<(Equilibrium, SMatrix<f64, D, D>)> {
    let st = p.settings;
    let det0 = from.stability.det;
    // the sign of `from`'s determinant is that of the unknowns' problem only if it was made
    // with (or without) a load like this one
    if !from.status.is_solution() || from.loaded() != p.loaded || !det0.is_finite() || det0 == 0.0 {
        return None;
    }
    let reach = st.max_continuation_step * st.max_continuation_move;
    let out = newton_monitored::<D, N>(
        p,
        to,
        *z0,
        ONE_STEP_ITERATIONS,
        st.bvp_tolerance,
        true,
        Some((z0, reach)),
        jac0,
    );
    let ok = out.converged
        && (out.z - z0).amax() <= reach
        && stability_det(&out.jac, p.n(), p.loaded).signum() == det0.signum();
    ok.then(|| {
        let e = finish::<D, N>(
            p,
            to,
            &out.z,
            &out.r,
            &out.jac,
            (
                SolveStatus::Converged,
                ColdStart::Continuation,
                out.iterations,
                0,
            ),
            out.tip.as_ref(),
        );
        (e, out.jac)
    })
}

/// Branch following: moves the equilibrium `from` along the straight joint (and wrench) path
/// to `q_new`, by continuation with adaptive steps (a path short enough for the branch to move
/// little, such as a robot's next sample, in a single corrector step). When the branch ends on
/// the way (a fold: the stability matrix becomes singular), the robot snaps: the returned
/// solution is the stable equilibrium it jumps to, with status [`SolveStatus::Snapped`] and the
/// count in [`Equilibrium::snaps`]. This makes a simulated robot path-dependent like the real one.
/// Does not allocate.
///
/// # Errors
/// Invalid `q_new` or wrench, or `from` made for a robot with another number of tubes.
pub fn follow(
    robot: &Robot,
    settings: &ModelSettings,
    from: &Equilibrium,
    q_new: &[f64],
    wrench: Option<&Wrench>,
) -> Result<Equilibrium> {
    follow_with(robot, settings, from, q_new, wrench, true, None)
}

/// As [`follow`], keeping what the next follow from the result can reuse in `cache` (see
/// [`FollowCache`]): for a robot followed sample after sample (a simulated plant, an
/// environment), where every call starts from the previous call's result. The result is the
/// one [`follow`] gives, to within the solver's tolerance.
///
/// # Errors
/// As [`follow`].
pub fn follow_cached(
    robot: &Robot,
    settings: &ModelSettings,
    from: &Equilibrium,
    q_new: &[f64],
    wrench: Option<&Wrench>,
    cache: &mut FollowCache,
) -> Result<Equilibrium> {
    follow_with(robot, settings, from, q_new, wrench, true, Some(cache))
}

/// As [`follow`], but a path that meets a fold is not followed past it: `Ok(None)` there,
/// without searching the branch the robot would snap to (most of a snapping follow's cost).
/// Otherwise what [`follow`] returns (its status `NotConverged` when the branch was lost for
/// another reason). For samplers that only keep configurations reached without a snap (an
/// environment's goals, reachability maps). Does not allocate.
///
/// # Errors
/// As [`follow`].
pub fn follow_without_snap(
    robot: &Robot,
    settings: &ModelSettings,
    from: &Equilibrium,
    q_new: &[f64],
    wrench: Option<&Wrench>,
) -> Result<Option<Equilibrium>> {
    let e = follow_with(robot, settings, from, q_new, wrench, false, None)?;
    Ok((e.snaps == 0).then_some(e))
}

fn follow_with(
    robot: &Robot,
    settings: &ModelSettings,
    from: &Equilibrium,
    q_new: &[f64],
    wrench: Option<&Wrench>,
    land: bool,
    cache: Option<&mut FollowCache>,
) -> Result<Equilibrium> {
    let n = robot.n_tubes();
    if from.n != n {
        return Err(ModelError::Dimension {
            argument: "from.psi",
            expected: n,
            actual: from.n,
        });
    }
    let to = check_inputs(robot, q_new, wrench)?;
    let loaded = from.loaded() || !to.wrench.is_zero();
    let p = Problem {
        robot,
        settings,
        loaded,
        cold_landing: true,
    };
    Ok(by_unknowns!(
        n, loaded, follow_dim, &p, from, &to, land, cache
    ))
}

/// The largest change from one row of a joint path to the next that [`follow_or_solve`] follows
/// as a move of the robot. A row that changes more is not the next point of the same motion
/// (a random sample, the start of another path): following the straight line to it would cost
/// more than a cold solve (which turns the tubes at most half a turn from the aligned
/// configuration) and would report snaps of a motion nobody made, so it is solved cold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathStep {
    /// Largest change of any tube translation (m).
    pub translation_m: f64,
    /// Largest change of any tube rotation (rad).
    pub rotation_rad: f64,
    /// Largest change of the tip force, 2-norm (N).
    pub force_n: f64,
    /// Largest change of the tip moment, 2-norm (N m).
    pub moment_nm: f64,
}

/// The limits [`follow_or_solve`] uses: 20 mm, 1 rad, 0.25 N, 0.01 N m. A robot moving at a
/// lab's rates (10-30 mm/s, 1-3 rad/s) changes far less between two samples of a path written at
/// 10 Hz or faster; uniform random configurations of the Table I robot differ by more in all
/// but a few in 10 000 pairs.
pub const PATH_STEP: PathStep = PathStep {
    translation_m: 0.02,
    rotation_rad: 1.0,
    force_n: 0.25,
    moment_nm: 0.01,
};

impl PathStep {
    /// True when the move from `(from_q, from_wrench)` to `(to_q, to_wrench)` is within every
    /// limit (joints `[beta_1..beta_N, theta_1..theta_N]` of the same length; a missing wrench
    /// is zero). Joints of different lengths, or values that are not finite, are not a step.
    pub fn contains(
        &self,
        from_q: &[f64],
        from_wrench: Option<&Wrench>,
        to_q: &[f64],
        to_wrench: Option<&Wrench>,
    ) -> bool {
        if from_q.len() != to_q.len() || !from_q.len().is_multiple_of(2) {
            return false;
        }
        let n = from_q.len() / 2;
        let joints = from_q.iter().zip(to_q).enumerate().all(|(i, (a, b))| {
            let limit = if i < n {
                self.translation_m
            } else {
                self.rotation_rad
            };
            (b - a).abs() <= limit
        });
        let zero = Wrench::default();
        let (wa, wb) = (from_wrench.unwrap_or(&zero), to_wrench.unwrap_or(&zero));
        joints
            && (wb.force - wa.force).norm() <= self.force_n
            && (wb.moment - wa.moment).norm() <= self.moment_nm
    }
}

/// One step along a joint path: [`follow`] from `prev` when it is a solution and `q_new` (with
/// `wrench`) is within [`PATH_STEP`] of it; a cold [`solve`] otherwise (no previous point, the
/// previous solve failed so there is no branch to follow, or the row is not the next point of
/// the same motion). [`Equilibrium::start`] says which was done. What the path commands
/// (`ctr-control fk`, Python's `Robot.follow`) do per row; a row solved cold never depends on
/// the rows before it, so a path can be cut there and its pieces solved in parallel.
///
/// # Errors
/// As [`follow`] and [`solve`].
pub fn follow_or_solve(
    robot: &Robot,
    settings: &ModelSettings,
    prev: Option<&Equilibrium>,
    q_new: &[f64],
    wrench: Option<&Wrench>,
) -> Result<Equilibrium> {
    match prev {
        Some(p)
            if p.status.is_solution()
                && PATH_STEP.contains(p.q(), Some(&p.wrench), q_new, wrench) =>
        {
            follow(robot, settings, p, q_new, wrench)
        }
        _ => solve(robot, settings, q_new, wrench),
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;

    const Q0: [f64; 6] = [-0.25, -0.2, -0.1, 0.3, -0.5, 1.0];

    #[test]
    fn path_step_limits_are_inclusive_and_per_kind() {
        let s = PATH_STEP;
        let q = [0.0, 0.0];
        assert!(s.contains(&q, None, &q, None));
        // one tube: index 0 is a translation, index 1 a rotation
        assert!(s.contains(&q, None, &[0.02, 0.0], None));
        assert!(!s.contains(&q, None, &[0.0201, 0.0], None));
        assert!(s.contains(&q, None, &[0.0, -1.0], None));
        assert!(!s.contains(&q, None, &[0.0, 1.001], None));
        assert!(!s.contains(&q, None, &[0.5, 0.0], None));
        assert!(s.contains(&q, None, &[0.0, 0.5], None));
        // joints that are not a step
        assert!(!s.contains(&q, None, &[0.0, 0.0, 0.0, 0.0], None));
        assert!(!s.contains(&[0.0; 3], None, &[0.0; 3], None));
        assert!(!s.contains(&q, None, &[f64::NAN, 0.0], None));
        // wrenches: a missing one is zero
        let zero = Wrench::default();
        assert!(s.contains(&q, Some(&zero), &q, None));
        let f = |x| Wrench::force(Vector3::new(0.0, x, 0.0));
        assert!(s.contains(&q, None, &q, Some(&f(0.25))));
        assert!(!s.contains(&q, None, &q, Some(&f(0.26))));
        assert!(s.contains(&q, Some(&f(1.0)), &q, Some(&f(1.2))));
        let mut m = Wrench::default();
        m.moment.x = 0.011;
        assert!(!s.contains(&q, Some(&m), &q, None));
        m.moment.x = 0.01;
        assert!(s.contains(&q, Some(&m), &q, None));
    }

    #[test]
    fn follow_moves_a_solution_along_a_short_path() {
        let robot = Robot::khadem2020();
        let s = ModelSettings::default();
        let from = solve(&robot, &s, &Q0, None).unwrap();
        let mut q1 = Q0;
        q1[4] += 0.2;
        q1[0] -= 0.005;
        let e = follow(&robot, &s, &from, &q1, None).unwrap();
        assert_eq!(e.status, SolveStatus::Converged);
        assert_eq!((e.start, e.snaps), (ColdStart::Continuation, 0));
        assert_eq!(e.q(), &q1);
        assert!(e.residual_norm < s.bvp_tolerance && e.stability.is_stable());
        let cold = solve(&robot, &s, &q1, None).unwrap();
        assert!((e.tip.position - cold.tip.position).amax() < 1e-9);
        // an equilibrium of another robot
        let mut other = from;
        other.n = 2;
        assert!(matches!(
            follow(&robot, &s, &other, &q1, None),
            Err(ModelError::Dimension {
                argument: "from.psi",
                ..
            })
        ));
    }

    #[test]
    fn follow_or_solve_follows_only_steps_from_a_solution() {
        let robot = Robot::khadem2020();
        let s = ModelSettings::default();
        let first = follow_or_solve(&robot, &s, None, &Q0, None).unwrap();
        assert_ne!(first.start, ColdStart::Continuation);
        let mut near = Q0;
        near[5] += 0.1;
        let next = follow_or_solve(&robot, &s, Some(&first), &near, None).unwrap();
        assert_eq!(next.start, ColdStart::Continuation);
        let mut far = Q0;
        far[5] += 1.5;
        let jump = follow_or_solve(&robot, &s, Some(&first), &far, None).unwrap();
        assert_ne!(jump.start, ColdStart::Continuation);
        let mut failed = first;
        failed.status = SolveStatus::NotConverged;
        let again = follow_or_solve(&robot, &s, Some(&failed), &near, None).unwrap();
        assert_ne!(again.start, ColdStart::Continuation);
    }
    #[test]
    fn follow_cached_gives_follows_results_and_keeps_the_jacobian_of_its_last_result() {
        let robot = Robot::khadem2020();
        let s = ModelSettings::default();
        let start = solve(&robot, &s, &Q0, None).unwrap();
        let (mut plain, mut cached) = (start, start);
        let mut cache = FollowCache::default();
        let mut q = Q0;
        let p = Problem {
            robot: &robot,
            settings: &s,
            loaded: false,
            cold_landing: true,
        };
        for k in 0..40 {
            // a walk at a robot's rates: turns of up to 0.2 rad, moves of up to 1 mm
            let sign = if k % 2 == 0 { 1.0 } else { -0.6 };
            q[3 + k % 3] += 0.2 * sign;
            q[k % 3] += 0.001 * sign;
            plain = follow(&robot, &s, &plain, &q, None).unwrap();
            cached = follow_cached(&robot, &s, &cached, &q, None, &mut cache).unwrap();
            assert_eq!(
                (cached.status, cached.snaps),
                (plain.status, plain.snaps),
                "step {k}"
            );
            assert!(cached.residual_norm < s.bvp_tolerance);
            assert!(
                (cached.tip.position - plain.tip.position).amax() < 1e-9,
                "step {k}"
            );
            let rel =
                (cached.stability.det - plain.stability.det).abs() / plain.stability.det.abs();
            assert!(rel < 1e-4, "step {k}: stability det off by {rel:e}");
            // what is kept is the Jacobian at the result (of the iterate just before a final
            // step: within 1e-4 of it)
            let kept = cache
                .jacobian::<3>(&cached, false)
                .expect("kept for the result");
            let pt = check_inputs(&robot, &q, None).unwrap();
            let z = SVector::<f64, 3>::from_column_slice(cached.psi());
            let (_, exact) = p.eval::<3, 3>(&pt, &z);
            let err = (kept - exact).amax() / exact.amax();
            assert!(err < 1e-4, "step {k}: kept Jacobian off by {err:e}");
        }
        // kept for that equilibrium only: not for another one, nor for the loaded formulation
        assert!(cache.jacobian::<3>(&start, false).is_none());
        assert!(cache.jacobian::<3>(&cached, true).is_none());
        let mut moved = cached;
        moved.psi[0] += 1e-12;
        assert!(cache.jacobian::<3>(&moved, false).is_none());
        // from another equilibrium the cache is not used, and is refreshed
        let e = follow_cached(&robot, &s, &start, &Q0, None, &mut cache).unwrap();
        assert!((e.tip.position - start.tip.position).amax() < 1e-9);
        assert!(cache.jacobian::<3>(&e, false).is_some());
        cache.clear();
        assert!(cache.jacobian::<3>(&e, false).is_none());
    }
}
