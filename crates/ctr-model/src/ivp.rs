//! The initial value problem: given joints `q` and base torsions `psi`, integrate to the tip.
//!
//! This is the shooting building block of the NMPC (the controller keeps `psi` as decision
//! variables and the distal residuals `e = 0` as equality constraints), and the inner loop of
//! the BVP solver.

use nalgebra::{Matrix3, SMatrix, Vector3};

use crate::error::{ModelError, Result};
use crate::integrator::{
    Controls, Inputs, Method, Mode, Num, State, integrate, integrate_n, integrate_torsion, re,
};
use crate::robot::{MAX_TUBES, Robot, check_finite};
use crate::settings::ModelSettings;

/// Largest number of joints (2N).
pub const MAX_JOINTS: usize = 2 * MAX_TUBES;
/// Largest number of IVP inputs with derivatives: `[q (2N), psi (N)]`.
pub const MAX_IVP_INPUTS: usize = 3 * MAX_TUBES;

/// Dispatches on the number of tubes to a state sized `N`.
macro_rules! by_n {
    ($n:expr, $f:ident, $($arg:expr),*) => {
        match $n {
            1 => $f::<1>($($arg),*),
            2 => $f::<2>($($arg),*),
            3 => $f::<3>($($arg),*),
            4 => $f::<4>($($arg),*),
            5 => $f::<5>($($arg),*),
            _ => $f::<6>($($arg),*),
        }
    };
}

/// An external wrench at the tip of tube 1, world frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Wrench {
    /// Force (N).
    pub force: Vector3<f64>,
    /// Moment (N m).
    pub moment: Vector3<f64>,
}

impl Wrench {
    /// A pure tip force.
    pub fn force(f: Vector3<f64>) -> Wrench {
        Wrench {
            force: f,
            moment: Vector3::zeros(),
        }
    }

    /// True when force and moment are exactly zero.
    pub fn is_zero(&self) -> bool {
        self.force == Vector3::zeros() && self.moment == Vector3::zeros()
    }

    /// Checks that every component is finite.
    ///
    /// # Errors
    /// [`ModelError::NotFinite`] naming `wrench` and the component (0..3 force, 3..6 moment).
    pub fn check(&self) -> Result<()> {
        let v = [
            self.force.x,
            self.force.y,
            self.force.z,
            self.moment.x,
            self.moment.y,
            self.moment.z,
        ];
        check_finite("wrench", &v)
    }
}

/// Result of one IVP.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IvpSolution {
    /// Number of tubes (entries of `residual` that are used).
    pub n: usize,
    /// Tip position (m), world frame (origin at the entry point, z along the insertion axis).
    pub position: Vector3<f64>,
    /// Tip frame (columns: material x, y and tangent of tube 1 at its tip).
    pub rotation: Matrix3<f64>,
    /// Distal residuals `e_i = u_iz(beta_i + L_i)` (1/m); for a loaded solve the first entry is
    /// `u_1z(tip) - (R^T M)_z / (G_1 J_1)`.
    pub residual: [f64; MAX_TUBES],
    /// Elastic energy of the tubes (J), including the straight transmissions behind the entry.
    pub energy: f64,
}

impl IvpSolution {
    /// The used part of `residual` (length N).
    pub fn residual(&self) -> &[f64] {
        &self.residual[..self.n]
    }

    /// The first quantity that is not finite (`position`, `rotation`, `residual`, `energy`),
    /// or None when every value is.
    pub fn non_finite(&self) -> Option<&'static str> {
        if !self.position.iter().all(|v| v.is_finite()) {
            Some("position")
        } else if !self.rotation.iter().all(|v| v.is_finite()) {
            Some("rotation")
        } else if !self.residual().iter().all(|v| v.is_finite()) {
            Some("residual")
        } else if !self.energy.is_finite() {
            Some("energy")
        } else {
            None
        }
    }
}

/// IVP value and its exact first derivatives with respect to `x = [beta (N), theta (N), psi (N)]`.
///
/// Only the first N rows of `dresidual` and the first 3N columns of both matrices are used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IvpDerivatives {
    /// The value.
    pub value: IvpSolution,
    /// d(tip position)/dx, 3 x 3N used.
    pub dtip: SMatrix<f64, 3, MAX_IVP_INPUTS>,
    /// d(residual)/dx, N x 3N used.
    pub dresidual: SMatrix<f64, MAX_TUBES, MAX_IVP_INPUTS>,
}

