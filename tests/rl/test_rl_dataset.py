"""Reference datasets: planning, warm starts from neighbours, resuming, Ray tasks."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest
from conftest import COARSE_SOLVER

from predyn.envs.reference import load_reference
from predyn.optim.problem import SolverConfig
from predyn.rl.dataset import (
    InvalidDataset,
    build_dataset,
    copy_warm_starts,
    grid_targets,
    load_dataset,
    plan_samples,
)
from predyn.rl.evaluate import REFERENCE_EFFORT_RTOL

QUICK_SOLVER = {"n_nodes": 3, "n_control": 4, "max_iter": 15}
"""A real but tiny solve: 15 IPOPT iterations (it stops unconverged, in about 8 s)."""


def test_grid_and_random_plans():
    grid = plan_samples((8, -2, 1.2), (12, 2, 1.6), grid=(2, 3, 1), avatars=("santos", "sophia"))
    assert len(grid) == 12 and [s.id for s in grid[:2]] == ["0000", "0001"]
    assert {s.avatar for s in grid} == {"santos", "sophia"}
    assert (8.0, -2.0, 1.4) in [s.target for s in grid]
    sample = plan_samples((8, -2, 1.2), (12, 2, 1.6), samples=5, avatars=("santos",), seed=3)
    again = plan_samples((8, -2, 1.2), (12, 2, 1.6), samples=5, avatars=("santos",), seed=3)
    assert sample == again
    points = np.array([s.target for s in sample])
    assert np.all(points >= [8, -2, 1.2]) and np.all(points <= [12, 2, 1.6])
    assert grid_targets((0, 0, 0), (1, 1, 1), (1, 1, 1)) == [(0.5, 0.5, 0.5)]


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"grid": (0, 1, 1)}, "counts >= 1"),
        ({"grid": (1, 1, 1), "samples": 3}, "either a grid"),
        ({}, "either a grid"),
        ({"samples": 2, "avatars": ()}, "at least one avatar"),
    ],
)
def test_bad_plans_are_refused(kwargs, words):
    with pytest.raises(InvalidDataset, match=words):
        plan_samples((8, -2, 1.2), (12, 2, 1.6), **kwargs)


def test_tasks_without_datasets_and_bad_options_are_refused(tmp_path):
    plan = plan_samples((10, 0, 1.4), (10, 0, 1.4), grid=(1, 1, 1))
    with pytest.raises(InvalidDataset, match="prone.*chain.*aim, kneel"):
        build_dataset(tmp_path, "prone", plan)
    with pytest.raises(InvalidDataset, match="tol.*allowed: n_nodes"):
        build_dataset(tmp_path, "aim", plan, {"tol": 1e-3})


@pytest.mark.slow
def test_neighbours_warm_start_each_other(aim_dataset):
    samples = load_dataset(aim_dataset)
    first, second = samples
    assert first.report["warm_from"] is None and second.report["warm_from"] == "0000"
    assert second.report["iterations"] < first.report["iterations"]
    for s in samples:
        reference = load_reference(s.reference)
        np.testing.assert_allclose(reference.target, s.target)
        assert s.report["aim_error_deg"] < 0.05 and s.report["wall_seconds"] > 0
        options = s.report["solver_options"]  # every option of the solve, given or default
        assert set(options) == {f.name for f in dataclasses.fields(SolverConfig)}
        assert {k: options[k] for k in COARSE_SOLVER} == COARSE_SOLVER
    manifest = json.loads((aim_dataset / "manifest.json").read_text())
    assert manifest["task"] == "aim" and len(manifest["samples"]) == 2
    assert all(v["success"] for v in manifest["status"].values())


def test_another_dataset_warm_starts_this_one(aim_dataset, tmp_path):
    """A held-out target between the fixture's two: warm-started from the nearer of them, no
    cold solve; a dataset of other solver options is refused as a source."""
    from conftest import COARSE_SOLVER, TWO_TARGETS

    middle = tuple(0.7 * np.asarray(TWO_TARGETS[0]) + 0.3 * np.asarray(TWO_TARGETS[1]))
    plan = plan_samples(middle, middle, grid=(1, 1, 1))
    with pytest.raises(InvalidDataset, match="another solver"):
        build_dataset(
            tmp_path / "other",
            "aim",
            plan,
            {**COARSE_SOLVER, "n_nodes": 4},
            warm_from=[aim_dataset],
        )
    with pytest.raises(InvalidDataset, match="not a dataset folder"):
        build_dataset(tmp_path / "none", "aim", plan, COARSE_SOLVER, warm_from=[tmp_path])
    lines: list[str] = []
    result = build_dataset(
        tmp_path / "held_out",
        "aim",
        plan,
        COARSE_SOLVER,
        progress=lines.append,
        warm_from=[aim_dataset],
    )
    assert result.converged == 1, lines
    (sample,) = load_dataset(tmp_path / "held_out")
    assert sample.report["warm_from"] == f"{aim_dataset.name}/0000"
    first = load_dataset(aim_dataset)[0]
    assert sample.report["iterations"] < first.report["iterations"]  # the cold one's
    assert not any("cold start" in line for line in lines)


def test_the_cold_sample_starts_from_a_guess(aim_dataset, tmp_path):
    """``guess``: the cold sample starts from an earlier solve's motion and wrenches (here the
    fixture's own optimum, without its multipliers) and ends at one as cheap (0.2 % dearer
    seen) in fewer iterations than from inverse-kinematics postures. A folder without a solve,
    or a solve on another grid, is refused before anything is written."""
    from conftest import COARSE_SOLVER, TWO_TARGETS

    earlier = aim_dataset / "samples" / "0000"
    plan = plan_samples(TWO_TARGETS[0], TWO_TARGETS[0], grid=(1, 1, 1))
    with pytest.raises(InvalidDataset, match="no earlier solve"):
        build_dataset(tmp_path / "none", "aim", plan, COARSE_SOLVER, guess=tmp_path)
    with pytest.raises(InvalidDataset, match="guess: .*does not fit"):
        build_dataset(
            tmp_path / "grid", "aim", plan, {**COARSE_SOLVER, "n_nodes": 4}, guess=earlier
        )
    assert not (tmp_path / "grid" / "samples" / "0000").exists()
    lines: list[str] = []
    result = build_dataset(
        tmp_path / "guessed", "aim", plan, COARSE_SOLVER, progress=lines.append, guess=earlier
    )
    assert result.converged == 1, lines
    assert any(line.endswith(f"cold start from {earlier}") for line in lines), lines
    assert any("start: the earlier solve's motion and wrenches" in line for line in lines)
    (sample,) = load_dataset(tmp_path / "guessed")
    first = load_dataset(aim_dataset)[0]
    assert sample.report["warm_from"] is None and sample.report["guess"] == str(earlier)
    # Without its multipliers the barrier starts afresh and pushes the start off the bounds:
    # an optimum as cheap, not necessarily the same to the solver's tolerance.
    assert sample.report["objective"] == pytest.approx(first.report["objective"], rel=1e-2)
    assert sample.report["iterations"] < first.report["iterations"]  # 41 against 79 seen


def test_a_dataset_is_solved_again_from_its_warm_starts(aim_dataset, tmp_path):
    """The copy holds the solutions and reports, not the motions; the same plan solved from it
    starts each sample at its own optimum and ends there, in fewer iterations than the warm
    start from a neighbour took."""
    from conftest import COARSE_SOLVER, TWO_TARGETS

    copy = tmp_path / "kept"
    assert copy_warm_starts(aim_dataset, copy) == 2
    for key in ("0000", "0001"):
        assert sorted(p.name for p in (copy / "samples" / key).iterdir()) == [
            "report.json",
            "solution.npz",
        ]
    assert load_dataset(copy) == []  # no motions: not references to train on
    with pytest.raises(InvalidDataset, match="is not empty"):
        copy_warm_starts(aim_dataset, copy)
    with pytest.raises(InvalidDataset, match="not a dataset folder"):
        copy_warm_starts(tmp_path / "nothing", tmp_path / "copy2")
    plan = plan_samples(TWO_TARGETS[0], TWO_TARGETS[1], grid=(1, 2, 1))
    lines: list[str] = []
    result = build_dataset(
        tmp_path / "again", "aim", plan, COARSE_SOLVER, progress=lines.append, warm_from=[copy]
    )
    assert result.converged == 2, lines
    before = {s.id: s for s in load_dataset(aim_dataset)}
    iterations = []
    for sample in load_dataset(tmp_path / "again"):
        old = before[sample.id]
        assert sample.report["warm_from"] == f"kept/{sample.id}"
        # the same optimum, to the solver's tolerance (REFERENCE_EFFORT_RTOL is eval's test)
        assert sample.report["objective"] == pytest.approx(old.report["objective"], rel=1e-5)
        assert sample.report["effort"] == pytest.approx(
            old.report["effort"], rel=REFERENCE_EFFORT_RTOL
        )
        again, first = load_reference(sample.reference), load_reference(old.reference)
        np.testing.assert_allclose(again.qpos, first.qpos, atol=5e-3)  # 0.3 deg, 1.2e-3 seen
        iterations.append(sample.report["iterations"])
    assert iterations[0] < before["0000"].report["iterations"] / 5  # the cold solve's


class Interrupt(KeyboardInterrupt):
    pass


@pytest.mark.slow
def test_an_interrupted_dataset_resumes(tmp_path):
    plan = plan_samples((10, -1, 1.45), (10, 1, 1.45), grid=(1, 2, 1))
    seen: list[str] = []

    def interrupt_second_solve(line: str) -> None:
        seen.append(line)
        if "solving with IPOPT" in line and any(x.startswith("sample 0001") for x in seen):
            raise Interrupt  # Ctrl-C during the second solve

    with pytest.raises(Interrupt):
        build_dataset(tmp_path, "aim", plan, QUICK_SOLVER, progress=interrupt_second_solve)
    finished = tmp_path / "samples" / "0000" / "report.json"
    assert finished.exists() and not (tmp_path / "samples" / "0001").exists()
    stamp = finished.stat().st_mtime_ns
    # A run killed while writing the second sample leaves its partial folder behind.
    partial = tmp_path / "samples" / "0001.partial"
    partial.mkdir()
    (partial / "reference.npz").write_bytes(b"half a file")

    lines: list[str] = []
    result = build_dataset(tmp_path, "aim", plan, QUICK_SOLVER, progress=lines.append)
    assert (result.solved, result.skipped, result.total) == (1, 1, 2)
    assert any("redoing interrupted sample 0001" in line for line in lines)
    assert any("1 finished, 1 to solve" in line for line in lines)
    assert any(line.startswith("[2/2] 0001") for line in lines)
    assert finished.stat().st_mtime_ns == stamp  # the finished sample was not solved again
    assert not partial.exists()
    samples = load_dataset(tmp_path, include_unconverged=True)
    assert [s.id for s in samples] == ["0000", "0001"]
    assert load_dataset(tmp_path) == []  # 15 iterations do not converge
    load_reference(samples[1].reference)

    again: list[str] = []
    assert build_dataset(tmp_path, "aim", plan, QUICK_SOLVER, progress=again.append).solved == 0
    other = plan_samples((10, -1, 1.45), (10, 1, 1.45), grid=(1, 3, 1))
    with pytest.raises(InvalidDataset, match="another samples"):
        build_dataset(tmp_path, "aim", other, QUICK_SOLVER)


@pytest.mark.slow
def test_samples_run_as_ray_tasks(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        plan = plan_samples((10, 0.5, 1.45), (10, 0.5, 1.45), grid=(1, 1, 1))
        lines: list[str] = []
        result = build_dataset(
            tmp_path, "aim", plan, QUICK_SOLVER, address="local", progress=lines.append
        )
    finally:
        ray.shutdown()
    assert result.solved == 1
    assert any("Ray cluster: 1 CPUs" in line for line in lines)
    (sample,) = load_dataset(tmp_path, include_unconverged=True)
    assert sample.report["worker_pid"] != os.getpid()  # solved in a Ray worker process
    assert load_reference(sample.reference).task == "aim"
