"""The end postures of the stand-to-prone-to-aim task (seed ch. 6) on the real MuJoCo model.

Each posture is checked against its goals measured directly on the model, not through the
tasks that built it: the contact areas down (centre on the ground, normal up or within the
cone of a rounded area), the kept areas where the posture before left them, nothing below the
ground, joints within range, the centre of mass over the support polygon and, aiming prone,
the sight line on the target with the body line at an angle to the line of fire.
"""

from __future__ import annotations

from dataclasses import replace

import mujoco
import numpy as np
import pytest
from scipy.spatial import Delaunay

from predyn.envs.human.avatar import load_avatar
from predyn.envs.human.contact_areas import GROUND_SITES, ROUNDED_CONTACT_CONE_DEG
from predyn.envs.human.model import HumanModel
from predyn.envs.human.poses import (
    PRONE_TARGET_M,
    SUPPORT_BUTT_HEIGHT_M,
    SUPPORT_PELVIS_MAX_HEIGHT_M,
    AxesAligned,
    HeightBounds,
    PointsApart,
    SiteAxisCone,
    joints_within_range,
    kneeling_on_both_knees_pose,
    knees_down,
    prone_aim_pose,
    prone_postures,
    rifle_hold_tasks,
    supported_pose,
)
from predyn.envs.human.rifle import Rifle

AVATARS = ("santos", "sophia")
ATTACHMENT = {"kneeling_on_both_knees": 2, "prone_support": 2, "prone_aim": 1}
AREAS_DOWN = {
    "kneeling_on_both_knees": (
        "left_toe_area",
        "right_toe_area",
        "left_knee_area",
        "right_knee_area",
        "rifle_butt_area",
    ),
    "prone_support": ("left_knee_area", "right_knee_area", "left_palm_area", "right_elbow_area"),
    "prone_aim": (
        "left_knee_area",
        "right_knee_area",
        "left_hip_area",
        "right_hip_area",
        "left_elbow_area",
        "right_elbow_area",
    ),
}
FLAT_AREAS = ("left_toe_area", "right_toe_area", "left_palm_area")
KNEES = ("left_knee_area", "right_knee_area")
HEIGHT_TOLERANCE_M = 0.01
FLAT_NORMAL_TOLERANCE_DEG = 2.0
KEPT_TOLERANCE_M = 0.01
PENETRATION_TOLERANCE_M = 0.005
SIGHT_TOLERANCE_DEG = 1.0


def _model(human: HumanModel, attachment: int) -> mujoco.MjModel:
    return replace(human, rifle=replace(human.rifle, attachment=attachment)).mj_model


def _forward(model, qpos):
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    return data


def _site(model, data, name):
    return data.site_xpos[model.site(name).id].copy()


def _normal(model, data, name):
    return data.site_xmat[model.site(name).id].reshape(3, 3)[:, 2].copy()


def _angle_deg(a, b):
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b))))


def _corners(model, data, name):
    """Ground projection of the four corners of a contact area's box site: (4, 2)."""
    sid = model.site(name).id
    rot = data.site_xmat[sid].reshape(3, 3)
    half = model.site_size[sid][:2]
    return np.array(
        [
            (data.site_xpos[sid] + rot @ np.array([sx * half[0], sy * half[1], 0.0]))[:2]
            for sx in (-1, 1)
            for sy in (-1, 1)
        ]
    )


@pytest.fixture(scope="module", params=AVATARS)
def chain(request):
    human = HumanModel(load_avatar(request.param))
    poses = prone_postures(human)
    measured = {}
    for name, pose in poses.items():
        model = _model(human, ATTACHMENT[name])
        measured[name] = (model, _forward(model, pose.qpos))
    return human, poses, measured


def test_the_chain_has_three_postures_that_meet_their_tolerances(chain):
    _, poses, _ = chain
    assert list(poses) == ["kneeling_on_both_knees", "prone_support", "prone_aim"]
    for name, pose in poses.items():
        assert pose.result.success, (name, pose.result.errors)


@pytest.mark.parametrize("name", list(AREAS_DOWN))
def test_contact_areas_are_down(chain, name):
    _, _, measured = chain
    model, data = measured[name]
    up = np.array([0.0, 0.0, 1.0])
    for area in AREAS_DOWN[name]:
        assert abs(_site(model, data, area)[2]) < HEIGHT_TOLERANCE_M, (name, area)
        tilt = _angle_deg(_normal(model, data, area), up)
        limit = FLAT_NORMAL_TOLERANCE_DEG if area in FLAT_AREAS else ROUNDED_CONTACT_CONE_DEG + 1.0
        assert tilt < limit, (name, area, tilt)


