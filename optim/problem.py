"""Predictive dynamics as a nonlinear program: transcription, costs and constraints (ch. 5).

Design variables (seed tables 5.4, 5.5, and the NCM method of ch. 9):

- cubic B-spline control points of all 55 coordinates (:mod:`predyn.optim.bspline`; the free
  base as position and Z-Y-X Euler angles, :mod:`predyn.optim.dynamics`);
- the contact wrench of every area on the ground at every time node, in the area's local frame
  about its centre, scaled by body weight (forces) and body weight times 0.1 m (moments).

Objective: dynamic effort, the time integral of the sum of squared joint torques over a torque
scale squared, plus joint discomfort (eq. 5.11.1) with parameters ``k`` and ``scale``.

Constraints, at every node unless said otherwise: equations of motion of the free base (the
contact wrenches balance the IGE wrench); torque limits; joint limits (bounds on the control
points, which bound the whole profile); every area on the ground stays put with its normal up;
NCM, friction pyramid and linear torsion for every such wrench (eq. 7.7.16, 7.8.1, 7.8.8);
no ground penetration; collision avoidance of the task's groups (appendix A,
:mod:`predyn.optim.collision`); static start and end; the start posture; and, at the end, the task's
touches and the aiming constraints of sec. 5.9 and table 5.5: rifle butt at the right shoulder,
right eye behind the sights on the sight line, the sight line through the target, left hand
under the handguard with the palm up and across the rifle, head facing along the rifle. The
azimuth flag of sec. 5.9 becomes: free (the optimiser turns the whole body to find the natural
point of aim) or an angle between the left foot and the target line fixed by the user.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any, Literal

import casadi as ca
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import lsq_linear

from predyn.envs.contact import ContactArea
from predyn.envs.human.contact_areas import (
    GROUND_SITES,
    RIFLE_BODY,
    ROUNDED_CONTACT_CONE_DEG,
    BodyContactArea,
    body_contact_areas,
)
from predyn.envs.human.joints import JOINT_NAMES
from predyn.envs.human.model import HumanModel
from predyn.envs.human.skeleton import build_body_plan
from predyn.envs.tasks import TaskSpec
from predyn.optim.bspline import SplineGrid
from predyn.optim.collision import CollisionPairs, GroundShape, carried_shapes, ground_shapes
from predyn.optim.dynamics import (
    N_BASE,
    SymbolicDynamics,
    base_rotation,
    coordinates_from_qpos,
    level_frame,
    qpos_from_coordinates,
)

GRAVITY_MS2 = 9.81
MOMENT_ARM_SCALE_M = 0.1
"""Length that turns body weight into the moment scale of the wrench variables, m."""
CONTACT_SLIP_TOLERANCE = 1e-3
"""How far a contact area on the ground may slide while it stays down, m (and its heading, rad):
exact no-slip equalities at every node over-constrain the B-spline profiles of the legs."""
FLAT_AREA_SUFFIXES = ("_sole", "_toe", "_heel", "_middle")
EYE_BEHIND_REAR_SIGHT_M = (0.04, 0.15)
AIM_SITES = (
    "rifle_rear_sight",
    "rifle_front_sight",
    "right_eye",
    "rifle_butt",
    "right_shoulder_pocket",
    "left_grasp",
    "rifle_handguard",
    "left_palm_area",
    "cyclopean_eye",
)
"""Sites the final-frame aiming constraints use."""
THROUGHOUT_SITES = (
    "rifle_handguard",
    "rifle_rear_sight",
    "rifle_front_sight",
    "left_grasp",
    "left_palm_area",
    "cyclopean_eye",
)
"""Sites of the hand and head constraints that hold at every node (tables 5.4, 5.5)."""
HAND_ON_RIFLE_M = 0.05
"""Throughout the motion the left grasp stays this close to the handguard, m: both hands carry
the rifle (without it the optimiser swings the left arm free, palm up, for balance)."""
LOOK_FORWARD_MAX_SIN = 0.7
"""Looking forward: the gaze at most asin(0.7) = 44 deg above or below the horizon."""
ZMP_MIN_NORMAL_SHARE = 0.05
"""ZMP method: the smallest total normal ground reaction, a share of body weight."""
ZMP_DISTANCE_EPS_M = 1e-4
"""ZMP method: smoothing length of the area-to-ZMP distances of the partition ratios, m."""
SITE_IN_PLANE_M = 1e-9
"""A ground site this close to a flat area's plane (body frame) lies on the area."""
CARRIED_SHAPE_DEPTH_M = 0.01
"""How far into the ground the shapes an area down carries may reach
(:attr:`SolverConfig.ground_shapes`), m: a knee rolling on its shin's capsule within the
rounded areas' cone (measured 9.7 mm, going prone), the upper arm beside a bent elbow (7.7
mm). A palm's hand box, tilted within the cone, had reached 52 mm into it."""


def corner_offsets(size: Sequence[float]) -> list[NDArray[np.float64]]:
    """The corners of a rectangle of ``size`` (length, width) in its frame, (4,) of (3,).

    In the order of the ZMP method's support weights.
    """
    half_l, half_w = 0.5 * size[0], 0.5 * size[1]
    return [
        np.array([u * half_l, v * half_w, 0.0]) for u, v in ((-1, -1), (1, -1), (1, 1), (-1, 1))
    ]


