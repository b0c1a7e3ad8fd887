"""Sampling MPC around the reference's actions: its model is the simulator, its cost the
environment's tracking errors, and without perturbations it replays the reference."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from predyn.rl.mpc import MPCConfig, SamplingMPC, lowest_heights
from predyn.rl.scenarios import Scenario, make_scenario_env, scenario_from_reference

OPTIONS = {"control_frequency_hz": 25, "reset_noise_rad": 0.0}
SMALL = MPCConfig(samples=4, horizon=6, knot_steps=2, sigma_rad=0.05)


def _slot(reference, noise=0.0):
    options = {**OPTIONS, "reset_noise_rad": noise}
    return make_scenario_env("aim", scenario_from_reference(reference), False, "first", **options)


def _one_term(**weights):
    """A one-sample, one-step MPC whose cost is the given term alone (tracking weights 0)."""
    tracking = {"root_weight": 0.0, "end_effector_weight": 0.0, "joint_weight": 0.0}
    return MPCConfig(samples=1, horizon=1, margin_weight=0.0, **tracking, **weights)


@pytest.mark.parametrize("threads", [1, 2])
def test_predictions_are_the_simulators_steps(training_reference, threads):
    """The rolled-out state after each control step is the environment's after that step."""
    slot = _slot(training_reference, noise=0.01)
    slot.env.reset(seed=3)
    mpc = SamplingMPC(slot, dataclasses.replace(SMALL, threads=threads))
    rng = np.random.default_rng(0)
    corrections = rng.uniform(-0.05, 0.05, (2, SMALL.horizon, slot.unwrapped.model.nu))
    controls = mpc.controls(slot.unwrapped.step_count, corrections)
    predicted = mpc.predict(controls)
    assert predicted.shape[:2] == (2, SMALL.horizon)
    u = slot.unwrapped
    for k in range(SMALL.horizon):
        slot.env.step(u.action_from_ctrl(controls[1, k]))
        # Within the float32 rounding of the environment's actions.
        np.testing.assert_allclose(
            predicted[1, k, 1 : 1 + u.model.nq], u.data.qpos, rtol=0, atol=1e-5
        )
        np.testing.assert_allclose(predicted[1, k, 0], u.data.time, rtol=0, atol=1e-12)


def test_cost_is_the_environments_tracking_error(training_reference):
    """With the root weight alone, a one-step cost is the squared root error the environment
    reports after that step (the reference row one step ahead)."""
    slot = _slot(training_reference, noise=0.01)
    slot.env.reset(seed=1)
    u = slot.unwrapped
    for _ in range(3):  # away from the first frame
        slot.env.step(slot.actions[u.step_count])
    config = MPCConfig(
        samples=1, horizon=1, end_effector_weight=0.0, joint_weight=0.0, margin_weight=0.0
    )
    mpc = SamplingMPC(slot, config)
    corrections = np.full((1, 1, u.model.nu), 0.02)
    controls = mpc.controls(u.step_count, corrections)
    cost = mpc.costs(u.step_count, mpc.predict(controls))
    slot.env.step(u.action_from_ctrl(controls[0, 0]))
    root = u.tracking_errors()["root"]
    assert root > 1e-4
    assert cost[0] == pytest.approx(config.root_weight * root**2, rel=1e-6)


def test_aim_cost_is_the_environments_aim_error_from_the_tasks_end(training_reference):
    """With the aim weight alone, a one-step cost is nothing before the task's duration and,
    from it on, the weight times the squared aim error the environment reports after the step."""
    slot = _slot(training_reference, noise=0.01)
    slot.env.reset(seed=1)
    u = slot.unwrapped
    config = _one_term(aim_weight=7.0)
    mpc = SamplingMPC(slot, config)
    corrections = np.full((1, 1, u.model.nu), 0.02)
    aim_from = round(u.task.duration_s / u.config.control_dt)
    costs = []
    while u.step_count < aim_from + 1:
        controls = mpc.controls(u.step_count, corrections)
        cost = mpc.costs(u.step_count, mpc.predict(controls))[0]
        slot.env.step(u.action_from_ctrl(controls[0, 0]))
        costs.append((u.step_count, cost, u.aim_error_rad))
    before = [cost for step, cost, _ in costs if step < aim_from]
    assert before and all(cost == 0.0 for cost in before)
    after = [(cost, error) for step, cost, error in costs if step >= aim_from]
    assert len(after) == 2
    for cost, error in after:
        assert error > 1e-4
        assert cost == pytest.approx(config.aim_weight * error**2, rel=1e-6)


