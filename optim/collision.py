"""Collision avoidance with spheres, smoothed finite cylinders and smoothed finite planes.

Seed appendix A: body segments are filled with spheres; objects (the rifle) are modelled by
finite cylinders and finite planes whose edges are rounded, so that the clearance between a
sphere and any of them is one scalar function with continuous gradients (Theorem A.3):

- sphere to sphere (A.3.1): ``f = |c - p|^2 - (r1 + r2)^2``;
- sphere to smoothed finite cylinder (A.3.2.1): the infinite-cylinder clearance (A.3.10)
  while the centre projects inside the axis segment, the sphere-to-sphere clearance to the
  nearer end cap beyond it. Both are ``|c - P(c)|^2 - (r1 + r2)^2`` with ``P`` the
  projection on the axis segment: one formula, ``C^1`` across the region boundaries;
- sphere to smoothed finite plane: the infinite-plane clearance (A.3.17) over the plate,
  the cylinder clearance to the nearest edge and the sphere clearance to the nearest corner
  outside it, again ``|c - P(c)|^2 - (r1 + t)^2`` with ``P`` the projection on the mid
  rectangle of a plate of half thickness ``t``.

The primitives come from the same MJCF the simulator loads: capsules, ellipsoids and boxes of
body segments become rows of spheres; the rifle's capsules stay capsules and its boxes become
plates. Every clearance is divided by ``(r1 + r2)^2``, so it reads ``(d / (r1 + r2))^2 - 1``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import mujoco
import numpy as np
from numpy.typing import NDArray

from predyn.envs.human.poses import BodyPoint as IKBodyPoint
from predyn.envs.human.poses import Task, point_jacobian, vec3

BodyPoint = tuple[str, tuple[float, float, float]]
"""A point fixed to a body: ``(body name, position in the body frame, m)``."""


class InvalidCollisionGroup(ValueError):
    """A collision group or pair names something the model does not have."""


@dataclass(frozen=True)
class Sphere:
    """A sphere fixed to a body (a piece of a body segment)."""

    body: str
    center: tuple[float, float, float]
    radius: float


@dataclass(frozen=True)
class Capsule:
    """A smoothed finite cylinder: the points within ``radius`` of the segment ``a``-``b``."""

    body: str
    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius: float


@dataclass(frozen=True)
class Plate:
    """A smoothed finite plane: points within ``half_thickness`` of a rectangle.

    The rectangle has centre ``center`` and corners at ``center +- u +- v`` (body frame).
    """

    body: str
    center: tuple[float, float, float]
    u: tuple[float, float, float]
    v: tuple[float, float, float]
    half_thickness: float


Primitive = Sphere | Capsule | Plate

SEGMENT_GROUPS: dict[str, tuple[str, ...]] = {
    "head": ("head",),
    "torso": ("abdomen_lower", "abdomen_upper", "thorax_lower", "thorax_upper"),
    "left_forearm": ("left_forearm", "left_hand"),
    "right_forearm": ("right_forearm", "right_hand"),
    "left_leg": ("left_shank", "left_foot", "left_toes"),
    "right_leg": ("right_shank", "right_foot", "right_toes"),
}
"""Body segments by group; bodies joined to each other stay in one group. The legs are the
shanks and feet: the feet and shins are what cross when a stance narrows or a knee comes down."""
RIFLE_GROUPS: dict[str, tuple[str, ...]] = {
    "rifle_fore": ("rifle_barrel", "rifle_handguard"),
}
"""Rifle parts (geom names) modelled by smoothed cylinders and plates, by group. The stock and
the butt touch the cheek and the shoulder when aiming, so they are not here."""


SPHERE_SPACING = 1.5
"""Largest distance between neighbouring sphere centres of a segment, in radii."""


def _spheres_along(
    body: str, center: NDArray[np.float64], axis: NDArray[np.float64], half: float, radius: float
) -> list[Sphere]:
    """Spheres of ``radius`` along ``center +- half axis`` (unit ``axis``).

    Their centres are at most ``SPHERE_SPACING`` radii apart (the union's waist between two of
    them is then two thirds of the radius).
    """
    n = max(1, int(np.ceil(2 * half / (SPHERE_SPACING * radius))) + 1) if half > 0 else 1
    offsets = np.linspace(-half, half, n) if n > 1 else np.zeros(1)
    return [Sphere(body, vec3(center + t * axis), radius) for t in offsets]


def _geom_frame(
    model: mujoco.MjModel, geom: int
) -> tuple[str, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """A geom's body name, its sizes, and its centre and axes (columns) in the body frame."""
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[geom])
    return (
        model.body(model.geom_bodyid[geom]).name,
        np.asarray(model.geom_size[geom], dtype=float),
        np.asarray(model.geom_pos[geom], dtype=float),
        rot.reshape(3, 3),
    )


