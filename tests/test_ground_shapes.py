"""The collision shapes kept above the ground (``SolverConfig.ground_shapes``): each shape's
lowest point against MuJoCo's distance from its geom to the ground plane and against points
sampled on its surface; the shapes an area down carries; the solver's rows against MuJoCo's
geoms at the nodes and between them."""

import casadi as ca
import mujoco
import numpy as np
import pytest
from helpers import mujoco_kinematics, rows_by_label, shaken_motion

from predyn.envs.human.model import HumanModel
from predyn.envs.tasks import KNEEL
from predyn.optim.collision import carried_shapes, ground_shapes
from predyn.optim.problem import PredictiveProblem, SolverConfig

GRID = {"n_nodes": 6, "n_control": 6}


@pytest.fixture(scope="module")
def human():
    return HumanModel()


def _random_postures(human, n, seed):
    """``n`` postures with every joint anywhere in its range, the base anywhere in a metre
    cube and turned any way: shapes below, across and above the ground."""
    m, rng = human.mj_model, np.random.default_rng(seed)
    lo, hi = m.jnt_range[1:].T
    for _ in range(n):
        q = human.standing_qpos().copy()
        q[:3] = rng.uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0])
        quat = rng.normal(size=4)
        q[3:7] = quat / np.linalg.norm(quat)
        q[7:] = rng.uniform(lo, hi)
        d = mujoco.MjData(m)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        yield d


def _lowest(shape, m, d):
    """The shape's lowest point by its rows, from MuJoCo's body pose."""
    b = m.body(shape.body).id
    z = [float((d.xpos[b] + d.xmat[b].reshape(3, 3) @ np.array(p))[2]) for _, p in shape.points]
    return float(np.min(np.asarray(ca.DM(shape.heights(z)))))


def test_a_shapes_lowest_point_is_mujocos_distance_to_the_ground(human):
    m = human.mj_model
    shapes = ground_shapes(m)
    assert {s.kind for s in shapes} == {"capsule", "box", "ellipsoid"}
    assert len(shapes) == m.ngeom - 1  # every geom but the ground plane
    ground, fromto = m.geom("ground").id, np.zeros(6)
    below = 0
    for d in _random_postures(human, 20, seed=0):
        for shape in shapes:
            lowest = _lowest(shape, m, d)
            distance = mujoco.mj_geomDistance(m, d, m.geom(shape.geom).id, ground, 10.0, fromto)
            assert lowest == pytest.approx(distance, abs=1e-9), shape.geom
            below += lowest < 0
    assert below > 0  # the postures put shapes into the ground as well as above it


def _surface_points(m, d, geom, n, rng):
    """``n`` points on a geom's surface in the world, drawn by directions (a box's corners
    among them)."""
    size, kind = m.geom_size[geom], int(m.geom_type[geom])
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        local = np.sign(u) * size  # corners, then points on the faces
        local[8:] = u[8:] / np.max(np.abs(u[8:]) / size, axis=1, keepdims=True)
    elif kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        local = u * size
    else:  # capsule: the two end spheres and the side between them
        ends = np.where(u[:, 2:] > 0, size[1], -size[1])
        local = u * size[0] + np.hstack([np.zeros((n, 2)), ends])
    return d.geom_xpos[geom] + local @ d.geom_xmat[geom].reshape(3, 3).T


def test_no_point_of_a_shape_lies_below_its_lowest_point(human):
    """Brute force: of many points on each shape's surface, the lowest is at or above the
    rows' lowest point and comes within 5 mm of it."""
    m, rng = human.mj_model, np.random.default_rng(1)
    shapes = ground_shapes(m)
    for d in _random_postures(human, 5, seed=2):
        mujoco.mj_forward(m, d)
        for shape in shapes:
            z = _surface_points(m, d, m.geom(shape.geom).id, 20000, rng)[:, 2]
            lowest = _lowest(shape, m, d)
            assert z.min() >= lowest - 1e-9, shape.geom
            assert z.min() - lowest < 5e-3, shape.geom


def test_an_area_carries_its_bodys_shapes_and_across_its_joint_its_parents(human):
    m = human.mj_model
    expected = {
        "left_foot": {"left_foot_box_0", "left_shank_capsule_0"},
        "right_toes": {"right_toes_box_0", "right_foot_box_0"},
        "left_forearm": {"left_forearm_capsule_0", "left_upper_arm_capsule_0"},
        "right_shank": {"right_shank_capsule_0", "right_thigh_capsule_0"},
        "pelvis": {"pelvis_ellipsoid_0"},  # the root: no parent segment
    }
    assert {body: carried_shapes(m, body) for body in expected} == expected
    rifle = carried_shapes(m, "rifle")  # welded to a hand: its own shapes only
    body = m.body("rifle").id
    assert rifle == {m.geom(g).name for g in range(m.ngeom) if m.geom_bodyid[g] == body}


@pytest.fixture(scope="module")
def kneel(human):
    config = SolverConfig(**GRID, interval_points=1, ground_shapes=True)
    return PredictiveProblem(human, KNEEL, np.array(KNEEL.default_target), config)


def test_the_rows_are_mujocos_shapes_at_the_nodes_and_between_them(kneel):
    """Each shape's rows give its lowest point in MuJoCo at the spline's posture, at the nodes
    and at the interval points; its floor is the ground, or 10 mm below it for the shapes the
    areas down carry (at either node, between them)."""
    problem, grid = kneel, kneel.grid
    m = problem.human.mj_model
    x = shaken_motion(problem, seed=4)
    rows = rows_by_label(problem, x)
    control, _ = problem.unpack(x)
    ground, fromto = m.geom("ground").id, np.zeros(6)
    ever_carried = set()
    first = int(problem._start_fixed)  # a given start's node 0 is constant: no rows
    assert f"shapes above the ground, node {first}" in rows
    times = [(k, 0.0, f"node {k}") for k in range(first, grid.n_nodes)]
    times += [(k, 0.5, f"node {k} + 0.50") for k in range(grid.n_nodes - 1)]
    for k, s, at in times:
        down = problem.active[k] | (problem.active[k + 1] if s else False)
        carried = set().union(*(problem.area_shapes[a] for a in np.flatnonzero(down)))
        ever_carried |= carried
        values, lower, upper = rows[f"shapes above the ground, {at}"]
        assert np.all(upper == np.inf)
        t = grid.times[[k]] if s == 0.0 else (1 - s) * grid.times[[k]] + s * grid.times[[k + 1]]
        d = mujoco_kinematics(problem, grid.basis(t)[0] @ control)
        i = 0
        for shape in problem.ground_shapes:
            n = {"capsule": 2, "ellipsoid": 1, "box": 8}[shape.kind]
            distance = mujoco.mj_geomDistance(m, d, m.geom(shape.geom).id, ground, 10.0, fromto)
            assert values[i : i + n].min() == pytest.approx(distance, abs=1e-9), (at, shape.geom)
            floor = -0.01 if shape.geom in carried else 0.0
            np.testing.assert_array_equal(lower[i : i + n], floor)
            i += n
        assert i == values.size
    assert {"left_foot_box_0", "right_shank_capsule_0"} <= ever_carried  # the kneel's supports
    assert "right_thigh_capsule_0" in ever_carried  # across the kneeling knee's joint
    assert "left_hand_box_0" not in ever_carried  # no hand comes down in the kneel


def test_the_shapes_rows_are_an_option(human):
    plain = PredictiveProblem(
        human, KNEEL, np.array(KNEEL.default_target), SolverConfig(**GRID, interval_points=1)
    )
    assert not any(c.label.startswith("shapes above") for c in plain.constraints)