SHAPES = """
<mujoco>
  <worldbody>
    <geom name="ground" type="plane" size="0 0 0.05" pos="0.1 -0.2 0.3" euler="12 -7 0"/>
    <body><freejoint/><geom type="sphere" size="0.05"/></body>
    <body><freejoint/><geom type="capsule" size="0.04 0.2"/></body>
    <body><freejoint/><geom type="cylinder" size="0.06 0.15"/></body>
    <body><freejoint/><geom type="ellipsoid" size="0.05 0.12 0.2"/></body>
    <body><freejoint/><geom type="box" size="0.05 0.1 0.15"/></body>
  </worldbody>
</mujoco>
"""


def test_lowest_heights_are_mujocos_distances_from_the_ground():
    """Each shape's lowest point over a tilted plane, against MuJoCo's signed distance of the
    pair, in random poses above it and into it."""
    m = mujoco.MjModel.from_xml_string(SHAPES)
    d = mujoco.MjData(m)
    geoms = np.arange(1, m.ngeom)
    rng = np.random.default_rng(4)
    seen = []
    for _ in range(50):
        for body in range(m.nbody - 1):
            q = rng.normal(size=4)
            pose = [*rng.uniform(-0.1, 0.8, 3), *q / np.linalg.norm(q)]
            d.qpos[7 * body : 7 * body + 7] = pose
        mujoco.mj_kinematics(m, d)
        heights = lowest_heights(m, d, geoms, 0)
        exact = [mujoco.mj_geomDistance(m, d, 0, int(g), 10.0, None) for g in geoms]
        np.testing.assert_allclose(heights, exact, rtol=0, atol=1e-6)
        seen.append(heights)
    assert np.min(seen) < 0.0 < np.max(seen)


def test_clearance_cost_is_how_far_shapes_come_below_the_references(training_reference):
    """With the clearance weight alone and a floor above every shape, a one-step cost is the
    weight times the squared drops of the forbidden bodies' shapes below their heights in the
    reference a step ahead, as MuJoCo measures both."""
    slot = _slot(training_reference, noise=0.01)
    slot.env.reset(seed=1)
    u = slot.unwrapped
    m = u.model
    for _ in range(3):
        slot.env.step(slot.actions[u.step_count])
    config = _one_term(clearance_weight=30.0, clearance_m=5.0)
    mpc = SamplingMPC(slot, config)
    watched = [
        g
        for g in range(m.ngeom)
        if not u.allowed_geom[g] and (m.geom_contype[g] or m.geom_conaffinity[g])
    ]
    assert len(watched) > 5
    corrections = np.full((1, 1, m.nu), -0.1)
    controls = mpc.controls(u.step_count, corrections)
    cost = mpc.costs(u.step_count, mpc.predict(controls))[0]
    slot.env.step(u.action_from_ctrl(controls[0, 0]))

    def distances(data):
        pairs = [(u.ground_geom, g) for g in watched]
        return np.array([mujoco.mj_geomDistance(m, data, *pair, 10.0, None) for pair in pairs])

    reference = mujoco.MjData(m)
    reference.qpos[:] = u.reference_track()[0][u.step_count]
    mujoco.mj_kinematics(m, reference)
    drops = np.maximum(distances(reference) - distances(u.data), 0.0)
    assert drops.max() > 1e-3
    assert cost == pytest.approx(config.clearance_weight * float(drops @ drops), rel=1e-5)


