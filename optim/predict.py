"""One call from a task name to a solved, checked and written motion."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, MutableMapping, Sequence
from contextlib import ExitStack
from dataclasses import replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from predyn.envs.human.model import HumanModel
from predyn.envs.human.poses import (
    kneeling_aim,
    kneeling_on_both_knees_pose,
    prone_aim_pose,
    prone_support_pose,
    standing_aim,
    supported_pose,
    vec3,
)
from predyn.envs.tasks import InvalidTask, TaskSpec, get_task
from predyn.envs.tasks.prone import STAND_PRONE_AIM
from predyn.optim.collision import ClearanceTask
from predyn.optim.dynamics import qpos_from_coordinates
from predyn.optim.export import ContactFigures, contact_figures, join_figures, zmp_guess
from predyn.optim.problem import PredictiveProblem, SolverConfig
from predyn.optim.report import build_report, chain_report, write_chain_outputs, write_outputs
from predyn.optim.solve import (
    Solution,
    SolverProcess,
    build_solver,
    join_solutions,
    load_solution,
    solve,
    solver_key,
)

MIN_TARGET_DISTANCE_M = 1.5
MAX_TARGET_DISTANCE_M = 1000.0


class UnreachableTarget(ValueError):
    """The target cannot be aimed at from this task (too close, below ground, too far)."""


class InvalidGuess(ValueError):
    """An earlier solve given as the start does not fit the problem; the message says why."""


def load_guesses(
    task_name: str, directory: str | Path, n_parts: int | None = None
) -> list[Solution]:
    """The ``solution.npz`` files of an earlier solve of ``task_name`` in ``directory``.

    A task of one problem: ``directory/solution.npz``. A chained task (``prone``): each part's
    folder in order (``directory/going_prone_1/solution.npz``, ...), up to ``n_parts`` or the
    first part that is missing (the later parts then start from inverse-kinematics postures).
    Raises :class:`InvalidGuess` when there is none.
    """
    root = Path(directory)
    parts = CHAINS.get(task_name)
    folders = [root] if parts is None else [root / part.name for part in parts[:n_parts]]
    files = [folder / "solution.npz" for folder in folders]
    if not files[0].is_file():
        raise InvalidGuess(f"no earlier solve to start from: {files[0]} does not exist")
    found = [path.is_file() for path in files] + [False]
    return [load_solution(path) for path in files[: found.index(False)]]


def guess_vector(problem: PredictiveProblem, guess: Solution, label: str) -> NDArray[np.float64]:
    """``guess``'s decision vector as the start of ``problem``.

    It must be a solve of the same task on the same grid with the same contact model (its other
    options, such as the interval points, may differ); else :class:`InvalidGuess`.
    """
    names = tuple(problem.area_names)
    if guess.x.shape != problem.lbx.shape or tuple(guess.area_names) != names:
        raise InvalidGuess(
            f"{label} does not fit {problem.task.name}: {guess.x.shape[0]} variables, contact "
            f"areas {list(guess.area_names)}; this problem has {problem.lbx.shape[0]} variables "
            f"and areas {list(names)} (solve it on the same grid with the same contact model)"
        )
    return np.asarray(guess.x, dtype=float)


class Prediction(NamedTuple):
    """A solved motion with its checks, report and written files."""

    problem: PredictiveProblem
    solution: Solution
    figures: ContactFigures
    report: dict[str, object]
    paths: dict[str, Path]
    parts: tuple[tuple[PredictiveProblem, Solution], ...] = ()
    """For a chained task, every part solved: its problem and solution."""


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
    target_t = vec3(target)
    if task.name == "kneel":
        return kneeling_aim(human, target_t)
    return standing_aim(human, target_t)


CHAINS: dict[str, tuple[TaskSpec, ...]] = {"prone": STAND_PRONE_AIM}
"""Tasks solved as a sequence of problems, each starting at rest where the last one ends."""


HANDOVER_CLEARANCE = 0.3
"""Scaled clearance ``(d / (r1 + r2))^2 - 1`` the hand-over postures keep between the task's
collision pairs: a margin of about 14 % of the radii."""

CHAIN_OBJECTIVE_CHANGE = 1e-3
"""A part of a chained task may stop "acceptable" (constraints met to ``constraint_tol``,
optimality error under ``acceptable_tol`` for ``acceptable_iter`` iterates) while its objective
still drifts by up to this share per iteration: going prone 1 (15 nodes) is feasible to 1e-7
with an optimality error of 6e-4 after ~900 iterations, its objective then falling 0.1 % per
ten iterations."""


def predict(
    task_name: str,
    human: HumanModel,
    target: NDArray[np.float64] | None = None,
    config: SolverConfig | None = None,
    out: Path | None = None,
    progress: Callable[[str], object] = lambda _: None,
    warm: Prediction | None = None,
    solvers: MutableMapping[tuple[str, ...], Any] | None = None,
    build_ahead: bool = True,
    n_parts: int | None = None,
    guesses: Sequence[Solution] = (),
) -> Prediction:
    """Solve ``task_name`` for ``human`` aiming at ``target``; write outputs into ``out``.

    With ``warm``, the solve starts from that prediction's solution and multipliers (a
    neighbouring target, say) instead of an inverse-kinematics guess. With ``guesses``
    (:func:`load_guesses`: an earlier solve, one solution per part of a chain), it starts from
    their motions and wrenches alone, without multipliers: an earlier solve of the same task
    and grid under other options (the nodes-only solve as the start of one with interval
    points, say).

    ``solvers`` keeps built IPOPT solvers (:func:`solver_key`) from one call to the next:
    the target is a parameter of the solver, so the one built for a task, avatar, rifle,
    configuration and kind of start serves every target, and building it (its exact
    derivatives) takes most of a warm solve's time. A solver missing from it is built and
    added; the one used goes last in the mapping's order, so dropping the first entries drops
    the least recently used.

    ``build_ahead``: for a chained task, build the later parts' solvers in a child process
    while the first part solves (:func:`predict_chain`). ``n_parts``: for a chained task, solve
    only its first so many parts (``prone``: 2 is going prone, the reference of
    ``predyn/Prone-v0``); a task that is not a chain refuses it.
    """
    if task_name in CHAINS:
        return predict_chain(
            task_name,
            human,
            target,
            config,
            out,
            progress,
            n_parts=n_parts,
            guesses=guesses,
            build_ahead=build_ahead,
        )
    if n_parts is not None:
        raise InvalidTask(f"{task_name} is one problem, not a chain of parts: n_parts is for prone")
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
    if guesses:
        x0, warm_solution = guess_vector(problem, guesses[0], "the guess"), None
        progress("  start: the earlier solve's motion and wrenches")
    elif warm is not None and warm.solution.x.shape == problem.lbx.shape:
        x0, warm_solution = warm.solution.x, warm.solution
        progress("  warm start from the previous solution")
    else:
        progress("  initial guess: inverse-kinematics posture")
        final_qpos = initial_final_pose(human, task, target_v)
        if task.start == "standing":
            final_qpos = _final_posture(human, task, target_v, config, final_qpos, progress)
        x0, warm_solution = problem.initial_guess(final_qpos), None
    solver = None
    if solvers is not None:
        key = solver_key(problem, warm_solution is not None)
        solver = solvers.pop(key, None)
        if solver is None:
            solver = build_solver(problem, warm_solution is not None)
        else:
            progress("  the solver built for an earlier target serves this one")
        solvers[key] = solver  # last in the mapping's order: the most recently used
    progress("solving with IPOPT")
    solution = solve(problem, x0, warm_solution, solver)
    return _prediction(problem, solution, out, progress)


def _prediction(
    problem: PredictiveProblem,
    solution: Solution,
    out: Path | None,
    progress: Callable[[str], object],
) -> Prediction:
    """A solve's status line, contact figures, report and outputs (into ``out``, if given)."""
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
            interval_points=0,  # static: the spline does not move between the nodes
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


