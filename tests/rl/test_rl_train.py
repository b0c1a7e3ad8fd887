"""Training: configuration, a real PPO loop whose return rises, checkpoints and resuming, BC."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
import torch
import yaml
from conftest import TINY_PPO, tiny_config

from predyn.rl.config import (
    InvalidTrainConfig,
    PPOConfig,
    TrainConfig,
    load_train_config,
    nest,
)
from predyn.rl.train import env_common, latest_checkpoint, load_policy, reference_init, train


def test_named_configs_load_and_override_defaults():
    for task in ("aim", "kneel", "prone"):
        config = load_train_config(task)
        assert config.task == task and isinstance(config.ppo, PPOConfig)
    fine = load_train_config("aim_fine", {"reward_scales.aim_fine": 3.0})
    assert fine.reward_scales == {**load_train_config("aim_fine").reward_scales, "aim_fine": 3.0}
    assert fine.reward_scales["alive"] == 1.0  # the file's other weights stay
    aim = load_train_config("aim", {"ppo.learning_rate": 1e-4, "seed": 3})
    assert aim.ppo.learning_rate == 1e-4 and aim.seed == 3
    assert aim.ppo.n_epochs == PPOConfig().n_epochs  # not in the YAML: the default
    assert aim.control_frequency_hz == 50.0 and TrainConfig().control_frequency_hz == 100.0
    assert load_train_config("kneel").include_unconverged
    assert env_common(load_train_config("kneel"))["hold_s"] == 0.5
    assert env_common(load_train_config("kneel", {"hold_s": 1.5}))["hold_s"] == 1.5
    assert env_common(load_train_config("kneel"))["pd_saturation_rad"] == 0.3
    stiff = load_train_config("kneel", {"pd_saturation_rad": 0.1})
    assert env_common(stiff)["pd_saturation_rad"] == 0.1  # reaches the policy's env_options
    assert reference_init(load_train_config("kneel")) == "random"
    assert reference_init(load_train_config("kneel", {"reference_init_hold": True})) == (
        "random_with_hold"
    )
    assert reference_init(load_train_config("kneel", {"reference_state_init": False})) == "first"
    cloned = load_train_config("kneel_mpc", {"references": ["somewhere"]})
    assert (cloned.bc.expert, cloned.bc.rounds, cloned.total_timesteps) == ("mpc", 4, 0)
    assert cloned.bc.mpc.temperature == 0.2 and cloned.residual_rad == 0.3
    assert (cloned.bc.mpc.aim_weight, cloned.bc.check_noisy_starts, cloned.bc.keep) == (
        20.0,
        2,
        "best",
    )
    with pytest.raises(InvalidTrainConfig, match="give references|need references"):
        load_train_config("kneel_mpc")
    prone = load_train_config("prone")
    assert prone.references == () and len(prone.avatars) == 4
    prone_mpc = load_train_config("prone_mpc", {"references": ["somewhere"]})
    mpc = prone_mpc.bc.mpc
    assert (prone_mpc.bc.rounds, prone_mpc.bc.keep, prone_mpc.hold_s) == (7, "best", 0.5)
    assert (mpc.margin_m, mpc.clearance_weight, mpc.aim_weight) == (0.15, 3000.0, 0.0)
    assert nest({"ppo.n_steps": 8, "bc": {"episodes": 2}}) == {
        "ppo": {"n_steps": 8},
        "bc": {"episodes": 2},
    }
    # Dotted keys into one section merge at every depth, as --set gives them one by one.
    both = load_train_config(
        "kneel_mpc",
        {"references": ["x"], "bc.mpc.aim_weight": 5.0, "bc.mpc.threads": 2, "bc.epochs": 7},
    )
    assert (both.bc.mpc.aim_weight, both.bc.mpc.threads, both.bc.epochs) == (5.0, 2, 7)
    assert both.bc.mpc.temperature == 0.2 and both.bc.rounds == 4  # the file's, kept
    with pytest.raises(InvalidTrainConfig, match="bc.mpc: given both as a value and as a"):
        nest({"bc.mpc.threads": 1, "bc.mpc": 2})


def test_config_files_read_exponent_numbers_as_numbers(tmp_path):
    """``1e-4`` (YAML 1.1: a string) is the number in a config file as on the command line."""
    path = tmp_path / "run.yaml"
    path.write_text("task: aim\nppo:\n  learning_rate: 1e-4\nreward_scales:\n  effort: -3E-5\n")
    config = load_train_config(path)
    assert config.ppo.learning_rate == 1e-4 and config.reward_scales["effort"] == -3e-5


@pytest.mark.parametrize(
    "overrides, words",
    [
        ({"ppo.learnin_rate": 1.0}, "ppo.learnin_rate: unknown key; allowed keys of ppo: "),
        ({"totl_timesteps": 5}, "totl_timesteps: unknown key; allowed keys: task, references"),
        ({"ppo.activation": "relu6"}, "ppo.activation: 'relu6' is not allowed; expected 'tanh'"),
        ({"total_timesteps": "many"}, "total_timesteps: 'many' is not allowed; expected int"),
        ({"seed": 1.5}, "seed: 1.5 is not allowed"),
        ({"target_low": [1, 2]}, "target_low: \\[1, 2\\] is not allowed; expected a list of 3"),
        ({"target_low": [8, 0, 1]}, "give both corners"),
        ({"reward_scales": {"pose": 1, "speed": 2}}, "unknown terms \\['speed'\\]"),
        ({"task": "swim"}, "task: 'swim' is not allowed; tasks: aim, kneel, prone"),
        ({"ppo.n_steps": 0}, "ppo.n_steps: 0 is not allowed"),
        ({"ppo": 3}, "ppo: expected a mapping"),
        ({"init_policy": "nowhere/policy.zip"}, "init_policy: nowhere/policy.zip is not a policy"),
    ],
)
def test_bad_options_name_the_key_and_what_is_allowed(overrides, words):
    with pytest.raises(InvalidTrainConfig, match=words):
        load_train_config("aim", overrides)


def test_bad_yaml_files_are_refused(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("ppo:\n  clip: 0.1\n")
    with pytest.raises(InvalidTrainConfig, match="ppo.clip: unknown key.*clip_range"):
        load_train_config(path)
    with pytest.raises(InvalidTrainConfig, match="no training configuration 'nothing'.*aim"):
        load_train_config("nothing")


@pytest.mark.slow
def test_ppo_return_rises(tmp_path, training_reference):
    """From mid-range servo targets the avatar collapses at once; PPO learns to stay up longer.

    A survival bonus of 1 per step makes the return a measure of that (three seeds of this
    budget gave +40 to +75 % from the first to the last quarter of the episodes).
    """
    config = tiny_config(
        training_reference,
        control_frequency_hz=25,
        total_timesteps=3072,
        checkpoint_every=100_000,
        reward_scales={"effort": -1e-6, "discomfort": -1e-6, "ncm_violation": -0.05, "alive": 1.0},
        ppo={
            "n_steps": 256,
            "batch_size": 64,
            "n_epochs": 10,
            "learning_rate": 1e-3,
            "log_std_init": -1.0,
            "initial_action": "zero",
        },
    )
    result = train(config, tmp_path, progress=lambda _: None)
    rows = result.episodes
    quarter = len(rows) // 4
    assert quarter >= 20
    first = np.mean([r["return"] for r in rows[:quarter]])
    last = np.mean([r["return"] for r in rows[-quarter:]])
    assert last > 1.2 * first, (first, last)
    assert np.mean([r["length"] for r in rows[-quarter:]]) > np.mean(
        [r["length"] for r in rows[:quarter]]
    )
    assert result.timesteps >= 3072 and result.steps_per_second > 0


@pytest.mark.slow
def test_checkpoints_logs_and_resume(tmp_path, tiny_run, training_reference):
    out = tiny_run.out
    for name in ("config.yaml", "episodes.csv", "policy.zip", "policy.json"):
        assert (out / name).exists(), name
    assert list((out / "tb").rglob("events.out.tfevents.*")), "no TensorBoard event file"
    first = latest_checkpoint(out)
    assert first is not None and first.name == "ppo_512_steps.zip"
    # A checkpoint runs as the final policy does: its description comes from the run's config.
    model, meta = load_policy(first)
    final = load_policy(out / "policy.zip")[1]
    for key in ("task", "observe_reference", "env_options", "config"):
        assert meta[key] == final[key], key
    assert meta["timesteps"] == model.num_timesteps == 512
    loose = tmp_path / "loose.zip"
    loose.write_bytes(first.read_bytes())
    with pytest.raises(InvalidTrainConfig, match="no loose.json next to"):
        load_policy(loose)
    rows_before = len(list(csv.DictReader((out / "episodes.csv").open())))

    resumed_dir = tmp_path / "resumed"
    resumed_dir.mkdir()
    (resumed_dir / "episodes.csv").write_bytes((out / "episodes.csv").read_bytes())
    # As a run written before an option existed: the missing option takes its default.
    saved = yaml.safe_load((out / "config.yaml").read_text())
    del saved["ppo"]["critic_warmup_steps"]
    (resumed_dir / "config.yaml").write_text(yaml.safe_dump(saved))
    (resumed_dir / "checkpoints").mkdir()
    (resumed_dir / "checkpoints" / first.name).write_bytes(first.read_bytes())
    lines: list[str] = []
    result = train(
        tiny_config(training_reference, total_timesteps=1024), resumed_dir, progress=lines.append
    )
    assert result.resumed_from is not None and result.resumed_from.name == first.name
    assert any("resuming from" in line for line in lines)
    assert result.timesteps == 1024 and result.steps_this_run == 512
    assert latest_checkpoint(resumed_dir).name == "ppo_1024_steps.zip"
    rows_after = list(csv.DictReader((resumed_dir / "episodes.csv").open()))
    assert len(rows_after) > rows_before and int(rows_after[-1]["timesteps"]) > 512
    with pytest.raises(InvalidTrainConfig, match="other seed"):
        train(tiny_config(training_reference, total_timesteps=2048, seed=7), resumed_dir)


@pytest.mark.slow
def test_fine_tuning_starts_from_the_given_policy(tmp_path, tiny_run, training_reference):
    """With a zero step size the fine-tuned networks are the given policy's, noise reset."""
    start = str(tiny_run.policy)
    lines: list[str] = []
    config = tiny_config(
        training_reference,
        init_policy=start,
        total_timesteps=256,
        ppo={**TINY_PPO, "learning_rate": 0.0, "log_std_init": -3.0},
    )
    result = train(config, tmp_path / "fine", progress=lines.append)
    assert any(f"starting from the networks of {start}" in line for line in lines)
    before = load_policy(start)[0].policy.state_dict()
    after = load_policy(result.policy)[0].policy.state_dict()
    assert set(before) == set(after)
    for name, tensor in after.items():
        if name == "log_std":
            assert torch.all(tensor == -3.0)
        else:
            assert torch.equal(tensor, before[name]), name
    assert not torch.all(before["log_std"] == -3.0)
    wider = tiny_config(training_reference, init_policy=start, ppo={**TINY_PPO, "net_arch": [64]})
    with pytest.raises(InvalidTrainConfig, match="init_policy: .* has layers \\[128, 128\\]"):
        train(wider, tmp_path / "wider", progress=lambda _: None)
    relu = tiny_config(
        training_reference, init_policy=start, ppo={**TINY_PPO, "activation": "relu"}
    )
    with pytest.raises(InvalidTrainConfig, match="of Tanh, this run .* of ReLU"):
        train(relu, tmp_path / "relu", progress=lambda _: None)