def test_without_perturbations_it_replays_the_reference_actions(training_reference):
    slot = _slot(training_reference)
    slot.env.reset(seed=0)
    mpc = SamplingMPC(slot, dataclasses.replace(SMALL, sigma_rad=0.0))
    u = slot.unwrapped
    for _ in range(5):
        own = slot.actions[u.step_count]
        action = mpc.act()
        np.testing.assert_allclose(action, own, rtol=0, atol=1e-6)
        assert np.all(mpc.last_costs == mpc.last_costs[0])
        slot.env.step(action)


def test_the_best_sample_is_played_and_moved_on_as_the_nominal(training_reference):
    slot = _slot(training_reference)
    slot.env.reset(seed=0)
    mpc = SamplingMPC(slot, SMALL)
    u = slot.unwrapped
    knots = np.random.default_rng(2).normal(0.0, 0.1, (1, mpc.knots, u.model.nu))
    # The shifted knots are the corrections one step later at the knots' times (in between,
    # a linear interpolation of those, as a spline's knots are moved on).
    at_knots = np.arange(0, SMALL.horizon - 1, SMALL.knot_steps)
    now, later = mpc.sequences(knots)[0], mpc.sequences(mpc._shifted(knots[0])[None])[0]
    np.testing.assert_allclose(later[at_knots], now[at_knots + 1], rtol=0, atol=1e-12)
    for _ in range(3):
        step = u.step_count
        action = mpc.act()
        best = mpc.last_controls[int(np.argmin(mpc.last_costs))]
        played = u.ctrl_from_action(action)
        np.testing.assert_allclose(played, best[0], rtol=0, atol=1e-5)
        nominal = mpc.controls(step + 1, mpc.sequences(mpc.nominal[None]))[0]
        np.testing.assert_allclose(nominal[at_knots], best[at_knots + 1], rtol=0, atol=1e-12)
        slot.env.step(action)


def test_with_a_temperature_the_weighted_mean_of_the_samples_is_played(training_reference):
    """MPPI: a cold temperature plays the best sample, as without one; a hot one the samples'
    plain mean (exact where no sample's servo target is clipped to its joint's range)."""

    def first_action(temperature):
        slot = _slot(training_reference)
        slot.env.reset(seed=0)
        mpc = SamplingMPC(slot, dataclasses.replace(SMALL, temperature=temperature))
        return mpc, slot.unwrapped, mpc.act()

    best, _, best_action = first_action(None)
    cold, _, cold_action = first_action(1e-9)
    np.testing.assert_array_equal(cold_action, best_action)
    np.testing.assert_array_equal(cold.weights(), best.weights())
    assert best.weights().sum() == 1.0 and np.count_nonzero(best.weights()) == 1
    hot, u, hot_action = first_action(1e12)
    weights = hot.weights()
    assert weights.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(weights, 1.0 / SMALL.samples, rtol=1e-6)
    first = hot.last_controls[:, 0]
    inside = np.all((first > u.target_lower) & (first < u.target_upper), axis=0)
    assert inside.sum() > 40
    played = u.ctrl_from_action(hot_action)
    np.testing.assert_allclose(played[inside], first.mean(axis=0)[inside], rtol=0, atol=1e-5)
    assert np.abs(played - first[int(np.argmin(hot.last_costs))]).max() > 1e-3


def test_bad_options_are_refused(training_reference):
    options = ("samples", "horizon", "knot_steps", "threads")
    others = [{"sigma_rad": -0.1}, {"temperature": 0.0}, {"aim_weight": -1.0}]
    others += [{"clearance_weight": -1.0}, {"clearance_m": -0.01}]
    for bad in [{name: 0} for name in options] + others:
        with pytest.raises(ValueError, match=next(iter(bad))):
            MPCConfig(**bad)
    no_reference = make_scenario_env("aim", Scenario(target=(10.0, 0.0, 1.45)), False, **OPTIONS)
    with pytest.raises(ValueError, match="reference's own actions"):
        SamplingMPC(no_reference)
