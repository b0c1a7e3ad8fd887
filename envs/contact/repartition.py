"""Re-partitioning of the IGE wrench among contact areas by a convex QP (sec. 9.3, 12.2).

Decision variables are the contact wrenches of all areas. Equilibrium with the IGE wrench is
an equality; the NCM constraint (eq. 7.7.16), the inscribed friction pyramid (eq. 7.8.1) and
the linear torsion bound (eq. 7.8.8) are inequalities; the objective is one of

* ``"effort"``: dynamic effort, the sum of squared joint torques
  ``tau = tau_free - sum_i J_i^T w_i`` (the integrand ``sum tau_i^2`` of the seed's dynamic
  effort objective, sec. 5.11), plus a small regulariser;
* ``"wrench_norm"``: ``sum_i |F_i|^2 + |M_i|^2 / l_i^2`` with ``l_i`` the area's polar radius
  of gyration, so every NCM point stays near its area's centre unless balance needs it
  elsewhere and vertical forces split roughly inversely to the distances (seed fig. 4.12);
* ``"com_aligned"``: each contact force points at the centre of mass as nearly as the
  constraints allow (penalises ``(I - d d^T) F_i`` with ``d`` the unit direction from the area
  centre to the CoM, plus the wrench-norm moment term and a small regulariser).

One persistent problem is cached per structure (the objective, the ordered shapes of the
areas and ``nv``). The last optimal active set is tried first: its KKT system gives the
solution as an affine map of the IGE wrench, and when that point satisfies the KKT
conditions it is the exact optimum (``status == "ACTIVE_SET"``). Otherwise primal-dual
active-set iterations from that set (Hintermueller, Ito and Kunisch 2002) usually find the new
optimal set in a few KKT solves, certified the same way. Only when they fail is the QP solved
by HiGHS (an active-set QP method, persistent per structure), whose active set is then
polished to the exact KKT point (``status == "POLISHED"``); HiGHS also proves infeasibility.
Warm-started OSQP, in rounds each followed by the same polish, is the fallback when HiGHS is
not installed or stops at its iteration limit.

When no feasible re-partition exists, a second QP that is always feasible is solved: the
balance equality gets a slack ``s`` and ``|dF|^2 + |dM_about / L|^2`` of that slack is
minimised (plus a tiny multiple of the wrench norm for uniqueness) under the same area
constraints. The result then carries that
least-violating solution, ``feasible=False`` and the size of the slack as ``violation``. A
two-stage scheme is used rather than one penalised QP so that a feasible problem is solved
exactly (a finite penalty would trade balance against the objective).

Sign convention for ``"effort"``: ``J_i`` (6, nv) is the world-frame contact Jacobian of the
body point at area ``i``'s centre, rows ``[linear velocity; angular velocity]``, so the
equations of motion read ``M qdd + h = tau + sum_i J_i^T w_i`` with ``w_i`` the wrench ``[F; M]``
that the environment exerts on the body about that centre, and ``tau_free = M qdd + h`` is
the inverse-dynamics torque with no contact. Only the rows of ``tau_free`` and ``J_i`` you pass
are penalised (drop the unactuated floating-base rows if you wish).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Sequence
from typing import Literal, NamedTuple, cast

import numpy as np
import osqp
import scipy.sparse as sp

from predyn.envs.contact.area import ContactArea
from predyn.envs.contact.constraints import (
    area_rows,
    fill_balance,
    length_scale,
    variable_scale,
)
from predyn.envs.contact.highs import HIGHS, colwise, new_highs

Objective = Literal["effort", "wrench_norm", "com_aligned"]
OBJECTIVES: tuple[str, ...] = ("effort", "wrench_norm", "com_aligned")

EFFORT_REGULARIZATION = 1e-6
"""Weight of the wrench-norm regulariser relative to the effort Hessian's mean diagonal."""
COM_MOMENT_WEIGHT = 1.0
"""Weight of ``|M_i|^2 / l_i^2`` relative to the perpendicular-force term in ``com_aligned``
(1: the moment term of ``wrench_norm``, which keeps NCM points off the polygon corners)."""
COM_PARALLEL_WEIGHT = 1e-3
"""Weight of ``|F_i|^2`` (regulariser) relative to the perpendicular term in ``com_aligned``."""
SLACK_WRENCH_WEIGHT = 1e-6
"""Weight of the wrench norm against ``|s|^2`` in the least-violation QP."""
FEASIBILITY_TOLERANCE = 1e-5
"""Relative balance residual (to the IGE force scale) under which a solution is feasible."""
ACTIVE_SET_SHORTCUT = True
"""Reuse the last optimal active set when it is still optimal (P and A unchanged: same area
objects, not ``"effort"``); the answer is then the QP's exact KKT solution, no OSQP call."""
USE_HIGHS = True
"""Solve the main and least-violation QPs with HiGHS when the active-set shortcut fails
(OSQP otherwise, and when no HiGHS bindings are installed)."""
ACTIVE_SET_ITERATIONS = 16
"""Largest number of KKT solves of the primal-dual active-set search before HiGHS is called."""
HIGHS_QP_ITERATION_LIMIT = 1000
"""HiGHS's QP solver can cycle on degenerate problems: after this many iterations it gives
up and OSQP answers instead."""
POLISH_ACTIVE_TOLERANCE = 1e-7
"""Scaled slack under which an area row counts as active at HiGHS's solution."""
OSQP_ROUND = 50
"""ADMM iterations between two polishing attempts (active-set KKT solves) of the main QP."""
CACHE_SIZE = 64
"""Number of problem structures whose OSQP solvers are kept (least recently used dropped)."""

