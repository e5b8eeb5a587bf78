"""Every ``quad-gym`` subcommand behaves the same way: complete ``--help``, exit 2 on bad
arguments, exit 1 with one line on a runtime error (``--debug``: the traceback), no
progress bars when stdout is not a terminal (issue 11, item 7)."""

import argparse
import importlib
import math

import pytest

from quad_gym import cli, plugins

COMMANDS = sorted(plugins.entry_points(plugins.COMMANDS))


def _parser(name) -> argparse.ArgumentParser:
    ep = plugins.entry_points(plugins.COMMANDS)[name]
    return importlib.import_module(ep.module).build_parser()


def test_the_four_commands_are_registered():
    assert {"bench", "demo", "reproduce", "train"} <= set(COMMANDS)


@pytest.mark.parametrize("name", COMMANDS)
def test_help_is_complete(name):
    pytest.importorskip("stable_baselines3")
    p = _parser(name)
    for action in p._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        assert action.help and action.help.strip(), f"quad-gym {name} {action.option_strings}: no help"
    text = p.format_help()
    assert "(default: True)" not in text and "(default: False)" not in text, text  # on/off flags say what they do
    assert "--debug" in text


@pytest.mark.parametrize("name", COMMANDS)
def test_bad_arguments_exit_2(name, capsys):
    pytest.importorskip("stable_baselines3")
    with pytest.raises(SystemExit) as e:
        cli.main([name, "--no-such-option"])
    assert e.value.code == 2
    assert "Traceback" not in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["demo", "--seconds", "-1"], ["demo", "--task", "loop"], ["demo", "--wind", "x"],
                                  ["demo", "--controllers", "nope"], ["reproduce", "--controllers", "nope"],
                                  ["reproduce", "--episodes", "0"]])
def test_bad_values_exit_2_naming_the_problem(argv, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and "error:" in err and "Traceback" not in err


def test_runtime_error_is_one_line_and_debug_shows_the_traceback(capsys):
    argv = ["reproduce", "--out", "/dev/null/x", "--episodes", "1", "--no-figures"]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "NotADirectoryError" in err and "/dev/null/x" in err
    with pytest.raises(NotADirectoryError):
        cli.main(argv + ["--debug"])


def test_train_runtime_errors_exit_1_or_2_without_traceback(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    assert cli.main(["train", "--resume", str(tmp_path / "missing")]) == 2  # a bad argument: no such run
    with pytest.raises(SystemExit) as e:
        cli.main(["train", "--timesteps", "1.5"])
    assert e.value.code == 2
    assert "Traceback" not in capsys.readouterr().err


def test_demo_short_episode_has_a_metric_window(capsys):
    assert cli.main(["demo", "--seconds", "5", "--controllers", "agdi"]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("agdi"))
    _, end, flown, rmse, max_err, att, att_cmd, _ = row.split()
    assert end == "completed"
    assert float(rmse) < float(max_err)  # a window of many samples, not a single one
    assert math.isfinite(float(att)) and math.isfinite(float(att_cmd))
    assert "after the first 2.5 s" in out


def test_bench_progress_is_off_without_a_terminal(monkeypatch, tmp_path):
    import quad_gym.bench.cli as C
    from test_bench_suite import _spy

    seen = _spy(monkeypatch)
    assert C.main(["--out", str(tmp_path), "--controllers", "agdi", "--no-shipped"]) == 130
    assert seen["progress"] is False
