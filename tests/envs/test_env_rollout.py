"""Long random rollouts (no NaN), rendering and rerun recording of an episode."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import predyn  # noqa: F401
from predyn.envs import ENVIRONMENTS

ENV_IDS = [env_id for env_id, _, _ in ENVIRONMENTS]
RANDOM_STEPS = 10_000


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_no_nan_in_random_steps(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    env.action_space.seed(0)
    episodes = 0
    for _ in range(RANDOM_STEPS):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        assert all(np.isfinite(v) for k, v in info.items() if k.startswith("reward_"))
        assert np.all(np.isfinite(info["contact_wrenches"]))
        if terminated or truncated:
            env.reset()
            episodes += 1
    assert episodes > 0


def test_rerun_recording_of_an_episode(tmp_path):
    env = gym.make("predyn/Aim-v0", record_path=str(tmp_path))
    env.reset(seed=0)
    for _ in range(10):
        env.step(env.action_space.sample())
    env.reset(seed=1)  # the finished episode is written
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == ["aim_episode_0000.margins.npz", "aim_episode_0000.rrd"]
    margins = np.load(tmp_path / "aim_episode_0000.margins.npz")
    assert margins["margins"].shape == (11, 10)
    assert (tmp_path / "aim_episode_0000.rrd").stat().st_size > 1000
    env.close()


def test_rgb_array_rendering():
    from predyn.envs.render import RenderError

    env = gym.make("predyn/Kneel-v0", render_mode="rgb_array")
    env.reset(seed=0)
    try:
        image = env.render()
    except RenderError as err:  # no OpenGL backend on this machine
        pytest.skip(f"no offscreen OpenGL: {err}")
    assert image.shape == (480, 640, 3) and image.dtype == np.uint8
    assert image.std() > 5.0  # not a blank frame
    env.close()
