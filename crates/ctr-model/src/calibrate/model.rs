//! The calibration model: weighted residuals at given parameters and their exact Jacobian.
//!
//! For every configuration the BVP is solved with the trial robot (warm-started from the
//! previous accepted iterate). For the Jacobian, one pass of dual numbers through the
//! integrator with the directions `[z, model parameters]` (`z`: the BVP unknowns; the robot's
//! constants carry the parameter directions) gives every output `X` (tip, backbone samples and
//! their arc lengths) with `dX/dz` and `dX/dp|z`; the implicit function theorem on the boundary
//! conditions then gives the total derivative `dX/dp - dX/dz (de/dz)^-1 de/dp`. Those totals
//! are carried as [`Lin`] values through the interpolation of the backbone, so the derivative
//! of the point-to-curve residual is that of the residual as computed.

use std::f64::consts::PI;

use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};

use super::data::{CalibrationData, Measurement};
use super::lm::LeastSquares;
use super::settings::{CalibrationSettings, ParameterKind, Spec};
use crate::bvp::{Equilibrium, MAX_UNKNOWNS, equilibria, loaded_residual, solve, solve_from};
use crate::config::RobotConfig;
use crate::error::{ModelError, Result};
use crate::integrator::{Consts, Dual, Inputs, Mode, Num, integrate};
use crate::ivp::{Wrench, controls};
use crate::robot::{MAX_TUBES, Robot};
use crate::settings::ModelSettings;

/// Most model (tube) parameters: E, G, curvature and straight length of 6 tubes.
const MAX_MODEL: usize = 4 * MAX_TUBES;
/// A value with its total derivatives with respect to the model parameters.
type Lin = Dual<MAX_MODEL>;

/// A backbone sample: arc length, position and unit tangent (robot frame).
#[derive(Debug, Clone, Copy)]
struct Sample<T> {
    s: T,
    p: [T; 3],
    t: [T; 3],
}

/// What a person wants to see of one configuration (unweighted).
#[derive(Debug, Clone)]
pub(crate) struct ConfigEval {
    pub tip_error: Option<f64>,
    pub point_distances: Vec<f64>,
    pub stability: f64,
    /// Part of the fit (false: left out as an outlier).
    pub used: bool,
}

/// Residuals (and Jacobian) at one parameter vector.
#[derive(Debug, Clone)]
pub(crate) struct Evaluation {
    pub residuals: DVector<f64>,
    pub jacobian: Option<DMatrix<f64>>,
    pub configs: Vec<ConfigEval>,
    /// 3 per tip, 2 per backbone point away from the curve's ends (the residual is normal to
    /// the curve there), else 3.
    pub independent_residuals: usize,
    /// BVP unknowns found per configuration (warm starts for the next evaluation).
    guesses: Vec<Vec<f64>>,
}

pub(crate) struct Problem<'a> {
    robot: &'a Robot,
    data: &'a CalibrationData,
    settings: &'a CalibrationSettings,
    specs: &'a [Spec],
    /// Dual direction (among the model parameters) of each spec; `None` for base parameters.
    model_dir: Vec<Option<usize>>,
    n_model: usize,
    rot0: Matrix3<f64>,
    accepted: Vec<Vec<f64>>,
    trial: Option<(DVector<f64>, Vec<Vec<f64>>)>,
    /// Configurations that take part in the fit.
    pub active: Vec<bool>,
}

/// Direction of a tube's precurvature in its description (x when it has none).
fn curvature_direction(robot: &Robot, tube: usize) -> (f64, f64) {
    let t = &robot.config().tubes[tube];
    let k = t.curvature_x_1_m.hypot(t.curvature_y_1_m);
    if k > 0.0 {
        (t.curvature_x_1_m / k, t.curvature_y_1_m / k)
    } else {
        (1.0, 0.0)
    }
}

/// The robot description with the tube parameters set to `values`.
pub(crate) fn config_at(robot: &Robot, specs: &[Spec], values: &[f64]) -> RobotConfig {
    let mut cfg = robot.config().clone();
    for (s, &v) in specs.iter().zip(values) {
        let t = &mut cfg.tubes[s.tube];
        match s.kind {
            ParameterKind::YoungsModulus => t.youngs_modulus_pa = v,
            ParameterKind::ShearModulus => t.shear_modulus_pa = v,
            ParameterKind::Curvature => {
                let (dx, dy) = curvature_direction(robot, s.tube);
                t.curvature_x_1_m = v * dx;
                t.curvature_y_1_m = v * dy;
            }
            ParameterKind::StraightLength => t.straight_length_m = v,
            _ => {}
        }
    }
    cfg
}

