"""Contact areas: convex polygons on arbitrary planes with a local frame (seed sec. 7.2, 7.7).

A contact area is the convex hull of the contact region between a rigid, flat, non-adhesive
environment and a body (seed def. 7.2). It carries a right-handed local frame
``(e1, e2, e3)``: ``e1, e2`` span the plane and ``e3`` is the normal pointing from the
environment into the body, so that a compressive contact force has ``F3 = F . e3 > 0``.

The area's reference point, its *centre*, is the centroid of its polygon. Every contact wrench
``[F; M]`` of an area in this module is taken about that centre; "local" means components in
``(e1, e2, e3)`` and "world" means components in the project world frame (z up).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

UNIT_TOLERANCE = 1e-6
"""Allowed deviation of |normal|, |axis| from 1 and of normal . axis from 0 (dimensionless)."""

MIN_AREA_M2 = 1e-10
"""Polygons with a smaller area are rejected as degenerate (square metres)."""

DEFAULT_FRICTION_FACES = 8
"""Number of faces of the inscribed friction pyramid used by the linear constraints."""


class InvalidContactArea(ValueError):
    """A contact area is degenerate, non-convex or has an invalid frame."""


def _as_vector3(value: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    vec = np.asarray(value, dtype=float).reshape(-1)
    if vec.shape != (3,) or not np.all(np.isfinite(vec)):
        raise InvalidContactArea(f"{name} must be 3 finite numbers, got {value!r}")
    return vec


def _convex_ccw(vertices: np.ndarray) -> np.ndarray:
    """Validate a convex polygon (m, 2) and return it counter-clockwise (sec. 7.7)."""
    if vertices.ndim != 2 or vertices.shape[1] != 2:
        raise InvalidContactArea(f"vertices must have shape (m, 2), got {vertices.shape}")
    if vertices.shape[0] < 3:
        raise InvalidContactArea(f"a contact polygon needs >= 3 vertices, got {vertices.shape[0]}")
    if not np.all(np.isfinite(vertices)):
        raise InvalidContactArea("vertices must be finite")
    nxt = np.roll(vertices, -1, axis=0)
    signed_area = 0.5 * float(np.sum(vertices[:, 0] * nxt[:, 1] - nxt[:, 0] * vertices[:, 1]))
    if abs(signed_area) < MIN_AREA_M2:
        raise InvalidContactArea(
            f"polygon has (near) zero area {abs(signed_area):.3g} m^2: vertices are collinear "
            "or coincident"
        )
    if signed_area < 0.0:
        vertices = vertices[::-1].copy()
    edges = np.roll(vertices, -1, axis=0) - vertices  # (m, 2)
    lengths = np.linalg.norm(edges, axis=1)
    scale = float(np.max(lengths))
    if np.any(lengths < 1e-9 * scale):
        raise InvalidContactArea("polygon has repeated consecutive vertices")
    nxt_edges = np.roll(edges, -1, axis=0)
    turn = edges[:, 0] * nxt_edges[:, 1] - edges[:, 1] * nxt_edges[:, 0]
    if np.any(turn <= 1e-12 * scale * scale):
        raise InvalidContactArea(
            "polygon is not strictly convex (a reflex or straight angle at a vertex); "
            "pass the vertices of its convex hull in order"
        )
    angles = np.arctan2(edges[:, 1], edges[:, 0])
    total_turn = float(np.sum(np.mod(np.diff(np.append(angles, angles[0])), 2.0 * np.pi)))
    if abs(total_turn - 2.0 * np.pi) > 1e-6:
        raise InvalidContactArea("polygon winds more than once (self-intersecting)")
    return vertices


@dataclass(frozen=True, eq=False)
class ContactArea:
    """A convex contact polygon on a plane with its local frame and friction data.

    Build one with :meth:`rectangle` or :meth:`polygon`; the constructor expects validated,
    centred data and is used by those two.
    """

    vertices: np.ndarray
    """Polygon corners ``E_i`` in plane coordinates ``(along e1, along e2)`` relative to the
    centre, counter-clockwise about ``e3`` (m), shape (m, 2)."""
    center: np.ndarray
    """Centroid of the polygon in world coordinates (m), shape (3,)."""
    e1: np.ndarray
    """First in-plane unit axis, world frame, shape (3,)."""
    e2: np.ndarray
    """Second in-plane unit axis ``e3 x e1``, world frame, shape (3,)."""
    e3: np.ndarray
    """Unit normal from the environment into the body, world frame, shape (3,)."""
    mu: float
    """Coulomb friction coefficient (eq. 7.8.1), dimensionless."""
    torsion_mu: float
    """Coefficient of the frictional moment bound ``|M3'| <= torsion_mu R F3`` (eq. 7.8.6)."""
    name: str = ""
    """Label used in plots and error messages (e.g. ``"right_foot"``)."""
    friction_faces: int = field(default=DEFAULT_FRICTION_FACES)
    """Faces of the inscribed friction pyramid in the linear constraints (>= 3)."""

    @classmethod
    def polygon(
        cls,
        vertices_in_plane: Sequence[Sequence[float]] | np.ndarray,
        origin: Sequence[float] | np.ndarray,
        normal: Sequence[float] | np.ndarray,
        axis: Sequence[float] | np.ndarray,
        mu: float,
        *,
        torsion_mu: float | None = None,
        name: str = "",
        friction_faces: int = DEFAULT_FRICTION_FACES,
    ) -> ContactArea:
        """Build an area from polygon corners given in the plane.

        Args:
            vertices_in_plane: (m, 2) corners as coordinates along ``(axis, normal x axis)``
                relative to ``origin`` (m), in order (either orientation). The polygon must be
                strictly convex with non-zero area.
            origin: a point of the plane, world frame (m).
            normal: unit normal ``e3`` from the environment into the body, world frame.
            axis: unit in-plane axis ``e1`` (perpendicular to ``normal``), world frame.
            mu: friction coefficient (> 0).
            torsion_mu: coefficient of the torsion bound (eq. 7.8.6); defaults to ``mu``.
            name: label for plots and messages.
            friction_faces: faces of the inscribed friction pyramid (>= 3).

        Raises:
            InvalidContactArea: degenerate or non-convex polygon, bad frame or coefficients.
        """
        e3 = _as_vector3(normal, "normal")
        e1 = _as_vector3(axis, "axis")
        org = _as_vector3(origin, "origin")
        if abs(np.linalg.norm(e3) - 1.0) > UNIT_TOLERANCE:
            raise InvalidContactArea(
                f"normal must be a unit vector, |normal| = {np.linalg.norm(e3):.6g}"
            )
        if abs(np.linalg.norm(e1) - 1.0) > UNIT_TOLERANCE:
            raise InvalidContactArea(
                f"axis must be a unit vector, |axis| = {np.linalg.norm(e1):.6g}"
            )
        if abs(float(e1 @ e3)) > UNIT_TOLERANCE:
            raise InvalidContactArea(f"axis must lie in the plane: axis . normal = {e1 @ e3:.6g}")
        if not (np.isfinite(mu) and mu > 0.0):
            raise InvalidContactArea(f"mu must be a positive number, got {mu!r}")
        tmu = float(mu if torsion_mu is None else torsion_mu)
        if not (np.isfinite(tmu) and tmu >= 0.0):
            raise InvalidContactArea(f"torsion_mu must be >= 0, got {torsion_mu!r}")
        if int(friction_faces) < 3:
            raise InvalidContactArea(f"friction_faces must be >= 3, got {friction_faces}")
        e3 = e3 / np.linalg.norm(e3)
        e1 = e1 - (e1 @ e3) * e3
        e1 = e1 / np.linalg.norm(e1)
        e2 = np.cross(e3, e1)
        verts = _convex_ccw(np.asarray(vertices_in_plane, dtype=float))
        centroid = _polygon_centroid(verts)
        verts = verts - centroid
        center = org + centroid[0] * e1 + centroid[1] * e2
        for arr in (verts, center, e1, e2, e3):
            arr.setflags(write=False)
        return cls(
            vertices=verts,
            center=center,
            e1=e1,
            e2=e2,
            e3=e3,
            mu=float(mu),
            torsion_mu=tmu,
            name=name,
            friction_faces=int(friction_faces),
        )

    @classmethod
    def rectangle(
        cls,
        center: Sequence[float] | np.ndarray,
        size: Sequence[float],
        normal: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
        axis: Sequence[float] | np.ndarray = (1.0, 0.0, 0.0),
        mu: float = 0.8,
        *,
        torsion_mu: float | None = None,
        name: str = "",
        friction_faces: int = DEFAULT_FRICTION_FACES,
    ) -> ContactArea:
        """Build a rectangle of ``size = (length along axis, width along normal x axis)`` (m).

        See :meth:`polygon` for the other arguments.
        """
        if len(size) != 2:
            raise InvalidContactArea(f"size must be (length, width), got {size!r}")
        half_l, half_w = 0.5 * float(size[0]), 0.5 * float(size[1])
        if not (half_l > 0.0 and half_w > 0.0):
            raise InvalidContactArea(f"rectangle sides must be positive, got {size!r}")
        corners = [(-half_l, -half_w), (half_l, -half_w), (half_l, half_w), (-half_l, half_w)]
        return cls.polygon(
            corners,
            center,
            normal,
            axis,
            mu,
            torsion_mu=torsion_mu,
            name=name,
            friction_faces=friction_faces,
        )

    @cached_property
    def rotation(self) -> np.ndarray:
        """World-from-local rotation with columns ``e1, e2, e3``, shape (3, 3)."""
        rot = np.column_stack([self.e1, self.e2, self.e3])
        rot.setflags(write=False)
        return rot

    @cached_property
    def edge_normals(self) -> np.ndarray:
        """Inward unit normals of the edges ``E_i -> E_(i+1)`` in plane coordinates, (m, 2)."""
        edges = np.roll(self.vertices, -1, axis=0) - self.vertices
        normals = np.column_stack([-edges[:, 1], edges[:, 0]])
        return normals / np.linalg.norm(normals, axis=1, keepdims=True)

    @cached_property
    def edge_offsets(self) -> np.ndarray:
        """``n_i . E_i`` for each edge (m), shape (m,).

        A plane point ``v`` is inside iff ``n_i . v >= n_i . E_i`` for all ``i``.
        """
        return np.einsum("ij,ij->i", self.edge_normals, self.vertices)

    @cached_property
    def area(self) -> float:
        """Polygon area (m^2)."""
        v, w = self.vertices, np.roll(self.vertices, -1, axis=0)
        return 0.5 * float(np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]))

    @cached_property
    def max_vertex_distance(self) -> float:
        """``max_i |E_i - p|`` with ``p`` the centre (m): the radius in eq. 7.8.8."""
        return float(np.max(np.linalg.norm(self.vertices, axis=1)))

    @cached_property
    def gyration_radius(self) -> float:
        """Polar radius of gyration of the polygon about its centroid (m).

        The length scale that weighs moments against forces in the ``"wrench_norm"``
        re-partitioning objective: ``sqrt(J_polar / area)``.
        """
        v, w = self.vertices, np.roll(self.vertices, -1, axis=0)
        cross = v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]
        ixx = np.sum(cross * (v[:, 1] ** 2 + v[:, 1] * w[:, 1] + w[:, 1] ** 2)) / 12.0
        iyy = np.sum(cross * (v[:, 0] ** 2 + v[:, 0] * w[:, 0] + w[:, 0] ** 2)) / 12.0
        return float(np.sqrt((ixx + iyy) / self.area))

    @cached_property
    def constraint_matrix(self) -> np.ndarray:
        """Rows ``G`` of the linear contact constraints ``G @ w_local >= 0``, shape (k, 6).

        ``w_local = (F1, F2, F3, M1, M2, M3)`` is the contact wrench about the centre in the
        local frame. Rows, in order:

        * NCM constraint, eq. 7.7.16 (one row per edge): ``n_i . (v - E_i) F3 >= 0`` with the
          NCM point ``v = (-M2/F3, M1/F3)`` (eq. 7.6.2), i.e.
          ``n_i2 M1 - n_i1 M2 - (n_i . E_i) F3 >= 0``; together they imply ``F3 >= 0``.
        * Friction pyramid inscribed in the cone of eq. 7.8.1 (``friction_faces`` rows):
          ``mu cos(pi/K) F3 - cos(t_k) F1 - sin(t_k) F2 >= 0``.
        * Linear torsion bound, eq. 7.8.8 (two rows):
          ``torsion_mu max_i |E_i - p| F3 -+ M3 >= 0``.
        """
        normals, offsets = self.edge_normals, self.edge_offsets
        ncm = np.zeros((len(offsets), 6))
        ncm[:, 2] = -offsets
        ncm[:, 3] = normals[:, 1]
        ncm[:, 4] = -normals[:, 0]
        faces = self.friction_faces
        angles = 2.0 * np.pi * np.arange(faces) / faces
        fric = np.zeros((faces, 6))
        fric[:, 0] = -np.cos(angles)
        fric[:, 1] = -np.sin(angles)
        fric[:, 2] = self.mu * np.cos(np.pi / faces)
        tors = np.zeros((2, 6))
        tors[:, 2] = self.torsion_mu * self.max_vertex_distance
        tors[0, 5] = -1.0
        tors[1, 5] = 1.0
        mat = np.vstack([ncm, fric, tors])
        mat.setflags(write=False)
        return mat

    @cached_property
    def cone_generators(self) -> np.ndarray:
        """Extreme rays of the cone ``constraint_matrix @ w_local >= 0``, unit ``F3``, (g, 6).

        The three groups of rows of :attr:`constraint_matrix` bound ``(M1, M2) / F3`` to the
        polygon (the NCM point ``(-M2 / F3, M1 / F3)`` inside it), ``(F1, F2) / F3`` to the
        regular ``K``-gon of the friction pyramid (vertices at radius ``mu``, angles
        ``(2k + 1) pi / K``) and ``M3 / F3`` to ``[-r, r]``, ``r = torsion_mu R``. The cone's
        section ``F3 = 1`` is the product of those three polygons, so its extreme rays are the
        combinations of their vertices: ``m * K * 2`` local wrenches
        ``(f1, f2, 1, E_2, -E_1, +-r)``; every wrench the constraints allow is a non-negative
        combination of them (the vertex form of the NCM constraint, eq. 7.7.16, with the
        friction pyramid, eq. 7.8.1, and the torsion bound, eq. 7.8.8).
        """
        faces = self.friction_faces
        angles = (2.0 * np.arange(faces) + 1.0) * np.pi / faces
        friction = self.mu * np.column_stack([np.cos(angles), np.sin(angles)])  # (K, 2)
        torsion = self.torsion_mu * self.max_vertex_distance * np.array([1.0, -1.0])
        m = len(self.vertices)
        rays = np.empty((m, faces, 2, 6))
        rays[..., 0] = friction[None, :, None, 0]
        rays[..., 1] = friction[None, :, None, 1]
        rays[..., 2] = 1.0
        rays[..., 3] = self.vertices[:, None, None, 1]
        rays[..., 4] = -self.vertices[:, None, None, 0]
        rays[..., 5] = torsion[None, None, :]
        out = rays.reshape(-1, 6)
        out.setflags(write=False)
        return out

    def placed(
        self,
        center: Sequence[float] | np.ndarray,
        e1: Sequence[float] | np.ndarray,
        e3: Sequence[float] | np.ndarray,
    ) -> ContactArea:
        """The same polygon and coefficients in another pose: centre ``center``, axes ``e1, e3``.

        The shape-dependent properties computed so far (constraint rows, generators, shape
        key...) are shared with the new area instead of being recomputed, so moving an area
        costs microseconds. ``e1`` and ``e3`` must be orthonormal (within
        :data:`UNIT_TOLERANCE`); ``e2 = e3 x e1``.
        """
        c = np.array(center, dtype=float).reshape(3)
        a = np.array(e1, dtype=float).reshape(3)
        n = np.array(e3, dtype=float).reshape(3)
        ax, ay, az = a.tolist()
        nx, ny, nz = n.tolist()
        if not (
            abs(ax * ax + ay * ay + az * az - 1.0) <= UNIT_TOLERANCE
            and abs(nx * nx + ny * ny + nz * nz - 1.0) <= UNIT_TOLERANCE
            and abs(ax * nx + ay * ny + az * nz) <= UNIT_TOLERANCE
            and np.all(np.isfinite(c))
        ):
            raise InvalidContactArea(
                f"placed() needs a finite centre and orthonormal e1, e3; got {center!r}, "
                f"{e1!r}, {e3!r}"
            )
        e2 = np.array([ny * az - nz * ay, nz * ax - nx * az, nx * ay - ny * ax])
        for arr in (c, a, e2, n):
            arr.setflags(write=False)
        area = ContactArea(
            vertices=self.vertices,
            center=c,
            e1=a,
            e2=e2,
            e3=n,
            mu=self.mu,
            torsion_mu=self.torsion_mu,
            name=self.name,
            friction_faces=self.friction_faces,
        )
        area.__dict__.update(
            {name: value for name, value in self.__dict__.items() if name in _SHAPE_PROPERTIES}
        )
        return area

    @cached_property
    def shape_key(self) -> tuple[object, ...]:
        """Hashable key of everything but the pose: polygon, coefficients, pyramid faces."""
        return (
            tuple(np.round(self.vertices, 12).ravel().tolist()),
            self.mu,
            self.torsion_mu,
            self.friction_faces,
        )

    def world_vertices(self) -> np.ndarray:
        """Polygon corners in world coordinates (m), shape (m, 3)."""
        return self.center + self.vertices @ np.vstack([self.e1, self.e2])

    def to_local(self, wrench: np.ndarray) -> np.ndarray:
        """World-frame wrench ``[F; M]`` about the centre -> local components, shape (6,)."""
        w = np.asarray(wrench, dtype=float)
        return np.concatenate([self.rotation.T @ w[:3], self.rotation.T @ w[3:]])

    def to_world(self, local_wrench: np.ndarray) -> np.ndarray:
        """Local wrench about the centre -> world-frame ``[F; M]`` about the centre, (6,)."""
        w = np.asarray(local_wrench, dtype=float)
        return np.concatenate([self.rotation @ w[:3], self.rotation @ w[3:]])

    def plane_coordinates(self, point: np.ndarray) -> np.ndarray:
        """World point -> ``(along e1, along e2)`` relative to the centre (m), shape (2,)."""
        d = np.asarray(point, dtype=float) - self.center
        return np.array([d @ self.e1, d @ self.e2])

    def contains(self, point_in_plane: np.ndarray, tol: float = 0.0) -> bool:
        """Whether a plane point (centre-relative, (2,)) is inside the polygon (within tol)."""
        return bool(np.all(self.edge_normals @ point_in_plane - self.edge_offsets >= -tol))