def test_kept_areas_stay_where_the_posture_before_left_them(chain):
    human, poses, measured = chain
    stand = _forward(human.mj_model, human.standing_qpos())
    model, data = measured["kneeling_on_both_knees"]
    for toe in ("left_toe_area", "right_toe_area"):
        standing_xy = _site(human.mj_model, stand, toe)[:2]
        assert np.linalg.norm(_site(model, data, toe)[:2] - standing_xy) < KEPT_TOLERANCE_M
    for before, after in (
        ("kneeling_on_both_knees", "prone_support"),
        ("prone_support", "prone_aim"),
    ):
        (m0, d0), (m1, d1) = measured[before], measured[after]
        for knee in KNEES:
            moved = np.linalg.norm(_site(m1, d1, knee)[:2] - _site(m0, d0, knee)[:2])
            assert moved < KEPT_TOLERANCE_M, (after, knee, moved)


@pytest.mark.parametrize("name", list(AREAS_DOWN))
def test_nothing_is_below_the_ground_and_joints_are_in_range(chain, name):
    human, poses, measured = chain
    model, data = measured[name]
    for site in GROUND_SITES:
        assert _site(model, data, site)[2] >= -PENETRATION_TOLERANCE_M, (name, site)
    for attachment in (1, 2, 3):  # the same joints whatever hand holds the rifle
        assert joints_within_range(_model(human, attachment), poses[name].qpos)


@pytest.mark.parametrize("name", list(AREAS_DOWN))
def test_centre_of_mass_is_over_the_support_polygon(chain, name):
    _, _, measured = chain
    model, data = measured[name]
    corners = np.vstack([_corners(model, data, area) for area in AREAS_DOWN[name]])
    com = data.subtree_com[0][:2]
    assert Delaunay(corners).find_simplex(com) >= 0, (name, com)


def test_rifle_butt_is_planted_ahead_on_the_line_from_the_right_knee_to_the_target(chain):
    human, _, measured = chain
    model, data = measured["kneeling_on_both_knees"]
    knee = _site(model, data, "right_knee_area")[:2]
    butt = _site(model, data, "rifle_butt_area")[:2]
    line = np.asarray(PRONE_TARGET_M[:2]) - knee
    line /= np.linalg.norm(line)
    offset = butt - knee
    assert abs(line[0] * offset[1] - line[1] * offset[0]) < HEIGHT_TOLERANCE_M  # on the line
    assert np.dot(offset, line) > 0.3 * human.avatar.stature_m / 1.75  # well out in front
    # Heels up, toes bent back, the firer low on his knees.
    assert _site(model, data, "left_heel_area")[2] > 0.1
    assert data.xpos[model.body("pelvis").id][2] < 0.5


def test_low_support_lowers_the_hip_and_lifts_the_rifle_butt(chain):
    human, poses, measured = chain
    model, data = measured["prone_support"]
    k = human.avatar.stature_m / 1.75
    assert data.xpos[model.body("pelvis").id][2] <= SUPPORT_PELVIS_MAX_HEIGHT_M * k + 0.01
    assert _site(model, data, "rifle_butt")[2] >= SUPPORT_BUTT_HEIGHT_M * k - 0.005
    assert _site(model, data, "left_palm_area")[0] > _site(model, data, "left_knee_area")[0]


def test_aiming_prone_puts_the_sights_on_the_target(chain):
    _, poses, measured = chain
    model, data = measured["prone_aim"]
    rear = _site(model, data, "rifle_rear_sight")
    front = _site(model, data, "rifle_front_sight")
    eye = _site(model, data, "cyclopean_eye")
    target = np.asarray(PRONE_TARGET_M)
    assert _angle_deg(front - rear, target - rear) < SIGHT_TOLERANCE_DEG
    assert _angle_deg(rear - eye, target - rear) < SIGHT_TOLERANCE_DEG
    assert (
        np.linalg.norm(
            _site(model, data, "rifle_butt") - _site(model, data, "right_shoulder_pocket")
        )
        < HEIGHT_TOLERANCE_M
    )
    assert poses["prone_aim"].result.errors["sight_line"] < SIGHT_TOLERANCE_DEG


def test_body_line_is_at_an_angle_to_the_line_of_fire(chain):
    _, poses, measured = chain
    model, data = measured["prone_aim"]
    spine = data.xmat[model.body("pelvis").id].reshape(3, 3)[:, 2]
    assert spine[2] < np.sin(np.radians(40.0))  # lying, not sitting up
    heading = np.degrees(np.arctan2(spine[1], spine[0]))
    pelvis = data.xpos[model.body("pelvis").id][:2]
    bearing = np.degrees(np.arctan2(PRONE_TARGET_M[1] - pelvis[1], PRONE_TARGET_M[0] - pelvis[0]))
    angle = (heading - bearing + 180.0) % 360.0 - 180.0
    assert -70.0 <= angle <= -15.0  # legs to the left of the line of fire
    assert poses["prone_aim"].extra["body_angle_deg"] == pytest.approx(angle, abs=1e-6)


