//! Result objects: `ctr.Solution` (one BVP solution), `ctr.IvpResult`, `ctr.IvpBatch` and
//! `ctr.Backbone` (`ctr.SolutionBatch` is in `batch`). Each wraps the Rust value and
//! turns it into float64 numpy arrays on access.

use std::sync::Arc;

use ctr_model::calibrate::equilibrium_backbone;
use ctr_model::{
    BackbonePoint, ColdStart, Equilibrium, Frame, IvpSolution, MAX_TUBES, SolveStatus, Stability,
    backbone, follow, solve,
};
use nalgebra::{Matrix3, Vector3};
use numpy::PyArrayDyn;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyTuple;

use crate::convert::{mat3, out, vec3, vector};
use crate::errors::Error;
use crate::model::{
    MAX_BACKBONE_POINTS, Model, PyRobot, compliance_of, frame_from_py, jacobian_of,
    pose_compliance_of, pose_jacobian_of, wrench_of,
};

/// Python name of a cold-start kind.
pub(crate) fn start_name(s: ColdStart) -> &'static str {
    match s {
        ColdStart::Warm => "warm",
        ColdStart::ContinuationFromAligned => "continuation_from_aligned",
        ColdStart::AlternativeWinding => "alternative_winding",
        ColdStart::Continuation => "continuation",
        ColdStart::MultiStart => "multi_start",
    }
}

fn start_of(name: &str) -> Option<ColdStart> {
    [
        ColdStart::Warm,
        ColdStart::ContinuationFromAligned,
        ColdStart::AlternativeWinding,
        ColdStart::Continuation,
        ColdStart::MultiStart,
    ]
    .into_iter()
    .find(|s| start_name(*s) == name)
}

fn status_of(name: &str) -> Option<SolveStatus> {
    [
        SolveStatus::Converged,
        SolveStatus::NotConverged,
        SolveStatus::Snapped,
    ]
    .into_iter()
    .find(|s| s.as_str() == name)
}

pub(crate) fn wrench_vec(eq: &Equilibrium) -> Vec<f64> {
    let (f, m) = (eq.wrench.force, eq.wrench.moment);
    vec![f.x, f.y, f.z, m.x, m.y, m.z]
}

/// Number of floats in the pickled state of a solution of an N-tube robot.
pub(crate) fn state_len(n: usize) -> usize {
    4 * n + 26
}

/// The floats of a solution's pickled state (layout: q, psi, moment0, wrench, residual norm,
/// iterations, snaps, tip position, tip rotation row-major, distal residuals, energy,
/// stability det, stability min singular value).
pub(crate) fn state_of(eq: &Equilibrium) -> Vec<f64> {
    let mut v = Vec::with_capacity(state_len(eq.n));
    v.extend_from_slice(eq.q());
    v.extend_from_slice(eq.psi());
    v.extend_from_slice(&eq.moment0);
    v.extend(wrench_vec(eq));
    v.push(eq.residual_norm);
    v.push(eq.iterations as f64);
    v.push(eq.snaps as f64);
    v.extend(vec3(&eq.tip.position));
    v.extend(mat3(&eq.tip.rotation));
    v.extend_from_slice(eq.tip.residual());
    v.push(eq.tip.energy);
    v.push(eq.stability.det);
    v.push(eq.stability.min_singular_value);
    v
}

pub(crate) fn eq_from_state(n: usize, status: &str, start: &str, v: &[f64]) -> Option<Equilibrium> {
    if v.len() != state_len(n) || n == 0 || n > MAX_TUBES {
        return None;
    }
    let mut it = v.iter().copied();
    let mut take = |k: usize| -> Vec<f64> { it.by_ref().take(k).collect() };
    let mut q = [0.0; 2 * MAX_TUBES];
    q[..2 * n].copy_from_slice(&take(2 * n));
    let mut psi = [0.0; MAX_TUBES];
    psi[..n].copy_from_slice(&take(n));
    let m0 = take(2);
    let w = take(6);
    let head = take(3);
    let p = take(3);
    let r = take(9);
    let mut residual = [0.0; MAX_TUBES];
    residual[..n].copy_from_slice(&take(n));
    let tail = take(3);
    Some(Equilibrium {
        n,
        q,
        psi,
        moment0: [m0[0], m0[1]],
        wrench: wrench_of(&w),
        status: status_of(status)?,
        start: start_of(start)?,
        residual_norm: head[0],
        iterations: head[1] as usize,
        snaps: head[2] as usize,
        tip: IvpSolution {
            n,
            position: Vector3::new(p[0], p[1], p[2]),
            rotation: Matrix3::from_row_slice(&r),
            residual,
            energy: tail[0],
        },
        stability: Stability {
            det: tail[1],
            min_singular_value: tail[2],
        },
    })
}

