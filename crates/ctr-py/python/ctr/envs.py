"""Gymnasium environments on the fast model, for learning-based control of concentric tube
robots: goal-conditioned reaching, single (:class:`ReachEnv`) and vectorised in Rust across
cores (:class:`ReachVectorEnv`). Needs ``gymnasium`` (``pip install ctr[gym]``).

Importing this module registers ``ctr/Reach-v0``:

>>> import gymnasium as gym
>>> import ctr.envs
>>> env = gym.make("ctr/Reach-v0")
>>> obs, info = env.reset(seed=1)
>>> sorted(obs), obs["observation"].shape  # Table I robot: [beta (3), cos, sin theta (3 + 3), tip (3)]
(['achieved_goal', 'desired_goal', 'observation'], (12,))
>>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
>>> sorted(info)
['clipped', 'distance_m', 'is_success', 'snapped', 'true_distance_m']
>>> envs = gym.make_vec("ctr/Reach-v0", num_envs=8, vectorization_mode="vector_entry_point")
>>> obs, info = envs.reset(seed=1)
>>> obs["observation"].shape
(8, 12)

The task (the Rust core is ``ctr_mpc::reach``): each episode starts the plant at rest at a
random stable configuration inside every joint limit and draws a goal tip that the plant
reaches from there along the straight joint path without snapping, within ``goal_steps``
steps at the rate limits. An action in ``[-1, 1]^(2N)`` is a joint increment in units of the
robot's rate limits over one step (``a_j * rate_j * sample_time_s``) from where the encoders
are; an action outside the box, or one that would pass a position limit (stroke, entry,
collar gaps, tip order, rotation ranges), is clipped and ``info["clipped"]`` says so. The plant
follows its equilibrium branch; a snap ends the episode (``terminated``, ``info["snapped"]``).
Episodes are truncated after ``max_steps``.

Observations are what a lab has: the encoders (``beta``, ``cos theta``, ``sin theta``) and the
tip as the tracker reports it (``achieved_goal``: with ``noise_std_m`` of noise per axis and
``delay_steps`` steps late), the goal (``desired_goal``). Rewards come from that measured
tip: ``dense`` ``-d`` (m), ``sparse`` ``0`` within ``tolerance_m`` and ``-1`` outside
(:meth:`ReachEnv.compute_reward` recomputes them for hindsight replay);
``info["true_distance_m"]`` is the true tip's distance. ``plant`` takes the simulator's plant
options (``moduli_error``, ``precurvature_error``, ``length_error_m``: drawn anew at every
reset; ``drive_lag_s``, ``backlash_m``, ``twist_deadband_rad``).

Seeding: ``reset(seed=s)`` starts a stream of episode seeds from ``s``; later resets continue
it, so an episode is a function of the seed, the number of resets since and the actions,
whatever the number of threads. The vector environment seeds sub-environment ``i`` with
``s + i`` (as Gymnasium's own vector environments do) and resets a sub-environment at the step
after its episode ended (``AutoresetMode.NEXT_STEP``): that step ignores its action and returns
the new episode's first observation, reward 0, and no info entries for it.
"""

from __future__ import annotations

import os
from typing import Any, Optional, Sequence, Union

import numpy as np
from numpy.typing import NDArray

try:
    import gymnasium as gym
    from gymnasium import spaces
    from gymnasium.vector import AutoresetMode, VectorEnv
    from gymnasium.vector.utils import batch_space
except ImportError as e:  # pragma: no cover - exercised without gymnasium only
    raise ImportError(
        "ctr.envs needs gymnasium: pip install 'ctr[gym]' (or pip install gymnasium)"
    ) from e

from ._ctr import Robot, _ReachBatch, _ReachCore

__all__ = ["ENV_ID", "ReachEnv", "ReachVectorEnv", "INFO_KEYS"]

#: The registered id of the reaching task.
ENV_ID = "ctr/Reach-v0"

#: The keys of a step's ``info`` (all Python bools or floats).
INFO_KEYS = ("is_success", "snapped", "clipped", "distance_m", "true_distance_m")

_OPTION_NAMES = (
    "sample_time_s",
    "max_steps",
    "tolerance_m",
    "reward",
    "goal_steps",
    "terminate_on_success",
    "plant",
    "noise_std_m",
    "delay_steps",
)

RobotArg = Union[Robot, str, "os.PathLike[str]", None]


def _robot(robot: RobotArg) -> Robot:
    if robot is None:
        return Robot.khadem2020()
    if isinstance(robot, Robot):
        return robot
    if isinstance(robot, (str, os.PathLike)):
        return Robot.from_toml(robot)
    raise TypeError(
        "`robot`: expected a ctr.Robot, the path of a robot TOML file or None (the Table I "
        f"robot), got {type(robot).__name__}"
    )


