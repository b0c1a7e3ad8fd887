"""A trained policy against the solver on the same (held-out) targets.

For every reference of the evaluation set the policy runs one deterministic episode in the
task's environment (no reset noise), starting where the reference starts (``start=
"reference"``) or at the task's own start posture (``start="task"``). Both motions are then
measured the same way, over the task's duration ``[0, T]``:

==========================  ===============================================================
figure                      meaning
==========================  ===============================================================
aim_error_deg               angle between the sight line (rear to front sight) and the line
                            from the rear sight to the target at ``t = T``, deg (aiming tasks)
aim_hold_deg                the largest such angle from ``t = T`` to the motion's end (the
                            policy's hold; the solver's motion ends at ``T``), deg: how far
                            the rifle strays while holding the aim
effort                      dynamic effort ``int_0^T sum_j tau_j^2 dt``, N^2 m^2 s (policy:
                            the environment's torques after the NCM re-partition)
discomfort                  ``int_0^T`` joint discomfort (eq. 5.11.1, k = 5, scale 1) ``dt``
min_ncm_margin_m            smallest signed distance of an NCM point inside its contact area
                            (areas as horizontal rectangles at their sites; areas carrying
                            nothing have none), m
infeasible_contact_share    share of frames (policy: control steps; solver: the reference's
                            samples, nodes and 100 Hz between them) whose contact wrenches
                            break NCM, friction or torsion on those horizontal rectangles
                            by more than 1e-6 of the larger of the wrench and the body
                            weight (policy: no feasible re-partition)
fell                        1 when the episode ended early (fall, lost tracking, divergence)
joint_error_deg             mean over steps of the RMS joint-angle error against the
                            reference, deg (solver: 0)
wall_seconds                wall time to produce the motion, s (policy: the episode,
                            simulation included; solver: the dataset's build and solve time)
policy_seconds              policy inference only, s (policy)
solve_seconds               the solve alone, s (solver: IPOPT from its start, the building
                            of the problem left out; NaN where the dataset has no report)
==========================  ===============================================================

The goals' effort ratio and speed-ups are taken over the targets whose episode completed: a
motion cut short costs less effort and time than a whole one. The speed-up is judged twice:
``speedup`` against the dataset's wall times (each solve and, in the first solve of a
dataset's process, the building of its problem, a minute or more that the later solves
share), and ``speedup_solve`` against the solves alone. A set of a few warm-started solves
with one build in it can meet the first and not the second.

With ``noisy_starts`` N, each target is also run N more times, each start's joint angles
perturbed by uniform noise of ``start_noise_rad`` (the environments' own ``reset_noise_rad``,
0.01 rad by default; seeds 1..N): the figures above stay the noise-free episode's, and
``eval.json`` adds per target how many of those episodes completed and how each ended, and
the completed share over all of them as a goal (``no_fall_share_noisy``, the same 95 %). A
policy whose noise-free episode completes only on a knife edge shows there.

A policy trained with ``residual_rad`` corrects a reference's own actions (see
:class:`~predyn.rl.scenarios.ReferenceResidual`): on a training target its own, on a held-out
one the nearest training target's (:func:`residual_base`), never the held-out solve's, which
is what the policy stands in for. Each target's ``residual_base`` in ``eval.json`` names it.

``evaluate`` writes ``eval.json`` (per target and means, for both, the goals checked and
whether the references are the policy's training ones or held out; a goal for the other kind
has ``applies: false`` and is not judged on screen),
``metrics.png`` (every figure per target, policy against solver), ``aim.png`` (aiming
tasks: the sight line's error over time, policy and solver, for every target),
``joints.png`` (a few joint angles of the first target, policy and reference) and
``side_by_side.rrd`` (rerun: the policy's motion, with its contact forces, next to the
reference's, offset 1.5 m to the left).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from predyn.envs import rewards  # noqa: E402
from predyn.envs.base_env import GROUND_MU, PredynEnv  # noqa: E402
from predyn.envs.contact import ContactArea, carries_load  # noqa: E402
from predyn.envs.contact.ncm import linear_constraints_satisfied, ncm_constraint  # noqa: E402
from predyn.envs.env_config import EnvConfig  # noqa: E402
from predyn.envs.human.contact_areas import level_axis  # noqa: E402
from predyn.envs.human.joints import JOINT_NAMES  # noqa: E402
from predyn.envs.recording import record_motion  # noqa: E402
from predyn.envs.reference import Reference, load_reference  # noqa: E402
from predyn.envs.tasks import get_task  # noqa: E402
from predyn.rl.aim_correction import AimCorrection, TerminalAim  # noqa: E402
from predyn.rl.dataset import DatasetSample, InvalidDataset, reference_samples  # noqa: E402
from predyn.rl.scenarios import (  # noqa: E402
    ReferenceTable,
    Scenario,
    make_scenario_env,
    scenario_from_reference,
)
from predyn.rl.train import deterministic_actor, load_policy  # noqa: E402

FloatArray = NDArray[np.float64]

FIGURES = (
    "aim_error_deg",
    "aim_hold_deg",
    "effort",
    "discomfort",
    "min_ncm_margin_m",
    "infeasible_contact_share",
    "fell",
    "joint_error_deg",
    "wall_seconds",
)
"""The figures measured for both the policy and the solver (see the module docstring)."""
GOALS = {
    "training_joint_error_deg": 3.0,
    "training_no_fall_share": 0.95,
    "held_out_aim_error_deg": 1.0,
    "effort_ratio": 1.2,
    "speedup": 100.0,
}
"""Goals of the policies: joint error and falls on training references, aim error, effort
relative to the solver and speed-up per motion on held-out targets."""
AIM_PLOT_LEGEND_MAX = 12
"""Targets up to which ``aim.png`` names each line in a legend (more would hide the lines)."""
SIDE_OFFSET_M = 1.5
"""The reference is drawn this far to the left (+y) of the policy in the recording, m."""
PLOTTED_JOINTS = (
    "right_shoulder_flexion",
    "right_elbow_flexion",
    "left_shoulder_flexion",
    "left_elbow_flexion",
    "right_hip_flexion",
    "right_knee_flexion",
)
NCM_TOLERANCE = 1e-6
"""Tolerance of the solver's contact rows when counting infeasible samples, relative to the
larger of the wrench and the body weight (the solver's ``constraint_tol`` on rows scaled by
the body weight)."""
STARTS = ("reference", "task")


class InvalidEvaluation(ValueError):
    """The evaluation's options are wrong; the message says which and what is allowed."""


