"""Cloning an expert: the MPC labels the states that were really played, DAgger rounds let the
policy drive, a run's rounds are kept and read again, and bad options are refused."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import tiny_config

from predyn.rl.cloning import Episode, MPCExpert, Pairs, collect_pairs
from predyn.rl.config import InvalidTrainConfig, load_train_config
from predyn.rl.mpc import MPCConfig
from predyn.rl.scenarios import ScenarioEnv, scenario_from_reference

OPTIONS = {"control_frequency_hz": 25, "reset_noise_rad": 0.01, "hold_s": 0.2}
SMALL = MPCConfig(samples=4, horizon=4, knot_steps=2, temperature=0.2)


def _env(reference, residual_rad=0.0):
    return ScenarioEnv(
        "aim", [scenario_from_reference(reference, "0000")], False, "first", residual_rad,
        **OPTIONS,
    )


def _replay(env, seed, actions):
    """Observations along ``actions`` played from the reset after that of ``seed`` (as
    :func:`collect_pairs` resets an environment seeded before)."""
    env.reset(seed=seed)
    obs, _ = env.reset()
    seen = [obs]
    for action in actions:
        obs, *_ = env.step(action)
        seen.append(obs)
    return np.asarray(seen)


@pytest.mark.parametrize("residual_rad", [0.0, 0.3])
def test_without_noise_the_pairs_are_the_experts_own_path(training_reference, residual_rad):
    """Played without noise, the labels are the actions that were played: replaying them from
    the same reset gives the recorded observations."""
    env = _env(training_reference, residual_rad)
    env.reset(seed=5)
    pairs = collect_pairs(
        env, MPCExpert(SMALL), 1, 0.0, np.random.default_rng(0), progress=lambda _: None
    )
    observations, labels = pairs.arrays()
    steps = pairs.episodes[0].steps
    assert len(pairs) == steps > 10 and pairs.episodes[0].completed
    seen = _replay(_env(training_reference, residual_rad), 5, labels)
    # The recorded observations are those before each step (float32 rounding of a label
    # given back as an action in the policy's units).
    np.testing.assert_allclose(seen[:-1], observations, rtol=0, atol=1e-5)
    # The MPC's corrections move off the reference's own actions (the zero correction).
    own = np.zeros_like(labels) if residual_rad else env.current.actions[:steps]
    assert np.abs(labels - own).max() > 1e-3


def test_in_a_dagger_round_the_policy_drives_and_the_expert_labels(tmp_path, training_reference):
    """With an expert share of 0 every played action is the policy's, and the labels are the
    MPC's answers at the states the policy reached."""
    from stable_baselines3 import PPO

    env = _env(training_reference)
    model = PPO("MlpPolicy", env, seed=0, device="cpu", policy_kwargs={"net_arch": [16]})
    env.reset(seed=7)
    pairs = collect_pairs(
        env, MPCExpert(SMALL), 1, 0.0, np.random.default_rng(0), policy=model.policy,
        expert_share=0.0, progress=lambda _: None,
    )
    observations, labels = pairs.arrays()
    played = [model.policy.predict(o, deterministic=True)[0] for o in observations]
    seen = _replay(_env(training_reference), 7, played)
    np.testing.assert_allclose(seen[: len(observations)], observations, rtol=0, atol=1e-9)
    assert np.abs(np.asarray(played) - labels).max() > 0.1


