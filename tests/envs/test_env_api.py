"""Gymnasium and SB3 API checks, determinism, pickling and option errors of every environment."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import predyn  # noqa: F401  (registers the environments)
from predyn.envs import ENVIRONMENTS
from predyn.envs.env_config import InvalidEnvOption
from predyn.envs.human.avatar import armor_catalogue
from predyn.envs.human.poses import kneeling_aim
from predyn.envs.tasks import KNEEL

ENV_IDS = [env_id for env_id, _, _ in ENVIRONMENTS]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env

    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, warn=False)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_observation_structure_matches_model(env_id):
    env = gym.make(env_id).unwrapped
    m = env.model
    structure = env.observation_structure
    assert sum(structure.values()) == env.observation_space.shape[0]
    assert structure["joint_angles"] == m.nq - 7 == 49
    assert structure["joint_velocities"] == m.nv - 6 == 49
    assert env.action_space.shape == (m.nu,) == (49,)
    assert structure["phase"] == len(env.task.phases)
    assert structure["area_heights"] == structure["scheduled_areas"] == len(env.task.all_areas())
    assert structure["avatar"] == 5 + len(armor_catalogue())
    assert "reference" not in structure
    obs, _ = env.reset(seed=0)
    s = env.observation_slices
    np.testing.assert_allclose(obs[s["joint_angles"]], env.data.qpos[7:])
    np.testing.assert_allclose(obs[s["root_height"]], env.data.qpos[2])
    np.testing.assert_allclose(obs[s["gravity"]], [0, 0, -1], atol=0.05)
    assert obs[s["phase"]].sum() == 1.0 and obs[s["phase"]][0] == 1.0
    np.testing.assert_allclose(obs[s["avatar"]][0], env.config.avatar.stature_m)
    eye_to_target = env.target - env.data.site_xpos[env.eye_site]
    assert np.isclose(np.linalg.norm(obs[s["target"]]), np.linalg.norm(eye_to_target))


def _rollout(env, seed, n=25):
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out_obs, out_rew = [obs], []
    for _ in range(n):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        out_obs.append(obs)
        out_rew.append(reward)
        if terminated or truncated:
            obs, _ = env.reset()
            out_obs.append(obs)
    return np.array(out_obs), np.array(out_rew)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_same_rollout(env_id):
    obs_a, rew_a = _rollout(gym.make(env_id), seed=3)
    obs_b, rew_b = _rollout(gym.make(env_id), seed=3)
    np.testing.assert_array_equal(obs_a, obs_b)
    # The physics is bit-identical; the reward's re-partition is an OSQP solve warm-started
    # from whatever the process solved last, converged to a relative tolerance of 1e-6.
    np.testing.assert_allclose(rew_a, rew_b, rtol=1e-4, atol=1e-6)
    obs_c, _ = _rollout(gym.make(env_id), seed=4)
    assert not np.array_equal(obs_a[:5], obs_c[:5])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_pickle_round_trip(env_id):
    env = gym.make(env_id, target=(8.0, 1.0, 1.2), reward_scales={"alive": 0.5})
    clone = pickle.loads(pickle.dumps(env))
    assert clone.unwrapped.config == env.unwrapped.config
    obs_a, _ = env.reset(seed=1)
    obs_b, _ = clone.reset(seed=1)
    np.testing.assert_array_equal(obs_a, obs_b)
    action = np.full(49, 0.1, dtype=np.float32)
    np.testing.assert_array_equal(env.step(action)[0], clone.step(action)[0])


def test_options_reach_the_model():
    base = gym.make("predyn/Aim-v0").unwrapped
    heavy = gym.make(
        "predyn/Aim-v0",
        avatar="santos_a",
        armor=list(armor_catalogue())[:1],
        stock_length_m=0.28,
        control_frequency_hz=50,
        target={"low": (8, -1, 1.0), "high": (12, 1, 1.6)},
    ).unwrapped
    assert heavy.config.avatar.stature_m > base.config.avatar.stature_m
    assert heavy.body_weight_n > base.body_weight_n
    assert heavy.config.rifle.stock_length == 0.28
    assert heavy.config.frame_skip == 10 and base.config.frame_skip == 5
    targets = {tuple(heavy.reset(seed=s)[1]["target"]) for s in range(3)}
    assert len(targets) == 3
    assert all(8 <= t[0] <= 12 and 1.0 <= t[2] <= 1.6 for t in targets)
    prone = gym.make("predyn/Prone-v0").unwrapped
    assert prone.config.rifle.attachment == 2


@pytest.mark.parametrize(
    ("options", "named"),
    [
        ({"colour": "red"}, "colour"),
        ({"avatar": "goliath"}, "avatar"),
        ({"armor": ["cape"]}, "armor"),
        ({"stock_length_m": 0.9}, "stock_length_m"),
        ({"target": (1.0, 2.0)}, "target"),
        ({"target": {"low": (9, 0, 1)}}, "target"),
        ({"reward_scales": {"happiness": 1.0}}, "reward_scales"),
        ({"control_frequency_hz": 33}, "control_frequency_hz"),
        ({"actuation": "muscles"}, "actuation"),
        ({"reference": "/no/such/file.npz"}, "reference"),
        ({"hold_s": -0.5}, "hold_s"),
        ({"hold_s": True}, "hold_s"),
        ({"pd_saturation_rad": 0.0}, "pd_saturation_rad"),
        ({"pd_saturation_rad": 2.0}, "pd_saturation_rad"),
        ({"pd_saturation_rad": "stiff"}, "pd_saturation_rad"),
        ({"render_mode": "ascii"}, "render_mode"),
    ],
)
def test_bad_option_names_itself(options, named):
    with pytest.raises(InvalidEnvOption, match=named):
        gym.make("predyn/Kneel-v0", **options)


def test_stiffer_servos_hold_a_posture_closer_under_gravity():
    """kp scales as 1 / pd_saturation_rad, and the sag of a held standing posture with it."""

    def sag_deg(**options):
        env = gym.make("predyn/Aim-v0", reset_noise_rad=0.0, **options)
        env.reset(seed=0)
        u = env.unwrapped
        start = u.data.qpos[7:].copy()
        hold = 2.0 * (start - u.target_lower) / (u.target_upper - u.target_lower) - 1.0
        for _ in range(20):  # 0.2 s: before the standing avatar could tip over
            env.step(hold.astype(np.float32))
        return np.degrees(np.max(np.abs(u.data.qpos[7:] - start))), u

    soft, u_soft = sag_deg()
    stiff, u_stiff = sag_deg(pd_saturation_rad=0.1)
    kp_soft, kp_stiff = u_soft.model.actuator_gainprm[:, 0], u_stiff.model.actuator_gainprm[:, 0]
    np.testing.assert_allclose(kp_stiff, 3.0 * kp_soft)
    np.testing.assert_allclose(u_stiff.model.actuator_biasprm[:, 2], -0.1 * kp_stiff)
    assert 0.0 < stiff < 0.6 * soft, (soft, stiff)  # 0.66 against 1.60 deg when written


def test_registered_time_limits():
    for env_id, _, task in ENVIRONMENTS:
        spec = gym.spec(env_id)
        assert spec.max_episode_steps == round((task.duration_s + 0.5) * 100)
        # the environment's own count, at its options: the duration and the hold
        env = gym.make(env_id)
        assert env.unwrapped.episode_steps == spec.max_episode_steps
        env.close()
        env = gym.make(env_id, control_frequency_hz=50.0, hold_s=0.2)
        assert env.unwrapped.episode_steps == round((task.duration_s + 0.2) * 50)
        env.close()


def test_prone_schedule_follows_table_4_2():
    from predyn.envs.tasks import PRONE, TASKS

    assert TASKS["prone"] is PRONE
    stages = [phase.areas for phase in PRONE.phases]
    assert stages[0] == ("left_sole", "left_toe", "right_sole", "right_toe")
    assert set(stages[3]) == {"left_toe", "right_toe", "left_knee", "right_knee", "rifle_butt"}
    assert set(stages[4]) == {"left_knee", "right_knee"}
    assert set(stages[-1]) == {"left_knee", "right_knee", "left_palm", "right_elbow"}
    assert PRONE.phases[0].start == 0.0 and PRONE.phases[-1].end == 1.0
    for before, after in zip(PRONE.phases, PRONE.phases[1:], strict=False):
        assert before.end == after.start
    for share in np.linspace(0.0, 1.0, 101):
        PRONE.areas_at(float(share))  # every time is covered


def test_reset_option_sets_the_target():
    env = gym.make("predyn/Aim-v0")
    obs, info = env.reset(seed=0, options={"target": (20.0, 5.0, 1.5)})
    np.testing.assert_array_equal(info["target"], [20.0, 5.0, 1.5])
    with pytest.raises(InvalidEnvOption, match="target"):
        env.reset(options={"target": "far"})


def test_the_kneeling_knee_touches_with_the_shank_at_its_area_and_other_parts_may_not():
    """A kneeling knee touches the ground with the shank, within the knee's area, and the
    thigh stays off it; a shin touching elsewhere ends the episode."""
    env = gym.make("predyn/Kneel-v0")
    env.reset(seed=0)
    u = env.unwrapped
    m, d = u.model, u.data
    knee = u.area_sites[u.area_names.index("right_knee")]

    def kneel(depth_m):
        d.qpos[:] = kneeling_aim(u.human, KNEEL.default_target)
        mujoco.mj_forward(m, d)
        d.qpos[2] -= d.site_xpos[knee, 2] + depth_m  # the knee's area this deep in the ground
        mujoco.mj_forward(m, d)
        name = mujoco.mjtObj.mjOBJ_GEOM
        touching = {
            mujoco.mj_id2name(m, name, int(g)): c.pos
            for c in d.contact[: d.ncon]
            for g in c.geom
            if g != u.ground_geom
        }
        others = {g for g in touching if not u.allowed_geom[m.geom(g).id]}
        return touching, others, u.forbidden_contact()

    touching, others, forbidden = kneel(0.005)
    assert "right_shank_capsule_0" in touching and "right_thigh_capsule_0" not in touching
    offset = touching["right_shank_capsule_0"] - d.site_xpos[knee]
    assert np.all(np.abs(offset[:2]) < 0.05)  # within the 10 cm knee area
    assert not others and not forbidden
    _, others, forbidden = kneel(0.1)
    assert "left_shank_capsule_0" in others and forbidden


def test_sight_observation_is_the_target_direction_off_the_sight_line():
    """Each pair's norm is the sine of the angle between the sight line and the line to the
    target (from the rear sight, then from the eye), computed here from the sites."""
    env = gym.make("predyn/Aim-v0", sight_observation=True)
    obs, _ = env.reset(seed=2)
    env.action_space.seed(2)
    u = env.unwrapped
    assert gym.make("predyn/Aim-v0").observation_space.shape[0] + 4 == obs.shape[0]
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
        sight = obs[u.observation_slices["sight"]]
        x = u.data.site_xpos
        axis = x[u.front_site] - x[u.rear_site]
        for pair, origin in ((sight[:2], x[u.rear_site]), (sight[2:], x[u.eye_site])):
            line = u.target - origin
            cos = axis @ line / (np.linalg.norm(axis) * np.linalg.norm(line))
            assert np.linalg.norm(pair) == pytest.approx(np.sqrt(1.0 - cos**2), abs=1e-12)
    u.target = x[u.rear_site] + 10.0 * axis / np.linalg.norm(axis)  # on the sight line
    assert np.allclose(u.sight_features()[:2], 0.0, atol=1e-12)
    left = np.array([-axis[1], axis[0], 0.0]) / np.linalg.norm(axis[:2])
    u.target = u.target + 0.5 * left  # left of the line: +y; then above it: +z
    assert u.sight_features()[0] > 0.04 and abs(u.sight_features()[1]) < 0.01
    up = np.cross(axis / np.linalg.norm(axis), left)  # the frame's z: up when the rifle is level
    u.target = u.target - 0.5 * left + 0.5 * up
    assert abs(u.sight_features()[0]) < 1e-9 and u.sight_features()[1] > 0.04
    with pytest.raises(InvalidEnvOption, match="sight_observation: 'yes' is not allowed"):
        gym.make("predyn/Aim-v0", sight_observation="yes")


@pytest.mark.parametrize("actuation", ["pd", "torque"])
def test_action_from_ctrl_inverts_ctrl_from_action(actuation):
    env = gym.make("predyn/Aim-v0", actuation=actuation).unwrapped
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (5, env.model.nu)).astype(np.float32)
    ctrl = env.ctrl_from_action(actions)
    assert ctrl.shape == actions.shape
    np.testing.assert_allclose(env.action_from_ctrl(ctrl), actions, rtol=0, atol=1e-6)
    # Past the ranges, the actions are clipped to [-1, 1].
    lower, upper = env.ctrl_from_action(-np.ones(env.model.nu)), env.ctrl_from_action(
        np.ones(env.model.nu)
    )
    np.testing.assert_array_equal(env.action_from_ctrl(upper + 1.0), np.ones(env.model.nu))
    np.testing.assert_array_equal(env.action_from_ctrl(lower - 1.0), -np.ones(env.model.nu))
    env.close()
