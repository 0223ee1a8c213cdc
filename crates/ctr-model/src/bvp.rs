//! The boundary value problem: for joints `q` (and an optional tip wrench), find the base
//! torsions `psi` that satisfy the distal boundary conditions; follow a solution branch along a
//! joint path and report snaps; derivatives at a solution (tip Jacobian, compliance).
//!
//! ## Unknowns and residuals
//! - Load-free: unknowns `psi` (N), residuals `e_i = u_iz(beta_i + L_i)` (N), all in 1/m.
//! - With a tip wrench (Rucker et al. 2010): unknowns `psi` (N) and the internal bending moment
//!   at the entry `m(0)_xy / sum(E I)` (2); residuals `e_2..e_N` and the tip moment balance
//!   `(m(tip) - M) / sum(E I)` in world coordinates (3). With a zero wrench the solution is the
//!   load-free one with `m(0) = 0`.
//!
//! ## Stability
//! Every solution carries [`Stability`]: the determinant and smallest singular value of the
//! Jacobian of the residuals with respect to the unknowns (for a loaded solution, of the
//! load-free block `de/dpsi` with the moment unknowns eliminated: the Schur complement).
//! It is positive on the stable branch that contains the aligned, untwisted configuration and
//! changes sign at a fold, where the branch ends and the robot snaps.

use std::f64::consts::PI;

use nalgebra::{SMatrix, SVector};

use crate::error::{ModelError, Result};
use crate::ivp::{IvpSolution, MAX_JOINTS, Wrench, controls, solution_of};
use crate::kinematics::{Dual, Inputs, Mode, Num, Scalar, integrate_n, integrate_torsion};
use crate::robot::{MAX_TUBES, Robot};
use crate::settings::ModelSettings;

/// Largest number of BVP unknowns (N base torsions + 2 moment components).
pub const MAX_UNKNOWNS: usize = MAX_TUBES + 2;

/// Outcome of a solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolveStatus {
    /// The residual is below the tolerance.
    Converged,
    /// The solver stopped (iteration limit, singular Jacobian, or a lost branch) without
    /// reaching the tolerance. The returned values are the last iterate.
    NotConverged,
    /// Converged, but the branch being followed ended on the way (a fold) and the solution
    /// jumped to another stable branch (see [`Equilibrium::snaps`]).
    Snapped,
}

impl SolveStatus {
    /// The lower-case name used in CSV files (`converged`, `not_converged`, `snapped`).
    pub fn as_str(&self) -> &'static str {
        match self {
            SolveStatus::Converged => "converged",
            SolveStatus::NotConverged => "not_converged",
            SolveStatus::Snapped => "snapped",
        }
    }

    /// True for `Converged` and `Snapped` (the solution satisfies the boundary conditions).
    pub fn is_solution(&self) -> bool {
        !matches!(self, SolveStatus::NotConverged)
    }
}

/// How a solution was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColdStart {
    /// Newton from a caller's initial guess.
    Warm,
    /// Continuation in the relative tube rotations from the aligned configuration (where
    /// `psi = 0` is the unique, stable solution) to the requested one.
    ContinuationFromAligned,
    /// As `ContinuationFromAligned`, but turning some tubes the other way round (the first way
    /// met a fold; this way did not, or gave a lower energy).
    AlternativeWinding,
    /// Continuation along a joint path from a previous solution ([`follow`]).
    Continuation,
    /// Newton from one of several initial guesses ([`equilibria`]).
    MultiStart,
}

/// Elastic stability measure of an equilibrium.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stability {
    /// Determinant of `de/dpsi` (dimensionless; for loaded solutions the Schur complement).
    pub det: f64,
    /// Smallest singular value of the same matrix.
    pub min_singular_value: f64,
}

impl Stability {
    /// Signed measure: `sign(det) * min_singular_value`. Positive: stable; near 0: close to a
    /// fold (snap); negative: unstable.
    pub fn measure(&self) -> f64 {
        if self.det.is_nan() {
            f64::NAN
        } else {
            self.det.signum() * self.min_singular_value
        }
    }

    /// True when the measure is positive.
    pub fn is_stable(&self) -> bool {
        self.det > 0.0
    }
}