def geom_primitives(model: mujoco.MjModel, geom: int, as_spheres: bool) -> list[Primitive]:
    """The primitives of one MJCF geom, in its body's frame.

    With ``as_spheres``: a capsule becomes spheres along its segment; an ellipsoid or a box
    becomes spheres along its longest axis with the middle semi-axis as radius. Otherwise a
    capsule stays a :class:`Capsule`, a box becomes a :class:`Plate` across its two longest
    axes with half its smallest size as half thickness, and an ellipsoid still becomes spheres.
    """
    body, size, pos, axes = _geom_frame(model, geom)
    kind = int(model.geom_type[geom])
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        radius, half = float(size[0]), float(size[1])
        if as_spheres:
            return list(_spheres_along(body, pos, axes[:, 2], half, radius))
        return [
            Capsule(
                body, vec3(pos - half * axes[:, 2]), vec3(pos + half * axes[:, 2]), radius
            )
        ]
    if kind in (mujoco.mjtGeom.mjGEOM_ELLIPSOID, mujoco.mjtGeom.mjGEOM_BOX):
        order = np.argsort(size)  # smallest, middle, longest
        if as_spheres:
            radius = float(size[order[1]])
            half = max(0.0, float(size[order[2]]) - radius)
            return list(_spheres_along(body, pos, axes[:, order[2]], half, radius))
        if kind == mujoco.mjtGeom.mjGEOM_BOX:
            u = axes[:, order[2]] * size[order[2]]
            v = axes[:, order[1]] * size[order[1]]
            return [Plate(body, vec3(pos), vec3(u), vec3(v), float(size[order[0]]))]
        return geom_primitives(model, geom, as_spheres=True)
    raise InvalidCollisionGroup(
        f"geom {model.geom(geom).name!r} of type {mujoco.mjtGeom(kind).name} has no surrogate"
    )


def group_primitives(model: mujoco.MjModel, group: str, as_spheres: bool) -> list[Primitive]:
    """Every primitive of a named group (:data:`SEGMENT_GROUPS` or :data:`RIFLE_GROUPS`).

    Body segments can be spheres (``as_spheres``) or their own shapes; rifle parts are always
    cylinders and plates.
    """
    if group in SEGMENT_GROUPS:
        bodies = {model.body(b).id for b in SEGMENT_GROUPS[group]}
        geoms = [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in bodies]
        return [p for g in geoms for p in geom_primitives(model, g, as_spheres)]
    if group in RIFLE_GROUPS:
        return [
            p
            for name in RIFLE_GROUPS[group]
            for p in geom_primitives(model, model.geom(name).id, as_spheres=False)
        ]
    allowed = sorted((*SEGMENT_GROUPS, *RIFLE_GROUPS))
    raise InvalidCollisionGroup(f"unknown collision group {group!r}; allowed: {allowed}")


def body_points(primitive: Primitive) -> list[BodyPoint]:
    """The body points that place a primitive in the world."""
    if isinstance(primitive, Sphere):
        return [(primitive.body, primitive.center)]
    if isinstance(primitive, Capsule):
        return [(primitive.body, primitive.a), (primitive.body, primitive.b)]
    c, u, v = (np.asarray(x) for x in (primitive.center, primitive.u, primitive.v))
    return [
        (primitive.body, primitive.center),
        (primitive.body, vec3(c + u)),
        (primitive.body, vec3(c + v)),
    ]


def _clamp(x: Any, lo: float, hi: float) -> Any:
    return ca.fmin(ca.fmax(x, lo), hi)


def clearance(center: Any, radius: float, other: Primitive, points: Sequence[Any]) -> Any:
    """Scaled clearance ``(d / (r + r_other))^2 - 1`` of a sphere and another primitive.

    ``center`` is the sphere's world centre; ``points`` the world positions of
    :func:`body_points` of ``other``. Positive: apart; zero: touching; negative: overlapping.
    Works on CasADi symbols and on numbers.
    """
    if isinstance(other, Sphere):
        gap, reach = center - points[0], radius + other.radius
    elif isinstance(other, Capsule):
        a, b = points
        axis = b - a
        t = _clamp(ca.dot(center - a, axis) / ca.dot(axis, axis), 0.0, 1.0)
        gap, reach = center - (a + t * axis), radius + other.radius
    else:
        c, cu, cv = points
        u, v = cu - c, cv - c
        rel = center - c
        su = _clamp(ca.dot(rel, u) / ca.dot(u, u), -1.0, 1.0)
        sv = _clamp(ca.dot(rel, v) / ca.dot(v, v), -1.0, 1.0)
        gap, reach = rel - su * u - sv * v, radius + other.half_thickness
    return ca.dot(gap, gap) / reach**2 - 1.0


