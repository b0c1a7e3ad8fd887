"""Solvers built ahead in child processes for the parts of a chain (coarse grids)."""

import casadi as ca
import numpy as np
import pytest

from predyn.envs.human.model import HumanModel
from predyn.envs.tasks import AIM
from predyn.envs.tasks.prone import AIM_PRONE, GOING_PRONE_1, GOING_PRONE_2
from predyn.optim.predict import chain_guess
from predyn.optim.problem import PredictiveProblem, SolverConfig
from predyn.optim.solve import SolverProcess, SolverProcessDied, solve, solver_key

COARSE = {"n_nodes": 5, "n_control": 4}


@pytest.fixture(scope="module")
def human():
    return HumanModel()


@pytest.fixture(scope="module")
def kneeling_start(human):
    """A posture of the end of going prone's first part (its inverse-kinematics guess)."""
    return chain_guess(human, GOING_PRONE_1, np.array(GOING_PRONE_1.default_target), None)


@pytest.mark.parametrize("task", [GOING_PRONE_2, AIM_PRONE], ids=lambda t: t.name)
def test_the_start_posture_enters_the_bounds_of_the_start_rows_not_the_solver(
    human, kneeling_start, task
):
    """Two problems of one part from different start postures have the same objective and
    constraint functions (at random points); only the start rows' bounds differ, and they
    are the start posture's coordinates."""
    target = np.array(task.default_target)
    config = SolverConfig(**COARSE)
    standing = PredictiveProblem(human, task, target, config)
    kneeling = PredictiveProblem(human, task, target, config, start_qpos=kneeling_start)
    assert solver_key(standing, False) == solver_key(kneeling, False)
    functions = [ca.Function("fg", [p.x, p.p], [p.f, p.g]) for p in (standing, kneeling)]
    rng = np.random.default_rng(3)
    for _ in range(5):
        x, p = rng.normal(size=standing.x.shape[0]), rng.normal(size=3)
        (f_a, g_a), (f_b, g_b) = (fn(x, p) for fn in functions)
        assert float(f_a) == float(f_b)
        np.testing.assert_array_equal(np.asarray(g_a), np.asarray(g_b))
    np.testing.assert_array_equal(standing.lbx, kneeling.lbx)
    np.testing.assert_array_equal(standing.ubg - standing.lbg, kneeling.ubg - kneeling.lbg)
    differ = np.flatnonzero(standing.lbg != kneeling.lbg)
    rows = [c for c in kneeling.constraints if c.label == "start posture"]
    assert len(rows) == 1 and differ.size > 0
    offset = sum(c.g.shape[0] for c in kneeling.constraints[: kneeling.constraints.index(rows[0])])
    assert offset <= differ.min() and differ.max() < offset + rows[0].g.shape[0]
    np.testing.assert_array_equal(kneeling.lbg[offset : offset + rows[0].g.shape[0]], rows[0].lb)


@pytest.fixture(scope="module")
def going_prone_2_process(human):
    config = SolverConfig(**COARSE, max_iter=8)
    target = np.array(AIM_PRONE.default_target)
    with SolverProcess(human, [GOING_PRONE_2, AIM_PRONE], target, config) as p:
        yield p, config


@pytest.mark.slow
def test_a_solver_built_ahead_in_a_child_solves_as_one_built_here(
    human, kneeling_start, going_prone_2_process
):
    """Built in the child before the start posture is known (from the task's standing
    start, after the solver of another part), the solver takes IPOPT through the same
    iterates as one built for the actual start in this process: same status, iterations and
    decision vector."""
    process, config = going_prone_2_process
    target = np.array(AIM_PRONE.default_target)
    problem = PredictiveProblem(human, GOING_PRONE_2, target, config, start_qpos=kneeling_start)
    x0 = problem.initial_guess(chain_guess(human, GOING_PRONE_2, target, kneeling_start))
    ahead = process.solve(problem, x0)
    here = solve(problem, x0)
    assert ahead.iterations == here.iterations == 8
    assert ahead.status == here.status
    np.testing.assert_array_equal(ahead.x, here.x)
    np.testing.assert_array_equal(ahead.lam_g, here.lam_g)
    assert ahead.max_violation == here.max_violation
    # The child goes on serving, its second solver too; a problem it has no solver for is
    # refused.
    np.testing.assert_array_equal(process.solve(problem, x0).x, here.x)
    aim_prone = PredictiveProblem(human, AIM_PRONE, target, config, start_qpos=kneeling_start)
    assert process.solve(aim_prone, aim_prone.initial_guess(kneeling_start)).iterations == 8
    other = PredictiveProblem(human, AIM, np.array(AIM.default_target), config)
    with pytest.raises(ValueError, match="does not match"):
        process.solve(other, other.initial_guess(human.standing_qpos()))
    with pytest.raises(ValueError, match="cold starts"):
        process.solve(problem, x0, warm=here)


def test_a_child_that_ended_is_reported_not_waited_for(human):
    """A killed child (out of memory, say) raises at once instead of hanging the caller."""
    process = SolverProcess(human, [AIM], np.array(AIM.default_target), SolverConfig(**COARSE))
    process._process.kill()
    problem = PredictiveProblem(human, AIM, np.array(AIM.default_target), SolverConfig(**COARSE))
    with pytest.raises(SolverProcessDied, match="ended"):
        process.solve(problem, np.zeros(problem.x.shape[0]))
    process.close()
    process.close()  # closing again does nothing