impl Default for IvpDerivatives {
    fn default() -> Self {
        IvpDerivatives {
            value: IvpSolution {
                n: 0,
                position: Vector3::zeros(),
                rotation: Matrix3::identity(),
                residual: [0.0; MAX_TUBES],
                energy: 0.0,
            },
            dtip: SMatrix::zeros(),
            dresidual: SMatrix::zeros(),
        }
    }
}

/// One sample of the backbone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackbonePoint {
    /// Arc length from the entry point (m).
    pub s: f64,
    /// Position (m).
    pub position: Vector3<f64>,
    /// Frame of tube 1 (columns: material x, y, tangent).
    pub rotation: Matrix3<f64>,
    /// Torsion `u_iz` of every tube (1/m); after a tube's end, its distal value.
    pub torsion: [f64; MAX_TUBES],
    /// Absolute twist angle of every tube (rad).
    pub twist: [f64; MAX_TUBES],
}

pub(crate) fn controls(s: &ModelSettings) -> Controls {
    Controls {
        method: Method::Gbs(s.extrapolation_columns),
        max_step: s.max_step_m,
        max_step_angle: s.max_step_angle_rad,
        closed_form: true,
    }
}

pub(crate) fn check_psi(robot: &Robot, psi: &[f64]) -> Result<()> {
    let n = robot.n_tubes();
    if psi.len() != n {
        return Err(ModelError::Dimension {
            argument: "psi",
            expected: n,
            actual: psi.len(),
        });
    }
    check_finite("psi", psi)
}

/// Fills load-free inputs from `q` and `psi`.
pub(crate) fn inputs(n: usize, q: &[f64], psi: &[f64]) -> Inputs<f64> {
    let mut x = Inputs::zeros();
    x.beta[..n].copy_from_slice(&q[..n]);
    x.theta[..n].copy_from_slice(&q[n..2 * n]);
    x.psi[..n].copy_from_slice(&psi[..n]);
    x
}

pub(crate) fn rotation_of<T: Num, const N: usize>(s: &State<T, N>) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| re(s.r[j][i]))
}

pub(crate) fn position_of<T: Num, const N: usize>(s: &State<T, N>) -> Vector3<f64> {
    Vector3::new(re(s.p[0]), re(s.p[1]), re(s.p[2]))
}

/// Solves the load-free IVP for joints `q` (2N) and base torsions `psi` (N).
///
/// Returns the tip pose, the distal residuals and the elastic energy. Does not allocate
/// (except for the error of an overflow).
///
/// # Errors
/// Wrong lengths, non-finite values, or `q` breaking the kinematic ordering
/// ([`Robot::check_joints`]); [`ModelError::Overflow`] when the integration overflows (base
/// torsions far beyond any equilibrium's, e.g. 1e6 1/m).
///
/// ```
/// use ctr_model::{Robot, ModelSettings, ivp};
/// let robot = Robot::khadem2020();
/// let q = [-0.25, -0.2, -0.1, 0.0, 0.0, 0.0];
/// let sol = ivp(&robot, &ModelSettings::default(), &q, &[0.0; 3]).unwrap();
/// // all tubes aligned and untwisted: an equilibrium, bending in the y-z plane
/// assert!(sol.residual().iter().all(|e| e.abs() < 1e-12));
/// assert!(sol.position.x.abs() < 1e-12 && sol.position.z > 0.2);
/// ```
pub fn ivp(robot: &Robot, settings: &ModelSettings, q: &[f64], psi: &[f64]) -> Result<IvpSolution> {
    robot.check_joints(q)?;
    check_psi(robot, psi)?;
    let sol = ivp_unchecked(robot, settings, q, psi);
    match sol.non_finite() {
        None => Ok(sol),
        Some(quantity) => Err(ModelError::Overflow {
            quantity,
            q: q.to_vec(),
            psi: psi.to_vec(),
        }),
    }
}

pub(crate) fn ivp_unchecked(
    robot: &Robot,
    settings: &ModelSettings,
    q: &[f64],
    psi: &[f64],
) -> IvpSolution {
    by_n!(robot.n_tubes(), ivp_n, robot, settings, q, psi)
}

fn ivp_n<const N: usize>(
    robot: &Robot,
    settings: &ModelSettings,
    q: &[f64],
    psi: &[f64],
) -> IvpSolution {
    let c = &robot.consts;
    let x = inputs(N, q, psi);
    let y = integrate_n::<_, _, N>(c, &controls(settings), Mode::Full, &x, None, |_, _| {});
    solution_of(N, &y)
}

