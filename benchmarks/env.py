"""Benchmark the Gymnasium environments: steps per second and the share spent on contact work.

Run: ``OPENBLAS_NUM_THREADS=1 python benchmarks/env.py [--steps N]``. One process, every reward
term on, the default control frequency (100 Hz, 5 physics steps of 2 ms). Two policies per
task, because the contact work depends on the motion:

* ``hold``: PD targets at the current posture plus small noise, the feet (or knees) staying
  where they touched down: what a policy that keeps its balance does (areas fixed, feasible
  partitions, the solvers' cached factorisations and bases reused);
* ``random``: uniform random actions, the worst case: the avatar falls, areas slide and are
  rebuilt every step, most partitions are infeasible and go through the least-violation QP.

"contact share" is the share of the step time spent in ``_contact_analysis``: inverse dynamics
of the realised step, contact areas and Jacobians, the re-partition QPs (active-set search,
HiGHS when it fails) and the ten HiGHS margins. gymnasium's ``Humanoid-v5`` (random actions)
is measured in the same run and the ratio printed. Goal: >= 1,000 steps/s with contact work
under half the step time.
"""

from __future__ import annotations

import argparse
import time
from typing import cast

import gymnasium as gym
import numpy as np

import predyn  # noqa: F401  (registers the environments)
from predyn.envs import ENVIRONMENTS
from predyn.envs.base_env import PredynEnv

GOAL_STEPS_PER_S = 1000.0
GOAL_CONTACT_SHARE = 0.5
HOLD_NOISE = 0.01
"""Standard deviation of the noise on the hold policy's normalised actions."""


def hold_action(env: gym.Env, rng: np.random.Generator) -> np.ndarray:
    u = cast(PredynEnv, env.unwrapped)
    q = u.data.qpos[7:]
    a = 2.0 * (q - u.target_lower) / (u.target_upper - u.target_lower) - 1.0
    return np.clip(a + rng.normal(0.0, HOLD_NOISE, a.shape), -1, 1).astype(np.float32)


def run(env_id: str, policy: str, steps: int) -> tuple[float, float, int]:
    env = gym.make(env_id)
    env.reset(seed=0)
    env.action_space.seed(0)
    rng = np.random.default_rng(0)
    for _ in range(20):  # warm up caches
        env.step(env.action_space.sample())
    env.reset(seed=0)
    u = cast(PredynEnv, env.unwrapped)
    u.contact_seconds = u.step_seconds = 0.0
    resets = 0
    start = time.perf_counter()
    for _ in range(steps):
        action = hold_action(env, rng) if policy == "hold" else env.action_space.sample()
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
            resets += 1
    elapsed = time.perf_counter() - start
    share = u.contact_seconds / u.step_seconds
    env.close()
    return steps / elapsed, share, resets


def humanoid(steps: int) -> float:
    env = gym.make("Humanoid-v5")
    env.reset(seed=0)
    env.action_space.seed(0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps per task and policy")
    args = parser.parse_args()
    try:
        reference = humanoid(args.steps)
    except Exception as err:  # gymnasium[mujoco] extras (imageio) may be missing
        print(f"Humanoid-v5 not measured: {err}")
        reference = float("nan")
    print(f"Humanoid-v5 (random actions): {reference:8.0f} steps/s")
    print(
        f"{'environment':18s} {'policy':7s} {'steps/s':>8s} {'contact':>8s} {'resets':>6s}"
        f" {'vs Humanoid-v5':>15s}"
    )
    for env_id, _, _ in ENVIRONMENTS:
        for policy in ("hold", "random"):
            rate, share, resets = run(env_id, policy, args.steps)
            print(
                f"{env_id:18s} {policy:7s} {rate:8.0f} {share:8.1%} {resets:6d}"
                f" {rate / reference:14.2f}x"
            )
    print(f"goal: >= {GOAL_STEPS_PER_S:.0f} steps/s, contact share < {GOAL_CONTACT_SHARE:.0%}")


if __name__ == "__main__":
    main()