def predict_chain(
    chain_name: str,
    human: HumanModel,
    target: NDArray[np.float64] | None = None,
    config: SolverConfig | None = None,
    out: Path | None = None,
    progress: Callable[[str], object] = lambda _: None,
    n_parts: int | None = None,
    guesses: Sequence[Solution | tuple[PredictiveProblem, Solution]] = (),
    build_ahead: bool = True,
) -> Prediction:
    """Solve the parts of a chained task in order (``prone``: stand, go prone, aim prone).

    ``n_parts`` solves only the first so many parts (``prone``: 2 is going prone alone); a
    number outside 1 to the chain's length raises :class:`InvalidTask`.
    ``guesses`` (solved parts of the same chain) start the parts they cover from their motions
    instead of inverse-kinematics postures: each a solution of this part's problem layout
    (:func:`load_guesses`, :func:`guess_vector`), or a problem and its solution (with the
    other contact model, say).

    Each part after the first starts at rest in the posture where the last one ended, so
    position, velocity and acceleration are continuous where they meet (seed sec. 6.4: the
    two problems of going prone and the aim while prone are joined so). Each part's guess
    is an inverse-kinematics posture that keeps the areas already down where they are.
    The returned prediction holds the last part's problem and the joined motion; its report
    lists every part, and each part's outputs are written into a folder of its own.

    With ``build_ahead``, the later parts' solvers are built in turn in a child process
    (:class:`SolverProcess`) while the first part solves here, once its own solver is built
    (builds side by side slow each other down), and the later parts are solved there: on two
    cores the whole takes the first build and the solves, not every build in turn (about
    60 s each for the prone parts). Three solvers are then held at once (3-4 GB each for the
    prone parts).
    """
    parts = CHAINS[chain_name]
    if n_parts is not None and not 1 <= n_parts <= len(parts):
        raise InvalidTask(
            f"{chain_name} has {len(parts)} parts; {n_parts} is not allowed, use 1-{len(parts)}"
        )
    parts = parts[:n_parts]
    config = replace(config or SolverConfig(), acceptable_obj_change_tol=CHAIN_OBJECTIVE_CHANGE)
    target_v = np.asarray(parts[-1].default_target if target is None else target, dtype=float)
    check_target(parts[-1], target_v)
    results = _solve_parts(parts, human, target_v, config, out, progress, guesses, build_ahead)
    solutions = [r.solution for r in results]
    joined = join_solutions(solutions)
    figures = join_figures(
        [r.figures for r in results], [s.area_names for s in solutions], joined.area_names
    )
    report = chain_report(
        chain_name,
        [(r.problem, r.solution, r.report) for r in results],
        len(parts),
        joined,
        figures,
    )
    paths: dict[str, Path] = {}
    if out is not None:
        progress(f"writing results to {out}")
        paths = write_chain_outputs(
            [(r.problem, r.solution) for r in results],
            joined,
            figures,
            report,
            out,
            reference_parts=2,
            reference_task=chain_name,
        )
        for r in results:
            paths |= {f"{r.problem.task.name} {label}": path for label, path in r.paths.items()}
    pairs = tuple((r.problem, r.solution) for r in results)
    return Prediction(results[-1].problem, joined, figures, report, paths, pairs)


