#!/usr/bin/env python3
"""The project's controllers as policies in the Gymnasium reaching environment (``ctr.envs``):
the NMPC (with and without its stability margin) and the Jacobian (resolved-rate) controller
steer to sampled goals, and the script
reports each one's success rate (measured tip within the tolerance before the episode ends) and
steps to goal. ``--benchmark`` instead measures the environments' throughput (steps per second)
with random actions: one environment on the calling thread, and the vector environment.

    python examples/gym_reach.py --episodes 100                 # policies, JSON summary last
    python examples/gym_reach.py --benchmark --num-envs 64      # throughput

No deep-learning dependency: a policy is any function of the observation. The controllers see
what an agent sees (the encoders and the measured tip) and command through the action: the
joint increment over one step in units of the rate limits.
"""

from __future__ import annotations

import argparse
import json
import os
import time

# numpy's OpenBLAS threads spin between calls and take the cores the environments step on
# (the vector benchmark: 19.7k steps/s on two threads with them, 26.8k without)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
from typing import Any, Callable, Dict

import gymnasium as gym
import numpy as np

import ctr
import ctr.envs
from ctr.envs import ReachEnv, ReachVectorEnv

Policy = Callable[[Dict[str, np.ndarray]], np.ndarray]


def controller_policy(env: ReachEnv, controller: Any) -> Policy:
    """A ``ctr`` controller (``Mpc``, ``JacobianController``) as a policy: its command for the
    measured joints and tip towards the goal, as an action."""
    k = controller.horizon

    def policy(obs: Dict[str, np.ndarray]) -> np.ndarray:
        q = env.joints
        reference = np.tile(obs["desired_goal"], (k + 1, 1))
        step = controller.step(q, obs["achieved_goal"], reference)
        return (step.command - q) / env.max_increment

    return policy


def run_episodes(env: ReachEnv, make_policy: Callable[[], Policy], episodes: int,
                 seed: int) -> Dict[str, Any]:
    """Success rate, steps to goal (of the successes) and snaps over ``episodes`` goals; the
    first reset takes ``seed``, so every policy meets the same goals."""
    steps_to_goal = []
    snaps = 0
    errors = []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed if e == 0 else None)
        policy = make_policy()
        for k in range(1, env.config["max_steps"] + 1):
            obs, _, terminated, truncated, info = env.step(policy(obs))
            if info["is_success"]:
                steps_to_goal.append(k)
                break
            if terminated or truncated:
                snaps += int(info["snapped"])
                errors.append(info["distance_m"])
                break
    n_ok = len(steps_to_goal)
    return {
        "episodes": episodes,
        "success_rate": n_ok / episodes,
        "mean_steps_to_goal": float(np.mean(steps_to_goal)) if n_ok else None,
        "median_steps_to_goal": float(np.median(steps_to_goal)) if n_ok else None,
        "snaps": snaps,
        "median_final_error_of_failures_m": float(np.median(errors)) if errors else None,
    }


def benchmark(num_envs: int, steps: int, threads: Any) -> Dict[str, Any]:
    """Steps per second with random actions: one environment, then the vector environment."""
    env = gym.make(ctr.envs.ENV_ID).unwrapped
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(1000)]
    t0 = time.perf_counter()
    for k in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[k % 1000])
        if terminated or truncated:
            env.reset()
    single = steps / (time.perf_counter() - t0)
    venv = ReachVectorEnv(num_envs, threads=threads)
    venv.reset(seed=0)
    venv.action_space.seed(0)
    batch = [venv.action_space.sample() for _ in range(100)]
    rounds = max(1, steps // num_envs)
    t0 = time.perf_counter()
    for k in range(rounds):
        venv.step(batch[k % 100])
    vector = rounds * num_envs / (time.perf_counter() - t0)
    return {"single_steps_per_s": single, "vector_steps_per_s": vector, "num_envs": num_envs,
            "threads": venv.threads}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=2020)
    p.add_argument("--tolerance", type=float, default=1e-3, help="goal tolerance (m)")
    p.add_argument("--max-steps", type=int, default=100)
    p.add_argument("--margin", type=float, default=0.3, help="mpc-stable's stability margin")
    # the settings' default penalty (1e3) lets the soft margin give way: 94% of 100 goals with 5
    # snaps on the default seed, against 98% with 2 snaps at 1e5
    p.add_argument("--penalty", type=float, default=1e5,
                   help="mpc-stable's penalty on the margin's slack")
    p.add_argument("--benchmark", action="store_true")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=50_000)
    p.add_argument("--threads", type=int, default=None)
    a = p.parse_args()
    if a.benchmark:
        print(json.dumps(benchmark(a.num_envs, a.steps, a.threads)))
        return
    env = ReachEnv(tolerance_m=a.tolerance, max_steps=a.max_steps)
    robot = env.robot
    dt = env.config["sample_time_s"]
    out: Dict[str, Any] = {"tolerance_m": a.tolerance, "max_steps": a.max_steps,
                           "episodes": a.episodes, "seed": a.seed}
    # converged NMPC (K = 5), deterministic (no wall-clock deadline); with the stability margin
    # (the simulator's mpc-stable, its margin's slack penalised harder) and without
    nmpc = {"sample_time_s": dt, "mode": "converged", "horizon": 5}
    makers: Dict[str, Callable[[], Policy]] = {
        "mpc-stable": lambda: controller_policy(
            env, ctr.Mpc(robot, {**nmpc, "stability_margin": a.margin,
                                 "stability_penalty": a.penalty}, realtime=False)),
        "mpc": lambda: controller_policy(env, ctr.Mpc(robot, nmpc, realtime=False)),
        "jacobian": lambda: controller_policy(
            env, ctr.JacobianController(robot, {"sample_time_s": dt})),
    }
    for name, make in makers.items():
        t0 = time.perf_counter()
        res = run_episodes(env, make, a.episodes, a.seed)
        res["wall_s"] = time.perf_counter() - t0
        out[name] = res
        print(f"{name}: {res['success_rate']:.0%} of {a.episodes} goals within {a.tolerance * 1e3:g} mm, "
              f"median {res['median_steps_to_goal']} steps to goal, {res['snaps']} snaps")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
