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
the heel, aim; contact points of table 5.1, frame (d): LeftMiddle, RightKnee, RightToe).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from predyn.envs.human.joints import JOINT_INDEX
from predyn.envs.human.model import HumanModel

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
        jacr = np.zeros((3, model.nv))
        if self.body:
            bid = _body_id(model, self.body)
            rot = data.xmat[bid].reshape(3, 3)
            mujoco.mj_jacBody(model, data, None, jacr, bid)
        else:
            sid = _site_id(model, self.site)
            rot = data.site_xmat[sid].reshape(3, 3)
            mujoco.mj_jacSite(model, data, None, jacr, sid)
        axis = rot @ np.asarray(self.axis, dtype=float)
        # d(R a)/dt = omega x (R a) = -[R a]_x omega.
        skew = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]],
                         [-axis[1], axis[0], 0.0]])
        return axis, -skew @ jacr  # (3,), (3, nv)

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


def _vec3(v: FloatArray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _stance_to_world(xy: tuple[float, float], heading_deg: float, k: float) -> tuple[float, float]:
    """A point given (forward, left) in a frame headed ``heading_deg``, scaled by ``k``."""
    fwd = np.asarray(_yaw_dir(heading_deg))[:2]
    left = np.array([-fwd[1], fwd[0]])
    p = k * (xy[0] * fwd + xy[1] * left)
    return (float(p[0]), float(p[1]))


def _root_qpos(human: HumanModel, height_m: float, yaw_deg: float) -> FloatArray:
    q = human.standing_qpos()
    a = np.radians(yaw_deg)
    q[2] = height_m
    q[3:7] = (np.cos(a / 2), 0.0, 0.0, np.sin(a / 2))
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
    buttock = BodyPoint("pelvis", _vec3(hip + k * np.asarray(BUTTOCK_OFFSET_M)))
    knee_top = BodyPoint("left_thigh", _vec3(knee + k * np.asarray(KNEE_TOP_OFFSET_M)))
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
