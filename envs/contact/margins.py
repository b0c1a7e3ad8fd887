"""Stability margins against tipping and slipping as linear programs (seed sec. 10.6.2).

For an IGE component ``k`` the margin ``Delta^+`` (``Delta^-``) is the largest increase
(decrease) of that component, all other IGE components fixed, for which a feasible
re-partition still exists: contact wrenches balancing the perturbed IGE wrench under the
linear NCM constraint (7.7.16), friction pyramid (7.8.1) and linear torsion bound (7.8.8).
The seed lists ten meaningful ones (sec. 10.6): tipping about the two horizontal axes and
slipping along them and about the vertical. In the project frame (z up) these are the
margins of ``Mx, My`` (tipping) and ``Fx, Fy, Mz`` (slipping); the vertical force is left out.
Moments are about ``about``; a force perturbation acts at ``about``.

Each margin is an LP in ``(x, delta)``: ``A_bal x + delta = -ige`` (scaled, see
:mod:`predyn.envs.contact.constraints`), area rows ``G x >= 0``, ``delta_j = 0`` for
``j != k``, optimise ``+-delta_k``. The default backend keeps ten persistent HiGHS instances
(one per margin) per area-set structure; each step changes only the balance right-hand side,
so dual simplex warm-starts from that margin's previous optimal basis, and when that basis is
still primal feasible for the new right-hand side (it stays dual feasible: costs and matrix
are unchanged) the optimum is read off its active-set solution map without calling HiGHS.
``backend="linprog"`` solves the same LPs with ``scipy.optimize.linprog`` (HiGHS, built from
scratch each time): the plain reference. The HiGHS instances come from scipy's bundled
bindings (``scipy.optimize._highspy``, a private module; see
:mod:`predyn.envs.contact.highs`), else from ``highspy``; without either the linprog path is
used.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from typing import Any, Literal, NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from predyn.envs.contact.area import ContactArea
from predyn.envs.contact.constraints import area_rows, fill_balance, length_scale, scaled_rhs
from predyn.envs.contact.highs import HIGHS, new_highs

Backend = Literal["highs", "linprog"]

MARGIN_COMPONENTS: tuple[tuple[str, int], ...] = (
    ("mx", 3),
    ("my", 4),
    ("fx", 0),
    ("fy", 1),
    ("mz", 5),
)
"""The five IGE components with margins (name, index in ``[F; M]``): tipping about x and y,
slipping along x and y and about z (sec. 10.6)."""


class StabilityMargins(NamedTuple):
    """The ten margins of sec. 10.6.2 (N for forces, N m for moments).

    ``*_plus`` is the largest increase and ``*_minus`` the largest decrease of that IGE
    component a feasible re-partition can absorb; ``inf`` when unbounded, negative when the
    unperturbed wrench is itself infeasible (the distance to feasibility), ``nan`` when no
    value of that component is feasible.
    """

    mx_plus: float
    mx_minus: float
    my_plus: float
    my_minus: float
    fx_plus: float
    fx_minus: float
    fy_plus: float
    fy_minus: float
    mz_plus: float
    mz_minus: float

    def as_array(self) -> np.ndarray:
        """The ten margins in field order, (10,)."""
        return np.array(self, dtype=float)

    @property
    def tipping(self) -> np.ndarray:
        """``(mx_plus, mx_minus, my_plus, my_minus)``, (4,)."""
        return self.as_array()[:4]

    @property
    def slipping(self) -> np.ndarray:
        """``(fx_plus, fx_minus, fy_plus, fy_minus, mz_plus, mz_minus)``, (6,)."""
        return self.as_array()[4:]


class _MarginLP:
    """Ten persistent HiGHS LPs (one per margin) for a structure of areas.

    Each LP keeps its own cost vector, bounds and optimal basis, so from one time step to
    the next only the balance right-hand side changes and dual simplex restarts from the
    previous optimal basis (typically zero to a few iterations).
    """

    def __init__(self, areas: Sequence[ContactArea]) -> None:
        assert HIGHS is not None
        centers = np.array([a.center for a in areas])
        self.n = len(areas)
        self.ref = centers.mean(axis=0)
        self.length = length_scale(centers, self.ref)
        nx = 6 * self.n
        self.nx = nx
        rows = area_rows(areas, self.length)
        self.dense = np.zeros((6 + len(rows), nx + 6))
        self.dense[6:, :nx] = rows
        self.dense[:6, nx:] = np.eye(6)
        mask = self.dense != 0.0
        mask[:6, :nx] = True
        mask[3:6, nx : nx + 3] = True  # moment of a force perturbation acting at `about`
        self.mask = mask
        self.last_arm = np.zeros(3)
        self.last_areas: tuple[ContactArea, ...] = ()
        self.m = self.dense.shape[0]
        status = HIGHS.HighsModelStatus
        self.optimal = status.kOptimal
        self.unbounded = (status.kUnbounded, status.kUnboundedOrInfeasible)
        self.lps: list[tuple[Any, int, float]] = []
        self.units = np.empty(10)
        for _, comp in MARGIN_COMPONENTS:
            for cost in (-1.0, 1.0):
                highs = new_highs()
                self.lps.append((highs, comp, cost))
                self.units[len(self.lps) - 1] = 1.0 if comp < 3 else self.length
        self.inf = self.lps[0][0].getInfinity()
        self.maps: list[tuple[np.ndarray] | None] = [None] * 10

    def set_areas(self, areas: Sequence[ContactArea]) -> None:
        """Load the LPs for the areas' poses (no-op for the same area objects)."""
        if len(areas) == len(self.last_areas) and all(
            a is b for a, b in zip(areas, self.last_areas, strict=True)
        ):
            return
        balance = np.zeros((6, self.nx))
        fill_balance(balance, areas, self.ref, self.length)
        self.dense[:6, : self.nx] = balance
        self.dense[3:6, self.nx : self.nx + 3] = _perturbation_moments(self.last_arm)
        for highs, comp, cost in self.lps:
            highs.passModel(self._model(comp, cost))
        self.maps = [None] * 10
        self.last_areas = tuple(areas)

    def _model(self, comp: int, cost: float) -> Any:
        cols, rows = np.nonzero(self.mask.T)
        lp = HIGHS.HighsLp()
        lp.num_col_ = self.nx + 6
        lp.num_row_ = self.m
        col_cost = np.zeros(self.nx + 6)
        col_cost[self.nx + comp] = cost
        lp.col_cost_ = col_cost
        lower = np.concatenate([np.full(self.nx, -self.inf), np.zeros(6)])
        upper = np.concatenate([np.full(self.nx, self.inf), np.zeros(6)])
        lower[self.nx + comp] = -self.inf
        upper[self.nx + comp] = self.inf
        lp.col_lower_ = lower
        lp.col_upper_ = upper
        lp.row_lower_ = np.zeros(self.m)
        lp.row_upper_ = np.concatenate([np.zeros(6), np.full(self.m - 6, self.inf)])
        lp.a_matrix_.format_ = HIGHS.MatrixFormat.kColwise
        lp.a_matrix_.start_ = np.concatenate(
            [[0], np.cumsum(np.bincount(cols, minlength=self.nx + 6))]
        ).astype(np.int32)
        lp.a_matrix_.index_ = rows.astype(np.int32)
        lp.a_matrix_.value_ = self.dense[rows, cols]
        return lp

    def set_about(self, about: np.ndarray) -> None:
        """Make the force-perturbation columns act at ``about``: ``(about - ref) x e_j / L``."""
        arm = (about - self.ref) / self.length
        if np.array_equal(arm, self.last_arm):
            return
        block = _perturbation_moments(arm)
        self.dense[3:6, self.nx : self.nx + 3] = block
        for highs, comp, _ in self.lps:
            if comp < 3:
                for i in range(3):
                    highs.changeCoeff(3 + i, self.nx + comp, float(block[i, comp]))
        self.maps = [None] * 10
        self.last_arm = arm

    def solve(self, rhs: np.ndarray, force: float) -> np.ndarray:
        """The ten margins for a scaled right-hand side, (10,).

        Fast path per LP: if the last optimal basis stays primal feasible for the new
        right-hand side it is still optimal (costs and matrix are unchanged), so the optimum
        is read off the stored active-set solution map without calling HiGHS.
        """
        out = np.empty(10)
        bounds: list[float] | None = None
        for k, (highs, comp, cost) in enumerate(self.lps):
            local = self.maps[k]
            if local is not None:
                z = local[0] @ rhs  # (nx + 6,) vertex for the new rhs
                if np.all(self.dense[6:, : self.nx] @ z[: self.nx] >= -ACTIVE_SET_TOLERANCE):
                    out[k] = -cost * z[self.nx + comp] * force * self.units[k]
                    continue
            if bounds is None:
                bounds = [float(v) for v in rhs]
            for j in range(6):
                highs.changeRowBounds(j, bounds[j], bounds[j])
            highs.run()
            status = highs.getModelStatus()
            if status == self.optimal:
                # max d = -obj (cost -1); -min d = -obj (cost +1).
                out[k] = -highs.getObjectiveValue() * force * self.units[k]
                self.maps[k] = self._active_set_map(highs)
            elif status in self.unbounded:
                out[k] = np.inf if self._feasible(highs, comp) else np.nan
                self.maps[k] = None
            else:
                out[k] = np.nan
                self.maps[k] = None
        return out

    def _active_set_map(self, highs: Any) -> tuple[np.ndarray] | None:
        """Linear map rhs -> vertex of the current optimal basis, or None if degenerate.

        Active constraints: the six balance rows, the non-basic area rows (at 0) and the
        non-basic columns (at their bound 0). When they are exactly as many as the variables
        and independent, the vertex is ``z = M^-1 [rhs; 0]``.
        """
        basis = highs.getBasis()
        basic = HIGHS.HighsBasisStatus.kBasic
        n = self.nx + 6
        # The bindings copy the whole status vector on every attribute access: read it once.
        row_status = basis.row_status
        col_status = basis.col_status
        active_rows = [i for i in range(6, self.m) if row_status[i] != basic]
        fixed_cols = [j for j in range(n) if col_status[j] != basic]
        if 6 + len(active_rows) + len(fixed_cols) != n:
            return None
        n_rows = 6 + len(active_rows)
        mat = np.zeros((n, n))
        mat[:6] = self.dense[:6]
        mat[6:n_rows] = self.dense[active_rows]
        mat[np.arange(n_rows, n), fixed_cols] = 1.0
        try:
            inverse = np.linalg.inv(mat)
        except np.linalg.LinAlgError:
            return None
        # Infinity-norm condition number (no SVD): within a factor n of the 2-norm one.
        cond = np.abs(mat).sum(axis=1).max() * np.abs(inverse).sum(axis=1).max()
        if not np.isfinite(cond) or cond > MAP_CONDITION_LIMIT:
            return None
        return (np.ascontiguousarray(inverse[:, :6]),)

    def _feasible(self, highs: Any, comp: int) -> bool:
        col = self.nx + comp
        cost = highs.getLp().col_cost_[col]
        highs.changeColCost(col, 0.0)
        highs.run()
        ok = highs.getModelStatus() == self.optimal
        highs.changeColCost(col, cost)
        return bool(ok)


