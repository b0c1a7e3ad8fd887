"""The command-line tool: every subcommand has --help; bad input exits non-zero with a message."""

import json
import subprocess
import sys

import pytest

from predyn.cli import build_parser, main

SUBCOMMANDS = sorted(build_parser()._subparsers._group_actions[0].choices)  # noqa: SLF001


def run(*args):
    return subprocess.run(
        [sys.executable, "-m", "predyn", *args], capture_output=True, text=True, timeout=600
    )


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_every_subcommand_has_help(command):
    result = run(command, "--help")
    assert result.returncode == 0, result.stderr
    assert "usage: predyn " + command in result.stdout


def test_top_level_help_lists_subcommands():
    result = run("--help")
    assert result.returncode == 0
    for command in SUBCOMMANDS:
        assert command in result.stdout


def test_bad_avatar_option_is_a_clear_error(capsys):
    assert main(["model", "--mass", "-3", "--out", "/dev/null"]) == 2
    err = capsys.readouterr().err
    assert "mass_kg" in err and "35.0..160.0" in err and "Traceback" not in err
    assert main(["model", "--avatar", "nobody"]) == 2
    assert "santos_a" in capsys.readouterr().err


def test_model_writes_mjcf(tmp_path, capsys):
    out = tmp_path / "sophia.xml"
    assert main(["model", "--avatar", "sophia", "--armor", "knee_chiclets", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    summary = json.loads(printed[: printed.rindex("}") + 1])
    assert summary["nv"] == 55 and summary["sex"] == "female"
    assert out.read_text().startswith("<mujoco")


def test_demo_writes_pictures_and_recording(tmp_path):
    result = run("demo", "--no-solve", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    for name in ("santos.xml", "poses.png", "poses.rrd", "summary.json"):
        path = tmp_path / name
        assert path.exists() and path.stat().st_size > 1000, name
        assert str(path) in result.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["standing_pose"]["success"] and summary["kneeling_pose"]["success"]
    assert (tmp_path / "poses.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
