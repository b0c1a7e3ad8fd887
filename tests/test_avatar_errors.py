"""A bad avatar, armor or rifle gets a clear error naming the field and what is allowed."""

import pytest

from predyn.envs.human.avatar import Avatar, InvalidAvatar, from_mapping, load_avatar
from predyn.envs.human.contact_areas import SEED_POINT_NAMES, seed_point_site
from predyn.envs.human.joints import joint
from predyn.envs.human.model import HumanModel
from predyn.envs.human.rifle import InvalidRifle, Rifle


@pytest.mark.parametrize(
    "fields, words",
    [
        ({"mass_kg": -5.0}, ["mass_kg", "-5.0", "35.0..160.0"]),
        ({"stature_m": 2.6}, ["stature_m", "1.4..2.1"]),
        ({"stature_m": 175.0, "mass_kg": 78.0}, ["stature_m"]),
        ({"sex": "robot"}, ["sex", "'male'", "'female'"]),
        ({"armor": ("kevlar_socks",)}, ["armor", "kevlar_socks", "knee_chiclets"]),
        ({"joint_limits": "loose"}, ["joint_limits", "passive", "normal"]),
        ({"backpack_kg": 90.0}, ["backpack_kg", "0.0..60.0"]),
        ({"stature_m": 1.5, "mass_kg": 140.0}, ["kg/m^2"]),
    ],
)
def test_bad_fields(fields, words):
    with pytest.raises(InvalidAvatar) as err:
        Avatar(**fields)
    for word in words:
        assert word in str(err.value), (word, str(err.value))


def test_unknown_key_names_allowed_keys():
    with pytest.raises(InvalidAvatar) as err:
        from_mapping({"statue_m": 1.8})
    message = str(err.value)
    assert "statue_m" in message and "stature_m" in message and "mass_kg" in message


def test_unknown_avatar_name_lists_builtins(tmp_path):
    with pytest.raises(InvalidAvatar) as err:
        load_avatar("santos_z")
    assert "santos_z" in str(err.value) and "sophia" in str(err.value)
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nheight: 1.8\n")
    with pytest.raises(InvalidAvatar, match="height"):
        load_avatar(bad)
    good = tmp_path / "me.yaml"
    good.write_text("sex: female\nstature_m: 1.62\nmass_kg: 55\n")
    avatar = load_avatar(good)
    assert (avatar.name, avatar.sex, avatar.mass_kg) == ("me", "female", 55.0)
    assert HumanModel(avatar).mj_model.nq == 56


def test_bad_rifle():
    with pytest.raises(InvalidRifle, match="attachment"):
        Rifle(attachment=4)  # type: ignore[arg-type]
    with pytest.raises(InvalidRifle, match="stock_length_m"):
        Rifle(stock_length_m=0.9)
    with pytest.raises(InvalidRifle, match="m4"):
        Rifle(model="ak47")  # type: ignore[arg-type]


def test_unknown_joint_lists_joints():
    with pytest.raises(KeyError, match="right_knee_flexion"):
        joint("right_knee_bend")


def test_every_seed_point_is_a_site():
    model = HumanModel().mj_model
    sites = {model.site(i).name for i in range(model.nsite)}
    for name in SEED_POINT_NAMES:
        assert seed_point_site(name) in sites, name
    assert seed_point_site("RightToeOuter") == "right_toe_outer"
    with pytest.raises(KeyError):
        seed_point_site("NoseTip")
