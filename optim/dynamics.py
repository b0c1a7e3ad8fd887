"""Symbolic rigid-body dynamics in CasADi, read from the same MuJoCo model the simulator loads.

The solver needs joint torques and their exact derivatives. Pinocchio's CasADi bindings are not
in its PyPI wheels, so the recursive Newton-Euler algorithm (the role the recursive Lagrangian
method plays in seed sec. 2.6) is written here over CasADi ``SX`` expressions, from the body
tree of a ``mujoco.MjModel``: parents, fixed placements, joint axes, masses, centres of mass and
inertias. The tests check it against Pinocchio's ``rnea`` and ``computeRNEADerivatives`` and
against finite differences.

Coordinates. As in the seed (sec. 2.4, branch 0: three prismatic then three revolute joints),
the free base is six coordinates ``[x, y, z, yaw, pitch, roll]``: the pelvis origin in the
world and the Z-Y-X Euler angles of its orientation, ``R = Rz(yaw) Ry(pitch) Rx(roll)``; the 49
hinges follow in MuJoCo's order. Velocities and accelerations are the time derivatives of these
coordinates, so a transcription can use ``qd = dq/dt`` directly. The generalised force of the
base rows is the force (world frame) and the torque about the Euler axes that the base would
need; for a motion that the contacts alone can sustain, they are zero.

External wrenches act on bodies as ``[F; M]`` in the world frame about a stated world point.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import mujoco
import numpy as np
from numpy.typing import NDArray

GRAVITY = np.array([0.0, 0.0, -9.81])
N_BASE = 6


def _quat_to_rot(quat: NDArray[np.float64]) -> NDArray[np.float64]:
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, np.asarray(quat, dtype=float))
    return rot.reshape(3, 3)


LEVEL_FRAME_EPS = 1e-12
"""Added under the square root of :func:`level_frame`: keeps its derivatives finite where a
site's normal points straight down (an area in the air, whose wrench is zero)."""


def level_frame(rot: Any) -> Any:
    """World rotation of the level frame of a site whose world rotation is ``rot``.

    Its third axis is world up and its heading the site's twist about the vertical (the
    rotation about the vertical closest to ``rot``): the frame of a rounded contact area on
    flat ground (knee, elbow, hip, palm, rifle butt), whose wrench meets the ground's friction
    cone and support rectangle there, however the body part is tilted. It is defined unless
    the site's normal points straight down; the heading of
    :func:`predyn.envs.human.contact_areas.level_heading`, in CasADi.
    """
    x, y = rot[0, 0] + rot[1, 1], rot[1, 0] - rot[0, 1]
    norm = ca.sqrt(x * x + y * y + LEVEL_FRAME_EPS)
    c, s = x / norm, y / norm
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def _axis_rotation(axis: NDArray[np.float64], angle: Any) -> Any:
    """Rotation matrix about a unit ``axis`` by a symbolic ``angle`` (Rodrigues)."""
    k = ca.DM(axis)
    kx = ca.skew(k)
    return ca.DM.eye(3) + ca.sin(angle) * kx + (1 - ca.cos(angle)) * (kx @ kx)


@dataclass(frozen=True)
class Link:
    """One degree of freedom and the rigid body it carries (massless if more DOF follow)."""

    parent: int  # index of the parent link, -1 for the world
    pos: NDArray[np.float64]  # (3,) origin in the parent link's frame
    rot: NDArray[np.float64]  # (3, 3) parent <- link, at zero joint value
    axis: NDArray[np.float64]  # (3,) joint axis in the link frame
    prismatic: bool
    mass: float
    com: NDArray[np.float64]  # (3,) in the link frame
    inertia: NDArray[np.float64]  # (3, 3) about the com, link axes
    body: int  # MuJoCo body id whose inertia (if any) this link carries


