"""Offscreen rendering of model postures to PNG, headless (EGL).

How MuJoCo picks its OpenGL backend (read in mujoco 4.0.1, ``mujoco/__init__.py``,
``mujoco/rendering/classic/gl_context.py`` and ``renderer.py``):

- ``import mujoco`` imports ``mujoco.rendering.classic.renderer``, which imports
  ``gl_context``; that module reads ``MUJOCO_GL`` *once, at import time*, and binds
  ``gl_context.GLContext`` to the EGL, OSMesa or GLFW context class (GLFW when unset).
- ``mujoco.Renderer(...)`` looks ``gl_context.GLContext`` up when it is constructed.
- So ``os.environ.setdefault("MUJOCO_GL", "egl")`` before creating the renderer is *not*
  enough once ``mujoco`` has been imported (it is, by every module of this package): the
  GLFW class stays bound, and without a display ``MjrContext`` fails with "an OpenGL platform
  library has not been loaded into this process". Setting it before the first
  ``import mujoco`` does work (checked in a fresh process).
- ``mujoco.egl`` also sets ``PYOPENGL_PLATFORM=egl`` if unset and refuses to load if it is set
  to another platform; PyOpenGL fixes its platform at its first import.

What this module does: it sets ``MUJOCO_GL=egl`` by ``setdefault`` (so a user's choice wins and
later imports in fresh processes agree), and when the backend ``MUJOCO_GL`` names differs from
the one ``gl_context`` bound at import, it constructs its renderer with the named backend's
context class swapped in for the duration of the constructor only (the module attribute is
restored afterwards; other renderers in the process are not affected).
"""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

DEFAULT_GL_BACKEND = "egl"
"""Backend used when ``MUJOCO_GL`` is unset: EGL renders without a display (Mesa or GPU)."""
DEFAULT_WIDTH_PX = 640
DEFAULT_HEIGHT_PX = 480
CONTACT_AREA_SITE_GROUP = 3
"""Site group of the contact-area boxes in the MJCF (hidden unless asked for)."""
_BACKEND_MODULES = {"egl": "mujoco.egl", "osmesa": "mujoco.osmesa", "glfw": "mujoco.glfw"}


class RenderError(RuntimeError):
    """The scene cannot be rendered (no OpenGL backend, or a bad camera or size)."""


class FreeCamera(NamedTuple):
    """A free camera looking at ``lookat`` (world, m), or at the model's centre of mass."""

    azimuth_deg: float = 90.0
    """Heading of the camera about the vertical, deg (90: from the body's right, looking +y)."""
    elevation_deg: float = -10.0
    """Pitch, deg (negative: looking down)."""
    distance_m: float = 3.2
    """Distance from the point looked at, m."""
    lookat: tuple[float, float, float] | None = None
    """Point looked at, world frame, m; ``None``: the centre of mass of the whole body."""


Camera = str | FreeCamera
"""A named camera of the model (e.g. ``side``) or a :class:`FreeCamera`."""


def _gl_context_module() -> object:
    """The ``gl_context`` module the installed ``mujoco.Renderer`` reads its context class from."""
    renderer_module = sys.modules[mujoco.Renderer.__module__]
    return renderer_module.gl_context  # type: ignore[attr-defined]


@contextlib.contextmanager
def _gl_backend() -> Iterator[None]:
    """Make ``mujoco.Renderer`` use the backend ``MUJOCO_GL`` names, while in this block."""
    os.environ.setdefault("MUJOCO_GL", DEFAULT_GL_BACKEND)
    wanted = os.environ["MUJOCO_GL"].lower().strip()
    module_name = _BACKEND_MODULES.get(wanted)
    gl_context = _gl_context_module()
    bound = getattr(gl_context, "GLContext", None)
    if module_name is None or (bound is not None and bound.__module__ == module_name):
        yield
        return
    try:
        wanted_cls = importlib.import_module(module_name).GLContext
    except ImportError as err:
        raise RenderError(f"MUJOCO_GL={wanted!r}: cannot load {module_name}: {err}") from err
    gl_context.GLContext = wanted_cls  # type: ignore[attr-defined]
    try:
        yield
    finally:
        gl_context.GLContext = bound  # type: ignore[attr-defined]


