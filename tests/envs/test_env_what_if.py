"""What-if steps: a rollout ahead on a copy of the physics leaves the episode alone."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import predyn  # noqa: F401  (registers the environments)


def _env():
    env = gym.make("predyn/Kneel-v0")
    env.reset(seed=3)
    return env


def _actions(env, n, seed=0):
    rng = np.random.default_rng(seed)
    return [0.1 * rng.uniform(-1, 1, env.action_space.shape).astype(np.float32) for _ in range(n)]


def test_what_if_steps_leave_the_episode_as_it_was():
    env, twin = _env(), _env()
    u = env.unwrapped
    for a in _actions(env, 3):
        env.step(a)
        twin.step(a)
    data, qpos, qvel = u.data, u.data.qpos.copy(), u.data.qvel.copy()
    clock = (u.time_s, u.step_count)
    with u.what_if():
        assert u.data is not data
        for a in _actions(env, 5, seed=1):
            u.advance(a)
        assert u.step_count == clock[1] + 5
        assert np.abs(u.data.qpos - qpos).max() > 1e-4  # the copy moved ...
    assert u.data is data  # ... the episode did not
    assert np.array_equal(u.data.qpos, qpos) and np.array_equal(u.data.qvel, qvel)
    assert (u.time_s, u.step_count) == clock
    a = _actions(env, 1, seed=2)[0]
    obs, *_ = env.step(a)
    twin_obs, *_ = twin.step(a)
    assert np.array_equal(obs, twin_obs)  # the next step is the one it would have been


def test_advance_is_the_physics_of_a_step():
    env, twin = _env(), _env()
    u = env.unwrapped
    actions = _actions(env, 4)
    with u.what_if():
        for a in actions:
            u.advance(a)
        predicted = u.data.qpos.copy(), u.observation()
    for a in actions:
        obs, *_ = twin.step(a)
    assert np.array_equal(predicted[0], twin.unwrapped.data.qpos)
    assert np.array_equal(predicted[1], obs)
