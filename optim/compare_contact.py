"""ZMP-method contact wrenches against their re-partition under the NCM constraints (ch. 9).

The ZMP method (sec. 4.6) splits the ground reaction uniformly among the areas on the ground,
which gives wrenches that non-adhesive areas cannot exert (Corollary 8.1; seed tables 9.4-9.5).
Chapter 9 keeps the motion and the total ground reaction of every node and re-partitions that
total among the same areas under the NCM (eq. 7.7.16), friction (7.8.1) and torsion (7.8.8)
constraints (tables 9.9-9.10); the joint torques of the same motion change with the wrenches,
and the seed's summed squared torques of going prone drop by a factor of about 1.8 (sec. 9.5).

Here, per node: the areas are placed by MuJoCo's kinematics (:func:`world_areas`); the total
ground reaction is that of the ZMP method's wrenches, as an IGE wrench about the centre of mass;
:func:`~predyn.envs.contact.repartition` solves the exact QP with the ``"effort"`` objective
(the sum of squared joint torques). Its data come from the problem's own dynamics: torques are
affine in the wrench variables, so ``tau_free`` (no contact) and the contact Jacobians are read
exactly from ``problem.tau_fn`` with unit wrench perturbations, and the torques after are
``problem.tau_fn`` of the decision vector with the new wrenches written back.

Segments: a motion solved as several consecutive problems (the seed's going prone is two
subtasks) is compared as one, each segment's times offset by the durations before it; areas
are the union of the segments' areas, in order of first appearance.

Where no feasible re-partition exists (the motion cannot be produced with these areas,
friction and torsion), the node is flagged and the least-violating wrenches of
:func:`repartition` are used, so the torques after carry a base residual there.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, NamedTuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from predyn.envs.contact import (  # noqa: E402
    ContactArea,
    friction_constraint,
    ncm_constraint,
    repartition,
    shift_wrench,
    torsion_constraint,
)
from predyn.envs.human.joints import JOINT_NAMES  # noqa: E402
from predyn.envs.human.model import HumanModel  # noqa: E402
from predyn.optim.dynamics import N_BASE  # noqa: E402
from predyn.optim.export import world_areas  # noqa: E402
from predyn.optim.predict import CHAINS, predict, predict_chain  # noqa: E402
from predyn.optim.problem import PredictiveProblem, SolverConfig  # noqa: E402
from predyn.optim.solve import Solution  # noqa: E402

NCM_TOLERANCE_M = 1e-6
"""How far outside its area an NCM point may lie and still pass, m."""
FORCE_TOLERANCE_N = 1e-6
"""Absolute tolerance of the friction inequalities, N."""
MOMENT_TOLERANCE_NM = 1e-6
"""Absolute tolerance of the torsion inequalities, N m."""
COMPARED_PARTS = 2
"""Parts of a chained task compared (``prone``: the two problems of going prone, ch. 9)."""
SEED_EFFORT_RATIO = 1.8
"""The seed's drop of the summed squared joint torques of going prone (sec. 9.5)."""
COMPONENTS = ("F1", "F2", "F3", "M1", "M2", "M3")
"""Wrench components in the area frame (``e3`` the normal into the body), about its centre."""


class NotZMPMethod(ValueError):
    """A solution to compare was not solved with the ZMP method (``contact="zmp"``)."""


class WrenchChecks(NamedTuple):
    """NCM, friction and torsion checks of contact wrenches, per node and area.

    Entries of areas off the ground are NaN (numbers) or False (flags); use ``on_ground``.
    """

    ncm: NDArray[np.bool_]
    """NCM constraint (def. 7.2, eq. 7.7.16): ``F3 > 0``, NCM point in the area, (N, n)."""
    ncm_distance_m: NDArray[np.float64]
    """Signed distance of the NCM point to the area boundary (positive inside), m; ``-inf``
    where ``F3 <= 0`` (no NCM point), (N, n)."""
    ncm_outside_m: NDArray[np.float64]
    """How far the NCM point lies outside the area (0 inside, ``inf`` if ``F3 <= 0``), m."""
    friction: NDArray[np.bool_]
    """Coulomb cone (eq. 7.8.1), (N, n)."""
    friction_ratio: NDArray[np.float64]
    """``|F_t| / F3``: the friction coefficient the wrench needs (``inf`` if ``F3 <= 0``)."""
    friction_excess_n: NDArray[np.float64]
    """``max(0, |F_t| - mu F3)``, N."""
    torsion: NDArray[np.bool_]
    """Exact torsion bound ``|M3'| <= mu_t R F3`` (eq. 7.8.6), (N, n)."""
    torsion_linear: NDArray[np.bool_]
    """Linear torsion bound (eq. 7.8.8), the one the re-partition QP imposes, (N, n)."""
    torsion_excess_nm: NDArray[np.float64]
    """``max(0, |M3'| - mu_t R F3)``, N m (NaN where there is no NCM point)."""
    normal_force_n: NDArray[np.float64]
    """``F3``, N, (N, n)."""
    marked: NDArray[np.bool_]
    """Area-frame components that break a constraint (the seed's highlighted cells):
    ``F3`` when it pulls, ``M1``/``M2`` for the NCM point, ``F1, F2`` for friction, ``M3`` for
    torsion (7.8.6), (N, n, 6)."""


