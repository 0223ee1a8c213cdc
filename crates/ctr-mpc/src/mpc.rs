//! The nonlinear MPC of Khadem et al. (T-RO 2020) by sequential quadratic programming.
//!
//! Decision variables `z_k = [q_k (2N), psi_k (N)]`, k = 1..K (shooting: one IVP per step,
//! the base torsions are unknowns and the distal boundary conditions `e(q_k, psi_k) = 0` are
//! equality constraints). Cost `sum_k |W^(1/2) (tip(z_k) + d - x_d(t_k))|^2 + sum_k dq_k^T R dq_k`
//! with the output disturbance `d = x_meas - tip(q_meas, psi_meas)` (psi_meas: the nominal
//! model's equilibrium on the branch followed along the measured joints). Joint limits and
//! rate limits are linear inequality rows.
//!
//! Each SQP iteration linearises the model exactly (forward-mode derivatives of the IVP),
//! builds a Gauss-Newton QP with Levenberg damping and elastic slacks on the boundary-condition
//! rows, solves it with Clarabel (built once, updated in place), and takes a step along it with
//! an l1-merit backtracking line search. Real-time iteration splits this into
//! [`Mpc::prepare`] (shift, linearise, assemble matrices) and [`Mpc::feedback`] (measurement in,
//! one QP, command out).

use std::time::Instant;

use clarabel::solver::SolverStatus;
use ctr_model::{
    Equilibrium, IvpDerivatives, MAX_IVP_INPUTS, MAX_JOINTS, MAX_TUBES, ModelSettings, Robot,
    follow, ivp, ivp_derivatives, residual_jacobian, residual_psi_jacobian, solve,
};
use nalgebra::{SMatrix, Vector3};

use crate::constraints::JointConstraints;
use crate::controller::{ControlStep, Controller, HoldReason, StepStatus, check_inputs};
use crate::error::Result;
use crate::qp::{Inputs, Layout, Qp, Stage};
use crate::settings::{MpcSettings, SolveMode};

/// Signed elastic stability measure of `de/dpsi` (the N x N block of `de` at columns 2N..3N):
/// `sign(det) * sigma_min`, as [`ctr_model::Stability::measure`]. Does not allocate.
pub fn stability_measure(de: &SMatrix<f64, MAX_TUBES, MAX_IVP_INPUTS>, n: usize) -> f64 {
    measure_of(&padded(n, |i, j| de[(i, 2 * n + j)]))
}

/// [`stability_measure`] of `de/dpsi` itself (its N x N block at the top left, as
/// [`ctr_model::residual_psi_jacobian`] writes it). Does not allocate.
pub fn stability_measure_psi(de_dpsi: &SMatrix<f64, MAX_TUBES, MAX_TUBES>, n: usize) -> f64 {
    measure_of(&padded(n, |i, j| de_dpsi[(i, j)]))
}

/// The N x N matrix `entry(i, j)` in a `MAX_TUBES` square whose unused dimensions are padded
/// with a large diagonal: it changes neither the sign of the determinant nor the smallest
/// singular value.
fn padded(n: usize, entry: impl Fn(usize, usize) -> f64) -> SMatrix<f64, MAX_TUBES, MAX_TUBES> {
    let mut m = SMatrix::<f64, MAX_TUBES, MAX_TUBES>::identity() * 1e12;
    for i in 0..n {
        for j in 0..n {
            m[(i, j)] = entry(i, j);
        }
    }
    m
}

/// Step (1/m) along the unit singular vector `v` of the base torsions for the second derivatives
/// in the stability measure's gradient: a forward difference of exact first derivatives.
const STAB_GRADIENT_EPS: f64 = 1e-6;

/// `(sign(det M), u, v)` of `M = de/dpsi` (the N x N block of `de` at columns 2N..3N): the left
/// and right singular vectors of its smallest singular value, so that the measure is
/// `sign * u^T M v`. None when the decomposition fails (non-finite entries). Does not allocate.
fn stability_vectors(
    de: &SMatrix<f64, MAX_TUBES, MAX_IVP_INPUTS>,
    n: usize,
) -> Option<(f64, [f64; MAX_TUBES], [f64; MAX_TUBES])> {
    let m = padded(n, |i, j| de[(i, 2 * n + j)]);
    if m.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let det = m.determinant();
    let svd = m.svd(true, true);
    let (u_all, vt) = (svd.u?, svd.v_t?);
    let imin = (0..MAX_TUBES)
        .min_by(|&a, &b| svd.singular_values[a].total_cmp(&svd.singular_values[b]))?;
    let mut u = [0.0; MAX_TUBES];
    let mut v = [0.0; MAX_TUBES];
    for i in 0..n {
        u[i] = u_all[(i, imin)];
        v[i] = vt[(imin, i)];
    }
    Some((det.signum(), u, v))
}

/// `sign(det m) * sigma_min(m)` of a padded matrix; NaN when either is.
fn measure_of(m: &SMatrix<f64, MAX_TUBES, MAX_TUBES>) -> f64 {
    let det = m.determinant();
    let sv = m.singular_values();
    let smin = sv.iter().cloned().fold(f64::INFINITY, f64::min);
    if det.is_nan() || smin.is_nan() {
        return f64::NAN;
    }
    det.signum() * smin
}

/// Largest move (m or rad) by which a command that breaks a limit is brought inside instead of
/// held: the QP solver's round-off, far below any joint's motion in a sample.
const QP_ROUNDOFF: f64 = 1e-6;

/// The merit function's parts at a trial plan.
#[derive(Debug, Clone, Copy)]
struct Merit {
    /// Tracking and step cost (no penalties).
    cost: f64,
    /// `cost + mu |e|_1 + mu_s sum max(0, margin - stab)`.
    phi: f64,
    /// Max-norm of the boundary conditions over the plan.
    e_max: f64,
    /// Max-norm of the first step's boundary conditions.
    e_first: f64,
}

