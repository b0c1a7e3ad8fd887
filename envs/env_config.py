"""Typed, frozen configuration of the Gymnasium environments, and validation of their options.

Every keyword argument of ``gym.make("predyn/<Task>-v0", **options)`` is checked here by
:func:`make_env_config`; a bad one raises :class:`InvalidEnvOption` naming the option, the value
given and what is allowed. The defaults live in the dataclasses (one obvious place); nothing
here imports MuJoCo, so ``import predyn`` (which registers the environments) stays light.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from predyn.envs.human.avatar import Avatar, InvalidAvatar, from_mapping, load_avatar
from predyn.envs.human.rifle import InvalidRifle, Rifle
from predyn.envs.tasks.spec import TaskSpec

TIMESTEP_S = 0.002
"""Physics time step of the model (``envs/human/mjcf.py``), s."""
DEFAULT_CONTROL_FREQUENCY_HZ = 100.0
"""Policy decisions per second by default (5 physics steps of 2 ms each)."""
HOLD_S = 0.5
"""Time the episode goes on after the task's duration, holding the final posture, s."""
REFERENCE_INITS: tuple[str, ...] = ("first", "random", "random_with_hold")
"""``first``: episodes start at the reference's first frame; ``random``: at a frame drawn
uniformly over the task's duration (reference-state initialisation); ``random_with_hold``:
over the task's duration and the ``hold_s`` after it, so that holding the end is trained from
its start too, not only by the episodes that get there."""
ReferenceInit = Literal["first", "random", "random_with_hold"]
ACTUATIONS: tuple[str, ...] = ("pd", "torque")
"""``pd``: position servos with the model's torque limits as force limits; ``torque``: motors."""
Actuation = Literal["pd", "torque"]

IMITATION_TERMS: tuple[str, ...] = ("pose", "velocity", "end_effector", "com")
"""Reward terms present only when the environment imitates a reference."""
REWARD_TERMS: tuple[str, ...] = (
    *IMITATION_TERMS,
    "aim",
    "aim_fine",
    "contacts",
    "effort",
    "discomfort",
    "tipping_margin",
    "slipping_margin",
    "ncm_violation",
    "alive",
)
"""Every reward term an environment may compute (see the environments' docstrings)."""

DEFAULT_REWARD_SCALES: Mapping[str, float] = MappingProxyType(
    {
        "pose": 0.5,
        "velocity": 0.05,
        "end_effector": 0.15,
        "com": 0.1,
        "aim": 0.3,
        "aim_fine": 0.0,
        "contacts": 0.2,
        "effort": -5e-5,
        "discomfort": -2e-5,
        "tipping_margin": 1.0,
        "slipping_margin": 0.1,
        "ncm_violation": -0.5,
        "alive": 0.1,
    }
)
"""Weights of the raw reward terms (costs are negative)."""


class InvalidEnvOption(ValueError):
    """A keyword argument of an environment is wrong; the message names it and what is allowed."""


@dataclass(frozen=True)
class RewardConfig:
    """Weights and sharpness of the reward terms."""

    scales: Mapping[str, float] = field(default_factory=lambda: DEFAULT_REWARD_SCALES)
    """Weight of every raw term by name (``config.reward.scales[name]``); 0 switches one off."""
    pose_k: float = 2.0
    """``exp(-k err^2)`` of the joint-angle error, 1/rad^2 (err: root-sum-square, rad)."""
    velocity_k: float = 0.1
    """Same for joint velocities, s^2/rad^2."""
    end_effector_k: float = 40.0
    """Same for end-effector positions, 1/m^2 (err: root-sum-square over the points, m)."""
    com_k: float = 10.0
    """Same for the centre of mass, 1/m^2."""
    aim_k: float = 1.0 / math.radians(5.0) ** 2
    """Same for the aim error of the sight line, 1/rad^2 (half weight at about 4.2 deg)."""
    aim_fine_k: float = 1.0 / math.radians(1.0) ** 2
    """Same for the ``aim_fine`` term, 1/rad^2 (half weight at about 0.83 deg): the precision
    that ``aim`` leaves unrewarded (``exp(-0.04) = 0.96`` at 1 deg)."""
    discomfort_k: int = 5
    """Exponent ``k`` of the joint discomfort ``((4q - 2(u + l)) / (u - l))^(2k)``, eq. 5.11.1."""
    margin_clip: float = 1.0
    """Normalised margins are clipped to ``[-margin_clip, margin_clip]`` (``inf`` is unbounded)."""