/// A solution of the BVP (or the last iterate of a failed solve: see `status`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Equilibrium {
    /// Number of tubes.
    pub n: usize,
    /// Joints (2N used).
    pub q: [f64; MAX_JOINTS],
    /// Base torsions (N used, 1/m).
    pub psi: [f64; MAX_TUBES],
    /// Loaded solves: internal bending moment at the entry over `sum(E I)` (1/m); else 0.
    pub moment0: [f64; 2],
    /// The tip wrench the solution is for.
    pub wrench: Wrench,
    /// Outcome.
    pub status: SolveStatus,
    /// How the solution was found.
    pub start: ColdStart,
    /// Max-norm of the residual (1/m).
    pub residual_norm: f64,
    /// Newton iterations spent (all continuation steps together).
    pub iterations: usize,
    /// Snaps met on the way: by [`follow`], folds where the followed branch ended and the robot
    /// jumped (status [`SolveStatus::Snapped`]); by a cold loaded [`solve`], folds the ramp of
    /// the load from zero met (status `Converged`: the solution is a stable equilibrium under
    /// the load, on another branch than the one the unloaded robot's equilibrium continues to).
    /// A cold load-free solve reports 0.
    pub snaps: usize,
    /// Tip pose, distal residuals and elastic energy.
    pub tip: IvpSolution,
    /// Stability measure.
    pub stability: Stability,
}

impl Equilibrium {
    /// Joints (length 2N).
    pub fn q(&self) -> &[f64] {
        &self.q[..2 * self.n]
    }
    /// Base torsions (length N).
    pub fn psi(&self) -> &[f64] {
        &self.psi[..self.n]
    }
    /// True when the wrench is non-zero (the loaded formulation was used).
    pub fn loaded(&self) -> bool {
        !self.wrench.is_zero()
    }
}

// ---------------------------------------------------------------------------------------------
// Residual evaluation

#[derive(Clone, Copy)]
struct Problem<'a> {
    robot: &'a Robot,
    settings: &'a ModelSettings,
    loaded: bool,
    /// May a lost branch be re-found by a cold solve (false inside that cold solve, so that
    /// the search never recurses)?
    cold_landing: bool,
}

/// A point on a path: joints and wrench.
#[derive(Clone, Copy)]
struct Point {
    q: [f64; MAX_JOINTS],
    wrench: Wrench,
}

impl Point {
    fn inputs(&self, n: usize) -> Inputs<f64> {
        let mut x = Inputs::zeros();
        x.beta[..n].copy_from_slice(&self.q[..n]);
        x.theta[..n].copy_from_slice(&self.q[n..2 * n]);
        for k in 0..3 {
            x.force[k] = self.wrench.force[k];
            x.moment[k] = self.wrench.moment[k];
        }
        x
    }
    fn lerp(a: &Point, b: &Point, t: f64, n: usize) -> Point {
        let mut q = a.q;
        for i in 0..2 * n {
            q[i] = a.q[i] + t * (b.q[i] - a.q[i]);
        }
        Point {
            q,
            wrench: Wrench {
                force: a.wrench.force + (b.wrench.force - a.wrench.force) * t,
                moment: a.wrench.moment + (b.wrench.moment - a.wrench.moment) * t,
            },
        }
    }
}

