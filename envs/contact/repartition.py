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
areas and ``nv``). When its matrices are unchanged the last optimal active set is tried
first: its KKT system gives the solution as an affine map of the IGE wrench, and when that
point satisfies the KKT conditions it is the exact optimum (``status == "ACTIVE_SET"``).
Otherwise (and always for ``"effort"``, whose Hessian moves with the posture) a dual
active-set method finds the new optimal set, which is then certified by the KKT conditions:
DAQP (Arnstroem, Bemporad and Axehill 2022, compiled), else, or when DAQP's answer fails the
certificate, the method of Goldfarb and Idnani (1983) in range-space form from the last
optimal active set (:class:`_RangeSpace`); where that stops early (rounding: ``P`` is
ill-conditioned), primal-dual active-set iterations (Hintermueller, Ito and Kunisch 2002) go
on from where it stopped.
Only when they fail is the QP solved by HiGHS (an active-set QP method, persistent per
structure), whose active set is then polished to the exact KKT point
(``status == "POLISHED"``); HiGHS also proves infeasibility, unless the least-violation QP's
multipliers already separate the balance from the areas' cones (a Farkas certificate, see
:func:`_separates`). Warm-started OSQP, in rounds each followed by the same polish, is the
fallback when HiGHS is not installed or stops at its iteration limit.

When no feasible re-partition exists, a second QP that is always feasible is solved: the
balance equality gets a slack ``s`` and ``|dF|^2 + |dM_about / L|^2`` of that slack is
minimised (plus a tiny multiple of the wrench norm for uniqueness) under the same area
constraints, ``L`` the length scale of the areas as they are (the largest distance of a centre
from their mean, at least 0.1 m), so the violation depends on the call's arguments only. The
result then carries that least-violating solution, ``feasible=False`` and the size of the
slack as ``violation``. A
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
from scipy.linalg import lapack

from predyn.envs.contact.area import ContactArea, same_areas, shift_wrench
from predyn.envs.contact.constraints import (
    area_rows,
    fill_balance,
    length_scale,
    scaled_rhs,
    variable_scale,
)
from predyn.envs.contact.highs import HIGHS, colwise, new_highs

try:
    import daqp as _daqp