/// The NMPC controller: settings, a nominal robot model, and every buffer it needs (allocated
/// once in [`Mpc::new`]; warm steps do not allocate).
pub struct Mpc {
    robot: Robot,
    model: ModelSettings,
    settings: MpcSettings,
    limits: JointConstraints,
    layout: Layout,
    r_weight: Vec<f64>,
    w_sqrt: [f64; 3],
    /// Plan, K x 3N.
    z: Vec<f64>,
    z_trial: Vec<f64>,
    /// Boundary conditions of every stage at `z_trial` (from [`Mpc::merit_trial`]).
    e_trial: Vec<[f64; MAX_TUBES]>,
    stages: Vec<Stage>,
    /// Model tips at the plan (no disturbance).
    tips: Vec<Vector3<f64>>,
    scratch: IvpDerivatives,
    qp: Qp,
    meas: Option<Equilibrium>,
    /// An equilibrium offered for the next step ([`Controller::offer_equilibrium`]).
    offered: Option<Equilibrium>,
    q0: [f64; MAX_JOINTS],
    disturbance: Vector3<f64>,
    reference: Vec<Vector3<f64>>,
    has_plan: bool,
    shift_pending: bool,
    prepared: bool,
    prepare_time: f64,
    /// Adaptive Marquardt factor (grows when the line search cuts the step, shrinks when
    /// full steps are accepted).
    lm: f64,
    /// Converged mode stops at `deadline_s` of wall-clock time (see
    /// [`Mpc::set_wall_clock_deadline`]).
    wall_clock_deadline: bool,
    /// Second-order corrections accepted by the line search.
    corrections: u64,
}

impl std::fmt::Debug for Mpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mpc")
            .field("robot", &self.robot.name())
            .field("settings", &self.settings)
            .field("has_plan", &self.has_plan)
            .finish()
    }
}

impl Mpc {
    /// A controller for `robot` (the nominal model) with validated settings. Allocates every
    /// buffer (and the QP pattern) here.
    ///
    /// # Errors
    /// Invalid MPC or model settings.
    pub fn new(robot: Robot, model: ModelSettings, settings: MpcSettings) -> Result<Mpc> {
        settings.validate()?;
        model.validate()?;
        let n = robot.n_tubes();
        let limits = JointConstraints::new(&robot);
        let layout = Layout {
            n,
            k: settings.horizon,
            joint_rows: limits.rows().len(),
            stability: settings.stability_margin > 0.0,
        };
        let nz = 3 * n;
        let mut r_weight = vec![0.0; 2 * n];
        for j in 0..n {
            r_weight[j] = settings.translation_step_weight_1_m2;
            r_weight[n + j] = settings.rotation_step_weight_1_rad2;
        }
        let z = vec![0.0; settings.horizon * nz];
        let q0 = [0.0; MAX_JOINTS];
        let qp = {
            let inp = Inputs {
                layout,
                limits: &limits,
                z: &z,
                q0: &q0[..2 * n],
                r_weight: &r_weight,
                damping: settings.levenberg_damping,
                lm: 0.0,
                ts: settings.sample_time_s,
                bc_penalty: settings.bc_penalty,
                stab_margin: settings.stability_margin,
                stab_penalty: settings.stability_penalty,
            };
            Qp::new(&inp, settings.qp_tolerance, settings.qp_max_iterations)
        };
        let w_sqrt = settings.tip_weight_1_m2.map(f64::sqrt);
        Ok(Mpc {
            layout,
            limits,
            r_weight,
            w_sqrt,
            z_trial: z.clone(),
            e_trial: vec![[0.0; MAX_TUBES]; settings.horizon],
            corrections: 0,
            z,
            stages: vec![Stage::default(); settings.horizon],
            tips: vec![Vector3::zeros(); settings.horizon],
            scratch: IvpDerivatives::default(),
            qp,
            meas: None,
            offered: None,
            q0,
            disturbance: Vector3::zeros(),
            reference: vec![Vector3::zeros(); settings.horizon],
            has_plan: false,
            shift_pending: false,
            prepared: false,
            prepare_time: 0.0,
            lm: 0.0,
            wall_clock_deadline: true,
            robot,
            model,
            settings,
        })
    }

    /// Whether the converged mode stops iterating at the settings' `deadline_s` of wall-clock
    /// time (default: yes, as a real-time loop must). Off, it iterates to convergence or to
    /// `max_iterations` only, so that its results do not depend on the machine's speed: the
    /// simulator's deterministic runs. The real-time iteration mode is not affected.
    pub fn set_wall_clock_deadline(&mut self, on: bool) {
        self.wall_clock_deadline = on;
    }

    /// Whether the converged mode stops at its wall-clock deadline (see
    /// [`Mpc::set_wall_clock_deadline`]).
    pub fn wall_clock_deadline(&self) -> bool {
        self.wall_clock_deadline
    }

    /// The settings.
    pub fn settings(&self) -> &MpcSettings {
        &self.settings
    }

    /// The nominal robot.
    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    /// Planned joints of step `k` (0-based, k < K; 2N).
    pub fn plan_q(&self, k: usize) -> &[f64] {
        let nz = self.layout.nz();
        &self.z[k * nz..k * nz + 2 * self.layout.n]
    }

    /// Planned base torsions of step `k` (N).
    pub fn plan_psi(&self, k: usize) -> &[f64] {
        let nz = self.layout.nz();
        &self.z[k * nz + 2 * self.layout.n..(k + 1) * nz]
    }

    /// Predicted tip of step `k` (model tip plus the disturbance estimate), as of the last
    /// linearisation.
    pub fn predicted_tip(&self, k: usize) -> Vector3<f64> {
        self.tips[k] + self.disturbance
    }

    /// The current output-disturbance estimate `d` (m).
    pub fn disturbance(&self) -> Vector3<f64> {
        self.disturbance
    }

    /// Interior-point (Clarabel) QP solves since the controller was made: every SQP
    /// iteration's, the robust retries and the preparation's predictions
    /// ([`MpcSettings::predicted_feedback`]).
    pub fn qp_solves(&self) -> u64 {
        self.qp.solves
    }

    /// Full SQP steps taken with a second-order correction since the controller was made (see
    /// [`MpcSettings::second_order_correction`]).
    pub fn second_order_corrections(&self) -> u64 {
        self.corrections
    }

    /// Feedback QPs solved from the preparation's predicted active set, without an
    /// interior-point solve, since the controller was made.
    pub fn predicted_feedbacks(&self) -> u64 {
        self.qp.predicted_solves
    }

