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
of the realised step, contact areas and Jacobians, the re-partition QPs (DAQP's dual active-set
method, certified; the Python active-set methods and HiGHS when it fails) and the ten margin
LPs (a pool of facets, dual simplex pivots, HiGHS). gymnasium's ``Humanoid-v5`` (random actions)
is measured in the same run and the ratio printed: every measurement is split into rounds,
each followed by a Humanoid-v5 round of as many steps, and the medians over the rounds are
printed (the machine may be shared: a load that changes during the run then weighs on both
sides of each ratio alike). Goal: >= 1,000 steps/s with contact work under half the step time.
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


ROUNDS = 5
"""Rounds per measurement, each next to its own Humanoid-v5 round."""


class Runner:
    """An environment and its policy, stepped round by round."""

    def __init__(self, env_id: str, policy: str, warm_up: int = 20) -> None:
        self.env = gym.make(env_id)
        self.policy = policy
        self.env.reset(seed=0)
        self.env.action_space.seed(0)
        self.rng = np.random.default_rng(0)
        for _ in range(warm_up):  # warm up caches
            self.env.step(self.env.action_space.sample())
        self.env.reset(seed=0)
        self.resets = 0

    def steps(self, n: int) -> tuple[float, float]:
        """Run ``n`` steps; the elapsed time (s) and the share of it spent on contact work."""
        unwrapped = self.env.unwrapped
        u = unwrapped if isinstance(unwrapped, PredynEnv) else None
        if u is not None:
            u.contact_seconds = u.step_seconds = 0.0
        start = time.perf_counter()
        for _ in range(n):
            if self.policy == "hold":
                action = hold_action(self.env, self.rng)
            else:
                action = self.env.action_space.sample()
            _, _, terminated, truncated, _ = self.env.step(action)
            if terminated or truncated:
                self.env.reset()
                self.resets += 1
        elapsed = time.perf_counter() - start
        share = u.contact_seconds / u.step_seconds if u is not None else float("nan")
        return elapsed, share


def run(env_id: str, policy: str, steps: int, reference: Runner | None) -> tuple[float, ...]:
    """Median steps/s, contact share and ratio to ``reference`` over ``ROUNDS`` rounds, and
    the number of resets."""
    runner = Runner(env_id, policy)
    per_round = max(1, steps // ROUNDS)
    rates, shares, ratios = [], [], []
    for _ in range(ROUNDS):
        elapsed, share = runner.steps(per_round)
        rates.append(per_round / elapsed)
        shares.append(share)
        if reference is not None:
            reference_elapsed, _ = reference.steps(per_round)
            ratios.append(reference_elapsed / elapsed)
    runner.env.close()
    ratio = float(np.median(ratios)) if ratios else float("nan")
    return float(np.median(rates)), float(np.median(shares)), ratio, runner.resets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps per task and policy")
    args = parser.parse_args()
    reference: Runner | None
    try:
        reference = Runner("Humanoid-v5", "random", warm_up=0)
        elapsed, _ = reference.steps(args.steps)
        reference_rate = args.steps / elapsed
    except Exception as err:  # gymnasium[mujoco] extras (imageio) may be missing
        print(f"Humanoid-v5 not measured: {err}")
        reference, reference_rate = None, float("nan")
    print(f"Humanoid-v5 (random actions): {reference_rate:8.0f} steps/s")
    print(
        f"{'environment':18s} {'policy':7s} {'steps/s':>8s} {'contact':>8s} {'resets':>6s}"
        f" {'vs Humanoid-v5':>15s}"
    )
    for env_id, _, _ in ENVIRONMENTS:
        for policy in ("hold", "random"):
            rate, share, ratio, resets = run(env_id, policy, args.steps, reference)
            print(
                f"{env_id:18s} {policy:7s} {rate:8.0f} {share:8.1%} {int(resets):6d} {ratio:14.2f}x"
            )
    print(f"goal: >= {GOAL_STEPS_PER_S:.0f} steps/s, contact share < {GOAL_CONTACT_SHARE:.0%}")
    print(f"(medians of {ROUNDS} rounds, each ratio against a Humanoid-v5 round next to it)")


if __name__ == "__main__":
    main()