class ContactComparison(NamedTuple):
    """ZMP-method wrenches and their NCM re-partition over a motion (concatenated segments)."""

    segments: tuple[tuple[PredictiveProblem, Solution], ...]
    """The compared problems and their ZMP-method solutions."""
    segment: NDArray[np.int_]
    """Segment of each node, (N,)."""
    node: NDArray[np.int_]
    """Node index within its segment, (N,)."""
    times: NDArray[np.float64]
    """Node times, each segment offset by the durations before it, s, (N,)."""
    weights: NDArray[np.float64]
    """The segments' quadrature weights (``problem.grid.weights``), s, (N,)."""
    area_names: tuple[str, ...]
    """Union of the segments' contact areas, (n,)."""
    area_sizes_m: NDArray[np.float64]
    """Length along ``e1`` and width along ``e2`` of each area, m, (n, 2)."""
    on_ground: NDArray[np.bool_]
    """Which areas are on the ground at each node, (N, n)."""
    com: NDArray[np.float64]
    """Whole-body centre of mass, world, m, (N, 3)."""
    ige_wrench: NDArray[np.float64]
    """IGE wrench about the CoM, world frame (minus the total ground reaction), (N, 6)."""
    zmp_wrenches: NDArray[np.float64]
    """ZMP method's wrenches, world frame, about each area centre (NaN off the ground),
    (N, n, 6)."""
    zmp_local: NDArray[np.float64]
    """The same in each area's frame (normal as third axis), (N, n, 6)."""
    zmp_checks: WrenchChecks
    repartitioned_wrenches: NDArray[np.float64]
    """Re-partitioned wrenches (least-violating where infeasible), world frame, (N, n, 6)."""
    repartitioned_local: NDArray[np.float64]
    """The same in each area's frame, (N, n, 6)."""
    repartitioned_checks: WrenchChecks
    feasible: NDArray[np.bool_]
    """Whether a re-partition meeting every constraint exists (True with no area down), (N,)."""
    violation_n: NDArray[np.float64]
    """Least balance violation of an infeasible node (``Repartition.violation``), N; 0 else."""
    status: tuple[str, ...]
    """How :func:`repartition` solved each node (``""`` with no area down)."""
    tau_before: NDArray[np.float64]
    """Torques with the ZMP wrenches, (N, nv); rows 0-5 the base residual."""
    tau_after: NDArray[np.float64]
    """Torques of the same motion with the re-partitioned wrenches, (N, nv)."""
    x_after: tuple[NDArray[np.float64], ...]
    """Each segment's decision vector with the re-partitioned wrenches written back."""
    sum_sq_before: NDArray[np.float64]
    """Sum of squared joint torques (rows 6 on) before, N^2 m^2, (N,)."""
    sum_sq_after: NDArray[np.float64]
    """The same after, (N,)."""
    effort_before: float
    """Integrated joint effort ``sum_k w_k sum tau^2`` before, N^2 m^2 s."""
    effort_after: float
    """The same after, N^2 m^2 s."""
    effort_ratio: float
    """``effort_before / effort_after`` (the seed's "reduced by a factor of 1.8")."""


class _Segment(NamedTuple):
    """One segment's comparison, in its own area order."""

    com: NDArray[np.float64]
    ige: NDArray[np.float64]
    zmp: NDArray[np.float64]
    zmp_local: NDArray[np.float64]
    new: NDArray[np.float64]
    new_local: NDArray[np.float64]
    zmp_checks: list[list[dict[str, Any] | None]]
    new_checks: list[list[dict[str, Any] | None]]
    feasible: NDArray[np.bool_]
    violation: NDArray[np.float64]
    status: list[str]
    tau_before: NDArray[np.float64]
    tau_after: NDArray[np.float64]
    x_after: NDArray[np.float64]


