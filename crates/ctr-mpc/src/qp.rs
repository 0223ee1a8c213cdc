//! The SQP subproblem: layout, sparse assembly with a fixed pattern, and the Clarabel solver
//! that is built once and updated in place.
//!
//! Variables `x = [d_1 .. d_K, (p_1, n_1) .. (p_K, n_K), t_1 .. t_K]`: `d_k` (3N) is the step
//! of `z_k = [beta, theta, psi]` (the column order of [`ctr_model::IvpDerivatives`]); `p_k, n_k`
//! (N each) are the elastic slacks of the boundary-condition rows; `t_k` is the slack of the
//! optional stability-margin row. Rows: the K N linearised boundary conditions
//! `e_k + E_k d_k = p_k - n_k` (zero cone), then (nonnegative cone) the joint-limit rows of
//! every step, the rate-limit rows, the slack signs and the stability rows.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::SMatrix;

use crate::active_set::ActiveSet;
use crate::constraints::JointConstraints;
use crate::error::{MpcError, Result};
use ctr_model::{MAX_IVP_INPUTS, MAX_TUBES};

/// Feasibility back-off of the linear joint and rate rows (m or rad): the QP keeps this far
/// inside every limit, so a command that the QP solver returns to its tolerance is still
/// strictly inside the limits when checked with no tolerance at all.
pub(crate) const BACKOFF: f64 = 1e-9;

/// The linearisation of one horizon step at the current iterate.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Stage {
    /// `W^(1/2) (tip + disturbance - x_d)` (the tracking residual, dimensionless).
    pub r: [f64; 3],
    /// `W^(1/2) dtip/dz` (3 x 3N used).
    pub jr: SMatrix<f64, 3, MAX_IVP_INPUTS>,
    /// Distal boundary conditions (N used, 1/m).
    pub e: [f64; MAX_TUBES],
    /// `de/dz` (N x 3N used).
    pub de: SMatrix<f64, MAX_TUBES, MAX_IVP_INPUTS>,
    /// Stability measure of `de/dpsi` at the iterate.
    pub stab: f64,
    /// Its gradient w.r.t. z (3N used; only with a stability margin).
    pub dstab: [f64; MAX_IVP_INPUTS],
}

impl Default for Stage {
    fn default() -> Self {
        Stage {
            r: [0.0; 3],
            jr: SMatrix::zeros(),
            e: [0.0; MAX_TUBES],
            de: SMatrix::zeros(),
            stab: 0.0,
            dstab: [0.0; MAX_IVP_INPUTS],
        }
    }
}

/// Sizes and indices of the QP.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Layout {
    /// Tubes.
    pub n: usize,
    /// Horizon.
    pub k: usize,
    /// Joint rows per step.
    pub joint_rows: usize,
    /// Whether the stability rows and slacks exist.
    pub stability: bool,
}

impl Layout {
    pub fn nz(&self) -> usize {
        3 * self.n
    }
    pub fn d(&self, k: usize, j: usize) -> usize {
        k * self.nz() + j
    }
    pub fn p(&self, k: usize, i: usize) -> usize {
        self.k * self.nz() + k * 2 * self.n + i
    }
    pub fn m(&self, k: usize, i: usize) -> usize {
        self.p(k, i) + self.n
    }
    pub fn t(&self, k: usize) -> usize {
        self.k * (self.nz() + 2 * self.n) + k
    }
    pub fn n_vars(&self) -> usize {
        self.k * (self.nz() + 2 * self.n) + if self.stability { self.k } else { 0 }
    }
    pub fn n_eq(&self) -> usize {
        self.k * self.n
    }
    pub fn n_ineq(&self) -> usize {
        let per =
            self.joint_rows + 2 * 2 * self.n + 2 * self.n + if self.stability { 2 } else { 0 };
        self.k * per
    }
}