def _perturbation_moments(arm: np.ndarray) -> np.ndarray:
    """Scaled moment about ``ref`` of unit force perturbations at ``about``: ``[arm]x``, (3, 3).

    ``arm = (about - ref) / L``; column ``j`` is ``arm x e_j``.
    """
    ax, ay, az = arm
    return np.array([[0.0, -az, ay], [az, 0.0, -ax], [-ay, ax, 0.0]])


_CACHE: OrderedDict[tuple[object, ...], _MarginLP] = OrderedDict()
ACTIVE_SET_TOLERANCE = 1e-10
"""Scaled slack below which an inactive area row counts as violated (forces a re-solve)."""
CACHE_SIZE = 64
"""Number of cached LP structures."""
MAP_CONDITION_LIMIT = 1e10
"""Largest condition number (infinity norm) of a basis matrix whose solution map is kept."""


def stability_margins(
    ige_wrench: Sequence[float] | np.ndarray,
    about: Sequence[float] | np.ndarray,
    areas: Sequence[ContactArea],
    *,
    backend: Backend = "highs",
) -> StabilityMargins:
    """The ten tipping and slipping margins of sec. 10.6.2 (see the module docstring).

    Args:
        ige_wrench: IGE wrench ``[F; M]`` about ``about``, world frame (z up), (6,).
        about: reference point of the IGE moment and of the perturbations (m), (3,).
        areas: the active contact areas (any orientation).
        backend: ``"highs"`` (persistent, warm-started) or ``"linprog"`` (scipy reference).

    Returns:
        A :class:`StabilityMargins` in N and N m.
    """
    if not areas:
        raise ValueError("stability_margins needs at least one contact area")
    ige = np.asarray(ige_wrench, dtype=float).reshape(6)
    about_v = np.asarray(about, dtype=float).reshape(3)
    force = max(float(np.linalg.norm(ige[:3])), 1e-3)
    if backend == "linprog" or HIGHS is None:
        return StabilityMargins(*_margins_linprog(ige, about_v, areas, force))
    if backend != "highs":
        raise ValueError(f'backend must be "highs" or "linprog", got {backend!r}')
    key = tuple(a.shape_key for a in areas)
    lp = _CACHE.get(key)
    if lp is None:
        lp = _MarginLP(areas)
        _CACHE[key] = lp
        if len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    lp.set_areas(areas)
    lp.set_about(about_v)
    rhs = scaled_rhs(ige, about_v, lp.ref, force, lp.length)
    return StabilityMargins(*lp.solve(rhs, force).tolist())