/// Base position and the small base angles at `values`.
fn base_parts(
    settings: &CalibrationSettings,
    specs: &[Spec],
    values: &[f64],
) -> (Vector3<f64>, [f64; 3]) {
    let mut pos = Vector3::from(settings.base_frame.position_m);
    let mut abc = [0.0; 3];
    for (s, &v) in specs.iter().zip(values) {
        match s.kind {
            ParameterKind::BasePositionX
            | ParameterKind::BasePositionY
            | ParameterKind::BasePositionZ => pos[s.kind.axis()] = v,
            ParameterKind::BaseRotationX
            | ParameterKind::BaseRotationY
            | ParameterKind::BaseRotationZ => abc[s.kind.axis()] = v,
            _ => {}
        }
    }
    (pos, abc)
}

fn nominal_rotation(settings: &CalibrationSettings) -> Matrix3<f64> {
    Rotation3::new(Vector3::from(settings.base_frame.rotation_rad)).into_inner()
}

/// Orientation and position of the robot frame in the measurement frame at `values`.
pub(crate) fn base_at(
    settings: &CalibrationSettings,
    specs: &[Spec],
    values: &[f64],
) -> (Matrix3<f64>, Vector3<f64>) {
    let (pos, abc) = base_parts(settings, specs, values);
    (base_rotation(&nominal_rotation(settings), abc).0, pos)
}

/// Cubic Hermite interpolation between two samples at `sig` in [0, 1]: the point and its first
/// and second derivatives with respect to `sig`.
fn hermite<T: Num>(a: &Sample<T>, b: &Sample<T>, sig: f64) -> ([T; 3], [T; 3], [T; 3]) {
    let h = b.s - a.s;
    let (s2, s3) = (sig * sig, sig * sig * sig);
    let w = [
        2.0 * s3 - 3.0 * s2 + 1.0,
        s3 - 2.0 * s2 + sig,
        -2.0 * s3 + 3.0 * s2,
        s3 - s2,
    ];
    let dw = [
        6.0 * s2 - 6.0 * sig,
        3.0 * s2 - 4.0 * sig + 1.0,
        -6.0 * s2 + 6.0 * sig,
        3.0 * s2 - 2.0 * sig,
    ];
    let ddw = [
        12.0 * sig - 6.0,
        6.0 * sig - 4.0,
        6.0 - 12.0 * sig,
        6.0 * sig - 2.0,
    ];
    let zero = T::from(0.0);
    let (mut p, mut d, mut dd) = ([zero; 3], [zero; 3], [zero; 3]);
    for i in 0..3 {
        let terms = [a.p[i], a.t[i] * h, b.p[i], b.t[i] * h];
        for k in 0..4 {
            p[i] += terms[k] * w[k];
            d[i] += terms[k] * dw[k];
            dd[i] += terms[k] * ddw[k];
        }
    }
    (p, d, dd)
}

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

/// The point of the interpolated curve nearest to `b`: interval, parameter in it, and whether
/// it lies away from the curve's two ends.
fn nearest(sf: &[Sample<f64>], b: &Vector3<f64>) -> (usize, f64, bool) {
    let ns = sf.len();
    let d2 = |k: usize| (b - v3(sf[k].p)).norm_squared();
    let kmin = (0..ns)
        .min_by(|&i, &j| d2(i).total_cmp(&d2(j)))
        .unwrap_or(0);
    let mut best = (f64::INFINITY, 0, 0.0);
    for k in [kmin.wrapping_sub(1), kmin] {
        if k >= ns.saturating_sub(1) || sf[k + 1].s <= sf[k].s {
            continue;
        }
        let f = |sig: f64| (b - v3(hermite(&sf[k], &sf[k + 1], sig).0)).norm_squared();
        let mut sig = [0.0, 0.25, 0.5, 0.75, 1.0]
            .into_iter()
            .min_by(|x, y| f(*x).total_cmp(&f(*y)))
            .unwrap_or(0.0);
        for _ in 0..40 {
            let (p, d, dd) = hermite(&sf[k], &sf[k + 1], sig);
            let e = b - v3(p);
            let (d, dd) = (v3(d), v3(dd));
            let g = -2.0 * e.dot(&d);
            let gg = 2.0 * (d.dot(&d) - e.dot(&dd));
            let next = if gg > 0.0 {
                sig - g / gg
            } else {
                sig - 0.1 * g.signum()
            }
            .clamp(0.0, 1.0);
            let done = (next - sig).abs() < 1e-15;
            sig = next;
            if done {
                break;
            }
        }
        let v = f(sig);
        if v < best.0 {
            best = (v, k, sig);
        }
    }
    let (_, k, sig) = best;
    let interior = !((k == 0 && sig <= 0.0) || (k + 2 >= ns && sig >= 1.0));
    (k, sig, interior)
}