OSQP_SETTINGS: dict[str, object] = {
    "verbose": False,
    "polishing": False,
    "warm_starting": True,
    "eps_abs": 1e-6,
    "eps_rel": 1e-6,
    "eps_prim_inf": 1e-6,
    "eps_dual_inf": 1e-6,
    "max_iter": 20000,
    "check_termination": 5,
    "adaptive_rho_interval": 25,
    "rho": 0.1,
}
"""OSQP settings of the main QP (in scaled units: forces by the IGE force, moments by a
length scale, so tolerances are relative)."""


class Repartition(NamedTuple):
    """Result of :func:`repartition`."""

    wrenches: np.ndarray
    """Contact wrenches ``[F; M]`` on the body about each area centre, world frame, (n, 6)."""
    feasible: bool
    """Whether the wrenches balance the IGE wrench and satisfy every area constraint."""
    violation: float
    """``sqrt(|dF|^2 + |dM / L|^2)`` of the balance residual, moments about ``about`` (N);
    0 when feasible. The least-violating solution minimises exactly this."""
    residual: np.ndarray
    """``sum_i w_i`` (moved to ``about``) ``+ ige_wrench``, world frame, (6,)."""
    length_scale: float
    """``L`` (m) weighing the moment residual in ``violation``."""
    objective: str
    """The objective minimised."""
    status: str
    """How the returned solution was found: ``"ACTIVE_SET"`` (certified KKT point of a
    guessed active set), ``"POLISHED"`` (certified KKT point of a solver's active set), else
    the HiGHS (``"HIGHS_..."``) or OSQP status of the QP whose solution is returned."""
    iterations: int
    """Solver iterations of that QP (HiGHS QP or OSQP ADMM; 0 for ``"ACTIVE_SET"``)."""


class _Structure:
    """Persistent OSQP problem for one objective and one ordered set of area shapes."""

    def __init__(self, areas: Sequence[ContactArea], objective: str, nv: int) -> None:
        self.n = len(areas)
        self.objective = objective
        self.nv = nv
        centers = np.array([a.center for a in areas])
        self.ref = centers.mean(axis=0)  # (3,) fixed moment reference of this structure
        self.length = length_scale(centers, self.ref)
        self.gyration = np.array([a.gyration_radius for a in areas])  # (n,)
        nx = 6 * self.n
        self.nx = nx
        self.scale = variable_scale(self.n, self.length)  # (nx,)
        rows = area_rows(areas, self.length)  # (k, nx)
        self.area_rows = len(rows)
        m = 6 + self.area_rows
        self.m = m
        dense = np.zeros((m, nx))
        mask = np.zeros((m, nx), dtype=bool)
        mask[:6, :] = True
        dense[6:] = rows
        mask[6:] = rows != 0.0
        self.a_dense = dense
        self.a_mask = mask
        self.a_csc, self.a_flat = _csc_with_pattern(dense, mask)
        self.lower = np.zeros(m)
        self.upper = np.full(m, np.inf)
        self.weights = self._wrench_weights()  # (nx,) diagonal of the wrench-norm term
        self.p_mask = self._hessian_mask()
        self.p_dense = np.diag(self.weights)
        self.p_csc, self.p_flat = _csc_with_pattern(np.triu(self.p_dense), self.p_mask)
        self.q = np.zeros(nx)
        self.last_areas: tuple[ContactArea, ...] = ()
        self.rotations = np.zeros((self.n, 3, 3))
        self.centers = np.zeros((self.n, 3))
        self.ref_list: list[float] = self.ref.tolist()
        self.balance = self.a_dense[:6]  # (6, nx) view: scaled balance rows
        self.rotations_t = np.zeros((self.n, 3, 3))  # R_i^T, so that v @ R^T = R v
        self.solver: _Solver | None = None
        self.slack_solver: _Solver | None = None
        self.qp: _HighsQP | None = None
        self.slack_qp: _HighsQP | None = None
        # A, P or q changed since the OSQP (HiGHS) problem was last loaded.
        self.solver_stale = False
        self.highs_stale = False
        self.active_set: _ActiveSetMap | None = None
        self.last_com = np.full(3, np.nan)

    def _wrench_weights(self) -> np.ndarray:
        w = np.empty(self.nx)
        for i in range(self.n):
            w[6 * i : 6 * i + 3] = 1.0
            w[6 * i + 3 : 6 * i + 6] = (self.length / self.gyration[i]) ** 2
        return w

    def _hessian_mask(self) -> np.ndarray:
        mask = np.eye(self.nx, dtype=bool)
        if self.objective == "effort":
            mask[:] = True
        elif self.objective == "com_aligned":
            for i in range(self.n):
                mask[6 * i : 6 * i + 3, 6 * i : 6 * i + 3] = True
        return np.triu(mask)

    def set_areas(self, areas: Sequence[ContactArea]) -> bool:
        """Refresh the pose-dependent balance rows; returns whether they changed."""
        if len(areas) == len(self.last_areas) and all(
            a is b for a, b in zip(areas, self.last_areas, strict=True)
        ):
            return False
        for i, area in enumerate(areas):
            self.rotations[i] = area.rotation
            self.centers[i] = area.center
            self.rotations_t[i] = area.rotation.T
        fill_balance(self.a_dense[:6], areas, self.ref, self.length)
        self.last_areas = tuple(areas)
        return True


