"""Headless rendering to PNG and rerun recordings of the aiming postures."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from PIL import Image

from predyn.envs.human.model import HumanModel
from predyn.envs.human.poses import kneeling_aim, standing_aim
from predyn.envs.recording import InvalidMotion, record_motion
from predyn.envs.render import FreeCamera, RenderError, render_png, render_poses_png

WIDTH, HEIGHT = 320, 240


@pytest.fixture(scope="module")
def human() -> HumanModel:
    return HumanModel()


@pytest.fixture(scope="module")
def postures(human):
    return standing_aim(human), kneeling_aim(human)


def _pixels(path):
    return np.asarray(Image.open(path).convert("RGB"))


def test_render_png_of_two_poses(human, postures, tmp_path):
    model = human.mj_model
    paths = [render_png(model, q, tmp_path / f"{name}.png", camera="side", width=WIDTH,
                        height=HEIGHT)
             for name, q in zip(("standing", "kneeling"), postures, strict=True)]
    images = []
    for path in paths:
        assert path.exists() and path.stat().st_size > 1000
        image = _pixels(path)
        assert image.shape == (HEIGHT, WIDTH, 3)
        assert len(np.unique(image.reshape(-1, 3), axis=0)) > 10  # not one colour
        images.append(image.astype(int))
    changed = np.mean(np.any(images[0] != images[1], axis=-1))
    assert changed > 0.02  # the two postures look different


def test_free_camera_and_side_by_side_sheet(human, postures, tmp_path):
    path = render_poses_png(human.mj_model, list(postures), tmp_path / "sheet.png",
                            labels=["standing", "kneeling"],
                            cameras=FreeCamera(azimuth_deg=120.0, distance_m=3.0),
                            width=WIDTH, height=HEIGHT, show_contact_areas=True)
    sheet = _pixels(path)
    assert sheet.shape == (HEIGHT, 2 * WIDTH, 3)
    assert np.any(sheet[:, :WIDTH] != sheet[:, WIDTH:])


def test_unknown_camera_is_reported(human, postures, tmp_path):
    with pytest.raises(RenderError, match="no camera"):
        render_png(human.mj_model, postures[0], tmp_path / "x.png", camera="nope",
                   width=WIDTH, height=HEIGHT)


def test_renders_when_mujoco_was_imported_without_mujoco_gl(tmp_path):
    """MUJOCO_GL is read at ``import mujoco``; the renderer must still get an EGL context."""
    script = textwrap.dedent(f"""
        import mujoco  # imported first, with MUJOCO_GL unset
        from predyn.envs.human.model import HumanModel
        from predyn.envs.render import render_png
        h = HumanModel()
        render_png(h.mj_model, h.standing_qpos(), {str(tmp_path / 'fresh.png')!r},
                   width=160, height=120)
    """)
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env.pop("DISPLAY", None)
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "fresh.png").stat().st_size > 500


def test_record_motion_writes_a_readable_rrd(human, postures, tmp_path):
    model = human.mj_model
    s = np.linspace(0.0, 1.0, 4)[:, None]
    frames = (1 - s) * postures[0] + s * postures[1]  # (4, nq)
    frames[:, 3:7] /= np.linalg.norm(frames[:, 3:7], axis=1, keepdims=True)
    force = np.zeros((4, 2, 3))
    force[:, 1, 2] = 0.4
    path = record_motion(model, frames, np.linspace(0.0, 0.3, 4), tmp_path / "motion.rrd",
                         arrows={"left_grf": force})
    assert path.exists() and path.stat().st_size > 10_000
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    assert len(reader.recordings()) == 1
    entities = set(reader.store().schema().entity_paths())
    for entity in ("/world/ground", "/world/bodies/pelvis", "/world/bodies/rifle/capsules",
                   "/world/sight_line", "/world/contact_areas", "/world/arrows/left_grf"):
        assert entity in entities
    summary = str(reader.store().summary())
    assert "/world/bodies/pelvis rows=4" in summary


def test_record_motion_checks_shapes(human, tmp_path):
    model = human.mj_model
    frames = np.tile(human.standing_qpos(), (3, 1))
    with pytest.raises(InvalidMotion, match="times"):
        record_motion(model, frames, [0.0, 0.1], tmp_path / "bad.rrd")
    with pytest.raises(InvalidMotion, match="arrows"):
        record_motion(model, frames, [0.0, 0.1, 0.2], tmp_path / "bad.rrd",
                      arrows={"f": np.zeros((2, 2, 3))})
