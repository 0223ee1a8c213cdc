# Hand-written stubs of the native module `ctr._ctr` (crates/ctr-py/src). Keep in step with the
# Rust signatures; the tests run mypy on code that uses every name here.
import os
from typing import (
    Any,
    Callable,
    Dict,
    Iterable,
    Iterator,
    List,
    Literal,
    Mapping,
    Optional,
    Sequence,
    Tuple,
    Union,
    final,
    overload,
)

import numpy as np
from numpy.typing import ArrayLike, NDArray

__version__: str
MAX_TUBES: int
# the words of the Literal types below, as the module defines them (the Rust enums)
CONTROLLER_NAMES: Tuple[str, ...]
SOLVE_STATUSES: Tuple[str, ...]
CALIBRATION_STATUSES: Tuple[str, ...]

# A controller step's status (``ControlStep.status``; ``SimResult.status`` holds the same
# words, typed ``List[str]`` since lists are invariant); ``hold_reason`` says why for ``"hold"``.
_StepStatus = Literal[
    "converged", "iterated", "max_iterations", "deadline", "no_progress", "clipped", "ok", "hold"
]
# an equilibrium's status (``Solution.status``) and a calibration's (``Calibration.status``)
_SolveStatus = Literal["converged", "not_converged", "snapped"]
# a batch row's status: an equilibrium's, or "invalid" for a row that could not be solved
_BatchStatus = Literal["converged", "not_converged", "snapped", "invalid"]
# a robot for `simulate`: a Robot, a dict of the TOML fields, TOML text or a path
_RobotLike = Union["Robot", Mapping[str, Any], str, "os.PathLike[str]"]
# a reference for `simulate`: rows (t, x, y, z), a pair (t, xyz), a [trajectory] dict, f(t) -> xyz
_TrajectoryLike = Union[
    ArrayLike, Tuple[ArrayLike, ArrayLike], Mapping[str, Any], Callable[[float], ArrayLike]
]
# a controller of `simulate` (``CONTROLLER_NAMES``)
_ControllerName = Literal["mpc", "mpc-stable", "jacobian", "dls"]
_CalibrationStatus = Literal["converged", "stalled", "max_iterations"]
# the coordinates of a pose Jacobian or compliance: world (hybrid convention) or tip frame
_Frame = Literal["spatial", "body"]
# what a batch call does with a row that cannot be solved
_OnError = Literal["raise", "nan"]
_F64 = NDArray[np.float64]
_Path = Union[str, "os.PathLike[str]"]
_Settings = Optional[Mapping[str, Any]]
# controller and calibration settings: a dict of fields, a TOML file, or None for the defaults
_SettingsOrPath = Union[Mapping[str, Any], str, "os.PathLike[str]", None]
# calibration data: a CSV file, or a mapping with q, tip, backbone, force, labels
_CalibrationData = Union[str, "os.PathLike[str]", Mapping[str, Any]]
# a free calibration parameter: "youngs_modulus[2]", "base_position_x", or a dict
_Free = Union[str, Mapping[str, Any]]

