//! Bounded Levenberg-Marquardt on a box `lo <= x <= hi`.
//!
//! Each iteration fixes the variables that sit on a bound with the gradient pushing outwards,
//! solves the damped normal equations `(J^T J + lambda D) dx = -J^T r` for the others (`D`:
//! Marquardt's scaling, the largest diagonal of `J^T J` seen so far), projects `x + dx` onto
//! the box and accepts the step when the actual cost reduction is at least 1e-4 of the one the
//! linear model predicts for the projected step. Damping: Nielsen's update (Madsen, Nielsen and
//! Tingleff, "Methods for non-linear least squares problems", 2004).

use nalgebra::{DMatrix, DVector};

/// The problem: residuals, and residuals with their Jacobian.
pub(crate) trait LeastSquares {
    /// Residuals at a trial point; `None` where the model cannot be evaluated (the step is
    /// then rejected).
    fn residuals(&mut self, x: &DVector<f64>) -> Option<DVector<f64>>;
    /// Residuals and Jacobian at a point that is being accepted (after `residuals` at it).
    fn linearize(&mut self, x: &DVector<f64>) -> Option<(DVector<f64>, DMatrix<f64>)>;
}

pub(crate) struct LmSettings {
    pub max_iterations: usize,
    pub cost_tolerance: f64,
    pub step_tolerance: f64,
    pub gradient_tolerance: f64,
}

/// How the iterations ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum LmStatus {
    /// A convergence test was met (gradient, step or cost change below its tolerance), or no
    /// step reduces the cost while a Gauss-Newton step would gain less than 1e-6 of it.
    Converged,
    /// No step could reduce the cost any more.
    Stalled,
    /// The iteration limit was reached first.
    MaxIterations,
}

pub(crate) struct LmOutcome {
    pub x: DVector<f64>,
    pub iterations: usize,
    pub evaluations: usize,
    pub status: LmStatus,
}

fn clamp(x: &DVector<f64>, lo: &DVector<f64>, hi: &DVector<f64>) -> DVector<f64> {
    DVector::from_iterator(x.len(), (0..x.len()).map(|k| x[k].clamp(lo[k], hi[k])))
}

/// The cost reduction `g^T (A + eps D)^-1 g / 2` that the linear model promises for a nearly
/// undamped step on the free variables.
fn gauss_newton_gain(
    a: &DMatrix<f64>,
    g: &DVector<f64>,
    free: &[usize],
    d: &DVector<f64>,
    floor: f64,
) -> f64 {
    let nf = free.len();
    let mut m = DMatrix::<f64>::zeros(nf, nf);
    let mut b = DVector::<f64>::zeros(nf);
    for (i, &ki) in free.iter().enumerate() {
        b[i] = g[ki];
        for (j, &kj) in free.iter().enumerate() {
            m[(i, j)] = a[(ki, kj)];
        }
        m[(i, i)] += 1e-9 * d[ki].max(floor);
    }
    match m.cholesky() {
        Some(c) => 0.5 * b.dot(&c.solve(&b)),
        None => f64::INFINITY,
    }
}