@dataclass(frozen=True)
class SolverConfig:
    """Options of a predictive-dynamics solve."""

    contact: Literal["ncm", "zmp"] = "ncm"
    """Contact model: NCM wrenches as variables (default), or the ZMP method of sec. 4.6 (the
    ZMP in the support polygon and the IGE wrench partitioned uniformly, eqs. 4.6.3-4.6.7)."""
    azimuth_deg: float | None = None
    """Angle of the left foot to the right of the target line; ``None`` lets it be optimised."""
    mu: float = 0.8
    """Friction coefficient of the ground."""
    discomfort_k: int = 5
    """Exponent parameter ``k`` of eq. 5.11.1."""
    discomfort_scale: float = 1e-3
    """``scale`` of eq. 5.11.1 (per joint, per second)."""
    collision_avoidance: bool = True
    """Keep the task's collision groups apart (appendix A) at every node."""
    torque_limits: bool = True
    """Keep every joint torque within the model's limits at every node. The ZMP method's
    comparison with NCM (:mod:`~predyn.optim.compare_contact`) turns it off: the uniform
    partition fixes every area's wrench, and its torques need not fit the joints' strengths
    (at the standing start of going prone, an ankle torque of -34 N m against -30 N m)."""
    wrench_regularization: float = 1e-4
    """Weight of the squared scaled wrenches, making the partition unique."""
    n_nodes: int | None = None
    """Time nodes; ``None`` takes the task's."""
    n_control: int | None = None
    """Control points per coordinate; ``None`` takes the task's."""
    interval_points: int = 0
    """Times inside each interval between two nodes at which the base's equilibrium, the
    torque limits and the ground sites' floors hold as well, evenly spaced (0: at the nodes
    only). There the coordinates
    are the spline's and each area's wrench is the line between its two node wrenches, the
    areas down at only one of the two nodes carrying none
    (:meth:`PredictiveProblem.interval_wrench_mask`), as the exported reference has them.
    Without them the motion between the nodes is balanced, and within the joints' strength,
    only as far as the spline happens to be (the 15-node kneel: off balance by a median of
    11 % of the body weight, torques up to 3.9 times a joint's limit)."""
    interval_contact: bool = False
    """At the interval points, an area down at both ends of the interval stays down too: on
    the ground, flat if it is flat, and in place, each within ``CONTACT_SLIP_TOLERANCE``
    (:meth:`PredictiveProblem._contact_constraints`); nothing without interval points.
    Without it the spline moves the areas freely between the nodes: the kneel's standing foot
    rose 4.2 mm and sank 4.7 mm between them and tilted 0.84 deg (target 8, -3, 0.95), where a
    simulated foot lifts off or rolls onto an edge (``benchmarks/reference_ground.py``)."""
    ground_shapes: bool = False
    """Every collision shape of the human and the rifle (the simulator's geoms) stays above the
    ground at the nodes and the interval points, by its lowest points
    (:class:`~predyn.optim.collision.GroundShape`); the shapes an area down carries reach at
    most ``CARRIED_SHAPE_DEPTH_M`` into it (:meth:`PredictiveProblem.shape_floors`). Without it
    only the ground sites keep the ground (``GROUND_SITES``, 21 points): going prone put the
    left hand 57 mm, the toes 38 mm and the rifle 34 mm into it
    (``benchmarks/reference_ground.py``), where the simulator pushes them out."""
    swing_clearance_m: float = 0.0
    """Least height of a lifted contact site, m: a ground site that an area of the task's
    schedule holds at some node (a foot's corners, a knee) stays this far above the ground
    at the nodes where none holds it, and at the interval points between two such nodes;
    where it lifts or lands, a share of it rising with the time from the node that holds it
    (:meth:`PredictiveProblem.ground_floors`).
    With 0 a lifted foot may skim the ground: the 15-node kneel slides the stepping foot's
    toes back on it (up to 3 mm below at the nodes and 9.5 mm between them), where a
    simulated foot with friction drags and carries weight."""
    cop_margin: float = 0.0
    """Share of every contact area's length and width kept clear of its centre of pressure:
    the NCM rows hold on the area shrunk about its centre by this share (0.25: the centre of
    pressure within the middle 75 %). At 0 an optimal motion puts the centres of pressure on
    the areas' edges (the kneel: every area, at some time), where a simulated foot rolls."""
    torque_margin: float = 0.0
    """Share of every joint's torque limit kept clear at the nodes and interval points: the
    torques stay within ``1 - torque_margin`` of the limits there. Between those points the
    motion's torques are free; at 0 the going-prone reference's right wrist needs 1.29 times
    its limit between them (``benchmarks/reference_torques.py``), where a simulated servo
    saturates."""
    max_iter: int = 3000
    tol: float = 1e-6
    """IPOPT's tolerance on the (scaled) optimality error."""
    acceptable_tol: float = 1e-3
    """IPOPT stops "acceptable" after ``acceptable_iter`` iterates within this optimality
    error, with the constraints still met to ``constraint_tol`` and the objective settled."""
    acceptable_iter: int = 10
    acceptable_obj_change_tol: float = 1e-5
    """... and with the objective changing by less than this share per iteration."""
    constraint_tol: float = 1e-6
    """Largest constraint violation of a solution (IPOPT's ``constr_viol_tol``)."""
    hessian: Literal["exact", "limited-memory"] = "exact"
    hessian_threads: int = 1
    """Threads evaluating the exact Hessian of the Lagrangian, each over a run of time nodes
    (:func:`~predyn.optim.solve.split_hessian`); 1 leaves it to CasADi, in one piece. The
    Hessian takes about half of each iteration of the 15-node problems; two threads make
    going prone 1's iterations 14 % faster. The sum in parts differs from the whole in
    rounding, which IPOPT's path over hundreds of iterations can amplify (another iterate
    count, another local optimum), so the documented solves keep 1."""
    mu_strategy: Literal["monotone", "adaptive"] | None = None
    """IPOPT's rule for the barrier parameter; ``None`` takes the task's
    (:attr:`~predyn.envs.tasks.spec.TaskSpec.mu_strategy`)."""
    print_level: int = 0
    """IPOPT's print level: 0 silent, 5 one line per iteration."""
    eye_on_line_m: float = 0.005
    """How far the eye may be from the sight line, m."""
    butt_at_shoulder_m: float = 0.01
    """How far the rifle butt may be from the shoulder pocket, m."""
    hand_at_handguard_m: float = 0.02
    """How far the left grasp may be from the handguard, m."""


@dataclass
class Constraint:
    """A block of constraints ``lb <= g <= ub`` with a label for reports."""

    label: str
    g: Any  # SX column
    lb: NDArray[np.float64]
    ub: NDArray[np.float64]


_LEG_JOINT_PARTS = ("hip", "knee", "ankle", "toe")


def _smoothstep(s: NDArray[np.float64]) -> NDArray[np.float64]:
    """``10 s^3 - 15 s^4 + 6 s^5``: 0 to 1 with zero slope and curvature at both ends."""
    return s**3 * (10 - 15 * s + 6 * s**2)


def _cross_z(a: Any, b: Any) -> Any:
    """``(a x b)_z``: for unit horizontal vectors, the sine of the angle from ``a`` to ``b``."""
    return a[0] * b[1] - a[1] * b[0]


def _site_poses(names: Sequence[str], pos: Any, rot: Any) -> dict[str, tuple[Any, Any]]:
    """Each site's world position and rotation from a node function's ``pos`` and ``rot``."""
    return {name: (pos[:, i], ca.reshape(rot[:, i], 3, 3)) for i, name in enumerate(names)}


def _within(share: float, interval: tuple[float, float] | None) -> bool:
    """Whether a time share lies in a closed share interval (``None``: never)."""
    return interval is not None and interval[0] - 1e-9 <= share <= interval[1] + 1e-9


def _is_flat(area_name: str) -> bool:
    """Whether an area lies flat on the ground when it touches (feet) or is rounded."""
    return area_name.endswith(FLAT_AREA_SUFFIXES)


