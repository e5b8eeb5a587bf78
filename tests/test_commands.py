"""Commands that work as typed (issue 29 item 3): no flags run or give one usage line naming the command;
exit 0 success, 1 a failed run or unmet target, 2 usage errors only; ``train`` ends with a summary."""

import csv
import json

import pytest

from quad_gym import cli


def _one_line(capsys, command):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"quad-gym {command}: error: "), err
    return err


@pytest.mark.parametrize("command, words", [("select", "the following arguments are required: runs"),
                                            ("record", "the following arguments are required: ENTRANT")])
def test_a_command_that_needs_arguments_says_so_in_one_line(command, words, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main([command])
    assert e.value.code == 2
    err = _one_line(capsys, command)
    assert words in err and err.endswith(f"(see quad-gym {command} --help)")


def test_argparse_keeps_its_usage_block_outside_the_dispatcher():
    import argparse

    before = argparse.ArgumentParser.error
    with cli.one_line_usage_errors():
        assert argparse.ArgumentParser.error is not before
    assert argparse.ArgumentParser.error is before


def test_sweep_with_nothing_to_sweep_is_a_usage_error(capsys):
    pytest.importorskip("stable_baselines3")
    assert cli.main(["sweep"]) == 2
    assert "nothing to sweep: give a search space" in _one_line(capsys, "sweep")


def test_select_exits_1_for_a_result_and_2_for_bad_input(monkeypatch, capsys):
    pytest.importorskip("stable_baselines3")
    from quad_gym.bench import select as S

    def no_policy_qualifies(*a, **k):
        raise S.NoEligiblePolicyError("run r: every kept policy has a terminated episode on the selection episodes")

    monkeypatch.setattr(S, "select", no_policy_qualifies)
    assert cli.main(["select", "somewhere", "--targets", "waypoints=1.05"]) == 1
    assert "every kept policy has a terminated episode" in _one_line(capsys, "select")
    assert cli.main(["select", "somewhere", "--targets", "waypoints=-1"]) == 2
    assert "--targets" in _one_line(capsys, "select")


def test_demo_without_seconds_uses_the_tasks_length(capsys):
    assert cli.main(["demo", "--controllers", "agdi", "--task", "hover", "--wind", "none", "--randomize", "none"]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("agdi"))
    end, flown = row.split()[1:3]
    assert end == "completed" and float(flown) == pytest.approx(10.0, abs=0.011)  # hover's 10 s
    assert "after the first 5 s" in out


def _run(folder, rows, select_by="rmse"):
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"select_by": select_by}))
    with open(folder / "evaluations.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _row(t, rmse, crash=0.0):
    return {"timesteps": t, "wall_s": 1.0, "mean_return": 100.0 + t / 1000, "return_lo": 0, "return_hi": 0,
            "crash_rate": crash, "mean_length": 1000, "position_rmse": rmse, "chatter": 0.5}


def test_train_summary_gives_final_and_best_validation_the_policy_and_the_bench_command(tmp_path):
    from quad_gym.train.summary import run_summary

    run = tmp_path / "runs" / "mine"
    _run(run, [_row(1000, 0.30), _row(2000, 0.05), _row(3000, 0.09, crash=0.25)])
    text = run_summary(run)
    lines = text.splitlines()
    assert lines[0] == f"quad-gym train: run saved to {run}"
    final = next(line for line in lines if "final:" in line)
    best = next(line for line in lines if "best:" in line)
    assert "position RMSE 0.09 m, crash rate 0.25" in final and "at 3,000 steps" in final
    assert "position RMSE 0.05 m, crash rate 0" in best and "at 2,000 steps" in best
    assert f"{run}/policy.safetensors (final), {run}/best_policy.safetensors (best validation)" in text
    assert lines[-1].startswith(f"evaluate it: quad-gym bench --policy {run}:mine --no-shipped")


def test_train_summary_of_a_run_without_validation_says_so(tmp_path):
    from quad_gym.train.summary import run_summary

    run = tmp_path / "r"
    run.mkdir()
    assert "no validation evaluation" in run_summary(run)