    /// Assembles the QP from the stages: matrices and vectors, or the vectors only.
    fn fill_qp(&mut self, matrices: bool) {
        let Mpc {
            layout,
            limits,
            z,
            q0,
            r_weight,
            settings,
            stages,
            qp,
            lm,
            ..
        } = self;
        let inp = Inputs {
            layout: *layout,
            limits,
            z,
            q0: &q0[..2 * layout.n],
            r_weight,
            damping: settings.levenberg_damping,
            lm: *lm,
            ts: settings.sample_time_s,
            bc_penalty: settings.bc_penalty,
            stab_margin: settings.stability_margin,
            stab_penalty: settings.stability_penalty,
        };
        if matrices {
            qp.fill(&inp, stages);
        } else {
            qp.fill_vectors(&inp, stages);
        }
    }

    /// Linearises the model at every step of the plan and assembles the QP matrices.
    fn linearise(&mut self) -> Result<()> {
        let (n, nz) = (self.layout.n, self.layout.nz());
        for k in 0..self.layout.k {
            let zk = &self.z[k * nz..(k + 1) * nz];
            ivp_derivatives(
                &self.robot,
                &self.model,
                &zk[..2 * n],
                &zk[2 * n..],
                &mut self.scratch,
            )?;
            let st = &mut self.stages[k];
            let d = &self.scratch;
            self.tips[k] = d.value.position;
            for r in 0..3 {
                for j in 0..nz {
                    st.jr[(r, j)] = self.w_sqrt[r] * d.dtip[(r, j)];
                }
            }
            for i in 0..n {
                st.e[i] = d.value.residual[i];
                for j in 0..nz {
                    st.de[(i, j)] = d.dresidual[(i, j)];
                }
            }
            st.stab = stability_measure(&d.dresidual, n);
            if self.layout.stability {
                // Gradient of the measure s = sign(det M) sigma_min(M), M = de/dpsi: with u, v
                // the singular vectors of sigma_min, ds/dz_j = sign(det M) u^T (dM/dz_j) v, and
                // (dM/dz_j) v = d/dz_j (M v) is the derivative along z of e's derivative in the
                // direction (0, 0, v): the exact de/dz at z + eps (0, 0, v) minus the one at z,
                // over eps. One torsion pass with the 3N directions (the old forward differences
                // of s took 3N passes of the whole derivative integration).
                let Some((sign, u, v)) = stability_vectors(&st.de, n) else {
                    st.dstab[..nz].fill(0.0);
                    continue;
                };
                let mut zp = [0.0; MAX_IVP_INPUTS];
                zp[..nz].copy_from_slice(zk);
                for i in 0..n {
                    zp[2 * n + i] += STAB_GRADIENT_EPS * v[i];
                }
                let mut e = [0.0; MAX_TUBES];
                let mut jac = SMatrix::<f64, MAX_TUBES, MAX_IVP_INPUTS>::zeros();
                residual_jacobian(
                    &self.robot,
                    &self.model,
                    &zp[..2 * n],
                    &zp[2 * n..nz],
                    &mut e[..n],
                    &mut jac,
                )?;
                let st = &mut self.stages[k];
                for j in 0..nz {
                    let mut g = 0.0;
                    for i in 0..n {
                        g += u[i] * (jac[(i, j)] - st.de[(i, j)]);
                    }
                    st.dstab[j] = sign * g / STAB_GRADIENT_EPS;
                }
            }
        }
        // (the vectors are filled again with the measurement)
        self.fill_qp(true);
        Ok(())
    }

    /// Preparation step: shifts the plan by one sample (when a command went out since the last
    /// preparation), linearises the model along it and assembles the QP matrices. Call it after
    /// the command of a sample is out and before the next measurement; [`Mpc::feedback`] calls
    /// it itself when it was not called. Does not allocate.
    ///
    /// # Errors
    /// The model rejected the plan (does not happen for plans this controller made).
    pub fn prepare(&mut self) -> Result<()> {
        self.prepare_inner(self.settings.predicted_feedback && self.settings.mode == SolveMode::Rti)
    }

    /// [`Mpc::prepare`], with the next feedback's QP solved for the predicted measurement when
    /// `predict` (see [`MpcSettings::predicted_feedback`]).
    fn prepare_inner(&mut self, predict: bool) -> Result<()> {
        if !self.has_plan || self.prepared {
            return Ok(());
        }
        let t0 = Instant::now();
        if self.shift_pending {
            let nz = self.layout.nz();
            let kk = self.layout.k;
            // the stage shifted out is the command that went out
            let mut sent = [0.0; MAX_IVP_INPUTS];
            sent[..nz].copy_from_slice(&self.z[..nz]);
            self.z.copy_within(nz..kk * nz, 0);
            self.shift_pending = false;
            let mut shifted = [0.0; MAX_IVP_INPUTS];
            shifted[..nz].copy_from_slice(&self.z[(kk - 1) * nz..]);
            self.extrapolate_last_stage(&sent[..nz]);
            if self.linearise().is_ok() {
                self.prepared = true;
                if predict {
                    self.predict_feedback(&sent[..2 * self.layout.n]);
                }
                self.prepare_time = t0.elapsed().as_secs_f64();
                return Ok(());
            }
            // the model rejected the extrapolation: start the last stage where it was
            self.z[(kk - 1) * nz..].copy_from_slice(&shifted[..nz]);
        }
        let r = self.linearise();
        self.prepared = r.is_ok();
        if predict && self.prepared {
            let q0 = self.q0;
            self.predict_feedback(&q0[..2 * self.layout.n]);
        }
        self.prepare_time = t0.elapsed().as_secs_f64();
        r
    }

    /// Solves the next feedback's QP for a predicted measurement: the joints `q_pred` (the
    /// command that went out), the current disturbance and the reference one sample on (its
    /// last point held), and keeps the solution's active set factorised for the feedback
    /// ([`crate::active_set`]). A prediction that cannot be made only means that the feedback
    /// solves with Clarabel.
    fn predict_feedback(&mut self, q_pred: &[f64]) {
        let kk = self.layout.k;
        for k in 0..kk {
            let target = self.reference[(k + 1).min(kk - 1)];
            let err = self.tips[k] + self.disturbance - target;
            for r in 0..3 {
                self.stages[k].r[r] = self.w_sqrt[r] * err[r];
            }
        }
        let measured = self.q0;
        self.q0[..q_pred.len()].copy_from_slice(q_pred);
        self.fill_qp(false);
        self.q0 = measured;
        // (an error here is a solver failure; the feedback meets it again and holds)
        let _ = self.qp.predict();
    }