/// Everything the assembly reads besides the stages.
pub(crate) struct Inputs<'a> {
    pub layout: Layout,
    pub limits: &'a JointConstraints,
    /// Plan `z` (K x 3N).
    pub z: &'a [f64],
    /// Measured joints `q_0` (2N).
    pub q0: &'a [f64],
    /// Step weights R per joint (2N).
    pub r_weight: &'a [f64],
    pub damping: f64,
    /// Marquardt factor: the diagonal of the Gauss-Newton Hessian is scaled by `1 + lm`.
    pub lm: f64,
    pub ts: f64,
    pub bc_penalty: f64,
    pub stab_margin: f64,
    pub stab_penalty: f64,
}

/// Receives the entries of a matrix in the assembly's fixed order.
pub(crate) trait Sink {
    fn add(&mut self, row: usize, col: usize, v: f64);
}

struct Recorder(Vec<(usize, usize)>);
impl Sink for Recorder {
    fn add(&mut self, row: usize, col: usize, _v: f64) {
        self.0.push((row, col));
    }
}

struct Writer<'a> {
    map: &'a [usize],
    nz: &'a mut [f64],
    at: usize,
}
impl Sink for Writer<'_> {
    fn add(&mut self, _row: usize, _col: usize, v: f64) {
        self.nz[self.map[self.at]] += v;
        self.at += 1;
    }
}

/// Upper triangle of the Gauss-Newton Hessian.
pub(crate) fn assemble_p(inp: &Inputs, stages: &[Stage], s: &mut impl Sink) {
    let l = inp.layout;
    let (nz, nj) = (l.nz(), 2 * l.n);
    for k in 0..l.k {
        let st = &stages[k];
        // step-weight multiplicity: dq_k and (k < K-1) dq_{k+1} both contain q_k
        let mult = if k + 1 < l.k { 2.0 } else { 1.0 };
        for b in 0..nz {
            for a in 0..=b {
                let mut v = 0.0;
                for r in 0..3 {
                    v += st.jr[(r, a)] * st.jr[(r, b)];
                }
                if a == b {
                    if a < nj {
                        v += mult * inp.r_weight[a];
                    }
                    v = v * (1.0 + inp.lm) + inp.damping;
                }
                s.add(l.d(k, a), l.d(k, b), v);
            }
            if k > 0 && b < nj {
                s.add(l.d(k - 1, b), l.d(k, b), -inp.r_weight[b]);
            }
        }
    }
}

/// The linear term: `J^T r + R dq-chain` for the steps, penalties for the slacks.
pub(crate) fn assemble_q(inp: &Inputs, stages: &[Stage], q: &mut [f64]) {
    let l = inp.layout;
    let (nz, nj) = (l.nz(), 2 * l.n);
    q.iter_mut().for_each(|v| *v = 0.0);
    for k in 0..l.k {
        let st = &stages[k];
        for a in 0..nz {
            let mut v = 0.0;
            for r in 0..3 {
                v += st.jr[(r, a)] * st.r[r];
            }
            q[l.d(k, a)] = v;
        }
        for j in 0..nj {
            let prev = if k == 0 {
                inp.q0[j]
            } else {
                inp.z[l.d(k - 1, j)]
            };
            let dq = inp.z[l.d(k, j)] - prev;
            q[l.d(k, j)] += inp.r_weight[j] * dq;
            if k + 1 < l.k {
                let dq_next = inp.z[l.d(k + 1, j)] - inp.z[l.d(k, j)];
                q[l.d(k, j)] -= inp.r_weight[j] * dq_next;
            }
        }
        for i in 0..l.n {
            q[l.p(k, i)] = inp.bc_penalty;
            q[l.m(k, i)] = inp.bc_penalty;
        }
        if l.stability {
            q[l.t(k)] = inp.stab_penalty;
        }
    }
}

