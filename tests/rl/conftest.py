"""Shared fixtures of the policy tests: a small converged aim dataset and a tiny trained run."""

from __future__ import annotations

from pathlib import Path

import pytest

from predyn.rl.config import load_train_config
from predyn.rl.dataset import build_dataset, load_dataset, plan_samples

POLICIES = Path(__file__).resolve().parents[2] / "rl" / "policies"
"""The shipped policies (``rl/policies``), each ``.zip`` with its ``.json``."""
COARSE_SOLVER = {"n_nodes": 3, "n_control": 4, "max_iter": 1500}
"""A coarse aim problem that converges in about 20 s cold and a few seconds warm."""
TWO_TARGETS = ((10.0, -1.0, 1.45), (10.0, 1.0, 1.45))
TINY_PPO = {"n_steps": 256, "batch_size": 64, "n_epochs": 4}


@pytest.fixture(scope="session")
def aim_dataset(tmp_path_factory):
    """Two converged coarse aim references (the second warm-started from the first)."""
    folder = tmp_path_factory.mktemp("aim_dataset")
    plan = plan_samples(TWO_TARGETS[0], TWO_TARGETS[1], grid=(1, 2, 1))
    lines: list[str] = []
    build_dataset(folder, "aim", plan, COARSE_SOLVER, progress=lines.append)
    samples = load_dataset(folder)
    assert [s.id for s in samples] == ["0000", "0001"], lines
    return folder


@pytest.fixture(scope="session")
def training_reference(aim_dataset):
    return str(aim_dataset / "samples" / "0000" / "reference.npz")


@pytest.fixture(scope="session")
def held_out_reference(aim_dataset):
    return str(aim_dataset / "samples" / "0001" / "reference.npz")


def tiny_config(reference: str, **overrides):
    options = {
        "references": [reference],
        "control_frequency_hz": 50,
        "normalizer_steps": 100,
        "checkpoint_every": 512,
        "total_timesteps": 512,
        "ppo": dict(TINY_PPO),
        "bc": {"episodes": 0},
    }
    options.update(overrides)
    return load_train_config("aim", options)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory, training_reference):
    """A run of 512 steps (two PPO updates) on the training reference."""
    from predyn.rl.train import train

    out = tmp_path_factory.mktemp("tiny_run")
    result = train(tiny_config(training_reference), out, progress=lambda _: None)
    return result