except ImportError:  # pragma: no cover - daqp is a dependency; the range-space method remains
    _daqp = None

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
"""Use the active-set methods (the last optimal active set when P and A are unchanged, the
dual active-set method from it otherwise) before HiGHS; every answer is the QP's exact KKT
solution, certified. False: HiGHS (or OSQP) and the polish only, the plain path."""
USE_DAQP = True
"""Find the optimal active set with DAQP (Arnstroem, Bemporad and Axehill 2022: the dual
active-set method in compiled code, about 25 us for these QPs against 200-250 us for the
range-space method in Python) before the range-space method; its active set is certified by
the full KKT system like any other. False: the range-space method alone."""
DAQP_PRIMAL_TOLERANCE = 1e-10
"""DAQP's primal tolerance (scaled rows; its default 1e-6 leaves rows violated by more than
the certificate's 1e-9)."""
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
    """How the returned solution was found: ``"ACTIVE_SET"`` (certified KKT point of an active
    set found by the active-set methods), ``"POLISHED"`` (certified KKT point of HiGHS's or
    OSQP's active set), else the HiGHS (``"HIGHS_..."``) or OSQP status of the QP whose
    solution is returned."""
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
        self.daqp_sense = np.zeros(m, dtype=np.int32)  # DAQP's row types: balance rows equal
        self.daqp_sense[:6] = _DAQP_EQUALITY
        self.weights = self._wrench_weights()  # (nx,) diagonal of the wrench-norm term
        self.weight_sum = float(np.sum(self.weights))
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
        # blockdiag(R_i^T, L R_i^T): the effort objective's G^T = effort_left @ J (see there).
        self.effort_left = np.zeros((nx, nx))
        self.solver: _Solver | None = None
        self.slack_solver: _Solver | None = None
        self.qp: _HighsQP | None = None
        self.slack_qp: _HighsQP | None = None
        # A, P or q changed since the OSQP (HiGHS) problem was last loaded.
        self.solver_stale = False
        self.highs_stale = False
        self.active_set: _ActiveSetMap | None = None
        self.last_com = np.full(3, np.nan)
        self.length_now = self.length
        self.factor: _RangeSpace | None = None  # of (P, q, A) as they are now
        # The rays of the areas' cones (ContactArea.cone_generators) in scaled variables.
        self.local_rays = [np.asarray(a.cone_generators) / self.scale[:6] for a in areas]
        self.rays = np.zeros((6, sum(len(g) for g in self.local_rays)))
        self.horizontal = False  # every area on a horizontal plane, e3 = +z
        self.slack_active = _NO_ROWS  # last optimal active set of the least-violation QP
        self.reached = _NO_ROWS  # area rows the last dual active-set run ended with
        self.last_active = _NO_ROWS  # the last optimal active set (of any solver)

    def range_space(self) -> _RangeSpace:
        """The range-space data of the current ``(P, q, A)`` (computed on first use)."""
        if self.factor is None:
            self.factor = _RangeSpace(self.p_dense, self.q, self.a_dense)
        return self.factor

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
        if same_areas(areas, self.last_areas):
            return False
        for i, area in enumerate(areas):
            self.rotations[i] = area.rotation
            self.centers[i] = area.center
            self.rotations_t[i] = area.rotation.T
            blk = slice(6 * i, 6 * i + 3)
            self.effort_left[blk, blk] = area.rotation.T
            mom = slice(6 * i + 3, 6 * i + 6)
            self.effort_left[mom, mom] = self.length * area.rotation.T
        fill_balance(self.a_dense[:6], areas, self.ref, self.length)
        self.horizontal = all(abs(float(a.e3[2]) - 1.0) <= 1e-12 for a in areas)
        start = 0
        for i, local in enumerate(self.local_rays):  # the cones' rays in balance units
            stop = start + len(local)
            self.rays[:, start:stop] = self.a_dense[:6, 6 * i : 6 * i + 6] @ local.T
            start = stop
        # The length scale of the areas as they are now (the structure's own, fixed at its
        # creation, only scales its variables): it weighs moments in the violation, which
        # is then a function of the call's arguments alone.
        self.length_now = length_scale(self.centers, self.centers.mean(axis=0))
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
        and same_areas(areas, last.last_areas)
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
    # G = [J_i^T T_i D] (nv, 6n), T_i = blockdiag(R_i, R_i), D = diag(1,1,1,L,L,L); built as
    # its transpose, rows (i, linear / angular, axis of R_i): one product with the
    # block-diagonal D T^T of the areas.
    gt = struct.effort_left @ jacobians.reshape(struct.nx, -1)  # (6n, nv)
    gtg = gt @ gt.T
    flat = gt.ravel()
    reg = EFFORT_REGULARIZATION * max(float(flat @ flat), 1e-12) / struct.weight_sum  # tr(G^T G)
    p[:] = gtg
    p.flat[:: struct.nx + 1] += reg * struct.weights
    np.multiply(gt @ tau_free, -1.0 / force_scale, out=struct.q)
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
    if a_changed or p_changed:
        struct.factor = None
    rx, ry, rz = struct.ref_list
    rhs = scaled_rhs(
        (fx, fy, fz, mx, my, mz), (ax, ay, az), struct.ref_list, force_scale, struct.length
    )
    struct.lower[:6] = rhs
    struct.upper[:6] = rhs
    rhs_v = struct.lower[:6]
    offset = np.array([rx - ax, ry - ay, rz - az]) / struct.length
    moment_scale = struct.length / struct.length_now
    x = None
    proven: tuple[np.ndarray, float] | None = None  # certified least violation > tolerance
    last = struct.active_set
    if ACTIVE_SET_SHORTCUT:
        if last is not None and not (a_changed or p_changed):
            x = last.solve(rhs_v)  # same matrices: the last map, if still optimal
        if x is None:
            # The dual active-set method from the last active set (or from the balance rows
            # alone), its answer certified by the full KKT system; primal-dual active-set
            # updates where it stops.
            found, x = _dual_active_set(struct, struct.last_active, rhs_v)
            if found is not None:
                struct.active_set = found
                struct.last_active = found.active
        if x is None:
            # No certified optimum: the least-violation QP's balance multipliers, when they
            # separate the balance right-hand side from every ray of the areas' cones (a
            # Farkas certificate), prove that no feasible partition exists; otherwise HiGHS
            # decides.
            slack = _least_violation_exact(struct, offset, moment_scale)
            if slack is not None and _separates(struct, slack[1], rhs_v):
                slack_violation = _violation(struct, slack[0], offset, moment_scale, force_scale)
                if slack_violation > FEASIBILITY_TOLERANCE * force_scale:
                    proven = (slack[0], slack_violation)
    used_shortcut = x is not None
    exact = used_shortcut
    solver = struct.solver
    status_name = ""
    if x is not None:
        status_val, iterations = 1, 0
        struct.solver_stale = struct.solver_stale or a_changed or p_changed
        struct.highs_stale = struct.highs_stale or a_changed or p_changed
    elif proven is not None:
        status_val, iterations, x = 3, 0, proven[0][: struct.nx]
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
        if proven is not None:
            x_full, status, violation = proven[0], "ACTIVE_SET", proven[1]
        else:
            x_full, status, iterations = _least_violation(struct, offset, moment_scale)
            violation = _violation(struct, x_full, offset, moment_scale, force_scale)
        x = x_full[: struct.nx]
        scaled_res = struct.balance @ x - struct.lower[:6]
        feasible = violation <= FEASIBILITY_TOLERANCE * force_scale
        if solver is not None:
            solver.warm_start(x)
    local = x * struct.scale
    local *= force_scale
    wrenches = np.matmul(local.reshape(struct.n, 2, 3), struct.rotations_t).reshape(struct.n, 6)
    # The residual in N and N m, its moment moved from ``ref`` to ``about``.
    scaled_res[:3] *= force_scale
    scaled_res[3:] *= force_scale * struct.length
    residual = shift_wrench(scaled_res, struct.ref_list, (ax, ay, az))
    return Repartition(
        wrenches=wrenches,
        feasible=bool(feasible),
        violation=0.0 if feasible else violation,
        residual=residual,
        length_scale=struct.length_now,
        objective=objective,
        status=status,
        iterations=iterations,
    )


