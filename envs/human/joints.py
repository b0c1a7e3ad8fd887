"""The 49 revolute degrees of freedom of the digital human: axes, limits and strength.

Joint order follows the Santos model of the seed (chapter 2, fig. 2.2): spine (12), neck (5),
right arm (9), left arm (9), right leg (7), left leg (7); a free root comes first, for 55 in all.

Sign conventions (project frame, standing, q = 0 is the anatomical neutral posture with the arms
hanging and the palms facing the thighs). Every angle is positive in the direction its name
says: ``*_flexion`` forward bending of the spine, neck, shoulder, hip and elbow; knee flexion
bends the shank back; ankle dorsiflexion lifts the toes; toe flexion curls the toes down (so the
toes bent up, as when kneeling on the ball of the foot, are negative); lateral bending and axial
rotation of the spine and neck are positive to the left; clavicle elevation lifts the shoulder;
abduction moves a limb away from the body's midline; internal rotation turns a limb's front
toward the midline; pronation turns the palm back; radial deviation tilts the hand toward the
thumb; ankle inversion turns the sole toward the midline.

The seed (table 5.3) uses other signs: its right toe limit of -90 deg is our toe flexion -90 deg;
its left hip fore-and-back of -150 deg is our left hip flexion of +150 deg; its right knee
bending of 160 deg is our right knee flexion 160 deg.

Normal ranges of motion: American Academy of Orthopaedic Surgeons, "Joint motion: method of
measuring and recording" (1965), as tabulated by Greene and Heckman, "The clinical measurement of
joint motion" (AAOS, 1994). Thoracolumbar and cervical totals are divided evenly over the model's
spine and neck joints. Passive (expanded) limits: seed table 5.3, applied to both sides.

Torque limits: representative peak isometric joint torques of young adult men, rounded, from
Anderson, Madigan and Nussbaum, J. Biomech. 40:3105 (2007) for the hip, knee and ankle; Kumar,
Dufresne and Van Schoor, Spine 20:160 (1995) for the trunk; and NASA-STD-3000 vol. I, sec. 4.9.3
(strength) for the neck and upper limb. They are stated for the reference man (78 kg, 1.75 m) and
scaled by ``(mass / 78 kg) ** (2/3) * (stature / 1.75 m)`` (muscle cross-section times moment
arm), and for women by the regional ratios of Laubach, Aviat. Space Environ. Med. 47:534 (1976):
upper limb 0.56, lower limb 0.72, trunk and neck 0.64.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

Side = Literal["right", "left"]
Region = Literal["trunk", "upper_limb", "lower_limb"]

REFERENCE_MASS_KG = 78.0
"""Body mass of the man the torque limits are stated for, kg."""
REFERENCE_STATURE_M = 1.75
"""Stature of the man the torque limits are stated for, m."""
FEMALE_STRENGTH_RATIO: dict[Region, float] = {"trunk": 0.64, "upper_limb": 0.56, "lower_limb": 0.72}
"""Women's strength as a share of men's, by body region (Laubach 1976)."""


class JointSpec(NamedTuple):
    """One revolute degree of freedom, in the units a user reads (degrees, N m)."""

    name: str
    """``<side>_<joint>_<motion>`` or ``<joint>_<motion>``, e.g. ``right_knee_flexion``."""
    body: str
    """The body the joint moves (its child)."""
    axis: tuple[float, float, float]
    """Rotation axis in the body frame; a positive angle is the motion the name says."""
    range_deg: tuple[float, float]
    """Normal range of motion (AAOS)."""
    passive_range_deg: tuple[float, float]
    """Passive (expanded) range, seed table 5.3; the normal range where the seed is silent."""
    torque_nm: tuple[float, float]
    """Strength of the reference man in the negative and positive directions (lower, upper)."""
    region: Region
    """Body region, for the women's strength ratio."""


def _mirror_axis(axis: tuple[float, float, float]) -> tuple[float, float, float]:
    """A rotation axis reflected through the sagittal plane (an axial vector: ``-M a``)."""
    x, y, z = axis
    return (-x, y, -z)


# name, body, axis (right side), range, passive range (None: same), torque (neg, pos), region
_Row = tuple[
    str,
    str,
    tuple[float, float, float],
    tuple[float, float],
    tuple[float, float] | None,
    tuple[float, float],
    Region,
]

_SPINE: list[_Row] = []
for _level, _body in (
    ("lumbar", "abdomen_lower"),
    ("thoracolumbar", "abdomen_upper"),
    ("lower_thoracic", "thorax_lower"),
    ("upper_thoracic", "thorax_upper"),
):
    # AAOS thoracolumbar: flexion 80, extension 25, lateral bending 35, rotation 45; over 4 joints.
    _SPINE += [
        (f"{_level}_flexion", _body, (0, 1, 0), (-6.25, 20.0), None, (-200.0, 150.0), "trunk"),
        (
            f"{_level}_lateral_bending",
            _body,
            (-1, 0, 0),
            (-8.75, 8.75),
            None,
            (-150.0, 150.0),
            "trunk",
        ),
        (
            f"{_level}_axial_rotation",
            _body,
            (0, 0, 1),
            (-11.25, 11.25),
            None,
            (-80.0, 80.0),
            "trunk",
        ),
    ]