@final
class Robot:
    """
    A concentric tube robot: a validated description (tubes innermost first, joint limits) and
    the numerical settings of its solves. Immutable; safe to share between threads.

    Joints are `q = [beta_1..beta_N, theta_1..theta_N]` (m, rad); wrenches
    `[fx, fy, fz, mx, my, mz]` (N, N m) at the tip of tube 1 in the world frame.
    """

    @staticmethod
    def from_toml(path: _Path, settings: _Settings = None) -> Robot:
        """
        Reads, parses and validates a TOML robot description file (see
        `config/robots/khadem2020.toml`). `settings`: a dict of `ModelSettings` fields.
        """
    @staticmethod
    def from_toml_str(
        text: str, source_name: str = "<string>", settings: _Settings = None
    ) -> Robot:
        """Parses and validates a TOML robot description given as text."""
    @staticmethod
    def from_dict(d: Mapping[str, Any], settings: _Settings = None) -> Robot:
        """
        Validates a robot description given as a dict with the fields of the TOML file
        (`{"tubes": [{...}, ...], "limits": {...}}`).
        """
    @staticmethod
    def khadem2020(settings: _Settings = None) -> Robot:
        """The three-tube robot of Khadem et al. (T-RO 2020), Table I, with the project's limits."""
    def with_settings(self, settings: Mapping[str, Any]) -> Robot:
        """
        A copy with other numerical settings (dict of `ModelSettings` fields; missing fields
        take their defaults).
        """
    def with_scaled_moduli(self, e_scale: ArrayLike, g_scale: ArrayLike) -> Robot:
        """A copy with each tube's Young's and shear moduli scaled by the given factors (N each)."""
    @property
    def name(self) -> str:
        """The robot's name."""
    @property
    def n_tubes(self) -> int:
        """Number of tubes N."""
    @property
    def n_joints(self) -> int:
        """Number of joints 2N."""
    @property
    def limits(self) -> Dict[str, Any]:
        """The validated joint limits (defaults filled in), keyed like the TOML `[limits]` table."""
    @property
    def tubes(self) -> List[Dict[str, Any]]:
        """
        The tubes, innermost first, with their derived quantities: `name`, `length_m`,
        `curved_length_m`, `curvature_1_m` (2,), `bending_stiffness_n_m2`,
        `torsional_stiffness_n_m2`.
        """
    @property
    def config(self) -> Dict[str, Any]:
        """The description as a dict (the fields of the TOML file); `Robot.from_dict` accepts it."""
    @property
    def settings(self) -> Dict[str, Any]:
        """The numerical settings as a dict (`ModelSettings` fields)."""
    def to_toml(self) -> str:
        """The description as TOML text (round-trips through `Robot.from_toml_str`)."""
    def check_joints(self, q: ArrayLike) -> None:
        """
        Checks `q` (2N,) against the kinematic ordering of the tubes; raises
        `InvalidJointError` naming the violated inequality.
        """
    def check_limits(self, q: ArrayLike) -> None:
        """
        Checks `q` (2N,) against every joint limit, as `ctr-control fk` checks each of its rows
        (one implementation, `ctr_model::Robot::check_limits`): first the kinematic ordering
        (as `check_joints`, raising `InvalidJointError`), then the robot's `[limits]` in this
        order: `min_base_m` per tube, `entry_margin_m`, `collar_gap_m` and `tip_gap_m` per pair,
        `rotation_range_rad` per tube; the first broken one raises `JointLimitError` (a subclass
        of `InvalidJointError`) with the limit, the tube, the value, the bound and the amount.
        """
    @overload
    def within_limits(self, q: Sequence[float]) -> bool:
        """
        Where `check_limits` passes: `q` (2N,) gives a bool, `q` (M, 2N) a bool array (M,)
        (a row with a NaN is outside). Wrong shapes raise `DimensionError`.
        """
    @overload
    def within_limits(self, q: ArrayLike) -> Union[bool, NDArray[np.bool_]]:
        """
        Where `check_limits` passes: `q` (2N,) gives a bool, `q` (M, 2N) a bool array (M,)
        (a row with a NaN is outside). Wrong shapes raise `DimensionError`.
        """
    def sample_joints(self, m: int, seed: int = 0) -> _F64:
        """
        `m` joint vectors (m, 2N) drawn uniformly within every joint limit (`within_limits`
        holds for each; rotations in the robot's `rotation_range_rad`, or in [-pi, pi) without
        one), reproducibly from `seed` (ChaCha8, as the Rust reference data).
        """
    def solve(
        self, q: ArrayLike, psi0: Optional[ArrayLike] = None, wrench: Optional[ArrayLike] = None
    ) -> Solution:
        """
        Solves the boundary value problem at `q` (2N,): cold (continuation from the aligned
        configuration) or warm from `psi0` (N,), with an optional tip `wrench` (6,). An
        unconverged solve is a value (`converged` False), not an error.
        """
    def solve_ivp(self, q: ArrayLike, psi: ArrayLike) -> IvpResult:
        """
        The load-free initial value problem for joints `q` (2N,) and base torsions `psi` (N,):
        tip pose, distal residuals and energy.
        """
    def ivp_derivatives(self, q: ArrayLike, psi: ArrayLike) -> IvpResult:
        """
        As `solve_ivp`, with the exact derivatives of tip and residuals with respect to
        `[beta, theta, psi]` (`dtip` (3, 3N), `dresidual` (N, 3N)).
        """
    def backbone(self, q: ArrayLike, psi: ArrayLike, step: float) -> Backbone:
        """
        Samples the load-free backbone of `(q, psi)` at most `step` metres apart (and at every
        segment boundary): positions, frames, torsions and twists along s.
        """
    def jacobian(
        self, q: ArrayLike, psi0: Optional[ArrayLike] = None, wrench: Optional[ArrayLike] = None
    ) -> _F64:
        """
        The tip Jacobian d(tip)/dq (3, 2N) at the solution for `q` (see `solve`); raises
        `ConvergenceError` when the solve does not converge.
        """
    def compliance(
        self, q: ArrayLike, psi0: Optional[ArrayLike] = None, wrench: Optional[ArrayLike] = None
    ) -> _F64:
        """
        The compliance d(tip)/d(tip force) (3, 3) in m/N at the solution for `q`; raises
        `ConvergenceError` when the solve does not converge.
        """
    def pose_jacobian(
        self,
        q: ArrayLike,
        psi0: Optional[ArrayLike] = None,
        wrench: Optional[ArrayLike] = None,
        *,
        frame: _Frame = "spatial",
    ) -> _F64:
        """
        The pose Jacobian (6, 2N) at the solution for `q` (see `solve`): rows 0..3 the tip
        point's linear velocity, rows 3..6 the tip frame's angular velocity, per unit joint
        rate (columns `[beta, theta]`). `frame="spatial"`: world coordinates (the hybrid
        convention of CTR papers; rows 0..3 equal `jacobian`); `"body"`: tip-frame coordinates
        (`blockdiag(R^T, R^T)` times the spatial one, `R` = `rotation`). Exact (implicit function
        theorem); raises `ConvergenceError` when the solve does not converge.
        """
    def pose_compliance(
        self,
        q: ArrayLike,
        psi0: Optional[ArrayLike] = None,
        wrench: Optional[ArrayLike] = None,
        *,
        frame: _Frame = "spatial",
    ) -> _F64:
        """
        The 6 x 6 compliance at the solution for `q`: the tip's small displacement (m) and
        rotation vector (rad) per change of the tip force (N) and moment (N m), the top-left
        block `compliance`. `frame="spatial"`: world components (a dead load, its moment about
        the tip); `"body"`: displacement, rotation and wrench in the tip frame. Symmetric when
        the tip moment is zero. Raises `ConvergenceError` when the solve does not converge.
        """
    def equilibria(
        self,
        q: ArrayLike,
        wrench: Optional[ArrayLike] = None,
        n_starts: int = 16,
        psi_range: float = 5.0,
    ) -> List[Solution]:
        """
        Every equilibrium found at `q` from the cold solve and `n_starts` further initial
        guesses spread over `[-psi_range, psi_range]^N` (1/m), without duplicates, sorted by
        energy; each with its stability.
        """
    def follow(
        self,
        q_path: ArrayLike,
        wrench: Optional[ArrayLike] = None,
        start: Optional[Solution] = None,
    ) -> SolutionBatch:
        """
        Branch following along the joint path `q_path` (M, 2N), as the robot moves: row 0 is
        solved cold (or followed from `start`, a solution of this robot), every further row by
        continuation from the previous solution; a row is solved cold after an unconverged row
        and when it is not the next point of the same motion (a step beyond
        `ctr_model::PATH_STEP`: 20 mm, 1 rad, 0.25 N or 0.01 N m), as `ctr-control fk` does.
        Snaps (the branch ends at a fold) are reported per row (`snapped`, `snap_indices`).
        `wrench`: (6,) for every row or (M, 6). Runs without the GIL, row after row on the
        calling thread (each row goes on from the one before; for many independent rows use
        `solve_batch`).
        """
    # The four batch calls run their rows in parallel without the GIL: `threads` None (one
    # thread per core, a pool shared by every call; RAYON_NUM_THREADS sets its size) or an int
    # from 1 to 1024 (1: the calling thread alone). Results in row order, the same for every
    # thread count; an error names the first failing row. `follow` runs row after row.
    def solve_batch(
        self,
        q: ArrayLike,
        psi0: Optional[ArrayLike] = None,
        wrench: Optional[ArrayLike] = None,
        *,
        threads: Optional[int] = None,
        on_error: _OnError = "raise",
    ) -> SolutionBatch:
        """
        `solve` for every row of `q` (M, 2N), independently; `psi0` (N,) or (M, N), `wrench`
        (6,) or (M, 6). Equals the loop over `solve`. Runs without the GIL, the rows in
        parallel on `threads` threads: None (the default) uses one thread per core (a pool
        shared by every call; `RAYON_NUM_THREADS` sets its size), an integer from 1 to 1024
        that many (1: the calling thread alone). The results are in row order and the same for
        every thread count; Ctrl-C stops the batch. `on_error="raise"` (the default) raises the
        first failing row's error (its `row` attribute names it); `on_error="nan"` keeps every
        row: one that cannot be solved (joints that break the tube ordering, NaN) holds NaN,
        status `invalid`, and its exception in `errors`, so a grid keeps its shape.
        """
    def solve_ivp_batch(
        self, q: ArrayLike, psi: ArrayLike, *, threads: Optional[int] = None
    ) -> IvpBatch:
        """
        `solve_ivp` for every row of `q` (M, 2N) and `psi` (M, N); `threads` as in
        `solve_batch` (the rows in parallel, the results in row order and the same for every
        thread count).
        """
    def jacobian_batch(
        self,
        q: ArrayLike,
        wrench: Optional[ArrayLike] = None,
        *,
        threads: Optional[int] = None,
        on_error: _OnError = "raise",
    ) -> _F64:
        """
        `jacobian` for every row of `q` (M, 2N): (M, 3, 2N); `threads` as in `solve_batch`.
        Every row is solved before the first Jacobian, so a row that cannot be solved is
        reported before an unconverged one. `on_error="nan"`: such rows (and unconverged ones)
        are NaN blocks instead of an error; `solve_batch(q, on_error="nan")` gives each row's
        reason (`errors`, `status`).
        """
    def compliance_batch(
        self,
        q: ArrayLike,
        wrench: Optional[ArrayLike] = None,
        *,
        threads: Optional[int] = None,
        on_error: _OnError = "raise",
    ) -> _F64:
        """
        `compliance` for every row of `q` (M, 2N): (M, 3, 3) in m/N; `threads` and `on_error`
        as in `jacobian_batch`.
        """
    def pose_jacobian_batch(
        self,
        q: ArrayLike,
        wrench: Optional[ArrayLike] = None,
        *,
        frame: _Frame = "spatial",
        threads: Optional[int] = None,
        on_error: _OnError = "raise",
    ) -> _F64:
        """
        `pose_jacobian` for every row of `q` (M, 2N): (M, 6, 2N); `frame`, `threads` and
        `on_error` as in `pose_jacobian` and `jacobian_batch`.
        """
    def pose_compliance_batch(
        self,
        q: ArrayLike,
        wrench: Optional[ArrayLike] = None,
        *,
        frame: _Frame = "spatial",
        threads: Optional[int] = None,
        on_error: _OnError = "raise",
    ) -> _F64:
        """
        `pose_compliance` for every row of `q` (M, 2N): (M, 6, 6); `frame`, `threads` and
        `on_error` as in `pose_compliance` and `jacobian_batch`.
        """
    def calibrate(
        self,
        data: _CalibrationData,
        free: Optional[Iterable[_Free]] = None,
        settings: _SettingsOrPath = None,
        skip_bad_rows: bool = False,
    ) -> Calibration:
        """
        Fits tube parameters (per tube E, G, precurvature, straight length; optionally the
        robot's pose in the measurement frame) to measured tips and unordered backbone points
        by bounded Levenberg-Marquardt (`ctr_model::calibrate`), starting from this robot.

        `data`: the CSV file of `ctr-control calibrate` (errors name the line and column; with
        `skip_bad_rows` bad rows are left out and listed in `rejected_rows`), or a dict with
        `q` (M, 2N), `tip` (M, 3), optional `backbone` ((M, P, 3) or a list of M (P_j, 3)
        arrays), `force` (M, 3) (N, robot frame) and `labels` (M str); errors name the
        argument and row. `free`: the parameters to fit, as names (`"youngs_modulus[2]"`,
        `"shear_modulus[1]"`, `"curvature[3]"`, `"straight_length[1]"`, `"base_position_x"`,
        `"base_rotation_z"`, ...) or dicts with `parameter`, `tube`, `min`, `max`; default: the
        settings' `free`, else E of tubes 2..N and G and curvature of every tube. `settings`: a
        dict of `CalibrationSettings` fields, a TOML file or None. Runs without the GIL.
        """
    def __eq__(self, other: object) -> bool: ...
    def __hash__(self) -> int: ...