@dataclass
class Motion:
    """A motion sampled at frames: what the figures are computed from."""

    times: FloatArray  # (F,) s
    qpos: FloatArray  # (F, nq)
    joint_torques: FloatArray  # (F, 49) N m
    wrenches: FloatArray  # (F, n_areas, 6) world, about each area's site
    active: NDArray[np.bool_]  # (F, n_areas)
    feasible: NDArray[np.bool_]  # (F,)


def sight_error_deg(model: mujoco.MjModel, data: mujoco.MjData, target: FloatArray) -> float:
    """Angle between the sight line and the rear sight to ``target`` line, at ``data``, deg."""
    rear = data.site("rifle_rear_sight").xpos
    front = data.site("rifle_front_sight").xpos
    return math.degrees(rewards.sight_error(rear, front, target))


def _areas_at(env: PredynEnv, data: mujoco.MjData) -> list[ContactArea]:
    """Every task area as a horizontal rectangle at its site (as the environment builds them)."""
    areas = []
    for i, site in enumerate(env.area_sites):
        areas.append(
            ContactArea.rectangle(
                data.site_xpos[site].copy(),
                env.area_sizes[i],
                (0.0, 0.0, 1.0),
                level_axis(data.site_xmat[site].reshape(3, 3)),
                GROUND_MU,
                name=env.area_names[i],
            )
        )
    return areas


def motion_figures(
    env: PredynEnv,
    motion: Motion,
    target: FloatArray,
    duration_s: float,
    effort: float | None = None,
) -> dict[str, float]:
    """Aim error, effort, discomfort, NCM margin and infeasible share of a motion."""
    model = env.model
    data = mujoco.MjData(model)
    inside = motion.times <= duration_s + 1e-9
    t = motion.times[inside]
    q = motion.qpos[inside]
    if effort is None:
        effort = float(np.trapezoid(np.sum(motion.joint_torques[inside] ** 2, axis=1), t))
    discomfort = np.array(
        [rewards.joint_discomfort(row[7:], env.joint_lower, env.joint_upper) for row in q]
    )
    aim, hold = end_aim_deg(env, motion, target, duration_s)
    margin = math.inf
    for k in range(len(motion.times)):
        if not motion.active[k].any():
            continue
        data.qpos[:] = motion.qpos[k]
        mujoco.mj_kinematics(model, data)
        areas = _areas_at(env, data)
        for i in np.flatnonzero(motion.active[k]):
            wrench = motion.wrenches[k, i]
            if not carries_load(areas[i], wrench, env.body_weight_n):
                continue  # no NCM point
            margin = min(margin, ncm_constraint(areas[i], wrench).signed_distance)
    return {
        "aim_error_deg": aim,
        "aim_hold_deg": hold,
        "effort": effort,
        "discomfort": float(np.trapezoid(discomfort, t)) if len(t) > 1 else 0.0,
        "min_ncm_margin_m": margin if math.isfinite(margin) else -math.inf,
        "infeasible_contact_share": float(np.mean(~motion.feasible)),
    }


def sight_errors_deg(env: PredynEnv, qpos: FloatArray, target: FloatArray) -> FloatArray:
    """:func:`sight_error_deg` at every row of ``qpos`` ``(frames, nq)``, deg."""
    data = mujoco.MjData(env.model)
    out = np.empty(len(qpos))
    for k, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(env.model, data)
        out[k] = sight_error_deg(env.model, data, target)
    return out


def _end_frame(motion: Motion, duration_s: float) -> int:
    """Index of the motion's frame nearest ``duration_s`` (its last, if it ends before)."""
    return int(np.argmin(np.abs(motion.times - duration_s)))


def end_aim_deg(
    env: PredynEnv, motion: Motion, target: FloatArray, duration_s: float
) -> tuple[float, float]:
    """The aim errors at the task's end and the largest after it, deg (NaN without aim).

    ``aim_error_deg`` and ``aim_hold_deg``: the sight error at the motion's frame nearest
    ``duration_s``, and the largest from there on, in one pass over those frames.
    """
    if not env.task.aim:
        return math.nan, math.nan
    tail = sight_errors_deg(env, motion.qpos[_end_frame(motion, duration_s) :], target)
    return float(tail[0]), float(tail.max())


