"""Reference files: round trip, schema and shape checks with clear messages."""

import numpy as np
import pytest

from predyn.envs.human.avatar import Avatar
from predyn.envs.reference import (
    MARGIN_NAMES,
    SCHEMA_VERSION,
    InvalidReference,
    Reference,
    describe,
    load_reference,
)


def _reference(n=5, nq=56, areas=("left_sole", "right_sole")):
    rng = np.random.default_rng(0)
    return Reference(
        task="aim",
        times=np.linspace(0, 1, n),
        qpos=rng.normal(size=(n, nq)),
        qvel=rng.normal(size=(n, nq - 1)),
        qacc=rng.normal(size=(n, nq - 1)),
        tau=rng.normal(size=(n, nq - 1)),
        area_names=areas,
        wrenches=rng.normal(size=(n, len(areas), 6)),
        active=np.ones((n, len(areas)), bool),
        margins=rng.normal(size=(n, len(MARGIN_NAMES))),
        target=np.array([10.0, 0.0, 1.4]),
        avatar=describe(Avatar()),
        solver={"status": "Solve_Succeeded", "iterations": 12},
    )


def test_round_trip(tmp_path):
    ref = _reference()
    back = load_reference(ref.save(tmp_path / "ref.npz"))
    for name in ("times", "qpos", "qvel", "qacc", "tau", "wrenches", "active", "margins", "target"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ref, name))
    assert back.area_names == ref.area_names and back.avatar["stature_m"] == 1.75
    assert back.solver["iterations"] == 12


def test_shape_errors_name_the_field():
    ref = _reference()
    ref.tau = ref.tau[:, :10]
    with pytest.raises(InvalidReference, match="tau has shape"):
        ref.validate()
    ref = _reference()
    ref.times = ref.times[::-1]
    with pytest.raises(InvalidReference, match="increasing"):
        ref.validate()


def test_schema_version_and_missing_file(tmp_path):
    with pytest.raises(InvalidReference, match="does not exist"):
        load_reference(tmp_path / "none.npz")
    path = _reference().save(tmp_path / "ref.npz")
    data = dict(np.load(path))
    data["meta"] = np.array(
        str(data["meta"]).replace(f'"schema_version": {SCHEMA_VERSION}', '"schema_version": 99')
    )
    np.savez(tmp_path / "old.npz", **data)
    with pytest.raises(InvalidReference, match="schema version 99"):
        load_reference(tmp_path / "old.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InvalidReference, match="not a reference"):
        load_reference(tmp_path / "junk.npz")
