"""The base's equilibrium and the torque limits between the nodes
(``SolverConfig.interval_points``), against Pinocchio's inverse dynamics at those times, and
the reference's wrenches there."""

import casadi as ca
import numpy as np
import pytest
from helpers import pinocchio_torques, solution_at

from predyn.envs.human.model import HumanModel
from predyn.envs.tasks import KNEEL
from predyn.optim.dynamics import N_BASE, euler_rate_matrix, qpos_from_coordinates
from predyn.optim.export import contact_figures, dense_motion, mujoco_velocities, world_areas
from predyn.optim.problem import PredictiveProblem, SolverConfig

GRID = {"n_nodes": 8, "n_control": 8}


@pytest.fixture(scope="module")
def human():
    return HumanModel()


@pytest.fixture(scope="module")
def kneel(human):
    config = SolverConfig(**GRID, interval_points=2)
    return PredictiveProblem(human, KNEEL, np.array(KNEEL.default_target), config)


def _some_motion(problem, seed=0):
    """A guess from standing to standing, its joints and wrenches shaken (any x will do: the
    rows are an identity of the dynamics, not of a solution)."""
    rng = np.random.default_rng(seed)
    x = problem.initial_guess(problem.human.standing_qpos())
    control, wrench = (v.copy() for v in problem.unpack(x))
    control[:, N_BASE:] += rng.uniform(-0.2, 0.2, control[:, N_BASE:].shape)
    wrench += rng.normal(0.0, 1.0, wrench.shape)
    x = problem.pack(control, wrench)
    return np.clip(x, problem.lbx, problem.ubx)  # areas off the ground carry nothing


def test_the_rows_are_pinocchios_inverse_dynamics_between_the_nodes(human, kneel):
    problem = kneel
    grid = problem.grid
    plain = PredictiveProblem(human, KNEEL, np.array(KNEEL.default_target), SolverConfig(**GRID))
    assert problem.g.shape[0] - plain.g.shape[0] == problem.nv * 2 * (grid.n_nodes - 1)
    names = [c.label for c in problem.constraints]
    x = _some_motion(problem)
    g = np.asarray(ca.Function("g", [problem.x, problem.p], [problem.g])(x, problem.target))
    g = g.ravel()
    starts = np.cumsum([0] + [c.g.shape[0] for c in problem.constraints])
    control, wrench = problem.unpack(x)
    lo, hi = human.mj_model.actuator_ctrlrange.T
    landing, checked = 0, 0
    for k in range(grid.n_nodes - 1):
        down = problem.active[k] & problem.active[k + 1]
        landing += int((problem.active[k] != problem.active[k + 1]).any())
        for s in (1 / 3, 2 / 3):
            i = names.index(f"base equilibrium, node {k} + {s:.2f}")
            rows = g[starts[i] : starts[i + 1]]
            j = names.index(f"torque limits, node {k} + {s:.2f}")
            torques = g[starts[j] : starts[j + 1]]
            np.testing.assert_array_equal(problem.lbg[starts[j] : starts[j + 1]], lo)
            np.testing.assert_array_equal(problem.ubg[starts[j] : starts[j + 1]], hi)
            t = np.array([(1 - s) * grid.times[k] + s * grid.times[k + 1]])
            q, qd, qdd = (grid.basis(t, d)[0] @ control for d in range(3))
            qpos = qpos_from_coordinates(q, problem.base)
            qvel, qacc = mujoco_velocities(q, qd, qdd, problem.base)
            local = ((1 - s) * wrench[:, k] + s * wrench[:, k + 1]).reshape(-1, 6)
            local = local * problem.wrench_scale
            areas = world_areas(problem, qpos)
            world = np.array(
                [
                    np.concatenate([area.rotation @ w[:3], area.rotation @ w[3:]])
                    for area, w in zip(areas, local, strict=True)
                ]
            )
            tau = pinocchio_torques(human, problem, qpos, qvel, qacc, down, world)
            # The rows are the base's generalised forces over the body weight: its force in the
            # world, and MuJoCo's pelvis-frame moment mapped onto the Euler rates (by power).
            to_pelvis = np.eye(3) if problem.base is None else problem.base.T
            e = to_pelvis @ euler_rate_matrix(q[3:6])
            expected = np.concatenate([tau[:3], e.T @ tau[3:6]]) / problem.weight
            atol = 1e-9 * (1.0 + np.abs(expected).max())
            np.testing.assert_allclose(rows, expected, rtol=0, atol=atol)
            scale = 1.0 + np.abs(tau).max()
            np.testing.assert_allclose(torques, tau[N_BASE:], rtol=0, atol=1e-9 * scale)
            checked += 1
    assert checked == 2 * (grid.n_nodes - 1)
    assert landing > 0  # the kneel schedule lands areas between some nodes


def test_the_reference_puts_no_wrench_on_an_area_down_at_one_node_only(kneel):
    problem = kneel
    sol = solution_at(problem, _some_motion(problem, seed=1))
    dense, _ = dense_motion(problem, sol, contact_figures(problem, sol))
    nodes = problem.grid.times
    k = np.clip(np.searchsorted(nodes, dense.times, side="right") - 1, 0, len(nodes) - 2)
    inside = ~np.isin(dense.times, nodes)
    for i in np.flatnonzero(inside):
        down = problem.active[k[i]] & problem.active[k[i] + 1]
        np.testing.assert_array_equal(dense.active[i], down)
        assert np.all(dense.wrenches[i][~down] == 0.0)
        assert np.any(dense.wrenches[i][down] != 0.0)