def test_keep_moves_a_foot_and_adds_areas():
    human = HumanModel()
    keep = {"left_toe_area": (0.25, 0.15)}
    pose = kneeling_on_both_knees_pose(human, keep=keep)
    assert pose.result.success, pose.result.errors
    model = _model(human, 2)
    data = _forward(model, pose.qpos)
    assert np.linalg.norm(_site(model, data, "left_toe_area")[:2] - (0.25, 0.15)) < 0.005
    assert abs(_site(model, data, "left_toe_area")[2]) < 0.005


@pytest.mark.slow
def test_a_larger_body_angle_guess_turns_the_body_further():
    human = HumanModel()
    poses = prone_postures(human)
    knees = knees_down(human, poses["prone_support"])
    wide = prone_aim_pose(human, keep=knees, heading_deg=-50.0)
    assert wide.result.success, wide.result.errors
    assert wide.extra["body_angle_deg"] < poses["prone_aim"].extra["body_angle_deg"] - 5.0


def test_one_sided_task_jacobians_match_finite_differences():
    human = HumanModel()
    model = human.mj_model
    rng = np.random.default_rng(1)
    q = human.standing_qpos()
    q[7:] = rng.uniform(-0.3, 0.3, model.nq - 7)
    q[3:7] = (0.9, 0.1, -0.2, 0.3)
    q[3:7] /= np.linalg.norm(q[3:7])
    tasks = [  # each active (outside its bounds) at q
        SiteAxisCone("cone", 1.0, None, "head_top", (0.0, 0.0, 1.0), (1.0, 0.0, 0.2), 5.0),
        SiteAxisCone(
            "body_cone", 1.0, None, "", (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), 5.0, body="pelvis"
        ),
        HeightBounds("above", 1.0, None, ("left_grasp", "rifle_muzzle"), lower=3.0),
        HeightBounds("below", 1.0, None, ("head_top",), upper=0.2),
        PointsApart("apart", 1.0, None, ("rifle_butt", "left_grasp"), ("head_top",), 5.0),
        AxesAligned(
            "axes",
            1.0,
            None,
            site_a="left_grasp",
            body_b="rifle",
            axes=(((0.0, 0.0, -1.0), (1.0, 0.0, 0.0)), ((0.0, -1.0, 0.0), (0.0, 0.0, 1.0))),
        ),
    ]
    data = mujoco.MjData(model)
    eps = 1e-6

    def residual(task, qpos):
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        return task.residual(model, data)

    for task in tasks:
        r, jac = residual(task, q)
        assert np.all(r != 0.0), task.name
        numeric = np.zeros_like(jac)
        for i in range(model.nv):
            dv = np.zeros(model.nv)
            dv[i] = eps
            qp, qm = q.copy(), q.copy()
            mujoco.mj_integratePos(model, qp, dv, 1.0)
            mujoco.mj_integratePos(model, qm, -dv, 1.0)
            numeric[:, i] = (residual(task, qp)[0] - residual(task, qm)[0]) / (2 * eps)
        np.testing.assert_allclose(jac, numeric, atol=1e-6, err_msg=task.name)


def test_one_sided_tasks_are_zero_when_met():
    human = HumanModel()
    model = human.mj_model
    data = _forward(model, human.standing_qpos())
    met = [
        SiteAxisCone("cone", 1.0, 1.0, "head_top", half_angle_deg=10.0),
        HeightBounds("bounds", 1.0, 0.005, ("head_top", "left_grasp"), lower=0.0, upper=2.0),
        PointsApart("apart", 1.0, 0.005, ("left_grasp",), ("right_grasp",), 0.1),
    ]
    for task in met:
        r, jac = task.residual(model, data)
        assert np.all(r == 0.0) and np.all(jac == 0.0), task.name
        assert task.error(model, data) == 0.0, task.name