@final
class Solution:
    """
    A solution of the boundary value problem at one joint configuration (or, when `converged`
    is false, the last iterate of the solver). Arrays are float64, SI units.
    """

    @property
    def robot(self) -> Robot:
        """The robot this solution belongs to (with the settings it was solved with)."""
    @property
    def q(self) -> _F64:
        """Joints q (2N,)."""
    @property
    def psi(self) -> _F64:
        """Base torsions psi (N,), 1/m."""
    @property
    def tip(self) -> _F64:
        """Tip position (3,), m, world frame."""
    @property
    def rotation(self) -> _F64:
        """Tip frame (3, 3): columns material x, y and tangent of tube 1 at its tip."""
    @property
    def residual(self) -> float:
        """Max-norm of the BVP residual (1/m)."""
    @property
    def residuals(self) -> _F64:
        """
        Distal residuals (N,), 1/m: `u_iz` at each tube's end (for a loaded solve the first is
        the tip torsion balance).
        """
    @property
    def converged(self) -> bool:
        """
        True when the solution satisfies the boundary conditions (status `converged` or
        `snapped`).
        """
    @property
    def status(self) -> _SolveStatus:
        """`converged`, `not_converged` or `snapped`."""
    @property
    def start(self) -> str:
        """
        How the solution was found: `warm`, `continuation_from_aligned`,
        `alternative_winding`, `continuation` or `multi_start`.
        """
    @property
    def stability(self) -> float:
        """Signed stability measure: positive stable, near 0 about to snap, negative unstable."""
    @property
    def stability_det(self) -> float:
        """Determinant of the stability matrix."""
    @property
    def stability_min_singular_value(self) -> float:
        """Smallest singular value of the stability matrix."""
    @property
    def is_stable(self) -> bool:
        """True when the stability measure is positive."""
    @property
    def energy(self) -> float:
        """Elastic energy of the tubes (J)."""
    @property
    def iterations(self) -> int:
        """Newton iterations spent."""
    @property
    def snaps(self) -> int:
        """Snaps met on the way (branch following only)."""
    @property
    def wrench(self) -> _F64:
        """The tip wrench (6,) the solution is for: force (N), moment (N m), world frame."""
    @property
    def loaded(self) -> bool:
        """True when the wrench is non-zero."""
    def backbone(self, step: float = 1e-3) -> _F64:
        """
        Backbone positions (M, 3), at most `step` metres apart, from the entry to the tip
        (with the tip wrench, for a loaded solution).
        """
    def frames(self, step: float = 1e-3) -> Backbone:
        """
        Backbone samples with frames, torsions and twists along s (see `Backbone`); for a
        loaded solution, of the loaded equilibrium (its last sample is `tip`).
        """
    def jacobian(self) -> _F64:
        """
        The tip Jacobian d(tip)/dq (3, 2N) at this solution; `ConvergenceError` if unconverged.
        """
    def compliance(self) -> _F64:
        """The compliance d(tip)/d(tip force) (3, 3), m/N; `ConvergenceError` if unconverged."""
    def pose_jacobian(self, frame: _Frame = "spatial") -> _F64:
        """
        The pose Jacobian (6, 2N) at this solution (see `Robot.pose_jacobian`; `frame`:
        `"spatial"` or `"body"`); `ConvergenceError` if unconverged.
        """
    def pose_compliance(self, frame: _Frame = "spatial") -> _F64:
        """
        The 6 x 6 compliance at this solution (see `Robot.pose_compliance`; `frame`:
        `"spatial"` or `"body"`); `ConvergenceError` if unconverged.
        """
    def follow(self, q: ArrayLike, wrench: Optional[ArrayLike] = None) -> Solution:
        """
        Follows this solution's branch to joints `q` (2N,) with an optional `wrench` (6,),
        however far the step is; the result's status is `snapped` when the branch ended on the
        way. From an unconverged solution (no branch to follow) it solves cold, as
        `Robot.follow` does (which also solves a row cold when it is farther than
        `ctr_model::PATH_STEP` from the row before).
        """

