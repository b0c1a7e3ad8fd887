"""The ``dataset``, ``train`` and ``eval`` subcommands of the ``predyn`` tool.

:func:`add_subcommands` adds them to the tool's parser; each command function returns the
exit code: 0 on success, 2 on bad input (with a message naming the option and what is
allowed), 3 when a dataset finished without any converged solve.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import yaml

from predyn.envs.tasks import TASKS

TRAINABLE_TASKS = tuple(TASKS)
DATASET_TASKS = ("aim", "kneel")
"""Tasks with a solver (prone has none yet)."""
BOX_HALF_SIZE_M = (2.0, 3.0, 0.3)
"""Default half size of the target box around a task's default target (x, y, z), m."""


def _error(command: str, err: Exception) -> int:
    print(f"predyn {command}: error: {err}", file=sys.stderr)
    return 2


def _whole_number(value: str, least: int) -> int:
    try:
        number = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a whole number") from None
    if number < least:
        raise argparse.ArgumentTypeError(f"{value} is not allowed; use a whole number >= {least}")
    return number


def positive_int(value: str) -> int:
    """An argparse type: a whole number of at least 1, else a message saying so."""
    return _whole_number(value, 1)


def nonnegative_int(value: str) -> int:
    """An argparse type: a whole number of at least 0, else a message saying so."""
    return _whole_number(value, 0)


def _finite_number(value: str, positive: bool) -> float:
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    if not (math.isfinite(number) and (number > 0.0 if positive else number >= 0.0)):
        bound = "> 0" if positive else ">= 0"
        raise argparse.ArgumentTypeError(f"{value} is not allowed; use a number {bound}")
    return number


def nonnegative_float(value: str) -> float:
    """An argparse type: a finite number of at least 0, else a message saying so."""
    return _finite_number(value, positive=False)


def share(value: str) -> float:
    """An argparse type: a number from 0 up to (not including) 1, else a message saying so."""
    number = _finite_number(value, positive=False)
    if number >= 1.0:
        raise argparse.ArgumentTypeError(f"{value} is not allowed; use a number from 0 below 1")
    return number


def positive_float(value: str) -> float:
    """An argparse type: a finite number above 0, else a message saying so."""
    return _finite_number(value, positive=True)


def _setting(value: str) -> tuple[str, Any]:
    key, sep, text = value.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(
            f"{value!r} is not KEY=VALUE (e.g. ppo.learning_rate=1e-4)"
        )
    from predyn.rl.config import load_yaml

    try:
        return key, load_yaml(text)
    except yaml.YAMLError:
        raise argparse.ArgumentTypeError(f"{value!r}: the value is not valid YAML") from None


# --------------------------------------------------------------------------- commands
def interval_contact_refused(command: str, args: argparse.Namespace) -> bool:
    """Whether ``--interval-contact`` came without interval points (said on stderr)."""
    if args.interval_contact and not args.interval_points:
        print(
            f"predyn {command}: error: --interval-contact needs --interval-points 1 or more",
            file=sys.stderr,
        )
        return True
    return False


def dataset_solver_options(args: argparse.Namespace) -> dict[str, Any]:
    """The solver options ``predyn dataset`` was given (those left out keep their defaults)."""
    flags = {
        "n_nodes": args.nodes,
        "n_control": args.control,
        "hessian_threads": args.hessian_threads,
        "interval_points": args.interval_points,
        "interval_contact": args.interval_contact or None,
        "ground_shapes": args.ground_shapes or None,
        "swing_clearance_m": args.swing_clearance,
        "mu": args.mu,
        "cop_margin": args.cop_margin,
        "torque_margin": args.torque_margin,
    }
    options: dict[str, Any] = {"max_iter": args.max_iter}
    options.update({name: value for name, value in flags.items() if value is not None})
    return options


def _cmd_dataset(args: argparse.Namespace) -> int:
    from predyn.rl.dataset import InvalidDataset, build_dataset, plan_samples

    if interval_contact_refused("dataset", args):
        return 2
    task = TASKS[args.task]
    centre = task.default_target
    low = args.low or [c - h for c, h in zip(centre, BOX_HALF_SIZE_M, strict=True)]
    high = args.high or [c + h for c, h in zip(centre, BOX_HALF_SIZE_M, strict=True)]
    grid = args.grid if args.grid is not None or args.samples is not None else [3, 3, 1]
    options = dataset_solver_options(args)
    try:
        plan = plan_samples(low, high, grid, args.samples, args.avatars, args.seed)
        result = build_dataset(
            args.out,
            args.task,
            plan,
            options,
            args.address,
            progress=print,
            warm_from=args.warm_from or (),
            guess=args.guess,
        )
    except InvalidDataset as err:
        return _error("dataset", err)
    if result.converged == 0:
        print(
            f"predyn dataset: error: no sample converged; the last iterates are in {args.out} "
            "(train with include_unconverged: true to use them)",
            file=sys.stderr,
        )
        return 3
    return 0