fn residual_n<const N: usize>(
    robot: &Robot,
    settings: &ModelSettings,
    q: &[f64],
    psi: &[f64],
    out: &mut [f64],
) {
    let x = inputs(N, q, psi);
    let y = integrate_torsion::<_, _, N>(&robot.consts, &controls(settings), &x);
    out.copy_from_slice(&y.uz);
}

/// The IVP result read off a state at the tip (real parts): residuals are the frozen torsions.
pub(crate) fn solution_of<T: Num, const N: usize>(n: usize, y: &State<T, N>) -> IvpSolution {
    let mut residual = [0.0; MAX_TUBES];
    for i in 0..n {
        residual[i] = re(y.uz[i]);
    }
    IvpSolution {
        n,
        position: position_of(y),
        rotation: rotation_of(y),
        residual,
        energy: y.energy,
    }
}

/// Only the distal residuals `e(q, psi)` (the cheapest evaluation: twist and torsion only).
///
/// # Errors
/// As [`ivp`].
pub fn residual(
    robot: &Robot,
    settings: &ModelSettings,
    q: &[f64],
    psi: &[f64],
    out: &mut [f64],
) -> Result<()> {
    robot.check_joints(q)?;
    check_psi(robot, psi)?;
    let n = robot.n_tubes();
    if out.len() != n {
        return Err(ModelError::Dimension {
            argument: "out",
            expected: n,
            actual: out.len(),
        });
    }
    by_n!(n, residual_n, robot, settings, q, psi, out);
    Ok(())
}

/// The distal residuals `e(q, psi)` and their Jacobian with respect to the base torsions alone,
/// `de/dpsi` (N x N, written to `jacobian[(i, j)]` for `i, j < N`, the rest left untouched):
/// the columns 2N..3N of [`ivp_derivatives`]'s `dresidual` from the twist and torsion only (no
/// frame or position, N derivative directions instead of 3N), a fraction of its cost. What the
/// elastic stability measure needs (`de/dpsi` is its matrix). Does not allocate.
///
/// # Errors
/// As [`ivp`], and [`ModelError::Dimension`] when `residual` is not N long.
pub fn residual_psi_jacobian(
    robot: &Robot,
    settings: &ModelSettings,
    q: &[f64],
    psi: &[f64],
    residual: &mut [f64],
    jacobian: &mut SMatrix<f64, MAX_TUBES, MAX_TUBES>,
) -> Result<()> {
    let n = check_residual_args(robot, q, psi, residual)?;
    by_n!(
        n,
        torsion_jacobian_n,
        robot,
        settings,
        q,
        psi,
        residual,
        &mut |i, j, v| { jacobian[(i, j)] = v }
    );
    let finite = (0..n).all(|i| (0..n).all(|j| jacobian[(i, j)].is_finite()));
    check_residual_out(finite, residual, q, psi)
}

/// The checks before a residual-and-Jacobian call: joints, torsions and the residual's length
/// (N, returned).
fn check_residual_args(robot: &Robot, q: &[f64], psi: &[f64], residual: &[f64]) -> Result<usize> {
    robot.check_joints(q)?;
    check_psi(robot, psi)?;
    let n = robot.n_tubes();
    if residual.len() != n {
        return Err(ModelError::Dimension {
            argument: "residual",
            expected: n,
            actual: residual.len(),
        });
    }
    Ok(n)
}

/// The residual and its Jacobian (`jacobian_finite`) came out finite, or an overflow.
fn check_residual_out(
    jacobian_finite: bool,
    residual: &[f64],
    q: &[f64],
    psi: &[f64],
) -> Result<()> {
    if !jacobian_finite || residual.iter().any(|e| !e.is_finite()) {
        return Err(ModelError::Overflow {
            quantity: "residual",
            q: q.to_vec(),
            psi: psi.to_vec(),
        });
    }
    Ok(())
}

/// The torsion integration with psi's N derivative directions.
fn torsion_jacobian_n<const N: usize>(
    robot: &Robot,
    settings: &ModelSettings,
    q: &[f64],
    psi: &[f64],
    residual: &mut [f64],
    set: &mut dyn FnMut(usize, usize, f64),
) {
    torsion_jacobian::<N, N>(
        robot,
        settings,
        q,
        psi,
        [None, None, Some(0)],
        residual,
        set,
    );
}

