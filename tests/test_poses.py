"""Inverse kinematics and the named aiming postures, on the real MuJoCo model."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from predyn.envs.human.joints import JOINT_INDEX
from predyn.envs.human.model import HumanModel
from predyn.envs.human.poses import (
    ANGLE_TOLERANCE_DEG,
    EYE_RELIEF_M,
    KNEELING_TARGET_M,
    POSITION_TOLERANCE_M,
    STANDING_TARGET_M,
    BodyPoint,
    CenterOfMassOver,
    InvalidTask,
    PointCoincidence,
    PointDistance,
    PointTarget,
    SightLine,
    SiteAxis,
    joints_within_range,
    kneeling_aim_pose,
    solve_ik,
    standing_aim,
    standing_aim_pose,
)
from predyn.envs.human.poses import _right_jacobian_so3 as right_jacobian_so3


@pytest.fixture(scope="module")
def human() -> HumanModel:
    return HumanModel()


@pytest.fixture(scope="module")
def standing(human):
    return standing_aim_pose(human)


@pytest.fixture(scope="module")
def kneeling(human):
    return kneeling_aim_pose(human)


def _forward(model, qpos):
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    return data


def _site(model, data, name):
    return data.site_xpos[model.site(name).id].copy()


def _site_axis(model, data, name, column):
    return data.site_xmat[model.site(name).id].reshape(3, 3)[:, column].copy()


def _angle_deg(a, b):
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b))))


def _feet_pinned():
    return [PointTarget("right_sole", 1.0, POSITION_TOLERANCE_M, "right_sole_area",
                        (0.036, -0.084, 0.0)),
            SiteAxis("right_sole_flat", 1.0, ANGLE_TOLERANCE_DEG, "right_sole_area"),
            PointTarget("left_sole", 1.0, POSITION_TOLERANCE_M, "left_sole_area",
                        (0.036, 0.084, 0.0)),
            SiteAxis("left_sole_flat", 1.0, ANGLE_TOLERANCE_DEG, "left_sole_area")]


def test_ik_reaches_a_hand_target(human):
    model = human.mj_model
    q0 = human.standing_qpos()
    target = tuple(_site(model, _forward(model, q0), "left_grasp") + np.array([0.25, 0.05, 0.3]))
    tasks = [*_feet_pinned(),
             PointTarget("left_hand", 1.0, POSITION_TOLERANCE_M, "left_grasp", target)]
    result = solve_ik(model, tasks, q0)
    assert result.success
    reached = _site(model, _forward(model, result.qpos), "left_grasp")
    assert np.linalg.norm(reached - np.asarray(target)) < 1e-4
    assert result.errors["left_sole"] < 1e-4
    assert joints_within_range(model, result.qpos)
    assert np.isclose(np.linalg.norm(result.qpos[3:7]), 1.0)


def test_ik_reports_an_unreachable_target(human):
    model = human.mj_model
    target = (0.0, 0.3, 3.5)  # well above the reach of a 1.75 m man with his feet down
    tasks = [*_feet_pinned(),
             PointTarget("left_hand", 1.0, POSITION_TOLERANCE_M, "left_grasp", target)]
    result = solve_ik(model, tasks, human.standing_qpos(), refinements=1, max_nfev=150)
    assert not result.success
    assert result.errors["left_hand"] > 0.5
    assert result.residual > 0.5
    assert result.joints_within_range


def test_ik_rejects_unknown_sites_and_duplicate_names(human):
    model = human.mj_model
    with pytest.raises(InvalidTask, match="no site"):
        solve_ik(model, [PointTarget("x", 1.0, None, "no_such_site")], human.standing_qpos())
    twice = [PointTarget("same", 1.0, None, "left_grasp"), PointTarget("same", 1.0, None,
                                                                       "right_grasp")]
    with pytest.raises(InvalidTask, match="unique"):
        solve_ik(model, twice, human.standing_qpos())


def test_task_jacobians_match_finite_differences(human):
    model = human.mj_model
    rng = np.random.default_rng(0)
    q = human.standing_qpos()
    q[7:] = rng.uniform(-0.3, 0.3, model.nq - 7)
    q[3:7] = (0.9, 0.1, -0.2, 0.3)
    q[3:7] /= np.linalg.norm(q[3:7])
    tasks = [
        PointTarget("p", 1.0, None, "left_grasp", (0.3, 0.2, 1.0)),
        PointCoincidence("c", 1.0, None, "rifle_butt", BodyPoint("left_thigh", (0.06, 0.0, -0.4))),
        SiteAxis("a", 1.0, None, "head_top", (0.0, 0.0, 1.0), (0.0, 0.0, 1.0)),
        SiteAxis("b", 1.0, None, "", (1.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0, 1), body="pelvis"),
        SightLine("s", 1.0, None, ("cyclopean_eye", "rifle_rear_sight", "rifle_front_sight"),
                  (10.0, 0.0, 1.5)),
        CenterOfMassOver("m", 1.0, None, ("left_sole_area", "right_knee_area")),
        PointDistance("d", 1.0, None, "cyclopean_eye", "rifle_rear_sight", 0.1),
    ]
    data = mujoco.MjData(model)
    eps = 1e-6

    def residual(task, qpos):
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        return task.residual(model, data)

    for task in tasks:
        _, jac = residual(task, q)
        numeric = np.zeros_like(jac)
        for i in range(model.nv):
            dv = np.zeros(model.nv)
            dv[i] = eps
            qp, qm = q.copy(), q.copy()
            mujoco.mj_integratePos(model, qp, dv, 1.0)
            mujoco.mj_integratePos(model, qm, -dv, 1.0)
            numeric[:, i] = (residual(task, qp)[0] - residual(task, qm)[0]) / (2 * eps)
        np.testing.assert_allclose(jac, numeric, atol=1e-6, err_msg=task.name)


def test_right_jacobian_maps_rotation_vector_rates_to_body_rates():
    """q(phi) = q0 * exp(phi) (mj_integratePos): body rate = J_r(phi) phi_dot."""
    q0 = np.array([0.8, 0.2, -0.4, 0.4])
    q0 /= np.linalg.norm(q0)
    phi = np.array([0.7, -1.1, 0.4])
    eps = 1e-6

    def quat(v):
        q = q0.copy()
        mujoco.mju_quatIntegrate(q, v, 1.0)
        return q

    numeric = np.zeros((3, 3))
    for i in range(3):
        dv = np.zeros(3)
        dv[i] = eps
        diff = np.zeros(3)
        mujoco.mju_subQuat(diff, quat(phi + dv), quat(phi - dv))  # body-frame rotation vector
        numeric[:, i] = diff / (2 * eps)
    np.testing.assert_allclose(right_jacobian_so3(phi), numeric, atol=1e-7)


def _com_inside_support(model, data, areas):
    """Whether the centre of mass lies over the convex hull of the contact areas' corners."""
    corners = []
    for area in areas:
        sid = model.site(area).id
        rot = data.site_xmat[sid].reshape(3, 3)
        half = model.site_size[sid, :2]
        for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            corners.append((data.site_xpos[sid] + rot[:, 0] * sx * half[0]
                            + rot[:, 1] * sy * half[1])[:2])
    hull = ConvexHull(np.array(corners))
    mujoco.mj_comPos(model, data)
    com = data.subtree_com[0][:2]
    return bool(np.all(hull.equations[:, :2] @ com + hull.equations[:, 2] < 0.0))