@dataclass
class PredictiveProblem:
    """The NLP of one task for one avatar, rifle and target."""

    human: HumanModel
    task: TaskSpec
    target: NDArray[np.float64]
    config: SolverConfig = field(default_factory=SolverConfig)
    start_qpos: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        task, cfg = self.task, self.config
        if cfg.interval_points < 0:
            raise ValueError(f"interval_points is {cfg.interval_points}; use 0 or more")
        if not (np.isfinite(cfg.swing_clearance_m) and cfg.swing_clearance_m >= 0.0):
            raise ValueError(f"swing_clearance_m is {cfg.swing_clearance_m}; use 0 or more")
        if not 0.0 <= cfg.cop_margin < 1.0:
            raise ValueError(f"cop_margin is {cfg.cop_margin}; use 0 or more and less than 1")
        if not 0.0 <= cfg.torque_margin < 1.0:
            raise ValueError(
                f"torque_margin is {cfg.torque_margin}; use 0 or more and less than 1"
            )
        self.target = np.asarray(self.target, dtype=float)
        self.grid = SplineGrid(
            cfg.n_control or task.n_control, task.duration_s, cfg.n_nodes or task.n_nodes
        )
        plan = build_body_plan(self.human.avatar)
        by_name = {a.name: a for a in body_contact_areas(plan, self.human.rifle)}
        self.area_names = task.all_areas()
        self.body_areas: list[BodyContactArea] = [by_name[n] for n in self.area_names]
        self.level_areas = tuple(not _is_flat(n) for n in self.area_names)
        """Which areas' wrenches are in their site's level frame
        (:func:`~predyn.optim.dynamics.level_frame`): the rounded ones, which touch the level
        ground tilted (within ``ROUNDED_CONTACT_CONE_DEG``); a flat area lies flat on the
        ground, its site's frame level there."""
        # One model per rifle attachment the task uses (seed table 6.8); the same joints, the
        # rifle's mass on the holding hand. The problem's ``human`` is the last node's.
        given = self.human.rifle.attachment
        self.node_attachment = [
            task.attachment_at(float(t) / task.duration_s) or given for t in self.grid.times
        ]
        self.humans: dict[int, HumanModel] = {
            a: replace(self.human, rifle=replace(self.human.rifle, attachment=a))
            for a in dict.fromkeys(self.node_attachment)
        }
        self.human = self.humans[self.node_attachment[-1]]
        bodies = tuple(a.body for a in self.body_areas)
        self._start_fixed = task.start == "given"
        """The start posture is given in full (the end of the previous part): the kinematic rows
        of node 0 (contact, ground, collision, hand and head) are then constants and are left
        out (kept, they would repeat the start rows: a rank-deficient Jacobian). From the
        standing posture, whose heading is free, they are kept: measured, the cold kneel solve
        without them stalls from its first iterate (steps cut to 1e-4), with them it solves in
        261 iterations; the prone parts solve in fewer iterations without them."""
        self.base = base_rotation(task.base_pitch_deg)
        """Fixed rotation of the base frame the Euler angles are about (``None``: the pelvis)."""
        self.dyns = {
            a: SymbolicDynamics(h.mj_model, bodies, self.base) for a, h in self.humans.items()
        }
        self.dyn = self.dyns[self.node_attachment[-1]]
        self.nv = self.dyn.nv
        self.active = task.contact_matrix(self.grid.times)  # (n_nodes, n_areas)
        self.weight = self.dyn.total_mass * GRAVITY_MS2
        self.torque_scale = self.weight * MOMENT_ARM_SCALE_M * self.human.avatar.stature_m
        self.wrench_scale = self.weight * np.array([1, 1, 1] + [MOMENT_ARM_SCALE_M] * 3)
        if self.start_qpos is None:
            self.start_qpos = self.human.standing_qpos()
        self._build()

    def _build(self) -> None:
        grid, cfg, nv = self.grid, self.config, self.nv
        n_nodes, n_areas = grid.n_nodes, len(self.area_names)
        sym = ca.SX
        control = sym.sym("control", grid.n_control, nv)
        wrench = sym.sym("wrench", 6 * n_areas, n_nodes)
        self.n_support_corners = [4 * int(row.sum()) for row in self.active]
        support = (
            sym.sym("support_weights", sum(self.n_support_corners))
            if cfg.contact == "zmp"
            else sym.zeros(0, 1)
        )
        # The ZMP method's extra variables: convex weights of the support corners, placing the ZMP.
        self.x = ca.vertcat(ca.vec(control), ca.vec(wrench), support)
        self.p = sym.sym("target", 3)
        """The target (world, m) is a parameter: one built solver serves every target."""
        self.n_control_vars = grid.n_control * nv
        q_nodes = ca.DM(grid.b0) @ control  # (n_nodes, nv)
        qd_nodes = ca.DM(grid.b1) @ control
        qdd_nodes = ca.DM(grid.b2) @ control
        self.q_nodes_fn = ca.Function("q_nodes", [self.x], [q_nodes, qd_nodes, qdd_nodes])

        model = self.human.mj_model
        joint_lo, joint_hi = model.jnt_range[1:, 0], model.jnt_range[1:, 1]
        torque_lo, torque_hi = self.torque_bounds()
        inner = 1.0 - cfg.cop_margin
        shapes = [
            ContactArea.rectangle(
                center=(0, 0, 0),
                size=(inner * a.size[0], inner * a.size[1]),
                normal=(0, 0, 1),
                axis=(1, 0, 0),
                mu=cfg.mu,
            )
            for a in self.body_areas
        ]
        g_local = []
        for shape in shapes:
            g = np.asarray(shape.constraint_matrix) * self.wrench_scale
            g_local.append(g / np.linalg.norm(g, axis=1, keepdims=True))

        constraints: list[Constraint] = []
        taus, world_wrenches, ncm_rows = [], [], []
        effort = 0
        discomfort = 0
        objective_terms: list[Any] = []
        k_exp = 2 * cfg.discomfort_k
        mid, half = 0.5 * (joint_hi + joint_lo), 0.5 * (joint_hi - joint_lo)
        area_sites = tuple(f"{a.name}_area" for a in self.body_areas)
        hand_hold, head_hold = self.task.hold_intervals()
        throughout = THROUGHOUT_SITES if hand_hold else ("cyclopean_eye",) if head_hold else ()
        regular = tuple(dict.fromkeys((*area_sites, *GROUND_SITES, *throughout)))
        self._regular_sites = regular
        final_sites = [*AIM_SITES] if self.task.aim else []
        for touch in self.task.touches:
            final_sites += [touch.site_a, touch.site_b]
        final = tuple(
            dict.fromkeys(
                (*regular, *final_sites, f"{self.task.foot_area}_area", "rifle_rear_sight")
            )
        )
        self.collisions = (
            CollisionPairs.build(model, self.task.collisions)
            if cfg.collision_avoidance
            else CollisionPairs((), ())
        )
        self.ground_shapes = ground_shapes(model) if cfg.ground_shapes else ()
        self.area_shapes = tuple(carried_shapes(model, a.body) for a in self.body_areas)
        """The geoms each area down carries (:func:`~predyn.optim.collision.carried_shapes`)."""
        shape_points = [p for shape in self.ground_shapes for p in shape.points]
        points = tuple(dict.fromkeys((*self.collisions.body_points(), *shape_points)))
        self._point_column = {p: i for i, p in enumerate(points)}
        """Each body point's column in a node function's world points."""
        level = self.level_areas
        node_fns = {
            a: d.node_function(area_sites, regular, points, level) for a, d in self.dyns.items()
        }
        self.node_fns = node_fns
        """The dynamics at one time, by rifle attachment: ``(q, qd, qdd, local wrenches) ->
        (tau, site positions, site rotations, body points, world wrenches)``, the contact
        areas' sites first."""
        final_fn = self.dyn.node_function(area_sites, final, points, level)
        self.poses: list[dict[str, tuple[Any, Any]]] = []
        node_wrenches: list[list[Any]] = []
        for k in range(n_nodes):
            q, qd, qdd = q_nodes[k, :].T, qd_nodes[k, :].T, qdd_nodes[k, :].T
            scale_w = ca.repmat(ca.DM(self.wrench_scale), 1, max(n_areas, 1))
            local = ca.reshape(wrench[:, k], 6, n_areas) * scale_w if n_areas else sym.zeros(6, 1)
            names = final if k == n_nodes - 1 else regular
            node_fn = final_fn if k == n_nodes - 1 else node_fns[self.node_attachment[k]]
            tau, pos, rot, world_points, world_wrench = node_fn(q, qd, qdd, local)
            if not (k == 0 and self._start_fixed):
                if self.collisions.pairs:
                    constraints.append(self._clearance(f"node {k}", world_points))
                if self.ground_shapes:
                    constraints.append(self._shape_rows(f"node {k}", k, 0.0, world_points))
            if self.collisions.pairs and k < n_nodes - 1 and self._dense_check(k):
                # Midway to the next node as well, where collisions are likely (sec. 6.10).
                t_mid = 0.5 * (grid.times[k] + grid.times[k + 1])
                q_mid = (ca.DM(grid.basis(np.array([t_mid]))) @ control).T
                zero = sym.zeros(nv, 1)
                _, _, _, mid_points, _ = node_fns[self.node_attachment[k]](
                    q_mid, zero, zero, sym.zeros(6, max(n_areas, 1))
                )
                constraints.append(self._clearance(f"after node {k}", mid_points))
            self.poses.append(_site_poses(names, pos, rot))
            w_world = [world_wrench[:, a] for a in range(n_areas)]
            for a in range(n_areas):
                if self.active[k, a] and cfg.contact == "ncm":
                    ncm_rows.append(ca.DM(g_local[a]) @ wrench[6 * a : 6 * a + 6, k])
            node_wrenches.append(w_world)
            taus.append(tau)
            world_wrenches.append(ca.horzcat(*w_world) if w_world else sym.zeros(6, 1))
            scale = ca.DM([self.weight] * 3 + [self.weight * 1.0] * 3)
            constraints.append(
                Constraint(
                    f"base equilibrium, node {k}", tau[:N_BASE] / scale, np.zeros(6), np.zeros(6)
                )
            )
            if cfg.torque_limits:
                constraints.append(
                    Constraint(f"torque limits, node {k}", tau[N_BASE:], torque_lo, torque_hi)
                )
            effort_k = grid.weights[k] * ca.sumsqr(tau[N_BASE:]) / self.torque_scale**2
            ratio = (q[N_BASE:] - ca.DM(mid)) / ca.DM(half)  # (4q - 2(u + l)) / (u - l) / 2
            discomfort_k = grid.weights[k] * cfg.discomfort_scale * ca.sum1((2 * ratio) ** k_exp)
            effort += effort_k
            discomfort += discomfort_k
            objective_terms.append(effort_k + discomfort_k)
        interval_rows, self.interval_poses = self._interval_dynamics(control, wrench)
        """The sites' poses at each interval's points, as :attr:`poses` at the nodes."""
        constraints += interval_rows
        self.tau_fn = ca.Function("tau_nodes", [self.x], [ca.horzcat(*taus)])  # no target in tau
        self.wrench_fn = ca.Function("world_wrenches", [self.x], [ca.horzcat(*world_wrenches)])
        self.effort_fn = ca.Function("effort", [self.x], [effort])
        self.discomfort_fn = ca.Function("discomfort", [self.x], [discomfort])
        if ncm_rows:
            rows = ca.vertcat(*ncm_rows)
            constraints.append(
                Constraint(
                    "NCM, friction and torsion",
                    rows,
                    np.zeros(rows.shape[0]),
                    np.full(rows.shape[0], np.inf),
                )
            )
        if cfg.contact == "zmp":
            constraints += self._zmp_constraints(node_wrenches, support)
        constraints += self._contact_constraints()
        constraints += self._ground_constraints()
        constraints += self._boundary_constraints(control)
        # The hand and head rows that hold for a while (the last node of an aiming task aims
        # in full instead); not while the left hand itself holds the rifle (attachment 3).
        last = n_nodes - 1 if self.task.aim else n_nodes
        for k in range(int(self._start_fixed), last):
            share = grid.times[k] / grid.duration
            if _within(share, hand_hold) and self.node_attachment[k] != 3:
                constraints += self._left_hand_constraints(k)
            if _within(share, head_hold):
                constraints.append(self._look_forward_constraint(k))
        constraints += self._rifle_continuity_constraints(q_nodes)
        if self.task.aim:
            constraints += self._aim_constraints()
        for touch in self.task.touches:
            pa, _ = self.poses[-1][touch.site_a]
            pb, _ = self.poses[-1][touch.site_b]
            constraints.append(
                Constraint(
                    f"touch {touch.site_a}-{touch.site_b}",
                    ca.sumsqr(pa - pb),
                    np.array([0.0]),
                    np.array([touch.max_distance_m**2]),
                )
            )
        constraints += self._azimuth_constraints()
        self.constraints = constraints
        self.g = ca.vertcat(*[c.g for c in constraints])
        self.lbg = np.concatenate([c.lb for c in constraints])
        self.ubg = np.concatenate([c.ub for c in constraints])
        regular = cfg.wrench_regularization * ca.sumsqr(wrench) / n_nodes
        self.f = effort + discomfort + regular
        self.objective_terms = [*objective_terms, regular]
        """The objective as a sum: each node's effort and discomfort, then the regularisation
        (:func:`~predyn.optim.solve.build_solver` splits the Hessian of the Lagrangian by node
        time)."""
        self.lbx, self.ubx = self._bounds(joint_lo, joint_hi)

    def torque_bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The joints' torque bounds at the nodes and interval points, N m.

        The model's limits (``actuator_ctrlrange``) drawn in by
        :attr:`SolverConfig.torque_margin`.
        """
        inner = 1.0 - self.config.torque_margin
        limits = self.human.mj_model.actuator_ctrlrange
        return inner * limits[:, 0], inner * limits[:, 1]

    def interval_wrench_mask(self, k: int) -> NDArray[np.bool_]:
        """Areas carrying a wrench strictly between nodes ``k`` and ``k + 1``.

        Those down at both: an area landing at ``k + 1`` is still in the air before it, one
        lifting after ``k`` already off the ground.
        """
        return np.asarray(self.active[k] & self.active[k + 1], dtype=bool)

    def _interval_dynamics(
        self, control: Any, wrench: Any
    ) -> tuple[list[Constraint], list[list[dict[str, tuple[Any, Any]]]]]:
        """The base's equilibrium, the torque limits and the ground at the interval points.

        At each of :attr:`SolverConfig.interval_points` times an interval, the wrenches are
        the lines between their node values (the areas of :meth:`interval_wrench_mask`), and
        the ground sites not held at both nodes keep the heights of :meth:`ground_floors`.
        Returned with the sites' poses there, per interval and point.
        """
        grid, n_points = self.grid, self.config.interval_points
        n_areas = len(self.area_names)
        poses: list[list[dict[str, tuple[Any, Any]]]] = [[] for _ in range(grid.n_nodes - 1)]
        if n_points <= 0:
            return [], poses
        torque_lo, torque_hi = self.torque_bounds()
        scale_w = ca.repmat(ca.DM(self.wrench_scale), 1, max(n_areas, 1))
        scale = ca.DM([self.weight] * 6)
        zero = np.zeros(N_BASE)
        column = {name: i for i, name in enumerate(self._regular_sites)}
        rows = []
        for k in range(grid.n_nodes - 1):
            mask = ca.DM(np.repeat(self.interval_wrench_mask(k), 6).astype(float))
            node_fn = self.node_fns[self.node_attachment[k]]
            for j in range(1, n_points + 1):
                s = j / (n_points + 1)
                t = np.array([(1.0 - s) * grid.times[k] + s * grid.times[k + 1]])
                q, qd, qdd = ((ca.DM(grid.basis(t, d)) @ control).T for d in range(3))
                at = f"node {k} + {s:.2f}"
                floors = self.ground_floors(k, s)
                if n_areas:
                    w = ((1.0 - s) * wrench[:, k] + s * wrench[:, k + 1]) * mask
                    local = ca.reshape(w, 6, n_areas) * scale_w
                else:
                    local = ca.SX.zeros(6, 1)
                tau, pos, rot, world_points, _ = node_fn(q, qd, qdd, local)
                poses[k].append(_site_poses(self._regular_sites, pos, rot))
                if self.ground_shapes:
                    rows.append(self._shape_rows(at, k, s, world_points))
                rows.append(Constraint(f"base equilibrium, {at}", tau[:N_BASE] / scale, zero, zero))
                if self.config.torque_limits:
                    rows.append(
                        Constraint(f"torque limits, {at}", tau[N_BASE:], torque_lo, torque_hi)
                    )
                if floors:
                    heights = ca.vertcat(*[pos[2, column[name]] for name in floors])
                    rows.append(
                        Constraint(
                            f"no ground penetration, {at}",
                            heights,
                            np.array(list(floors.values())),
                            np.full(len(floors), np.inf),
                        )
                    )
        return rows, poses

    def support_corners(self, k: int, a: int) -> list[Any]:
        """The world corners of area ``a``'s support rectangle at node ``k``.

        Four (3, 1) expressions in the order of :func:`corner_offsets`, about the area's site:
        in the site's frame for a flat area, in its level frame
        (:func:`~predyn.optim.dynamics.level_frame`) for a rounded one, as its NCM rows have it.
        """
        area = self.body_areas[a]
        p_a, r_a = self.poses[k][f"{area.name}_area"]
        if self.level_areas[a]:
            r_a = level_frame(r_a)
        return [p_a + r_a @ ca.DM(o) for o in corner_offsets(area.size)]

    def _zmp_constraints(self, node_wrenches: list[list[Any]], support: Any) -> list[Constraint]:
        """The ZMP method of sec. 4.6 on the ground plane, written on the wrench variables.

        At every node with contact: the total ground reaction pushes up; its ZMP ``z`` (the
        ground point about which its moment is vertical, sec. 3.2) is a convex combination
        of the corners of the areas on the ground, i.e. inside the support polygon (sec. 4.3);
        and the reaction is partitioned uniformly (eqs. 4.6.3-4.6.7): area ``a`` takes the
        share ``r_a`` of the force and of the moment about the ZMP, ``r_a`` inversely
        proportional to the distance of its centre from the ZMP. The partition equations of
        the last area follow from the others and equilibrium, so they are left out.
        """
        out: list[Constraint] = []
        offset = 0
        for k, wrenches in enumerate(node_wrenches):
            on = np.flatnonzero(self.active[k])
            if not len(on):
                continue
            corners = [c for a in on for c in self.support_corners(k, int(a))]
            n_corners = self.n_support_corners[k]
            lam = support[offset : offset + n_corners]
            offset += n_corners
            corner_xy = ca.horzcat(*[c[:2] for c in corners])  # (2, n_corners)
            zmp_xy = corner_xy @ lam
            force = sum((wrenches[a][:3] for a in on), ca.SX.zeros(3))
            moment_o = sum(
                (
                    wrenches[a][3:]
                    + ca.cross(self.poses[k][f"{self.area_names[a]}_area"][0], wrenches[a][:3])
                    for a in on
                ),
                ca.SX.zeros(3),
            )
            zmp = ca.vertcat(zmp_xy, 0.0)
            moment_z = moment_o - ca.cross(zmp, force)
            w = self.weight
            out.append(
                Constraint(
                    f"ZMP in the support polygon, node {k}",
                    ca.vertcat(moment_z[:2] / (w * MOMENT_ARM_SCALE_M), ca.sum1(lam)),
                    np.array([0.0, 0.0, 1.0]),
                    np.array([0.0, 0.0, 1.0]),
                )
            )
            out.append(
                Constraint(
                    f"ground reaction pushes, node {k}",
                    force[2] / w,
                    np.array([ZMP_MIN_NORMAL_SHARE]),
                    np.array([np.inf]),
                )
            )
            if len(on) < 2:
                continue
            centres = [self.poses[k][f"{self.area_names[a]}_area"][0] for a in on]
            inverse = [
                1.0 / ca.sqrt(ca.sumsqr(c[:2] - zmp_xy) + ZMP_DISTANCE_EPS_M**2) for c in centres
            ]
            total_inverse = sum(inverse[1:], inverse[0])
            rows = []
            for i, a in enumerate(on[:-1]):
                share = inverse[i] / total_inverse
                f_a, m_a = wrenches[a][:3], wrenches[a][3:]
                rows.append((f_a - share * force) / w)
                rows.append(
                    (m_a + ca.cross(centres[i] - zmp, f_a) - share * moment_z)
                    / (w * MOMENT_ARM_SCALE_M)
                )
            g = ca.vertcat(*rows)
            out.append(
                Constraint(
                    f"uniform partition, node {k}", g, np.zeros(g.shape[0]), np.zeros(g.shape[0])
                )
            )
        return out

    def _contact_constraints(self) -> list[Constraint]:
        """Areas on the ground touch it and do not slip (seed: 'fixed on the ground').

        Without redundant equalities, which would leave IPOPT a rank-deficient Jacobian:

        - a flat area (sole, toes) lies flat: height zero and normal up when it lands, then
          its centre and heading stay put;
        - a flat area on the toes whose foot sole is down too needs one row, the toe joint
          being the one freedom left between them: the toe lies flat in the sole's plane (its
          normal has no component along the sole's forward axis), where the toe area meets the
          ground. Its height would say the same, but with a gradient of only the toe area's
          depth below the toe joint (3.6 cm per radian of flexion): nearly a combination of
          the sole's rows, whose multipliers grew to 3e4 and stalled the kneel solve;
        - a rounded area (knee, elbow, hip, palm, rifle butt) touches with its centre (height
          zero), its normal within ``ROUNDED_CONTACT_CONE_DEG`` of vertical, and then does not
          slide.

        "Stays put" allows ``CONTACT_SLIP_TOLERANCE`` (1 mm, 1 mrad) of sliding; heights and
        normals are exact. A second rounded area down on the same body (the two hips on the
        pelvis) adds only what the first leaves free: its height, within the tolerance, and
        the heading of the line from the first area to it, which stays put. With both areas'
        heights exact and both held in place, the body's rows repeat one another (the
        smallest singular value of the active Jacobian at a solved aim while prone was 1e-14).

        With :attr:`SolverConfig.interval_contact`, at the interval points an area down at
        both ends of the interval has the same rows, each within the tolerance: the spline
        has fewer degrees of freedom than exact rows there would take.
        """
        out = []
        # (node, body) -> the first rounded area down on it, at the node and in its interval
        first_on: dict[tuple[int, str], str] = {}
        first_between: dict[tuple[int, str], str] = {}
        cos_cone = float(np.cos(np.deg2rad(ROUNDED_CONTACT_CONE_DEG)))
        index = {name: a for a, name in enumerate(self.area_names)}
        between = self.config.interval_contact

        def rows(
            area: BodyContactArea,
            pose: dict[str, tuple[Any, Any]],
            first: int,
            sole_down: bool,
            other: str | None,
            after_first: bool,
        ) -> tuple[Any, int]:
            """An area's rows at one pose, and how many of the last ones may slip."""
            pk, rk = pose[f"{area.name}_area"]
            p0, r0 = self.poses[first][f"{area.name}_area"]
            if sole_down:
                sole = area.name.replace("_toe", "_sole")
                return ca.dot(rk[:, 2], pose[f"{sole}_area"][1][:, 0]), 0
            if _is_flat(area.name):
                g = ca.vertcat(pk[2], rk[0, 2], rk[1, 2])
                if not after_first:
                    return g, 0
                return ca.vertcat(g, pk[:2] - p0[:2], _cross_z(rk[:, 0], r0[:, 0])), 3
            if other is not None:
                # Second area on the body: its height and the heading of the line from the
                # first area to it, both within the tolerance.
                if not after_first:
                    return pk[2], 1
                u_k = pk[:2] - pose[f"{other}_area"][0][:2]
                u_0 = p0[:2] - self.poses[first][f"{other}_area"][0][:2]
                spin = _cross_z(u_k, u_0) / (ca.norm_2(u_k) * ca.norm_2(u_0))
                return ca.vertcat(pk[2], spin), 2
            if not after_first:
                return pk[2], 0
            return ca.vertcat(pk[2], pk[:2] - p0[:2]), 2

        def add(area: BodyContactArea, label: str, g: Any, slip: int, rk: Any, cone: bool) -> None:
            if cone:
                out.append(
                    Constraint(
                        f"{area.name} normal near vertical, {label}",
                        rk[2, 2],
                        np.array([cos_cone]),
                        np.array([np.inf]),
                    )
                )
            n = g.shape[0]
            tol = np.zeros(n)
            tol[n - slip :] = CONTACT_SLIP_TOLERANCE
            out.append(Constraint(f"{area.name} on the ground, {label}", g, -tol, tol))

        for a, area in enumerate(self.body_areas):
            flat = _is_flat(area.name)
            sole = area.name.replace("_toe", "_sole") if area.name.endswith("_toe") else None
            col = self.active[:, a]
            k = 0
            while k < len(col):
                if not col[k]:
                    k += 1
                    continue
                first = k
                while k < len(col) and col[k]:
                    sole_down = sole in index and bool(self.active[k, index[sole]])
                    cone = not flat and not sole_down
                    if not (k == 0 and self._start_fixed):  # else implied by the start posture
                        other = first_on.get((k, area.body))
                        if not flat and not sole_down and other is None:
                            first_on[(k, area.body)] = area.name
                        g, slip = rows(area, self.poses[k], first, sole_down, other, k > first)
                        add(area, f"node {k}", g, slip, self.poses[k][f"{area.name}_area"][1], cone)
                    if between and k + 1 < len(col) and col[k + 1] and self.interval_poses[k]:
                        # Down at both nodes, so down between them too: the same rows at the
                        # interval points, each within the tolerance (the spline's pose there
                        # is not free to meet them exactly).
                        sole_down = sole_down and bool(self.active[k + 1, index[str(sole)]])
                        cone = not flat and not sole_down
                        other = first_between.get((k, area.body))
                        if cone and other is None:
                            first_between[(k, area.body)] = area.name
                        n_points = len(self.interval_poses[k])
                        for j, pose in enumerate(self.interval_poses[k], start=1):
                            g, _ = rows(area, pose, first, sole_down, other, True)
                            label = f"node {k} + {j / (n_points + 1):.2f}"
                            add(area, label, g, g.shape[0], pose[f"{area.name}_area"][1], cone)
                    k += 1
        return out

    def ground_site_areas(self) -> dict[str, tuple[str, ...]]:
        """For each ground site, the contact areas whose being down fixes its height at zero.

        A site's own area (the knees, elbows), and a flat area on the same body whose plane
        holds the site (the heel points on the sole, the toe points on the toes): with that
        area down, the site lies on the ground.
        """
        model = self.human.mj_model
        out: dict[str, tuple[str, ...]] = {}
        for name in GROUND_SITES:
            site = model.site(name)
            body = model.body(int(site.bodyid[0])).name
            local = np.asarray(site.pos, dtype=float)
            out[name] = tuple(
                a.name
                for a in self.body_areas
                if a.name == name
                or (a.body == body and abs(float(a.e3 @ (local - a.center))) < SITE_IN_PLANE_M)
            )
        return out

    @cached_property
    def held_sites(self) -> list[frozenset[str]]:
        """The ground sites an area down holds on the ground, at each node."""
        held_by = {name: set(areas) for name, areas in self.ground_site_areas().items()}
        down = [{self.area_names[a] for a in np.flatnonzero(on)} for on in self.active]
        return [frozenset(n for n in GROUND_SITES if held_by[n] & areas) for areas in down]

    def ground_floors(self, k: int, s: float = 0.0) -> dict[str, float]:
        """Least heights of the ground sites not held, at node ``k`` or ``s`` into its interval.

        ``s = 0`` is the node itself, ``0 < s < 1`` the share ``s`` of the way to ``k + 1``.
        A site that the schedule holds at some node (a stepping foot's corner, a knee before
        it comes down) keeps :attr:`SolverConfig.swing_clearance_m` where it is held at
        neither end; in an interval where it lifts or lands, a floor rising linearly from the
        ground at the node that holds it to the clearance at the other, so that a foot leaves
        the ground at once rather than dragging on it unloaded. Other sites keep the ground.
        """
        held = self.held_sites
        ever = set().union(*held)
        clearance = self.config.swing_clearance_m
        out: dict[str, float] = {}
        for name in GROUND_SITES:
            at_start, at_end = name in held[k], s > 0.0 and name in held[k + 1]
            if at_start and (s == 0.0 or at_end):
                continue
            if name not in ever:
                out[name] = 0.0
            elif at_start:  # lifting
                out[name] = clearance * s
            elif at_end:  # landing
                out[name] = clearance * (1.0 - s)
            else:
                out[name] = clearance
        return out

    def shape_floors(self, k: int, s: float = 0.0) -> list[tuple[GroundShape, float]]:
        """Each ground shape with the least height of its lowest point, at ``k`` or ``s`` on.

        At node ``k``, or the share ``s`` into its interval: the ground, but
        ``-CARRIED_SHAPE_DEPTH_M`` for the shapes of the areas down (:attr:`area_shapes`), at
        the node or at either node of the interval.
        """
        down = self.active[k] | (self.active[k + 1] if s > 0.0 else False)
        areas = zip(self.area_shapes, down, strict=True)
        carried = set().union(*(shapes for shapes, on in areas if on))
        return [
            (shape, -CARRIED_SHAPE_DEPTH_M if shape.geom in carried else 0.0)
            for shape in self.ground_shapes
        ]

    def _shape_rows(self, where: str, k: int, s: float, world_points: Any) -> Constraint:
        """The lowest points of the ground shapes at or above their :meth:`shape_floors`."""
        column = self._point_column
        rows, floors = [], []
        for shape, floor in self.shape_floors(k, s):
            heights = shape.heights([world_points[2, column[p]] for p in shape.points])
            rows.append(heights)
            floors += [floor] * heights.shape[0]
        return Constraint(
            f"shapes above the ground, {where}",
            ca.vertcat(*rows),
            np.array(floors),
            np.full(len(floors), np.inf),
        )

    def _ground_constraints(self) -> list[Constraint]:
        """Sites at or above their floors (:meth:`ground_floors`) but where an area holds them.

        There its height is fixed at zero already (:meth:`ground_site_areas`), and the row
        would repeat the contact rows: with many such rows the multipliers are not unique and
        IPOPT's duals grow without bound. (Likewise the rows bounding a cosine have no upper
        bound of 1: at 1 their gradient vanishes.)
        """
        heights, floors = [], []
        for k in range(int(self._start_fixed), self.grid.n_nodes):
            floor = self.ground_floors(k)
            heights += [self.poses[k][name][0][2] for name in floor]
            floors += list(floor.values())
        g = ca.vertcat(*heights)
        return [
            Constraint(
                "no ground penetration",
                g,
                np.array(floors, dtype=float),
                np.full(g.shape[0], np.inf),
            )
        ]

    def _boundary_constraints(self, control: Any) -> list[Constraint]:
        grid = self.grid
        start = coordinates_from_qpos(self.start_qpos, self.base)
        b1, b2, b0 = ca.DM(grid.b1), ca.DM(grid.b2), ca.DM(grid.b0)
        q0 = (b0[0, :] @ control).T
        out = [
            Constraint(
                "static start",
                ca.vertcat((b1[0, :] @ control).T, (b2[0, :] @ control).T),
                np.zeros(2 * self.nv),
                np.zeros(2 * self.nv),
            ),
            Constraint(
                "static end",
                ca.vertcat((b1[-1, :] @ control).T, (b2[-1, :] @ control).T),
                np.zeros(2 * self.nv),
                np.zeros(2 * self.nv),
            ),
        ]
        fixed = self._start_dofs()
        out.append(Constraint("start posture", q0[fixed], start[fixed], start[fixed]))
        return out

    def _start_dofs(self) -> list[int]:
        """Coordinates the start posture fixes."""
        if self.task.start == "standing":
            # The avatar stands at the origin; only its heading is free (the natural point of
            # aim). Leaving the position free too lets it drift to its bounds: the objective is
            # nearly flat in it.
            return [0, 1, 2, 4, 5] + list(range(N_BASE, self.nv))
        if self.task.start == "given":
            return list(range(self.nv))  # the end of the previous part of the motion
        return [0, 1]  # the pelvis starts above the origin; the posture is predicted

    def _aim_constraints(self) -> list[Constraint]:
        cfg = self.config
        pose = self.poses[-1]
        rear, _ = pose["rifle_rear_sight"]
        d = self._bore(pose)
        u = self.p - rear
        u = u / ca.norm_2(u)
        eye, _ = pose["right_eye"]
        e = eye - rear
        along = ca.dot(e, d)
        off_line = e - along * d
        butt, _ = pose["rifle_butt"]
        pocket, _ = pose["right_shoulder_pocket"]
        grasp, _ = pose["left_grasp"]
        guard, _ = pose["rifle_handguard"]
        _, head_rot = pose["cyclopean_eye"]
        return [
            Constraint(
                "target on the sight line",
                ca.vertcat(d[2] - u[2], _cross_z(d, u)),
                np.zeros(2),
                np.zeros(2),
            ),
            Constraint(
                "rifle points at the target", ca.dot(d, u), np.array([0.9]), np.array([np.inf])
            ),
            Constraint(
                "eye on the sight line",
                ca.sumsqr(off_line),
                np.array([0.0]),
                np.array([cfg.eye_on_line_m**2]),
            ),
            Constraint(
                "eye behind the rear sight",
                along,
                -np.array([EYE_BEHIND_REAR_SIGHT_M[1]]),
                -np.array([EYE_BEHIND_REAR_SIGHT_M[0]]),
            ),
            Constraint(
                "rifle butt at the right shoulder",
                ca.sumsqr(butt - pocket),
                np.array([0.0]),
                np.array([cfg.butt_at_shoulder_m**2]),
            ),
            Constraint(
                "left hand under the handguard",
                ca.sumsqr(grasp - guard),
                np.array([0.0]),
                np.array([cfg.hand_at_handguard_m**2]),
            ),
            *self._left_hand_rows(pose, d, ""),
            Constraint(
                "look along the rifle",
                ca.dot(head_rot[:, 0], d),
                np.array([0.8]),
                np.array([np.inf]),
            ),
            Constraint("head upright", head_rot[2, 2], np.array([0.7]), np.array([np.inf])),
        ]

    def _left_hand_constraints(self, k: int) -> list[Constraint]:
        """Left hand on the handguard, its palm almost up and across the rifle, at node ``k``.

        These are rows of tables 5.4-5.5 that hold throughout the motion.
        """
        pose = self.poses[k]
        grasp, _ = pose["left_grasp"]
        guard, _ = pose["rifle_handguard"]
        return [
            Constraint(
                f"left hand on the handguard, node {k}",
                ca.sumsqr(grasp - guard),
                np.array([0.0]),
                np.array([HAND_ON_RIFLE_M**2]),
            ),
            *self._left_hand_rows(pose, self._bore(pose), f", node {k}"),
        ]

    def _look_forward_constraint(self, k: int) -> Constraint:
        """Head upright and the gaze near the horizon at node ``k`` ("look forward")."""
        _, head_rot = self.poses[k]["cyclopean_eye"]
        return Constraint(
            f"look forward, node {k}",
            ca.vertcat(head_rot[2, 2], head_rot[2, 0]),
            np.array([0.7, -LOOK_FORWARD_MAX_SIN]),
            np.array([np.inf, LOOK_FORWARD_MAX_SIN]),
        )

    def _clearance(self, where: str, world_points: Any) -> Constraint:
        """Collision clearances of the task's pairs from the world positions of their points."""
        column = self._point_column
        clear = self.collisions.clearances({p: world_points[:, i] for p, i in column.items()})
        return Constraint(
            f"collision avoidance, {where}",
            clear,
            np.zeros(clear.shape[0]),
            np.full(clear.shape[0], np.inf),
        )

    def _dense_check(self, k: int) -> bool:
        """Whether the interval after node ``k`` lies where the task checks collisions densely."""
        span = self.task.dense_collision
        shares = self.grid.times[k : k + 2] / self.grid.duration
        return span is not None and all(_within(float(s), span) for s in shares)

    def _rifle_continuity_constraints(self, q_nodes: Any) -> list[Constraint]:
        """Continuity of the rifle's motion where its attachment changes (seed sec. 6.9).

        At the first node of the new attachment the rifle is where the old one held it: the
        same rifle frame origin, and the same orientation: the skew part of ``R_old^T R_new``
        vanishes (three independent rows near the solution), and, since it vanishes at a half
        turn too, the cosine of the angle between the two, ``(trace - 1) / 2``, stays positive.
        Both hands hold the rifle then.
        """
        out = []
        for k, old, new in self.handovers():
            q = q_nodes[k, :].T
            p_old, r_old = self.dyns[old].body_pose(q, RIFLE_BODY)
            p_new, r_new = self.dyns[new].body_pose(q, RIFLE_BODY)
            rel = r_old.T @ r_new
            skew = 0.5 * ca.vertcat(
                rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]
            )
            cos = 0.5 * (ca.trace(rel) - 1.0)
            out.append(
                Constraint(
                    f"rifle continuity, attachment {old} to {new}, node {k}",
                    ca.vertcat(p_old - p_new, skew, cos),
                    np.zeros(7),
                    np.array([0.0] * 6 + [np.inf]),
                )
            )
        return out

    def _bore(self, pose: dict[str, tuple[Any, Any]]) -> Any:
        """Unit vector from the rear to the front sight (the rifle is rigid)."""
        rear, _ = pose["rifle_rear_sight"]
        front, _ = pose["rifle_front_sight"]
        return (front - rear) / self.human.rifle.spec.sight_radius

    def _left_hand_rows(
        self, pose: dict[str, tuple[Any, Any]], bore: Any, suffix: str
    ) -> list[Constraint]:
        """Left palm almost up; the left hand across the rifle unless the task says not."""
        _, hand_rot = pose["left_grasp"]
        _, palm_rot = pose["left_palm_area"]
        palm_out = -palm_rot[:, 2]  # e3 points into the hand; the palm faces -e3
        rows = [
            Constraint(f"left palm up{suffix}", palm_out[2], np.array([0.5]), np.array([np.inf]))
        ]
        if self.task.left_hand_across:
            rows.append(
                Constraint(
                    f"left hand across the rifle{suffix}",
                    ca.dot(hand_rot[:, 2], bore),
                    np.array([-0.35]),
                    np.array([0.35]),
                )
            )
        return rows

    def _ground_line(self, rear: Any) -> Any:
        u = self.p[:2] - rear[:2]
        return u / ca.norm_2(u)

    def _azimuth_constraints(self) -> list[Constraint]:
        if self.config.azimuth_deg is None:
            return []
        a = np.deg2rad(self.config.azimuth_deg)
        _, foot_rot = self.poses[-1][f"{self.task.foot_area}_area"]
        e1 = foot_rot[:, 0]
        u = self._ground_line(self.poses[-1]["rifle_rear_sight"][0])
        cross = _cross_z(e1, u)  # sin of the angle of the foot right of the line
        dot = e1[0] * u[0] + e1[1] * u[1]
        return [
            Constraint(
                "left foot azimuth",
                ca.vertcat(
                    cross * np.cos(a) - dot * np.sin(a), dot * np.cos(a) + cross * np.sin(a)
                ),
                np.array([0.0, 0.0]),
                np.array([0.0, np.inf]),
            )
        ]

    def _bounds(
        self, joint_lo: NDArray[np.float64], joint_hi: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        nc, n_nodes, n_areas = self.grid.n_control, self.grid.n_nodes, len(self.area_names)
        # Pelvis down to 2 cm (prone); pitch within 83 deg: the Z-Y-X angles are singular at 90.
        base_lo = np.array([-5.0, -5.0, 0.02, -2 * np.pi, -1.45, -1.3])
        base_hi = np.array([5.0, 5.0, 2.0, 2 * np.pi, 1.45, 1.3])
        lo = np.concatenate([base_lo, joint_lo])
        hi = np.concatenate([base_hi, joint_hi])
        control_lo, control_hi = np.tile(lo, (nc, 1)), np.tile(hi, (nc, 1))
        # The static start and end make the first three control points equal (c0 = c1 = c2,
        # the start rows of b1 and b2) and the last three: a box bound on all three is one
        # bound three times wherever the motion starts or ends on a joint limit (the standing
        # knees and elbows at 0), dependent active constraints whose multipliers then grow
        # without bound and stall the interior point method near the solution. So only c0 and
        # the last control point keep their bounds, and c0 none where the start posture fixes
        # it (its row keeps it in range).
        grid = self.grid
        first = np.flatnonzero(np.abs(np.vstack([grid.b1[0], grid.b2[0]])).sum(0) > 1e-9)
        last = np.flatnonzero(np.abs(np.vstack([grid.b1[-1], grid.b2[-1]])).sum(0) > 1e-9)
        equal = [c for c in (*first, *last) if c not in (0, nc - 1)]
        control_lo[equal] = -np.inf
        control_hi[equal] = np.inf
        fixed = self._start_dofs()
        control_lo[0, fixed] = -np.inf
        control_hi[0, fixed] = np.inf
        lbx = [control_lo.T.ravel()]  # control is (nc, nv), vec() stacks columns
        ubx = [control_hi.T.ravel()]
        w_lo = np.full((6 * n_areas, n_nodes), -np.inf)
        w_hi = np.full((6 * n_areas, n_nodes), np.inf)
        for a in range(n_areas):
            off = ~self.active[:, a]
            w_lo[6 * a : 6 * a + 6, off] = 0.0
            w_hi[6 * a : 6 * a + 6, off] = 0.0
        lbx.append(w_lo.T.ravel())  # vec() of (6n, n_nodes) is column-major
        ubx.append(w_hi.T.ravel())
        n_support = self.x.shape[0] - self.n_control_vars - 6 * n_areas * n_nodes
        lbx.append(np.zeros(n_support))
        ubx.append(np.ones(n_support))
        return np.concatenate(lbx), np.concatenate(ubx)

    def lagrangian_nodes(self) -> tuple[NDArray[np.int_], NDArray[np.int_]]:
        """The time node of each constraint row and of each objective term, by its variables.

        A wrench or support weight belongs to its node's time, a control point to the mean
        time of its B-spline basis over the nodes; a row or term is at the mean time of the
        variables it depends on, and belongs to the node nearest to it (node 0 when it depends
        on none). Returns ``(row_nodes (m,), term_nodes (len(objective_terms),))``.
        """
        grid, nv = self.grid, self.nv
        n_areas = len(self.area_names)
        basis = np.abs(grid.b0)  # (n_nodes, n_control)
        control_times = (basis * grid.times[:, None]).sum(0) / basis.sum(0)
        var_times = np.concatenate(
            [
                np.tile(control_times, nv),  # vec() of control (nc, nv) stacks columns
                np.repeat(grid.times, 6 * n_areas),
                np.repeat(grid.times, self.n_support_corners),
            ]
        )

        def nodes_of(expr: Any) -> NDArray[np.int_]:
            colind, rows = (np.asarray(v) for v in ca.jacobian_sparsity(expr, self.x).get_ccs())
            cols = np.repeat(np.arange(self.x.shape[0]), np.diff(colind))
            count = np.bincount(rows, minlength=expr.shape[0])
            total = np.bincount(rows, weights=var_times[cols], minlength=expr.shape[0])
            times = np.where(count > 0, total / np.maximum(count, 1), grid.times[0])
            return np.abs(times[:, None] - grid.times[None, :]).argmin(axis=1)

        return nodes_of(self.g), nodes_of(ca.vertcat(*self.objective_terms))

    # Numeric helpers ---------------------------------------------------------------------
    def pack(
        self, control: NDArray[np.float64], wrench: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Decision vector from control points ``(nc, nv)`` and scaled wrenches ``(6n, N)``.

        The ZMP method's support weights start uniform over each node's corners.
        """
        support = [np.full(n, 1.0 / n) for n in self.n_support_corners if n]
        if self.config.contact != "zmp":
            support = []
        return np.concatenate([control.T.ravel(), wrench.T.ravel(), *support])

    def unpack(self, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Control points ``(nc, nv)`` and scaled local wrenches ``(6 n_areas, n_nodes)``."""
        nc, nv = self.grid.n_control, self.nv
        control = x[: nc * nv].reshape(nv, nc).T
        n_wrench = 6 * len(self.area_names) * self.grid.n_nodes
        wrench = x[nc * nv : nc * nv + n_wrench].reshape(self.grid.n_nodes, -1).T
        return control, wrench

    def handovers(self) -> list[tuple[int, int, int]]:
        """Nodes where the rifle attachment changes: ``(node, old type, new type)``."""
        att = self.node_attachment
        return [(k, att[k - 1], att[k]) for k in range(1, len(att)) if att[k] != att[k - 1]]

    def initial_guess(
        self,
        final_qpos: NDArray[np.float64],
        waypoints: Mapping[int, NDArray[np.float64]] | None = None,
    ) -> NDArray[np.float64]:
        """Smooth interpolation from the start posture to ``final_qpos``, weight on the feet.

        A standing start is first turned and moved on the ground so that its first
        ground-fixed area (the task's foot) lies where ``final_qpos`` puts it; then the whole
        guess is moved so that it starts where the avatar stands.

        ``waypoints`` (``qpos`` by node, e.g. both hands on the rifle at each hand-over)
        makes the guess pass through those postures at those nodes, easing in and out of
        each; from a given start only.
        """
        if waypoints:
            return self._guess_through(final_qpos, waypoints)
        final = coordinates_from_qpos(final_qpos, self.base)
        if self.task.start == "standing":
            start = coordinates_from_qpos(self._aligned_start(final_qpos), self.base)
            assert self.start_qpos is not None  # set in __post_init__
            shift = self.start_qpos[:2] - start[:2]  # the whole guess moves to the start spot
            start[:2] += shift
            final[:2] += shift
        elif self.task.start == "given":
            assert self.start_qpos is not None  # set in __post_init__
            start = coordinates_from_qpos(self.start_qpos, self.base)
        else:
            start = final.copy()
        final[3] = start[3] + np.arctan2(np.sin(final[3] - start[3]), np.cos(final[3] - start[3]))
        s = self.grid.times / self.grid.duration
        # The upper body reaches its final configuration (rifle up, left hand under it) by the
        # end of the first contact phase; the base and legs then move, to be in their final
        # configuration by the start of the next-to-last phase (when the last feet land).
        phases = self.task.phases
        legs_done = phases[-2].start if len(phases) >= 3 else 1.0
        legs_start = phases[0].end if len(phases) >= 3 else 0.0
        upper_done = legs_start if legs_start > 0 else 1.0
        blend_all = _smoothstep(np.clip(s / upper_done, 0.0, 1.0))
        blend_legs = _smoothstep(np.clip((s - legs_start) / (legs_done - legs_start), 0.0, 1.0))
        blend = np.repeat(blend_all[:, None], self.nv, axis=1)
        lower = [0, 1, 2, 3, 4, 5] + [
            N_BASE + i
            for i, name in enumerate(JOINT_NAMES)
            if any(p in name for p in _LEG_JOINT_PARTS)
        ]
        blend[:, lower] = blend_legs[:, None]
        values = start[None, :] + blend * (final - start)[None, :]
        control = self.grid.fit(values)
        control[:3], control[-3:] = start, final  # exactly static at both ends
        return self.pack(control, self._wrench_guess())

    def _wrench_guess(self) -> NDArray[np.float64]:
        """Scaled wrenches of a guess: body weight shared evenly by the areas down."""
        wrench = np.zeros((6 * len(self.area_names), self.grid.n_nodes))
        for k in range(self.grid.n_nodes):
            n_on = max(1, int(self.active[k].sum()))
            for a in np.flatnonzero(self.active[k]):
                wrench[6 * a + 2, k] = 1.0 / n_on
        return wrench

    def _guess_through(
        self, final_qpos: NDArray[np.float64], waypoints: Mapping[int, NDArray[np.float64]]
    ) -> NDArray[np.float64]:
        """The guess through ``waypoints``: eased segments from knot to knot, static ends."""
        if self.task.start != "given" or self.start_qpos is None:
            raise ValueError("a guess through waypoints needs a given start posture")
        last = self.grid.n_nodes - 1
        if any(not 0 < k < last for k in waypoints):
            raise ValueError(f"waypoint nodes must lie strictly between 0 and {last}")
        knots = [(0, self.start_qpos), *sorted(waypoints.items()), (last, final_qpos)]
        coords = [coordinates_from_qpos(np.asarray(q, dtype=float), self.base) for _, q in knots]
        for i in range(1, len(coords)):  # heading unwrapped knot to knot
            turn = coords[i][3] - coords[i - 1][3]
            coords[i][3] = coords[i - 1][3] + np.arctan2(np.sin(turn), np.cos(turn))
        values = np.zeros((self.grid.n_nodes, self.nv))
        for (k0, _), (k1, _), a, b in zip(knots, knots[1:], coords, coords[1:], strict=False):
            share = _smoothstep((np.arange(k0, k1 + 1) - k0) / (k1 - k0))
            values[k0 : k1 + 1] = a[None, :] + share[:, None] * (b - a)[None, :]
        # Exactly static at both ends (three equal control points each); the others fit the
        # node postures in the least-squares sense within the joint ranges (the control points
        # are bounded: an unbounded fit overshoots near postures at their limits, and IPOPT
        # would start from the guess pushed back into its bounds).
        nc = self.grid.n_control
        lo = self.lbx[: nc * self.nv].reshape(self.nv, nc)[:, 0]
        hi = self.ubx[: nc * self.nv].reshape(self.nv, nc)[:, 0]
        basis = self.grid.b0
        control = np.zeros((nc, self.nv))
        control[:3] = np.clip(coords[0], lo, hi)
        control[-3:] = np.clip(coords[-1], lo, hi)
        rest = values - basis[:, :3] @ control[:3] - basis[:, -3:] @ control[-3:]
        for i in range(self.nv):
            fit = lsq_linear(basis[:, 3:-3], rest[:, i], bounds=(lo[i], hi[i]))
            control[3:-3, i] = fit.x
        return self.pack(control, self._wrench_guess())

    def _aligned_start(self, final_qpos: NDArray[np.float64]) -> NDArray[np.float64]:
        import mujoco

        model = self.human.mj_model
        data = mujoco.MjData(model)
        site = f"{self.task.foot_area}_area"

        def foot_pose(qpos: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
            data.qpos[:] = qpos
            mujoco.mj_kinematics(model, data)
            rot = data.site(site).xmat.reshape(3, 3)
            return data.site(site).xpos[:2].copy(), float(np.arctan2(rot[1, 0], rot[0, 0]))

        assert self.start_qpos is not None  # set in __post_init__
        start = coordinates_from_qpos(self.start_qpos, self.base)
        p_start, yaw_start = foot_pose(self.start_qpos)
        p_final, yaw_final = foot_pose(final_qpos)
        turn = yaw_final - yaw_start
        c, s = np.cos(turn), np.sin(turn)
        rot = np.array([[c, -s], [s, c]])
        start[:2] = p_final + rot @ (start[:2] - p_start)
        start[3] += turn
        return qpos_from_coordinates(start, self.base)
