//! The feedback QP from a predicted active set: the real-time iteration's measurement-to-command
//! path without an interior-point solve.
//!
//! Between the preparation and the feedback of a sample only the QP's vectors change (the
//! measured joints, the disturbance estimate and the reference enter `q` and `b`; `P` and `A` are
//! the preparation's linearisation). [`Qp::predict`](crate::qp::Qp::predict) solves the QP at the
//! preparation for the predicted vectors (the command that went out as the measured joints, the
//! current disturbance, the reference shifted by one sample) and [`ActiveSet::factor`] keeps the
//! factorisation of that solution's active set. At the feedback, [`ActiveSet::solve`] solves the
//! equality-constrained QP of that active set for the measured vectors (two triangular solves and
//! a small dense one) and checks the result against every row of the full QP: primal
//! feasibility of every inequality row, the sign of every active row's multiplier and
//! stationarity. When the check holds, the result is the QP's solution (the KKT conditions hold
//! to rounding error, tighter than the interior point's tolerance); when it does not (the active
//! set changed: a limit started or stopped binding), the caller solves the QP with Clarabel as
//! before. This is the parametric QP's "same active set" step (the idea of online active-set
//! strategies, Ferreau, Bock and Diehl 2008), used here as a check-or-fall-back around the
//! interior-point solver rather than as a homotopy.
//!
//! Active rows with a single entry are bounds: they fix their variable (the slack signs of the
//! boundary-condition rows, the first step's rate box). The remaining active rows and the
//! equality rows form `G`; with the free variables `F`, the system
//! `[H A_G^T; A_G 0] [x_F; z_G] = [-q_F; b_G]` (after moving the fixed variables to the right)
//! is solved by the range-space method on the augmented Lagrangian `H + rho A_G^T A_G`, which
//! is positive definite whenever `A_G` has full row rank and `H` is positive semidefinite with
//! no common null direction (the boundary-condition rows pin the base torsions the tip does not
//! see) and has the same solution. Only the dense factors are stored; nothing allocates after
//! [`ActiveSet::new`] except when a factorisation fails (the buffer it consumed is made again).

use clarabel::algebra::CscMatrix;
use nalgebra::linalg::Cholesky;
use nalgebra::{DMatrix, DVectorViewMut, Dyn};

/// Largest QP (variables) for which the dense buffers are kept: K = 5 with 3 tubes has 75
/// variables, K = 10 with 4 tubes 200; beyond this the feedback always solves with Clarabel.
pub(crate) const MAX_VARS: usize = 240;

/// Primal tolerance of the check (m or rad, or the rows' units): an inequality row may be
/// violated by no more than this. The rows keep [`crate::qp::BACKOFF`] (1e-9) inside the limits,
/// so a command that passes is strictly inside them.
const PRIMAL_TOL: f64 = 1e-10;

/// Dual and stationarity tolerances, relative to `max(1, |q|_inf)`.
const DUAL_TOL: f64 = 1e-9;
const STATIONARITY_TOL: f64 = 1e-8;

/// Sentinel of a free variable in `fixed_row`.
const FREE: usize = usize::MAX;

/// A Cholesky factor that keeps its buffer when it is taken apart.
#[derive(Default)]
enum Factor {
    /// The factor of the current active set.
    Ready(Cholesky<f64, Dyn>),
    /// Its buffer (column-major storage), between factorisations.
    Buffer(Vec<f64>),
    /// The buffer was consumed by a failed factorisation.
    #[default]
    Lost,
}

impl Factor {
    /// The buffer, resized to `n x n` (allocates only after a failed factorisation).
    fn take_buffer(&mut self, n: usize, capacity: usize) -> Vec<f64> {
        let mut v = match std::mem::take(self) {
            Factor::Ready(c) => c.unpack_dirty().data.into(),
            Factor::Buffer(v) => v,
            Factor::Lost => Vec::with_capacity(capacity),
        };
        v.clear();
        v.resize(n * n, 0.0);
        v
    }

    /// Factors the `n x n` matrix in `v` (column-major).
    fn factor(&mut self, n: usize, v: Vec<f64>) -> bool {
        match Cholesky::new(DMatrix::from_vec(n, n, v)) {
            Some(c) => {
                *self = Factor::Ready(c);
                true
            }
            None => false,
        }
    }

