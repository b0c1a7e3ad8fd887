"""The terminal aim correction: its actor is predict's, its predictions are the episode."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from conftest import POLICIES

from predyn.cli import main
from predyn.rl.aim_correction import HOLDING_AIM, AimCorrection, TerminalAim
from predyn.rl.evaluate import InvalidEvaluation, evaluate
from predyn.rl.scenarios import ENV_IDS
from predyn.rl.train import deterministic_actor, load_policy

SHIPPED_KNEEL = POLICIES / "kneel.zip"


def _env():
    env = gym.make(ENV_IDS["kneel"])
    env.reset(seed=3)
    return env


def test_the_actor_gives_the_actions_of_predict_exactly():
    """The evaluation's actor and the predictions' are ``model.predict``, to the last bit."""
    model, _ = load_policy(SHIPPED_KNEEL)
    act, of_network = deterministic_actor(model), deterministic_actor(model.policy)
    rng = np.random.default_rng(0)
    size = model.observation_space.shape[0]
    for scale in (0.1, 1.0, 30.0):  # the last far outside the normaliser's clip
        for _ in range(20):
            obs = scale * rng.standard_normal(size)
            expected, _ = model.predict(obs, deterministic=True)
            assert np.array_equal(act(obs), expected)
            assert np.array_equal(of_network(obs), expected)  # as the training check gives it


@pytest.mark.parametrize(
    "options, words",
    [
        ({"lead_s": 0.0}, "lead_s"),
        ({"iterations": 0}, "iterations"),
        ({"window_steps": -1}, "window_steps"),
        ({"tolerance_deg": float("nan")}, "tolerance_deg"),
        ({"joints": ()}, "joints"),
        ({"knots_s": (0.2, 0.1)}, "knots_s"),
        ({"knots_s": (-0.1,)}, "knots_s"),
        ({"knots_s": (float("inf"),)}, "knots_s"),
        ({"hold_weight": -1.0}, "hold_weight"),
        ({"hold_weight": float("nan")}, "hold_weight"),
    ],
)
def test_bad_options_are_refused(options, words):
    with pytest.raises(ValueError, match=words):
        AimCorrection(**options)


def test_a_correction_the_task_cannot_hold_is_refused():
    env = _env()
    act = lambda obs: np.zeros(env.action_space.shape, dtype=np.float32)  # noqa: E731
    with pytest.raises(ValueError, match="not inside the task"):
        TerminalAim(env, act, AimCorrection(lead_s=3.5))
    with pytest.raises(ValueError, match="not joints of the model"):
        TerminalAim(env, act, AimCorrection(joints=("right_elbow",)))
    with pytest.raises(ValueError, match="within the hold"):
        TerminalAim(env, act, AimCorrection(knots_s=(0.0, 0.6)))  # the hold is 0.5 s
    with pytest.raises(ValueError, match="distinct control steps"):
        TerminalAim(env, act, AimCorrection(knots_s=(0.0, 0.001)))  # under one control step


def test_the_offset_is_linear_between_its_knots():
    """The offset at each step against a step-by-step construction of the same broken line:
    zero before the start, the knots' values at their steps, constant after the last."""
    env = _env()
    act = lambda obs: np.zeros(env.action_space.shape, dtype=np.float32)  # noqa: E731
    rng = np.random.default_rng(5)
    for knots_s in [(), (0.0,), (0.1, 0.3), (0.0, 0.2, 0.5)]:
        aim = TerminalAim(env, act, AimCorrection(knots_s=knots_s))
        dt = env.unwrapped.config.control_dt
        steps = [aim.start_step] + [aim.end_step + round(k / dt) for k in knots_s]
        values = rng.uniform(-0.3, 0.3, (len(steps), len(aim.config.joints)))
        for step in range(aim.last_step + 1):
            if step < steps[0]:
                expected = np.zeros(values.shape[1])
            elif step >= steps[-1]:
                expected = values[-1]
            else:
                k = max(i for i in range(len(steps)) if steps[i] <= step)
                share = (step - steps[k]) / (steps[k + 1] - steps[k])
                expected = (1.0 - share) * values[k] + share * values[k + 1]
            assert np.allclose(aim.offset_at(step, values), expected, atol=1e-12), step


