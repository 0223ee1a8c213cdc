"""The Gymnasium environments (ctr.envs): Gymnasium's own checker, the vector environment
against Gymnasium's reference vectoriser, seeding, clipping, snapping, bad input."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest

import ctr

gym = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import ctr.envs  # noqa: E402
from ctr.envs import INFO_KEYS, ReachEnv, ReachVectorEnv  # noqa: E402
from conftest import REPO  # noqa: E402

SNAPPER = REPO / "config" / "robots" / "snapper.toml"


def rollout(env: Any, seed: int, actions: list[np.ndarray]) -> list[Any]:
    """Everything an episode returns (resetting after an end), for comparisons."""
    out: list[Any] = [env.reset(seed=seed)]
    for a in actions:
        r = env.step(a)
        out.append(r)
        if np.ndim(r[2]) == 0 and (r[2] or r[3]):  # a single env; a vector env autoresets
            out.append(env.reset())
    return out


def same(a: Any, b: Any) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == np.asarray(b).dtype and np.array_equal(a, b)
    return type(a) is type(b) and a == b


def test_gymnasium_check_env_passes_without_warnings() -> None:
    env = gym.make(ctr.envs.ENV_ID)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in seen] == []
    # also on another robot, with every plant and tracker option on
    env = ReachEnv(SNAPPER, reward="sparse", noise_std_m=2e-4, delay_steps=1,
                   plant={"moduli_error": 0.1, "drive_lag_s": 0.02, "backlash_m": 2e-5})
    check_env(env, skip_render_check=True)


def test_the_vector_env_is_gymnasiums_sync_vector_env_of_single_envs() -> None:
    """Same observations, rewards, ends, next-step autoresets and merged infos (with their
    masks) as gymnasium.vector.SyncVectorEnv over ReachEnv, through several episodes."""
    opts = dict(max_steps=4, noise_std_m=1e-4, plant={"moduli_error": 0.1})
    n = 5
    ours = ReachVectorEnv(n, **opts)
    ref = gym.vector.SyncVectorEnv([lambda: ReachEnv(**opts) for _ in range(n)])
    assert ref.metadata["autoreset_mode"] == ours.metadata["autoreset_mode"]
    assert ours.single_observation_space == ref.single_observation_space
    assert ours.observation_space == ref.observation_space
    assert ours.action_space == ref.action_space
    rng = np.random.default_rng(3)
    for seed in (11, None):
        a, b = ours.reset(seed=seed), ref.reset(seed=seed)
        if seed is not None:
            assert same(a, b)
        for _ in range(11):
            act = rng.uniform(-1.5, 1.5, size=(n, 6))  # some clipped
            a, b = ours.step(act), ref.step(act)
            assert same(a, b), (a, b)
        assert any(k in a[4] for k in INFO_KEYS)


def test_results_do_not_depend_on_the_thread_count_and_seeds_fix_episodes() -> None:
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, size=(16, 6)) for _ in range(30)]
    runs = []
    for threads in (1, 2, None):
        env = ReachVectorEnv(16, threads=threads, max_steps=10)
        runs.append(rollout(env, 7, acts))
    assert same(runs[0], runs[1]) and same(runs[0], runs[2])
    # single environment: the same seed and actions, the same episode; another seed, another
    single = [a[0] for a in acts]
    r1 = rollout(ReachEnv(max_steps=10), 7, single)
    r2 = rollout(ReachEnv(max_steps=10), 7, single)
    r3 = rollout(ReachEnv(max_steps=10), 8, single)
    assert same(r1, r2)
    assert not np.array_equal(r1[0][0]["desired_goal"], r3[0][0]["desired_goal"])
    # sub-environment i of a vector seeded s is the single environment seeded s + i
    v = ReachVectorEnv(3)
    obs, _ = v.reset(seed=40)
    for i in range(3):
        o, _ = ReachEnv().reset(seed=40 + i)
        assert np.array_equal(obs["desired_goal"][i], o["desired_goal"])


def test_goals_are_reachable_and_rewards_recompute() -> None:
    """A joint-space policy that knows the goal's joints reaches every goal along the straight
    joint path without a snap (the sampler proposes such goals); compute_reward gives the rewards step gave, dense and sparse."""
    for reward in ("dense", "sparse"):
        env = ReachEnv(reward=reward)
        achieved, desired, rewards = [], [], []
        reached = 0
        for e in range(10):
            obs, _ = env.reset(seed=100 if e == 0 else None)
            for _ in range(env.config["max_steps"]):
                # along the straight joint path to the goal's joints, at most at the rate limits
                d = (env.goal_joints - env.joints) / env.max_increment
                action = d / max(1.0, float(np.abs(d).max()))
                obs, r, terminated, truncated, info = env.step(action)
                achieved.append(obs["achieved_goal"])
                desired.append(obs["desired_goal"])
                rewards.append(r)
                assert not info["snapped"]
                if info["is_success"]:
                    reached += 1
                    break
        assert reached == 10, reward
        again = env.compute_reward(np.array(achieved), np.array(desired), {})
        np.testing.assert_allclose(again, rewards, rtol=0, atol=1e-15)
        if reward == "sparse":
            assert set(rewards) <= {0.0, -1.0} and 0.0 in rewards


def test_actions_are_clipped_and_reported() -> None:
    env = ReachEnv()
    env.reset(seed=1)
    q0 = env.joints
    _, _, _, _, info = env.step(np.full(6, 0.1))
    assert info["clipped"] is False
    np.testing.assert_allclose(env.joints - q0, 0.1 * env.max_increment, rtol=0, atol=1e-12)
    q1 = env.joints
    _, _, _, _, info = env.step([5.0, -5.0, 0.0, 0.0, 0.0, 0.0])  # a list, beyond the box
    assert info["clipped"] is True
    np.testing.assert_allclose(np.abs(env.joints - q1)[:2], env.max_increment[:2], atol=1e-12)


def test_a_snap_ends_the_episode_with_its_flag() -> None:
    """The snapping robot of the model tests, its inner tube turned steadily against the outer
    one: the plant snaps and the episode terminates saying so."""
    env = ReachEnv(SNAPPER, max_steps=1000)
    env.reset(seed=4)
    for _ in range(1000):
        _, _, terminated, truncated, info = env.step([0.0, 0.0, 1.0, -1.0])
        if terminated or truncated:
            break
    assert terminated and info["snapped"], info


def test_noise_delay_and_plant_options_act() -> None:
    env = ReachEnv(noise_std_m=3e-4, delay_steps=2, plant={"moduli_error": 0.2})
    env.reset(seed=5)
    gaps = []
    for _ in range(20):
        _, _, _, _, info = env.step(np.full(6, 0.5))
        gaps.append(info["distance_m"] - info["true_distance_m"])
    assert np.std(gaps) > 1e-5  # the measured tip is not the true one
    # the plant is drawn per episode: the same joints, other tips
    tips = set()
    for s in range(3):
        e = ReachEnv(plant={"moduli_error": 0.2})
        e.reset(seed=s)
        tips.add(tuple(np.round(e.true_tip, 9)))
    assert len(tips) == 3


def test_tube_length_errors_keep_start_goal_and_commands_inside_both_limits() -> None:
    """With the plant's tube lengths perturbed, start and goal lie inside the nominal robot's
    limits and the plant's, and a zero action moves nothing (review finding: starts outside the
    nominal limits made a zero action move a full rate step)."""
    nominal = ctr.Robot.khadem2020()
    for s in range(20):
        env = ReachEnv(plant={"length_error_m": 0.01})
        env.reset(seed=s)
        assert nominal.within_limits(env.joints[None])[0], s
        assert nominal.within_limits(env.goal_joints[None])[0], s
        q0 = env.joints
        _, _, _, _, info = env.step(np.zeros(6))
        assert not info["clipped"] and np.array_equal(env.joints, q0), s


def test_bad_input_is_refused_and_moves_nothing() -> None:
    env = ReachEnv()
    env.reset(seed=2)
    before = env.true_tip.copy()
    with pytest.raises(ctr.NotFiniteError, match=r"action\[3\]"):
        env.step([0.0, 0.0, 0.0, np.nan, 0.0, 0.0])
    with pytest.raises(ctr.DimensionError, match="action"):
        env.step(np.zeros(5))
    assert np.array_equal(env.true_tip, before)
    with pytest.raises(TypeError, match="unknown option"):
        ReachEnv(tolerance=1e-3)
    with pytest.raises(ctr.ConfigError, match="delay_steps"):
        ReachEnv(delay_steps=99)
    with pytest.raises(ctr.ConfigError, match="backlash"):
        ReachEnv(plant={"backlash_m": 1.0})
    with pytest.raises(TypeError, match="robot"):
        ReachEnv(robot=3)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=2**64)
    with pytest.raises(ValueError, match="seed"):
        ReachVectorEnv(2).reset(seed=2**64 - 1)  # the second sub-environment's is 2**64
    v = ReachVectorEnv(4)
    obs, _ = v.reset(seed=0)
    acts = np.zeros((4, 6))
    acts[2, 1] = np.inf
    with pytest.raises(ctr.NotFiniteError, match=r"actions\[2, 1\]"):
        v.step(acts)
    obs2, *_ = v.step(np.zeros((4, 6)))
    # the refused step moved no sub-environment: a zero step from the reset state
    np.testing.assert_allclose(obs2["observation"], obs["observation"], atol=1e-12)
    with pytest.raises(ctr.DimensionError):
        v.step(np.zeros((3, 6)))
    with pytest.raises(ValueError, match="num_envs"):
        ReachVectorEnv(0)


def test_make_vec_uses_the_rust_vector_env() -> None:
    envs = gym.make_vec(ctr.envs.ENV_ID, num_envs=3, vectorization_mode="vector_entry_point",
                        max_steps=7)
    assert isinstance(envs.unwrapped, ReachVectorEnv)
    assert envs.unwrapped.config["max_steps"] == 7
    obs, _ = envs.reset(seed=0)
    assert obs["observation"].shape == (3, 12)