    fn get(&self) -> Option<&Cholesky<f64, Dyn>> {
        match self {
            Factor::Ready(c) => Some(c),
            _ => None,
        }
    }
}

/// The factorised KKT system of a predicted active set, and the buffers of its feedback solve.
pub(crate) struct ActiveSet {
    /// Whether a factorisation for the current `P` and `A` is held.
    ready: bool,
    n_vars: usize,
    n_rows: usize,
    n_eq: usize,
    /// Per variable: the active bound row that fixes it, or [`FREE`]; and that row's entry.
    fixed_row: Vec<usize>,
    fixed_coef: Vec<f64>,
    /// The free variables, in order.
    free: Vec<usize>,
    /// The rows of `G` (the equality rows, then the active rows with two or more entries).
    g_rows: Vec<usize>,
    /// Per row: its position in `g_rows`, or [`FREE`].
    g_index: Vec<usize>,
    /// Per row: entries, and the column and value of its last entry (for the bounds).
    row_len: Vec<usize>,
    row_col: Vec<usize>,
    row_val: Vec<f64>,
    /// Per row: whether it is active in the prediction.
    active: Vec<bool>,
    /// Augmented-Lagrangian weight.
    rho: f64,
    /// `A_GF` (ng x nf, column-major).
    a_gf: Vec<f64>,
    /// Cholesky factor L of `H_FF + rho A_GF^T A_GF` (nf x nf) and of `S = M^T M` (ng x ng).
    l: Factor,
    s: Factor,
    /// `M = L^-1 A_GF^T` (nf x ng, column-major).
    m: Vec<f64>,
    /// Solution of the last successful [`ActiveSet::solve`] (all variables).
    pub x: Vec<f64>,
    /// Scratch: `A x` (rows), `P x` and gradients (variables), multipliers by row, and the
    /// free and `G` parts of the solve.
    ax: Vec<f64>,
    grad: Vec<f64>,
    y: Vec<f64>,
    w: Vec<f64>,
    zg: Vec<f64>,
}

/// `out = P x` for a CSC `P` holding the upper triangle of a symmetric matrix.
fn sym_mul(p: &CscMatrix<f64>, x: &[f64], out: &mut [f64]) {
    out.fill(0.0);
    for c in 0..p.n {
        for i in p.colptr[c]..p.colptr[c + 1] {
            let r = p.rowval[i];
            let v = p.nzval[i];
            out[r] += v * x[c];
            if r != c {
                out[c] += v * x[r];
            }
        }
    }
}

/// `out = A x` for a CSC `A`.
fn mul(a: &CscMatrix<f64>, x: &[f64], out: &mut [f64]) {
    out.fill(0.0);
    for c in 0..a.n {
        for i in a.colptr[c]..a.colptr[c + 1] {
            out[a.rowval[i]] += a.nzval[i] * x[c];
        }
    }
}

/// `out += A^T y` for a CSC `A`.
fn mul_tr_add(a: &CscMatrix<f64>, y: &[f64], out: &mut [f64]) {
    for (c, o) in out.iter_mut().enumerate().take(a.n) {
        let mut s = 0.0;
        for i in a.colptr[c]..a.colptr[c + 1] {
            s += a.nzval[i] * y[a.rowval[i]];
        }
        *o += s;
    }
}

impl ActiveSet {
    /// Buffers for a QP with `n_vars` variables, `n_rows` rows of which the first `n_eq` are
    /// equalities (zero cone) and the rest nonnegative-cone rows. `None` above [`MAX_VARS`].
    pub fn new(n_vars: usize, n_rows: usize, n_eq: usize) -> Option<ActiveSet> {
        if n_vars > MAX_VARS {
            return None;
        }
        let sq = n_vars * n_vars;
        Some(ActiveSet {
            ready: false,
            n_vars,
            n_rows,
            n_eq,
            fixed_row: vec![FREE; n_vars],
            fixed_coef: vec![0.0; n_vars],
            free: Vec::with_capacity(n_vars),
            g_rows: Vec::with_capacity(n_rows),
            g_index: vec![FREE; n_rows],
            row_len: vec![0; n_rows],
            row_col: vec![0; n_rows],
            row_val: vec![0.0; n_rows],
            active: vec![false; n_rows],
            rho: 0.0,
            a_gf: Vec::with_capacity(sq),
            l: Factor::Buffer(Vec::with_capacity(sq)),
            s: Factor::Buffer(Vec::with_capacity(sq)),
            m: Vec::with_capacity(sq),
            x: vec![0.0; n_vars],
            ax: vec![0.0; n_rows],
            grad: vec![0.0; n_vars],
            y: vec![0.0; n_rows],
            w: vec![0.0; n_vars],
            zg: vec![0.0; n_vars],
        })
    }

