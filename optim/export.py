"""From a solution to a reference file and its contact figures (NCM, friction, margins)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import mujoco
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import lsq_linear

from predyn.envs.contact import (
    ContactArea,
    NonCoplanarAreas,
    carries_load,
    friction_constraint,
    ncm_constraint,
    shift_wrench,
    stability_margins,
    torsion_constraint,
    zmp_partition,
)
from predyn.envs.contact import zmp as zmp_point
from predyn.envs.human.contact_areas import level_axis
from predyn.envs.reference import MARGIN_NAMES, Reference, describe
from predyn.optim.dynamics import euler_rate_matrix, euler_rate_matrix_dot, qpos_from_coordinates
from predyn.optim.problem import ZMP_DISTANCE_EPS_M, PredictiveProblem, corner_offsets
from predyn.optim.solve import Solution, join_solutions


class ContactFigures(NamedTuple):
    """How well the contact wrenches of a motion meet the seed's constraints."""

    min_ncm_margin_m: float
    """Smallest signed distance of an NCM point inside its area, m (negative: outside)."""
    max_friction_ratio: float
    """Largest ``|F_t| / F_n`` over active areas and nodes (to compare with mu)."""
    ncm_violation_max: float
    """Largest violation of the linear NCM, friction and torsion rows, in N."""
    torsion_satisfied: bool
    """Whether eq. 7.8.6 (exact torsion bound) holds everywhere."""
    margins: NDArray[np.float64]  # (N, 10), N and N m
    zmp: NDArray[np.float64]  # (N, 3), nan where the areas are not coplanar and horizontal
    ncm_points: NDArray[np.float64]  # (N, n_areas, 3), nan where the area carries nothing


def world_areas(
    problem: PredictiveProblem, qpos: NDArray[np.float64], data: mujoco.MjData | None = None
) -> list[ContactArea]:
    """Every contact area of the task placed where the body puts it at ``qpos``.

    A flat area in its site's frame, a rounded one level (``problem.level_areas``): the frames
    of the solver's wrenches.

    ``data`` is reused (and left with the kinematics of ``qpos``) when given.
    """
    model = problem.human.mj_model
    data = mujoco.MjData(model) if data is None else data
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    areas = []
    for area, level in zip(problem.body_areas, problem.level_areas, strict=True):
        site = data.site(f"{area.name}_area")
        rot = site.xmat.reshape(3, 3)
        normal, axis = ((0.0, 0.0, 1.0), level_axis(rot)) if level else (rot[:, 2], rot[:, 0])
        areas.append(
            ContactArea.rectangle(
                center=tuple(site.xpos),
                size=area.size,
                normal=tuple(normal),
                axis=tuple(axis),
                mu=problem.config.mu,
                name=area.name,
            )
        )
    return areas