impl Problem<'_> {
    fn n(&self) -> usize {
        self.robot.n_tubes()
    }

    /// The residual (its first `D` entries) from inputs lifted to `E` dual directions.
    fn residual_lifted<const D: usize, const E: usize, const N: usize>(
        &self,
        xd: &Inputs<Dual<E>>,
    ) -> [Dual<E>; D] {
        let n = self.n();
        let c = &self.robot.consts;
        let mut out = [Dual::<E>::from(0.0); D];
        if !self.loaded {
            let y = integrate_torsion::<_, _, N>(c, &controls(self.settings), xd);
            out[..n].copy_from_slice(&y.uz[..n]);
        } else {
            let y = integrate_n::<_, _, N>(
                c,
                &controls(self.settings),
                Mode::LoadedResidual,
                xd,
                None,
                |_, _| {},
            );
            let res = loaded_residual(&y, xd, n, c.kb_total);
            out.copy_from_slice(&res[..D]);
        }
        out
    }

    /// The plain inputs at `pt` with the unknowns `z`.
    fn inputs_at<const D: usize>(&self, pt: &Point, z: &SVector<f64, D>) -> Inputs<f64> {
        let n = self.n();
        let mut x = pt.inputs(n);
        x.psi[..n].copy_from_slice(&z.as_slice()[..n]);
        if self.loaded {
            x.m0 = [z[n], z[n + 1]];
        }
        x
    }

    /// Residual and its Jacobian with respect to the unknowns `z`.
    fn eval<const D: usize, const N: usize>(
        &self,
        pt: &Point,
        z: &SVector<f64, D>,
    ) -> (SVector<f64, D>, SMatrix<f64, D, D>) {
        let n = self.n();
        let x = self.inputs_at(pt, z);
        let m0 = if self.loaded { Some(n) } else { None };
        let xd = x.lift::<D>(n, [None, None, Some(0), m0, None, None]);
        let res = self.residual_lifted::<D, D, N>(&xd);
        let mut r = SVector::<f64, D>::zeros();
        let mut jac = SMatrix::<f64, D, D>::zeros();
        for i in 0..D {
            r[i] = res[i].re;
            jac.set_row(i, &grad(&res[i]).transpose());
        }
        (r, jac)
    }

    /// The derivative of the residual along the straight path `a -> b` (per unit of the path
    /// parameter) at the point `pt` on it, with the unknowns `z` held: one pass with a single dual
    /// direction.
    fn path_derivative<const D: usize, const N: usize>(
        &self,
        pt: &Point,
        z: &SVector<f64, D>,
        a: &Point,
        b: &Point,
    ) -> SVector<f64, D> {
        let n = self.n();
        let x = self.inputs_at(pt, z);
        let mut xd = x.lift::<1>(n, [None; 6]);
        for i in 0..n {
            xd.beta[i].eps[0] = b.q[i] - a.q[i];
            xd.theta[i].eps[0] = b.q[n + i] - a.q[n + i];
        }
        for k in 0..3 {
            xd.force[k].eps[0] = b.wrench.force[k] - a.wrench.force[k];
            xd.moment[k].eps[0] = b.wrench.moment[k] - a.wrench.moment[k];
        }
        let res = self.residual_lifted::<D, 1, N>(&xd);
        SVector::<f64, D>::from_fn(|i, _| res[i].eps[0])
    }
}

fn grad<const D: usize>(x: &Dual<D>) -> SVector<f64, D> {
    SVector::from(x.eps)
}

/// Loaded residuals: `e_2..e_N`, then `(m(tip) - M) / kb_total` (world x, y, z).
pub(crate) fn loaded_residual<C: Num, T: Scalar<C>, const N: usize>(
    y: &crate::kinematics::State<T, N>,
    x: &Inputs<T>,
    n: usize,
    kb_total: C,
) -> [T; MAX_UNKNOWNS] {
    let mut r = [T::from(0.0); MAX_UNKNOWNS];
    r[..(n - 1)].copy_from_slice(&y.uz[1..n]);
    let inv = C::from(1.0) / kb_total;
    for k in 0..3 {
        r[n - 1 + k] = (y.m[k] - x.moment[k]) * inv;
    }
    r
}

// ---------------------------------------------------------------------------------------------
// Small dense linear algebra on a fixed 8 x 8 matrix (the D x D block padded with identity)

type Pad = SMatrix<f64, MAX_UNKNOWNS, MAX_UNKNOWNS>;

fn pad<const D: usize>(m: &SMatrix<f64, D, D>) -> Pad {
    let mut p = Pad::identity();
    for j in 0..D {
        for i in 0..D {
            p[(i, j)] = m[(i, j)];
        }
    }
    p
}

/// Smallest singular value of the leading `d x d` block.
fn sv_min(m: &Pad, d: usize) -> f64 {
    macro_rules! block {
        ($k:literal) => {
            m.fixed_view::<$k, $k>(0, 0)
                .into_owned()
                .singular_values()
                .min()
        };
    }
    match d {
        1 => m[(0, 0)].abs(),
        2 => block!(2),
        3 => block!(3),
        4 => block!(4),
        5 => block!(5),
        6 => block!(6),
        7 => block!(7),
        _ => block!(8),
    }
}

