"""Feasibility of an IGE wrench on non-coplanar areas and the generalised support region.

* :func:`check_feasibility` (sec. 11.4.1-11.4.2): does any re-partition exist, i.e. contact
  wrenches that balance the IGE wrench under the linear NCM (7.7.16), friction-pyramid
  (7.8.1) and torsion (7.8.8) constraints of every area, whatever their planes. It replaces
  the ZMP constraint when the areas are not coplanar (fig. 11.11: leaning back with a hand
  on a wall). Solved as a phase-one LP: minimise the L1 norm of a balance slack.
* :func:`support_region` (sec. 11.5-11.6): the ZMP-like region of a horizontal reference
  plane: the points ``z`` about which the IGE moment may be any vertical moment and still be
  balanced, for a given IGE force. The balance about ``z`` reads
  ``sum_i (M_i + (c_i - o) x F_i) + (z - o) x F_ige + m e_z = -(M_ige about o)`` with the IGE
  moment about ``z`` equal to ``m e_z``, which is linear in the contact wrenches, ``z`` and
  ``m``; the region is the projection of that polyhedron on ``z``, computed by one LP per
  direction (its support function). For coplanar areas and a force the friction can carry,
  it is the convex hull of the areas (the ZMP support polygon); on parallel planes at
  different heights (stairs, fig. 11.12) it shifts with the horizontal force.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from scipy.optimize import linprog

from predyn.envs.contact.area import ContactArea
from predyn.envs.contact.constraints import (
    area_rows,
    balance_rows,
    length_scale,
    scaled_rhs,
    to_world_wrenches,
)


class Feasibility(NamedTuple):
    """Result of :func:`check_feasibility`."""

    feasible: bool
    """Whether some re-partition satisfies every constraint exactly (LP, to 1e-7 relative)."""
    violation: float
    """Minimal L1 norm of the balance residual ``|dF|_1 + |dM|_1 / L`` (N); 0 if feasible."""
    wrenches: np.ndarray
    """A (least-violating) re-partition: ``[F; M]`` about each centre, world frame, (n, 6)."""


class SupportRegion(NamedTuple):
    """Result of :func:`support_region`."""

    polygon: np.ndarray
    """Vertices of the region on the reference plane, world frame (m), (k, 3), CCW; empty
    (0, 3) when no point balances the force."""
    directions: np.ndarray
    """Unit directions (in the plane) of the LPs, (n_dir, 2)."""
    support: np.ndarray
    """Support function ``max_{z in region} u . (z - o)`` per direction (m), (n_dir,)."""


FEASIBILITY_TOLERANCE = 1e-7
"""Relative L1 slack (to the IGE force) under which a wrench counts as feasible."""


def check_feasibility(
    ige_wrench: Sequence[float] | np.ndarray,
    about: Sequence[float] | np.ndarray,
    areas: Sequence[ContactArea],
) -> Feasibility:
    """Whether a feasible re-partition of the IGE wrench exists (sec. 11.4.1-11.4.2).

    Args:
        ige_wrench: IGE wrench ``[F; M]`` about ``about``, world frame, (6,).
        about: its reference point (m), (3,).
        areas: contact areas on any planes.
    """
    ige = np.asarray(ige_wrench, dtype=float).reshape(6)
    about_v = np.asarray(about, dtype=float).reshape(3)
    if not areas:
        return Feasibility(
            bool(np.linalg.norm(ige) == 0.0), float(np.abs(ige).sum()), np.zeros((0, 6))
        )
    centers = np.array([a.center for a in areas])
    ref = centers.mean(axis=0)
    length = length_scale(centers, ref)
    force = max(float(np.linalg.norm(ige[:3])), 1e-3)
    nx = 6 * len(areas)
    bal = balance_rows(areas, ref, length)
    rows = area_rows(areas, length)
    rhs = scaled_rhs(ige, about_v, ref, force, length)
    # Variables (x, s+, s-): bal x + s+ - s- = rhs, rows x >= 0, s+- >= 0; min sum s.
    a_eq = np.hstack([bal, np.eye(6), -np.eye(6)])
    a_ub = np.hstack([-rows, np.zeros((len(rows), 12))])
    cost = np.concatenate([np.zeros(nx), np.ones(12)])
    bounds = [(None, None)] * nx + [(0.0, None)] * 12
    res = linprog(
        cost,
        A_ub=a_ub,
        b_ub=np.zeros(len(rows)),
        A_eq=a_eq,
        b_eq=rhs,
        bounds=bounds,
        method="highs",
    )
    if res.status != 0:
        raise RuntimeError(f"feasibility LP failed: {res.message}")
    violation = float(res.fun) * force
    feasible = res.fun <= FEASIBILITY_TOLERANCE
    wrenches = to_world_wrenches(areas, res.x, force, length)
    return Feasibility(bool(feasible), 0.0 if feasible else violation, wrenches)


def support_region(
    areas: Sequence[ContactArea],
    ige_force: Sequence[float] | np.ndarray,
    *,
    height: float | None = None,
    n_directions: int = 64,
) -> SupportRegion:
    """ZMP-like support region on a horizontal plane for a given IGE force (sec. 11.5-11.6).

    Args:
        areas: contact areas (any planes; typically horizontal at various heights).
        ige_force: IGE force ``F_ige`` (N), (3,); the contact forces sum to its negative.
        height: z of the reference plane (m); defaults to the lowest area centre.
        n_directions: number of LP directions (the polygon has at most that many vertices).

    Returns:
        The region's polygon (an inner approximation whose vertices are exact region points,
        exact when every region vertex is optimal for a sampled direction) and the support
        function in each sampled direction.
    """
    force_v = np.asarray(ige_force, dtype=float).reshape(3)
    centers = np.array([a.center for a in areas])
    h = float(np.min(centers[:, 2])) if height is None else float(height)
    origin = np.array([centers[:, 0].mean(), centers[:, 1].mean(), h])
    length = length_scale(centers, origin)
    force = max(float(np.linalg.norm(force_v)), 1e-3)
    nx = 6 * len(areas)
    bal = balance_rows(areas, origin, length)  # (6, nx) scaled
    rows = area_rows(areas, length)
    f = force_v / force
    # Extra variables u = (z - o)_xy / L and mu_m = m / (F_s L). Balance about o (scaled):
    # bal x = -(F_ige; M_ige,o) with M_ige,o = (z - o) x F_ige + m e_z.
    #   (z - o) x F = (u_y f_z, -u_x f_z, u_x f_y - u_y f_x) in scaled units (z - o has no z).
    extra = np.zeros((6, 3))
    extra[3] = [0.0, f[2], 0.0]
    extra[4] = [-f[2], 0.0, 0.0]
    extra[5] = [f[1], -f[0], 1.0]
    a_eq = np.hstack([bal, extra])
    b_eq = np.concatenate([-f, np.zeros(3)])
    a_ub = np.hstack([-rows, np.zeros((len(rows), 3))])
    b_ub = np.zeros(len(rows))
    bounds = [(None, None)] * (nx + 3)
    angles = 2.0 * np.pi * np.arange(n_directions) / n_directions
    dirs = np.column_stack([np.cos(angles), np.sin(angles)])
    points = []
    support = np.full(n_directions, -np.inf)
    for k, d in enumerate(dirs):
        cost = np.zeros(nx + 3)
        cost[nx : nx + 2] = -d
        res = linprog(
            cost, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs"
        )
        if res.status == 2:
            return SupportRegion(np.zeros((0, 3)), dirs, support)
        if res.status == 3:
            support[k] = np.inf
            continue
        if res.status != 0:
            raise RuntimeError(f"support-region LP failed: {res.message}")
        uv = res.x[nx : nx + 2] * length
        support[k] = float(d @ uv)
        points.append(uv)
    polygon = _convex_hull_2d(np.array(points)) if points else np.zeros((0, 2))
    world = np.column_stack([polygon + origin[:2], np.full(len(polygon), h)])
    return SupportRegion(world, dirs, support)


def _convex_hull_2d(points: np.ndarray) -> np.ndarray:
    """Convex hull (CCW, no collinear points) by the monotone chain, (k, 2)."""
    pts = np.unique(np.round(points, 12), axis=0)
    if len(pts) <= 2:
        return pts

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    lower: list[np.ndarray] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 1e-14:
            lower.pop()
        lower.append(p)
    upper: list[np.ndarray] = []
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 1e-14:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])
