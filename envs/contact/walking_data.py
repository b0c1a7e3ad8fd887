"""The seed's walking double-support data (tables 9.12, 9.13, 9.15 and D.2), project frame.

Seven time grid points of motion stage (a), double support (table 9.11). The numbers are
copied from the seed in its frame (y up, z forward, x lateral-left) and converted on load to
the project frame (z up, x forward, y left): thesis ``(x, y, z)`` -> project ``(z, x, y)``,
for positions, forces and moments alike (a cyclic permutation, so a proper rotation).

Which foot is where: the right foot is the rear one (project x about 0.06 m) and the left foot
the front one (about 0.76 m). Each foot's GRF point (the "midpoint of the foot", table D.2)
sits 5-9 cm above the ZMP's plane; as in the seed's own check (example 9.1, eq. 9.2.1) its
contact rectangle, 0.25 m long and 0.12 m wide (tables 9.13, 9.15), is centred at that point
in a horizontal plane through it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from predyn.envs.contact.area import ContactArea

FOOT_LENGTH_M = 0.25
"""Length of the foot rectangles along the walking direction (tables 9.13, 9.15)."""
FOOT_WIDTH_M = 0.12
"""Width of the foot rectangles, lateral (tables 9.13, 9.15)."""
N_GRID = 7
"""Time grid points of the double-support stage (table 9.11)."""

THESIS_TO_PROJECT = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""``v_project = THESIS_TO_PROJECT @ v_thesis``: thesis (x, y, z) -> project (z, x, y)."""

# Seed frame, rows Fx, Fy, Fz, Mx, My, Mz (or x, y, z); columns time grid #1..#7.
_T912_IGE_HIP = [
    [57.170, 7.519, 4.166, 3.974, 8.718, 19.501, 36.689],
    [-945.564, -316.211, -433.768, -549.115, -661.301, -769.863, -874.757],
    [-263.335, -68.094, -23.271, 21.564, 66.572, 111.818, 157.252],
    [-19.015, 46.082, 71.701, 94.146, 113.224, 128.971, 141.621],
    [6.508, 2.358, -0.601, -2.842, -4.127, -4.403, -3.788],
    [-17.163, -9.104, -25.137, -37.575, -45.898, -50.001, -50.192],
]
_T912_IGE_ZMP = [
    [57.170, 7.519, 4.166, 3.974, 8.718, 19.501, 36.689],
    [-945.564, -316.211, -433.768, -549.115, -661.301, -769.863, -874.757],
    [-263.335, -68.094, -23.271, 21.564, 66.572, 111.818, 157.252],
    [0.000, 0.000, 0.000, 0.000, 0.000, 0.000, 0.000],
    [2.878, -0.698, -2.638, -2.048, -0.999, -0.407, -0.705],
    [0.000, 0.000, 0.000, 0.000, 0.000, 0.000, 0.000],
]
_T913_RIGHT = [
    [-51.134, -4.414, -1.541, -0.971, -1.421, -2.106, -2.763],
    [845.719, 185.623, 160.443, 134.161, 107.752, 83.130, 65.870],
    [235.528, 39.973, 8.608, -5.269, -10.847, -12.074, -11.841],
    [-60.838, -53.237, -70.909, -71.125, -63.179, -51.891, -42.820],
    [-4.272, -5.657, -0.909, 0.775, 1.026, 0.681, 0.231],
    [-7.111, 22.296, 22.445, 20.104, 16.846, 13.439, 10.981],
]
_T913_LEFT = [
    [-6.037, -3.105, -2.625, -3.003, -7.298, -17.395, -33.927],
    [99.846, 130.588, 273.324, 414.954, 553.549, 686.733, 808.886],
    [27.806, 28.121, 14.663, -16.296, -55.725, -99.744, -145.410],
    [62.347, 53.694, 71.155, 71.291, 62.007, 46.495, 26.479],
    [-0.516, 2.513, 2.543, 2.014, 1.884, 2.582, 4.223],
    [14.296, -4.400, -3.673, -1.255, 2.280, 7.170, 13.687],
]
_T915_RIGHT = [
    [-48.148, 30.083, -39.065, 3.309, 12.099, 17.145, 13.130],
    [834.730, 167.981, 122.917, 80.247, 65.779, 76.128, 43.668],
    [362.561, 98.070, 107.724, 101.531, 98.669, 114.192, 65.502],
    [0.403, -0.492, -0.472, -0.300, -5.592, -6.381, -3.526],
    [1.915, 0.111, -20.467, -5.577, -3.810, 2.015, 7.826],
    [5.257, 6.186, 6.128, 4.001, 1.500, 3.358, 1.939],
]
_T915_LEFT = [
    [-9.023, -37.602, 34.899, -7.283, -20.818, -36.645, -49.819],
    [110.834, 148.229, 310.851, 468.869, 595.522, 693.734, 831.089],
    [-99.226, -29.976, -84.453, -123.095, -165.240, -226.010, -222.754],
    [11.416, 14.447, 27.800, 37.757, 31.828, 1.972, -0.811],
    [14.807, 12.055, -19.458, -4.960, -0.512, -4.537, -4.123],
    [3.547, 8.345, 7.163, 6.626, 11.471, 16.779, 20.048],
]
_TD2_ZMP = [
    [0.070, 0.046, 0.065, 0.075, 0.082, 0.089, 0.096],
    [0.000, 0.000, 0.000, 0.000, 0.000, 0.000, 0.000],
    [0.051, 0.335, 0.498, 0.591, 0.653, 0.697, 0.731],
]
_TD2_RIGHT_MID = [
    [-0.075, -0.075, -0.075, -0.075, -0.075, -0.075, -0.074],
    [0.054, 0.054, 0.060, 0.067, 0.074, 0.082, 0.090],
    [-0.006, 0.060, 0.059, 0.059, 0.059, 0.061, 0.065],
]
_TD2_LEFT_MID = [
    [0.078, 0.078, 0.078, 0.078, 0.078, 0.077, 0.077],
    [0.074, 0.073, 0.067, 0.062, 0.056, 0.052, 0.047],
    [0.696, 0.762, 0.762, 0.761, 0.759, 0.757, 0.755],
]