fn lin_solve<const D: usize>(
    m: &SMatrix<f64, D, D>,
    b: &SVector<f64, D>,
) -> Option<SVector<f64, D>> {
    let mut bb = SVector::<f64, MAX_UNKNOWNS>::zeros();
    for i in 0..D {
        bb[i] = b[i];
    }
    let x = pad(m).lu().solve(&bb)?;
    let mut out = SVector::<f64, D>::zeros();
    for i in 0..D {
        out[i] = x[i];
    }
    Some(out)
}

// ---------------------------------------------------------------------------------------------
// Newton and continuation (generic over the number of unknowns D)

struct NewtonOut<const D: usize> {
    z: SVector<f64, D>,
    r: SVector<f64, D>,
    jac: SMatrix<f64, D, D>,
    iterations: usize,
    converged: bool,
}

fn newton<const D: usize, const N: usize>(
    p: &Problem,
    pt: &Point,
    z0: SVector<f64, D>,
    max_iter: usize,
) -> NewtonOut<D> {
    newton_monitored::<D, N>(p, pt, z0, max_iter, p.settings.bvp_tolerance, false, None)
}

/// Damped Newton. With `monitor`, it gives up as soon as the full steps stop contracting
/// (a step longer than half the previous one): the corrector of a continuation must not wander
/// off to another branch. With `tether = (z_a, d)`, it also gives up as soon as an iterate is
/// farther than `d` (max-norm) from `z_a` (a continuation step that moves that far is refused
/// anyway, so its iterations would be wasted).
fn newton_monitored<const D: usize, const N: usize>(
    p: &Problem,
    pt: &Point,
    z0: SVector<f64, D>,
    max_iter: usize,
    tol: f64,
    monitor: bool,
    tether: Option<(&SVector<f64, D>, f64)>,
) -> NewtonOut<D> {
    let mut z = z0;
    let (mut r, mut jac) = p.eval::<D, N>(pt, &z);
    let mut iterations = 0;
    let mut prev_step = f64::INFINITY;
    loop {
        let rn = r.amax();
        if rn < tol {
            return NewtonOut {
                z,
                r,
                jac,
                iterations,
                converged: true,
            };
        }
        if iterations >= max_iter || !rn.is_finite() {
            return NewtonOut {
                z,
                r,
                jac,
                iterations,
                converged: false,
            };
        }
        iterations += 1;
        let Some(mut dz) = lin_solve(&jac, &(-r)) else {
            return NewtonOut {
                z,
                r,
                jac,
                iterations,
                converged: false,
            };
        };
        let step = dz.amax();
        if !step.is_finite() || (monitor && step > 0.5 * prev_step && step > tol) {
            return NewtonOut {
                z,
                r,
                jac,
                iterations,
                converged: false,
            };
        }
        prev_step = step;
        if step > p.settings.max_newton_step {
            dz *= p.settings.max_newton_step / step;
        }
        // backtracking on the 2-norm of the residual
        let r0 = r.norm();
        let mut t = 1.0;
        let mut accepted = false;
        for _ in 0..12 {
            let zt = z + dz * t;
            let (rt, jt) = p.eval::<D, N>(pt, &zt);
            let rtn = rt.norm();
            if rtn.is_finite() && (rtn <= (1.0 - 1e-4 * t) * r0 || rt.amax() < tol) {
                z = zt;
                r = rt;
                jac = jt;
                accepted = true;
                break;
            }
            t *= 0.5;
        }
        let off = tether.is_some_and(|(za, d)| (z - za).amax() > d && r.amax() >= tol);
        if !accepted || off {
            return NewtonOut {
                z,
                r,
                jac,
                iterations,
                converged: false,
            };
        }
    }
}

