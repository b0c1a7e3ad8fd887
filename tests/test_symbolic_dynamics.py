"""The CasADi inverse dynamics against Pinocchio (torques, derivatives) and finite differences."""

import casadi as ca
import mujoco
import numpy as np
import pinocchio as pin
import pytest

from predyn.envs.human.contact_areas import level_axis
from predyn.envs.human.model import HumanModel
from predyn.envs.human.rifle import Rifle
from predyn.optim.dynamics import (
    SymbolicDynamics,
    base_rotation,
    coordinates_from_qpos,
    euler_rate_matrix,
    euler_rate_matrix_dot,
    level_frame,
    qpos_from_coordinates,
)


@pytest.fixture(scope="module")
def setup():
    human = HumanModel(rifle=Rifle(attachment=1))
    dyn = SymbolicDynamics(human.mj_model, wrench_bodies=("right_foot", "left_toes"))
    return human, dyn


def _pinocchio_state(q, qd, qdd, base=None):
    """Pinocchio (q, v, a) and the map S with v = S qd, for solver coordinates (Euler angles
    about the fixed base rotation ``base``, if any)."""
    qpos = qpos_from_coordinates(q, base)
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, qpos[3:7])
    rot = rot.reshape(3, 3)
    to_pelvis = np.eye(3) if base is None else base.T
    e = to_pelvis @ euler_rate_matrix(q[3:6])
    e_dot = to_pelvis @ euler_rate_matrix_dot(q[3:6], qd[3:6])
    v_lin, omega = rot.T @ qd[:3], e @ qd[3:6]
    a_lin = rot.T @ qdd[:3] - np.cross(omega, v_lin)
    domega = e @ qdd[3:6] + e_dot @ qd[3:6]
    v = np.concatenate([v_lin, omega, qd[6:]])
    a = np.concatenate([a_lin, domega, qdd[6:]])
    s = np.eye(len(qd))
    s[:3, :3], s[3:6, 3:6] = rot.T, e
    return HumanModel.q_to_pinocchio(qpos), v, a, s


def _random(rng, model, n):
    q = np.zeros(n)
    q[:3] = rng.normal(size=3)
    q[3:6] = rng.uniform([-np.pi, -1.2, -np.pi], [np.pi, 1.2, np.pi])
    q[6:] = rng.uniform(model.jnt_range[1:, 0], model.jnt_range[1:, 1])
    return q, rng.normal(size=n), rng.normal(size=n) * 3


def test_torques_match_pinocchio(setup):
    human, dyn = setup
    pmodel = human.pin_model
    pdata = pmodel.createData()
    rng = np.random.default_rng(0)
    zeros_w, zeros_p = np.zeros((6, 2)), np.zeros((3, 2))
    for _ in range(8):
        q, qd, qdd = _random(rng, human.mj_model, dyn.nv)
        tau = np.asarray(dyn.inverse_dynamics(q, qd, qdd, zeros_w, zeros_p)).ravel()
        qp, v, a, s = _pinocchio_state(q, qd, qdd)
        tau_pin = s.T @ pin.rnea(pmodel, pdata, qp, v, a)
        np.testing.assert_allclose(tau, tau_pin, rtol=0, atol=1e-9 * np.abs(tau_pin).max())


def test_torques_about_a_pitched_base_match_pinocchio(setup):
    """Angles about a base pitched 90 deg (lying on the front): the same torques as Pinocchio,
    the same site poses as MuJoCo, and the coordinates survive a round trip near pitch 90."""
    human, _ = setup
    base = base_rotation(90.0)
    dyn = SymbolicDynamics(human.mj_model, base=base)
    pmodel, pdata = human.pin_model, human.pin_model.createData()
    model, data = human.mj_model, mujoco.MjData(human.mj_model)
    site = dyn.site_function("cyclopean_eye")
    rng = np.random.default_rng(7)
    zeros_w, zeros_p = np.zeros((6, 1)), np.zeros((3, 1))
    for _ in range(6):
        q, qd, qdd = _random(rng, model, dyn.nv)
        q[4] = rng.uniform(-0.3, 0.3)  # near the prone posture: absolute pitch 73-107 deg
        tau = np.asarray(dyn.inverse_dynamics(q, qd, qdd, zeros_w, zeros_p)).ravel()
        qp, v, a, s = _pinocchio_state(q, qd, qdd, base)
        tau_pin = s.T @ pin.rnea(pmodel, pdata, qp, v, a)
        np.testing.assert_allclose(tau, tau_pin, rtol=0, atol=1e-9 * np.abs(tau_pin).max())
        qpos = qpos_from_coordinates(q, base)
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        pos, rot = (np.asarray(v) for v in site(q))
        np.testing.assert_allclose(pos.ravel(), data.site("cyclopean_eye").xpos, atol=1e-12)
        np.testing.assert_allclose(rot, data.site("cyclopean_eye").xmat.reshape(3, 3), atol=1e-12)
        np.testing.assert_allclose(coordinates_from_qpos(qpos, base), q, atol=1e-9)


