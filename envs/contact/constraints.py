"""The linear constraint set shared by re-partitioning, margins and feasibility (sec. 9.3, 10.6.2).

Variables are the scaled local contact wrenches of all areas,
``x_i = (F1, F2, F3, M1 / L, M2 / L, M3 / L) / F_s`` (local frame, about the area centre), with
``F_s`` a force scale and ``L`` a length scale of the area set. In these units:

* balance (6 rows): ``sum_i [R_i F_i; R_i M_i + (c_i - ref) x R_i F_i] = -ige`` (about ``ref``),
  force rows divided by ``F_s`` and moment rows by ``F_s L``;
* area rows: ``G_i diag(1, 1, 1, L, L, L) x_i >= 0`` (NCM eq. 7.7.16, friction pyramid for
  eq. 7.8.1, torsion eq. 7.8.8; see :attr:`ContactArea.constraint_matrix`), each row
  normalised to unit length. The area rows depend only on the shapes, not on the poses.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from predyn.envs.contact.area import ContactArea


def length_scale(centers: np.ndarray, ref: np.ndarray) -> float:
    """``L`` (m): the largest centre distance from ``ref``, at least 0.1 m."""
    return max(0.1, float(np.max(np.linalg.norm(centers - ref, axis=1))))


def variable_scale(n_areas: int, length: float) -> np.ndarray:
    """Multipliers turning scaled variables into local wrenches (per unit ``F_s``), (6n,)."""
    return np.tile([1.0, 1.0, 1.0, length, length, length], n_areas)


def area_rows(areas: Sequence[ContactArea], length: float) -> np.ndarray:
    """Block-diagonal area constraint rows in scaled variables, (k, 6n); ``rows @ x >= 0``."""
    blocks = []
    for area in areas:
        g = np.asarray(area.constraint_matrix) * np.array([1.0, 1.0, 1.0, length, length, length])
        blocks.append(g / np.linalg.norm(g, axis=1, keepdims=True))
    out = np.zeros((sum(len(b) for b in blocks), 6 * len(areas)))
    row = 0
    for i, g in enumerate(blocks):
        out[row : row + len(g), 6 * i : 6 * i + 6] = g
        row += len(g)
    return out


def fill_balance(
    out: np.ndarray, areas: Sequence[ContactArea], ref: np.ndarray, length: float
) -> None:
    """Write the scaled balance rows (6, 6n) for the areas' current poses into ``out``."""
    for i, area in enumerate(areas):
        rot = area.rotation
        arm = (area.center - ref) / length
        cols = slice(6 * i, 6 * i + 6)
        block = out[:, cols]
        block[:3, :3] = rot
        block[:3, 3:] = 0.0
        block[3:, :3] = np.cross(arm[:, None], rot, axis=0)  # [arm]x R
        block[3:, 3:] = rot


def balance_rows(areas: Sequence[ContactArea], ref: np.ndarray, length: float) -> np.ndarray:
    """Scaled balance rows for the areas' current poses, (6, 6n)."""
    out = np.zeros((6, 6 * len(areas)))
    fill_balance(out, areas, ref, length)
    return out


def scaled_rhs(
    ige_wrench: np.ndarray, about: np.ndarray, ref: np.ndarray, force: float, length: float
) -> np.ndarray:
    """Right-hand side ``-ige`` of the balance rows (IGE moved to ``ref``), scaled, (6,).

    ``M_ref = M + (about - ref) x F``; forces over ``force``, moments over ``force * length``.
    Written component by component (any 6- and 3-sequences): it runs on every environment step.
    """
    fx, fy, fz, mx, my, mz = ige_wrench
    ax, ay, az = about
    rx, ry, rz = ref
    dx, dy, dz = ax - rx, ay - ry, az - rz
    k_force = -1.0 / force
    k_moment = k_force / length
    return np.array(
        [
            fx * k_force,
            fy * k_force,
            fz * k_force,
            (mx + dy * fz - dz * fy) * k_moment,
            (my + dz * fx - dx * fz) * k_moment,
            (mz + dx * fy - dy * fx) * k_moment,
        ]
    )


def to_world_wrenches(
    areas: Sequence[ContactArea], x: np.ndarray, force: float, length: float
) -> np.ndarray:
    """Scaled variables (6n,) -> world wrenches ``[F; M]`` about each centre, (n, 6)."""
    local = (np.asarray(x)[: 6 * len(areas)] * variable_scale(len(areas), length)).reshape(-1, 6)
    return np.array([a.to_world(w) for a, w in zip(areas, local * force, strict=True)])