def thesis_to_project(values: np.ndarray) -> np.ndarray:
    """Convert seed-frame vectors (..., 3) or wrenches (..., 6) to the project frame."""
    arr = np.asarray(values, dtype=float)
    if arr.shape[-1] == 3:
        return arr @ THESIS_TO_PROJECT.T
    if arr.shape[-1] == 6:
        return np.concatenate(
            [arr[..., :3] @ THESIS_TO_PROJECT.T, arr[..., 3:] @ THESIS_TO_PROJECT.T], axis=-1
        )
    raise ValueError(f"expected (..., 3) or (..., 6), got {arr.shape}")


def _table(rows: list[list[float]]) -> np.ndarray:
    return thesis_to_project(np.array(rows).T)  # (7, 3 or 6)


@dataclass(frozen=True, eq=False)
class WalkingDoubleSupport:
    """The walking double-support tables in the project frame; arrays are (7, 6) or (7, 3)."""

    ige_hip: np.ndarray
    """Net IGE wrench about the hip point (table 9.12, upper half = table 9.14)."""
    ige_zmp: np.ndarray
    """Net IGE wrench about the ZMP (table 9.12, lower half): horizontal moments are zero."""
    zmp_method_right: np.ndarray
    """ZMP-method GRF on the right (rear) foot about its midpoint (table 9.13)."""
    zmp_method_left: np.ndarray
    """ZMP-method GRF on the left (front) foot about its midpoint (table 9.13)."""
    ncm_right: np.ndarray
    """Seed's NCM re-partitioned GRF, right foot, about its midpoint (tables 9.15, D.2)."""
    ncm_left: np.ndarray
    """Seed's NCM re-partitioned GRF, left foot, about its midpoint (tables 9.15, D.2)."""
    zmp: np.ndarray
    """ZMP location (m) (table D.2)."""
    right_mid: np.ndarray
    """Midpoint of the right foot, its GRF point (m) (table D.2)."""
    left_mid: np.ndarray
    """Midpoint of the left foot, its GRF point (m) (table D.2)."""

    def foot_areas(self, k: int, mu: float = 0.8) -> tuple[ContactArea, ContactArea]:
        """(right, left) foot rectangles at grid point ``k`` (0-based), horizontal, mu."""
        right = ContactArea.rectangle(
            self.right_mid[k], (FOOT_LENGTH_M, FOOT_WIDTH_M), mu=mu, name="right_foot"
        )
        left = ContactArea.rectangle(
            self.left_mid[k], (FOOT_LENGTH_M, FOOT_WIDTH_M), mu=mu, name="left_foot"
        )
        return right, left


def walking_double_support() -> WalkingDoubleSupport:
    """Load the seed's walking double-support data (tables 9.12-9.15, D.2), project frame."""
    return WalkingDoubleSupport(
        ige_hip=_table(_T912_IGE_HIP),
        ige_zmp=_table(_T912_IGE_ZMP),
        zmp_method_right=_table(_T913_RIGHT),
        zmp_method_left=_table(_T913_LEFT),
        ncm_right=_table(_T915_RIGHT),
        ncm_left=_table(_T915_LEFT),
        zmp=_table(_TD2_ZMP),
        right_mid=_table(_TD2_RIGHT_MID),
        left_mid=_table(_TD2_LEFT_MID),
    )
