"""The checkpoint choice of a training run (train/config.py, TrainConfig.select_by)."""

import csv
import math

import pytest

from quad_gym.train.config import best_row, selection_score
from quad_gym.train.config import TrainConfig

# a synthetic validation sequence: step 0 is the reference controller; RMSE falls while chatter rises
ROWS = [
    {"timesteps": 0, "mean_return": 10.0, "crash_rate": 0.0, "position_rmse": 0.050, "chatter": 0.08},
    {"timesteps": 1, "mean_return": 11.0, "crash_rate": 0.0, "position_rmse": 0.040, "chatter": 0.10},
    {"timesteps": 2, "mean_return": 12.0, "crash_rate": 0.0, "position_rmse": 0.035, "chatter": 0.105},
    {"timesteps": 3, "mean_return": 13.0, "crash_rate": 0.0, "position_rmse": 0.030, "chatter": 0.20},
    {"timesteps": 4, "mean_return": 14.0, "crash_rate": 0.1, "position_rmse": 0.020, "chatter": 0.09},
    {"timesteps": 5, "mean_return": 9.0, "crash_rate": 0.0, "position_rmse": 0.036, "chatter": 0.11},
]


def test_rmse_chatter_keeps_the_lowest_rmse_within_the_bound():
    assert best_row(ROWS, "rmse_chatter", 0.11)["timesteps"] == 2  # 3 is lower but chatters; 4 crashed
    assert best_row(ROWS, "rmse_chatter", 0.25)["timesteps"] == 3  # a looser bound admits it
    assert best_row(ROWS, "rmse_chatter", 0.09)["timesteps"] == 0  # only step 0 (and the crashed 4) within
    assert best_row(ROWS, "rmse")["timesteps"] == 3  # RMSE alone keeps the chattering one
    assert best_row(ROWS, "return")["timesteps"] == 4


def test_over_the_bound_ranks_by_excess_and_missing_chatter_never_wins():
    rows = [{"crash_rate": 0.0, "position_rmse": 0.02, "chatter": 0.30},
            {"crash_rate": 0.0, "position_rmse": 0.04, "chatter": 0.15},
            {"crash_rate": 0.0, "position_rmse": 0.01}]  # a row written before the chatter column
    assert best_row(rows, "rmse_chatter", 0.1) is rows[1]  # none within: the least over the bound
    assert selection_score(rows[2], "rmse_chatter", 0.1)[1] == math.inf
    tie = [dict(ROWS[2]), dict(ROWS[2], timesteps=9)]
    assert best_row(tie, "rmse_chatter", 0.11)["timesteps"] == 2  # ties keep the earlier model


def test_select_chatter_max_is_checked_at_construction():
    assert TrainConfig(select_by="rmse_chatter", select_chatter_max=0.11).select_chatter_max == 0.11
    for bad in (None, 0.0, -0.1, math.nan, "0.1"):
        with pytest.raises(ValueError, match="select_chatter_max"):
            TrainConfig(select_by="rmse_chatter", select_chatter_max=bad)
    with pytest.raises(ValueError, match="select_chatter_max"):
        TrainConfig(select_by="rmse", select_chatter_max=0.11)  # would be ignored
    with pytest.raises(ValueError, match="select_by"):
        TrainConfig(select_by="chatter")


def test_the_callback_and_the_sweep_summary_resume_the_same_best(tmp_path):
    from quad_gym.train import sweep
    from quad_gym.train.callbacks import _callback_class

    with open(tmp_path / "evaluations.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(ROWS[0]))
        w.writeheader()
        w.writerows(ROWS)
    cfg = TrainConfig(select_by="rmse_chatter", select_chatter_max=0.11)
    cb = _callback_class()(cfg, tmp_path, None, 0.0)
    assert cb.best == selection_score(ROWS[2], "rmse_chatter", 0.11)
    assert sweep._best_row(tmp_path, "rmse_chatter", 0.11)["val_at_timesteps"] == 2
