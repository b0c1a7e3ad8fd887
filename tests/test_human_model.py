"""The digital human: one MJCF loaded by MuJoCo and Pinocchio, and its anthropometry."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from predyn.envs.human.anthropometry import (
    DE_LEVA_1996,
    Inertia,
    combine,
    remove_part,
    split_along,
    total_mass_share,
)
from predyn.envs.human.avatar import Avatar, builtin_avatars, load_avatar
from predyn.envs.human.joints import JOINT_NAMES, JOINTS, joint, torque_limits
from predyn.envs.human.model import NQ, NV, HumanModel
from predyn.envs.human.rifle import Rifle
from predyn.envs.human.skeleton import build_body_plan

AVATARS = ["santos", "santos_a", "santos_c", "sophia"]


@pytest.fixture(
    scope="module", params=[("santos", 1), ("sophia", 1), ("santos_a", 2), ("santos_c", 3)]
)
def human(request):
    name, attachment = request.param
    return HumanModel(load_avatar(name), Rifle(attachment=attachment))


def _random_state(model, rng):
    qpos = np.zeros(model.nq)
    qpos[:3] = rng.normal(size=3)
    quat = rng.normal(size=4)
    qpos[3:7] = quat / np.linalg.norm(quat)
    lo, hi = model.jnt_range[1:, 0], model.jnt_range[1:, 1]
    qpos[7:] = rng.uniform(lo, hi)
    return qpos, rng.normal(size=model.nv) * 2.0, rng.normal(size=model.nv) * 5.0


def _unconstrained(human):
    model = human.mj_model
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    return model


def test_sizes_and_names(human):
    model = human.mj_model
    assert (model.nq, model.nv) == (NQ, NV) == (56, 55)
    assert [model.joint(i).name for i in range(1, model.njnt)] == list(JOINT_NAMES)
    assert [model.actuator(i).name for i in range(model.nu)] == list(JOINT_NAMES)
    assert (human.pin_model.nq, human.pin_model.nv) == (NQ, NV)


def test_mass_and_com_agree(human):
    model = _unconstrained(human)
    data = mujoco.MjData(model)
    pmodel = human.pin_model
    pdata = pmodel.createData()
    expected_mass = human.avatar.mass_kg + human.rifle.inertia().mass
    assert np.isclose(pin.computeTotalMass(pmodel), expected_mass, rtol=1e-12)
    assert np.isclose(model.body_subtreemass[1], expected_mass, rtol=1e-12)
    rng = np.random.default_rng(0)
    for _ in range(5):
        qpos, _, _ = _random_state(model, rng)
        data.qpos[:] = qpos
        mujoco.mj_forward(model, data)
        com = pin.centerOfMass(pmodel, pdata, human.q_to_pinocchio(qpos))
        np.testing.assert_allclose(com, data.subtree_com[1], rtol=0, atol=1e-10)


def test_mass_matrix_agrees(human):
    model = _unconstrained(human)
    data = mujoco.MjData(model)
    pmodel = human.pin_model
    pdata = pmodel.createData()
    rng = np.random.default_rng(1)
    for _ in range(5):
        qpos, _, _ = _random_state(model, rng)
        data.qpos[:] = qpos
        mujoco.mj_forward(model, data)
        mass_mj = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, mass_mj)
        mass_pin = pin.crba(pmodel, pdata, human.q_to_pinocchio(qpos))
        mass_pin = np.triu(mass_pin) + np.triu(mass_pin, 1).T
        # Joint block is convention-free; the base block differs by the base's frame change.
        rot = data.xmat[1].reshape(3, 3)
        basis = np.eye(model.nv)
        basis[:3, :3] = rot.T  # MuJoCo's world-frame base velocity -> Pinocchio's local one
        mass_mj_in_pin = np.linalg.inv(basis).T @ mass_mj @ np.linalg.inv(basis)
        scale = np.abs(mass_pin).max()
        np.testing.assert_allclose(mass_mj_in_pin, mass_pin, rtol=0, atol=1e-8 * scale)


def test_inverse_dynamics_agree(human):
    """Pinocchio ``rnea`` against MuJoCo ``mj_inverse`` with a rotated, translated free base."""
    model = _unconstrained(human)
    data = mujoco.MjData(model)
    pmodel = human.pin_model
    pdata = pmodel.createData()
    rng = np.random.default_rng(2)
    for _ in range(10):
        qpos, qvel, qacc = _random_state(model, rng)
        data.qpos[:], data.qvel[:], data.qacc[:] = qpos, qvel, qacc
        mujoco.mj_inverse(model, data)
        tau = pin.rnea(
            pmodel,
            pdata,
            human.q_to_pinocchio(qpos),
            human.v_to_pinocchio(qpos, qvel),
            human.a_to_pinocchio(qpos, qvel, qacc),
        )
        tau = human.force_from_pinocchio(qpos, tau)
        scale = np.abs(data.qfrc_inverse).max()
        np.testing.assert_allclose(tau, data.qfrc_inverse, rtol=0, atol=1e-8 * scale)


def test_segment_masses_add_up_to_body_mass():
    for name in AVATARS:
        avatar = load_avatar(name)
        plan = build_body_plan(avatar)
        total = sum(b.inertia.mass for b in plan.bodies.values())
        assert np.isclose(total, avatar.mass_kg, rtol=1e-12), name
    for sex in ("male", "female"):
        assert abs(total_mass_share(sex) - 1.0) < 2e-4  # de Leva's rounding


def test_segment_lengths_add_up_to_stature():
    """de Leva's vertical chain plus the ankle height matches stature within 3%."""
    for name in AVATARS:
        avatar = load_avatar(name)
        plan = build_body_plan(avatar)
        assert abs(plan.vertical_scale - 1.0) < 0.03, (name, plan.vertical_scale)
        human = HumanModel(avatar)
        data = mujoco.MjData(human.mj_model)
        data.qpos[:] = human.standing_qpos()
        mujoco.mj_forward(human.mj_model, data)
        assert abs(data.site("head_top").xpos[2] - avatar.stature_m) < 1e-9
        # Soles on the ground when standing.
        for side in ("right", "left"):
            assert abs(data.site(f"{side}_sole_area").xpos[2]) < 1e-9


