"""Behaviour cloning of a policy's mean on an expert's actions, and DAgger rounds.

An expert names the environment's action at the present state of a scenario:

- :class:`ReferenceExpert`: the reference's own action at the step
  (:func:`~predyn.rl.scenarios.reference_actions`), whatever the state: the solver's
  feed-forward, the labels of plain behaviour cloning;
- :class:`MPCExpert`: the action of a :class:`~predyn.rl.mpc.SamplingMPC` planned from the
  present physics state: feedback, so it also answers at states off the reference, where a
  policy that drifts needs an answer;
- :class:`AimExpert`: the policy's own action with its terminal aim correction
  (:class:`~predyn.rl.aim_correction.TerminalAim`, solved through the simulator at its time):
  rounds of it teach the policy the correction it needed, so that it aims without one.

:func:`collect_pairs` plays episodes and records, at every step, the observation and the
expert's label in the policy's units (corrections with ``residual_rad``). The expert plays,
with Gaussian noise on the played (not the labelled) action; given a policy, the policy's own
mean action is played instead at a share of the steps, so the expert labels the states the
policy visits (DAgger, Ross, Gordon and Bagnell 2011). :func:`fit_mean` fits the policy's
mean to the pairs by least squares; :func:`reset_actor` draws the actor's weights afresh, for
fits of the same pairs from other initialisations.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, cast

import numpy as np
import torch
from numpy.typing import NDArray
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy

from predyn.rl.aim_correction import AimCorrection, TerminalAim
from predyn.rl.mpc import MPCConfig, SamplingMPC
from predyn.rl.scenarios import ScenarioEnv, ScenarioSlot


class Expert(Protocol):
    """What labels a state: the environment action to take there."""

    slow: bool
    """Whether an episode takes long enough to be worth a line of progress."""

    corrected: bool
    """Whether the last label is a correction of the policy's own action (``bc.corrected_weight``
    weighs those pairs in the fit); only :class:`AimExpert`'s ever are."""

    def begin(self, slot: ScenarioSlot, seed: int) -> None:
        """A new episode of ``slot`` starts (its first state is there)."""

    def act(self, slot: ScenarioSlot) -> NDArray[np.float32] | None:
        """The environment action at ``slot``'s present state (``None``: no label here)."""


class ReferenceExpert:
    """The reference's own action at the step (none where the scenario has no reference)."""

    slow = False
    corrected = False

    def begin(self, slot: ScenarioSlot, seed: int) -> None:
        """Nothing to prepare: the actions are the reference's."""

    def act(self, slot: ScenarioSlot) -> NDArray[np.float32] | None:
        """The reference's action at the step (its last past the end)."""
        if slot.actions is None:
            return None
        return slot.actions[min(slot.unwrapped.step_count, len(slot.actions) - 1)]


class MPCExpert:
    """A :class:`SamplingMPC` per scenario, its perturbations drawn anew every episode."""

    slow = True
    corrected = False

    def __init__(self, config: MPCConfig) -> None:
        self.config = config
        self._planners: dict[int, SamplingMPC] = {}

    def begin(self, slot: ScenarioSlot, seed: int) -> None:
        """Forget the last plan; draw this episode's perturbations from ``seed``."""
        planner = self._planners.get(id(slot))
        if planner is None:
            planner = self._planners[id(slot)] = SamplingMPC(slot, self.config)
        planner.reset(seed)

    def act(self, slot: ScenarioSlot) -> NDArray[np.float32]:
        """The MPC's action, planned on the simulator from the present state."""
        return self._planners[id(slot)].act()


class AimExpert:
    """The policy's own action, with its terminal aim correction once that is solved.

    ``actor``: the policy being trained (its deterministic action, read live, so each round
    corrects the last fit). Before the correction's time the label is the policy's action;
    from then on, that action with the offset of the aiming arm's servo targets that
    :class:`~predyn.rl.aim_correction.TerminalAim` solves for this episode, from the present
    state, predicting the policy's own motion on the simulator.
    """

    slow = False

    def __init__(
        self,
        actor: Callable[[NDArray[np.float64]], NDArray[np.float32]],
        config: AimCorrection | None = None,
    ) -> None:
        self.actor = actor
        self.config = config or AimCorrection()
        self._corrections: dict[int, TerminalAim] = {}
        self.corrected = False

    def begin(self, slot: ScenarioSlot, seed: int) -> None:
        """Forget the last episode's correction (the seed plays no part)."""
        correction = self._corrections.get(id(slot))
        if correction is None:
            correction = TerminalAim(slot.env, self.actor, self.config)
            self._corrections[id(slot)] = correction
        correction.restart()

    def act(self, slot: ScenarioSlot) -> NDArray[np.float32]:
        """The policy's environment action now, corrected from the correction's time on."""
        correction = self._corrections[id(slot)]
        correction.update()
        self.corrected = bool(np.any(correction.offset_rad != 0.0))
        return correction.env_action(self.actor(correction.observe()))