def _cmd_warm_starts(args: argparse.Namespace) -> int:
    from predyn.rl.dataset import InvalidDataset, copy_warm_starts

    try:
        copied = copy_warm_starts(args.dataset, args.out)
    except InvalidDataset as err:
        return _error("warm-starts", err)
    print(
        f"{copied} solution(s) of {args.dataset} in {args.out}; predyn dataset with the "
        f"dataset's plan and --warm-from {args.out} solves each from its own optimum"
    )
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from predyn.envs.env_config import InvalidEnvOption
    from predyn.envs.human.avatar import InvalidAvatar
    from predyn.rl.config import InvalidTrainConfig, load_train_config
    from predyn.rl.dataset import InvalidDataset
    from predyn.rl.train import train

    overrides: dict[str, Any] = dict(args.set or [])
    overrides["task"] = args.task
    for key, value in (
        ("references", args.references),
        ("total_timesteps", args.timesteps),
        ("seed", args.seed),
        ("bc.episodes", args.bc_episodes),
        ("bc.expert", args.bc_expert),
        ("bc.rounds", args.bc_rounds),
        ("n_envs", args.envs),
    ):
        if value is not None:
            overrides[key] = value
    try:
        source = args.config
        if source is None:
            from predyn.rl.config import train_config_path

            try:
                train_config_path(args.task)
                source = args.task
            except InvalidTrainConfig:
                source = None
        config = load_train_config(source, overrides)
        if config.task != args.task:
            raise InvalidTrainConfig(f"task: the config is for {config.task!r}, not {args.task!r}")
        out = Path(args.out or f"results/train/{args.task}")
        train(config, out, progress=print, resume=not args.fresh)
    except (InvalidTrainConfig, InvalidDataset, InvalidEnvOption, InvalidAvatar) as err:
        return _error("train", err)
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from predyn.envs.env_config import InvalidEnvOption
    from predyn.rl.aim_correction import HOLDING_AIM, AimCorrection
    from predyn.rl.config import InvalidTrainConfig
    from predyn.rl.dataset import InvalidDataset
    from predyn.rl.evaluate import InvalidEvaluation, evaluate
    from predyn.rl.train import load_policy

    try:
        correction = None
        given: dict[str, Any] = dict(HOLDING_AIM) if args.aim_hold else {}
        lead = {"lead_s": args.aim_lead, "iterations": args.aim_iterations}
        given = {**given, **{k: v for k, v in lead.items() if v is not None}}
        if given and not args.aim_correction:
            raise InvalidEvaluation(
                "--aim-lead, --aim-iterations and --aim-hold go with --aim-correction"
            )
        if args.aim_correction:
            try:
                correction = AimCorrection(**given)
            except ValueError as err:
                raise InvalidEvaluation(f"aim correction: {err}") from err
        _, meta = load_policy(args.policy)
        if meta.get("task") != args.task:
            raise InvalidEvaluation(
                f"policy: {args.policy} was trained for {meta.get('task')!r}, not {args.task!r}"
            )
        out = Path(args.out or f"results/eval/{args.task}")
        evaluate(
            args.policy,
            args.references,
            out,
            start=args.start,
            include_unconverged=args.include_unconverged,
            record=not args.no_record,
            progress=print,
            noisy_starts=args.noisy_starts,
            start_noise_rad=args.start_noise,
            aim_correction=correction,
        )
    except (InvalidEvaluation, InvalidTrainConfig, InvalidDataset, InvalidEnvOption) as err:
        return _error("eval", err)
    return 0