_SHAPE_PROPERTIES: frozenset[str] = frozenset(
    (
        "edge_normals",
        "edge_offsets",
        "area",
        "max_vertex_distance",
        "gyration_radius",
        "constraint_matrix",
        "cone_generators",
        "shape_key",
    )
)
"""Cached properties of :class:`ContactArea` that depend on the shape only, not the pose."""


def _polygon_centroid(vertices: np.ndarray) -> np.ndarray:
    """Area centroid of a simple polygon (m, 2), shape (2,)."""
    v, w = vertices, np.roll(vertices, -1, axis=0)
    cross = v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]
    area = 0.5 * np.sum(cross)
    return np.array([np.sum((v[:, 0] + w[:, 0]) * cross), np.sum((v[:, 1] + w[:, 1]) * cross)]) / (
        6.0 * area
    )


def same_areas(areas: Sequence[ContactArea], last: Sequence[ContactArea]) -> bool:
    """Whether ``areas`` are the very objects of ``last``, in order (caches key on identity).

    A caller that passes the same tuple again is answered without looking at its items.
    """
    return areas is last or (
        len(areas) == len(last) and all(a is b for a, b in zip(areas, last, strict=True))
    )


def shift_wrench(wrench: np.ndarray, from_point: np.ndarray, to_point: np.ndarray) -> np.ndarray:
    """Move a wrench ``[F; M]`` from one reference point to another (same frame), (6,).

    ``M_to = M_from + (from - to) x F``. Written in floats, without ``numpy.cross``'s
    per-call overhead: the environments call it on every step.
    """
    fx, fy, fz, mx, my, mz = np.asarray(wrench, dtype=float).reshape(6).tolist()
    px, py, pz = np.asarray(from_point, dtype=float).reshape(3).tolist()
    qx, qy, qz = np.asarray(to_point, dtype=float).reshape(3).tolist()
    ax, ay, az = px - qx, py - qy, pz - qz
    return np.array(
        [fx, fy, fz, mx + (ay * fz - az * fy), my + (az * fx - ax * fz), mz + (ax * fy - ay * fx)]
    )
