"""PPO (stable-baselines3) on a task's environment, imitating solver references.

``train(config, out)`` writes into ``out``:

- ``config.yaml``: the resolved :class:`~predyn.rl.config.TrainConfig`;
- ``checkpoints/ppo_<steps>_steps.zip``: every ``checkpoint_every`` steps; a rerun of the
  same command resumes from the newest one up to ``total_timesteps``;
- ``tb/ppo_1/``: TensorBoard logs (SB3's ``rollout/``, ``train/``, ``time/`` scalars, and
  ``predyn/fall_rate``, ``predyn/joint_error_deg`` of the episodes of each rollout);
- ``episodes.csv``: one row per finished episode (steps so far, return, length, fell,
  mean joint tracking error, scenario);
- ``policy.zip`` (the final model, ``PPO.load``-able on its own: the observation normaliser is
  part of the network) and ``policy.json`` (task, environment options, training figures).

The policy network is an MLP per head (policy and value) behind a fixed observation
normaliser (:class:`ObservationNormalizer`, mean and spread of a reference rollout). With
``bc.episodes > 0`` the policy mean is first fitted to an expert's actions
(:mod:`predyn.rl.cloning`): the reference's own (:func:`predyn.rl.scenarios.reference_actions`)
at the states of reference rollouts with noise on the played actions, or the sampling MPC's
at the states it visits and then, over ``bc.rounds`` DAgger rounds, at the states the policy
visits (behaviour cloning); PPO then starts from it. Each round's pairs are written to
``cloning/round_<r>.npz``.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np
import torch
import yaml
from numpy.typing import NDArray
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, MlpExtractor
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn

from predyn.rl.cloning import (
    Pairs,
    ReferenceExpert,
    collect_pairs,
    episode_figures,
    expert_of,
    fit_mean,
    reset_actor,
)
from predyn.rl.config import InvalidTrainConfig, TrainConfig, load_train_config, to_dict
from predyn.rl.dataset import reference_samples
from predyn.rl.scenarios import Scenario, ScenarioEnv, scenario_from_reference

Actor = Callable[[NDArray[np.float64]], NDArray[np.float32]]
"""A deterministic policy: observation to action (:func:`deterministic_actor`)."""
NORMALIZER_STD_FLOOR = 0.05
"""Smallest spread of an observation entry in the normaliser (m, rad, rad/s...): entries that
hardly vary in the normaliser's rollout are not blown up on new targets."""
NORMALIZER_CLIP = 10.0
"""Normalised observations are clipped to +-10."""
CHECKPOINT_PREFIX = "ppo"
POLICY_FILE = "policy.zip"
POLICY_META = "policy.json"
CONFIG_FILE = "config.yaml"
CLONING_FOLDER = "cloning"
CLONED_NETWORK = ("net_arch", "activation", "initial_action")
"""The PPO options that shape the cloned policy (the others act in PPO's updates only)."""
RESUMABLE_CHANGES = ("total_timesteps", "checkpoint_every")
"""Options a resumed run may change."""


class ObservationNormalizer(BaseFeaturesExtractor):
    """``clip((obs - mean) / std, -10, 10)`` with a fixed ``mean`` and ``std``.

    Both are buffers of the network, saved with it, so a policy file runs on its own.
    """

    def __init__(
        self,
        observation_space: gym.spaces.Box,
        mean: Sequence[float],
        std: Sequence[float],
        clip: float = NORMALIZER_CLIP,
    ) -> None:
        size = int(observation_space.shape[0])
        if len(mean) != size or len(std) != size:
            raise ValueError(f"normaliser of {len(mean)} entries for observations of {size}")
        super().__init__(observation_space, features_dim=size)
        self.mean: torch.Tensor
        self.std: torch.Tensor
        self.register_buffer("mean", torch.tensor(np.asarray(mean), dtype=torch.float32))
        self.register_buffer("std", torch.tensor(np.asarray(std), dtype=torch.float32))
        self.clip = clip

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """Normalised observations."""
        scaled = (observations - self.mean) / self.std
        return torch.clamp(scaled, -self.clip, self.clip)


@dataclass(frozen=True)
class TrainResult:
    """What a training run did and wrote."""

    out: Path
    policy: Path
    timesteps: int
    """Environment steps of the model (all runs)."""
    steps_this_run: int
    seconds: float
    """Wall time of PPO's learning in this run (rollouts and updates), s."""
    episodes: list[dict[str, Any]]
    """The rows of ``episodes.csv`` of this run."""
    behaviour_cloning: dict[str, Any] | None
    resumed_from: Path | None

    @property
    def steps_per_second(self) -> float:
        """Environment steps per second of wall time, updates included."""
        return self.steps_this_run / self.seconds if self.seconds > 0 else math.nan