def test_external_wrenches_match_pinocchio(setup):
    human, dyn = setup
    model = human.mj_model
    pmodel = human.pin_model
    pdata = pmodel.createData()
    rng = np.random.default_rng(1)
    q, qd, qdd = _random(rng, model, dyn.nv)
    wrenches = rng.normal(size=(6, 2)) * 100
    points = rng.normal(size=(3, 2))
    tau = np.asarray(dyn.inverse_dynamics(q, qd, qdd, wrenches, points)).ravel()
    qp, v, a, s = _pinocchio_state(q, qd, qdd)
    pin.forwardKinematics(pmodel, pdata, qp)
    fext = [pin.Force.Zero() for _ in range(pmodel.njoints)]
    for slot, body in enumerate(("right_foot", "left_toes")):
        joint_id = pmodel.frames[pmodel.getFrameId(body)].parentJoint
        placement = pdata.oMi[joint_id]  # world <- joint frame
        force, moment = wrenches[:3, slot], wrenches[3:, slot]
        moment_origin = moment + np.cross(points[:, slot] - placement.translation, force)
        local = pin.Force(placement.rotation.T @ force, placement.rotation.T @ moment_origin)
        fext[joint_id] = fext[joint_id] + local
    tau_pin = s.T @ pin.rnea(pmodel, pdata, qp, v, a, fext)
    np.testing.assert_allclose(tau, tau_pin, rtol=0, atol=1e-9 * np.abs(tau_pin).max())


def _pinocchio_trusted_columns(pmodel, wrt="q"):
    """Velocity indices where Pinocchio 4.1's ``computeRNEADerivatives`` is right.

    For a body with several hinges, Pinocchio's MJCF parser makes one composite joint, and its
    analytic RNEA derivatives disagree with finite differences of Pinocchio's own ``rnea``: with
    respect to ``q`` for every sub-joint but the first, with respect to ``v`` for all of them
    (``test_pinocchio_composite_columns`` measures it). Those columns are checked against finite
    differences instead.
    """
    columns = []
    for joint in list(pmodel.joints)[1:]:
        name = joint.shortname()
        if name == "JointModelFreeFlyer" or (name == "JointModelComposite" and wrt == "v"):
            continue
        columns.append(joint.idx_v)
    return np.array(columns)


def _rnea_fd(pmodel, pdata, qp, v, a, k, h=1e-6):
    step = np.zeros(pmodel.nv)
    step[k] = h
    plus = pin.rnea(pmodel, pdata, pin.integrate(pmodel, qp, step), v, a).copy()
    minus = pin.rnea(pmodel, pdata, pin.integrate(pmodel, qp, -step), v, a).copy()
    return (plus - minus) / (2 * h)


def _rnea_fd_v(pmodel, pdata, qp, v, a, k, h=1e-6):
    step = np.zeros(pmodel.nv)
    step[k] = h
    plus = pin.rnea(pmodel, pdata, qp, v + step, a).copy()
    minus = pin.rnea(pmodel, pdata, qp, v - step, a).copy()
    return (plus - minus) / (2 * h)


