"""The solver's contact figures leave unloaded areas out of the NCM margin."""

import numpy as np
from helpers import solution_at

from predyn.envs.human.model import HumanModel
from predyn.envs.tasks import KNEEL
from predyn.optim.export import contact_figures
from predyn.optim.problem import PredictiveProblem, SolverConfig


def test_an_area_down_but_unloaded_has_no_ncm_margin():
    problem = PredictiveProblem(
        HumanModel(), KNEEL, np.array(KNEEL.default_target), SolverConfig(n_nodes=8, n_control=8)
    )
    x = problem.initial_guess(problem.human.standing_qpos())
    control, wrench = (v.copy() for v in problem.unpack(x))
    k = 0
    down = np.flatnonzero(problem.active[k])
    assert len(down) >= 2
    loaded = contact_figures(problem, solution_at(problem, problem.pack(control, wrench)))
    assert np.isfinite(loaded.min_ncm_margin_m)
    # One area's wrench to rounding size, its moment a million times its force: the NCM point
    # of that wrench lies metres away, and it carries nothing.
    a = down[0]
    for tiny in (0.0, 1e-14):
        wrench[6 * a : 6 * a + 6, k] = tiny * np.array([0, 0, 1.0, 1e6, 1e6, 0])
        figures = contact_figures(problem, solution_at(problem, problem.pack(control, wrench)))
        assert np.isnan(figures.ncm_points[k, a]).all()
        assert np.isfinite(figures.min_ncm_margin_m)
        assert figures.min_ncm_margin_m > -0.01
