"""NCM point and the NCM, friction and torsion constraints of one contact wrench (seed ch. 7).

All functions take the contact wrench ``[F; M]`` *exerted on the body by the environment*,
about the area's centre, in world components (shape (6,)), unless they say otherwise.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from predyn.envs.contact.area import ContactArea


class InfeasibleContact(ValueError):
    """A quantity is undefined for this wrench (e.g. the NCM point when ``F3 <= 0``)."""


class NCMCheck(NamedTuple):
    """Result of the NCM constraint (def. 7.2, eq. 7.7.16) for one wrench."""

    satisfied: bool
    """``F3 > 0`` and the NCM point inside the polygon (boundary included, within ``tol``)."""
    normal_force: float
    """``F3 = F . e3`` (N)."""
    signed_distance: float
    """Distance of the NCM point to the polygon boundary (m): positive inside, negative
    outside; ``-inf`` when ``F3 <= 0`` (no NCM point)."""
    point: np.ndarray
    """NCM point in world coordinates (m), (3,); NaN when ``F3 <= 0``."""


class FrictionCheck(NamedTuple):
    """Result of the friction constraint (eq. 7.8.1) and its inscribed pyramid."""

    cone_satisfied: bool
    """``F1^2 + F2^2 <= mu^2 F3^2`` and ``F3 >= 0``."""
    pyramid_satisfied: bool
    """The linear inscribed pyramid of :attr:`ContactArea.constraint_matrix` holds."""
    ratio: float
    """``sqrt(F1^2 + F2^2) / F3``: the friction coefficient this wrench needs (inf if F3<=0)."""


class TorsionCheck(NamedTuple):
    """Result of the torsion constraints (eqs. 7.8.6 and 7.8.8)."""

    satisfied: bool
    """``|M3'| <= torsion_mu R F3`` (eq. 7.8.6); False when there is no NCM point."""
    linear_satisfied: bool
    """``|M3| <= torsion_mu max_i |E_i - p| F3`` (eq. 7.8.8)."""
    normal_moment: float
    """``M3'``: the normal moment about the NCM point (N m)."""
    radius: float
    """``R``: half-length of the longest chord having the NCM point as midpoint (m)."""


def _local_ncm(local: np.ndarray) -> np.ndarray:
    """NCM point in plane coordinates from a local wrench, eq. 7.6.2 with ``p = 0``, (2,)."""
    return np.array([-local[4] / local[2], local[3] / local[2]])


def ncm_point(area: ContactArea, wrench: np.ndarray) -> np.ndarray:
    """NCM point of a contact wrench, world coordinates (m), shape (3,) (eq. 7.6.2).

    ``v = p + (-M2/F3) e1 + (M1/F3) e2``: the point of the area's plane about which the
    moment of the wrench is along the normal ``e3``.

    Raises:
        InfeasibleContact: ``F3 <= 0`` (the NCM point is undefined, sec. 7.6).
    """
    local = area.to_local(wrench)
    if not local[2] > 0.0:
        raise InfeasibleContact(f"no NCM point: normal force F3 = {local[2]:.6g} <= 0")
    v = _local_ncm(local)
    return area.center + v[0] * area.e1 + v[1] * area.e2


def polygon_signed_distance(area: ContactArea, point_in_plane: np.ndarray) -> float:
    """Signed distance of a plane point (centre-relative, (2,)) to the polygon boundary (m).

    Positive inside (distance to the nearest edge line, exact for convex polygons), negative
    outside (minus the Euclidean distance to the nearest edge segment).
    """
    p = np.asarray(point_in_plane, dtype=float)
    line_dist = area.edge_normals @ p - area.edge_offsets  # (m,)
    if np.all(line_dist >= 0.0):
        return float(np.min(line_dist))
    return -float(np.linalg.norm(nearest_polygon_point(area, p) - p))


def nearest_polygon_point(area: ContactArea, point_in_plane: np.ndarray) -> np.ndarray:
    """Nearest point of the polygon (boundary included) to a plane point, (2,)."""
    p = np.asarray(point_in_plane, dtype=float)
    if area.contains(p):
        return p
    a = area.vertices
    ab = np.roll(a, -1, axis=0) - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
    nearest = a + t[:, None] * ab
    return nearest[int(np.argmin(np.linalg.norm(nearest - p, axis=1)))]


UNLOADED_SHARE = 1e-6
"""An area down with a normal force under this share of the body weight carries nothing, for
the figures that describe a motion: solvers leave rounding-sized wrenches there (1e-12 N),
whose NCM point, a moment over that force, can lie anywhere."""


def carries_load(area: ContactArea, wrench: np.ndarray, body_weight_n: float) -> bool:
    """Whether ``wrench`` pushes on ``area`` with over :data:`UNLOADED_SHARE` of the weight.

    Only then do its NCM point and friction ratio mean something.
    """
    return bool(area.to_local(wrench)[2] > UNLOADED_SHARE * body_weight_n)


def ncm_constraint(area: ContactArea, wrench: np.ndarray, tol: float = 1e-9) -> NCMCheck:
    """NCM constraint (def. 7.2, eq. 7.7.16) of one contact wrench.

    Satisfied iff ``F3 > 0`` and the NCM point (eq. 7.6.2) lies in the polygon; by Theorem 7.1
    this holds exactly when non-adhesive distributed forces on the area produce the wrench.

    Args:
        area: the contact area.
        wrench: ``[F; M]`` on the body about the area centre, world frame, (6,).
        tol: distance (m) by which the NCM point may lie outside and still pass.
    """
    local = area.to_local(wrench)
    f3 = float(local[2])
    if not f3 > 0.0:
        return NCMCheck(False, f3, -np.inf, np.full(3, np.nan))
    v = _local_ncm(local)
    dist = polygon_signed_distance(area, v)
    point = area.center + v[0] * area.e1 + v[1] * area.e2
    return NCMCheck(dist >= -tol, f3, dist, point)