def solver_motion(env: PredynEnv, reference: Reference) -> Motion:
    """The reference's samples as a :class:`Motion` (contact rows checked at every one)."""
    data = mujoco.MjData(env.model)
    feasible = np.ones(len(reference.times), dtype=bool)
    index = [reference.area_names.index(a) for a in env.area_names]
    wrenches = reference.wrenches[:, index]
    active = reference.active[:, index]
    for k in range(len(reference.times)):
        data.qpos[:] = reference.qpos[k]
        mujoco.mj_kinematics(env.model, data)
        areas = _areas_at(env, data)
        for i in np.flatnonzero(active[k]):
            if not linear_constraints_satisfied(
                areas[i], wrenches[k, i], NCM_TOLERANCE, env.body_weight_n
            ):
                feasible[k] = False
    return Motion(reference.times, reference.qpos, reference.tau[:, 6:], wrenches, active, feasible)


@dataclass
class Episode:
    """One deterministic episode of the policy."""

    motion: Motion
    end: str
    """Why the episode ended: ``completed`` or what terminated it (:func:`end_reason`)."""
    joint_error_deg: float
    wall_seconds: float
    policy_seconds: float
    steps: int

    @property
    def fell(self) -> bool:
        """Terminated before the time limit (a fall, a forbidden contact or lost tracking)."""
        return self.end != "completed"


def end_reason(env: PredynEnv, info: Mapping[str, Any]) -> str:
    """What terminated an episode, from its last step's ``info`` (``completed`` if nothing).

    Lost tracking names the point furthest from the reference (the root or an end-effector
    site): a rifle's muzzle that swings off is not a fall, though it ends the episode as one
    does.
    """
    if info.get("unstable"):
        return "physics unstable"
    if info.get("forbidden_contact"):
        return "forbidden contact"
    if info.get("tracking_lost"):
        name, distance = max(env.tracking_errors().items(), key=lambda item: item[1])
        return f"lost tracking: {name} {distance:.2f} m off"
    return "completed"


def run_policy(
    model: Any, slot_env: Any, env: PredynEnv, table: ReferenceTable, seed: int = 0
) -> Episode:
    """Run the policy deterministically for one episode and record what the figures need.

    The actions are ``model.predict``'s (:func:`~predyn.rl.train.deterministic_actor`:
    the same numbers, without its bookkeeping).
    """
    act = deterministic_actor(model)
    obs, _ = slot_env.reset(seed=seed)
    times, qpos, torques, wrenches, active, feasible, errors = [], [], [], [], [], [], []
    times.append(env.time_s)
    qpos.append(env.data.qpos.copy())
    n_areas = len(env.area_names)
    torques.append(np.zeros(49))
    wrenches.append(np.zeros((n_areas, 6)))
    active.append(np.zeros(n_areas, dtype=bool))
    feasible.append(True)
    policy_seconds = 0.0
    start = time.perf_counter()
    while True:
        tick = time.perf_counter()
        action = act(obs)
        policy_seconds += time.perf_counter() - tick
        obs, _, terminated, truncated, info = slot_env.step(action)
        times.append(env.time_s)
        qpos.append(env.data.qpos.copy())
        torques.append(np.asarray(info["joint_torques"]))
        wrenches.append(np.asarray(info["contact_wrenches"]))
        active.append(np.array([a in info["active_areas"] for a in env.area_names]))
        feasible.append(bool(info["ncm_feasible"]))
        diff = env.data.qpos[7:] - table.joint_angles[table.at(env.step_count)]
        errors.append(math.degrees(math.sqrt(float(diff @ diff) / diff.size)))
        if terminated or truncated:
            break
    wall = time.perf_counter() - start
    end = end_reason(env, info) if terminated else "completed"
    motion = Motion(
        np.asarray(times),
        np.asarray(qpos),
        np.asarray(torques),
        np.asarray(wrenches),
        np.asarray(active),
        np.asarray(feasible),
    )
    return Episode(motion, end, float(np.mean(errors)), wall, policy_seconds, len(errors))


def residual_base(
    meta: dict[str, Any], sample: DatasetSample, trained: Sequence[DatasetSample] | None
) -> DatasetSample | None:
    """The training reference whose actions a residual policy corrects on ``sample``.

    ``trained``: the policy's training references (:func:`training_samples`). ``None`` for a
    policy without ``residual_rad``, or when ``sample`` is a training reference (its own
    actions). A held-out target runs on the nearest training target's actions (the same
    avatar's if any): its own reference is the solver's answer the policy stands in for.

    Raises:
        InvalidEvaluation: the policy's training references are not there.
    """
    if not float(meta.get("residual_rad", 0.0)):
        return None
    if not trained:
        raise InvalidEvaluation(
            "this policy corrects the actions of its training references (residual_rad), and "
            f"they are not at {meta.get('config', {}).get('references', [])}"
        )
    own = str(Path(sample.reference).resolve())
    if any(str(Path(t.reference).resolve()) == own for t in trained):
        return None
    same = [t for t in trained if t.avatar == sample.avatar] or list(trained)
    target = np.asarray(sample.target, dtype=float)
    return min(same, key=lambda t: float(np.linalg.norm(np.asarray(t.target) - target)))