def _csc_with_pattern(dense: np.ndarray, mask: np.ndarray) -> tuple[sp.csc_matrix, np.ndarray]:
    """CSC matrix with a fixed structural pattern and the flat indices of its data."""
    cols, rows = np.nonzero(mask.T)  # column-major order = CSC order
    flat = rows * dense.shape[1] + cols
    indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=dense.shape[1]))])
    mat = sp.csc_matrix((dense.ravel()[flat], rows, indptr), shape=dense.shape)
    return mat, flat


_CACHE: OrderedDict[tuple[object, ...], _Structure] = OrderedDict()
_LAST: list[_Structure | None] = [None]


def clear_cache() -> None:
    """Drop every cached OSQP problem (the next calls solve cold)."""
    _CACHE.clear()
    _LAST[0] = None


def _structure(areas: Sequence[ContactArea], objective: str, nv: int) -> _Structure:
    last = _LAST[0]
    if (
        last is not None
        and last.objective == objective
        and last.nv == nv
        and len(areas) == len(last.last_areas)
        and all(a is b for a, b in zip(areas, last.last_areas, strict=True))
    ):
        return last
    key = (objective, nv, tuple(a.shape_key for a in areas))
    struct = _CACHE.get(key)
    if struct is None:
        struct = _Structure(areas, objective, nv)
        _CACHE[key] = struct
        if len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    _LAST[0] = struct
    return struct


def _objective_terms(
    struct: _Structure,
    force_scale: float,
    com: np.ndarray | None,
    tau_free: np.ndarray | None,
    jacobians: np.ndarray | None,
    areas_changed: bool,
) -> bool:
    """Fill ``struct.p_dense`` and ``struct.q`` for this call; returns whether P changed."""
    if struct.objective == "wrench_norm":
        return False
    p = struct.p_dense
    if struct.objective == "com_aligned":
        assert com is not None
        if not areas_changed and np.array_equal(com, struct.last_com):
            return False
        struct.last_com = com.copy()
        p[:] = 0.0
        for i in range(struct.n):
            d = com - struct.centers[i]
            d_local = struct.rotations[i].T @ (d / np.linalg.norm(d))
            blk = slice(6 * i, 6 * i + 3)
            p[blk, blk] = np.eye(3) - np.outer(d_local, d_local) + COM_PARALLEL_WEIGHT * np.eye(3)
            mom = slice(6 * i + 3, 6 * i + 6)
            p[mom, mom] = COM_MOMENT_WEIGHT * np.diag(struct.weights[mom])
        return True
    assert tau_free is not None and jacobians is not None
    # G = [J_i^T T_i D] (nv, 6n), T_i = blockdiag(R_i, R_i), D = diag(1,1,1,L,L,L).
    jt = np.empty((struct.nv, struct.nx))
    for i in range(struct.n):
        rot = struct.rotations[i]
        jt[:, 6 * i : 6 * i + 3] = jacobians[i, :3].T @ rot
        jt[:, 6 * i + 3 : 6 * i + 6] = struct.length * (jacobians[i, 3:].T @ rot)
    gtg = jt.T @ jt
    reg = EFFORT_REGULARIZATION * max(float(np.trace(gtg)), 1e-12) / float(np.sum(struct.weights))
    p[:] = gtg + reg * np.diag(struct.weights)
    struct.q[:] = -(jt.T @ tau_free) / force_scale
    return True


