"""Typed, frozen configuration of a training run, and YAML overrides validated on load.

The defaults live in the dataclasses (one obvious place). A YAML file of ``configs/train/``
(``aim.yaml``, ``kneel.yaml``, ``prone.yaml``) or any other path only overrides them, with the
same nesting (``ppo:`` and ``bc:`` sections); :func:`load_train_config` checks every key and
value and raises :class:`InvalidTrainConfig` naming the bad key and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import yaml

from predyn.envs.env_config import (
    DEFAULT_CONTROL_FREQUENCY_HZ,
    HOLD_S,
    REWARD_TERMS,
    EnvConfig,
)
from predyn.envs.tasks import TASKS
from predyn.rl.aim_correction import AimCorrection
from predyn.rl.mpc import MPCConfig

TRAIN_CONFIG_FOLDER = "train"
"""Folder of ``predyn.configs`` that holds the named training configurations."""


class _ConfigLoader(yaml.SafeLoader):
    """PyYAML's safe loader, also reading exponent numbers without a dot (``1e-4``) as floats.

    YAML 1.1, which PyYAML implements, reads ``1e-4`` as a string; YAML 1.2 and the help's
    examples read it as a number.
    """


_ConfigLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?([0-9][0-9_]*(\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def load_yaml(text: str) -> Any:
    """A YAML document of a training option or file, exponent numbers as floats.

    Raises:
        yaml.YAMLError: ``text`` is not valid YAML.
    """
    return yaml.load(text, Loader=_ConfigLoader)


class InvalidTrainConfig(ValueError):
    """A training option is unknown or has a bad value; the message names it and what is allowed."""


@dataclass(frozen=True)
class PPOConfig:
    """Hyperparameters of stable-baselines3 PPO and of its policy network."""

    learning_rate: float = 3e-4
    """Adam step size of the policy and value networks."""
    learning_rate_end: float | None = None
    """The step size at the run's last step, reached linearly from ``learning_rate`` over the
    run's ``total_timesteps`` (``None``: constant), so that late updates move a policy less."""
    n_steps: int = 1024
    """Environment steps per environment between two updates (rollout length)."""
    batch_size: int = 256
    """Minibatch size of the PPO epochs."""
    n_epochs: int = 10
    """Passes over each rollout."""
    gamma: float = 0.99
    """Discount factor per control step."""
    gae_lambda: float = 0.95
    """Generalised advantage estimation parameter."""
    clip_range: float = 0.2
    """PPO ratio clipping."""
    ent_coef: float = 0.0
    """Entropy bonus weight."""
    vf_coef: float = 0.5
    """Value-loss weight."""
    max_grad_norm: float = 0.5
    """Gradient-norm clipping."""
    target_kl: float | None = None
    """Stop an update's epochs early when the KL divergence exceeds this (``None``: never)."""
    net_arch: tuple[int, ...] = (128, 128)
    """Hidden layer widths of the policy and of the value network (separate MLPs)."""
    activation: Literal["tanh", "relu"] = "tanh"
    """Activation of the hidden layers."""
    log_std_init: float = -2.0
    """Initial log standard deviation of the Gaussian actions (actions are in [-1, 1] over a
    joint's range, so 0.14 moves a servo's target by 7% of the range)."""
    critic_warmup_steps: int = 0
    """Environment steps at the start of a run in which only the value network learns: the
    policy (from behaviour cloning or ``init_policy``) is held while the critic, new or not
    fitted to this run's rewards, learns to score it, so the first policy updates follow
    advantages of a trained critic instead of noise."""
    initial_action: Literal["reference", "zero"] = "reference"
    """Initial mean action: the mean reference action (the servo targets that hold the
    reference; without one, the standing posture), or 0 (mid-range targets)."""