def test_splitting_keeps_segment_inertia():
    rng = np.random.default_rng(3)
    row = DE_LEVA_1996["male"]["middle_trunk"]
    length, mass = 0.2, 12.0
    com = np.array([0.0, 0.0, row.com_share * length])
    whole = Inertia(mass, com, np.diag(mass * (np.array(row[3:6]) * length) ** 2))
    lo, hi = split_along(whole, np.array([0.0, 0.0, 1.0]), length)
    back = combine([lo, hi])
    np.testing.assert_allclose(back.com, whole.com, atol=1e-14)
    np.testing.assert_allclose(back.inertia, whole.inertia, atol=1e-14)
    part = Inertia(1.0, rng.normal(size=3) * 0.05, np.eye(3) * 1e-3)
    rest = remove_part(whole, part)
    again = combine([rest, part])
    np.testing.assert_allclose(again.inertia, whole.inertia, atol=1e-13)
    assert np.isclose(again.mass, mass)


def test_joint_limits_match_the_seed():
    """Seed table 5.3, in our sign convention (see predyn.envs.human.joints)."""
    assert joint("right_knee_flexion").passive_range_deg[1] == 160.0
    assert joint("right_toe_flexion").passive_range_deg[0] == -90.0
    assert joint("left_hip_flexion").passive_range_deg[1] == 150.0
    for j in JOINTS:
        lo, hi = j.range_deg
        plo, phi = j.passive_range_deg
        assert lo < 0.0 <= hi or lo <= 0.0 < hi, j.name  # neutral posture is allowed
        assert plo <= lo and phi >= hi, j.name
    model = HumanModel().mj_model
    knee = model.joint("right_knee_flexion")
    assert np.isclose(np.rad2deg(knee.range[1]), 160.0)
    normal = HumanModel(Avatar(joint_limits="normal")).mj_model
    assert np.isclose(np.rad2deg(normal.joint("right_knee_flexion").range[1]), 135.0)


