"""The environments a policy trains and runs in: scenarios, wrappers and reference actions.

A :class:`Scenario` is one thing an episode can be about: a reference motion to imitate (its
target and avatar are the reference's), or, without one, an avatar and a target box.
:class:`ScenarioEnv` draws a scenario at every reset and steps that scenario's
``predyn/<Task>-v0`` environment (built once, on first use), so one vectorised slot of PPO
sees every target and avatar of a dataset.

Wrappers on each scenario's environment:

- :class:`HideReference` removes the ``reference`` slice of the observation: the policy sees
  the state, the target and the avatar only, the layout of an environment without a reference,
  so it runs on targets the solver never solved;
- :class:`TaskClock` truncates an episode at the task's duration plus hold counted on the
  environment's own clock (an episode started at a random reference frame is shorter);
- :class:`JointTracking` puts ``joint_error_deg``, the root-mean-square joint-angle error
  against the reference at the same time, into ``info``;
- :class:`ReferenceResidual` (with ``residual_rad > 0``) makes the action a bounded correction
  of the reference's own action at the step: the policy adds feedback to the solver's
  feed-forward instead of reproducing it.

:func:`reference_actions` inverts the PD servos: the actions that make the servos exert the
reference's joint torques along the reference (feed-forward), the labels of behaviour cloning.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

import predyn.envs  # noqa: F401  (registers the environments)
from predyn.envs import ENVIRONMENTS
from predyn.envs.base_env import PredynEnv
from predyn.envs.env_config import DEFAULT_CONTROL_FREQUENCY_HZ, HOLD_S, episode_steps
from predyn.envs.reference import Reference, load_reference
from predyn.envs.tasks import get_task

FloatArray = NDArray[np.float64]

ENV_IDS: dict[str, str] = {task.name: env_id for env_id, _, task in ENVIRONMENTS}
"""Gymnasium id of every task's environment."""


@dataclass(frozen=True)
class Scenario:
    """One kind of episode: a reference to imitate, or an avatar and a target box."""

    reference: str | None = None
    """Reference ``.npz``; its target and avatar are used."""
    avatar: Any = "santos"
    """Avatar (name, YAML path or mapping of fields) when there is no reference."""
    target: Any = None
    """Target option of the environment (a point or ``{"low", "high"}``); with a reference,
    targets other than its own (``None``: its own)."""
    label: str = ""
    """Name in logs (a dataset sample id)."""
    rifle: dict[str, Any] = field(default_factory=dict)
    """``rifle_model`` and ``stock_length_m`` options."""


def scenario_from_reference(path: str, label: str = "") -> Scenario:
    """The scenario of imitating the reference in ``path`` with its avatar and rifle."""
    reference = load_reference(path)
    rifle: dict[str, Any] = {}
    if reference.rifle.get("model"):
        rifle["rifle_model"] = reference.rifle["model"]
    if reference.rifle.get("stock_length_m") is not None:
        rifle["stock_length_m"] = reference.rifle["stock_length_m"]
    return Scenario(path, dict(reference.avatar) or "santos", None, label, rifle)


def env_options(
    scenario: Scenario, reference_init: str = "first", **common: Any
) -> dict[str, Any]:
    """``gym.make`` keywords of a scenario's environment."""
    options: dict[str, Any] = dict(common)
    options.update(scenario.rifle)
    options["avatar"] = scenario.avatar
    if scenario.reference is not None:
        options["reference"] = scenario.reference
        options["reference_init"] = reference_init
    if scenario.target is not None:
        options["target"] = scenario.target
    return options


class HideReference(gym.ObservationWrapper[FloatArray, Any, FloatArray]):
    """Drop the ``reference`` slice of the observation (see the module docstring)."""

    def __init__(self, env: gym.Env[FloatArray, Any]) -> None:
        super().__init__(env)
        u = cast(PredynEnv, env.unwrapped)
        slices = u.observation_slices
        size = int(cast(spaces.Box, env.observation_space).shape[0])
        keep = np.ones(size, dtype=bool)
        if "reference" in slices:
            keep[slices["reference"]] = False
        self._keep = np.flatnonzero(keep)
        self.observation_space = spaces.Box(
            -np.inf, np.inf, shape=(len(self._keep),), dtype=np.float64
        )

    def observation(self, observation: FloatArray) -> FloatArray:
        """The observation without the reference's poses."""
        return observation[self._keep]