def test_derivatives_match_pinocchio_and_finite_differences(setup):
    human, dyn = setup
    pmodel = human.pin_model
    pdata = pmodel.createData()
    q_s, qd_s, qdd_s = (ca.SX.sym(n, dyn.nv) for n in ("q", "qd", "qdd"))
    tau_s = dyn.inverse_dynamics(q_s, qd_s, qdd_s, np.zeros((6, 2)), np.zeros((3, 2)))
    jac = ca.Function(
        "rnea_jacobians",
        [q_s, qd_s, qdd_s],
        [ca.jacobian(tau_s, q_s), ca.jacobian(tau_s, qd_s), ca.jacobian(tau_s, qdd_s)],
    )
    rng = np.random.default_rng(2)
    q, qd, qdd = _random(rng, human.mj_model, dyn.nv)
    d_q, d_qd, d_qdd = (np.asarray(m) for m in jac(q, qd, qdd))
    qp, v, a, _ = _pinocchio_state(q, qd, qdd)
    dq_pin, dv_pin, da_pin = (
        np.array(m) for m in pin.computeRNEADerivatives(pmodel, pdata, qp, v, a)
    )
    da_pin = np.triu(da_pin) + np.triu(da_pin, 1).T
    rows = slice(6, None)  # hinge coordinates are the same in both conventions
    for ours, theirs, wrt in ((d_q, dq_pin, "q"), (d_qd, dv_pin, "v")):
        cols = _pinocchio_trusted_columns(pmodel, wrt)
        assert len(cols) >= 4  # at least the knees and toes
        np.testing.assert_allclose(
            ours[rows][:, cols], theirs[rows][:, cols], rtol=0, atol=1e-8 * np.abs(theirs).max()
        )
    np.testing.assert_allclose(
        d_qdd[rows, rows], da_pin[rows, rows], rtol=0, atol=1e-9 * np.abs(da_pin).max()
    )  # the mass matrix
    # Every hinge column against finite differences of Pinocchio's rnea.
    for k in range(6, dyn.nv):
        fd = _rnea_fd(pmodel, pdata, qp, v, a, k)
        np.testing.assert_allclose(d_q[rows, k], fd[rows], rtol=1e-6, atol=1e-5, err_msg=str(k))
        fd_v = _rnea_fd_v(pmodel, pdata, qp, v, a, k)
        np.testing.assert_allclose(d_qd[rows, k], fd_v[rows], rtol=1e-6, atol=1e-5, err_msg=str(k))
    # Base columns (Euler coordinates) against finite differences of our own function.
    f = dyn.inverse_dynamics
    zw, zp = np.zeros((6, 2)), np.zeros((3, 2))
    h = 1e-6
    for k in range(6):
        step = np.zeros(dyn.nv)
        step[k] = h
        fd = np.asarray(f(q + step, qd, qdd, zw, zp)) - np.asarray(f(q - step, qd, qdd, zw, zp))
        np.testing.assert_allclose(d_q[:, k], fd.ravel() / (2 * h), rtol=1e-6, atol=1e-5)


def test_pinocchio_composite_columns(setup):
    """Documents the Pinocchio discrepancy that the column choice above works around."""
    human, _ = setup
    pmodel = human.pin_model
    pdata = pmodel.createData()
    rng = np.random.default_rng(4)
    q, qd, qdd = _random(rng, human.mj_model, pmodel.nv)
    qp, v, a, _ = _pinocchio_state(q, qd, qdd)
    dq_pin = np.array(pin.computeRNEADerivatives(pmodel, pdata, qp, v, a)[0])
    trusted = set(_pinocchio_trusted_columns(pmodel).tolist())
    errors = {
        k: np.abs(_rnea_fd(pmodel, pdata, qp, v, a, k) - dq_pin[:, k]).max()
        for k in range(6, pmodel.nv)
    }
    assert max(errors[k] for k in trusted) < 1e-4
    # The other sub-joint columns are off by far more than finite-difference error.
    assert max(errors[k] for k in errors if k not in trusted) > 1e-2


def test_coordinates_round_trip(setup):
    human, _ = setup
    rng = np.random.default_rng(3)
    qpos = human.standing_qpos()
    quat = rng.normal(size=4)
    qpos[3:7] = quat / np.linalg.norm(quat) * np.sign(quat[0])
    back = qpos_from_coordinates(coordinates_from_qpos(qpos))
    back[3:7] *= np.sign(back[3])
    np.testing.assert_allclose(back, qpos, atol=1e-12)


def test_static_standing_needs_only_the_feet(setup):
    """Standing still: the base rows equal minus the total gravity wrench."""
    human, dyn = setup
    q = coordinates_from_qpos(human.standing_qpos())
    zero = np.zeros(dyn.nv)
    tau = np.asarray(dyn.inverse_dynamics(q, zero, zero, np.zeros((6, 2)), np.zeros((3, 2))))
    weight = human.mj_model.body_subtreemass[1] * 9.81
    np.testing.assert_allclose(tau[:3].ravel(), [0.0, 0.0, weight], rtol=1e-12, atol=1e-9)


def test_site_kinematics_and_com_match_mujoco(setup):
    human, dyn = setup
    model = human.mj_model
    data = mujoco.MjData(model)
    rng = np.random.default_rng(5)
    sites = ("rifle_front_sight", "left_toe_outer", "cyclopean_eye", "right_knee_area")
    functions = {s: dyn.site_function(s) for s in sites}
    for _ in range(4):
        q, _, _ = _random(rng, model, dyn.nv)
        data.qpos[:] = qpos_from_coordinates(q)
        mujoco.mj_forward(model, data)
        for site, f in functions.items():
            pos, rot = (np.asarray(v) for v in f(q))
            np.testing.assert_allclose(pos.ravel(), data.site(site).xpos, atol=1e-12)
            np.testing.assert_allclose(rot, data.site(site).xmat.reshape(3, 3), atol=1e-12)
        np.testing.assert_allclose(np.asarray(dyn.com(q)).ravel(), data.subtree_com[1], atol=1e-12)