@dataclass(frozen=True)
class Episode:
    """How an episode of a round went."""

    scenario: str
    steps: int
    completed: bool
    """Whether it reached the task's clock (no fall, no lost tracking)."""


@dataclass
class Pairs:
    """Observations and the expert's labels (the policy's units), and the episodes played.

    ``corrected``: whether each label is a correction (:attr:`Expert.corrected`).
    """

    observations: list[NDArray[np.float64]] = field(default_factory=list)
    labels: list[NDArray[np.float32]] = field(default_factory=list)
    episodes: list[Episode] = field(default_factory=list)
    corrected: list[bool] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.observations)

    def extend(self, other: Pairs) -> None:
        """Append ``other``'s pairs and episodes."""
        self.observations += other.observations
        self.labels += other.labels
        self.episodes += other.episodes
        self.corrected += other.corrected

    def arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float32]]:
        """Observations ``(n, obs)`` and labels ``(n, act)``."""
        return np.asarray(self.observations), np.asarray(self.labels, dtype=np.float32)

    def weights(self, corrected_weight: float) -> NDArray[np.float64]:
        """Each pair's weight in the fit: ``corrected_weight`` for a corrected label, else 1."""
        return np.where(np.asarray(self.corrected, dtype=bool), corrected_weight, 1.0)

    def save(self, path: str, stamp: str) -> None:
        """Write the pairs and episodes to ``path`` (``.npz``), marked with ``stamp``."""
        observations, labels = self.arrays()
        np.savez_compressed(
            path,
            observations=observations,
            labels=labels,
            corrected=np.asarray(self.corrected, dtype=bool),
            scenario=np.array([e.scenario for e in self.episodes]),
            steps=np.array([e.steps for e in self.episodes]),
            completed=np.array([e.completed for e in self.episodes]),
            stamp=np.array(stamp),
        )

    @classmethod
    def load(cls, path: str, stamp: str) -> Pairs | None:
        """The pairs of ``path`` if it was saved with ``stamp`` (else ``None``)."""
        with np.load(path) as data:
            if str(data["stamp"]) != stamp:
                return None
            episodes = [
                Episode(str(s), int(n), bool(c))
                for s, n, c in zip(data["scenario"], data["steps"], data["completed"], strict=True)
            ]
            observations = list(data["observations"])
            # pairs written before the flag was kept: at bc.corrected_weight 1, no weight matters
            corrected = (
                [bool(c) for c in data["corrected"]]
                if "corrected" in data
                else [False] * len(observations)
            )
            return cls(observations, list(data["labels"]), episodes, corrected)


def collect_pairs(
    env: ScenarioEnv,
    expert: Expert,
    episodes: int,
    noise: float,
    rng: np.random.Generator,
    policy: ActorCriticPolicy | None = None,
    expert_share: float = 1.0,
    progress: Callable[[str], object] = print,
    stage: str = "expert",
    first_seed: int = 0,
) -> Pairs:
    """``episodes`` episodes labelled by ``expert`` at every step (see the module docstring).

    At each step the expert's action is played (plus noise of standard deviation ``noise``,
    the environment's action units) with probability ``expert_share``, else ``policy``'s
    mean action; without a policy the expert always plays. Episode ``i`` gives the expert
    the seed ``first_seed + i``. An episode ends where the environment ends it, or where the
    expert has no label.
    """
    pairs = Pairs()
    for episode in range(episodes):
        start = time.perf_counter()
        obs, _ = env.reset()
        slot = env.current
        expert.begin(slot, first_seed + episode)
        steps, completed = 0, False
        while True:
            label = expert.act(slot)
            if label is None:
                break
            pairs.observations.append(np.asarray(obs, dtype=np.float64))
            pairs.labels.append(slot.policy_action(label))
            pairs.corrected.append(expert.corrected)
            if policy is None or rng.random() < expert_share:
                played = np.clip(label + rng.normal(0.0, noise, label.shape), -1.0, 1.0)
                action = slot.policy_action(played.astype(np.float32))
            else:
                action = policy.predict(obs, deterministic=True)[0]
            obs, _, terminated, truncated, _ = env.step(action)
            steps += 1
            if terminated or truncated:
                completed = bool(truncated and not terminated)
                break
        scenario = env.scenarios[env.index].label or str(env.index)
        pairs.episodes.append(Episode(scenario, steps, completed))
        if expert.slow:
            progress(
                f"  {stage} episode {episode + 1}/{episodes} ({scenario}): {steps} steps, "
                f"{'completed' if completed else 'ended early'} "
                f"({time.perf_counter() - start:.0f} s)"
            )
    return pairs


