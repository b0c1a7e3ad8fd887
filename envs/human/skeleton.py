"""The body tree of the digital human, dimensioned and weighed for one avatar.

Geometry in the standing anatomical posture (q = 0), project frame (x forward, y left, z up),
with every body frame parallel to the world frame at q = 0 and its origin at its joint.

- Segment lengths and inertias: de Leva (1996), see :mod:`anthropometry`. The vertical chain
  (head, three trunk parts, thigh, shank) plus the ankle height slightly exceeds the stature in
  de Leva's tables (his segments are measured between landmarks that are not all on one
  vertical); the chain is scaled by one factor so that the vertex is at the stature. The factor
  is reported as :attr:`BodyPlan.vertical_scale` and is within 3% of 1.
- Dimensions that de Leva does not give, as shares of stature ``H`` (Drillis and Contini,
  "Body segment parameters", NYU report 1166-03, 1966, and its figure of proportions): ankle
  height 0.039 H; shoulder joint centres 0.105 H either side of the midline; sternoclavicular
  joints 0.82 H high, 0.012 H either side and 0.03 H ahead of the spine; shoulder joint centre
  0.79 H high; hip joint centres 0.048 H either side; eyes 0.065 H below the vertex, 0.045 H
  ahead of the head's axis and 0.018 H either side; foot breadth 0.42 of the foot length.
- Where the model has more bodies than de Leva has segments, a segment is divided so that the
  parts together keep its mass, centre of mass and inertia exactly (:func:`remove_part`): each
  of the middle and upper trunk into a lower and an upper half, the head into neck and head, the
  foot into rearfoot and toes, and a clavicle taken out of the upper thorax.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from predyn.envs.human.anthropometry import (
    DE_LEVA_1996,
    DeLevaSegment,
    Inertia,
    combine,
    remove_part,
    segment_inertia,
    split_along,
    stature_scale,
    total_mass_share,
)
from predyn.envs.human.avatar import Avatar
from predyn.envs.human.joints import JOINTS, JointSpec

ANKLE_HEIGHT_SHARE = 0.039
SHOULDER_HALF_WIDTH_SHARE = 0.105
SHOULDER_HEIGHT_SHARE = 0.79
STERNOCLAVICULAR_HEIGHT_SHARE = 0.82
STERNOCLAVICULAR_HALF_WIDTH_SHARE = 0.012
STERNOCLAVICULAR_FORWARD_SHARE = 0.03
HIP_HALF_WIDTH_SHARE = 0.048
EYE_BELOW_VERTEX_SHARE = 0.065
EYE_FORWARD_SHARE = 0.045
EYE_HALF_WIDTH_SHARE = 0.018
FOOT_BREADTH_SHARE = 0.42
HEEL_BEHIND_ANKLE_SHARE = 0.22
"""Heel behind the ankle joint, share of foot length (heel to toe tip)."""
MTP_FROM_HEEL_SHARE = 0.72
"""Metatarsophalangeal joints from the heel, share of foot length."""
MTP_HEIGHT_SHARE = 0.3
"""Toe joint above the sole, share of the ankle height."""
NECK_SHARE = 0.3
"""The neck's share of de Leva's head segment (cervicale to vertex), by length."""
NECK_MASS_SHARE = 0.2
"""The neck's share of de Leva's head segment, by mass."""
TOE_MASS_SHARE = 0.15
"""The toes' share of the foot's mass."""
CLAVICLE_MASS_SHARE = 0.005
"""Each clavicle and scapula as a share of body mass, taken out of the upper thorax."""


@dataclass
class SiteSpec:
    """A named point (and frame) on a body."""

    name: str
    pos: NDArray[np.float64]  # (3,) in the body frame
    rot: NDArray[np.float64] | None = None  # (3, 3) body <- site; None: aligned with the body


@dataclass
class GeomSpec:
    """A collision and display shape: MuJoCo geom type, size and placement in the body frame."""

    name: str
    kind: str  # "capsule", "sphere", "box", "ellipsoid"
    size: tuple[float, ...]
    pos: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    fromto: tuple[float, ...] | None = None
    rgba: tuple[float, float, float, float] = (0.82, 0.68, 0.56, 1.0)


@dataclass
class BodySpec:
    """One rigid body of the tree."""

    name: str
    parent: str | None
    pos: NDArray[np.float64]  # (3,) origin in the parent frame
    inertia: Inertia  # in this body's frame
    joints: list[JointSpec] = field(default_factory=list)
    geoms: list[GeomSpec] = field(default_factory=list)
    sites: list[SiteSpec] = field(default_factory=list)
    segment: str = ""
    """de Leva segment (or segment part) the body's mass comes from."""