def _solve_parts(
    parts: Sequence[TaskSpec],
    human: HumanModel,
    target_v: NDArray[np.float64],
    config: SolverConfig,
    out: Path | None,
    progress: Callable[[str], object],
    guesses: Sequence[Solution | tuple[PredictiveProblem, Solution]],
    build_ahead: bool,
) -> list[Prediction]:
    """The parts of a chain solved in order (:func:`predict_chain`), up to the first failure.

    The solver process built ahead ends with the last part, or with an error.
    """
    results: list[Prediction] = []
    start_qpos: NDArray[np.float64] | None = None
    ahead: SolverProcess | None = None
    with ExitStack() as stack:
        for i, task in enumerate(parts):
            t0 = time.perf_counter()
            progress(f"part {i + 1}/{len(parts)}: {task.description}")
            problem = PredictiveProblem(human, task, target_v, config, start_qpos=start_qpos)
            progress(
                f"  {problem.x.shape[0]} variables, {problem.g.shape[0]} constraints, "
                f"{problem.grid.n_nodes} nodes ({time.perf_counter() - t0:.1f} s)"
            )
            # The inverse-kinematics end posture keeps the feet where the standing start has them
            # (they stay down from the start); a freely solved final posture would move them.
            guess = guesses[i] if i < len(guesses) else None
            if isinstance(guess, Solution):
                x0 = guess_vector(problem, guess, f"the guess of {task.name}")
                progress("  start: the earlier solve's motion and wrenches")
            elif guess is not None:
                other, other_solution = guess
                x0 = problem.pack(*other.unpack(other_solution.x))
                if problem.config.contact == "zmp" and other.config.contact != "zmp":
                    # Its motion with the ZMP method's wrenches: a point of the ZMP rows.
                    x0 = zmp_guess(problem, x0)
            else:
                final_qpos = chain_guess(human, task, target_v, start_qpos)
                waypoints: dict[int, NDArray[np.float64]] = {}
                handover_nodes = [k for k, _, _ in problem.handovers()]
                if handover_nodes and start_qpos is not None:
                    waypoints = projected_guess(human, problem, final_qpos, start_qpos)
                    progress(
                        "  guess: every node on its contacts, both hands on the rifle at the "
                        f"hand-overs (nodes {handover_nodes})"
                    )
                x0 = problem.initial_guess(final_qpos, waypoints)
            if ahead is not None:
                progress("  solving in the process that built this part's solver ahead")
                solution = ahead.solve(problem, x0)
            else:
                solver = build_solver(problem)
                if build_ahead and i == 0 and len(parts) > 1:
                    ahead = stack.enter_context(SolverProcess(human, parts[1:], target_v, config))
                    later = "part 2" if len(parts) == 2 else f"parts 2-{len(parts)}"
                    progress(f"  building the solvers of {later} in a second process")
                solution = solve(problem, x0, solver=solver)
                del solver  # the first part's solver is not needed again
            part_out = None if out is None else out / task.name
            results.append(_prediction(problem, solution, part_out, progress))
            if not solution.success:
                progress(f"  part {task.name} failed: the parts after it are not solved")
                break
            start_qpos = solution.qpos[-1]
    return results


