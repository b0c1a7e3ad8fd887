"""Imitation of a reference motion: loading, observation, imitation terms, tracking loss."""

from __future__ import annotations

import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import predyn  # noqa: F401
from predyn.envs.env_config import IMITATION_TERMS, InvalidEnvOption
from predyn.envs.human.model import HumanModel
from predyn.envs.human.poses import kneeling_aim
from predyn.envs.reference import MARGIN_NAMES, Reference
from predyn.envs.tasks import KNEEL


def synthetic_kneel_reference(path, frames: int = 33) -> Reference:
    """Standing blended into the kneeling aim over the task's duration (not a dynamic motion)."""
    human = HumanModel()
    model = human.mj_model
    start, end = human.standing_qpos(), kneeling_aim(human, KNEEL.default_target)
    times = np.linspace(0.0, KNEEL.duration_s, frames)
    s = 0.5 - 0.5 * np.cos(np.pi * times / KNEEL.duration_s)  # smooth start and stop
    qpos = (1 - s)[:, None] * start + s[:, None] * end
    qpos[:, 3:7] /= np.linalg.norm(qpos[:, 3:7], axis=1, keepdims=True)
    qvel = np.zeros((frames, model.nv))
    for k in range(frames - 1):
        mujoco.mj_differentiatePos(model, qvel[k], times[k + 1] - times[k], qpos[k], qpos[k + 1])
    qacc = np.gradient(qvel, times, axis=0)
    areas = KNEEL.all_areas()
    ref = Reference(
        task="kneel",
        times=times,
        qpos=qpos,
        qvel=qvel,
        qacc=qacc,
        tau=np.zeros((frames, model.nv)),
        area_names=areas,
        wrenches=np.zeros((frames, len(areas), 6)),
        active=KNEEL.contact_matrix(times),
        margins=np.zeros((frames, len(MARGIN_NAMES))),
        target=np.array(KNEEL.default_target),
        solver={"note": "synthetic blend for tests"},
    )
    ref.save(path)
    return ref


@pytest.fixture(scope="module")
def reference_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("reference") / "kneel.npz"
    synthetic_kneel_reference(path)
    return path


def test_reference_observation_and_imitation_terms(reference_file):
    env = gym.make("predyn/Kneel-v0", reference=str(reference_file), reset_noise_rad=0.0)
    u = env.unwrapped
    structure = u.observation_structure
    assert structure["reference"] == (u.model.nq - 7 + 9) * len(u.config.reference_horizons)
    assert sum(structure.values()) == env.observation_space.shape[0]
    obs, _ = env.reset(seed=0)
    ref_obs = obs[u.observation_slices["reference"]]
    np.testing.assert_allclose(ref_obs[:49], u._ref_qpos[1, 7:])
    np.testing.assert_allclose(u.target, KNEEL.default_target)
    _, reward, _, _, info = env.step(np.zeros(49, dtype=np.float32))
    assert set(IMITATION_TERMS) <= set(info["terms"])
    assert all(0.0 <= info["terms"][t] <= 1.0 for t in IMITATION_TERMS)
    assert info["terms"]["com"] > 0.5  # one step from the reference's first frame
    weighted = sum(v for k, v in info.items() if k.startswith("reward_"))
    assert math.isclose(reward, weighted, rel_tol=1e-12)


def test_tracking_is_lost_when_the_avatar_falls_behind(reference_file):
    env = gym.make("predyn/Kneel-v0", reference=str(reference_file), actuation="torque")
    env.reset(seed=0)
    lost = False
    for _ in range(env.spec.max_episode_steps):
        _, _, terminated, truncated, info = env.step(np.zeros(49, dtype=np.float32))
        if terminated:
            lost = info["tracking_lost"] or info["forbidden_contact"]
            break
    assert lost  # with no torque the avatar collapses: it loses the reference or falls


def test_reference_of_another_task_is_refused(reference_file):
    with pytest.raises(InvalidEnvOption, match="reference.*kneel"):
        gym.make("predyn/Aim-v0", reference=str(reference_file))
