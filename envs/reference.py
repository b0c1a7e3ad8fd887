"""Reference trajectories: one ``.npz`` file per solved motion, with a schema version.

The solver (:mod:`predyn.optim`) writes them and the environments and policies read them, so
the format lives here, in the world both depend on. Arrays are in MuJoCo's conventions
(``qpos`` with a quaternion base, ``qvel`` with the base's linear velocity in the world and its
angular velocity in the base frame), SI units; wrenches are ``[F; M]`` in the world frame about
each contact area's centre, zero where the area is off the ground.

Loading checks the schema version, the presence of every field and every array's shape against
the others, and says what is wrong.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

SCHEMA_VERSION = 1
MARGIN_NAMES = (
    "mx_plus",
    "mx_minus",
    "my_plus",
    "my_minus",
    "fx_plus",
    "fx_minus",
    "fy_plus",
    "fy_minus",
    "mz_plus",
    "mz_minus",
)
"""The ten stability margins of seed sec. 10.6.2, in the order of the ``margins`` array."""


class InvalidReference(ValueError):
    """A reference file is missing fields, has the wrong schema or inconsistent shapes."""


@dataclass
class Reference:
    """A motion: time grid, coordinates, torques, contact wrenches, margins and provenance."""

    task: str
    times: NDArray[np.float64]  # (T,) s
    qpos: NDArray[np.float64]  # (T, nq)
    qvel: NDArray[np.float64]  # (T, nv)
    qacc: NDArray[np.float64]  # (T, nv)
    tau: NDArray[np.float64]  # (T, nv) generalised forces; base rows ~0 when balanced
    area_names: tuple[str, ...]
    wrenches: NDArray[np.float64]  # (T, n_areas, 6) world, about each area's centre
    active: NDArray[np.bool_]  # (T, n_areas)
    margins: NDArray[np.float64]  # (T, 10) in the order of MARGIN_NAMES, N or N m
    target: NDArray[np.float64]  # (3,) m
    avatar: dict[str, Any] = field(default_factory=dict)
    rifle: dict[str, Any] = field(default_factory=dict)
    solver: dict[str, Any] = field(default_factory=dict)
    """Solver statistics and options (status, iterations, seconds, objective terms...)."""

    def save(self, path: str | Path) -> Path:
        """Write the reference to ``path`` (``.npz``)."""
        self.validate()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "schema_version": SCHEMA_VERSION,
            "task": self.task,
            "area_names": list(self.area_names),
            "avatar": self.avatar,
            "rifle": self.rifle,
            "solver": self.solver,
            "margin_names": list(MARGIN_NAMES),
        }
        np.savez_compressed(
            path,
            meta=np.array(json.dumps(meta)),
            times=self.times,
            qpos=self.qpos,
            qvel=self.qvel,
            qacc=self.qacc,
            tau=self.tau,
            wrenches=self.wrenches,
            active=self.active,
            margins=self.margins,
            target=self.target,
        )
        return path

    def validate(self) -> None:
        """Raise :class:`InvalidReference` naming the first inconsistent field."""
        n = len(self.times)
        if n < 2 or self.times.ndim != 1 or np.any(np.diff(self.times) <= 0):
            raise InvalidReference("times must be a strictly increasing (T,) array, T >= 2")
        nq = self.qpos.shape[-1] if self.qpos.ndim == 2 else -1
        nv = nq - 1
        n_areas = len(self.area_names)
        expected = {
            "qpos": (n, nq),
            "qvel": (n, nv),
            "qacc": (n, nv),
            "tau": (n, nv),
            "wrenches": (n, n_areas, 6),
            "active": (n, n_areas),
            "margins": (n, len(MARGIN_NAMES)),
            "target": (3,),
        }
        for name, shape in expected.items():
            actual = np.shape(getattr(self, name))
            if actual != shape:
                raise InvalidReference(
                    f"{name} has shape {actual}, expected {shape} "
                    f"(T={n} frames, nq={nq}, {n_areas} contact areas)"
                )
        if nq < 7:
            raise InvalidReference(f"qpos has {nq} coordinates: a free base needs at least 7")

    def summary(self) -> dict[str, Any]:
        """Provenance and sizes, for reports."""
        return {
            "task": self.task,
            "frames": len(self.times),
            "duration_s": float(self.times[-1]),
            "areas": list(self.area_names),
            "target": self.target.tolist(),
            "avatar": self.avatar,
            "solver": self.solver,
        }


def load_reference(path: str | Path) -> Reference:
    """Read a reference file, checking schema and shapes."""
    path = Path(path)
    if not path.exists():
        raise InvalidReference(f"reference file {path} does not exist")
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise InvalidReference(f"{path} is not a reference .npz file: {err}") from None
    with data:
        if "meta" not in data.files:
            raise InvalidReference(f"{path}: no 'meta' entry; not a predyn reference file")
        meta = json.loads(str(data["meta"]))
        version = meta.get("schema_version")
        if version != SCHEMA_VERSION:
            raise InvalidReference(
                f"{path}: schema version {version}, this predyn reads version {SCHEMA_VERSION}"
            )
        arrays = ("times", "qpos", "qvel", "qacc", "tau", "wrenches", "active", "margins", "target")
        missing = [a for a in arrays if a not in data.files]
        if missing:
            raise InvalidReference(f"{path}: missing fields {missing}")
        ref = Reference(
            task=str(meta["task"]),
            area_names=tuple(meta["area_names"]),
            avatar=meta.get("avatar", {}),
            rifle=meta.get("rifle", {}),
            solver=meta.get("solver", {}),
            **{a: np.array(data[a]) for a in arrays},
        )
    ref.active = ref.active.astype(bool)
    ref.validate()
    return ref


def describe(obj: Any) -> dict[str, Any]:
    """A dataclass as a plain dictionary for the ``avatar``/``rifle`` provenance fields."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(obj).items()}
