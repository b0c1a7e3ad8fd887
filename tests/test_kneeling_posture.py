"""The kneeling firing posture (the final frame of the kneel task) against armor and avatars.

Seed sec. 5.13.2: armor chiclets behind the right knee narrow its range, and the predicted
posture must respect the narrower range and pay for it. Sec. 5.13.3: different avatars kneel
differently for the same target. Each case is the static posture problem, not the whole motion.
"""

import numpy as np
import pytest

from predyn.envs.human.avatar import armor_catalogue, load_avatar
from predyn.envs.human.joints import JOINT_NAMES
from predyn.envs.human.model import HumanModel
from predyn.envs.tasks import KNEEL
from predyn.optim.dynamics import N_BASE
from predyn.optim.predict import solve_final_posture

RIGHT_KNEE = N_BASE + JOINT_NAMES.index("right_knee_flexion")


def _kneel(name: str, armor: tuple[str, ...] = ()):
    human = HumanModel(load_avatar(name, armor=armor))
    problem, solution = solve_final_posture(human, KNEEL, np.array(KNEEL.default_target))
    assert solution.success, (name, armor, solution.status)
    return human, problem, solution


@pytest.fixture(scope="module")
def santos():
    return _kneel("santos")


@pytest.mark.slow
def test_armor_behind_the_knee_narrows_the_kneel_and_costs_effort(santos):
    _, _, free = santos
    limit = armor_catalogue()["knee_chiclets_close"].joint_range_deg["right_knee_flexion"][1]
    _, _, armored = _kneel("santos", ("knee_chiclets_close",))
    free_knee = np.degrees(free.q[-1, RIGHT_KNEE])
    armored_knee = np.degrees(armored.q[-1, RIGHT_KNEE])
    assert free_knee > limit + 20  # unarmored, the right knee bends well past the armor's limit
    assert armored_knee <= limit + 1e-6
    assert armored.effort > free.effort  # a narrower range and heavier legs cost effort


@pytest.mark.slow
def test_taller_heavier_avatars_kneel_higher_and_work_harder(santos):
    """Santos A (tall, heavy) and Santos C (short, lean) of sec. 5.13.3 at the same target."""
    results = {"santos": santos, "santos_a": _kneel("santos_a"), "santos_c": _kneel("santos_c")}
    statures = {k: h.avatar.stature_m for k, (h, _, _) in results.items()}
    assert statures["santos_c"] < statures["santos"] < statures["santos_a"]
    pelvis = {k: s.qpos[-1, 2] for k, (_, _, s) in results.items()}
    effort = {k: s.effort for k, (_, _, s) in results.items()}
    assert pelvis["santos_c"] < pelvis["santos"] < pelvis["santos_a"]
    assert effort["santos_c"] < effort["santos"] < effort["santos_a"]
    assert all(s.max_violation < 1e-6 for _, _, s in results.values())