/// Inputs of the integrator at an equilibrium (load-free or loaded).
fn inputs_of(n: usize, m: &Measurement, eq: &Equilibrium) -> Inputs<f64> {
    let mut x = Inputs::zeros();
    x.beta[..n].copy_from_slice(&m.q[..n]);
    x.theta[..n].copy_from_slice(&m.q[n..2 * n]);
    x.psi[..n].copy_from_slice(eq.psi());
    if eq.loaded() {
        x.m0 = eq.moment0;
        for k in 0..3 {
            x.force[k] = eq.wrench.force[k];
        }
    }
    x
}

fn mode_of(eq: &Equilibrium) -> Mode {
    if eq.loaded() {
        Mode::Loaded
    } else {
        Mode::Full
    }
}

/// The stable equilibrium of a configuration for `robot`, warm-started from `guess` (cold when
/// it is empty or falls onto an unstable solution).
fn solve_config(
    robot: &Robot,
    ms: &ModelSettings,
    m: &Measurement,
    guess: &[f64],
) -> std::result::Result<Equilibrium, String> {
    robot.check_joints(&m.q).map_err(|e| e.to_string())?;
    let w = m
        .force
        .map(|f| Wrench::force(Vector3::from(f)))
        .filter(|w| !w.is_zero());
    let n = robot.n_tubes();
    let warm = guess.len() == n || (w.is_some() && guess.len() == n + 2);
    let eq = if warm {
        solve_from(robot, ms, &m.q, guess, w.as_ref())
    } else {
        solve(robot, ms, &m.q, w.as_ref())
    }
    .map_err(|e| e.to_string())?;
    if eq.status.is_solution() && eq.stability.is_stable() {
        return Ok(eq);
    }
    let c = solve(robot, ms, &m.q, w.as_ref()).map_err(|e| e.to_string())?;
    if c.status.is_solution() && c.stability.is_stable() {
        Ok(c)
    } else {
        Err(format!(
            "no stable equilibrium ({}, residual {:.1e} 1/m)",
            c.status.as_str(),
            c.residual_norm
        ))
    }
}

impl<'a> Problem<'a> {
    pub fn new(
        robot: &'a Robot,
        data: &'a CalibrationData,
        settings: &'a CalibrationSettings,
        specs: &'a [Spec],
    ) -> Self {
        let mut n_model = 0;
        let model_dir = specs
            .iter()
            .map(|s| {
                s.kind.is_tube_parameter().then(|| {
                    n_model += 1;
                    n_model - 1
                })
            })
            .collect();
        Problem {
            robot,
            data,
            settings,
            specs,
            model_dir,
            n_model,
            rot0: nominal_rotation(settings),
            accepted: vec![Vec::new(); data.measurements.len()],
            trial: None,
            active: vec![true; data.measurements.len()],
        }
    }

    fn values(&self, x: &DVector<f64>) -> Vec<f64> {
        self.specs
            .iter()
            .zip(x.iter())
            .map(|(s, x)| s.nominal + s.scale * x)
            .collect()
    }

    /// Residuals and Jacobian at `x` from cold solves; the solutions become the warm starts.
    pub fn evaluate_cold(&mut self, x: &DVector<f64>) -> Result<Evaluation> {
        let cold = vec![Vec::new(); self.data.measurements.len()];
        let ev = self
            .evaluate(x, &cold, true)
            .map_err(|e| self.model_err(e))?;
        self.accepted = ev.guesses.clone();
        Ok(ev)
    }