def make_renderer(model: mujoco.MjModel, width: int = DEFAULT_WIDTH_PX,
                  height: int = DEFAULT_HEIGHT_PX) -> mujoco.Renderer:
    """A ``mujoco.Renderer`` on the headless backend (see the module docstring)."""
    with _gl_backend():
        try:
            return mujoco.Renderer(model, height=height, width=width)
        except ValueError as err:
            raise RenderError(str(err)) from err
        except mujoco.FatalError as err:
            raise RenderError(f"no OpenGL context (MUJOCO_GL="
                              f"{os.environ.get('MUJOCO_GL')!r}): {err}") from err


def _mjv_camera(model: mujoco.MjModel, data: mujoco.MjData, camera: Camera) -> mujoco.MjvCamera:
    cam = mujoco.MjvCamera()
    if isinstance(camera, str):
        cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cid < 0:
            names = [model.camera(i).name for i in range(model.ncam)]
            raise RenderError(f"no camera {camera!r}; the model has {names} "
                              "(or pass a FreeCamera)")
        cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        cam.fixedcamid = cid
        return cam
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    lookat = data.subtree_com[0] if camera.lookat is None else np.asarray(camera.lookat)
    cam.lookat[:] = lookat
    cam.azimuth = camera.azimuth_deg
    cam.elevation = camera.elevation_deg
    cam.distance = camera.distance_m
    return cam


def render_image(model: mujoco.MjModel, qpos: ArrayLike, camera: Camera = "side",
                 width: int = DEFAULT_WIDTH_PX, height: int = DEFAULT_HEIGHT_PX,
                 show_contact_areas: bool = False,
                 renderer: mujoco.Renderer | None = None) -> NDArray[np.uint8]:
    """RGB image of the model at ``qpos`` (no dynamics; ``mj_forward`` only): ``(H, W, 3)``."""
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(qpos, dtype=float)
    mujoco.mj_forward(model, data)
    own = renderer is None
    r = make_renderer(model, width, height) if renderer is None else renderer
    try:
        option = mujoco.MjvOption()
        option.sitegroup[CONTACT_AREA_SITE_GROUP] = int(show_contact_areas)
        r.update_scene(data, camera=_mjv_camera(model, data, camera), scene_option=option)
        return np.asarray(r.render(), dtype=np.uint8).copy()
    finally:
        if own:
            r.close()


def _save_png(image: NDArray[np.uint8], path: str | Path) -> Path:
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path)
    return path


def render_png(model: mujoco.MjModel, qpos: ArrayLike, path: str | Path, camera: Camera = "side",
               width: int = DEFAULT_WIDTH_PX, height: int = DEFAULT_HEIGHT_PX,
               show_contact_areas: bool = False) -> Path:
    """Render the model at ``qpos`` to a PNG at ``path``; returns the path."""
    image = render_image(model, qpos, camera, width, height, show_contact_areas)
    return _save_png(image, path)


def render_poses_png(model: mujoco.MjModel, qpos_list: Sequence[ArrayLike], path: str | Path,
                     labels: Sequence[str] | None = None,
                     cameras: Camera | Sequence[Camera] = "side",
                     width: int = DEFAULT_WIDTH_PX, height: int = DEFAULT_HEIGHT_PX,
                     show_contact_areas: bool = False) -> Path:
    """Render several postures side by side (each ``width x height``, labelled) into one PNG.

    ``cameras`` is one camera for all, or one per posture.
    """
    from PIL import Image, ImageDraw

    if not qpos_list:
        raise RenderError("render_poses_png needs at least one posture")
    cams = ([cameras] * len(qpos_list) if isinstance(cameras, str | FreeCamera)
            else list(cameras))
    if len(cams) != len(qpos_list):
        raise RenderError(f"{len(cams)} cameras for {len(qpos_list)} postures")
    renderer = make_renderer(model, width, height)
    try:
        tiles = [render_image(model, q, cam, width, height, show_contact_areas, renderer)
                 for q, cam in zip(qpos_list, cams, strict=True)]
    finally:
        renderer.close()
    sheet = Image.new("RGB", (width * len(tiles), height))
    draw = ImageDraw.Draw(sheet)
    for i, tile in enumerate(tiles):
        sheet.paste(Image.fromarray(tile), (i * width, 0))
        if labels is not None and i < len(labels):
            draw.text((i * width + 10, 10), labels[i], fill=(255, 255, 255))
    return _save_png(np.asarray(sheet, dtype=np.uint8), path)
