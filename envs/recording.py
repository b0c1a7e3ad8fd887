"""Rerun recordings (``.rrd``) of a motion of a MuJoCo model, written offline and headless.

Layout of the recording (entity paths; z up, metres, as in the project frame):

- ``world/ground``: the ground plane, a flat box (static).
- ``world/bodies/<body>``: one entity per body with its geoms as primitives in the body frame
  (static: ``Boxes3D``, ``Capsules3D``, ``Ellipsoids3D`` for ellipsoids and spheres), and a
  ``Transform3D`` per frame from ``mj_forward``'s ``xpos`` and ``xmat``.
- ``world/sight_line``: cyclopean eye, rear sight, front sight and on toward the target, a line
  strip per frame (when the model has those sites).
- ``world/contact_areas``: the outline of every ``<area>_area`` site, per frame.
- ``world/arrows/<name>``: an arrow per frame for each entry of ``arrows`` (e.g. ground
  reaction forces), origin and vector in world coordinates.

Frames are indexed on two timelines, ``frame`` (sequence) and ``time`` (duration, s). The stream
is created with ``rr.RecordingStream`` and saved with ``save`` before anything is logged, so no
viewer is spawned and nothing goes over the network.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np
import rerun as rr
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

APPLICATION_ID = "predyn"
GROUND_HALF_SIZE_M = 3.0
"""Half side of the ground square drawn, m."""
GROUND_THICKNESS_M = 0.002
SIGHT_LINE_EXTENSION_M = 2.0
"""How far the sight line is drawn past the front sight, m."""
SIGHT_SITES = ("cyclopean_eye", "rifle_rear_sight", "rifle_front_sight")
AREA_SUFFIX = "_area"
GROUND_RGBA = (180, 184, 188, 255)
SIGHT_RGBA = (255, 40, 40, 255)
AREA_RGBA = (230, 80, 50, 255)
ARROW_RGBA = (40, 120, 255, 255)
SIGHT_LINE_RADIUS_M = 0.002
AREA_LINE_RADIUS_M = 0.002


class InvalidMotion(ValueError):
    """The frames, times or arrows given do not fit the model or each other."""


def _rgba(model: mujoco.MjModel, geom: int) -> tuple[int, int, int, int]:
    c = np.clip(model.geom_rgba[geom], 0.0, 1.0)
    return (int(255 * c[0]), int(255 * c[1]), int(255 * c[2]), int(255 * c[3]))


def _quat_xyzw(quat_wxyz: ArrayLike) -> rr.Quaternion:
    w, x, y, z = (float(v) for v in np.asarray(quat_wxyz))
    return rr.Quaternion(xyzw=[x, y, z, w])


def _log_body_geoms(rec: rr.RecordingStream, model: mujoco.MjModel, body: int,
                    entity: str) -> None:
    """Log the geoms of one body as static primitives in the body frame."""
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == body]
    by_type: dict[int, list[int]] = {}
    for g in geoms:
        by_type.setdefault(int(model.geom_type[g]), []).append(g)
    box = by_type.get(int(mujoco.mjtGeom.mjGEOM_BOX), [])
    if box:
        rec.log(f"{entity}/boxes", rr.Boxes3D(
            half_sizes=[model.geom_size[g] for g in box],
            centers=[model.geom_pos[g] for g in box],
            quaternions=[_quat_xyzw(model.geom_quat[g]) for g in box],
            colors=[_rgba(model, g) for g in box], fill_mode="solid"), static=True)
    caps = by_type.get(int(mujoco.mjtGeom.mjGEOM_CAPSULE), [])
    if caps:
        starts = []
        for g in caps:
            rot = np.empty(9)
            mujoco.mju_quat2Mat(rot, model.geom_quat[g])
            # MuJoCo: centred at geom_pos, half-length size[1] along local z;
            # rerun: starts at the translation and runs ``length`` along local z.
            starts.append(model.geom_pos[g] - rot.reshape(3, 3)[:, 2] * model.geom_size[g, 1])
        rec.log(f"{entity}/capsules", rr.Capsules3D(
            lengths=[2.0 * model.geom_size[g, 1] for g in caps],
            radii=[model.geom_size[g, 0] for g in caps], translations=starts,
            quaternions=[_quat_xyzw(model.geom_quat[g]) for g in caps],
            colors=[_rgba(model, g) for g in caps]), static=True)
    ellipsoids = by_type.get(int(mujoco.mjtGeom.mjGEOM_ELLIPSOID), [])
    spheres = by_type.get(int(mujoco.mjtGeom.mjGEOM_SPHERE), [])
    if ellipsoids or spheres:
        half = ([model.geom_size[g] for g in ellipsoids]
                + [np.full(3, model.geom_size[g, 0]) for g in spheres])
        both = ellipsoids + spheres
        rec.log(f"{entity}/ellipsoids", rr.Ellipsoids3D(
            half_sizes=half, centers=[model.geom_pos[g] for g in both],
            quaternions=[_quat_xyzw(model.geom_quat[g]) for g in both],
            colors=[_rgba(model, g) for g in both], fill_mode="solid"), static=True)


def _site_id(model: mujoco.MjModel, name: str) -> int:
    return int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name))


def _area_outlines(model: mujoco.MjModel, data: mujoco.MjData,
                   area_sites: list[int]) -> list[FloatArray]:
    """Closed outlines of the contact-area box sites in world coordinates: each ``(5, 3)``."""
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]], dtype=float)
    out = []
    for s in area_sites:
        rot = data.site_xmat[s].reshape(3, 3)
        half = model.site_size[s, :2]
        local = corners * half  # (5, 2)
        out.append(data.site_xpos[s] + local @ rot[:, :2].T)
    return out


class _FrameLayout(NamedTuple):
    """A frame's model and data with the ids the recording needs in it."""

    model: mujoco.MjModel
    data: mujoco.MjData
    bodies: dict[int, int]
    """Body id in this model of each body id of the geometry model."""
    sight: list[int]
    area_sites: list[int]

    @classmethod
    def of(cls, frame_model: mujoco.MjModel, geometry: mujoco.MjModel) -> _FrameLayout:
        return cls(
            frame_model,
            mujoco.MjData(frame_model),
            {b: frame_model.body(geometry.body(b).name).id for b in range(1, geometry.nbody)},
            [_site_id(frame_model, n) for n in SIGHT_SITES],
            [s for s in range(frame_model.nsite)
             if frame_model.site(s).name.endswith(AREA_SUFFIX)],
        )