def test_pairs_are_read_back_only_with_their_stamp(tmp_path):
    rng = np.random.default_rng(0)
    pairs = Pairs(
        list(rng.normal(size=(3, 5))),
        list(rng.normal(size=(3, 2)).astype(np.float32)),
        [Episode("0001", 3, False)],
        [False] * 3,
    )
    path = str(tmp_path / "round_0.npz")
    pairs.save(path, "abc")
    again = Pairs.load(path, "abc")
    assert again is not None and again.episodes == pairs.episodes
    np.testing.assert_array_equal(again.arrays()[0], pairs.arrays()[0])
    np.testing.assert_array_equal(again.arrays()[1], pairs.arrays()[1])
    assert again.corrected == [False] * 3
    assert Pairs.load(path, "other") is None
    pairs.corrected = [False, True, True]
    pairs.save(path, "abc")
    again = Pairs.load(path, "abc")
    assert again is not None and again.corrected == [False, True, True]
    np.testing.assert_array_equal(again.weights(4.0), [1.0, 4.0, 4.0])
    # a round written before the flags were kept reads back with none corrected
    with np.load(path) as data:
        old = {k: data[k] for k in data.files if k != "corrected"}
    np.savez_compressed(path, **old)
    again = Pairs.load(path, "abc")
    assert again is not None and again.corrected == [False] * 3


# The stamp of round 0 of `predyn train kneel --config kneel_mpc --references
# results/kneel_level`, as written before bc.schedule and bc.mpc.clearance_* existed.
KNEEL_MPC_ROUND_0 = "3528d41fe7d9a4463cfdac0e20526d11f91a3b018c705da68b78c54f1d47eab8"


def test_options_added_later_leave_earlier_rounds_readable(tmp_path):
    from predyn.rl.train import ADDED_TO_ROUNDS, _cloning_stamp

    options = {"references": ["results/kneel_level"]}
    config = load_train_config("kneel_mpc", options)
    assert _cloning_stamp(config, 0) == KNEEL_MPC_ROUND_0
    # Rounds, checks, what is kept and the run's length do not enter the stamp either.
    later = {"bc.rounds": 9, "bc.check_noisy_starts": 3, "bc.keep": "last", "total_timesteps": 5}
    assert _cloning_stamp(load_train_config("kneel_mpc", {**options, **later}), 0) == (
        KNEEL_MPC_ROUND_0
    )
    assert _cloning_stamp(config, 1) != KNEEL_MPC_ROUND_0
    # Nor the refits after the last round: a rerun with more of them reads the rounds.
    refits = {"bc.refits": 4, "bc.check_noisy_starts": 2, "bc.keep": "best"}
    assert _cloning_stamp(load_train_config("kneel_mpc", {**options, **refits}), 0) == (
        KNEEL_MPC_ROUND_0
    )
    # Away from its old value, each added option makes rounds of their own.
    away = {
        "target_jitter_m": (1.0, 1.5, 0.0),
        "bc.schedule": "cosine",
        "bc.mpc.clearance_weight": 1.0,
        "bc.mpc.clearance_m": 0.05,
        "bc.corrected_weight": 3.0,
        "bc.aim": {"knots_s": [0.0, 0.2], "hold_weight": 0.3},
    }
    assert away.keys() == ADDED_TO_ROUNDS.keys()
    policy = tmp_path / "policy.zip"
    policy.write_bytes(b"")
    aim = {"bc.expert": "aim", "init_policy": str(policy), "reference_state_init": False}
    for key, value in away.items():
        # only the aim expert weighs its corrected labels
        base = {**options, **(aim if key == "bc.corrected_weight" else {})}
        before = _cloning_stamp(load_train_config("kneel_mpc", base), 0)
        assert key == "bc.corrected_weight" or before == KNEEL_MPC_ROUND_0
        other = load_train_config("kneel_mpc", {**base, key: value})
        assert _cloning_stamp(other, 0) != before, key