def base_rotation(pitch_deg: float) -> NDArray[np.float64] | None:
    """The fixed rotation ``R0`` of a base frame pitched by ``pitch_deg`` (``None`` for 0).

    With it the base's Euler angles give ``R_pelvis = Rz(yaw) Ry(pitch) Rx(roll) R0``: a
    body lying on its front (pelvis pitched 90 deg, where the Z-Y-X angles are singular) has
    angles near zero about ``R0 = Ry(90 deg)``.
    """
    if pitch_deg == 0.0:
        return None
    a = np.radians(pitch_deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def links_from_mujoco(
    model: mujoco.MjModel, base: NDArray[np.float64] | None = None
) -> tuple[list[Link], dict[int, int]]:
    """Chain of single-DOF links equivalent to ``model``; and the last link of every body.

    The free joint becomes three prismatic (x, y, z) and three revolute (z, y, x) links; with
    ``base`` (see :func:`base_rotation`) a fixed link of that rotation follows them and
    carries the free body.
    """
    links: list[Link] = []
    last_link: dict[int, int] = {}
    eye = np.eye(3)
    zero = np.zeros(3)
    for body in range(1, model.nbody):
        parent_body = int(model.body_parentid[body])
        parent = last_link.get(parent_body, -1)
        pos, rot = model.body_pos[body].copy(), _quat_to_rot(model.body_quat[body])
        axes: list[tuple[NDArray[np.float64], bool]] = []
        for j in range(model.body_jntadr[body], model.body_jntadr[body] + model.body_jntnum[body]):
            kind = model.jnt_type[j]
            if kind == mujoco.mjtJoint.mjJNT_FREE:
                if parent != -1:
                    raise ValueError("a free joint must belong to a child of the world")
                pos, rot = zero, eye  # the free joint's coordinates are absolute
                axes += [(eye[0], True), (eye[1], True), (eye[2], True)]
                axes += [(eye[2], False), (eye[1], False), (eye[0], False)]
            elif kind == mujoco.mjtJoint.mjJNT_HINGE:
                if np.linalg.norm(model.jnt_pos[j]) > 1e-12:
                    raise ValueError("hinges are expected at their body's origin")
                axes.append((model.jnt_axis[j].copy(), False))
            else:
                raise ValueError(f"joint type {kind} is not supported")
        mass = float(model.body_mass[body])
        com = model.body_ipos[body].copy()
        irot = _quat_to_rot(model.body_iquat[body])
        inertia = irot @ np.diag(model.body_inertia[body]) @ irot.T
        if not axes:  # welded body (the rifle): a fixed link
            links.append(Link(parent, pos, rot, zero, False, mass, com, inertia, body))
            last_link[body] = len(links) - 1
            continue
        free = any(
            model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
            for j in range(
                model.body_jntadr[body], model.body_jntadr[body] + model.body_jntnum[body]
            )
        )
        carrier = free and base is not None  # a fixed link of the base rotation carries it
        for n, (axis, prismatic) in enumerate(axes):
            first, final = n == 0, n == len(axes) - 1 and not carrier
            links.append(
                Link(
                    parent if first else len(links) - 1,
                    pos if first else zero,
                    rot if first else eye,
                    axis,
                    prismatic,
                    mass if final else 0.0,
                    com if final else zero,
                    inertia if final else np.zeros((3, 3)),
                    body,
                )
            )
        if carrier:
            assert base is not None
            links.append(Link(len(links) - 1, zero, base, zero, False, mass, com, inertia, body))
        last_link[body] = len(links) - 1
    return links, last_link


def _has_dof(link: Link) -> bool:
    return bool(np.any(link.axis != 0))


class SymbolicDynamics:
    """Inverse dynamics ``tau(q, qd, qdd, wrenches)`` of a MuJoCo model as a CasADi function."""

    def __init__(
        self,
        model: mujoco.MjModel,
        wrench_bodies: tuple[str, ...] = (),
        base: NDArray[np.float64] | None = None,
    ) -> None:
        self.links, self.last_link = links_from_mujoco(model, base)
        self.dof_links = [i for i, link in enumerate(self.links) if _has_dof(link)]
        self.nv = len(self.dof_links)
        self.wrench_bodies = wrench_bodies
        self.wrench_body_ids = [model.body(name).id for name in wrench_bodies]
        q, qd, qdd = (ca.SX.sym(n, self.nv) for n in ("q", "qd", "qdd"))
        wrenches = ca.SX.sym("wrenches", 6, max(1, len(wrench_bodies)))
        points = ca.SX.sym("points", 3, max(1, len(wrench_bodies)))
        tau, frames = self._rnea(q, qd, qdd, wrenches, points)
        self.inverse_dynamics = ca.Function(
            "inverse_dynamics",
            [q, qd, qdd, wrenches, points],
            [tau],
            ["q", "qd", "qdd", "wrenches", "points"],
            ["tau"],
        )
        """``tau = f(q, qd, qdd, wrenches (6, nw), points (3, nw))``: ``(nv,)``."""
        self._model = model
        self._q = q
        self._frames = frames
        positions = ca.horzcat(*[frames[self.last_link[b]][0] for b in range(1, model.nbody)])
        self.body_positions = ca.Function("body_positions", [q], [positions])
        """World positions of every body origin but the world's, ``(3, nbody - 1)``."""
        total = float(sum(link.mass for link in self.links))
        com = (
            sum(
                (
                    link.mass * (frames[i][0] + frames[i][1] @ ca.DM(link.com))
                    for i, link in enumerate(self.links)
                    if link.mass > 0
                ),
                ca.SX.zeros(3),
            )
            / total
        )
        self.com = ca.Function("com", [q], [com])
        """Whole-body centre of mass in the world, ``(3,)``."""
        self.total_mass = total

    def body_pose(self, q: Any, body: str) -> tuple[Any, Any]:
        """World position ``(3,)`` and rotation ``(3, 3)`` of a body frame, symbolic in ``q``."""
        frame = self.frame_function(body)
        pos, rot = frame(q)
        return pos, rot

    def frame_function(self, body: str) -> ca.Function:
        """``q -> (position (3,), rotation (3, 3))`` of a body frame in the world."""
        i = self.last_link[self._model.body(body).id]
        pos, rot = self._frames[i]
        return ca.Function(f"frame_{body}", [self._q], [pos, rot])

    def site_function(self, site: str) -> ca.Function:
        """``q -> (position (3,), rotation (3, 3))`` of a site in the world."""
        model = self._model
        sid = model.site(site).id
        i = self.last_link[int(model.site_bodyid[sid])]
        pos, rot = self._frames[i]
        site_rot = ca.DM(_quat_to_rot(model.site_quat[sid]))
        return ca.Function(
            f"site_{site}", [self._q], [pos + rot @ ca.DM(model.site_pos[sid]), rot @ site_rot]
        )

    def _site_pose(self, world: list[tuple[Any, Any]], site: str) -> tuple[Any, Any]:
        model = self._model
        sid = model.site(site).id
        pos, rot = world[self.last_link[int(model.site_bodyid[sid])]]
        return pos + rot @ ca.DM(model.site_pos[sid]), rot @ ca.DM(
            _quat_to_rot(model.site_quat[sid])
        )

    def node_function(
        self,
        area_sites: tuple[str, ...],
        sites: tuple[str, ...],
        points: tuple[tuple[str, tuple[float, float, float]], ...] = (),
        level: tuple[bool, ...] = (),
    ) -> ca.Function:
        """Torques, site poses, body points and world wrenches at a time, in one pass.

        ``(q, qd, qdd, local (6, n_areas)) -> (tau (nv,), pos (3, n_sites), rot (9, n_sites),
        points (3, n_points), wrench (6, n_areas))``: ``local`` holds the contact wrench of
        each area site about its origin, in the site's frame, or in its :func:`level_frame`
        where ``level`` says so (one flag per area site; none: all in the site's frame);
        ``rot`` holds each site's world rotation, column-major; ``points`` are ``(body,
        position in the body frame)`` pairs, returned in the world; ``wrench`` is ``local`` in
        the world, about each area site (the frames' one construction: the solver and its
        reference take their world wrenches from here).
        """
        model = self._model
        q, qd, qdd = (ca.SX.sym(n, self.nv) for n in ("q", "qd", "qdd"))
        local = ca.SX.sym("local", 6, max(1, len(area_sites)))
        bodies = [int(model.site_bodyid[model.site(s).id]) for s in area_sites]
        if level and len(level) != len(area_sites):
            raise ValueError(f"{len(level)} level flags for {len(area_sites)} area sites")
        levelled = level or (False,) * len(area_sites)
        poses: dict[str, tuple[Any, Any]] = {}
        applied: list[Any] = []  # the world wrenches, kept for the output

        def external(world: list[tuple[Any, Any]]) -> tuple[Any, Any]:
            for s in (*area_sites, *sites):
                poses[s] = self._site_pose(world, s)
            wrenches, points = [], []
            for slot, s in enumerate(area_sites):
                pos, rot = poses[s]
                rot = level_frame(rot) if levelled[slot] else rot
                wrenches.append(ca.vertcat(rot @ local[:3, slot], rot @ local[3:, slot]))
                points.append(pos)
            if not area_sites:
                return ca.SX.zeros(6, 1), ca.SX.zeros(3, 1)
            applied.append(ca.horzcat(*wrenches))
            return applied[0], ca.horzcat(*points)

        tau, world = self._rnea(q, qd, qdd, None, None, bodies=bodies, external=external)
        pos = ca.horzcat(*[poses[s][0] for s in sites]) if sites else ca.SX.zeros(3, 0)
        rot = ca.horzcat(*[ca.vec(poses[s][1]) for s in sites]) if sites else ca.SX.zeros(9, 0)
        body_points = [world[self.last_link[model.body(b).id]] for b, _ in points]
        world_points = (
            ca.horzcat(
                *[p + r @ ca.DM(at) for (p, r), (_, at) in zip(body_points, points, strict=True)]
            )
            if points
            else ca.SX.zeros(3, 0)
        )
        return ca.Function(
            "node",
            [q, qd, qdd, local],
            [tau, pos, rot, world_points, applied[0] if applied else ca.SX.zeros(6, 1)],
            ["q", "qd", "qdd", "local"],
            ["tau", "pos", "rot", "points", "wrench"],
        )

    def _rnea(
        self,
        q: Any,
        qd: Any,
        qdd: Any,
        wrenches: Any,
        points: Any,
        bodies: list[int] | None = None,
        external: Callable[[list[tuple[Any, Any]]], tuple[Any, Any]] | None = None,
    ) -> tuple[Any, list]:
        """Recursive Newton-Euler with external wrenches on ``bodies``.

        ``bodies`` defaults to the constructor's ``wrench_bodies``. With ``external``, the
        wrenches and their points are computed from the world frames of the forward pass, so a
        site's pose is not built twice.
        """
        links = self.links
        n = len(links)
        dof_of = {link_index: k for k, link_index in enumerate(self.dof_links)}
        rot_rel: list[Any] = [None] * n
        world: list[tuple[Any, Any]] = [None] * n  # type: ignore[list-item]
        omega: list[Any] = [None] * n
        vel: list[Any] = [None] * n
        domega: list[Any] = [None] * n
        acc: list[Any] = [None] * n
        zero3 = ca.SX.zeros(3)
        for i, link in enumerate(links):
            k = dof_of.get(i)
            axis = ca.DM(link.axis)
            rot = ca.DM(link.rot)
            pos = ca.DM(link.pos)
            if k is not None and not link.prismatic:
                rot = rot @ _axis_rotation(link.axis, q[k])
            rot_rel[i] = rot
            if link.parent < 0:
                p_rot, p_pos = ca.DM.eye(3), zero3
                w_p, v_p, dw_p, a_p = zero3, zero3, zero3, ca.DM(-GRAVITY)
            else:
                p_pos, p_rot = world[link.parent]
                w_p, v_p, dw_p, a_p = (
                    omega[link.parent],
                    vel[link.parent],
                    domega[link.parent],
                    acc[link.parent],
                )
            offset = pos
            if k is not None and link.prismatic:
                offset = pos + ca.DM(link.rot @ link.axis) * q[k]
            world[i] = (p_pos + p_rot @ offset, p_rot @ rot)
            rt = rot.T
            w = rt @ w_p
            v = rt @ (v_p + ca.cross(w_p, offset))
            dw = rt @ dw_p
            a = rt @ (a_p + ca.cross(dw_p, offset) + ca.cross(w_p, ca.cross(w_p, offset)))
            if k is not None:
                if link.prismatic:
                    # The slide axis is fixed in the parent: its velocity enters like an offset.
                    s = rt @ ca.DM(link.rot @ link.axis)
                    v = v + s * qd[k]
                    a = a + s * qdd[k] + 2 * ca.cross(w, s * qd[k])
                else:
                    dw = dw + axis * qdd[k] + ca.cross(w, axis * qd[k])
                    w = w + axis * qd[k]
            omega[i], vel[i], domega[i], acc[i] = w, v, dw, a
        force: list[Any] = [None] * n
        torque: list[Any] = [None] * n
        for i, link in enumerate(links):
            c = ca.DM(link.com)
            inertia = ca.DM(link.inertia)
            w, dw, a = omega[i], domega[i], acc[i]
            f = link.mass * (a + ca.cross(dw, c) + ca.cross(w, ca.cross(w, c)))
            t = inertia @ dw + ca.cross(w, inertia @ w) + ca.cross(c, f)
            force[i], torque[i] = f, t
        if external is not None:
            wrenches, points = external(world)
        for slot, body in enumerate(self.wrench_body_ids if bodies is None else bodies):
            i = self.last_link[body]
            origin, rot = world[i]
            f_ext = wrenches[0:3, slot]
            m_ext = wrenches[3:6, slot] + ca.cross(points[:, slot] - origin, f_ext)
            force[i] = force[i] - rot.T @ f_ext
            torque[i] = torque[i] - rot.T @ m_ext
        tau = ca.SX.zeros(self.nv)
        for i in reversed(range(n)):
            link = links[i]
            k = dof_of.get(i)
            if k is not None:
                if link.prismatic:
                    s = rot_rel[i].T @ (ca.DM(link.rot) @ ca.DM(link.axis))
                    tau[k] = ca.dot(s, force[i])
                else:
                    tau[k] = ca.dot(ca.DM(link.axis), torque[i])
            if link.parent >= 0:
                p = link.parent
                rot = rot_rel[i]
                offset = ca.DM(link.pos)
                if k is not None and link.prismatic:
                    offset = offset + ca.DM(link.rot) @ ca.DM(link.axis) * q[k]
                f_in_parent = rot @ force[i]
                force[p] = force[p] + f_in_parent
                torque[p] = torque[p] + rot @ torque[i] + ca.cross(offset, f_in_parent)
        return tau, world


def euler_from_quat(quat_wxyz: NDArray[np.float64]) -> NDArray[np.float64]:
    """Z-Y-X Euler angles ``(yaw, pitch, roll)`` of a unit quaternion ``(w, x, y, z)``."""
    r = _quat_to_rot(quat_wxyz)
    yaw = np.arctan2(r[1, 0], r[0, 0])
    pitch = np.arcsin(-np.clip(r[2, 0], -1.0, 1.0))
    roll = np.arctan2(r[2, 1], r[2, 2])
    return np.array([yaw, pitch, roll])


def euler_rate_matrix(euler: NDArray[np.float64]) -> NDArray[np.float64]:
    """``E`` with ``omega_base = E @ d(yaw, pitch, roll)/dt``, omega in the base frame."""
    _, pitch, roll = euler
    sp, cp, sr, cr = np.sin(pitch), np.cos(pitch), np.sin(roll), np.cos(roll)
    return np.array(
        [
            [-sp, 0.0, 1.0],
            [cp * sr, cr, 0.0],
            [cp * cr, -sr, 0.0],
        ]
    )


def euler_rate_matrix_dot(
    euler: NDArray[np.float64], euler_rate: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Time derivative of :func:`euler_rate_matrix` along ``d(yaw, pitch, roll)/dt``."""
    _, pitch, roll = euler
    sp, cp, sr, cr = np.sin(pitch), np.cos(pitch), np.sin(roll), np.cos(roll)
    d_pitch = np.array([[-cp, 0.0, 0.0], [-sp * sr, 0.0, 0.0], [-sp * cr, 0.0, 0.0]])
    d_roll = np.array([[0.0, 0.0, 0.0], [cp * cr, -sr, 0.0], [-cp * sr, -cr, 0.0]])
    return d_pitch * euler_rate[1] + d_roll * euler_rate[2]


def quat_from_euler(euler: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit quaternion ``(w, x, y, z)`` of Z-Y-X Euler angles."""
    yaw, pitch, roll = euler
    out = np.empty(4)
    qz = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    qy = np.array([np.cos(pitch / 2), 0, np.sin(pitch / 2), 0])
    qx = np.array([np.cos(roll / 2), np.sin(roll / 2), 0, 0])
    tmp = np.empty(4)
    mujoco.mju_mulQuat(tmp, qz, qy)
    mujoco.mju_mulQuat(out, tmp, qx)
    return out


def _quat_of(rot: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.empty(4)
    mujoco.mju_mat2Quat(out, np.ascontiguousarray(rot).ravel())
    return out


def qpos_from_coordinates(
    q: NDArray[np.float64], base: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    """MuJoCo ``qpos`` (quaternion base) from solver coordinates (Euler base, about ``base``)."""
    q = np.asarray(q, dtype=float)
    quat = quat_from_euler(q[3:6])
    if base is not None:
        quat = _quat_of(_quat_to_rot(quat) @ base)
    return np.concatenate([q[:3], quat, q[6:]])


def coordinates_from_qpos(
    qpos: NDArray[np.float64], base: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    """Solver coordinates (Euler base, about ``base``) from MuJoCo ``qpos``."""
    qpos = np.asarray(qpos, dtype=float)
    quat = qpos[3:7]
    if base is not None:
        quat = _quat_of(_quat_to_rot(quat) @ base.T)
    return np.concatenate([qpos[:3], euler_from_quat(quat), qpos[7:]])
