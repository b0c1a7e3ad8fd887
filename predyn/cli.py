"""The ``predyn`` command-line tool.

Subcommands:
  avatars   list the built-in avatars and armor pieces
  model     write the MJCF of an avatar with its rifle and summarise it
  solve     predict a motion by optimisation (aim, kneel)
  demo      build the default avatar, write its MJCF, pictures and a rerun recording
  dataset   solve a grid or random sample of targets into a reference dataset (predyn.rl)
  train     train a PPO policy that imitates solver references (predyn.rl)
  eval      compare a trained policy with the solver on held-out targets (predyn.rl)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from predyn.envs.human.avatar import (
    Avatar,
    InvalidAvatar,
    armor_catalogue,
    builtin_avatars,
    load_avatar,
)
from predyn.envs.human.rifle import RIFLES, InvalidRifle, Rifle
from predyn.rl.cli import add_subcommands as add_rl_subcommands
from predyn.rl.cli import (
    interval_contact_refused,
    nonnegative_float,
    nonnegative_int,
    positive_int,
    share,
)


def _add_avatar_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("avatar and rifle")
    group.add_argument(
        "--avatar",
        default="santos",
        help="built-in avatar name or path to an avatar .yaml (default: santos)",
    )
    group.add_argument("--stature", type=float, metavar="M", help="override stature, m")
    group.add_argument("--mass", type=float, metavar="KG", help="override body mass, kg")
    group.add_argument("--sex", choices=("male", "female"), help="override sex")
    group.add_argument(
        "--armor",
        nargs="*",
        metavar="PIECE",
        default=None,
        help="armor pieces to wear (see `predyn avatars`)",
    )
    group.add_argument("--backpack", type=float, metavar="KG", help="backpack mass, kg")
    group.add_argument(
        "--joint-limits",
        choices=("passive", "normal"),
        help="joint range set (default: passive, seed table 5.3)",
    )
    group.add_argument("--rifle", choices=sorted(RIFLES), default="m4", help="rifle model")
    group.add_argument(
        "--stock-length", type=float, metavar="M", help="length of pull, m (default: the rifle's)"
    )
    group.add_argument(
        "--attachment",
        type=int,
        choices=(1, 2, 3),
        default=1,
        help="rifle attachment type of seed table 6.8 (default: 1, pistol grip)",
    )


def _avatar_and_rifle(args: argparse.Namespace) -> tuple[Avatar, Rifle]:
    overrides = {
        key: value
        for key, value in (
            ("stature_m", args.stature),
            ("mass_kg", args.mass),
            ("sex", args.sex),
            ("backpack_kg", args.backpack),
            ("joint_limits", args.joint_limits),
        )
        if value is not None
    }
    if args.armor is not None:
        overrides["armor"] = tuple(args.armor)
    avatar = load_avatar(args.avatar, **overrides)
    rifle = Rifle(model=args.rifle, stock_length_m=args.stock_length, attachment=args.attachment)
    return avatar, rifle


def _cmd_avatars(args: argparse.Namespace) -> int:
    print("built-in avatars:")
    for name in builtin_avatars():
        a = load_avatar(name)
        print(f"  {name:<10} {a.sex:<6} {a.stature_m:.2f} m  {a.mass_kg:5.1f} kg")
    print("armor pieces:")
    for name, piece in armor_catalogue().items():
        print(f"  {name:<20} {piece.description.strip()}")
    return 0


def _summary(avatar: Avatar, rifle: Rifle) -> dict[str, object]:
    from predyn.envs.human.model import HumanModel

    human = HumanModel(avatar, rifle)
    model = human.mj_model
    return {
        "avatar": avatar.name,
        "sex": avatar.sex,
        "stature_m": avatar.stature_m,
        "mass_kg": avatar.mass_kg,
        "armor": list(avatar.armor),
        "backpack_kg": avatar.backpack_kg,
        "rifle": rifle.model,
        "stock_length_m": rifle.stock_length,
        "attachment": rifle.attachment,
        "nq": int(model.nq),
        "nv": int(model.nv),
        "bodies": int(model.nbody - 1),
        "total_mass_kg": float(model.body_subtreemass[1]),
    }


def _cmd_model(args: argparse.Namespace) -> int:
    from predyn.envs.human.model import HumanModel

    avatar, rifle = _avatar_and_rifle(args)
    path = HumanModel(avatar, rifle).write(args.out)
    print(json.dumps(_summary(avatar, rifle), indent=2))
    print(f"MJCF written to {path}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from predyn.envs.demo import run_demo

    avatar, rifle = _avatar_and_rifle(args)
    start = time.perf_counter()
    out = Path(args.out)
    outputs = run_demo(avatar, rifle, out, progress=print)
    if not args.no_solve:
        from predyn.envs.human.model import HumanModel
        from predyn.optim.predict import predict
        from predyn.optim.problem import SolverConfig

        task = args.solve_task
        words = {"kneel": "kneeling then aiming", "aim": "aiming while standing"}[task]
        print(f"predicting {words} with the solver (minutes; IPOPT reports every 10 iterations)")
        result = predict(
            task,
            HumanModel(avatar, rifle),
            None,
            SolverConfig(print_level=5),
            out / task,
            progress=print,
        )
        report = result.report
        print(
            f"  {report['solver_status']}: natural point of aim {report['npoa_angle_deg']:.1f} "
            f"deg, aim error {report['aim_error_deg']:.2g} deg, effort {report['effort']:.0f} "
            "N^2 m^2 s"
        )
        outputs |= {f"{task} {label}": path for label, path in result.paths.items()}
    print(f"done in {time.perf_counter() - start:.1f} s; results in {out.resolve()}:")
    for label, path in outputs.items():
        print(f"  {label:<18} {path}")
    return 0


def _azimuth(value: str) -> float | None:
    if value == "free":
        return None
    try:
        return float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"azimuth must be 'free' or an angle in degrees, got {value!r}"
        ) from None


def _cmd_solve(args: argparse.Namespace) -> int:
    from predyn.envs.human.model import HumanModel
    from predyn.envs.tasks import InvalidTask
    from predyn.optim.predict import InvalidGuess, UnreachableTarget, load_guesses, predict
    from predyn.optim.problem import SolverConfig
    from predyn.optim.report import SUMMARY_KEYS

    try:
        guesses = [] if args.guess is None else load_guesses(args.task, args.guess, args.parts)
    except InvalidGuess as err:
        print(f"predyn solve: error: --guess: {err}", file=sys.stderr)
        return 2
    if interval_contact_refused("solve", args):
        return 2
    avatar, rifle = _avatar_and_rifle(args)
    config = SolverConfig(
        contact=args.contact,
        azimuth_deg=args.azimuth,
        mu=args.mu,
        max_iter=args.max_iter,
        print_level=0 if args.quiet else 5,
        hessian_threads=args.hessian_threads,
        interval_points=args.interval_points,
        interval_contact=args.interval_contact,
        ground_shapes=args.ground_shapes,
        swing_clearance_m=args.swing_clearance,
        cop_margin=args.cop_margin,
        torque_margin=args.torque_margin,
    )
    out = Path(args.out)
    try:
        result = predict(
            args.task,
            HumanModel(avatar, rifle),
            None if args.target is None else np.asarray(args.target),
            config,
            out,
            progress=print,
            build_ahead=args.build_ahead,
            n_parts=args.parts,
            guesses=guesses,
        )
    except (UnreachableTarget, InvalidTask, InvalidGuess) as err:
        print(f"predyn solve: error: {err}", file=sys.stderr)
        return 2
    report = result.report
    print(json.dumps({k: report[k] for k in SUMMARY_KEYS}, indent=2))
    for label, path in result.paths.items():
        print(f"  {label:<14} {path}")
    if not result.solution.success:
        print(
            f"predyn solve: error: no motion meets the constraints ({result.solution.status}, "
            f"largest violation {result.solution.max_violation:.2e}); the last iterate is in "
            f"{out}",
            file=sys.stderr,
        )
        return 3
    return 0


def _cmd_compare_contact(args: argparse.Namespace) -> int:
    from predyn.envs.human.model import HumanModel
    from predyn.envs.tasks import InvalidTask
    from predyn.optim.compare_contact import compare_task
    from predyn.optim.predict import UnreachableTarget
    from predyn.optim.problem import SolverConfig

    avatar, rifle = _avatar_and_rifle(args)
    out = Path(args.out)
    try:
        compare_task(
            args.task,
            HumanModel(avatar, rifle),
            None if args.target is None else np.asarray(args.target),
            out,
            progress=print,
            config=SolverConfig(mu=args.mu, max_iter=args.max_iter, print_level=0),
        )
    except (UnreachableTarget, InvalidTask) as err:
        print(f"predyn compare-contact: error: {err}", file=sys.stderr)
        return 2
    print(f"report: {out / 'comparison.md'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``predyn`` tool."""
    parser = argparse.ArgumentParser(
        prog="predyn", description="Predictive dynamics of human motion with contact."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "avatars",
        help="list built-in avatars and armor pieces",
        description="List the built-in avatars and the armor pieces.",
    )
    p.set_defaults(func=_cmd_avatars)

    p = sub.add_parser(
        "model",
        help="write the MJCF of an avatar with its rifle",
        description="Write the MJCF of an avatar holding its rifle and print a "
        "summary (degrees of freedom, masses).",
    )
    _add_avatar_arguments(p)
    p.add_argument("--out", default="results/model.xml", help="MJCF file to write")
    p.set_defaults(func=_cmd_model)

    p = sub.add_parser(
        "solve",
        help="predict a motion by optimisation (IPOPT)",
        description="Predict a motion with the predictive-dynamics solver and "
        "write reference.npz, solution.npz (the decision vector and multipliers), "
        "report.json, plots and motion.rrd.",
    )
    p.add_argument(
        "task",
        choices=("aim", "kneel", "prone"),
        help="aim (standing), kneel (then aim) or prone (stand, go prone, aim while prone: "
        "three problems in a row; the rifle attachments are the task's)",
    )
    p.add_argument(
        "--target",
        nargs=3,
        type=float,
        metavar=("X", "Y", "Z"),
        help="target in the world, m (default: the task's)",
    )
    p.add_argument(
        "--azimuth",
        type=_azimuth,
        default=None,
        metavar="free|DEG",
        help="left foot to the right of the target line: free (optimised, the "
        "natural point of aim) or fixed in degrees",
    )
    p.add_argument(
        "--contact",
        choices=("ncm", "zmp"),
        default="ncm",
        help="contact model: ncm (wrenches as variables under NCM, friction and torsion; the "
        "default) or zmp (the legacy ZMP constraint with uniform partitioning, sec. 4.6)",
    )
    p.add_argument("--mu", type=float, default=0.8, help="ground friction coefficient")
    p.add_argument("--max-iter", type=int, default=3000, help="IPOPT iteration limit")
    p.add_argument("--quiet", action="store_true", help="no IPOPT iteration log")
    p.add_argument(
        "--interval-points",
        type=nonnegative_int,
        default=0,
        metavar="N",
        help="times inside each interval between two nodes where the base's equilibrium, "
        "the torque limits and the ground hold too, the wrenches interpolated linearly "
        "(default 0: at the nodes only)",
    )
    p.add_argument(
        "--interval-contact",
        action="store_true",
        help="at the interval points, the areas down at both nodes stay down too: on the "
        "ground, flat, in place, within 1 mm (needs --interval-points)",
    )
    p.add_argument(
        "--ground-shapes",
        action="store_true",
        help="every collision shape of the human and the rifle stays above the ground at the "
        "nodes and interval points; those an area down carries may reach 10 mm into it "
        "(default: only the ground sites: the foot corners, knees, elbows, hands, rifle ends, "
        "head, hips, shoulders)",
    )
    p.add_argument(
        "--swing-clearance",
        type=nonnegative_float,
        default=0.0,
        metavar="M",
        help="least height of a lifted contact site (a stepping foot's corners, a knee before "
        "it comes down) at the nodes and interval points, m (default 0: on or above the ground)",
    )
    p.add_argument(
        "--cop-margin",
        type=share,
        default=0.0,
        metavar="S",
        help="share of every contact area's length and width kept clear of its centre of "
        "pressure (default 0: up to the edges)",
    )
    p.add_argument(
        "--torque-margin",
        type=share,
        default=0.0,
        metavar="S",
        help="share of every joint's torque limit kept clear at the nodes and interval points "
        "(default 0: up to the limits; between those points the torques are free)",
    )
    p.add_argument(
        "--hessian-threads",
        type=positive_int,
        default=1,
        metavar="N",
        help="threads evaluating the exact Hessian, each over a run of time nodes (2: about "
        "14 %% faster iterations on the 15-node problems; default 1)",
    )
    p.add_argument(
        "--no-build-ahead",
        dest="build_ahead",
        action="store_false",
        help="prone: build each part's solver in turn in this process, instead of the later "
        "parts' in a second process while the first part solves (that needs two cores and "
        "room for three solvers: 3-4 GB each)",
    )
    p.add_argument(
        "--parts",
        type=positive_int,
        default=None,
        metavar="N",
        help="prone: solve only the first N of its three parts (2: going prone, which is the "
        "reference of predyn/Prone-v0, without the aim while prone)",
    )
    p.add_argument(
        "--guess",
        metavar="DIR",
        help="start from an earlier solve's motion and wrenches: the solution.npz in DIR "
        "(prone: in its part folders) of the same task, grid and contact model, solved under "
        "other options (e.g. without --interval-points, which converges faster and is a good "
        "start for a solve with them); default: inverse-kinematics postures",
    )
    _add_avatar_arguments(p)
    p.add_argument("--out", default="results/solve", help="output folder")
    p.set_defaults(func=_cmd_solve)

    p = sub.add_parser(
        "compare-contact",
        help="ZMP-method wrenches against their NCM re-partition (seed ch. 9)",
        description="Solve a task with the ZMP method, re-partition each node's ground "
        "reaction among the same areas under the NCM, friction and torsion constraints, and "
        "write comparison.md, comparison.json and plots (prone: the going-prone motion).",
    )
    p.add_argument("task", choices=("prone", "kneel", "aim"), help="the motion to compare")
    p.add_argument(
        "--target",
        nargs=3,
        type=float,
        metavar=("X", "Y", "Z"),
        help="target in the world, m (default: the task's)",
    )
    p.add_argument("--mu", type=float, default=0.8, help="ground friction coefficient")
    p.add_argument("--max-iter", type=int, default=3000, help="IPOPT iteration limit")
    _add_avatar_arguments(p)
    p.add_argument("--out", default="results/compare-contact", help="output folder")
    p.set_defaults(func=_cmd_compare_contact)

    p = sub.add_parser(
        "demo",
        help="build the default avatar and picture it",
        description="Build an avatar, write its MJCF, a picture of it standing and "
        "kneeling with the rifle, and a rerun recording.",
    )
    _add_avatar_arguments(p)
    p.add_argument("--out", default="results/demo", help="output folder")
    p.add_argument(
        "--no-solve",
        action="store_true",
        help="skip the solver run, pictures only",
    )
    p.add_argument(
        "--solve-task",
        choices=("kneel", "aim"),
        default="kneel",
        help="the motion the demo predicts (default: kneel then aim, about five minutes; aim: "
        "aim while standing, about one minute)",
    )
    p.set_defaults(func=_cmd_demo)
    add_rl_subcommands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the tool; returns the process exit code."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (InvalidAvatar, InvalidRifle) as err:
        print(f"predyn {args.command}: error: {err}", file=sys.stderr)
        return 2