def repartition(
    ige_wrench: Sequence[float] | np.ndarray,
    about: Sequence[float] | np.ndarray,
    areas: Sequence[ContactArea],
    objective: Objective | None = None,
    *,
    com: Sequence[float] | np.ndarray | None = None,
    tau_free: Sequence[float] | np.ndarray | None = None,
    jacobians: Sequence[np.ndarray] | np.ndarray | None = None,
) -> Repartition:
    """Re-partition the IGE wrench among contact areas (sec. 9.3), an exact convex QP.

    Finds contact wrenches ``w_i`` with ``sum_i w_i = -ige_wrench`` (moments about ``about``)
    that satisfy every area's NCM constraint (7.7.16), friction pyramid (7.8.1) and linear
    torsion bound (7.8.8), minimising the chosen objective (see the module docstring).

    Args:
        ige_wrench: net inertial, gravity and external wrench ``[F; M]`` about ``about``,
            world frame (N, N m), (6,).
        about: reference point of ``ige_wrench`` (m), (3,).
        areas: the active contact areas.
        objective: ``"effort"`` (default when ``tau_free`` and ``jacobians`` are given),
            ``"wrench_norm"`` (default otherwise) or ``"com_aligned"`` (needs ``com``).
        com: centre of mass (m), (3,), for ``"com_aligned"``.
        tau_free: joint torques with no contact (N m), (nv,), for ``"effort"``.
        jacobians: per-area contact Jacobians at the area centres, world frame, (n, 6, nv).

    Returns:
        A :class:`Repartition`; ``feasible=False`` with the least-violating wrenches when no
        feasible re-partition exists (no exception on this per-step path).

    Raises:
        ValueError: unknown objective, missing or mis-shaped objective data, no areas.
    """
    if not areas:
        raise ValueError("repartition needs at least one contact area")
    if objective is None:
        objective = "effort" if tau_free is not None and jacobians is not None else "wrench_norm"
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    fx, fy, fz, mx, my, mz = np.asarray(ige_wrench, dtype=float).reshape(6).tolist()
    ax, ay, az = np.asarray(about, dtype=float).reshape(3).tolist()
    com_v = None
    tau_v = None
    jac_v = None
    nv = 0
    if objective == "com_aligned":
        if com is None:
            raise ValueError('objective "com_aligned" needs com=(x, y, z)')
        com_v = np.asarray(com, dtype=float).reshape(3)
        for area in areas:
            if np.linalg.norm(com_v - area.center) < 1e-9:
                raise ValueError(f"com coincides with the centre of area {area.name!r}")
    elif objective == "effort":
        if tau_free is None or jacobians is None:
            raise ValueError('objective "effort" needs tau_free and jacobians')
        tau_v = np.asarray(tau_free, dtype=float).reshape(-1)
        nv = tau_v.shape[0]
        jac_v = np.asarray(jacobians, dtype=float)
        if jac_v.shape != (len(areas), 6, nv):
            raise ValueError(f"jacobians must have shape {(len(areas), 6, nv)}, got {jac_v.shape}")
    struct = _structure(areas, objective, nv)
    a_changed = struct.set_areas(areas)
    force_scale = max(math.sqrt(fx * fx + fy * fy + fz * fz), 1e-3)
    p_changed = _objective_terms(struct, force_scale, com_v, tau_v, jac_v, a_changed)
    # IGE moment moved to the structure's reference point: M_ref = M + (about - ref) x F.
    rx, ry, rz = struct.ref_list
    dx, dy, dz = ax - rx, ay - ry, az - rz
    k_force = -1.0 / force_scale
    k_moment = k_force / struct.length
    rhs = [
        fx * k_force,
        fy * k_force,
        fz * k_force,
        (mx + dy * fz - dz * fy) * k_moment,
        (my + dz * fx - dx * fz) * k_moment,
        (mz + dx * fy - dy * fx) * k_moment,
    ]
    struct.lower[:6] = rhs
    struct.upper[:6] = rhs
    rhs_v = struct.lower[:6]
    x = None
    last = struct.active_set
    if ACTIVE_SET_SHORTCUT and last is not None:
        shortcut: _ActiveSetMap | None = last
        if a_changed or p_changed:
            # Same active set, new matrices (areas moved, or the effort Hessian changed).
            shortcut = _ActiveSetMap.build(struct, last.active)
            struct.active_set = shortcut
        x = shortcut.solve(rhs_v) if shortcut is not None else None
    used_shortcut = x is not None
    if x is None and ACTIVE_SET_SHORTCUT and struct.active_set is not None:
        # The last active set is no longer optimal: a few primal-dual active-set updates
        # usually reach the new one (certified by the KKT conditions, else HiGHS decides).
        found, x = _active_set_search(
            struct.p_dense, struct.q, struct.a_dense, struct.active_set, rhs_v
        )
        if found is not None:
            struct.active_set = found
            used_shortcut = True
    exact = used_shortcut
    solver = struct.solver
    status_name = ""
    if x is not None:
        status_val, iterations = 1, 0
        struct.solver_stale = struct.solver_stale or a_changed or p_changed
        struct.highs_stale = struct.highs_stale or a_changed or p_changed
    else:
        status_val = 0
        if HIGHS is not None and USE_HIGHS:
            status_val, x, iterations, status_name = _solve_highs(struct, a_changed or p_changed)
            exact = status_name == "POLISHED"
        if status_val == 0:  # no HiGHS, or HiGHS stopped without an answer
            status_val, x, iterations, exact = _solve_osqp(struct, a_changed or p_changed)
            status_name = ""
            solver = struct.solver
    assert x is not None
    scaled_res = struct.balance @ x - struct.lower[:6]  # (6,) scaled, moments about ref
    violation = force_scale * float(np.sqrt(scaled_res @ scaled_res))
    feasible = status_val in _SOLVED and violation <= FEASIBILITY_TOLERANCE * force_scale
    if used_shortcut and feasible:
        status = "ACTIVE_SET"
    elif exact and feasible:
        status = "POLISHED"
    else:
        status = status_name or _status_name(status_val)
    if not feasible:
        offset = np.array([rx - ax, ry - ay, rz - az]) / struct.length
        x_full, status, iterations = _least_violation(struct, offset)
        x = x_full[: struct.nx]
        scaled_res = struct.balance @ x - struct.lower[:6]
        moved = scaled_res.copy()
        moved[3:] += _cross(offset, scaled_res[:3])
        violation = force_scale * float(np.sqrt(moved @ moved))
        feasible = violation <= FEASIBILITY_TOLERANCE * force_scale
        if solver is not None:
            solver.warm_start(x)
    local = x * struct.scale
    local *= force_scale
    wrenches = np.matmul(local.reshape(struct.n, 2, 3), struct.rotations_t).reshape(struct.n, 6)
    res_f = scaled_res[:3] * force_scale
    res_m = scaled_res[3:] * (force_scale * struct.length) - _cross(
        np.array([ax - rx, ay - ry, az - rz]), res_f
    )
    return Repartition(
        wrenches=wrenches,
        feasible=bool(feasible),
        violation=0.0 if feasible else violation,
        residual=np.concatenate([res_f, res_m]),
        length_scale=struct.length,
        objective=objective,
        status=status,
        iterations=iterations,
    )


_SOLVED = (1, 2)
_MAX_ITER = osqp.SolverStatus.OSQP_MAX_ITER_REACHED.value
_STATUS_NAMES = {member.value: member.name for member in osqp.SolverStatus}