    /// Puts the configurations marked in `which` on their best-fitting stable equilibrium at
    /// `x` (see [`Problem::select_branch`]); returns how many changed branch.
    pub fn reselect(&mut self, x: &DVector<f64>, which: &[bool]) -> Result<usize> {
        let values = self.values(x);
        let robot = Robot::new(config_at(self.robot, self.specs, &values))
            .map_err(|e| self.model_err((None, e.to_string())))?;
        let (tb, abc) = base_parts(self.settings, self.specs, &values);
        let (rb, drb) = base_rotation(&self.rot0, abc);
        let frame = Frame {
            rb: &rb,
            drb: &drb,
            tb: &tb,
        };
        let mut changed = 0;
        for j in 0..self.data.measurements.len() {
            if !which[j] {
                continue;
            }
            let m = &self.data.measurements[j];
            let eq = self
                .select_branch(&robot, &frame, m, &self.accepted[j])
                .map_err(|e| self.model_err((Some(j), e)))?;
            let mut g = eq.psi().to_vec();
            if eq.loaded() {
                g.extend_from_slice(&eq.moment0);
            }
            let same = g.len() == self.accepted[j].len()
                && g.iter()
                    .zip(&self.accepted[j])
                    .all(|(a, b)| (a - b).abs() < 1e-6);
            if !same {
                changed += 1;
                self.accepted[j] = g;
            }
        }
        self.trial = None;
        Ok(changed)
    }

    /// Residuals and Jacobian at `x` from the accepted warm starts.
    pub fn evaluate_at_accepted(&mut self, x: &DVector<f64>) -> Result<Evaluation> {
        let g = self.accepted.clone();
        self.evaluate(x, &g, true).map_err(|e| self.model_err(e))
    }

    fn model_err(&self, (j, message): (Option<usize>, String)) -> ModelError {
        match j {
            Some(j) => {
                let m = &self.data.measurements[j];
                ModelError::CalibrationModel {
                    label: m.label.clone(),
                    line: m.line,
                    message,
                }
            }
            None => ModelError::CalibrationModel {
                label: "<robot>".to_string(),
                line: 0,
                message,
            },
        }
    }

    /// The constants of `robot` as dual numbers whose directions `nz..nz + n_model` are the
    /// model parameters (scaled: derivatives are with respect to `x`).
    fn lift_consts<const D: usize>(&self, robot: &Robot, nz: usize) -> Consts<Dual<D>> {
        let c = &robot.consts;
        let l = |v: [f64; MAX_TUBES]| v.map(Dual::<D>::from);
        let mut cd = Consts {
            n: c.n,
            length: l(c.length),
            curved_length: l(c.curved_length),
            kb: l(c.kb),
            kt: l(c.kt),
            ratio: l(c.ratio),
            ux: l(c.ux),
            uy: l(c.uy),
            kb_total: Dual::from(c.kb_total),
        };
        for (s, dir) in self.specs.iter().zip(&self.model_dir) {
            let Some(dir) = *dir else { continue };
            let d = nz + dir;
            let i = s.tube;
            let tc = &robot.config().tubes[i];
            let second_moment = PI * (tc.outer_radius_m.powi(4) - tc.inner_radius_m.powi(4)) / 4.0;
            match s.kind {
                ParameterKind::YoungsModulus => cd.kb[i].eps[d] = second_moment * s.scale,
                ParameterKind::ShearModulus => cd.kt[i].eps[d] = 2.0 * second_moment * s.scale,
                ParameterKind::Curvature => {
                    let (dx, dy) = curvature_direction(self.robot, i);
                    cd.ux[i].eps[d] = dx * s.scale;
                    cd.uy[i].eps[d] = dy * s.scale;
                }
                ParameterKind::StraightLength => cd.length[i].eps[d] = s.scale,
                _ => {}
            }
        }
        let mut total = Dual::from(0.0);
        for i in 0..c.n {
            cd.ratio[i] = cd.kb[i] / cd.kt[i];
            total += cd.kb[i];
        }
        cd.kb_total = total;
        cd
    }

