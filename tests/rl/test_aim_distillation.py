"""Teaching a policy its own terminal aim correction (``bc.expert: aim``), and targets moved
off the references (``target_jitter_m``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import tiny_config

from predyn.envs.human.joints import JOINT_INDEX
from predyn.rl.aim_correction import AIMING_ARM, HOLDING_AIM, AimCorrection
from predyn.rl.cloning import AimExpert, expert_of
from predyn.rl.config import InvalidTrainConfig, load_train_config
from predyn.rl.mpc import MPCConfig
from predyn.rl.train import deterministic_actor, load_policy, make_scenario_env, training_scenarios


def test_bad_distillation_options_are_refused(tmp_path):
    policy = tmp_path / "policy.zip"
    policy.write_bytes(b"")
    references = {"references": ["somewhere.npz"]}
    with pytest.raises(InvalidTrainConfig, match="bc.expert: aim corrects a trained policy"):
        load_train_config("aim", {**references, "bc.expert": "aim"})
    with pytest.raises(InvalidTrainConfig, match="task 'prone' has no aim"):
        load_train_config(
            "prone", {**references, "bc.expert": "aim", "init_policy": str(policy)}
        )
    with pytest.raises(InvalidTrainConfig, match="set bc.expert: mpc or aim"):
        load_train_config("aim", {**references, "bc.rounds": 2})
    aim = {**references, "bc.expert": "aim", "bc.rounds": 2, "init_policy": str(policy)}
    with pytest.raises(InvalidTrainConfig, match="set reference_state_init: false"):
        load_train_config("aim", aim)
    config = load_train_config("aim", {**aim, "reference_state_init": False})
    assert config.bc.expert == "aim" and config.bc.rounds == 2
    with pytest.raises(InvalidTrainConfig, match="target_jitter_m: moves the references"):
        load_train_config("aim", {"target_jitter_m": (1.0, 1.0, 0.0)})
    with pytest.raises(InvalidTrainConfig, match="use distances >= 0 m"):
        load_train_config("aim", {**references, "target_jitter_m": (1.0, -1.0, 0.0)})
    with pytest.raises(ValueError, match="none given"):
        expert_of("aim", MPCConfig())
    # the correction's options reach the expert: bc.aim
    corrected = {**aim, "reference_state_init": False}
    held = load_train_config(
        "aim", {**corrected, "bc.aim.knots_s": [0.0, 0.2], "bc.aim.hold_weight": 0.3}
    )
    assert held.bc.aim == AimCorrection(knots_s=(0.0, 0.2), hold_weight=0.3)
    expert = expert_of("aim", MPCConfig(), lambda obs: obs.astype(np.float32), held.bc.aim)
    assert isinstance(expert, AimExpert) and expert.config == held.bc.aim
    with pytest.raises(InvalidTrainConfig, match="bc.aim.knots_s"):
        load_train_config("aim", {**corrected, "bc.aim.knots_s": [0.3, 0.1]})


def test_jittered_targets_stay_in_their_box_around_the_reference(training_reference):
    """The reference is played at its own target and, as a second scenario, about it."""
    jitter = (0.5, 1.0, 0.2)
    config = tiny_config(training_reference, target_jitter_m=jitter)
    plain, moved = training_scenarios(config)
    assert plain.target is None and plain.reference == moved.reference
    env = make_scenario_env(config, [plain, moved])
    env.reset(seed=0)
    reference = env.current.unwrapped.reference
    assert reference is not None
    own = np.asarray(reference.target)
    targets: dict[int, list[np.ndarray]] = {0: [], 1: []}
    for _ in range(16):
        _, info = env.reset()
        targets[env.index].append(np.asarray(info["target"]))
        # the reference is the one solved: its motion, its target
        assert np.array_equal(env.current.unwrapped.reference.target, own)
    assert len(targets[0]) and len(targets[1]) > 2
    assert all(np.array_equal(t, own) for t in targets[0])
    offsets = np.asarray(targets[1]) - own
    assert np.all(np.abs(offsets) <= np.asarray(jitter) + 1e-12)
    assert np.all(np.ptp(offsets, axis=0) > 0.2 * np.asarray(jitter))  # drawn, not fixed
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("options", [{}, HOLDING_AIM], ids=["constant", "holding"])
def test_the_experts_labels_are_the_policy_with_its_correction(
    tiny_run, training_reference, options
):
    """Before the correction's time the labels are the policy's own actions; from then on they
    differ on the aiming arm alone, and played, they give the aim the correction predicted
    (with the hold's knots, the aim of the iteration it played)."""
    model, _ = load_policy(tiny_run.policy)
    actor = deterministic_actor(model)
    run_config = tiny_config(training_reference, reference_state_init=False)
    env = make_scenario_env(run_config, training_scenarios(run_config))
    env.reset(seed=5)
    expert = AimExpert(actor, AimCorrection(**options))
    obs, _ = env.reset()
    slot = env.current
    u = slot.unwrapped
    expert.begin(slot, 0)
    correction = expert._corrections[id(slot)]
    arm = sorted(JOINT_INDEX[n] for n in AIMING_ARM)
    others = np.setdiff1d(np.arange(u.action_space.shape[0]), arm)
    aim_at_end = math.nan
    corrected_steps = 0
    while True:
        own = actor(obs)
        label = slot.policy_action(expert.act(slot))
        # the corrected labels, which bc.corrected_weight weighs, are those from its start on
        assert expert.corrected == (u.step_count >= correction.start_step)
        if u.step_count < correction.start_step:
            assert np.array_equal(label, own)
        else:
            assert np.allclose(label[others], own[others], atol=1e-6)
            corrected_steps += int(np.abs(label[arm] - own[arm]).max() > 1e-4)
        obs, _, terminated, truncated, _ = env.step(label)
        if u.step_count == correction.end_step:
            aim_at_end = math.degrees(math.asin(min(1.0, np.linalg.norm(u.sight_features()[:2]))))
        if terminated or truncated:
            break
    solve = correction.last
    assert solve is not None and solve["status"] == "solved"
    assert corrected_steps > 0
    played = solve.get("chosen_iteration", len(solve["predicted_aim_deg"]) - 1)
    assert aim_at_end == pytest.approx(solve["predicted_aim_deg"][played], abs=1e-6)
    env.close()


@pytest.mark.slow
def test_a_round_keeps_which_labels_it_corrected(tmp_path, tiny_run, training_reference):
    """In every episode of a round the corrected labels, which ``bc.corrected_weight`` weighs
    in the fit, are the steps from the correction's start to the episode's end, as written
    in the round's pairs."""
    from predyn.rl.cloning import Pairs
    from predyn.rl.train import CLONING_FOLDER, _cloning_stamp, train

    config = tiny_config(
        training_reference,
        total_timesteps=0,
        init_policy=str(tiny_run.policy),
        reference_state_init=False,
        bc={
            "expert": "aim", "episodes": 3, "rounds": 1, "epochs": 2, "expert_share": 1.0,
            "action_noise": 0.0, "corrected_weight": 4.0,
        },
    )
    result = train(config, tmp_path / "run", progress=lambda _: None)
    assert result.behaviour_cloning is not None
    assert all(math.isfinite(r["final_mse"]) for r in result.behaviour_cloning["rounds"])
    starts = set()
    for r in (0, 1):
        path = tmp_path / "run" / CLONING_FOLDER / f"round_{r}.npz"
        pairs = Pairs.load(str(path), _cloning_stamp(config, r))
        assert pairs is not None and len(pairs.episodes) == 3
        begin = 0
        for episode in pairs.episodes:
            flags = pairs.corrected[begin : begin + episode.steps]
            begin += episode.steps
            first = flags.index(True) if True in flags else len(flags)
            assert flags == [False] * first + [True] * (len(flags) - first)
            if episode.completed:
                assert 0 < first < len(flags)
                starts.add(first)
        assert begin == len(pairs)
    assert len(starts) == 1  # the same step in every completed episode of the task
