//! The BVP as a Newton problem: a [`Problem`] evaluates the residuals and their exact Jacobian
//! with respect to the unknowns at a [`Point`] (joints and wrench); damped Newton on it; the
//! small dense linear algebra on the padded `MAX_UNKNOWNS x MAX_UNKNOWNS` matrices; the
//! stability measures of a Jacobian.

use nalgebra::{SMatrix, SVector};

use super::status::Stability;
use crate::integrator::{Dual, Inputs, Mode, Num, Scalar, integrate_n, integrate_torsion};
use crate::ivp::{IvpSolution, MAX_JOINTS, Wrench, controls, solution_of};
use crate::robot::{MAX_TUBES, Robot};
use crate::settings::ModelSettings;

/// Largest number of BVP unknowns (N base torsions + 2 moment components).
pub const MAX_UNKNOWNS: usize = MAX_TUBES + 2;

// ---------------------------------------------------------------------------------------------
// Residual evaluation

#[derive(Clone, Copy)]
pub(super) struct Problem<'a> {
    pub(super) robot: &'a Robot,
    pub(super) settings: &'a ModelSettings,
    pub(super) loaded: bool,
    /// May a lost branch be re-found by a cold solve (false inside that cold solve, so that
    /// the search never recurses)?
    pub(super) cold_landing: bool,
}

/// A point on a path: joints and wrench.
#[derive(Clone, Copy)]
pub(super) struct Point {
    pub(super) q: [f64; MAX_JOINTS],
    pub(super) wrench: Wrench,
}

