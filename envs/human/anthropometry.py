"""Segment inertial parameters from de Leva (1996), scaled by stature and body mass.

Source: P. de Leva, "Adjustments to Zatsiorsky-Seluyanov's segment inertia parameters",
Journal of Biomechanics 29(9):1223-1230, 1996, table 4 (young adult males and females). For each
segment the table gives its length between two landmarks, its mass as a share of body mass, the
position of its centre of mass along the segment (share of the length from the proximal, or for
the head from the cranial, landmark) and its radii of gyration about the sagittal (front-back),
transverse (left-right) and longitudinal axes, as shares of the length.

Scaling: lengths scale with stature over the table's reference stature, masses with body mass,
radii of gyration with length (geometric similarity), so a segment's moment of inertia is
``mass * (radius_share * length) ** 2``.

Axes of a segment in the project frame (standing, anatomical position): x forward (the sagittal
axis), y left (the transverse axis), z up (the longitudinal axis). For the foot, which lies along
x, the longitudinal radius is about x and the sagittal radius about z.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

Sex = Literal["male", "female"]
SEXES: tuple[Sex, ...] = ("male", "female")


class DeLevaSegment(NamedTuple):
    """One row of de Leva (1996) table 4."""

    length_mm: float
    """Length between the segment's two landmarks in the reference subject, mm."""
    mass_share: float
    """Segment mass as a share of body mass."""
    com_share: float
    """Centre of mass along the segment, share of the length from the first landmark."""
    radius_sagittal: float
    """Radius of gyration about the sagittal (front-back) axis, share of the length."""
    radius_transverse: float
    """Radius of gyration about the transverse (left-right) axis, share of the length."""
    radius_longitudinal: float
    """Radius of gyration about the longitudinal axis, share of the length."""


# de Leva (1996) table 4. Landmarks: head VERT->CERV (CoM from the vertex); upper trunk CERV->XYPH;
# middle trunk XYPH->OMPH; lower trunk OMPH->MIDH; upper arm SJC->EJC; forearm EJC->WJC;
# hand WJC->MET3; thigh HJC->KJC; shank KJC->LMAL; foot HEEL->TTIP.
DE_LEVA_1996: dict[Sex, dict[str, DeLevaSegment]] = {
    "male": {
        "head": DeLevaSegment(242.9, 0.0694, 0.5976, 0.362, 0.376, 0.312),
        "upper_trunk": DeLevaSegment(242.1, 0.1596, 0.5066, 0.505, 0.320, 0.465),
        "middle_trunk": DeLevaSegment(215.5, 0.1633, 0.4502, 0.482, 0.383, 0.468),
        "lower_trunk": DeLevaSegment(145.7, 0.1117, 0.6115, 0.615, 0.551, 0.587),
        "upper_arm": DeLevaSegment(281.7, 0.0271, 0.5772, 0.285, 0.269, 0.158),
        "forearm": DeLevaSegment(268.9, 0.0162, 0.4574, 0.276, 0.265, 0.121),
        "hand": DeLevaSegment(86.2, 0.0061, 0.7900, 0.628, 0.513, 0.401),
        "thigh": DeLevaSegment(422.2, 0.1416, 0.4095, 0.329, 0.329, 0.149),
        "shank": DeLevaSegment(434.0, 0.0433, 0.4459, 0.255, 0.249, 0.103),
        "foot": DeLevaSegment(258.1, 0.0137, 0.4415, 0.257, 0.245, 0.124),
    },
    "female": {
        "head": DeLevaSegment(243.7, 0.0668, 0.5894, 0.330, 0.359, 0.318),
        "upper_trunk": DeLevaSegment(228.0, 0.1545, 0.5050, 0.466, 0.314, 0.449),
        "middle_trunk": DeLevaSegment(205.3, 0.1465, 0.4512, 0.433, 0.354, 0.415),
        "lower_trunk": DeLevaSegment(181.5, 0.1247, 0.4920, 0.433, 0.402, 0.444),
        "upper_arm": DeLevaSegment(275.1, 0.0255, 0.5754, 0.278, 0.260, 0.148),
        "forearm": DeLevaSegment(264.3, 0.0138, 0.4559, 0.261, 0.257, 0.094),
        "hand": DeLevaSegment(78.0, 0.0056, 0.7474, 0.531, 0.454, 0.335),
        "thigh": DeLevaSegment(368.5, 0.1478, 0.3612, 0.369, 0.364, 0.162),
        "shank": DeLevaSegment(432.3, 0.0481, 0.4416, 0.271, 0.267, 0.093),
        "foot": DeLevaSegment(228.3, 0.0129, 0.4014, 0.299, 0.279, 0.139),
    },
}
"""de Leva (1996) table 4, by sex and segment."""

DE_LEVA_REFERENCE_STATURE_MM: dict[Sex, float] = {"male": 1741.0, "female": 1735.0}
"""Mean stature of de Leva's reference subjects, mm."""

BILATERAL_SEGMENTS = ("upper_arm", "forearm", "hand", "thigh", "shank", "foot")
"""Segments that occur once per side."""