@pytest.mark.parametrize(("holding", "taking"), [(2, 3), (3, 1)])
def test_at_a_hand_over_both_attachments_put_the_rifle_in_the_same_place(holding, taking):
    """The two holds of a hand-over (seed sec. 6.9), measured on the two MJCF models.

    The posture is solved on the model of the old attachment; on the model of the new one, where
    the rifle hangs from the other hand, MuJoCo must put it in the same place.
    """
    human = HumanModel()
    poses = prone_postures(human)
    areas = AREAS_DOWN["prone_aim"]
    down = {a: tuple(v) for a, v in _ground_xy(human, poses["prone_aim"].qpos, areas).items()}
    # As aim while prone uses it: knees and right elbow where they are, hips and left elbow
    # near where they are.
    keep = {a: xy for a, xy in down.items() if "knee" in a or a == "right_elbow_area"}
    pose = supported_pose(
        human, holding, poses["prone_aim"].qpos, areas, keep, near=down, taking=taking
    )
    # The spine and wrists reach their ranges: the holds are met nearly, not exactly (the
    # solver's continuity rows finish the job).
    assert pose.result.errors[f"{_side(taking)}_hand_holds_{_point(taking)}"] < 3.0
    assert pose.result.errors[f"{_side(taking)}_hand_at_{_point(taking)}"] < 0.03
    frames = []
    for attachment in (holding, taking):
        model = _model(human, attachment)
        data = _forward(model, pose.qpos)
        frames.append((data.body("rifle").xpos.copy(), data.body("rifle").xmat.reshape(3, 3)))
    (p_old, r_old), (p_new, r_new) = frames
    assert np.linalg.norm(p_old - p_new) < 0.04
    turn = np.degrees(np.arccos(np.clip((np.trace(r_old.T @ r_new) - 1.0) / 2.0, -1.0, 1.0)))
    assert turn < 4.0
    model = _model(human, holding)
    data = _forward(model, pose.qpos)
    for name in areas:
        assert abs(_site(model, data, name)[2]) < 2 * HEIGHT_TOLERANCE_M, name


@pytest.mark.parametrize(("holding", "taking"), [(1, 2), (2, 3), (3, 1), (1, 3)])
def test_hold_residuals_are_the_rifle_jump_between_the_two_models(holding, taking):
    """At any posture, the hold tasks' residuals are how far the rifle jumps between the MJCF
    models of the two attachments: its held point, and its axes, in the two models."""
    human = HumanModel()
    rng = np.random.default_rng(holding * 10 + taking)
    old, new = _model(human, holding), _model(human, taking)
    tasks = rifle_hold_tasks(replace(human, rifle=replace(human.rifle, attachment=holding)), taking)
    point = f"rifle_{_point(taking)}"
    for _ in range(5):
        q = human.standing_qpos()
        q[7:] = rng.uniform(-0.5, 0.5, old.nq - 7)
        d_old, d_new = _forward(old, q), _forward(new, q)
        r_pos, _ = tasks[0].residual(old, d_old)
        np.testing.assert_allclose(r_pos, _site(new, d_new, point) - _site(old, d_old, point),
                                   atol=1e-9)
        r_axes, _ = tasks[1].residual(old, d_old)
        r_old, r_new = (d.body("rifle").xmat.reshape(3, 3) for d in (d_old, d_new))
        jump = np.concatenate([r_new[:, 0] - r_old[:, 0], r_new[:, 2] - r_old[:, 2]])
        np.testing.assert_allclose(r_axes, jump, atol=1e-9)


def _side(attachment: int) -> str:
    return Rifle(attachment=attachment).hold_frame()[0]


def _point(attachment: int) -> str:
    return Rifle(attachment=attachment).hold_frame()[1]


def _ground_xy(human, qpos, areas):
    model = _model(human, 1)
    data = _forward(model, qpos)
    return {a: _site(model, data, a)[:2] for a in areas}


def test_type_3_holds_the_barrel_from_below_palm_up():
    """Attachment type 3 (left hand on the barrel, table 6.8): under it, fingers along the bore,
    the palm up and rolled toward the rifle's right by ``BARREL_PALM_ROLL_DEG``."""
    from predyn.envs.human.rifle import BARREL_PALM_ROLL_DEG

    human = HumanModel()
    model = _model(human, 3)
    data = _forward(model, human.standing_qpos())
    rifle = data.body("rifle").xmat.reshape(3, 3)
    palm_out = -_normal(model, data, "left_palm_area")
    assert _angle_deg(palm_out, rifle[:, 2]) == pytest.approx(BARREL_PALM_ROLL_DEG, abs=1.0)
    assert np.dot(palm_out, rifle[:, 1]) < 0.0  # toward the rifle's right (-y)
    assert abs(np.dot(palm_out, rifle[:, 0])) < 0.02  # square to the bore
    # The barrel's axis runs through the grasp, on the palm's side of the hand: above it.
    hand_to_barrel = _site(model, data, "rifle_handguard") - data.body("left_hand").xpos
    assert np.dot(hand_to_barrel, rifle[:, 2]) > 0.01