@dataclass(frozen=True)
class BCConfig:
    """Behaviour cloning of the policy mean on an expert's (observation, action) pairs."""

    episodes: int = 0
    """Episodes the expert plays to collect pairs (and, with ``rounds``, episodes of each
    DAgger round); 0 switches cloning off."""
    expert: Literal["reference", "mpc", "aim"] = "reference"
    """Whose actions label the states: ``reference``, the reference's own actions at each
    step (the solver's feed-forward, blind to the state); ``mpc``, the sampling MPC's
    (:mod:`predyn.rl.mpc`, options ``mpc``), planned on the simulator from each state: about
    0.3-1 s per step on the kneel, so tens of episodes, not hundreds; ``aim``, the policy's
    own actions with its terminal aim correction (:class:`~predyn.rl.cloning.AimExpert`,
    :mod:`predyn.rl.aim_correction`), starting from ``init_policy``: each round teaches the
    last fit the correction it still needed, so that the network aims without one (about
    0.5 s an episode on the kneel)."""
    rounds: int = 0
    """DAgger rounds after the first fit (``expert: mpc`` or ``aim``): each plays ``episodes``
    episodes in which the policy acts at a share ``1 - expert_share`` of the steps, the expert
    labels every state, and the policy is fitted again to all pairs so far."""
    expert_share: float = 0.5
    """In DAgger rounds, the share of steps at which the expert's action is played instead of
    the policy's (0: the policy alone drives; the expert still labels every state)."""
    mpc: MPCConfig = field(default_factory=lambda: MPCConfig(temperature=0.2))
    """The MPC expert's options (``bc.mpc.samples``, ``bc.mpc.temperature``...): by default
    32 samples and the cost-weighted mean at temperature 0.2, which follows every kneel
    reference where the best sample does not."""
    aim: AimCorrection = field(default_factory=AimCorrection)
    """The aim expert's correction (``bc.aim.knots_s``, ``bc.aim.hold_weight``...): by default
    one constant offset from 0.3 s before the task's end, as ``predyn eval --aim-correction``."""
    action_noise: float = 0.05
    """Noise on the played (not the labelled) actions, so the pairs cover states near the
    expert's path, in normalised action units."""
    epochs: int = 30
    """Passes over the collected pairs."""
    learning_rate: float = 1e-3
    """Adam step size of the cloning."""
    schedule: Literal["constant", "cosine"] = "constant"
    """The cloning's step size over each fit: ``constant``, or ``cosine``, falling to 0 along
    half a cosine, so that a fit does not end on the noise of its last minibatches (on the
    kneel, the policy alone completes 11-26 of 27 checked episodes after constant-step fits to
    the same pairs, 24-25 after cosine ones; docs/policies.md)."""
    batch_size: int = 256
    """Minibatch size of the cloning."""
    corrected_weight: float = 1.0
    """With ``expert: aim``, the weight in the fit of the pairs whose label is corrected (from
    the correction's start to the task's end, about a tenth of the kneel's pairs; the others
    are the policy's own actions and weigh 1)."""
    check_noisy_starts: int | None = None
    """After each fit, play the policy on every training reference from its first frame and
    from this many noisy starts (the environments' start noise, seeds 1..N), as ``predyn eval
    --noisy-starts N`` does, and report how many episodes complete. ``None``: no check."""
    keep: Literal["last", "best"] = "last"
    """The policy the cloning hands on (to PPO, or as the run's policy): the last round's, or
    the round's whose check completed the most episodes (among equals, the one whose episodes
    went more steps in all, then the lower mean joint error: where none completes, the round
    that went furthest; with ``expert: aim``, the lowest aim error among the rounds that
    completed 95 % of the checked episodes). The rounds go on from the last fit either way.
    ``best`` needs ``check_noisy_starts``."""
    refits: int = 0
    """After the last round, fit the policy this many times more to all the rounds' pairs,
    each from a fresh draw of the actor's weights (seeds ``seed + 1000 + i``), and check each
    fit as the rounds' are; ``keep: best`` then picks among the rounds' fits and these. On the
    kneel's 13,052 pairs of eight rounds, twelve refits completed 0 to 26 of the 27 checked
    episodes, six of them none: where one fit's outcome is that much a draw, several draws
    and the check choose (docs/policies.md). Needs ``keep: best``. The rounds' pairs do not
    depend on it, so a rerun with more refits reads them."""