def _status_name(status_val: int) -> str:
    return _STATUS_NAMES.get(status_val, str(status_val))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors without numpy.cross's per-call overhead."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _solve_osqp(struct: _Structure, changed: bool) -> tuple[int, np.ndarray, int, bool]:
    """Solve the main QP with warm-started OSQP and polishing (:func:`_solve_polished`).

    Returns the OSQP status value, the scaled solution, the iterations and whether the
    solution is the certified exact optimum.
    """
    rhs = struct.lower[:6]
    stale = struct.solver_stale or changed
    solver = struct.solver
    if solver is None:
        solver = _Solver(
            struct.p_dense,
            struct.p_csc,
            struct.p_flat,
            struct.q,
            struct.a_dense,
            struct.a_csc,
            struct.a_flat,
            struct.lower,
            struct.upper,
            dict(OSQP_SETTINGS, max_iter=OSQP_ROUND),
        )
        struct.solver = solver
    else:
        solver.update(
            struct.lower,
            struct.upper,
            struct.a_dense if stale else None,
            struct.p_dense if stale else None,
            struct.q if stale else None,
        )
    struct.solver_stale = False
    struct.highs_stale = struct.highs_stale or changed
    status_val, x, iterations, polished = _solve_polished(struct, solver, rhs)
    struct.active_set = polished
    if polished is not None:
        exact_x = polished.solve(rhs)
        assert exact_x is not None
        return 1, exact_x, iterations, True
    if status_val == 1:
        struct.active_set = _ActiveSetMap.from_dual(struct, solver.last_y)
    return status_val, x, iterations, False


def _solve_highs(struct: _Structure, changed: bool) -> tuple[int, np.ndarray, int, str]:
    """Solve the main QP with HiGHS, then polish its active set to the exact KKT point.

    Returns an OSQP-style status value (1 optimal, 3 infeasible, 0 otherwise), the scaled
    solution (zeros when there is none), HiGHS's QP iterations and the status name
    (``"POLISHED"`` when the KKT point of HiGHS's active set is certified optimal, which
    also becomes the structure's active-set shortcut).
    """
    qp = struct.qp
    rhs = struct.lower[:6]
    if qp is None:
        qp = _HighsQP(
            struct.p_dense,
            struct.p_mask,
            struct.q,
            struct.a_dense,
            struct.a_mask,
            struct.lower,
            struct.upper,
        )
        struct.qp = qp
    elif changed or struct.highs_stale:
        qp.load(struct.p_dense, struct.q, struct.a_dense, struct.lower, struct.upper)
    else:
        qp.set_rhs(rhs)
    struct.highs_stale = False
    struct.solver_stale = struct.solver_stale or changed
    name, x, iterations = qp.solve()
    if x is None:
        return (3 if name == "HIGHS_INFEASIBLE" else 0), np.zeros(struct.nx), iterations, name
    candidate, exact = qp.polish(struct.p_dense, struct.q, struct.a_dense, x, rhs)
    struct.active_set = candidate  # may be optimal at the next right-hand side if not now
    if exact is not None:
        return 1, exact, iterations, "POLISHED"
    return 1, x, iterations, name


def _solve_polished(
    struct: _Structure, solver: _Solver, rhs: np.ndarray
) -> tuple[int, np.ndarray, int, _ActiveSetMap | None]:
    """Warm-started OSQP in rounds of ``OSQP_ROUND`` iterations, each followed by a polish.

    After every round the active set read off OSQP's iterate (negative duals, then rows at
    zero) is tried: when its KKT point satisfies the KKT conditions it is the QP's exact
    optimum and the loop stops (returned as the map). Otherwise OSQP goes on from where it
    stopped, up to ``OSQP_SETTINGS["max_iter"]`` iterations in all, and its own answer is
    returned. Returns the OSQP status value, its iterate, the iterations and the map.
    """
    cap = int(cast(int, OSQP_SETTINGS["max_iter"]))
    total = 0
    while True:
        status_val, x, iterations = solver.solve()
        total += iterations
        if status_val in _SOLVED or status_val == _MAX_ITER:
            candidates = [_ActiveSetMap.from_dual(struct, solver.last_y)]
            slack = struct.a_dense[6:] @ x  # (k,) area rows at OSQP's iterate
            at_zero = np.flatnonzero(slack < 1e-6 * (1.0 + float(np.max(np.abs(x)))))
            if candidates[0] is None or not np.array_equal(candidates[0].active, at_zero):
                candidates.append(_ActiveSetMap.build(struct, at_zero))
            for candidate in candidates:
                if candidate is not None and candidate.solve(rhs) is not None:
                    return status_val, x, total, candidate
        if status_val != _MAX_ITER or total >= cap:
            return status_val, x, total, None


