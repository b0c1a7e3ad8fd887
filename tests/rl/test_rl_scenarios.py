"""Training environments: reference-state initialisation, hidden reference, reference actions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import predyn  # noqa: F401
from predyn.envs.env_config import InvalidEnvOption
from predyn.rl.scenarios import (
    PolicySide,
    Scenario,
    ScenarioEnv,
    make_scenario_env,
    scenario_from_reference,
)


def test_reference_init_option_is_validated(training_reference):
    with pytest.raises(InvalidEnvOption, match="reference_init.*'first', 'random'"):
        gym.make("predyn/Aim-v0", reference=training_reference, reference_init="middle")


def test_random_reference_frames_start_episodes(training_reference):
    env = gym.make(
        "predyn/Aim-v0", reference=training_reference, reference_init="random", reset_noise_rad=0
    )
    u = env.unwrapped
    starts = set()
    for seed in range(8):
        env.reset(seed=seed)
        starts.add(u.step_count)
        np.testing.assert_allclose(u.time_s, u.step_count * u.config.control_dt)
        np.testing.assert_allclose(u.data.qpos, u._ref_qpos[u.step_count])
    assert len(starts) > 4 and max(starts) < round(u.task.duration_s / u.config.control_dt)
    first = gym.make("predyn/Aim-v0", reference=training_reference)
    first.reset(seed=0)
    assert first.unwrapped.step_count == 0  # the default is unchanged


def test_random_starts_with_hold_reach_into_the_held_end(training_reference):
    env = gym.make(
        "predyn/Aim-v0",
        reference=training_reference,
        reference_init="random_with_hold",
        reset_noise_rad=0,
        control_frequency_hz=25,
        hold_s=1.0,
    )
    u = env.unwrapped
    motion, episode = 25, 50  # the aim task's second, and the hold's after it, at 25 Hz
    starts = []
    for seed in range(40):
        env.reset(seed=seed)
        starts.append(u.step_count)
        np.testing.assert_allclose(u.data.qpos, u._ref_qpos[u.step_count])
    assert 0 <= min(starts) and max(starts) < episode
    # Uniform over 50 frames: 40 draws all in the first 25 has odds of 2^-40.
    assert sum(s >= motion for s in starts) > 5
    np.testing.assert_allclose(u._ref_qpos[motion:episode], np.tile(u._ref_qpos[motion], (25, 1)))


def test_hidden_reference_gives_the_layout_of_an_env_without_one(training_reference):
    slot = make_scenario_env("aim", scenario_from_reference(training_reference), False)
    plain = gym.make("predyn/Aim-v0")
    assert slot.env.observation_space.shape == plain.observation_space.shape
    shown = make_scenario_env("aim", scenario_from_reference(training_reference), True)
    assert shown.env.observation_space.shape[0] > plain.observation_space.shape[0]


@pytest.mark.parametrize("hold_s", [None, 1.2])
def test_task_clock_ends_episodes_started_late(training_reference, hold_s):
    hold = {} if hold_s is None else {"hold_s": hold_s}
    slot = make_scenario_env(
        "aim", scenario_from_reference(training_reference), False, "random",
        control_frequency_hz=25, **hold,
    )
    slot.env.reset(seed=1)
    start = slot.unwrapped.step_count
    steps = 0
    while True:
        action = slot.actions[slot.unwrapped.step_count]
        _, _, terminated, truncated, info = slot.env.step(action)
        steps += 1
        if terminated or truncated:
            break
    assert truncated and not terminated
    # The task's second and the hold (0.5 s by default) at 25 Hz.
    assert start + steps == round((1.0 + (hold_s or 0.5)) * 25)


@pytest.mark.slow
def test_reference_actions_reproduce_the_reference(training_reference):
    """The PD servos fed the inverted reference torques stay on the reference."""
    slot = make_scenario_env(
        "aim", scenario_from_reference(training_reference), False, reset_noise_rad=0.0
    )
    slot.env.reset(seed=0)
    errors = []
    while True:
        action = slot.actions[slot.unwrapped.step_count]
        _, _, terminated, truncated, info = slot.env.step(action)
        errors.append(info["joint_error_deg"])
        if terminated or truncated:
            break
    assert truncated and not terminated
    assert np.mean(errors) < 1.0 and max(errors) < 2.0
    assert info["aim_error_deg"] < 10.0


def test_scenarios_are_drawn_per_reset(training_reference, held_out_reference):
    scenarios = [
        scenario_from_reference(training_reference, "a"),
        scenario_from_reference(held_out_reference, "b"),
    ]
    env = ScenarioEnv("aim", scenarios, control_frequency_hz=50)
    drawn = {env.reset(seed=s)[1]["scenario"] for s in range(6)}
    assert drawn == {"a", "b"}
    targets = {tuple(env.slot(i).unwrapped.target.round(3)) for i in range(2)}
    assert targets == {(10.0, -1.0, 1.45), (10.0, 1.0, 1.45)}
    avatars = ScenarioEnv("prone", [Scenario(None, "santos"), Scenario(None, "sophia")])
    masses = set()
    for seed in range(6):
        avatars.reset(seed=seed)
        masses.add(avatars.current.unwrapped.config.avatar.mass_kg)
    assert masses == {78.0, 60.0}


@pytest.mark.parametrize("residual_rad", [0.0, 0.3])
def test_a_policy_on_the_physics_alone_plays_the_episodes_motion(training_reference, residual_rad):
    """``PolicySide`` and ``advance`` play a policy as ``step`` does, to the bit: the per-step
    contact analysis, rewards and terminations feed neither the observation nor the physics."""

    def episode(physics_alone: bool) -> tuple[list[np.ndarray], np.ndarray]:
        slot = make_scenario_env(
            "aim", scenario_from_reference(training_reference, "0000"), False, "first",
            residual_rad, reset_noise_rad=0.01,
        )
        obs, _ = slot.env.reset(seed=4)
        side, u = PolicySide(slot.env), slot.unwrapped
        weights = np.random.default_rng(0).normal(0.0, 0.05, (u.action_space.shape[0], len(obs)))
        seen = []
        for _ in range(30):
            if physics_alone:
                obs = side.observe()
            seen.append(obs.copy())
            action = np.tanh(weights @ obs).astype(np.float32)  # a policy of the observation
            if physics_alone:
                u.advance(side.env_action(action))
            else:
                obs, *_ = slot.env.step(action)
        return seen, u.data.qpos.copy()

    stepped, alone = episode(False), episode(True)
    assert all(np.array_equal(a, b) for a, b in zip(stepped[0], alone[0], strict=True))
    assert np.array_equal(stepped[1], alone[1])


def test_the_policy_side_refuses_action_wrappers_it_cannot_play(training_reference):
    slot = make_scenario_env(
        "aim", scenario_from_reference(training_reference, "0000"), False, "first", 0.3
    )
    with pytest.raises(ValueError, match="ClipAction"):
        PolicySide(gym.wrappers.ClipAction(slot.env))