def test_degrees_of_freedom_by_region():
    groups = {
        "spine": [
            n
            for n in JOINT_NAMES
            if n.split("_")[0] in ("lumbar", "thoracolumbar", "lower", "upper") and "neck" not in n
        ],
        "neck": [n for n in JOINT_NAMES if "neck" in n],
        "arms": [
            n
            for n in JOINT_NAMES
            if any(p in n for p in ("clavicle", "shoulder_", "elbow", "forearm", "wrist"))
        ],
        "legs": [n for n in JOINT_NAMES if any(p in n for p in ("hip", "knee", "ankle", "toe"))],
    }
    assert {k: len(v) for k, v in groups.items()} == {
        "spine": 12,
        "neck": 5,
        "arms": 18,
        "legs": 14,
    }
    assert len(JOINT_NAMES) == 49 == len(set(JOINT_NAMES))


def test_mirrored_joints_move_symmetrically():
    """A left joint mirrors its right twin through the sagittal plane."""
    human = HumanModel()
    model = human.mj_model
    data = mujoco.MjData(model)
    for name in JOINT_NAMES:
        if not name.startswith("right_"):
            continue
        twin = "left_" + name[len("right_") :]
        data.qpos[:] = human.standing_qpos()
        data.qpos[7 + JOINT_NAMES.index(name)] = 0.4
        data.qpos[7 + JOINT_NAMES.index(twin)] = 0.4
        mujoco.mj_forward(model, data)
        distal = "grasp" if joint(name).region == "upper_limb" else "toe_outer"
        right = data.site(f"right_{distal}").xpos.copy()
        left = data.site(f"left_{distal}").xpos.copy()
        np.testing.assert_allclose(
            right * np.array([1.0, -1.0, 1.0]), left, atol=1e-9, err_msg=name
        )
        data.qpos[7 + JOINT_NAMES.index(twin)] = 0.0
        mujoco.mj_forward(model, data)
        assert np.linalg.norm(data.site(f"left_{distal}").xpos - left) > 1e-3, twin


def test_positive_angles_move_as_named():
    human = HumanModel()
    model = human.mj_model
    data = mujoco.MjData(model)

    def site_after(joint_name, angle, site):
        data.qpos[:] = human.standing_qpos()
        data.qpos[7 + JOINT_NAMES.index(joint_name)] = angle
        mujoco.mj_forward(model, data)
        return data.site(site).xpos.copy()

    rest = site_after("right_knee_flexion", 0.0, "right_middle")
    assert site_after("right_knee_flexion", 0.5, "right_middle")[0] < rest[0] - 0.05  # heel back
    assert site_after("right_hip_flexion", 0.5, "right_middle")[0] > rest[0] + 0.1  # leg forward
    toe = site_after("right_toe_flexion", 0.0, "right_toe_outer")
    assert site_after("right_toe_flexion", -0.5, "right_toe_outer")[2] > toe[2] + 0.01  # toes up
    head = site_after("lumbar_flexion", 0.0, "head_top")
    assert site_after("lumbar_flexion", 0.3, "head_top")[0] > head[0] + 0.1  # bends forward
    assert site_after("lumbar_lateral_bending", 0.15, "head_top")[1] > head[1] + 0.05  # to the left
    hand = site_after("right_shoulder_abduction", 0.0, "right_grasp")
    assert site_after("right_shoulder_abduction", 0.8, "right_grasp")[1] < hand[1] - 0.1  # outward


