"""The digital human as loaded models: MuJoCo for simulation, Pinocchio for dynamics.

Both load the same MJCF text. Their generalised coordinates agree in order; they differ in the
free base's conventions, which :class:`HumanModel` converts:

- MuJoCo: ``qpos = [p (world), quat (w, x, y, z), joints]``; ``qvel = [v (world, of the base
  origin), omega (base frame), joints]``; ``qacc`` is the time derivative of ``qvel``; the base's
  generalised force is ``[f (world), m (base frame)]``.
- Pinocchio: ``q = [p, quat (x, y, z, w), joints]``; ``v = [v (base frame), omega (base
  frame), joints]``; ``a`` is the time derivative of ``v`` (so its linear part is
  ``R^T pdd - omega x v``); the base's generalised force is ``[f, m]``, both in the base frame.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from predyn.envs.human.avatar import Avatar
from predyn.envs.human.joints import JOINT_NAMES
from predyn.envs.human.mjcf import build_mjcf
from predyn.envs.human.rifle import Rifle

N_JOINTS = len(JOINT_NAMES)
NQ = 7 + N_JOINTS
NV = 6 + N_JOINTS


def _quat_to_rot(quat_wxyz: NDArray[np.float64]) -> NDArray[np.float64]:
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, np.asarray(quat_wxyz, dtype=float))
    return rot.reshape(3, 3)


@dataclass
class HumanModel:
    """One avatar with its rifle, built from a single MJCF."""

    avatar: Avatar = field(default_factory=Avatar)
    rifle: Rifle = field(default_factory=Rifle)

    @cached_property
    def mjcf(self) -> str:
        """The model source (MJCF XML)."""
        return build_mjcf(self.avatar, self.rifle)

    @cached_property
    def mj_model(self) -> mujoco.MjModel:
        """The MuJoCo model."""
        return mujoco.MjModel.from_xml_string(self.mjcf)

    @cached_property
    def pin_model(self) -> Any:
        """The Pinocchio model, parsed from the same MJCF with ``buildModelFromMJCF``."""
        import pinocchio as pin

        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / f"{self.avatar.name}.xml"
            path.write_text(self.mjcf)
            model = pin.buildModelFromMJCF(str(path))
        return model

    def write(self, path: str | Path) -> Path:
        """Write the MJCF to ``path`` and return the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.mjcf)
        return path

    def standing_qpos(self) -> NDArray[np.float64]:
        """MuJoCo ``qpos`` of the anatomical standing posture, feet flat on the ground."""
        qpos = self.mj_model.qpos0.copy()
        qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
        qpos[7:] = 0.0
        return qpos

    # Conversions between MuJoCo and Pinocchio conventions (see the module docstring).
    @staticmethod
    def q_to_pinocchio(qpos: NDArray[np.float64]) -> NDArray[np.float64]:
        """MuJoCo ``qpos`` to Pinocchio ``q``."""
        q = np.array(qpos, dtype=float)
        q[3:7] = qpos[[4, 5, 6, 3]]
        return q

    @staticmethod
    def v_to_pinocchio(qpos: NDArray[np.float64], qvel: NDArray[np.float64]) -> NDArray[np.float64]:
        """MuJoCo ``qvel`` to Pinocchio ``v``."""
        v = np.array(qvel, dtype=float)
        v[:3] = _quat_to_rot(qpos[3:7]).T @ qvel[:3]
        return v

    @staticmethod
    def a_to_pinocchio(
        qpos: NDArray[np.float64], qvel: NDArray[np.float64], qacc: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """MuJoCo ``qacc`` to Pinocchio ``a``."""
        rot = _quat_to_rot(qpos[3:7])
        a = np.array(qacc, dtype=float)
        v_local = rot.T @ qvel[:3]
        a[:3] = rot.T @ qacc[:3] - np.cross(qvel[3:6], v_local)
        return a

    @staticmethod
    def force_from_pinocchio(
        qpos: NDArray[np.float64], tau: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Pinocchio generalised force to MuJoCo's (the base force into the world frame)."""
        out = np.array(tau, dtype=float)
        out[:3] = _quat_to_rot(qpos[3:7]) @ tau[:3]
        return out
