"""Brute-force constructions used as independent references by the contact tests."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from predyn.envs.contact import ContactArea


def random_convex_polygon(rng: np.random.Generator, n_points: int, scale: float) -> np.ndarray:
    """Vertices (m, 2) of the convex hull of random points, CCW, strictly convex."""
    while True:
        pts = rng.uniform(-scale, scale, size=(n_points, 2))
        hull = ConvexHull(pts)
        verts = pts[hull.vertices]
        if hull.volume > 1e-3 * scale * scale:
            return verts


def random_frame(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random unit normal and a unit axis perpendicular to it."""
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    axis = np.cross(normal, rng.normal(size=3))
    axis /= np.linalg.norm(axis)
    return normal, axis


seeds = st.integers(min_value=0, max_value=2**32 - 1)


def random_area(rng: np.random.Generator, mu: float = 0.8) -> ContactArea:
    """A random convex polygon on a random plane."""
    verts = random_convex_polygon(rng, int(rng.integers(3, 9)), 0.15)
    normal, axis = random_frame(rng)
    return ContactArea.polygon(verts, rng.uniform(-1, 1, 3), normal, axis, mu)


def vertex_forces_exist(area: ContactArea, local_wrench: np.ndarray) -> bool:
    """Theorem 7.1 by brute force: non-negative normal forces at the polygon's corners (plus
    tangential forces, which only affect F1, F2, M3) that produce ``(F3, M1, M2)``.

    A normal force ``f`` at plane point ``(x, y)`` has moment ``(y f, -x f, 0)`` about the
    centre, so we need ``f >= 0`` with ``sum f = F3``, ``sum y f = M1``, ``-sum x f = M2``,
    and ``F3 > 0``.
    """
    f3, m1, m2 = local_wrench[2], local_wrench[3], local_wrench[4]
    if f3 <= 0.0:
        return False
    verts = area.vertices
    a_eq = np.vstack([np.ones(len(verts)), verts[:, 1], -verts[:, 0]])
    res = linprog(
        np.zeros(len(verts)), A_eq=a_eq, b_eq=[f3, m1, m2], bounds=(0, None), method="highs"
    )
    return res.status == 0


def brute_repartition_exists(
    areas: list[ContactArea], ige: np.ndarray, about: np.ndarray, tol: float = 1e-9
) -> bool:
    """Does a feasible re-partition exist? Written from the definitions, independently of
    the module's constraint rows: each area's NCM point is a convex combination of its
    corners (V-representation, Theorem 7.1), friction by the inscribed pyramid
    ``|F_t . u_k| <= mu cos(pi/K) F3`` and torsion by eq. 7.8.8, and the world wrenches sum
    to ``-ige`` about ``about``.

    Variables per area: corner normal forces ``f_j >= 0`` (``F3 = sum f_j``), ``F1, F2, M3``.
    """
    n_var = 0
    layout = []
    for area in areas:
        m = len(area.vertices)
        layout.append((n_var, m))
        n_var += m + 3
    a_eq = np.zeros((6, n_var))
    a_ub_rows = []
    for area, (start, m) in zip(areas, layout, strict=True):
        rot = area.rotation
        verts = area.vertices
        # Local wrench as a linear map of (f_1..f_m, F1, F2, M3): (6, m + 3).
        local = np.zeros((6, m + 3))
        local[2, :m] = 1.0
        local[3, :m] = verts[:, 1]
        local[4, :m] = -verts[:, 0]
        local[0, m] = 1.0
        local[1, m + 1] = 1.0
        local[5, m + 2] = 1.0
        force = rot @ local[:3]
        moment = rot @ local[3:]
        arm = area.center - about
        a_eq[:3, start : start + m + 3] = force
        a_eq[3:, start : start + m + 3] = moment + np.cross(arm[:, None], force, axis=0)
        k = area.friction_faces
        for t in 2 * np.pi * np.arange(k) / k:
            row = np.zeros(n_var)
            row[start + m] = np.cos(t)
            row[start + m + 1] = np.sin(t)
            row[start : start + m] = -area.mu * np.cos(np.pi / k)
            a_ub_rows.append(row)
        for sign in (1.0, -1.0):
            row = np.zeros(n_var)
            row[start + m + 2] = sign
            row[start : start + m] = -area.torsion_mu * np.max(np.linalg.norm(verts, axis=1))
            a_ub_rows.append(row)
    bounds = []
    for _, m in layout:
        bounds += [(0, None)] * m + [(None, None)] * 3
    scale = max(1.0, float(np.linalg.norm(ige[:3])))
    res = linprog(
        np.zeros(n_var),
        A_ub=np.array(a_ub_rows),
        b_ub=np.zeros(len(a_ub_rows)),
        A_eq=a_eq,
        b_eq=-np.asarray(ige) / scale,
        bounds=bounds,
        method="highs",
    )
    return res.status == 0
