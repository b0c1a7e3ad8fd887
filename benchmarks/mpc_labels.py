"""How much the sampling MPC's label of a state depends on its own plan, not the state alone.

Run: ``OPENBLAS_NUM_THREADS=1 python benchmarks/mpc_labels.py TASK REF_OR_DATASET
[--config kneel_mpc] [--noisy-starts 0] [--samples N] [--temperature T] [--threads 1]
[--out FILE.json]``. The MPC of a training config (``bc.mpc``, with its ``residual_rad``,
control frequency and hold) plays each reference from its first frame and ``--noisy-starts``
noisy starts. At every state it reaches, two more labels are planned:

- ``draws``: the same plan (the last step's chosen sequence, shifted) with other sample draws;
- ``history``: a second MPC's, which has labelled every state of the episode from its own
  draws, so its plan carries another history.

Each line gives the mean squared difference of those labels from the playing MPC's, in the
policy's action units (those of a cloning fit's mean squared error; with ``residual_rad`` the
correction over that bound), over the episode and its two halves. For two labels drawn alike
the difference is twice a label's variance, and half of it is what a fit of any function of
the state alone misses at best. ``history`` far above ``draws`` means the labels hang on the
MPC's warm-started plan, which the policy does not observe.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from predyn.envs.env_config import EnvConfig
from predyn.rl.config import TrainConfig, load_train_config
from predyn.rl.dataset import reference_samples
from predyn.rl.evaluate import end_reason
from predyn.rl.mpc import SamplingMPC
from predyn.rl.scenarios import make_scenario_env, scenario_from_reference
from predyn.rl.train import env_common


def _halves(values: list[float]) -> tuple[float, float, float]:
    v = np.asarray(values)
    half = len(v) // 2
    return float(v.mean()), float(v[:half].mean()), float(v[half:].mean())


def episode(config: TrainConfig, reference: str, seed: int) -> dict[str, Any]:
    """One episode of the config's MPC from the first frame (``seed`` 0) or a noisy start."""
    common = env_common(config)
    common["reset_noise_rad"] = EnvConfig.reset_noise_rad if seed else 0.0
    slot = make_scenario_env(
        config.task,
        scenario_from_reference(reference, Path(reference).parent.name),
        config.observe_reference,
        "first",
        config.residual_rad,
        **common,
    )
    mpc = config.bc.mpc
    playing = SamplingMPC(slot, dataclasses.replace(mpc, seed=seed))
    other_draws = SamplingMPC(slot, mpc)
    other_history = SamplingMPC(slot, dataclasses.replace(mpc, seed=seed + 1000))
    slot.env.reset(seed=seed)
    draws: list[float] = []
    history: list[float] = []
    terminated = truncated = False
    info: dict[str, Any] = {}
    step = 0
    while not (terminated or truncated):
        plan = playing.nominal.copy()
        label = slot.policy_action(playing.act())
        other_draws.nominal = plan
        other_draws.rng = np.random.default_rng([seed, step, 1])
        again = slot.policy_action(other_draws.act())
        elsewhere = slot.policy_action(other_history.act())
        draws.append(float(np.mean((again - label) ** 2)))
        history.append(float(np.mean((elsewhere - label) ** 2)))
        _, _, terminated, truncated, info = slot.env.step(label)
        step += 1
    end = end_reason(slot.unwrapped, info) if terminated else "completed"
    slot.env.close()
    return {"steps": step, "end": end, "draws": _halves(draws), "history": _halves(history)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("task", choices=("aim", "kneel", "prone"))
    parser.add_argument("reference", help="a reference .npz, a solve's folder or a dataset folder")
    parser.add_argument("--config", default=None, help="training config (default: TASK_mpc)")
    parser.add_argument("--noisy-starts", type=int, default=0)
    parser.add_argument("--samples", type=int, help="bc.mpc.samples (default: the config's)")
    parser.add_argument("--temperature", type=float, help="bc.mpc.temperature")
    parser.add_argument("--threads", type=int, default=1, help="bc.mpc.threads")
    parser.add_argument("--out", type=Path, help="also write the episodes as JSON here")
    args = parser.parse_args()
    overrides: dict[str, Any] = {"references": [args.reference], "bc.mpc.threads": args.threads}
    if args.samples is not None:
        overrides["bc.mpc.samples"] = args.samples
    if args.temperature is not None:
        overrides["bc.mpc.temperature"] = args.temperature
    config = load_train_config(args.config or f"{args.task}_mpc", overrides)
    if config.task != args.task:
        parser.error(f"--config {args.config} is for the task {config.task}, not {args.task}")
    rows = []
    for sample in reference_samples([args.reference], True):
        name = Path(sample.reference).parent.name
        for seed in range(args.noisy_starts + 1):
            row: dict[str, Any] = {"reference": name, "seed": seed}
            row |= episode(config, str(sample.reference), seed)
            rows.append(row)
            start = "first frame" if seed == 0 else f"noisy start {seed}"
            d, h = row["draws"], row["history"]
            print(
                f"{name} {start}: {row['steps']} steps, {row['end']}; other draws "
                f"{d[0]:.2e} ({d[1]:.2e}, {d[2]:.2e} by halves), another history "
                f"{h[0]:.2e} ({h[1]:.2e}, {h[2]:.2e})",
                flush=True,
            )
    if args.out is not None:
        settings = dataclasses.asdict(config.bc.mpc)
        args.out.write_text(json.dumps({"mpc": settings, "episodes": rows}, indent=2))


if __name__ == "__main__":
    main()