def fit_step_size(learning_rate: float, step: int, steps: int, schedule: str) -> float:
    """Adam's step size at minibatch ``step`` of a fit of ``steps``.

    ``constant``: ``learning_rate``; ``cosine``: from it to 0 along half a cosine.
    """
    if schedule == "cosine":
        return learning_rate * 0.5 * (1.0 + math.cos(math.pi * step / max(steps, 1)))
    return learning_rate


def fit_mean(
    policy: ActorCriticPolicy,
    observations: NDArray[np.float64],
    labels: NDArray[np.float32],
    epochs: int,
    learning_rate: float,
    batch_size: int,
    seed: int,
    schedule: str = "constant",
    weights: NDArray[np.float64] | None = None,
) -> float:
    """Fit the policy's mean action to ``labels`` by minibatch Adam; the last epoch's MSE.

    ``schedule`` (:func:`fit_step_size`): with ``cosine`` the last minibatches hardly move the
    policy, so the fit does not end on the noise of its last few steps. ``weights``: each
    pair's weight (``None``: all 1); a minibatch's loss, and the MSE returned, are the
    weighted mean of the pairs' squared errors.
    """
    policy.set_training_mode(True)
    x = torch.as_tensor(observations, dtype=torch.float32)
    y = torch.as_tensor(labels, dtype=torch.float32)
    w = torch.ones(len(x)) if weights is None else torch.as_tensor(weights, dtype=torch.float32)
    if w.shape != (len(x),) or not bool(torch.all(w > 0)):
        raise ValueError(f"fit_mean: weights must be {len(x)} positive numbers, one a pair")
    optimizer = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    generator = torch.Generator().manual_seed(seed)
    steps = epochs * math.ceil(len(x) / batch_size)
    step = 0
    loss_value = math.nan
    for _ in range(epochs):
        order = torch.randperm(len(x), generator=generator)
        total = total_weight = 0.0
        for begin in range(0, len(x), batch_size):
            for group in optimizer.param_groups:
                group["lr"] = fit_step_size(learning_rate, step, steps, schedule)
            step += 1
            index = order[begin : begin + batch_size]
            distribution = cast(DiagGaussianDistribution, policy.get_distribution(x[index]))
            squared = torch.mean((distribution.distribution.mean - y[index]) ** 2, dim=1)
            weight = float(w[index].sum())
            loss = torch.sum(w[index] * squared) / weight
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * weight
            total_weight += weight
        loss_value = total / total_weight
    policy.set_training_mode(False)
    return loss_value


def reset_actor(policy: ActorCriticPolicy, seed: int, action_bias: torch.Tensor) -> None:
    """Draw the actor's weights afresh, as stable-baselines3 initialises them, from ``seed``.

    The hidden layers orthogonal at gain sqrt(2) with zero biases, the action layer orthogonal
    at gain 0.01 with the bias ``action_bias`` (the run's initial action): the policy starts
    again where a new run's does, a different draw for each seed. The value network and the
    observation normaliser are left as they are.
    """
    generator = torch.Generator().manual_seed(seed)
    action_net = cast(torch.nn.Linear, policy.action_net)
    hidden = [m for m in policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for layer in hidden:
            torch.nn.init.orthogonal_(layer.weight, gain=math.sqrt(2.0), generator=generator)
            layer.bias.zero_()
        torch.nn.init.orthogonal_(action_net.weight, gain=0.01, generator=generator)
        action_net.bias.copy_(action_bias)


def episode_figures(pairs: Pairs) -> dict[str, float | int]:
    """Episodes, completed ones and mean steps of ``pairs``' episodes."""
    steps = [e.steps for e in pairs.episodes]
    return {
        "episodes": len(steps),
        "completed": sum(e.completed for e in pairs.episodes),
        "mean_steps": float(np.mean(steps)) if steps else math.nan,
    }


def expert_of(
    kind: str,
    mpc: MPCConfig,
    actor: Callable[[NDArray[np.float64]], NDArray[np.float32]] | None = None,
    aim: AimCorrection | None = None,
) -> Expert:
    """The expert named by ``bc.expert``.

    ``aim`` corrects ``actor``, the trained policy, with the correction ``aim`` (the default
    :class:`~predyn.rl.aim_correction.AimCorrection` if ``None``).
    """
    if kind == "mpc":
        return MPCExpert(mpc)
    if kind == "aim":
        if actor is None:
            raise ValueError("bc.expert: aim corrects a policy's own actions; none given")
        return AimExpert(actor, aim)
    return ReferenceExpert()