def _config(options: dict[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(options) - set(_OPTION_NAMES))
    if unknown:
        raise TypeError(
            f"unknown option(s) {', '.join(unknown)}; the options are {', '.join(_OPTION_NAMES)}"
        )
    return {k: v for k, v in options.items() if v is not None}


def _spaces(d: dict[str, Any]) -> tuple[spaces.Dict, spaces.Box]:
    n = int(d["n_tubes"])
    bound = float(d["tip_bound_m"])
    lo = np.concatenate([np.asarray(d["min_base_m"], dtype=np.float64), -np.ones(2 * n),
                         np.full(3, -bound)])
    hi = np.concatenate([np.zeros(n), np.ones(2 * n), np.full(3, bound)])
    tip = spaces.Box(-bound, bound, shape=(3,), dtype=np.float64)
    obs = spaces.Dict({
        "observation": spaces.Box(lo, hi, dtype=np.float64),
        "achieved_goal": tip,
        "desired_goal": tip,
    })
    act = spaces.Box(-1.0, 1.0, shape=(int(d["n_joints"]),), dtype=np.float64)
    return obs, act


def _distance(achieved_goal: Any, desired_goal: Any) -> NDArray[np.float64]:
    return np.asarray(np.linalg.norm(np.asarray(achieved_goal, dtype=np.float64)
                                     - np.asarray(desired_goal, dtype=np.float64), axis=-1),
                      dtype=np.float64)


def _reward(achieved_goal: Any, desired_goal: Any, kind: str, tol: float) -> NDArray[np.float64]:
    d = _distance(achieved_goal, desired_goal)
    if kind == "dense":
        return -d
    return np.where(d > tol, -1.0, 0.0)


def _check_seed(seed: Optional[int], count: int) -> None:
    """Seeds are unsigned 64-bit (``seed + count - 1`` too): refused before anything changes."""
    if seed is not None and not (0 <= seed and seed + count - 1 < 2**64):
        raise ValueError(f"`seed`: expected an integer in [0, 2**64 - {count}], got {seed}")


class ReachEnv(gym.Env):
    """Goal-conditioned reaching on a concentric tube robot (module docs: the task).

    ``robot``: a :class:`ctr.Robot` (its model settings are used), a robot TOML path, or None
    for the Table I robot. Options (defaults in brackets): ``sample_time_s`` (0.15 s per step),
    ``max_steps`` (100), ``tolerance_m`` (0.001), ``reward`` ("dense" or "sparse"),
    ``goal_steps`` (30), ``terminate_on_success`` (False), ``plant`` (a dict of the simulator's
    plant options; default the nominal robot with ideal drives), ``noise_std_m`` (0),
    ``delay_steps`` (0). An unknown option name raises ``TypeError``, a value out of its range
    :class:`ctr.ConfigError` naming the field. After an exception from ``step`` (the model
    failing on the plant's path) call ``reset``.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, robot: RobotArg = None, *, render_mode: Optional[str] = None,
                 **options: Any) -> None:
        if render_mode is not None:
            raise ValueError(f"`render_mode`: this environment does not render, got {render_mode!r}")
        self.robot = _robot(robot)
        self._core = _ReachCore(self.robot, _config(options))
        d = self._core.describe()
        self.config: dict[str, Any] = d["config"]
        self.max_increment = np.asarray(d["max_increment"], dtype=np.float64)
        self.observation_space, self.action_space = _spaces(d)
        self.render_mode = None
        self._reward_kind: str = self.config["reward"]
        self._tol: float = float(self.config["tolerance_m"])

    def reset(self, *, seed: Optional[int] = None,
              options: Optional[dict[str, Any]] = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Starts an episode; ``seed`` restarts the stream of episode seeds (module docs).
        ``options`` is not used (it must be None or empty)."""
        if options:
            raise ValueError(f"`options`: ReachEnv.reset takes no options, got {sorted(options)}")
        _check_seed(seed, 1)
        super().reset(seed=seed)
        if seed is None and not self._core.has_seed_stream():
            seed = int(self.np_random.integers(0, 2**63))
        o, a, g = self._core.reset(seed)
        return {"observation": o, "achieved_goal": a, "desired_goal": g}, {}

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """One step; ``action`` (2N,) in [-1, 1] (outside: clipped, ``info["clipped"]``)."""
        o, a, g, r, term, trunc, ok, snapped, clipped, d, dt = self._core.step(action)
        info = {"is_success": ok, "snapped": snapped, "clipped": clipped, "distance_m": d,
                "true_distance_m": dt}
        return {"observation": o, "achieved_goal": a, "desired_goal": g}, r, term, trunc, info

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any) -> NDArray[np.float64]:
        """The reward of ``achieved_goal`` for ``desired_goal`` (any leading batch shape, last
        axis 3), as :meth:`step` computes it (hindsight experience replay)."""
        return _reward(achieved_goal, desired_goal, self._reward_kind, self._tol)

    def compute_terminated(self, achieved_goal: Any, desired_goal: Any, info: Any) -> NDArray[np.bool_]:
        """Whether a relabelled transition would end the episode: only with
        ``terminate_on_success`` (a snap is not a function of the goal)."""
        d = _distance(achieved_goal, desired_goal)
        if self.config["terminate_on_success"]:
            return np.asarray(d <= self._tol, dtype=np.bool_)
        return np.zeros(np.shape(d), dtype=np.bool_)

    def compute_truncated(self, achieved_goal: Any, desired_goal: Any, info: Any) -> NDArray[np.bool_]:
        """Truncation does not depend on the goal: False."""
        return np.zeros(np.shape(_distance(achieved_goal, desired_goal)), dtype=np.bool_)

    @property
    def joints(self) -> np.ndarray:
        """The encoders (2N,): joints as observed (radians unwrapped)."""
        return self._core.joints()

    @property
    def goal_joints(self) -> np.ndarray:
        """Joints (2N,) at which the plant has the goal tip (for tests and joint-space
        baselines; not part of the observation)."""
        return self._core.goal_joints()

    @property
    def true_tip(self) -> np.ndarray:
        """The plant's true tip (3,) (m)."""
        tip = self._core.true_tip()
        if tip is None:
            raise gym.error.ResetNeeded("call reset() before asking for the tip")
        return tip


