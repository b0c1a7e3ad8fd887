"""The references kept in the repository (``rl/policies/references``) as warm starts.

A cold kneel solve can end at another local optimum on another machine; these copies are how
a policy's training references come out again anywhere. The slow test solves one of them again
on the machine at hand and checks that it ends where the copy did.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from predyn.rl.dataset import build_dataset, load_dataset, plan_samples
from predyn.rl.evaluate import REFERENCE_EFFORT_RTOL

KEPT = Path(__file__).resolve().parents[2] / "rl" / "policies" / "references"
COPIES = sorted(p for p in KEPT.iterdir() if p.is_dir()) if KEPT.is_dir() else []


def test_there_are_kept_references():
    assert [p.name for p in COPIES] == ["kneel_level", "kneel_level5"]


@pytest.mark.parametrize("copy", COPIES, ids=[p.name for p in COPIES])
def test_each_copy_holds_every_planned_solution_and_no_motion(copy):
    manifest = json.loads((copy / "manifest.json").read_text())
    planned = [s["id"] for s in manifest["samples"]]
    kept = sorted(p.name for p in (copy / "samples").iterdir())
    assert kept == sorted(planned)
    for key in planned:
        folder = copy / "samples" / key
        assert sorted(p.name for p in folder.iterdir()) == ["report.json", "solution.npz"]
        report = json.loads((folder / "report.json").read_text())
        assert report["success"] and report["solver_status"] == "Solve_Succeeded"
        with np.load(folder / "solution.npz") as solution:
            assert float(solution["effort"]) == pytest.approx(report["effort"], rel=1e-12)
            assert solution["x"].size and solution["lam_g"].size  # a warm start, multipliers too
    assert load_dataset(copy) == []  # not references to train on until solved again


@pytest.mark.slow
def test_a_kept_kneel_reference_is_solved_again_to_its_optimum(tmp_path):
    """The middle target of the kneel grid, from its kept solution: a few iterations to the same
    effort and posture (the cold solve of this grid took 476 iterations, 756 s)."""
    copy = KEPT / "kneel_level"
    manifest = json.loads((copy / "manifest.json").read_text())
    (middle,) = [s for s in manifest["samples"] if s["target"] == [10.0, 0.0, 0.95]]
    plan = plan_samples(middle["target"], middle["target"], grid=(1, 1, 1))
    lines: list[str] = []
    result = build_dataset(
        tmp_path / "again",
        "kneel",
        plan,
        {k: v for k, v in manifest["solver"].items() if k != "print_level"},
        progress=lines.append,
        warm_from=[copy],
    )
    assert result.converged == 1, lines
    (sample,) = load_dataset(tmp_path / "again")
    kept = json.loads((copy / "samples" / middle["id"] / "report.json").read_text())
    assert sample.report["warm_from"] == f"kneel_level/{middle['id']}"
    assert sample.report["iterations"] <= 30, sample.report["iterations"]
    assert sample.report["effort"] == pytest.approx(kept["effort"], rel=REFERENCE_EFFORT_RTOL)
    with (
        np.load(copy / "samples" / middle["id"] / "solution.npz") as before,
        np.load(sample.reference.with_name("solution.npz")) as after,
    ):
        np.testing.assert_allclose(after["qpos"], before["qpos"], atol=5e-3)
