"""The solver's centre-of-pressure margin (``SolverConfig.cop_margin``): the NCM rows of an
area admit a pure normal force exactly where its centre of pressure lies in the middle
``1 - margin`` of the area's length and width, checked on a grid of points against that
rectangle."""

import numpy as np
import pytest
from helpers import contact_rows

from predyn.envs.human.model import HumanModel
from predyn.envs.tasks import KNEEL
from predyn.optim.problem import PredictiveProblem, SolverConfig

GRID = {"n_nodes": 8, "n_control": 8}


@pytest.fixture(scope="module")
def human():
    return HumanModel()


def _ncm_rows(problem, node, area, cop, force=300.0):
    """The NCM rows of ``area`` at ``node`` for a normal ``force`` at ``cop`` (area frame, m),
    every other wrench zero."""
    control, wrench = problem.unpack(problem.initial_guess(problem.human.standing_qpos()))
    wrench = np.zeros_like(wrench)
    px, py = cop
    local = np.array([0.0, 0.0, force, py * force, -px * force, 0.0])
    a = problem.area_names.index(area)
    wrench[6 * a : 6 * a + 6, node] = local / problem.wrench_scale
    return contact_rows(problem, problem.pack(control, wrench), node, area)


@pytest.mark.parametrize("margin", [0.0, 0.25])
def test_the_centre_of_pressure_keeps_the_margin(human, margin):
    problem = PredictiveProblem(
        human, KNEEL, np.array(KNEEL.default_target), SolverConfig(**GRID, cop_margin=margin)
    )
    node = problem.grid.n_nodes - 1  # kneeling: the feet and the knee down
    for area in ("left_sole", "right_knee"):
        assert problem.active[node, problem.area_names.index(area)]
        length, width = problem.body_areas[problem.area_names.index(area)].size
        for u in np.linspace(-1.0, 1.0, 9):
            for v in np.linspace(-1.0, 1.0, 9):
                rows = _ncm_rows(problem, node, area, (0.5 * u * length, 0.5 * v * width))
                inside = max(abs(u), abs(v)) <= 1.0 - margin + 1e-12
                assert bool(np.all(rows >= -1e-9)) == inside, (area, u, v)


def test_a_margin_of_one_is_refused(human):
    with pytest.raises(ValueError, match="cop_margin"):
        PredictiveProblem(human, KNEEL, np.array(KNEEL.default_target), SolverConfig(cop_margin=1))
