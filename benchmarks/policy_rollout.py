"""How long a policy takes to make a motion: the episode, and the physics alone.

Run: ``python benchmarks/policy_rollout.py POLICY DATASET [--repeats R]``. Each target of
``DATASET`` is played from its reference's first frame in the environment ``predyn eval``
builds for it, in two ways:

- **the episode**: ``step`` at every control step, as ``predyn eval`` times it: the physics,
  the per-step contact analysis (the NCM stability margins and the effort re-partition, whose
  wrenches and torques the figures and rewards are made of), rewards, terminations and the
  observation;
- **the motion alone**: the observation, the policy, the physics (``PredynEnv.advance``) and
  the terminations (a forbidden contact, lost tracking, the task's clock), nothing else.

The analysis feeds neither the observation nor the physics, so both give the same motion; the
script checks that to the bit. It prints the median of ``R`` runs of each, and the speed-ups
against the dataset's solve of the target alone (``solve_seconds``) and with its share of the
problem's build (``wall_seconds``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from predyn.envs.env_config import episode_steps
from predyn.rl.dataset import load_dataset
from predyn.rl.evaluate import _policy_environment, residual_base, training_samples
from predyn.rl.scenarios import PolicySide
from predyn.rl.train import deterministic_actor, load_policy


def play(slot_env, env, act, alone: bool) -> tuple[float, int, np.ndarray]:
    """Seconds, control steps and the last physics state of one noise-free episode."""
    steps = episode_steps(env.task, env.config.control_frequency_hz, env.config.hold_s)
    side = PolicySide(slot_env)
    obs, _ = slot_env.reset(seed=0)
    start = time.perf_counter()
    if alone:
        while True:
            env.advance(side.env_action(act(side.observe())))
            if env.forbidden_contact() or env.tracking_lost() or env.step_count >= steps:
                break
    else:
        while True:
            obs, _, terminated, truncated, _ = slot_env.step(act(obs))
            if terminated or truncated:
                break
    return time.perf_counter() - start, env.step_count, env.data.qpos.copy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy", help="a policy .zip with its .json")
    parser.add_argument("dataset", help="a dataset folder of predyn dataset")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each (default 3)")
    args = parser.parse_args()
    model, meta = load_policy(args.policy)
    act = deterministic_actor(model)
    task = str(meta["task"])
    trained = training_samples(meta)
    totals = {"episode": 0.0, "alone": 0.0, "solve": 0.0, "wall": 0.0}
    for sample in load_dataset(args.dataset):
        base = residual_base(meta, sample, trained)
        slot_env, env = _policy_environment(task, sample, meta, "reference", base)
        runs: dict[str, list[float]] = {"episode": [], "alone": []}
        ends = {}
        for _ in range(args.repeats):
            for way in runs:
                seconds, steps, qpos = play(slot_env, env, act, way == "alone")
                runs[way].append(seconds)
                ends[way] = (steps, qpos)
        same = ends["episode"][0] == ends["alone"][0] and np.array_equal(
            ends["episode"][1], ends["alone"][1]
        )
        if not same:
            raise SystemExit(f"{sample.id}: the motion alone is not the episode's motion")
        episode, alone = (statistics.median(runs[w]) for w in ("episode", "alone"))
        solve = float(sample.report.get("solve_seconds", np.nan))
        wall = float(sample.report.get("wall_seconds", np.nan))
        for key, value in zip(totals, (episode, alone, solve, wall), strict=True):
            totals[key] += value
        print(
            f"{sample.id}: {ends['alone'][0]} steps, the same motion; episode {episode:.3f} s, "
            f"motion alone {alone:.3f} s; the solve {solve:.1f} s of the dataset's {wall:.1f} s"
        )
    print(
        f"all: episode {totals['episode']:.2f} s, motion alone {totals['alone']:.2f} s; "
        f"against the solves alone {totals['solve'] / totals['episode']:.1f} and "
        f"{totals['solve'] / totals['alone']:.1f} times faster, against the dataset's times "
        f"{totals['wall'] / totals['episode']:.1f} and {totals['wall'] / totals['alone']:.1f}"
    )


if __name__ == "__main__":
    main()