@final
class SolutionBatch:
    """
    Solutions for the rows of a batch or along a followed path, as stacked arrays (first axis:
    row), each built once and read-only. Index it as a numpy array's first axis: `batch[i]` is
    one `Solution`; `batch[2:5]`, `batch[batch.converged]` and `batch[[0, 3]]` are batches.
    Rows that could not be solved (`on_error="nan"`) hold NaN, status `invalid`, and their
    exception in `errors`.
    """

    def __len__(self) -> int: ...
    @overload
    def __getitem__(self, index: Union[int, np.integer[Any]]) -> Solution: ...
    @overload
    def __getitem__(
        self, index: Union[slice, Sequence[int], Sequence[bool], NDArray[np.bool_], NDArray[np.integer[Any]]]
    ) -> SolutionBatch: ...
    def __iter__(self) -> Iterator[Solution]: ...
    @property
    def robot(self) -> Robot:
        """The robot these solutions belong to."""
    @property
    def q(self) -> _F64:
        """Joints (M, 2N), read-only."""
    @property
    def psi(self) -> _F64:
        """Base torsions (M, N), 1/m, read-only."""
    @property
    def tip(self) -> _F64:
        """Tip positions (M, 3), m, read-only."""
    @property
    def rotation(self) -> _F64:
        """Tip frames (M, 3, 3), read-only."""
    @property
    def residual(self) -> _F64:
        """Residual max-norms (M,), 1/m, read-only."""
    @property
    def stability(self) -> _F64:
        """Stability measures (M,), read-only."""
    @property
    def energy(self) -> _F64:
        """Elastic energies (M,), J, read-only."""
    @property
    def wrench(self) -> _F64:
        """Tip wrenches (M, 6): force (N), moment (N m), world frame; read-only."""
    @property
    def iterations(self) -> NDArray[np.int64]:
        """Newton iterations of each row (M,) int64, read-only."""
    @property
    def converged(self) -> NDArray[np.bool_]:
        """Whether each row satisfies the boundary conditions (M,) bool, read-only."""
    @property
    def snapped(self) -> NDArray[np.bool_]:
        """Whether the branch ended (a snap) on the way to each row (M,) bool, read-only."""
    @property
    def snaps(self) -> NDArray[np.int64]:
        """Snaps met on the way to each row (M,) int64, read-only."""
    @property
    def valid(self) -> NDArray[np.bool_]:
        """
        Whether each row was solved at all (M,) bool, read-only: False for a row that could
        not be solved (`on_error="nan"`; its exception is in `errors`).
        """
    @property
    def snap_indices(self) -> NDArray[np.int64]:
        """Rows reached by a snap (K,) int64: the snap events of a followed path."""
    @property
    def status(self) -> List[_BatchStatus]:
        """
        Status of each row (`converged`, `not_converged`, `snapped`, or `invalid` for a row that
        could not be solved).
        """
    @property
    def errors(self) -> List[Optional[BaseException]]:
        """
        Per row, the exception a row that could not be solved would have raised
        (`on_error="nan"`), else None.
        """
    def to_dict(self, *, flat: bool = False) -> Dict[str, Any]:
        """
        The columns as a dict. `flat=False`: the arrays of the properties (`q`, `psi`, `tip`,
        `rotation`, `wrench`, `residual`, `stability`, `energy`, `iterations`, `snaps`,
        `converged`, `snapped`, `valid`) plus lists `status`, `start` and `error` (each row's
        message or None). `flat=True`: one 1-D column per number (`beta_1`.., `theta_1`..,
        `psi_1`.., `tip_x`, `tip_y`, `tip_z`, `rotation_11`..`rotation_33`, `force_x`..
        `moment_z`, then the rest as above), so that `pandas.DataFrame(batch.to_dict(flat=True))`
        is a table with one row per solution.
        """