    /// Tip and backbone samples with their total derivatives (implicit function theorem).
    fn lin_pass<const D: usize>(
        &self,
        robot: &Robot,
        m: &Measurement,
        eq: &Equilibrium,
        step: Option<f64>,
    ) -> Option<([Lin; 3], Vec<Sample<Lin>>)> {
        let n = robot.n_tubes();
        let loaded = eq.loaded();
        let nz = if loaded { n + 2 } else { n };
        let nm = self.n_model;
        debug_assert!(nz + nm <= D);
        let x = inputs_of(n, m, eq);
        let xd = x.lift::<D>(n, [None, None, Some(0), loaded.then_some(n), None, None]);
        let cd = self.lift_consts::<D>(robot, nz);
        let mut raw: Vec<Sample<Dual<D>>> = Vec::new();
        let y = integrate(
            &cd,
            &controls(&self.settings.model),
            mode_of(eq),
            &xd,
            step,
            |s, y| {
                raw.push(Sample {
                    s,
                    p: y.p,
                    t: y.r[2],
                })
            },
        );
        let res: [Dual<D>; MAX_UNKNOWNS] = if loaded {
            loaded_residual(&y, &xd, n, cd.kb_total)
        } else {
            let mut r = [Dual::from(0.0); MAX_UNKNOWNS];
            r[..n].copy_from_slice(&y.uz[..n]);
            r
        };
        let a = DMatrix::from_fn(nz, nz, |i, k| res[i].eps[k]);
        let b = DMatrix::from_fn(nz, nm, |i, l| res[i].eps[nz + l]);
        let dz = a.lu().solve(&b)?;
        let total = |q: &Dual<D>| -> Lin {
            let mut out = Lin::from(q.re);
            for l in 0..nm {
                let mut v = q.eps[nz + l];
                for i in 0..nz {
                    v -= q.eps[i] * dz[(i, l)];
                }
                out.eps[l] = v;
            }
            out
        };
        let tip = y.p.map(|v| total(&v));
        let samples = raw
            .iter()
            .map(|s| Sample {
                s: total(&s.s),
                p: s.p.map(|v| total(&v)),
                t: s.t.map(|v| total(&v)),
            })
            .collect();
        Some((tip, samples))
    }

    /// Tip and backbone samples as values only.
    fn value_pass(
        &self,
        robot: &Robot,
        m: &Measurement,
        eq: &Equilibrium,
        step: Option<f64>,
    ) -> ([Lin; 3], Vec<Sample<Lin>>) {
        let p = eq.tip.position;
        let tip = [Lin::from(p.x), Lin::from(p.y), Lin::from(p.z)];
        let mut samples = Vec::new();
        if step.is_some() {
            let x = inputs_of(robot.n_tubes(), m, eq);
            integrate(
                &robot.consts,
                &controls(&self.settings.model),
                mode_of(eq),
                &x,
                step,
                |s, y| {
                    samples.push(Sample {
                        s: Lin::from(s),
                        p: y.p.map(Lin::from),
                        t: y.r[2].map(Lin::from),
                    })
                },
            );
        }
        (tip, samples)
    }

    /// Weighted residuals (and with `lin` the Jacobian with respect to `x`) at `x`, warm-started
    /// from `guesses` (an empty guess: a cold solve). On failure: the configuration (or `None`
    /// for the robot) and why.
    fn evaluate(
        &self,
        x: &DVector<f64>,
        guesses: &[Vec<f64>],
        lin: bool,
    ) -> std::result::Result<Evaluation, (Option<usize>, String)> {
        let values = self.values(x);
        let robot = Robot::new(config_at(self.robot, self.specs, &values))
            .map_err(|e| (None, format!("the parameters give an invalid robot: {e}")))?;
        let (tb, abc) = base_parts(self.settings, self.specs, &values);
        let (rb, drb) = base_rotation(&self.rot0, abc);
        let frame = Frame {
            rb: &rb,
            drb: &drb,
            tb: &tb,
        };
        let np = self.specs.len();
        let mut acc = Rows {
            r: Vec::new(),
            j: Vec::new(),
            np,
        };
        let mut configs = Vec::with_capacity(self.data.measurements.len());
        let mut new_guesses = Vec::with_capacity(self.data.measurements.len());
        let mut independent = 0;
        for (j, m) in self.data.measurements.iter().enumerate() {
            let eq = solve_config(&robot, &self.settings.model, m, &guesses[j])
                .map_err(|e| (Some(j), e))?;
            let mut g = eq.psi().to_vec();
            if eq.loaded() {
                g.extend_from_slice(&eq.moment0);
            }
            new_guesses.push(g);
            if self.active[j] {
                let (ce, ind) = self
                    .config_rows(&robot, &frame, m, &eq, lin, &mut acc)
                    .map_err(|e| (Some(j), e))?;
                independent += ind;
                configs.push(ce);
            } else {
                // reported, not fitted
                let mut scratch = Rows {
                    r: Vec::new(),
                    j: Vec::new(),
                    np,
                };
                let (mut ce, _) = self
                    .config_rows(&robot, &frame, m, &eq, false, &mut scratch)
                    .map_err(|e| (Some(j), e))?;
                ce.used = false;
                configs.push(ce);
            }
        }
        let m_rows = acc.r.len();
        Ok(Evaluation {
            residuals: DVector::from_vec(acc.r),
            jacobian: lin.then(|| DMatrix::from_row_slice(m_rows, np, &acc.j)),
            configs,
            independent_residuals: independent,
            guesses: new_guesses,
        })
    }