def _policy_environment(
    task: str,
    sample: DatasetSample,
    meta: dict[str, Any],
    start: str,
    base: DatasetSample | None,
    noise_rad: float = 0.0,
    correction: tuple[AimCorrection, Any] | None = None,
) -> tuple[Any, PredynEnv]:
    """The policy's environment on ``sample``.

    ``base``: the reference whose actions a residual policy corrects there, if not the
    sample's own (:func:`residual_base`). ``correction``: the options of a terminal aim
    correction and the policy it predicts with (:class:`TerminalAim` outermost).
    """
    options = dict(meta.get("env_options", {}))
    options["reset_noise_rad"] = noise_rad
    scenario = scenario_from_reference(str(sample.reference), sample.id)
    residual_rad = float(meta.get("residual_rad", 0.0))
    if start == "task":
        if meta.get("observe_reference"):
            raise InvalidEvaluation(
                "start: 'task' runs without a reference, but this policy observes one"
            )
        if residual_rad:
            raise InvalidEvaluation(
                "start: 'task' runs without a reference, but this policy corrects a "
                "reference's actions (residual_rad)"
            )
        scenario = Scenario(None, scenario.avatar, list(sample.target), sample.id, scenario.rifle)
    slot = make_scenario_env(
        task,
        scenario,
        bool(meta.get("observe_reference")),
        "first",
        residual_rad,
        None if base is None else str(base.reference),
        **options,
    )
    if correction is not None:
        config, model = correction
        try:
            corrected = TerminalAim(slot.env, deterministic_actor(model), config)
        except ValueError as err:
            raise InvalidEvaluation(f"aim correction: {err}") from err
        return corrected, slot.unwrapped
    return slot.env, slot.unwrapped


def _means(rows: Sequence[dict[str, float]]) -> dict[str, float]:
    out = {}
    for key in rows[0]:
        values = np.array([r[key] for r in rows], dtype=float)
        finite = values[np.isfinite(values)]
        out[key] = float(np.mean(finite)) if len(finite) else float(values[0])
    return out


def training_samples(meta: dict[str, Any]) -> list[DatasetSample] | None:
    """The references the policy was trained on (``None``: unknown or not at hand)."""
    config = meta.get("config", {})
    try:
        return list(
            reference_samples(
                config.get("references", []), bool(config.get("include_unconverged", False))
            )
        )
    except InvalidDataset:
        return None


REFERENCE_EFFORT_RTOL = 1e-3
"""How far apart, relatively, a training reference's effort may be from the one the policy was
trained on and still count as the same motion. A solve converges to 1e-6 of its scaled
objective; on the kneel grid, two local optima of the same targets were 6.6 % apart."""


def training_reference_record(samples: Sequence[DatasetSample]) -> list[dict[str, Any]]:
    """Each training reference's path and its solve's dynamic effort, for ``policy.json``.

    By them :func:`training_reference_mismatch` knows the references again.
    """
    return [{"reference": str(s.reference), "effort": s.report.get("effort")} for s in samples]


def training_reference_mismatch(
    meta: dict[str, Any], trained: Sequence[DatasetSample] | None
) -> str | None:
    """Why the training references at hand are not the motions the policy was trained on.

    ``None``: they are, or nothing tells. The reference problems are not convex: solved again
    (on another machine, say), a target's solve may end at another local optimum, and a policy
    trained on one motion then plays another's first frame and, with ``residual_rad``,
    corrects another's actions. A policy written by
    ``predyn train`` keeps each reference's effort (:func:`training_reference_record`); for an
    older one, the mean solver effort of its recorded evaluation on its training references
    stands in.
    """
    if not trained:
        return None
    at_hand = {str(s.reference): s.report.get("effort") for s in trained}
    # (effort trained on, effort at hand) per reference, or of their means for an older policy
    pairs = [
        (float(kept["effort"]), float(at_hand[str(kept.get("reference"))]))
        for kept in meta.get("training_references") or []
        if kept.get("effort") is not None and at_hand.get(str(kept.get("reference"))) is not None
    ]
    per_reference = bool(pairs)
    if not per_reference:
        recorded = meta.get("evaluation", {}).get("training", {})
        effort = recorded.get("solver", {}).get("effort")
        efforts = [e for e in at_hand.values() if e is not None]
        if recorded.get("references_are") != "training" or effort is None or not efforts:
            return None
        if len(efforts) != recorded.get("targets", len(efforts)):
            return None
        pairs = [(float(effort), float(np.mean(efforts)))]
    gaps = [abs(now - kept) / abs(kept) for kept, now in pairs]
    worst = int(np.argmax(gaps))
    gap = gaps[worst]
    if gap <= REFERENCE_EFFORT_RTOL:
        return None
    kept, now = pairs[worst]
    if per_reference:
        off = sum(g > REFERENCE_EFFORT_RTOL for g in gaps)
        what = f"{off} of {len(pairs)} have another effort (up to {now:,.0f} where it was "
        what += f"{kept:,.0f})"
    else:
        what = f"their mean effort is {now:,.0f}, where it was {kept:,.0f}"
    return (
        f"these are not the training references the policy was trained on: {what}, "
        f"{100 * gap:.1f} % apart. Solved again, the problems ended at other local optima; "
        "the policy plays these motions' first frames"
        + (" and corrects their actions" if float(meta.get("residual_rad", 0.0)) else "")
        + ", so what it does on them is not what it was trained to do"
    )


def _completed_ratios(rows: Sequence[dict[str, Any]]) -> tuple[float, float, float]:
    """Effort ratio and the two speed-ups over the targets whose episode completed.

    The speed-ups are against the solver's wall time and against its solve alone
    (``solve_seconds``; NaN if a completed target has none). NaN throughout when no episode
    completed. A motion cut short costs less effort and time than a whole one: counted in, a
    fall would bring the policy nearer the effort goal and further past the speed goal.
    """
    done = [r for r in rows if r["end"] == "completed"]
    if not done:
        return math.nan, math.nan, math.nan

    def total(who: str, figure: str) -> float:
        return float(sum(r[who][figure] for r in done))

    effort = total("solver", "effort")
    wall = total("policy", "wall_seconds")
    effort_ratio = total("policy", "effort") / effort if effort > 0 else math.nan
    if not wall > 0:
        return effort_ratio, math.nan, math.nan
    solver_wall, solves = total("solver", "wall_seconds"), total("solver", "solve_seconds")
    return effort_ratio, solver_wall / wall, solves / wall