@dataclass(frozen=True)
class TrainConfig:
    """One PPO training run: what to imitate, the environment options, budget and seeds."""

    task: str = "aim"
    """Task name: aim, kneel or prone."""
    references: tuple[str, ...] = ()
    """Reference ``.npz`` files or dataset folders (``predyn dataset``) to imitate; each episode
    draws one. Empty: no imitation (the task's rewards alone)."""
    include_unconverged: bool = False
    """Also imitate references whose solve did not converge (the kneel solver's last iterate,
    for development)."""
    observe_reference: bool = False
    """Show the reference's next poses to the policy. Off by default: the policy then sees the
    target and the avatar only, so it runs on new targets without a solver."""
    reference_state_init: bool = True
    """Start episodes at a random frame of the reference (else at its first frame)."""
    reference_init_hold: bool = False
    """With ``reference_state_init``, draw the start over the hold after the task's duration
    as well (``reference_init="random_with_hold"``): the held end is then trained from its
    start, not only by the episodes that reach it."""
    target_low: tuple[float, float, float] | None = None
    """Without references: lower corner of the box targets are drawn from, m (with
    ``target_high``); ``None``: the task's default target."""
    target_high: tuple[float, float, float] | None = None
    """Without references: upper corner of the target box, m."""
    target_jitter_m: tuple[float, float, float] | None = None
    """With references: each reference is also a second scenario, whose target is drawn at
    each reset uniformly within this far of the reference's along each world axis, m, so
    that half the episodes aim elsewhere. The reference (its motion, its actions and the
    tracking) stays as solved, as on a held-out target, which runs on the nearest training
    reference's actions; on a grid of references, half the grid's spacing covers the box
    between them. ``None``: the references' own targets only."""
    avatars: tuple[str, ...] = ("santos",)
    """Without references: avatars (built-in names or YAML paths) drawn at each reset. With
    references the avatar is each reference's."""
    control_frequency_hz: float = DEFAULT_CONTROL_FREQUENCY_HZ
    """Policy decisions per second (a divisor of 500 Hz)."""
    reset_noise_rad: float = EnvConfig.reset_noise_rad
    """Uniform noise on the initial joint angles, rad."""
    pd_saturation_rad: float = EnvConfig.pd_saturation_rad
    """PD servo stiffness (the environments' ``pd_saturation_rad``): the angle error at which a
    servo reaches its torque limit, rad; smaller is stiffer."""
    hold_s: float = HOLD_S
    """Time an episode goes on after the task's duration, holding the reference's end, s (the
    environments' ``hold_s``; evaluation runs the policy's episodes as long)."""
    reward_scales: Mapping[str, float] | None = None
    """Reward weights that replace the environment's defaults, by term name."""
    residual_rad: float = 0.0
    """0: the action sets the servo targets over the joints' ranges. Above 0: the action
    corrects the servo targets of the reference's own actions (the solver's feed-forward,
    :func:`~predyn.rl.scenarios.reference_actions`) by at most this many radians, so the zero
    action replays the reference (:class:`~predyn.rl.scenarios.ReferenceResidual`). Needs
    references, and a reference to run on."""
    sight_observation: bool = False
    """Show the policy the target's direction in the rifle's sight frame (the environments'
    ``sight_observation``): aim feedback it need not derive from the joint angles."""
    total_timesteps: int = 200_000
    """Environment steps of the whole run (a resumed run continues to this count); 0: no PPO,
    the policy is the behaviour-cloned one."""
    n_envs: int = 1
    """Environments stepped in one process (DummyVecEnv)."""
    seed: int = 0
    """Seed of the environments, the networks and the sampling."""
    checkpoint_every: int = 20_000
    """Environment steps between two checkpoints."""
    normalizer_steps: int = 300
    """Steps of a reference (or holding) rollout from which the observation normaliser of the
    policy is computed."""
    torch_threads: int = 1
    """Threads of torch (small MLPs on a shared 2-core machine: 1)."""
    init_policy: str | None = None
    """A trained ``policy.zip`` to start from (fine-tuning: its networks and observation
    normaliser, the action noise reset to ``ppo.log_std_init``; no behaviour cloning but with
    ``bc.expert: aim``, which corrects this policy's own actions). It must
    have been trained on the same task's observations and ``ppo.net_arch``. ``None``: new
    networks."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO hyperparameters."""
    bc: BCConfig = field(default_factory=BCConfig)
    """Behaviour-cloning warm start."""


def _type_name(hint: Any) -> str:
    origin = get_origin(hint)
    if origin is Literal:
        return " or ".join(repr(a) for a in get_args(hint))
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(hint))
    if origin is tuple:
        args = get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_type_name(args[0])}"
        return f"a list of {len(args)} {_type_name(args[0])}"
    if origin is not None and issubclass(origin, Mapping):
        return "a mapping"
    if hint is type(None):
        return "null"
    return getattr(hint, "__name__", str(hint))