def training_scenarios(config: TrainConfig) -> list[Scenario]:
    """The scenarios of a run: one per reference, else one per avatar (with the target box).

    With ``target_jitter_m``, each reference's second scenario comes after the first ones.

    Raises:
        InvalidTrainConfig: references given but none usable.
    """
    if config.references:
        samples = list(reference_samples(config.references, config.include_unconverged))
        if not samples:
            raise InvalidTrainConfig(
                f"references: no converged reference in {list(config.references)}; set "
                "include_unconverged: true to imitate last iterates"
            )
        scenarios = [scenario_from_reference(str(s.reference), s.id) for s in samples]
        if config.target_jitter_m is None:
            return scenarios
        jitter = np.asarray(config.target_jitter_m)
        return scenarios + [
            replace(
                scenario,
                target={
                    "low": tuple((np.asarray(s.target) - jitter).tolist()),
                    "high": tuple((np.asarray(s.target) + jitter).tolist()),
                },
                label=f"{scenario.label} (targets about it)",
            )
            for scenario, s in zip(scenarios, samples, strict=True)
        ]
    target = None
    if config.target_low is not None and config.target_high is not None:
        target = {"low": config.target_low, "high": config.target_high}
    return [Scenario(None, a, target, str(a)) for a in config.avatars]


def env_common(config: TrainConfig) -> dict[str, Any]:
    """Environment options shared by every scenario of a run."""
    common: dict[str, Any] = {
        "control_frequency_hz": config.control_frequency_hz,
        "reset_noise_rad": config.reset_noise_rad,
        "hold_s": config.hold_s,
        "pd_saturation_rad": config.pd_saturation_rad,
    }
    if config.reward_scales is not None:
        common["reward_scales"] = dict(config.reward_scales)
    if config.sight_observation:
        common["sight_observation"] = True
    return common


def reference_init(config: TrainConfig) -> str:
    """The environments' ``reference_init`` for a run."""
    if not config.reference_state_init:
        return "first"
    return "random_with_hold" if config.reference_init_hold else "random"


def make_scenario_env(config: TrainConfig, scenarios: Sequence[Scenario]) -> ScenarioEnv:
    """A :class:`ScenarioEnv` of the run (reference-state initialisation as configured)."""
    return ScenarioEnv(
        config.task,
        scenarios,
        config.observe_reference,
        reference_init(config),
        config.residual_rad,
        **env_common(config),
    )


def _hold_action(env: ScenarioEnv) -> NDArray[np.float32]:
    u = env.current.unwrapped
    a = 2.0 * (u.data.qpos[7:] - u.target_lower) / (u.target_upper - u.target_lower) - 1.0
    return np.clip(a, -1.0, 1.0).astype(np.float32)


def rollout_pairs(
    env: ScenarioEnv, steps: int, noise: float, rng: np.random.Generator
) -> tuple[NDArray[np.float64], NDArray[np.float32]]:
    """Observations and reference actions along ``steps`` steps of reference actions.

    The played action is the reference action plus Gaussian noise of ``noise``; where the
    scenario has no reference, the servos hold the current posture and the label is that. Both
    are in the environment's units, and given to the policy's environment as its own actions
    (corrections, with ``residual_rad``).
    """
    observations, labels = [], []
    reference = ReferenceExpert()
    obs, _ = env.reset()
    for _ in range(steps):
        label = reference.act(env.current)
        if label is None:
            label = _hold_action(env)
        observations.append(obs)
        labels.append(env.current.policy_action(label))
        played = np.clip(label + rng.normal(0.0, noise, label.shape), -1.0, 1.0)
        obs, _, terminated, truncated, _ = env.step(env.current.policy_action(played))
        if terminated or truncated:
            obs, _ = env.reset()
    return np.asarray(observations), np.asarray(labels, dtype=np.float32)


def observation_statistics(
    config: TrainConfig, scenarios: Sequence[Scenario]
) -> tuple[list[float], list[float], NDArray[np.float32]]:
    """Mean and spread of the observations of a reference rollout, and its mean action.

    Without a reference the servos hold the current posture. The played actions carry the
    noise of ``bc.action_noise``, so the spread is that of the states a policy near the
    reference visits.
    """
    env = make_scenario_env(config, scenarios)
    env.reset(seed=config.seed + 1)
    rng = np.random.default_rng(config.seed + 1)
    obs, labels = rollout_pairs(env, max(config.normalizer_steps, 2), config.bc.action_noise, rng)
    env.close()
    mean = obs.mean(axis=0)
    std = np.maximum(obs.std(axis=0), NORMALIZER_STD_FLOOR)
    return mean.tolist(), std.tolist(), labels.mean(axis=0)