class TaskClock(gym.Wrapper[FloatArray, Any, FloatArray, Any]):
    """Truncate when the environment's clock reaches the task's duration plus hold."""

    def __init__(self, env: gym.Env[FloatArray, Any]) -> None:
        super().__init__(env)
        self.episode_steps = cast(PredynEnv, env.unwrapped).episode_steps

    def step(self, action: Any) -> tuple[FloatArray, float, bool, bool, dict[str, Any]]:
        """Step, truncating at the end of the task's episode."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        u = cast(PredynEnv, self.env.unwrapped)
        truncated = truncated or u.step_count >= self.episode_steps
        return obs, float(reward), terminated, truncated, info


class ReferenceTable:
    """A reference sampled on the environment's control steps (as the environment does)."""

    def __init__(self, reference: Reference, env: PredynEnv) -> None:
        dt = env.config.control_dt
        steps = env.episode_steps + 1
        times = np.minimum(np.arange(steps) * dt, reference.times[-1])

        def sample(values: FloatArray) -> FloatArray:
            return np.column_stack(
                [np.interp(times, reference.times, values[:, j]) for j in range(values.shape[1])]
            )

        self.times = np.arange(steps) * dt
        self.joint_angles = sample(reference.qpos[:, 7:])  # (steps, 49) rad
        self.joint_velocities = sample(reference.qvel[:, 6:])  # (steps, 49) rad/s
        self.joint_accelerations = sample(reference.qacc[:, 6:])
        self.joint_torques = sample(reference.tau[:, 6:])  # (steps, 49) N m
        self.reference = reference

    def at(self, step: int) -> int:
        """Row of a control step (the last row past the end)."""
        return min(step, len(self.times) - 1)


def reference_actions(env: PredynEnv, table: ReferenceTable) -> NDArray[np.float32]:
    """Actions ``(steps, 49)`` whose PD servos exert the reference's torques on its path.

    A servo exerts ``kp (target - q) - kd qd``; the target that gives the reference's joint
    torque (plus the armature's share ``armature * qdd``) at the reference's ``q, qd`` is
    ``q + (tau + armature qdd + kd qd) / kp``, mapped to ``[-1, 1]`` over the joint's range.
    Only for ``actuation="pd"``.
    """
    if env.config.actuation != "pd":
        raise ValueError("reference actions need the PD servos (actuation='pd')")
    kp = env.model.actuator_gainprm[:, 0]
    kd = kp * env.config.pd_damping_s
    tau = table.joint_torques + env.config.armature_kgm2 * table.joint_accelerations
    target = table.joint_angles + (tau + kd * table.joint_velocities) / kp
    return env.action_from_ctrl(target)


class JointTracking(gym.Wrapper[FloatArray, Any, FloatArray, Any]):
    """``info["joint_error_deg"]``: RMS joint-angle error against the reference, degrees."""

    def __init__(self, env: gym.Env[FloatArray, Any], table: ReferenceTable | None) -> None:
        super().__init__(env)
        self.table = table

    def step(self, action: Any) -> tuple[FloatArray, float, bool, bool, dict[str, Any]]:
        """Step and measure the tracking error."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.table is not None:
            u = cast(PredynEnv, self.env.unwrapped)
            diff = u.data.qpos[7:] - self.table.joint_angles[self.table.at(u.step_count)]
            info["joint_error_deg"] = math.degrees(math.sqrt(float(diff @ diff) / diff.size))
        return obs, float(reward), terminated, truncated, info


class ReferenceResidual(gym.ActionWrapper[FloatArray, NDArray[np.float32], NDArray[np.float32]]):
    """The action corrects the servo targets of a reference's own actions.

    At control step ``k`` the servo targets are those of ``base[k]`` (:func:`reference_actions`;
    the last row past the end) moved by ``residual_rad * a`` radians, ``a`` in ``[-1, 1]``, and
    kept in the joints' ranges. The zero action replays the reference's feed-forward.
    """

    def __init__(
        self, env: gym.Env[FloatArray, Any], base: NDArray[np.float32], residual_rad: float
    ) -> None:
        super().__init__(env)
        if not residual_rad > 0.0:
            raise ValueError(f"residual_rad: {residual_rad!r} is not allowed; use a value > 0 rad")
        u = cast(PredynEnv, env.unwrapped)
        if base.ndim != 2 or base.shape[1] != u.action_space.shape[0]:
            raise ValueError(
                f"base actions of shape {base.shape}; the environment has "
                f"{u.action_space.shape[0]} actions"
            )
        self.base = base
        self.residual_rad = float(residual_rad)
        # a whole correction in the environment's action units (2 over a joint's range is 1 rad)
        self._scale = self.residual_rad * 2.0 / (u.target_upper - u.target_lower)

    def _row(self) -> NDArray[np.float32]:
        u = cast(PredynEnv, self.env.unwrapped)
        return self.base[min(u.step_count, len(self.base) - 1)]

    def action(self, action: NDArray[np.float32]) -> NDArray[np.float32]:
        """The environment's action: the base action plus the bounded correction."""
        a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        out = self._row() + self._scale * a
        return np.clip(out, -1.0, 1.0).astype(np.float32)

    def residual(self, absolute: NDArray[np.float32]) -> NDArray[np.float32]:
        """The policy action that plays the environment action ``absolute`` now, clipped."""
        a = (np.asarray(absolute, dtype=float) - self._row()) / self._scale
        return np.clip(a, -1.0, 1.0).astype(np.float32)