    /// Warm start of the last stage after the shift: linear extrapolation from the two stages
    /// before it (`sent` is the stage shifted out, used when K = 2), its joints clipped to the
    /// limits and rates around the stage before. A plan that follows a smooth reference then
    /// starts one sample ahead instead of one sample behind at its end.
    fn extrapolate_last_stage(&mut self, sent: &[f64]) {
        let (nj, nz, kk) = (2 * self.layout.n, self.layout.nz(), self.layout.k);
        let mut next = [0.0; MAX_IVP_INPUTS];
        {
            let before = if kk >= 3 {
                &self.z[(kk - 3) * nz..(kk - 2) * nz]
            } else {
                sent
            };
            let last = &self.z[(kk - 2) * nz..(kk - 1) * nz];
            for j in 0..nz {
                next[j] = 2.0 * last[j] - before[j];
            }
            if !next[..nz].iter().all(|v| v.is_finite()) {
                return;
            }
            self.limits
                .clip(&last[..nj], &mut next[..nj], self.settings.sample_time_s);
        }
        self.z[(kk - 1) * nz..kk * nz].copy_from_slice(&next[..nz]);
    }

    /// Merit function and its parts at `z_trial`; `None` when the model cannot be evaluated.
    fn merit_trial(&mut self) -> Option<Merit> {
        let (n, nz, kk) = (self.layout.n, self.layout.nz(), self.layout.k);
        let mut cost = 0.0;
        let mut pen = 0.0;
        let mut e_first = 0.0;
        let mut e_max = 0.0f64;
        for k in 0..kk {
            let zk = &self.z_trial[k * nz..(k + 1) * nz];
            let v = ivp(&self.robot, &self.model, &zk[..2 * n], &zk[2 * n..]).ok()?;
            let (tip, res) = (v.position, v.residual);
            if self.layout.stability {
                let mut e = [0.0; MAX_TUBES];
                let mut m = SMatrix::<f64, MAX_TUBES, MAX_TUBES>::zeros();
                residual_psi_jacobian(
                    &self.robot,
                    &self.model,
                    &zk[..2 * n],
                    &zk[2 * n..],
                    &mut e[..n],
                    &mut m,
                )
                .ok()?;
                let s = stability_measure_psi(&m, n);
                pen +=
                    self.settings.stability_penalty * (self.settings.stability_margin - s).max(0.0);
            }
            let err = tip + self.disturbance - self.reference[k];
            for r in 0..3 {
                let w = self.w_sqrt[r] * err[r];
                cost += 0.5 * w * w;
            }
            let mut emax = 0.0f64;
            for i in 0..n {
                pen += self.settings.bc_penalty * res[i].abs();
                emax = emax.max(res[i].abs());
            }
            self.e_trial[k][..n].copy_from_slice(&res[..n]);
            if k == 0 {
                e_first = emax;
            }
            e_max = e_max.max(emax);
            for j in 0..2 * n {
                let prev = if k == 0 {
                    self.q0[j]
                } else {
                    self.z_trial[(k - 1) * nz + j]
                };
                let dq = zk[j] - prev;
                cost += 0.5 * self.r_weight[j] * dq * dq;
            }
        }
        let phi = cost + pen;
        phi.is_finite().then_some(Merit {
            cost,
            phi,
            e_max,
            e_first,
        })
    }

    /// Second-order correction of a full step that the merit test refused (the Maratos
    /// effect: the boundary conditions' curvature, which the QP's linearisation lacks, raises
    /// the l1 penalty at `z + d`): one Newton step on every stage's base torsions from `z + d`
    /// with the linearisation's `de/dpsi`, `psi += -(de/dpsi)^-1 e(z + d)`, applied to
    /// `z_trial`. The boundary conditions are then met to third order in the step, the joints
    /// (and so every limit row) unchanged. False, with `z_trial` as it may be, when a stage's
    /// `de/dpsi` is singular (a fold) or its correction moves a base torsion by more than
    /// `max_move` (1/m: a correction is second order in the step, a larger one is a jump
    /// towards another branch). Does not allocate.
    fn second_order_correction(&mut self, max_move: f64) -> bool {
        let (n, nz) = (self.layout.n, self.layout.nz());
        for k in 0..self.layout.k {
            let st = &self.stages[k];
            let m = padded(n, |i, j| st.de[(i, 2 * n + j)]);
            let e = &self.e_trial[k];
            let rhs = nalgebra::SVector::<f64, MAX_TUBES>::from_fn(
                |i, _| if i < n { -e[i] } else { 0.0 },
            );
            let Some(d) = m.lu().solve(&rhs) else {
                return false;
            };
            if !d.iter().all(|v| v.is_finite() && v.abs() <= max_move) {
                return false;
            }
            for i in 0..n {
                self.z_trial[k * nz + 2 * n + i] += d[i];
            }
        }
        true
    }

    fn merit_at_plan(&mut self) -> Option<Merit> {
        self.z_trial.copy_from_slice(&self.z);
        self.merit_trial()
    }

    /// Objective of the QP at its solution minus its value at d = 0 (with the slacks at the
    /// current violations): the predicted change of the merit function (<= 0).
    fn predicted_change(&self) -> f64 {
        let x = self.qp.x();
        let p = &self.qp.p;
        let mut quad = 0.0;
        for c in 0..p.n {
            for i in p.colptr[c]..p.colptr[c + 1] {
                let r = p.rowval[i];
                let v = p.nzval[i] * x[r] * x[c];
                quad += if r == c { 0.5 * v } else { v };
            }
        }
        let lin: f64 = x.iter().zip(&self.qp.q).map(|(a, b)| a * b).sum();
        let mut at_zero = 0.0;
        for st in &self.stages {
            for i in 0..self.layout.n {
                at_zero += self.settings.bc_penalty * st.e[i].abs();
            }
            if self.layout.stability {
                at_zero += self.settings.stability_penalty
                    * (self.settings.stability_margin - st.stab).max(0.0);
            }
        }
        quad + lin - at_zero
    }