@dataclass(frozen=True)
class CollisionPairs:
    """The sphere-primitive pairs of some group pairs, with the body points they need."""

    pairs: tuple[tuple[Sphere, Primitive], ...]
    labels: tuple[str, ...]

    @classmethod
    def build(cls, model: mujoco.MjModel, groups: Sequence[tuple[str, str]]) -> CollisionPairs:
        """Every sphere of one group against every primitive of the other, per group pair.

        One group of a pair must be body segments (filled with spheres); the other keeps its
        own shapes (capsules, plates; ellipsoids as spheres). Of the two ways round, the one
        with fewer pairs is taken.
        """
        pairs: list[tuple[Sphere, Primitive]] = []
        labels: list[str] = []
        for first, second in groups:
            options = []
            for a, b in ((first, second), (second, first)):
                if a in SEGMENT_GROUPS:
                    spheres = group_primitives(model, a, as_spheres=True)
                    others = group_primitives(model, b, as_spheres=False)
                    options.append((len(spheres) * len(others), spheres, others))
            if not options:
                raise InvalidCollisionGroup(f"{first} and {second}: one group must be segments")
            _, spheres, others = min(options, key=lambda option: option[0])
            for sphere in spheres:
                for other in others:
                    pairs.append((sphere, other))  # type: ignore[arg-type]
                    labels.append(f"{first}-{second}")
        return cls(tuple(pairs), tuple(labels))

    def body_points(self) -> tuple[BodyPoint, ...]:
        """Unique body points of all pairs, in first-use order."""
        seen: dict[BodyPoint, None] = {}
        for sphere, other in self.pairs:
            for point in (*body_points(sphere), *body_points(other)):
                seen.setdefault(point, None)
        return tuple(seen)

    def clearances(self, world: dict[BodyPoint, Any]) -> Any:
        """Scaled clearances of every pair (a column), from the world positions of the points."""
        rows = []
        for sphere, other in self.pairs:
            center = world[(sphere.body, sphere.center)]
            rows.append(
                clearance(center, sphere.radius, other, [world[p] for p in body_points(other)])
            )
        return ca.vertcat(*rows) if rows else ca.SX.zeros(0, 1)


