"""One call from a task name to a solved, checked and written motion."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from predyn.envs.human.model import HumanModel
from predyn.envs.human.poses import kneeling_aim, standing_aim
from predyn.envs.tasks import TaskSpec, get_task
from predyn.optim.export import ContactFigures, contact_figures
from predyn.optim.problem import PredictiveProblem, SolverConfig
from predyn.optim.report import build_report, write_outputs
from predyn.optim.solve import Solution, solve

MIN_TARGET_DISTANCE_M = 1.5
MAX_TARGET_DISTANCE_M = 1000.0


class UnreachableTarget(ValueError):
    """The target cannot be aimed at from this task (too close, below ground, too far)."""


class Prediction(NamedTuple):
    """A solved motion with its checks, report and written files."""

    problem: PredictiveProblem
    solution: Solution
    figures: ContactFigures
    report: dict[str, object]
    paths: dict[str, Path]


def check_target(task: TaskSpec, target: NDArray[np.float64]) -> None:
    """Raise :class:`UnreachableTarget` for targets no posture of the task can aim at."""
    distance = float(np.linalg.norm(target[:2]))
    if target[2] < 0:
        raise UnreachableTarget(f"target height {target[2]:.2f} m is below the ground")
    if distance < MIN_TARGET_DISTANCE_M:
        raise UnreachableTarget(
            f"target is {distance:.2f} m from the avatar on the ground; aiming needs at least "
            f"{MIN_TARGET_DISTANCE_M} m"
        )
    if distance > MAX_TARGET_DISTANCE_M:
        raise UnreachableTarget(
            f"target is {distance:.0f} m away; at most {MAX_TARGET_DISTANCE_M:.0f} m is modelled"
        )
    elevation = np.degrees(np.arctan2(target[2] - 1.4, distance))
    if task.aim and abs(elevation) > 60:
        raise UnreachableTarget(f"target elevation {elevation:.0f} deg is beyond +-60 deg")


def initial_final_pose(
    human: HumanModel, task: TaskSpec, target: NDArray[np.float64]
) -> NDArray[np.float64]:
    """A final posture for the initial guess, from inverse kinematics."""
    target_t = (float(target[0]), float(target[1]), float(target[2]))
    if task.name == "kneel":
        return kneeling_aim(human, target_t)
    return standing_aim(human, target_t)


def predict(
    task_name: str,
    human: HumanModel,
    target: NDArray[np.float64] | None = None,
    config: SolverConfig | None = None,
    out: Path | None = None,
    progress: Callable[[str], object] = lambda _: None,
    warm: Prediction | None = None,
) -> Prediction:
    """Solve ``task_name`` for ``human`` aiming at ``target``; write outputs into ``out``.

    With ``warm``, the solve starts from that prediction's solution and multipliers (a
    neighbouring target, say) instead of an inverse-kinematics guess.
    """
    task = get_task(task_name)
    target_v = np.asarray(task.default_target if target is None else target, dtype=float)
    check_target(task, target_v)
    config = config or SolverConfig()
    start = time.perf_counter()
    progress(
        f"building the {task.name} problem for {human.avatar.name} "
        f"(target {target_v.round(2).tolist()} m)"
    )
    problem = PredictiveProblem(human, task, target_v, config)
    progress(
        f"  {problem.x.shape[0]} variables, {problem.g.shape[0]} constraints, "
        f"{problem.grid.n_nodes} nodes ({time.perf_counter() - start:.1f} s)"
    )
    if warm is not None and warm.solution.x.shape == problem.lbx.shape:
        x0, warm_solution = warm.solution.x, warm.solution
        progress("  warm start from the previous solution")
    else:
        progress("  initial guess: inverse-kinematics posture")
        final_qpos = initial_final_pose(human, task, target_v)
        if task.start == "standing":
            final_qpos = _final_posture(human, task, target_v, config, final_qpos, progress)
        x0, warm_solution = problem.initial_guess(final_qpos), None
    progress("solving with IPOPT")
    solution = solve(problem, x0, warm_solution)
    progress(
        f"  {solution.status} after {solution.iterations} iterations, "
        f"{solution.seconds:.1f} s; largest violation {solution.max_violation:.2e}"
    )
    figures = contact_figures(problem, solution)
    report = build_report(problem, solution, figures)
    paths: dict[str, Path] = {}
    if out is not None:
        progress(f"writing results to {out}")
        paths = write_outputs(problem, solution, figures, report, out)
    return Prediction(problem, solution, figures, report, paths)


def solve_final_posture(
    human: HumanModel,
    task: TaskSpec,
    target: NDArray[np.float64],
    config: SolverConfig | None = None,
    guess: NDArray[np.float64] | None = None,
) -> tuple[PredictiveProblem, Solution]:
    """Solve the task's final posture alone: static, with the last phase's contacts.

    For ``kneel`` this is the kneeling firing posture; for ``aim`` the standing one. ``guess``
    defaults to the inverse-kinematics posture. Returns the three-node problem and its solution.
    """
    config = config or SolverConfig()
    target_v = np.asarray(target, dtype=float)
    check_target(task, target_v)
    if guess is None:
        guess = initial_final_pose(human, task, target_v)
    posture = PredictiveProblem(
        human,
        task.final_posture(),
        target_v,
        replace(
            config,
            n_nodes=None,
            n_control=None,
            print_level=0,
            max_iter=max(config.max_iter, 1000),
            hessian="exact",  # three nodes: the exact Hessian is cheap and converges
        ),
    )
    return posture, solve(posture, posture.initial_guess(guess))


def _final_posture(
    human: HumanModel,
    task: TaskSpec,
    target: NDArray[np.float64],
    config: SolverConfig,
    guess: NDArray[np.float64],
    progress: Callable[[str], object],
) -> NDArray[np.float64]:
    """The solved final posture for the motion's guess (the IK posture if that solve fails)."""
    _, solution = solve_final_posture(human, task, target, config, guess)
    progress(
        f"  final posture first: {solution.status} after {solution.iterations} iterations, "
        f"{solution.seconds:.1f} s"
    )
    return solution.qpos[-1] if solution.max_violation < 1e-3 else guess
