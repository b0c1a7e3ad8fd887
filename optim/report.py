"""What a solve writes: reference.npz, solution.npz, report.json, plots and a rerun recording."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from predyn.envs.contact import StabilityMargins  # noqa: E402
from predyn.envs.contact.plot import ContactFrame, plot_frames  # noqa: E402
from predyn.envs.human.joints import JOINT_NAMES  # noqa: E402
from predyn.envs.recording import record_motion  # noqa: E402
from predyn.optim.dynamics import N_BASE  # noqa: E402
from predyn.optim.export import (  # noqa: E402
    ContactFigures,
    chain_reference,
    to_reference,
    world_areas,
)
from predyn.optim.problem import PredictiveProblem  # noqa: E402
from predyn.optim.solve import Solution, largest_violations, solution_bytes  # noqa: E402

PLOTTED_JOINTS = (
    "lumbar_flexion",
    "upper_thoracic_axial_rotation",
    "lower_neck_flexion",
    "right_shoulder_flexion",
    "right_shoulder_abduction",
    "right_elbow_flexion",
    "left_shoulder_flexion",
    "left_elbow_flexion",
    "right_hip_flexion",
    "right_knee_flexion",
    "right_ankle_dorsiflexion",
    "right_toe_flexion",
    "left_hip_flexion",
    "left_knee_flexion",
    "left_ankle_dorsiflexion",
)
SUMMARY_KEYS = (
    "task",
    "npoa_angle_deg",
    "aim_error_deg",
    "effort",
    "discomfort",
    "peak_torque",
    "min_ncm_margin",
    "max_friction_ratio",
    "ncm_violation_max",
    "solver_status",
    "iterations",
    "solve_seconds",
)
"""The report figures ``predyn solve`` prints on screen."""
FORCE_ARROW_M_PER_N = 1e-3
"""Length of a contact-force arrow in the recording per newton, m."""


def npoa_angle_deg(problem: PredictiveProblem, qpos: NDArray[np.float64]) -> float:
    """Angle of the body to the right of the target line on the ground, degrees.

    The target line runs from the rifle's rear sight to the target (seed sec. 5.9-5.10). The
    body's direction is the task's foot (standing, kneeling), or, for a task with a
    :attr:`~predyn.envs.tasks.spec.TaskSpec.body_line` (prone, sec. 6.12), the horizontal
    line from its first body to its second (pelvis to upper thorax: toward the head).
    """
    import mujoco

    model = problem.human.mj_model
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    if problem.task.body_line is not None:
        tail, head = problem.task.body_line
        foot = data.body(head).xpos[:2] - data.body(tail).xpos[:2]
    else:
        foot = data.site(f"{problem.task.foot_area}_area").xmat.reshape(3, 3)[:2, 0]
    line = problem.target[:2] - data.site("rifle_rear_sight").xpos[:2]
    foot, line = foot / np.linalg.norm(foot), line / np.linalg.norm(line)
    return float(np.degrees(np.arctan2(foot[0] * line[1] - foot[1] * line[0], foot @ line)))


def aim_error_deg(problem: PredictiveProblem, qpos: NDArray[np.float64]) -> float:
    """Angle between the sight line and the line from the rear sight to the target, degrees."""
    import mujoco

    model = problem.human.mj_model
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    rear, front = data.site("rifle_rear_sight").xpos, data.site("rifle_front_sight").xpos
    sight, aim = front - rear, problem.target - rear
    cos = sight @ aim / (np.linalg.norm(sight) * np.linalg.norm(aim))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def _motion_figures(solution: Solution, figures: ContactFigures) -> dict[str, Any]:
    """Effort, discomfort, torques and contact figures of a motion, for its report."""
    joint_tau = solution.tau[:, N_BASE:]
    return {
        "effort": solution.effort,
        "discomfort": solution.discomfort,
        "objective": solution.objective,
        "peak_torque": float(np.max(np.abs(joint_tau))),
        "peak_torque_joint": JOINT_NAMES[int(np.argmax(np.max(np.abs(joint_tau), axis=0)))],
        "min_ncm_margin": figures.min_ncm_margin_m,
        "max_friction_ratio": figures.max_friction_ratio,
        "ncm_violation_max": figures.ncm_violation_max,
        "torsion_exact_satisfied": figures.torsion_satisfied,
        "min_stability_margin": float(np.nanmin(figures.margins)),
    }


def build_report(
    problem: PredictiveProblem, solution: Solution, figures: ContactFigures
) -> dict[str, Any]:
    """The figures of ``report.json``."""
    return {
        "task": problem.task.name,
        "avatar": problem.human.avatar.name,
        "target": problem.target.tolist(),
        "npoa_angle_deg": npoa_angle_deg(problem, solution.qpos[-1]),
        "aim_error_deg": aim_error_deg(problem, solution.qpos[-1]) if problem.task.aim else None,
        **_motion_figures(solution, figures),
        "base_residual_max": float(np.max(np.abs(solution.tau[:, :N_BASE]))),
        "solver_status": solution.status,
        "success": solution.success,
        "iterations": solution.iterations,
        "solve_seconds": solution.seconds,
        "max_constraint_violation": solution.max_violation,
        "largest_violations": largest_violations(problem, solution.x),
        "contact": problem.config.contact,
        "azimuth_deg": problem.config.azimuth_deg,
        "mu": problem.config.mu,
        "solver_options": dataclasses.asdict(problem.config),
        "nodes": int(problem.grid.n_nodes),
        "control_points": int(problem.grid.n_control),
        "armor": list(problem.human.avatar.armor),
        "stock_length_m": problem.human.rifle.stock_length,
    }


def plot_motion(problem: PredictiveProblem, solution: Solution, out: Path) -> list[Path]:
    """Joint angles, joint torques and contact wrenches against time (PNG files)."""
    t = solution.times
    index = [JOINT_NAMES.index(j) for j in PLOTTED_JOINTS]
    paths = []
    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    for j in index:
        axes[0].plot(t, np.degrees(solution.q[:, N_BASE + j]), label=JOINT_NAMES[j])
        axes[1].plot(t, solution.tau[:, N_BASE + j], label=JOINT_NAMES[j])
    axes[0].set(xlabel="time (s)", ylabel="joint angle (deg)", title="joint angles")
    axes[1].set(xlabel="time (s)", ylabel="joint torque (N m)", title="joint torques")
    axes[1].legend(fontsize=7, ncol=2, loc="best")
    fig.suptitle(f"{problem.task.name}: {problem.human.avatar.name}")
    fig.tight_layout()
    paths.append(out / "joints.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for a, name in enumerate(solution.area_names):
        w = np.where(solution.active[:, a, None], solution.wrenches[:, a], np.nan)
        line = axes[0].plot(t, w[:, 2], label=f"{name} Fz")[0]
        axes[0].plot(t, w[:, 0], "--", color=line.get_color(), lw=0.8)
        axes[1].plot(t, np.linalg.norm(w[:, 3:], axis=1), color=line.get_color(), label=name)
    axes[0].set(ylabel="force (N): Fz solid, Fx dashed", title="contact wrenches (world frame)")
    axes[1].set(xlabel="time (s)", ylabel="|moment| about the area centre (N m)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "contact_wrenches.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def plot_contact_frames(
    problem: PredictiveProblem, solution: Solution, figures: ContactFigures, path: Path
) -> Path:
    """Areas with their NCM points, the ZMP where defined, and the margins over time."""
    frames = []
    for k in range(len(solution.times)):
        areas = world_areas(problem, solution.qpos[k])
        on = np.flatnonzero(solution.active[k])
        zmp = figures.zmp[k] if np.all(np.isfinite(figures.zmp[k])) else None
        margins = (
            StabilityMargins(*figures.margins[k])
            if np.all(np.isfinite(figures.margins[k]) | np.isinf(figures.margins[k]))
            else None
        )
        frames.append(ContactFrame([areas[a] for a in on], solution.wrenches[k, on], zmp, margins))
    return plot_frames(frames, path, title=f"{problem.task.name}: contact areas, NCM points, ZMP")


def record(
    problem: PredictiveProblem,
    solution: Solution,
    figures: ContactFigures,
    path: Path,
    frames: int = 61,
) -> Path:
    """A rerun recording of the motion with contact forces as arrows (1 mm per N)."""
    times = np.linspace(0.0, solution.times[-1], frames)
    grid = problem.grid
    q_dense = grid.basis(times) @ grid.fit(solution.q)
    from predyn.optim.dynamics import qpos_from_coordinates

    qpos = np.array([qpos_from_coordinates(row, problem.base) for row in q_dense])
    arrows = {}
    for a, name in enumerate(solution.area_names):
        per_frame = np.zeros((frames, 2, 3))
        for i, t in enumerate(times):
            k = int(np.argmin(np.abs(solution.times - t)))
            if solution.active[k, a]:
                origin = figures.ncm_points[k, a]
                if np.all(np.isfinite(origin)):
                    per_frame[i, 0] = origin
                    per_frame[i, 1] = solution.wrenches[k, a, :3] * FORCE_ARROW_M_PER_N
        arrows[f"force/{name}"] = per_frame
    return record_motion(problem.human.mj_model, qpos, times, path, arrows=arrows)


def chain_report(
    name: str,
    parts: list[tuple[PredictiveProblem, Solution, dict[str, Any]]],
    n_parts: int,
    joined: Solution,
    figures: ContactFigures,
) -> dict[str, Any]:
    """The report of a chained task: the figures of the whole motion and of every part.

    The natural point of aim angle and the aim error are those of the last part solved.
    """
    problem, _, last = parts[-1]
    return {
        "task": name,
        "avatar": problem.human.avatar.name,
        "target": problem.target.tolist(),
        "npoa_angle_deg": last["npoa_angle_deg"],
        "aim_error_deg": last["aim_error_deg"],
        **_motion_figures(joined, figures),
        "solver_status": joined.status,
        "success": joined.success and len(parts) == n_parts,
        "iterations": joined.iterations,
        "solve_seconds": joined.seconds,
        "max_constraint_violation": joined.max_violation,
        "duration_s": float(joined.times[-1]),
        "parts_solved": len(parts),
        "parts": [{"name": p.task.name, **report} for p, _, report in parts],
        "contact": problem.config.contact,
        "solver_options": dataclasses.asdict(problem.config),
        "stock_length_m": problem.human.rifle.stock_length,
    }


def write_chain_outputs(
    parts: list[tuple[PredictiveProblem, Solution]],
    joined: Solution,
    figures: ContactFigures,
    report: dict[str, Any],
    out: Path,
    reference_parts: int = 0,
    reference_task: str = "",
    frames_per_second: float = 20.0,
) -> dict[str, Path]:
    """Outputs of a chained task in ``out``.

    report.json, joint plots and one recording of the whole motion (each frame drawn with its
    part's rifle attachment); with ``reference_parts``, the first so many parts joined as the
    reference of ``reference_task`` (``prone``: going prone, for ``predyn/Prone-v0``).
    """
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    report_path = out / "report.json"
    report_path.write_text(json.dumps(report, indent=2))
    paths["report"] = report_path
    problem = parts[-1][0]
    joints, wrenches = plot_motion(problem, joined, out)
    paths["joints plot"], paths["wrenches plot"] = joints, wrenches
    if 0 < reference_parts <= len(parts):
        reference = chain_reference(parts[:reference_parts], reference_task)
        paths["reference"] = reference.save(out / "reference.npz")
    qpos, times, models = [], [], []
    offset = 0.0
    for problem_i, solution_i in parts:
        grid = problem_i.grid
        n = max(2, int(round(grid.duration * frames_per_second)) + 1)
        t = np.linspace(0.0, grid.duration, n)
        from predyn.optim.dynamics import qpos_from_coordinates

        dense = grid.basis(t) @ grid.fit(solution_i.q)
        qpos += [qpos_from_coordinates(row, problem_i.base) for row in dense]
        times += list(t + offset)
        for t_k in t:
            k = int(np.argmin(np.abs(grid.times - t_k)))
            models.append(problem_i.humans[problem_i.node_attachment[k]].mj_model)
        offset += grid.duration
    paths["recording"] = record_motion(
        models[0], np.array(qpos), np.array(times), out / "motion.rrd", frame_models=models
    )
    return paths


def write_outputs(
    problem: PredictiveProblem,
    solution: Solution,
    figures: ContactFigures,
    report: dict[str, Any],
    out: Path,
) -> dict[str, Path]:
    """Write every output of a solve into ``out``; returns the paths by label."""
    out.mkdir(parents=True, exist_ok=True)
    reference = to_reference(
        problem, solution, figures, extra={"npoa_angle_deg": report["npoa_angle_deg"]}
    )
    paths = {"reference": reference.save(out / "reference.npz")}
    paths["solution"] = out / "solution.npz"
    paths["solution"].write_bytes(solution_bytes(solution))
    report_path = out / "report.json"
    report_path.write_text(json.dumps(report, indent=2))
    paths["report"] = report_path
    joints, wrenches = plot_motion(problem, solution, out)
    paths["joints plot"], paths["wrenches plot"] = joints, wrenches
    paths["contact plot"] = plot_contact_frames(problem, solution, figures, out / "contact.png")
    paths["recording"] = record(problem, solution, figures, out / "motion.rrd")
    return paths