def test_bad_cloning_options_are_refused():
    references = {"references": ["somewhere.npz"]}
    with pytest.raises(InvalidTrainConfig, match="bc.rounds: DAgger needs an expert"):
        load_train_config("aim", {**references, "bc.rounds": 1})
    with pytest.raises(InvalidTrainConfig, match="bc.rounds"):
        load_train_config("aim", {**references, "bc.rounds": -1, "bc.expert": "mpc"})
    with pytest.raises(InvalidTrainConfig, match="bc.expert_share"):
        load_train_config("aim", {**references, "bc.expert_share": 1.5})
    with pytest.raises(InvalidTrainConfig, match="bc.mpc.samples: 0 is not allowed"):
        load_train_config("aim", {**references, "bc.mpc.samples": 0})
    with pytest.raises(InvalidTrainConfig, match="bc.mpc.temperature"):
        load_train_config("aim", {**references, "bc.mpc.temperature": -1.0})
    with pytest.raises(InvalidTrainConfig, match="bc.expert: 'teacher' is not allowed"):
        load_train_config("aim", {**references, "bc.expert": "teacher"})
    with pytest.raises(InvalidTrainConfig, match="total_timesteps"):
        load_train_config("aim", {**references, "total_timesteps": -1})
    with pytest.raises(InvalidTrainConfig, match="bc.keep: best picks"):
        load_train_config("aim", {**references, "bc.keep": "best"})
    with pytest.raises(InvalidTrainConfig, match="bc.keep: 'first' is not allowed"):
        load_train_config("aim", {**references, "bc.keep": "first"})
    with pytest.raises(InvalidTrainConfig, match="bc.refits: -1 is not allowed"):
        load_train_config("aim", {**references, "bc.refits": -1})
    with pytest.raises(InvalidTrainConfig, match="bc.refits: the refits are chosen"):
        load_train_config("aim", {**references, "bc.refits": 2, "bc.check_noisy_starts": 1})
    with pytest.raises(InvalidTrainConfig, match="bc.check_noisy_starts: -1 is not allowed"):
        load_train_config("aim", {**references, "bc.check_noisy_starts": -1})
    with pytest.raises(InvalidTrainConfig, match="bc.expert: the MPC corrects"):
        load_train_config("aim", {"bc.expert": "mpc"})
    with pytest.raises(InvalidTrainConfig, match="bc.corrected_weight: 0.0 is not allowed"):
        load_train_config("aim", {**references, "bc.corrected_weight": 0.0})
    with pytest.raises(InvalidTrainConfig, match="only bc.expert: aim corrects"):
        load_train_config("aim", {**references, "bc.expert": "mpc", "bc.corrected_weight": 2.0})
    config = load_train_config("aim", {**references, "bc.mpc.temperature": None})
    assert config.bc.mpc.temperature is None and config.bc.mpc.samples == 32


def test_the_best_fit_completes_most_then_goes_furthest_then_tracks_closest():
    from predyn.rl.train import check_score

    def checked(completed, steps, error):
        return {"completed": completed, "steps": steps, "joint_error_deg": error}

    ranked = [
        checked(0, [40, 44], 1.0),  # nothing completes, short episodes, tracked closely
        checked(0, [120, 150], 4.0),  # nothing completes, further
        checked(1, [175, 60], 3.0),
        checked(1, [175, 90], 3.5),
        checked(2, [175, 175], 2.5),
        checked(2, [175, 175], 2.0),
    ]
    scores = [check_score(c) for c in ranked]
    assert scores == sorted(scores) and len(set(scores)) == len(scores)


def test_the_best_aim_fit_meets_the_completion_share_then_aims_closest():
    from predyn.rl.train import check_score

    def checked(completed, aim):
        return {
            "completed": completed,
            "episodes": 40,
            "steps": [175] * 40,
            "joint_error_deg": 2.0,
            "aim_error_deg": aim,
        }

    ranked = [
        checked(37, 0.5),  # under 95 % completed: below every fit that meets it
        checked(37, 0.4),
        checked(38, float("nan")),  # no first frame reached the task's end
        checked(40, 2.0),
        checked(38, 1.0),  # 95 %: ranked by the aim, not by one episode more
        checked(39, 1.0),
        checked(38, 0.6),
    ]
    scores = [check_score(c, "aim") for c in ranked]
    assert scores == sorted(scores) and len(set(scores)) == len(scores)


