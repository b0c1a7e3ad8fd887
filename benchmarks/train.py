"""Benchmark PPO training throughput: environment steps per second, ours and Humanoid-v5's.

Run: ``OPENBLAS_NUM_THREADS=1 python benchmarks/train.py [--steps N] [--reference REF.npz]``.
One process, one environment, torch on one thread, the same PPO settings for every
environment (stable-baselines3, ``MlpPolicy`` of 128 x 128 per head, ``n_steps=512``,
``batch_size=128``, 10 epochs), so the figure is rollouts and updates together, as a training
run sees them. Our environments run at the training configs' 50 Hz with every reward term on,
Aim-v0 imitating ``--reference`` when given (a standing-aim ``reference.npz``) and the others
without one; the policy starts at the reference's (or the standing posture's) servo targets,
as ``predyn train`` does. gymnasium's ``Humanoid-v5`` is measured in the same run and the
ratio printed.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import torch
from stable_baselines3 import PPO

from predyn.rl.config import load_train_config
from predyn.rl.train import (
    make_scenario_env,
    observation_statistics,
    policy_kwargs,
    training_scenarios,
)

PPO_SETTINGS = {"n_steps": 512, "batch_size": 128, "n_epochs": 10, "device": "cpu", "verbose": 0}


def ours(task: str, reference: str | None, steps: int) -> float:
    options: dict = {"total_timesteps": steps, "normalizer_steps": 100}
    if reference is not None and task == "aim":
        options["references"] = [reference]
    config = load_train_config(task, options)
    scenarios = training_scenarios(config)
    mean, std, initial_action = observation_statistics(config, scenarios)
    env = make_scenario_env(config, scenarios)
    kwargs = policy_kwargs(config, mean, std)
    model = PPO("MlpPolicy", env, seed=0, policy_kwargs=kwargs, **PPO_SETTINGS)
    with torch.no_grad():
        model.policy.action_net.bias.copy_(torch.as_tensor(initial_action))
    model.learn(PPO_SETTINGS["n_steps"])
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def humanoid(steps: int) -> float:
    env = gym.make("Humanoid-v5")
    model = PPO(
        "MlpPolicy", env, seed=0, policy_kwargs={"net_arch": {"pi": [128, 128], "vf": [128, 128]}},
        **PPO_SETTINGS,
    )
    model.learn(PPO_SETTINGS["n_steps"])
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2048, help="measured steps per environment")
    parser.add_argument("--reference", help="standing-aim reference.npz for Aim-v0")
    parser.add_argument("--tasks", nargs="+", default=["aim", "kneel", "prone"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    reference_rate = humanoid(args.steps)
    print(f"PPO on Humanoid-v5: {reference_rate:8.0f} steps/s")
    print(f"{'environment':30s} {'steps/s':>8s} {'vs Humanoid-v5':>15s}")
    for task in args.tasks:
        label = f"predyn/{task.capitalize()}-v0" + (
            " (imitating)" if task == "aim" and args.reference else ""
        )
        rate = ours(task, args.reference, args.steps)
        print(f"{label:30s} {rate:8.0f} {rate / reference_rate:14.3f}x")


if __name__ == "__main__":
    main()