@final
class IvpResult:
    """Result of one initial value problem (`Robot.solve_ivp`, `Robot.ivp_derivatives`)."""

    @property
    def tip(self) -> _F64:
        """Tip position (3,), m."""
    @property
    def rotation(self) -> _F64:
        """Tip frame (3, 3)."""
    @property
    def residual(self) -> _F64:
        """Distal residuals e_i = u_iz(beta_i + L_i) (N,), 1/m."""
    @property
    def energy(self) -> float:
        """Elastic energy (J)."""
    @property
    def dtip(self) -> Optional[_F64]:
        """d(tip)/d[beta, theta, psi] (3, 3N), or None without derivatives."""
    @property
    def dresidual(self) -> Optional[_F64]:
        """d(residual)/d[beta, theta, psi] (N, 3N), or None without derivatives."""

@final
class IvpBatch:
    """Results of a batch of initial value problems, stacked (first axis: row)."""

    def __len__(self) -> int: ...
    @property
    def tip(self) -> _F64:
        """Tip positions (M, 3), m."""
    @property
    def rotation(self) -> _F64:
        """Tip frames (M, 3, 3)."""
    @property
    def residual(self) -> _F64:
        """Distal residuals (M, N), 1/m."""
    @property
    def energy(self) -> _F64:
        """Elastic energies (M,), J."""

@final
class Backbone:
    """
    Samples of the backbone from the entry point (s = 0) to the tip: arc length, position,
    frame of tube 1, torsion and twist angle of every tube.
    """

    def __len__(self) -> int: ...
    @property
    def s(self) -> _F64:
        """Arc lengths (M,), m from the entry point."""
    @property
    def position(self) -> _F64:
        """Positions (M, 3), m."""
    @property
    def rotation(self) -> _F64:
        """Frames of tube 1 (M, 3, 3): columns material x, y, tangent."""
    @property
    def torsion(self) -> _F64:
        """Torsions u_iz of every tube (M, N), 1/m (after a tube's end, its distal value)."""
    @property
    def twist(self) -> _F64:
        """Absolute twist angles of every tube (M, N), rad."""

@final
class Calibration:
    """
    The result of `Robot.calibrate` (`ctr_model::Calibration`): fitted parameters with their
    standard errors and confidence intervals, per-configuration residuals, the identifiability
    analysis and warnings, and the calibrated robot. Arrays follow the order of the free
    parameters (`names`) or of the configurations.
    """

    @property
    def status(self) -> _CalibrationStatus:
        """`converged`, `stalled` or `max_iterations`."""
    @property
    def iterations(self) -> int:
        """Levenberg-Marquardt iterations."""
    @property
    def evaluations(self) -> int:
        """Model evaluations."""
    @property
    def names(self) -> List[str]:
        """The free parameters' names (`youngs_modulus[2]`, `base_position_x`, ...)."""
    @property
    def values(self) -> _F64:
        """Fitted values (P,), SI units (Pa, 1/m, m, rad)."""
    @property
    def initial(self) -> _F64:
        """Initial (nominal) values (P,)."""
    @property
    def standard_errors(self) -> _F64:
        """
        Standard errors (P,); NaN where a parameter is not identifiable, at a bound, or the
        data have no redundancy.
        """
    @property
    def confidence_intervals(self) -> _F64:
        """
        Confidence intervals (P, 2) at the settings' `confidence_level`; NaN as for
        `standard_errors`.
        """
    @property
    def identifiable(self) -> NDArray[np.bool_]:
        """Per parameter: identifiable from the data (P,)."""
    @property
    def at_bound(self) -> NDArray[np.bool_]:
        """Per parameter: the fit ended at a bound (P,)."""
    @property
    def parameters(self) -> List[Dict[str, Any]]:
        """
        The fitted parameters as dicts (`parameter`, `tube`, `name`, `unit`, `initial`,
        `value`, `bounds`, `standard_error`, `confidence_interval`, `at_bound`,
        `identifiable`).
        """
    @property
    def residuals(self) -> List[Dict[str, Any]]:
        """
        Per-configuration residuals as dicts (`label`, `line` (0 for data given as arrays),
        `tip_error_m`, `initial_tip_error_m`, `backbone_rms_m`, `initial_backbone_rms_m`,
        `backbone_max_m`, `stability`, `used`), in the order of the data.
        """
    @property
    def tip_errors(self) -> _F64:
        """Fitted tip error per configuration (M,), m; NaN without a measured tip."""
    @property
    def initial_tip_errors(self) -> _F64:
        """Tip error per configuration with the nominal parameters (M,), m."""
    @property
    def rms_tip_error_m(self) -> Optional[float]:
        """RMS tip error, fitted (m), or None without tips."""
    @property
    def initial_rms_tip_error_m(self) -> Optional[float]:
        """RMS tip error with the nominal parameters (m)."""
    @property
    def rms_backbone_m(self) -> Optional[float]:
        """RMS point-to-curve distance of the backbone points, fitted (m), or None."""
    @property
    def initial_rms_backbone_m(self) -> Optional[float]:
        """The same with the nominal parameters (m)."""
    @property
    def residual_scale(self) -> float:
        """Residual scale `sqrt(|r|^2 / dof)` of the weighted residuals."""
    @property
    def degrees_of_freedom(self) -> int:
        """Degrees of freedom of the fit."""
    @property
    def identifiability(self) -> Dict[str, Any]:
        """
        The identifiability analysis as a dict (`rank`, `n_parameters`,
        `relative_singular_values`, `null_directions`).
        """
    @property
    def is_identifiable(self) -> bool:
        """True when every parameter not at a bound is identifiable."""
    @property
    def reliable(self) -> bool:
        """
        Whether the fit can be trusted: converged, every free parameter identifiable and inside
        its bounds, and the residuals explained (residual scale, and RMS tip error over
        `sqrt(3) tip_sigma_m`, at most the settings' `max_residual_scale`, default 2). When
        False, `Robot.calibrate` issues each of `warnings` as a `ctr.CalibrationWarning`.
        """
    @property
    def warnings(self) -> List[str]:
        """
        Warnings for a person to read (not identifiable, at bounds, not converged, outliers,
        residuals far above the stated noise).
        """
    @property
    def rejected_rows(self) -> List[Dict[str, Any]]:
        """Rows of a CSV file left out with `skip_bad_rows` (dicts with `line`, `reason`)."""
    @property
    def base_position_m(self) -> _F64:
        """Fitted entry point of the robot in the measurement frame (3,), m."""
    @property
    def base_rotation_rad(self) -> _F64:
        """
        Fitted orientation of the robot frame in the measurement frame, rotation vector (3,),
        rad.
        """
    @property
    def robot(self) -> Robot:
        """The calibrated robot (with the model settings of the robot that was calibrated)."""
    def robot_toml(self) -> str:
        """
        The calibrated description as TOML, headed by comments that summarise the fit (loads
        with `Robot.from_toml_str`).
        """
    def report_toml(self) -> str:
        """The whole result as TOML (the report of `ctr-control calibrate`)."""
    def write_toml(self, path: _Path) -> None:
        """Writes `robot_toml()` to `path` (the calibrated robot for the controller)."""

