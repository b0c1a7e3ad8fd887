"""Evaluation: a policy against the solver on held-out targets."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest

from predyn.rl.dataset import DatasetSample
from predyn.rl.evaluate import (
    FIGURES,
    InvalidEvaluation,
    evaluate,
    training_reference_mismatch,
    training_reference_record,
)


@pytest.mark.slow
def test_eval_writes_every_figure_for_policy_and_solver(tmp_path, tiny_run, held_out_reference):
    lines: list[str] = []
    result = evaluate(tiny_run.policy, [held_out_reference], tmp_path, progress=lines.append)
    written = json.loads((tmp_path / "eval.json").read_text())
    assert written["task"] == "aim" and len(written["targets"]) == 1
    assert written["references_are"] == "held-out"
    assert written["training_references_differ"] is None
    assert not any(line.startswith("warning") for line in lines)
    row = written["targets"][0]
    assert row["target"] == [10.0, 1.0, 1.45]
    for who in ("policy", "solver"):
        for figure in FIGURES:
            assert figure in row[who], (who, figure)
            assert figure in written["mean"][who], (who, figure)
    solver, policy = row["solver"], row["policy"]
    assert solver["aim_error_deg"] < 0.1 and solver["fell"] == 0 and solver["joint_error_deg"] == 0
    assert solver["aim_hold_deg"] == pytest.approx(solver["aim_error_deg"])  # ends at T
    assert policy["aim_hold_deg"] >= policy["aim_error_deg"]
    assert solver["infeasible_contact_share"] == 0 and solver["min_ncm_margin_m"] > 0
    assert solver["effort"] > 0 and solver["wall_seconds"] > 1
    assert policy["effort"] > 0 and 0 <= policy["infeasible_contact_share"] <= 1
    assert policy["wall_seconds"] > policy["policy_seconds"] > 0
    # the solve alone is a part of the dataset's time for the target
    assert 0 < solver["solve_seconds"] <= solver["wall_seconds"]
    assert math.isnan(policy["solve_seconds"])
    assert set(written["goals"]) == {
        "aim_error_deg",
        "effort_ratio",
        "speedup",
        "speedup_solve",
        "joint_error_deg",
        "no_fall_share",
    }
    assert result["mean"]["policy"]["fell"] == policy["fell"]
    assert (row["end"] == "completed") == (policy["fell"] == 0)
    assert row["end"] in ("completed", "forbidden contact", "physics unstable") or row[
        "end"
    ].startswith("lost tracking: ")
    for name in ("metrics.png", "aim.png", "joints.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert (tmp_path / "side_by_side.rrd").stat().st_size > 10_000
    assert any(line.lstrip().startswith("mean") for line in lines)  # the table on screen
    assert any("goal speedup" in line for line in lines)
    # the training goals are not judged on held-out references, on screen or in eval.json
    applies = {name: goal["applies"] for name, goal in written["goals"].items()}
    assert applies == {name: written["goals"][name]["for"] == "held-out" for name in applies}
    assert not applies["joint_error_deg"] and applies["speedup"]
    judged = [line for line in lines if line.startswith("goal joint_error_deg")]
    assert judged and judged[0].endswith("not judged on these held-out references")


@pytest.mark.slow
def test_eval_from_the_task_start_and_bad_options(
    tmp_path, tiny_run, held_out_reference, training_reference
):
    result = evaluate(
        tiny_run.policy,
        [held_out_reference],
        tmp_path,
        start="task",
        record=False,
        progress=lambda _: None,
    )
    assert result["start"] == "task" and not (tmp_path / "side_by_side.rrd").exists()
    training = evaluate(
        tiny_run.policy, [training_reference], tmp_path, record=False, progress=lambda _: None
    )
    assert training["references_are"] == "training"
    with pytest.raises(InvalidEvaluation, match="start: 'middle'"):
        evaluate(tiny_run.policy, [held_out_reference], tmp_path, start="middle")


@pytest.mark.slow
def test_noisy_starts_count_their_episodes_and_perturb_the_start(
    tmp_path, tiny_run, training_reference
):
    import numpy as np

    from predyn.rl.dataset import reference_samples
    from predyn.rl.evaluate import _policy_environment
    from predyn.rl.train import load_policy

    lines: list[str] = []
    result = evaluate(
        tiny_run.policy,
        [training_reference],
        tmp_path,
        record=False,
        progress=lines.append,
        noisy_starts=3,
        start_noise_rad=0.05,
    )
    noisy = result["targets"][0]["noisy"]
    assert len(noisy["steps"]) == len(noisy["ends"]) == 3
    assert noisy["completed"] == noisy["ends"].count("completed")
    assert all(steps >= 1 for steps in noisy["steps"])
    assert result["noisy_starts"] == {
        "episodes_per_target": 3,
        "start_noise_rad": 0.05,
        "completed_share": noisy["completed"] / 3,
    }
    goal = result["goals"]["no_fall_share_noisy"]
    assert goal["value"] == noisy["completed"] / 3 and goal["met"] == (goal["value"] >= 0.95)
    assert result["references_are"] == "training"
    assert goal["applies"] and not result["goals"]["speedup"]["applies"]
    assert json.loads((tmp_path / "eval.json").read_text())["targets"][0]["noisy"] == noisy
    assert any("with start noise 0.05 rad" in line for line in lines)
    # The noisy episodes start off the reference's first frame, within the noise, each its own.
    _, meta = load_policy(tiny_run.policy)
    sample = next(iter(reference_samples([training_reference], False)))
    slot_env, env = _policy_environment("aim", sample, meta, "reference", None, 0.05)
    starts = []
    for seed in (1, 2):
        slot_env.reset(seed=seed)
        starts.append(env.data.qpos[7:].copy())
    offset = starts[0] - env._ref_qpos[0, 7:]
    assert 0.01 < np.abs(offset).max() <= 0.05 + 1e-9
    assert not np.allclose(starts[0], starts[1])
    for bad, words in (
        (dict(noisy_starts=-1), "noisy_starts"),
        (dict(start_noise_rad=0.0), "start_noise_rad"),
    ):
        with pytest.raises(InvalidEvaluation, match=words):
            evaluate(tiny_run.policy, [training_reference], tmp_path, **bad)


def _sample(name: str, effort: float | None) -> DatasetSample:
    return DatasetSample(name, (10.0, 0.0, 1.0), "santos", Path(name), {"effort": effort})


def test_references_solved_to_another_optimum_are_told_from_the_trained_ones():
    trained = [_sample("a/reference.npz", 100.0), _sample("b/reference.npz", 200.0)]
    meta = {"residual_rad": 0.3, "training_references": training_reference_record(trained)}
    assert meta["training_references"] == [
        {"reference": "a/reference.npz", "effort": 100.0},
        {"reference": "b/reference.npz", "effort": 200.0},
    ]
    assert training_reference_mismatch(meta, trained) is None
    assert training_reference_mismatch(meta, None) is None
    # within the tolerance a solve converges to, the same motion
    close = [_sample("a/reference.npz", 100.0 * (1 + 1e-4)), trained[1]]
    assert training_reference_mismatch(meta, close) is None
    other = [trained[0], _sample("b/reference.npz", 213.0)]
    why = training_reference_mismatch(meta, other)
    assert why is not None and "1 of 2 have another effort" in why and "6.5 % apart" in why
    assert "corrects their actions" in why
    assert "corrects" not in str(training_reference_mismatch({**meta, "residual_rad": 0}, other))
    # a policy from before the record: its evaluation's mean solver effort on the references
    older = {
        "evaluation": {
            "training": {"references_are": "training", "targets": 2, "solver": {"effort": 150.0}}
        }
    }
    assert training_reference_mismatch(older, trained) is None
    why = training_reference_mismatch(older, other)
    assert why is not None and "mean effort is 156, where it was 150" in why
    # another number of references than evaluated, or no efforts: nothing tells
    assert training_reference_mismatch(older, other[:1]) is None
    assert training_reference_mismatch(older, [_sample("a/reference.npz", None)]) is None
    assert training_reference_mismatch({}, other) is None


@pytest.mark.slow
def test_eval_warns_when_the_training_references_are_other_motions(
    tmp_path, tiny_run, training_reference
):
    meta = json.loads(Path(tiny_run.policy).with_name("policy.json").read_text())
    (kept,) = meta["training_references"]
    report = json.loads(Path(training_reference).with_name("report.json").read_text())
    assert kept == {"reference": training_reference, "effort": report["effort"]}
    kept["effort"] *= 1.1
    folder = tmp_path / "policy"
    folder.mkdir()
    shutil.copy(tiny_run.policy, folder / "policy.zip")
    (folder / "policy.json").write_text(json.dumps(meta))
    lines: list[str] = []
    result = evaluate(
        folder / "policy.zip", [training_reference], tmp_path / "eval", record=False,
        progress=lines.append,
    )
    why = result["training_references_differ"]
    assert why is not None and "9.1 % apart" in why
    assert [line for line in lines if line.startswith("warning")] == [f"warning: {why}"] * 2


def test_effort_ratio_and_speedup_count_the_completed_targets_only():
    from predyn.rl.evaluate import _completed_ratios

    def row(end, effort, wall, solver_effort, solver_wall, solve):
        return {
            "end": end,
            "policy": {"effort": effort, "wall_seconds": wall},
            "solver": {
                "effort": solver_effort, "wall_seconds": solver_wall, "solve_seconds": solve
            },
        }

    whole = [
        row("completed", 30.0, 1.0, 20.0, 100.0, 10.0),
        row("completed", 10.0, 1.0, 20.0, 300.0, 30.0),
    ]
    cut = row("lost tracking: head_top 0.51 m off", 1.0, 0.1, 20.0, 200.0, 20.0)
    assert _completed_ratios(whole) == (1.0, 200.0, 20.0)
    # A fall's small effort and short episode do not count: without this, 41 / 60, 600 / 2.1
    # and 60 / 2.1.
    assert _completed_ratios([*whole, cut]) == (1.0, 200.0, 20.0)
    assert all(math.isnan(v) for v in _completed_ratios([cut]))
    # a solve without its own time (a reference without a dataset report) leaves that out
    unknown = row("completed", 10.0, 1.0, 20.0, 300.0, math.nan)
    ratios = _completed_ratios([whole[0], unknown])
    assert ratios[:2] == (1.0, 200.0) and math.isnan(ratios[2])


def test_an_area_down_but_unloaded_has_no_ncm_margin():
    """A rounding-sized wrench (its moment a million times its force) puts its NCM point
    metres away; the motion's smallest margin is the loaded area's."""
    import gymnasium as gym
    import numpy as np

    from predyn.rl.evaluate import Motion, motion_figures

    env = gym.make("predyn/Aim-v0").unwrapped
    env.reset(seed=0)
    n = len(env.area_names)
    qpos = np.tile(env.data.qpos, (2, 1))
    wrenches = np.zeros((2, n, 6))
    wrenches[:, 0, 2] = env.body_weight_n  # at the centre of the first area
    active = np.zeros((2, n), dtype=bool)
    active[:, :2] = True
    figures = {}
    for tiny in (None, 1e-14):
        if tiny is not None:
            wrenches[:, 1] = tiny * np.array([0, 0, 1.0, 1e6, 1e6, 0])
        motion = Motion(
            np.array([0.0, 0.1]), qpos, np.zeros((2, 49)), wrenches, active, np.ones(2, dtype=bool)
        )
        figures[tiny] = motion_figures(env, motion, np.array([10.0, 0, 1.45]), 0.1)
    loaded = figures[None]["min_ncm_margin_m"]
    assert 0.0 < loaded < 0.2  # the first area's centre: its half width or length
    assert figures[1e-14]["min_ncm_margin_m"] == loaded


def test_end_reason_names_the_point_that_lost_the_reference(training_reference):
    import gymnasium as gym
    import mujoco
    import numpy as np

    from predyn.rl.evaluate import end_reason

    env = gym.make("predyn/Aim-v0", reference=training_reference, reset_noise_rad=0.0).unwrapped
    env.reset(seed=0)
    assert max(env.tracking_errors().values()) < 1e-6  # on the reference's first frame
    hip = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_JOINT, "left_hip_flexion")
    assert hip >= 0
    env.data.qpos[env.model.jnt_qposadr[hip]] += 1.5
    mujoco.mj_forward(env.model, env.data)
    errors = env.tracking_errors()
    for k, name in enumerate(env.ee_sites):
        site = mujoco.mj_id2name(env.model, mujoco.mjtObj.mjOBJ_SITE, name)
        expected = np.linalg.norm(env.data.site_xpos[name] - env._ref_ee[0][k])
        assert errors[site] == pytest.approx(expected)
    # The hip swings the left leg: its foot's middle moves furthest, the arms stay.
    assert errors["root"] < 1e-6 and errors["left_knee"] > 0.5 and errors["right_wrist"] < 1e-6
    assert max(errors, key=errors.get) == "left_middle"
    lost = {"tracking_lost": True, "forbidden_contact": False, "unstable": False}
    assert end_reason(env, lost) == f"lost tracking: left_middle {errors['left_middle']:.2f} m off"
    assert end_reason(env, {**lost, "forbidden_contact": True}) == "forbidden contact"
    assert end_reason(env, {**lost, "unstable": True}) == "physics unstable"
    assert end_reason(env, {}) == "completed"


def test_the_hold_aim_is_the_largest_sight_error_from_the_task_end_on():
    """Frames before the task's duration do not count; the angle is the sight line's off the
    line from the rear sight to the target, recomputed here from the sites."""
    import gymnasium as gym
    import mujoco
    import numpy as np

    from predyn.rl.evaluate import Motion, aim_trace, motion_figures

    env = gym.make("predyn/Aim-v0").unwrapped
    env.reset(seed=0)
    shoulder = env.model.jnt_qposadr[
        mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_JOINT, "right_shoulder_flexion")
    ]
    qpos = np.tile(env.data.qpos, (4, 1))
    qpos[0, shoulder] -= 0.3  # far off, before the task's end
    qpos[2, shoulder] += 0.05
    qpos[3, shoulder] += 0.02
    data = mujoco.MjData(env.model)

    def sites(q):
        data.qpos[:] = q
        mujoco.mj_kinematics(env.model, data)
        return data.site("rifle_rear_sight").xpos.copy(), data.site("rifle_front_sight").xpos.copy()

    rear, front = sites(qpos[1])
    target = rear + 10.0 * (front - rear) / np.linalg.norm(front - rear)  # on target at T

    def angle(q):
        r, f = sites(q)
        a, b = f - r, target - r
        return np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))

    n = len(env.area_names)

    def motion(rows):
        k = len(rows)
        times = np.array([0.9, 1.0, 1.1, 1.2])[rows]
        none = np.zeros((k, n), dtype=bool)
        return Motion(times, qpos[rows], np.zeros((k, 49)), np.zeros((k, n, 6)), none, ~none[:, 0])

    figures = motion_figures(env, motion([0, 1, 2, 3]), target, 1.0)
    assert figures["aim_error_deg"] < 1e-5
    assert angle(qpos[2]) > angle(qpos[3]) > 1.0 and angle(qpos[0]) > 5 * angle(qpos[2])
    assert figures["aim_hold_deg"] == pytest.approx(angle(qpos[2]), rel=1e-6)
    # aim.png's trace: the same angle at every frame, the policy's and the solver's.
    trace = aim_trace(env, "x", motion([0, 1, 2, 3]), motion([1]), target)
    np.testing.assert_allclose(trace.policy_deg, [angle(q) for q in qpos], rtol=1e-6, atol=1e-5)
    assert trace.solver_times.tolist() == [1.0] and trace.solver_deg[0] < 1e-5
    # A motion cut short before the task's end: its last frame, as the aim error.
    cut = motion_figures(env, motion([0]), target, 1.0)
    assert cut["aim_hold_deg"] == pytest.approx(cut["aim_error_deg"]) == pytest.approx(
        angle(qpos[0]), rel=1e-6
    )