    /// Forgets the factorisation (the matrices changed).
    pub fn invalidate(&mut self) {
        self.ready = false;
    }

    /// Whether a factorisation is held.
    #[cfg(test)]
    pub fn ready(&self) -> bool {
        self.ready
    }

    /// Takes the active set of an interior-point solution (slacks `s` and multipliers `z` by
    /// row: a nonnegative row is active where its slack is below its multiplier) and factors
    /// its KKT system for `p` and `a`. False when the active set is degenerate (two bounds on
    /// one variable, more constraints than free variables, a rank-deficient `A_G` or an
    /// indefinite reduced Hessian): then there is no prediction.
    pub fn factor(&mut self, p: &CscMatrix<f64>, a: &CscMatrix<f64>, s: &[f64], z: &[f64]) -> bool {
        self.ready = false;
        let (nv, nr, ne) = (self.n_vars, self.n_rows, self.n_eq);
        if p.n != nv || a.n != nv || a.m != nr || s.len() != nr || z.len() != nr {
            return false;
        }
        self.row_len.fill(0);
        for c in 0..nv {
            for i in a.colptr[c]..a.colptr[c + 1] {
                let r = a.rowval[i];
                if a.nzval[i] != 0.0 {
                    self.row_len[r] += 1;
                    self.row_col[r] = c;
                    self.row_val[r] = a.nzval[i];
                }
            }
        }
        self.fixed_row.fill(FREE);
        self.g_rows.clear();
        for r in 0..ne {
            self.active[r] = true;
            if self.row_len[r] > 0 {
                self.g_rows.push(r);
            }
        }
        for r in ne..nr {
            self.active[r] = s[r] < z[r];
            if !self.active[r] || self.row_len[r] == 0 {
                continue;
            }
            if self.row_len[r] == 1 {
                let c = self.row_col[r];
                if self.fixed_row[c] != FREE {
                    return false;
                }
                self.fixed_row[c] = r;
                self.fixed_coef[c] = self.row_val[r];
            } else {
                self.g_rows.push(r);
            }
        }
        self.free.clear();
        for c in 0..nv {
            if self.fixed_row[c] == FREE {
                self.free.push(c);
            }
        }
        let (nf, ng) = (self.free.len(), self.g_rows.len());
        if ng > nf {
            return false;
        }
        self.g_index.fill(FREE);
        for (gi, &r) in self.g_rows.iter().enumerate() {
            self.g_index[r] = gi;
        }
        // A_GF, column-major ng x nf (columns of A restricted to G's rows)
        self.a_gf.clear();
        self.a_gf.resize(ng * nf, 0.0);
        for (fi, &c) in self.free.iter().enumerate() {
            for i in a.colptr[c]..a.colptr[c + 1] {
                let gi = self.g_index[a.rowval[i]];
                if gi != FREE {
                    self.a_gf[fi * ng + gi] = a.nzval[i];
                }
            }
        }
        // H_FF (upper triangle of P into both halves)
        let mut h = self.l.take_buffer(nf, nv * nv);
        let mut hmax = 0.0f64;
        for (fj, &c) in self.free.iter().enumerate() {
            for i in p.colptr[c]..p.colptr[c + 1] {
                let r = p.rowval[i];
                if let Ok(fi) = self.free.binary_search(&r) {
                    h[fj * nf + fi] = p.nzval[i];
                    h[fi * nf + fj] = p.nzval[i];
                    if fi == fj {
                        hmax = hmax.max(p.nzval[i].abs());
                    }
                }
            }
        }
        // + rho A_GF^T A_GF, rho scaled to the Hessian and the rows
        let mut amax = 0.0f64;
        for gi in 0..ng {
            let n2: f64 = (0..nf).map(|fi| self.a_gf[fi * ng + gi].powi(2)).sum();
            amax = amax.max(n2);
        }
        self.rho = if ng > 0 && amax > 0.0 {
            hmax.max(1.0) / amax
        } else {
            0.0
        };
        if self.rho > 0.0 {
            for fj in 0..nf {
                for fi in 0..nf {
                    let mut v = 0.0;
                    for gi in 0..ng {
                        v += self.a_gf[fi * ng + gi] * self.a_gf[fj * ng + gi];
                    }
                    h[fj * nf + fi] += self.rho * v;
                }
            }
        }
        if !self.l.factor(nf, h) {
            return false;
        }
        let l = self.l.get().expect("factored above").l_dirty();
        // M = L^-1 A_GF^T (nf x ng)
        self.m.clear();
        self.m.resize(nf * ng, 0.0);
        for gi in 0..ng {
            for fi in 0..nf {
                self.m[gi * nf + fi] = self.a_gf[fi * ng + gi];
            }
        }
        {
            let mut mv = nalgebra::DMatrixViewMut::from_slice(&mut self.m, nf, ng);
            l.solve_lower_triangular_unchecked_mut(&mut mv);
        }
        // S = M^T M
        let mut sbuf = self.s.take_buffer(ng, nv * nv);
        for gj in 0..ng {
            for gi in 0..=gj {
                let mut v = 0.0;
                for fi in 0..nf {
                    v += self.m[gi * nf + fi] * self.m[gj * nf + fi];
                }
                sbuf[gj * ng + gi] = v;
                sbuf[gi * ng + gj] = v;
            }
        }
        if !self.s.factor(ng, sbuf) {
            return false;
        }
        self.ready = true;
        true
    }