def _goals(
    policy: dict[str, float],
    rows: Sequence[dict[str, Any]],
    noisy_completed: float | None = None,
    kind: str = "unknown",
) -> dict[str, Any]:
    """The goals' values and whether each is met.

    A goal ``applies`` where ``kind`` (the references' kind, as ``references_are``) is the one
    it is for, or is unknown or mixed.
    """
    effort_ratio, speedup, speedup_solve = _completed_ratios(rows)
    goals = {
        "aim_error_deg": {
            "for": "held-out",
            "value": policy["aim_error_deg"],
            "goal": f"< {GOALS['held_out_aim_error_deg']}",
            "met": bool(policy["aim_error_deg"] < GOALS["held_out_aim_error_deg"]),
        },
        "effort_ratio": {
            "for": "held-out",
            "value": effort_ratio,
            "goal": f"<= {GOALS['effort_ratio']} over the completed targets",
            "met": bool(effort_ratio <= GOALS["effort_ratio"]),
        },
        "speedup": {
            "for": "held-out",
            "value": speedup,
            "goal": f">= {GOALS['speedup']:.0f} over the completed targets",
            "met": bool(speedup >= GOALS["speedup"]),
        },
        "speedup_solve": {
            "for": "held-out",
            "value": speedup_solve,
            "goal": f">= {GOALS['speedup']:.0f} against the solves alone, the build left out",
            "met": bool(speedup_solve >= GOALS["speedup"]),
        },
        "joint_error_deg": {
            "for": "training",
            "value": policy["joint_error_deg"],
            "goal": f"< {GOALS['training_joint_error_deg']}",
            "met": bool(policy["joint_error_deg"] < GOALS["training_joint_error_deg"]),
        },
        "no_fall_share": {
            "for": "training",
            "value": 1.0 - policy["fell"],
            "goal": f">= {GOALS['training_no_fall_share']}",
            "met": bool(1.0 - policy["fell"] >= GOALS["training_no_fall_share"]),
        },
    }
    if noisy_completed is not None:
        goals["no_fall_share_noisy"] = {
            "for": "training",
            "value": noisy_completed,
            "goal": f">= {GOALS['training_no_fall_share']}",
            "met": bool(noisy_completed >= GOALS["training_no_fall_share"]),
        }
    for goal in goals.values():
        goal["applies"] = kind not in ("training", "held-out") or goal["for"] == kind
    return goals


def _table(rows: list[dict[str, Any]], means: dict[str, dict[str, float]]) -> str:
    header = f"{'target':>22s} {'who':6s} " + " ".join(f"{k[:12]:>12s}" for k in FIGURES)
    lines = [header]

    def line(label: str, who: str, figures: dict[str, float]) -> str:
        return f"{label:>22s} {who:6s} " + " ".join(f"{figures[k]:12.4g}" for k in FIGURES)

    for row in rows:
        label = f"{row['id']} {tuple(round(v, 2) for v in row['target'])}"
        lines.append(line(label, "policy", row["policy"]))
        lines.append(line("", "solver", row["solver"]))
    lines.append(line("mean", "policy", means["policy"]))
    lines.append(line("", "solver", means["solver"]))
    return "\n".join(lines)


def _finite(value: float) -> float:
    """``value``, or NaN (not drawn) when infinite."""
    return value if math.isfinite(value) else math.nan


def _plot_metrics(rows: list[dict[str, Any]], path: Path) -> Path:
    fig, axes = plt.subplots(3, 3, figsize=(13, 10))
    x = np.arange(len(rows))
    for ax, key in zip(axes.ravel(), FIGURES, strict=True):
        policy = [_finite(r["policy"][key]) for r in rows]
        solver = [_finite(r["solver"][key]) for r in rows]
        ax.bar(x - 0.2, policy, 0.4, label="policy")
        ax.bar(x + 0.2, solver, 0.4, label="solver")
        ax.set_title(key, fontsize=9)
        ax.set_xticks(x, [r["id"] for r in rows], fontsize=7, rotation=90)
        if key == "wall_seconds" and all(v > 0 for v in policy + solver if math.isfinite(v)):
            ax.set_yscale("log")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("policy against solver on the evaluation targets")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


@dataclass
class AimTrace:
    """The sight line's error over time of one target's policy motion and solver motion."""

    id: str
    times: FloatArray
    policy_deg: FloatArray
    solver_times: FloatArray
    solver_deg: FloatArray


def aim_trace(
    env: PredynEnv, sample_id: str, motion: Motion, solved: Motion, target: FloatArray
) -> AimTrace:
    """The :class:`AimTrace` of a target: :func:`sight_errors_deg` at every frame of both."""
    return AimTrace(
        sample_id,
        motion.times,
        sight_errors_deg(env, motion.qpos, target),
        solved.times,
        sight_errors_deg(env, solved.qpos, target),
    )


