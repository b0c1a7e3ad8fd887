"""The demo job: build an avatar, picture it standing and kneeling with the rifle, record it.

Writes into the output folder: the avatar's MJCF, ``poses.png`` (the standing and kneeling aim
postures from inverse kinematics, two views each), ``poses.rrd`` (a rerun recording of the
avatar moving between them) and ``summary.json`` (the model's sizes and the poses' residuals).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from predyn.envs.human.avatar import Avatar
from predyn.envs.human.model import HumanModel
from predyn.envs.human.poses import kneeling_aim_pose, standing_aim_pose
from predyn.envs.human.rifle import Rifle
from predyn.envs.recording import record_motion
from predyn.envs.render import FreeCamera, render_poses_png

TRANSITION_S = 2.0
FRAMES = 61


def blend_postures(
    start: NDArray[np.float64], end: NDArray[np.float64], shares: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Postures between two ``qpos`` (joints and position linear, orientation by slerp)."""
    frames = np.empty((len(shares), len(start)))
    for i, s in enumerate(shares):
        frames[i] = start + s * (end - start)
        quat = _slerp(start[3:7], end[3:7], float(s))
        frames[i, 3:7] = quat
    return frames


def _slerp(a: NDArray[np.float64], b: NDArray[np.float64], s: float) -> NDArray[np.float64]:
    if np.dot(a, b) < 0:
        b = -b
    dot = float(np.clip(np.dot(a, b), -1.0, 1.0))
    angle = np.arccos(dot)
    if angle < 1e-9:
        return a.copy()
    out = (np.sin((1 - s) * angle) * a + np.sin(s * angle) * b) / np.sin(angle)
    return out / np.linalg.norm(out)


def run_demo(
    avatar: Avatar, rifle: Rifle, out: Path, progress: Callable[[str], object] = print
) -> dict[str, Path]:
    """Run the demo into ``out``; returns the files written by label."""
    out.mkdir(parents=True, exist_ok=True)
    human = HumanModel(avatar, rifle)
    progress(
        f"building {avatar.name}: {avatar.sex}, {avatar.stature_m:.2f} m, "
        f"{avatar.mass_kg:.1f} kg, rifle {rifle.model}"
    )
    model_path = human.write(out / f"{avatar.name}.xml")
    progress("solving the standing aim posture (inverse kinematics)")
    standing = standing_aim_pose(human)
    progress("solving the kneeling aim posture (inverse kinematics)")
    kneeling = kneeling_aim_pose(human)
    progress("rendering poses.png")
    model = human.mj_model
    side = FreeCamera(azimuth_deg=90.0, elevation_deg=-8.0, distance_m=3.0)
    front = FreeCamera(azimuth_deg=210.0, elevation_deg=-12.0, distance_m=3.0)
    picture = render_poses_png(
        model,
        [standing.qpos, standing.qpos, kneeling.qpos, kneeling.qpos],
        out / "poses.png",
        labels=["standing, side", "standing, front", "kneeling, side", "kneeling, front"],
        cameras=[side, front, side, front],
    )
    progress("recording poses.rrd")
    shares = np.linspace(0.0, 1.0, FRAMES)
    smooth = shares**3 * (10 - 15 * shares + 6 * shares**2)
    frames = blend_postures(standing.qpos, kneeling.qpos, smooth)
    recording = record_motion(model, frames, shares * TRANSITION_S, out / "poses.rrd")
    summary = {
        "avatar": avatar.name,
        "sex": avatar.sex,
        "stature_m": avatar.stature_m,
        "mass_kg": avatar.mass_kg,
        "armor": list(avatar.armor),
        "rifle": rifle.model,
        "nq": int(model.nq),
        "nv": int(model.nv),
        "total_mass_kg": float(model.body_subtreemass[1]),
        "standing_pose": {
            "success": bool(standing.result.success),
            "errors": {k: float(v) for k, v in standing.result.errors.items()},
        },
        "kneeling_pose": {
            "success": bool(kneeling.result.success),
            "errors": {k: float(v) for k, v in kneeling.result.errors.items()},
        },
    }
    summary_path = out / "summary.json"
    summary_path.write_text(json.dumps(summary, indent=2))
    return {
        "model": model_path,
        "picture": picture,
        "recording": recording,
        "summary": summary_path,
    }