@final
class ControlStep:
    """The result of one control step (`ctr_mpc::ControlStep`), with the NMPC's plan after it."""

    @property
    def command(self) -> _F64:
        """The joint target for the next sample (2N,), inside every limit (m, rad)."""
    @property
    def status(self) -> _StepStatus:
        """
        `converged`, `iterated`, `max_iterations`, `deadline`, `no_progress`, `clipped`, `ok`
        or `hold`.
        """
    @property
    def hold_reason(self) -> Optional[str]:
        """Why the step held the measured joints (status `hold`), else None."""
    @property
    def iterations(self) -> int:
        """SQP iterations (0 for the baselines)."""
    @property
    def qp_iterations(self) -> int:
        """Interior-point iterations of all QPs of the step."""
    @property
    def kkt_residual(self) -> float:
        """KKT residual of the last SQP iterate (0 for the baselines, NaN for a hold)."""
    @property
    def bc_residual(self) -> float:
        """Max-norm of the distal boundary conditions at the commanded step (1/m)."""
    @property
    def compute_time_s(self) -> float:
        """Wall time of the step, including its preparation (s)."""
    @property
    def plan_q(self) -> Optional[_F64]:
        """
        NMPC: the planned joints after the step (K, 2N); row 0 is the command. None for the
        baselines.
        """
    @property
    def plan_psi(self) -> Optional[_F64]:
        """NMPC: the planned base torsions (K, N), 1/m. None for the baselines."""
    @property
    def predicted_tip(self) -> Optional[_F64]:
        """
        NMPC: the predicted tips of the plan (K, 3), m (model tip plus the disturbance
        estimate, as of the last linearisation). None for the baselines.
        """

@final
class Mpc:
    """
    The nonlinear MPC of Khadem et al. (T-RO 2020) by SQP (`ctr_mpc::Mpc`) for the nominal
    `robot` (with its model settings). `settings`: a dict of `MpcSettings` fields, a TOML
    file (`config/controllers/paper.toml`) or None for the defaults. `realtime`: the converged
    mode stops at the settings' wall-clock `deadline_s`, as a real-time loop must (default);
    False iterates to convergence or `max_iterations` only, so that results do not depend on the
    machine's speed (as `simulate` does unless asked for real time).
    """

    def __init__(
        self, robot: Robot, settings: _SettingsOrPath = None, *, realtime: bool = True
    ) -> None: ...
    def step(self, q_meas: ArrayLike, x_meas: ArrayLike, reference: ArrayLike) -> ControlStep:
        """
        One control step (preparation, if not done, and feedback): `q_meas` (2N,) the measured
        joints, `x_meas` (3,) the measured tip (m), `reference` (K + 1, 3) the desired tip at
        `t_0, t_0 + Ts, .., t_0 + K Ts` (row 0 is not used by the NMPC). Solver trouble is a
        `hold` status, not an exception. Runs without the GIL.
        """
    def prepare(self) -> None:
        """
        The preparation step (shift the plan, linearise, assemble the QP) that may run after a
        command is out and before the next measurement; `step` runs it itself when it was not
        called. Runs without the GIL.
        """
    def reset(self) -> None:
        """Forgets the plan and the followed branch (e.g. after the robot was moved by hand)."""
    @property
    def realtime(self) -> bool:
        """Whether the converged mode stops at its wall-clock deadline (the `realtime` argument)."""
    @property
    def name(self) -> str:
        """A short name (`mpc-k5`, `mpc-k5-stable`)."""
    @property
    def horizon(self) -> int:
        """Prediction horizon K (samples); `reference` has K + 1 rows."""
    @property
    def sample_time(self) -> float:
        """Sample period Ts (s)."""
    @property
    def settings(self) -> Dict[str, Any]:
        """The validated settings as a dict (`MpcSettings` fields)."""
    @property
    def robot(self) -> Robot:
        """The nominal robot."""
    @property
    def disturbance(self) -> _F64:
        """The current output-disturbance estimate (3,), m: measured minus model tip."""

@final
class JacobianController:
    """
    The paper's resolved-rate baseline (eq. 19: the pseudo-inverse of the tip Jacobian, Kp = 2) for the nominal `robot`. `settings`: a dict of `JacobianSettings` fields (`law` must be `pseudo-inverse`), a TOML file, or None for the defaults.
    """

    def __init__(self, robot: Robot, settings: _SettingsOrPath = None) -> None: ...
    def step(self, q_meas: ArrayLike, x_meas: ArrayLike, reference: ArrayLike) -> ControlStep:
        """
        One control step: `q_meas` (2N,) the measured joints, `x_meas` (3,) the
        measured tip (m), `reference` (2, 3) the desired tip now and one sample ahead.
        The command is clipped to the limits (status `clipped`). Runs without the GIL.
        """
    def prepare(self) -> None:
        """Nothing to prepare for a baseline (for the same interface as `Mpc`)."""
    def reset(self) -> None:
        """Forgets the followed branch."""
    @property
    def name(self) -> str:
        """`jacobian` or `dls`."""
    @property
    def horizon(self) -> int:
        """1: `reference` has 2 rows."""
    @property
    def sample_time(self) -> float:
        """Sample period Ts (s)."""
    @property
    def settings(self) -> Dict[str, Any]:
        """The validated settings as a dict (`JacobianSettings` fields)."""
    @property
    def robot(self) -> Robot:
        """The nominal robot."""