def _plot_aim(traces: Sequence[AimTrace], duration_s: float, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(9, 5))
    for trace in traces:
        line = ax.plot(trace.times, trace.policy_deg, label=trace.id)
        ax.plot(trace.solver_times, trace.solver_deg, "--", color=line[0].get_color())
    ax.axvline(duration_s, color="0.5", lw=0.8)
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_ylim(bottom=0.0)
    ax.set(xlabel="time (s)", ylabel="sight line off the target (deg)")
    ax.set_title("aim error: policy (solid), solver (dashed); the task's end (grey)")
    if len(traces) <= AIM_PLOT_LEGEND_MAX:
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _plot_joints(episode: Episode, table: ReferenceTable, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(9, 5))
    for name in PLOTTED_JOINTS:
        j = JOINT_NAMES.index(name)
        line = ax.plot(episode.motion.times, np.degrees(episode.motion.qpos[:, 7 + j]), label=name)
        steps = min(len(table.times), len(episode.motion.times))
        ax.plot(
            table.times[:steps],
            np.degrees(table.joint_angles[:steps, j]),
            "--",
            color=line[0].get_color(),
        )
    ax.set(xlabel="time (s)", ylabel="joint angle (deg)")
    ax.set_title("policy (solid), reference (dashed)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def record_side_by_side(
    env: PredynEnv, episode: Episode, table: ReferenceTable, path: Path
) -> Path:
    """A rerun recording of the policy's motion next to the reference (offset to the left)."""
    parent = mujoco.MjSpec.from_string(env.human.mjcf)
    parent.attach(
        mujoco.MjSpec.from_string(env.human.mjcf),
        prefix="reference/",
        frame=parent.worldbody.add_frame(),
    )
    model = parent.compile()
    nq = env.model.nq
    frames = len(episode.motion.times)
    reference = np.empty((frames, nq))
    qpos_ref = table.reference.qpos
    for j in range(nq):
        reference[:, j] = np.interp(episode.motion.times, table.reference.times, qpos_ref[:, j])
    reference[:, 3:7] /= np.linalg.norm(reference[:, 3:7], axis=1, keepdims=True)
    reference[:, 1] += SIDE_OFFSET_M
    both = np.concatenate([episode.motion.qpos, reference], axis=1)
    data = mujoco.MjData(env.model)
    arrows = {}
    for i, name in enumerate(env.area_names):
        per_frame = np.zeros((frames, 2, 3))
        for k in range(frames):
            wrench = episode.motion.wrenches[k, i]
            if episode.motion.active[k, i] and wrench[2] > 1e-6:
                data.qpos[:] = episode.motion.qpos[k]
                mujoco.mj_kinematics(env.model, data)
                center = data.site_xpos[env.area_sites[i]]
                per_frame[k, 0] = center + np.array([-wrench[4], wrench[3], 0.0]) / wrench[2]
                per_frame[k, 1] = wrench[:3] * 1e-3
        arrows[f"policy_force/{name}"] = per_frame
    return record_motion(model, both, episode.motion.times, path, arrows=arrows)