# AAOS cervical: flexion 45, extension 45, lateral bending 45, rotation 60.
_NECK: list[_Row] = [
    ("lower_neck_flexion", "neck", (0, 1, 0), (-22.5, 22.5), None, (-45.0, 30.0), "trunk"),
    ("lower_neck_lateral_bending", "neck", (-1, 0, 0), (-45.0, 45.0), None, (-35.0, 35.0), "trunk"),
    ("lower_neck_axial_rotation", "neck", (0, 0, 1), (-30.0, 30.0), None, (-20.0, 20.0), "trunk"),
    ("upper_neck_flexion", "head", (0, 1, 0), (-22.5, 22.5), None, (-45.0, 30.0), "trunk"),
    ("upper_neck_axial_rotation", "head", (0, 0, 1), (-30.0, 30.0), None, (-20.0, 20.0), "trunk"),
]

_ARM: list[_Row] = [
    (
        "clavicle_elevation",
        "clavicle",
        (-1, 0, 0),
        (-10.0, 40.0),
        None,
        (-60.0, 80.0),
        "upper_limb",
    ),
    (
        "clavicle_protraction",
        "clavicle",
        (0, 0, 1),
        (-25.0, 15.0),
        None,
        (-60.0, 60.0),
        "upper_limb",
    ),
    (
        "shoulder_flexion",
        "upper_arm",
        (0, -1, 0),
        (-60.0, 180.0),
        None,
        (-100.0, 90.0),
        "upper_limb",
    ),
    (
        "shoulder_abduction",
        "upper_arm",
        (-1, 0, 0),
        (-30.0, 180.0),
        None,
        (-100.0, 80.0),
        "upper_limb",
    ),
    (
        "shoulder_internal_rotation",
        "upper_arm",
        (0, 0, 1),
        (-90.0, 70.0),
        None,
        (-45.0, 60.0),
        "upper_limb",
    ),
    ("elbow_flexion", "forearm", (0, -1, 0), (0.0, 150.0), None, (-60.0, 75.0), "upper_limb"),
    ("forearm_pronation", "forearm", (0, 0, 1), (-80.0, 80.0), None, (-12.0, 10.0), "upper_limb"),
    ("wrist_flexion", "hand", (1, 0, 0), (-70.0, 80.0), None, (-10.0, 15.0), "upper_limb"),
    (
        "wrist_radial_deviation",
        "hand",
        (0, -1, 0),
        (-30.0, 20.0),
        None,
        (-12.0, 12.0),
        "upper_limb",
    ),
]

_LEG: list[_Row] = [
    (
        "hip_flexion",
        "thigh",
        (0, -1, 0),
        (-30.0, 120.0),
        (-30.0, 150.0),
        (-250.0, 170.0),
        "lower_limb",
    ),
    ("hip_abduction", "thigh", (-1, 0, 0), (-30.0, 45.0), None, (-120.0, 130.0), "lower_limb"),
    ("hip_internal_rotation", "thigh", (0, 0, 1), (-45.0, 45.0), None, (-70.0, 60.0), "lower_limb"),
    ("knee_flexion", "shank", (0, 1, 0), (0.0, 135.0), (0.0, 160.0), (-250.0, 130.0), "lower_limb"),
    ("ankle_dorsiflexion", "foot", (0, -1, 0), (-50.0, 20.0), None, (-170.0, 50.0), "lower_limb"),
    ("ankle_inversion", "foot", (1, 0, 0), (-15.0, 35.0), None, (-30.0, 40.0), "lower_limb"),
    ("toe_flexion", "toes", (0, 1, 0), (-70.0, 45.0), (-90.0, 45.0), (-20.0, 30.0), "lower_limb"),
]


def _make(row: _Row, side: Side | None) -> JointSpec:
    name, body, axis, rng, passive, torque, region = row
    if side is not None:
        name, body = f"{side}_{name}", f"{side}_{body}"
        if side == "left":
            axis = _mirror_axis(axis)
    axis_f = (float(axis[0]), float(axis[1]), float(axis[2]))
    return JointSpec(name, body, axis_f, rng, passive or rng, torque, region)


JOINTS: tuple[JointSpec, ...] = tuple(
    [_make(r, None) for r in _SPINE + _NECK]
    + [_make(r, "right") for r in _ARM]
    + [_make(r, "left") for r in _ARM]
    + [_make(r, "right") for r in _LEG]
    + [_make(r, "left") for r in _LEG]
)
"""All revolute joints, in the model's generalised-coordinate order (after the free root)."""

JOINT_NAMES: tuple[str, ...] = tuple(j.name for j in JOINTS)
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}


def joint(name: str) -> JointSpec:
    """Look a joint up by name, with an error that lists the names allowed."""
    try:
        return JOINTS[JOINT_INDEX[name]]
    except KeyError:
        raise KeyError(f"unknown joint {name!r}; joints are: {', '.join(JOINT_NAMES)}") from None


def strength_scale(mass_kg: float, stature_m: float) -> float:
    """Scale of the torque limits for a person of the given mass and stature."""
    return (mass_kg / REFERENCE_MASS_KG) ** (2.0 / 3.0) * (stature_m / REFERENCE_STATURE_M)


def torque_limits(mass_kg: float, stature_m: float, sex: str) -> NDArray[np.float64]:
    """Torque limits (N m) of every joint, ``(49, 2)`` as (lower, upper)."""
    scale = strength_scale(mass_kg, stature_m)
    out = np.empty((len(JOINTS), 2))
    for i, j in enumerate(JOINTS):
        ratio = FEMALE_STRENGTH_RATIO[j.region] if sex == "female" else 1.0
        out[i] = np.asarray(j.torque_nm) * scale * ratio
    return out