@dataclass
class BodyPlan:
    """All bodies of one avatar, with the landmarks that dimension them."""

    bodies: dict[str, BodySpec]
    landmarks: dict[str, NDArray[np.float64]]  # world positions at q = 0, m
    segment_lengths: dict[str, float]  # m, after scaling
    vertical_scale: float
    """Factor on de Leva's vertical chain that puts the vertex at the stature."""

    def world_position(self, body: str) -> NDArray[np.float64]:
        """Position of a body frame's origin in the world at q = 0."""
        pos = np.zeros(3)
        name: str | None = body
        while name is not None:
            pos += self.bodies[name].pos
            name = self.bodies[name].parent
        return pos


def _axial(
    row: DeLevaSegment,
    mass_kg: float,
    length: float,
    start: NDArray[np.float64],
    direction: NDArray[np.float64],
    axis: str = "z",
    com_share: float | None = None,
) -> Inertia:
    """A table segment lying from ``start`` along ``direction``, in a frame with origin 0."""
    share = row.com_share if com_share is None else com_share
    inertia = segment_inertia(row, body_mass_kg=mass_kg, length_m=length, axis=axis)  # type: ignore[arg-type]
    return Inertia(row.mass_share * mass_kg, start + share * length * direction, inertia)


def _part_of(
    whole: Inertia, mass: float, com: NDArray[np.float64], radii: NDArray[np.float64]
) -> Inertia:
    """A part of ``whole`` with given mass, centre and principal radii of gyration (m)."""
    return Inertia(mass, com, np.diag(mass * radii**2))