def _check_aiming(model, data, target):
    """Independent checks of the marksmanship constraints; returns the measured numbers."""
    butt = np.linalg.norm(_site(model, data, "rifle_butt")
                          - _site(model, data, "right_shoulder_pocket"))
    hand = np.linalg.norm(_site(model, data, "left_grasp") - _site(model, data, "rifle_handguard"))
    eye, rear, front = (_site(model, data, n)
                        for n in ("cyclopean_eye", "rifle_rear_sight", "rifle_front_sight"))
    to_target = np.asarray(target) - rear
    sight = max(_angle_deg(rear - eye, to_target), _angle_deg(front - rear, to_target))
    cant = np.degrees(np.arcsin(abs(_site_axis(model, data, "rifle_rear_sight", 1)[2])))
    assert butt < POSITION_TOLERANCE_M
    assert hand < POSITION_TOLERANCE_M
    assert sight < ANGLE_TOLERANCE_DEG
    assert cant < ANGLE_TOLERANCE_DEG
    # The eye is behind the rear sight, which is behind the front sight (not folded back).
    assert np.dot(rear - eye, to_target) > 0 and np.dot(front - rear, to_target) > 0
    assert abs(np.linalg.norm(rear - eye) - EYE_RELIEF_M) < POSITION_TOLERANCE_M
    return butt, hand, sight