/// Determinant and smallest singular value of the stability matrix.
fn stability_of<const D: usize>(jac: &SMatrix<f64, D, D>, n: usize, loaded: bool) -> Stability {
    if !loaded {
        let m = pad(jac);
        return Stability {
            det: m.determinant(),
            min_singular_value: sv_min(&m, D),
        };
    }
    // Loaded: rows [e_2..e_N, m_x, m_y, m_z], columns [psi_1..psi_N, m0x, m0y]. Eliminate the
    // two moment unknowns with the moment rows x, y: the Schur complement is the N x N torsional
    // block (rows e_2..e_N, m_z; columns psi).
    let mut out = Stability {
        det: f64::NAN,
        min_singular_value: f64::NAN,
    };
    // Reorder into a fixed MAX_UNKNOWNS matrix [[A, B], [C, Dm]] with A: N x N (rows e_2..e_N,
    // m_z; cols psi), B: N x 2, C: 2 x N (rows m_x, m_y), Dm: 2 x 2.
    let row_of = |k: usize| if k + 1 < n { k } else { n + 1 }; // k in 0..N: e_{k+2} or m_z
    let mut a = SMatrix::<f64, MAX_TUBES, MAX_TUBES>::identity();
    let mut b = SMatrix::<f64, MAX_TUBES, 2>::zeros();
    let mut cm = SMatrix::<f64, 2, MAX_TUBES>::zeros();
    let mut dm = SMatrix::<f64, 2, 2>::zeros();
    for k in 0..n {
        let row = row_of(k);
        for j in 0..n {
            a[(k, j)] = jac[(row, j)];
        }
        b[(k, 0)] = jac[(row, n)];
        b[(k, 1)] = jac[(row, n + 1)];
    }
    for k in 0..2 {
        for j in 0..n {
            cm[(k, j)] = jac[(n - 1 + k, j)];
        }
        dm[(k, 0)] = jac[(n - 1 + k, n)];
        dm[(k, 1)] = jac[(n - 1 + k, n + 1)];
    }
    if let Some(dinv) = dm.try_inverse() {
        // rows and columns past N of `b` and `cm` are zero, so the padding of `a` stays the
        // identity: det and the smallest singular value are those of the N x N block
        let s = a - b * dinv * cm;
        out.det = s.determinant();
        let mut p = Pad::identity();
        p.fixed_view_mut::<MAX_TUBES, MAX_TUBES>(0, 0).copy_from(&s);
        out.min_singular_value = sv_min(&p, n);
    }
    out
}

/// The stability determinant only (cheap: no SVD). Loaded: `det(J) / det(J_mm)`.
fn stability_det<const D: usize>(jac: &SMatrix<f64, D, D>, n: usize, loaded: bool) -> f64 {
    let det = pad(jac).determinant();
    if !loaded {
        return det;
    }
    let dm = jac[(n - 1, n)] * jac[(n, n + 1)] - jac[(n - 1, n + 1)] * jac[(n, n)];
    det / dm
}

struct ContOut<const D: usize> {
    z: SVector<f64, D>,
    r: SVector<f64, D>,
    jac: SMatrix<f64, D, D>,
    iterations: usize,
    snaps: usize,
    reached: bool,
}

/// Residual (1/m) at which the corrector of an intermediate continuation step stops.
const CORRECTOR_TOLERANCE: f64 = 1e-6;