/// Constraint matrix: equality rows first, then the nonnegative-cone rows.
pub(crate) fn assemble_a(inp: &Inputs, stages: &[Stage], s: &mut impl Sink) {
    let l = inp.layout;
    let (nz, nj) = (l.nz(), 2 * l.n);
    for k in 0..l.k {
        for i in 0..l.n {
            let row = k * l.n + i;
            for j in 0..nz {
                s.add(row, l.d(k, j), stages[k].de[(i, j)]);
            }
            s.add(row, l.p(k, i), -1.0);
            s.add(row, l.m(k, i), 1.0);
        }
    }
    let mut row = l.n_eq();
    for k in 0..l.k {
        for r in inp.limits.rows() {
            for &(j, c) in &r.coef[..r.len] {
                s.add(row, l.d(k, j), c);
            }
            row += 1;
        }
        for j in 0..nj {
            for sign in [1.0, -1.0] {
                s.add(row, l.d(k, j), sign);
                if k > 0 {
                    s.add(row, l.d(k - 1, j), -sign);
                }
                row += 1;
            }
        }
        for i in 0..l.n {
            s.add(row, l.p(k, i), -1.0);
            s.add(row + 1, l.m(k, i), -1.0);
            row += 2;
        }
        if l.stability {
            for j in 0..nz {
                s.add(row, l.d(k, j), -stages[k].dstab[j]);
            }
            s.add(row, l.t(k), -1.0);
            s.add(row + 1, l.t(k), -1.0);
            row += 2;
        }
    }
}

/// Right-hand side, in the row order of [`assemble_a`].
pub(crate) fn assemble_b(inp: &Inputs, stages: &[Stage], b: &mut [f64]) {
    let l = inp.layout;
    let (nz, nj) = (l.nz(), 2 * l.n);
    for k in 0..l.k {
        for i in 0..l.n {
            b[k * l.n + i] = -stages[k].e[i];
        }
    }
    let mut row = l.n_eq();
    for k in 0..l.k {
        let zk = &inp.z[k * nz..(k + 1) * nz];
        for r in inp.limits.rows() {
            b[row] = -r.excess(zk) - BACKOFF;
            row += 1;
        }
        for j in 0..nj {
            let prev = if k == 0 {
                inp.q0[j]
            } else {
                inp.z[l.d(k - 1, j)]
            };
            let dq = zk[j] - prev;
            let m = inp.limits.rate(j) * inp.ts - BACKOFF;
            b[row] = m - dq;
            b[row + 1] = m + dq;
            row += 2;
        }
        for _ in 0..2 * l.n {
            b[row] = 0.0;
            row += 1;
        }
        if l.stability {
            b[row] = stages[k].stab - inp.stab_margin;
            b[row + 1] = 0.0;
            row += 2;
        }
    }
}

/// P, q, A, b and the cones, as Clarabel takes them.
type QpData<'a> = (
    &'a CscMatrix<f64>,
    &'a Vec<f64>,
    &'a CscMatrix<f64>,
    &'a Vec<f64>,
    &'a [SupportedConeT<f64>],
);

/// The QP data in Clarabel's form and the persistent solver.
pub(crate) struct Qp {
    p_map: Vec<usize>,
    a_map: Vec<usize>,
    pub p: CscMatrix<f64>,
    pub a: CscMatrix<f64>,
    pub q: Vec<f64>,
    pub b: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
    settings: DefaultSettings<f64>,
    solver: Option<DefaultSolver<f64>>,
    /// The same QP with Clarabel's iterative refinement, for the rare solves the fast solver
    /// does not finish (built with the first solve; updated in place).
    robust: Option<DefaultSolver<f64>>,
    robust_settings: DefaultSettings<f64>,
    /// Whether the last solution came from `robust`.
    used_robust: bool,
    /// The predicted active set's factorisation ([`Qp::predict`]); `None` for QPs too large for
    /// its dense buffers.
    predicted: Option<ActiveSet>,
    /// Whether the last solution came from the predicted active set.
    used_predicted: bool,
    /// Interior-point solves so far (each solver run, the robust retries and the predictions
    /// included), and QPs solved from the predicted active set.
    pub solves: u64,
    pub predicted_solves: u64,
}