def evaluate(
    policy: str | Path,
    references: Sequence[str | Path],
    out: str | Path,
    start: str = "reference",
    include_unconverged: bool = False,
    record: bool = True,
    progress: Callable[[str], object] = print,
    noisy_starts: int = 0,
    start_noise_rad: float | None = None,
    aim_correction: AimCorrection | None = None,
) -> dict[str, Any]:
    """Evaluate ``policy`` on every reference of ``references``; write and return eval.json.

    ``noisy_starts`` more episodes per target start with joint noise of ``start_noise_rad``
    (``None``: the environments' default ``reset_noise_rad``; see the module docstring).
    ``aim_correction``: every episode runs with this terminal aim correction
    (:class:`~predyn.rl.aim_correction.TerminalAim`; its time is in the policy's wall time).

    Raises:
        InvalidEvaluation: a bad option, no reference, or references of another task.
    """
    if start not in STARTS:
        raise InvalidEvaluation(f"start: {start!r} is not allowed; use one of {STARTS}")
    if isinstance(noisy_starts, bool) or not isinstance(noisy_starts, int) or noisy_starts < 0:
        raise InvalidEvaluation(
            f"noisy_starts: {noisy_starts!r} is not allowed; use a whole number >= 0"
        )
    if start_noise_rad is None:
        start_noise_rad = EnvConfig.reset_noise_rad
    if not (math.isfinite(start_noise_rad) and start_noise_rad > 0.0):
        raise InvalidEvaluation(
            f"start_noise_rad: {start_noise_rad!r} is not allowed; use a number > 0"
        )
    model, meta = load_policy(policy)
    task = str(meta["task"])
    correction = None if aim_correction is None else (aim_correction, model)
    if correction is not None and not get_task(task).aim:
        raise InvalidEvaluation(f"aim correction: task {task!r} has no aim")
    samples = list(reference_samples(references, include_unconverged))
    if not samples:
        raise InvalidEvaluation(
            f"references: no usable reference in {[str(r) for r in references]}"
            + ("" if include_unconverged else " (converged ones only; see --include-unconverged)")
        )
    trained = training_samples(meta)
    mismatch = training_reference_mismatch(meta, trained)
    if mismatch is not None:
        progress(f"warning: {mismatch}")
    if trained is None:
        kind = "unknown"
    else:
        trained_on = {str(Path(s.reference).resolve()) for s in trained}
        seen = {str(Path(s.reference).resolve()) in trained_on for s in samples}
        kind = "training" if seen == {True} else "held-out" if seen == {False} else "mixed"
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    first: tuple[PredynEnv, Episode, ReferenceTable] | None = None
    aims: list[AimTrace] = []
    for sample in samples:
        reference = load_reference(sample.reference)
        if reference.task != task:
            raise InvalidEvaluation(
                f"references: {sample.reference} is a {reference.task!r} motion; the policy "
                f"is for {task!r}"
            )
        base = residual_base(meta, sample, trained)
        slot_env, env = _policy_environment(task, sample, meta, start, base, 0.0, correction)
        table = ReferenceTable(reference, env)
        target = np.asarray(sample.target, dtype=float)
        episode = run_policy(model, slot_env, env, table)
        duration = env.task.duration_s
        policy_figures = motion_figures(env, episode.motion, target, duration)
        policy_figures |= {
            "fell": float(episode.fell),
            "joint_error_deg": episode.joint_error_deg,
            "wall_seconds": episode.wall_seconds,
            "policy_seconds": episode.policy_seconds,
            "solve_seconds": math.nan,
        }
        solver_effort = reference.solver.get("effort")
        solved = solver_motion(env, reference)
        solver_figures = motion_figures(
            env,
            solved,
            target,
            duration,
            None if solver_effort is None else float(solver_effort),
        )
        wall = sample.report.get("wall_seconds", sample.report.get("solve_seconds"))
        solver_figures |= {
            "fell": 0.0,
            "joint_error_deg": 0.0,
            "wall_seconds": math.nan if wall is None else float(wall),
            "policy_seconds": math.nan,
            "solve_seconds": float(sample.report.get("solve_seconds", math.nan)),
        }
        row = {
            "id": sample.id,
            "target": list(sample.target),
            "avatar": sample.avatar,
            "reference": str(sample.reference),
            "solver_converged": sample.success,
            "residual_base": None if base is None else base.id,
            "steps": episode.steps,
            "end": episode.end,
            "policy": policy_figures,
            "solver": solver_figures,
        }
        if correction is not None:
            row["aim_correction"] = slot_env.last
        progress(
            f"{sample.id}: aim error {policy_figures['aim_error_deg']:.2f} deg (solver "
            f"{solver_figures['aim_error_deg']:.2f}), joint error "
            f"{policy_figures['joint_error_deg']:.2f} deg, "
            + (f"ended at step {episode.steps} ({episode.end})" if episode.fell else "completed")
            + f", {episode.wall_seconds:.2f} s"
        )
        if correction is not None and slot_env.last is not None:
            solve = slot_env.last
            progress(
                f"  aim correction ({solve['status']}): predicted aim error at T "
                + " -> ".join(f"{a:.2f}" for a in solve["predicted_aim_deg"])
                + " deg"
                + (
                    ", largest in the hold "
                    + " -> ".join(f"{a:.2f}" for a in solve["predicted_hold_deg"])
                    + f" deg (iteration {solve['chosen_iteration']} played)"
                    if "predicted_hold_deg" in solve
                    else ""
                )
                + f", {1000 * solve['seconds']:.0f} ms"
            )
        if noisy_starts:
            row["noisy"] = _noisy_episodes(
                model,
                task,
                sample,
                meta,
                start,
                base,
                table,
                noisy_starts,
                start_noise_rad,
                correction,
            )
            progress(
                f"  with start noise {start_noise_rad:g} rad: {row['noisy']['completed']} of "
                f"{noisy_starts} completed"
            )
        rows.append(row)
        if env.task.aim:
            aims.append(aim_trace(env, sample.id, episode.motion, solved, target))
        if first is None:
            first = (env, episode, table)
        else:
            slot_env.close()
    means = {
        "policy": _means([r["policy"] for r in rows]),
        "solver": _means([r["solver"] for r in rows]),
    }
    noisy_completed = None
    if noisy_starts:
        noisy_completed = sum(r["noisy"]["completed"] for r in rows) / (noisy_starts * len(rows))
    result: dict[str, Any] = {
        "policy": str(policy),
        "task": task,
        "start": start,
        "references_are": kind,
        "training_references_differ": mismatch,
        "aim_correction": None if aim_correction is None else aim_correction.summary(),
        "targets": rows,
        "mean": means,
        "goals": _goals(means["policy"], rows, noisy_completed, kind),
    }
    if noisy_starts:
        result["noisy_starts"] = {
            "episodes_per_target": noisy_starts,
            "start_noise_rad": start_noise_rad,
            "completed_share": noisy_completed,
        }
    paths = {"eval": out / "eval.json", "metrics plot": _plot_metrics(rows, out / "metrics.png")}
    env, episode, table = cast(tuple[PredynEnv, Episode, ReferenceTable], first)
    paths["joints plot"] = _plot_joints(episode, table, out / "joints.png")
    if aims:
        paths["aim plot"] = _plot_aim(aims, env.task.duration_s, out / "aim.png")
    if record:
        paths["recording"] = record_side_by_side(env, episode, table, out / "side_by_side.rrd")
    result["files"] = {k: str(v) for k, v in paths.items()}
    (out / "eval.json").write_text(json.dumps(result, indent=2, default=_json_number))
    for line in _table(rows, means).splitlines():
        progress(line)
    progress(f"these are {kind} references (the policy's .json lists its training references)")
    if mismatch is not None:
        progress(f"warning: {mismatch}")
    for name, goal in result["goals"].items():
        verdict = "met" if goal["met"] else "not met"
        if not goal["applies"]:
            verdict = f"not judged on these {kind} references"
        progress(
            f"goal {name}: {goal['value']:.4g} ({goal['goal']} on {goal['for']} references): "
            + verdict
        )
    for label, path in paths.items():
        progress(f"  {label:<14} {path}")
    return result