def _check_flat(model, data, area, xy=None):
    centre = _site(model, data, area)
    assert abs(centre[2]) < POSITION_TOLERANCE_M, area
    assert _angle_deg(_site_axis(model, data, area, 2), np.array([0, 0, 1.0])) < ANGLE_TOLERANCE_DEG
    if xy is not None:
        assert np.linalg.norm(centre[:2] - np.asarray(xy)) < POSITION_TOLERANCE_M


def test_standing_aim_meets_its_tolerances(human, standing):
    model = human.mj_model
    assert standing.result.success, standing.result.errors
    assert joints_within_range(model, standing.qpos)
    data = _forward(model, standing.qpos)
    _check_flat(model, data, "left_sole_area")
    _check_flat(model, data, "right_sole_area")
    left, right = _site(model, data, "left_sole_area"), _site(model, data, "right_sole_area")
    to_target = np.asarray(STANDING_TARGET_M)[:2] - right[:2]
    to_target /= np.linalg.norm(to_target)
    assert np.dot(left[:2] - right[:2], to_target) > 0.1  # left foot forward
    assert 0.25 < np.linalg.norm(left[:2] - right[:2]) < 0.55  # about shoulder width
    _check_aiming(model, data, STANDING_TARGET_M)
    assert standing.extra["head_tilt_deg"] < 15.0
    assert _com_inside_support(model, data, ("left_sole_area", "right_sole_area"))
    for name, err in standing.result.errors.items():
        task = next(t for t in standing.tasks if t.name == name)
        if task.tolerance is not None:
            assert err < task.tolerance, name


def test_standing_aim_returns_the_same_qpos(human, standing):
    np.testing.assert_allclose(standing_aim(human), standing.qpos)


def test_kneeling_aim_meets_its_tolerances(human, kneeling):
    model = human.mj_model
    assert kneeling.result.success, kneeling.result.errors
    assert joints_within_range(model, kneeling.qpos)
    data = _forward(model, kneeling.qpos)
    _check_flat(model, data, "left_sole_area", (0.0, 0.0))
    _check_flat(model, data, "right_toe_area")  # ball of the right foot on the ground
    assert abs(_site(model, data, "right_knee_area")[2]) < POSITION_TOLERANCE_M
    assert kneeling.qpos[7 + JOINT_INDEX["right_toe_flexion"]] < np.radians(-45)  # toes up
    assert kneeling.qpos[7 + JOINT_INDEX["right_knee_flexion"]] > np.radians(120)
    assert kneeling.result.errors["left_elbow_on_left_knee"] < POSITION_TOLERANCE_M
    # The pelvis is low and the buttock near the right heel (a goal, not a constraint).
    assert data.xpos[model.body("pelvis").id][2] < 0.45
    assert kneeling.result.errors["buttock_on_right_heel"] < 0.12
    _check_aiming(model, data, KNEELING_TARGET_M)
    assert kneeling.extra["head_tilt_deg"] < 35.0
    assert _com_inside_support(model, data,
                               ("left_sole_area", "right_knee_area", "right_toe_area"))


@pytest.mark.parametrize("target", [(6.0, 6.0, 2.5), (-3.0, 8.0, 0.5)])
def test_standing_aim_turns_to_other_targets(human, target):
    pose = standing_aim_pose(human, target)
    assert pose.result.success, pose.result.errors
    _check_aiming(human.mj_model, _forward(human.mj_model, pose.qpos), target)
