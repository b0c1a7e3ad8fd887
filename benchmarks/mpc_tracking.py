"""How far sampling MPC on the simulator follows a reference, against its own actions open loop.

Run: ``OPENBLAS_NUM_THREADS=1 python benchmarks/mpc_tracking.py TASK REF_OR_DATASET
[--noisy-starts 1] [--samples 32] [--horizon 20] [--sigma 0.05] [--joint-weight 0.5]
[--margin 0.3] [--clearance-weight 0] [--threads 1] [--temperature T] [--aim-weight W]
[--hold 1.5] [--out FILE.json]``. For each reference, episodes at the task's training
frequency with the episodes of training (the task, then a ``--hold`` of 1.5 s): from its first
frame and ``--noisy-starts`` more with the environments' start noise (seeds 1..N), each played
twice: with the reference's own actions (:func:`predyn.rl.scenarios.reference_actions`) and
with :class:`predyn.rl.mpc.SamplingMPC` correcting them. Each line gives the steps of the
episode, how it ended (as ``predyn eval`` says it), the mean joint tracking error, the aim
error at the task's duration (aiming tasks, as ``predyn eval`` measures it, and with the eye as
the environment and the MPC's aim weight do), the largest from then to the episode's end (as
``predyn eval``'s ``aim_hold_deg``) and, for the MPC, the seconds of planning per control
step.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from predyn.envs.env_config import EnvConfig
from predyn.envs.rewards import sight_error
from predyn.rl.config import load_train_config
from predyn.rl.dataset import reference_samples
from predyn.rl.evaluate import end_reason
from predyn.rl.mpc import MPCConfig, SamplingMPC
from predyn.rl.scenarios import make_scenario_env, scenario_from_reference


def episode(
    task: str,
    reference: str,
    seed: int,
    mpc: MPCConfig | None,
    hold_s: float = 1.5,
    pd_saturation_rad: float = EnvConfig.pd_saturation_rad,
) -> dict[str, Any]:
    """One episode from the first frame (``seed`` 0) or a noisy start, open loop or MPC.

    ``pd_saturation_rad``: the servos' stiffness (the environment's option), for both.
    """
    frequency = load_train_config(task).control_frequency_hz
    slot = make_scenario_env(
        task,
        scenario_from_reference(reference, Path(reference).parent.name),
        False,
        "first",
        control_frequency_hz=frequency,
        reset_noise_rad=EnvConfig.reset_noise_rad if seed else 0.0,
        hold_s=hold_s,
        pd_saturation_rad=pd_saturation_rad,
    )
    assert slot.actions is not None
    env = slot.unwrapped
    controller = None if mpc is None else SamplingMPC(slot, dataclasses.replace(mpc, seed=seed))
    slot.env.reset(seed=seed)
    errors: list[float] = []
    planning = 0.0
    aim_step = round(env.task.duration_s / env.config.control_dt)
    aim_deg = eye_deg = hold_deg = math.nan
    terminated = truncated = False
    info: dict[str, Any] = {}
    while not (terminated or truncated):
        if controller is None:
            action = slot.actions[min(env.step_count, len(slot.actions) - 1)]
        else:
            start = time.perf_counter()
            action = controller.act()
            planning += time.perf_counter() - start
        _, _, terminated, truncated, info = slot.env.step(action)
        errors.append(float(info["joint_error_deg"]))
        if env.step_count >= aim_step and env.task.aim:
            x = env.data.site_xpos
            now = math.degrees(sight_error(x[env.rear_site], x[env.front_site], env.target))
            hold_deg = now if math.isnan(hold_deg) else max(hold_deg, now)
            if env.step_count == aim_step:
                aim_deg, eye_deg = now, math.degrees(env.aim_error_rad)
    steps = len(errors)
    slot.env.close()
    return {
        "steps": steps,
        "end": end_reason(env, info) if terminated else "completed",
        "joint_error_deg": float(np.mean(errors)),
        "aim_error_deg": aim_deg,
        "eye_aim_error_deg": eye_deg,
        "aim_hold_deg": hold_deg,
        "planning_s_per_step": planning / steps if controller is not None else math.nan,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("task", choices=("aim", "kneel", "prone"))
    parser.add_argument("reference", help="a reference .npz, a solve's folder or a dataset folder")
    parser.add_argument("--noisy-starts", type=int, default=1)
    parser.add_argument("--samples", type=int, default=MPCConfig.samples)
    parser.add_argument("--horizon", type=int, default=MPCConfig.horizon)
    parser.add_argument("--sigma", type=float, default=MPCConfig.sigma_rad)
    parser.add_argument("--joint-weight", type=float, default=MPCConfig.joint_weight)
    parser.add_argument("--margin", type=float, default=MPCConfig.margin_m, help="margin_m, m")
    parser.add_argument("--clearance-weight", type=float, default=MPCConfig.clearance_weight)
    parser.add_argument("--threads", type=int, default=MPCConfig.threads)
    parser.add_argument("--temperature", type=float, help="play the samples' weighted mean")
    parser.add_argument("--aim-weight", type=float, default=MPCConfig.aim_weight)
    parser.add_argument("--hold", type=float, default=1.5, help="hold after the task, s")
    parser.add_argument(
        "--pd-saturation",
        type=float,
        default=EnvConfig.pd_saturation_rad,
        help="the servos' pd_saturation_rad (smaller is stiffer), rad",
    )
    parser.add_argument("--out", type=Path, help="also write the episodes as JSON here")
    args = parser.parse_args()
    mpc = MPCConfig(
        samples=args.samples,
        horizon=args.horizon,
        sigma_rad=args.sigma,
        joint_weight=args.joint_weight,
        margin_m=args.margin,
        clearance_weight=args.clearance_weight,
        threads=args.threads,
        temperature=args.temperature,
        aim_weight=args.aim_weight,
    )
    references = [str(s.reference) for s in reference_samples([args.reference])]
    rows = []
    for reference in references:
        name = Path(reference).parent.name
        for seed in range(args.noisy_starts + 1):
            start = "first frame" if seed == 0 else f"noisy start {seed}"
            for label, config in (("own actions", None), ("MPC", mpc)):
                row = {"reference": name, "seed": seed, "controller": label}
                row |= episode(
                    args.task, reference, seed, config, args.hold, args.pd_saturation
                )
                rows.append(row)
                timing = (
                    f", {row['planning_s_per_step']:.2f} s planning a step" if config else ""
                )
                print(
                    f"{name} {start}, {label}: {row['steps']} steps, {row['end']}, joint error "
                    f"{row['joint_error_deg']:.2f} deg, aim error at T "
                    f"{row['aim_error_deg']:.2f} deg (with the eye {row['eye_aim_error_deg']:.2f}),"
                    f" after T up to {row['aim_hold_deg']:.2f}{timing}",
                    flush=True,
                )
    if args.out is not None:
        settings = dataclasses.asdict(mpc)
        args.out.write_text(json.dumps({"mpc": settings, "episodes": rows}, indent=2))


if __name__ == "__main__":
    main()
