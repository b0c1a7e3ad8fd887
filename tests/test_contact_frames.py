"""The solver judges a rounded area's wrench on level ground, as the environment does.

A knee, elbow, hip, palm or rifle butt touches the ground tilted (up to
``ROUNDED_CONTACT_CONE_DEG``), but the ground is level: the friction pyramid is about the
vertical and the support rectangle lies on the ground. The solver's NCM, friction and torsion
rows are checked, wrench by wrench, against the environment's check of the same world wrench
on the area it builds for the re-partition (an independent construction), at a kneeling
posture whose knee is tilted.
"""

import casadi as ca
import gymnasium as gym
import mujoco
import numpy as np
import pytest
from helpers import contact_rows, solution_at

import predyn.envs  # noqa: F401  (registers the environments)
from predyn.envs.contact.ncm import linear_constraints_satisfied
from predyn.envs.human.model import HumanModel
from predyn.envs.tasks import KNEEL
from predyn.optim.export import contact_figures, dense_motion, world_areas
from predyn.optim.problem import PredictiveProblem, SolverConfig

GRID = {"n_nodes": 8, "n_control": 8}
AREA = "right_knee"


@pytest.fixture(scope="module")
def kneeling():
    problem = PredictiveProblem(
        HumanModel(), KNEEL, np.array(KNEEL.default_target), SolverConfig(**GRID, cop_margin=0.0)
    )
    x = problem.initial_guess(problem.human.standing_qpos())
    return problem, x


def _rows(problem, x, node, area, world):
    """The solver's contact rows of ``area`` at ``node`` for the ``world`` wrench there (about
    the area's site), every other wrench as in ``x``."""
    control, wrench = (v.copy() for v in problem.unpack(x))
    a = problem.area_names.index(area)
    qpos = solution_at(problem, x).qpos[node]
    rotation = world_areas(problem, qpos)[a].rotation
    local = np.concatenate([rotation.T @ world[:3], rotation.T @ world[3:]])
    wrench[6 * a : 6 * a + 6, node] = local / problem.wrench_scale
    return contact_rows(problem, problem.pack(control, wrench), node, area)


def test_a_tilted_knees_rows_are_the_environments_level_ones(kneeling):
    problem, x = kneeling
    node = problem.grid.n_nodes - 1  # kneeling on the right knee
    a = problem.area_names.index(AREA)
    assert problem.active[node, a]
    assert problem.level_areas[a] and not problem.level_areas[problem.area_names.index("left_sole")]
    qpos = solution_at(problem, x).qpos[node]

    env = gym.make("predyn/Kneel-v0").unwrapped
    env.data.qpos[:] = qpos
    mujoco.mj_forward(env.model, env.data)
    i = env.area_names.index(AREA)
    tilt = np.degrees(np.arccos(env.data.site_xmat[env.area_sites[i]][8]))
    assert tilt > 10.0  # else the site's frame and the level one would barely differ
    active = np.zeros(len(env.area_names), dtype=bool)
    active[i] = True
    (level_area,) = env._contact_areas(active)
    np.testing.assert_allclose(level_area.e3, [0.0, 0.0, 1.0])
    assert env.area_sizes[i] == pytest.approx(tuple(problem.body_areas[a].size))

    rng = np.random.default_rng(3)
    agree, outcomes, site_frame_wrong = 0, set(), 0
    site_rotation = env.data.site_xmat[env.area_sites[i]].reshape(3, 3)
    for _ in range(200):
        normal = rng.uniform(50.0, 400.0)
        force = np.array([*rng.normal(0.0, 0.5 * normal, 2), normal])
        moment = np.array([*rng.normal(0.0, 0.02 * normal, 2), rng.normal(0.0, 0.01 * normal)])
        world = np.concatenate([force, moment])
        solver_ok = bool(np.all(_rows(problem, x, node, AREA, world) >= -1e-9))
        env_ok = linear_constraints_satisfied(level_area, world, 1e-9)
        agree += solver_ok == env_ok
        outcomes.add(env_ok)
        # The site's own (tilted) frame, which the solver used before, judges it otherwise.
        tilted = np.concatenate([site_rotation.T @ world[:3], site_rotation.T @ world[3:]])
        site_ok = bool(np.all(level_area.constraint_matrix @ tilted >= -1e-9 * normal))
        site_frame_wrong += site_ok != env_ok
    assert agree == 200
    assert outcomes == {True, False}
    assert site_frame_wrong > 0


def test_the_reference_has_the_solvers_world_wrenches_at_the_nodes(kneeling):
    """The 100 Hz reference turns each area's wrench into the world from the frame the solver
    has it in (a rounded area's level frame): at the nodes, the solver's world wrenches."""
    problem, x = kneeling
    control, wrench = (v.copy() for v in problem.unpack(x))
    wrench += np.random.default_rng(4).normal(0.0, 0.3, wrench.shape)
    x = np.clip(problem.pack(control, wrench), problem.lbx, problem.ubx)  # areas up carry 0
    sol = solution_at(problem, x)
    dense, _ = dense_motion(problem, sol, contact_figures(problem, sol))
    at = [int(np.argmin(np.abs(dense.times - t))) for t in sol.times]
    a = problem.area_names.index(AREA)
    assert np.abs(sol.wrenches[:, a]).max() > 10.0  # the knee carries something
    scale = float(np.abs(sol.wrenches).max())
    np.testing.assert_allclose(dense.wrenches[at], sol.wrenches, rtol=0, atol=1e-9 * scale)


def test_the_zmp_methods_support_rectangle_of_a_tilted_knee_lies_level(kneeling):
    """The ZMP method's support polygon (sec. 4.6) takes a rounded area's corners from its
    level rectangle too: at the tilted knee, the solver's corners are the environment's."""
    problem, x = kneeling
    node = problem.grid.n_nodes - 1
    a = problem.area_names.index(AREA)
    corners = ca.Function("corners", [problem.x], problem.support_corners(node, a))
    solver = np.array([np.asarray(c).ravel() for c in corners(x)])

    env = gym.make("predyn/Kneel-v0").unwrapped
    env.data.qpos[:] = solution_at(problem, x).qpos[node]
    mujoco.mj_forward(env.model, env.data)
    i = env.area_names.index(AREA)
    active = np.zeros(len(env.area_names), dtype=bool)
    active[i] = True
    (area,) = env._contact_areas(active)
    expected = area.center + area.vertices[:, :1] * area.e1 + area.vertices[:, 1:] * area.e2
    assert np.ptp(solver[:, 2]) < 1e-9  # level, where the tilted site's corners are not
    for corner in solver:
        assert np.min(np.linalg.norm(expected - corner, axis=1)) < 1e-9