def with_wrenches(
    problem: PredictiveProblem, x: NDArray[np.float64], scaled: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``x`` with its wrench variables replaced by ``scaled`` (scaled local, (6 n, N)).

    The control points and (ZMP method) support weights are kept.
    """
    start = problem.n_control_vars
    out = np.array(x, dtype=float)
    out[start : start + scaled.size] = scaled.T.ravel()  # node-major, as in problem.pack
    return out


def torque_map(
    problem: PredictiveProblem, x: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Torques with no contact and their derivatives in the scaled local wrenches.

    Returns ``tau_free`` (N, nv) and ``d tau / d s`` (N, n_areas, nv, 6), read from
    ``problem.tau_fn`` (torques are affine in the wrenches, and node ``k``'s torques depend on
    node ``k``'s wrenches only, so one unit perturbation per component serves every node).
    """
    n_areas, n_nodes = len(problem.area_names), problem.grid.n_nodes
    scaled = np.zeros((6 * n_areas, n_nodes))
    tau_free = np.asarray(problem.tau_fn(with_wrenches(problem, x, scaled))).T  # (N, nv)
    derivative = np.zeros((n_nodes, n_areas, problem.nv, 6))
    for a in range(n_areas):
        for j in range(6):
            scaled[:] = 0.0
            scaled[6 * a + j] = 1.0
            tau = np.asarray(problem.tau_fn(with_wrenches(problem, x, scaled))).T
            derivative[:, a, :, j] = tau - tau_free
    return tau_free, derivative


def _block_rotation(area: ContactArea) -> NDArray[np.float64]:
    rot = np.zeros((6, 6))
    rot[:3, :3] = rot[3:, 3:] = area.rotation  # world <- local, for [F; M]
    return rot


def _check(area: ContactArea, wrench: NDArray[np.float64]) -> dict[str, Any]:
    """One wrench's checks, keyed by the fields of :class:`WrenchChecks`."""
    local = area.to_local(wrench)
    ncm = ncm_constraint(area, wrench, tol=NCM_TOLERANCE_M)
    friction = friction_constraint(area, wrench, tol=FORCE_TOLERANCE_N)
    torsion = torsion_constraint(area, wrench, tol=MOMENT_TOLERANCE_NM)
    f3 = float(local[2])
    marked = np.zeros(6, dtype=bool)
    if f3 <= 0.0:
        marked[2] = True
    elif not ncm.satisfied:
        v = np.array([-local[4] / f3, local[3] / f3])  # NCM point in the plane (eq. 7.6.2)
        lo, hi = area.vertices.min(axis=0), area.vertices.max(axis=0)
        beyond = (v < lo - NCM_TOLERANCE_M) | (v > hi + NCM_TOLERANCE_M)
        marked[4] = beyond[0] or not beyond.any()  # M2 moves it along e1
        marked[3] = beyond[1] or not beyond.any()  # M1 along e2
    if not friction.cone_satisfied:
        marked[:2] = True
    if not torsion.satisfied:
        marked[5] = True
    return {
        "ncm": ncm.satisfied,
        "ncm_distance_m": ncm.signed_distance,
        "ncm_outside_m": max(0.0, -ncm.signed_distance),
        "friction": friction.cone_satisfied,
        "friction_ratio": friction.ratio,
        "friction_excess_n": max(0.0, float(np.hypot(local[0], local[1])) - area.mu * f3),
        "torsion": torsion.satisfied,
        "torsion_linear": torsion.linear_satisfied,
        "torsion_excess_nm": (
            max(0.0, abs(torsion.normal_moment) - area.torsion_mu * torsion.radius * f3)
            if f3 > 0.0
            else np.nan
        ),
        "normal_force_n": f3,
        "marked": marked,
    }


def _compare_segment(problem: PredictiveProblem, solution: Solution) -> _Segment:
    """Re-partition every node of one ZMP-method solution (see the module docstring)."""
    n_nodes, n_areas = problem.grid.n_nodes, len(problem.area_names)
    x = solution.x
    tau_before = np.asarray(problem.tau_fn(x)).T  # (N, nv)
    zmp = np.asarray(problem.wrench_fn(x)).T.reshape(n_nodes, n_areas, 6)
    tau_free, derivative = torque_map(problem, x)
    inv_scale = 1.0 / problem.wrench_scale  # (6,)
    model = problem.human.mj_model
    data = mujoco.MjData(model)
    com = np.zeros((n_nodes, 3))
    ige = np.zeros((n_nodes, 6))
    zmp_local = np.full((n_nodes, n_areas, 6), np.nan)
    new = np.full((n_nodes, n_areas, 6), np.nan)
    new_local = np.full((n_nodes, n_areas, 6), np.nan)
    scaled_new = np.zeros((6 * n_areas, n_nodes))
    zmp_checks: list[list[dict[str, Any] | None]] = []
    new_checks: list[list[dict[str, Any] | None]] = []
    feasible = np.ones(n_nodes, dtype=bool)
    violation = np.zeros(n_nodes)
    status = [""] * n_nodes
    for k in range(n_nodes):
        areas = world_areas(problem, solution.qpos[k], data)
        mujoco.mj_comPos(model, data)
        com[k] = data.subtree_com[1]
        on = np.flatnonzero(problem.active[k])
        zmp_checks.append([None] * n_areas)
        new_checks.append([None] * n_areas)
        if not len(on):
            continue
        down = [areas[a] for a in on]
        ige[k] = -sum((shift_wrench(zmp[k, a], areas[a].center, com[k]) for a in on), np.zeros(6))
        jacobians = np.array(  # (n_on, 6, nv): tau = tau_free - sum J^T w
            [-_block_rotation(areas[a]) @ (inv_scale[:, None] * derivative[k, a].T) for a in on]
        )
        result = repartition(
            ige[k],
            com[k],
            down,
            "effort",
            tau_free=tau_free[k, N_BASE:],
            jacobians=jacobians[:, :, N_BASE:],
        )
        feasible[k], violation[k], status[k] = result.feasible, result.violation, result.status
        if result.feasible:
            violation[k] = 0.0
        for i, a in enumerate(on):
            area = areas[a]
            zmp_local[k, a] = area.to_local(zmp[k, a])
            new[k, a] = result.wrenches[i]
            new_local[k, a] = area.to_local(result.wrenches[i])
            scaled_new[6 * a : 6 * a + 6, k] = new_local[k, a] * inv_scale
            zmp_checks[k][a] = _check(area, zmp[k, a])
            new_checks[k][a] = _check(area, new[k, a])
    x_after = with_wrenches(problem, x, scaled_new)
    tau_after = np.asarray(problem.tau_fn(x_after)).T
    zmp[~problem.active] = np.nan
    return _Segment(
        com,
        ige,
        zmp,
        zmp_local,
        new,
        new_local,
        zmp_checks,
        new_checks,
        feasible,
        violation,
        status,
        tau_before,
        tau_after,
        x_after,
    )


def _validate(problem: PredictiveProblem, solution: Solution, index: int) -> None:
    if problem.config.contact != "zmp":
        raise NotZMPMethod(
            f"segment {index} was solved with contact={problem.config.contact!r}; the "
            'comparison re-partitions ZMP-method wrenches: solve with SolverConfig(contact="zmp") '
            "(an NCM solution already meets the constraints, and its wrenches are the optimiser's)"
        )
    if solution.x.shape != problem.lbx.shape or solution.qpos.shape[0] != problem.grid.n_nodes:
        raise ValueError(
            f"segment {index}: the solution ({solution.x.shape[0]} variables, "
            f"{solution.qpos.shape[0]} nodes) is not one of this problem "
            f"({problem.lbx.shape[0]} variables, {problem.grid.n_nodes} nodes)"
        )


def _check_arrays(per_node: list[list[dict[str, Any] | None]], n_areas: int) -> WrenchChecks:
    """Per-node lists of :func:`_check` results (None off the ground) as arrays."""
    n_nodes = len(per_node)
    flags = ("ncm", "friction", "torsion", "torsion_linear")
    fields: dict[str, NDArray[Any]] = {
        name: np.zeros((n_nodes, n_areas), dtype=bool)
        if name in flags
        else np.full((n_nodes, n_areas), np.nan)
        for name in WrenchChecks._fields
    }
    fields["marked"] = np.zeros((n_nodes, n_areas, 6), dtype=bool)
    for k, row in enumerate(per_node):
        for a, entry in enumerate(row):
            if entry is not None:
                for name, value in entry.items():
                    fields[name][k, a] = value
    return WrenchChecks(**fields)


def compare_contact(
    segments: Sequence[tuple[PredictiveProblem, Solution]],
) -> ContactComparison:
    """Compare the ZMP method's wrenches of a motion with their NCM re-partition.

    Args:
        segments: consecutive ``(problem, solution)`` pairs of one motion, each solved with
            ``SolverConfig(contact="zmp")`` (one pair for a single problem).

    Returns:
        The :class:`ContactComparison` of every node of every segment.

    Raises:
        NotZMPMethod: a segment's problem does not use the ZMP method.
        ValueError: no segments, or a solution that does not belong to its problem.
    """
    if not segments:
        raise ValueError("compare_contact needs at least one (problem, solution) segment")
    for i, (problem, solution) in enumerate(segments):
        _validate(problem, solution, i)
    names: list[str] = []
    sizes: list[tuple[float, float]] = []
    for problem, _ in segments:
        for area in problem.body_areas:
            if area.name not in names:
                names.append(area.name)
                sizes.append((float(area.size[0]), float(area.size[1])))
    n = len(names)
    parts, columns = [], []
    segment_of, node_of, times, weights = [], [], [], []
    offset = 0.0
    for i, (problem, solution) in enumerate(segments):
        parts.append(_compare_segment(problem, solution))
        columns.append([names.index(a) for a in problem.area_names])
        n_nodes = problem.grid.n_nodes
        segment_of.append(np.full(n_nodes, i))
        node_of.append(np.arange(n_nodes))
        times.append(problem.grid.times + offset)
        weights.append(problem.grid.weights)
        offset += problem.grid.duration

    def spread(values: list[NDArray[np.float64]], fill: float, tail: tuple[int, ...]) -> Any:
        """Per-segment (N_i, n_i, ...) arrays into one (N, n, ...) in the union's columns."""
        out = np.full((sum(len(v) for v in values), n, *tail), fill)
        row = 0
        for v, cols in zip(values, columns, strict=True):
            out[row : row + len(v)][:, cols] = v
            row += len(v)
        return out

    on_ground = spread([p.active for p, _ in segments], False, ()).astype(bool)
    zmp_rows: list[list[dict[str, Any] | None]] = []
    new_rows: list[list[dict[str, Any] | None]] = []
    for part, cols in zip(parts, columns, strict=True):
        for zmp_row, new_row in zip(part.zmp_checks, part.new_checks, strict=True):
            zmp_rows.append([None] * n)
            new_rows.append([None] * n)
            for a, col in enumerate(cols):
                zmp_rows[-1][col], new_rows[-1][col] = zmp_row[a], new_row[a]
    tau_before = np.vstack([p.tau_before for p in parts])
    tau_after = np.vstack([p.tau_after for p in parts])
    sum_sq_before = np.sum(tau_before[:, N_BASE:] ** 2, axis=1)
    sum_sq_after = np.sum(tau_after[:, N_BASE:] ** 2, axis=1)
    w = np.concatenate(weights)
    effort_before, effort_after = float(w @ sum_sq_before), float(w @ sum_sq_after)
    return ContactComparison(
        segments=tuple((p, s) for p, s in segments),
        segment=np.concatenate(segment_of),
        node=np.concatenate(node_of),
        times=np.concatenate(times),
        weights=w,
        area_names=tuple(names),
        area_sizes_m=np.array(sizes).reshape(n, 2),
        on_ground=on_ground,
        com=np.vstack([p.com for p in parts]),
        ige_wrench=np.vstack([p.ige for p in parts]),
        zmp_wrenches=spread([p.zmp for p in parts], np.nan, (6,)),
        zmp_local=spread([p.zmp_local for p in parts], np.nan, (6,)),
        zmp_checks=_check_arrays(zmp_rows, n),
        repartitioned_wrenches=spread([p.new for p in parts], np.nan, (6,)),
        repartitioned_local=spread([p.new_local for p in parts], np.nan, (6,)),
        repartitioned_checks=_check_arrays(new_rows, n),
        feasible=np.concatenate([p.feasible for p in parts]),
        violation_n=np.concatenate([p.violation for p in parts]),
        status=tuple(s for p in parts for s in p.status),
        tau_before=tau_before,
        tau_after=tau_after,
        x_after=tuple(p.x_after for p in parts),
        sum_sq_before=sum_sq_before,
        sum_sq_after=sum_sq_after,
        effort_before=effort_before,
        effort_after=effort_after,
        effort_ratio=effort_before / effort_after if effort_after > 0.0 else float("inf"),
    )


# Output ------------------------------------------------------------------------------------
CHECK_NAMES = ("ncm", "friction", "torsion", "torsion_linear")
"""The constraint flags counted in the report (see :class:`WrenchChecks`)."""


TORQUE_TOLERANCE_NM = 1e-6
"""How far beyond its limit a joint torque may be and still count as within it, N m."""


def torque_excess(comparison: ContactComparison, after: bool) -> dict[str, Any]:
    """Joint torques beyond the model's limits, with the ZMP wrenches or after re-partition.

    ``pairs``: (node, joint) pairs beyond a limit; ``nodes``: nodes with any; ``largest_nm``
    and ``joint``: the largest excess and its joint (``None`` when there is none).
    """
    model = comparison.segments[0][0].human.mj_model
    lower, upper = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    tau = (comparison.tau_after if after else comparison.tau_before)[:, N_BASE:]
    excess = np.maximum(np.maximum(tau - upper, lower - tau), 0.0)
    beyond = excess > TORQUE_TOLERANCE_NM
    node, joint = np.unravel_index(int(np.argmax(excess)), excess.shape)
    return {
        "pairs": int(beyond.sum()),
        "nodes": int(beyond.any(axis=1).sum()),
        "largest_nm": float(excess[node, joint]),
        "joint": JOINT_NAMES[joint] if beyond.any() else None,
    }


def torque_sentence(comparison: ContactComparison) -> str:
    """The report's sentence on the joint torques beyond the model's limits."""
    parts = []
    for label, after in (("with the ZMP method's wrenches", False), ("after", True)):
        e = torque_excess(comparison, after)
        worst = f", at most {e['largest_nm']:.3g} N m ({e['joint']})" if e["pairs"] else ""
        parts.append(f"{e['pairs']} at {e['nodes']} nodes {label}{worst}")
    return (
        "Joint torques beyond the model's limits (the ZMP method is solved without them): "
        + "; ".join(parts)
        + "."
    )


def violation_counts(comparison: ContactComparison, checks: WrenchChecks) -> dict[str, int]:
    """How many wrenches on the ground break each constraint, and how many there are."""
    on = comparison.on_ground
    counts = {name: int(np.sum(on & ~getattr(checks, name))) for name in CHECK_NAMES}
    ok = checks.ncm & checks.friction & checks.torsion
    counts["any"] = int(np.sum(on & ~ok))
    counts["on_ground"] = int(np.sum(on))
    return counts


def _plain(values: Any, mask: NDArray[np.bool_] | None = None) -> Any:
    """Nested lists of a numpy array; NaN, inf and masked-out entries become None."""
    arr = np.asarray(values)
    if mask is not None:
        full = np.broadcast_to(mask.reshape(mask.shape + (1,) * (arr.ndim - mask.ndim)), arr.shape)
        arr = np.where(full, arr.astype(object), np.array(None))
    out = arr.tolist()

    def clean(v: Any) -> Any:
        if isinstance(v, list):
            return [clean(i) for i in v]
        if isinstance(v, float) and not np.isfinite(v):
            return None
        return v

    return clean(out)


def _checks_json(checks: WrenchChecks, on: NDArray[np.bool_]) -> dict[str, Any]:
    return {name: _plain(value, on) for name, value in checks._asdict().items()}


def comparison_json(comparison: ContactComparison) -> dict[str, Any]:
    """The comparison as plain JSON data (the contents of ``comparison.json``)."""
    c, on = comparison, comparison.on_ground
    offsets = [float(c.times[c.segment == i][0]) for i in range(len(c.segments))]
    return {
        "segments": [
            {
                "task": p.task.name,
                "nodes": int(p.grid.n_nodes),
                "duration_s": float(p.grid.duration),
                "time_offset_s": offsets[i],
                "areas": list(p.area_names),
                "mu": float(p.config.mu),
                "solver_status": s.status,
                "success": bool(s.success),
            }
            for i, (p, s) in enumerate(c.segments)
        ],
        "area_names": list(c.area_names),
        "area_sizes_m": _plain(c.area_sizes_m),
        "components": list(COMPONENTS),
        "joint_names": list(JOINT_NAMES),
        "times": _plain(c.times),
        "segment": _plain(c.segment),
        "node": _plain(c.node),
        "weights": _plain(c.weights),
        "on_ground": _plain(on),
        "com": _plain(c.com),
        "ige_wrench": _plain(c.ige_wrench),
        "zmp": {
            "wrenches": _plain(c.zmp_wrenches, on),
            "local": _plain(c.zmp_local, on),
            "checks": _checks_json(c.zmp_checks, on),
            "violations": violation_counts(c, c.zmp_checks),
        },
        "repartitioned": {
            "wrenches": _plain(c.repartitioned_wrenches, on),
            "local": _plain(c.repartitioned_local, on),
            "checks": _checks_json(c.repartitioned_checks, on),
            "violations": violation_counts(c, c.repartitioned_checks),
            "feasible": _plain(c.feasible),
            "violation_n": _plain(c.violation_n),
            "status": list(c.status),
        },
        "infeasible_nodes": [int(k) for k in np.flatnonzero(~c.feasible)],
        "tau_before": _plain(c.tau_before),
        "tau_after": _plain(c.tau_after),
        "sum_sq_torque_before": _plain(c.sum_sq_before),
        "sum_sq_torque_after": _plain(c.sum_sq_after),
        "effort_before": c.effort_before,
        "effort_after": c.effort_after,
        "effort_ratio": c.effort_ratio if np.isfinite(c.effort_ratio) else None,
        "torques_beyond_limits": {
            "before": torque_excess(c, after=False),
            "after": torque_excess(c, after=True),
        },
    }


def effort_sentence(comparison: ContactComparison) -> str:
    """The report's sentence on the integrated joint effort before and after."""
    c = comparison
    change = (
        f"drops by a factor of {c.effort_ratio:.3g}"
        if c.effort_ratio >= 1.0
        else f"rises by a factor of {1.0 / c.effort_ratio:.3g}"
    )
    return (
        f"The integrated joint effort (time integral of the sum of squared joint torques) is "
        f"{c.effort_before:.4g} N^2 m^2 s with the ZMP method's wrenches and "
        f"{c.effort_after:.4g} N^2 m^2 s after re-partitioning: it {change} "
        f"(ratio before/after {c.effort_ratio:.3g}; the seed reports about "
        f"{SEED_EFFORT_RATIO} on its going-prone motion, sec. 9.5)."
    )


def _wrench_table(
    comparison: ContactComparison, local: NDArray[np.float64], checks: WrenchChecks, i: int
) -> list[str]:
    """A seed-style table (9.4-9.5, 9.9-9.10) of segment ``i``: areas x components by node."""
    c = comparison
    rows = np.flatnonzero(c.segment == i)
    areas = [a for a in range(len(c.area_names)) if c.on_ground[rows, a].any()]
    head = "| area | component | " + " | ".join(
        f"#{c.node[k] + 1} ({c.times[k]:.2f} s)" for k in rows
    )
    lines = [head + " |", "|---|---|" + "---:|" * len(rows)]
    for a in areas:
        length, width = c.area_sizes_m[a]
        for j, comp in enumerate(COMPONENTS):
            label = {0: f"{c.area_names[a]}", 1: f"{length:.2f} x {width:.2f} m rectangle"}
            cells = []
            for k in rows:
                if not c.on_ground[k, a]:
                    cells.append("NA")
                    continue
                text = f"{local[k, a, j]:.3f}"
                cells.append(f"**{text}**" if checks.marked[k, a, j] else text)
            lines.append(f"| {label.get(j, '')} | {comp} | " + " | ".join(cells) + " |")
    return lines


def _reaction_table(comparison: ContactComparison, i: int) -> list[str]:
    c = comparison
    rows = np.flatnonzero(c.segment == i)
    lines = [
        "| component | " + " | ".join(f"#{c.node[k] + 1}" for k in rows) + " |",
        "|---|" + "---:|" * len(rows),
    ]
    for j, comp in enumerate(("Fx", "Fy", "Fz", "Mx", "My", "Mz")):
        lines.append(f"| {comp} | " + " | ".join(f"{-c.ige_wrench[k, j]:.3f}" for k in rows) + " |")
    return lines


def _node_table(comparison: ContactComparison) -> list[str]:
    c = comparison
    zc = c.zmp_checks
    lines = [
        "| segment | node | t (s) | areas down | ZMP: NCM / friction / torsion broken | "
        "ZMP: farthest NCM point outside (m) | feasible | least violation (N) | "
        "sum tau^2 before | sum tau^2 after | before / after |",
        "|---:|---:|---:|---:|---|---:|---|---:|---:|---:|---:|",
    ]
    for k in range(len(c.times)):
        on = c.on_ground[k]
        broken = " / ".join(str(int(np.sum(on & ~getattr(zc, n)))) for n in CHECK_NAMES[:3])
        outside = float(np.max(np.where(on, zc.ncm_outside_m[k], 0.0), initial=0.0))
        ratio = c.sum_sq_before[k] / c.sum_sq_after[k] if c.sum_sq_after[k] > 0 else np.inf
        lines.append(
            f"| {c.segment[k] + 1} | {c.node[k] + 1} | {c.times[k]:.3f} | {int(on.sum())} | "
            f"{broken} | {outside:.4g} | {'yes' if c.feasible[k] else '**no**'} | "
            f"{c.violation_n[k]:.3g} | {c.sum_sq_before[k]:.5g} | {c.sum_sq_after[k]:.5g} | "
            f"{ratio:.3g} |"
        )
    return lines


def comparison_markdown(comparison: ContactComparison, plots: dict[str, Path]) -> str:
    """The generated report ``comparison.md``."""
    c = comparison
    zmp_counts = violation_counts(c, c.zmp_checks)
    new_counts = violation_counts(c, c.repartitioned_checks)
    tasks = ", ".join(p.task.name for p, _ in c.segments)
    mu = sorted({p.config.mu for p, _ in c.segments})
    out = [
        f"# Contact wrenches: ZMP method against NCM re-partition ({tasks})",
        "",
        "Generated by `predyn.optim.compare_contact` (seed ch. 9). Per node, the total ground "
        "reaction of the ZMP method's wrenches is re-partitioned among the same areas under "
        "the NCM (eq. 7.7.16), friction pyramid (7.8.1) and linear torsion (7.8.8) constraints, "
        "minimising the sum of squared joint torques of the same motion.",
        "",
        f"Segments: {len(c.segments)}; nodes: {len(c.times)}; friction coefficient "
        f"{', '.join(f'{m:g}' for m in mu)}. Wrenches are those the ground exerts on the body, "
        "about each area's centre, in the area's frame (F3 and M3 along the normal into the "
        "body; for a foot flat on the ground, F3 is vertical). **Bold** entries break a "
        "constraint: F3 when it pulls, M1 or M2 when the NCM point lies outside the area, "
        "F1 and F2 for the friction cone, M3 for the torsion bound 7.8.6 (on the normal "
        "moment about the NCM point, M3' <= mu_t R F3, with R = 0 at a corner; the "
        "re-partition imposes its linear outer bound 7.8.8, so 7.8.6 can fail after it).",
        "",
        "## Summary",
        "",
        "| wrenches | on the ground | NCM broken | friction broken | torsion 7.8.6 broken | "
        "torsion 7.8.8 broken | any broken |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for label, counts in (("ZMP method", zmp_counts), ("re-partitioned", new_counts)):
        out.append(
            f"| {label} | {counts['on_ground']} | {counts['ncm']} | {counts['friction']} | "
            f"{counts['torsion']} | {counts['torsion_linear']} | {counts['any']} |"
        )
    infeasible = np.flatnonzero(~c.feasible)
    out += ["", effort_sentence(c), "", torque_sentence(c), ""]
    if len(infeasible):
        out.append(
            f"No feasible re-partition exists at {len(infeasible)} node(s) "
            f"({', '.join(f'segment {c.segment[k] + 1} node {c.node[k] + 1}' for k in infeasible)}"
            f"); the least-violating wrenches are used there (largest violation "
            f"{float(np.max(c.violation_n)):.3g} N)."
        )
    else:
        out.append("A feasible re-partition exists at every node.")
    out += ["", "## Nodes", "", *_node_table(c), ""]
    for i, (problem, _) in enumerate(c.segments):
        title = f"segment {i + 1} ({problem.task.name})"
        out += [
            f"## Total ground reaction, {title}",
            "",
            "World frame, about the centre of mass (cf. seed tables 9.2-9.3 and 9.7-9.8: the "
            "same before and after re-partitioning).",
            "",
            *_reaction_table(c, i),
            "",
            f"## ZMP method's wrenches, {title}",
            "",
            "In the style of seed tables 9.4-9.5 (bold: breaks a constraint).",
            "",
            *_wrench_table(c, c.zmp_local, c.zmp_checks, i),
            "",
            f"## Re-partitioned wrenches, {title}",
            "",
            "In the style of seed tables 9.9-9.10 (bold: breaks a constraint).",
            "",
            *_wrench_table(c, c.repartitioned_local, c.repartitioned_checks, i),
            "",
        ]
    out += ["## Plots", ""]
    out += [f"![{label}]({path.name})" for label, path in plots.items()]
    return "\n".join(out) + "\n"


def _segment_lines(ax: Any, comparison: ContactComparison) -> None:
    for i in range(1, len(comparison.segments)):
        ax.axvline(comparison.times[comparison.segment == i][0], color="0.6", ls=":", lw=0.8)


def plot_areas(comparison: ContactComparison, path: Path) -> Path:
    """Per area: normal force and NCM-point distance to the boundary, before and after."""
    c = comparison
    n = len(c.area_names)
    fig, axes = plt.subplots(n, 2, figsize=(11, 2.2 * n + 0.8), sharex=True, squeeze=False)
    for a, name in enumerate(c.area_names):
        on = c.on_ground[:, a]
        for checks, style, label in (
            (c.zmp_checks, "o--", "ZMP method"),
            (c.repartitioned_checks, "s-", "re-partitioned"),
        ):
            force = np.where(on, checks.normal_force_n[:, a], np.nan)
            dist = np.where(
                on & np.isfinite(checks.ncm_distance_m[:, a]), checks.ncm_distance_m[:, a], np.nan
            )
            axes[a, 0].plot(c.times, force, style, ms=4, label=label)
            axes[a, 1].plot(c.times, 1e3 * dist, style, ms=4, label=label)
        pulls = on & ~np.isfinite(c.zmp_checks.ncm_distance_m[:, a])
        if pulls.any():
            axes[a, 1].plot(c.times[pulls], np.zeros(pulls.sum()), "rx", label="ZMP: F3 <= 0")
        axes[a, 0].axhline(0.0, color="0.7", lw=0.8)
        axes[a, 1].axhline(0.0, color="k", lw=0.8)
        axes[a, 0].set_ylabel(f"{name}\nF3 (N)")
        axes[a, 1].set_ylabel("NCM point to\nboundary (mm)")
        for ax in axes[a]:
            _segment_lines(ax, c)
    axes[0, 0].set_title("normal force")
    axes[0, 1].set_title("NCM point distance to the area boundary (> 0 inside)")
    axes[0, 1].legend(fontsize=7)
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_torques(comparison: ContactComparison, path: Path) -> Path:
    """Per node: the sum of squared joint torques before and after re-partitioning."""
    c = comparison
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(c.times, c.sum_sq_before, "o--", label=f"ZMP method ({c.effort_before:.4g} N^2 m^2 s)")
    ax.plot(c.times, c.sum_sq_after, "s-", label=f"re-partitioned ({c.effort_after:.4g} N^2 m^2 s)")
    bad = ~c.feasible
    if bad.any():
        ax.plot(c.times[bad], c.sum_sq_after[bad], "rx", ms=9, label="no feasible re-partition")
    _segment_lines(ax, c)
    ax.set(
        xlabel="time (s)",
        ylabel="sum of squared joint torques (N^2 m^2)",
        title=f"joint effort before / after = {c.effort_ratio:.3g}",
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_comparison(comparison: ContactComparison, out: Path) -> dict[str, Path]:
    """Write ``comparison.json``, ``comparison.md`` and the plots into ``out``.

    ``comparison.json`` keys: ``segments`` (task, nodes, duration_s, time_offset_s, areas, mu,
    solver_status, success), ``area_names``, ``area_sizes_m``, ``components``,
    ``joint_names`` (of ``tau`` rows 6 on; rows 0-5 are the base residual), ``times``,
    ``segment``, ``node``, ``weights``, ``on_ground``, ``com``, ``ige_wrench``; ``zmp`` and
    ``repartitioned``, each with ``wrenches`` (world), ``local`` (area frame), ``checks`` (the
    fields of :class:`WrenchChecks`) and ``violations`` (counts), ``repartitioned`` also with
    ``feasible``, ``violation_n`` and ``status``; ``infeasible_nodes``, ``tau_before``,
    ``tau_after``, ``sum_sq_torque_before``, ``sum_sq_torque_after``, ``effort_before``,
    ``effort_after``, ``effort_ratio``. Entries of areas off the ground, NaN and infinities are
    ``null``.

    Returns:
        The paths by label: ``"comparison"``, ``"report"``, ``"areas plot"``,
        ``"torques plot"``.
    """
    out.mkdir(parents=True, exist_ok=True)
    plots = {
        "areas plot": plot_areas(comparison, out / "contact_comparison_areas.png"),
        "torques plot": plot_torques(comparison, out / "contact_comparison_torques.png"),
    }
    data_path = out / "comparison.json"
    data_path.write_text(json.dumps(comparison_json(comparison), indent=1))
    report_path = out / "comparison.md"
    report_path.write_text(comparison_markdown(comparison, plots))
    return {"comparison": data_path, "report": report_path, **plots}


def compare_task(
    task_name: str,
    human: HumanModel,
    target: NDArray[np.float64] | None = None,
    out: Path | None = None,
    progress: Callable[[str], object] = print,
    *,
    config: SolverConfig | None = None,
) -> ContactComparison:
    """Solve ``task_name`` with the ZMP method and compare its wrenches with the re-partition.

    ``config`` (default :class:`SolverConfig`) is used with ``contact="zmp"`` and without
    torque limits: the uniform partition fixes every area's wrench from the total reaction,
    and the torques it needs can lie beyond the joints' strengths where the motion cannot
    avoid them (going prone: at its fixed standing start, an ankle torque of -34 N m against
    a limit of -30 N m), so with the limits no ZMP-method motion exists. The comparison
    counts the torques beyond the limits before and after re-partitioning instead
    (:func:`torque_excess`). With ``out``, the solve's own outputs go to ``out / "zmp"`` and
    the comparison's to ``out``.
    """
    base = config or SolverConfig()
    config = replace(base, contact="zmp", torque_limits=False)
    zmp_out = None if out is None else out / "zmp"
    if task_name in CHAINS:
        # The chained task's contact-rich part (prone: going prone, its two problems), solved
        # with NCM first: its motion starts the ZMP-method solve of each part.
        progress("the motion with the NCM method first, as the ZMP method's initial guess")
        ncm = predict_chain(
            task_name,
            human,
            target,
            replace(base, contact="ncm"),
            None,
            progress,
            n_parts=COMPARED_PARTS,
        )
        prediction = predict_chain(
            task_name,
            human,
            target,
            config,
            zmp_out,
            progress,
            n_parts=COMPARED_PARTS,
            guesses=ncm.parts,
        )
        segments = list(prediction.parts)
    else:
        prediction = predict(task_name, human, target, config, zmp_out, progress)
        segments = [(prediction.problem, prediction.solution)]
    if not prediction.solution.success:
        progress(f"  warning: the ZMP-method solve ended with {prediction.solution.status}")
    progress("re-partitioning the ground reaction under the NCM constraints")
    comparison = compare_contact(segments)
    counts = violation_counts(comparison, comparison.zmp_checks)
    progress(
        f"  ZMP method: {counts['ncm']} of {counts['on_ground']} wrenches break NCM, "
        f"{counts['friction']} friction, {counts['torsion']} torsion; "
        f"{int(np.sum(~comparison.feasible))} nodes without a feasible re-partition"
    )
    progress("  " + effort_sentence(comparison))
    progress("  " + torque_sentence(comparison))
    if out is not None:
        paths = write_comparison(comparison, out)
        progress(f"  wrote {', '.join(p.name for p in paths.values())} to {out}")
    return comparison
