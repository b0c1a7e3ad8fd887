"""How long a policy takes to make a motion: the episode, and the physics alone.

Run: ``python benchmarks/policy_rollout.py POLICY DATASET [--repeats R]``. Each target of
``DATASET`` is played from its reference's first frame in the environment ``predyn eval``
builds for it, in two ways:

- **the episode**: ``step`` at every control step, as ``predyn eval`` times it: the physics,
  the per-step contact analysis (the NCM stability margins and the effort re-partition, whose
  wrenches and torques the figures and rewards are made of), rewards, terminations and the
  observation;
- **the motion alone**: the observation, the policy, the physics (``PredynEnv.advance``) and
  the terminations (a forbidden contact, lost tracking, the task's clock), nothing else;
- **the physics alone**: the motion's servo targets played again from the same start, MuJoCo's
  steps and nothing else. No controller in this environment makes the motion in less: its
  speed-up is the most any policy could have at the environment's physics step.

The analysis feeds neither the observation nor the physics, so all three give the same motion;
the script checks that to the bit. It prints the median of ``R`` runs of each, and the
speed-ups against the dataset's solve of the target alone (``solve_seconds``) and with its
share of the problem's build (``wall_seconds``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco
import numpy as np

from predyn.envs.env_config import episode_steps
from predyn.rl.dataset import load_dataset
from predyn.rl.evaluate import _policy_environment, residual_base, training_samples
from predyn.rl.scenarios import PolicySide
from predyn.rl.train import deterministic_actor, load_policy


def play(slot_env, env, act, way: str, ctrl: np.ndarray) -> tuple[float, int, np.ndarray]:
    """Seconds, control steps and the last physics state of one noise-free episode.

    ``way``: ``episode``, ``alone`` (which writes each control step's servo targets into the
    rows of ``ctrl``) or ``physics`` (which plays those rows).
    """
    steps = episode_steps(env.task, env.config.control_frequency_hz, env.config.hold_s)
    side = PolicySide(slot_env)
    obs, _ = slot_env.reset(seed=0)
    m, d, skip = env.model, env.data, env.config.frame_skip
    start = time.perf_counter()
    if way == "alone":
        while True:
            env.advance(side.env_action(act(side.observe())))
            ctrl[env.step_count - 1] = d.ctrl
            if env.forbidden_contact() or env.tracking_lost() or env.step_count >= steps:
                break
        count = env.step_count
    elif way == "physics":
        count = int(np.count_nonzero(np.isfinite(ctrl[:, 0])))
        for row in ctrl[:count]:  # advance's physics, without the action's mapping
            d.ctrl[:] = row
            for _ in range(skip):
                mujoco.mj_step2(m, d)
                mujoco.mj_step1(m, d)
    else:
        while True:
            obs, _, terminated, truncated, _ = slot_env.step(act(obs))
            if terminated or truncated:
                break
        count = env.step_count
    return time.perf_counter() - start, count, d.qpos.copy()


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
    ways = ("episode", "alone", "physics")
    totals = dict.fromkeys((*ways, "solve", "wall"), 0.0)
    for sample in load_dataset(args.dataset):
        base = residual_base(meta, sample, trained)
        slot_env, env = _policy_environment(task, sample, meta, "reference", base)
        runs: dict[str, list[float]] = {way: [] for way in ways}
        ends = {}
        steps = episode_steps(env.task, env.config.control_frequency_hz, env.config.hold_s)
        ctrl = np.full((steps, env.model.nu), np.nan)
        for _ in range(args.repeats):
            for way in ways:
                seconds, steps, qpos = play(slot_env, env, act, way, ctrl)
                runs[way].append(seconds)
                ends[way] = (steps, qpos)
        for way in ways[1:]:
            if ends[way][0] != ends["episode"][0] or not np.array_equal(
                ends[way][1], ends["episode"][1]
            ):
                raise SystemExit(f"{sample.id}: the {way} alone is not the episode's motion")
        medians = [statistics.median(runs[w]) for w in ways]
        solve = float(sample.report.get("solve_seconds", np.nan))
        wall = float(sample.report.get("wall_seconds", np.nan))
        for key, value in zip(totals, (*medians, solve, wall), strict=True):
            totals[key] += value
        episode, alone, physics = medians
        print(
            f"{sample.id}: {ends['alone'][0]} steps, the same motion; episode {episode:.3f} s, "
            f"motion alone {alone:.3f} s, physics alone {physics:.3f} s; the solve "
            f"{solve:.1f} s of the dataset's {wall:.1f} s"
        )
    seconds = ", ".join(f"{way} {totals[way]:.2f} s" for way in ways)
    alone_ = ", ".join(f"{totals['solve'] / totals[way]:.1f}" for way in ways)
    dataset = ", ".join(f"{totals['wall'] / totals[way]:.1f}" for way in ways)
    print(
        f"all: {seconds}; times faster than the solves alone: {alone_}; than the dataset's "
        f"times: {dataset} (episode, motion alone, physics alone)"
    )


if __name__ == "__main__":
    main()