/// Rebuilds a pickled `Solution` (see `Solution.__reduce__`).
#[pyfunction]
pub fn _solution_from_state(
    robot: &Bound<'_, PyRobot>,
    status: &str,
    start: &str,
    state: Vec<f64>,
) -> PyResult<Solution> {
    let model = robot.get().model.clone();
    let eq = eq_from_state(model.robot.n_tubes(), status, start, &state).ok_or_else(|| {
        PyValueError::new_err("not the pickled state of a solution of this robot")
    })?;
    Ok(Solution::new(model, eq))
}

/// A solution of the boundary value problem at one joint configuration (or, when `converged`
/// is false, the last iterate of the solver). Arrays are float64, SI units.
#[pyclass(frozen, module = "ctr._ctr", name = "Solution")]
pub struct Solution {
    /// The robot and settings it was solved with.
    pub model: Arc<Model>,
    /// The Rust solution.
    pub eq: Equilibrium,
}

impl Solution {
    /// Wraps a solution of `model`'s robot.
    pub fn new(model: Arc<Model>, eq: Equilibrium) -> Solution {
        Solution { model, eq }
    }
}

fn check_step(step: f64) -> PyResult<()> {
    if step.is_finite() && step > 0.0 {
        Ok(())
    } else {
        Err(PyValueError::new_err(format!(
            "`step`: expected a finite length > 0 (m), got {step}"
        )))
    }
}

#[pymethods]
impl Solution {
    /// The robot this solution belongs to (with the settings it was solved with).
    #[getter]
    fn robot(&self) -> PyRobot {
        PyRobot {
            model: self.model.clone(),
        }
    }

