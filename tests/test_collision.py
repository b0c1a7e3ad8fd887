"""Collision avoidance primitives (seed appendix A) against brute force, and their smoothness."""

import casadi as ca
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from predyn.envs.human.model import HumanModel
from predyn.optim.collision import (
    Capsule,
    ClearanceTask,
    CollisionPairs,
    InvalidCollisionGroup,
    Plate,
    Sphere,
    body_points,
    clearance,
    group_primitives,
)

seeds = st.integers(min_value=0, max_value=2**31 - 1)


def _distance(value: float, reach: float) -> float:
    """Distance of the cores from a scaled clearance ``(d / reach)^2 - 1``."""
    return reach * np.sqrt(value + 1.0)


def _capsule(rng):
    a, b = rng.normal(size=3) * 0.2, rng.normal(size=3) * 0.2
    return Capsule("world", tuple(a), tuple(b), float(rng.uniform(0.01, 0.1))), [a, b]


def _plate(rng):
    c = rng.normal(size=3) * 0.2
    u = rng.normal(size=3)
    u *= rng.uniform(0.02, 0.2) / np.linalg.norm(u)
    v = np.cross(u, rng.normal(size=3))
    v *= rng.uniform(0.02, 0.2) / np.linalg.norm(v)
    plate = Plate("world", tuple(c), tuple(u), tuple(v), float(rng.uniform(0.005, 0.03)))
    return plate, [c, c + u, c + v]


def _value(center, radius, other, points) -> float:
    return float(clearance(ca.DM(center), radius, other, [ca.DM(p) for p in points]))


@settings(max_examples=60, deadline=None)
@given(seeds)
def test_sphere_to_finite_cylinder_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    capsule, (a, b) = _capsule(rng)
    center, radius = rng.normal(size=3) * 0.3, float(rng.uniform(0.01, 0.1))
    samples = a + np.linspace(0, 1, 20001)[:, None] * (b - a)
    brute = np.min(np.linalg.norm(samples - center, axis=1))
    d = _distance(_value(center, radius, capsule, [a, b]), radius + capsule.radius)
    assert d == pytest.approx(brute, abs=np.linalg.norm(b - a) / 20000 + 1e-9)


@settings(max_examples=40, deadline=None)
@given(seeds)
def test_sphere_to_finite_plane_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    plate, (c, cu, cv) = _plate(rng)
    u, v = cu - c, cv - c
    center, radius = rng.normal(size=3) * 0.3, float(rng.uniform(0.01, 0.1))
    s = np.linspace(-1, 1, 401)
    grid = c + s[:, None, None] * u + s[None, :, None] * v  # (401, 401, 3)
    brute = np.min(np.linalg.norm(grid - center, axis=2))
    d = _distance(_value(center, radius, plate, [c, cu, cv]), radius + plate.half_thickness)
    h = (np.linalg.norm(u) + np.linalg.norm(v)) / 400
    assert brute - h - 1e-9 <= d <= brute + 1e-9


def test_sphere_to_sphere_is_the_centre_distance():
    other = Sphere("world", (0.0, 0.0, 0.0), 0.05)
    value = _value(np.array([0.3, 0.4, 0.0]), 0.05, other, [np.zeros(3)])
    assert value == pytest.approx((0.5 / 0.1) ** 2 - 1)


@settings(max_examples=40, deadline=None)
@given(seeds)
def test_gradients_are_continuous_across_region_boundaries(seed):
    """Theorem A.3: the clearance is C^1 where the nearest point moves from the side of a
    finite cylinder onto its end cap, and from the face of a finite plane onto its edge."""
    rng = np.random.default_rng(seed)
    x = ca.SX.sym("x", 3)
    capsule, (a, b) = _capsule(rng)
    axis = (b - a) / np.linalg.norm(b - a)
    side = np.cross(axis, rng.normal(size=3))
    side *= rng.uniform(0.05, 0.3) / np.linalg.norm(side)
    plate, (c, cu, cv) = _plate(rng)
    normal = np.cross(cu - c, cv - c)
    normal /= np.linalg.norm(normal)
    cases = [
        (capsule, [a, b], b + side, axis),  # the end cap of b
        (
            plate,
            [c, cu, cv],
            cu + 0.3 * (cv - c) + 0.05 * normal,
            (cu - c) / np.linalg.norm(cu - c),
        ),
    ]
    for other, points, boundary, across in cases:
        f = clearance(x, 0.02, other, [ca.DM(p) for p in points])
        grad = ca.Function("grad", [x], [ca.gradient(f, x)])
        eps = 1e-7
        inside = np.asarray(grad(boundary - eps * across)).ravel()
        outside = np.asarray(grad(boundary + eps * across)).ravel()
        np.testing.assert_allclose(inside, outside, atol=1e-4 * (1 + np.linalg.norm(inside)))


@pytest.fixture(scope="module")
def model():
    return HumanModel().mj_model