def record_motion(model: mujoco.MjModel, qpos_frames: ArrayLike, times: ArrayLike,
                  path: str | Path, arrows: Mapping[str, ArrayLike] | None = None,
                  contact_areas: bool = True, application_id: str = APPLICATION_ID,
                  frame_models: Sequence[mujoco.MjModel] | None = None) -> Path:
    """Write a rerun recording of the model moving through ``qpos_frames`` to ``path``.

    Args:
        model: the MuJoCo model.
        qpos_frames: postures, ``(T, nq)``.
        times: time of each frame, s, ``(T,)``.
        path: the ``.rrd`` file to write (folders are created).
        arrows: optional arrows by name, each ``(T, 2, 3)``: per frame the origin and the vector
            (world, m; e.g. a force scaled to metres).
        contact_areas: draw the outlines of the contact-area sites.
        application_id: rerun application id.
        frame_models: optionally the model of each frame (same bodies by name, e.g. the rifle
            held another way: seed table 6.8); the geometry is ``model``'s.

    Returns:
        The path written.
    """
    frames = np.atleast_2d(np.asarray(qpos_frames, dtype=float))  # (T, nq)
    t = np.asarray(times, dtype=float).reshape(-1)  # (T,)
    if frames.shape[1] != model.nq:
        raise InvalidMotion(f"qpos_frames has {frames.shape[1]} columns; the model has nq = "
                            f"{model.nq}")
    if t.shape[0] != frames.shape[0]:
        raise InvalidMotion(f"{t.shape[0]} times for {frames.shape[0]} frames")
    arrow_data = {}
    for name, value in (arrows or {}).items():
        a = np.asarray(value, dtype=float)
        if a.shape != (frames.shape[0], 2, 3):
            raise InvalidMotion(f"arrows[{name!r}] has shape {a.shape}; expected "
                                f"({frames.shape[0]}, 2, 3)")
        arrow_data[name] = a

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id)
    rec.save(path)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("world/ground", rr.Boxes3D(
        half_sizes=[[GROUND_HALF_SIZE_M, GROUND_HALF_SIZE_M, 0.5 * GROUND_THICKNESS_M]],
        centers=[[0.0, 0.0, -0.5 * GROUND_THICKNESS_M]], colors=[GROUND_RGBA],
        fill_mode="solid"), static=True)
    bodies = {b: f"world/bodies/{model.body(b).name or f'body_{b}'}"
              for b in range(1, model.nbody)}
    for b, entity in bodies.items():
        _log_body_geoms(rec, model, b, entity)
    if frame_models is not None and len(frame_models) != frames.shape[0]:
        raise InvalidMotion(f"{len(frame_models)} frame models for {frames.shape[0]} frames")
    per_frame = list(frame_models) if frame_models is not None else [model] * frames.shape[0]
    layouts = {id(m): _FrameLayout.of(m, model) for m in per_frame}
    for i, (qpos, time_s) in enumerate(zip(frames, t, strict=True)):
        rec.set_time("frame", sequence=i)
        rec.set_time("time", duration=float(time_s))
        layout = layouts[id(per_frame[i])]
        frame_model, data, sight, area_sites = (
            layout.model, layout.data, layout.sight, layout.area_sites
        )
        has_sight = all(s >= 0 for s in sight)
        data.qpos[:] = qpos
        mujoco.mj_forward(frame_model, data)
        for b, entity in bodies.items():
            fb = layout.bodies[b]
            rec.log(entity, rr.Transform3D(translation=data.xpos[fb],
                                           mat3x3=data.xmat[fb].reshape(3, 3)))
        if has_sight:
            eye, rear, front = (data.site_xpos[s] for s in sight)
            direction = (front - rear) / np.linalg.norm(front - rear)
            strip = np.array([eye, rear, front, front + SIGHT_LINE_EXTENSION_M * direction])
            rec.log("world/sight_line", rr.LineStrips3D([strip], colors=[SIGHT_RGBA],
                                                        radii=[SIGHT_LINE_RADIUS_M]))
        if contact_areas and area_sites:
            rec.log("world/contact_areas", rr.LineStrips3D(
                _area_outlines(frame_model, data, area_sites), colors=[AREA_RGBA],
                radii=[AREA_LINE_RADIUS_M]))
        for name, a in arrow_data.items():
            rec.log(f"world/arrows/{name}", rr.Arrows3D(origins=[a[i, 0]], vectors=[a[i, 1]],
                                                        colors=[ARROW_RGBA]))
    rec.flush()
    rec.disconnect()
    return path