    /// Joints q (2N,).
    #[getter]
    fn q<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        out(py, &[2 * self.eq.n], self.eq.q().to_vec())
    }

    /// Base torsions psi (N,), 1/m.
    #[getter]
    fn psi<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        out(py, &[self.eq.n], self.eq.psi().to_vec())
    }

    /// Tip position (3,), m, world frame.
    #[getter]
    fn tip<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        out(py, &[3], vec3(&self.eq.tip.position).to_vec())
    }

    /// Tip frame (3, 3): columns material x, y and tangent of tube 1 at its tip.
    #[getter]
    fn rotation<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        out(py, &[3, 3], mat3(&self.eq.tip.rotation).to_vec())
    }

    /// Max-norm of the BVP residual (1/m).
    #[getter]
    fn residual(&self) -> f64 {
        self.eq.residual_norm
    }

    /// Distal residuals (N,), 1/m: `u_iz` at each tube's end (for a loaded solve the first is
    /// the tip torsion balance).
    #[getter]
    fn residuals<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        out(py, &[self.eq.n], self.eq.tip.residual().to_vec())
    }

    /// True when the solution satisfies the boundary conditions (status `converged` or
    /// `snapped`).
    #[getter]
    fn converged(&self) -> bool {
        self.eq.status.is_solution()
    }

    /// `converged`, `not_converged` or `snapped`.
    #[getter]
    fn status(&self) -> &'static str {
        self.eq.status.as_str()
    }

    /// How the solution was found: `warm`, `continuation_from_aligned`,
    /// `alternative_winding`, `continuation` or `multi_start`.
    #[getter]
    fn start(&self) -> &'static str {
        start_name(self.eq.start)
    }

    /// Signed stability measure: positive stable, near 0 about to snap, negative unstable.
    #[getter]
    fn stability(&self) -> f64 {
        self.eq.stability.measure()
    }

    /// Determinant of the stability matrix.
    #[getter]
    fn stability_det(&self) -> f64 {
        self.eq.stability.det
    }

    /// Smallest singular value of the stability matrix.
    #[getter]
    fn stability_min_singular_value(&self) -> f64 {
        self.eq.stability.min_singular_value
    }

    /// True when the stability measure is positive.
    #[getter]
    fn is_stable(&self) -> bool {
        self.eq.stability.is_stable()
    }

    /// Elastic energy of the tubes (J).
    #[getter]
    fn energy(&self) -> f64 {
        self.eq.tip.energy
    }

    /// Newton iterations spent.
    #[getter]
    fn iterations(&self) -> usize {
        self.eq.iterations
    }

    /// Snaps met on the way (branch following only).
    #[getter]
    fn snaps(&self) -> usize {
        self.eq.snaps
    }

    /// The tip wrench (6,) the solution is for: force (N), moment (N m), world frame.
    #[getter]
    fn wrench<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        out(py, &[6], wrench_vec(&self.eq))
    }

    /// True when the wrench is non-zero.
    #[getter]
    fn loaded(&self) -> bool {
        self.eq.loaded()
    }

    /// Backbone positions (M, 3), at most `step` metres apart, from the entry to the tip
    /// (with the tip wrench, for a loaded solution).
    #[pyo3(signature = (step=1e-3))]
    fn backbone<'py>(&self, py: Python<'py>, step: f64) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let b = self.frames(py, step)?;
        out(py, &[b.points.len(), 3], b.positions())
    }

    /// Backbone samples with frames, torsions and twists along s (see `Backbone`); for a
    /// loaded solution, of the loaded equilibrium (its last sample is `tip`).
    #[pyo3(signature = (step=1e-3))]
    fn frames(&self, py: Python<'_>, step: f64) -> PyResult<Backbone> {
        Backbone::of_solution(py, self.model.clone(), self.eq, step)
    }

    /// The tip Jacobian d(tip)/dq (3, 2N) at this solution; `ConvergenceError` if unconverged.
    fn jacobian<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let (model, eq) = (self.model.clone(), self.eq);
        let j = py.detach(move || jacobian_of(&model, &eq, None))?;
        out(py, &[3, 2 * self.eq.n], j)
    }

    /// The compliance d(tip)/d(tip force) (3, 3), m/N; `ConvergenceError` if unconverged.
    fn compliance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let (model, eq) = (self.model.clone(), self.eq);
        let c = py.detach(move || compliance_of(&model, &eq, None))?;
        out(py, &[3, 3], c)
    }

    /// The pose Jacobian (6, 2N) at this solution (see `Robot.pose_jacobian`; `frame`:
    /// `"spatial"` or `"body"`); `ConvergenceError` if unconverged.
    #[pyo3(signature = (frame=Frame::Spatial), text_signature = "($self, frame='spatial')")]
    fn pose_jacobian<'py>(
        &self,
        py: Python<'py>,
        #[pyo3(from_py_with = frame_from_py)] frame: Frame,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let (model, eq) = (self.model.clone(), self.eq);
        let j = py.detach(move || pose_jacobian_of(&model, &eq, None, frame))?;
        out(py, &[6, 2 * self.eq.n], j)
    }

    /// The 6 x 6 compliance at this solution (see `Robot.pose_compliance`; `frame`:
    /// `"spatial"` or `"body"`); `ConvergenceError` if unconverged.
    #[pyo3(signature = (frame=Frame::Spatial), text_signature = "($self, frame='spatial')")]
    fn pose_compliance<'py>(
        &self,
        py: Python<'py>,
        #[pyo3(from_py_with = frame_from_py)] frame: Frame,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let (model, eq) = (self.model.clone(), self.eq);
        let c = py.detach(move || pose_compliance_of(&model, &eq, None, frame))?;
        out(py, &[6, 6], c)
    }

    /// Follows this solution's branch to joints `q` (2N,) with an optional `wrench` (6,),
    /// however far the step is; the result's status is `snapped` when the branch ended on the
    /// way. From an unconverged solution (no branch to follow) it solves cold, as
    /// `Robot.follow` does (which also solves a row cold when it is farther than
    /// `ctr_model::PATH_STEP` from the row before).
    #[pyo3(signature = (q, wrench=None))]
    fn follow(
        &self,
        py: Python<'_>,
        q: &Bound<'_, PyAny>,
        wrench: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Solution> {
        let q = vector(q, "q", 2 * self.eq.n)?;
        let w = match wrench.filter(|o| !o.is_none()) {
            Some(o) => Some(wrench_of(&vector(o, "wrench", 6)?)),
            None => None,
        };
        let (model, from) = (self.model.clone(), self.eq);
        let eq = py
            .detach(move || {
                if from.status.is_solution() {
                    follow(&model.robot, &model.settings, &from, &q, w.as_ref())
                } else {
                    solve(&model.robot, &model.settings, &q, w.as_ref())
                }
            })
            .map_err(Error::from)?;
        Ok(Solution::new(self.model.clone(), eq))
    }

    fn __repr__(&self) -> String {
        let p = self.eq.tip.position;
        format!(
            "Solution(status={:?}, tip=[{:.6}, {:.6}, {:.6}], residual={:.2e}, stability={:.3e})",
            self.eq.status.as_str(),
            p.x,
            p.y,
            p.z,
            self.eq.residual_norm,
            self.eq.stability.measure()
        )
    }

    /// Pickles as the robot and the solution's numbers (for process pools and Dask workers).
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let ctor = py.import("ctr._ctr")?.getattr("_solution_from_state")?;
        let robot = Bound::new(
            py,
            PyRobot {
                model: self.model.clone(),
            },
        )?;
        let args = (
            robot,
            self.eq.status.as_str(),
            start_name(self.eq.start),
            state_of(&self.eq),
        )
            .into_pyobject(py)?;
        PyTuple::new(py, [ctor, args.into_any()])
    }
}