def test_segment_spheres_lie_inside_their_segment(model):
    """Every surrogate sphere centre is inside the geom it stands for, and its radius is at most
    the geom's largest half-size."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    for group in ("head", "torso", "left_forearm", "right_leg"):
        for sphere in group_primitives(model, group, as_spheres=True):
            assert isinstance(sphere, Sphere)
            body = model.body(sphere.body).id
            geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == body]
            inside = []
            for g in geoms:
                rot = np.empty(9)
                mujoco.mju_quat2Mat(rot, model.geom_quat[g])
                p = rot.reshape(3, 3).T @ (np.array(sphere.center) - model.geom_pos[g])
                size = model.geom_size[g]
                kind = model.geom_type[g]
                if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
                    inside.append(abs(p[2]) <= size[1] + 1e-12 and np.hypot(p[0], p[1]) < 1e-12)
                elif kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
                    inside.append(np.sum((p / size) ** 2) <= 1 + 1e-12)
                else:
                    inside.append(bool(np.all(np.abs(p) <= size + 1e-12)))
                inside[-1] = inside[-1] and sphere.radius <= max(size) + 1e-12
            assert any(inside), (group, sphere)


def test_standing_posture_is_collision_free(model):
    human = HumanModel()
    pairs = CollisionPairs.build(
        model, [("left_leg", "right_leg"), ("left_forearm", "torso"), ("right_forearm", "torso")]
    )
    data = mujoco.MjData(model)
    data.qpos[:] = human.standing_qpos()
    mujoco.mj_kinematics(model, data)
    world = {
        (b, p): ca.DM(data.body(b).xpos + data.body(b).xmat.reshape(3, 3) @ np.array(p))
        for b, p in pairs.body_points()
    }
    assert np.min(np.asarray(pairs.clearances(world))) > 0
    # the right foot moved onto the left one collides
    feet = [p for p in pairs.body_points() if p[0] == "right_foot"]
    shifted = dict(world)
    offset = data.body("left_foot").xpos - data.body("right_foot").xpos
    for point in feet:
        shifted[point] = world[point] + ca.DM(offset)
    assert np.min(np.asarray(pairs.clearances(shifted))) < 0


def test_unknown_groups_are_refused_by_name(model):
    with pytest.raises(InvalidCollisionGroup, match="left_tail"):
        CollisionPairs.build(model, [("left_tail", "torso")])
    with pytest.raises(InvalidCollisionGroup, match="segments"):
        CollisionPairs.build(model, [("rifle_fore", "rifle_fore")])


def test_body_points_place_each_primitive():
    plate = Plate("rifle", (0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.0, 0.05, 0.0), 0.01)
    assert body_points(plate) == [
        ("rifle", (0.0, 0.0, 0.0)),
        ("rifle", (0.1, 0.0, 0.0)),
        ("rifle", (0.0, 0.05, 0.0)),
    ]


def test_ik_clearance_task_is_the_solvers_clearance_with_its_gradient(model):
    """The inverse-kinematics task returns the clearances the solver's rows compute, cut at its
    margin, and its Jacobian matches central differences of them on the MuJoCo model."""
    groups = [("rifle_fore", "head"), ("rifle_fore", "torso"), ("left_leg", "right_leg")]
    task = ClearanceTask.build("clear", 1.0, model, groups, margin=10.0)
    pairs = CollisionPairs.build(model, groups)
    rng = np.random.default_rng(7)
    data = mujoco.MjData(model)
    q = HumanModel().standing_qpos()
    q[7:] = rng.uniform(-0.4, 0.4, model.nq - 7)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)  # the Jacobians need it, as in the IK
    world = {
        (b, p): ca.DM(data.body(b).xpos + data.body(b).xmat.reshape(3, 3) @ np.array(p))
        for b, p in pairs.body_points()
    }
    expected = np.asarray(pairs.clearances(world)).ravel()
    residual, jac = task.residual(model, data)
    assert (expected < 10.0).any() and (expected > 10.0).any()  # some pairs short, some not
    np.testing.assert_allclose(residual, np.minimum(expected - 10.0, 0.0), atol=1e-9)
    assert task.error(model, data) == pytest.approx(float(np.max(10.0 - expected)))
    eps = 1e-6
    for i in rng.choice(model.nv, 8, replace=False):
        dv = np.zeros(model.nv)
        dv[i] = eps
        values = []
        for sign in (1, -1):
            qs = q.copy()
            mujoco.mj_integratePos(model, qs, sign * dv, 1.0)
            data.qpos[:] = qs
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            values.append(task.residual(model, data)[0])
        numeric = (values[0] - values[1]) / (2 * eps)
        np.testing.assert_allclose(jac[:, i], numeric, atol=1e-5 * (1 + np.abs(numeric).max()))
    # Apart beyond the margin: nothing to do.
    relaxed = ClearanceTask.build("clear", 1.0, model, groups, margin=-1e9)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    r, j = relaxed.residual(model, data)
    assert not r.any() and not j.any() and relaxed.error(model, data) == 0.0