@pytest.mark.slow
def test_critic_warmup_holds_the_policy_while_the_value_network_learns(
    tmp_path, tiny_run, training_reference
):
    """Updates within the warm-up change the value network only; later ones the policy too."""
    start = str(tiny_run.policy)
    before = load_policy(start)[0].policy.state_dict()

    def run(name: str, warmup: int) -> dict[str, torch.Tensor]:
        config = tiny_config(
            training_reference,
            init_policy=start,
            total_timesteps=512,
            ppo={**TINY_PPO, "log_std_init": -3.0, "critic_warmup_steps": warmup},
        )
        lines: list[str] = []
        result = train(config, tmp_path / name, progress=lines.append)
        assert any("critic warm-up" in line for line in lines) == (warmup > 0)
        return load_policy(result.policy)[0].policy.state_dict()

    actor = ("mlp_extractor.policy_net", "action_net")
    critic = ("mlp_extractor.value_net", "value_net")
    held = run("held", 512)  # both updates (after 256 and 512 steps) within the warm-up
    for name, tensor in held.items():
        if name.startswith(actor):
            assert torch.equal(tensor, before[name]), name
    assert torch.all(held["log_std"] == -3.0)
    assert any(not torch.equal(held[n], before[n]) for n in held if n.startswith(critic))
    # Warm-up of the first update only: the second moves the policy.
    free = run("free", 256)
    assert any(not torch.equal(free[n], before[n]) for n in free if n.startswith(actor))
    with pytest.raises(InvalidTrainConfig, match="ppo.critic_warmup_steps"):
        tiny_config(training_reference, ppo={**TINY_PPO, "critic_warmup_steps": -1})