def zmp_guess(problem: PredictiveProblem, x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``x`` (another solve's motion and wrenches, ``problem.pack``-ed) as the ZMP method has it.

    At every node with contact: the ground reaction of ``x``'s wrenches and its ZMP on the
    ground plane, the uniform partition of that reaction among the areas down
    (:func:`~predyn.envs.contact.zmp_partition` with the solver's smoothing length, as
    :meth:`PredictiveProblem._zmp_constraints` writes it) and support weights that place the
    ZMP (least squares within [0, 1]: the nearest point of the support polygon when the ZMP
    lies outside). The motion is kept, so the ZMP method's rows hold at the result wherever
    its reaction pushes and its ZMP lies in the polygon, which an NCM solve's does for areas
    on the ground (its wrenches' centres of pressure lie in their areas). Nodes whose reaction
    does not push keep their wrenches and uniform weights.
    """
    if problem.config.contact != "zmp":
        raise ValueError(f"zmp_guess needs contact='zmp', not {problem.config.contact!r}")
    control, wrench = problem.unpack(x)
    wrench = wrench.copy()
    scale = problem.wrench_scale
    q_nodes = np.asarray(problem.q_nodes_fn(x)[0])
    data = mujoco.MjData(problem.human.mj_model)
    origin = np.zeros(3)
    weights = []
    for k, on in enumerate(problem.active):
        down = np.flatnonzero(on)
        if not len(down):
            continue
        placed = world_areas(problem, qpos_from_coordinates(q_nodes[k], problem.base), data)
        areas = [placed[a] for a in down]
        reaction = np.zeros(6)  # of x's wrenches, world frame, about the origin
        for area, a in zip(areas, down, strict=True):
            r, w = area.rotation, wrench[6 * a : 6 * a + 6, k] * scale
            reaction += shift_wrench(np.concatenate([r @ w[:3], r @ w[3:]]), area.center, origin)
        n_corners = problem.n_support_corners[k]
        if reaction[2] <= 0.0:
            weights.append(np.full(n_corners, 1.0 / n_corners))
            continue
        zmp = np.array([-reaction[4] / reaction[2], reaction[3] / reaction[2], 0.0])
        partition = zmp_partition(
            -reaction, origin, areas, zmp_point=zmp, distance_eps=ZMP_DISTANCE_EPS_M
        )
        corners = []
        for area, a, w in zip(areas, down, partition.wrenches, strict=True):
            r = area.rotation
            wrench[6 * a : 6 * a + 3, k] = r.T @ w[:3] / scale[:3]
            wrench[6 * a + 3 : 6 * a + 6, k] = r.T @ w[3:] / scale[3:]
            corners += [
                (area.center + r @ o)[:2] for o in corner_offsets(problem.body_areas[a].size)
            ]
        # The weights' sum (1) counts as a position of 10 m: kept when the ZMP is outside.
        # BVLS (an active-set method) places a ZMP inside the polygon exactly.
        rows = np.vstack([np.array(corners).T, np.full(n_corners, 10.0)])
        target = np.append(zmp[:2], 10.0)
        weights.append(lsq_linear(rows, target, bounds=(0.0, 1.0), method="bvls").x)
    return np.concatenate([control.T.ravel(), wrench.T.ravel(), *weights])


def contact_figures(problem: PredictiveProblem, solution: Solution) -> ContactFigures:
    """NCM, friction and torsion checks, the ten margins and the ZMP at every node.

    The NCM points, the smallest margin and the largest friction ratio are those of the
    loaded areas (:func:`~predyn.envs.contact.carries_load`).
    """
    n_nodes, n_areas = solution.active.shape
    margins = np.full((n_nodes, len(MARGIN_NAMES)), np.nan)
    zmp = np.full((n_nodes, 3), np.nan)
    points = np.full((n_nodes, n_areas, 3), np.nan)
    min_margin, max_ratio, worst, torsion_ok = np.inf, 0.0, 0.0, True
    model = problem.human.mj_model
    data = mujoco.MjData(model)
    for k in range(n_nodes):
        areas = world_areas(problem, solution.qpos[k], data)
        active = [a for a in range(n_areas) if solution.active[k, a]]
        if not active:
            continue
        mujoco.mj_comPos(model, data)
        com = data.subtree_com[1].copy()
        ige = np.zeros(6)
        for a in active:
            w = solution.wrenches[k, a]
            area = areas[a]
            ige[:3] -= w[:3]
            ige[3:] -= w[3:] + np.cross(area.center - com, w[:3])
            rows = np.asarray(area.constraint_matrix) @ area.to_local(w)
            worst = max(worst, float(np.max(-rows, initial=0.0)))
            if not carries_load(area, w, problem.weight):
                continue  # no NCM point, no friction ratio (its linear rows are checked)
            ncm = ncm_constraint(area, w)
            points[k, a] = ncm.point
            min_margin = min(min_margin, ncm.signed_distance)
            max_ratio = max(max_ratio, friction_constraint(area, w).ratio)
            torsion_ok &= torsion_constraint(area, w).satisfied
        margins[k] = stability_margins(ige, com, [areas[a] for a in active]).as_array()
        try:
            zmp[k] = zmp_point(ige, com, [areas[a] for a in active])
        except (NonCoplanarAreas, ValueError):
            pass  # the ZMP is defined only for coplanar areas (sec. 3.2)
    return ContactFigures(
        float(min_margin), float(max_ratio), float(worst), bool(torsion_ok), margins, zmp, points
    )


def mujoco_velocities(
    q: NDArray[np.float64],
    qd: NDArray[np.float64],
    qdd: NDArray[np.float64],
    base: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """MuJoCo ``qvel`` and ``qacc`` from solver coordinates and their rates.

    The Euler angles are about ``base`` (if any); MuJoCo's angular rates are in the pelvis
    frame, ``base^T`` of the Euler one.
    """
    qvel, qacc = qd.copy(), qdd.copy()
    e = euler_rate_matrix(q[3:6])
    e_dot = euler_rate_matrix_dot(q[3:6], qd[3:6])
    to_pelvis = np.eye(3) if base is None else base.T
    qvel[3:6] = to_pelvis @ e @ qd[3:6]
    qacc[3:6] = to_pelvis @ (e @ qdd[3:6] + e_dot @ qd[3:6])
    return qvel, qacc


REFERENCE_RATE_HZ = 100.0
"""Samples per second of a reference file between the solver's nodes (:func:`dense_motion`)."""


def dense_motion(
    problem: PredictiveProblem,
    solution: Solution,
    figures: ContactFigures,
    rate_hz: float = REFERENCE_RATE_HZ,
) -> tuple[Solution, NDArray[np.float64]]:
    """The solved motion at ``rate_hz`` and at every node, and its margins there.

    A motion's nodes are a fifth of a second apart or more; between them the solver's motion
    is its B-spline, which a line through the nodes misses by many degrees in a quick motion
    (kneeling: 26 deg at worst). Here the coordinates, their rates and accelerations are the
    spline's at each sample; each area's contact wrench (in its frame) is interpolated
    linearly between the nodes around the sample (and turned into the world by the problem's
    dynamics, in the frame the solver has it in), and the torques are the problem's own
    dynamics with both, so the base residual, zero at the nodes, need not be zero between
    them (it is at the solver's :attr:`~predyn.optim.problem.SolverConfig.interval_points`).
    Between two nodes an area is down, and carries a wrench, where it is down at both
    (:meth:`~predyn.optim.problem.PredictiveProblem.interval_wrench_mask`). The margins
    (computed at the nodes) are interpolated linearly, the smaller of the two where one is
    not finite. At the nodes everything equals ``solution`` and ``figures.margins``.

    Returns the motion as a :class:`Solution` on the new times (statistics unchanged) and the
    margins, ``(T, 10)``.
    """
    grid = problem.grid
    nodes = grid.times
    uniform = np.linspace(0.0, grid.duration, int(round(grid.duration * rate_hz)) + 1)
    apart = np.min(np.abs(uniform[:, None] - nodes[None, :]), axis=1) > 1e-9
    times = np.sort(np.concatenate([nodes, uniform[apart]]))
    control, wrench = problem.unpack(solution.x)
    q = grid.basis(times) @ control
    qd = grid.basis(times, 1) @ control
    qdd = grid.basis(times, 2) @ control
    k = np.clip(np.searchsorted(nodes, times, side="right") - 1, 0, len(nodes) - 2)
    s = (times - nodes[k]) / (nodes[k + 1] - nodes[k])
    n_areas = len(problem.area_names)
    scale = np.tile(problem.wrench_scale, n_areas)[:, None]
    between = np.array([problem.interval_wrench_mask(j) for j in range(len(nodes) - 1)])
    active = np.where(
        ((s > 0.0) & (s < 1.0))[:, None],
        between[k],
        np.where((s >= 1.0)[:, None], solution.active[k + 1], solution.active[k]),
    )
    local = ((1.0 - s) * wrench[:, k] + s * wrench[:, k + 1]) * scale  # (6 n, T)
    local *= np.repeat(active, 6, axis=1).T  # only the areas down carry a wrench
    tau = np.empty_like(q)
    world = np.zeros((len(times), n_areas, 6))
    for i in range(len(times)):
        node = int(k[i]) + int(s[i] >= 1.0)
        fn = problem.node_fns[problem.node_attachment[node]]
        w = local[:, i].reshape(n_areas, 6).T if n_areas else np.zeros((6, 1))
        tau_i, _, _, _, wrench_i = fn(q[i], qd[i], qdd[i], w)
        tau[i] = np.asarray(tau_i).ravel()
        world[i] = np.asarray(wrench_i).T[:n_areas]
    left, right = figures.margins[k], figures.margins[k + 1]
    both = np.isfinite(left) & np.isfinite(right)
    with np.errstate(invalid="ignore"):
        lerp = (1.0 - s)[:, None] * left + s[:, None] * right
    margins = np.where(both, lerp, np.minimum(left, right))
    margins[s <= 0.0] = left[s <= 0.0]
    margins[s >= 1.0] = right[s >= 1.0]
    qpos = np.array([qpos_from_coordinates(row, problem.base) for row in q])
    dense = solution._replace(
        times=times, q=q, qd=qd, qdd=qdd, qpos=qpos, tau=tau, wrenches=world, active=active
    )
    return dense, margins


def to_reference(
    problem: PredictiveProblem,
    solution: Solution,
    figures: ContactFigures,
    extra: dict[str, Any] | None = None,
    task: str = "",
) -> Reference:
    """The solution as a reference file in MuJoCo's conventions.

    Sampled at :data:`REFERENCE_RATE_HZ` between its nodes (:func:`dense_motion`); ``task``
    names the reference's task (by default the problem's).
    """
    return _reference(problem, *dense_motion(problem, solution, figures), extra, task)


def chain_reference(parts: Sequence[tuple[PredictiveProblem, Solution]], task: str) -> Reference:
    """Consecutive solved parts as one reference file (``prone``: the two of going prone).

    Each part is sampled on its own spline (:func:`dense_motion`), then they are joined as
    :func:`~predyn.optim.solve.join_solutions` joins them, each later part's first sample (the
    last one's end) dropped.
    """
    dense = [dense_motion(p, s, contact_figures(p, s)) for p, s in parts]
    solution = join_solutions([d for d, _ in dense])
    margins = np.concatenate([m if i == 0 else m[1:] for i, (_, m) in enumerate(dense)])
    return _reference(parts[-1][0], solution, margins, None, task)


def _reference(
    problem: PredictiveProblem,
    solution: Solution,
    margins: NDArray[np.float64],
    extra: dict[str, Any] | None,
    task: str,
) -> Reference:
    vel = [
        mujoco_velocities(q, qd, qdd, problem.base)
        for q, qd, qdd in zip(solution.q, solution.qd, solution.qdd, strict=True)
    ]
    solver = {
        "status": solution.status,
        "success": solution.success,
        "iterations": solution.iterations,
        "solve_seconds": solution.seconds,
        "objective": solution.objective,
        "effort": solution.effort,
        "discomfort": solution.discomfort,
        "max_violation": solution.max_violation,
        "contact": problem.config.contact,
        "mu": problem.config.mu,
        "azimuth_deg": problem.config.azimuth_deg,
    } | (extra or {})
    return Reference(
        task=task or problem.task.name,
        times=solution.times,
        qpos=solution.qpos,
        qvel=np.array([v[0] for v in vel]),
        qacc=np.array([v[1] for v in vel]),
        tau=solution.tau,
        area_names=solution.area_names,
        wrenches=solution.wrenches,
        active=solution.active,
        margins=margins,
        target=problem.target,
        avatar=describe(problem.human.avatar),
        rifle=describe(problem.human.rifle),
        solver=solver,
    )


def join_figures(
    parts: list[ContactFigures], area_names: list[tuple[str, ...]], joined: tuple[str, ...]
) -> ContactFigures:
    """Contact figures of consecutive parts as one motion.

    As :func:`predyn.optim.solve.join_solutions`: each later part's first node is dropped and
    the areas are re-indexed to ``joined``.
    """
    margins, zmp, points = [], [], []
    for i, (f, names) in enumerate(zip(parts, area_names, strict=True)):
        keep = slice(0 if i == 0 else 1, None)
        margins.append(f.margins[keep])
        zmp.append(f.zmp[keep])
        p = np.full((len(f.zmp[keep]), len(joined), 3), np.nan)
        for a, name in enumerate(names):
            p[:, joined.index(name)] = f.ncm_points[keep, a]
        points.append(p)
    return ContactFigures(
        min_ncm_margin_m=float(min(f.min_ncm_margin_m for f in parts)),
        max_friction_ratio=float(max(f.max_friction_ratio for f in parts)),
        ncm_violation_max=float(max(f.ncm_violation_max for f in parts)),
        torsion_satisfied=all(f.torsion_satisfied for f in parts),
        margins=np.concatenate(margins),
        zmp=np.concatenate(zmp),
        ncm_points=np.concatenate(points),
    )