    /// The robot was on one of the stable equilibria of its configuration (several exist in
    /// parts of the workspace of a robot like Table I's, and which one depends on the path it
    /// came by): take the one whose weighted residuals are smallest, among the solution from
    /// `guess` (when not empty), the cold solution and those found from 24 further starts
    /// ([`crate::equilibria`]).
    fn select_branch(
        &self,
        robot: &Robot,
        frame: &Frame,
        m: &Measurement,
        guess: &[f64],
    ) -> std::result::Result<Equilibrium, String> {
        let cold = solve_config(robot, &self.settings.model, m, &[]);
        let w = m
            .force
            .map(|f| Wrench::force(Vector3::from(f)))
            .filter(|w| !w.is_zero());
        let mut candidates: Vec<Equilibrium> =
            equilibria(robot, &self.settings.model, &m.q, w.as_ref(), 24, 12.0)
                .map_err(|e| e.to_string())?
                .into_iter()
                .filter(|e| e.status.is_solution() && e.stability.is_stable())
                .collect();
        if let Ok(c) = &cold {
            candidates.insert(0, *c);
        }
        if !guess.is_empty()
            && let Ok(w) = solve_config(robot, &self.settings.model, m, guess)
        {
            candidates.insert(0, w);
        }
        let mut best: Option<(f64, Equilibrium)> = None;
        for eq in candidates {
            let mut rows = Rows {
                r: Vec::new(),
                j: Vec::new(),
                np: self.specs.len(),
            };
            if self
                .config_rows(robot, frame, m, &eq, false, &mut rows)
                .is_err()
            {
                continue;
            }
            let score = rows.r.iter().map(|v| v * v).sum::<f64>();
            if best.as_ref().is_none_or(|(b, _)| score < *b) {
                best = Some((score, eq));
            }
        }
        match best {
            Some((_, eq)) => Ok(eq),
            None => cold,
        }
    }

    /// Appends the rows of one configuration at its equilibrium; returns what a person wants to
    /// see of it and its number of independent residuals.
    fn config_rows(
        &self,
        robot: &Robot,
        frame: &Frame,
        m: &Measurement,
        eq: &Equilibrium,
        lin: bool,
        acc: &mut Rows,
    ) -> std::result::Result<(ConfigEval, usize), String> {
        let n = robot.n_tubes();
        let step = (!m.backbone.is_empty()).then_some(self.settings.backbone_step_m);
        let (tip, samples) = if lin {
            let need = if eq.loaded() { n + 2 } else { n } + self.n_model;
            let out = if need <= 8 {
                self.lin_pass::<8>(robot, m, eq, step)
            } else if need <= 16 {
                self.lin_pass::<16>(robot, m, eq, step)
            } else {
                self.lin_pass::<32>(robot, m, eq, step)
            };
            out.ok_or_else(|| {
                "the equilibrium is singular (at a fold): no derivatives".to_string()
            })?
        } else {
            self.value_pass(robot, m, eq, step)
        };
        let mut ce = ConfigEval {
            tip_error: None,
            point_distances: Vec::with_capacity(m.backbone.len()),
            stability: eq.stability.measure(),
            used: true,
        };
        let mut independent = 0;
        if let Some(tm) = m.tip {
            let e = self.push(
                acc,
                frame,
                &tip,
                None,
                Vector3::from(tm),
                self.settings.tip_sigma_m,
                lin,
            );
            ce.tip_error = Some(e);
            independent += 3;
        }
        if !m.backbone.is_empty() {
            let sf: Vec<Sample<f64>> = samples
                .iter()
                .map(|s| Sample {
                    s: s.s.re,
                    p: s.p.map(|v| v.re),
                    t: s.t.map(|v| v.re),
                })
                .collect();
            for b in &m.backbone {
                let b = Vector3::from(*b);
                let br = frame.rb.transpose() * (b - frame.tb);
                let (k, sig, interior) = nearest(&sf, &br);
                let (h, hd, hdd) = hermite(&samples[k], &samples[k + 1], sig);
                let e = self.push(
                    acc,
                    frame,
                    &h,
                    interior.then_some((&hd, &hdd)),
                    b,
                    self.settings.backbone_sigma_m,
                    lin,
                );
                ce.point_distances.push(e);
                independent += if interior { 2 } else { 3 };
            }
        }
        Ok((ce, independent))
    }