/// The torsion integration with `D` derivative directions, those of beta, theta and psi starting
/// at `offsets` (None: no derivatives): the residual, and `set(i, j, de_i/dx_j)` for `j < D`.
fn torsion_jacobian<const D: usize, const N: usize>(
    robot: &Robot,
    settings: &ModelSettings,
    q: &[f64],
    psi: &[f64],
    offsets: [Option<usize>; 3],
    residual: &mut [f64],
    set: &mut dyn FnMut(usize, usize, f64),
) {
    let [b, t, p] = offsets;
    let x = inputs(N, q, psi).lift::<D>(N, [b, t, p, None, None, None]);
    let y = integrate_torsion::<_, _, N>(&robot.consts, &controls(settings), &x);
    for i in 0..N {
        residual[i] = y.uz[i].re;
        for j in 0..D {
            set(i, j, y.uz[i].eps[j]);
        }
    }
}

fn derivs_dim<const D: usize, const N: usize>(
    robot: &Robot,
    settings: &ModelSettings,
    q: &[f64],
    psi: &[f64],
    out: &mut IvpDerivatives,
) {
    let c = &robot.consts;
    let n = N;
    let x = inputs(n, q, psi).lift::<D>(n, [Some(0), Some(n), Some(2 * n), None, None, None]);
    let y = integrate_n::<_, _, N>(c, &controls(settings), Mode::Full, &x, None, |_, _| {});
    out.value = solution_of(n, &y);
    out.dtip.fill(0.0);
    out.dresidual.fill(0.0);
    for (row, p) in y.p.iter().enumerate() {
        let d = p.eps;
        for k in 0..D {
            out.dtip[(row, k)] = d[k];
        }
    }
    for i in 0..n {
        let d = y.uz[i].eps;
        for k in 0..D {
            out.dresidual[(i, k)] = d[k];
        }
    }
}

/// Dispatches on the number of tubes to a monomorphised derivative width `D = 3N` and state
/// size `N`.
macro_rules! by_3n {
    ($n:expr, $f:ident, $($arg:expr),*) => {
        match $n {
            1 => $f::<3, 1>($($arg),*),
            2 => $f::<6, 2>($($arg),*),
            3 => $f::<9, 3>($($arg),*),
            4 => $f::<12, 4>($($arg),*),
            5 => $f::<15, 5>($($arg),*),
            _ => $f::<18, 6>($($arg),*),
        }
    };
}
pub(crate) use by_3n;

/// The distal residuals `e(q, psi)` and their whole Jacobian `de/d[beta, theta, psi]` (N x 3N,
/// written to `jacobian[(i, j)]` for `i < N, j < 3N`, the rest left untouched), from the twist
/// and torsion only: [`ivp_derivatives`]'s `dresidual` without the frame, position and tip
/// derivatives. Does not allocate.
///
/// # Errors
/// As [`residual_psi_jacobian`].
pub fn residual_jacobian(
    robot: &Robot,
    settings: &ModelSettings,
    q: &[f64],
    psi: &[f64],
    residual: &mut [f64],
    jacobian: &mut SMatrix<f64, MAX_TUBES, MAX_IVP_INPUTS>,
) -> Result<()> {
    let n = check_residual_args(robot, q, psi, residual)?;
    by_3n!(
        n,
        residual_jacobian_dim,
        robot,
        settings,
        q,
        psi,
        residual,
        &mut |i, j, v| { jacobian[(i, j)] = v }
    );
    let finite = (0..n).all(|i| (0..3 * n).all(|j| jacobian[(i, j)].is_finite()));
    check_residual_out(finite, residual, q, psi)
}

/// The torsion integration with the 3N directions of beta, theta and psi.
fn residual_jacobian_dim<const D: usize, const N: usize>(
    robot: &Robot,
    settings: &ModelSettings,
    q: &[f64],
    psi: &[f64],
    residual: &mut [f64],
    set: &mut dyn FnMut(usize, usize, f64),
) {
    let offsets = [Some(0), Some(N), Some(2 * N)];
    torsion_jacobian::<D, N>(robot, settings, q, psi, offsets, residual, set);
}

/// IVP with exact first derivatives of the tip position and the distal residuals with respect to
/// `[beta, theta, psi]` (forward-mode automatic differentiation through the integrator, which
/// differentiates the discrete solution exactly, including the moving segment boundaries).
/// Writes into `out`; does not allocate.
///
/// # Errors
/// As [`ivp`].
pub fn ivp_derivatives(
    robot: &Robot,
    settings: &ModelSettings,
    q: &[f64],
    psi: &[f64],
    out: &mut IvpDerivatives,
) -> Result<()> {
    robot.check_joints(q)?;
    check_psi(robot, psi)?;
    by_3n!(robot.n_tubes(), derivs_dim, robot, settings, q, psi, out);
    Ok(())
}

/// The most samples a backbone may have (not counting the segment boundaries): a `step`
/// that would give more ([`backbone_step_limit`]) is refused with [`ModelError::TooLarge`].
pub const MAX_BACKBONE_POINTS: usize = 100_000;