/// CSC matrix with the pattern of `entries` (order of first appearance kept in the map).
fn pattern(rows: usize, cols: usize, entries: &[(usize, usize)]) -> (CscMatrix<f64>, Vec<usize>) {
    let mut order: Vec<usize> = (0..entries.len()).collect();
    order.sort_by_key(|&i| (entries[i].1, entries[i].0));
    let mut colptr = vec![0usize; cols + 1];
    let mut rowval = Vec::with_capacity(entries.len());
    let mut map = vec![0usize; entries.len()];
    let mut last: Option<(usize, usize)> = None;
    for &i in &order {
        let (r, c) = entries[i];
        if last != Some((r, c)) {
            rowval.push(r);
            colptr[c + 1] += 1;
            last = Some((r, c));
        }
        map[i] = rowval.len() - 1;
    }
    for c in 0..cols {
        colptr[c + 1] += colptr[c];
    }
    let nnz = rowval.len();
    (
        CscMatrix::new(rows, cols, colptr, rowval, vec![0.0; nnz]),
        map,
    )
}

impl Qp {
    /// The pattern for `inp.layout` (allocates; once per controller).
    pub fn new(inp: &Inputs, tol: f64, max_iter: u32) -> Qp {
        let l = inp.layout;
        let zero = vec![Stage::default(); l.k];
        let mut rec = Recorder(Vec::new());
        assemble_p(inp, &zero, &mut rec);
        let (p, p_map) = pattern(l.n_vars(), l.n_vars(), &rec.0);
        let mut rec = Recorder(Vec::new());
        assemble_a(inp, &zero, &mut rec);
        let (a, a_map) = pattern(l.n_eq() + l.n_ineq(), l.n_vars(), &rec.0);
        let settings = DefaultSettings {
            verbose: false,
            presolve_enable: false,
            max_iter,
            tol_gap_abs: tol,
            tol_gap_rel: tol,
            tol_feas: tol,
            tol_infeas_abs: tol,
            tol_infeas_rel: tol,
            // Measured on the bench's RTI workload (K = 5, callgrind, 100 samples): with
            // Clarabel's Ruiz equilibration and iterative refinement both off, 1058M -> 672M
            // instructions and 13.1 -> 12.0 interior-point iterations per QP (refinement off
            // alone: 15.4 iterations; equilibration off alone: 12.6). The IPM measures its
            // residuals on the unregularised data, so a KKT solve without refinement only
            // makes a Newton direction inexact (by the 1e-8 static regularisation); the
            // gap and feasibility tolerances above hold at the returned solution.
            equilibrate_enable: false,
            iterative_refinement_enable: false,
            ..DefaultSettings::default()
        };
        Qp {
            p_map,
            a_map,
            p,
            a,
            q: vec![0.0; l.n_vars()],
            b: vec![0.0; l.n_eq() + l.n_ineq()],
            cones: vec![
                SupportedConeT::ZeroConeT(l.n_eq()),
                SupportedConeT::NonnegativeConeT(l.n_ineq()),
            ],
            robust_settings: DefaultSettings {
                iterative_refinement_enable: true,
                ..settings.clone()
            },
            settings,
            solver: None,
            robust: None,
            used_robust: false,
            predicted: ActiveSet::new(l.n_vars(), l.n_eq() + l.n_ineq(), l.n_eq()),
            used_predicted: false,
            solves: 0,
            predicted_solves: 0,
        }
    }

    /// Fills all data from the stages (P, A, q, b). Does not allocate.
    pub fn fill(&mut self, inp: &Inputs, stages: &[Stage]) {
        if let Some(a) = &mut self.predicted {
            a.invalidate();
        }
        self.p.nzval.iter_mut().for_each(|v| *v = 0.0);
        let mut w = Writer {
            map: &self.p_map,
            nz: &mut self.p.nzval,
            at: 0,
        };
        assemble_p(inp, stages, &mut w);
        self.a.nzval.iter_mut().for_each(|v| *v = 0.0);
        let mut w = Writer {
            map: &self.a_map,
            nz: &mut self.a.nzval,
            at: 0,
        };
        assemble_a(inp, stages, &mut w);
        self.fill_vectors(inp, stages);
    }