class PolicySide:
    """What a policy sees and plays in a scenario's environment, away from its ``step``.

    ``env``: a scenario's environment as :func:`make_scenario_env` builds it. :meth:`observe`
    is the observation of the unwrapped environment's present state through the observation
    wrappers, and :meth:`env_action` the environment action a policy action plays now
    (through :class:`ReferenceResidual` when that is the outermost wrapper). With
    :meth:`~predyn.envs.base_env.PredynEnv.advance` they play a policy on the physics alone:
    for predictions on a copy of the state, or a motion without the per-step analysis.

    Raises:
        ValueError: an action wrapper other than an outermost :class:`ReferenceResidual`.
    """

    def __init__(self, env: gym.Env[FloatArray, NDArray[np.float32]]) -> None:
        self.unwrapped = cast(PredynEnv, env.unwrapped)
        self.residual: ReferenceResidual | None = None
        self._observers: list[gym.ObservationWrapper[Any, Any, Any]] = []
        layer: Any = env
        while isinstance(layer, gym.Wrapper):
            if isinstance(layer, ReferenceResidual) and layer is env:
                self.residual = layer
            elif isinstance(layer, gym.ObservationWrapper):
                self._observers.insert(0, layer)
            elif isinstance(layer, gym.ActionWrapper):
                raise ValueError(
                    f"{type(layer).__name__} (an action wrapper other than an outermost "
                    "ReferenceResidual)"
                )
            layer = layer.env
        self.inner: gym.Env[FloatArray, NDArray[np.float32]] = (
            env if self.residual is None else cast(Any, self.residual).env
        )
        """The environment under the residual's mapping (``env`` itself without one)."""

    def observe(self) -> FloatArray:
        """The policy's observation of the present state."""
        obs = self.unwrapped.observation()
        for layer in self._observers:
            obs = layer.observation(obs)
        return obs

    def env_action(self, action: NDArray[np.float32]) -> NDArray[np.float32]:
        """The environment's action for the policy's ``action`` now."""
        if self.residual is None:
            return np.asarray(action, dtype=np.float32)
        return self.residual.action(action)


@dataclass
class ScenarioSlot:
    """A scenario's wrapped environment and its reference table."""

    env: gym.Env[FloatArray, Any]
    unwrapped: PredynEnv
    table: ReferenceTable | None
    actions: NDArray[np.float32] | None
    """The reference's own actions, in the environment's units (:func:`reference_actions`)."""
    residual: ReferenceResidual | None = None
    """The outermost wrapper when the policy's actions are corrections of ``actions``."""

    def policy_action(self, absolute: NDArray[np.float32]) -> NDArray[np.float32]:
        """The action to give :attr:`env` for the environment action ``absolute``."""
        if self.residual is None:
            return np.asarray(absolute, dtype=np.float32)
        return self.residual.residual(absolute)


