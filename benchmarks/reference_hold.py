"""How long the PD servos follow a reference with its own actions, at several stiffnesses.

Run: ``OPENBLAS_NUM_THREADS=1 python benchmarks/reference_hold.py TASK REF_OR_DATASET
[--saturation 0.3 0.1] [--noisy-starts 3]``. For each reference and each servo stiffness
(``pd_saturation_rad``) two episodes are played with the actions whose servos exert the
reference's torques on its path (:func:`predyn.rl.scenarios.reference_actions`), the policy
one would get by copying the solver exactly:

- *motion*: from the reference's first frame through the task and the hold after it;
- *hold*: from the reference's last frame at rest, the last action held for ``--hold-s``
  seconds (``--noisy-starts`` more times with the environments' start noise).

Each prints how long the episode went and how it ended (the tracked point that lost the
reference, as ``predyn eval`` reports it). A reference whose own actions cannot hold its end
asks its policy for balance feedback the servos do not give.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import mujoco
import numpy as np

from predyn.envs.env_config import EnvConfig
from predyn.rl.config import load_train_config
from predyn.rl.dataset import load_dataset
from predyn.rl.evaluate import end_reason
from predyn.rl.scenarios import make_scenario_env, reference_actions, scenario_from_reference


def play(task: str, reference: str, saturation: float, hold_s: float, seed: int | None):
    """One episode at the task's training frequency: ``seed`` None plays the motion, else the
    hold of the last frame (noise-free for seed 0)."""
    frequency = load_train_config(task).control_frequency_hz
    noise = EnvConfig.reset_noise_rad if seed else 0.0
    slot = make_scenario_env(
        task,
        scenario_from_reference(reference, Path(reference).parent.name),
        False,
        "first",
        control_frequency_hz=frequency,
        reset_noise_rad=noise,
        hold_s=hold_s,
        pd_saturation_rad=saturation,
    )
    env, table = slot.unwrapped, slot.table
    assert table is not None
    actions = reference_actions(env, table)  # (steps, 49)
    slot.env.reset(seed=seed or 0)
    steps = len(actions)
    if seed is not None:  # the last frame at rest, the episode's clock at the task's end
        rng = np.random.default_rng(seed)
        env.data.qpos[:] = table.reference.qpos[-1]
        env.data.qpos[7:] += rng.uniform(-noise, noise, env.model.nq - 7)
        env.data.qvel[:] = 0.0
        env.step_count = int(round(env.task.duration_s * frequency))
        env.time_s = env.step_count / frequency
        mujoco.mj_forward(env.model, env.data)
        steps = int(round(hold_s * frequency))
    terminated = truncated = False
    played, info = 0, {}
    while played < steps and not (terminated or truncated):
        action = actions[min(env.step_count, len(actions) - 1)]
        _, _, terminated, truncated, info = slot.env.step(action)
        played += 1
    if terminated:
        return played / frequency, end_reason(env, info)
    name, distance = max(env.tracking_errors().items(), key=lambda item: item[1])
    return played / frequency, f"held ({name} {distance:.2f} m off)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("task", choices=("aim", "kneel", "prone"))
    parser.add_argument("reference", help="a reference .npz or a dataset folder")
    parser.add_argument("--saturation", type=float, nargs="+", default=[0.3, 0.1])
    parser.add_argument("--hold-s", type=float, default=1.5)
    parser.add_argument("--noisy-starts", type=int, default=3)
    args = parser.parse_args()
    path = Path(args.reference)
    references = [str(s.reference) for s in load_dataset(path)] if path.is_dir() else [str(path)]
    for saturation in args.saturation:
        print(f"pd_saturation_rad {saturation}:")
        for reference in references:
            name = Path(reference).parent.name
            seconds, end = play(args.task, reference, saturation, args.hold_s, None)
            line = f"  {name}: motion {seconds:.2f} s {end}; hold"
            for seed in range(args.noisy_starts + 1):
                seconds, end = play(args.task, reference, saturation, args.hold_s, seed)
                line += f" | {seconds:.2f} s {end}"
            print(line, flush=True)


if __name__ == "__main__":
    main()