/// The smallest backbone step (m) that `robot` accepts for any configuration: the longest
/// possible backbone, the innermost tube's length `L_1` (the tip arc length `beta_1 + L_1`
/// with `beta_1 <= 0`), over [`MAX_BACKBONE_POINTS`].
pub fn backbone_step_limit(robot: &Robot) -> f64 {
    robot.tubes()[0].length / MAX_BACKBONE_POINTS as f64
}

/// Checks a backbone step: finite, > 0, and no more than [`MAX_BACKBONE_POINTS`] samples
/// over the tip arc length `arclength` (m).
pub(crate) fn check_backbone_step(step: f64, arclength: f64) -> Result<()> {
    check_step(step)?;
    let count = arclength / step;
    if count > MAX_BACKBONE_POINTS as f64 {
        return Err(ModelError::TooLarge {
            argument: "backbone step",
            value: step,
            constraint: format!(
                "would give {count:.3e} samples over the backbone's {arclength:.4} m, more than \
                 the {MAX_BACKBONE_POINTS} allowed: the step must be >= {:.3e} m",
                arclength / MAX_BACKBONE_POINTS as f64
            ),
        });
    }
    Ok(())
}

/// Samples the load-free backbone for `(q, psi)` at most `step` apart (and at every segment
/// boundary), appending to `out` after clearing it. Allocates only if `out` lacks capacity.
///
/// # Errors
/// As [`ivp`] (an overflow leaves `out` empty), [`ModelError::InvalidSetting`] for a
/// non-positive `step`, and [`ModelError::TooLarge`] for a step that would give more than
/// [`MAX_BACKBONE_POINTS`] samples.
pub fn backbone(
    robot: &Robot,
    settings: &ModelSettings,
    q: &[f64],
    psi: &[f64],
    step: f64,
    out: &mut Vec<BackbonePoint>,
) -> Result<()> {
    robot.check_joints(q)?;
    check_psi(robot, psi)?;
    check_backbone_step(step, robot.tip_arclength(q))?;
    let n = robot.n_tubes();
    let x = inputs(n, q, psi);
    out.clear();
    integrate(
        &robot.consts,
        &controls(settings),
        Mode::Full,
        &x,
        Some(step),
        |s, y| out.push(point(re(s), y)),
    );
    let bad = |p: &BackbonePoint| {
        if !p.position.iter().all(|v| v.is_finite()) {
            Some("position")
        } else if !p.rotation.iter().all(|v| v.is_finite()) {
            Some("rotation")
        } else if !p.torsion[..n].iter().all(|v| v.is_finite()) {
            Some("torsion")
        } else {
            None
        }
    };
    if let Some(quantity) = out.iter().find_map(bad) {
        out.clear();
        return Err(ModelError::Overflow {
            quantity,
            q: q.to_vec(),
            psi: psi.to_vec(),
        });
    }
    Ok(())
}

pub(crate) fn check_step(step: f64) -> Result<()> {
    if step.is_finite() && step > 0.0 {
        Ok(())
    } else {
        Err(ModelError::InvalidSetting {
            field: "backbone_step",
            value: step,
            constraint: "finite and > 0 m",
        })
    }
}

pub(crate) fn point<T: Num, const N: usize>(s: f64, y: &State<T, N>) -> BackbonePoint {
    let mut torsion = [0.0; MAX_TUBES];
    let mut twist = [0.0; MAX_TUBES];
    for i in 0..N.min(MAX_TUBES) {
        torsion[i] = re(y.uz[i]);
        twist[i] = y.theta[i];
    }
    BackbonePoint {
        s,
        position: position_of(y),
        rotation: rotation_of(y),
        torsion,
        twist,
    }
}

/// The crate-internal reference integrator: classical RK4 with a fixed step and no closed-form
/// segments, used to produce reference data (an independent method).
#[doc(hidden)]
pub fn ivp_reference_rk4(robot: &Robot, q: &[f64], psi: &[f64], step: f64) -> Result<IvpSolution> {
    robot.check_joints(q)?;
    check_psi(robot, psi)?;
    check_step(step)?;
    let c = &robot.consts;
    let n = c.n;
    let x = inputs(n, q, psi);
    let ctl = Controls {
        method: Method::Rk4,
        max_step: step,
        max_step_angle: f64::INFINITY,
        closed_form: false,
    };
    let y = integrate(c, &ctl, Mode::Full, &x, None, |_, _| {});
    Ok(solution_of(n, &y))
}