@pytest.mark.slow
def test_step_size_falls_linearly_over_the_run_and_across_a_resume(tmp_path, training_reference):
    """Each update's Adam step size is on the line from the start to the end, counted over the
    run's total steps, also when the run is resumed from a checkpoint."""
    start, end = 1e-3, 1e-4
    config = tiny_config(
        training_reference,
        total_timesteps=768,
        checkpoint_every=256,
        ppo={**TINY_PPO, "learning_rate": start, "learning_rate_end": end},
    )

    def step_size(path) -> float:
        return float(load_policy(path)[0].policy.optimizer.param_groups[0]["lr"])

    result = train(config, tmp_path / "run", progress=lambda _: None)
    checkpoints = tmp_path / "run" / "checkpoints"
    # A checkpoint is written as its rollout ends, before that rollout's update.
    assert step_size(checkpoints / "ppo_256_steps.zip") == pytest.approx(start)
    second = end + (start - end) * 2 / 3  # the first update, two thirds of the run to go
    assert step_size(checkpoints / "ppo_512_steps.zip") == pytest.approx(second)
    assert step_size(result.policy) == pytest.approx(end)

    resumed = tmp_path / "resumed"
    (resumed / "checkpoints").mkdir(parents=True)
    for name in ("config.yaml", "episodes.csv"):
        (resumed / name).write_bytes((tmp_path / "run" / name).read_bytes())
    (resumed / "checkpoints" / "ppo_512_steps.zip").write_bytes(
        (checkpoints / "ppo_512_steps.zip").read_bytes()
    )
    again = train(config, resumed, progress=lambda _: None)
    assert again.resumed_from is not None and again.timesteps == 768
    assert step_size(again.policy) == pytest.approx(end)
    constant = tiny_config(training_reference, ppo={**TINY_PPO, "learning_rate": start})
    assert constant.ppo.learning_rate_end is None
    for bad in ({"learning_rate_end": -1e-4}, {"learning_rate_end": float("nan")}):
        with pytest.raises(InvalidTrainConfig, match="ppo.learning_rate_end"):
            tiny_config(training_reference, ppo={**TINY_PPO, **bad})


