"""ZMP, the ZMP constraint, ZMP margins and the legacy uniform partitioning (seed ch. 3-4).

The ZMP method needs coplanar contact areas. Its partitioning of the ground reaction among
the areas (sec. 4.6, eqs. 4.6.3-4.6.7) is kept as the baseline the seed criticises: by
Theorem 8.2 / Corollary 8.1 it leaves at most one of several separate areas NCM-feasible.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from scipy.spatial import ConvexHull

from predyn.envs.contact.area import ContactArea, shift_wrench

COPLANAR_TOLERANCE_M = 1e-6
"""Areas whose planes differ by more than this (m, or radians for normals) are not coplanar."""


class NonCoplanarAreas(ValueError):
    """The ZMP is only defined when all contact areas lie in one plane (sec. 3.2)."""


class ZMPCheck(NamedTuple):
    """Result of the ZMP constraint (sec. 4.3)."""

    satisfied: bool
    """The ZMP is inside the support polygon and the contact pushes (``F_ige . n < 0``)."""
    point: np.ndarray
    """The ZMP in world coordinates (m), (3,)."""
    signed_distance: float
    """Distance from the ZMP to the support-polygon boundary (m), positive inside."""


class ZMPMargins(NamedTuple):
    """ZMP stability margins along the world ``+x, -x, +y, -y`` axes (m), (ch. 3, sec. 10.3).

    Directions are projected on the plane. Each margin is how far the ZMP can move that way
    and stay in the support polygon, i.e. ``sup {t : zmp + t d in hull}``. Positive inside;
    when the ZMP is outside, negative in the directions it must move back and nan where the
    line misses the hull.
    """

    plus_x: float
    minus_x: float
    plus_y: float
    minus_y: float


class ZMPPartition(NamedTuple):
    """Uniform partitioning of the ZMP method (eqs. 4.6.3-4.6.7)."""

    wrenches: np.ndarray
    """Contact wrenches ``[F; M]`` about each area centre, world frame, (n, 6)."""
    ratios: np.ndarray
    """Partition ratios ``r_beta`` (sum to 1, ``r_a / r_b = d_b / d_a``), (n,)."""
    zmp: np.ndarray
    """The ZMP used (m), (3,)."""


def plane_of(areas: Sequence[ContactArea]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Common plane of coplanar areas: origin (3,), in-plane axes (2, 3) and normal (3,).

    Raises:
        NonCoplanarAreas: the areas are not on one plane with one normal direction.
    """
    if not areas:
        raise NonCoplanarAreas("no contact areas")
    first = areas[0]
    for area in areas[1:]:
        if np.linalg.norm(area.e3 - first.e3) > COPLANAR_TOLERANCE_M:
            raise NonCoplanarAreas(f"area {area.name!r} has normal {area.e3}, not {first.e3}")
        if abs(float((area.center - first.center) @ first.e3)) > COPLANAR_TOLERANCE_M:
            raise NonCoplanarAreas(f"area {area.name!r} is off the plane of {first.name!r}")
    return first.center, np.vstack([first.e1, first.e2]), first.e3


def support_polygon(areas: Sequence[ContactArea]) -> np.ndarray:
    """Convex hull of all corners of coplanar areas, in world coordinates (m), (k, 3), CCW."""
    origin, axes, _ = plane_of(areas)
    pts = np.vstack([a.world_vertices() for a in areas])
    uv = (pts - origin) @ axes.T
    hull = ConvexHull(uv)
    return origin + uv[hull.vertices] @ axes


def zmp(
    ige_wrench: np.ndarray, about: Sequence[float] | np.ndarray, areas: Sequence[ContactArea]
) -> np.ndarray:
    """ZMP of the IGE wrench on the plane of coplanar areas (m), (3,) (sec. 3.2).

    The ZMP ``z`` is the plane point about which the IGE moment is normal to the plane:
    ``z = o + (n x M_o) / (n . F)`` with ``M_o`` the IGE moment about a plane point ``o``.

    Raises:
        NonCoplanarAreas: the areas are not coplanar.
        ValueError: the IGE force has no normal component.
    """
    origin, _, normal = plane_of(areas)
    w = shift_wrench(ige_wrench, np.asarray(about, dtype=float), origin)
    fn = float(w[:3] @ normal)
    if abs(fn) < 1e-12:
        raise ValueError("ZMP undefined: the IGE force is parallel to the contact plane")
    return origin + np.cross(normal, w[3:]) / fn