def _noisy_episodes(
    model: Any,
    task: str,
    sample: DatasetSample,
    meta: dict[str, Any],
    start: str,
    base: DatasetSample | None,
    table: ReferenceTable,
    episodes: int,
    noise_rad: float,
    correction: tuple[AimCorrection, Any] | None = None,
) -> dict[str, Any]:
    """``episodes`` more episodes of one target, their starts perturbed (seeds 1..episodes)."""
    slot_env, env = _policy_environment(task, sample, meta, start, base, noise_rad, correction)
    runs = [run_policy(model, slot_env, env, table, seed=seed) for seed in range(1, episodes + 1)]
    slot_env.close()
    return {
        "completed": sum(not run.fell for run in runs),
        "steps": [run.steps for run in runs],
        "ends": [run.end for run in runs],
    }


@dataclass
class PolicyCheck:
    """A policy's episodes on its training references, as :func:`evaluate` plays them.

    Each reference from its first frame, and ``noisy_starts`` starts with the environments'
    start noise (seeds 1..N). ``starts`` holds, per reference, the policy's environment
    without and with that noise (:func:`_policy_environment`), its table and its target.
    """

    starts: list[tuple[tuple[Any, PredynEnv], tuple[Any, PredynEnv], ReferenceTable, FloatArray]]
    noisy_starts: int

    def run(self, policy: Any) -> dict[str, Any]:
        """What ``policy`` does from the starts.

        The episodes played and completed, their steps, the mean joint error (deg), and of
        the first-frame episodes that reach the task's duration the mean aim error there and
        the mean of their largest from there on, as ``aim_hold_deg`` (deg; NaN if none does,
        or on a task without aim).
        """
        episodes, aims, holds = [], [], []
        for first, noisy, table, target in self.starts:
            for seed in range(self.noisy_starts + 1):
                slot_env, env = first if seed == 0 else noisy
                episode = run_policy(policy, slot_env, env, table, seed)
                episodes.append(episode)
                duration = env.task.duration_s
                if seed == 0 and env.task.aim and episode.motion.times[-1] >= duration - 1e-9:
                    aim, hold = end_aim_deg(env, episode.motion, target, duration)
                    aims.append(aim)
                    holds.append(hold)
        return {
            "episodes": len(episodes),
            "completed": sum(not e.fell for e in episodes),
            "steps": [e.steps for e in episodes],
            "joint_error_deg": float(np.mean([e.joint_error_deg for e in episodes])),
            "aim_error_deg": float(np.mean(aims)) if aims else math.nan,
            "aim_hold_deg": float(np.mean(holds)) if holds else math.nan,
        }

    def close(self) -> None:
        """Close the environments."""
        for first, noisy, _, _ in self.starts:
            first[0].close()
            noisy[0].close()


def training_check(meta: dict[str, Any], noisy_starts: int) -> PolicyCheck:
    """The :class:`PolicyCheck` of a policy described by ``meta`` (its ``policy.json``).

    Raises:
        InvalidEvaluation: its training references are not at hand.
    """
    samples = training_samples(meta)
    if not samples:
        raise InvalidEvaluation("the check plays the policy's training references: none found")
    task = str(meta["task"])
    starts = []
    for sample in samples:
        first = _policy_environment(task, sample, meta, "reference", None)
        noisy = _policy_environment(
            task, sample, meta, "reference", None, EnvConfig.reset_noise_rad
        )
        reference = cast(Reference, first[1].reference)
        table = ReferenceTable(reference, first[1])
        starts.append((first, noisy, table, np.asarray(sample.target, dtype=float)))
    return PolicyCheck(starts, noisy_starts)


def plot_rounds(
    rounds: Sequence[Mapping[str, Any]],
    kept: str,
    path: Path,
    refits: Sequence[Mapping[str, Any]] = (),
) -> Path:
    """Each cloning round's check (``rounds[i]["check"]``) and each refit's, the kept fit marked.

    ``kept``: the kept fit's name (``"fit"`` of its figures: ``"round R"`` or ``"refit I"``).
    """
    fits = (*rounds, *refits)
    labels = [str(r["fit"]) for r in fits]
    ticks = [str(int(r["round"])) for r in rounds] + [f"f{int(r['refit'])}" for r in refits]
    checks = [r["check"] for r in fits]
    index = list(range(len(checks)))
    panels = (
        ("completed, policy alone", [c["completed"] / c["episodes"] for c in checks]),
        ("mean joint error, deg", [c["joint_error_deg"] for c in checks]),
        ("aim error at the task's end, deg", [c["aim_error_deg"] for c in checks]),
    )
    fig, axes = plt.subplots(1, 3, figsize=(12 + 0.25 * len(refits), 3.5))
    for ax, (title, values) in zip(axes, panels, strict=True):
        ax.plot(index[: len(rounds)], values[: len(rounds)], "o-", label="rounds")
        if refits:
            ax.plot(index[len(rounds) :], values[len(rounds) :], "s", label="refits")
        if kept in labels:
            at = labels.index(kept)
            ax.plot([at], [values[at]], "r*", markersize=14, label="kept")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("round (f: refit of all pairs)" if refits else "round")
        ax.set_xticks(index, ticks)
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].axhline(0.95, color="grey", linestyle=":", label="goal 95 %")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"each fit's policy on the training references ({checks[0]['episodes']} episodes)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _json_number(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")
