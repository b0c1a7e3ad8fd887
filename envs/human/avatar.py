"""Avatars as data: stature, mass, sex, armor and backpack, from typed defaults and YAML.

An avatar file in ``configs/avatars/`` overrides the defaults of :class:`Avatar`; any other
stature, mass and sex can be given directly. Every value is checked on construction, and a bad
one raises :class:`InvalidAvatar` naming the field and what is allowed.

The seed's avatars (sec. 5.13.3) are Santos (an average man), Santos A (tall, heavy), Santos C
(short, lean) and Sophia (a tall, lean woman). Their statures and masses are not printed in the
seed; the files give plausible values for each description, close to the 50th, 90th/95th and
10th percentile of US Army anthropometry (ANSUR II, 2012).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from predyn.envs.human.anthropometry import SEXES, Sex
from predyn.envs.human.joints import JOINT_INDEX

STATURE_RANGE_M = (1.40, 2.10)
"""Statures the anthropometric scaling is trusted for, m."""
MASS_RANGE_KG = (35.0, 160.0)
"""Body masses the anthropometric scaling is trusted for, kg."""
BMI_RANGE = (14.0, 45.0)
"""Body-mass indices accepted, kg/m^2 (guards against a swapped stature and mass)."""
BACKPACK_RANGE_KG = (0.0, 60.0)
"""Backpack masses accepted, kg."""
JOINT_LIMIT_SETS = ("normal", "passive")


class InvalidAvatar(ValueError):
    """An avatar field or file is wrong; the message names the field and what is allowed."""


@dataclass(frozen=True)
class ArmorPiece:
    """A piece of armor: mass added to bodies and joint ranges it restricts (seed sec. 5.13.2)."""

    name: str
    """Key of the piece in ``configs/armor.yaml``."""
    description: str = ""
    """What the piece is and where it sits."""
    added_mass_kg: dict[str, float] = field(default_factory=dict)
    """Mass added to each named body, kg, at the body's centre of mass."""
    joint_range_deg: dict[str, tuple[float | None, float | None]] = field(default_factory=dict)
    """New (lower, upper) range of named joints, degrees; ``None`` keeps that bound."""


def _config_text(relative: str) -> str:
    return resources.files("predyn.configs").joinpath(relative).read_text()


def armor_catalogue() -> dict[str, ArmorPiece]:
    """The armor pieces defined in ``configs/armor.yaml``, by name."""
    raw = yaml.safe_load(_config_text("armor.yaml")) or {}
    pieces = {}
    for name, spec in raw.items():
        ranges = {
            j: (None if r[0] is None else float(r[0]), None if r[1] is None else float(r[1]))
            for j, r in (spec.get("joint_range_deg") or {}).items()
        }
        masses = {b: float(m) for b, m in (spec.get("added_mass_kg") or {}).items()}
        pieces[name] = ArmorPiece(name, spec.get("description", ""), masses, ranges)
        unknown = [j for j in ranges if j not in JOINT_INDEX]
        if unknown:
            raise InvalidAvatar(f"armor {name!r} restricts unknown joints {unknown}")
    return pieces