REFIT_SEED = 1000
"""The refits' seeds are the run's seed plus this plus the refit's index, apart from the rounds'
fits (the run's seed plus the round's index)."""


NOT_IN_ROUNDS = ("rounds", "check_noisy_starts", "keep", "refits")
"""``bc`` options a round's pairs do not depend on: later rounds, the checks of the fits and
which fit is handed on (the rounds go on from the last fit whatever is kept), and the fits
from fresh weights after the last round."""


ADDED_TO_ROUNDS: Mapping[str, Any] = {
    "target_jitter_m": None,
    "bc.schedule": "constant",
    "bc.mpc.clearance_weight": 0.0,
    "bc.mpc.clearance_m": 0.03,
    "bc.corrected_weight": 1.0,
    "bc.aim": to_dict(TrainConfig())["bc"]["aim"],
}
"""Options the rounds depend on that were added after rounds had been written, each with the
value at which the cloning does what it did before the option existed. At that value an option
stays out of a round's stamp, so rounds written before it are read back; a new option goes
here with its old behaviour's value (``test_rl_cloning`` holds a stamp written before these)."""


def _cloning_stamp(config: TrainConfig, round_index: int) -> str:
    """What a cloning round's pairs depend on: the run's options and the round's index.

    Not the run's length, the number of rounds after this one, nor the PPO options that
    cloning does not use (all but the network's layers, activation and initial action): a
    rerun with more rounds, or with other PPO settings after the cloning, reads the rounds it
    has and plays the new ones. Nor an option of :data:`ADDED_TO_ROUNDS` at its old value.
    """
    options = {k: v for k, v in to_dict(config).items() if k not in RESUMABLE_CHANGES}
    options["bc"] = {k: v for k, v in options["bc"].items() if k not in NOT_IN_ROUNDS}
    options["ppo"] = {k: options["ppo"][k] for k in CLONED_NETWORK}
    for dotted, old in ADDED_TO_ROUNDS.items():
        *parents, key = dotted.split(".")
        section = options
        for name in parents:
            section = section[name]
        if section[key] == old:
            del section[key]
    text = json.dumps({"round": round_index, "options": options}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def check_score(checked: Mapping[str, Any], expert: str = "mpc") -> tuple[float, ...]:
    """How ``bc.keep: best`` ranks a fit's check (the higher, the better).

    Episodes completed, then steps gone in all (where none completes, the fit that goes
    furthest), then the lower mean joint error. For ``bc.expert: aim``, whose fits follow the
    references alike and differ in how they aim: first whether the episodes completed in at
    least the training goal's share (no fall in 95 %), then the lower aim error at the task's
    end, then episodes completed.
    """
    if expert == "aim":
        from predyn.rl.evaluate import GOALS  # evaluate imports this module

        aim = float(checked["aim_error_deg"])
        completed = int(checked["completed"])
        enough = completed >= GOALS["training_no_fall_share"] * int(checked["episodes"])
        return (int(enough), -aim if math.isfinite(aim) else -math.inf, completed)
    return (int(checked["completed"]), int(sum(checked["steps"])), -checked["joint_error_deg"])


def _check_summary(checked: Mapping[str, Any], noisy_starts: int) -> str:
    """A fit's check in words: episodes completed, their steps, joint and aim errors."""
    hold = checked["aim_hold_deg"]
    return (
        f"{checked['completed']} of {checked['episodes']} episodes completed (first frames and "
        f"{noisy_starts} noisy start(s) each), {min(checked['steps'])}-{max(checked['steps'])} "
        f"steps, joint error {checked['joint_error_deg']:.2f} deg, aim error at the task's end "
        f"{checked['aim_error_deg']:.2f} deg (first frames)"
        + (f", largest in the hold {hold:.2f} deg" if math.isfinite(hold) else "")
    )


def behaviour_cloning(
    model: PPO,
    config: TrainConfig,
    scenarios: Sequence[Scenario],
    progress: Callable[[str], object] = print,
    folder: Path | None = None,
    reuse: bool = True,
) -> dict[str, Any]:
    """Fit the policy mean to an expert's actions, then DAgger rounds (``bc``); figures.

    Round 0 plays ``bc.episodes`` episodes of the expert (``bc.expert``) with noise on the
    played actions; each of ``bc.rounds`` more plays as many with the policy acting at a share
    ``1 - bc.expert_share`` of the steps, the expert labelling every state
    (:mod:`predyn.rl.cloning`). After each round the policy mean is fitted to all pairs so far.
    With ``folder``, each round's pairs are written there (``round_<r>.npz``) and, with
    ``reuse``, a rerun of the same options (``bc.rounds`` may grow) reads them instead of
    playing the round again. With ``bc.check_noisy_starts``, each fit's policy is played on the
    training references as ``predyn eval`` plays them
    (:class:`~predyn.rl.evaluate.PolicyCheck`), and with ``bc.keep: best`` the best round's
    policy is the one handed on. ``bc.refits`` more fits to all the pairs after the last round,
    each from a fresh draw of the actor's weights (:func:`~predyn.rl.cloning.reset_actor`), are
    checked and ranked with the rounds'.

    Raises:
        InvalidTrainConfig: no pair collected (no reference to imitate).
    """
    bc = config.bc
    start = time.perf_counter()
    env = make_scenario_env(config, scenarios)
    env.reset(seed=config.seed + 2)
    rng = np.random.default_rng(config.seed + 2)
    expert = expert_of(bc.expert, bc.mpc, deterministic_actor(model.policy), bc.aim)
    if bc.expert == "mpc":
        progress(
            f"behaviour cloning on the MPC's actions ({bc.mpc.samples} samples per step): "
            f"{bc.episodes} episodes, then {bc.rounds} DAgger round(s) of as many"
        )
    elif bc.expert == "aim":
        progress(
            f"behaviour cloning on the policy's own actions with its terminal aim correction: "
            f"{bc.episodes} episodes, then {bc.rounds} round(s) of as many"
        )
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    pairs = Pairs()
    rounds: list[dict[str, Any]] = []
    loss_value = math.nan
    check = None
    if bc.check_noisy_starts is not None:
        from predyn.rl.evaluate import training_check  # evaluate imports this module

        check = training_check(policy_meta(config), bc.check_noisy_starts)
    best: tuple[tuple[float, ...], str, dict[str, torch.Tensor]] | None = None
    action_bias = cast(nn.Linear, model.policy.action_net).bias.detach().clone()

    def consider(checked: Mapping[str, Any], label: str) -> None:
        """Keep the present fit's weights if its check ranks above the best so far."""
        nonlocal best
        score = check_score(checked, bc.expert)
        if best is None or score > best[0]:
            state = {k: v.detach().clone() for k, v in model.policy.state_dict().items()}
            best = (score, label, state)

    def fit(seed: int) -> float:
        """Fit the policy mean to all pairs so far (``bc``'s options); the last epoch's MSE."""
        observations, labels = pairs.arrays()
        return fit_mean(
            model.policy, observations, labels, bc.epochs, bc.learning_rate, bc.batch_size,
            seed, bc.schedule, pairs.weights(bc.corrected_weight),
        )

    for r in range(bc.rounds + 1):
        round_start = time.perf_counter()
        stamp = _cloning_stamp(config, r)
        path = None if folder is None else folder / f"round_{r}.npz"
        collected = None
        if reuse and path is not None and path.exists():
            collected = Pairs.load(str(path), stamp)
        if collected is not None:
            progress(f"  round {r}: {len(collected)} pairs read from {path}")
        else:
            collected = collect_pairs(
                env,
                expert,
                bc.episodes,
                bc.action_noise,
                rng,
                policy=None if r == 0 else model.policy,
                expert_share=bc.expert_share,
                progress=progress,
                stage="expert" if r == 0 else f"round {r}",
                first_seed=bc.mpc.seed + r * bc.episodes,
            )
            if path is not None and len(collected):
                collected.save(str(path), stamp)
        pairs.extend(collected)
        if not len(pairs):
            env.close()
            raise InvalidTrainConfig("bc.episodes: behaviour cloning needs references to imitate")
        loss_value = fit(config.seed + r)
        figures = {
            "fit": f"round {r}",
            "round": r,
            **episode_figures(collected),
            "pairs": len(pairs),
            "final_mse": loss_value,
            "seconds": time.perf_counter() - round_start,
        }
        if bc.rounds or bc.expert != "reference":
            progress(
                f"  round {r}: {figures['completed']} of {figures['episodes']} episodes "
                f"completed, {figures['mean_steps']:.0f} steps in the mean; fitted to "
                f"{len(pairs)} pairs, mean squared action error {loss_value:.2e}"
            )
        if check is not None:
            checked = check.run(model.policy)
            figures["check"] = checked
            progress(
                f"  round {r}'s policy alone: {_check_summary(checked, check.noisy_starts)}"
            )
            consider(checked, figures["fit"])
        rounds.append(figures)
    env.close()
    refits: list[dict[str, Any]] = []
    if bc.refits and check is not None:
        progress(f"{bc.refits} more fit(s) to the {len(pairs)} pairs, each from fresh weights")
        for i in range(bc.refits):
            fit_start = time.perf_counter()
            seed = config.seed + REFIT_SEED + i
            reset_actor(model.policy, seed, action_bias)
            refit_loss = fit(seed)
            checked = check.run(model.policy)
            summary = _check_summary(checked, check.noisy_starts)
            progress(
                f"  refit {i} (seed {seed}) alone: {summary}; mean squared action error "
                f"{refit_loss:.2e}"
            )
            refits.append(
                {
                    "fit": f"refit {i}",
                    "refit": i,
                    "seed": seed,
                    "final_mse": refit_loss,
                    "seconds": time.perf_counter() - fit_start,
                    "check": checked,
                }
            )
            consider(checked, refits[-1]["fit"])
    kept = f"round {bc.rounds}"
    if check is not None:
        check.close()
    if bc.keep == "best" and best is not None:
        kept = best[1]
        model.policy.load_state_dict(best[2])
        progress(f"behaviour cloning hands on {kept}'s policy (the best checked)")
    if check is not None and folder is not None:
        from predyn.rl.evaluate import plot_rounds

        plot = plot_rounds(rounds, kept, folder / "rounds.png", refits)
        progress(f"  the fits' checks: {plot}")
    seconds = time.perf_counter() - start
    (handed_on,) = [f for f in rounds + refits if f["fit"] == kept]
    progress(
        f"behaviour cloning: {len(pairs)} pairs, {bc.epochs} epochs, mean squared action "
        f"error of the {kept} fit handed on {handed_on['final_mse']:.2e} ({seconds:.1f} s)"
    )
    return {
        "expert": bc.expert,
        "pairs": len(pairs),
        "episodes": bc.episodes * (bc.rounds + 1),
        "final_mse": loss_value,
        "kept_mse": handed_on["final_mse"],
        "seconds": seconds,
        "rounds": rounds,
        "refits": refits,
        "kept": kept,
        "kept_round": handed_on.get("round"),
    }


class EpisodeLog(BaseCallback):
    """Writes ``episodes.csv`` and logs fall rate and joint tracking error to TensorBoard."""

    FIELDS = ("timesteps", "return", "length", "fell", "joint_error_deg", "scenario")

    def __init__(self, path: Path, progress: Callable[[str], object], every: int) -> None:
        super().__init__()
        self.path = path
        self.progress = progress
        self.every = every
        self.rows: list[dict[str, Any]] = []
        self._errors: list[list[float]] = []
        self._batch: list[dict[str, Any]] = []
        self._last_report = 0

    def _on_training_start(self) -> None:
        self._errors = [[] for _ in range(self.training_env.num_envs)]
        if not self.path.exists():
            with self.path.open("w", newline="") as f:
                csv.writer(f).writerow(self.FIELDS)
        self._last_report = self.num_timesteps

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        dones = self.locals["dones"]
        for i, (info, done) in enumerate(zip(infos, dones, strict=True)):
            if "joint_error_deg" in info:
                self._errors[i].append(float(info["joint_error_deg"]))
            if not done or "episode" not in info:
                continue
            errors = self._errors[i]
            row = {
                "timesteps": self.num_timesteps,
                "return": float(info["episode"]["r"]),
                "length": int(info["episode"]["l"]),
                "fell": not info.get("TimeLimit.truncated", False),
                "joint_error_deg": float(np.mean(errors)) if errors else math.nan,
                "scenario": info.get("scenario", ""),
            }
            self._errors[i] = []
            self.rows.append(row)
            self._batch.append(row)
            with self.path.open("a", newline="") as f:
                csv.writer(f).writerow([row[k] for k in self.FIELDS])
        return True

    def _on_rollout_end(self) -> None:
        if not self._batch:
            return
        fell = float(np.mean([r["fell"] for r in self._batch]))
        errors = [r["joint_error_deg"] for r in self._batch if math.isfinite(r["joint_error_deg"])]
        error = float(np.mean(errors)) if errors else math.nan
        returns = float(np.mean([r["return"] for r in self._batch]))
        self.logger.record("predyn/fall_rate", fell)
        if math.isfinite(error):
            self.logger.record("predyn/joint_error_deg", error)
        if self.num_timesteps - self._last_report >= self.every:
            self.progress(
                f"  {self.num_timesteps} steps: {len(self._batch)} episodes, mean return "
                f"{returns:.2f}, falls {fell:.0%}"
                + (f", joint error {error:.2f} deg" if math.isfinite(error) else "")
            )
            self._last_report = self.num_timesteps
        self._batch = []


def step_size(start: float, end: float | None) -> float | LinearSchedule:
    """PPO's ``learning_rate``: ``start`` throughout, or falling linearly to ``end`` over the run.

    stable-baselines3 evaluates a schedule at the share of the run still to go, counted over
    the run's ``total_timesteps``, so a resumed run goes on along the same line.
    """
    return start if end is None else LinearSchedule(start, end, 1.0)


class CriticWarmup(BaseCallback):
    """Holds the policy (its MLP, action layer and noise) for the first ``steps`` of a run.

    Before each update the policy's parameters stop taking gradients while the run is within
    its warm-up, so Adam moves the value network alone (a parameter without a gradient is not
    stepped); afterwards every parameter learns.
    """

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = steps

    def _actor_parameters(self) -> list[nn.Parameter]:
        policy = self.model.policy
        extractor = cast(MlpExtractor, policy.mlp_extractor)
        return [
            *extractor.policy_net.parameters(),
            *cast(nn.Module, policy.action_net).parameters(),
            cast(nn.Parameter, policy.log_std),
        ]

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        learning = self.num_timesteps > self.steps
        for parameter in self._actor_parameters():
            parameter.requires_grad_(learning)

    def _on_training_end(self) -> None:
        for parameter in self._actor_parameters():
            parameter.requires_grad_(True)


def latest_checkpoint(out: Path) -> Path | None:
    """The checkpoint of ``out`` with the most steps, if any."""
    best, best_steps = None, -1
    for path in (out / "checkpoints").glob(f"{CHECKPOINT_PREFIX}_*_steps.zip"):
        match = re.fullmatch(rf"{CHECKPOINT_PREFIX}_(\d+)_steps\.zip", path.name)
        if match and int(match.group(1)) > best_steps:
            best, best_steps = path, int(match.group(1))
    return best


def _check_resumable(out: Path, config: TrainConfig) -> None:
    # Read as a configuration, so options added since the run was written take their
    # defaults instead of counting as changed.
    saved = to_dict(load_train_config(out / CONFIG_FILE))
    current = to_dict(config)
    changed = sorted(
        k for k in current if k not in RESUMABLE_CHANGES and saved.get(k) != current[k]
    )
    if changed:
        raise InvalidTrainConfig(
            f"out: {out} holds a run with other {', '.join(changed)}; resume it with the same "
            "options (only total_timesteps and checkpoint_every may change), or use another "
            "folder"
        )


def _activation(config: TrainConfig) -> type[nn.Module]:
    """The hidden layers' activation class of ``ppo.activation``."""
    return nn.Tanh if config.ppo.activation == "tanh" else nn.ReLU


def policy_kwargs(config: TrainConfig, mean: list[float], std: list[float]) -> dict[str, Any]:
    """Keyword arguments of SB3's ``MlpPolicy`` for the run."""
    layers = list(config.ppo.net_arch)
    return {
        "features_extractor_class": ObservationNormalizer,
        "features_extractor_kwargs": {"mean": mean, "std": std},
        "net_arch": {"pi": layers, "vf": layers},
        "activation_fn": _activation(config),
        "log_std_init": config.ppo.log_std_init,
    }


def _initial_policy(config: TrainConfig, vec: DummyVecEnv) -> PPO:
    """The policy of ``config.init_policy``, checked against this run's spaces and layers."""
    assert config.init_policy is not None
    policy, meta = load_policy(config.init_policy)
    residual = float(meta.get("residual_rad", 0.0))
    if residual != config.residual_rad:
        raise InvalidTrainConfig(
            f"init_policy: {config.init_policy} acts with residual_rad {residual:g}, this run "
            f"with {config.residual_rad:g}: its actions would mean other servo targets"
        )
    spaces = (policy.observation_space.shape, policy.action_space.shape)
    if spaces != (vec.observation_space.shape, vec.action_space.shape):
        raise InvalidTrainConfig(
            f"init_policy: {config.init_policy} observes {spaces[0]} and acts {spaces[1]}; this "
            f"run's environment observes {vec.observation_space.shape} and acts "
            f"{vec.action_space.shape} (another task, or observe_reference differs)"
        )
    layers = [
        layer.out_features
        for layer in policy.policy.mlp_extractor.policy_net
        if isinstance(layer, nn.Linear)
    ]
    activation = _activation(config)
    if tuple(layers) != tuple(config.ppo.net_arch) or policy.policy.activation_fn is not activation:
        raise InvalidTrainConfig(
            f"init_policy: {config.init_policy} has layers {layers} of "
            f"{policy.policy.activation_fn.__name__}, this run ppo.net_arch "
            f"{list(config.ppo.net_arch)} of {activation.__name__} (ppo.activation)"
        )
    return policy


def train(
    config: TrainConfig,
    out: str | Path,
    progress: Callable[[str], object] = print,
    resume: bool = True,
) -> TrainResult:
    """Train (or resume training) a policy; see the module docstring for what is written.

    Raises:
        InvalidTrainConfig: a bad option, or ``out`` holding a run with other options.
    """
    torch.set_num_threads(config.torch_threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = latest_checkpoint(out) if resume else None
    if checkpoint is not None and (out / CONFIG_FILE).exists():
        _check_resumable(out, config)
    (out / CONFIG_FILE).write_text(yaml.safe_dump(to_dict(config), sort_keys=False))
    scenarios = training_scenarios(config)
    progress(
        f"training {config.task}: {len(scenarios)} scenario(s), {config.n_envs} environment(s), "
        f"{config.total_timesteps} steps, seed {config.seed}"
    )

    def make(rank: int) -> Callable[[], gym.Env[Any, Any]]:
        return lambda: Monitor(make_scenario_env(config, scenarios))

    vec = DummyVecEnv([make(i) for i in range(config.n_envs)])
    vec.seed(config.seed)
    tensorboard = str(out / "tb")
    bc_figures = None
    start_from = None
    if checkpoint is not None:
        progress(f"resuming from {checkpoint}")
        model = PPO.load(checkpoint, env=vec, device="cpu", tensorboard_log=tensorboard)
    else:
        if config.init_policy is not None:
            start_from = _initial_policy(config, vec)
            normalizer = cast(ObservationNormalizer, start_from.policy.features_extractor)
            mean, std = normalizer.mean.tolist(), normalizer.std.tolist()
        else:
            mean, std, initial_action = observation_statistics(config, scenarios)
        p = config.ppo
        model = PPO(
            "MlpPolicy",
            vec,
            learning_rate=step_size(p.learning_rate, p.learning_rate_end),
            n_steps=p.n_steps,
            batch_size=p.batch_size,
            n_epochs=p.n_epochs,
            gamma=p.gamma,
            gae_lambda=p.gae_lambda,
            clip_range=p.clip_range,
            ent_coef=p.ent_coef,
            vf_coef=p.vf_coef,
            max_grad_norm=p.max_grad_norm,
            target_kl=p.target_kl,
            policy_kwargs=policy_kwargs(config, mean, std),
            tensorboard_log=tensorboard,
            seed=config.seed,
            device="cpu",
            verbose=0,
        )
        if start_from is not None:
            progress(f"starting from the networks of {config.init_policy}")
            model.policy.load_state_dict(start_from.policy.state_dict())
            with torch.no_grad():
                cast(torch.Tensor, model.policy.log_std).fill_(p.log_std_init)
        elif config.ppo.initial_action == "reference":
            with torch.no_grad():
                action_net = cast(nn.Linear, model.policy.action_net)
                action_net.bias.copy_(torch.as_tensor(initial_action))
        # a trained policy is cloned again only to teach it its own aim correction
        if config.bc.episodes > 0 and (start_from is None or config.bc.expert == "aim"):
            bc_figures = behaviour_cloning(
                model, config, scenarios, progress, out / CLONING_FOLDER, reuse=resume
            )
    remaining = config.total_timesteps - model.num_timesteps
    log = EpisodeLog(out / "episodes.csv", progress, every=max(config.total_timesteps // 10, 1))
    start = time.perf_counter()
    before = model.num_timesteps
    if remaining > 0:
        callbacks = [
            CheckpointCallback(
                save_freq=max(config.checkpoint_every // config.n_envs, 1),
                save_path=str(out / "checkpoints"),
                name_prefix=CHECKPOINT_PREFIX,
            ),
            log,
        ]
        if config.ppo.critic_warmup_steps > model.num_timesteps:
            progress(
                f"critic warm-up: the policy is held for the first "
                f"{config.ppo.critic_warmup_steps} steps"
            )
            callbacks.append(CriticWarmup(config.ppo.critic_warmup_steps))
        model.learn(
            remaining,
            callback=callbacks,
            reset_num_timesteps=checkpoint is None,
            tb_log_name="ppo",
        )
        model.save(out / "checkpoints" / f"{CHECKPOINT_PREFIX}_{model.num_timesteps}_steps.zip")
    elif config.total_timesteps == 0:
        progress("no PPO steps (total_timesteps 0): the policy is the behaviour-cloned one")
    else:
        progress(f"already trained to {model.num_timesteps} steps")
    seconds = time.perf_counter() - start
    steps_now = model.num_timesteps - before
    policy_path = out / POLICY_FILE
    model.save(policy_path)
    result = TrainResult(
        out, policy_path, model.num_timesteps, steps_now, seconds, log.rows, bc_figures, checkpoint
    )
    meta = {
        **policy_meta(config),
        "timesteps": model.num_timesteps,
        "steps_per_second": result.steps_per_second if steps_now else None,
        "behaviour_cloning": bc_figures,
        "scenarios": [s.label for s in scenarios],
    }
    if config.references:
        from predyn.rl.evaluate import training_reference_record  # evaluate imports this module

        meta["training_references"] = training_reference_record(
            list(reference_samples(config.references, config.include_unconverged))
        )
    (out / POLICY_META).write_text(json.dumps(meta, indent=2))
    vec.close()
    progress(
        f"trained to {model.num_timesteps} steps ({steps_now} in {seconds:.0f} s, "
        f"{result.steps_per_second:.0f} steps/s); policy {policy_path}"
    )
    return result


def policy_meta(config: TrainConfig) -> dict[str, Any]:
    """What running a policy of ``config`` takes: its task, observations and environment."""
    return {
        "task": config.task,
        "observe_reference": config.observe_reference,
        "residual_rad": config.residual_rad,
        "env_options": env_common(config),
        "config": to_dict(config),
    }


def load_policy(path: str | Path) -> tuple[PPO, dict[str, Any]]:
    """A trained policy and its ``policy.json`` (read from next to it).

    A checkpoint of a run (``<run>/checkpoints/*.zip``, no ``policy.json`` until the run ends)
    takes its description from the run's ``config.yaml``.

    Raises:
        InvalidTrainConfig: no such file, or no ``policy.json`` beside it nor run around it.
    """
    path = Path(path)
    if path.is_dir():
        path = path / POLICY_FILE
    if not path.exists():
        raise InvalidTrainConfig(f"policy: file {path} does not exist")
    meta_path = path.with_suffix(".json")
    if not meta_path.exists():
        meta_path = path.with_name(POLICY_META)
    run_config = path.parent.parent / CONFIG_FILE
    if meta_path.exists():
        meta = cast(dict[str, Any], json.loads(meta_path.read_text()))
    elif path.parent.name == "checkpoints" and run_config.exists():
        meta = policy_meta(load_train_config(run_config))
    else:
        raise InvalidTrainConfig(
            f"policy: no {path.with_suffix('.json').name} next to {path} (written by predyn train)"
        )
    model = PPO.load(path, device="cpu")
    if "timesteps" not in meta:
        meta["timesteps"] = model.num_timesteps
    return model, meta


def deterministic_actor(model: Any) -> Actor:
    """The deterministic action of a stable-baselines3 policy, as ``model.predict`` gives it.

    ``model``: a trained algorithm (:class:`PPO`) or its policy network.

    For a Gaussian policy the same operations as ``predict`` (the mean action of the actor's
    network, clipped to the action space), without its bookkeeping: a third of the time.
    """
    policy: Any = model if isinstance(model, BasePolicy) else model.policy
    low, high = policy.action_space.low, policy.action_space.high
    gaussian = isinstance(getattr(policy, "action_dist", None), DiagGaussianDistribution)
    gaussian = gaussian and not getattr(policy, "squash_output", False)

    def act(observation: NDArray[np.float64]) -> NDArray[np.float32]:
        with torch.inference_mode():
            x = torch.as_tensor(np.asarray(observation, dtype=np.float32)[None])
            if gaussian:
                features = policy.pi_features_extractor(x)
                action = policy.action_net(policy.mlp_extractor.forward_actor(features))
            else:
                action = policy.get_distribution(x).get_actions(deterministic=True)
        return np.clip(action.numpy()[0], low, high).astype(np.float32)

    return act


def config_from_file(path: str | Path) -> TrainConfig:
    """The configuration a run folder was trained with."""
    return load_train_config(Path(path) / CONFIG_FILE)