_SOLVED = (1, 2)
_NO_ROWS = np.zeros(0, dtype=np.intp)
_BALANCE_ROWS = np.arange(6)
_EYE6 = np.eye(6)
_dgesv = lapack.dgesv
_dpotrf = lapack.dpotrf
_dtrtrs = lapack.dtrtrs
_EYE = np.eye(256)
DUAL_ACTIVE_SET_STEPS = 200
"""Largest number of added rows (and partial steps) of the dual active-set method."""
_MAX_ITER = osqp.SolverStatus.OSQP_MAX_ITER_REACHED.value
_STATUS_NAMES = {member.value: member.name for member in osqp.SolverStatus}


def _status_name(status_val: int) -> str:
    return _STATUS_NAMES.get(status_val, str(status_val))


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
        struct.last_active = polished.active
    if polished is not None:
        exact_x = polished.solve(rhs)
        assert exact_x is not None
        return 1, exact_x, iterations, True
    if status_val == 1:
        struct.active_set = _ActiveSetMap.from_dual(struct, solver.last_y)
        if struct.active_set is not None:
            struct.last_active = struct.active_set.active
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
    if candidate is not None:
        struct.last_active = candidate.active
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
        area_rows: np.ndarray,
    ) -> None:
        self.active = active  # (n_active,) indices of the active area rows
        self.solution = solution  # (nx, 7): X and x_0
        self.multipliers = multipliers  # (6 + n_active, 7): N and nu_0 (balance rows first)
        self.area_rows = area_rows  # (k, nx) every area row (the active ones are 0 at x)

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
        nx, k = a.shape[1], 6 + len(active)
        if k > nx:
            return None
        kkt = _kkt_matrix(p, a, active)
        rhs = np.zeros((nx + k, 7))
        rhs[nx : nx + 6, :6] = _EYE6
        rhs[:nx, 6] = -q
        _, _, sol, info = _dgesv(kkt, rhs)
        if info != 0:
            return None
        scale = 1.0 + max(1.0, float(np.abs(q).max()))
        if not float(np.abs(kkt @ sol - rhs).max()) <= 1e-9 * scale:  # also catches NaN
            return None
        return cls(active, sol[:nx], sol[nx:], a[6:])

    def evaluate(self, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """KKT point ``x`` (nx,) and multipliers ``nu`` (6 + n_active,) for ``rhs`` (6,)."""
        x = self.solution[:, :6] @ rhs + self.solution[:, 6]
        nu = self.multipliers[:, :6] @ rhs + self.multipliers[:, 6]
        return x, nu

    def solve(self, rhs: np.ndarray) -> np.ndarray | None:
        """The exact QP solution for ``rhs`` (6,) if this active set is optimal there."""
        x = self.solution[:, :6] @ rhs + self.solution[:, 6]
        nu = self.multipliers[:, :6] @ rhs + self.multipliers[:, 6]
        return x if _kkt_signs_hold(self.area_rows @ x, nu) else None


class _RangeSpace:
    """Range-space data of ``min 1/2 x^T P x + q^T x``, ``a[:6] x = rhs``, ``a[6:] x >= 0``.

    With ``P`` positive definite, stationarity ``P x + q = A_W^T lam`` over the active rows
    ``W`` (the six balance rows and some area rows, ``lam >= 0`` on the latter) gives
    ``x = P^-1 (A_W^T lam - q)`` and row values ``A x = (A P^-1 A_W^T) lam - A P^-1 q``, so
    with ``P^-1 [A^T q]`` and ``A P^-1 [A^T q]`` computed once per ``(P, q, A)`` every change of
    ``W`` is a small update of the inverse of ``S_W = A_W P^-1 A_W^T``.
    """

    def __init__(self, p: np.ndarray, q: np.ndarray, a: np.ndarray) -> None:
        m, nx = a.shape
        self.m = m
        self.nx = nx
        self.blocked = False  # the last dual_active_set stopped on a row it could not add
        columns = np.empty((m + 1, nx))
        columns[:m] = a
        columns[m] = q
        chol, info = _dpotrf(p, lower=1)  # P = L L^T
        self.ok = info == 0
        if self.ok:
            half, info = _dtrtrs(chol, columns.T, lower=1)  # L^-1 [A^T q] (nx, m + 1)
            self.ok = info == 0
            self.gram = (half.T @ half)[:m]  # (m, m + 1): A P^-1 A^T, then A P^-1 q
            diagonal = np.diagonal(self.gram)
            self.ok = bool(np.all(diagonal > 0.0))
            self.row_scale = 1.0 / np.sqrt(np.maximum(diagonal, 1e-300))  # (m,)
            scaled = self.gram * self.row_scale[:, None]
            scaled[:, :m] *= self.row_scale[None, :]
            self.scaled_gram = scaled  # D gram D, and D A P^-1 q

    def dual_active_set(self, start: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, bool]:
        """Optimal active area rows by the dual active-set method, and whether it converged.

        Goldfarb and Idnani (1983) in range-space form: from the rows ``start`` (indices into
        ``a[6:]``), minus those whose multiplier is negative, which keeps the multipliers dual
        feasible, the most violated row is added while the multipliers of the active rows
        move along the direction that keeps those rows at zero; a row whose multiplier
        reaches zero first is dropped (a partial step). The dual objective increases at every
        step, so the method ends at the optimum. It stops early (False, with the rows reached,
        a good start for other methods) when the balance cannot be met or rounding breaks a
        Schur complement (the range space squares the conditioning of ``P``), and after
        ``DUAL_ACTIVE_SET_STEPS`` steps. The caller certifies the answer with the full KKT
        system.
        """
        self.blocked = False
        if not self.ok:
            return start, False
        m = self.m
        # Rows scaled to unit P^-1-norm (a positive scaling of a row changes neither its
        # constraint nor the active sets): S_W then has a unit diagonal, which keeps its
        # inverse accurate when P's eigenvalues spread widely.
        gram, unit = self.scaled_gram, self.row_scale
        g = gram[:, m]
        target = g.copy()  # b + A P^-1 q, b = [rhs; 0]: S_W lam = target_W (scaled rows)
        target[:6] += rhs * unit[:6]
        tol_rows = _ActiveSetMap.TOLERANCE * unit[6:]  # primal tolerance per scaled area row
        tol = _ActiveSetMap.TOLERANCE
        # Working arrays, used up to the number r of active rows: the inverse of S_W, the
        # columns gram[:, W], the rows W (balance rows first) and their multipliers.
        cap = self.nx + 1
        inverse = np.zeros((cap, cap))
        columns = np.zeros((m, cap), order="F")
        rows = np.zeros(cap, dtype=np.intp)
        lam = np.zeros(cap)
        r = 6 + len(start)
        rows[:6] = _BALANCE_ROWS
        rows[6:r] = start + 6
        columns[:, :r] = gram[:, rows[:r]]
        first = _inverse(columns[rows[:r], :r]) if r <= self.nx else None
        if first is None:
            r = 6
            first = _inverse(gram[:6, :6])
            if first is None:
                return start, False
            columns[:, :6] = gram[:, :6]
        inverse[:r, :r] = first
        lam[:r] = first @ target[rows[:r]]

        def active() -> np.ndarray:
            return np.sort(rows[6:r] - 6)

        def drop(k: int) -> bool:
            """Remove active row k (an area row); the last one takes its place."""
            nonlocal r
            last = r - 1
            pivot = float(inverse[k, k])
            rows[k] = rows[last]
            lam[k] = lam[last]
            columns[:, k] = columns[:, last]
            if pivot > 1e-12 * float(np.abs(inverse[:r, :r]).max()):
                inverse[:r, :r] -= np.outer(inverse[:r, k], inverse[k, :r] / pivot)
                inverse[k, :r] = inverse[last, :r]
                inverse[:r, k] = inverse[:r, last]
                r = last
                return True
            r = last
            fresh = _inverse(columns[rows[:r], :r])
            if fresh is None:
                return False
            inverse[:r, :r] = fresh
            return True

        while r > 6:  # drop the rows of negative multipliers, the most negative first
            values = lam[6:r].tolist()
            k = min(range(len(values)), key=values.__getitem__)
            if values[k] >= -tol * (1.0 + float(np.abs(lam[:r]).max())):
                break
            if not drop(6 + k):
                return active(), False
            lam[:r] = inverse[:r, :r] @ target[rows[:r]]
        for _ in range(DUAL_ACTIVE_SET_STEPS):
            values_area = columns[6:, :r] @ lam[:r] - g[6:]  # (k,) area rows at the point
            values_area[rows[6:r] - 6] = np.inf
            excess = values_area + tol_rows
            t = int(excess.argmin())
            if excess[t] >= 0.0:
                return active(), True
            violation = float(values_area[t])
            t += 6
            step_total = 0.0  # multiplier of the row being added
            while True:
                column = columns[t, :r]  # gram[W, t]
                direction = inverse[:r, :r] @ column
                diagonal = float(gram[t, t])
                z = diagonal - float(column @ direction)  # > 0 unless t depends on W
                scale = 1e-8 * (1.0 + abs(diagonal))
                if z <= scale:
                    # A Schur complement of a positive semidefinite matrix: a negative one is
                    # rounding in the updated inverse; refresh it before concluding.
                    fresh = _inverse(columns[rows[:r], :r])
                    if fresh is None:
                        return active(), False
                    inverse[:r, :r] = fresh
                    lam[:r] = fresh @ (target[rows[:r]] - column * step_total)
                    violation = float(column @ lam[:r]) + diagonal * step_total - float(g[t])
                    direction = fresh @ column
                    z = diagonal - float(column @ direction)
                # With nx active rows every other row depends on them.
                full = -violation / z if z > scale and r < self.nx else math.inf
                partial, k = math.inf, -1
                if r > 6:
                    d = direction[6:].tolist()
                    threshold = 1e-12 * (1.0 + max(map(abs, d)))
                    for i, (li, di) in enumerate(zip(lam[6:r].tolist(), d, strict=True)):
                        if di > threshold and li / di < partial:
                            partial, k = li / di, 6 + i
                if full == partial == math.inf:
                    self.blocked = True  # t depends on rows that must stay: likely infeasible
                    return active(), False
                if full <= partial:
                    scaled = direction / z
                    lam[:r] -= full * direction
                    lam[r] = step_total + full
                    inverse[:r, :r] += np.outer(direction, scaled)
                    inverse[:r, r] = -scaled
                    inverse[r, :r] = -scaled
                    inverse[r, r] = 1.0 / z
                    rows[r] = t
                    columns[:, r] = gram[:, t]
                    r += 1
                    break
                lam[:r] -= partial * direction
                step_total += partial
                violation += partial * z
                if not drop(k):
                    return active(), False
        return active(), False


def _inverse(mat: np.ndarray) -> np.ndarray | None:
    """Inverse of a small square matrix by LAPACK, or None if singular."""
    _, _, inv, info = _dgesv(mat, _EYE[: len(mat), : len(mat)])
    return inv if info == 0 else None


def _kkt_matrix(p: np.ndarray, a: np.ndarray, active: np.ndarray) -> np.ndarray:
    """KKT matrix ``[[P, A_act^T], [A_act, 0]]`` of the balance rows and the ``active`` rows.

    ``p`` (nx, nx), ``a`` (6 + k, nx); ``active`` indexes ``a[6:]``.
    """
    nx = a.shape[1]
    a_act = a[np.concatenate((_BALANCE_ROWS, active + 6))]  # (k, nx)
    k = a_act.shape[0]
    kkt = np.zeros((nx + k, nx + k))
    kkt[:nx, :nx] = p
    kkt[:nx, nx:] = a_act.T
    kkt[nx:, :nx] = a_act
    return kkt


def _kkt_point(
    p: np.ndarray, q: np.ndarray, a: np.ndarray, active: np.ndarray, rhs: np.ndarray
) -> np.ndarray | None:
    """The QP's exact optimum if ``active`` is its optimal active set, else None.

    The KKT system of the active rows is solved for this ``rhs`` alone (LU) and certified as in
    :meth:`_ActiveSetMap.for_problem` and :meth:`_ActiveSetMap.solve`: its residual, the area
    rows ``>= 0`` and the active rows' multipliers ``<= 0``.
    """
    nx, k = a.shape[1], 6 + len(active)
    if k > nx:
        return None
    kkt = _kkt_matrix(p, a, active)
    b = np.zeros(nx + k)
    b[:nx] = -q
    b[nx : nx + 6] = rhs
    _, _, sol, info = _dgesv(kkt, b)
    if info != 0:
        return None
    scale = 1.0 + max(1.0, float(np.abs(b).max()))
    if not float(np.abs(kkt @ sol - b).max()) <= 1e-9 * scale:  # also catches NaN
        return None
    x = sol[:nx]
    return x if _kkt_signs_hold(a[6:] @ x, sol[nx:]) else None


def _kkt_signs_hold(area_values: np.ndarray, nu: np.ndarray) -> bool:
    """The inequality half of the KKT test, at :attr:`_ActiveSetMap.TOLERANCE`.

    Every area row ``>= 0`` at the point (``area_values``, (k,)) and no area row's multiplier
    positive (``nu``: the balance rows' six first, then the active rows' or every row's, zero
    where inactive).
    """
    tol = _ActiveSetMap.TOLERANCE
    if not float(area_values.min()) >= -tol:  # also catches NaN
        return False
    return len(nu) == 6 or float(nu[6:].max()) <= tol * (1.0 + float(np.abs(nu).max()))


def _dual_active_set(
    struct: _Structure, start: np.ndarray, rhs: np.ndarray
) -> tuple[_ActiveSetMap | None, np.ndarray | None]:
    """Map and exact solution of the structure's QP by the dual active-set method.

    It starts from the rows ``start``; its answer is certified by the full KKT system (for
    ``"effort"`` without a map: only the point, ``(None, x)``). Where that fails, primal-dual
    active-set updates go on from the rows it reached (``(None, None)`` if they fail too, or
    when the method stopped on a row it could not add, the sign of an infeasible balance).
    """
    if USE_DAQP and _daqp is not None:
        flag, solution = _daqp_solve(struct, struct.p_dense, struct.q, struct.a_dense)
        if flag == _DAQP_INFEASIBLE:
            struct.reached = _NO_ROWS
            return None, None  # most likely infeasible: the caller tries to prove it
        if solution is not None:
            point, rows, _ = solution
            struct.reached = rows
            if struct.objective == "effort":
                # P changes with every call: only the point and its active set are kept.
                struct.active_set = None
                struct.last_active = rows
                return None, point
            compiled = _ActiveSetMap.build(struct, rows)
            mapped = compiled.solve(rhs) if compiled is not None else None
            if compiled is not None and mapped is not None:
                return compiled, mapped
    space = struct.range_space()
    active, converged = space.dual_active_set(start, rhs)
    struct.reached = active
    if space.blocked:
        return None, None  # most likely infeasible: the caller tries to prove it
    if converged and struct.objective == "effort":
        # P changes with every call: no map is worth keeping, only the active set.
        x = _kkt_point(struct.p_dense, struct.q, struct.a_dense, active, rhs)
        if x is not None:
            struct.active_set = None
            struct.last_active = active
            return None, x
    found = _ActiveSetMap.build(struct, active)
    x = found.solve(rhs) if converged and found is not None else None
    if x is None and len(start):
        # Rounding (P is ill-conditioned) led the warm start astray: start from the balance
        # rows alone.
        cold, cold_converged = space.dual_active_set(start[:0], rhs)
        cold_map = _ActiveSetMap.build(struct, cold)
        if cold_map is not None:
            found = cold_map
            x = found.solve(rhs) if cold_converged else None
    if found is None:
        found = _ActiveSetMap.build(struct, start)
        if found is None:
            return None, None
    if x is not None:
        return found, x
    return _active_set_search(struct.p_dense, struct.q, struct.a_dense, found, rhs)


def _daqp_solve(
    struct: _Structure, p: np.ndarray, q: np.ndarray, a: np.ndarray
) -> tuple[int, tuple[np.ndarray, np.ndarray, np.ndarray] | None]:
    """``min 1/2 x^T P x + q^T x``, ``a[:6] x = rhs``, ``a[6:] x >= 0`` by DAQP, certified.

    The rows' bounds are the structure's (``rhs = struct.lower[:6] = struct.upper[:6]``, the
    area rows in ``[0, inf)``), as HiGHS and OSQP get them; the main and least-violation QPs
    share them.

    Returns DAQP's exit flag and, when its answer passes the KKT test of
    :func:`_kkt_point` (same tolerances), the optimum ``x``, its active area rows (indices
    into ``a[6:]``, the rows with a nonzero multiplier) and the multipliers ``nu`` (m,) with
    ``P x + q + A^T nu = 0``; None otherwise. An infeasibility DAQP
    reports is for the caller to prove (or HiGHS to refute).
    """
    rhs = struct.lower[:6]
    x, _, flag, info = _daqp.solve(
        p, q, a, struct.upper, struct.lower, struct.daqp_sense, primal_tol=DAQP_PRIMAL_TOLERANCE
    )
    if flag != _DAQP_OPTIMAL:
        return flag, None
    nu = info["lam"]  # P x + q + A^T nu = 0, nu <= 0 on active area rows (as in the maps)
    active = np.flatnonzero(nu[6:])
    rows = a @ x
    # One vector of the equalities' residuals: stationarity, balance, the active area rows.
    residual = np.concatenate((p @ x + q + a.T @ nu, rows[:6] - rhs, rows[6:][active]))
    scale = 1.0 + max(1.0, float(np.abs(q).max()), float(np.abs(rhs).max()))
    if not (
        float(np.abs(residual).max()) <= 1e-9 * scale  # also catches NaN
        and _kkt_signs_hold(rows[6:], nu)
    ):
        return flag, None
    return flag, (x, active, nu)


_DAQP_EQUALITY = 5
"""DAQP's ``sense`` flag of an equality row."""
_DAQP_OPTIMAL = 1
_DAQP_INFEASIBLE = -1
"""DAQP's exit flags of an optimum and of a primal infeasible problem."""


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


_ORIGIN = np.zeros(3)


def _violation(
    struct: _Structure,
    x_full: np.ndarray,
    offset: np.ndarray,
    moment_scale: float,
    force_scale: float,
) -> float:
    """``sqrt(|dF|^2 + |dM_about / L|^2)`` (N) of the balance residual of ``x_full[:nx]``."""
    scaled_res = struct.balance @ x_full[: struct.nx] - struct.lower[:6]
    moved = shift_wrench(scaled_res, offset, _ORIGIN)  # M + offset x F
    moved[3:] *= moment_scale
    return force_scale * float(np.sqrt(moved @ moved))


def _least_violation_problem(
    struct: _Structure, offset: np.ndarray, moment_scale: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The least-violation QP (see :func:`_least_violation`).

    ``P`` (nx + 6, nx + 6), ``A`` (m, nx + 6) and their sparsity patterns.
    """
    nx = struct.nx
    a_full = np.hstack([struct.a_dense, np.zeros((struct.m, 6))])
    a_full[:6, nx:] = np.eye(6)
    transform = np.eye(6)
    ox, oy, oz = offset
    transform[3:, :3] = [[0.0, -oz, oy], [oz, 0.0, -ox], [-oy, ox, 0.0]]  # [offset]x
    transform[3:] *= moment_scale
    p_dense = np.zeros((nx + 6, nx + 6))
    p_dense[:nx, :nx] = np.diag(SLACK_WRENCH_WEIGHT * struct.weights)
    p_dense[nx:, nx:] = transform.T @ transform
    mask = np.zeros((struct.m, nx + 6), dtype=bool)
    mask[:6, :nx] = True
    mask[6:, :nx] = struct.a_mask[6:]
    mask[:6, nx:] = np.eye(6, dtype=bool)
    p_mask = np.eye(nx + 6, dtype=bool)
    p_mask[nx:, nx:] = True
    return p_dense, a_full, mask, p_mask


def _least_violation_exact(
    struct: _Structure, offset: np.ndarray, moment_scale: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """The least-violation QP's certified optimum by the dual active-set method, or None.

    By DAQP, else by the range-space method warm-started from where the main QP's method
    stopped, else from the last optimum; returns the solution (nx + 6,) and the balance rows'
    multipliers (6,).
    """
    p_dense, a_full, _, _ = _least_violation_problem(struct, offset, moment_scale)
    q = np.zeros(struct.nx + 6)
    rhs = struct.lower[:6]
    if USE_DAQP and _daqp is not None:
        _, solution = _daqp_solve(struct, p_dense, q, a_full)
        if solution is not None:
            point, struct.slack_active, nu = solution
            return point, nu[:6]
    space = _RangeSpace(p_dense, q, a_full)
    # From the rows where the main QP stopped (near the least violation), else the last one.
    active, converged = space.dual_active_set(struct.reached, rhs)
    if not converged:
        active, converged = space.dual_active_set(struct.slack_active, rhs)
    if not converged:
        return None
    found = _ActiveSetMap.for_problem(p_dense, q, a_full, active)
    x = found.solve(rhs) if found is not None else None
    if found is None or x is None:
        return None
    struct.slack_active = active
    return x, found.multipliers[:6, :6] @ rhs + found.multipliers[:6, 6]


def _separates(struct: _Structure, y: np.ndarray, rhs: np.ndarray) -> bool:
    """Whether ``y`` (6,) proves the balance ``sum_j mu_j g_j = rhs``, ``mu >= 0``, infeasible.

    ``g_j`` are the rays of the areas' cones, each with a unit normal force. Every feasible
    ``mu`` gives ``y . rhs >= min_j (y . g_j) sum_j mu_j``; on horizontal areas ``sum_j mu_j``
    is the (scaled) vertical force ``rhs[2]``, so ``y . rhs`` below that bound (by a clear
    margin) is a proof (Farkas' lemma, with the slack the least-violation QP's small wrench
    weight leaves in its multipliers). Areas on other planes get no proof (False).
    """
    if not struct.horizontal:
        return False
    along = y @ struct.rays  # (N,)
    total = max(float(rhs[2]), 0.0)  # sum of the rays' weights of any feasible partition
    clear = 1e-6 * float(np.abs(y).max()) * (1.0 + float(np.abs(rhs).max()))
    target = float(y @ rhs)
    if target < min(float(along.min()), 0.0) * total - clear:
        return True
    return -target < min(-float(along.max()), 0.0) * total - clear


def _least_violation(
    struct: _Structure, offset: np.ndarray, moment_scale: float
) -> tuple[np.ndarray, str, int]:
    """Always-feasible QP: balance with slack ``s``, minimise ``|T s|^2 + eta |w|^2_W``.

    Variables ``(x, s)`` with ``A_bal x + s = rhs`` and the same area rows ``G x >= 0``. ``s``
    is the scaled residual about the structure's reference point (moments divided by the
    structure's ``L_s``); ``T`` moves it to the caller's point (``offset = (ref - about) /
    L_s``) and rescales moments by ``moment_scale = L_s / L`` (``L`` the areas' current length
    scale), so the minimised quantity is ``(|dF|^2 + |dM_about / L|^2) / F_s^2``. The wrench
    term (weight ``SLACK_WRENCH_WEIGHT``) only makes the minimiser unique.
    """
    nx = struct.nx
    if ACTIVE_SET_SHORTCUT:
        certified = _least_violation_exact(struct, offset, moment_scale)
        if certified is not None:
            return certified[0], "ACTIVE_SET", 0
    p_dense, a_full, mask, p_mask = _least_violation_problem(struct, offset, moment_scale)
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
