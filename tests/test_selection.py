"""The validation-only selection rule of a sweep's settings (quad-gym select --among trials)."""

from quad_gym.bench.select import choose_setting as select


def _row(scale, seed, rmse, chatter, crashes=0):
    t = {"rmse": rmse, "agdi_rmse": 0.05, "crashes": crashes, "agdi_crashes": 0, "chatter": chatter, "agdi_chatter": 1.0}
    return {"params": {"residual_scale": scale}, "seed": seed, "tasks": {"helix": dict(t), "random": dict(t)}}


def test_lowest_rmse_among_settings_within_the_chatter_bound():
    rows = [_row(0.07, 0, 0.025, 2.5), _row(0.055, 0, 0.030, 1.9), _row(0.055, 1, 0.034, 1.8), _row(0.04, 0, 0.040, 1.2)]
    sel = select(rows, ["residual_scale"])
    assert sel["chosen"] == {"residual_scale": 0.055} and sel["chosen_feasible"]  # 0.07 chatters > 2x AGDI
    row = next(t for t in sel["table"] if t["params"]["residual_scale"] == 0.055)
    assert row["seeds"] == 2 and abs(row["rmse_ratio"] - 0.64) < 1e-12  # mean of 0.6, 0.68 (IQM of two = mean)
    assert [t["params"]["residual_scale"] for t in sel["table"]] == [0.07, 0.055, 0.04]  # sorted by RMSE ratio


def test_a_crash_makes_a_setting_infeasible_and_none_feasible_picks_least_chatter():
    sel = select([_row(0.07, 0, 0.02, 1.5, crashes=1), _row(0.04, 0, 0.04, 1.9)], ["residual_scale"])
    assert sel["chosen"] == {"residual_scale": 0.04}
    sel = select([_row(0.07, 0, 0.02, 3.0), _row(0.04, 0, 0.04, 2.5)], ["residual_scale"])
    assert sel["chosen"] == {"residual_scale": 0.04} and not sel["chosen_feasible"]


def test_among_trials_bad_input_is_one_line_naming_it(capsys, tmp_path):
    from quad_gym.bench.select import main

    cases = [(["--among", "trials", "a", "b"], "give one sweep folder"),
             (["--among", "trials", str(tmp_path), "--episodes", "0"], "--episodes"),
             (["--among", "trials", str(tmp_path), "--chatter-ratio", "-1"], "--chatter-ratio"),
             (["--among", "trials", str(tmp_path), "--tasks", ","], "--tasks"),
             (["--among", "trials", str(tmp_path)], "sweep.json")]
    for argv, named in cases:
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and named in err, (argv, err)
    assert list(tmp_path.iterdir()) == []  # nothing written