def test_a_cosine_fit_does_not_end_on_its_last_minibatches(training_reference):
    """The cosine schedule falls from the step size to 0 along half a cosine. Two fits from the
    same policy on the same pairs, in other minibatch orders, end nearer each other with it than
    at a constant step size: the end of a constant fit is the noise of its last steps."""
    from stable_baselines3 import PPO

    from predyn.rl.cloning import fit_mean, fit_step_size

    assert fit_step_size(1e-3, 0, 100, "cosine") == 1e-3
    assert fit_step_size(1e-3, 50, 100, "cosine") == pytest.approx(5e-4)
    assert fit_step_size(1e-3, 100, 100, "cosine") == pytest.approx(0.0, abs=1e-18)
    assert fit_step_size(1e-3, 77, 100, "constant") == 1e-3
    env = _env(training_reference)
    obs = np.asarray([env.reset(seed=s)[0] for s in range(128)])
    rng = np.random.default_rng(0)
    labels = rng.uniform(-0.5, 0.5, (128, env.action_space.shape[0])).astype(np.float32)
    model = PPO("MlpPolicy", env, seed=0, device="cpu")
    start = {k: v.clone() for k, v in model.policy.state_dict().items()}
    spread = {}
    for schedule in ("constant", "cosine"):
        means = []
        for seed in (1, 2):
            model.policy.load_state_dict(start)
            fit_mean(model.policy, obs, labels, 20, 3e-3, 16, seed, schedule)
            means.append(model.policy.predict(obs, deterministic=True)[0])
        spread[schedule] = float(np.mean((means[0] - means[1]) ** 2))
    env.close()
    assert spread["cosine"] < 0.5 * spread["constant"]