def friction_constraint(area: ContactArea, wrench: np.ndarray, tol: float = 1e-9) -> FrictionCheck:
    """Coulomb friction of one contact wrench (eq. 7.8.1) and its inscribed pyramid.

    Args:
        area: the contact area (uses ``mu`` and ``friction_faces``).
        wrench: ``[F; M]`` on the body about the area centre, world frame, (6,).
        tol: absolute tolerance on the force inequalities (N).
    """
    local = area.to_local(wrench)
    tangential = float(np.hypot(local[0], local[1]))
    f3 = float(local[2])
    ratio = tangential / f3 if f3 > 0.0 else np.inf
    cone = f3 >= -tol and tangential <= area.mu * f3 + tol
    pyramid_rows = area.constraint_matrix[
        len(area.vertices) : len(area.vertices) + area.friction_faces
    ]
    pyramid = bool(np.all(pyramid_rows @ local >= -tol))
    return FrictionCheck(bool(cone), pyramid, ratio)


def torsion_radius(area: ContactArea, point_in_plane: np.ndarray) -> float:
    """``R`` of eq. 7.8.6 (figs. 7.11-7.16) at a plane point (centre-relative, (2,)), in m.

    ``R`` is the half-length of the longest segment inside the polygon whose midpoint is the
    point. Such segments are exactly the chords ``[w, 2v - w]`` with ``w`` in the polygon and
    in its point reflection ``2v - P``; that intersection is convex, so the farthest ``w`` is
    one of its vertices: ``R = max |w - v|`` over the vertices of ``P ∩ (2v - P)``. Zero at a
    corner and outside the polygon.
    """
    v = np.asarray(point_in_plane, dtype=float)
    if not area.contains(v, tol=1e-12):
        return 0.0
    v = nearest_polygon_point(area, v)
    normals, offsets = area.edge_normals, area.edge_offsets
    clipped = area.vertices.copy()
    # Reflected polygon 2v - P: n_i . (2v - x) >= n_i . E_i  <=>  n_i . x <= n_i . (2v) - off_i.
    for n, off in zip(normals, offsets, strict=True):
        bound = 2.0 * float(n @ v) - off
        clipped = _clip_halfplane(clipped, -n, -bound)
        if len(clipped) == 0:
            return 0.0
    return float(np.max(np.linalg.norm(clipped - v, axis=1)))


def _clip_halfplane(poly: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a convex polygon (k, 2) to ``normal . x >= offset``."""
    if len(poly) == 0:
        return poly
    side = poly @ normal - offset
    out: list[np.ndarray] = []
    k = len(poly)
    for i in range(k):
        a, b = poly[i], poly[(i + 1) % k]
        sa, sb = side[i], side[(i + 1) % k]
        if sa >= 0.0:
            out.append(a)
        if (sa >= 0.0) != (sb >= 0.0):
            out.append(a + (sa / (sa - sb)) * (b - a))
    return np.array(out) if out else np.zeros((0, 2))


def torsion_constraint(area: ContactArea, wrench: np.ndarray, tol: float = 1e-9) -> TorsionCheck:
    """Frictional moment constraints of one contact wrench (eqs. 7.8.6 and 7.8.8).

    ``M3'`` is the normal moment about the NCM point ``v``:
    ``M3' = M3 + (M1 F1 + M2 F2) / F3`` (moment about the centre shifted to ``v``).

    Args:
        area: the contact area (uses ``torsion_mu``).
        wrench: ``[F; M]`` on the body about the area centre, world frame, (6,).
        tol: absolute tolerance on the moment inequalities (N m).
    """
    local = area.to_local(wrench)
    f3 = float(local[2])
    linear = abs(local[5]) <= area.torsion_mu * area.max_vertex_distance * f3 + tol
    if not f3 > 0.0:
        return TorsionCheck(False, bool(linear and abs(local[5]) <= tol), np.nan, 0.0)
    m3_prime = float(local[5] + (local[3] * local[0] + local[4] * local[1]) / f3)
    v = _local_ncm(local)
    if polygon_signed_distance(area, v) >= -tol:
        v = nearest_polygon_point(area, v)  # on the boundary within tol: R of that point
    radius = torsion_radius(area, v)
    ok = abs(m3_prime) <= area.torsion_mu * radius * f3 + tol
    return TorsionCheck(bool(ok), bool(linear), m3_prime, radius)


def linear_constraints_satisfied(
    area: ContactArea, wrench: np.ndarray, tol: float = 1e-7, floor: float = 1.0
) -> bool:
    """Whether the area's linear constraints ``G w_local >= -tol scale`` hold.

    Rows: eq. 7.7.16, the friction pyramid and eq. 7.8.8; ``scale`` is the largest local
    wrench component, at least ``floor`` (N; the body weight judges a solver's wrenches, which
    meet their rows to a tolerance relative to it, so an area that carries nothing is not
    failed for the solver's rounding).
    """
    local = area.to_local(wrench)
    scale = max(floor, float(np.max(np.abs(local))))
    return bool(np.all(area.constraint_matrix @ local >= -tol * scale))