    /// Appends the weighted residual `r = (meas - (R_b p + t_b)) / sigma` and, with `lin`, its
    /// Jacobian rows; returns the unweighted length of `r`. For a point-to-curve residual,
    /// `curve` holds the curve's first and second derivatives at the nearest point: the point
    /// moves along the curve as the parameters change (`F = r . R_b H' = 0` keeps it nearest),
    /// and `dr/dp = dr/dp|sig - R_b H' dsig/dp` with `dsig/dp = -(dF/dp) / (dF/dsig)`.
    #[allow(clippy::too_many_arguments)]
    fn push(
        &self,
        acc: &mut Rows,
        f: &Frame,
        p: &[Lin; 3],
        curve: Option<(&[Lin; 3], &[Lin; 3])>,
        meas: Vector3<f64>,
        sigma: f64,
        lin: bool,
    ) -> f64 {
        let pv = Vector3::new(p[0].re, p[1].re, p[2].re);
        let e = meas - (f.rb * pv + f.tb);
        acc.r.extend((e / sigma).iter());
        if !lin {
            return e.norm();
        }
        let eps = |a: &[Lin; 3], l: usize| Vector3::new(a[0].eps[l], a[1].eps[l], a[2].eps[l]);
        let re = |a: &[Lin; 3]| Vector3::new(a[0].re, a[1].re, a[2].re);
        // tangent (not normalised) in the measurement frame and dF/dsig
        let moving = curve.map(|(hd, hdd)| {
            let tm = f.rb * re(hd);
            let f_sig = -tm.norm_squared() + e.dot(&(f.rb * re(hdd)));
            (hd, tm, f_sig)
        });
        let mut rows = [vec![0.0; acc.np], vec![0.0; acc.np], vec![0.0; acc.np]];
        for (k, s) in self.specs.iter().enumerate() {
            // d(R_b p + t_b)/dx_k at fixed curve parameter, and d(R_b H')/dx_k
            let (d, dtm) = match self.model_dir[k] {
                Some(l) => (f.rb * eps(p, l), moving.map(|(hd, _, _)| f.rb * eps(hd, l))),
                None => match s.kind {
                    ParameterKind::BasePositionX
                    | ParameterKind::BasePositionY
                    | ParameterKind::BasePositionZ => {
                        let mut v = Vector3::zeros();
                        v[s.kind.axis()] = s.scale;
                        (v, Some(Vector3::zeros()))
                    }
                    _ => {
                        let dr = f.drb[s.kind.axis()] * s.scale;
                        (dr * pv, moving.map(|(hd, _, _)| dr * re(hd)))
                    }
                },
            };
            let mut dr = -d;
            if let (Some((_, tm, f_sig)), Some(dtm)) = (moving, dtm)
                && f_sig < 0.0
            {
                let df = dr.dot(&tm) + e.dot(&dtm);
                dr -= tm * (-df / f_sig);
            }
            for i in 0..3 {
                rows[i][k] = dr[i] / sigma;
            }
        }
        for row in rows {
            acc.j.extend(row);
        }
        e.norm()
    }
}

struct Rows {
    r: Vec<f64>,
    /// Row-major Jacobian.
    j: Vec<f64>,
    np: usize,
}

struct Frame<'a> {
    rb: &'a Matrix3<f64>,
    drb: &'a [Matrix3<f64>; 3],
    tb: &'a Vector3<f64>,
}

impl LeastSquares for Problem<'_> {
    fn residuals(&mut self, x: &DVector<f64>) -> Option<DVector<f64>> {
        let ev = self.evaluate(x, &self.accepted, false).ok()?;
        self.trial = Some((x.clone(), ev.guesses));
        Some(ev.residuals)
    }

    fn linearize(&mut self, x: &DVector<f64>) -> Option<(DVector<f64>, DMatrix<f64>)> {
        let guesses = match &self.trial {
            Some((xt, g)) if xt == x => g.clone(),
            _ => self.accepted.clone(),
        };
        let ev = self.evaluate(x, &guesses, true).ok()?;
        self.accepted = ev.guesses;
        Some((ev.residuals, ev.jacobian?))
    }
}

