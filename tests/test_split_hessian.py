"""The Hessian of the Lagrangian in parts by time node, evaluated in parallel threads."""

import casadi as ca
import numpy as np
import pytest

from predyn.envs.human.model import HumanModel
from predyn.envs.tasks import AIM
from predyn.envs.tasks.prone import AIM_PRONE, GOING_PRONE_1
from predyn.optim.problem import PredictiveProblem, SolverConfig
from predyn.optim.solve import hessian_parts, split_hessian

COARSE = {"n_nodes": 5, "n_control": 4}


@pytest.fixture(scope="module")
def human():
    return HumanModel()


@pytest.fixture(scope="module")
def going_prone(human):
    return PredictiveProblem(
        human, GOING_PRONE_1, np.array(AIM_PRONE.default_target), SolverConfig()
    )


def test_rows_and_terms_are_placed_at_the_time_of_their_variables(going_prone):
    """Each node's dynamics rows (base equilibrium, torque limits) and its effort term fall
    at that node or, through the spline's control points reaching the next node, one after
    (the fixed start's and the last), in time order."""
    row_nodes, term_nodes = going_prone.lagrangian_nodes()
    n_nodes = going_prone.grid.n_nodes
    placed = {}
    offset = 0
    for c in going_prone.constraints:
        n = c.g.shape[0]
        for label in ("base equilibrium, node ", "torque limits, node "):
            if c.label.startswith(label):
                at = np.unique(row_nodes[offset : offset + n])
                assert len(at) == 1, c.label
                placed.setdefault(int(c.label.removeprefix(label)), set()).add(int(at[0]))
        offset += n
    assert sorted(placed) == list(range(n_nodes))
    assert all(len(v) == 1 for v in placed.values())  # both blocks of a node together
    nodes = np.array([placed[k].pop() for k in range(n_nodes)])
    assert np.all(np.abs(nodes - np.arange(n_nodes)) <= 1)
    assert np.all(np.diff(nodes) >= 0)
    assert np.all(np.abs(term_nodes[:n_nodes] - np.arange(n_nodes)) <= 1)


@pytest.mark.parametrize("n_parts", [2, 3])
def test_parts_are_runs_of_nodes_that_hold_every_row_once_at_about_equal_size(going_prone, n_parts):
    parts = hessian_parts(going_prone, n_parts)
    assert len(parts) == n_parts
    rows = np.concatenate([r for r, _ in parts])
    terms = np.concatenate([t for _, t in parts])
    np.testing.assert_array_equal(np.sort(rows), np.arange(going_prone.g.shape[0]))
    np.testing.assert_array_equal(np.sort(terms), np.arange(len(going_prone.objective_terms)))
    row_nodes, _ = going_prone.lagrangian_nodes()
    for (a, _), (b, _) in zip(parts[:-1], parts[1:], strict=True):
        assert row_nodes[a].max() < row_nodes[b].min()
    sizes = []
    for r, t in parts:
        expr = ca.vertcat(going_prone.g[r], *[going_prone.objective_terms[i] for i in t])
        sizes.append(ca.Function("part", [going_prone.x], [expr]).n_instructions())
    shares = np.array(sizes) / sum(sizes)
    assert shares.max() < 1.5 / n_parts, shares


@pytest.mark.slow
def test_the_split_hessian_is_the_hessian_of_the_lagrangian(human):
    """At random points and multipliers, the parts' sum equals CasADi's Hessian of
    ``sigma f + lam^T g`` in one piece (upper triangle), for two and three parts."""
    problem = PredictiveProblem(human, AIM, np.array(AIM.default_target), SolverConfig(**COARSE))
    x, p = problem.x, problem.p
    sigma, lam = ca.SX.sym("sigma"), ca.SX.sym("lam", problem.g.shape[0])
    whole = ca.triu(ca.hessian(sigma * problem.f + ca.dot(lam, problem.g), x)[0])
    reference = ca.Function("whole", [x, p, sigma, lam], [whole])
    rng = np.random.default_rng(5)
    points = [
        (
            rng.normal(scale=0.3, size=x.shape[0]),
            rng.normal(size=3),
            float(rng.uniform(0.5, 2.0)),
            rng.normal(size=problem.g.shape[0]),
        )
        for _ in range(3)
    ]
    for n_parts in (2, 3):
        split = split_hessian(problem, n_parts)
        assert split.name_in() == ["x", "p", "lam_f", "lam_g"]
        for point in points:
            expected = reference(*point).sparse().toarray()
            got = split(*point).sparse().toarray()
            assert np.allclose(got, np.triu(got))
            scale = np.abs(expected).max()
            np.testing.assert_allclose(got, expected, rtol=0, atol=1e-11 * scale)