@dataclass(frozen=True)
class Avatar:
    """A digital human's body: anthropometry and what it wears."""

    name: str = "santos"
    """Label used in file names and reports."""
    sex: Sex = "male"
    """``male`` or ``female``: selects de Leva's table and the strength ratios."""
    stature_m: float = 1.75
    """Standing height, m."""
    mass_kg: float = 78.0
    """Body mass without equipment, kg."""
    armor: tuple[str, ...] = ()
    """Armor pieces worn, keys of ``configs/armor.yaml``."""
    backpack_kg: float = 0.0
    """Mass of a backpack on the upper back, kg (0: none)."""
    joint_limits: str = "passive"
    """``passive`` (expanded ranges of seed table 5.3 where they apply) or ``normal``."""

    def __post_init__(self) -> None:
        if self.sex not in SEXES:
            raise InvalidAvatar(f"sex: {self.sex!r} is not allowed; use one of {SEXES}")
        _check_range("stature_m", self.stature_m, STATURE_RANGE_M, "m")
        _check_range("mass_kg", self.mass_kg, MASS_RANGE_KG, "kg")
        _check_range("backpack_kg", self.backpack_kg, BACKPACK_RANGE_KG, "kg")
        bmi = self.mass_kg / self.stature_m**2
        if not BMI_RANGE[0] <= bmi <= BMI_RANGE[1]:
            raise InvalidAvatar(
                f"mass_kg / stature_m^2 = {bmi:.1f} kg/m^2 is outside {BMI_RANGE}: "
                "check that stature is in metres and mass in kilograms"
            )
        if self.joint_limits not in JOINT_LIMIT_SETS:
            raise InvalidAvatar(
                f"joint_limits: {self.joint_limits!r} is not allowed; use one of {JOINT_LIMIT_SETS}"
            )
        if isinstance(self.armor, str):
            raise InvalidAvatar("armor: give a list of piece names, not one string")
        catalogue = armor_catalogue()
        unknown = [a for a in self.armor if a not in catalogue]
        if unknown:
            raise InvalidAvatar(f"armor: unknown pieces {unknown}; allowed: {sorted(catalogue)}")

    def armor_pieces(self) -> list[ArmorPiece]:
        """The worn armor pieces, resolved from the catalogue."""
        catalogue = armor_catalogue()
        return [catalogue[a] for a in self.armor]

    def replace(self, **changes: Any) -> Avatar:
        """A copy with some fields changed (checked like any other avatar)."""
        return from_mapping({**dataclasses.asdict(self), **changes}, source="replace()")


def _check_range(name: str, value: float, bounds: tuple[float, float], unit: str) -> None:
    if not isinstance(value, int | float) or isinstance(value, bool):
        raise InvalidAvatar(f"{name}: {value!r} is not a number")
    if not bounds[0] <= value <= bounds[1]:
        raise InvalidAvatar(
            f"{name}: {value} {unit} is outside the allowed range {bounds[0]}..{bounds[1]} {unit}"
        )


AVATAR_FIELDS = tuple(f.name for f in dataclasses.fields(Avatar))


def from_mapping(data: dict[str, Any], *, source: str = "mapping") -> Avatar:
    """Build an avatar from a mapping of overrides, naming any unknown key and the allowed ones."""
    unknown = sorted(set(data) - set(AVATAR_FIELDS))
    if unknown:
        raise InvalidAvatar(
            f"{source}: unknown key(s) {unknown}; allowed keys: {', '.join(AVATAR_FIELDS)}"
        )
    values = dict(data)
    if "armor" in values:
        armor = values["armor"]
        if armor is None:
            values["armor"] = ()
        elif isinstance(armor, str):
            raise InvalidAvatar(f"{source}: armor must be a list of piece names, got {armor!r}")
        else:
            values["armor"] = tuple(armor)
    for key in ("stature_m", "mass_kg", "backpack_kg"):
        if key in values and isinstance(values[key], int) and not isinstance(values[key], bool):
            values[key] = float(values[key])
    return Avatar(**values)


def builtin_avatars() -> list[str]:
    """Names of the avatar files shipped in ``configs/avatars``."""
    folder = resources.files("predyn.configs").joinpath("avatars")
    return sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml"))


def load_avatar(name_or_path: str | Path, **overrides: Any) -> Avatar:
    """Load a built-in avatar by name or a YAML file by path, then apply keyword overrides."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml"):
        if not path.exists():
            raise InvalidAvatar(f"avatar file {path} does not exist")
        text, source = path.read_text(), str(path)
    else:
        names = builtin_avatars()
        if str(name_or_path) not in names:
            raise InvalidAvatar(
                f"unknown avatar {str(name_or_path)!r}; built-in avatars: {', '.join(names)} "
                "(or give a path to a .yaml file)"
            )
        text, source = _config_text(f"avatars/{name_or_path}.yaml"), f"avatars/{name_or_path}"
    data = yaml.safe_load(text) or {}
    if not isinstance(data, dict):
        raise InvalidAvatar(f"{source}: expected a mapping of avatar fields")
    data.setdefault("name", path.stem)
    return from_mapping({**data, **overrides}, source=source)