/// Follows the solution `z0` (at `a`) along the straight path `a -> b`.
fn continuation<const D: usize, const N: usize>(
    p: &Problem,
    a: &Point,
    b: &Point,
    z0: SVector<f64, D>,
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
        };
    }
    let sign0 = stability_det(&jac, n, p.loaded).signum();
    let mut lam = 0.0;
    let mut dl = st.max_continuation_step;
    let mut tangent: Option<SVector<f64, D>> = None;
    let mut snaps = 0;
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
        let lam_land = (lam + 2.0 * st.min_continuation_step).min(1.0);
        let land_pt = Point::lerp(a, b, lam_land, n);
        match land::<D, N>(p, &land_pt, &z, &jac, sign0) {
            Some(l) => {
                iterations += l.iterations;
                snaps += 1;
                z = l.z;
                r = l.r;
                jac = l.jac;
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
        let e = solve_dim::<D, N>(&inner, pt, Start::Cold);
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

// ---------------------------------------------------------------------------------------------
// Public solves

/// Where a solve starts.
#[derive(Debug, Clone, Copy)]
enum Start<'a> {
    Cold,
    Guess(&'a [f64]),
}

fn check_inputs(robot: &Robot, q: &[f64], wrench: Option<&Wrench>) -> Result<Point> {
    robot.check_joints(q)?;
    let w = wrench.copied().unwrap_or_default();
    w.check()?;
    let mut qq = [0.0; MAX_JOINTS];
    qq[..q.len()].copy_from_slice(q);
    Ok(Point { q: qq, wrench: w })
}

fn finish<const D: usize, const N: usize>(
    p: &Problem,
    pt: &Point,
    z: &SVector<f64, D>,
    r: &SVector<f64, D>,
    jac: &SMatrix<f64, D, D>,
    meta: (SolveStatus, ColdStart, usize, usize),
) -> Equilibrium {
    let n = p.n();
    let c = &p.robot.consts;
    let mut x = pt.inputs(n);
    x.psi[..n].copy_from_slice(&z.as_slice()[..n]);
    let mode = if p.loaded {
        x.m0 = [z[n], z[n + 1]];
        Mode::Loaded
    } else {
        Mode::Full
    };
    let y = integrate_n::<_, _, N>(c, &controls(p.settings), mode, &x, None, |_, _| {});
    let mut tip = solution_of(n, &y);
    if p.loaded {
        // e_1 of the loaded problem: tube 1's torsion against the tip moment's twisting part
        let mt = tip.rotation.column(2).dot(&pt.wrench.moment);
        tip.residual[0] = y.uz[0] - mt / c.kt[0];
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
fn cold_free<const D: usize, const N: usize>(
    p: &Problem,
    target: &Point,
) -> (Point, SVector<f64, D>, ContOut<D>, ColdStart) {
    let n = p.n();
    let (aligned, d) = aligned_offsets(p.robot, &target.q);
    let run = |dd: &[f64; MAX_TUBES]| {
        let mut a = *target;
        let mut b = *target;
        for i in 0..n {
            a.q[n + i] = aligned[i];
            b.q[n + i] = aligned[i] + dd[i];
        }
        let out = continuation::<D, N>(p, &a, &b, SVector::zeros());
        (b, out)
    };
    let (b0, first) = run(&d);
    if first.reached && first.snaps == 0 {
        return (b0, first.z, first, ColdStart::ContinuationFromAligned);
    }
    // Alternatives: turn any subset of tubes 2..N the other way round.
    let mut best = (b0, first, ColdStart::ContinuationFromAligned);
    let combos = 1usize << (n - 1);
    for mask in 1..combos.min(8) {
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
        let (b, out) = run(&dd);
        let better = match (&best.1, &out) {
            (old, new) if !old.reached => new.reached,
            (old, new) => new.reached && (new.snaps < old.snaps),
        };
        if better {
            best = (b, out, ColdStart::AlternativeWinding);
            if best.1.snaps == 0 {
                break;
            }
        }
    }
    let (b, out, how) = best;
    (b, out.z, out, how)
}

fn solve_dim<const D: usize, const N: usize>(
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
            let out = continuation::<D, N>(p, &unloaded, target, z0);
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
            )
        }
    }
}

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

fn follow_dim<const D: usize, const N: usize>(
    p: &Problem,
    from: &Equilibrium,
    to: &Point,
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
    let out = continuation::<D, N>(p, &a, to, z0);
    let status = match (out.reached, out.snaps) {
        (false, _) => SolveStatus::NotConverged,
        (true, 0) => SolveStatus::Converged,
        _ => SolveStatus::Snapped,
    };
    finish::<D, N>(
        p,
        to,
        &out.z,
        &out.r,
        &out.jac,
        (status, ColdStart::Continuation, out.iterations, out.snaps),
    )
}

/// Branch following: moves the equilibrium `from` along the straight joint (and wrench) path
/// to `q_new`, by continuation with adaptive steps. When the branch ends on the way (a fold:
/// the stability matrix becomes singular), the robot snaps: the returned solution is the stable
/// equilibrium it jumps to, with status [`SolveStatus::Snapped`] and the count in
/// [`Equilibrium::snaps`]. This makes a simulated robot path-dependent like the real one.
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
    Ok(by_unknowns!(n, loaded, follow_dim, &p, from, &to))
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
/// As [`solve`].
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

// ---------------------------------------------------------------------------------------------
// Derivatives at a solution

fn jac_free<const D: usize, const N: usize>(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &Equilibrium,
) -> SMatrix<f64, 3, MAX_JOINTS> {
    // D = 3N: directions [beta, theta, psi]
    let n = robot.n_tubes();
    let mut x = Point {
        q: eq.q,
        wrench: Wrench::default(),
    }
    .inputs(n);
    x.psi[..n].copy_from_slice(eq.psi());
    let xd = x.lift::<D>(n, [Some(0), Some(n), Some(2 * n), None, None, None]);
    let y = integrate_n::<_, _, N>(
        &robot.consts,
        &controls(settings),
        Mode::Full,
        &xd,
        None,
        |_, _| {},
    );
    let mut de_dq = SMatrix::<f64, MAX_TUBES, MAX_JOINTS>::zeros();
    let mut de_dpsi = SMatrix::<f64, MAX_TUBES, MAX_TUBES>::identity();
    let mut dt_dq = SMatrix::<f64, 3, MAX_JOINTS>::zeros();
    let mut dt_dpsi = SMatrix::<f64, 3, MAX_TUBES>::zeros();
    for i in 0..n {
        let g = grad(&y.uz[i]);
        for j in 0..2 * n {
            de_dq[(i, j)] = g[j];
        }
        for j in 0..n {
            de_dpsi[(i, j)] = g[2 * n + j];
        }
    }
    for k in 0..3 {
        let g = grad(&y.p[k]);
        for j in 0..2 * n {
            dt_dq[(k, j)] = g[j];
        }
        for j in 0..n {
            dt_dpsi[(k, j)] = g[2 * n + j];
        }
    }
    match de_dpsi.lu().solve(&de_dq) {
        Some(dpsi_dq) => dt_dq - dt_dpsi * dpsi_dq,
        None => SMatrix::from_element(f64::NAN),
    }
}

/// Directions for loaded derivatives: `[q (2N), z (N+2), force (3)]`, D = 3N + 5; or without
/// the force directions (D = 3N + 2: the tip Jacobian alone, the compliance is then NaN).
fn jac_loaded<const D: usize, const N: usize>(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &Equilibrium,
) -> (SMatrix<f64, 3, MAX_JOINTS>, SMatrix<f64, 3, 3>) {
    let n = robot.n_tubes();
    let with_force = D == 3 * n + 5;
    let nz = n + 2;
    let mut x = Point {
        q: eq.q,
        wrench: eq.wrench,
    }
    .inputs(n);
    x.psi[..n].copy_from_slice(eq.psi());
    x.m0 = eq.moment0;
    let xd = x.lift::<D>(
        n,
        [
            Some(0),
            Some(n),
            Some(2 * n),
            Some(3 * n),
            with_force.then_some(3 * n + 2),
            None,
        ],
    );
    let y = integrate_n::<_, _, N>(
        &robot.consts,
        &controls(settings),
        Mode::Loaded,
        &xd,
        None,
        |_, _| {},
    );
    let res = loaded_residual(&y, &xd, n, robot.consts.kb_total);
    let mut dr_dz = SMatrix::<f64, MAX_UNKNOWNS, MAX_UNKNOWNS>::identity();
    let mut dr_dqf = SMatrix::<f64, MAX_UNKNOWNS, { MAX_JOINTS + 3 }>::zeros();
    let mut dt_dz = SMatrix::<f64, 3, MAX_UNKNOWNS>::zeros();
    let mut dt_dqf = SMatrix::<f64, 3, { MAX_JOINTS + 3 }>::zeros();
    for i in 0..nz {
        let g = grad(&res[i]);
        for j in 0..2 * n {
            dr_dqf[(i, j)] = g[j];
        }
        for j in 0..3 * usize::from(with_force) {
            dr_dqf[(i, MAX_JOINTS + j)] = g[3 * n + 2 + j];
        }
        for j in 0..nz {
            dr_dz[(i, j)] = g[2 * n + j];
        }
    }
    for k in 0..3 {
        let g = grad(&y.p[k]);
        for j in 0..2 * n {
            dt_dqf[(k, j)] = g[j];
        }
        for j in 0..3 * usize::from(with_force) {
            dt_dqf[(k, MAX_JOINTS + j)] = g[3 * n + 2 + j];
        }
        for j in 0..nz {
            dt_dz[(k, j)] = g[2 * n + j];
        }
    }
    match dr_dz.lu().solve(&dr_dqf) {
        Some(dz) => {
            let full = dt_dqf - dt_dz * dz;
            let compliance = if with_force {
                full.fixed_columns::<3>(MAX_JOINTS).into_owned()
            } else {
                SMatrix::from_element(f64::NAN)
            };
            (full.fixed_columns::<MAX_JOINTS>(0).into_owned(), compliance)
        }
        None => (
            SMatrix::from_element(f64::NAN),
            SMatrix::from_element(f64::NAN),
        ),
    }
}

macro_rules! by_3n_plus2 {
    ($n:expr, $f:ident, $($arg:expr),*) => {
        match $n {
            1 => $f::<5, 1>($($arg),*),
            2 => $f::<8, 2>($($arg),*),
            3 => $f::<11, 3>($($arg),*),
            4 => $f::<14, 4>($($arg),*),
            5 => $f::<17, 5>($($arg),*),
            _ => $f::<20, 6>($($arg),*),
        }
    };
}

macro_rules! by_3n_plus5 {
    ($n:expr, $f:ident, $($arg:expr),*) => {
        match $n {
            1 => $f::<8, 1>($($arg),*),
            2 => $f::<11, 2>($($arg),*),
            3 => $f::<14, 3>($($arg),*),
            4 => $f::<17, 4>($($arg),*),
            5 => $f::<20, 5>($($arg),*),
            _ => $f::<23, 6>($($arg),*),
        }
    };
}

fn check_eq(robot: &Robot, eq: &Equilibrium) -> Result<()> {
    let n = robot.n_tubes();
    if eq.n != n {
        return Err(ModelError::Dimension {
            argument: "equilibrium.psi",
            expected: n,
            actual: eq.n,
        });
    }
    robot.check_joints(eq.q())?;
    crate::robot::check_finite("equilibrium.psi", eq.psi())?;
    eq.wrench.check()
}

/// The tip Jacobian `d(tip position)/dq` (3 x 2N used, columns `[beta, theta]`) at an
/// equilibrium, by the implicit function theorem on the boundary conditions:
/// `J = dtip/dq - dtip/dz (dr/dz)^-1 dr/dq`, from one forward-mode pass through the integrator.
/// NaN entries when the equilibrium is exactly at a fold. Does not allocate.
///
/// # Errors
/// An equilibrium for another robot, or with invalid joints.
pub fn tip_jacobian(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &Equilibrium,
) -> Result<SMatrix<f64, 3, MAX_JOINTS>> {
    check_eq(robot, eq)?;
    if eq.loaded() {
        // the tip Jacobian needs no force directions
        return Ok(by_3n_plus2!(robot.n_tubes(), jac_loaded, robot, settings, eq).0);
    }
    Ok(match robot.n_tubes() {
        1 => jac_free::<3, 1>(robot, settings, eq),
        2 => jac_free::<6, 2>(robot, settings, eq),
        3 => jac_free::<9, 3>(robot, settings, eq),
        4 => jac_free::<12, 4>(robot, settings, eq),
        5 => jac_free::<15, 5>(robot, settings, eq),
        _ => jac_free::<18, 6>(robot, settings, eq),
    })
}

/// The compliance matrix `d(tip position)/d(tip force)` (m/N, world frame) at an equilibrium
/// (loaded or not), by the implicit function theorem on the loaded model. Does not allocate.
///
/// # Errors
/// As [`tip_jacobian`].
pub fn compliance(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &Equilibrium,
) -> Result<SMatrix<f64, 3, 3>> {
    check_eq(robot, eq)?;
    Ok(by_3n_plus5!(robot.n_tubes(), jac_loaded, robot, settings, eq).1)
}