@final
class DlsController:
    """
    The damped-least-squares baseline (Lambda = 0.45, Kp = 2) for the nominal `robot`. `settings`: a dict of `JacobianSettings` fields over the DLS defaults (`law` must be `damped-least-squares`), a TOML file, or None.
    """

    def __init__(self, robot: Robot, settings: _SettingsOrPath = None) -> None: ...
    def step(self, q_meas: ArrayLike, x_meas: ArrayLike, reference: ArrayLike) -> ControlStep:
        """
        One control step: `q_meas` (2N,) the measured joints, `x_meas` (3,) the
        measured tip (m), `reference` (2, 3) the desired tip now and one sample ahead.
        The command is clipped to the limits (status `clipped`). Runs without the GIL.
        """
    def prepare(self) -> None:
        """Nothing to prepare for a baseline (for the same interface as `Mpc`)."""
    def reset(self) -> None:
        """Forgets the followed branch."""
    @property
    def name(self) -> str:
        """`jacobian` or `dls`."""
    @property
    def horizon(self) -> int:
        """1: `reference` has 2 rows."""
    @property
    def sample_time(self) -> float:
        """Sample period Ts (s)."""
    @property
    def settings(self) -> Dict[str, Any]:
        """The validated settings as a dict (`JacobianSettings` fields)."""
    @property
    def robot(self) -> Robot:
        """The nominal robot."""

@final
class SimResult:
    """
    A closed-loop run: per-sample time series (first axis: sample; sample j is the state after
    the command of sample j - 1, at `t[j] = (j + 1) Ts`) and the summary metrics.
    """

    def __len__(self) -> int: ...
    @property
    def summary(self) -> Dict[str, Any]:
        """
        The summary metrics as a dict with the keys of `ctr_mpc::Summary` (`mean_error_mm`,
        `rmse_mm`, `max_error_mm`, `rmse_u`, `e_u_max`, `violations`, `snaps`, `holds`,
        `step_ms_mean`, `step_ms_p99`, `step_ms_max`, `min_stability`, `steps`, ...), as the
        JSON of `ctr-control sim`.
        """
    @property
    def scenario(self) -> str:
        """Scenario name."""
    @property
    def controller(self) -> str:
        """Controller name (`mpc-k5`, `jacobian`, ...)."""
    @property
    def sample_time(self) -> float:
        """Sample period Ts (s)."""
    @property
    def start_q(self) -> _F64:
        """Start joints (2N,) at t = 0."""
    @property
    def t(self) -> _F64:
        """Times (M,), s."""
    @property
    def desired(self) -> _F64:
        """Desired tips (M, 3), m."""
    @property
    def actual(self) -> _F64:
        """Actual tips of the plant (M, 3), m."""
    @property
    def measured(self) -> _F64:
        """
        The latest tip measurement that had reached the controller at the start of the previous
        sample (M, 3), m (with the tracker's noise, delay and registration error).
        """
    @property
    def estimated(self) -> _F64:
        """
        Tips the estimator handed the controller at the start of the previous sample (M, 3), m.
        """
    @property
    def disturbance(self) -> _F64:
        """The estimator's model-to-plant tip disturbance then (M, 3), m."""
    @property
    def disturbance_std(self) -> _F64:
        """Its standard deviation per axis (M, 3), m (NaN before the first measurement)."""
    @property
    def q(self) -> _F64:
        """Encoder joints at `t` (M, 2N), m and rad: the commands applied, for ideal drives."""
    @property
    def command(self) -> _F64:
        """The controller's commands of the previous sample (M, 2N), m and rad."""
    @property
    def error(self) -> _F64:
        """Tip errors |actual - desired| (M,), m."""
    @property
    def status(self) -> List[str]:
        """Controller statuses (M strings, as `ControlStep.status`)."""
    @property
    def iterations(self) -> NDArray[np.int64]:
        """SQP iterations per sample (M,)."""
    @property
    def kkt_residual(self) -> _F64:
        """KKT residuals (M,)."""
    @property
    def bc_residual(self) -> _F64:
        """Boundary-condition residuals of the controller's model at its commands (M,), 1/m."""
    @property
    def compute_time_s(self) -> _F64:
        """Compute time of each step with its preparation (M,), s."""
    @property
    def snapped(self) -> NDArray[np.bool_]:
        """The plant snapped during the sample's motion (M,)."""
    @property
    def violation(self) -> NDArray[np.bool_]:
        """The controller's raw command broke a limit (clipped or held) (M,)."""
    @property
    def stability(self) -> _F64:
        """Elastic stability measure of the plant's equilibrium (M,)."""
    @property
    def joint_bounds(self) -> _F64:
        """
        Joint limits for plots (2N, 2): `[min, max]` per joint, NaN where there is none (m,
        rad).
        """
    def write_csv(self, path: _Path) -> None:
        """Writes the time series as CSV, as `ctr-control sim` does."""
    def write_json(self, path: _Path) -> None:
        """Writes the summary as JSON, as `ctr-control sim` does."""