def test_torque_limits_scale_with_size_and_sex():
    base = torque_limits(78.0, 1.75, "male")
    assert np.all(base[:, 0] < 0) and np.all(base[:, 1] > 0)
    bigger = torque_limits(102.0, 1.88, "male")
    assert np.all(np.abs(bigger) > np.abs(base))
    female = torque_limits(78.0, 1.75, "female")
    assert np.all(np.abs(female) < np.abs(base))
    model = HumanModel().mj_model
    knee = JOINT_NAMES.index("right_knee_flexion")
    np.testing.assert_allclose(model.actuator_ctrlrange[knee], base[knee])
    np.testing.assert_allclose(model.jnt_actfrcrange[1 + knee], base[knee])


def test_armor_and_backpack():
    plain = HumanModel(Avatar())
    armored = HumanModel(Avatar(armor=("knee_chiclets",), backpack_kg=20.0))
    m0, m1 = plain.mj_model, armored.mj_model
    assert np.isclose(np.rad2deg(m1.joint("right_knee_flexion").range[1]), 126.0)
    assert np.isclose(np.rad2deg(m1.joint("left_knee_flexion").range[1]), 160.0)
    assert np.isclose(m1.body_subtreemass[1] - m0.body_subtreemass[1], 20.8)
    close = HumanModel(Avatar(armor=("knee_chiclets_close",))).mj_model
    assert np.isclose(np.rad2deg(close.joint("right_knee_flexion").range[1]), 75.0)
    d0, d1 = mujoco.MjData(m0), mujoco.MjData(m1)
    for model, data, human in ((m0, d0, plain), (m1, d1, armored)):
        data.qpos[:] = human.standing_qpos()
        mujoco.mj_forward(model, data)
    assert d1.subtree_com[1][0] < d0.subtree_com[1][0] - 0.02  # the backpack pulls the CoM back


@pytest.mark.parametrize(
    "attachment, hand, point",
    [
        (1, "right_grasp", "rifle_pistol_grip"),
        (2, "right_grasp", "rifle_stock_wrist"),
        (3, "left_grasp", "rifle_handguard"),
    ],
)
def test_rifle_attachments(attachment, hand, point):
    human = HumanModel(rifle=Rifle(attachment=attachment))
    model = human.mj_model
    data = mujoco.MjData(model)
    data.qpos[:] = human.standing_qpos()
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.site(hand).xpos, data.site(point).xpos, atol=1e-9)
    parent = model.body(model.body("rifle").parentid[0]).name
    assert parent == hand.replace("grasp", "hand")
    sight = data.site("rifle_front_sight").xpos - data.site("rifle_rear_sight").xpos
    assert np.isclose(np.linalg.norm(sight), Rifle().spec.sight_radius)
    bore = data.site("rifle_muzzle").xpos - data.site("rifle_butt").xpos
    assert np.isclose(
        np.dot(bore / np.linalg.norm(bore), sight / np.linalg.norm(sight)), 1.0, atol=1e-3
    )  # sight line parallel to the bore


def test_stock_length_moves_only_the_butt():
    short, long_ = Rifle(stock_length_m=0.28), Rifle(stock_length_m=0.36)
    assert np.isclose(long_.points()["butt"][0] - short.points()["butt"][0], -0.08)
    assert np.allclose(long_.points()["front_sight"], short.points()["front_sight"])
    assert np.isclose(long_.inertia().mass, short.inertia().mass)
    assert long_.inertia().com[0] < short.inertia().com[0]


def test_builtin_avatars_load():
    assert set(AVATARS) <= set(builtin_avatars())
    statures = {n: load_avatar(n).stature_m for n in AVATARS}
    assert statures["santos_a"] > statures["santos"] > statures["santos_c"]
    assert load_avatar("sophia").sex == "female"
    custom = load_avatar("santos", stature_m=1.9, mass_kg=95.0)
    assert custom.stature_m == 1.9