def test_a_task_without_aim_takes_no_correction(tmp_path):
    with pytest.raises(InvalidEvaluation, match="task 'prone' has no aim"):
        evaluate(POLICIES / "prone.zip", [tmp_path], tmp_path, aim_correction=AimCorrection())


def test_the_aim_flags_go_with_the_correction(capsys, tmp_path):
    argv = ["eval", "aim", "--policy", str(tmp_path / "p.zip"), "--references", "x"]
    assert main([*argv, "--aim-lead", "0.2"]) == 2
    assert "go with --aim-correction" in capsys.readouterr().err
    assert main([*argv, "--aim-hold"]) == 2
    assert "go with --aim-correction" in capsys.readouterr().err
    assert main([*argv, "--aim-correction", "--aim-lead", "5"]) == 2
    assert "does not exist" in capsys.readouterr().err  # lead_s is checked on the task


@pytest.mark.slow
def test_the_correction_predicts_its_episode_exactly(tmp_path, tiny_run, training_reference):
    """The prediction without the offset is the uncorrected episode's aim at T, and the last
    one the corrected episode's: the same simulator and the same deterministic policy."""
    plain = evaluate(tiny_run.policy, [training_reference], tmp_path / "plain", record=False)
    lines: list[str] = []
    corrected = evaluate(
        tiny_run.policy,
        [training_reference],
        tmp_path / "corrected",
        record=False,
        progress=lines.append,
        aim_correction=AimCorrection(iterations=4, tolerance_deg=0.05),
    )
    row = corrected["targets"][0]
    solve = row["aim_correction"]
    assert solve["status"] == "solved", solve
    predicted = solve["predicted_aim_deg"]
    before = plain["targets"][0]["policy"]["aim_error_deg"]
    assert predicted[0] == pytest.approx(before, abs=1e-6)
    assert row["policy"]["aim_error_deg"] == pytest.approx(predicted[-1], abs=1e-6)
    assert predicted[-1] < 0.5 * predicted[0], predicted
    assert len(predicted) >= 2 and max(abs(x) for x in solve["offset_rad"]) <= 0.3
    assert row["policy"]["wall_seconds"] > solve["seconds"] > 0
    written = json.loads((tmp_path / "corrected" / "eval.json").read_text())
    assert written["aim_correction"]["iterations"] == 4
    assert written["aim_correction"]["joints"][0] == "right_shoulder_flexion"
    assert plain["aim_correction"] is None
    assert any(line.startswith("  aim correction (solved): predicted") for line in lines)


@pytest.mark.slow
def test_a_correction_over_the_hold_predicts_its_episode(tmp_path, tiny_run, training_reference):
    """With knots through the hold and its errors weighted, the episode's aim at T and over
    the hold are those the chosen iteration predicted, and the hold is steadier than with
    the constant offset of the default correction."""
    hold = AimCorrection(**HOLDING_AIM)
    lines: list[str] = []
    runs = {
        name: evaluate(
            tiny_run.policy,
            [training_reference],
            tmp_path / name,
            record=False,
            progress=lines.append,
            aim_correction=correction,
        )["targets"][0]
        for name, correction in (("constant", AimCorrection()), ("hold", hold))
    }
    row = runs["hold"]
    solve = row["aim_correction"]
    assert solve["status"] == "solved", solve
    chosen = solve["chosen_iteration"]
    assert chosen >= 1 and len(solve["offsets_rad"]) == 4
    assert row["policy"]["aim_error_deg"] == pytest.approx(
        solve["predicted_aim_deg"][chosen], abs=1e-6
    )
    assert row["policy"]["aim_hold_deg"] == pytest.approx(
        solve["predicted_hold_deg"][chosen], abs=1e-6
    )
    assert solve["predicted_hold_deg"][chosen] < solve["predicted_hold_deg"][0]
    assert row["policy"]["aim_hold_deg"] < runs["constant"]["policy"]["aim_hold_deg"]
    assert any(f"deg (iteration {chosen} played)" in line for line in lines)