def _coerce(name: str, value: Any, hint: Any) -> Any:
    """``value`` converted to ``hint`` or :class:`InvalidTrainConfig` naming ``name``."""
    origin = get_origin(hint)
    bad = InvalidTrainConfig(f"{name}: {value!r} is not allowed; expected {_type_name(hint)}")
    if origin in (Union, types.UnionType):
        for option in get_args(hint):
            try:
                return _coerce(name, value, option)
            except InvalidTrainConfig:
                continue
        raise bad
    if hint is type(None):
        if value is None:
            return None
        raise bad
    if origin is Literal:
        if value in get_args(hint):
            return value
        raise bad
    if origin is tuple:
        if isinstance(value, str) or not isinstance(value, list | tuple):
            raise bad
        args = get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{name}[{i}]", v, args[0]) for i, v in enumerate(value))
        if len(value) != len(args):
            raise bad
        pairs = zip(value, args, strict=True)
        return tuple(_coerce(f"{name}[{i}]", v, a) for i, (v, a) in enumerate(pairs))
    if origin is not None and issubclass(origin, Mapping):
        if not isinstance(value, Mapping):
            raise bad
        return {str(k): _coerce(f"{name}[{k!r}]", v, get_args(hint)[1]) for k, v in value.items()}
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise bad
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise bad
    if hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        raise bad
    if hint is str:
        if isinstance(value, str):
            return value
        raise bad
    raise bad


def _apply(cls: type, base: Any, overrides: Mapping[str, Any], prefix: str) -> Any:
    hints = get_type_hints(cls)
    allowed = [f.name for f in fields(cls)]
    changes: dict[str, Any] = {}
    for key, value in overrides.items():
        name = f"{prefix}{key}"
        if key not in allowed:
            raise InvalidTrainConfig(
                f"{name}: unknown key; allowed keys{' of ' + prefix[:-1] if prefix else ''}: "
                f"{', '.join(allowed)}"
            )
        hint = hints[key]
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            if not isinstance(value, Mapping):
                keys = ", ".join(f.name for f in fields(hint))
                raise InvalidTrainConfig(f"{name}: expected a mapping with keys among {keys}")
            changes[key] = _apply(hint, getattr(base, key), value, f"{name}.")
        else:
            coerced = _coerce(name, value, hint)
            current = getattr(base, key)
            if isinstance(coerced, Mapping) and isinstance(current, Mapping):
                # A mapping given again (reward_scales.aim=2) changes or adds entries.
                coerced = {**current, **coerced}
            changes[key] = coerced
    try:
        return dataclasses.replace(base, **changes)
    except ValueError as err:  # a dataclass that checks its own fields (MPCConfig)
        raise InvalidTrainConfig(f"{prefix}{err}") from None