class ReachVectorEnv(VectorEnv):
    """``num_envs`` reaching environments stepped together in Rust, across ``threads`` cores
    (None: all) without the GIL; the same options as :class:`ReachEnv`. Results do not depend
    on ``threads``. Autoreset: ``AutoresetMode.NEXT_STEP`` (module docs)."""

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 64, robot: RobotArg = None, *,
                 threads: Optional[int] = None, render_mode: Optional[str] = None,
                 **options: Any) -> None:
        if render_mode is not None:
            raise ValueError(f"`render_mode`: this environment does not render, got {render_mode!r}")
        self.robot = _robot(robot)
        self._batch = _ReachBatch(self.robot, num_envs, _config(options), threads)
        d = self._batch.describe()
        self.num_envs = int(self._batch.num_envs)
        self.threads = int(self._batch.threads)
        self.config: dict[str, Any] = d["config"]
        self.max_increment = np.asarray(d["max_increment"], dtype=np.float64)
        self.single_observation_space, self.single_action_space = _spaces(d)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._reward_kind: str = self.config["reward"]
        self._tol: float = float(self.config["tolerance_m"])

    def reset(self, *, seed: Union[int, Sequence[Optional[int]], None] = None,
              options: Optional[dict[str, Any]] = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Resets every sub-environment: ``seed`` an int (sub-environment ``i`` gets
        ``seed + i``), a sequence (one int or None per sub-environment) or None (each continues
        its seed stream). ``options`` (such as Gymnasium's ``reset_mask``) are not supported:
        sub-environments reset themselves at the step after their episode ends."""
        if options:
            raise ValueError(f"`options`: ReachVectorEnv.reset takes no options, got {sorted(options)}")
        if isinstance(seed, bool):
            raise TypeError("`seed`: expected an int, a sequence of ints or None, got a bool")
        if isinstance(seed, (int, np.integer)):
            _check_seed(int(seed), self.num_envs)
            super().reset(seed=int(seed))
            seeds: list[Optional[int]] = [int(seed) + i for i in range(self.num_envs)]
        elif seed is None:
            super().reset(seed=None)
            seeds = [None] * self.num_envs
        else:
            seeds = [None if s is None else int(s) for s in seed]
            if len(seeds) != self.num_envs:
                raise ValueError(f"`seed`: expected {self.num_envs} seeds, got {len(seeds)}")
            for s in seeds:
                _check_seed(s, 1)
        started = self._batch.has_seed_stream()
        seeds = [int(self.np_random.integers(0, 2**63)) if s is None and not started[i] else s
                 for i, s in enumerate(seeds)]
        o, a, g = self._batch.reset(seeds)
        return {"observation": o, "achieved_goal": a, "desired_goal": g}, {}

    def step(self, actions: Any) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray,
                                          np.ndarray, dict[str, Any]]:
        """One step of every sub-environment (``actions`` (num_envs, 2N)). ``info`` holds each of
        :data:`INFO_KEYS` as an array with its ``_key`` mask (False for the sub-environments reset
        in this step), as Gymnasium's vector environments merge infos."""
        (o, a, g, r, term, trunc, ok, snapped, clipped, d, dt,
         was_reset) = self._batch.step(actions)
        obs = {"observation": o, "achieved_goal": a, "desired_goal": g}
        stepped = ~was_reset
        infos: dict[str, Any] = {}
        if stepped.any():
            for key, value in zip(INFO_KEYS, (ok, snapped, clipped, d, dt)):
                infos[key] = value
                infos["_" + key] = stepped.copy()
        return obs, r, term, trunc, infos

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any) -> NDArray[np.float64]:
        """As :meth:`ReachEnv.compute_reward`."""
        return _reward(achieved_goal, desired_goal, self._reward_kind, self._tol)

    @property
    def goal_joints(self) -> np.ndarray:
        """Joints (num_envs, 2N) at which each sub-environment's plant has its goal tip."""
        return self._batch.goal_joints()


def _register() -> None:
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="ctr.envs:ReachEnv",
                     vector_entry_point="ctr.envs:ReachVectorEnv")


_register()
