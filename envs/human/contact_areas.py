"""Contact areas on the body and the named contact points of seed tables 4.1-4.3, as data.

A body contact area is a rectangle in a plane fixed to a body: its centre, ``e1`` (the
direction of its length) and ``e3`` (the normal pointing from the environment into the body),
all in the body frame; ``e2 = e3 x e1``. Sizes follow the seed where it gives them and scale
with stature otherwise: foot soles 0.25 x 0.11 m for Santos (heel-to-ball plus toes, with heel,
middle and toe sub-areas), knees, elbows and hips 0.1 x 0.1, thighs 0.2 x 0.1, palms
0.19 x 0.09 (hand length 0.108 H and hand breadth 0.05 H, Drillis and Contini 1966), rifle
butt 0.05 x 0.05.

The seed names points of the feet, knees, elbows, wrists, hips and the rifle butt (tables 4.1-
4.3, "Outer" being the right side of the right foot and the left side of the left foot); they
exist as sites of the model, named in snake case (``RightToeOuter`` is ``right_toe_outer``).
"""

from __future__ import annotations

import math
import re
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from predyn.envs.human.rifle import Rifle
from predyn.envs.human.skeleton import BodyPlan

RIFLE_BODY = "rifle"
GROUND_SITES = (
    "right_heel_outer",
    "right_heel_inner",
    "left_heel_outer",
    "left_heel_inner",
    "right_toe_outer",
    "right_toe_inner",
    "left_toe_outer",
    "left_toe_inner",
    "right_knee",
    "left_knee",
    "right_elbow",
    "left_elbow",
    "right_grasp",
    "left_grasp",
    "rifle_muzzle",
    "rifle_butt",
    "head_top",
    "right_hip",
    "left_hip",
    "right_shoulder_pocket",
    "left_shoulder_pocket",
)
"""Sites kept at or above the ground at every node of a predicted motion (and in the IK
postures)."""
KNEE_AREA_OFFSET = (0.05, 0.0, -0.05)
"""Centre of a knee's contact area from the knee joint centre, m for a 1.75 m stature, in the
shank's frame: on the front of the shin (the tibial tuberosity), the shank's collision capsule
starting there (:mod:`~predyn.envs.human.mjcf`)."""
ROUNDED_CONTACT_CONE_DEG = 35.0
"""How far from vertical the normal of a rounded contact area (knee, elbow, hip, rifle butt)
may tilt while it is on the ground."""


def level_heading(r00: float, r01: float, r10: float, r11: float) -> tuple[float, float]:
    """Unit heading ``(cos, sin)`` of a site on level ground, from its world rotation ``R``.

    It is the heading of the site's twist about the vertical, the rotation about the vertical
    closest to ``R``: angle ``atan2(R10 - R01, R00 + R11)``; ``(R00 + R11, R10 - R01)`` has
    length ``1 + R22``, so it is defined unless the site's normal points straight down (then
    +x). A rounded contact area on
    flat ground takes this heading and world up as its frame, however the body part is tilted:
    the ground's friction cone and the support rectangle are level. For a site lying flat it
    is the site's own first axis. Plain floats: the environments call it at every step.
    """
    x, y = r00 + r11, r10 - r01
    norm = math.sqrt(x * x + y * y)
    return (x / norm, y / norm) if norm > 1e-9 else (1.0, 0.0)