def _check(config: TrainConfig) -> TrainConfig:
    if config.task not in TASKS:
        raise InvalidTrainConfig(f"task: {config.task!r} is not allowed; tasks: {', '.join(TASKS)}")
    if (config.target_low is None) != (config.target_high is None):
        raise InvalidTrainConfig("target_low, target_high: give both corners of the box or none")
    if (
        config.target_low is not None
        and config.target_high is not None
        and any(lo > hi for lo, hi in zip(config.target_low, config.target_high, strict=True))
    ):
        raise InvalidTrainConfig(
            f"target_low: {config.target_low} must not exceed target_high {config.target_high}"
        )
    if config.reward_scales is not None:
        unknown = sorted(set(config.reward_scales) - set(REWARD_TERMS))
        if unknown:
            raise InvalidTrainConfig(
                f"reward_scales: unknown terms {unknown}; terms: {', '.join(REWARD_TERMS)}"
            )
    positive = {
        "n_envs": config.n_envs,
        "checkpoint_every": config.checkpoint_every,
        "torch_threads": config.torch_threads,
        "ppo.n_steps": config.ppo.n_steps,
        "ppo.batch_size": config.ppo.batch_size,
        "ppo.n_epochs": config.ppo.n_epochs,
        "bc.epochs": config.bc.epochs,
        "bc.batch_size": config.bc.batch_size,
    }
    for name, value in positive.items():
        if value < 1:
            raise InvalidTrainConfig(f"{name}: {value} is not allowed; use a whole number >= 1")
    whole = (
        config.total_timesteps, config.bc.episodes, config.normalizer_steps,
        config.ppo.critic_warmup_steps,
    )
    if min(whole) < 0:
        raise InvalidTrainConfig(
            "total_timesteps, bc.episodes, normalizer_steps, ppo.critic_warmup_steps: use a "
            "whole number >= 0"
        )
    bc = config.bc
    if bc.rounds < 0:
        raise InvalidTrainConfig(f"bc.rounds: {bc.rounds} is not allowed; use a whole number >= 0")
    if bc.rounds > 0 and bc.expert == "reference":
        raise InvalidTrainConfig(
            "bc.rounds: DAgger needs an expert that answers at the states the policy visits; "
            "the reference's actions do not look at the state (set bc.expert: mpc or aim)"
        )
    if bc.expert == "aim" and config.init_policy is None:
        raise InvalidTrainConfig(
            "bc.expert: aim corrects a trained policy's own actions; give init_policy"
        )
    if bc.expert == "aim" and not TASKS[config.task].aim:
        raise InvalidTrainConfig(f"bc.expert: aim: task {config.task!r} has no aim")
    if bc.expert == "aim" and config.reference_state_init:
        raise InvalidTrainConfig(
            "bc.expert: aim solves the correction before the task's end of episodes that start "
            "at the first frame; set reference_state_init: false"
        )
    if config.target_jitter_m is not None:
        if not config.references:
            raise InvalidTrainConfig(
                "target_jitter_m: moves the references' targets; give references (without "
                "them, target_low and target_high give the box)"
            )
        if not all(j >= 0.0 and math.isfinite(j) for j in config.target_jitter_m):
            raise InvalidTrainConfig(
                f"target_jitter_m: {config.target_jitter_m} is not allowed; use distances >= 0 m"
            )
    if not (bc.corrected_weight > 0.0 and math.isfinite(bc.corrected_weight)):
        raise InvalidTrainConfig(
            f"bc.corrected_weight: {bc.corrected_weight} is not allowed; use a weight > 0"
        )
    if bc.corrected_weight != 1.0 and bc.expert != "aim":
        raise InvalidTrainConfig(
            "bc.corrected_weight: only bc.expert: aim corrects its labels; set bc.expert: aim"
        )
    if not 0.0 <= bc.expert_share <= 1.0:
        raise InvalidTrainConfig(
            f"bc.expert_share: {bc.expert_share} is not allowed; use a share in [0, 1]"
        )
    if bc.check_noisy_starts is not None and bc.check_noisy_starts < 0:
        raise InvalidTrainConfig(
            f"bc.check_noisy_starts: {bc.check_noisy_starts} is not allowed; use a whole "
            "number >= 0"
        )
    if bc.keep == "best" and bc.check_noisy_starts is None:
        raise InvalidTrainConfig(
            "bc.keep: best picks the round whose check completes most; set bc.check_noisy_starts"
        )
    if bc.refits < 0:
        raise InvalidTrainConfig(
            f"bc.refits: {bc.refits} is not allowed; use a whole number >= 0"
        )
    if bc.refits and bc.keep != "best":
        raise InvalidTrainConfig(
            "bc.refits: the refits are chosen among by their checks; set bc.keep: best"
        )
    if bc.check_noisy_starts is not None and not config.references:
        raise InvalidTrainConfig(
            "bc.check_noisy_starts: the check plays the training references; give references"
        )
    if bc.expert == "mpc" and not config.references:
        raise InvalidTrainConfig(
            "bc.expert: the MPC corrects the reference's own actions; give references"
        )
    rates = {"ppo.learning_rate": config.ppo.learning_rate}
    if config.ppo.learning_rate_end is not None:
        rates["ppo.learning_rate_end"] = config.ppo.learning_rate_end
    for name, rate in rates.items():
        if not (rate >= 0.0 and math.isfinite(rate)):
            raise InvalidTrainConfig(f"{name}: {rate} is not allowed; use a step size >= 0")
    if not config.ppo.net_arch or min(config.ppo.net_arch) < 1:
        raise InvalidTrainConfig("ppo.net_arch: give one or more layer widths >= 1")
    if not config.avatars:
        raise InvalidTrainConfig("avatars: give at least one avatar")
    if config.residual_rad < 0.0 or not math.isfinite(config.residual_rad):
        raise InvalidTrainConfig(
            f"residual_rad: {config.residual_rad} is not allowed; use 0 (off) or a value > 0 rad"
        )
    if config.residual_rad > 0.0 and not config.references:
        raise InvalidTrainConfig(
            "residual_rad: corrections of the reference's actions need references to imitate"
        )
    if config.init_policy is not None and not Path(config.init_policy).is_file():
        raise InvalidTrainConfig(f"init_policy: {config.init_policy} is not a policy file")
    return config