    /// Fills only q and b (the parts that change with the measurement). Does not allocate.
    pub fn fill_vectors(&mut self, inp: &Inputs, stages: &[Stage]) {
        assemble_q(inp, stages, &mut self.q);
        assemble_b(inp, stages, &mut self.b);
    }

    /// Solves the QP with the current data; the solver is built at the first call (with the
    /// data of that call, which also fixes Clarabel's equilibration) and updated in place
    /// afterwards. A solve that does not end `Solved` (an `AlmostSolved` solution meets the rows
    /// only to Clarabel's reduced tolerance, 1e-4 relative) is repeated by a second solver with
    /// iterative refinement, whose result counts when it is better. Returns the status; the
    /// solution is in [`Qp::x`].
    pub fn solve(&mut self) -> Result<SolverStatus> {
        let data = (&self.p, &self.q, &self.a, &self.b, &self.cones[..]);
        if self.robust.is_none() {
            // built with the first solve (which allocates anyway), so that a later fallback
            // does not allocate
            self.robust = Some(Self::build(&self.robust_settings, data)?);
        }
        self.solves += 1;
        let first = Self::run(&mut self.solver, &self.settings, data)?;
        self.used_robust = false;
        self.used_predicted = false;
        if first == SolverStatus::Solved {
            return Ok(first);
        }
        self.solves += 1;
        let second = Self::run(&mut self.robust, &self.robust_settings, data)?;
        match second {
            SolverStatus::Solved => {
                self.used_robust = true;
                Ok(SolverStatus::Solved)
            }
            SolverStatus::AlmostSolved if first != SolverStatus::AlmostSolved => {
                self.used_robust = true;
                Ok(SolverStatus::AlmostSolved)
            }
            _ => Ok(first),
        }
    }

    /// A solver for the current data.
    fn build(
        settings: &DefaultSettings<f64>,
        (p, q, a, b, cones): QpData,
    ) -> Result<DefaultSolver<f64>> {
        DefaultSolver::new(p, q, a, b, cones, settings.clone())
            .map_err(|e| MpcError::Qp(format!("{e:?}")))
    }

    /// Builds (first call) or updates `solver` with the current data and solves.
    fn run(
        solver: &mut Option<DefaultSolver<f64>>,
        settings: &DefaultSettings<f64>,
        data: QpData,
    ) -> Result<SolverStatus> {
        match solver {
            None => *solver = Some(Self::build(settings, data)?),
            Some(s) => {
                let (p, q, a, b, _) = data;
                s.update_P(&p.nzval)
                    .and_then(|_| s.update_A(&a.nzval))
                    .and_then(|_| s.update_q(q))
                    .and_then(|_| s.update_b(b))
                    .map_err(|e| MpcError::Qp(format!("{e:?}")))?;
            }
        }
        let s = solver.as_mut().expect("built above");
        s.solve();
        Ok(s.solution.status)
    }

    /// Solves the QP for the current (predicted) vectors and keeps the factorisation of its
    /// solution's active set for [`Qp::solve_predicted`] with the same matrices. True when a
    /// prediction is held. Does not allocate (after the first solve).
    pub fn predict(&mut self) -> Result<bool> {
        if self.predicted.is_none() {
            return Ok(false);
        }
        if self.solve()? != SolverStatus::Solved {
            return Ok(false);
        }
        let last = if self.used_robust {
            self.robust.as_ref()
        } else {
            self.solver.as_ref()
        };
        let (Some(sol), Some(pred)) = (last.map(|s| &s.solution), self.predicted.as_mut()) else {
            return Ok(false);
        };
        Ok(pred.factor(&self.p, &self.a, &sol.s, &sol.z))
    }