def chain_guess(
    human: HumanModel,
    task: TaskSpec,
    target: NDArray[np.float64],
    start_qpos: NDArray[np.float64] | None,
) -> NDArray[np.float64]:
    """The inverse-kinematics end posture of one part of ``prone``.

    The areas that are down at the part's start and stay down are kept where ``start_qpos``
    has them.
    """
    target_t = vec3(target)
    keep = None if start_qpos is None else kept_areas(human, task, start_qpos)
    if task.name == "going_prone_1":
        return kneeling_on_both_knees_pose(human, target_t, keep=keep).qpos
    if task.name == "going_prone_2":
        return prone_support_pose(human, target_t, keep=keep).qpos
    return prone_aim_pose(human, target_t, keep=keep).qpos


def kept_areas(
    human: HumanModel, task: TaskSpec, start_qpos: NDArray[np.float64]
) -> dict[str, tuple[float, float]]:
    """Ground ``(x, y)`` at ``start_qpos`` of the areas down from the task's start to its end."""
    always = set.intersection(*(set(phase.areas) for phase in task.phases))
    return area_positions(human, start_qpos, sorted(always))


def handover_waypoints(
    human: HumanModel,
    problem: PredictiveProblem,
    final_qpos: NDArray[np.float64],
    start_qpos: NDArray[np.float64] | None,
    clearances: Mapping[int, ClearanceTask] | None = None,
) -> dict[int, NDArray[np.float64]]:
    """Postures with both hands on the rifle at each node where its attachment changes.

    From the last hand-over back to the first, each is the posture nearest the next one (the
    final posture for the last) that holds the rifle by both the old and the new attachment,
    with that node's contact areas down: those the task keeps throughout where ``start_qpos``
    has them, the others that stay down to the end near where the next posture has them, and
    the task's collision pairs apart (:func:`~predyn.envs.human.poses.supported_pose`).
    Through them, an initial guess nearly meets the rifle continuity rows (seed sec. 6.9).
    Empty for a task whose attachment does not change. ``clearances`` are the collision
    tasks per attachment (built from the problem if not given).
    """
    handovers = problem.handovers()
    if not handovers:
        return {}
    clearances = clearances or _clearance_tasks(problem)
    task = problem.task
    keep = {} if start_qpos is None else kept_areas(human, task, start_qpos)
    waypoints: dict[int, NDArray[np.float64]] = {}
    after = final_qpos
    for k, old, new in reversed(handovers):
        down = task.areas_at(float(problem.grid.times[k] / problem.grid.duration))
        # Areas down from here to the end stay near where the posture after puts them.
        near = area_positions(human, after, sorted(set(down) & set(task.areas_at(1.0))))
        pose = supported_pose(
            human,
            old,
            after,
            [f"{a}_area" for a in down],
            keep,
            vec3(problem.target),
            near,
            [clearances[old]],
            taking=new,
        )
        waypoints[k] = after = pose.qpos
    return waypoints


