"""Reward terms: pure functions on hand-built inputs, the reward sum, NCM of the re-partition."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import predyn  # noqa: F401
from predyn.envs import ENVIRONMENTS, rewards
from predyn.envs.contact import check_feasibility
from predyn.envs.env_config import DEFAULT_REWARD_SCALES

ENV_IDS = [env_id for env_id, _, _ in ENVIRONMENTS]


def _features(offset=0.0):
    return {
        "joint_angles": np.full(49, offset),
        "root_quat": np.array([1.0, 0.0, 0.0, 0.0]),
        "joint_velocities": np.full(49, 2 * offset),
        "end_effectors": np.zeros((9, 3)) + offset,
        "com": np.array([0.0, 0.0, 1.0 + offset]),
    }


def test_imitation_terms_are_exp_kernels():
    ref, same, off = _features(), _features(), _features(0.1)
    for fn in (
        rewards.pose_reward,
        rewards.velocity_reward,
        rewards.end_effector_reward,
        rewards.com_reward,
    ):
        assert fn(same, ref, 3.0) == 1.0
    assert math.isclose(rewards.pose_reward(off, ref, 2.0), math.exp(-2.0 * 49 * 0.01))
    assert math.isclose(rewards.velocity_reward(off, ref, 0.1), math.exp(-0.1 * 49 * 0.04))
    assert math.isclose(rewards.end_effector_reward(off, ref, 40.0), math.exp(-40 * 27 * 0.01))
    assert math.isclose(rewards.com_reward(off, ref, 10.0), math.exp(-10 * 0.01))
    turned = _features()
    turned["root_quat"] = np.array([math.cos(0.25), 0.0, 0.0, math.sin(0.25)])  # 0.5 rad
    assert math.isclose(rewards.pose_reward(turned, ref, 2.0), math.exp(-2.0 * 0.25))


def test_joint_discomfort_eq_5_11_1():
    lower, upper = np.array([0.0, -1.0]), np.array([2.0, 1.0])
    assert rewards.joint_discomfort(np.array([1.0, 0.0]), lower, upper, 5) == 0.0
    assert math.isclose(rewards.joint_discomfort(np.array([1.5, 0.0]), lower, upper, 5), 1.0)
    assert math.isclose(
        rewards.joint_discomfort(np.array([2.0, -1.0]), lower, upper, 5), 2 * 2.0**10
    )
    assert math.isclose(rewards.joint_discomfort(np.array([2.0, 0.0]), lower, upper, 10), 2.0**20)


def test_aim_error_and_contacts_and_margins():
    eye, rear, front = np.zeros(3), np.array([0.1, 0, 0]), np.array([0.5, 0, 0])
    assert rewards.aim_error(eye, rear, front, np.array([10.0, 0, 0])) < 1e-12
    err = rewards.aim_error(eye, rear, front, np.array([10.0, 10.0, 0]))
    assert math.isclose(err, math.pi / 4)
    # The rifle's pointing alone: an eye off the line does not count, the rear sight is the
    # apex (the target 10 m along and 1 m off the line from it).
    far_eye = np.array([0.0, 0.3, 0.2])
    assert rewards.aim_error(far_eye, rear, front, np.array([10.0, 0, 0])) > 0.01
    assert rewards.sight_error(rear, front, np.array([10.0, 0, 0])) < 1e-12
    off = rewards.sight_error(rear, front, np.array([10.1, 1.0, 0]))
    assert math.isclose(off, math.atan2(1.0, 10.0))
    assert rewards.contact_share([True, True, False], [True, False, True]) == 0.5
    assert rewards.contact_share([False], [False]) == 1.0
    weight, stature = 800.0, 1.75
    margins = np.array([80.0, 140.0, 100.0, 100.0, 400.0, 500.0, 600.0, 700.0, 70.0, 1e9])
    tip, slip = rewards.normalised_margins(margins, weight, stature)
    assert math.isclose(tip, 80.0 / (weight * stature))
    assert math.isclose(slip, 70.0 / (weight * stature))
    margins[2] = -np.inf
    margins[4] = np.inf
    assert rewards.normalised_margins(margins, weight, stature)[0] == -1.0
    assert rewards.dynamic_effort(np.array([3.0, 4.0])) == 25.0


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reward_is_sum_of_info_terms(env_id):
    env = gym.make(env_id, reward_scales={"alive": 0.3, "effort": -1e-4})
    env.reset(seed=0)
    env.action_space.seed(0)
    scales = env.unwrapped.config.reward.scales
    for _ in range(20):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        weighted = {k[len("reward_") :]: v for k, v in info.items() if k.startswith("reward_")}
        assert set(weighted) == set(info["terms"])
        assert math.isclose(reward, sum(weighted.values()), rel_tol=1e-12, abs_tol=1e-12)
        for name, value in info["terms"].items():
            assert math.isclose(weighted[name], scales[name] * value, rel_tol=1e-12)
        if terminated or truncated:
            env.reset()
    assert scales["alive"] == 0.3 and scales["pose"] == DEFAULT_REWARD_SCALES["pose"]


def test_aim_terms_are_kernels_of_the_step_aim_error():
    """The aim terms are kernels of the info's aim error, 5 and 1 deg wide (fine: 0 by default)."""
    env = gym.make("predyn/Aim-v0", reward_scales={"aim_fine": 2.0})
    env.reset(seed=1)
    env.action_space.seed(1)
    cfg = env.unwrapped.config.reward
    fine_seen = []
    for _ in range(30):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        err = math.radians(info["aim_error_deg"])
        terms = info["terms"]
        assert math.isclose(terms["aim"], math.exp(-err * err / math.radians(5.0) ** 2))
        assert math.isclose(terms["aim_fine"], math.exp(-err * err / math.radians(1.0) ** 2))
        assert terms["aim_fine"] <= terms["aim"]
        assert math.isclose(info["reward_aim_fine"], 2.0 * terms["aim_fine"])
        fine_seen.append(terms["aim_fine"])
        if terminated or truncated:
            env.reset()
    assert cfg.scales["aim_fine"] == 2.0 and DEFAULT_REWARD_SCALES["aim_fine"] == 0.0
    prone = gym.make("predyn/Prone-v0")
    prone.reset(seed=0)
    assert "aim_fine" not in prone.step(prone.action_space.sample())[4]["terms"]  # no aim task


