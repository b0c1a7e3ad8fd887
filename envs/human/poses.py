"""Inverse kinematics on the MuJoCo model, and the named postures of the seed built with it.

The solver finds a ``qpos`` (free root and the 49 hinges, every hinge within its range) that
brings named points of the body to world targets, aligns named site axes with directions and
lines sights up on a target. It is a bounded nonlinear least-squares problem,

    min_x  sum_i || w_i r_i(q(x)) ||^2 + w_p^2 || q_j(x) - q_rest ||^2,
    q(x) = q0 (+) x,  lo - q0_j <= x_j <= hi - q0_j,

solved by ``scipy.optimize.least_squares`` (trust-region reflective) over a tangent vector
``x`` of size ``nv``: the free joint's orientation is ``quat0 * exp(x[3:6])`` (MuJoCo's
``mj_integratePos``), so the unit quaternion never leaves its manifold. Jacobians are analytic:
``mj_jacSite`` / ``mj_jac`` give ``d r / d qvel``, and the free joint's rotation block is
mapped to ``x`` by the right Jacobian of SO(3).

Tasks (:class:`Task` subclasses) each compute a residual and its Jacobian, and an error in the
units a user reads (m or deg) with a tolerance; the result is a :class:`IKResult` with the
error of every task, and ``success`` says whether every task with a tolerance meets it and
every hinge is within range.

The named postures follow the seed: aiming while standing (sec. 5.3, the marksmanship
principles: left hand under the barrel, stock in the shoulder pocket, grip of the right hand,
cheek to stock weld, sight alignment) and aiming while kneeling (sec. 5.4: left foot in place,
right knee down, triceps on the left knee, ball of the right foot on the ground, buttock on
the heel, aim; contact points of table 5.1, frame (d): LeftMiddle, RightKnee, RightToe), and
the end postures of the stand-to-prone-to-aim task (ch. 6): kneeling on both knees with the
rifle butt planted (table 6.2), low on the knees, the left palm and the right elbow (table
6.3), and aiming prone on both elbows (table 6.11). Rounded contact areas (knees, elbows, hips,
rifle butt) keep their normal within a cone of the vertical (:class:`SiteAxisCone`); ground
clearance and the rifle's distance from the body are one-sided goals (:class:`HeightBounds`,
:class:`PointsApart`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from predyn.envs.human.contact_areas import (
    GROUND_SITES,
    RIFLE_BODY,
    ROUNDED_CONTACT_CONE_DEG,
)
from predyn.envs.human.joints import JOINT_INDEX
from predyn.envs.human.model import HumanModel
from predyn.envs.tasks.prone import PRONE_TARGET_M

FloatArray = NDArray[np.float64]

POSITION_TOLERANCE_M = 0.005
"""Largest distance of a contact or attachment point from its target, m."""
ANGLE_TOLERANCE_DEG = 1.0
"""Largest misalignment of the sight line and of contact normals, deg."""
REFINE_FRACTION = 0.01
"""The proximal rounds of :func:`solve_ik` go on while a toleranced error exceeds this share of
its tolerance."""
MIN_LENGTH_M = 1e-12
"""Floor on lengths that are divided by (coincident points), m."""
JOINT_RANGE_SLACK_RAD = 1e-9
"""Round-off allowed on a joint range when checking it, rad."""
DEFAULT_POSTURE_WEIGHT = 0.01
"""Weight of the rest-posture regulariser, per rad (a 1 rad deviation costs like 1 cm)."""
STANDING_TARGET_M = (10.0, 0.0, 1.5)
"""Default aiming target while standing, world frame, m."""
KNEELING_TARGET_M = (10.0, 0.0, 1.0)
"""Default aiming target while kneeling, world frame, m."""
EYE_RELIEF_M = 0.12
"""Distance of the aiming eye behind the rear sight aperture, m (nose a few cm behind the
charging handle, cheek on the stock)."""
REFERENCE_STATURE_M = 1.75
"""Stature the pose offsets below are stated for; they scale with the avatar, m."""

# Standing stance (seed sec. 5.3): body bladed to the target, left foot forward.
STANDING_STANCE_YAW_DEG = -30.0
"""Heading of the stance (pelvis forward) from the bearing of the target, deg (negative: to
the right). All headings below are relative to that bearing, taken from the world origin."""
STANDING_FOOT_SPACING_M = 0.36
"""Lateral distance between the sole centres, about shoulder width, m."""
STANDING_LEFT_FOOT_LEAD_M = 0.18
"""Left sole centre ahead of the right one, along the stance heading, m."""
STANDING_TOE_OUT_DEG = 10.0
"""Each foot turned out from the stance heading, deg."""

# Kneeling (seed sec. 5.4).
KNEELING_LEFT_FOOT_YAW_DEG = -15.0
"""Heading of the left foot from the bearing of the target, deg; the left sole is centred on
the world origin."""
KNEELING_STANCE_YAW_DEG = -45.0
"""Initial heading of the pelvis from the target line (the seed's 45-degree angle), deg."""
BUTTOCK_OFFSET_M = (-0.06, 0.0, -0.10)
"""Right buttock (ischial tuberosity plus soft tissue) from the right hip joint centre, in the
pelvis frame, m."""
KNEE_TOP_OFFSET_M = (0.06, 0.0, 0.03)
"""Top of the left knee (the patella when the thigh is level) from the knee joint centre, in
the left thigh frame, m."""
KNEELING_RIGHT_KNEE_M = (-0.33, -0.30)
"""Where the right knee goes down, (forward, left) of the left sole centre in the pelvis-heading
frame, m: under the right hip, the left shin about vertical ahead of it."""
KNEELING_RIGHT_TOE_M = (-0.76, -0.30)
"""Where the ball of the right foot goes down, same frame, m: a shank length behind the knee."""
KNEELING_PELVIS_M = (-0.40, -0.10)
"""Initial pelvis position, same frame, m."""
KNEELING_PELVIS_HEIGHT_M = 0.30
"""Initial pelvis height, m."""
KNEELING_GUIDE_WEIGHT = 0.1
"""Weight of the kneeling placement guides (knee, toes, pelvis heading and upright)."""
KNEELING_SOFT_WEIGHT = 0.3
"""Weight of the buttock-on-heel goal of kneeling (met as nearly as the rest allows)."""
BALANCE_WEIGHT = 0.3
"""Weight of keeping the centre of mass over the middle of the supports (a goal, not exact)."""
HEAD_UPRIGHT_WEIGHT = 0.2
"""Weight of keeping the head's long axis vertical."""
LEFT_PALM_UP_WEIGHT = 0.05
"""Weight of turning the left palm up under the handguard."""


class InvalidTask(ValueError):
    """A task names a site or body the model does not have, or has a malformed argument."""


class BodyPoint(NamedTuple):
    """A point fixed to a body: the body's name and the point in the body frame (m)."""

    body: str
    offset: tuple[float, float, float]


PointRef = str | BodyPoint
"""A point of the model: a site's name, or a :class:`BodyPoint`."""


def _site_id(model: mujoco.MjModel, name: str) -> int:
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)
    if sid < 0:
        raise InvalidTask(f"the model has no site {name!r}")
    return int(sid)


def _body_id(model: mujoco.MjModel, name: str) -> int:
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if bid < 0:
        raise InvalidTask(f"the model has no body {name!r}")
    return int(bid)


def point_position(model: mujoco.MjModel, data: mujoco.MjData, point: PointRef) -> FloatArray:
    """World position of a point after ``mj_kinematics``: ``(3,)``."""
    if isinstance(point, BodyPoint):
        bid = _body_id(model, point.body)
        return data.xpos[bid] + data.xmat[bid].reshape(3, 3) @ np.asarray(point.offset)
    return data.site_xpos[_site_id(model, point)].copy()


def point_jacobian(model: mujoco.MjModel, data: mujoco.MjData,
                   point: PointRef) -> tuple[FloatArray, FloatArray]:
    """World position ``(3,)`` and translational Jacobian ``(3, nv)`` of a point."""
    jacp = np.zeros((3, model.nv))
    if isinstance(point, BodyPoint):
        pos = point_position(model, data, point)
        mujoco.mj_jac(model, data, jacp, None, pos, _body_id(model, point.body))
        return pos, jacp
    sid = _site_id(model, point)
    mujoco.mj_jacSite(model, data, jacp, None, sid)
    return data.site_xpos[sid].copy(), jacp