/// Points of the model backbone at the arc lengths `at` (robot frame) and the tip, for the
/// stable equilibrium of `m` (cold solve).
pub(crate) fn model_points(
    robot: &Robot,
    ms: &ModelSettings,
    m: &Measurement,
    at: &[f64],
) -> std::result::Result<(Vector3<f64>, Vec<Vector3<f64>>), String> {
    let eq = solve_config(robot, ms, m, &[])?;
    let mut samples = Vec::new();
    let x = inputs_of(robot.n_tubes(), m, &eq);
    integrate(
        &robot.consts,
        &controls(ms),
        mode_of(&eq),
        &x,
        Some(0.002),
        |s, y| {
            samples.push(Sample {
                s,
                p: y.p,
                t: y.r[2],
            })
        },
    );
    let mut pts = Vec::with_capacity(at.len());
    for &s in at {
        let k = samples
            .windows(2)
            .position(|w| w[1].s >= s)
            .unwrap_or(samples.len() - 2);
        let (a, b) = (&samples[k], &samples[k + 1]);
        let sig = ((s - a.s) / (b.s - a.s)).clamp(0.0, 1.0);
        pts.push(v3(hermite(a, b, sig).0));
    }
    Ok((eq.tip.position, pts))
}

/// `R_0 R_x(a) R_y(b) R_z(c)` and its derivatives with respect to `(a, b, c)`.
pub(crate) fn base_rotation(r0: &Matrix3<f64>, abc: [f64; 3]) -> (Matrix3<f64>, [Matrix3<f64>; 3]) {
    let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), abc[0]).into_inner();
    let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), abc[1]).into_inner();
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), abc[2]).into_inner();
    let hat = |v: Vector3<f64>| v.cross_matrix();
    // d/da R_x(a) = R_x(a) hat(e_x), and likewise for y and z
    let dx = rx * hat(Vector3::x());
    let dy = ry * hat(Vector3::y());
    let dz = rz * hat(Vector3::z());
    (
        r0 * rx * ry * rz,
        [r0 * dx * ry * rz, r0 * rx * dy * rz, r0 * rx * ry * dz],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_point_on_a_sampled_circle() {
        // a circle of radius 0.1 in the y-z plane sampled every 0.02 rad of arc
        let rad = 0.1;
        let samples: Vec<Sample<f64>> = (0..=50)
            .map(|k| {
                let s = k as f64 * 0.002;
                let a = s / rad;
                Sample {
                    s,
                    p: [0.0, -rad * (1.0 - a.cos()), rad * a.sin()],
                    t: [0.0, -a.sin(), a.cos()],
                }
            })
            .collect();
        // a point 5 mm outside the circle at angle 0.537 rad: nearest at that angle, 5 mm away
        let a: f64 = 0.537;
        let b = Vector3::new(0.0, -rad + (rad + 0.005) * a.cos(), (rad + 0.005) * a.sin());
        let (k, sig, interior) = nearest(&samples, &b);
        assert!(interior);
        let (p, d, _) = hermite(&samples[k], &samples[k + 1], sig);
        let dist = (b - v3(p)).norm();
        assert!((dist - 0.005).abs() < 1e-9, "{dist}");
        // the residual is normal to the curve
        assert!((b - v3(p)).dot(&v3(d)).abs() < 1e-12);
        // beyond the end: nearest is the end point, not interior
        let (k, sig, interior) = nearest(&samples, &Vector3::new(0.0, 0.0, -0.01));
        assert_eq!((k, sig, interior), (0, 0.0, false));
    }

    #[test]
    fn base_rotation_derivatives_match_finite_differences() {
        let r0 = Rotation3::new(Vector3::new(0.3, -0.2, 0.9)).into_inner();
        let abc = [0.1, -0.3, 0.2];
        let (_, d) = base_rotation(&r0, abc);
        for k in 0..3 {
            let h = 1e-6;
            let mut p = abc;
            p[k] += h;
            let mut m = abc;
            m[k] -= h;
            let fd = (base_rotation(&r0, p).0 - base_rotation(&r0, m).0) / (2.0 * h);
            assert!((fd - d[k]).norm() < 1e-8, "{k}: {fd} {}", d[k]);
        }
    }
}