def make_scenario_env(
    task: str,
    scenario: Scenario,
    observe_reference: bool,
    reference_init: str = "first",
    residual_rad: float = 0.0,
    residual_base: str | None = None,
    **common: Any,
) -> ScenarioSlot:
    """A scenario's environment with its wrappers.

    :class:`TaskClock`, :class:`JointTracking`, unless the policy observes the reference
    :class:`HideReference`, and with ``residual_rad > 0`` :class:`ReferenceResidual` on the
    actions of the reference ``residual_base`` (a target the policy was not trained on runs on
    a training reference's actions), by default the scenario's own reference. It needs the PD
    servos.
    """
    frequency = common.get("control_frequency_hz", DEFAULT_CONTROL_FREQUENCY_HZ)
    steps = episode_steps(get_task(task), frequency, common.get("hold_s", HOLD_S))
    env = gym.make(
        ENV_IDS[task],
        max_episode_steps=steps + 1,  # TaskClock ends first
        **env_options(scenario, reference_init, **common),
    )
    u = cast(PredynEnv, env.unwrapped)
    table = None if u.reference is None else ReferenceTable(u.reference, u)
    actions = None
    if table is not None and u.config.actuation == "pd":
        actions = reference_actions(u, table)
    env = TaskClock(env)
    env = JointTracking(env, table)
    if not observe_reference:
        env = HideReference(env)
    residual = None
    if residual_rad:
        base = actions
        if residual_base is not None and u.config.actuation == "pd":
            base = reference_actions(u, ReferenceTable(load_reference(residual_base), u))
        if base is None:
            raise ValueError(
                f"residual_rad: corrections of the reference's actions need a reference and "
                f"the PD servos; scenario {scenario.label or scenario.avatar!r} has "
                + (f"actuation {u.config.actuation!r}" if table else "no reference")
            )
        residual = ReferenceResidual(env, base, residual_rad)
        env = residual
    return ScenarioSlot(env, u, table, actions, residual)


class ScenarioEnv(gym.Env[FloatArray, NDArray[np.float32]]):
    """Draws a scenario at every reset and steps its environment (see the module docstring)."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        task: str,
        scenarios: Sequence[Scenario],
        observe_reference: bool = False,
        reference_init: str = "first",
        residual_rad: float = 0.0,
        **common: Any,
    ) -> None:
        if not scenarios:
            raise ValueError("give at least one scenario")
        get_task(task)
        self.task_name = task
        self.scenarios = list(scenarios)
        self._make = lambda s: make_scenario_env(
            task, s, observe_reference, reference_init, residual_rad, **common
        )
        self._slots: dict[int, ScenarioSlot] = {}
        self.index = 0
        first = self.slot(0)
        self.observation_space = first.env.observation_space
        self.action_space = first.env.action_space

    def slot(self, index: int) -> ScenarioSlot:
        """The environment of scenario ``index`` (built on first use)."""
        if index not in self._slots:
            slot = self._make(self.scenarios[index])
            if self._slots:
                first = next(iter(self._slots.values()))
                if slot.env.observation_space.shape != first.env.observation_space.shape:
                    raise ValueError(
                        f"scenario {self.scenarios[index].label or index} has observations of "
                        f"shape {slot.env.observation_space.shape}, the others "
                        f"{first.env.observation_space.shape}"
                    )
            self._slots[index] = slot
        return self._slots[index]

    @property
    def current(self) -> ScenarioSlot:
        """The scenario of the running episode."""
        return self.slot(self.index)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[FloatArray, dict[str, Any]]:
        """Draw a scenario and reset its environment."""
        super().reset(seed=seed)
        self.index = int(self.np_random.integers(0, len(self.scenarios)))
        inner_seed = int(self.np_random.integers(0, 2**31 - 1))
        obs, info = self.current.env.reset(seed=inner_seed, options=options)
        info["scenario"] = self.scenarios[self.index].label or str(self.index)
        return obs, info

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[FloatArray, float, bool, bool, dict[str, Any]]:
        """Step the running scenario's environment."""
        obs, reward, terminated, truncated, info = self.current.env.step(action)
        return obs, float(reward), terminated, truncated, info

    def close(self) -> None:
        """Close every built environment."""
        for slot in self._slots.values():
            slot.env.close()
        self._slots.clear()