def _unit(v: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``v / |v|`` and its derivative ``(I - u u^T) / |v|``: ``(3,)``, ``(3, 3)``."""
    norm = max(float(np.linalg.norm(v)), MIN_LENGTH_M)
    u = v / norm
    return u, (np.eye(3) - np.outer(u, u)) / norm


def _angle_deg(a: FloatArray, b: FloatArray) -> float:
    """Angle between two vectors, deg (robust near 0)."""
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), float(np.dot(a, b)))))


@dataclass(frozen=True)
class Task(ABC):
    """One goal of the IK problem: a residual with its Jacobian, and an error with a tolerance."""

    name: str
    """Label used in :attr:`IKResult.errors`."""
    weight: float
    """Scale of the residual in the cost (the residual's units become cost units)."""
    tolerance: float | None
    """Largest acceptable :meth:`error` (m or deg); ``None`` for a goal that need not be met."""

    @abstractmethod
    def residual(self, model: mujoco.MjModel,
                 data: mujoco.MjData) -> tuple[FloatArray, FloatArray]:
        """Unweighted residual ``(k,)`` and its Jacobian with respect to ``qvel``, ``(k, nv)``."""

    @abstractmethod
    def error(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """How far the goal is from being met, in m or deg."""


@dataclass(frozen=True)
class PointTarget(Task):
    """A point at a world position, on the selected world axes only (``(2,)``: on ``z = c``)."""

    point: PointRef = ""
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    components: tuple[int, ...] = (0, 1, 2)

    def residual(self, model: mujoco.MjModel,
                 data: mujoco.MjData) -> tuple[FloatArray, FloatArray]:
        """``p - target`` on the selected axes."""
        pos, jac = point_jacobian(model, data, self.point)
        sel = list(self.components)
        return (pos - np.asarray(self.target))[sel], jac[sel]

    def error(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """Distance on the selected axes, m."""
        return float(np.linalg.norm(self.residual(model, data)[0]))


@dataclass(frozen=True)
class PointCoincidence(Task):
    """Two points of the model together, up to a world offset: ``p - q = offset``."""

    point: PointRef = ""
    other: PointRef = ""
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    components: tuple[int, ...] = (0, 1, 2)

    def residual(self, model: mujoco.MjModel,
                 data: mujoco.MjData) -> tuple[FloatArray, FloatArray]:
        """``p - q - offset`` on the selected axes."""
        p, jp = point_jacobian(model, data, self.point)
        q, jq = point_jacobian(model, data, self.other)
        sel = list(self.components)
        return (p - q - np.asarray(self.offset))[sel], (jp - jq)[sel]

    def error(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """Distance between the points (offset removed), m."""
        return float(np.linalg.norm(self.residual(model, data)[0]))


@dataclass(frozen=True)
class PointDistance(Task):
    """Two points of the model a given distance apart: ``|p - q| = distance``."""

    point: PointRef = ""
    other: PointRef = ""
    distance: float = 0.0

    def residual(self, model: mujoco.MjModel,
                 data: mujoco.MjData) -> tuple[FloatArray, FloatArray]:
        """``|p - q| - distance``, ``(1,)``."""
        p, jp = point_jacobian(model, data, self.point)
        q, jq = point_jacobian(model, data, self.other)
        u, _ = _unit(p - q)
        return np.array([np.linalg.norm(p - q) - self.distance]), (u @ (jp - jq))[None, :]

    def error(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """How far the distance is off, m."""
        return float(abs(self.residual(model, data)[0][0]))


def _world_axis(model: mujoco.MjModel, data: mujoco.MjData, site: str, body: str,
                axis: tuple[float, float, float]) -> tuple[FloatArray, FloatArray]:
    """World direction ``R a`` of an axis fixed to a site and its Jacobian.

    The axis is in the site frame, or in ``body``'s frame if ``body`` is given; the Jacobian is
    with respect to ``qvel``: ``(3,)``, ``(3, nv)``.
    """
    jacr = np.zeros((3, model.nv))
    if body:
        bid = _body_id(model, body)
        rot = data.xmat[bid].reshape(3, 3)
        mujoco.mj_jacBody(model, data, None, jacr, bid)
    else:
        sid = _site_id(model, site)
        rot = data.site_xmat[sid].reshape(3, 3)
        mujoco.mj_jacSite(model, data, None, jacr, sid)
    world = rot @ np.asarray(axis, dtype=float)
    # d(R a)/dt = omega x (R a) = -[R a]_x omega.
    skew = np.array([[0.0, -world[2], world[1]], [world[2], 0.0, -world[0]],
                     [-world[1], world[0], 0.0]])
    return world, -skew @ jacr  # (3,), (3, nv)


@dataclass(frozen=True)
class SiteAxis(Task):
    """A site's axis (in the site frame) along a world direction: ``R a = d``.

    With ``body`` set instead of ``site``, the axis is in that body's frame.

    With ``components`` a subset of the world axes, only those components of ``R a - d`` count;
    e.g. axis ``y``, direction ``0``, components ``(2,)`` keeps the site's ``y`` level.
    """

    site: str = ""
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    components: tuple[int, ...] = (0, 1, 2)
    body: str = ""

    def _world_axis(self, model: mujoco.MjModel,
                    data: mujoco.MjData) -> tuple[FloatArray, FloatArray]:
        return _world_axis(model, data, self.site, self.body, self.axis)

    def residual(self, model: mujoco.MjModel,
                 data: mujoco.MjData) -> tuple[FloatArray, FloatArray]:
        """``R a - d`` on the selected axes (about the angle in rad when small)."""
        axis, jac = self._world_axis(model, data)
        d = np.asarray(self.direction, dtype=float)
        if len(self.components) == 3:
            d = d / np.linalg.norm(d)
        sel = list(self.components)
        return (axis - d)[sel], jac[sel]

    def error(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """Angle between the axis and the direction, deg.

        For a subset of components, ``asin`` of the residual's norm (e.g. the tilt of an axis
        out of the horizontal plane).
        """
        if len(self.components) == 3:
            axis, _ = self._world_axis(model, data)
            return _angle_deg(axis, np.asarray(self.direction, dtype=float))
        r = float(np.linalg.norm(self.residual(model, data)[0]))
        return float(np.degrees(np.arcsin(min(r, 1.0))))


@dataclass(frozen=True)
class AxesAligned(Task):
    """Axes of one frame along axes of another: ``R_a a_i = R_b b_i`` for each pair ``i``.

    A frame is a site's (``site_a``, ``site_b``) or, with ``body_a`` or ``body_b`` set
    instead, a body's; ``axes`` pairs an axis of the first frame with one of the second, both
    in their own frames. Two independent pairs fix the relative orientation: e.g. a hand's
    grasp frame at the orientation a rifle hold prescribes.
    """

    site_a: str = ""
    site_b: str = ""
    axes: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = ()
    body_a: str = ""
    body_b: str = ""

    def residual(self, model: mujoco.MjModel,
                 data: mujoco.MjData) -> tuple[FloatArray, FloatArray]:
        """``R_a a_i - R_b b_i`` stacked over the pairs, ``(3 n,)``."""
        if not self.axes:
            raise InvalidTask(f"{self.name}: give at least one pair of axes")
        rs, js = [], []
        for a, b in self.axes:
            wa, ja = _world_axis(model, data, self.site_a, self.body_a, a)
            wb, jb = _world_axis(model, data, self.site_b, self.body_b, b)
            rs.append(wa - wb)
            js.append(ja - jb)
        return np.concatenate(rs), np.vstack(js)

    def error(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """Largest angle between paired axes, deg."""
        worst = 0.0
        for a, b in self.axes:
            wa, _ = _world_axis(model, data, self.site_a, self.body_a, a)
            wb, _ = _world_axis(model, data, self.site_b, self.body_b, b)
            worst = max(worst, _angle_deg(wa, wb))
        return worst


@dataclass(frozen=True)
class SightLine(Task):
    """Points in a row on the line to a target, e.g. eye, rear sight, front sight (sec. 5.3.1).

    Residuals: the direction of each segment ``p_i -> p_(i+1)`` minus the direction from the
    last point to the target; zero when all points and the target are collinear and in order.
    """

    points: tuple[PointRef, ...] = ()
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def _directions(self, model: mujoco.MjModel,
                    data: mujoco.MjData) -> tuple[list[FloatArray], list[FloatArray]]:
        """Unit directions of the segments and of last point -> target, with Jacobians."""
        if len(self.points) < 2:
            raise InvalidTask(f"{self.name}: a sight line needs at least two points")
        pj = [point_jacobian(model, data, p) for p in self.points]
        dirs, jacs = [], []
        for (a, ja), (b, jb) in zip(pj[:-1], pj[1:], strict=True):
            u, du = _unit(b - a)
            dirs.append(u)
            jacs.append(du @ (jb - ja))
        last, jlast = pj[-1]
        u, du = _unit(np.asarray(self.target, dtype=float) - last)
        dirs.append(u)
        jacs.append(-du @ jlast)
        return dirs, jacs

    def residual(self, model: mujoco.MjModel,
                 data: mujoco.MjData) -> tuple[FloatArray, FloatArray]:
        """Segment directions minus the aiming direction, stacked: ``(3 (n - 1),)``."""
        dirs, jacs = self._directions(model, data)
        r = np.concatenate([d - dirs[-1] for d in dirs[:-1]])
        jac = np.vstack([j - jacs[-1] for j in jacs[:-1]])  # (3 (n - 1), nv)
        return r, jac

    def error(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """Largest angle of a segment from the aiming direction, deg."""
        dirs, _ = self._directions(model, data)
        return max(_angle_deg(d, dirs[-1]) for d in dirs[:-1])


@dataclass(frozen=True)
class CenterOfMassOver(Task):
    """The whole body's centre of mass over the mean of some points, on the ground plane.

    Residual ``(c - mean_i p_i)[x, y]``, with ``c`` the centre of mass of the subtree of
    ``body`` (the world: the whole model, rifle included).
    """

    points: tuple[PointRef, ...] = ()
    body: str = "world"

    def residual(self, model: mujoco.MjModel,
                 data: mujoco.MjData) -> tuple[FloatArray, FloatArray]:
        """Horizontal offset of the centre of mass from the points' mean, ``(2,)``."""
        if not self.points:
            raise InvalidTask(f"{self.name}: give at least one point")
        bid = _body_id(model, self.body)
        jac = np.zeros((3, model.nv))
        mujoco.mj_jacSubtreeCom(model, data, jac, bid)
        pj = [point_jacobian(model, data, p) for p in self.points]
        mean = np.mean([p for p, _ in pj], axis=0)
        jac_mean = np.mean([j for _, j in pj], axis=0)  # (3, nv)
        return (data.subtree_com[bid] - mean)[:2], (jac - jac_mean)[:2]

    def error(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """Horizontal distance, m."""
        return float(np.linalg.norm(self.residual(model, data)[0]))


@dataclass(frozen=True)
class SiteAxisCone(Task):
    """A site's axis within a cone about a world direction: a one-sided goal.

    The axis is in the site frame, or in ``body``'s frame if ``body`` is given. Residual
    ``max(0, cos(half_angle) - (R a) . d)``, zero inside the cone; used for rounded contact
    areas (knee, elbow, hip, rifle butt), whose normal need not be exactly vertical.
    """

    site: str = ""
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    half_angle_deg: float = 35.0
    body: str = ""

    def residual(self, model: mujoco.MjModel,
                 data: mujoco.MjData) -> tuple[FloatArray, FloatArray]:
        """How far the cosine of the angle falls short of the cone's, ``(1,)``."""
        axis, jac = _world_axis(model, data, self.site, self.body, self.axis)
        d = np.asarray(self.direction, dtype=float)
        d = d / np.linalg.norm(d)
        shortfall = float(np.cos(np.radians(self.half_angle_deg)) - axis @ d)
        if shortfall <= 0.0:
            return np.zeros(1), np.zeros((1, model.nv))
        return np.array([shortfall]), -(d @ jac)[None, :]

    def error(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """Angle of the axis beyond the cone's half angle, deg (0 inside)."""
        axis, _ = _world_axis(model, data, self.site, self.body, self.axis)
        return max(0.0, _angle_deg(axis, np.asarray(self.direction, dtype=float))
                   - self.half_angle_deg)


@dataclass(frozen=True)
class HeightBounds(Task):
    """Points of the model between two heights (world ``z``): one-sided goals, zero within.

    Residual per point ``min(z - lower, 0) + max(z - upper, 0)``, ``(n,)``; e.g. ``lower = 0``
    keeps points out of the ground, ``upper`` keeps the pelvis low.
    """

    points: tuple[PointRef, ...] = ()
    lower: float = -np.inf
    upper: float = np.inf

    def residual(self, model: mujoco.MjModel,
                 data: mujoco.MjData) -> tuple[FloatArray, FloatArray]:
        """Depth below ``lower`` (negative) or height above ``upper`` of each point."""
        if not self.points:
            raise InvalidTask(f"{self.name}: give at least one point")
        r = np.zeros(len(self.points))
        jac = np.zeros((len(self.points), model.nv))  # (n, nv)
        for i, point in enumerate(self.points):
            pos, jp = point_jacobian(model, data, point)
            excess = min(pos[2] - self.lower, 0.0) + max(pos[2] - self.upper, 0.0)
            if excess != 0.0:
                r[i], jac[i] = excess, jp[2]
        return r, jac

    def error(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """Largest distance of a point outside the bounds, m."""
        return float(np.max(np.abs(self.residual(model, data)[0])))


@dataclass(frozen=True)
class PointsApart(Task):
    """Each point of ``points`` at least ``distance`` from each point of ``others``.

    One-sided goals, zero when apart: a crude collision avoidance, spheres about ``others``.
    Residual per pair ``max(0, distance - |p - q|)``, ``(n m,)``.
    """

    points: tuple[PointRef, ...] = ()
    others: tuple[PointRef, ...] = ()
    distance: float = 0.0

    def residual(self, model: mujoco.MjModel,
                 data: mujoco.MjData) -> tuple[FloatArray, FloatArray]:
        """How far each pair is inside ``distance``, m."""
        if not self.points or not self.others:
            raise InvalidTask(f"{self.name}: give points and others")
        pj = [point_jacobian(model, data, p) for p in self.points]
        qj = [point_jacobian(model, data, q) for q in self.others]
        r = np.zeros(len(pj) * len(qj))
        jac = np.zeros((len(r), model.nv))  # (n m, nv)
        for i, (p, jp) in enumerate(pj):
            for j, (q, jq) in enumerate(qj):
                gap = self.distance - float(np.linalg.norm(p - q))
                if gap > 0.0:
                    u, _ = _unit(p - q)
                    r[i * len(qj) + j] = gap
                    jac[i * len(qj) + j] = -u @ (jp - jq)
        return r, jac

    def error(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """Largest shortfall of a distance, m."""
        return float(np.max(self.residual(model, data)[0]))


class IKResult(NamedTuple):
    """The outcome of :func:`solve_ik`."""

    qpos: FloatArray
    """Solution, ``(nq,)``."""
    residual: float
    """Norm of the weighted task residuals (the regulariser excluded)."""
    success: bool
    """Every task with a tolerance meets it and every hinge is within its range."""
    errors: dict[str, float]
    """Error of every task by name, m or deg (see each task's ``error``)."""
    joints_within_range: bool
    """Every limited hinge within its range."""
    nfev: int
    """Residual evaluations used."""


_HINGE_TYPES = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
_FREE_TYPE = int(mujoco.mjtJoint.mjJNT_FREE)
_BALL_TYPE = int(mujoco.mjtJoint.mjJNT_BALL)


class _HingeLayout(NamedTuple):
    """Where the one-dof joints sit: joint ids, qpos and dof addresses, ranges."""

    joint_ids: NDArray[np.int_]  # (nh,)
    qpos_adr: NDArray[np.int_]  # (nh,)
    dof_adr: NDArray[np.int_]  # (nh,)
    lower: FloatArray  # (nh,) rad or m, -inf where unlimited
    upper: FloatArray  # (nh,)


def _hinge_layout(model: mujoco.MjModel) -> _HingeLayout:
    """Addresses and ranges of the hinge and slide joints (enum values compared as ints)."""
    ids = np.array([j for j in range(model.njnt) if int(model.jnt_type[j]) in _HINGE_TYPES],
                   dtype=int)
    limited = model.jnt_limited[ids].astype(bool)
    ranges = model.jnt_range[ids].reshape(-1, 2)  # (nh, 2)
    return _HingeLayout(ids, model.jnt_qposadr[ids].astype(int), model.jnt_dofadr[ids].astype(int),
                        np.where(limited, ranges[:, 0], -np.inf),
                        np.where(limited, ranges[:, 1], np.inf))


def _right_jacobian_so3(phi: FloatArray) -> FloatArray:
    """Right Jacobian of SO(3) at rotation vector ``phi``: body rate ``= J_r(phi) phi_dot``."""
    theta = float(np.linalg.norm(phi))
    k = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    if theta < 1e-6:
        return np.eye(3) - 0.5 * k
    return (np.eye(3) - (1.0 - np.cos(theta)) / theta**2 * k
            + (theta - np.sin(theta)) / theta**3 * (k @ k))


def joints_within_range(model: mujoco.MjModel, qpos: ArrayLike,
                        slack: float = JOINT_RANGE_SLACK_RAD) -> bool:
    """Whether every limited hinge of ``qpos`` is within its range."""
    q = np.asarray(qpos, dtype=float)
    layout = _hinge_layout(model)
    values = q[layout.qpos_adr]
    return bool(np.all(values >= layout.lower - slack) and np.all(values <= layout.upper + slack))


def evaluate_tasks(model: mujoco.MjModel, qpos: ArrayLike,
                   tasks: Sequence[Task]) -> dict[str, float]:
    """Error of every task at ``qpos`` by name, m or deg."""
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(qpos, dtype=float)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    return {t.name: t.error(model, data) for t in tasks}


def solve_ik(model: mujoco.MjModel, tasks: Sequence[Task], qpos0: ArrayLike,
             rest_qpos: ArrayLike | None = None,
             posture_weight: float = DEFAULT_POSTURE_WEIGHT, refinements: int = 3,
             max_nfev: int = 400, tol: float = 1e-10) -> IKResult:
    """Find a ``qpos`` near ``qpos0`` that meets the tasks, every hinge within its range.

    Two stages. First all tasks and the regulariser toward ``rest_qpos`` are solved together
    (the goals without a tolerance shape the posture there). Then up to ``refinements``
    proximal rounds solve the toleranced tasks alone, each regularised toward the previous
    round's solution, which drives their residuals to zero where that is feasible while the
    posture moves as little as it must; the rounds stop once every tolerance is met.

    Args:
        model: the MuJoCo model (free and hinge or slide joints; no ball joints).
        tasks: the goals; each contributes ``weight * residual``.
        qpos0: initial guess ``(nq,)``; its hinges are clipped into range first.
        rest_qpos: posture the regulariser pulls the hinges toward; ``qpos0`` if ``None``.
        posture_weight: weight of the regulariser, per rad; 0 turns it off.
        refinements: most proximal rounds on the toleranced tasks (0: first stage only).
        max_nfev: budget of residual evaluations per stage.
        tol: ``ftol``, ``xtol`` and ``gtol`` of ``least_squares``.

    Returns:
        The best solution found, each task's error and whether all tolerances and ranges are
        met (``success``); when a task cannot be met, ``errors`` says by how much.
    """
    if not tasks:
        raise InvalidTask("solve_ik needs at least one task")
    names = [t.name for t in tasks]
    if len(set(names)) != len(names):
        raise InvalidTask(f"task names must be unique: {names}")
    q0 = np.array(qpos0, dtype=float)
    rest = q0 if rest_qpos is None else np.asarray(rest_qpos, dtype=float)
    qpos, nfev = _least_squares_ik(model, tasks, q0, rest, posture_weight, max_nfev, tol)
    result = _result(model, tasks, qpos, nfev)
    hard = [t for t in tasks if t.tolerance is not None]
    for _ in range(refinements):
        if not hard or _violation(hard, result.errors, REFINE_FRACTION) == 0.0:
            break
        qpos, used = _least_squares_ik(model, hard, result.qpos, result.qpos, posture_weight,
                                       max_nfev, tol)
        nfev += used
        candidate = _result(model, tasks, qpos, nfev)
        if (_violation(hard, candidate.errors, REFINE_FRACTION)
                >= _violation(hard, result.errors, REFINE_FRACTION)):
            break
        result = candidate
    return result


def _violation(tasks: Sequence[Task], errors: dict[str, float], fraction: float = 1.0) -> float:
    """Sum of how far each error exceeds ``fraction`` of its tolerance, relative (0: all met)."""
    return float(sum(max(0.0, errors[t.name] - fraction * t.tolerance) / t.tolerance
                     for t in tasks if t.tolerance is not None))


def _result(model: mujoco.MjModel, tasks: Sequence[Task], qpos: FloatArray,
            nfev: int) -> IKResult:
    errors = evaluate_tasks(model, qpos, tasks)
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    task_residual = float(np.linalg.norm(np.concatenate(
        [t.weight * t.residual(model, data)[0] for t in tasks])))
    in_range = joints_within_range(model, qpos)
    met = all(t.tolerance is None or errors[t.name] <= t.tolerance for t in tasks)
    return IKResult(qpos, task_residual, bool(met and in_range), errors, in_range, nfev)


def _least_squares_ik(model: mujoco.MjModel, tasks: Sequence[Task], qpos0: FloatArray,
                      rest_qpos: FloatArray, posture_weight: float, max_nfev: int,
                      tol: float) -> tuple[FloatArray, int]:
    """One bounded least-squares solve; returns ``qpos`` (hinges clipped) and evaluations."""
    nv = model.nv
    layout = _hinge_layout(model)
    qadr, dadr = layout.qpos_adr, layout.dof_adr
    lo_h, hi_h = layout.lower, layout.upper
    if any(int(t) == _BALL_TYPE for t in model.jnt_type):
        raise InvalidTask("ball joints are not supported")
    free_dofs = [(int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])) for j in range(model.njnt)
                 if int(model.jnt_type[j]) == _FREE_TYPE]

    q0 = np.array(qpos0, dtype=float)
    for qa, _ in free_dofs:
        q0[qa + 3:qa + 7] /= np.linalg.norm(q0[qa + 3:qa + 7])
    q0[qadr] = np.clip(q0[qadr], lo_h, hi_h)
    rest = np.asarray(rest_qpos, dtype=float)[qadr]

    lower, upper = np.full(nv, -np.inf), np.full(nv, np.inf)
    lower[dadr] = lo_h - q0[qadr]
    upper[dadr] = hi_h - q0[qadr]
    # least_squares needs the start strictly inside the bounds.
    margin = 1e-10
    x_start = np.clip(np.zeros(nv), lower + margin, upper - margin)

    data = mujoco.MjData(model)
    weights = [t.weight for t in tasks]
    cache: dict[str, FloatArray] = {}

    def qpos_of(x: FloatArray) -> FloatArray:
        q = q0.copy()
        mujoco.mj_integratePos(model, q, x, 1.0)
        return q

    def evaluate(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        if "x" in cache and np.array_equal(cache["x"], x):
            return cache["r"], cache["j"]
        data.qpos[:] = qpos_of(x)
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        rs, js = [], []
        for task, w in zip(tasks, weights, strict=True):
            r, j = task.residual(model, data)
            rs.append(w * r)
            js.append(w * j)
        if posture_weight > 0.0:
            rs.append(posture_weight * (data.qpos[qadr] - rest))
            jp = np.zeros((len(qadr), nv))
            jp[np.arange(len(qadr)), dadr] = posture_weight
            js.append(jp)
        r_all = np.concatenate(rs)
        j_all = np.vstack(js)  # (m, nv) with respect to qvel
        for _, da in free_dofs:  # map the rotation block from body rate to x
            rot = slice(da + 3, da + 6)
            j_all[:, rot] = j_all[:, rot] @ _right_jacobian_so3(x[rot])
        cache.update(x=x.copy(), r=r_all, j=j_all)
        return r_all, j_all

    solution = least_squares(lambda x: evaluate(x)[0], x_start, jac=lambda x: evaluate(x)[1],
                             bounds=(lower, upper), method="trf", x_scale="jac",
                             ftol=tol, xtol=tol, gtol=tol, max_nfev=max_nfev)
    qpos = qpos_of(solution.x)
    qpos[qadr] = np.clip(qpos[qadr], lo_h, hi_h)
    for qa, _ in free_dofs:
        qpos[qa + 3:qa + 7] /= np.linalg.norm(qpos[qa + 3:qa + 7])
    return qpos, int(solution.nfev)


# --- Named postures -------------------------------------------------------------------------


@dataclass(frozen=True)
class Pose:
    """A named posture: its ``qpos``, the tasks that define it and how well they are met."""

    name: str
    qpos: FloatArray
    tasks: tuple[Task, ...]
    result: IKResult
    extra: dict[str, float] = field(default_factory=dict)
    """Further measurements of the posture (e.g. head tilt, deg), by name."""


def _yaw_dir(yaw_deg: float) -> tuple[float, float, float]:
    a = np.radians(yaw_deg)
    return (float(np.cos(a)), float(np.sin(a)), 0.0)


def _flat_on_ground(area_site: str, xy: tuple[float, float] | None,
                    heading_deg: float | None) -> list[Task]:
    """A contact area flat on the ground: centre at ``z = 0`` (at ``xy`` if given), ``e3 = +z``."""
    tasks: list[Task] = []
    if xy is None:
        tasks.append(PointTarget(f"{area_site}_height", 1.0, POSITION_TOLERANCE_M, area_site,
                                 (0.0, 0.0, 0.0), (2,)))
    else:
        tasks.append(PointTarget(f"{area_site}_position", 1.0, POSITION_TOLERANCE_M, area_site,
                                 (xy[0], xy[1], 0.0)))
    tasks.append(SiteAxis(f"{area_site}_normal", 1.0, ANGLE_TOLERANCE_DEG, area_site,
                          (0.0, 0.0, 1.0), (0.0, 0.0, 1.0)))
    if heading_deg is not None:
        tasks.append(SiteAxis(f"{area_site}_heading", 1.0, ANGLE_TOLERANCE_DEG, area_site,
                              (1.0, 0.0, 0.0), _yaw_dir(heading_deg)))
    return tasks


def aiming_tasks(target: tuple[float, float, float]) -> list[Task]:
    """The marksmanship goals of seed sec. 5.3.1 shared by every aiming posture.

    Stock in the right shoulder pocket; sight alignment (cyclopean eye, rear sight and front
    sight on the line to the target, the eye :data:`EYE_RELIEF_M` behind the rear sight, which
    also keeps the sight line from collapsing onto the eye); left hand under the handguard;
    rifle not canted; head upright as far as the cheek weld allows.
    """
    return [
        PointCoincidence("butt_in_shoulder_pocket", 1.0, POSITION_TOLERANCE_M, "rifle_butt",
                         "right_shoulder_pocket"),
        SightLine("sight_line", 1.0, ANGLE_TOLERANCE_DEG,
                  ("cyclopean_eye", "rifle_rear_sight", "rifle_front_sight"), target),
        PointDistance("eye_relief", 1.0, POSITION_TOLERANCE_M, "cyclopean_eye",
                      "rifle_rear_sight", EYE_RELIEF_M),
        PointCoincidence("left_hand_on_handguard", 1.0, POSITION_TOLERANCE_M, "left_grasp",
                         "rifle_handguard"),
        SiteAxis("rifle_not_canted", 1.0, ANGLE_TOLERANCE_DEG, "rifle_rear_sight",
                 (0.0, 1.0, 0.0), (0.0, 0.0, 0.0), (2,)),
        SiteAxis("head_upright", HEAD_UPRIGHT_WEIGHT, None, "head_top", (0.0, 0.0, 1.0),
                 (0.0, 0.0, 1.0)),
        SiteAxis("left_palm_up", LEFT_PALM_UP_WEIGHT, None, "left_palm_area", (0.0, 0.0, 1.0),
                 (0.0, 0.0, -1.0)),
    ]


def _target_bearing_deg(target: tuple[float, float, float]) -> float:
    """Bearing of the target from the world origin (where the feet are placed), deg from +x."""
    return float(np.degrees(np.arctan2(target[1], target[0])))


def vec3(v: ArrayLike) -> tuple[float, float, float]:
    """A 3-vector (array, sequence) as a tuple of floats, the form the tasks take points in."""
    a = np.asarray(v, dtype=float)
    return (float(a[0]), float(a[1]), float(a[2]))


def _stance_to_world(xy: tuple[float, float], heading_deg: float, k: float) -> tuple[float, float]:
    """A point given (forward, left) in a frame headed ``heading_deg``, scaled by ``k``."""
    fwd = np.asarray(_yaw_dir(heading_deg))[:2]
    left = np.array([-fwd[1], fwd[0]])
    p = k * (xy[0] * fwd + xy[1] * left)
    return (float(p[0]), float(p[1]))


def _root_qpos(human: HumanModel, height_m: float, yaw_deg: float,
               pitch_deg: float = 0.0) -> FloatArray:
    """Standing ``qpos`` with the pelvis at ``height_m``, headed ``yaw_deg``, pitched forward.

    The pitch ``pitch_deg`` turns the pelvis about its own lateral axis, after the yaw.
    """
    q = human.standing_qpos()
    a, b = np.radians(yaw_deg), np.radians(pitch_deg)
    yaw = np.array([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])
    pitch = np.array([np.cos(b / 2), 0.0, np.sin(b / 2), 0.0])
    quat = np.empty(4)
    mujoco.mju_mulQuat(quat, yaw, pitch)
    q[2] = height_m
    q[3:7] = quat
    return q


def _set_joints(qpos: FloatArray, angles_deg: dict[str, float]) -> FloatArray:
    q = qpos.copy()
    for name, value in angles_deg.items():
        q[7 + JOINT_INDEX[name]] = np.radians(value)
    return q


AIMING_ARMS_DEG: dict[str, float] = {
    "right_shoulder_flexion": 60.0, "right_shoulder_abduction": 60.0,
    "right_elbow_flexion": 100.0, "left_shoulder_flexion": 70.0,
    "left_shoulder_abduction": 10.0, "left_elbow_flexion": 60.0,
    "left_forearm_pronation": -60.0, "lower_neck_flexion": 15.0,
    "lower_neck_axial_rotation": 20.0,
}
"""Initial guess of the arms and neck for aiming (the rifle shouldered), deg."""

KNEELING_LEGS_DEG: dict[str, float] = {
    "right_hip_flexion": 0.0, "right_knee_flexion": 145.0, "right_ankle_dorsiflexion": -30.0,
    "right_toe_flexion": -70.0, "left_hip_flexion": 100.0, "left_knee_flexion": 100.0,
    "left_hip_abduction": 10.0, "lumbar_flexion": 10.0, "thoracolumbar_flexion": 10.0,
}
"""Initial guess and rest posture of the legs and lower trunk for kneeling, deg."""


def _stature_ratio(human: HumanModel) -> float:
    return human.avatar.stature_m / REFERENCE_STATURE_M


def _head_tilt_deg(human: HumanModel, qpos: FloatArray) -> float:
    m = human.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    head_z = d.site_xmat[_site_id(m, "head_top")].reshape(3, 3)[:, 2]
    return _angle_deg(head_z, np.array([0.0, 0.0, 1.0]))


def standing_tasks(human: HumanModel,
                   target: tuple[float, float, float] = STANDING_TARGET_M) -> list[Task]:
    """Goals of aiming while standing: both soles flat, left foot forward, plus aiming."""
    k = _stature_ratio(human)
    heading = _target_bearing_deg(target) + STANDING_STANCE_YAW_DEG
    fwd = np.asarray(_yaw_dir(heading))[:2]
    left = np.array([-fwd[1], fwd[0]])
    half = 0.5 * np.array([STANDING_LEFT_FOOT_LEAD_M, STANDING_FOOT_SPACING_M]) * k
    left_xy = fwd * half[0] + left * half[1]
    right_xy = -fwd * half[0] - left * half[1]
    return (
        _flat_on_ground("left_sole_area", (float(left_xy[0]), float(left_xy[1])),
                        heading + STANDING_TOE_OUT_DEG)
        + _flat_on_ground("right_sole_area", (float(right_xy[0]), float(right_xy[1])),
                          heading - STANDING_TOE_OUT_DEG)
        + aiming_tasks(target)
        + [CenterOfMassOver("balance", BALANCE_WEIGHT, None,
                            ("left_sole_area", "right_sole_area"))]
    )


def standing_aim_pose(human: HumanModel,
                      target: tuple[float, float, float] = STANDING_TARGET_M) -> Pose:
    """Aiming while standing (seed sec. 5.3): the posture, its goals and how well they are met."""
    tasks = standing_tasks(human, target)
    rest = human.standing_qpos()
    heading = _target_bearing_deg(target) + STANDING_STANCE_YAW_DEG
    q0 = _set_joints(_root_qpos(human, rest[2], heading), AIMING_ARMS_DEG)
    result = solve_ik(human.mj_model, tasks, q0, rest_qpos=rest)
    return Pose("standing_aim", result.qpos, tuple(tasks), result,
                {"head_tilt_deg": _head_tilt_deg(human, result.qpos)})


def standing_aim(human: HumanModel,
                 target: tuple[float, float, float] = STANDING_TARGET_M) -> FloatArray:
    """``qpos`` of aiming while standing at ``target`` (world, m): see :func:`standing_aim_pose`."""
    return standing_aim_pose(human, target).qpos


def kneeling_tasks(human: HumanModel,
                   target: tuple[float, float, float] = KNEELING_TARGET_M) -> list[Task]:
    """Goals of aiming while kneeling (seed sec. 5.4 and table 5.1 (d)), plus aiming."""
    k = _stature_ratio(human)
    m = human.mj_model
    hip = m.body_pos[_body_id(m, "right_thigh")]  # right hip joint centre in the pelvis frame
    knee = m.body_pos[_body_id(m, "left_shank")]  # left knee joint centre in the thigh frame
    buttock = BodyPoint("pelvis", vec3(hip + k * np.asarray(BUTTOCK_OFFSET_M)))
    knee_top = BodyPoint("left_thigh", vec3(knee + k * np.asarray(KNEE_TOP_OFFSET_M)))
    bearing = _target_bearing_deg(target)
    heading = bearing + KNEELING_STANCE_YAW_DEG
    knee_xy = _stance_to_world(KNEELING_RIGHT_KNEE_M, heading, k)
    toe_xy = _stance_to_world(KNEELING_RIGHT_TOE_M, heading, k)
    return (
        _flat_on_ground("left_sole_area", (0.0, 0.0), bearing + KNEELING_LEFT_FOOT_YAW_DEG)
        + [PointTarget("right_knee_on_ground", 1.0, POSITION_TOLERANCE_M, "right_knee_area",
                       (0.0, 0.0, 0.0), (2,))]
        + _flat_on_ground("right_toe_area", None, None)
        + [PointTarget("right_knee_placement", KNEELING_GUIDE_WEIGHT, None, "right_knee_area",
                       (knee_xy[0], knee_xy[1], 0.0), (0, 1)),
           PointTarget("right_toe_placement", KNEELING_GUIDE_WEIGHT, None, "right_toe_area",
                       (toe_xy[0], toe_xy[1], 0.0), (0, 1)),
           SiteAxis("pelvis_heading", KNEELING_GUIDE_WEIGHT, None, "", (1.0, 0.0, 0.0),
                    _yaw_dir(heading), (0, 1), body="pelvis"),
           SiteAxis("pelvis_upright", KNEELING_GUIDE_WEIGHT, None, "", (0.0, 0.0, 1.0),
                    (0.0, 0.0, 1.0), body="pelvis"),
           CenterOfMassOver("balance", BALANCE_WEIGHT, None,
                            ("left_sole_area", "right_knee_area", "right_toe_area"))]
        + [PointCoincidence("left_elbow_on_left_knee", 1.0, POSITION_TOLERANCE_M,
                            "left_elbow_area", knee_top),
           PointCoincidence("buttock_on_right_heel", KNEELING_SOFT_WEIGHT, None, buttock,
                            "right_heel_area")]
        + aiming_tasks(target)
    )


def kneeling_aim_pose(human: HumanModel,
                      target: tuple[float, float, float] = KNEELING_TARGET_M) -> Pose:
    """Aiming while kneeling (seed sec. 5.4): the posture, its goals and how well they are met."""
    tasks = kneeling_tasks(human, target)
    k = _stature_ratio(human)
    heading = _target_bearing_deg(target) + KNEELING_STANCE_YAW_DEG
    q0 = _set_joints(_root_qpos(human, KNEELING_PELVIS_HEIGHT_M * k, heading),
                     {**AIMING_ARMS_DEG, **KNEELING_LEGS_DEG})
    q0[:2] = _stance_to_world(KNEELING_PELVIS_M, heading, k)
    rest = _set_joints(human.standing_qpos(), KNEELING_LEGS_DEG)
    result = solve_ik(human.mj_model, tasks, q0, rest_qpos=rest)
    return Pose("kneeling_aim", result.qpos, tuple(tasks), result,
                {"head_tilt_deg": _head_tilt_deg(human, result.qpos)})


def kneeling_aim(human: HumanModel,
                 target: tuple[float, float, float] = KNEELING_TARGET_M) -> FloatArray:
    """``qpos`` of aiming while kneeling at ``target`` (world, m): see :func:`kneeling_aim_pose`."""
    return kneeling_aim_pose(human, target).qpos


# --- Going prone and aiming while prone (seed ch. 6) ----------------------------------------

GOING_PRONE_HEADING_DEG = 0.0
"""Heading of the pelvis while kneeling on both knees: that of the standing start, deg."""
PRONE_BODY_ANGLE_DEG = -30.0
"""Initial guess of the heading of the body line (the pelvis's long axis, toward the head)
while lying, from the bearing of the target, deg, counter-clockwise positive seen from above.
Negative: the head end points to the right of the target and the legs trail to the left of the
line of fire, as for a right-handed firer. The field manual's 30 deg; the seed predicts about
54 deg as the most comfortable (sec. 6.12)."""
FLAT_AREA_SUFFIXES = ("_sole_area", "_heel_area", "_middle_area", "_toe_area", "_palm_area")
"""Contact areas that lie flat on the ground (normal vertical); the others are rounded."""
CLEARANCE_SITES = (*GROUND_SITES, "cyclopean_eye")
"""Sites kept at or above the ground in the prone postures: the motion problem's ground check
plus the eyes and the shoulders."""
TRUNK_CLEAR_BODIES = ("pelvis", "abdomen_lower", "abdomen_upper", "thorax_lower",
                      "thorax_upper")
"""Bodies whose shape's front is also kept out of the ground."""
CHIN_OFFSET_M = (0.06, 0.0, -0.09)
"""The chin from the centre of the head's shape, in the head frame, m (scaled by stature)."""
RIFLE_CLEAR_BODIES = ("head", "thorax_upper", "thorax_lower", "abdomen_upper")
"""Bodies the rifle is kept out of while it is carried by the stock (spheres about the centres
of their shapes)."""
RIFLE_CLEARANCE_SITES = ("rifle_butt", "rifle_handguard", "rifle_rear_sight",
                         "rifle_front_sight", "rifle_muzzle")
"""Points of the rifle kept clear of those bodies."""
RIFLE_CLEARANCE_M = 0.20
"""Least distance of those rifle points from those centres, m: about the trunk's half width
plus the rifle's."""
PRONE_GUIDE_WEIGHT = 0.1
"""Weight of the placement guides of the prone postures (knees, palm, elbow, kneeling
heading)."""
BODY_LINE_WEIGHT = 0.5
"""Weight of the heading of the body line in the lying postures."""
PRONE_SOFT_WEIGHT = 0.3
"""Weight of the soft goals of the prone postures (buttocks on the heels, left hand at the
handguard, pelvis low, rifle up and forward)."""
LOOK_FORWARD_WEIGHT = 0.1
"""Weight of looking forward (the face along the heading)."""

# Kneeling on both knees, the rifle butt planted (end of going-prone problem 1, table 6.2).
BOTH_KNEES_M = (0.40, 0.02)
"""Where each knee goes down, (forward, outward) of the ball of the foot on its side in the
kneeling heading frame, m: about a shank length ahead, the foot standing on its toes."""
RIFLE_BUTT_AHEAD_M = 0.40
"""How far the rifle butt goes down ahead of the right knee toward the target, m ("well out to
his front on a line connecting the target and his right knee", field manual step 3)."""
BOTH_KNEES_PELVIS_M = (0.20, 0.0, 0.40)
"""Initial pelvis position: (forward, left) of the midpoint of the balls of the feet, and
height, m."""
BOTH_KNEES_PELVIS_PITCH_DEG = 30.0
"""Initial forward lean of the pelvis, deg."""

# Low on the knees, left hand and right elbow (end of going-prone problem 2, table 6.3).
SUPPORT_LEFT_PALM_M = (1.25, 0.20)
"""Where the left palm goes down, (forward, left) of the midpoint of the knees in the
body-line frame, m."""
SUPPORT_RIGHT_ELBOW_M = (0.95, -0.20)
"""Where the right elbow goes down, same frame, m."""
SUPPORT_PELVIS_M = (0.40, 0.0, 0.22)
"""Initial pelvis position: (forward, left) of the midpoint of the knees, and height, m."""
SUPPORT_PELVIS_PITCH_DEG = 70.0
"""Initial forward lean of the pelvis, deg."""
SUPPORT_RIFLE_ELEVATION_DEG = 60.0
"""Elevation of the rifle's bore, held up and forward by the stock, deg (a soft goal): with the
forearm on the ground the thumb, and with it the bore, points up; a flatter rifle would put its
butt in the ground."""
SUPPORT_BUTT_HEIGHT_M = 0.03
"""Least height of the rifle butt, lifted off the ground after kneeling (figure 6.1 (e)-(h)
puts no ground force on it), m."""
SUPPORT_PELVIS_MAX_HEIGHT_M = 0.35
"""Highest pelvis origin (the hip joint centres) of the lowered hip, m (a soft bound)."""

# Lying prone and aiming (end of aim while prone, table 6.11).
PRONE_PELVIS_M = (0.45, 0.0, 0.12)
"""Initial pelvis position: (forward, left) of the midpoint of the knees, and height, m."""
PRONE_PELVIS_PITCH_DEG = 65.0
"""Initial forward lean of the pelvis (90: lying flat), deg."""

BOTH_KNEES_DEG: dict[str, float] = {
    "right_hip_flexion": 40.0, "left_hip_flexion": 40.0,
    "right_knee_flexion": 145.0, "left_knee_flexion": 145.0,
    "right_ankle_dorsiflexion": -10.0, "left_ankle_dorsiflexion": -10.0,
    "right_toe_flexion": -80.0, "left_toe_flexion": -80.0,
    "lumbar_flexion": 15.0, "thoracolumbar_flexion": 15.0, "lower_thoracic_flexion": 10.0,
    "right_shoulder_flexion": 60.0, "right_elbow_flexion": 20.0,
    "left_shoulder_flexion": 50.0, "left_elbow_flexion": 40.0,
    "left_forearm_pronation": -60.0,
    "lower_neck_flexion": -20.0, "upper_neck_flexion": -15.0,
}
"""Initial guess and rest posture of kneeling on both knees with the rifle butt planted, deg."""

PRONE_SUPPORT_DEG: dict[str, float] = {
    "right_hip_flexion": 20.0, "left_hip_flexion": 20.0,
    "right_knee_flexion": 60.0, "left_knee_flexion": 60.0,
    "right_ankle_dorsiflexion": -40.0, "left_ankle_dorsiflexion": -40.0,
    "lumbar_flexion": 5.0, "thoracolumbar_flexion": 5.0,
    "right_shoulder_flexion": 70.0, "right_shoulder_abduction": 10.0,
    "right_elbow_flexion": 90.0, "right_wrist_radial_deviation": -25.0,
    "left_shoulder_flexion": 115.0, "left_elbow_flexion": 10.0,
    "left_forearm_pronation": 70.0, "left_wrist_flexion": -40.0,
    "lower_neck_flexion": -20.0, "upper_neck_flexion": -20.0,
}
"""Initial guess and rest posture of the low support on the knees, the left hand and the right
elbow, deg: the right upper arm down and the forearm forward on the ground, thumb (and bore)
up; the left arm reaching forward to the ground, palm down."""

PRONE_AIM_DEG: dict[str, float] = {
    "right_hip_flexion": -10.0, "left_hip_flexion": -10.0,
    "right_hip_abduction": 15.0, "left_hip_abduction": 15.0,
    "right_knee_flexion": 15.0, "left_knee_flexion": 15.0,
    "right_ankle_dorsiflexion": -40.0, "left_ankle_dorsiflexion": -40.0,
    "lumbar_flexion": -5.0, "thoracolumbar_flexion": -5.0, "lower_thoracic_flexion": -5.0,
    "right_shoulder_flexion": 100.0, "right_shoulder_abduction": 40.0,
    "right_elbow_flexion": 100.0,
    "left_shoulder_flexion": 110.0, "left_elbow_flexion": 80.0,
    "left_forearm_pronation": -60.0,
    "lower_neck_flexion": -20.0, "upper_neck_flexion": -20.0,
}
"""Initial guess and rest posture of lying prone and aiming, deg."""

HANDOVER_REFINEMENTS = 10
"""Proximal rounds of :func:`supported_pose`: with six areas pinned and both hands on the
rifle the toleranced goals need more than the default three."""

GroundPoints = dict[str, tuple[float, float]]
"""Ground ``(x, y)`` (m) by contact-area site name, e.g. ``{"left_knee_area": (0.5, 0.1)}``."""


def _with_attachment(human: HumanModel, attachment: int) -> HumanModel:
    """The same avatar holding its rifle by attachment type ``attachment`` (seed table 6.8)."""
    if human.rifle.attachment == attachment:
        return human
    return replace(human, rifle=replace(human.rifle, attachment=attachment))


def _on_ground(area_site: str, xy: tuple[float, float] | None) -> list[Task]:
    """A contact area on the ground: centre at ``z = 0``, at ``xy`` if given.

    The normal of a flat area (:data:`FLAT_AREA_SUFFIXES`) points up; that of a rounded one
    stays within :data:`ROUNDED_CONTACT_CONE_DEG` of up.
    """
    if area_site.endswith(FLAT_AREA_SUFFIXES):
        return _flat_on_ground(area_site, xy, None)
    if xy is None:
        place: Task = PointTarget(f"{area_site}_height", 1.0, POSITION_TOLERANCE_M, area_site,
                                  (0.0, 0.0, 0.0), (2,))
    else:
        place = PointTarget(f"{area_site}_position", 1.0, POSITION_TOLERANCE_M, area_site,
                            (xy[0], xy[1], 0.0))
    return [place, SiteAxisCone(f"{area_site}_normal", 1.0, ANGLE_TOLERANCE_DEG, area_site,
                                half_angle_deg=ROUNDED_CONTACT_CONE_DEG)]


def _areas_on_ground(areas: Sequence[str], keep: GroundPoints) -> list[Task]:
    """Every area of ``areas`` and of ``keep`` on the ground, the kept ones at their ``xy``."""
    names = list(dict.fromkeys((*areas, *keep)))
    return [t for name in names for t in _on_ground(name, keep.get(name))]


def _shape_centre(model: mujoco.MjModel, body: str) -> FloatArray:
    """Centre of a body's first shape, in the body frame."""
    return np.asarray(model.geom_pos[int(model.body_geomadr[_body_id(model, body)])], dtype=float)


def _clearance(human: HumanModel) -> Task:
    """Sites, the front of the trunk and the chin at or above the ground.

    The sites are :data:`CLEARANCE_SITES`; the trunk's front is the front of the shapes of
    :data:`TRUNK_CLEAR_BODIES`.
    """
    m = human.mj_model
    k = _stature_ratio(human)
    fronts: list[PointRef] = []
    for body in TRUNK_CLEAR_BODIES:
        half_depth = float(m.geom_size[int(m.body_geomadr[_body_id(m, body)])][0])
        fronts.append(BodyPoint(body, vec3(_shape_centre(m, body) + (half_depth, 0.0, 0.0))))
    chin = _shape_centre(m, "head") + k * np.asarray(CHIN_OFFSET_M)
    fronts.append(BodyPoint("head", vec3(chin)))
    return HeightBounds("ground_clearance", 1.0, POSITION_TOLERANCE_M,
                        (*CLEARANCE_SITES, *fronts), 0.0)


def _rifle_clear_of_body(human: HumanModel) -> Task:
    """The rifle's points kept out of the head and the trunk (a soft goal)."""
    m = human.mj_model
    centres = tuple(BodyPoint(b, vec3(_shape_centre(m, b))) for b in RIFLE_CLEAR_BODIES)
    return PointsApart("rifle_clear_of_body", 1.0, None, RIFLE_CLEARANCE_SITES, centres,
                       RIFLE_CLEARANCE_M * _stature_ratio(human))


def _look_forward(heading_deg: float) -> list[Task]:
    """Soft goals: the face toward the heading and level, the eyes level."""
    return [SiteAxis("look_forward", LOOK_FORWARD_WEIGHT, None, "", (1.0, 0.0, 0.0),
                     _yaw_dir(heading_deg), (0, 1, 2), body="head"),
            SiteAxis("eyes_level", HEAD_UPRIGHT_WEIGHT, None, "", (0.0, 1.0, 0.0),
                     (0.0, 0.0, 0.0), (2,), body="head")]


def _pelvis_heading(heading_deg: float, axis: tuple[float, float, float],
                    weight: float = PRONE_GUIDE_WEIGHT) -> Task:
    """Soft goal: the ground projection of a pelvis axis along a heading.

    The axis is ``x`` (forward) for an upright pelvis, ``z`` (up the spine) for a lying one.
    """
    return SiteAxis("pelvis_heading", weight, None, "", axis, _yaw_dir(heading_deg), (0, 1),
                    body="pelvis")


def _site_xy(human: HumanModel, qpos: FloatArray, sites: Sequence[str]) -> GroundPoints:
    """Ground ``(x, y)`` of sites at ``qpos``, by name."""
    m = human.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    out: GroundPoints = {}
    for s in sites:
        pos = d.site_xpos[_site_id(m, s)]
        out[s] = (float(pos[0]), float(pos[1]))
    return out


def _knees_midpoint(keep: GroundPoints) -> FloatArray:
    """Midpoint of the kept knees (of whichever is kept; the origin if neither is)."""
    knees = [np.asarray(keep[s], dtype=float) for s in ("left_knee_area", "right_knee_area")
             if s in keep]
    return np.mean(knees, axis=0) if knees else np.zeros(2)


def _bearing_from_deg(xy: ArrayLike, target: tuple[float, float, float]) -> float:
    """Bearing of the target from a ground point, deg from +x."""
    p = np.asarray(xy, dtype=float)
    return float(np.degrees(np.arctan2(target[1] - p[1], target[0] - p[0])))


def _wrap_deg(angle: float) -> float:
    """An angle wrapped into ``[-180, 180)``, deg."""
    return float((angle + 180.0) % 360.0 - 180.0)


def _placed_qpos(human: HumanModel, origin: ArrayLike, pelvis: tuple[float, float, float],
                 heading_deg: float, pitch_deg: float, angles_deg: dict[str, float]) -> FloatArray:
    """Initial ``qpos`` with the pelvis placed relative to a ground point.

    The pelvis goes to ``(forward, left)`` of ``origin`` in the heading frame and to a height
    (``pelvis``, scaled by stature), headed and pitched forward; the hinges take
    ``angles_deg``.
    """
    k = _stature_ratio(human)
    q = _set_joints(_root_qpos(human, pelvis[2] * k, heading_deg, pitch_deg), angles_deg)
    q[:2] = np.asarray(origin, dtype=float) + np.asarray(
        _stance_to_world((pelvis[0], pelvis[1]), heading_deg, k))
    return q


def body_line_heading_deg(human: HumanModel, qpos: ArrayLike) -> float:
    """Heading of the body line of a lying posture, deg from +x.

    The ground projection of the pelvis's long axis (up the spine, toward the head).
    """
    m = human.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(qpos, dtype=float)
    mujoco.mj_kinematics(m, d)
    axis = d.xmat[_body_id(m, "pelvis")].reshape(3, 3)[:, 2]
    return float(np.degrees(np.arctan2(axis[1], axis[0])))


def standing_toe_positions(human: HumanModel) -> GroundPoints:
    """Ground ``(x, y)`` of the balls of the feet (toe areas) in the standing posture, m."""
    return _site_xy(human, human.standing_qpos(), ("left_toe_area", "right_toe_area"))


def knees_down(human: HumanModel, pose: Pose) -> GroundPoints:
    """Ground ``(x, y)`` of both knee areas in a posture: what the next posture keeps."""
    return _site_xy(human, pose.qpos, ("left_knee_area", "right_knee_area"))


def kneeling_on_both_knees_tasks(human: HumanModel, target: tuple[float, float, float],
                                 keep: GroundPoints) -> list[Task]:
    """Goals of kneeling on both knees with the rifle butt planted (seed table 6.2).

    Exact: the areas of ``keep`` at their ground ``(x, y)`` (the balls of the feet, flat), both
    knees and the rifle butt down, the butt :data:`RIFLE_BUTT_AHEAD_M` from the right knee
    toward the target, nothing below the ground. Soft: buttocks on the heels ("hip touches
    heel"), the left hand at the handguard, the pelvis headed as when standing, looking
    forward, the centre of mass over the middle of the supports, the knees about a shank
    length ahead of the feet.
    """
    k = _stature_ratio(human)
    m = human.mj_model
    heading = GOING_PRONE_HEADING_DEG
    toes = {**standing_toe_positions(human), **keep}
    tasks = _areas_on_ground(("left_toe_area", "right_toe_area", "left_knee_area",
                              "right_knee_area", "rifle_butt_area"), keep)
    knee_guides: dict[str, tuple[float, float]] = {}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        offset = _stance_to_world((BOTH_KNEES_M[0], sign * BOTH_KNEES_M[1]), heading, k)
        toe = toes[f"{side}_toe_area"]
        knee_guides[side] = (toe[0] + offset[0], toe[1] + offset[1])
        if f"{side}_knee_area" not in keep:
            tasks.append(PointTarget(f"{side}_knee_placement", PRONE_GUIDE_WEIGHT, None,
                                     f"{side}_knee_area", (*knee_guides[side], 0.0), (0, 1)))
        hip = m.body_pos[_body_id(m, f"{side}_thigh")]  # hip joint centre, pelvis frame
        buttock = BodyPoint("pelvis", vec3(hip + k * np.asarray(BUTTOCK_OFFSET_M)))
        tasks.append(PointCoincidence(f"buttock_on_{side}_heel", PRONE_SOFT_WEIGHT, None,
                                      buttock, f"{side}_heel_area"))
    if "rifle_butt_area" not in keep:
        right_knee = keep.get("right_knee_area", knee_guides["right"])
        ahead = RIFLE_BUTT_AHEAD_M * k * np.asarray(_yaw_dir(_bearing_from_deg(right_knee,
                                                                               target)))
        tasks.append(PointCoincidence("rifle_butt_toward_target", 1.0, POSITION_TOLERANCE_M,
                                      "rifle_butt_area", "right_knee_area", vec3(ahead), (0, 1)))
    return tasks + [
        PointCoincidence("left_hand_at_handguard", PRONE_SOFT_WEIGHT, None, "left_grasp",
                         "rifle_handguard"),
        _pelvis_heading(heading, (1.0, 0.0, 0.0)),
        *_look_forward(heading),
        CenterOfMassOver("balance", BALANCE_WEIGHT, None,
                         ("left_toe_area", "right_toe_area", "left_knee_area",
                          "right_knee_area", "rifle_butt_area")),
        _clearance(human),
    ]


def kneeling_on_both_knees_pose(human: HumanModel,
                                target: tuple[float, float, float] = PRONE_TARGET_M,
                                keep: GroundPoints | None = None) -> Pose:
    """Kneeling on both knees with the rifle butt planted ahead, held by the stock.

    The end of going prone, optimisation problem 1 (seed table 6.2; table 6.1, stage 3; field
    manual steps 2 and 3), rifle attachment type 2: the balls of the feet where they stood,
    heels up, both knees down, the butt down "well out to the front on a line connecting the
    target and the right knee", the right hand on the stock, the left at the handguard.

    Args:
        human: the avatar; the rifle is held by the narrow part of the stock here whatever
            ``human``'s attachment (the returned ``qpos`` fits every attachment's model).
        target: the target, world frame, m.
        keep: ground ``(x, y)`` by contact-area site name, overriding or adding to the default,
            which keeps the balls of the feet (``left_toe_area``, ``right_toe_area``) where the
            standing posture puts them.
    """
    human = _with_attachment(human, 2)
    kept = {**standing_toe_positions(human), **(keep or {})}
    tasks = kneeling_on_both_knees_tasks(human, target, kept)
    feet = 0.5 * (np.asarray(kept["left_toe_area"]) + np.asarray(kept["right_toe_area"]))
    q0 = _placed_qpos(human, feet, BOTH_KNEES_PELVIS_M, GOING_PRONE_HEADING_DEG,
                      BOTH_KNEES_PELVIS_PITCH_DEG, BOTH_KNEES_DEG)
    rest = _set_joints(human.standing_qpos(), BOTH_KNEES_DEG)
    result = solve_ik(human.mj_model, tasks, q0, rest_qpos=rest)
    return Pose("kneeling_on_both_knees", result.qpos, tuple(tasks), result,
                {"head_tilt_deg": _head_tilt_deg(human, result.qpos)})


def prone_support_tasks(human: HumanModel, target: tuple[float, float, float],
                        keep: GroundPoints) -> list[Task]:
    """Goals of the low support on the knees, the left palm and the right elbow (table 6.3).

    Exact: both knees, the left palm (flat) and the right elbow down, the areas of ``keep`` at
    their ``(x, y)``, the rifle butt at least :data:`SUPPORT_BUTT_HEIGHT_M` up, nothing below
    the ground. Soft: the pelvis below :data:`SUPPORT_PELVIS_MAX_HEIGHT_M`, the rifle up and
    forward and clear of the head and trunk, the body line at :data:`PRONE_BODY_ANGLE_DEG`
    from the target, looking forward, the centre of mass over the middle of the supports, the
    palm and the elbow at their usual places.
    """
    k = _stature_ratio(human)
    knees = _knees_midpoint(keep)
    heading = _bearing_from_deg(knees, target) + PRONE_BODY_ANGLE_DEG
    tasks = _areas_on_ground(("left_knee_area", "right_knee_area", "left_palm_area",
                              "right_elbow_area"), keep)
    for area, guide in (("left_palm_area", SUPPORT_LEFT_PALM_M),
                        ("right_elbow_area", SUPPORT_RIGHT_ELBOW_M)):
        if area not in keep:
            xy = knees + np.asarray(_stance_to_world(guide, heading, k))
            tasks.append(PointTarget(f"{area}_placement", PRONE_GUIDE_WEIGHT, None, area,
                                     (float(xy[0]), float(xy[1]), 0.0), (0, 1)))
    up = np.radians(SUPPORT_RIFLE_ELEVATION_DEG)
    bore = np.cos(up) * np.asarray(_yaw_dir(heading)) + np.array([0.0, 0.0, np.sin(up)])
    return tasks + [
        HeightBounds("pelvis_low", PRONE_SOFT_WEIGHT, None, (BodyPoint("pelvis", (0.0, 0.0, 0.0)),),
                     upper=SUPPORT_PELVIS_MAX_HEIGHT_M * k),
        SiteAxis("rifle_up_forward", PRONE_SOFT_WEIGHT, None, "rifle_rear_sight",
                 (1.0, 0.0, 0.0), vec3(bore)),
        _rifle_clear_of_body(human),
        HeightBounds("rifle_butt_off_ground", 1.0, POSITION_TOLERANCE_M, ("rifle_butt",),
                     SUPPORT_BUTT_HEIGHT_M * k),
        _pelvis_heading(heading, (0.0, 0.0, 1.0), BODY_LINE_WEIGHT),
        *_look_forward(heading),
        CenterOfMassOver("balance", BALANCE_WEIGHT, None,
                         ("left_knee_area", "right_knee_area", "left_palm_area",
                          "right_elbow_area")),
        _clearance(human),
    ]


def prone_support_pose(human: HumanModel, target: tuple[float, float, float] = PRONE_TARGET_M,
                       keep: GroundPoints | None = None) -> Pose:
    """Low on both knees, the left palm and the right elbow, the hip lowered.

    The end of going prone, optimisation problem 2 (seed table 6.3; table 6.1, stage 6;
    figure 6.1 (h)), rifle attachment type 2: the right hand still on the stock, the rifle
    held up and forward with its butt off the ground.

    Args:
        human: the avatar (the rifle is held by the stock here whatever its attachment).
        target: the target, world frame, m; the body line turns toward it.
        keep: ground ``(x, y)`` by contact-area site name; ``None`` keeps both knees where
            :func:`kneeling_on_both_knees_pose` puts them (solving it first). A knee left out
            of a given ``keep`` need only be on the ground.
    """
    human = _with_attachment(human, 2)
    if keep is None:
        keep = knees_down(human, kneeling_on_both_knees_pose(human, target))
    tasks = prone_support_tasks(human, target, keep)
    knees = _knees_midpoint(keep)
    heading = _bearing_from_deg(knees, target) + PRONE_BODY_ANGLE_DEG
    q0 = _placed_qpos(human, knees, SUPPORT_PELVIS_M, heading, SUPPORT_PELVIS_PITCH_DEG,
                      PRONE_SUPPORT_DEG)
    rest = _set_joints(human.standing_qpos(), PRONE_SUPPORT_DEG)
    result = solve_ik(human.mj_model, tasks, q0, rest_qpos=rest)
    return Pose("prone_support", result.qpos, tuple(tasks), result,
                {"pelvis_height_m": float(result.qpos[2]),
                 "head_tilt_deg": _head_tilt_deg(human, result.qpos)})


def prone_aim_tasks(human: HumanModel, target: tuple[float, float, float],
                    keep: GroundPoints, heading_deg: float) -> list[Task]:
    """Goals of aiming while prone (seed table 6.11).

    Exact: both knees, both hips (the front of the pelvis) and both elbows down, the areas of
    ``keep`` at their ``(x, y)``, the toleranced goals of :func:`aiming_tasks`, nothing below
    the ground. Soft: the body line ``heading_deg`` from the bearing of the target (taken from
    the knees), the face along the rifle, the centre of mass over the middle of the supports,
    the soft goals of :func:`aiming_tasks`.
    """
    heading = _bearing_from_deg(_knees_midpoint(keep), target) + heading_deg
    areas = ("left_knee_area", "right_knee_area", "left_hip_area", "right_hip_area",
             "left_elbow_area", "right_elbow_area")
    return (
        _areas_on_ground(areas, keep)
        + aiming_tasks(target)
        + [_pelvis_heading(heading, (0.0, 0.0, 1.0), BODY_LINE_WEIGHT),
           AxesAligned("look_along_the_rifle", 1.0, None, body_a="head",
                       body_b=RIFLE_BODY, axes=(((1.0, 0.0, 0.0), (1.0, 0.0, 0.0)),)),
           CenterOfMassOver("balance", BALANCE_WEIGHT, None, areas),
           _clearance(human)]
    )


def prone_aim_pose(human: HumanModel, target: tuple[float, float, float] = PRONE_TARGET_M,
                   keep: GroundPoints | None = None, heading_deg: float | None = None) -> Pose:
    """Lying prone and aiming, on both elbows, with the right hand on the pistol grip.

    The end of aim while prone (seed table 6.11), rifle attachment type 1. ``extra`` holds
    ``body_angle_deg``, the heading of the body line (:func:`body_line_heading_deg`) from the
    bearing of the target taken from the pelvis, signed as ``heading_deg``.

    Args:
        human: the avatar (the rifle is held by the pistol grip here whatever its attachment).
        target: the target, world frame, m.
        keep: ground ``(x, y)`` by contact-area site name; ``None`` keeps both knees where
            :func:`prone_support_pose` puts them (solving the chain before it first).
        heading_deg: initial guess, and soft goal, of the body line's heading from the
            bearing of the target taken from the knees, deg, counter-clockwise positive:
            negative puts the legs to the left of the line of fire (a right-handed firer).
            ``None`` takes :data:`PRONE_BODY_ANGLE_DEG` (the field manual's -30 deg).
    """
    human = _with_attachment(human, 1)
    if keep is None:
        keep = knees_down(human, prone_support_pose(human, target))
    angle = PRONE_BODY_ANGLE_DEG if heading_deg is None else heading_deg
    tasks = prone_aim_tasks(human, target, keep, angle)
    knees = _knees_midpoint(keep)
    q0 = _placed_qpos(human, knees, PRONE_PELVIS_M, _bearing_from_deg(knees, target) + angle,
                      PRONE_PELVIS_PITCH_DEG, PRONE_AIM_DEG)
    rest = _set_joints(human.standing_qpos(), PRONE_AIM_DEG)
    result = solve_ik(human.mj_model, tasks, q0, rest_qpos=rest)
    body_angle = _wrap_deg(body_line_heading_deg(human, result.qpos)
                           - _bearing_from_deg(result.qpos[:2], target))
    return Pose("prone_aim", result.qpos, tuple(tasks), result,
                {"body_angle_deg": body_angle,
                 "head_tilt_deg": _head_tilt_deg(human, result.qpos)})


def rifle_hold_tasks(human: HumanModel, attachment: int) -> list[Task]:
    """The hand of attachment ``attachment`` (seed table 6.8) holding the rifle so, exactly.

    For a hand the model's own attachment leaves free: its grasp site at the rifle point the
    hold names, and the grasp frame at the hold's orientation (:meth:`Rifle.hold_frame`).
    Met together with the model's attachment, the rifle is held by both hands and a switch
    between the two leaves it where it is (continuity of rifle motion, seed sec. 6.9).
    """
    side, point, rot, _ = replace(human.rifle, attachment=attachment).hold_frame()
    grasp = f"{side}_grasp"
    axes = tuple((vec3(rot[:, j]), vec3(np.eye(3)[j])) for j in (0, 2))
    return [
        PointCoincidence(f"{side}_hand_at_{point}", 1.0, POSITION_TOLERANCE_M, grasp,
                         f"rifle_{point}"),
        AxesAligned(f"{side}_hand_holds_{point}", 1.0, ANGLE_TOLERANCE_DEG, site_a=grasp,
                    body_b=RIFLE_BODY, axes=axes),
    ]


def supported_pose(human: HumanModel, attachment: int, qpos0: ArrayLike, areas: Sequence[str],
                   keep: GroundPoints | None = None,
                   target: tuple[float, float, float] = PRONE_TARGET_M,
                   near: GroundPoints | None = None, extra: Sequence[Task] = (),
                   taking: int | None = None) -> Pose:
    """The posture nearest ``qpos0`` with the contact areas ``areas`` down.

    The rifle held by ``attachment`` (seed table 6.8); the areas (site names) on the ground,
    those of ``keep`` at their ``(x, y)``, nothing below the ground, the rifle clear of the
    head and trunk, the ``extra`` goals (e.g. collision clearances, built on the model of
    ``attachment``); soft: those of ``near`` close to their ``(x, y)``, looking toward the
    target. With ``taking``, the hand of that attachment holds the rifle too, as its type
    prescribes (:func:`rifle_hold_tasks`): both hands on the rifle where its hold passes from
    one to the other (aim while prone, sec. 6.9).
    """
    h = _with_attachment(human, attachment)
    q0 = np.asarray(qpos0, dtype=float)
    heading = _bearing_from_deg(q0[:2], target)
    close = [PointTarget(f"{a}_near", PRONE_GUIDE_WEIGHT, None, a, (*xy, 0.0), (0, 1))
             for a, xy in (near or {}).items() if a not in (keep or {})]
    holds = [] if taking is None else rifle_hold_tasks(h, taking)
    tasks = (_areas_on_ground(areas, keep or {}) + holds + close
             + [_rifle_clear_of_body(h), *_look_forward(heading), _clearance(h), *extra])
    result = solve_ik(h.mj_model, tasks, q0, rest_qpos=q0, refinements=HANDOVER_REFINEMENTS)
    name = "supported" if taking is None else f"rifle_handover_{attachment}_to_{taking}"
    return Pose(name, result.qpos, tuple(tasks), result,
                {"head_tilt_deg": _head_tilt_deg(h, result.qpos)})


def prone_postures(human: HumanModel,
                   target: tuple[float, float, float] = PRONE_TARGET_M) -> dict[str, Pose]:
    """The end postures of the stand-to-prone-to-aim task (seed ch. 6), by name, in order.

    Kneeling on both knees (:func:`kneeling_on_both_knees_pose`), the low support
    (:func:`prone_support_pose`) and aiming prone (:func:`prone_aim_pose`). The balls of the
    feet stay where the standing posture puts them; each later posture keeps the knees where
    the one before put them.
    """
    kneeling = kneeling_on_both_knees_pose(human, target)
    support = prone_support_pose(human, target, knees_down(human, kneeling))
    aim = prone_aim_pose(human, target, knees_down(human, support))
    return {p.name: p for p in (kneeling, support, aim)}