/// Minimises `|r(x)|^2 / 2` on the box from `x0` (inside it), whose residuals and Jacobian are
/// `first`.
pub(crate) fn minimize(
    p: &mut impl LeastSquares,
    x0: DVector<f64>,
    first: (DVector<f64>, DMatrix<f64>),
    lo: &DVector<f64>,
    hi: &DVector<f64>,
    s: &LmSettings,
) -> LmOutcome {
    let n = x0.len();
    let mut x = clamp(&x0, lo, hi);
    let (mut r, mut jac) = first;
    let mut cost = 0.5 * r.norm_squared();
    let mut d = DVector::<f64>::zeros(n);
    let mut lambda = 1e-3;
    let mut nu = 2.0;
    let mut evaluations = 1;
    let mut iterations = 0;
    let status = loop {
        if iterations >= s.max_iterations {
            break LmStatus::MaxIterations;
        }
        iterations += 1;
        let a = jac.transpose() * &jac;
        let g = jac.transpose() * &r;
        // variables held on their bound this iteration
        let held: Vec<bool> = (0..n)
            .map(|k| (x[k] <= lo[k] && g[k] > 0.0) || (x[k] >= hi[k] && g[k] < 0.0))
            .collect();
        let rn = r.norm();
        let cosine = (0..n)
            .filter(|&k| !held[k] && a[(k, k)] > 0.0)
            .map(|k| g[k].abs() / (a[(k, k)].sqrt() * rn))
            .fold(0.0, f64::max);
        if rn == 0.0 || cosine <= s.gradient_tolerance {
            break LmStatus::Converged;
        }
        for k in 0..n {
            d[k] = d[k].max(a[(k, k)]);
        }
        let dmax = d.max();
        let floor = if dmax > 0.0 { 1e-12 * dmax } else { 1.0 };
        let free: Vec<usize> = (0..n).filter(|&k| !held[k]).collect();
        let mut accepted = None;
        for _ in 0..40 {
            let nf = free.len();
            let mut m = DMatrix::<f64>::zeros(nf, nf);
            let mut b = DVector::<f64>::zeros(nf);
            for (i, &ki) in free.iter().enumerate() {
                b[i] = -g[ki];
                for (j, &kj) in free.iter().enumerate() {
                    m[(i, j)] = a[(ki, kj)];
                }
                m[(i, i)] += lambda * d[ki].max(floor);
            }
            let Some(chol) = m.cholesky() else {
                lambda *= nu;
                nu *= 2.0;
                continue;
            };
            let dx = chol.solve(&b);
            let mut xt = x.clone();
            for (i, &k) in free.iter().enumerate() {
                xt[k] += dx[i];
            }
            let xt = clamp(&xt, lo, hi);
            let step = &xt - &x;
            if step.amax() == 0.0 {
                break;
            }
            let pred = -(g.dot(&step) + 0.5 * step.dot(&(&a * &step)));
            let rho = if pred > 0.0 {
                evaluations += 1;
                match p.residuals(&xt) {
                    Some(rt) => (cost - 0.5 * rt.norm_squared()) / pred,
                    None => -1.0,
                }
            } else {
                -1.0
            };
            if rho > 1e-4
                && let Some((rt, jt)) = p.linearize(&xt)
            {
                evaluations += 1;
                lambda *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
                nu = 2.0;
                accepted = Some((xt, rt, jt, step, pred));
                break;
            }
            lambda *= nu;
            nu *= 2.0;
            if lambda > 1e30 {
                break;
            }
        }
        let Some((xt, rt, jt, step, pred)) = accepted else {
            // No step reduced the cost. At a minimum that is expected once the possible
            // reduction is below the resolution of the model evaluations: converged when even
            // the (nearly) undamped step promises less than 1e-6 of the cost.
            break if gauss_newton_gain(&a, &g, &free, &d, floor) <= 1e-6 * cost.max(1e-300) {
                LmStatus::Converged
            } else {
                LmStatus::Stalled
            };
        };
        let cost_t = 0.5 * rt.norm_squared();
        let actual_rel = (cost - cost_t) / cost;
        let pred_rel = pred / cost;
        x = xt;
        r = rt;
        jac = jt;
        cost = cost_t;
        if actual_rel.abs() <= s.cost_tolerance && pred_rel <= s.cost_tolerance {
            break LmStatus::Converged;
        }
        if step.amax() <= s.step_tolerance * (1.0 + x.amax()) {
            break LmStatus::Converged;
        }
    };
    LmOutcome {
        x,
        iterations,
        evaluations,
        status,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rosenbrock as least squares, `r = [10 (x1 - x0^2), 1 - x0]`, with bounds.
    struct Rosen;
    impl LeastSquares for Rosen {
        fn residuals(&mut self, x: &DVector<f64>) -> Option<DVector<f64>> {
            Some(DVector::from_vec(vec![
                10.0 * (x[1] - x[0] * x[0]),
                1.0 - x[0],
            ]))
        }
        fn linearize(&mut self, x: &DVector<f64>) -> Option<(DVector<f64>, DMatrix<f64>)> {
            let r = self.residuals(x)?;
            let j = DMatrix::from_row_slice(2, 2, &[-20.0 * x[0], 10.0, -1.0, 0.0]);
            Some((r, j))
        }
    }

    fn settings() -> LmSettings {
        LmSettings {
            max_iterations: 200,
            cost_tolerance: 1e-14,
            step_tolerance: 1e-12,
            gradient_tolerance: 1e-12,
        }
    }

    #[test]
    fn finds_the_unconstrained_minimum() {
        let x0 = DVector::from_vec(vec![-1.2, 1.0]);
        let first = Rosen.linearize(&x0).unwrap();
        let big = DVector::from_element(2, 10.0);
        let out = minimize(&mut Rosen, x0, first, &(-&big), &big, &settings());
        assert_eq!(out.status, LmStatus::Converged);
        assert!(
            (out.x[0] - 1.0).abs() < 1e-8 && (out.x[1] - 1.0).abs() < 1e-8,
            "{}",
            out.x
        );
    }

    #[test]
    fn stops_on_an_active_bound_with_the_constrained_minimum() {
        // with x0 <= 0.5, the minimum is on the bound: x0 = 0.5, x1 = 0.25
        let x0 = DVector::from_vec(vec![-1.2, 1.0]);
        let first = Rosen.linearize(&x0).unwrap();
        let lo = DVector::from_vec(vec![-5.0, -5.0]);
        let hi = DVector::from_vec(vec![0.5, 5.0]);
        let out = minimize(&mut Rosen, x0, first, &lo, &hi, &settings());
        assert!(out.status != LmStatus::MaxIterations);
        assert!((out.x[0] - 0.5).abs() < 1e-12, "{}", out.x);
        assert!((out.x[1] - 0.25).abs() < 1e-7, "{}", out.x);
    }

    #[test]
    fn a_failing_model_rejects_the_step_and_damps() {
        // the model cannot be evaluated past x0 = 0.9: the fit must stay short of it
        struct Walled;
        impl LeastSquares for Walled {
            fn residuals(&mut self, x: &DVector<f64>) -> Option<DVector<f64>> {
                (x[0] < 0.9).then(|| DVector::from_vec(vec![x[0] - 2.0]))
            }
            fn linearize(&mut self, x: &DVector<f64>) -> Option<(DVector<f64>, DMatrix<f64>)> {
                Some((self.residuals(x)?, DMatrix::from_element(1, 1, 1.0)))
            }
        }
        let x0 = DVector::from_vec(vec![0.0]);
        let first = Walled.linearize(&x0).unwrap();
        let big = DVector::from_element(1, 10.0);
        let out = minimize(&mut Walled, x0, first, &(-&big), &big, &settings());
        assert!(out.x[0] < 0.9 && out.x[0] > 0.85, "{}", out.x);
    }
}