def train_config_path(name: str) -> Path:
    """The YAML file of a named configuration of ``configs/train`` (or ``name`` as a path)."""
    path = Path(name)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.exists():
            raise InvalidTrainConfig(f"config: file {path} does not exist")
        return path
    folder = resources.files("predyn.configs").joinpath(TRAIN_CONFIG_FOLDER)
    candidate = folder.joinpath(f"{name}.yaml")
    if not candidate.is_file():
        names = sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml"))
        raise InvalidTrainConfig(
            f"config: no training configuration {name!r}; named ones: {', '.join(names)}, "
            "or give a path to a .yaml file"
        )
    return Path(str(candidate))


def load_train_config(
    source: str | Path | None = None, overrides: Mapping[str, Any] | None = None
) -> TrainConfig:
    """The defaults, overridden by a YAML file and then by ``overrides``.

    ``source`` is a path or a name of ``configs/train``; ``overrides`` holds nested mappings or
    dotted keys such as ``"ppo.learning_rate"``. An override of a mapping option changes or adds
    entries of the file's (``"reward_scales.aim": 2.0`` keeps the other weights).

    Raises:
        InvalidTrainConfig: an unknown key or a bad value, naming it and what is allowed.
    """
    config = TrainConfig()
    if source is not None:
        path = train_config_path(str(source))
        try:
            data = load_yaml(path.read_text()) or {}
        except yaml.YAMLError as err:
            raise InvalidTrainConfig(f"config: {path} is not valid YAML: {err}") from None
        if not isinstance(data, Mapping):
            raise InvalidTrainConfig(f"config: {path} must hold a mapping of option to value")
        config = _apply(TrainConfig, config, data, "")
    if overrides:
        config = _apply(TrainConfig, config, nest(overrides), "")
    return _check(config)


def nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``{"ppo.learning_rate": 1e-3}`` as ``{"ppo": {"learning_rate": 1e-3}}``.

    Keys into the same section merge at every depth (``bc.mpc.samples`` and
    ``bc.mpc.threads`` both reach ``bc.mpc``).
    """
    out: dict[str, Any] = {}
    for key, value in flat.items():
        head, _, rest = key.partition(".")
        if rest:
            section = nest({rest: value})
        elif isinstance(value, Mapping):
            section = nest(value)
        else:
            if isinstance(out.get(head), dict):
                raise InvalidTrainConfig(f"{head}: given both as a value and as a section")
            out[head] = value
            continue
        inner = out.setdefault(head, {})
        if not isinstance(inner, dict):
            raise InvalidTrainConfig(f"{head}: given both as a value and as a section")
        _merge(inner, section, head)
    return out


def _merge(into: dict[str, Any], section: Mapping[str, Any], prefix: str) -> None:
    """Merge the nested ``section`` into ``into`` (both ``nest``'s), entry by entry."""
    for key, value in section.items():
        here = into.get(key)
        if isinstance(value, dict) and isinstance(here, dict):
            _merge(here, value, f"{prefix}.{key}")
        elif isinstance(value, dict) != isinstance(here, dict) and key in into:
            raise InvalidTrainConfig(f"{prefix}.{key}: given both as a value and as a section")
        else:
            into[key] = value


def to_dict(config: TrainConfig) -> dict[str, Any]:
    """The configuration as plain YAML-ready data (tuples as lists)."""

    def plain(value: Any) -> Any:
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        if isinstance(value, Mapping):
            return {k: plain(v) for k, v in value.items()}
        return value

    return {k: plain(v) for k, v in dataclasses.asdict(config).items()}