impl Point {
    pub(super) fn inputs(&self, n: usize) -> Inputs<f64> {
        let mut x = Inputs::zeros();
        x.beta[..n].copy_from_slice(&self.q[..n]);
        x.theta[..n].copy_from_slice(&self.q[n..2 * n]);
        for k in 0..3 {
            x.force[k] = self.wrench.force[k];
            x.moment[k] = self.wrench.moment[k];
        }
        x
    }
    pub(super) fn lerp(a: &Point, b: &Point, t: f64, n: usize) -> Point {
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
    pub(super) fn n(&self) -> usize {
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
    pub(super) fn inputs_at<const D: usize>(&self, pt: &Point, z: &SVector<f64, D>) -> Inputs<f64> {
        let n = self.n();
        let mut x = pt.inputs(n);
        x.psi[..n].copy_from_slice(&z.as_slice()[..n]);
        if self.loaded {
            x.m0 = [z[n], z[n + 1]];
        }
        x
    }

    /// Residual and its Jacobian with respect to the unknowns `z`.
    pub(super) fn eval<const D: usize, const N: usize>(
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

    /// The residual alone at `z`, without derivatives (a fraction of [`Problem::eval`]'s work):
    /// the check of a final Newton step.
    fn residual<const D: usize, const N: usize>(
        &self,
        pt: &Point,
        z: &SVector<f64, D>,
    ) -> SVector<f64, D> {
        let xd = self.inputs_at(pt, z).lift::<0>(self.n(), [None; 6]);
        let res = self.residual_lifted::<D, 0, N>(&xd);
        SVector::<f64, D>::from_fn(|i, _| res[i].re)
    }

    /// The residual at `z` as [`Problem::residual`] (the same bits), and for a loaded problem
    /// the whole tip state of that integration (what [`finish`](super::solve::finish) would
    /// integrate again at a solution).
    fn residual_and_tip<const D: usize, const N: usize>(
        &self,
        pt: &Point,
        z: &SVector<f64, D>,
    ) -> (SVector<f64, D>, Option<IvpSolution>) {
        if !self.loaded {
            return (self.residual::<D, N>(pt, z), None);
        }
        let n = self.n();
        let c = &self.robot.consts;
        let x = self.inputs_at(pt, z);
        let y = integrate_n::<_, _, N>(
            c,
            &controls(self.settings),
            Mode::Loaded,
            &x,
            None,
            |_, _| {},
        );
        let res = loaded_residual(&y, &x, n, c.kb_total);
        (
            SVector::<f64, D>::from_fn(|i, _| res[i]),
            Some(solution_of(n, &y)),
        )
    }

    /// The derivative of the residual along the straight path `a -> b` (per unit of the path
    /// parameter) at the point `pt` on it, with the unknowns `z` held: one pass with a single dual
    /// direction.
    pub(super) fn path_derivative<const D: usize, const N: usize>(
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

pub(super) fn grad<const D: usize>(x: &Dual<D>) -> SVector<f64, D> {
    SVector::from(x.eps)
}

/// Loaded residuals: `e_2..e_N`, then `(m(tip) - M) / kb_total` (world x, y, z).
pub(crate) fn loaded_residual<C: Num, T: Scalar<C>, const N: usize>(
    y: &crate::integrator::State<T, N>,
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

pub(super) fn pad<const D: usize>(m: &SMatrix<f64, D, D>) -> Pad {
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

/// Runs `$body` with `$k` bound to the literal equal to `$d` (a const generic up to
/// [`MAX_UNKNOWNS`]), so that nalgebra's decompositions, which need a concrete size, run on the
/// `D x D` matrix itself. `$d` is known at compile time: the other arms are removed.
macro_rules! at_size {
    ($d:expr, $body:ident) => {
        match $d {
            1 => $body!(1),
            2 => $body!(2),
            3 => $body!(3),
            4 => $body!(4),
            5 => $body!(5),
            6 => $body!(6),
            7 => $body!(7),
            _ => $body!(8),
        }
    };
}

/// Solves `m x = b` by LU with partial pivoting on the `D x D` matrix (`None` when singular).
/// The same pivots and operations as on the matrix padded to `MAX_UNKNOWNS` with the identity
/// (whose extra rows and columns are zero in the block's), at a fraction of the cost.
pub(super) fn lin_solve<const D: usize>(
    m: &SMatrix<f64, D, D>,
    b: &SVector<f64, D>,
) -> Option<SVector<f64, D>> {
    macro_rules! solve {
        ($k:literal) => {{
            let mk = SMatrix::<f64, $k, $k>::from_fn(|i, j| m[(i, j)]);
            let bk = SVector::<f64, $k>::from_fn(|i, _| b[i]);
            let x = mk.lu().solve(&bk)?;
            Some(SVector::<f64, D>::from_fn(|i, _| x[i]))
        }};
    }
    at_size!(D, solve)
}

/// The determinant of `m` as the product of its LU factors' pivots (for every size: the
/// closed forms nalgebra uses up to 3 x 3 round differently, and the sign of a stability
/// determinant near zero must not depend on the size).
fn lu_determinant<const D: usize>(m: &SMatrix<f64, D, D>) -> f64 {
    macro_rules! det {
        ($k:literal) => {
            SMatrix::<f64, $k, $k>::from_fn(|i, j| m[(i, j)])
                .lu()
                .determinant()
        };
    }
    at_size!(D, det)
}

// ---------------------------------------------------------------------------------------------
// Newton (generic over the number of unknowns D)

pub(super) struct NewtonOut<const D: usize> {
    pub(super) z: SVector<f64, D>,
    pub(super) r: SVector<f64, D>,
    pub(super) jac: SMatrix<f64, D, D>,
    pub(super) iterations: usize,
    pub(super) converged: bool,
    /// The tip state at `z` when the solve ended on a loaded final step (which integrated it).
    pub(super) tip: Option<IvpSolution>,
}

pub(super) fn newton<const D: usize, const N: usize>(
    p: &Problem,
    pt: &Point,
    z0: SVector<f64, D>,
    max_iter: usize,
) -> NewtonOut<D> {
    newton_monitored::<D, N>(
        p,
        pt,
        z0,
        max_iter,
        p.settings.bvp_tolerance,
        false,
        None,
        None,
    )
}

/// Largest Newton step (max-norm of the unknowns, rad or the moment's scaled units) whose
/// iterate is taken as the solution on the residual alone, with the Jacobian of the point it
/// started from (see [`final_step`]): the Jacobian is then that of the solution to about this
/// much, far below what its determinant's sign or a tangent needs.
const FINAL_STEP_MAX: f64 = 1e-4;

/// Is the Newton step from an iterate with residual `rn` (max-norm; the previous iterate's was
/// `prev`, infinite at the first), of length `step`, the last one? Close to a solution Newton
/// converges quadratically, `r' ~ C r^2`, with `C ~ rn / prev^2` measured on the last two
/// iterates: when that predicts at most the tolerance and the step is at most
/// [`FINAL_STEP_MAX`], the step's iterate is checked with the residual alone instead of the
/// residual and its Jacobian (about a fifth of the work for three unknowns: the derivatives'
/// share is saved on the last iteration of nearly every solve; a wrong prediction costs that
/// fifth, and Newton goes on as before). At the first iterate, with no contraction measured
/// yet, only a residual within 100 tolerances qualifies.
fn final_step(rn: f64, prev: f64, step: f64, tol: f64) -> bool {
    if step > FINAL_STEP_MAX {
        return false;
    }
    if prev.is_finite() {
        rn * rn * rn <= tol * prev * prev
    } else {
        rn <= 100.0 * tol
    }
}

/// Damped Newton. With `monitor`, it gives up as soon as the full steps stop contracting
/// (a step longer than half the previous one): the corrector of a continuation must not wander
/// off to another branch. With `tether = (z_a, d)`, it also gives up as soon as an iterate is
/// farther than `d` (max-norm) from `z_a` (a continuation step that moves that far is refused
/// anyway, so its iterations would be wasted). With `jac0`, the first step is taken with that
/// Jacobian (of a nearby point: the previous solution of a path) and the residual alone at
/// `z0`, instead of integrating the derivatives there. The returned Jacobian is that of the
/// last iterate whose derivatives were integrated: the solution's own, or, when the last step
/// was a [`final_step`], of the iterate just before it.
#[allow(clippy::too_many_arguments)]
pub(super) fn newton_monitored<const D: usize, const N: usize>(
    p: &Problem,
    pt: &Point,
    z0: SVector<f64, D>,
    max_iter: usize,
    tol: f64,
    monitor: bool,
    tether: Option<(&SVector<f64, D>, f64)>,
    jac0: Option<&SMatrix<f64, D, D>>,
) -> NewtonOut<D> {
    let mut z = z0;
    // `fresh`: `jac` is this point's own (not `jac0`)
    let (mut r, mut jac, mut fresh) = match jac0 {
        Some(j) => (p.residual::<D, N>(pt, &z), *j, false),
        None => {
            let (r, j) = p.eval::<D, N>(pt, &z);
            (r, j, true)
        }
    };
    let mut iterations = 0;
    let mut prev_step = f64::INFINITY;
    let mut prev_residual = f64::INFINITY;
    loop {
        let rn = r.amax();
        if rn < tol {
            if !fresh {
                (r, jac) = p.eval::<D, N>(pt, &z);
            }
            return NewtonOut {
                z,
                r,
                jac,
                iterations,
                converged: true,
                tip: None,
            };
        }
        if iterations >= max_iter || !rn.is_finite() {
            return NewtonOut {
                z,
                r,
                jac,
                iterations,
                converged: false,
                tip: None,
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
                tip: None,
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
                tip: None,
            };
        }
        if fresh && step <= p.settings.max_newton_step && final_step(rn, prev_residual, step, tol) {
            let zt = z + dz;
            let (rt, tip) = p.residual_and_tip::<D, N>(pt, &zt);
            if rt.iter().all(|v| v.is_finite()) && rt.amax() < tol {
                return NewtonOut {
                    z: zt,
                    r: rt,
                    jac,
                    iterations,
                    converged: true,
                    tip,
                };
            }
        }
        prev_step = step;
        prev_residual = rn;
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
                fresh = true;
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
                tip: None,
            };
        }
    }
}

/// Determinant and smallest singular value of the stability matrix.
pub(super) fn stability_of<const D: usize>(
    jac: &SMatrix<f64, D, D>,
    n: usize,
    loaded: bool,
) -> Stability {
    if !loaded {
        return Stability {
            det: lu_determinant(jac),
            min_singular_value: sv_min(&pad(jac), D),
        };
    }
    // Loaded: rows [e_2..e_N, m_x, m_y, m_z], columns [psi_1..psi_N, m0x, m0y]. Eliminate the
    // two moment unknowns with the moment rows x, y: the Schur complement is the N x N torsional
    // block, rows in the order of the load-free residuals [m_z, e_2..e_N] (m_z, the tip
    // torsion balance, stands where e_1 = u_1z(L_1) does), so that its determinant has the
    // load-free sign as the load goes to zero for every N (rows [e_2..e_N, m_z] are a cyclic
    // shift, of sign (-1)^(N-1): even N came out unstable).
    let mut out = Stability {
        det: f64::NAN,
        min_singular_value: f64::NAN,
    };
    // Reorder into a fixed MAX_UNKNOWNS matrix [[A, B], [C, Dm]] with A: N x N (rows e_2..e_N,
    // m_z; cols psi), B: N x 2, C: 2 x N (rows m_x, m_y), Dm: 2 x 2.
    let row_of = |k: usize| if k == 0 { n + 1 } else { k - 1 }; // k in 0..N: m_z or e_{k+1}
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

/// The stability determinant only (cheap: no SVD). Loaded: `det(J) / det(J_mm)` with the
/// sign of the rows' order in [`stability_of`] (`(-1)^(N-1)`).
pub(super) fn stability_det<const D: usize>(
    jac: &SMatrix<f64, D, D>,
    n: usize,
    loaded: bool,
) -> f64 {
    let det = lu_determinant(jac);
    if !loaded {
        return det;
    }
    let dm = jac[(n - 1, n)] * jac[(n, n + 1)] - jac[(n - 1, n + 1)] * jac[(n, n)];
    // rows [m_z, e_2..e_N] of the Schur complement: a cyclic shift of J's [e_2..e_N, m_z]
    let shift = if n.is_multiple_of(2) { -1.0 } else { 1.0 };
    shift * det / dm
}

#[cfg(test)]
pub(super) mod tests {
    use super::super::solve::finish;
    use super::super::status::{ColdStart, SolveStatus};
    use super::*;
    use crate::solve;

    const Q0: [f64; 6] = [-0.25, -0.2, -0.1, 0.3, -0.5, 1.0];

    #[test]
    fn lin_solve_solves_a_known_system_and_refuses_a_singular_one() {
        let m = SMatrix::<f64, 3, 3>::new(2.0, 1.0, 0.0, 1.0, 3.0, 1.0, 0.0, 1.0, 4.0);
        let x = SVector::<f64, 3>::new(1.0, -2.0, 3.0);
        let got = lin_solve(&m, &(m * x)).unwrap();
        assert!((got - x).amax() < 1e-12, "{got}");
        let singular = SMatrix::<f64, 2, 2>::new(1.0, 2.0, 2.0, 4.0);
        assert!(lin_solve(&singular, &SVector::<f64, 2>::new(1.0, 1.0)).is_none());
    }

    #[test]
    fn pad_keeps_the_block_and_sv_min_sees_only_it() {
        let m = SMatrix::<f64, 3, 3>::from_diagonal(&SVector::<f64, 3>::new(3.0, -0.5, 2.0));
        let p = pad(&m);
        for i in 0..MAX_UNKNOWNS {
            for j in 0..MAX_UNKNOWNS {
                let want = if i < 3 && j < 3 {
                    m[(i, j)]
                } else if i == j {
                    1.0
                } else {
                    0.0
                };
                assert_eq!(p[(i, j)], want, "({i}, {j})");
            }
        }
        assert!((sv_min(&p, 3) - 0.5).abs() < 1e-12);
        // the padding's singular values (1) are not part of the block's
        let tiny = pad(&SMatrix::<f64, 2, 2>::from_diagonal(
            &SVector::<f64, 2>::new(4.0, 5.0),
        ));
        assert!((sv_min(&tiny, 2) - 4.0).abs() < 1e-12);
        assert_eq!(sv_min(&pad(&SMatrix::<f64, 1, 1>::new(-0.25)), 1), 0.25);
    }

    #[test]
    fn stability_of_a_hand_made_load_free_jacobian() {
        let stable = SMatrix::<f64, 2, 2>::new(2.0, 0.0, 0.0, 3.0);
        let s = stability_of(&stable, 2, false);
        assert!((s.det - 6.0).abs() < 1e-12 && (s.min_singular_value - 2.0).abs() < 1e-12);
        assert!(s.is_stable());
        let unstable = SMatrix::<f64, 2, 2>::new(2.0, 0.0, 0.0, -3.0);
        let s = stability_of(&unstable, 2, false);
        assert!((s.det + 6.0).abs() < 1e-12 && (s.measure() + 2.0).abs() < 1e-12);
        assert!(!s.is_stable());
        assert_eq!(stability_det(&unstable, 2, false), s.det);
    }

    #[test]
    fn stability_of_a_hand_made_loaded_jacobian_is_its_schur_complement() {
        // one tube: rows [m_x, m_y, m_z], columns [psi, m0x, m0y]; Schur complement
        // 3 - [1 1] [[2 0] [0 1]]^-1 [1 0.5]^T = 2, and det(J) / det(J_mm) = 4 / 2
        let j = SMatrix::<f64, 3, 3>::new(1.0, 2.0, 0.0, 0.5, 0.0, 1.0, 3.0, 1.0, 1.0);
        let s = stability_of(&j, 1, true);
        assert!((s.det - 2.0).abs() < 1e-12, "{s:?}");
        assert!((s.min_singular_value - 2.0).abs() < 1e-12);
        assert!((stability_det(&j, 1, true) - 2.0).abs() < 1e-12);
        // m_z row [0 1 1]: Schur complement -1, unstable
        let mut j = j;
        j[(2, 0)] = 0.0;
        let s = stability_of(&j, 1, true);
        assert!((s.det + 1.0).abs() < 1e-12 && (s.measure() + 1.0).abs() < 1e-12);
        // three tubes (D = 5): the cheap determinant agrees with the Schur complement's
        let j = SMatrix::<f64, 5, 5>::from_fn(|i, k| {
            let v = ((7 * i + 3 * k + 1) % 11) as f64 - 5.0;
            if i == k { v + 9.0 } else { v / 3.0 }
        });
        let s = stability_of(&j, 3, true);
        let cheap = stability_det(&j, 3, true);
        assert!(s.det.is_finite() && s.det != 0.0);
        assert!(
            (cheap - s.det).abs() < 1e-10 * s.det.abs(),
            "{cheap} vs {}",
            s.det
        );
    }

    /// The problem of `robot`, with or without a load (for the tests of the BVP modules).
    pub(in crate::bvp) fn problem<'a>(
        robot: &'a Robot,
        settings: &'a ModelSettings,
        loaded: bool,
    ) -> Problem<'a> {
        Problem {
            robot,
            settings,
            loaded,
            cold_landing: true,
        }
    }

    fn point(q: &[f64], wrench: Wrench) -> Point {
        let mut qq = [0.0; MAX_JOINTS];
        qq[..q.len()].copy_from_slice(q);
        Point { q: qq, wrench }
    }

    #[test]
    fn eval_jacobian_matches_central_differences() {
        let robot = Robot::khadem2020();
        let settings = ModelSettings::default();
        let w = Wrench::force(nalgebra::Vector3::new(0.02, -0.01, 0.0));
        let pt = point(&Q0, w);
        let p = problem(&robot, &settings, true);
        let z = SVector::<f64, 5>::new(0.5, -1.0, 2.0, 0.3, -0.2);
        let (_, jac) = p.eval::<5, 3>(&pt, &z);
        let h = 1e-6;
        for k in 0..5 {
            let mut dz = SVector::<f64, 5>::zeros();
            dz[k] = h;
            let (rp, _) = p.eval::<5, 3>(&pt, &(z + dz));
            let (rm, _) = p.eval::<5, 3>(&pt, &(z - dz));
            let fd = (rp - rm) / (2.0 * h);
            let err = (fd - jac.column(k)).amax();
            assert!(err < 1e-5 * (1.0 + fd.amax()), "column {k}: {err}");
        }
    }

    #[test]
    fn a_loaded_final_step_hands_on_the_tip_state_finish_would_integrate() {
        let robot = Robot::khadem2020();
        let settings = ModelSettings::default();
        let w = Wrench::force(nalgebra::Vector3::new(0.3, -0.2, 0.1));
        let eq = solve(&robot, &settings, &Q0, Some(&w)).unwrap();
        assert!(eq.status.is_solution());
        let exact = SVector::<f64, 5>::from_iterator(eq.psi().iter().chain(&eq.moment0).copied());
        let p = problem(&robot, &settings, true);
        let pt = point(&Q0, w);
        let mut handed_on = 0;
        for offset in [1e-2, 1e-3, 3e-5] {
            let start = exact + SVector::<f64, 5>::new(offset, -offset, 0.5 * offset, 0.0, 0.0);
            let out = newton::<5, 3>(&p, &pt, start, settings.max_newton_iterations);
            assert!(out.converged && out.r.amax() < settings.bvp_tolerance);
            let (r, tip) = p.residual_and_tip::<5, 3>(&pt, &out.z);
            assert_eq!(r, p.residual::<5, 3>(&pt, &out.z));
            if out.tip.is_some() {
                handed_on += 1;
                assert_eq!(out.tip, tip);
            }
            let meta = (SolveStatus::Converged, ColdStart::Warm, 1, 0);
            let by_finish = finish::<5, 3>(&p, &pt, &out.z, &out.r, &out.jac, meta, None);
            let reused = finish::<5, 3>(&p, &pt, &out.z, &out.r, &out.jac, meta, tip.as_ref());
            assert_eq!(by_finish, reused);
        }
        assert!(handed_on > 0);
    }

    #[test]
    fn newton_returns_to_a_solution_from_near_it() {
        let robot = Robot::khadem2020();
        let settings = ModelSettings::default();
        let eq = solve(&robot, &settings, &Q0, None).unwrap();
        let p = problem(&robot, &settings, false);
        let pt = point(&Q0, Wrench::default());
        let exact = SVector::<f64, 3>::from_column_slice(eq.psi());
        let start = exact + SVector::<f64, 3>::new(0.05, -0.05, 0.02);
        let out = newton::<3, 3>(&p, &pt, start, settings.max_newton_iterations);
        assert!(out.converged && out.iterations > 0);
        assert!(out.r.amax() < settings.bvp_tolerance);
        assert!((out.z - exact).amax() < 1e-8, "{}", out.z - exact);
        // one iteration is not enough from there
        let out = newton::<3, 3>(&p, &pt, start, 1);
        assert!(!out.converged && out.iterations == 1);
    }
    #[test]
    fn a_final_step_needs_a_short_step_and_quadratic_contraction_to_the_tolerance() {
        let tol = 1e-9;
        // quadratic: 1e-2 -> 1e-5 predicts 1e-5^3 / 1e-2^2 = 1e-11 next
        assert!(final_step(1e-5, 1e-2, 1e-6, tol));
        // linear contraction (1e-3 -> 1e-4) predicts 1e-6: not yet
        assert!(!final_step(1e-4, 1e-3, 1e-6, tol));
        // a step longer than FINAL_STEP_MAX: the Jacobian would be too stale
        assert!(!final_step(1e-8, 1e-2, 2.0 * FINAL_STEP_MAX, tol));
        // the first iterate: only within 100 tolerances
        assert!(final_step(50.0 * tol, f64::INFINITY, 1e-8, tol));
        assert!(!final_step(500.0 * tol, f64::INFINITY, 1e-8, tol));
    }

    #[test]
    fn newton_started_with_another_points_jacobian_converges_and_returns_its_own() {
        let robot = Robot::khadem2020();
        let settings = ModelSettings::default();
        let p = problem(&robot, &settings, false);
        let a = point(&Q0, Wrench::default());
        let first = newton::<3, 3>(&p, &a, SVector::zeros(), 50);
        assert!(first.converged);
        let mut q = Q0;
        q[4] += 0.15;
        q[1] -= 0.001;
        let b = point(&q, Wrench::default());
        let tol = settings.bvp_tolerance;
        let with = newton_monitored::<3, 3>(&p, &b, first.z, 8, tol, true, None, Some(&first.jac));
        let without = newton_monitored::<3, 3>(&p, &b, first.z, 8, tol, true, None, None);
        assert!(with.converged && without.converged);
        assert!(with.r.amax() < tol && (with.z - without.z).amax() < 1e-9);
        let (_, exact) = p.eval::<3, 3>(&b, &with.z);
        assert!((with.jac - exact).amax() < 1e-4 * exact.amax());
        // at a solution already, the Jacobian returned is the point's own, not the one given
        let same = newton_monitored::<3, 3>(&p, &b, with.z, 8, tol, true, None, Some(&first.jac));
        assert!(same.converged && same.iterations == 0);
        let (_, here) = p.eval::<3, 3>(&b, &same.z);
        assert_eq!(same.jac, here);
    }
}