def build_body_plan(avatar: Avatar) -> BodyPlan:
    """Dimension and weigh the body tree for ``avatar`` (armor and backpack included)."""
    sex, h, m_body = avatar.sex, avatar.stature_m, avatar.mass_kg
    table = DE_LEVA_1996[sex]
    # Normalise so segment masses add up to the body mass exactly (the table is rounded).
    m = m_body / total_mass_share(sex)
    s = stature_scale(sex, h)
    length = {k: r.length_mm * 1e-3 * s for k, r in table.items()}
    vertical = ("head", "upper_trunk", "middle_trunk", "lower_trunk", "thigh", "shank")
    ankle_h = ANKLE_HEIGHT_SHARE * h
    k_vert = (h - ankle_h) / sum(length[k] for k in vertical)
    for k in vertical:
        length[k] *= k_vert

    up = np.array([0.0, 0.0, 1.0])
    down = -up
    z_midh = ankle_h + length["shank"] + length["thigh"]
    z_omph = z_midh + length["lower_trunk"]
    z_xyph = z_omph + length["middle_trunk"]
    z_cerv = z_xyph + length["upper_trunk"]
    lm: dict[str, NDArray[np.float64]] = {
        "MIDH": np.array([0, 0, z_midh]),
        "OMPH": np.array([0, 0, z_omph]),
        "XYPH": np.array([0, 0, z_xyph]),
        "CERV": np.array([0, 0, z_cerv]),
        "VERT": np.array([0, 0, z_cerv + length["head"]]),
    }
    bodies: dict[str, BodySpec] = {}
    joints_by_body: dict[str, list[JointSpec]] = {}
    for j in JOINTS:
        joints_by_body.setdefault(j.body, []).append(j)

    def add(
        name: str,
        parent: str | None,
        world_origin: NDArray[np.float64],
        inertia_world: Inertia,
        segment: str,
    ) -> BodySpec:
        parent_origin = lm[f"body:{parent}"] if parent else np.zeros(3)
        lm[f"body:{name}"] = world_origin
        body = BodySpec(
            name,
            parent,
            world_origin - parent_origin,
            inertia_world.translated(-world_origin),
            joints_by_body.get(name, []),
            segment=segment,
        )
        bodies[name] = body
        return body

    # Trunk: lower trunk is the pelvis; middle and upper trunk each in two halves.
    lower = _axial(table["lower_trunk"], m, length["lower_trunk"], lm["OMPH"], down)
    add("pelvis", None, lm["MIDH"], lower, "lower_trunk")
    for seg, base, lo_name, hi_name in (
        ("middle_trunk", lm["OMPH"], "abdomen_lower", "abdomen_upper"),
        ("upper_trunk", lm["XYPH"], "thorax_lower", "thorax_upper"),
    ):
        row, seg_len = table[seg], length[seg]
        whole = _axial(row, m, seg_len, base, up)
        lower_half, upper_half = split_along(whole, up, seg_len)
        half_len = 0.5 * seg_len
        parent = "pelvis" if seg == "middle_trunk" else "abdomen_upper"
        add(lo_name, parent, base, lower_half, f"{seg} (lower half)")
        mid = base + up * half_len
        lm[f"{seg}_mid"] = mid
        add(hi_name, lo_name, mid, upper_half, f"{seg} (upper half)")

    # Head and neck.
    head_row, head_len = table["head"], length["head"]
    head_whole = _axial(head_row, m, head_len, lm["CERV"], up, com_share=1.0 - head_row.com_share)
    neck_len = NECK_SHARE * head_len
    neck_part = _part_of(
        head_whole,
        NECK_MASS_SHARE * head_whole.mass,
        lm["CERV"] + up * 0.5 * neck_len,
        np.array([0.05, 0.05, 0.03]) * h / 1.75,
    )
    head_part = remove_part(head_whole, neck_part)
    add("neck", "thorax_upper", lm["CERV"], neck_part, "head (neck part)")
    lm["C1"] = lm["CERV"] + up * neck_len
    add("head", "neck", lm["C1"], head_part, "head (head part)")

    # Clavicles out of the upper thorax; arms.
    thorax_upper = bodies["thorax_upper"]
    arm_len = length["upper_arm"]
    for side, sign in (("right", -1.0), ("left", 1.0)):
        sc = np.array(
            [
                STERNOCLAVICULAR_FORWARD_SHARE * h,
                sign * STERNOCLAVICULAR_HALF_WIDTH_SHARE * h,
                STERNOCLAVICULAR_HEIGHT_SHARE * h,
            ]
        )
        sjc = np.array([0.0, sign * SHOULDER_HALF_WIDTH_SHARE * h, SHOULDER_HEIGHT_SHARE * h])
        clav_end = np.array([0.0, sjc[1], sc[2]])  # acromioclavicular, above the joint centre
        clav_mass = CLAVICLE_MASS_SHARE * m_body
        clav_len = float(np.linalg.norm(clav_end - sc))
        clav = Inertia(
            clav_mass,
            0.5 * (sc + clav_end),
            np.diag(clav_mass * clav_len**2 * np.array([1 / 12, 0.01, 1 / 12])),
        )
        tu_world = thorax_upper.inertia.translated(lm["body:thorax_upper"])
        thorax_upper.inertia = remove_part(tu_world, clav).translated(-lm["body:thorax_upper"])
        add(f"{side}_clavicle", "thorax_upper", sc, clav, "clavicle and scapula (from upper trunk)")
        lm[f"{side}_SJC"] = sjc
        lm[f"{side}_EJC"] = sjc + down * arm_len
        lm[f"{side}_WJC"] = lm[f"{side}_EJC"] + down * length["forearm"]
        add(
            f"{side}_upper_arm",
            f"{side}_clavicle",
            sjc,
            _axial(table["upper_arm"], m, arm_len, sjc, down),
            "upper_arm",
        )
        add(
            f"{side}_forearm",
            f"{side}_upper_arm",
            lm[f"{side}_EJC"],
            _axial(table["forearm"], m, length["forearm"], lm[f"{side}_EJC"], down),
            "forearm",
        )
        add(
            f"{side}_hand",
            f"{side}_forearm",
            lm[f"{side}_WJC"],
            _axial(table["hand"], m, length["hand"], lm[f"{side}_WJC"], down),
            "hand",
        )

    # Legs.
    foot_len = length["foot"]
    for side, sign in (("right", -1.0), ("left", 1.0)):
        hjc = lm["MIDH"] + np.array([0.0, sign * HIP_HALF_WIDTH_SHARE * h, 0.0])
        kjc = hjc + down * length["thigh"]
        ajc = kjc + down * length["shank"]
        lm[f"{side}_HJC"], lm[f"{side}_KJC"], lm[f"{side}_AJC"] = hjc, kjc, ajc
        add(
            f"{side}_thigh",
            "pelvis",
            hjc,
            _axial(table["thigh"], m, length["thigh"], hjc, down),
            "thigh",
        )
        add(
            f"{side}_shank",
            f"{side}_thigh",
            kjc,
            _axial(table["shank"], m, length["shank"], kjc, down),
            "shank",
        )
        heel = ajc + np.array([-HEEL_BEHIND_ANKLE_SHARE * foot_len, 0.0, -ankle_h])
        fwd = np.array([1.0, 0.0, 0.0])
        foot_whole = _axial(table["foot"], m, foot_len, heel + up * 0.4 * ankle_h, fwd, axis="x")
        mtp = heel + fwd * MTP_FROM_HEEL_SHARE * foot_len + up * MTP_HEIGHT_SHARE * ankle_h
        toe_len = (1.0 - MTP_FROM_HEEL_SHARE) * foot_len
        toes = _part_of(
            foot_whole,
            TOE_MASS_SHARE * foot_whole.mass,
            mtp + fwd * 0.4 * toe_len + down * 0.3 * MTP_HEIGHT_SHARE * ankle_h,
            np.array([0.1, 0.25, 0.25]) * toe_len,
        )
        lm[f"{side}_HEEL"], lm[f"{side}_MTP"] = heel, mtp
        lm[f"{side}_TTIP"] = heel + fwd * foot_len
        add(f"{side}_foot", f"{side}_shank", ajc, remove_part(foot_whole, toes), "foot (rearfoot)")
        add(f"{side}_toes", f"{side}_foot", mtp, toes, "foot (toes)")

    _apply_equipment(bodies, avatar, lm)
    for body in bodies.values():
        body.inertia.check(body.name)
    lengths = dict(length)
    lengths["ankle_height"] = ankle_h
    lengths["foot_breadth"] = FOOT_BREADTH_SHARE * foot_len
    landmarks = {k: v for k, v in lm.items() if not k.startswith("body:")}
    return BodyPlan(bodies, landmarks, lengths, k_vert)


def _apply_equipment(
    bodies: dict[str, BodySpec], avatar: Avatar, lm: dict[str, NDArray[np.float64]]
) -> None:
    """Add armor and backpack masses to the bodies that carry them."""
    for piece in avatar.armor_pieces():
        for body_name, added in piece.added_mass_kg.items():
            if body_name not in bodies:
                raise ValueError(f"armor {piece.name!r} adds mass to unknown body {body_name!r}")
            body = bodies[body_name]
            extra = Inertia(added, body.inertia.com.copy(), np.eye(3) * added * 1e-3)
            body.inertia = combine([body.inertia, extra])
    if avatar.backpack_kg > 0:
        body = bodies["thorax_upper"]
        size = np.array([0.2, 0.32, 0.5]) * avatar.stature_m / 1.75  # depth, width, height, m
        centre = np.array([-0.20 * avatar.stature_m / 1.75, 0.0, 0.0])
        mass = avatar.backpack_kg
        a, b, c = size
        pack = Inertia(
            mass,
            centre,
            np.diag(mass / 12 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])),
        )
        body.inertia = combine([body.inertia, pack])