    /// Stationarity `|(P x)_d|_inf` (the QP's multipliers make the Lagrangian gradient equal to
    /// `-P x`) combined with the boundary-condition residual.
    fn kkt_residual(&self) -> f64 {
        let x = self.qp.x();
        let p = &self.qp.p;
        let nd = self.layout.k * self.layout.nz();
        let mut px = [0.0f64; 50 * MAX_IVP_INPUTS];
        for c in 0..nd {
            for i in p.colptr[c]..p.colptr[c + 1] {
                let r = p.rowval[i];
                if r < nd {
                    px[r] += p.nzval[i] * x[c];
                    if r != c {
                        px[c] += p.nzval[i] * x[r];
                    }
                }
            }
        }
        let stat = px[..nd].iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let bc = self
            .stages
            .iter()
            .flat_map(|s| s.e[..self.layout.n].iter())
            .fold(0.0f64, |m, v| m.max(v.abs()));
        stat.max(bc)
    }

    fn hold(&mut self, reason: HoldReason, t0: Instant, iterations: usize) -> ControlStep {
        // forget the plan: the next step starts from the measured state
        self.has_plan = false;
        self.prepared = false;
        self.shift_pending = false;
        let nj = 2 * self.layout.n;
        let mut command = [0.0; MAX_JOINTS];
        command[..nj].copy_from_slice(&self.q0[..nj]);
        ControlStep {
            n_joints: nj,
            command,
            status: StepStatus::Hold(reason),
            iterations,
            qp_iterations: 0,
            kkt_residual: f64::NAN,
            bc_residual: f64::NAN,
            compute_time_s: t0.elapsed().as_secs_f64() + self.prepare_time,
        }
    }