def _margins_linprog(
    ige: np.ndarray, about: np.ndarray, areas: Sequence[ContactArea], force: float
) -> list[float]:
    centers = np.array([a.center for a in areas])
    ref = centers.mean(axis=0)
    length = length_scale(centers, ref)
    nx = 6 * len(areas)
    balance = np.zeros((6, nx))
    fill_balance(balance, areas, ref, length)
    rows = area_rows(areas, length)
    rhs = scaled_rhs(ige, about, ref, force, length)
    perturbation = np.eye(6)
    perturbation[3:, :3] = _perturbation_moments((about - ref) / length)
    a_eq = sp.csr_matrix(np.hstack([balance, perturbation]))
    a_ub = sp.csr_matrix(np.hstack([-rows, np.zeros((len(rows), 6))]))
    b_ub = np.zeros(len(rows))
    out: list[float] = []
    for _, comp in MARGIN_COMPONENTS:
        bounds = [(None, None)] * nx + [(0.0, 0.0)] * 6
        bounds[nx + comp] = (None, None)
        unit = force if comp < 3 else force * length
        for cost in (-1.0, 1.0):
            c = np.zeros(nx + 6)
            c[nx + comp] = cost
            res = linprog(
                c, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=rhs, bounds=bounds, method="highs"
            )
            if res.status == 0:
                out.append(-res.fun * unit)
            elif res.status == 3:
                out.append(np.inf)
            else:
                out.append(np.nan)
    return out
