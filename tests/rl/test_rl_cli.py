"""The dataset, train and eval subcommands: help, clear errors, exit codes."""

from __future__ import annotations

import subprocess
import sys

import pytest

from predyn.cli import build_parser, main
from predyn.optim.problem import SolverConfig
from predyn.rl.cli import dataset_solver_options
from predyn.rl.dataset import SOLVER_OPTIONS


@pytest.mark.parametrize("command", ["dataset", "warm-starts", "train", "eval"])
def test_help(command):
    result = subprocess.run(
        [sys.executable, "-m", "predyn", command, "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert f"usage: predyn {command}" in result.stdout


@pytest.mark.parametrize(
    "argv, words",
    [
        (["dataset", "aim", "--out", "x", "--grid", "0", "1", "1"], "use a whole number >= 1"),
        (["dataset", "prone", "--out", "x"], "invalid choice: 'prone'"),
        (["dataset", "kneel", "--out", "x", "--interval-points", "-1"], "whole number >= 0"),
        (["solve", "kneel", "--interval-points", "one"], "'one' is not a whole number"),
        (["solve", "kneel", "--swing-clearance", "-0.01"], "use a number >= 0"),
        (["dataset", "kneel", "--out", "x", "--swing-clearance", "nan"], "use a number >= 0"),
        (["dataset", "kneel", "--out", "x", "--swing-clearance", "two"], "'two' is not a number"),
        (["dataset", "kneel", "--out", "x", "--mu", "0"], "use a number > 0"),
        (["solve", "kneel", "--cop-margin", "1"], "use a number from 0 below 1"),
        (["dataset", "aim", "--out", "x", "--grid", "1", "1", "1", "--samples", "3"],
         "not allowed with argument"),
        (["train", "aim", "--set", "learning_rate"], "is not KEY=VALUE"),
        (["train", "swim"], "invalid choice: 'swim'"),
        (["eval", "aim", "--references", "x"], "--policy"),
    ],
)
def test_bad_arguments_exit_2_with_a_message(argv, words, capsys):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    assert words in capsys.readouterr().err


def test_every_solver_flag_of_a_dataset_is_a_solver_option_it_takes():
    """Each solver flag of ``predyn dataset`` given at once: all reach the dataset's options
    and all are ones it accepts (``--interval-contact`` was once refused there)."""
    argv = [
        *("dataset", "kneel", "--out", "x", "--nodes", "9", "--control", "9"),
        *("--hessian-threads", "2", "--interval-points", "1", "--interval-contact"),
        *("--ground-shapes", "--swing-clearance", "0.02", "--mu", "0.6", "--cop-margin", "0.25"),
        *("--torque-margin", "0.2"),
    ]
    args = build_parser().parse_args(argv)
    options = dataset_solver_options(args)
    assert len(options) == 11  # the ten flags and the iteration limit
    assert set(options) <= set(SOLVER_OPTIONS)
    SolverConfig(**options)


@pytest.mark.parametrize(
    "argv",
    [
        ["solve", "kneel", "--interval-contact"],
        ["dataset", "kneel", "--out", "x", "--interval-contact"],
    ],
)
def test_rows_between_the_nodes_need_interval_points(argv, capsys, tmp_path):
    """Refused before anything is built or written."""
    argv = [a if a != "x" else str(tmp_path / "x") for a in argv]
    assert main(argv) == 2
    assert "--interval-contact needs --interval-points 1 or more" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_bad_values_exit_2_naming_them(tmp_path, capsys):
    argv = ["train", "aim", "--out", str(tmp_path / "run"), "--set", "ppo.learnin_rate=1e-4"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "ppo.learnin_rate: unknown key" in err and "learning_rate" in err
    assert "Traceback" not in err
    assert main(["train", "aim", "--references", str(tmp_path / "none.npz")]) == 2
    assert "neither a dataset folder nor a reference file" in capsys.readouterr().err
    missing = str(tmp_path / "none.zip")
    assert main(["eval", "aim", "--policy", missing, "--references", "x"]) == 2
    assert "does not exist" in capsys.readouterr().err
    box = ["--low", "12", "0", "1", "--high", "8", "0", "1"]
    assert main(["dataset", "aim", "--out", str(tmp_path / "d"), *box]) == 2
    assert "not a box" in capsys.readouterr().err


@pytest.mark.slow
def test_eval_refuses_a_policy_of_another_task(tiny_run, held_out_reference, capsys):
    argv = ["eval", "kneel", "--policy", str(tiny_run.policy), "--references", held_out_reference]
    assert main(argv) == 2
    assert "trained for 'aim', not 'kneel'" in capsys.readouterr().err


def test_set_values_are_yaml_with_exponent_numbers_as_numbers():
    """YAML 1.1 reads 1e-4 as a string; --set takes it as the number the help shows."""
    from predyn.rl.cli import _setting

    assert _setting("ppo.learning_rate=1e-4") == ("ppo.learning_rate", 1e-4)
    assert _setting("reward_scales.effort=-3E-5") == ("reward_scales.effort", -3e-5)
    assert _setting("ppo.learning_rate=2.5e-4") == ("ppo.learning_rate", 2.5e-4)
    assert _setting("task=aim") == ("task", "aim")
    assert _setting("references=[a, e5]") == ("references", ["a", "e5"])
    assert _setting("seed=3") == ("seed", 3)