def simulate(
    scenario: Union[_Path, Mapping[str, Any]],
    controller: Union[_ControllerName, Mpc, JacobianController, DlsController, None] = None,
    horizon: Optional[int] = None,
    seed: Optional[int] = None,
    stability_margin: Optional[float] = None,
    mpc_settings: Optional[Mapping[str, Any]] = None,
    base_dir: Optional[_Path] = None,
    realtime: Optional[bool] = None,
    *,
    robot: Optional[_RobotLike] = None,
    plant: Optional[_RobotLike] = None,
    trajectory: Optional[_TrajectoryLike] = None,
    duration_s: Optional[float] = None,
) -> SimResult:
    """
    Simulates `controller` steering the scenario's perturbed plant along its trajectory (as
    `ctr-control sim SCENARIO --controller C [--horizon K] [--seed S]`).

    `scenario`: a scenario TOML path (`config/scenarios/*.toml`), TOML text, or a dict of its
    fields (relative paths in text or a dict against `base_dir`, default the working
    directory; a dict's `robot` may also be any value `robot` takes). `controller`: `mpc`,
    `mpc-stable` (with `stability_margin`, default 0.3), `jacobian` or `dls`, or a controller
    object (`ctr.Mpc`, `ctr.JacobianController`, `ctr.DlsController`): a fresh copy of it runs,
    with its robot (which must be the scenario's, and is the scenario's when it names none)
    and settings (its sample time must be the scenario's; whether the NMPC stops at its
    wall-clock deadline is the scenario's `realtime`, not the object's). `horizon` overrides the NMPC
    horizon, `seed` the plant's seed, `mpc_settings` (a dict) any NMPC settings of the
    scenario (neither with a controller object), and `realtime` the scenario's `realtime`
    (true: the converged NMPC stops at its wall-clock `deadline_s` as on the robot PC, so
    results depend on the machine; false, the scenarios' default: deterministic, steps slower
    than the sample period counted in `summary["overruns"]`).

    `robot`: the controllers' robot instead of the scenario's (a `ctr.Robot`, a dict, TOML text
    or a path). `plant`: the simulated robot as given (same kinds), instead of the scenario's
    drawn parameter errors (drives, transmissions, tracker and estimator as configured).
    `trajectory`: the reference instead of the scenario's: an array (T, 4) of rows
    `t, x, y, z` (s, m), a pair `(t, xyz)` of arrays (T,) and (T, 3), a dict of a
    `[trajectory]` table, or a callable `f(t) -> (3,)` sampled every tenth of the sample time
    over `[0, duration_s]`; positions relative to the scenario's origin (the start tip unless
    `origin = "world"`), linear between samples, held after the last. Runs without the GIL
    (a callable trajectory is sampled before).
    """
def read_scenario(path: _Path) -> Dict[str, Any]:
    """
    Reads and validates a scenario file and returns its fields as a dict, with the paths in it
    (`robot`, `mpc_settings`) made absolute, so that it can be changed and passed to
    `simulate`.
    """
def simulate_calibration_data(
    truth: Robot,
    q: ArrayLike,
    force: Optional[ArrayLike] = None,
    tip_noise_m: float = 2e-4,
    backbone_points: int = 0,
    backbone_noise_m: float = 5e-4,
    base_frame: Optional[Mapping[str, Any]] = None,
    seed: int = 0,
) -> Dict[str, Any]:
    """
    Synthetic calibration data (`ctr_model::calibrate::simulate`): the stable equilibria of
    `truth` at the configurations `q` (M, 2N), with optional tip forces `force` (M, 3) (N,
    robot frame), seen from the measurement frame `base_frame` (a dict with `position_m`,
    `rotation_rad`), with Gaussian noise of `tip_noise_m` on each tip coordinate and
    `backbone_noise_m` on each of `backbone_points` points per configuration (evenly spread
    along the arc length), drawn reproducibly from `seed`. Returns the data mapping that
    `Robot.calibrate` takes (`q`, `tip`, `backbone` (M, P, 3), `force`, `labels`).
    """
def _raise_error(variant: str) -> None: ...
def _solution_from_state(
    robot: Robot, status: str, start: str, state: Sequence[float]
) -> Solution: ...
def _batch_from_state(
    robot: Robot,
    status: Sequence[str],
    start: Sequence[str],
    state: Sequence[float],
    errors: Sequence[Optional[BaseException]],
) -> SolutionBatch: ...
def _sim_result_from_state(state: Any) -> SimResult: ...

_Bools = NDArray[np.bool_]

@final
class _ReachCore:
    """One reaching environment (`ctr_mpc::ReachEnv`); `ctr.envs.ReachEnv` wraps it."""
    def __init__(self, robot: Robot, config: _SettingsOrPath = None) -> None: ...
    def describe(self) -> Dict[str, Any]:
        """Sizes, bounds and the settings (a dict)."""
    def has_seed_stream(self) -> bool:
        """True once the stream of episode seeds was started."""
    def reset(self, seed: Optional[int] = None) -> Tuple[_F64, _F64, _F64]:
        """Next episode of the seed stream (`seed` restarts it): `(observation, achieved, goal)`."""
    def step(
        self, action: ArrayLike
    ) -> Tuple[_F64, _F64, _F64, float, bool, bool, bool, bool, bool, float, float]:
        """
        One step: `(observation, achieved, goal, reward, terminated, truncated, is_success,
        snapped, clipped, distance_m, true_distance_m)`.
        """
    def goal_joints(self) -> _F64:
        """The plant's joints that put the tip on the goal (2N,)."""
    def joints(self) -> _F64:
        """The encoders (2N,): the joints as the agent observes them."""
    def true_tip(self) -> Optional[_F64]:
        """The plant's true tip (3,), or None before the first reset."""

@final
class _ReachBatch:
    """A vector of reaching environments stepped in parallel; `ctr.envs.ReachVectorEnv` wraps it."""
    def __init__(
        self,
        robot: Robot,
        num_envs: int,
        config: _SettingsOrPath = None,
        threads: Optional[int] = None,
    ) -> None: ...
    def describe(self) -> Dict[str, Any]:
        """Sizes, bounds and the settings (a dict)."""
    @property
    def num_envs(self) -> int:
        """Number of sub-environments."""
    @property
    def threads(self) -> int:
        """Worker threads."""
    def has_seed_stream(self) -> List[bool]:
        """Which sub-environments have started their seed stream."""
    def reset(self, seeds: Sequence[Optional[int]]) -> Tuple[_F64, _F64, _F64]:
        """
        Resets every sub-environment (`seeds`: one per sub-environment, each an int or None
        to continue its stream): `(observations, achieved, goals)`.
        """
    def step(
        self, actions: ArrayLike
    ) -> Tuple[
        _F64, _F64, _F64, _F64, _Bools, _Bools, _Bools, _Bools, _Bools, _F64, _F64, _Bools
    ]:
        """
        One step of every sub-environment with `actions` (num_envs, 2N); a sub-environment whose
        previous step ended its episode is reset instead (its action ignored): `(observations,
        achieved, goals, rewards, terminated, truncated, is_success, snapped, clipped,
        distance_m, true_distance_m, was_reset)`.
        """
    def goal_joints(self) -> _F64:
        """The plant's joints that put each sub-environment's tip on its goal (num_envs, 2N)."""