/// Result of one initial value problem (`Robot.solve_ivp`, `Robot.ivp_derivatives`).
#[pyclass(frozen, module = "ctr._ctr", name = "IvpResult")]
pub struct IvpResult {
    sol: IvpSolution,
    /// `dtip` (3 x 3N) and `dresidual` (N x 3N), row-major, when computed.
    derivatives: Option<(Vec<f64>, Vec<f64>)>,
}

impl IvpResult {
    /// Wraps an IVP solution and optionally its derivatives.
    pub fn new(sol: IvpSolution, derivatives: Option<(Vec<f64>, Vec<f64>)>) -> IvpResult {
        IvpResult { sol, derivatives }
    }
}

#[pymethods]
impl IvpResult {
    /// Tip position (3,), m.
    #[getter]
    fn tip<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        out(py, &[3], vec3(&self.sol.position).to_vec())
    }

    /// Tip frame (3, 3).
    #[getter]
    fn rotation<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        out(py, &[3, 3], mat3(&self.sol.rotation).to_vec())
    }

    /// Distal residuals e_i = u_iz(beta_i + L_i) (N,), 1/m.
    #[getter]
    fn residual<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        out(py, &[self.sol.n], self.sol.residual().to_vec())
    }

    /// Elastic energy (J).
    #[getter]
    fn energy(&self) -> f64 {
        self.sol.energy
    }

    /// d(tip)/d[beta, theta, psi] (3, 3N), or None without derivatives.
    #[getter]
    fn dtip<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArrayDyn<f64>>>> {
        self.derivatives
            .as_ref()
            .map(|(d, _)| out(py, &[3, 3 * self.sol.n], d.clone()))
            .transpose()
    }

    /// d(residual)/d[beta, theta, psi] (N, 3N), or None without derivatives.
    #[getter]
    fn dresidual<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArrayDyn<f64>>>> {
        let n = self.sol.n;
        self.derivatives
            .as_ref()
            .map(|(_, d)| out(py, &[n, 3 * n], d.clone()))
            .transpose()
    }

    fn __repr__(&self) -> String {
        let p = self.sol.position;
        format!("IvpResult(tip=[{:.6}, {:.6}, {:.6}])", p.x, p.y, p.z)
    }
}

/// Results of a batch of initial value problems, stacked (first axis: row).
#[pyclass(frozen, module = "ctr._ctr", name = "IvpBatch")]
pub struct IvpBatch {
    n: usize,
    sols: Vec<IvpSolution>,
}

impl IvpBatch {
    /// Wraps IVP solutions of an N-tube robot.
    pub fn new(n: usize, sols: Vec<IvpSolution>) -> IvpBatch {
        IvpBatch { n, sols }
    }
}

#[pymethods]
impl IvpBatch {
    fn __len__(&self) -> usize {
        self.sols.len()
    }

    /// Tip positions (M, 3), m.
    #[getter]
    fn tip<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let v = self.sols.iter().flat_map(|s| vec3(&s.position)).collect();
        out(py, &[self.sols.len(), 3], v)
    }

    /// Tip frames (M, 3, 3).
    #[getter]
    fn rotation<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let v = self.sols.iter().flat_map(|s| mat3(&s.rotation)).collect();
        out(py, &[self.sols.len(), 3, 3], v)
    }

    /// Distal residuals (M, N), 1/m.
    #[getter]
    fn residual<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let v = self
            .sols
            .iter()
            .flat_map(|s| s.residual().to_vec())
            .collect();
        out(py, &[self.sols.len(), self.n], v)
    }

    /// Elastic energies (M,), J.
    #[getter]
    fn energy<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let v = self.sols.iter().map(|s| s.energy).collect();
        out(py, &[self.sols.len()], v)
    }

    fn __repr__(&self) -> String {
        format!("IvpBatch(len={})", self.sols.len())
    }
}