@dataclass(frozen=True)
class TargetDistribution:
    """Where the target is put at each reset: a fixed point or a uniform box (world, m)."""

    low: tuple[float, float, float]
    high: tuple[float, float, float]

    def sample(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """A target drawn from the box (the point itself when ``low == high``)."""
        low, high = np.asarray(self.low), np.asarray(self.high)
        if np.array_equal(low, high):
            return low.astype(float)
        return rng.uniform(low, high)


@dataclass(frozen=True)
class EnvConfig:
    """Everything an environment instance is built from."""

    avatar: Avatar = field(default_factory=Avatar)
    """The digital human (anthropometry, armor, backpack)."""
    rifle: Rifle = field(default_factory=Rifle)
    """The rifle, its stock length and how it is held."""
    target: TargetDistribution | None = None
    """Target distribution; ``None``: the reference's target, else the task's default."""
    reference: str | None = None
    """Reference trajectory (``.npz``, :mod:`predyn.envs.reference`); ``None``: no imitation."""
    reference_init: ReferenceInit = "first"
    """Where an episode starts on the reference: one of :data:`REFERENCE_INITS`."""
    control_frequency_hz: float = DEFAULT_CONTROL_FREQUENCY_HZ
    """Policy decisions per second; ``1 / (frequency * 2 ms)`` physics steps per decision."""
    actuation: Actuation = "pd"
    """``pd`` (default) or ``torque``; see the environments' docstring."""
    pd_saturation_rad: float = 0.3
    """PD stiffness: a joint's servo reaches its torque limit at this angle error, rad."""
    pd_damping_s: float = 0.1
    """PD damping as a time constant: ``kd = kp * pd_damping_s``, s."""
    armature_kgm2: float = 0.01
    """Armature added to every hinge (numerical stability of the light segments), kg m^2."""
    reset_noise_rad: float = 0.01
    """Uniform noise on the initial joint angles, rad (and on joint velocities, rad/s)."""
    hold_s: float = HOLD_S
    """Time after the task's duration in an episode, s (the schedule stays in its last phase)."""
    contact_height_m: float = 0.03
    """An area is touching when its centre is at most this high above the ground, m."""
    tracking_limit_m: float = 0.5
    """Tracking is lost (termination) when a tracked point is this far from the reference, m."""
    reference_horizons: tuple[int, ...] = (1, 5)
    """Future reference frames in the observation, in control steps ahead."""
    record_path: str | None = None
    """Folder for a rerun recording (``.rrd``) of every episode; ``None``: no recording."""
    sight_observation: bool = False
    """Observe the target's direction in the rifle's sight frame (``sight`` in the observation):
    the aim error a shooter sees through the sights, which a policy then need not derive from
    the joint angles."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Reward weights and sharpness."""

    @property
    def frame_skip(self) -> int:
        """Physics steps per control step."""
        return round(1.0 / (self.control_frequency_hz * TIMESTEP_S))

    @property
    def control_dt(self) -> float:
        """Duration of a control step, s."""
        return self.frame_skip * TIMESTEP_S


OPTIONS: dict[str, str] = {
    "avatar": "built-in name (santos, santos_a, santos_c, sophia), a .yaml path, an Avatar or a "
    "mapping of Avatar fields",
    "armor": "list of armor pieces of configs/armor.yaml (added to the avatar's)",
    "stock_length_m": "length of pull of the rifle, m (0.25..0.40)",
    "rifle_model": "'m4' or 'm16'",
    "target": "(x, y, z) in m, or {'low': (x, y, z), 'high': (x, y, z)} for a uniform box",
    "reference": "path of a reference .npz file (predyn.envs.reference)",
    "reference_init": f"one of {REFERENCE_INITS}: start at the reference's first frame, at a "
    "random frame of the task's duration, or of the duration and the hold",
    "reward_scales": f"mapping of term name to weight; terms: {', '.join(REWARD_TERMS)}",
    "control_frequency_hz": "a divisor of 500 Hz between 10 and 500 (e.g. 50, 100, 125, 250)",
    "actuation": f"one of {ACTUATIONS}",
    "pd_saturation_rad": "PD servo stiffness as the angle error at which a servo reaches its "
    "torque limit, rad (0.02..1; smaller is stiffer)",
    "reset_noise_rad": "noise on the initial joint angles, rad (>= 0)",
    "hold_s": "time the episode goes on after the task's duration, holding its end, s (0..10)",
    "record_path": "folder for rerun recordings of episodes",
    "sight_observation": "True to observe the target's direction in the rifle's sight frame",
}
"""Keyword arguments the environments take (besides ``render_mode``), with what is allowed."""

PD_SATURATION_RANGE_RAD = (0.02, 1.0)
"""Servo stiffnesses accepted (``pd_saturation_rad``): a servo reaching its torque limit between
about 1 and 57 degrees off its target."""

ALLOWED_FREQUENCIES_HZ = tuple(
    500.0 / n for n in range(1, 51) if abs(500.0 / n - round(500.0 / n)) < 1e-9
)
"""Control frequencies that are a whole number of 2 ms physics steps and a whole number of Hz."""


def episode_steps(task: TaskSpec, control_frequency_hz: float, hold_s: float = HOLD_S) -> int:
    """Control steps in an episode of ``task``: its duration plus ``hold_s``."""
    return math.ceil(round((task.duration_s + hold_s) * control_frequency_hz, 9))


def target_point(name: str, value: Any) -> tuple[float, float, float]:
    """Three finite numbers ``(x, y, z)`` (m), or :class:`InvalidEnvOption` naming ``name``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidEnvOption(f"{name}: {value!r} is not three numbers (x, y, z) in m") from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InvalidEnvOption(f"{name}: {value!r} is not three finite numbers (x, y, z) in m")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _target(value: Any) -> TargetDistribution | None:
    if value is None:
        return None
    if isinstance(value, TargetDistribution):
        return value
    if isinstance(value, Mapping):
        unknown = sorted(set(value) - {"low", "high"})
        if unknown or not {"low", "high"} <= set(value):
            raise InvalidEnvOption(
                f"target: a distribution needs exactly the keys 'low' and 'high', got "
                f"{sorted(value)}; allowed: {OPTIONS['target']}"
            )
        low, high = (
            target_point("target['low']", value["low"]),
            target_point("target['high']", value["high"]),
        )
        if any(lo > hi for lo, hi in zip(low, high, strict=True)):
            raise InvalidEnvOption(f"target: low {low} must not exceed high {high}")
        target = TargetDistribution(low, high)
    else:
        point = target_point("target", value)
        target = TargetDistribution(point, point)
    if min(np.hypot(target.low[0], target.low[1]), np.hypot(target.high[0], target.high[1])) < 1:
        raise InvalidEnvOption(
            f"target: {value!r} is within 1 m of the avatar (horizontally); aim at least 1 m away"
        )
    return target


def _avatar(value: Any, armor: Any) -> Avatar:
    try:
        if value is None:
            avatar = load_avatar("santos")
        elif isinstance(value, Avatar):
            avatar = value
        elif isinstance(value, str | Path):
            avatar = load_avatar(value)
        elif isinstance(value, Mapping):
            avatar = from_mapping(dict(value), source="avatar option")
        else:
            raise InvalidEnvOption(f"avatar: {value!r} is not allowed; give {OPTIONS['avatar']}")
        if armor is not None:
            if isinstance(armor, str):
                raise InvalidEnvOption(f"armor: give a list of piece names, not {armor!r}")
            pieces = tuple(dict.fromkeys((*avatar.armor, *armor)))
            avatar = avatar.replace(armor=pieces)
    except InvalidAvatar as err:
        name = "armor" if armor is not None and "armor" in str(err) else "avatar"
        raise InvalidEnvOption(f"{name}: {err}") from None
    return avatar


def _is_number(value: Any) -> bool:
    """An int or a float, not a bool (which Python counts as an int)."""
    return isinstance(value, int | float) and not isinstance(value, bool)


def _rifle(model: Any, stock_length_m: Any, attachment: int) -> Rifle:
    if stock_length_m is not None and not _is_number(stock_length_m):
        raise InvalidEnvOption(f"stock_length_m: {stock_length_m!r} is not a number in m")
    try:
        return Rifle(
            model=model or "m4",
            stock_length_m=None if stock_length_m is None else float(stock_length_m),
            attachment=attachment,  # type: ignore[arg-type]
        )
    except InvalidRifle as err:
        name = "rifle_model" if "model" in str(err) else "stock_length_m"
        raise InvalidEnvOption(f"{name}: {err}") from None


def _reward(scales: Any) -> RewardConfig:
    if scales is None:
        return RewardConfig()
    if not isinstance(scales, Mapping):
        raise InvalidEnvOption(f"reward_scales: {scales!r} is not a mapping of term to weight")
    unknown = sorted(set(scales) - set(REWARD_TERMS))
    if unknown:
        raise InvalidEnvOption(
            f"reward_scales: unknown terms {unknown}; terms: {', '.join(REWARD_TERMS)}"
        )
    merged = dict(DEFAULT_REWARD_SCALES)
    for name, weight in scales.items():
        if not _is_number(weight) or not math.isfinite(weight):
            raise InvalidEnvOption(f"reward_scales[{name!r}]: {weight!r} is not a finite number")
        merged[name] = float(weight)
    return RewardConfig(scales=MappingProxyType(merged))


def _frequency(value: Any) -> float:
    if not _is_number(value):
        raise InvalidEnvOption(f"control_frequency_hz: {value!r} is not a number")
    for allowed in ALLOWED_FREQUENCIES_HZ:
        if abs(float(value) - allowed) < 1e-9 and allowed >= 10.0:
            return allowed
    allowed_text = ", ".join(f"{f:g}" for f in ALLOWED_FREQUENCIES_HZ if f >= 10.0)
    raise InvalidEnvOption(
        f"control_frequency_hz: {value!r} Hz is not allowed; use a whole number of 2 ms physics "
        f"steps per decision: {allowed_text}"
    )


def make_env_config(task: TaskSpec, attachment: int = 1, **options: Any) -> EnvConfig:
    """Validate ``gym.make`` keyword arguments and build the :class:`EnvConfig`.

    Raises:
        InvalidEnvOption: an unknown option or a bad value, naming it and what is allowed.
    """
    unknown = sorted(set(options) - set(OPTIONS))
    if unknown:
        allowed = "; ".join(f"{k}: {v}" for k, v in OPTIONS.items())
        raise InvalidEnvOption(
            f"unknown option(s) {unknown} for the {task.name} environment; allowed: {allowed}"
        )
    reference = options.get("reference")
    if reference is not None:
        if not isinstance(reference, str | Path):
            raise InvalidEnvOption(f"reference: {reference!r} is not a path to a .npz file")
        if not Path(reference).exists():
            raise InvalidEnvOption(f"reference: file {reference} does not exist")
        reference = str(reference)
    reference_init = options.get("reference_init", "first")
    if reference_init not in REFERENCE_INITS:
        raise InvalidEnvOption(
            f"reference_init: {reference_init!r} is not allowed; use one of {REFERENCE_INITS}"
        )
    actuation = options.get("actuation", "pd")
    if actuation not in ACTUATIONS:
        raise InvalidEnvOption(f"actuation: {actuation!r} is not allowed; use one of {ACTUATIONS}")
    saturation = options.get("pd_saturation_rad", EnvConfig.pd_saturation_rad)
    if (
        not _is_number(saturation)
        or not PD_SATURATION_RANGE_RAD[0] <= saturation <= PD_SATURATION_RANGE_RAD[1]
    ):
        low, high = PD_SATURATION_RANGE_RAD
        raise InvalidEnvOption(
            f"pd_saturation_rad: {saturation!r} is not allowed; use {low} <= value <= {high} rad"
        )
    noise = options.get("reset_noise_rad", EnvConfig.reset_noise_rad)
    if not _is_number(noise) or not 0 <= noise < 1:
        raise InvalidEnvOption(f"reset_noise_rad: {noise!r} is not allowed; use 0 <= noise < 1 rad")
    hold = options.get("hold_s", HOLD_S)
    if not _is_number(hold) or not 0 <= hold <= 10:
        raise InvalidEnvOption(f"hold_s: {hold!r} is not allowed; use 0 <= hold_s <= 10 s")
    record = options.get("record_path")
    if record is not None and not isinstance(record, str | Path):
        raise InvalidEnvOption(f"record_path: {record!r} is not a folder path")
    sight = options.get("sight_observation", False)
    if not isinstance(sight, bool):
        raise InvalidEnvOption(f"sight_observation: {sight!r} is not allowed; use True or False")
    frequency = _frequency(options.get("control_frequency_hz", DEFAULT_CONTROL_FREQUENCY_HZ))
    return EnvConfig(
        avatar=_avatar(options.get("avatar"), options.get("armor")),
        rifle=_rifle(options.get("rifle_model"), options.get("stock_length_m"), attachment),
        target=_target(options.get("target")),
        reference=reference,
        reference_init=reference_init,
        control_frequency_hz=frequency,
        actuation=actuation,
        pd_saturation_rad=float(saturation),
        reset_noise_rad=float(noise),
        hold_s=float(hold),
        record_path=None if record is None else str(record),
        sight_observation=sight,
        reward=_reward(options.get("reward_scales")),
    )
