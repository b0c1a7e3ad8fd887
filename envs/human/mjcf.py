"""Write the MJCF of an avatar and its rifle: the one model source for MuJoCo and Pinocchio.

Bodies carry explicit ``<inertial>`` elements (from :mod:`skeleton`), so neither simulator
derives mass from the display and collision shapes. Joint ranges are the avatar's chosen limit
set (normal or passive, narrowed by armor); torque limits are written both as the joints'
``actuatorfrcrange`` and as one motor per joint whose control is the joint torque in N m.
Angles are in radians (``<compiler angle="radian">``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
from numpy.typing import NDArray

from predyn.envs.human.anthropometry import Inertia
from predyn.envs.human.avatar import Avatar
from predyn.envs.human.contact_areas import (
    KNEE_AREA_OFFSET,
    RIFLE_BODY,
    BodyContactArea,
    body_contact_areas,
    seed_point_positions,
)
from predyn.envs.human.joints import JOINTS, torque_limits
from predyn.envs.human.rifle import Rifle
from predyn.envs.human.skeleton import BodyPlan, BodySpec, build_body_plan

SKIN = "0.82 0.68 0.56 1"
CLOTH = "0.36 0.42 0.30 1"
RIFLE_RGBA = "0.15 0.15 0.15 1"
AREA_RGBA = "0.9 0.3 0.2 0.5"
GROUND_FRICTION = "0.8 0.02 0.001"
TIMESTEP_S = 0.002


def _fmt(values: NDArray[np.float64] | tuple[float, ...] | list[float]) -> str:
    return " ".join(f"{float(v):.12g}" for v in values)


def _quat(rot: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit quaternion (w, x, y, z) of a rotation matrix."""
    m = rot
    w = np.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = np.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2
    y = np.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2
    z = np.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2
    x = np.copysign(x, m[2, 1] - m[1, 2])
    y = np.copysign(y, m[0, 2] - m[2, 0])
    z = np.copysign(z, m[1, 0] - m[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def joint_ranges_deg(avatar: Avatar) -> NDArray[np.float64]:
    """(lower, upper) range of every joint in degrees for this avatar: ``(49, 2)``."""
    out = np.array(
        [j.passive_range_deg if avatar.joint_limits == "passive" else j.range_deg for j in JOINTS],
        dtype=float,
    )
    index = {j.name: i for i, j in enumerate(JOINTS)}
    for piece in avatar.armor_pieces():
        for name, (lo, hi) in piece.joint_range_deg.items():
            i = index[name]
            if lo is not None:
                out[i, 0] = max(out[i, 0], lo)
            if hi is not None:
                out[i, 1] = min(out[i, 1], hi)
            if out[i, 0] >= out[i, 1]:
                raise ValueError(f"armor {piece.name!r} leaves {name} no range of motion")
    return out


def _inertial(parent: ET.Element, inertia: Inertia) -> None:
    """An ``<inertial>`` element: mass, centre of mass and full inertia tensor."""
    i = inertia.inertia
    ET.SubElement(
        parent,
        "inertial",
        pos=_fmt(inertia.com),
        mass=f"{inertia.mass:.12g}",
        fullinertia=_fmt([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]]),
    )


def _shapes(el: ET.Element, body: BodySpec, plan: BodyPlan, k: float) -> None:
    """Display and collision shapes of one body (its mass comes from ``<inertial>``)."""
    name, lm, L = body.name, plan.landmarks, plan.segment_lengths
    origin = plan.world_position(name)
    side = name.split("_")[0] if name.split("_")[0] in ("right", "left") else ""
    part = name[len(side) + 1 :] if side else name

    def geom(kind: str, rgba: str = CLOTH, **attrs: str) -> None:
        ET.SubElement(
            el,
            "geom",
            {"name": f"{name}_{kind}_{len(el.findall('geom'))}", "type": kind, "rgba": rgba}
            | attrs,
        )

    def between(a: NDArray[np.float64], b: NDArray[np.float64]) -> str:
        return _fmt(np.concatenate([a - origin, b - origin]))

    if part == "pelvis":
        geom("ellipsoid", size=_fmt(np.array([0.10, 0.16, 0.10]) * k), pos=_fmt([0, 0, 0.04 * k]))
    elif part in ("abdomen_lower", "abdomen_upper", "thorax_lower", "thorax_upper"):
        piece = 0.5 * (L["middle_trunk"] if "abdomen" in part else L["upper_trunk"])
        width = {
            "abdomen_lower": 0.15,
            "abdomen_upper": 0.14,
            "thorax_lower": 0.15,
            "thorax_upper": 0.17,
        }[part]
        geom(
            "ellipsoid",
            size=_fmt([0.10 * k, width * k, 0.8 * piece]),
            pos=_fmt([0, 0, 0.5 * piece]),
        )
    elif part == "neck":
        geom("capsule", SKIN, size=f"{0.05 * k:.6g}", fromto=between(lm["CERV"], lm["C1"]))
    elif part == "head":
        centre = 0.5 * (lm["C1"] + lm["VERT"]) + np.array([0.015 * k, 0, 0])
        geom(
            "ellipsoid",
            SKIN,
            size=_fmt(np.array([0.10, 0.08, 0.115]) * k),
            pos=_fmt(centre - origin),
        )
    elif part == "clavicle":
        ac = np.array([0.0, lm[f"{side}_SJC"][1], origin[2]])
        geom("capsule", CLOTH, size=f"{0.025 * k:.6g}", fromto=between(origin, ac))
    elif part in ("upper_arm", "forearm", "thigh", "shank"):
        radius = {"upper_arm": 0.045, "forearm": 0.035, "thigh": 0.07, "shank": 0.05}[part]
        end = {"upper_arm": "EJC", "forearm": "WJC", "thigh": "KJC", "shank": "AJC"}[part]
        rgba = SKIN if part == "forearm" else CLOTH
        # At the knee the thigh ends one radius above the joint centre and the shank starts at
        # the level of the knee's contact area, which lies on its end sphere: a kneeling knee
        # touches the ground there, where the solver puts it, and not with the thigh.
        top = KNEE_AREA_OFFSET[2] * k if part == "shank" else -0.3 * radius * k
        bottom = radius * k if part == "thigh" else 0.3 * radius * k
        geom(
            "capsule",
            rgba,
            size=f"{radius * k:.6g}",
            fromto=between(
                origin + np.array([0, 0, top]),
                lm[f"{side}_{end}"] + np.array([0, 0, bottom]),
            ),
        )
    elif part == "hand":
        geom(
            "box", SKIN, size=_fmt(np.array([0.045, 0.015, 0.09]) * k), pos=_fmt([0, 0, -0.09 * k])
        )
    elif part == "foot":
        heel, mtp, ah = lm[f"{side}_HEEL"], lm[f"{side}_MTP"], L["ankle_height"]
        half = np.array([0.5 * (mtp[0] - heel[0]), 0.5 * L["foot_breadth"], 0.35 * ah])
        centre = np.array([0.5 * (heel[0] + mtp[0]), heel[1], heel[2] + half[2]])
        geom("box", "0.2 0.2 0.2 1", size=_fmt(half), pos=_fmt(centre - origin))
    elif part == "toes":
        mtp, ttip, ah = lm[f"{side}_MTP"], lm[f"{side}_TTIP"], L["ankle_height"]
        half = np.array(
            [0.5 * (ttip[0] - mtp[0]), 0.5 * L["foot_breadth"], 0.5 * (mtp[2] - ttip[2])]
        )
        centre = np.array([0.5 * (mtp[0] + ttip[0]), mtp[1], ttip[2] + half[2]])
        geom("box", "0.2 0.2 0.2 1", size=_fmt(half), pos=_fmt(centre - origin))


def _site(
    parent: ET.Element,
    name: str,
    pos: NDArray[np.float64],
    rot: NDArray[np.float64] | None = None,
    size: float = 0.01,
    rgba: str = "0.2 0.5 0.9 1",
    kind: str = "sphere",
) -> None:
    """A named point; group 4, hidden in MuJoCo's default view."""
    attrs = {
        "name": name,
        "pos": _fmt(pos),
        "size": _fmt([size] * (3 if kind == "box" else 1)),
        "rgba": rgba,
        "type": kind,
        "group": "4",
    }
    if rot is not None:
        attrs["quat"] = _fmt(_quat(rot))
    ET.SubElement(parent, "site", attrs)


def _area_site(parent: ET.Element, area: BodyContactArea) -> None:
    """A flat box site showing the area, framed ``(e1, e2, e3)``."""
    rot = np.column_stack([area.e1, area.e2, area.e3])
    attrs = {
        "name": f"{area.name}_area",
        "pos": _fmt(area.center),
        "quat": _fmt(_quat(rot)),
        "type": "box",
        "size": _fmt([0.5 * area.size[0], 0.5 * area.size[1], 0.002]),
        "rgba": AREA_RGBA,
        "group": "3",
    }
    ET.SubElement(parent, "site", attrs)


def build_mjcf(avatar: Avatar | None = None, rifle: Rifle | None = None) -> str:
    """The MJCF (XML text) of ``avatar`` holding ``rifle``, standing on a ground plane."""
    avatar = avatar or Avatar()
    rifle = rifle or Rifle()
    plan = build_body_plan(avatar)
    k = avatar.stature_m / 1.75
    areas = body_contact_areas(plan, rifle)
    points = seed_point_positions(plan, areas)
    ranges = np.deg2rad(joint_ranges_deg(avatar))
    torques = torque_limits(avatar.mass_kg, avatar.stature_m, avatar.sex)

    root = ET.Element("mujoco", model=f"predyn_{avatar.name}")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(
        root, "option", timestep=f"{TIMESTEP_S}", gravity="0 0 -9.81", integrator="implicitfast"
    )
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "global", offwidth="1280", offheight="960")
    ET.SubElement(visual, "headlight", ambient="0.35 0.35 0.35", diffuse="0.5 0.5 0.5")
    asset = ET.SubElement(root, "asset")
    ET.SubElement(
        asset,
        "texture",
        name="grid",
        type="2d",
        builtin="checker",
        width="512",
        height="512",
        rgb1="0.78 0.80 0.82",
        rgb2="0.68 0.70 0.72",
    )
    ET.SubElement(asset, "material", name="grid", texture="grid", texrepeat="8 8")
    default = ET.SubElement(root, "default")
    ET.SubElement(
        default, "geom", contype="1", conaffinity="0", condim="3", friction=GROUND_FRICTION
    )
    ET.SubElement(default, "joint", damping="0", armature="0")

    world = ET.SubElement(root, "worldbody")
    ET.SubElement(
        world,
        "light",
        name="sun",
        pos="1 -1 4",
        dir="-0.2 0.2 -1",
        directional="true",
        diffuse="0.6 0.6 0.6",
    )
    ET.SubElement(
        world,
        "geom",
        name="ground",
        type="plane",
        size="0 0 0.05",
        material="grid",
        contype="0",
        conaffinity="1",
        friction=GROUND_FRICTION,
    )
    ET.SubElement(
        world, "camera", name="side", pos="0.2 -3.4 0.95", xyaxes="1 0 0 0 0 1", mode="fixed"
    )
    ET.SubElement(
        world, "camera", name="front_left", pos="2.4 2.2 1.3", mode="targetbody", target="pelvis"
    )

    elements: dict[str, ET.Element] = {}
    torque_by_joint = {j.name: torques[i] for i, j in enumerate(JOINTS)}
    range_by_joint = {j.name: ranges[i] for i, j in enumerate(JOINTS)}
    for body in plan.bodies.values():
        parent_el = world if body.parent is None else elements[body.parent]
        el = ET.SubElement(parent_el, "body", name=body.name, pos=_fmt(body.pos))
        elements[body.name] = el
        if body.parent is None:
            ET.SubElement(el, "freejoint", name="root")
        for j in body.joints:
            ET.SubElement(
                el,
                "joint",
                name=j.name,
                type="hinge",
                axis=_fmt(j.axis),
                range=_fmt(range_by_joint[j.name]),
                actuatorfrcrange=_fmt(torque_by_joint[j.name]),
            )
        _inertial(el, body.inertia)
        _shapes(el, body, plan, k)

    # Sites: eyes, head top, grasp points, shoulder pockets, seed points, contact areas.
    lm = plan.landmarks
    head_origin = plan.world_position("head")
    eye_z = lm["VERT"][2] - 0.065 * avatar.stature_m
    for name, dy in (("cyclopean_eye", 0.0), ("right_eye", -0.018), ("left_eye", 0.018)):
        _site(
            elements["head"],
            name,
            np.array([0.045 * avatar.stature_m, dy * avatar.stature_m, eye_z]) - head_origin,
            size=0.008,
        )
    _site(elements["head"], "head_top", lm["VERT"] - head_origin, size=0.008)
    for side, sign in (("right", -1.0), ("left", 1.0)):
        _site(
            elements[f"{side}_hand"], f"{side}_grasp", np.array([0.0, -sign * 0.02 * k, -0.08 * k])
        )
        knee_top = lm[f"{side}_KJC"] + np.array([0.06 * k, 0.0, 0.02 * k])
        _site(
            elements[f"{side}_thigh"],
            f"{side}_knee_top",
            knee_top - plan.world_position(f"{side}_thigh"),
        )
        sjc = lm[f"{side}_SJC"] - plan.world_position(f"{side}_clavicle")
        _site(
            elements[f"{side}_clavicle"],
            f"{side}_shoulder_pocket",
            sjc + np.array([0.05 * k, -sign * 0.03 * k, 0.0]),
        )
    for site_name, (body_name, pos) in points.items():
        if body_name != RIFLE_BODY:
            _site(elements[body_name], site_name, pos, size=0.006, rgba="0.9 0.6 0.1 1")
    for area in areas:
        if area.body != RIFLE_BODY:
            _area_site(elements[area.body], area)

    _add_rifle(elements, rifle, plan, areas)

    actuators = ET.SubElement(root, "actuator")
    for j in JOINTS:
        ET.SubElement(
            actuators,
            "motor",
            name=j.name,
            joint=j.name,
            gear="1",
            ctrlrange=_fmt(torque_by_joint[j.name]),
        )
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def _add_rifle(
    elements: dict[str, ET.Element], rifle: Rifle, plan: BodyPlan, areas: list[BodyContactArea]
) -> None:
    """Attach the rifle to the holding hand so that its held point sits at the grasp site."""
    side, _, rot, held = rifle.hold_frame()
    k = plan.landmarks["VERT"][2] / 1.75
    sign = -1.0 if side == "right" else 1.0
    grasp = np.array([0.0, -sign * 0.02 * k, -0.08 * k])
    pos = grasp - rot @ held
    el = ET.SubElement(
        elements[f"{side}_hand"], "body", name=RIFLE_BODY, pos=_fmt(pos), quat=_fmt(_quat(rot))
    )
    _inertial(el, rifle.inertia())
    p, s = rifle.points(), rifle.spec

    def geom(name: str, kind: str, size: list[float], **attrs: str) -> None:
        ET.SubElement(
            el,
            "geom",
            {"name": f"rifle_{name}", "type": kind, "size": _fmt(size), "rgba": RIFLE_RGBA} | attrs,
        )

    geom("barrel", "capsule", [0.011], fromto=_fmt([0.0, 0, 0, s.muzzle_x, 0, 0]))
    geom("handguard", "capsule", [0.028], fromto=_fmt([s.handguard[0], 0, 0, s.handguard[1], 0, 0]))
    geom("receiver", "box", [0.12, 0.02, 0.045], pos=_fmt([-0.06, 0, 0.015]))
    geom("carry_handle", "box", [0.07, 0.01, 0.015], pos=_fmt([-0.02, 0, s.sight_height - 0.015]))
    geom(
        "front_sight_post",
        "box",
        [0.008, 0.006, 0.03],
        pos=_fmt(p["front_sight"] - np.array([0, 0, 0.03])),
    )
    geom(
        "magazine", "box", [0.035, 0.012, 0.09], pos=_fmt([0.06, 0, -0.12]), euler=_fmt([0, 0.2, 0])
    )
    geom("pistol_grip", "capsule", [0.016], fromto=_fmt([-0.01, 0, -0.02, -0.04, 0, -0.10]))
    geom(
        "stock",
        "capsule",
        [0.018],
        fromto=_fmt([-0.06, 0, -0.005, -rifle.stock_length + 0.03, 0, -0.02]),
    )
    geom("butt_stock", "box", [0.03, 0.02, 0.06], pos=_fmt(p["butt"] + np.array([0.03, 0, -0.01])))
    for name, pos in p.items():
        _site(el, f"rifle_{name}", pos, size=0.006, rgba="0.9 0.9 0.1 1")
    for area in areas:
        if area.body == RIFLE_BODY:
            _area_site(el, area)
