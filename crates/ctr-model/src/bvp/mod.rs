//! The boundary value problem: for joints `q` (and an optional tip wrench), find the base
//! torsions `psi` that satisfy the distal boundary conditions; follow a solution branch along a
//! joint path and report snaps; derivatives at a solution (tip Jacobian, compliance, and their
//! 6-row versions for the whole tip pose).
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
//!
//! ## Layout
//! - `status`: the result types ([`SolveStatus`], [`ColdStart`], [`Stability`],
//!   [`Equilibrium`]).
//! - `newton`: the residual problem, damped Newton, small dense linear algebra and the
//!   stability measures of a Jacobian.
//! - `continuation`: continuation along a straight path of joints and wrench, with the landing
//!   past a fold.
//! - `solve`: cold and warm solves ([`solve`], [`solve_from`]).
//! - `follow`: branch following along a joint path ([`follow`], [`follow_or_solve`],
//!   [`PathStep`]).
//! - `equilibria`: several equilibria at one configuration ([`equilibria`]).
//! - `jacobian`: the tip Jacobian and the compliance ([`tip_jacobian`], [`compliance`]) and the
//!   total derivative of the tip pose (position and rotation matrix) they and `pose` share.
//! - `pose`: the pose Jacobian (6 x 2N) and the 6 x 6 compliance of position and orientation, in
//!   world or tip coordinates ([`pose_jacobian`], [`pose_compliance`], [`Frame`]).

mod continuation;
mod equilibria;
mod follow;
mod jacobian;
mod newton;
mod pose;
mod solve;
mod status;

pub use equilibria::equilibria;
pub use follow::{
    FollowCache, PATH_STEP, PathStep, follow, follow_cached, follow_or_solve, follow_without_snap,
};
pub use jacobian::{compliance, tip_jacobian};
pub use newton::MAX_UNKNOWNS;
pub(crate) use newton::loaded_residual;
pub use pose::{Frame, pose_compliance, pose_jacobian};
pub use solve::{solve, solve_from};
pub use status::{ColdStart, Equilibrium, SolveStatus, Stability};