def test_a_refit_starts_from_weights_drawn_as_stable_baselines3_draws_them(training_reference):
    """reset_actor draws the actor's layers as orthogonal matrices (the gains of
    stable-baselines3's own initialisation, which a new policy is checked against), the same
    for a seed and others for another, and leaves the value network and the initial action."""
    import torch
    from stable_baselines3 import PPO

    from predyn.rl.cloning import fit_mean, reset_actor

    env = _env(training_reference)
    model = PPO("MlpPolicy", env, seed=0, device="cpu")
    env.close()
    policy = model.policy

    def actor_layers():
        hidden = [m for m in policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
        return [*hidden, policy.action_net]

    def gram(weight):
        w = weight.detach().double()
        return w @ w.T if w.shape[0] <= w.shape[1] else w.T @ w

    def orthogonal_gains(layers):
        gains = []
        for layer in layers:
            g = gram(layer.weight)
            scale = float(g.diagonal().mean())
            assert torch.allclose(g, scale * torch.eye(len(g), dtype=g.dtype), atol=1e-5 * scale)
            gains.append(scale**0.5)
        return gains

    fresh_gains = orthogonal_gains(actor_layers())
    bias = torch.linspace(-0.2, 0.2, policy.action_net.bias.numel())
    value = {k: v.clone() for k, v in policy.state_dict().items() if "value" in k}
    fit_mean(policy, np.zeros((4, policy.observation_space.shape[0])),
             np.full((4, policy.action_space.shape[0]), 0.3, np.float32), 30, 1e-2, 4, 0)
    reset_actor(policy, 7, bias)
    drawn = [layer.weight.detach().clone() for layer in actor_layers()]
    assert orthogonal_gains(actor_layers()) == pytest.approx(fresh_gains, rel=1e-5)
    assert fresh_gains[-1] == pytest.approx(0.01, rel=1e-5)
    assert fresh_gains[0] == pytest.approx(2**0.5, rel=1e-5)
    assert torch.equal(policy.action_net.bias, bias)
    assert all(float(m.bias.detach().abs().max()) == 0.0 for m in actor_layers()[:-1])
    assert all(torch.equal(v, policy.state_dict()[k]) for k, v in value.items())
    reset_actor(policy, 7, bias)
    assert all(torch.equal(w, layer.weight) for w, layer in zip(drawn, actor_layers(), strict=True))
    reset_actor(policy, 8, bias)
    assert not torch.equal(drawn[0], actor_layers()[0].weight)


def test_a_weighted_fit_finds_the_weighted_least_squares_action(training_reference):
    """Pairs with one observation and two labels: the fitted mean action is the labels' mean
    weighted as the pairs are, the closed form of weighted least squares."""
    from stable_baselines3 import PPO

    from predyn.rl.cloning import fit_mean

    env = _env(training_reference)
    obs, _ = env.reset(seed=0)
    model = PPO("MlpPolicy", env, seed=0, device="cpu")
    start = {k: v.clone() for k, v in model.policy.state_dict().items()}
    size = env.action_space.shape[0]
    rng = np.random.default_rng(3)
    a, b = rng.uniform(-0.5, 0.5, (2, size)).astype(np.float32)
    observations = np.repeat(obs[None], 8, axis=0)
    labels = np.asarray([a] * 4 + [b] * 4)
    for weight in (1.0, 3.0, 0.25):
        model.policy.load_state_dict(start)
        weights = np.asarray([weight] * 4 + [1.0] * 4)
        loss = fit_mean(model.policy, observations, labels, 300, 1e-2, 8, 0, "cosine", weights)
        fitted = model.policy.predict(obs, deterministic=True)[0]
        expected = (weight * a + b) / (weight + 1.0)
        np.testing.assert_allclose(fitted, expected, atol=2e-3)
        spread = float(np.mean((a - b) ** 2)) * weight / (weight + 1.0) ** 2
        assert loss == pytest.approx(spread, rel=0.05)
    with pytest.raises(ValueError, match="8 positive numbers"):
        fit_mean(model.policy, observations, labels, 1, 1e-3, 8, 0, weights=np.zeros(8))
    env.close()


def test_the_check_of_a_fit_plays_the_episodes_of_predyn_eval(tmp_path, training_reference):
    """The check after a fit gives the steps and ends ``evaluate`` gives the written policy
    on the same references, first frame and noisy starts."""
    from predyn.rl.evaluate import evaluate
    from predyn.rl.train import train

    config = tiny_config(
        training_reference,
        total_timesteps=0,
        hold_s=0.2,
        bc={"episodes": 2, "epochs": 5, "check_noisy_starts": 2},
    )
    lines: list[str] = []
    result = train(config, tmp_path / "run", progress=lines.append)
    assert result.behaviour_cloning is not None
    (only,) = result.behaviour_cloning["rounds"]
    check = only["check"]
    assert any("round 0's policy alone" in line for line in lines)
    report = evaluate(
        result.policy, [training_reference], tmp_path / "eval", record=False, noisy_starts=2,
        progress=lambda _: None,
    )
    (row,) = report["targets"]
    assert check["steps"] == [row["steps"], *row["noisy"]["steps"]]
    completed = (row["end"] == "completed") + row["noisy"]["completed"]
    assert check["episodes"] == 3 and check["completed"] == completed
    assert check["joint_error_deg"] > 0.0
    # The aim error where evaluate measures it, at the task's duration (1 s, 50 steps).
    assert row["steps"] >= 50
    assert check["aim_error_deg"] == pytest.approx(row["policy"]["aim_error_deg"], rel=1e-9)
    # and the hold's largest error as evaluate gives it, from the task's duration on
    assert check["aim_hold_deg"] == pytest.approx(row["policy"]["aim_hold_deg"], rel=1e-9)
    assert check["aim_hold_deg"] >= check["aim_error_deg"]
    assert any("largest in the hold" in line for line in lines)


@pytest.mark.slow
def test_a_dagger_run_fits_the_mpc_and_reads_its_rounds_again(tmp_path, training_reference):
    from predyn.rl.train import train

    def config(rounds, learning_rate=1e-9, **check):
        return tiny_config(
            training_reference,
            residual_rad=0.3,
            total_timesteps=0,
            hold_s=0.2,
            bc={
                "episodes": 2, "epochs": 60, "expert": "mpc", "rounds": rounds,
                "mpc": {"samples": 4, "horizon": 4, "knot_steps": 2},
                **check,
            },
            ppo={"n_steps": 64, "batch_size": 64, "n_epochs": 1, "learning_rate": learning_rate},
        )

    lines: list[str] = []
    result = train(config(1), tmp_path / "run", progress=lines.append)
    figures = result.behaviour_cloning
    assert figures is not None and figures["expert"] == "mpc"
    # No PPO step: the policy written is the cloned one.
    assert result.timesteps == 0 and any("no PPO steps" in line for line in lines)
    first, second = figures["rounds"]
    assert first["episodes"] == second["episodes"] == 2
    assert second["pairs"] > first["pairs"] > 20
    assert figures["pairs"] == second["pairs"]
    assert second["final_mse"] < 0.05
    assert any("round 1 episode 2/2" in line for line in lines)
    saved = sorted(p.name for p in (tmp_path / "run" / "cloning").iterdir())
    assert saved == ["round_0.npz", "round_1.npz"]
    # The fit reproduces the labels of the saved pairs.
    from predyn.rl.train import load_policy

    model, _ = load_policy(result.policy)
    assert Pairs.load(str(tmp_path / "run" / "cloning" / "round_1.npz"), "") is None
    with np.load(tmp_path / "run" / "cloning" / "round_1.npz") as data:
        observations, labels = data["observations"], data["labels"]
    predicted = np.asarray([model.predict(o, deterministic=True)[0] for o in observations])
    assert float(np.mean((predicted - labels) ** 2)) < 0.05
    # A new run of the same options with one round more, another PPO step size and a check
    # of each fit that keeps the best, in the same folder, reads the two rounds instead of
    # playing them again, fits the same policy to them and plays the third.
    # It also fits all three rounds' pairs twice more from fresh weights, and checks those.
    lines.clear()
    best = {"check_noisy_starts": 1, "keep": "best", "refits": 2}
    again = train(config(2, 3e-4, **best), tmp_path / "run", progress=lines.append)
    assert sum("read from" in line for line in lines) == 2
    assert not any("expert episode" in line or "round 1 episode" in line for line in lines)
    assert any("round 2 episode 2/2" in line for line in lines)
    assert again.behaviour_cloning is not None
    rounds = again.behaviour_cloning["rounds"]
    assert [r["pairs"] for r in rounds[:2]] == [first["pairs"], second["pairs"]]
    assert rounds[1]["final_mse"] == pytest.approx(second["final_mse"], rel=1e-6)
    assert rounds[2]["pairs"] > second["pairs"]
    refits = again.behaviour_cloning["refits"]
    assert [r["seed"] for r in refits] == [1000, 1001]
    assert refits[0]["final_mse"] != refits[1]["final_mse"]
    assert all(r["final_mse"] < 0.05 for r in refits)
    assert sum("refit" in line and "alone" in line for line in lines) == 2
    # The policy written is the best checked fit's: its check again gives that fit's.
    from predyn.rl.train import check_score

    fits = [(f"round {r['round']}", r["check"]) for r in rounds]
    fits += [(f"refit {r['refit']}", r["check"]) for r in refits]
    scores = [check_score(c) for _, c in fits]
    best_at = scores.index(max(scores))
    kept = again.behaviour_cloning["kept"]
    assert kept == fits[best_at][0]
    assert f"hands on {kept}'s policy" in "\n".join(lines)
    assert (tmp_path / "run" / "cloning" / "rounds.png").stat().st_size > 10_000
    from predyn.rl.evaluate import training_check
    from predyn.rl.train import policy_meta

    written, _ = load_policy(again.policy)
    check = training_check(policy_meta(config(2, **best)), 1)
    assert check.run(written.policy) == fits[best_at][1]
    check.close()
    # Starting over (--fresh) plays every round again, and keeps what it plays.
    lines.clear()
    train(config(1), tmp_path / "run", progress=lines.append, resume=False)
    assert not any("read from" in line for line in lines)
    assert any("round 1 episode 2/2" in line for line in lines)
    assert (tmp_path / "run" / "cloning" / "round_1.npz").exists()
