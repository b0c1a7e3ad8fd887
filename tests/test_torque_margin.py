"""The solver's torque margin (``SolverConfig.torque_margin``): the torque-limit rows at the
nodes and interval points hold within the drawn-in limits, and only the torque rows move."""

import numpy as np
import pytest
from helpers import rows_by_label, shaken_motion

from predyn.envs.human.model import HumanModel
from predyn.envs.tasks import KNEEL
from predyn.optim.problem import PredictiveProblem, SolverConfig

GRID = {"n_nodes": 6, "n_control": 6, "interval_points": 1}


@pytest.fixture(scope="module")
def human():
    return HumanModel()


def _problem(human, margin):
    config = SolverConfig(**GRID, torque_margin=margin)
    return PredictiveProblem(human, KNEEL, np.array(KNEEL.default_target), config)


def test_the_torque_rows_keep_the_margin_and_nothing_else_moves(human):
    plain, drawn = _problem(human, 0.0), _problem(human, 0.25)
    x = shaken_motion(plain)
    rows, tight = rows_by_label(plain, x), rows_by_label(drawn, x)
    assert rows.keys() == tight.keys()
    lo, hi = human.mj_model.actuator_ctrlrange.T
    torque_rows = [label for label in rows if label.startswith("torque limits")]
    assert any("+" in label for label in torque_rows)  # interval points too
    assert len(torque_rows) == 6 + 5
    for label, (values, low, high) in tight.items():
        values0, low0, high0 = rows[label]
        np.testing.assert_array_equal(values, values0)  # the same motion, the same torques
        if label in torque_rows:
            np.testing.assert_allclose(low, 0.75 * lo)
            np.testing.assert_allclose(high, 0.75 * hi)
            np.testing.assert_array_equal(low0, lo)
        else:
            np.testing.assert_array_equal(low, low0)
            np.testing.assert_array_equal(high, high0)


@pytest.mark.parametrize("margin", [1.0, -0.1])
def test_a_margin_outside_0_to_1_is_refused(human, margin):
    with pytest.raises(ValueError, match="torque_margin"):
        _problem(human, margin)