@dataclass(frozen=True)
class ClearanceTask(Task):
    """Inverse kinematics goal: the pairs of some collision groups apart (one-sided).

    The same clearances as the solver's rows, ``(d / (r1 + r2))^2 - 1`` per sphere-primitive
    pair; the residual of a pair is how far its clearance falls below ``margin`` (zero once
    above), its Jacobian the clearance's gradient in the points' world positions (CasADi)
    times their MuJoCo Jacobians. Build it with :meth:`build`.
    """

    margin: float = 0.0
    points: tuple[BodyPoint, ...] = ()
    function: Any = None
    """``P (3, n points) -> (clearances, d clearances / d vec(P))``."""

    @classmethod
    def build(
        cls,
        name: str,
        weight: float,
        model: mujoco.MjModel,
        groups: Sequence[tuple[str, str]],
        margin: float = 0.0,
        tolerance: float | None = None,
    ) -> ClearanceTask:
        """The task for ``groups`` on ``model`` (each sphere against each other primitive)."""
        pairs = CollisionPairs.build(model, groups)
        points = pairs.body_points()
        sym = ca.SX.sym("p", 3, len(points))
        clear = pairs.clearances({p: sym[:, i] for i, p in enumerate(points)})
        function = ca.Function("clearance", [sym], [clear, ca.jacobian(clear, ca.vec(sym))])
        return cls(name, weight, tolerance, margin, points, function)

    def _values(
        self, model: mujoco.MjModel, data: mujoco.MjData
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Clearances ``(m,)`` and their Jacobian with respect to ``qvel``, ``(m, nv)``."""
        world = np.zeros((3, len(self.points)))
        jac_points = np.zeros((3 * len(self.points), model.nv))
        for i, (body, local) in enumerate(self.points):
            pos, jac = point_jacobian(model, data, IKBodyPoint(body, local))
            world[:, i] = pos
            jac_points[3 * i : 3 * i + 3] = jac
        clear, d_clear = self.function(world)
        return np.asarray(clear).ravel(), np.asarray(d_clear) @ jac_points

    def residual(
        self, model: mujoco.MjModel, data: mujoco.MjData
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``min(clearance - margin, 0)`` per pair, and its Jacobian (zero where apart)."""
        clear, jac = self._values(model, data)
        short = clear < self.margin
        return np.where(short, clear - self.margin, 0.0), np.where(short[:, None], jac, 0.0)

    def error(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """Largest shortfall of a scaled clearance below ``margin`` (0 when all are apart)."""
        clear, _ = self._values(model, data)
        return float(max(0.0, float(np.max(self.margin - clear, initial=0.0))))


GROUND_SHAPE_KINDS: dict[int, str] = {
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
}


@dataclass(frozen=True)
class GroundShape:
    """One collision geom of the simulator, held above the ground by its lowest points.

    ``points`` are body points that place the geom: a capsule's two segment ends; a box's or
    an ellipsoid's centre and the tips of its three semi-axes (the shapes the human's MJCF
    uses). From their world heights :meth:`heights` gives rows that are all ``>= 0`` exactly
    when no point of the geom is below the ground plane ``z = 0``: each end of a capsule less
    its radius; a box's eight corners; an ellipsoid's lowest point,
    ``z_c - sqrt(sum_i (z_i - z_c)^2)`` (its support function in ``-z``).
    """

    geom: str
    body: str
    kind: str
    points: tuple[BodyPoint, ...]
    radius: float = 0.0

    def heights(self, z: Sequence[Any]) -> Any:
        """The rows (a column) from the world heights of :attr:`points`, in their order."""
        if self.kind == "capsule":
            return ca.vertcat(z[0] - self.radius, z[1] - self.radius)
        c, tips = z[0], [z[i] - z[0] for i in (1, 2, 3)]
        if self.kind == "ellipsoid":
            return ca.vertcat(c - ca.sqrt(sum(t**2 for t in tips)))
        return ca.vertcat(
            *[
                c + su * tips[0] + sv * tips[1] + sw * tips[2]
                for su in (-1, 1)
                for sv in (-1, 1)
                for sw in (-1, 1)
            ]
        )


def ground_shapes(model: mujoco.MjModel) -> tuple[GroundShape, ...]:
    """Every geom on a body (not the world's ground), as a :class:`GroundShape`."""
    shapes = []
    for g in range(model.ngeom):
        body_id = int(model.geom_bodyid[g])
        if body_id == 0:
            continue
        kind = int(model.geom_type[g])
        if kind not in GROUND_SHAPE_KINDS:
            raise InvalidCollisionGroup(
                f"geom {model.geom(g).name!r} of type {mujoco.mjtGeom(kind).name} has no "
                "lowest point"
            )
        body, size, pos, axes = _geom_frame(model, g)
        name = GROUND_SHAPE_KINDS[kind]
        if name == "capsule":
            points = [pos - size[1] * axes[:, 2], pos + size[1] * axes[:, 2]]
            radius = float(size[0])
        else:
            points, radius = [pos, *(pos + size[i] * axes[:, i] for i in range(3))], 0.0
        shapes.append(
            GroundShape(
                model.geom(g).name, body, name, tuple((body, vec3(p)) for p in points), radius
            )
        )
    return tuple(shapes)


def carried_shapes(model: mujoco.MjModel, body: str) -> frozenset[str]:
    """The geoms a contact area on ``body`` carries while it is down.

    They touch the ground with it, and may reach a little into it (the solver's
    ``CARRIED_SHAPE_DEPTH_M``): the body's own geoms, and those of its parent where the body
    turns about a joint. An elbow area lies on the forearm, but with the elbow bent the upper
    arm's capsule reaches 7.7 mm lower (measured on going prone), so the area could not come
    down if the upper arm kept above the ground. A welded body (the rifle on its hand)
    carries only its own.
    """
    body_id = model.body(body).id
    bodies = {body_id}
    parent = int(model.body_parentid[body_id])
    if parent != 0 and int(model.body_jntnum[body_id]) > 0:
        bodies.add(parent)
    return frozenset(
        str(model.geom(g).name) for g in range(model.ngeom) if int(model.geom_bodyid[g]) in bodies
    )
