"""The shared base of the task environments: model, stepping, contact work, features, rewards.

A task environment (:mod:`predyn.envs.aim_env`, :mod:`predyn.envs.kneel_env`,
:mod:`predyn.envs.prone_env`) names its :class:`~predyn.envs.tasks.spec.TaskSpec` and rifle
attachment and may add reward terms; everything else is here, so a task reads like physics:
``self.head_height``, ``self.rifle_axis``, ``self.com_position``.

Per control step the base class

1. maps the action in ``[-1, 1]`` to servo targets (or torques) and runs the physics steps
   (``mj_step2`` then ``mj_step1``, so positions, contacts, ``M`` and ``h`` are those of the
   state the policy observes);
2. finds the scheduled contact areas that touch the ground (centre within
   ``contact_height_m``) and builds them as world-frame
   :class:`~predyn.envs.contact.ContactArea` s on horizontal planes through their sites. An
   area on the ground is fixed there (as in the seed's tasks): it is rebuilt only when it has
   slid 1 cm or turned 3 deg, so the solvers' cached problems and bases are reused;
3. computes the realised motion's inverse dynamics with no contact, ``tau_free = M qdd + h``
   (``qdd`` the mean acceleration over the control step), whose floating-base rows give the IGE
   wrench (about the mean area centre, a point on the ground);
4. decides whether a feasible partition exists: first the ZMP test (an upward contact force
   and the ZMP in the support polygon, necessary for horizontal areas, sec. 4.2), then, while
   the areas stay put, the ten stability margins (sec. 10.6.2: a partition exists exactly
   when none is negative), else the wrench-norm QP; when one exists, re-partitions the IGE
   wrench with the dynamic-effort objective (sec. 9.3, 12.2),
   ``tau = tau_free - sum_i J_i^T w_i``, and reports the margins. Without one, the
   least-violating wrenches (or none, when the ZMP test fails) are reported with the
   violation, and every margin is minus the violation;
5. evaluates ``_reward_terms()`` (raw), weights them by ``config.reward.scales`` and sums.

MuJoCo's own contact forces drive the simulation; the re-partitioned wrenches are what the
reward and ``info`` report: the effort the motion costs when the ground pushes back in a way
that satisfies NCM, friction and torsion.

Speed. The contact work of a step is exact and warm-started (see
:mod:`predyn.envs.contact.repartition` and :mod:`predyn.envs.contact.margins`): the margins
come from a pool of LP facets found in earlier steps (the noisy IGE wrench of a policy keeps
returning to them) or a few dual simplex pivots, the QPs from the dual active-set method
started at the last active set, and every answer is certified by its optimality conditions.
An episode still starts cold (``reset`` clears the QPs' caches), so it is a function of its
seed and actions. The default control frequency (100 Hz, five 2 ms physics steps) is the
field's usual for imitation of human motion and is kept: faster control would not lower the
contact work per simulated second, and a longer physics step would change the dynamics.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces, utils
from numpy.typing import NDArray

from predyn.envs import rewards
from predyn.envs.contact import (
    ContactArea,
    clear_cache,
    margin_array,
    repartition,
    shift_wrench,
)
from predyn.envs.env_config import (
    EnvConfig,
    InvalidEnvOption,
    episode_steps,
    make_env_config,
    target_point,
)
from predyn.envs.human.avatar import armor_catalogue
from predyn.envs.human.contact_areas import level_heading
from predyn.envs.human.joints import JOINT_NAMES
from predyn.envs.human.model import HumanModel
from predyn.envs.reference import InvalidReference, Reference, load_reference
from predyn.envs.tasks.spec import TaskSpec

FloatArray = NDArray[np.float64]

GRAVITY_MPS2 = 9.81
N_JOINTS = len(JOINT_NAMES)
END_EFFECTOR_SITES: tuple[str, ...] = (
    "head_top",
    "right_wrist",
    "left_wrist",
    "right_middle",
    "left_middle",
    "right_knee",
    "left_knee",
    "rifle_muzzle",
    "rifle_butt",
)
"""Sites whose positions are observed (pelvis frame) and tracked (world) when imitating."""
GROUND_MU = 0.8
"""Friction coefficient of the ground for the contact areas (the MJCF's ground friction)."""
RENDER_SIZE_PX = (640, 480)
AREA_DRIFT_M = 0.01
"""A touching area is rebuilt when its site has moved this far from where it touched down, m."""
AREA_TURN_COS = math.cos(math.radians(3.0))
"""... or turned by more than 3 deg about the vertical."""
AREA_CONTACT_SLACK_M = 0.02
"""Contacts of other bodies this close to an area's rectangle count as the area's, m."""
ZMP_SLACK_M = 0.005
"""ZMPs this close outside the support polygon are left to the QP to decide, m."""
FORCE_ARROW_M_PER_N = 1e-3
"""Scale of contact-force arrows in recordings, m per N."""


class ContactStep(NamedTuple):
    """The contact analysis of one step: IGE wrench, re-partition and margins."""

    ige_wrench: FloatArray  # (6,) about the CoM, world frame
    com: FloatArray  # (3,)
    scheduled: NDArray[np.bool_]  # (n_areas,) areas the schedule wants down
    touching: NDArray[np.bool_]  # (n_areas,) areas touching the ground
    active: NDArray[np.bool_]  # (n_areas,) areas in the re-partition
    wrenches: FloatArray  # (n_areas, 6) world, about each area's centre
    tau: FloatArray  # (49,) joint torques of the realised motion under NCM
    margins: FloatArray  # (10,) N and N m
    violation: float  # N, 0 when a feasible partition exists
    feasible: bool
    areas: tuple[ContactArea, ...]  # the active areas in the world
    objective: str  # re-partition objective used, or why none was
    about: FloatArray  # (3,) point of the margins and of ige_about
    ige_about: FloatArray  # (6,) IGE wrench about ``about``


_AREA_SHAPE_PROPERTIES = (
    "constraint_matrix",
    "cone_generators",
    "shape_key",
    "gyration_radius",
    "max_vertex_distance",
)
"""Shape-only properties of the task's areas, computed once per environment."""


def _support_polygon(areas: Sequence[ContactArea]) -> tuple[FloatArray, FloatArray]:
    """Outward unit normals and offsets of the edges of the areas' horizontal convex hull.

    Andrew's monotone chain over the areas' corners (x, y); ``normals @ p <= offsets`` inside.
    The areas are horizontal: ``e2 = e3 x e1`` is ``e1`` turned by 90 deg about z.
    """
    pts: list[tuple[float, float]] = []  # corners (x, y), in floats: a few dozen points
    for area in areas:
        cx, cy = area.center[:2].tolist()
        ux, uy = area.e1[:2].tolist()
        for vx, vy in area.vertices.tolist():
            pts.append((cx + vx * ux - vy * uy, cy + vx * uy + vy * ux))
    pts.sort()

    def half(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        chain: list[tuple[float, float]] = []
        for p in seq:
            while len(chain) >= 2:
                (ax, ay), (bx, by) = chain[-2], chain[-1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) > 1e-12:
                    break
                chain.pop()
            chain.append(p)
        return chain

    hull = half(pts)[:-1] + half(pts[::-1])[:-1]  # counter-clockwise
    normals: list[tuple[float, float]] = []
    offsets: list[float] = []
    for (ax, ay), (bx, by) in zip(hull, hull[1:] + hull[:1], strict=True):
        nx, ny = by - ay, ax - bx  # the edge turned clockwise: outward
        scale = 1.0 / math.hypot(nx, ny)
        nx, ny = nx * scale, ny * scale
        normals.append((nx, ny))
        offsets.append(nx * ax + ny * ay)
    return np.array(normals), np.array(offsets)


class PredynEnv(gym.Env[FloatArray, NDArray[np.float32]], utils.EzPickle):
    """Base class of the predyn task environments (see a task's class for the user manual)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array", "human"]}  # noqa: RUF012
    task: ClassVar[TaskSpec]
    """The task: duration, contact schedule, aiming and default target."""
    attachment: ClassVar[int] = 1
    """Rifle attachment type of seed table 6.8."""

    def __init__(self, render_mode: str | None = None, **options: Any) -> None:
        utils.EzPickle.__init__(self, render_mode, **options)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InvalidEnvOption(
                f"render_mode: {render_mode!r} is not allowed; use one of "
                f"{self.metadata['render_modes']} or None"
            )
        self.config: EnvConfig = make_env_config(self.task, self.attachment, **options)
        self.render_mode = render_mode
        self.metadata = {
            **self.metadata,
            "render_fps": int(round(self.config.control_frequency_hz)),
        }
        self.human = HumanModel(self.config.avatar, self.config.rifle)
        self.model = self.human.mj_model
        self.model.dof_armature[6:] = self.config.armature_kgm2
        self.data = mujoco.MjData(self.model)
        self._setup_indices()
        self._setup_actuation()
        self.reference: Reference | None = None
        if self.config.reference is not None:
            self._load_reference(self.config.reference)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.model.nu,), dtype=np.float32)
        self.observation_structure = self._observation_structure()
        size = sum(self.observation_structure.values())
        self._obs_size = size
        self._obs_slices = self.observation_slices
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float64)
        self.target = np.asarray(self._default_target(), dtype=float)
        self.time_s = 0.0
        self._phase_time = math.nan  # the time of _phase_now (NaN: none yet)
        self._phase_now = 0
        self._step_aim_error_rad = math.nan  # aim error after the last step (reward and info)
        self.step_count = 0
        self.contact_seconds = 0.0
        self.step_seconds = 0.0
        self._renderer: Any = None
        self._viewer: Any = None
        self._episode: list[dict[str, Any]] = []
        self._episode_index = 0
        self._last_contact: ContactStep | None = None
        self._what_if_data: mujoco.MjData | None = None  # the physics of what_if, made on use
        # Areas on the ground by index, with their centre and heading as floats.
        self._fixed_areas: dict[int, tuple[ContactArea, tuple[float, ...]]] = {}
        # The active areas of the last step, and what is derived from them alone (the point
        # of the margins, the support polygon): recomputed only when an area changes. The
        # tuple holds the areas, so their identities cannot be reused by new objects.
        self._active_areas: tuple[ContactArea, ...] = ()
        self._margin_about = np.zeros(3)
        self._hull: list[tuple[float, float, float]] = []  # support polygon's edges
        self._area_spread_m = 0.0
        self._areas_changed = True
        self._avatar_obs = self._avatar_features()

    # ----------------------------------------------------------------------------- setup
    def _setup_indices(self) -> None:
        m = self.model

        def site(name: str) -> int:
            sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
            if sid < 0:
                raise KeyError(f"the model has no site {name!r}")
            return sid

        self.pelvis = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "pelvis")
        self.area_names: tuple[str, ...] = self.task.all_areas()
        self.area_sites = np.array([site(f"{a}_area") for a in self.area_names])
        self.area_bodies = m.site_bodyid[self.area_sites]
        self._area_body = [int(b) for b in self.area_bodies]
        self.area_sizes = [tuple(2.0 * m.site_size[s, :2]) for s in self.area_sites]
        # Half sizes of the areas' rectangles widened by the slack (forbidden_contact).
        self._area_reach = m.site_size[self.area_sites, :2] + AREA_CONTACT_SLACK_M
        # Each area's shape at the origin: touching areas are placed copies of it, which share
        # its constraint rows, rays and shape key (computed here once).
        self._area_shapes = [
            ContactArea.rectangle(
                (0.0, 0.0, 0.0), size, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), GROUND_MU, name=name
            )
            for size, name in zip(self.area_sizes, self.area_names, strict=True)
        ]
        for shape in self._area_shapes:
            for name in _AREA_SHAPE_PROPERTIES:
                getattr(shape, name)
        self.ee_sites = np.array([site(s) for s in END_EFFECTOR_SITES])
        self.eye_site, self.rear_site, self.front_site = (
            site("cyclopean_eye"),
            site("rifle_rear_sight"),
            site("rifle_front_sight"),
        )
        self.head_site = site("head_top")
        ground = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
        self.ground_geom = ground
        allowed_bodies = set(self.area_bodies.tolist())
        self.allowed_geom = np.array(
            [m.geom_bodyid[g] in allowed_bodies or g == ground for g in range(m.ngeom)]
        )
        self.joint_lower = m.jnt_range[1:, 0].copy()
        self.joint_upper = m.jnt_range[1:, 1].copy()
        self.body_weight_n = float(mujoco.mj_getTotalmass(m)) * GRAVITY_MPS2
        self._phase_index = {p: i for i, p in enumerate(self.task.phases)}
        self._phase_areas = [
            np.array([a in p.areas for a in self.area_names]) for p in self.task.phases
        ]
        """Which of ``area_names`` each phase of the schedule puts on the ground."""
        self._qacc = np.zeros(m.nv)
        self._com_jac = np.zeros((3, m.nv))
        self._bad_qacc = int(mujoco.mjtWarning.mjWARN_BADQACC)
        self._tau_free = np.zeros(m.nv)

    def _setup_actuation(self) -> None:
        m, cfg = self.model, self.config
        self.torque_lower = m.actuator_ctrlrange[:, 0].copy()
        self.torque_upper = m.actuator_ctrlrange[:, 1].copy()
        joints = m.actuator_trnid[:, 0]
        self.target_lower = m.jnt_range[joints, 0].copy()
        self.target_upper = m.jnt_range[joints, 1].copy()
        if cfg.actuation == "pd":
            kp = np.maximum(-self.torque_lower, self.torque_upper) / cfg.pd_saturation_rad
            m.actuator_gaintype[:] = mujoco.mjtGain.mjGAIN_FIXED
            m.actuator_biastype[:] = mujoco.mjtBias.mjBIAS_AFFINE
            m.actuator_gainprm[:, 0] = kp
            m.actuator_biasprm[:, 0] = 0.0
            m.actuator_biasprm[:, 1] = -kp
            m.actuator_biasprm[:, 2] = -kp * cfg.pd_damping_s
            m.actuator_forcerange[:, 0] = self.torque_lower
            m.actuator_forcerange[:, 1] = self.torque_upper
            m.actuator_forcelimited[:] = 1
            m.actuator_ctrlrange[:, 0] = self.target_lower
            m.actuator_ctrlrange[:, 1] = self.target_upper

    def ctrl_from_action(self, action: NDArray[np.float32]) -> FloatArray:
        """The actuators' ``ctrl`` of actions in ``[-1, 1]`` (any leading shape).

        With the PD servos a servo target over the joint's range, rad; with torque actuation a
        share of the joint's torque limit on the action's side, N m.
        """
        a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        if self.config.actuation == "pd":
            return self.target_lower + 0.5 * (a + 1.0) * (self.target_upper - self.target_lower)
        return np.where(a >= 0.0, a * self.torque_upper, -a * self.torque_lower)

    def action_from_ctrl(self, ctrl: FloatArray) -> NDArray[np.float32]:
        """The actions, clipped to ``[-1, 1]``, whose ``ctrl`` is ``ctrl``.

        The inverse of :meth:`ctrl_from_action`.
        """
        c = np.asarray(ctrl, dtype=float)
        if self.config.actuation == "pd":
            a = 2.0 * (c - self.target_lower) / (self.target_upper - self.target_lower) - 1.0
        else:
            a = np.where(c >= 0.0, c / self.torque_upper, -c / self.torque_lower)
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def _default_target(self) -> tuple[float, float, float]:
        if self.reference is not None:
            t = self.reference.target
            return (float(t[0]), float(t[1]), float(t[2]))
        return self.task.default_target

    # ------------------------------------------------------------------------- reference
    def _load_reference(self, path: str) -> None:
        try:
            ref = load_reference(path)
        except InvalidReference as err:
            raise InvalidEnvOption(f"reference: {err}") from None
        if ref.qpos.shape[1] != self.model.nq:
            raise InvalidEnvOption(
                f"reference: {path} has nq = {ref.qpos.shape[1]}, the model has {self.model.nq}"
            )
        if ref.task != self.task.name:
            raise InvalidEnvOption(
                f"reference: {path} is a {ref.task!r} motion; "
                f"this environment is {self.task.name!r}"
            )
        self.reference = ref
        dt = self.config.control_dt
        n = (
            int(round((self.task.duration_s + self.config.hold_s) / dt))
            + 2
            + max(self.config.reference_horizons)
        )
        times = np.arange(n) * dt
        qpos = np.empty((n, self.model.nq))
        for j in range(self.model.nq):
            qpos[:, j] = np.interp(times, ref.times, ref.qpos[:, j])
        qpos[:, 3:7] /= np.linalg.norm(qpos[:, 3:7], axis=1, keepdims=True)
        qvel = np.empty((n, self.model.nv))
        for j in range(self.model.nv):
            qvel[:, j] = np.interp(times, ref.times, ref.qvel[:, j])
        scratch = mujoco.MjData(self.model)
        ee = np.empty((n, len(self.ee_sites), 3))
        com = np.empty((n, 3))
        for i in range(n):
            scratch.qpos[:] = qpos[i]
            mujoco.mj_kinematics(self.model, scratch)
            mujoco.mj_comPos(self.model, scratch)
            ee[i] = scratch.site_xpos[self.ee_sites]
            com[i] = scratch.subtree_com[self.pelvis]
        self._ref_qpos, self._ref_qvel, self._ref_ee, self._ref_com = qpos, qvel, ee, com

    def reference_track(self) -> tuple[FloatArray, FloatArray]:
        """The reference at each control step (the last past its end), as tracked.

        ``qpos`` ``(steps, nq)`` and the end-effector sites' positions ``(steps, sites, 3)``,
        m: what :meth:`tracking_errors` measures the state against.
        """
        if self.reference is None:
            raise ValueError("the environment has no reference to track")
        return self._ref_qpos, self._ref_ee

    def _reference_features(self, step: int) -> dict[str, FloatArray]:
        i = min(step, len(self._ref_qpos) - 1)
        return {
            "joint_angles": self._ref_qpos[i, 7:],
            "root_quat": self._ref_qpos[i, 3:7],
            "joint_velocities": self._ref_qvel[i, 6:],
            "end_effectors": self._ref_ee[i],
            "com": self._ref_com[i],
        }

    @property
    def episode_steps(self) -> int:
        """Control steps in an episode: the task's duration and the hold (``hold_s``)."""
        return episode_steps(self.task, self.config.control_frequency_hz, self.config.hold_s)

    # -------------------------------------------------------------------------- features
    @property
    def root_position(self) -> FloatArray:
        """Pelvis origin, world, m."""
        return self.data.qpos[:3]

    @property
    def root_rotation(self) -> FloatArray:
        """Pelvis orientation, world from pelvis frame, (3, 3)."""
        return self.data.xmat[self.pelvis].reshape(3, 3)

    @property
    def head_height(self) -> float:
        """Height of the top of the head above the ground, m."""
        return float(self.data.site_xpos[self.head_site, 2])

    @property
    def com_position(self) -> FloatArray:
        """Centre of mass of the avatar and rifle, world, m."""
        return self.data.subtree_com[self.pelvis]

    @property
    def com_velocity(self) -> FloatArray:
        """Velocity of the centre of mass, world, m/s."""
        jac = self._com_jac
        mujoco.mj_jacSubtreeCom(self.model, self.data, jac, self.pelvis)
        return jac @ self.data.qvel

    @property
    def rifle_axis(self) -> FloatArray:
        """Unit vector along the sight line, rear to front sight, world."""
        v = self.data.site_xpos[self.front_site] - self.data.site_xpos[self.rear_site]
        return v / np.linalg.norm(v)

    def sight_features(self) -> FloatArray:
        """The target's direction in the rifle's sight frame, from the rear sight and the eye, (4,).

        The frame: ``x`` along the sight line (rear to front sight), ``y`` horizontal to its
        left, ``z = x cross y``. The entries are the ``y`` and ``z`` components of the unit
        vector from the rear sight to the target, then of the one from the eye: each pair's norm
        is the sine of that line's angle off the sight line (0 on target).
        """
        x = self.data.site_xpos
        rear, front = x[self.rear_site], x[self.front_site]
        sx, sy, sz = (front - rear).tolist()
        n = math.sqrt(sx * sx + sy * sy + sz * sz)
        sx, sy, sz = sx / n, sy / n, sz / n
        h = math.sqrt(sx * sx + sy * sy)
        yx, yy = (-sy / h, sx / h) if h > 1e-9 else (0.0, 1.0)  # (0, 0, 1) x s, normalised
        zx, zy, zz = -sz * yy, sz * yx, sx * yy - sy * yx  # s x y
        out = []
        for origin in (rear, x[self.eye_site]):
            tx, ty, tz = (self.target - origin).tolist()
            n = math.sqrt(tx * tx + ty * ty + tz * tz)
            out += [(tx * yx + ty * yy) / n, (tx * zx + ty * zy + tz * zz) / n]
        return np.array(out)

    @property
    def aim_error_rad(self) -> float:
        """Angle of the sight line off the target (see :func:`rewards.aim_error`), rad."""
        x = self.data.site_xpos
        return rewards.aim_error(
            x[self.eye_site], x[self.rear_site], x[self.front_site], self.target
        )

    @property
    def task_share(self) -> float:
        """Time as a share of the task's duration (above 1 while holding the end posture)."""
        return self.time_s / self.task.duration_s

    @property
    def phase(self) -> int:
        """Index of the contact phase now (the last one after the task's duration)."""
        if self._phase_time != self.time_s:  # computed once per step
            share = min(self.task_share, 1.0)
            self._phase_now = len(self.task.phases) - 1
            for i, p in enumerate(self.task.phases):
                if p.start <= share < p.end:
                    self._phase_now = i
                    break
            self._phase_time = self.time_s
        return self._phase_now

    @property
    def scheduled_areas(self) -> NDArray[np.bool_]:
        """Which of ``area_names`` the schedule puts on the ground now."""
        return self._phase_areas[self.phase].copy()

    @property
    def area_heights(self) -> FloatArray:
        """Height of every task area's centre above the ground, m."""
        return self.data.site_xpos[self.area_sites, 2]

    @property
    def touching_areas(self) -> NDArray[np.bool_]:
        """Which task areas are on the ground (centre within ``contact_height_m``)."""
        return self.data.site_xpos[self.area_sites, 2] <= self.config.contact_height_m

    def forbidden_contact(self) -> bool:
        """Whether a body part that may not touch the ground does.

        The bodies of the task's areas may touch it anywhere. A contact of another body is
        allowed where it lies on one of the task's areas (its rectangle, within
        :data:`AREA_CONTACT_SLACK_M`): deep in the ground, or tilted, a kneeling knee may touch
        with the end of the thigh beside the shank, and both are the knee.
        """
        d = self.data
        ncon = d.ncon
        if ncon == 0:
            return False
        allowed = np.all(self.allowed_geom[d.contact.geom[:ncon]], axis=1)
        if allowed.all():
            return False
        points = d.contact.pos[:ncon][~allowed]  # (k, 3) world
        frames = d.site_xmat[self.area_sites].reshape(-1, 3, 3)  # (n, 3, 3) world from area
        offsets = points[:, None, :] - d.site_xpos[self.area_sites][None]  # (k, n, 3)
        local = np.abs(np.einsum("nji,knj->kni", frames, offsets))  # |R^T (p - c)|
        on_area = np.all(local[:, :, :2] <= self._area_reach, axis=2)
        on_area &= local[:, :, 2] <= AREA_CONTACT_SLACK_M
        return not bool(on_area.any(axis=1).all())

    def _to_local(self, v: FloatArray) -> FloatArray:
        return v @ self.root_rotation

    def _simulation_features(self) -> dict[str, FloatArray]:
        return {
            "joint_angles": self.data.qpos[7:],
            "root_quat": self.data.qpos[3:7],
            "joint_velocities": self.data.qvel[6:],
            "end_effectors": self.data.site_xpos[self.ee_sites],
            "com": self.com_position,
        }

    # ----------------------------------------------------------------------- observation
    def _observation_structure(self) -> dict[str, int]:
        m = self.model
        structure = {
            "root_height": 1,
            "gravity": 3,
            "root_linear_velocity": 3,
            "root_angular_velocity": 3,
            "joint_angles": m.nq - 7,
            "joint_velocities": m.nv - 6,
            "end_effectors": 3 * len(self.ee_sites),
            "com": 3,
            "com_velocity": 3,
            "area_heights": len(self.area_names),
            "task_share": 1,
            "phase": len(self.task.phases),
            "scheduled_areas": len(self.area_names),
            "target": 3,
        }
        if self.config.sight_observation:
            structure["sight"] = 4
        if self.reference is not None:
            structure["reference"] = (m.nq - 7 + 9) * len(self.config.reference_horizons)
        structure["avatar"] = 5 + len(armor_catalogue())
        return structure

    @property
    def observation_slices(self) -> dict[str, slice]:
        """Slice of the observation vector of every entry of ``observation_structure``."""
        out, start = {}, 0
        for name, size in self.observation_structure.items():
            out[name] = slice(start, start + size)
            start += size
        return out

    def _avatar_features(self) -> FloatArray:
        a = self.config.avatar
        armor = [float(p in a.armor) for p in armor_catalogue()]
        return np.array(
            [
                a.stature_m,
                a.mass_kg / 100.0,
                float(a.sex == "female"),
                a.backpack_kg / 100.0,
                self.config.rifle.stock_length,
                *armor,
            ]
        )

    def _reference_observation(self) -> FloatArray:
        rot = self.root_rotation
        root = self.root_position
        parts = []
        for h in self.config.reference_horizons:
            i = min(self.step_count + h, len(self._ref_qpos) - 1)
            q = self._ref_qpos[i]
            ref_rot = np.empty(9)
            mujoco.mju_quat2Mat(ref_rot, q[3:7])
            relative = rot.T @ ref_rot.reshape(3, 3)
            parts += [q[7:], (q[:3] - root) @ rot, relative[:, :2].T.ravel()]
        return np.concatenate(parts)

    def _get_obs(self) -> FloatArray:
        d = self.data
        rot = self.root_rotation
        root = self.root_position
        obs = np.empty(self._obs_size)
        sl = self._obs_slices
        obs[sl["root_height"]] = root[2]
        obs[sl["gravity"]] = rot[2]
        obs[sl["gravity"]] *= -1.0  # world down (0, 0, -1) in the pelvis frame
        np.matmul(d.qvel[:3], rot, out=obs[sl["root_linear_velocity"]])
        obs[sl["root_angular_velocity"]] = d.qvel[3:6]
        obs[sl["joint_angles"]] = d.qpos[7:]
        obs[sl["joint_velocities"]] = d.qvel[6:]
        ee = obs[sl["end_effectors"]].reshape(-1, 3)
        np.matmul(d.site_xpos[self.ee_sites] - root, rot, out=ee)
        np.matmul(self.com_position - root, rot, out=obs[sl["com"]])
        np.matmul(self.com_velocity, rot, out=obs[sl["com_velocity"]])
        obs[sl["area_heights"]] = self.area_heights
        obs[sl["task_share"]] = self.task_share
        phase = obs[sl["phase"]]
        phase[:] = 0.0
        phase[self.phase] = 1.0
        obs[sl["scheduled_areas"]] = self.scheduled_areas
        np.matmul(self.target - d.site_xpos[self.eye_site], rot, out=obs[sl["target"]])
        if self.config.sight_observation:
            obs[sl["sight"]] = self.sight_features()
        if self.reference is not None:
            obs[sl["reference"]] = self._reference_observation()
        obs[sl["avatar"]] = self._avatar_obs
        return obs

    # --------------------------------------------------------------------- contact work
    def _contact_areas(self, active: NDArray[np.bool_]) -> tuple[ContactArea, ...]:
        """Touching areas as rectangles on horizontal planes through their sites (world).

        An area on the ground is fixed there (seed tables 4.1-4.3): it is built from its site
        at touchdown and kept while its site stays within :data:`AREA_DRIFT_M` and
        :data:`AREA_TURN_COS` of that pose, so the contact solvers see the same areas from
        step to step (and reuse their factorisations and optimal bases). A new area is the
        task's rectangle placed at the site (:meth:`ContactArea.placed`).
        """
        d = self.data
        kept: dict[int, tuple[ContactArea, tuple[float, ...]]] = {}
        changed = False
        on = np.flatnonzero(active)
        sites = self.area_sites[on]
        frames = d.site_xmat[sites].tolist()  # row-major 3 x 3: frame[:, 0] is (0, 3, 6)
        positions = d.site_xpos[sites].tolist()
        for i, frame, (cx, cy, cz) in zip(on.tolist(), frames, positions, strict=True):
            # The solver's frame of the area's wrench (optim.dynamics.level_frame).
            ax, ay = level_heading(frame[0], frame[1], frame[3], frame[4])
            fixed = self._fixed_areas.get(i)
            if fixed is not None:
                ox, oy, oz, e1x, e1y = fixed[1]  # the area's centre and heading, as floats
                moved = (ox - cx) ** 2 + (oy - cy) ** 2 + (oz - cz) ** 2 > AREA_DRIFT_M**2
                if moved or e1x * ax + e1y * ay < AREA_TURN_COS:
                    fixed = None
            if fixed is None:
                area = self._area_shapes[i].placed((cx, cy, cz), (ax, ay, 0.0), (0.0, 0.0, 1.0))
                e1 = area.e1.tolist()
                fixed = (area, (*area.center.tolist(), e1[0], e1[1]))
                changed = True
            kept[i] = fixed
        changed = changed or kept.keys() != self._fixed_areas.keys()
        self._fixed_areas = kept
        self._areas_changed = changed
        if self._areas_changed:
            areas = tuple(fixed[0] for fixed in kept.values())
            self._active_areas = areas
            centers = [a.center.tolist() for a in areas]
            n = len(centers)
            self._margin_about = np.array([sum(c[j] for c in centers) / n for j in range(3)])
            normals, offsets = _support_polygon(areas)
            edges = zip(normals.tolist(), offsets.tolist(), strict=True)
            self._hull = [(nx, ny, offset) for (nx, ny), offset in edges]
            heights = [c[2] for c in centers]
            self._area_spread_m = max(heights) - min(heights)
        # The same tuple while nothing changed: the contact solvers' caches see it at once.
        return self._active_areas

    def _support_excess(
        self, areas: tuple[ContactArea, ...], ige_about: FloatArray, about: FloatArray
    ) -> float:
        """How far the ZMP of the needed contact wrench lies outside the support polygon, m.

        For coplanar horizontal areas a feasible partition needs an upward contact force and
        the ZMP inside the convex hull of the areas (sec. 4.2, theorem 4.1); areas at heights
        ``dz`` apart widen that by ``mu dz`` (friction forces' moments). This check costs
        microseconds, where OSQP may take thousands of iterations to
        prove infeasibility. ``inf`` when the ground would have to pull, 0 when inside (or
        within :data:`ZMP_SLACK_M`, left to the QP).
        """
        _, _, fz, mx, my, _ = ige_about.tolist()
        fz = -fz
        if fz <= 0.0:
            return math.inf
        px, py, _ = about.tolist()
        zx = px + my / fz
        zy = py - mx / fz
        # The edges' outward normals and offsets of these areas (set by _contact_areas).
        outside = max(nx * zx + ny * zy - offset for nx, ny, offset in self._hull)
        # Areas at different heights: friction forces there move the ZMP by up to mu dz.
        slack = ZMP_SLACK_M + GROUND_MU * self._area_spread_m
        return outside if outside > slack else 0.0

    def _unsupported(
        self,
        ige: FloatArray,
        com: FloatArray,
        scheduled: NDArray[np.bool_],
        touching: NDArray[np.bool_],
        active: NDArray[np.bool_],
        areas: tuple[ContactArea, ...],
        about: FloatArray,
        ige_about: FloatArray,
        excess: float,
    ) -> ContactStep:
        """Contact result when the ZMP test proves that no feasible partition exists."""
        fz = -ige_about[2]
        if math.isinf(excess):
            violation = float(np.linalg.norm(ige_about[:3]))
        else:
            violation = fz * excess / self.config.avatar.stature_m
        return ContactStep(
            ige_wrench=ige,
            com=com,
            scheduled=scheduled,
            touching=touching,
            active=active,
            wrenches=np.zeros((len(self.area_names), 6)),
            tau=self._tau_free[6:].copy(),
            margins=np.full(10, -violation),
            violation=violation,
            feasible=False,
            areas=areas,
            objective="zmp_outside",
            about=about,
            ige_about=ige_about,
        )

    def _contact_analysis(self, qvel_before: FloatArray) -> ContactStep:
        """Re-partition the IGE wrench of the realised step among the touching areas."""
        m, d = self.model, self.data
        np.subtract(d.qvel, qvel_before, out=self._qacc)
        self._qacc /= self.config.control_dt
        mujoco.mj_mulM(m, d, self._tau_free, self._qacc)
        self._tau_free += d.qfrc_bias
        tau_free = self._tau_free
        com = self.com_position.copy()
        # The IGE wrench about the CoM, world: minus the net contact wrench needed, whose force
        # is tau_free[:3] and moment tau_free[3:6] (pelvis frame) at the pelvis origin.
        needed = np.concatenate((tau_free[:3], self.root_rotation @ tau_free[3:6]))
        ige = -shift_wrench(needed, self.root_position, com)
        scheduled = self.scheduled_areas
        touching = self.touching_areas
        active = scheduled & touching
        wrenches = np.zeros((len(self.area_names), 6))
        areas: tuple[ContactArea, ...] = ()
        about = com
        ige_about = ige
        objective = "none"
        if not active.any():
            tau = tau_free[6:].copy()
            margins = np.full(10, -np.inf)
            violation = float(np.linalg.norm(tau_free[:3]))
            feasible = False
        else:
            areas = self._contact_areas(active)
            # Margins about a ground point (the mean area centre): moment margins do not
            # depend on it, and a force perturbation acting on the ground measures slipping.
            about = self._margin_about
            ige_about = shift_wrench(ige, com, about)
            excess = self._support_excess(areas, ige_about, about)
            if excess > 0.0:
                return self._unsupported(
                    ige, com, scheduled, touching, active, areas, about, ige_about, excess
                )
            full = np.empty((len(areas), 6, m.nv))  # world Jacobians at the area centres
            for k, i in enumerate(np.flatnonzero(active).tolist()):
                mujoco.mj_jac(m, d, full[k, :3], full[k, 3:], areas[k].center, self._area_body[i])
            jac = full[:, :, 6:]  # (n, 6, 49) actuated columns
            # Whether a feasible partition exists is decided by the margin LPs (exactly: every
            # margin >= 0) while the areas stay put, their facets being cached, else by the
            # wrench-norm QP (well conditioned, solved by its cached active set while the areas
            # stay put). The effort QP is solved when a feasible partition exists. Near the
            # edge of the feasible set it can end with a balance residual above the
            # feasibility tolerance: the wrench-norm partition (feasible, its effort an upper
            # bound) or its least-violating one is kept then.
            lp_margins: FloatArray | None = None
            result = None
            if not self._areas_changed:
                lp_margins = margin_array(ige_about, about, areas)
                if lp_margins.min() >= 0.0:  # False with a NaN (no feasible value of a component)
                    effort = repartition(
                        ige_about, about, areas, tau_free=tau_free[6:], jacobians=jac
                    )
                    if effort.feasible:
                        result, objective = effort, "effort"
            if result is None:
                result = repartition(ige_about, about, areas, "wrench_norm")
                objective = "wrench_norm"
                if result.feasible and (lp_margins is None or not lp_margins.min() >= 0.0):
                    effort = repartition(
                        ige_about, about, areas, tau_free=tau_free[6:], jacobians=jac
                    )
                    if effort.feasible:
                        result, objective = effort, "effort"
            wrenches[active] = result.wrenches
            # tau = tau_free - sum_i J_i^T w_i
            tau = tau_free[6:] - result.wrenches.ravel() @ jac.reshape(-1, N_JOINTS)
            if result.feasible:
                margins = (
                    margin_array(ige_about, about, areas) if lp_margins is None else lp_margins
                )
                margins[np.isnan(margins)] = -np.inf  # no value of that component is feasible
            else:
                # No feasible partition: every margin is minus the distance to feasibility.
                margins = np.full(10, -result.violation)
            violation = result.violation
            feasible = result.feasible
        return ContactStep(
            ige_wrench=ige,
            com=com,
            scheduled=scheduled,
            touching=touching,
            active=active,
            wrenches=wrenches,
            tau=tau,
            margins=margins,
            violation=violation,
            feasible=feasible,
            areas=areas,
            objective=objective,
            about=about,
            ige_about=ige_about,
        )

    # ----------------------------------------------------------------------------- reward
    def _reward_terms(self) -> dict[str, float]:
        """Raw, unweighted reward terms of this step (see the class docstring)."""
        c = self._last_contact
        assert c is not None  # set by step() before the rewards
        cfg = self.config.reward
        terms: dict[str, float] = {}
        if self.reference is not None:
            sim = self._simulation_features()
            ref = self._reference_features(self.step_count)
            terms["pose"] = rewards.pose_reward(sim, ref, cfg.pose_k)
            terms["velocity"] = rewards.velocity_reward(sim, ref, cfg.velocity_k)
            terms["end_effector"] = rewards.end_effector_reward(sim, ref, cfg.end_effector_k)
            terms["com"] = rewards.com_reward(sim, ref, cfg.com_k)
        if self.task.aim:
            terms["aim"] = rewards.exp_kernel(self._step_aim_error_rad, cfg.aim_k)
            terms["aim_fine"] = rewards.exp_kernel(self._step_aim_error_rad, cfg.aim_fine_k)
        terms["contacts"] = rewards.contact_share(c.scheduled, c.touching)
        terms["effort"] = rewards.dynamic_effort(c.tau)
        terms["discomfort"] = rewards.joint_discomfort(
            self.data.qpos[7:], self.joint_lower, self.joint_upper, cfg.discomfort_k
        )
        tipping, slipping = rewards.normalised_margins(
            c.margins, self.body_weight_n, self.config.avatar.stature_m, cfg.margin_clip
        )
        terms["tipping_margin"] = tipping
        terms["slipping_margin"] = slipping
        terms["ncm_violation"] = c.violation / self.body_weight_n
        terms["alive"] = 1.0
        return terms

    def _weighted(self, terms: Mapping[str, float]) -> dict[str, float]:
        scales = self.config.reward.scales
        return {name: scales[name] * value for name, value in terms.items()}

    def tracking_errors(self) -> dict[str, float]:
        """Distances of the root and the end-effector sites from the reference now, m.

        Tracking is lost when one exceeds ``tracking_limit_m``; empty without a reference.
        """
        if self.reference is None:
            return {}
        i = min(self.step_count, len(self._ref_qpos) - 1)
        err = np.linalg.norm(self.data.site_xpos[self.ee_sites] - self._ref_ee[i], axis=1)
        root_err = np.linalg.norm(self.root_position - self._ref_qpos[i, :3])
        points = zip(END_EFFECTOR_SITES, err.tolist(), strict=True)
        return {"root": float(root_err), **dict(points)}

    def tracking_lost(self) -> bool:
        """Whether a tracked point is further than ``tracking_limit_m`` from the reference."""
        errors = self.tracking_errors()
        return bool(errors) and max(errors.values()) > self.config.tracking_limit_m

    # ------------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[FloatArray, dict[str, Any]]:
        """Start an episode; ``options`` may hold ``target`` (x, y, z) for this episode."""
        super().reset(seed=seed)
        self._write_recording()
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        start = 0
        if self.reference is not None:
            if self.config.reference_init != "first":
                span = self.task.duration_s
                if self.config.reference_init == "random_with_hold":
                    span += self.config.hold_s
                start = int(self.np_random.integers(0, int(round(span / self.config.control_dt))))
            d.qpos[:] = self._ref_qpos[start]
            d.qvel[:] = self._ref_qvel[start]
        else:
            d.qpos[:] = self.initial_qpos()
        noise = self.config.reset_noise_rad
        d.qpos[7:] += self.np_random.uniform(-noise, noise, size=m.nq - 7)
        d.qpos[7:] = np.clip(d.qpos[7:], self.joint_lower, self.joint_upper)
        d.qvel[6:] += self.np_random.uniform(-noise, noise, size=m.nv - 6)
        if options and "target" in options:
            self.target = np.asarray(target_point("options['target']", options["target"]))
        elif self.config.target is not None:
            self.target = self.config.target.sample(self.np_random)
        else:
            self.target = np.asarray(self._default_target(), dtype=float)
        self.time_s = start * self.config.control_dt
        self.step_count = start
        mujoco.mj_forward(m, d)
        self._warnings = int(d.warning[self._bad_qacc].number)
        self._episode = []
        self._fixed_areas = {}
        # The re-partition QPs are warm-started from the last solve in the process; starting
        # every episode cold makes an episode a function of its seed and actions alone.
        clear_cache()
        self._record_frame(None)
        return self._get_obs(), {"target": self.target.copy()}

    def initial_qpos(self) -> FloatArray:
        """Start posture without a reference (the task's; standing by default)."""
        return self.human.standing_qpos()

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[FloatArray, float, bool, bool, dict[str, Any]]:
        """One control step: physics, contact re-partition and margins, reward, termination."""
        start = time.perf_counter()
        d = self.data
        qvel_before = d.qvel.copy()
        self.advance(action)
        warnings = int(d.warning[self._bad_qacc].number)
        unstable = warnings > self._warnings
        contact_start = time.perf_counter()
        if unstable:
            self._warnings = warnings
            self._last_contact = self._empty_contact()
        else:
            self._last_contact = self._contact_analysis(qvel_before)
        self.contact_seconds += time.perf_counter() - contact_start
        self._step_aim_error_rad = self.aim_error_rad
        terms = self._reward_terms()
        weighted = self._weighted(terms)
        reward = float(sum(weighted.values()))
        forbidden = self.forbidden_contact()
        lost = self.tracking_lost()
        terminated = bool(unstable or forbidden or lost)
        c = self._last_contact
        info: dict[str, Any] = {f"reward_{k}": v for k, v in weighted.items()}
        info.update(
            {
                "terms": terms,
                "phase": self.phase,
                "time_s": self.time_s,
                "active_areas": [a for a, on in zip(self.area_names, c.active, strict=True) if on],
                "contact_wrenches": c.wrenches,
                "joint_torques": c.tau,
                "margins": c.margins,
                "ncm_feasible": c.feasible,
                "repartition_objective": c.objective,
                "ncm_violation_n": c.violation,
                "aim_error_deg": math.degrees(self._step_aim_error_rad),
                "forbidden_contact": forbidden,
                "tracking_lost": lost,
                "unstable": unstable,
            }
        )
        obs = self._get_obs()
        if not np.all(np.isfinite(obs)):
            obs = np.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)
            terminated = True
            info["unstable"] = True  # diverged physics, as the flag says
        self._record_frame(c)
        if self.render_mode == "human":
            self.render()
        self.step_seconds += time.perf_counter() - start
        return obs, reward, terminated, False, info

    def observation(self) -> FloatArray:
        """The observation of the present state, as :meth:`step` and :meth:`reset` return it."""
        return self._get_obs()

    @contextmanager
    def what_if(self) -> Iterator[None]:
        """Run steps on a copy of the present state; leaving puts the environment back.

        Inside, :attr:`data` is a copy of the physics (:func:`mujoco.mj_copyData`) and the
        clock and step count run on from the present ones; :meth:`advance` steps them. On
        leaving, the environment's own data, clock and step count are back as they were, so a
        policy can be rolled out ahead (a prediction of what its next steps do) without touching
        the episode. Only the physics and the clock run inside: no contact analysis, reward,
        termination or recording.
        """
        saved = (self.data, self.time_s, self.step_count)  # the phase's cache is keyed by time
        if self._what_if_data is None:
            self._what_if_data = mujoco.MjData(self.model)
        mujoco.mj_copyData(self._what_if_data, self.model, self.data)
        self.data = self._what_if_data
        try:
            yield
        finally:
            self.data, self.time_s, self.step_count = saved

    def advance(self, action: NDArray[np.float32]) -> None:
        """The physics of one control step of ``action`` and the clock, nothing else.

        The same physics as :meth:`step`; meant for :meth:`what_if` (outside it, the episode's
        contact analysis, reward and termination would miss the step).
        """
        m, d = self.model, self.data
        d.ctrl[:] = self.ctrl_from_action(action)
        for _ in range(self.config.frame_skip):
            mujoco.mj_step2(m, d)
            mujoco.mj_step1(m, d)
        self.time_s += self.config.control_dt
        self.step_count += 1

    def _empty_contact(self) -> ContactStep:
        n = len(self.area_names)
        zeros = np.zeros(n, dtype=bool)
        return ContactStep(
            ige_wrench=np.zeros(6),
            com=self.com_position.copy(),
            scheduled=self.scheduled_areas,
            touching=zeros,
            active=zeros,
            wrenches=np.zeros((n, 6)),
            tau=np.zeros(N_JOINTS),
            margins=np.full(10, -np.inf),
            violation=self.body_weight_n,
            feasible=False,
            areas=(),
            objective="none",
            about=self.com_position.copy(),
            ige_about=np.zeros(6),
        )

    # -------------------------------------------------------------------------- render
    def render(self) -> NDArray[np.uint8] | None:
        """``rgb_array``: an image from a camera following the CoM; ``human``: the viewer."""
        if self.render_mode == "rgb_array":
            if self._renderer is None:
                from predyn.envs.render import make_renderer

                self._renderer = make_renderer(self.model, *RENDER_SIZE_PX)
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.lookat[:] = self.com_position
            cam.azimuth, cam.elevation, cam.distance = 90.0, -10.0, 3.2
            self._renderer.update_scene(self.data, camera=cam)
            return np.asarray(self._renderer.render(), dtype=np.uint8).copy()
        if self.render_mode == "human":
            if self._viewer is None:
                from mujoco import viewer

                self._viewer = viewer.launch_passive(self.model, self.data)
            self._viewer.sync()
        return None

    def close(self) -> None:
        """Write a pending recording and free the renderer and viewer."""
        self._write_recording()
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None

    # ----------------------------------------------------------------------- recording
    def _record_frame(self, contact: ContactStep | None) -> None:
        if self.config.record_path is None:
            return
        self._episode.append(
            {
                "time": self.time_s,
                "qpos": self.data.qpos.copy(),
                "wrenches": np.zeros((len(self.area_names), 6))
                if contact is None
                else contact.wrenches,
                "centers": self.data.site_xpos[self.area_sites].copy(),
                "margins": np.full(10, -np.inf) if contact is None else contact.margins,
            }
        )

    def _write_recording(self) -> Path | None:
        if self.config.record_path is None or len(self._episode) < 2:
            return None
        from predyn.envs.recording import record_motion

        frames = self._episode
        self._episode = []
        times = np.array([f["time"] for f in frames])
        qpos = np.array([f["qpos"] for f in frames])
        arrows = {}
        for i, name in enumerate(self.area_names):
            wrench = np.array([f["wrenches"][i] for f in frames])  # (T, 6)
            centers = np.array([f["centers"][i] for f in frames])  # (T, 3)
            origin = centers.copy()
            fz = wrench[:, 2]
            has_force = fz > 1e-6
            # NCM point on a horizontal area: the moment about it has no horizontal part.
            origin[has_force, 0] += -wrench[has_force, 4] / fz[has_force]
            origin[has_force, 1] += wrench[has_force, 3] / fz[has_force]
            arrows[name] = np.stack([origin, wrench[:, :3] * FORCE_ARROW_M_PER_N], axis=1)
        folder = Path(self.config.record_path)
        path = folder / f"{self.task.name}_episode_{self._episode_index:04d}.rrd"
        self._episode_index += 1
        record_motion(self.model, qpos, times, path, arrows=arrows)
        margins = np.array([f["margins"] for f in frames])
        np.savez_compressed(path.with_suffix(".margins.npz"), times=times, margins=margins)
        return path