def test_node_function_matches_separate_functions(setup):
    human, dyn = setup
    rng = np.random.default_rng(6)
    q, qd, qdd = _random(rng, human.mj_model, dyn.nv)
    areas = ("right_sole_area", "left_toe_area")
    sites = ("rifle_rear_sight", "right_knee")
    node = dyn.node_function(areas, sites)
    local = rng.normal(size=(6, 2)) * 50
    tau, pos, rot, _, world = (np.asarray(v) for v in node(q, qd, qdd, local))
    wrenches, points = np.zeros((6, 2)), np.zeros((3, 2))
    for slot, site in enumerate(areas):
        p, r = (np.asarray(v) for v in dyn.site_function(site)(q))
        wrenches[:3, slot], wrenches[3:, slot] = r @ local[:3, slot], r @ local[3:, slot]
        points[:, slot] = p.ravel()
    # The fixture's wrench bodies are right_foot and left_toes: the bodies of these sites.
    expected = np.asarray(dyn.inverse_dynamics(q, qd, qdd, wrenches, points)).ravel()
    np.testing.assert_allclose(tau.ravel(), expected, atol=1e-9)
    np.testing.assert_allclose(world, wrenches, atol=1e-9)
    for slot, site in enumerate(sites):
        p, r = (np.asarray(v) for v in dyn.site_function(site)(q))
        np.testing.assert_allclose(pos[:, slot], p.ravel(), atol=1e-12)
        np.testing.assert_allclose(rot[:, slot].reshape(3, 3, order="F"), r, atol=1e-12)


def test_level_frames_apply_the_same_world_wrench(setup):
    """A wrench given in a site's level frame moves the body as the same world wrench given in
    the site's own frame; the level frame is the rotation about the vertical closest to the
    site's (found by brute force over headings), as the numpy construction has it."""
    human, dyn = setup
    rng = np.random.default_rng(8)
    q, qd, qdd = _random(rng, human.mj_model, dyn.nv)
    areas = ("right_sole_area", "left_toe_area")
    level = dyn.node_function(areas, (), level=(False, True))
    own = dyn.node_function(areas, ())
    local = rng.normal(size=(6, 2)) * 50
    r = np.asarray(dyn.site_function("left_toe_area")(q)[1])
    frame = np.asarray(level_frame(ca.DM(r)))
    np.testing.assert_allclose(frame.T @ frame, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(frame[:, 2], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(frame[:, 0], level_axis(r), atol=1e-12)
    headings = np.linspace(-np.pi, np.pi, 20001)
    c, s = np.cos(headings), np.sin(headings)
    turns = np.zeros((len(headings), 3, 3))
    turns[:, 0, 0], turns[:, 0, 1], turns[:, 1, 0], turns[:, 1, 1] = c, -s, s, c
    turns[:, 2, 2] = 1.0
    distance = np.linalg.norm(turns - r, axis=(1, 2))  # Frobenius, to each turn about z
    best = headings[np.argmin(distance)]
    assert np.arctan2(frame[1, 0], frame[0, 0]) == pytest.approx(best, abs=1e-3)
    in_site = local.copy()
    in_site[:3, 1], in_site[3:, 1] = r.T @ frame @ local[:3, 1], r.T @ frame @ local[3:, 1]
    tau_level = np.asarray(level(q, qd, qdd, local)[0]).ravel()
    tau_own = np.asarray(own(q, qd, qdd, in_site)[0]).ravel()
    np.testing.assert_allclose(tau_level, tau_own, atol=1e-9)
    # A tilted site: the level frame differs from its own, so the test above is not vacuous.
    assert np.degrees(np.arccos(np.clip(r[2, 2], -1.0, 1.0))) > 1.0
    with pytest.raises(ValueError, match="1 level flags for 2 area sites"):
        dyn.node_function(areas, (), level=(True,))


def test_euler_rate_matrix_dot_against_finite_differences():
    rng = np.random.default_rng(7)
    euler, rate = rng.normal(size=3), rng.normal(size=3)
    h = 1e-6
    fd = (euler_rate_matrix(euler + h * rate) - euler_rate_matrix(euler - h * rate)) / (2 * h)
    np.testing.assert_allclose(euler_rate_matrix_dot(euler, rate), fd, atol=1e-8)