def _hull_halfplanes(hull_uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    edges = np.roll(hull_uv, -1, axis=0) - hull_uv
    normals = np.column_stack([-edges[:, 1], edges[:, 0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return normals, np.einsum("ij,ij->i", normals, hull_uv)


def zmp_constraint(
    ige_wrench: np.ndarray, about: Sequence[float] | np.ndarray, areas: Sequence[ContactArea]
) -> ZMPCheck:
    """ZMP constraint (sec. 4.3): ZMP inside the convex hull of all coplanar areas."""
    origin, axes, normal = plane_of(areas)
    point = zmp(ige_wrench, about, areas)
    hull_uv = (support_polygon(areas) - origin) @ axes.T
    normals, offsets = _hull_halfplanes(hull_uv)
    p = (point - origin) @ axes.T
    dist = normals @ p - offsets
    if np.all(dist >= 0.0):
        signed = float(np.min(dist))
    else:
        a, b = hull_uv, np.roll(hull_uv, -1, axis=0)
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
        signed = -float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))
    pushes = float(np.asarray(ige_wrench, dtype=float)[:3] @ normal) < 0.0
    return ZMPCheck(bool(signed >= 0.0 and pushes), point, signed)


def _ray_exit(hull_uv: np.ndarray, start: np.ndarray, direction: np.ndarray) -> float:
    """``sup {t : start + t direction in hull}`` (m); nan when the line misses the hull."""
    normals, offsets = _hull_halfplanes(hull_uv)
    slack = normals @ start - offsets  # >= 0 inside
    rate = normals @ direction
    lo, hi = -np.inf, np.inf
    for s_i, r_i in zip(slack, rate, strict=True):
        if r_i > 1e-15:
            lo = max(lo, -s_i / r_i)
        elif r_i < -1e-15:
            hi = min(hi, s_i / -r_i)
        elif s_i < 0.0:
            return float("nan")
    return float(hi) if lo <= hi else float("nan")


def zmp_margins(
    ige_wrench: np.ndarray, about: Sequence[float] | np.ndarray, areas: Sequence[ContactArea]
) -> ZMPMargins:
    """ZMP stability margins along world ``+-x, +-y`` projected on the plane (ch. 3)."""
    origin, axes, _ = plane_of(areas)
    hull_uv = (support_polygon(areas) - origin) @ axes.T
    p = (zmp(ige_wrench, about, areas) - origin) @ axes.T
    out = []
    for world_dir in (np.eye(3)[0], -np.eye(3)[0], np.eye(3)[1], -np.eye(3)[1]):
        d = axes @ world_dir
        norm = float(np.linalg.norm(d))
        out.append(_ray_exit(hull_uv, p, d / norm) if norm > 1e-12 else np.inf)
    return ZMPMargins(*out)


def zmp_partition(
    ige_wrench: np.ndarray,
    about: Sequence[float] | np.ndarray,
    areas: Sequence[ContactArea],
    *,
    zmp_point: Sequence[float] | None = None,
    distance_eps: float = 0.0,
) -> ZMPPartition:
    """Uniform partitioning of the ZMP method (eqs. 4.6.3-4.6.7), the legacy baseline.

    Each area takes the share ``r_beta`` of the negated IGE wrench about the ZMP, with
    ``r_beta`` inversely proportional to the distance ``d_beta = |p_beta - z|`` of its centre
    from the ZMP (4.6.5) and ``sum r = 1`` (4.6.6):

    * ``F_beta = -r_beta F_ige`` (4.6.3),
    * ``M_beta + (p_beta - z) x F_beta = -r_beta M_ige^ZMP`` (4.6.4).

    Args:
        ige_wrench: IGE wrench ``[F; M]`` about ``about``, world frame, (6,).
        about: its reference point (m), (3,).
        areas: the contact areas; their centres are the GRF points ``p_beta``.
        zmp_point: the ZMP to use (m); computed from coplanar areas when omitted.
        distance_eps: smoothing length of the distances, ``d = sqrt(|p - z|^2 + eps^2)``
            (m; the predictive solver's rows use one, so that no ratio is singular).

    Returns:
        The contact wrenches about each area centre, the ratios and the ZMP.
    """
    about_v = np.asarray(about, dtype=float)
    z = zmp(ige_wrench, about_v, areas) if zmp_point is None else np.asarray(zmp_point, float)
    ige_z = shift_wrench(ige_wrench, about_v, z)
    centers = np.array([a.center for a in areas])  # (n, 3)
    dist = np.sqrt(np.sum((centers - z) ** 2, axis=1) + distance_eps**2)
    if np.any(dist < 1e-12):
        ratios = (dist < 1e-12).astype(float)
        ratios /= ratios.sum()
    else:
        inv = 1.0 / dist
        ratios = inv / inv.sum()  # eq. 4.6.7: r_beta = (k d_beta)^-1, k = sum 1/d
    forces = -ratios[:, None] * ige_z[:3]
    moments = -ratios[:, None] * ige_z[3:] - np.cross(centers - z, forces)
    return ZMPPartition(np.hstack([forces, moments]), ratios, z)