@pytest.mark.slow
def test_seeds_make_runs_repeatable(tmp_path, tiny_run, training_reference):
    again = train(tiny_config(training_reference), tmp_path, progress=lambda _: None)
    returns = [r["return"] for r in tiny_run.episodes]
    assert [r["return"] for r in again.episodes] == pytest.approx(returns)


@pytest.mark.slow
def test_behaviour_cloning_fits_the_reference_actions(tmp_path, training_reference):
    from predyn.rl.scenarios import make_scenario_env, scenario_from_reference

    config = tiny_config(
        training_reference,
        total_timesteps=1,
        bc={"episodes": 3, "epochs": 40, "action_noise": 0.05},
        ppo={**{"n_steps": 64, "batch_size": 64, "n_epochs": 1}, "learning_rate": 1e-9},
    )
    result = train(config, tmp_path, progress=lambda _: None)
    figures = result.behaviour_cloning
    assert figures is not None and figures["pairs"] > 100 and figures["final_mse"] < 1e-3
    model, meta = load_policy(result.policy)
    assert meta["behaviour_cloning"]["pairs"] == figures["pairs"]
    slot = make_scenario_env(
        "aim", scenario_from_reference(training_reference), False, **meta["env_options"]
    )
    obs, _ = slot.env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    error = float(np.sqrt(np.mean((action - slot.actions[0]) ** 2)))
    assert error < 0.05 and math.isfinite(error)
