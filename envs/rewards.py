"""Reward terms as pure functions of feature dictionaries and arrays (no simulator state).

Imitation terms are ``exp(-k * err**2)`` with ``err`` the root-sum-square error of one feature
between the simulation and the reference (dm_control ``reference_pose/rewards.py``, DeepMimic).
Feature dictionaries use these keys (project frame, SI units):

- ``joint_angles`` (49,) rad and ``root_quat`` (4,) ``(w, x, y, z)``;
- ``joint_velocities`` (49,) rad/s;
- ``end_effectors`` (n, 3) m, world frame;
- ``com`` (3,) m, world frame.

The other terms: joint discomfort (seed eq. 5.11.1), dynamic effort (the integrand of the
seed's dynamic effort objective, sec. 5.11), the aim error of the sight line (sec. 5.9-5.10),
the share of required contacts made and the stability margins normalised by body weight
(sec. 10.6.2).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Features = Mapping[str, FloatArray]


def exp_kernel(error: float, k: float) -> float:
    """``exp(-k * error**2)``: 1 for a perfect match, falling off with the error."""
    return math.exp(-k * error * error)


def quaternion_angle(q_a: FloatArray, q_b: FloatArray) -> float:
    """Rotation angle between two unit quaternions ``(w, x, y, z)``, rad in ``[0, pi]``."""
    dot = abs(float(np.dot(q_a, q_b)))
    return 2.0 * math.acos(min(dot, 1.0))


def pose_reward(sim: Features, ref: Features, k: float) -> float:
    """Joint angles and root orientation: ``err^2 = |q - q_ref|^2 + angle(root, root_ref)^2``."""
    diff = sim["joint_angles"] - ref["joint_angles"]
    angle = quaternion_angle(sim["root_quat"], ref["root_quat"])
    return exp_kernel(math.sqrt(float(diff @ diff) + angle * angle), k)


def velocity_reward(sim: Features, ref: Features, k: float) -> float:
    """Joint velocities: ``err^2 = |qd - qd_ref|^2``."""
    diff = sim["joint_velocities"] - ref["joint_velocities"]
    return exp_kernel(math.sqrt(float(diff @ diff)), k)


def end_effector_reward(sim: Features, ref: Features, k: float) -> float:
    """End-effector positions: ``err^2 = sum_i |p_i - p_i_ref|^2``."""
    diff = np.asarray(sim["end_effectors"] - ref["end_effectors"]).ravel()
    return exp_kernel(math.sqrt(float(diff @ diff)), k)


def com_reward(sim: Features, ref: Features, k: float) -> float:
    """Centre of mass: ``err = |c - c_ref|``."""
    diff = sim["com"] - ref["com"]
    return exp_kernel(math.sqrt(float(diff @ diff)), k)


def joint_discomfort(q: FloatArray, lower: FloatArray, upper: FloatArray, k: int = 5) -> float:
    """Joint discomfort, eq. 5.11.1 (integrand, ``scale = 1``).

    ``sum_i ((4 q_i - 2 (u_i + l_i)) / (u_i - l_i))^(2k)``: 0 at mid-range, 1 a quarter of the
    range from the middle, ``2^(2k)`` at a limit.
    """
    x = (4.0 * q - 2.0 * (upper + lower)) / (upper - lower)
    return float(np.sum(x ** (2 * k)))


def dynamic_effort(tau: FloatArray) -> float:
    """Sum of squared joint torques, ``sum_i tau_i^2`` (N^2 m^2), the integrand of sec. 5.11."""
    return float(tau @ tau)


def aim_error(
    eye: FloatArray, rear_sight: FloatArray, front_sight: FloatArray, target: FloatArray
) -> float:
    """Angle between the sight line and the line from the eye to the target, rad.

    The sight line runs from the rear to the front sight; a perfect aim also has the eye on
    it, so the error is the larger of the angles the eye-to-target line makes with the sight
    line and with the eye-to-front-sight line (both 0 only when eye, sights and target are in
    line, sec. 5.9).
    """
    ex, ey, ez = np.asarray(eye, dtype=float).tolist()
    rx, ry, rz = np.asarray(rear_sight, dtype=float).tolist()
    fx, fy, fz = np.asarray(front_sight, dtype=float).tolist()
    tx, ty, tz = np.asarray(target, dtype=float).tolist()
    sight = _unit((fx - rx, fy - ry, fz - rz))
    to_target = _unit((tx - ex, ty - ey, tz - ez))
    to_front = _unit((fx - ex, fy - ey, fz - ez))
    return max(_angle(sight, to_target), _angle(to_front, to_target))


def sight_error(rear_sight: FloatArray, front_sight: FloatArray, target: FloatArray) -> float:
    """Angle between the sight line and the line from the rear sight to the target, rad.

    The figure ``predyn eval`` reports: the rifle's pointing alone, without the eye of
    :func:`aim_error`.
    """
    rx, ry, rz = np.asarray(rear_sight, dtype=float).tolist()
    fx, fy, fz = np.asarray(front_sight, dtype=float).tolist()
    tx, ty, tz = np.asarray(target, dtype=float).tolist()
    return _angle(_unit((fx - rx, fy - ry, fz - rz)), _unit((tx - rx, ty - ry, tz - rz)))


def contact_share(scheduled: Sequence[bool], touching: Sequence[bool]) -> float:
    """Share of the areas the schedule puts on the ground that are touching it (1 if none)."""
    wanted = np.asarray(scheduled, dtype=bool)
    down = np.asarray(touching, dtype=bool)
    if wanted.shape != down.shape:
        raise ValueError(f"scheduled and touching differ in length: {wanted.shape}, {down.shape}")
    n = int(np.count_nonzero(wanted))
    return 1.0 if n == 0 else int(np.count_nonzero(wanted & down)) / n


def normalised_margins(
    margins: FloatArray, body_weight_n: float, length_m: float, clip: float = 1.0
) -> tuple[float, float]:
    """Smallest tipping and smallest slipping margin, normalised, clipped to ``[-clip, clip]``.

    ``margins`` are the ten of sec. 10.6.2 in the order ``mx+ mx- my+ my- fx+ fx- fy+ fy- mz+
    mz-`` (N, N m). Forces are divided by the body weight and moments by the body weight times
    ``length_m`` (the stature), so both are dimensionless: a tipping margin of 0.05 is the
    moment of the body weight over 5 % of the stature. ``inf`` (unbounded) clips to ``clip``;
    ``nan`` (no feasible value at all) to ``-clip``.
    """
    moment = 1.0 / (body_weight_n * length_m)
    force = 1.0 / body_weight_n
    factors = (moment, moment, moment, moment, force, force, force, force, moment, moment)
    values = [
        -clip if math.isnan(v) else min(max(v * f, -clip), clip)
        for v, f in zip(np.asarray(margins, dtype=float).tolist(), factors, strict=True)
    ]
    return min(values[:4]), min(values[4:])


def _unit(v: tuple[float, float, float]) -> tuple[float, float, float]:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return (v[0] / n, v[1] / n, v[2] / n) if n > 1e-12 else (0.0, 0.0, 0.0)


def _angle(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    cx = a[1] * b[2] - a[2] * b[1]
    cy = a[2] * b[0] - a[0] * b[2]
    cz = a[0] * b[1] - a[1] * b[0]
    dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    return math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), dot)