def test_contact_areas_in_place():
    """Sizes of seed ch. 4-9 and normals pointing from the environment into the body."""
    human = HumanModel()
    model = human.mj_model
    data = mujoco.MjData(model)
    data.qpos[:] = human.standing_qpos()
    mujoco.mj_forward(model, data)

    def frame(area):
        site = data.site(f"{area}_area")
        half = model.site(f"{area}_area").size[:2]
        return site.xpos, site.xmat.reshape(3, 3), 2 * half

    for side in ("right", "left"):
        _, rot_sole, size_sole = frame(f"{side}_sole")
        _, rot_toe, size_toe = frame(f"{side}_toe")
        np.testing.assert_allclose(rot_sole[:, 2], [0, 0, 1], atol=1e-12)  # ground pushes up
        assert 0.23 < size_sole[0] + size_toe[0] < 0.27  # heel to toe tip, Santos: ~0.25 m
        assert 0.10 < size_sole[1] < 0.12
        heel, _, size_heel = frame(f"{side}_heel")
        middle, _, size_middle = frame(f"{side}_middle")
        assert np.isclose(size_heel[0] + size_middle[0], size_sole[0])
        assert heel[0] < middle[0]
        knee, rot_knee, size_knee = frame(f"{side}_knee")
        np.testing.assert_allclose(rot_knee[:, 2], [-1, 0, 0], atol=1e-12)  # kneeling: front
        np.testing.assert_allclose(size_knee, [0.1, 0.1])
        _, rot_elbow, _ = frame(f"{side}_elbow")
        np.testing.assert_allclose(rot_elbow[:, 2], [1, 0, 0], atol=1e-12)  # back of the elbow
        _, rot_palm, _ = frame(f"{side}_palm")
        palm_faces = np.array([0.0, 1.0 if side == "right" else -1.0, 0.0])  # toward the thigh
        np.testing.assert_allclose(rot_palm[:, 2], -palm_faces, atol=1e-12)
    butt, rot_butt, size_butt = frame("rifle_butt")
    np.testing.assert_allclose(size_butt, [0.05, 0.05])
    np.testing.assert_allclose(butt, data.site("rifle_butt").xpos)
    bore = data.site("rifle_muzzle").xpos - butt
    assert np.dot(rot_butt[:, 2], bore) > 0  # the butt's normal points into the rifle


@pytest.mark.parametrize("name", AVATARS)
def test_a_knee_touches_where_its_area_is(name):
    """The knee's contact area lies on the end sphere of the shank's collision capsule, its
    normal along the sphere's radius; the thigh's capsule ends above the knee joint. So on the
    ground at the knee's area, the shank touches there and the thigh clear of it."""
    model = HumanModel(load_avatar(name)).mj_model
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)

    def ends(geom):
        """The centres of a capsule's two end spheres, world."""
        axis = data.geom(geom.id).xmat.reshape(3, 3)[:, 2]
        return data.geom(geom.id).xpos + np.outer([-1.0, 1.0], geom.size[1] * axis)

    for side in ("right", "left"):
        site = data.site(f"{side}_knee_area")
        shank = model.geom(f"{side}_shank_capsule_0")
        thigh = model.geom(f"{side}_thigh_capsule_0")
        radius = shank.size[0]
        shank_ends = ends(shank)
        top = shank_ends[np.argmax(shank_ends[:, 2])]
        # (to the MJCF's 6 significant digits)
        np.testing.assert_allclose(np.linalg.norm(site.xpos - top), radius, rtol=1e-5)
        normal = site.xmat.reshape(3, 3)[:, 2]  # into the body
        np.testing.assert_allclose(top - site.xpos, radius * normal, atol=1e-6)
        knee_joint = data.xanchor[model.joint(f"{side}_knee_flexion").id]
        assert ends(thigh)[:, 2].min() - thigh.size[0] >= knee_joint[2] - 1e-6