    /// Feedback step: takes the measurement, updates the disturbance estimate, solves the QP(s)
    /// and returns the joint target for the next sample. `reference` holds the desired tip at
    /// `t_0, t_0 + Ts, .., t_0 + K Ts` (K + 1 entries; the first is not used by the NMPC).
    /// Warm steps do not allocate (the first step solves a cold BVP and builds the QP solver).
    ///
    /// # Errors
    /// Wrong lengths or non-finite inputs. Solver failures are safe holds, not errors.
    pub fn feedback(
        &mut self,
        q_meas: &[f64],
        x_meas: &Vector3<f64>,
        reference: &[Vector3<f64>],
    ) -> Result<ControlStep> {
        let t0 = Instant::now();
        let (n, nz, kk) = (self.layout.n, self.layout.nz(), self.layout.k);
        let nj = 2 * n;
        check_inputs(nj, q_meas, x_meas, reference, kk)?;
        self.robot.check_joints(q_meas)?;
        self.q0[..nj].copy_from_slice(q_meas);
        self.reference[..kk].copy_from_slice(&reference[1..=kk]);
        // the nominal model's equilibrium along the measured joints
        let eq = match (self.offered.take(), &self.meas) {
            (Some(e), _) if e.q() == q_meas => e,
            (_, Some(prev)) => follow(&self.robot, &self.model, prev, q_meas, None)?,
            (_, None) => solve(&self.robot, &self.model, q_meas, None)?,
        };
        if !eq.status.is_solution() {
            self.meas = None;
            return Ok(self.hold(HoldReason::NoEquilibrium, t0, 0));
        }
        self.meas = Some(eq);
        self.disturbance = x_meas - eq.tip.position;
        if !self.has_plan {
            for k in 0..kk {
                self.z[k * nz..k * nz + nj].copy_from_slice(q_meas);
                self.z[k * nz + nj..(k + 1) * nz].copy_from_slice(eq.psi());
            }
            self.has_plan = true;
            self.prepared = false;
            self.shift_pending = false;
            self.prepare_time = 0.0;
        }
        if !self.prepared && self.prepare_inner(false).is_err() {
            return Ok(self.hold(HoldReason::ModelFailed, t0, 0));
        }
        let max_iter = match self.settings.mode {
            SolveMode::Rti => 1,
            SolveMode::Converged => self.settings.max_iterations,
        };
        let mut status = StepStatus::MaxIterations;
        let mut iterations = 0;
        let mut qp_iterations = 0;
        let mut kkt = f64::NAN;
        let mut last_iter_time;
        // The line search moves along z -> z + d and the QP step meets every linear row, so each
        // point of that segment does only if z does: bring the plan's first step inside the
        // rate limits around this measurement (and the position rows) first. The drives do not
        // follow a plan exactly, so the step the last sample planned can be out of that box.
        let mut first = [0.0; MAX_JOINTS];
        first[..nj].copy_from_slice(&self.z[..nj]);
        if self
            .limits
            .clip(q_meas, &mut first[..nj], self.settings.sample_time_s)
        {
            // move the first stage's linearisation along (first order), so that the QP's
            // boundary-condition rows and tracking residual refer to the clipped plan
            let st = &mut self.stages[0];
            for j in 0..nj {
                let dz = first[j] - self.z[j];
                for i in 0..n {
                    st.e[i] += st.de[(i, j)] * dz;
                }
                for r in 0..3 {
                    if self.w_sqrt[r] > 0.0 {
                        self.tips[0][r] += st.jr[(r, j)] / self.w_sqrt[r] * dz;
                    }
                }
            }
            self.z[..nj].copy_from_slice(&first[..nj]);
        }
        // a refused full step gets a second-order correction (MpcSettings::
        // second_order_correction)
        let second_order = self.settings.second_order_correction
            && self.settings.mode == SolveMode::Converged
            && !self.layout.stability;
        let Some(mut merit) = self.merit_at_plan() else {
            return Ok(self.hold(HoldReason::ModelFailed, t0, 0));
        };
        for it in 0..max_iter {
            let ti = Instant::now();
            if it > 0 && self.linearise().is_err() {
                return Ok(self.hold(HoldReason::ModelFailed, t0, iterations));
            }
            for k in 0..kk {
                let err = self.tips[k] + self.disturbance - self.reference[k];
                for r in 0..3 {
                    self.stages[k].r[r] = self.w_sqrt[r] * err[r];
                }
            }
            self.fill_qp(false);
            // the first QP from the preparation's predicted active set when it still holds
            let qp_status = if it == 0 && self.qp.solve_predicted() {
                SolverStatus::Solved
            } else {
                match self.qp.solve() {
                    Ok(s) => s,
                    Err(_) => SolverStatus::NumericalError,
                }
            };
            qp_iterations += self.qp.iterations();
            iterations += 1;
            if !matches!(qp_status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
                if it == 0 {
                    // a start outside a position limit that one sample's rate cannot undo makes
                    // every QP infeasible: name the limit rather than the solver's status
                    let reason = match self.limits.position_violation(q_meas, 0.0) {
                        Some(v) => HoldReason::StartOutsideLimits(v),
                        None => HoldReason::QpFailed(qp_status),
                    };
                    return Ok(self.hold(reason, t0, iterations));
                }
                status = StepStatus::NoProgress;
                break;
            }
            kkt = self.kkt_residual();
            let pred = self.predicted_change();
            // line search on the l1 merit function
            let mut alpha = 1.0;
            let mut accepted = None;
            let mut step_inf = 0.0f64;
            for j in 0..kk * nz {
                step_inf = step_inf.max(self.qp.x()[j].abs());
            }
            let tries = if self.settings.line_search { 10 } else { 1 };
            for _ in 0..tries {
                for j in 0..kk * nz {
                    self.z_trial[j] = self.z[j] + alpha * self.qp.x()[j];
                }
                let trial = self.merit_trial();
                let accepts = |m: &Merit, alpha: f64, s: &MpcSettings| {
                    // Armijo on the l1 merit, or (to avoid the Maratos effect near the
                    // solution) a lower cost without a larger boundary-condition residual
                    !s.line_search
                        || m.phi <= merit.phi + 1e-4 * alpha * pred.min(0.0)
                        || (m.cost < merit.cost && m.e_max <= merit.e_max.max(s.bc_tolerance_1_m))
                        || step_inf * alpha < s.step_tolerance
                };
                if let Some(m) = trial
                    && accepts(&m, alpha, &self.settings)
                {
                    accepted = Some(m);
                    break;
                }
                if alpha == 1.0
                    && trial.is_some()
                    && self.settings.line_search
                    && second_order
                    && self.second_order_correction(0.25 * step_inf)
                    && let Some(m) = self.merit_trial()
                    && m.phi <= merit.phi + 1e-4 * pred.min(0.0)
                {
                    self.corrections += 1;
                    accepted = Some(m);
                    break;
                }
                alpha *= 0.5;
            }
            let Some(m) = accepted else {
                status = StepStatus::NoProgress;
                break;
            };
            // the Gauss-Newton model ignores the curvature of the boundary conditions: where it
            // over-steps (a cut step), damp it (Marquardt); where it is good, relax
            self.lm = if alpha < 1.0 {
                (self.lm * 4.0).clamp(1e-3, 1e3)
            } else if self.lm < 1e-6 {
                0.0
            } else {
                self.lm * 0.3
            };
            std::mem::swap(&mut self.z, &mut self.z_trial);
            let previous = merit;
            merit = m;
            last_iter_time = ti.elapsed().as_secs_f64();
            if self.settings.mode == SolveMode::Rti {
                status = StepStatus::Iterated;
                // the plan moved: its linearisation is stale until the next preparation
                break;
            }
            // convergence: a negligible step or a negligible predicted decrease of the merit
            // function, with the boundary conditions of the whole plan met
            let small_step = alpha * step_inf <= self.settings.step_tolerance;
            let small_decrease = -pred <= self.settings.objective_tolerance * previous.phi + 1e-14;
            // or a full step that changed the objective by a negligible fraction: what is left
            // then are the directions the objective does not see (the Gauss-Newton model lacks
            // the boundary conditions' curvature there and would only creep along them)
            let small_change = alpha >= 1.0
                && (previous.cost - merit.cost).abs()
                    <= self.settings.objective_tolerance * previous.cost;
            if (small_step || small_decrease || small_change)
                && merit.e_max <= self.settings.bc_tolerance_1_m
            {
                status = StepStatus::Converged;
                break;
            }
            let elapsed = t0.elapsed().as_secs_f64();
            if self.wall_clock_deadline && elapsed + last_iter_time > self.settings.deadline_s {
                status = StepStatus::Deadline;
                break;
            }
        }
        // independent check of the command against every limit before it leaves
        let mut command = [0.0; MAX_JOINTS];
        command[..nj].copy_from_slice(&self.z[..nj]);
        let ts = self.settings.sample_time_s;
        if let Some(v) = self.limits.violation(q_meas, &command[..nj], ts, 0.0) {
            // The interior-point QP meets its rows to its tolerance only (an AlmostSolved
            // solution to Clarabel's reduced tolerance, 1e-4 relative, 2e-5 m seen on a 1e-4 m
            // rate box): a command that the limits' own clip moves by no more than
            // QP_ROUNDOFF is that round-off and goes out clipped.
            let mut clipped = command;
            self.limits.clip(q_meas, &mut clipped[..nj], ts);
            let moved = (0..nj).fold(0.0f64, |m, j| m.max((clipped[j] - command[j]).abs()));
            if moved <= QP_ROUNDOFF
                && self
                    .limits
                    .violation(q_meas, &clipped[..nj], ts, 0.0)
                    .is_none()
            {
                command = clipped;
            } else if self
                .limits
                .violation(q_meas, &first[..nj], ts, 0.0)
                .is_none()
            {
                // more than round-off: keep the plan's first step as it stood before this
                // sample's QP (inside every limit: brought there above)
                command = first;
                status = StepStatus::NoProgress;
            } else {
                return Ok(self.hold(HoldReason::LimitCheck(v), t0, iterations));
            }
            self.z[..nj].copy_from_slice(&command[..nj]);
        }
        self.shift_pending = true;
        self.prepared = false;
        Ok(ControlStep {
            n_joints: nj,
            command,
            status,
            iterations,
            qp_iterations,
            kkt_residual: kkt,
            bc_residual: merit.e_first,
            compute_time_s: t0.elapsed().as_secs_f64() + std::mem::take(&mut self.prepare_time),
        })
    }
}

impl Controller for Mpc {
    fn name(&self) -> String {
        if self.settings.stability_margin > 0.0 {
            format!("mpc-k{}-stable", self.settings.horizon)
        } else {
            format!("mpc-k{}", self.settings.horizon)
        }
    }
    fn sample_time(&self) -> f64 {
        self.settings.sample_time_s
    }
    fn horizon(&self) -> usize {
        self.settings.horizon
    }
    fn step(
        &mut self,
        q_meas: &[f64],
        x_meas: &Vector3<f64>,
        reference: &[Vector3<f64>],
    ) -> Result<ControlStep> {
        self.feedback(q_meas, x_meas, reference)
    }
    fn prepare(&mut self) -> Result<()> {
        Mpc::prepare(self)
    }
    fn reset(&mut self) {
        self.has_plan = false;
        self.prepared = false;
        self.shift_pending = false;
        self.meas = None;
        self.offered = None;
    }
    fn predicted_tips(&self, out: &mut [[f64; 3]]) -> usize {
        let n = out.len().min(self.tips.len());
        for (k, o) in out.iter_mut().take(n).enumerate() {
            *o = self.predicted_tip(k).into();
        }
        n
    }