    /// Solves the active set's QP for the vectors `q`, `b` and checks the result against the
    /// whole QP (`p`, `a` must be those of [`ActiveSet::factor`]). On success the solution is
    /// in [`ActiveSet::x`]; false when the active set is not the solution's (or none is held).
    pub fn solve(&mut self, p: &CscMatrix<f64>, q: &[f64], a: &CscMatrix<f64>, b: &[f64]) -> bool {
        if !self.ready || q.len() != self.n_vars || b.len() != self.n_rows {
            return false;
        }
        let (Some(lc), Some(sc)) = (self.l.get(), self.s.get()) else {
            return false;
        };
        let (nf, ng) = (self.free.len(), self.g_rows.len());
        // the fixed variables at their bounds, the free ones at 0
        for c in 0..self.n_vars {
            let r = self.fixed_row[c];
            self.x[c] = if r == FREE {
                0.0
            } else {
                b[r] / self.fixed_coef[c]
            };
        }
        sym_mul(p, &self.x, &mut self.grad);
        mul(a, &self.x, &mut self.ax);
        // b'_G = b_G - A_GX x_X; the right side g = -(q_F + P_FX x_X - rho A_GF^T b'_G)
        for (gi, &r) in self.g_rows.iter().enumerate() {
            self.zg[gi] = b[r] - self.ax[r];
        }
        for (fi, &c) in self.free.iter().enumerate() {
            let mut v = q[c] + self.grad[c];
            for gi in 0..ng {
                v -= self.rho * self.a_gf[fi * ng + gi] * self.zg[gi];
            }
            self.w[fi] = -v;
        }
        let l = lc.l_dirty();
        let m = nalgebra::DMatrixView::from_slice(&self.m, nf, ng);
        // w = L^-1 g; S z = M^T w - b'_G; x_F = L^-T (w - M z)
        let mut w = DVectorViewMut::from_slice(&mut self.w[..nf], nf);
        l.solve_lower_triangular_unchecked_mut(&mut w);
        let mut zg = DVectorViewMut::from_slice(&mut self.zg[..ng], ng);
        zg.gemv_tr(1.0, &m, &w, -1.0);
        sc.solve_mut(&mut zg);
        w.gemv(-1.0, &m, &zg, 1.0);
        l.tr_solve_lower_triangular_unchecked_mut(&mut w);
        for (fi, &c) in self.free.iter().enumerate() {
            self.x[c] = self.w[fi];
        }
        self.check(p, q, a, b)
    }