def level_axis(rotation: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`level_heading` of a world rotation as a unit vector."""
    c, s = level_heading(rotation[0, 0], rotation[0, 1], rotation[1, 0], rotation[1, 1])
    return np.array([c, s, 0.0])


class BodyContactArea(NamedTuple):
    """A rectangular contact area fixed to a body, in the body frame."""

    name: str
    body: str
    center: NDArray[np.float64]  # (3,)
    e1: NDArray[np.float64]  # (3,) length direction
    e3: NDArray[np.float64]  # (3,) normal, from the environment into the body
    size: tuple[float, float]  # (length along e1, width along e2), m

    @property
    def e2(self) -> NDArray[np.float64]:
        """Width direction, ``e3 x e1``."""
        return np.cross(self.e3, self.e1)

    def vertices(self) -> NDArray[np.float64]:
        """Corners in the body frame, counter-clockwise about ``e3``: ``(4, 3)``."""
        a, b = 0.5 * self.size[0] * self.e1, 0.5 * self.size[1] * self.e2
        return np.array(
            [self.center - a - b, self.center + a - b, self.center + a + b, self.center - a + b]
        )


SEED_POINT_NAMES = (
    "LeftMiddle",
    "RightMiddle",
    "LeftToe",
    "RightToe",
    "LeftToeOuter",
    "RightToeOuter",
    "LeftToeInner",
    "RightToeInner",
    "LeftHeelOuter",
    "RightHeelOuter",
    "LeftHeelInner",
    "RightHeelInner",
    "LeftMiddleOuter",
    "RightMiddleOuter",
    "LeftMiddleInner",
    "RightMiddleInner",
    "LeftKnee",
    "RightKnee",
    "LeftWrist",
    "RightWrist",
    "LeftElbow",
    "RightElbow",
    "LeftHip",
    "RightHip",
    "GunButt",
)
"""Every point named in seed tables 4.1-4.3 (GRF points and ZMP hull points)."""


def seed_point_site(seed_name: str) -> str:
    """Site name of a point named in seed tables 4.1-4.3, e.g. ``RightToeOuter``."""
    if seed_name not in SEED_POINT_NAMES:
        raise KeyError(
            f"{seed_name!r} is not a point of seed tables 4.1-4.3; "
            f"known: {', '.join(SEED_POINT_NAMES)}"
        )
    if seed_name == "GunButt":
        return "rifle_butt"
    return re.sub(r"(?<!^)(?=[A-Z])", "_", seed_name).lower()


def _local(plan: BodyPlan, body: str, world: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray(world, float) - plan.world_position(body)


def body_contact_areas(plan: BodyPlan, rifle: Rifle) -> list[BodyContactArea]:
    """All contact areas of the avatar and its rifle, in their bodies' frames."""
    lm, L = plan.landmarks, plan.segment_lengths
    k = float(lm["VERT"][2]) / 1.75  # stature over Santos's: scales the non-foot areas
    x, y, z = np.eye(3)
    areas: list[BodyContactArea] = []
    breadth = L["foot_breadth"]
    for side, sign in (("right", -1.0), ("left", 1.0)):
        heel, mtp, ttip = lm[f"{side}_HEEL"], lm[f"{side}_MTP"], lm[f"{side}_TTIP"]
        sole_len = mtp[0] - heel[0]
        heel_len = sole_len / 3.0
        sole_z = heel[2]
        foot = f"{side}_foot"
        on_sole = np.array([0.0, heel[1], sole_z])
        areas += [
            BodyContactArea(
                f"{side}_sole",
                foot,
                _local(plan, foot, on_sole + x * (heel[0] + 0.5 * sole_len)),
                x,
                z,
                (sole_len, breadth),
            ),
            BodyContactArea(
                f"{side}_heel",
                foot,
                _local(plan, foot, on_sole + x * (heel[0] + 0.5 * heel_len)),
                x,
                z,
                (heel_len, breadth),
            ),
            BodyContactArea(
                f"{side}_middle",
                foot,
                _local(
                    plan, foot, on_sole + x * (heel[0] + heel_len + 0.5 * (sole_len - heel_len))
                ),
                x,
                z,
                (sole_len - heel_len, breadth),
            ),
            BodyContactArea(
                f"{side}_toe",
                f"{side}_toes",
                _local(plan, f"{side}_toes", on_sole + x * 0.5 * (mtp[0] + ttip[0])),
                x,
                z,
                (ttip[0] - mtp[0], breadth),
            ),
        ]
        kjc = lm[f"{side}_KJC"]
        areas.append(
            BodyContactArea(
                f"{side}_knee",
                f"{side}_shank",
                _local(plan, f"{side}_shank", kjc + k * np.array(KNEE_AREA_OFFSET)),
                z,
                -x,
                (0.1 * k, 0.1 * k),
            )
        )
        ejc = lm[f"{side}_EJC"]
        areas.append(
            BodyContactArea(
                f"{side}_elbow",
                f"{side}_forearm",
                _local(plan, f"{side}_forearm", ejc + np.array([-0.035 * k, 0.0, -0.03 * k])),
                z,
                x,
                (0.1 * k, 0.1 * k),
            )
        )
        wjc = lm[f"{side}_WJC"]
        hand_len = 0.108 * 1.75 * k
        areas.append(
            BodyContactArea(
                f"{side}_palm",
                f"{side}_hand",
                _local(
                    plan, f"{side}_hand", wjc + np.array([0.0, -sign * 0.02 * k, -0.5 * hand_len])
                ),
                z,
                sign * y,
                (hand_len, 0.05 * 1.75 * k),
            )
        )
        hjc = lm[f"{side}_HJC"]
        areas.append(
            BodyContactArea(
                f"{side}_hip",
                "pelvis",
                _local(plan, "pelvis", hjc + np.array([0.10 * k, sign * 0.03 * k, 0.04 * k])),
                z,
                -x,
                (0.1 * k, 0.1 * k),
            )
        )
        areas.append(
            BodyContactArea(
                f"{side}_thigh",
                f"{side}_thigh",
                _local(plan, f"{side}_thigh", hjc + np.array([0.075 * k, 0.0, -0.5 * L["thigh"]])),
                z,
                -x,
                (0.2 * k, 0.1 * k),
            )
        )
    butt = rifle.points()["butt"]
    areas.append(BodyContactArea("rifle_butt", RIFLE_BODY, butt, z, x, (0.05, 0.05)))
    return areas


def seed_point_positions(
    plan: BodyPlan, areas: list[BodyContactArea]
) -> dict[str, tuple[str, NDArray[np.float64]]]:
    """Body and body-frame position of every seed point, by site name."""
    by_name = {a.name: a for a in areas}
    out: dict[str, tuple[str, NDArray[np.float64]]] = {}
    for side, sign in (("right", -1.0), ("left", 1.0)):
        sole, heel, toe = by_name[f"{side}_sole"], by_name[f"{side}_heel"], by_name[f"{side}_toe"]
        outer = sign * 0.5 * sole.size[1] * np.array([0.0, 1.0, 0.0])
        back = -0.5 * heel.size[0] * heel.e1
        front = 0.5 * toe.size[0] * toe.e1
        sole_front = 0.5 * sole.size[0] * sole.e1
        out[f"{side}_middle"] = (sole.body, sole.center)
        out[f"{side}_toe"] = (toe.body, toe.center)
        out[f"{side}_heel_outer"] = (heel.body, heel.center + back + outer)
        out[f"{side}_heel_inner"] = (heel.body, heel.center + back - outer)
        out[f"{side}_middle_outer"] = (sole.body, sole.center + sole_front + outer)
        out[f"{side}_middle_inner"] = (sole.body, sole.center + sole_front - outer)
        out[f"{side}_toe_outer"] = (toe.body, toe.center + front + outer)
        out[f"{side}_toe_inner"] = (toe.body, toe.center + front - outer)
        for part in ("knee", "elbow", "hip"):
            area = by_name[f"{side}_{part}"]
            out[f"{side}_{part}"] = (area.body, area.center)
        out[f"{side}_wrist"] = (f"{side}_hand", np.array([0.0, 0.0, 0.0]))
    butt = by_name["rifle_butt"]
    out["rifle_butt"] = (butt.body, butt.center)
    return out