/// Samples of the backbone from the entry point (s = 0) to the tip: arc length, position,
/// frame of tube 1, torsion and twist angle of every tube.
#[pyclass(frozen, module = "ctr._ctr", name = "Backbone")]
pub struct Backbone {
    n: usize,
    points: Vec<BackbonePoint>,
}

impl Backbone {
    /// Integrates the load-free backbone of `(q, psi)` with samples at most `step` apart.
    pub fn compute(
        py: Python<'_>,
        model: Arc<Model>,
        q: Vec<f64>,
        psi: Vec<f64>,
        step: f64,
    ) -> PyResult<Backbone> {
        check_step(step)?;
        model.robot.check_joints(&q).map_err(Error::from)?;
        let samples = model.robot.tip_arclength(&q) / step;
        if samples > MAX_BACKBONE_POINTS {
            return Err(PyValueError::new_err(format!(
                "`step`: {step} m gives {samples:.0} samples along the backbone, more than \
                 {MAX_BACKBONE_POINTS:.0}; use a larger step"
            )));
        }
        let n = model.robot.n_tubes();
        let points = py
            .detach(move || {
                let mut pts = Vec::new();
                backbone(&model.robot, &model.settings, &q, &psi, step, &mut pts).map(|()| pts)
            })
            .map_err(Error::from)?;
        Ok(Backbone { n, points })
    }

    /// The backbone of a solution, loaded or not (`ctr_model::calibrate::equilibrium_backbone`),
    /// with samples at most `step` apart.
    pub fn of_solution(
        py: Python<'_>,
        model: Arc<Model>,
        eq: Equilibrium,
        step: f64,
    ) -> PyResult<Backbone> {
        check_step(step)?;
        let samples = model.robot.tip_arclength(eq.q()) / step;
        if samples > MAX_BACKBONE_POINTS {
            return Err(PyValueError::new_err(format!(
                "`step`: {step} m gives {samples:.0} samples along the backbone, more than \
                 {MAX_BACKBONE_POINTS:.0}; use a larger step"
            )));
        }
        let n = model.robot.n_tubes();
        let points = py
            .detach(move || {
                let mut pts = Vec::new();
                equilibrium_backbone(&model.robot, &model.settings, &eq, step, &mut pts)
                    .map(|()| pts)
            })
            .map_err(Error::from)?;
        Ok(Backbone { n, points })
    }

    fn positions(&self) -> Vec<f64> {
        self.points.iter().flat_map(|p| vec3(&p.position)).collect()
    }
}

#[pymethods]
impl Backbone {
    fn __len__(&self) -> usize {
        self.points.len()
    }

    /// Arc lengths (M,), m from the entry point.
    #[getter]
    fn s<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let v = self.points.iter().map(|p| p.s).collect();
        out(py, &[self.points.len()], v)
    }

    /// Positions (M, 3), m.
    #[getter]
    fn position<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        out(py, &[self.points.len(), 3], self.positions())
    }

    /// Frames of tube 1 (M, 3, 3): columns material x, y, tangent.
    #[getter]
    fn rotation<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let v = self.points.iter().flat_map(|p| mat3(&p.rotation)).collect();
        out(py, &[self.points.len(), 3, 3], v)
    }

    /// Torsions u_iz of every tube (M, N), 1/m (after a tube's end, its distal value).
    #[getter]
    fn torsion<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let n = self.n;
        let v = self
            .points
            .iter()
            .flat_map(|p| p.torsion[..n].to_vec())
            .collect();
        out(py, &[self.points.len(), n], v)
    }

    /// Absolute twist angles of every tube (M, N), rad.
    #[getter]
    fn twist<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let n = self.n;
        let v = self
            .points
            .iter()
            .flat_map(|p| p.twist[..n].to_vec())
            .collect();
        out(py, &[self.points.len(), n], v)
    }

    fn __repr__(&self) -> String {
        format!("Backbone(len={})", self.points.len())
    }
}