TRUNK_PARTS = ("upper_trunk", "middle_trunk", "lower_trunk")
"""The trunk's three parts in de Leva's table; together they are the whole trunk."""


@dataclass(frozen=True)
class Inertia:
    """Mass, centre of mass and rotational inertia of a rigid part, in one stated frame.

    ``com`` is the centre of mass in that frame (m); ``inertia`` is the 3x3 inertia tensor about
    the centre of mass, in that frame's axes (kg m^2).
    """

    mass: float
    com: NDArray[np.float64]  # (3,)
    inertia: NDArray[np.float64]  # (3, 3)

    def translated(self, offset: NDArray[np.float64]) -> Inertia:
        """The same part with its frame origin moved so that ``com`` becomes ``com + offset``."""
        return Inertia(self.mass, self.com + offset, self.inertia)

    def check(self, name: str) -> None:
        """Raise if the tensor is not symmetric positive definite or breaks the triangle rule."""
        eig = np.linalg.eigvalsh(self.inertia)
        if self.mass <= 0 or eig[0] <= 0:
            raise ValueError(f"{name}: mass {self.mass:.4g} kg or inertia {eig} not positive")
        if eig[0] + eig[1] < eig[2] * (1 - 1e-9):
            raise ValueError(f"{name}: principal inertias {eig} violate the triangle inequality")


def _skew_square(d: NDArray[np.float64]) -> NDArray[np.float64]:
    """Parallel-axis matrix ``|d|^2 I - d d^T`` for an offset ``d``."""
    return np.dot(d, d) * np.eye(3) - np.outer(d, d)


def combine(parts: list[Inertia]) -> Inertia:
    """Inertia of rigidly joined parts, all given in one frame (parallel-axis theorem)."""
    mass = sum(p.mass for p in parts)
    com = sum(p.mass * p.com for p in parts) / mass
    inertia = sum(p.inertia + p.mass * _skew_square(p.com - com) for p in parts)
    return Inertia(float(mass), np.asarray(com, dtype=float), np.asarray(inertia, dtype=float))


def remove_part(whole: Inertia, part: Inertia) -> Inertia:
    """The remainder of ``whole`` once ``part`` is taken out, so that ``combine`` restores it.

    Used to divide one table segment among several bodies of the model (two spine segments for
    one trunk part, the toes out of the foot, the neck out of the head) without changing the
    segment's mass, centre of mass or inertia.
    """
    mass = whole.mass - part.mass
    if mass <= 0:
        raise ValueError("the part is heavier than the whole")
    com = (whole.mass * whole.com - part.mass * part.com) / mass
    inertia = (
        whole.inertia
        - part.inertia
        - part.mass * _skew_square(part.com - whole.com)
        - mass * _skew_square(com - whole.com)
    )
    return Inertia(float(mass), com, inertia)


SPLIT_SPREAD_SHARE = 0.125
"""Distance of each half's centre of mass from the segment's, share of the segment length."""


def split_along(
    whole: Inertia,
    direction: NDArray[np.float64],
    length: float,
    spread_share: float = SPLIT_SPREAD_SHARE,
) -> tuple[Inertia, Inertia]:
    """Divide a segment into two halves of equal mass, one below and one above its centre.

    The halves' centres of mass sit ``spread_share * length`` either side of the segment's
    along ``direction``; the inertia left after the parallel-axis terms is shared equally, so
    the halves combine back to ``whole`` exactly. A uniform rod would put them a quarter of the
    length apart; de Leva's short, wide trunk parts leave too little transverse inertia for
    that, so the default spread is half of it, which keeps each half a physical rigid body.
    """
    offset = spread_share * length * np.asarray(direction, dtype=float)
    half = 0.5 * whole.mass
    own = whole.inertia - 2.0 * half * _skew_square(offset)
    return (
        Inertia(half, whole.com - offset, 0.5 * own),
        Inertia(half, whole.com + offset, 0.5 * own),
    )


def segment_inertia(
    row: DeLevaSegment,
    *,
    body_mass_kg: float,
    length_m: float,
    axis: Literal["x", "z"] = "z",
) -> NDArray[np.float64]:
    """Principal inertia tensor (kg m^2) of a table segment of the given mass and length.

    ``axis`` is the project axis along which the segment lies: ``z`` for the standing body's
    segments, ``x`` for the foot.
    """
    mass = row.mass_share * body_mass_kg
    sag, trans, lon = (mass * (r * length_m) ** 2 for r in row[3:6])
    if axis == "z":
        return np.diag([sag, trans, lon])
    return np.diag([lon, trans, sag])


def stature_scale(sex: Sex, stature_m: float) -> float:
    """Length scale from de Leva's reference subject to a person of the given stature."""
    return stature_m * 1000.0 / DE_LEVA_REFERENCE_STATURE_MM[sex]


def total_mass_share(sex: Sex) -> float:
    """Sum of the table's mass shares over the whole body (1 up to the table's rounding)."""
    table = DE_LEVA_1996[sex]
    single = table["head"].mass_share + sum(table[p].mass_share for p in TRUNK_PARTS)
    return single + 2 * sum(table[s].mass_share for s in BILATERAL_SEGMENTS)
