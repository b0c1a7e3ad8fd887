"""A rifle of the M4/M16 class: geometry, mass, sight line and its attachment to the hands.

Rifle frame: origin on the bore axis above the pistol grip (at the trigger), x along the bore
toward the muzzle, z up toward the sights, y to the rifle's left. The stock length is the length
of pull (butt plate to trigger), adjustable on the M4's collapsible stock (seed sec. 6.11.2);
changing it moves the butt and the stock's mass and nothing else.

Published figures used (TM 9-1005-319-10, operator's manual for the M16A2/M4 family):
M4 carbine overall length 0.838 m with the stock extended, 0.757 m collapsed, mass 3.4 kg with a
loaded 30-round magazine, sight radius 0.368 m, sight height above the bore 0.066 m (carrying
handle iron sights), length of pull 0.33 m extended; M16A2: 1.006 m, 3.99 kg loaded, sight radius
0.500 m, length of pull 0.35 m.

Attachment types (seed table 6.8): 1, the right hand holds the pistol grip (aiming, kneeling,
aim while prone); 2, the right hand holds the narrow part of the stock (going prone, aim while
prone); 3, the left hand holds the barrel at the handguard (aim while prone).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from predyn.envs.human.anthropometry import Inertia, combine

RifleModel = Literal["m4", "m16"]
AttachmentType = Literal[1, 2, 3]
ATTACHMENT_TYPES: tuple[int, ...] = (1, 2, 3)
STOCK_LENGTH_RANGE_M = (0.25, 0.40)


class InvalidRifle(ValueError):
    """A rifle parameter is wrong; the message names it and what is allowed."""


class RifleSpec(NamedTuple):
    """Dimensions (m) and part masses (kg) of one rifle model, in the rifle frame."""

    muzzle_x: float
    """Muzzle ahead of the trigger."""
    rear_sight_x: float
    """Rear sight aperture ahead of the trigger."""
    sight_radius: float
    """Rear sight to front sight."""
    sight_height: float
    """Sight line above the bore axis."""
    handguard: tuple[float, float]
    """Handguard from, to (x)."""
    default_stock_length: float
    """Length of pull with the stock as issued."""
    barrel_mass: float
    receiver_mass: float
    handguard_mass: float
    magazine_mass: float
    stock_mass: float


RIFLES: dict[str, RifleSpec] = {
    "m4": RifleSpec(0.508, -0.02, 0.368, 0.066, (0.07, 0.30), 0.33, 0.90, 1.20, 0.35, 0.48, 0.47),
    "m16": RifleSpec(0.656, -0.02, 0.500, 0.066, (0.07, 0.40), 0.35, 1.15, 1.20, 0.45, 0.48, 0.71),
}

GRIP_OFFSET = np.array([-0.025, 0.0, -0.055])
"""Centre of the pistol grip (where the fist closes) in the rifle frame, m."""
BARREL_PALM_ROLL_DEG = 45.0
"""Attachment type 3: the left palm's roll from straight up toward the rifle's right, deg. The
seed shows this hold only in a photograph; lying prone with the left elbow down, a palm
straight up puts the wrist at the ends of its ranges, and the prone aiming posture settles
near 55 deg while the aiming rows of table 5.4 want the palm at most 60 deg from up."""
STOCK_WRIST_FRACTION = 0.35
"""The narrow part of the stock, as a share of the stock length behind the trigger."""


@dataclass(frozen=True)
class Rifle:
    """The rifle an avatar carries and how it is held."""

    model: RifleModel = "m4"
    """``m4`` (carbine) or ``m16`` (rifle)."""
    stock_length_m: float | None = None
    """Length of pull, m; ``None`` takes the model's default."""
    attachment: AttachmentType = 1
    """Attachment type of seed table 6.8: 1 pistol grip, 2 stock, 3 barrel."""

    def __post_init__(self) -> None:
        if self.model not in RIFLES:
            raise InvalidRifle(f"model: {self.model!r} is not allowed; use one of {list(RIFLES)}")
        if self.attachment not in ATTACHMENT_TYPES:
            raise InvalidRifle(
                f"attachment: {self.attachment!r} is not allowed; use one of {ATTACHMENT_TYPES} "
                "(seed table 6.8: 1 pistol grip, 2 stock, 3 barrel)"
            )
        lo, hi = STOCK_LENGTH_RANGE_M
        if self.stock_length_m is not None and not lo <= self.stock_length_m <= hi:
            raise InvalidRifle(f"stock_length_m: {self.stock_length_m} m is outside {lo}..{hi} m")

    @property
    def spec(self) -> RifleSpec:
        """The model's published dimensions."""
        return RIFLES[self.model]

    @property
    def stock_length(self) -> float:
        """Length of pull in use, m."""
        return (
            self.spec.default_stock_length if self.stock_length_m is None else self.stock_length_m
        )

    def points(self) -> dict[str, NDArray[np.float64]]:
        """Named points in the rifle frame (m): butt, grip, sights, muzzle, holds."""
        s = self.spec
        return {
            "butt": np.array([-self.stock_length, 0.0, -0.02]),
            "stock_wrist": np.array([-STOCK_WRIST_FRACTION * self.stock_length, 0.0, -0.02]),
            "pistol_grip": GRIP_OFFSET.copy(),
            "handguard": np.array([0.5 * sum(s.handguard), 0.0, 0.0]),
            "rear_sight": np.array([s.rear_sight_x, 0.0, s.sight_height]),
            "front_sight": np.array([s.rear_sight_x + s.sight_radius, 0.0, s.sight_height]),
            "muzzle": np.array([s.muzzle_x, 0.0, 0.0]),
        }

    def inertia(self) -> Inertia:
        """Mass, centre of mass and inertia of the rifle in its frame, from its parts."""
        s = self.spec
        parts = [
            _rod_x(s.barrel_mass, 0.0, s.muzzle_x, 0.012),
            _box(s.receiver_mass, (-0.06, 0.0, 0.02), (0.24, 0.04, 0.10)),
            _rod_x(s.handguard_mass, *s.handguard, 0.03),
            _box(s.magazine_mass, (0.06, 0.0, -0.12), (0.07, 0.025, 0.18)),
            _rod_x(s.stock_mass, -self.stock_length, -0.06, 0.035),
        ]
        return combine(parts)

    def hold_frame(self) -> tuple[str, str, NDArray[np.float64], NDArray[np.float64]]:
        """How the rifle is held: (side, rifle point, rotation hand-from-rifle, offset).

        The held point of the rifle sits at the hand's grasp site; the rotation maps rifle-frame
        vectors into the hand frame (hand frame at q = 0: z up the forearm, x toward the thumb,
        palm facing the midline). Type 1: bore along the fingers' direction (-z), sights toward
        the thumb (+x). Type 2: bore toward the thumb, sights away from the palm. Type 3: the
        left hand under the barrel (table 6.9, "left hand under the barrel"), bore along the
        fingers (-z), the palm up and rolled :data:`BARREL_PALM_ROLL_DEG` toward the rifle's
        right: the hand grips the handguard from below and to the left, its forearm running
        back under the rifle, as when it supports the aimed rifle lying prone.
        """
        if self.attachment == 1:
            x_r, z_r, side, point = (0, 0, -1), (1, 0, 0), "right", "pistol_grip"
        elif self.attachment == 2:
            x_r, z_r, side, point = (1, 0, 0), (0, -1, 0), "right", "stock_wrist"
        else:
            roll = np.radians(BARREL_PALM_ROLL_DEG)  # the left palm faces -y of the hand
            x_r, z_r, side = (0, 0, -1), (np.sin(roll), -np.cos(roll), 0), "left"
            point = "handguard"
        x, z = np.asarray(x_r, float), np.asarray(z_r, float)
        rot = np.column_stack([x, np.cross(z, x), z])  # (3, 3) hand <- rifle
        return side, point, rot, self.points()[point]


def _rod_x(mass: float, x0: float, x1: float, radius: float) -> Inertia:
    """A solid cylinder along x from ``x0`` to ``x1``."""
    length = x1 - x0
    lon = 0.5 * mass * radius**2
    trans = mass * (3 * radius**2 + length**2) / 12.0
    return Inertia(mass, np.array([0.5 * (x0 + x1), 0.0, 0.0]), np.diag([lon, trans, trans]))


def _box(
    mass: float, center: tuple[float, float, float], size: tuple[float, float, float]
) -> Inertia:
    """A solid box of full side lengths ``size``."""
    a, b, c = size
    diag = mass / 12.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])
    return Inertia(mass, np.asarray(center, float), np.diag(diag))