# ----------------------------------------------------------------------------- parser
def add_subcommands(subparsers: Any) -> None:
    """Add ``dataset``, ``train`` and ``eval`` to the ``predyn`` tool's subparsers."""
    p = subparsers.add_parser(
        "dataset",
        help="solve a grid or random sample of targets: a reference dataset",
        description="Solve the task for a grid or a random sample of targets (and avatars), "
        "each warm-started from its nearest solved neighbour, into a folder with a manifest. "
        "Rerunning the same command resumes: finished samples are skipped, an interrupted "
        "one is redone. Runs here, or on a Ray cluster with --address.",
    )
    p.add_argument("task", choices=DATASET_TASKS, help="task with a solver")
    p.add_argument("--out", required=True, help="dataset folder (created, or resumed)")
    which = p.add_mutually_exclusive_group()
    which.add_argument(
        "--grid",
        nargs=3,
        type=positive_int,
        metavar=("NX", "NY", "NZ"),
        help="targets on a grid of the box, points per axis (default: 3 3 1)",
    )
    which.add_argument("--samples", type=positive_int, help="random targets in the box")
    p.add_argument("--low", nargs=3, type=float, metavar=("X", "Y", "Z"), help="box corner, m")
    p.add_argument(
        "--high",
        nargs=3,
        type=float,
        metavar=("X", "Y", "Z"),
        help="opposite box corner, m (default box: the task's target +-(2, 3, 0.3) m)",
    )
    p.add_argument(
        "--avatars",
        nargs="+",
        default=["santos"],
        metavar="AVATAR",
        help="avatars (built-in names or YAML paths): every grid target for each, or one "
        "drawn per random target (default: santos)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the random sample")
    p.add_argument("--nodes", type=positive_int, help="time nodes (default: the task's)")
    p.add_argument(
        "--control", type=positive_int, help="B-spline control points (default: the task's)"
    )
    p.add_argument(
        "--warm-from",
        nargs="+",
        metavar="DATASET",
        help="other datasets of this task and solver options whose solved samples warm-start "
        "this one's too (e.g. a held-out set from the training grid: no cold solve)",
    )
    p.add_argument(
        "--guess",
        metavar="DIR",
        help="start the cold samples from an earlier solve's motion and wrenches: the "
        "solution.npz in DIR (predyn solve --out DIR) of this task on the same grid, under "
        "other options (e.g. without --interval-points: a cheaper solve, and a better start "
        "for one with them); default: inverse-kinematics postures",
    )
    p.add_argument(
        "--interval-points",
        type=nonnegative_int,
        metavar="N",
        help="times between two nodes where the base's equilibrium, the torque limits and the "
        "ground hold too (default: 0)",
    )
    p.add_argument(
        "--interval-contact",
        action="store_true",
        help="at the interval points, the areas down at both nodes stay down too (needs "
        "--interval-points)",
    )
    p.add_argument(
        "--ground-shapes",
        action="store_true",
        help="every collision shape stays above the ground; those an area down carries may "
        "reach 10 mm into it",
    )
    p.add_argument(
        "--swing-clearance",
        type=nonnegative_float,
        metavar="M",
        help="least height of a lifted contact site (a stepping foot's corners), m (default: 0)",
    )
    p.add_argument(
        "--mu",
        type=positive_float,
        metavar="MU",
        help="the solver's ground friction coefficient (default: 0.8, the simulator's; a "
        "smaller one leaves the references a margin against slipping)",
    )
    p.add_argument(
        "--cop-margin",
        type=share,
        metavar="S",
        help="share of every contact area's length and width kept clear of its centre of "
        "pressure (default: 0)",
    )
    p.add_argument(
        "--torque-margin",
        type=share,
        metavar="S",
        help="share of every joint's torque limit kept clear at the nodes and interval points "
        "(default: 0)",
    )
    p.add_argument("--max-iter", type=positive_int, default=1500, help="IPOPT iteration limit")
    p.add_argument(
        "--hessian-threads",
        type=positive_int,
        metavar="N",
        help="threads per solve evaluating the exact Hessian (default 1; on Ray each solve "
        "asks for this many CPUs)",
    )
    p.add_argument(
        "--address",
        default=None,
        help="run the solves as Ray tasks: a Ray cluster address (auto, ray://host:10001) or "
        "'local' to start Ray on this machine (default: no Ray, one solve at a time here)",
    )
    p.set_defaults(func=_cmd_dataset)

    p = subparsers.add_parser(
        "warm-starts",
        help="copy a dataset's solutions without its motions, to solve it again from them",
        description="Copy a dataset's manifest and its converged samples' reports and "
        "solutions (the decision vectors and multipliers; not the motions, about a seventh of "
        "the space) to a new folder. predyn dataset with the same plan and --warm-from that "
        "folder starts each sample at its own optimum, so it solves the same references "
        "again where a cold solve might end at another local optimum.",
    )
    p.add_argument("dataset", help="dataset folder (predyn dataset's --out)")
    p.add_argument("--out", required=True, help="new folder for the copy")
    p.set_defaults(func=_cmd_warm_starts)

    p = subparsers.add_parser(
        "train",
        help="train a PPO policy that imitates solver references",
        description="Train a PPO policy (stable-baselines3) on the task's environment, "
        "imitating references (files or dataset folders), optionally warm-started by "
        "behaviour cloning. Options come from configs/train/TASK.yaml (or --config), then "
        "the flags below and --set. Writes checkpoints, TensorBoard logs (OUT/tb), "
        "episodes.csv and policy.zip + policy.json; rerunning resumes from the last "
        "checkpoint.",
    )
    p.add_argument("task", choices=TRAINABLE_TASKS, help="task")
    p.add_argument("--config", help="training config: a name of configs/train or a .yaml path")
    p.add_argument(
        "--references",
        nargs="+",
        metavar="PATH",
        help="reference .npz files, solve output folders or dataset folders",
    )
    p.add_argument(
        "--timesteps",
        type=nonnegative_int,
        help="total environment steps of PPO (0: none, the policy is the cloned one)",
    )
    p.add_argument("--seed", type=int, help="seed")
    p.add_argument("--envs", type=positive_int, help="environments stepped together")
    p.add_argument(
        "--bc-episodes",
        type=int,
        help="episodes of the expert's actions for behaviour cloning (0: none), and of each "
        "DAgger round",
    )
    p.add_argument(
        "--bc-expert",
        choices=("reference", "mpc"),
        help="whose actions the cloning fits: the reference's own (default) or the sampling "
        "MPC's, planned on the simulator from each state (bc.mpc.* options; slow)",
    )
    p.add_argument(
        "--bc-rounds",
        type=nonnegative_int,
        help="DAgger rounds after the first fit, the policy driving and the MPC labelling",
    )
    p.add_argument(
        "--set",
        action="append",
        type=_setting,
        metavar="KEY=VALUE",
        help="override a config field, e.g. --set ppo.learning_rate=1e-4 (repeatable)",
    )
    p.add_argument("--out", help="run folder (default: results/train/TASK)")
    p.add_argument(
        "--fresh", action="store_true", help="start over instead of resuming a checkpoint"
    )
    p.set_defaults(func=_cmd_train)

    p = subparsers.add_parser(
        "eval",
        help="compare a policy with the solver on held-out targets",
        description="Run a trained policy on the targets of references the solver produced "
        "and compare: aim error, effort, discomfort, smallest NCM margin, share of frames "
        "with infeasible contact, falls, joint tracking error, wall time per motion. Writes "
        "eval.json, metrics.png, joints.png and side_by_side.rrd (rerun).",
    )
    p.add_argument("task", choices=TRAINABLE_TASKS, help="task")
    p.add_argument(
        "--policy", required=True, help="policy .zip (with its .json), run folder or checkpoint"
    )
    p.add_argument(
        "--references",
        nargs="+",
        required=True,
        metavar="PATH",
        help="held-out references: dataset folders, solve output folders or .npz files",
    )
    p.add_argument("--out", help="output folder (default: results/eval/TASK)")
    p.add_argument(
        "--start",
        choices=("reference", "task"),
        default="reference",
        help="start each episode at the reference's first frame, or at the task's own start "
        "posture (default: reference)",
    )
    p.add_argument(
        "--include-unconverged",
        action="store_true",
        help="also use references whose solve did not converge",
    )
    p.add_argument(
        "--noisy-starts",
        type=nonnegative_int,
        default=0,
        metavar="N",
        help="also run each target N times with the start's joint angles perturbed (see "
        "--start-noise) and report how many completed (default 0)",
    )
    p.add_argument(
        "--start-noise",
        type=positive_float,
        default=None,
        metavar="RAD",
        help="uniform joint-angle noise of the noisy starts, rad (default: the "
        "environments' reset noise, 0.01)",
    )
    p.add_argument(
        "--aim-correction",
        action="store_true",
        help="aiming tasks: before the task's end, correct the aiming arm's servo targets so "
        "that the sight line meets the target at the end, by predicting the policy's motion "
        "on the simulator (Gauss-Newton; its time counts in the policy's wall time)",
    )
    p.add_argument(
        "--aim-lead",
        type=positive_float,
        metavar="S",
        help="how long before the task's end the aim correction starts, s (default 0.3)",
    )
    p.add_argument(
        "--aim-iterations",
        type=positive_int,
        metavar="N",
        help="Gauss-Newton iterations of the aim correction (default 3)",
    )
    p.add_argument(
        "--aim-hold",
        action="store_true",
        help="the aim correction holds the aim through the hold as well: knots at the task's "
        "end and 0.2 s and 0.5 s after it, the hold's errors weighted 0.3, 5 iterations "
        "(about 0.5 s a motion on the kneel)",
    )
    p.add_argument("--no-record", action="store_true", help="skip the rerun recording")
    p.set_defaults(func=_cmd_eval)