    fn offer_equilibrium(&mut self, eq: &Equilibrium) {
        self.offered = Some(*eq);
    }

    fn qp_solves(&self) -> u64 {
        Mpc::qp_solves(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The drives lag the plan: each measurement lies only part of the way to the last command,
    /// so the step the plan holds for the new sample is outside the rate box around the new
    /// measurement. The feedback brings it inside before the SQP step: every command stays
    /// within the rate limits of its own measurement, and no step ends in a hold.
    #[test]
    fn a_plan_that_the_drives_lag_is_clipped_to_the_new_measurement_first() {
        let robot = Robot::khadem2020();
        let model = ModelSettings::default();
        let settings = MpcSettings {
            mode: SolveMode::Rti,
            ..MpcSettings::default()
        };
        let ts = settings.sample_time_s;
        let limits = JointConstraints::new(&robot);
        let mut mpc = Mpc::new(robot.clone(), model, settings).unwrap();
        let mut q = [-0.33, -0.25, -0.12, 0.3, -0.2, 0.1];
        let x0 = solve(&robot, &model, &q, None).unwrap().tip.position;
        // a 13 mm step: the plan runs at the rate limits for several samples
        let reference = vec![x0 + Vector3::new(10e-3, -8e-3, 0.0); 6];
        let mut outside = 0;
        for j in 0..16 {
            let x = solve(&robot, &model, &q, None).unwrap().tip.position;
            if j > 0 {
                // was the plan's first step outside the box around this measurement?
                let mut first = [0.0; 6];
                first.copy_from_slice(mpc.plan_q(0));
                if limits.clip(&q, &mut first, ts) {
                    outside += 1;
                }
            }
            let step = mpc.feedback(&q, &x, &reference).unwrap();
            assert!(!step.status.is_hold(), "sample {j}: {:?}", step.status);
            assert!(
                limits.violation(&q, step.command(), ts, 0.0).is_none(),
                "sample {j}"
            );
            mpc.prepare().unwrap();
            // the drives get 40% of the way
            for (qi, ci) in q.iter_mut().zip(step.command()) {
                *qi += 0.4 * (ci - *qi);
            }
        }
        assert!(
            outside >= 3,
            "the lag left the plan inside the box ({outside})"
        );
    }

    /// The feedback from the preparation's predicted active set gives the interior point's
    /// commands: two RTI controllers, one predicting and one solving every feedback QP with
    /// Clarabel (to a tighter tolerance), fed the same measurements (drives that get 60% of the
    /// way, a tip offset that changes every sample, a circle and then a 12 mm step, where the
    /// rate rows start to bind and the prediction must be refused), agree on every command.
    /// Both paths are taken (54 of 60 feedbacks predicted when written).
    #[test]
    fn the_predicted_active_set_feedback_gives_the_interior_point_commands() {
        let robot = Robot::khadem2020();
        let model = ModelSettings::default();
        let make = |predicted_feedback| {
            let settings = MpcSettings {
                mode: SolveMode::Rti,
                predicted_feedback,
                // the interior point at 1e-12: at the default 1e-9 its commands differ from the
                // predicted path's by 2.3e-7, at 1e-11 by 1.9e-8, at 1e-12 by 1.8e-8 (the
                // predicted path meets the KKT conditions to rounding error)
                qp_tolerance: if predicted_feedback { 1e-9 } else { 1e-12 },
                ..MpcSettings::default()
            };
            Mpc::new(robot.clone(), model, settings).unwrap()
        };
        let (mut fast, mut ipm) = (make(true), make(false));
        let mut q = vec![-0.33, -0.25, -0.12, 0.3, -0.2, 0.1];
        let x0 = solve(&robot, &model, &q, None).unwrap().tip.position;
        let target = |t: usize| {
            if t < 40 {
                let a = 0.3 * t as f64;
                x0 + Vector3::new(3e-3 * a.cos() - 3e-3, 3e-3 * a.sin(), 0.0)
            } else {
                x0 + Vector3::new(8e-3, -9e-3, 0.0)
            }
        };
        let (mut predicted, mut solved) = (0, 0);
        let mut worst = 0.0f64;
        for j in 0..60 {
            let offset = Vector3::new(1e-4 * (j as f64).sin(), -5e-5, 2e-5 * (j % 3) as f64);
            let x = solve(&robot, &model, &q, None).unwrap().tip.position + offset;
            let reference: Vec<_> = (j..=j + 5).map(target).collect();
            let a = fast.feedback(&q, &x, &reference).unwrap();
            let b = ipm.feedback(&q, &x, &reference).unwrap();
            assert!(!a.status.is_hold() && !b.status.is_hold(), "sample {j}");
            assert!(b.qp_iterations > 0);
            if a.qp_iterations == 0 {
                predicted += 1;
            } else {
                solved += 1;
            }
            for (ca, cb) in a.command().iter().zip(b.command()) {
                worst = worst.max((ca - cb).abs());
            }
            fast.prepare().unwrap();
            ipm.prepare().unwrap();
            for (qi, ci) in q.iter_mut().zip(a.command()) {
                *qi += 0.6 * (ci - *qi);
            }
        }
        assert!(worst < 1e-7, "commands differ by {worst:e}");
        assert!(predicted >= 30, "predicted {predicted}, solved {solved}");
        assert!(solved >= 1, "the step never changed the active set");
    }

    /// The stability rows' gradient (exact de/dz along the measure's singular vectors) equals
    /// central finite differences of the measure itself at every stage of the plan, on the
    /// Table I robot and on the snapping-prone pair, at its start and followed along its branch
    /// close to the fold, where the plan rides on the margin (the rows bind).
    #[test]
    fn the_stability_gradient_matches_finite_differences_of_the_measure() {
        let snapper = Robot::from_toml_file(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/robots/snapper.toml"
        ))
        .unwrap();
        // (robot, start, joints reached from the start by following the branch, step)
        let start = vec![-0.098, -0.050, 0.0, 2.51];
        let cases: [(Robot, Vec<f64>, Vec<f64>, f64); 3] = [
            (
                Robot::khadem2020(),
                vec![-0.33, -0.25, -0.12, 0.3, -0.2, 0.1],
                vec![-0.33, -0.25, -0.12, 0.3, -0.2, 0.1],
                2e-3,
            ),
            (snapper.clone(), start.clone(), start.clone(), 3e-3),
            (snapper, start, vec![-0.0978, -0.0491, 0.134, 4.18], 1e-3),
        ];
        let model = ModelSettings::default();
        let mut smallest = f64::INFINITY;
        for (robot, q_start, q, step) in cases {
            let n = robot.n_tubes();
            let settings = MpcSettings {
                stability_margin: crate::DEFAULT_STABILITY_MARGIN,
                ..MpcSettings::default()
            };
            let mut mpc = Mpc::new(robot.clone(), model, settings).unwrap();
            let eq0 = solve(&robot, &model, &q_start, None).unwrap();
            let mut eq = follow(&robot, &model, &eq0, &q, None).unwrap();
            let mut q = q;
            if n == 2 && q != q_start {
                // on along the relative rotation until the branch comes close to its fold
                while eq.stability.measure() > 0.2 {
                    q[3] += 0.01;
                    eq = follow(&robot, &model, &eq, &q, None).unwrap();
                    assert!(q[3] < 6.0, "no fold met");
                }
            }
            let x0 = eq.tip.position;
            let reference = vec![x0 + Vector3::new(step, -step, 0.0); mpc.layout.k + 1];
            Controller::offer_equilibrium(&mut mpc, &eq);
            Controller::step(&mut mpc, &q, &x0, &reference).unwrap();
            mpc.linearise().unwrap();
            let nz = mpc.layout.nz();
            let measure = |z: &[f64]| {
                let mut d = IvpDerivatives::default();
                ivp_derivatives(&robot, &model, &z[..2 * n], &z[2 * n..], &mut d).unwrap();
                stability_measure(&d.dresidual, n)
            };
            for k in 0..mpc.layout.k {
                let zk = mpc.z[k * nz..(k + 1) * nz].to_vec();
                smallest = smallest.min(measure(&zk).abs());
                for j in 0..nz {
                    let h = if j < n { 1e-6 } else { 1e-5 };
                    let mut zp = zk.clone();
                    zp[j] += h;
                    let mut zm = zk.clone();
                    zm[j] -= h;
                    let fd = (measure(&zp) - measure(&zm)) / (2.0 * h);
                    let g = mpc.stages[k].dstab[j];
                    assert!(
                        (g - fd).abs() <= 1e-4 * (1.0 + fd.abs()),
                        "n = {n}, stage {k}, z[{j}]: gradient {g}, finite differences {fd}"
                    );
                }
            }
        }
        // the last case's plan rides on the margin (0.3): the rows bind there
        assert!(smallest < 0.35, "smallest |measure| {smallest}");
    }

    /// The plan's predicted tips through the trait: one per horizon step, the model's tips plus
    /// the disturbance, toward a reference 2 mm away; a shorter buffer gets the first ones.
    #[test]
    fn the_predicted_tips_are_the_plans_and_fit_the_buffer() {
        let robot = Robot::khadem2020();
        let model = ModelSettings::default();
        let settings = MpcSettings::default();
        let h = settings.horizon;
        let mut mpc = Mpc::new(robot.clone(), model, settings).unwrap();
        let q = [-0.33, -0.25, -0.12, 0.3, -0.2, 0.1];
        let x0 = solve(&robot, &model, &q, None).unwrap().tip.position;
        let reference = vec![x0 + Vector3::new(2e-3, 0.0, 0.0); h + 1];
        Controller::step(&mut mpc, &q, &x0, &reference).unwrap();
        let mut out = [[f64::NAN; 3]; 64];
        let n = Controller::predicted_tips(&mpc, &mut out);
        assert_eq!(n, h);
        for k in 0..n {
            let p: [f64; 3] = mpc.predicted_tip(k).into();
            assert_eq!(out[k], p, "step {k}");
            assert!((p[0] - x0.x).abs() < 3e-3, "step {k}: {p:?}");
        }
        assert!(out[n][0].is_nan(), "nothing past the horizon");
        // the plan moves toward the reference
        assert!(out[n - 1][0] > x0.x, "{:?} from {x0:?}", out[n - 1]);
        let mut short = [[0.0; 3]; 2];
        assert_eq!(Controller::predicted_tips(&mpc, &mut short), 2);
        assert_eq!(short, [out[0], out[1]]);
    }

    /// A start that breaks a position limit by more than a sample's rate (beta_3 2 cm behind its
    /// stroke, 0.1 mm per sample): the step holds and names the broken limit, not the QP's
    /// infeasibility; a start inside the limits nearby steps normally.
    #[test]
    fn an_infeasible_start_holds_naming_the_broken_limit() {
        let robot = Robot::khadem2020();
        let model = ModelSettings::default();
        let q = [-0.45, -0.37, -0.30, 0.0, 0.0, 0.0];
        robot.check_joints(&q).unwrap();
        let x = solve(&robot, &model, &q, None).unwrap().tip.position;
        for mode in [SolveMode::Rti, SolveMode::Converged] {
            let settings = MpcSettings {
                mode,
                ..MpcSettings::default()
            };
            let mut mpc = Mpc::new(robot.clone(), model, settings).unwrap();
            let reference = vec![x; mpc.horizon() + 1];
            let step = mpc.feedback(&q, &x, &reference).unwrap();
            match step.status {
                StepStatus::Hold(HoldReason::StartOutsideLimits(
                    crate::constraints::Violation::Position {
                        kind: crate::constraints::RowKind::Stroke(2),
                        amount,
                    },
                )) => assert!((amount - 0.02).abs() < 1e-9, "{amount}"),
                s => panic!("{mode:?}: {s}"),
            }
            assert_eq!(step.command(), &q);
            let text = step.status.to_string();
            assert!(text.contains("stroke: beta_3 >= min_base_3"), "{text}");
        }
        let inside = [-0.27, -0.23, -0.20, 0.0, 0.0, 0.0];
        let x = solve(&robot, &model, &inside, None).unwrap().tip.position;
        let mut mpc = Mpc::new(robot, model, MpcSettings::default()).unwrap();
        let reference = vec![x; mpc.horizon() + 1];
        let step = mpc.feedback(&inside, &x, &reference).unwrap();
        assert!(!step.status.is_hold(), "{}", step.status);
    }
}
