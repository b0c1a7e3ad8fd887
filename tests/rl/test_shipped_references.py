"""The references kept in the repository (``rl/policies/references``) as warm starts.

A cold kneel solve can end at another local optimum on another machine; these copies are how
a policy's training references come out again anywhere. The slow tests solve one of them again
on the machine at hand, check that it ends where the copy did, and play the shipped kneel policy
on it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import POLICIES

from predyn.rl.dataset import build_dataset, load_dataset, plan_samples
from predyn.rl.evaluate import REFERENCE_EFFORT_RTOL, evaluate

KEPT = POLICIES / "references"
COPIES = sorted(p for p in KEPT.iterdir() if p.is_dir()) if KEPT.is_dir() else []


def test_there_are_kept_references():
    assert [p.name for p in COPIES] == ["kneel_level", "kneel_level5", "kneel_level7"]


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


TRAINED_ON = "kneel_level7"
"""The kept grid the shipped kneel policy was trained on (49 targets), at ``results/<name>``."""


@pytest.fixture(scope="module")
def middle_again(tmp_path_factory):
    """The middle target of the kept grid the shipped kneel policy was trained on, solved again
    from its copy into a ``results/<grid>`` of its own (its training references' path)."""
    copy = KEPT / TRAINED_ON
    manifest = json.loads((copy / "manifest.json").read_text())
    (middle,) = [s for s in manifest["samples"] if s["target"] == [10.0, 0.0, 0.95]]
    plan = plan_samples(middle["target"], middle["target"], grid=(1, 1, 1))
    root = tmp_path_factory.mktemp("again")
    lines: list[str] = []
    result = build_dataset(
        root / "results" / TRAINED_ON,
        "kneel",
        plan,
        {k: v for k, v in manifest["solver"].items() if k != "print_level"},
        progress=lines.append,
        warm_from=[copy],
    )
    assert result.converged == 1, lines
    return root, copy, middle["id"]


@pytest.mark.slow
def test_a_kept_kneel_reference_is_solved_again_to_its_optimum(middle_again):
    """From its kept solution, a few iterations to the same effort and posture (the cold solve
    of the 9-target grid that the kept grids were warm-started from took 655 iterations)."""
    root, copy, key = middle_again
    (sample,) = load_dataset(root / "results" / TRAINED_ON)
    kept = json.loads((copy / "samples" / key / "report.json").read_text())
    assert sample.report["warm_from"] == f"{TRAINED_ON}/{key}"
    assert sample.report["iterations"] <= 30, sample.report["iterations"]
    assert sample.report["effort"] == pytest.approx(kept["effort"], rel=REFERENCE_EFFORT_RTOL)
    with (
        np.load(copy / "samples" / key / "solution.npz") as before,
        np.load(sample.reference.with_name("solution.npz")) as after,
    ):
        np.testing.assert_allclose(after["qpos"], before["qpos"], atol=5e-3)


@pytest.mark.slow
def test_the_shipped_kneel_policy_kneels_on_its_reference_solved_again(middle_again, monkeypatch):
    """The shipped kneel policy, on its training reference solved again here, does what its
    ``kneel.json`` records there: it completes the kneel and the hold from the first frame and
    from noisy starts, within the training goal's joint error and the effort goal."""
    root, _, _ = middle_again
    monkeypatch.chdir(root)  # where the policy's config finds its training references
    lines: list[str] = []
    result = evaluate(
        POLICIES / "kneel.zip",
        [Path("results") / TRAINED_ON],
        root / "eval",
        record=False,
        noisy_starts=2,
        progress=lines.append,
    )
    assert result["references_are"] == "training", lines
    (episode,) = result["targets"]
    assert episode["residual_base"] is None  # its own reference's actions
    assert episode["end"] == "completed", lines
    assert episode["noisy"]["completed"] == 2, lines
    assert episode["policy"]["joint_error_deg"] < 3.0
    assert episode["policy"]["effort"] < 1.2 * episode["solver"]["effort"]