def projected_guess(
    human: HumanModel,
    problem: PredictiveProblem,
    final_qpos: NDArray[np.float64],
    start_qpos: NDArray[np.float64],
) -> dict[int, NDArray[np.float64]]:
    """A posture for every interior node: the guess through the hand-overs, put on its contacts.

    The guess through :func:`handover_waypoints` gives each node a posture, which is then
    moved as little as it must to have that node's contact areas down, the task's collision
    pairs apart and, at a hand-over, both hands on the rifle. An area that stays down stays
    put: where ``start_qpos`` has it if it is down from the start, where ``final_qpos`` has it
    if it stays down to the end, else where it landed. What is left for the solver is mostly
    the dynamics; the contact, slip, collision and continuity rows nearly hold.
    """
    clearances = _clearance_tasks(problem)
    waypoints = handover_waypoints(human, problem, final_qpos, start_qpos, clearances)
    control, _ = problem.unpack(problem.initial_guess(final_qpos, waypoints))
    nodes = problem.grid.b0 @ control
    task, n = problem.task, problem.grid.n_nodes
    down = [set(task.areas_at(float(t / problem.grid.duration))) for t in problem.grid.times]
    handover_at = {k: (old, new) for k, old, new in problem.handovers()}
    postures = {0: start_qpos}
    for k in range(1, n - 1):
        pins: dict[str, tuple[float, float]] = {}
        for a in sorted(down[k]):
            landed = k
            while landed > 0 and a in down[landed - 1]:
                landed -= 1
            if all(a in down[j] for j in range(k, n)) and landed > 0:
                pins |= area_positions(human, final_qpos, [a])
            elif landed < k:
                pins |= area_positions(human, postures[landed], [a])
        attachment, taking = handover_at.get(k, (problem.node_attachment[k], None))
        guess = waypoints.get(k, qpos_from_coordinates(nodes[k], problem.base))
        pose = supported_pose(
            human,
            attachment,
            guess,
            [f"{a}_area" for a in sorted(down[k])],
            pins,
            vec3(problem.target),
            extra=[clearances[attachment]],
            taking=taking,
        )
        postures[k] = pose.qpos
    del postures[0]
    return postures


def _clearance_tasks(problem: PredictiveProblem) -> dict[int, ClearanceTask]:
    """The task's collision pairs apart by :data:`HANDOVER_CLEARANCE`, per attachment model."""
    return {
        attachment: ClearanceTask.build(
            "collision_clearance",
            1.0,
            human.mj_model,
            problem.task.collisions,
            HANDOVER_CLEARANCE,
            0.05,
        )
        for attachment, human in problem.humans.items()
    }


def area_positions(
    human: HumanModel, qpos: NDArray[np.float64], areas: list[str]
) -> dict[str, tuple[float, float]]:
    """Ground position ``(x, y)`` of each named area's centre at ``qpos``, by area site."""
    import mujoco

    model = human.mj_model
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    return {
        f"{a}_area": (float(data.site(f"{a}_area").xpos[0]), float(data.site(f"{a}_area").xpos[1]))
        for a in areas
    }