    /// The QP's solution for the current vectors from the predicted active set, when it is
    /// still the solution's (see [`crate::active_set`]); false otherwise (then call
    /// [`Qp::solve`]). The prediction is used once. Does not allocate.
    pub fn solve_predicted(&mut self) -> bool {
        let Some(pred) = self.predicted.as_mut() else {
            return false;
        };
        let ok = pred.solve(&self.p, &self.q, &self.a, &self.b);
        pred.invalidate();
        self.used_predicted = ok;
        self.predicted_solves += u64::from(ok);
        ok
    }

    fn last(&self) -> Option<&DefaultSolver<f64>> {
        if self.used_robust {
            self.robust.as_ref()
        } else {
            self.solver.as_ref()
        }
    }

    /// Primal solution of the last solve.
    pub fn x(&self) -> &[f64] {
        if self.used_predicted
            && let Some(p) = &self.predicted
        {
            return &p.x;
        }
        self.last().map(|s| &s.solution.x[..]).unwrap_or(&[])
    }

    /// Interior-point iterations of the last solve (0 when it came from the predicted active
    /// set).
    pub fn iterations(&self) -> u32 {
        if self.used_predicted {
            return 0;
        }
        self.last().map(|s| s.solution.iterations).unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ctr_model::Robot;
    use rand::{Rng, SeedableRng};

    fn random_inputs(
        l: Layout,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> (Vec<Stage>, Vec<f64>, Vec<f64>) {
        let nz = l.nz();
        let mut stages = vec![Stage::default(); l.k];
        for st in &mut stages {
            for r in 0..3 {
                st.r[r] = rng.random_range(-1.0..1.0);
                for j in 0..nz {
                    st.jr[(r, j)] = rng.random_range(-1.0..1.0);
                }
            }
            for i in 0..l.n {
                st.e[i] = rng.random_range(-1.0..1.0);
                for j in 0..nz {
                    st.de[(i, j)] = rng.random_range(-1.0..1.0);
                }
            }
            st.stab = rng.random_range(0.0..1.0);
            for j in 0..nz {
                st.dstab[j] = rng.random_range(-1.0..1.0);
            }
        }
        let z: Vec<f64> = (0..l.k * nz).map(|_| rng.random_range(-0.3..0.0)).collect();
        let q0: Vec<f64> = (0..2 * l.n).map(|_| rng.random_range(-0.3..0.0)).collect();
        (stages, z, q0)
    }

    fn csc_dense(m: &CscMatrix<f64>) -> Vec<f64> {
        let mut d = vec![0.0; m.m * m.n];
        for c in 0..m.n {
            for i in m.colptr[c]..m.colptr[c + 1] {
                d[m.rowval[i] * m.n + c] += m.nzval[i];
            }
        }
        d
    }

    /// The sparse assembly equals an independent dense construction of the same QP:
    /// H = sum_k J_k^T J_k + D^T R D + damping I (D the joint-step difference operator),
    /// g = J^T r + D^T R (D z - [q0; 0...]), and the constraint rows written out directly.
    #[test]
    fn sparse_assembly_equals_a_dense_reference() {
        let robot = Robot::khadem2020();
        let limits = JointConstraints::new(&robot);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for (k, stability) in [(2, false), (5, true), (3, true)] {
            let l = Layout {
                n: 3,
                k,
                joint_rows: limits.rows().len(),
                stability,
            };
            let (stages, z, q0) = random_inputs(l, &mut rng);
            let rw: Vec<f64> = (0..6).map(|j| 1.0 + j as f64).collect();
            let inp = Inputs {
                layout: l,
                limits: &limits,
                z: &z,
                q0: &q0,
                r_weight: &rw,
                damping: 1e-3,
                lm: 0.0,
                ts: 0.15,
                bc_penalty: 50.0,
                stab_margin: 0.2,
                stab_penalty: 7.0,
            };
            let mut qp = Qp::new(&inp, 1e-9, 100);
            qp.fill(&inp, &stages);
            let nv = l.n_vars();
            let nz = l.nz();
            // dense reference Hessian (full), compare upper triangle
            let mut h = vec![0.0; nv * nv];
            for kk in 0..k {
                for a in 0..nz {
                    for b in 0..nz {
                        let mut v = 0.0;
                        for r in 0..3 {
                            v += stages[kk].jr[(r, a)] * stages[kk].jr[(r, b)];
                        }
                        h[(kk * nz + a) * nv + kk * nz + b] += v;
                    }
                    h[(kk * nz + a) * nv + kk * nz + a] += 1e-3;
                }
            }
            // D^T R D with D rows dq_k = q_k - q_{k-1}
            for kk in 0..k {
                for j in 0..6 {
                    let cur = kk * nz + j;
                    h[cur * nv + cur] += rw[j];
                    if kk > 0 {
                        let prev = (kk - 1) * nz + j;
                        h[prev * nv + prev] += rw[j];
                        h[prev * nv + cur] -= rw[j];
                        h[cur * nv + prev] -= rw[j];
                    }
                }
            }
            let p = csc_dense(&qp.p);
            for r in 0..nv {
                for c in 0..nv {
                    let want = if r <= c { h[r * nv + c] } else { 0.0 };
                    assert!((p[r * nv + c] - want).abs() < 1e-12, "P[{r},{c}]");
                }
            }
            // gradient
            for kk in 0..k {
                for a in 0..nz {
                    let mut g = 0.0;
                    for r in 0..3 {
                        g += stages[kk].jr[(r, a)] * stages[kk].r[r];
                    }
                    if a < 6 {
                        let prev = if kk == 0 { q0[a] } else { z[(kk - 1) * nz + a] };
                        g += rw[a] * (z[kk * nz + a] - prev);
                        if kk + 1 < k {
                            g -= rw[a] * (z[(kk + 1) * nz + a] - z[kk * nz + a]);
                        }
                    }
                    assert!((qp.q[kk * nz + a] - g).abs() < 1e-12);
                }
            }
            assert!(qp.q[l.p(0, 0)] == 50.0 && qp.q[l.m(k - 1, 2)] == 50.0);
            // constraint rows: check A x and b on random x against direct formulas
            let a = csc_dense(&qp.a);
            let x: Vec<f64> = (0..nv).map(|_| rng.random_range(-1.0..1.0)).collect();
            let ax: Vec<f64> = (0..qp.a.m)
                .map(|r| (0..nv).map(|c| a[r * nv + c] * x[c]).sum())
                .collect();
            let mut row = 0;
            for kk in 0..k {
                for i in 0..3 {
                    let mut v = -x[l.p(kk, i)] + x[l.m(kk, i)];
                    for j in 0..nz {
                        v += stages[kk].de[(i, j)] * x[kk * nz + j];
                    }
                    assert!((ax[row] - v).abs() < 1e-12);
                    assert_eq!(qp.b[row], -stages[kk].e[i]);
                    row += 1;
                }
            }
            for kk in 0..k {
                let zk = &z[kk * nz..kk * nz + 6];
                let xk = &x[kk * nz..kk * nz + 6];
                for r in limits.rows() {
                    let (mut v, mut gz) = (0.0, 0.0);
                    for &(j, c) in &r.coef[..r.len] {
                        v += c * xk[j];
                        gz += c * zk[j];
                    }
                    assert!((ax[row] - v).abs() < 1e-12);
                    assert!((qp.b[row] - (r.rhs - gz - BACKOFF)).abs() < 1e-12);
                    row += 1;
                }
                for j in 0..6 {
                    let dx = x[kk * nz + j] - if kk > 0 { x[(kk - 1) * nz + j] } else { 0.0 };
                    let prev = if kk == 0 { q0[j] } else { z[(kk - 1) * nz + j] };
                    let m = limits.rate(j) * 0.15 - BACKOFF;
                    assert!((ax[row] - dx).abs() < 1e-12 && (ax[row + 1] + dx).abs() < 1e-12);
                    assert!((qp.b[row] - (m - (z[kk * nz + j] - prev))).abs() < 1e-12);
                    assert!((qp.b[row + 1] - (m + (z[kk * nz + j] - prev))).abs() < 1e-12);
                    row += 2;
                }
                for i in 0..3 {
                    assert_eq!(ax[row], -x[l.p(kk, i)]);
                    assert_eq!(ax[row + 1], -x[l.m(kk, i)]);
                    row += 2;
                }
                if stability {
                    let mut v = -x[l.t(kk)];
                    for j in 0..nz {
                        v -= stages[kk].dstab[j] * x[kk * nz + j];
                    }
                    assert!((ax[row] - v).abs() < 1e-12);
                    assert!((qp.b[row] - (stages[kk].stab - 0.2)).abs() < 1e-12);
                    assert_eq!(ax[row + 1], -x[l.t(kk)]);
                    row += 2;
                }
            }
            assert_eq!(row, qp.a.m);
        }
    }

    /// A solve that the fast solver does not finish (here: cut to 3 interior-point iterations)
    /// is repeated by the solver with refinement, and its solution is the one returned; a
    /// fresh solver on the same data agrees with it.
    #[test]
    fn an_unfinished_solve_is_repeated_with_refinement_and_its_solution_returned() {
        let robot = Robot::khadem2020();
        let limits = JointConstraints::new(&robot);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let l = Layout {
            n: 3,
            k: 5,
            joint_rows: limits.rows().len(),
            stability: false,
        };
        let nz = l.nz();
        let mut stages = vec![Stage::default(); l.k];
        for st in &mut stages {
            for r in 0..3 {
                st.r[r] = rng.random_range(-1.0..1.0);
                for j in 0..nz {
                    st.jr[(r, j)] = 1e3 * rng.random_range(-1.0..1.0);
                }
            }
            for i in 0..3 {
                st.e[i] = 1e-3 * rng.random_range(-1.0..1.0);
                for j in 0..nz {
                    st.de[(i, j)] = 10.0 * rng.random_range(-1.0..1.0);
                }
            }
        }
        let q0 = [-0.33, -0.25, -0.12, 0.3, -0.2, 0.1];
        let mut z = Vec::new();
        for _ in 0..l.k {
            z.extend_from_slice(&q0);
            z.extend_from_slice(&[0.0, 0.0, 0.0]);
        }
        let rw = [1e3, 1e3, 1e3, 0.1, 0.1, 0.1];
        let inp = Inputs {
            layout: l,
            limits: &limits,
            z: &z,
            q0: &q0,
            r_weight: &rw,
            damping: 1e-6,
            lm: 0.0,
            ts: 0.15,
            bc_penalty: 1e4,
            stab_margin: 0.0,
            stab_penalty: 0.0,
        };
        let mut reference = Qp::new(&inp, 1e-9, 100);
        reference.fill(&inp, &stages);
        assert_eq!(reference.solve().unwrap(), SolverStatus::Solved);
        assert!(!reference.used_robust);
        let mut qp = Qp::new(&inp, 1e-9, 100);
        qp.settings.max_iter = 3;
        qp.fill(&inp, &stages);
        assert_eq!(qp.solve().unwrap(), SolverStatus::Solved);
        let fast = qp.solver.as_ref().unwrap();
        assert_eq!(fast.solution.status, SolverStatus::MaxIterations);
        assert!(qp.used_robust);
        assert!(qp.iterations() > 3);
        let dev = qp
            .x()
            .iter()
            .zip(reference.x())
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        let far = fast
            .solution
            .x
            .iter()
            .zip(reference.x())
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(dev < 1e-6 && far > 10.0 * dev, "{dev} {far}");
    }
}