class _Solver:
    """A persistent OSQP problem with a fast update/solve path.

    Setup goes through the public ``osqp.OSQP`` API. Updates and solves call the compiled
    solver object the public wrapper holds (``OSQP._solver``) when it is there, which avoids
    the wrapper's per-call bookkeeping (about 25 us); otherwise the public API is used.
    """

    def __init__(
        self,
        p_dense: np.ndarray,
        p_csc: sp.csc_matrix,
        p_flat: np.ndarray,
        q: np.ndarray,
        a_dense: np.ndarray,
        a_csc: sp.csc_matrix,
        a_flat: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        settings: dict[str, object] | None = None,
    ) -> None:
        self.p_flat = p_flat
        self.a_flat = a_flat
        a_csc.data[:] = a_dense.ravel()[a_flat]
        p_csc.data[:] = p_dense.ravel()[p_flat]
        self.public = osqp.OSQP()
        self.public.setup(p_csc, q, a_csc, lower, upper, **(settings or OSQP_SETTINGS))
        ext = getattr(self.public, "_solver", None)
        fast = all(
            hasattr(ext, name) for name in ("update_data_vec", "update_data_mat", "solve", "info")
        )
        self.ext = ext if fast else None
        self.infinity = float(self.public.constant("OSQP_INFTY"))
        self.last_y = np.zeros(len(lower))
        self.upper_clipped = np.minimum(upper, self.infinity)

    def update(
        self,
        lower: np.ndarray,
        upper: np.ndarray,
        a_dense: np.ndarray | None,
        p_dense: np.ndarray | None,
        q: np.ndarray | None,
    ) -> None:
        """Replace the bounds and optionally A's values, P's values and q."""
        self.upper_clipped[:6] = upper[:6]
        a_x = None if a_dense is None else a_dense.ravel()[self.a_flat]
        p_x = None if p_dense is None else p_dense.ravel()[self.p_flat]
        if self.ext is None:
            kwargs: dict[str, np.ndarray] = {"l": lower, "u": self.upper_clipped}
            if q is not None:
                kwargs["q"] = q
            if a_x is not None:
                kwargs["Ax"] = a_x
            if p_x is not None:
                kwargs["Px"] = p_x
            self.public.update(**kwargs)
            return
        self.ext.update_data_vec(q=q, l=lower, u=self.upper_clipped)
        if a_x is not None or p_x is not None:
            self.ext.update_data_mat(P_x=p_x, P_i=None, A_x=a_x, A_i=None)

    def solve(self) -> tuple[int, np.ndarray, int]:
        """Solve; returns the status value, the primal solution and the iteration count."""
        if self.ext is None:
            result = self.public.solve(raise_error=False)
            self.last_y = np.array(result.y)
            return int(result.info.status_val), np.array(result.x), int(result.info.iter)
        self.ext.solve()
        info = self.ext.info
        self.last_y = np.array(self.ext.solution.y)
        return info.status_val, np.array(self.ext.solution.x), info.iter

    def warm_start(self, x: np.ndarray) -> None:
        """Set the primal warm start."""
        self.public.warm_start(x=x)


class _HighsQP:
    """A persistent HiGHS QP (primal active-set method) for one structure.

    HiGHS returns the exact optimum (up to its 1e-7 feasibility tolerance) or a proof of
    infeasibility after a few hundred microseconds on these problems, where ADMM (OSQP) needs
    thousands of iterations near the edge of the feasible set and to detect infeasibility.
    Only the balance right-hand side is changed between calls when nothing else has; any
    other change reloads the model (cheap next to a solve).
    """

    def __init__(
        self,
        p_dense: np.ndarray,
        p_mask: np.ndarray,
        q: np.ndarray,
        a_dense: np.ndarray,
        a_mask: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
    ) -> None:
        assert HIGHS is not None
        self.highs = new_highs()
        self.highs.setOptionValue("qp_iteration_limit", HIGHS_QP_ITERATION_LIMIT)
        self.inf = float(self.highs.getInfinity())
        self.a_mask = a_mask
        self.p_lower_mask = p_mask.T  # lower triangle of P, HiGHS's triangular format
        nx = a_dense.shape[1]
        self.nx = nx
        self.optimal = HIGHS.HighsModelStatus.kOptimal
        self.infeasible = HIGHS.HighsModelStatus.kInfeasible
        self.load(p_dense, q, a_dense, lower, upper)

    def load(
        self,
        p_dense: np.ndarray,
        q: np.ndarray,
        a_dense: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
    ) -> None:
        """Pass the whole model (matrices, cost, bounds)."""
        lp = HIGHS.HighsLp()
        lp.num_col_ = self.nx
        lp.num_row_ = len(lower)
        lp.col_cost_ = np.array(q, dtype=float)
        lp.col_lower_ = np.full(self.nx, -self.inf)
        lp.col_upper_ = np.full(self.nx, self.inf)
        lp.row_lower_ = np.array(lower, dtype=float)
        lp.row_upper_ = np.minimum(upper, self.inf)
        lp.a_matrix_.format_ = HIGHS.MatrixFormat.kColwise
        start, index, value = colwise(a_dense, self.a_mask)
        lp.a_matrix_.start_ = start
        lp.a_matrix_.index_ = index
        lp.a_matrix_.value_ = value
        self.highs.passModel(lp)
        hessian = HIGHS.HighsHessian()
        hessian.dim_ = self.nx
        hessian.format_ = HIGHS.HessianFormat.kTriangular
        start, index, value = colwise(p_dense, self.p_lower_mask)
        hessian.start_ = start
        hessian.index_ = index
        hessian.value_ = value
        self.highs.passHessian(hessian)

    def set_rhs(self, rhs: np.ndarray) -> None:
        """Change only the balance right-hand side (6,)."""
        for j, value in enumerate(rhs.tolist()):
            self.highs.changeRowBounds(j, value, value)

    def polish(
        self, p: np.ndarray, q: np.ndarray, a: np.ndarray, x: np.ndarray, rhs: np.ndarray
    ) -> tuple[_ActiveSetMap | None, np.ndarray | None]:
        """The KKT point of HiGHS's active set, if it is certified optimal.

        Starts the active-set search from the rows with a nonzero dual, then from the rows
        at zero slack. Returns the certified map and the exact solution, or the first
        candidate map (a guess for the next call) and None.
        """
        slack = a[6:] @ x  # (k,) area rows at HiGHS's solution
        duals = np.array(self.highs.getSolution().row_dual[6:])
        strong = np.flatnonzero(np.abs(duals) > 1e-9 * (1.0 + float(np.max(np.abs(duals)))))
        weak = np.flatnonzero(slack < POLISH_ACTIVE_TOLERANCE)
        first = _ActiveSetMap.for_problem(p, q, a, strong)
        if first is not None:
            found, exact = _active_set_search(p, q, a, first, rhs)
            if found is not None:
                return found, exact
        if not np.array_equal(strong, weak):
            second = _ActiveSetMap.for_problem(p, q, a, weak)
            if second is not None:
                found, exact = _active_set_search(p, q, a, second, rhs)
                if found is not None:
                    return found, exact
        return first, None

    def solve(self) -> tuple[str, np.ndarray | None, int]:
        """Run HiGHS: ``("HIGHS_OPTIMAL", x, iterations)``, or a status name and None."""
        self.highs.run()
        status = self.highs.getModelStatus()
        iterations = int(self.highs.getInfo().qp_iteration_count)
        if status == self.optimal:
            return "HIGHS_OPTIMAL", np.array(self.highs.getSolution().col_value), iterations
        if status == self.infeasible:
            return "HIGHS_INFEASIBLE", None, iterations
        return f"HIGHS_{self.highs.modelStatusToString(status).upper()}", None, iterations