    /// The KKT conditions of the whole QP at `x` with the multipliers of `G` and the bounds.
    fn check(&mut self, p: &CscMatrix<f64>, q: &[f64], a: &CscMatrix<f64>, b: &[f64]) -> bool {
        let scale = q.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        if !self.x.iter().all(|v| v.is_finite()) {
            return false;
        }
        // primal: equalities met, inequalities inside
        mul(a, &self.x, &mut self.ax);
        for r in 0..self.n_rows {
            let slack = b[r] - self.ax[r];
            let ok = if r < self.n_eq {
                slack.abs() <= PRIMAL_TOL * (1.0 + b[r].abs())
            } else {
                slack >= -PRIMAL_TOL
            };
            if !ok {
                return false;
            }
        }
        // multipliers of G by row, the sign of the inequality ones
        self.y.fill(0.0);
        for (gi, &r) in self.g_rows.iter().enumerate() {
            let v = self.zg[gi];
            if r >= self.n_eq && v < -DUAL_TOL * scale {
                return false;
            }
            self.y[r] = v;
        }
        // gradient of the Lagrangian without the bounds: P x + q + A_G^T z_G
        sym_mul(p, &self.x, &mut self.grad);
        for (g, qc) in self.grad.iter_mut().zip(q) {
            *g += qc;
        }
        mul_tr_add(a, &self.y, &mut self.grad);
        for c in 0..self.n_vars {
            let g = self.grad[c];
            if self.fixed_row[c] == FREE {
                if g.abs() > STATIONARITY_TOL * scale {
                    return false;
                }
            } else if -g / self.fixed_coef[c] < -DUAL_TOL * scale {
                // the bound's multiplier z = -g / coef must be >= 0
                return false;
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// min 1/2 |x - c|^2 s.t. x0 + x1 = 1 (zero cone), x0 <= u (nonneg row with one entry),
    /// x0 - x1 <= v (two entries); CSC built by hand.
    fn toy() -> (CscMatrix<f64>, CscMatrix<f64>) {
        let p = CscMatrix::new(2, 2, vec![0, 1, 2], vec![0, 1], vec![1.0, 1.0]);
        // rows: 0: x0 + x1 (eq), 1: x0 (<= u), 2: x0 - x1 (<= v)
        let a = CscMatrix::new(
            3,
            2,
            vec![0, 3, 5],
            vec![0, 1, 2, 0, 2],
            vec![1.0, 1.0, 1.0, 1.0, -1.0],
        );
        (p, a)
    }

    #[test]
    fn a_held_active_set_gives_the_exact_solution_and_a_changed_one_is_refused() {
        let (p, a) = toy();
        let mut s = ActiveSet::new(2, 3, 1).unwrap();
        // prediction: c = (2, 0), u = 0.8, v = 10: x = (0.8, 0.2) with the bound active
        let slack = [0.0, 0.0, 9.4];
        let mult = [1.0, 0.4, 0.0];
        assert!(s.factor(&p, &a, &slack, &mult));
        // measurement: c = (1.9, 0), u = 0.7: x = (0.7, 0.3), the bound's multiplier > 0
        let q = [-1.9, 0.0];
        let b = [1.0, 0.7, 10.0];
        assert!(s.solve(&p, &q, &a, &b));
        assert!(
            (s.x[0] - 0.7).abs() < 1e-14 && (s.x[1] - 0.3).abs() < 1e-14,
            "{:?}",
            s.x
        );
        // c = (0, 0): the unconstrained-by-u optimum (0.5, 0.5) is inside u = 0.7: the bound
        // would pull (negative multiplier): refused
        assert!(!s.solve(&p, &[0.0, 0.0], &a, &b));
        // a row that the prediction left inactive now violated: refused
        assert!(!s.solve(&p, &q, &a, &[1.0, 0.7, 0.2]));
        // after invalidate, nothing is predicted
        s.invalidate();
        assert!(!s.solve(&p, &q, &a, &b));
    }

    #[test]
    fn two_bounds_on_one_variable_or_too_many_rows_give_no_prediction() {
        let p = CscMatrix::new(1, 1, vec![0, 1], vec![0], vec![1.0]);
        // rows 0, 1: x <= 1, -x <= -1 (both active bounds on x)
        let a = CscMatrix::new(2, 1, vec![0, 2], vec![0, 1], vec![1.0, -1.0]);
        let mut s = ActiveSet::new(1, 2, 0).unwrap();
        assert!(!s.factor(&p, &a, &[0.0, 0.0], &[1.0, 1.0]));
        assert!(!s.ready());
        assert!(ActiveSet::new(MAX_VARS + 1, 1, 0).is_none());
    }
}
