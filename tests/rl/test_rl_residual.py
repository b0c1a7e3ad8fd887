"""Corrections of the reference's own actions (``residual_rad``): wrapper, training, evaluation."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import tiny_config

from predyn.rl.config import InvalidTrainConfig, load_train_config
from predyn.rl.dataset import load_dataset
from predyn.rl.evaluate import InvalidEvaluation, evaluate, residual_base, training_samples
from predyn.rl.scenarios import Scenario, make_scenario_env, scenario_from_reference
from predyn.rl.train import load_policy, train

OPTIONS = {"control_frequency_hz": 25, "reset_noise_rad": 0.0}


def _slot(reference, residual_rad=0.0, base=None):
    return make_scenario_env(
        "aim", scenario_from_reference(reference), False, "first", residual_rad, base, **OPTIONS
    )


def test_zero_corrections_replay_the_reference_actions(training_reference):
    plain, corrected = _slot(training_reference), _slot(training_reference, 0.3)
    plain.env.reset(seed=0)
    corrected.env.reset(seed=0)
    steps = 0
    while True:
        played = plain.actions[plain.unwrapped.step_count]
        _, _, t1, r1, _ = plain.env.step(played)
        _, _, t2, r2, _ = corrected.env.step(np.zeros(49, dtype=np.float32))
        steps += 1
        np.testing.assert_array_equal(corrected.unwrapped.data.ctrl, plain.unwrapped.data.ctrl)
        np.testing.assert_allclose(
            corrected.unwrapped.data.qpos, plain.unwrapped.data.qpos, rtol=0, atol=1e-12
        )
        assert (t1, r1) == (t2, r2)
        if t1 or r1:
            break
    assert steps == 38  # the aim task's second and its 0.5 s hold at 25 Hz


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_whole_correction_moves_every_servo_target_by_residual_rad(training_reference, sign):
    slot = _slot(training_reference, 0.25)
    u = slot.unwrapped
    slot.env.reset(seed=0)
    for _ in range(3):
        base = u.ctrl_from_action(slot.actions[u.step_count])
        slot.env.step(np.full(49, sign, dtype=np.float32))
        expected = np.clip(base + sign * 0.25, u.target_lower, u.target_upper)
        np.testing.assert_allclose(u.data.ctrl, expected, rtol=0, atol=1e-5)
        assert np.sum(np.abs(u.data.ctrl - base) > 0.249) > 30  # most are not at a range end


def test_the_policy_action_of_an_environment_action_plays_it(training_reference):
    slot = _slot(training_reference, 0.3)
    slot.env.reset(seed=0)
    rng = np.random.default_rng(3)
    wrapper = slot.residual
    assert wrapper is not None
    base = slot.actions[0]
    wanted = np.clip(base + rng.uniform(-0.05, 0.05, 49), -1.0, 1.0).astype(np.float32)
    np.testing.assert_allclose(wrapper.action(slot.policy_action(wanted)), wanted, atol=1e-6)
    far = np.ones(49, dtype=np.float32)  # beyond the corrections' reach: clipped
    assert np.all(np.abs(slot.policy_action(far)) <= 1.0)
    plain = _slot(training_reference)
    np.testing.assert_array_equal(plain.policy_action(wanted), wanted)


def test_another_references_actions_can_be_the_base(training_reference, held_out_reference):
    own = _slot(held_out_reference, 0.3)
    borrowed = _slot(held_out_reference, 0.3, training_reference)
    trained = _slot(training_reference)
    assert borrowed.residual is not None and own.residual is not None
    np.testing.assert_allclose(borrowed.residual.base, trained.actions, atol=1e-6)
    assert np.abs(own.residual.base - borrowed.residual.base).max() > 1e-3


def test_corrections_need_a_reference(training_reference):
    with pytest.raises(ValueError, match="residual_rad: .*need a reference.*no reference"):
        make_scenario_env("aim", Scenario(), False, "first", 0.3)
    with pytest.raises(InvalidTrainConfig, match="residual_rad: .*need references"):
        load_train_config("aim", {"residual_rad": 0.3})
    with pytest.raises(InvalidTrainConfig, match="residual_rad: -0.1 is not allowed"):
        load_train_config("aim", {"residual_rad": -0.1, "references": [training_reference]})


def test_held_out_targets_run_on_the_nearest_training_references_actions(aim_dataset, tmp_path):
    trained, held_out = load_dataset(aim_dataset)
    meta = {"residual_rad": 0.3, "config": {"references": [str(trained.reference)]}}
    first = training_samples(meta)
    assert residual_base(meta, trained, first) is None  # its own actions
    base = residual_base(meta, held_out, first)
    assert base is not None and base.id == trained.id
    both = {"residual_rad": 0.3, "config": {"references": [str(aim_dataset)]}}
    assert residual_base(both, held_out, training_samples(both)) is None
    assert residual_base({"residual_rad": 0.0, **meta["config"]}, held_out, first) is None
    gone = {"residual_rad": 0.3, "config": {"references": [str(tmp_path / "nowhere")]}}
    with pytest.raises(InvalidEvaluation, match="corrects the actions of its training"):
        residual_base(gone, held_out, training_samples(gone))


@pytest.mark.slow
def test_a_residual_run_clones_zero_corrections_and_evaluates_on_borrowed_actions(
    tmp_path, training_reference, held_out_reference
):
    config = tiny_config(
        training_reference,
        residual_rad=0.3,
        total_timesteps=256,
        bc={"episodes": 2, "epochs": 40, "action_noise": 0.05},
        ppo={"n_steps": 128, "batch_size": 64, "n_epochs": 1, "learning_rate": 1e-9},
    )
    result = train(config, tmp_path / "run", progress=lambda _: None)
    model, meta = load_policy(result.policy)
    assert meta["residual_rad"] == 0.3
    # The labels are corrections: the reference's own action is the zero correction.
    figures = result.behaviour_cloning
    assert figures is not None and figures["final_mse"] < 1e-3
    slot = _slot(training_reference, 0.3)
    obs, _ = slot.env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert float(np.sqrt(np.mean(action**2))) < 0.05
    out = evaluate(
        result.policy, [held_out_reference], tmp_path / "eval", record=False,
        progress=lambda _: None,
    )
    row = json.loads((tmp_path / "eval" / "eval.json").read_text())["targets"][0]
    assert out["references_are"] == "held-out"
    assert row["residual_base"] == "0000" and row["steps"] > 0
    with pytest.raises(InvalidEvaluation, match="corrects a reference's actions"):
        evaluate(result.policy, [held_out_reference], tmp_path / "task", start="task")


@pytest.mark.slow
def test_fine_tuning_refuses_a_policy_of_the_other_action_meaning(
    tmp_path, tiny_run, training_reference
):
    config = tiny_config(training_reference, residual_rad=0.3, init_policy=str(tiny_run.policy))
    with pytest.raises(InvalidTrainConfig, match="acts with residual_rad 0, this run with 0.3"):
        train(config, tmp_path, progress=lambda _: None)