class _ActiveSetMap:
    """Exact solution map of the QP for a fixed active set.

    The active area rows and the balance rows give the equality-constrained QP
    ``min 1/2 x^T P x + q^T x`` s.t. ``A_act x = [rhs; 0]``, whose KKT solution is affine in
    the balance ``rhs``: ``x = X rhs + x_0``, multipliers ``nu = N rhs + nu_0`` (with
    ``P x + q + A_act^T nu = 0``, so an active inequality needs ``nu <= 0``). For a given
    ``rhs`` the result is the QP's exact optimum when it satisfies the KKT conditions
    (inactive rows ``>= 0``, active multipliers ``<= 0``); otherwise the caller falls back to
    OSQP.
    """

    TOLERANCE = 1e-9
    """Scaled tolerance of the primal checks, and of the dual ones relative to ``max |nu|``."""

    def __init__(
        self,
        active: np.ndarray,
        solution: np.ndarray,
        multipliers: np.ndarray,
        inactive: np.ndarray,
    ) -> None:
        self.active = active  # (n_active,) indices of the active area rows
        self.solution = solution  # (nx, 7): X and x_0
        self.multipliers = multipliers  # (6 + n_active, 7): N and nu_0 (balance rows first)
        self.inactive = inactive  # (n_inactive, nx)

    @classmethod
    def from_dual(cls, struct: _Structure, y: np.ndarray) -> _ActiveSetMap | None:
        """Map for the active set of an OSQP dual solution ``y`` (m,) (rows with ``y < 0``)."""
        area_y = y[6:]
        active = np.flatnonzero(area_y < -1e-6 * (1.0 + float(np.max(np.abs(y)))))
        return cls.build(struct, active)

    @classmethod
    def build(cls, struct: _Structure, active: np.ndarray) -> _ActiveSetMap | None:
        """Map for the active area rows ``active`` (indices), or None if the KKT is singular."""
        return cls.for_problem(struct.p_dense, struct.q, struct.a_dense, active)

    @classmethod
    def for_problem(
        cls, p: np.ndarray, q: np.ndarray, a: np.ndarray, active: np.ndarray
    ) -> _ActiveSetMap | None:
        """Map for ``min 1/2 x^T P x + q^T x``, ``a[:6] x = rhs``, ``a[6:] x >= 0``.

        ``p`` (nx, nx), ``q`` (nx,), ``a`` (6 + k, nx); ``active`` indexes ``a[6:]``. The
        KKT residual is checked, so an inaccurate solve returns None, never a wrong map.
        """
        rows = np.concatenate([np.arange(6), 6 + active])
        a_act = a[rows]  # (r, nx)
        nx, k = a.shape[1], len(rows)
        if k > nx:
            return None
        kkt = np.zeros((nx + k, nx + k))
        kkt[:nx, :nx] = p
        kkt[:nx, nx:] = a_act.T
        kkt[nx:, :nx] = a_act
        rhs = np.zeros((nx + k, 7))
        rhs[nx : nx + 6, :6] = np.eye(6)
        rhs[:nx, 6] = -q
        try:
            sol = np.linalg.solve(kkt, rhs)
        except np.linalg.LinAlgError:
            return None
        scale = 1.0 + float(np.max(np.abs(rhs)))
        if not np.all(np.isfinite(sol)) or np.max(np.abs(kkt @ sol - rhs)) > 1e-9 * scale:
            return None
        inactive = np.ones(len(a) - 6, dtype=bool)
        inactive[active] = False
        return cls(
            active,
            np.ascontiguousarray(sol[:nx]),
            np.ascontiguousarray(sol[nx:]),
            np.ascontiguousarray(a[6:][inactive]),
        )

    def evaluate(self, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """KKT point ``x`` (nx,) and multipliers ``nu`` (6 + n_active,) for ``rhs`` (6,)."""
        x = self.solution[:, :6] @ rhs + self.solution[:, 6]
        nu = self.multipliers[:, :6] @ rhs + self.multipliers[:, 6]
        return x, nu

    def solve(self, rhs: np.ndarray) -> np.ndarray | None:
        """The exact QP solution for ``rhs`` (6,) if this active set is optimal there."""
        x = self.solution[:, :6] @ rhs + self.solution[:, 6]
        if len(self.inactive) and np.min(self.inactive @ x) < -self.TOLERANCE:
            return None
        if len(self.active):
            nu = self.multipliers[:, :6] @ rhs + self.multipliers[:, 6]
            if np.max(nu[6:]) > self.TOLERANCE * (1.0 + float(np.max(np.abs(nu)))):
                return None
        return x


def _active_set_search(
    p: np.ndarray, q: np.ndarray, a: np.ndarray, start: _ActiveSetMap, rhs: np.ndarray
) -> tuple[_ActiveSetMap | None, np.ndarray | None]:
    """Primal-dual active-set iterations (Hintermueller, Ito and Kunisch 2002) from ``start``.

    Each iteration solves the KKT system of the current active set, then drops the rows whose
    multiplier has the wrong sign and adds the inactive rows that are violated; once that
    full update repeats an active set or makes the active rows dependent, only one row changes
    per iteration (the most negative multiplier dropped, else the most violated row added),
    as in a primal active-set method. Stops with the
    map and the exact optimum when the KKT conditions hold (the same test as
    :meth:`_ActiveSetMap.solve`), or with ``(None, None)`` after
    ``ACTIVE_SET_ITERATIONS`` solves, a singular KKT system or a repeated active set.
    """
    tol = _ActiveSetMap.TOLERANCE
    k = len(a) - 6
    current: _ActiveSetMap | None = start
    seen = {start.active.tobytes()}
    single = False
    for _ in range(ACTIVE_SET_ITERATIONS):
        if current is None:
            return None, None
        x, nu = current.evaluate(rhs)
        rows = a[6:] @ x  # (k,) area rows at the KKT point
        lam = np.zeros(k)
        lam[current.active] = -nu[6:]  # >= 0 at the optimum
        dual_tol = tol * (1.0 + float(np.max(np.abs(nu))))
        keep = lam > -dual_tol
        active_mask = np.zeros(k, dtype=bool)
        active_mask[current.active] = True
        violated = ~active_mask & (rows < -tol)
        wrong = active_mask & ~keep
        if not violated.any() and not wrong.any():
            return current, x
        kept = active_mask & keep
        if not single:
            new_active = np.flatnonzero(kept | violated)
            key = new_active.tobytes()
            if key in seen:
                single = True  # the full update cycles: change one row at a time from here
            else:
                seen.add(key)
                current = _ActiveSetMap.for_problem(p, q, a, new_active)
                if current is not None:
                    continue
                single = True  # adding every violated row made the active rows dependent
        # One change: drop the most negative multiplier, else add the most violated row.
        one = active_mask.copy()
        if wrong.any():
            one[np.argmin(np.where(wrong, lam, np.inf))] = False
        else:
            one[np.argmin(np.where(violated, rows, np.inf))] = True
        new_active = np.flatnonzero(one)
        key = new_active.tobytes()
        if key in seen:
            return None, None
        seen.add(key)
        current = _ActiveSetMap.for_problem(p, q, a, new_active)
    return None, None


def _least_violation(struct: _Structure, offset: np.ndarray) -> tuple[np.ndarray, str, int]:
    """Always-feasible QP: balance with slack ``s``, minimise ``|T s|^2 + eta |w|^2_W``.

    Variables ``(x, s)`` with ``A_bal x + s = rhs`` and the same area rows ``G x >= 0``. ``s``
    is the scaled residual about the structure's reference point; ``T`` moves it to the
    caller's point (``offset = (ref - about) / L``), so the minimised quantity is
    ``(|dF|^2 + |dM_about / L|^2) / F_s^2``. The wrench term (weight ``SLACK_WRENCH_WEIGHT``)
    only makes the minimiser unique.
    """
    nx = struct.nx
    a_full = np.hstack([struct.a_dense, np.zeros((struct.m, 6))])
    a_full[:6, nx:] = np.eye(6)
    transform = np.eye(6)
    ox, oy, oz = offset
    transform[3:, :3] = [[0.0, -oz, oy], [oz, 0.0, -ox], [-oy, ox, 0.0]]  # [offset]x
    p_dense = np.zeros((nx + 6, nx + 6))
    p_dense[:nx, :nx] = np.diag(SLACK_WRENCH_WEIGHT * struct.weights)
    p_dense[nx:, nx:] = transform.T @ transform
    mask = np.zeros((struct.m, nx + 6), dtype=bool)
    mask[:6, :nx] = True
    mask[6:, :nx] = struct.a_mask[6:]
    mask[:6, nx:] = np.eye(6, dtype=bool)
    p_mask = np.eye(nx + 6, dtype=bool)
    p_mask[nx:, nx:] = True
    if HIGHS is not None and USE_HIGHS:
        q = np.zeros(nx + 6)
        if struct.slack_qp is None:
            struct.slack_qp = _HighsQP(
                p_dense, np.triu(p_mask), q, a_full, mask, struct.lower, struct.upper
            )
        else:
            struct.slack_qp.load(p_dense, q, a_full, struct.lower, struct.upper)
        name, x_h, iterations = struct.slack_qp.solve()
        if x_h is not None:
            _, exact = struct.slack_qp.polish(p_dense, q, a_full, x_h, struct.lower[:6])
            if exact is not None:
                return exact, "POLISHED", iterations
            return x_h, name, iterations
    if struct.slack_solver is None:
        a_csc, a_flat = _csc_with_pattern(a_full, mask)
        p_csc, p_flat = _csc_with_pattern(np.triu(p_dense), np.triu(p_mask))
        settings = dict(OSQP_SETTINGS)
        settings.update(polishing=True, eps_abs=1e-9, eps_rel=1e-9, max_iter=200000)
        struct.slack_solver = _Solver(
            p_dense,
            p_csc,
            p_flat,
            np.zeros(nx + 6),
            a_full,
            a_csc,
            a_flat,
            struct.lower,
            struct.upper,
            settings,
        )
    else:
        struct.slack_solver.update(struct.lower, struct.upper, a_full, p_dense, np.zeros(nx + 6))
    status_val, x, iterations = struct.slack_solver.solve()
    if not np.all(np.isfinite(x)):
        x = np.zeros(nx + 6)
    return x, _status_name(status_val), iterations