def _hold_action(env):
    """PD targets at the current joint angles: hold the posture."""
    u = env.unwrapped
    q = u.data.qpos[7:]
    return (2.0 * (q - u.target_lower) / (u.target_upper - u.target_lower) - 1.0).astype(np.float32)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_repartitioned_wrenches_satisfy_ncm_when_feasible(env_id):
    env = gym.make(env_id)
    env.reset(seed=2)
    rng = np.random.default_rng(2)
    u = env.unwrapped
    checked = feasible_steps = 0
    for k in range(60):
        noise = rng.normal(0.0, 0.05, 49) if k >= 30 else np.zeros(49)
        action = np.clip(_hold_action(env) + noise, -1, 1).astype(np.float32)
        _, _, terminated, truncated, info = env.step(action)
        c = u._last_contact
        if c.areas:
            # A feasible partition exists (exact LP, sec. 11.4), by more than the QP's
            # tolerance: every margin above 0.1 % of the body weight (N or N m). Closer to
            # the edge, OSQP's 1e-6 accuracy cannot tell feasible from infeasible.
            exists = check_feasibility(c.ige_about, c.about, c.areas).feasible and (
                np.min(info["margins"]) > 1e-3 * u.body_weight_n
            )
            wrenches = c.wrenches[c.active]
            if exists:
                feasible_steps += 1
                assert info["ncm_feasible"]
                scale = np.linalg.norm(c.ige_about[:3])
                for area, wrench in zip(c.areas, wrenches, strict=True):
                    # NCM (7.7.16), friction pyramid (7.8.1), torsion (7.8.8), to OSQP's
                    # accuracy (1e-6 in the QP's units, forces scaled by the IGE force).
                    rows = area.constraint_matrix @ area.to_local(wrench)
                    assert rows.min() >= -1e-4 * scale, area.name
                    assert wrench[2] > 0.0 or np.allclose(wrench, 0.0, atol=1e-4 * scale)
                total = np.zeros(6)
                for area, wrench in zip(c.areas, wrenches, strict=True):
                    total[:3] += wrench[:3]
                    total[3:] += wrench[3:] + np.cross(area.center - c.about, wrench[:3])
                np.testing.assert_allclose(total, -c.ige_about, atol=1e-4 * scale)
                assert info["terms"]["ncm_violation"] == 0.0
            checked += 1
        if terminated or truncated:
            break
    assert checked >= 10 and feasible_steps >= 5


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_zmp_shortcut_only_skips_infeasible_steps(env_id):
    """Steps the ZMP test declares unsupported have no feasible partition (exact LP)."""
    env = gym.make(env_id)
    env.reset(seed=5)
    env.action_space.seed(5)
    u = env.unwrapped
    skipped = 0
    for _ in range(150):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        c = u._last_contact
        if c.objective == "zmp_outside":
            skipped += 1
            assert not check_feasibility(c.ige_about, c.about, c.areas).feasible
            assert info["terms"]["ncm_violation"] > 0.0 and not info["ncm_feasible"]
        if terminated or truncated:
            env.reset()
    assert skipped > 0
