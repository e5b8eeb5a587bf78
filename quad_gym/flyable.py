"""Would a real motor follow it? The flyable verdict on an entrant's rotor commands.

A run (one controller, or one seeded training run of a learned set) is **flyable** on a scenario
when, over that scenario's episodes,

* its **saturation share** (fraction of control steps with a rotor command at a limit,
  :mod:`quad_gym.metrics`) is at most ``FLYABLE.saturation``;
* its **high-frequency share** (the share of its rotor-command power, the mean square of the
  command, above ``HF_CUTOFF_HZ`` = 20 Hz, :func:`high_frequency_share`) is at most
  ``FLYABLE.high_frequency``;
* its **lag sensitivity** (its mean position RMSE when the same episodes are flown with an
  unmodelled first-order motor lag of ``LAG_CHECK_TAU`` = 30 ms, :func:`lag_overrides`, over its
  mean RMSE without) is at most ``FLYABLE.lag_sensitivity``; an episode that terminates with the
  lag but not without makes it infinite.

The thresholds live here and only here (:data:`FLYABLE`); ``docs/benchmark.md`` ("Flyable") derives
them from motor physics. Pure numpy: the bench computes the per-episode terms and
:func:`run_verdict` the per-run verdict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["FlyableThresholds", "FLYABLE", "parse_thresholds", "HF_CUTOFF_HZ", "LAG_CHECK_TAU", "SEGMENT_S", "high_frequency_share",
           "lag_overrides", "lag_sensitivity", "run_verdict"]

#: Rotor-command power above this frequency (Hz) counts as high-frequency.
HF_CUTOFF_HZ = 20.0
#: The unmodelled motor time constant (s, spin-up and spin-down) of the lag check.
LAG_CHECK_TAU = 0.030
#: Welch segment length (s): 64 samples at the 100 Hz control rate, 1.56 Hz bins.
SEGMENT_S = 0.64


@dataclass(frozen=True)
class FlyableThresholds:
    """The flyable bounds (see the module docstring); each is checked when built."""

    saturation: float = 0.05  # fraction of steps with a rotor command at a limit, in [0, 1]
    high_frequency: float = 0.10  # share of rotor-command power above HF_CUTOFF_HZ, in [0, 1]
    lag_sensitivity: float = 1.5  # RMSE with a 30 ms motor lag / RMSE without, >= 1

    def __post_init__(self):
        for name in ("saturation", "high_frequency"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0.0 <= v <= 1.0:
                raise ValueError(f"flyable threshold {name} must be a share in [0, 1], got {v!r}")
        v = self.lag_sensitivity
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not (math.isfinite(v) and v >= 1.0):
            raise ValueError(f"flyable threshold lag_sensitivity must be a finite ratio >= 1, got {v!r}")

    def check(self, saturation: float, high_frequency: float, lag_sensitivity: float) -> dict:
        """Which bounds a run's figures meet: ``{"saturation_ok": bool, "high_frequency_ok": bool,
        "lag_sensitivity_ok": bool, "flyable": all three}`` (a NaN figure meets nothing)."""
        ok = {"saturation_ok": bool(saturation <= self.saturation),
              "high_frequency_ok": bool(high_frequency <= self.high_frequency),
              "lag_sensitivity_ok": bool(lag_sensitivity <= self.lag_sensitivity)}
        ok["flyable"] = all(ok.values())
        return ok


#: The bounds the bench and the README use.
FLYABLE = FlyableThresholds()


def parse_thresholds(text: str) -> FlyableThresholds:
    """``"saturation=0.05,high_frequency=0.1,lag_sensitivity=1.5"`` (any subset; the others stay
    ``FLYABLE``'s) -> :class:`FlyableThresholds`; a bad key or value is one ``ValueError``."""
    names = [f for f in FlyableThresholds.__dataclass_fields__]
    values = {}
    for part in (p.strip() for p in str(text).split(",") if p.strip()):
        key, sep, value = part.partition("=")
        key = key.strip()
        if not sep or key not in names:
            raise ValueError(f"flyable thresholds: expected KEY=VALUE with KEY one of {names}, got {part!r}")
        try:
            values[key] = float(value)
        except ValueError:
            raise ValueError(f"flyable threshold {key} must be a number, got {value.strip()!r}") from None
    return FlyableThresholds(**{**{n: getattr(FLYABLE, n) for n in names}, **values})


def high_frequency_share(omega, dt: float, cutoff: float = HF_CUTOFF_HZ, segment: float = SEGMENT_S) -> float:
    """The share of the power of the rotor commands ``omega`` (T, 4) (or (T,)) sampled every ``dt``
    s that lies above ``cutoff`` Hz: the mean square above ``cutoff`` (Welch's estimate:
    Hann-windowed segments of ``segment`` s, half overlapping, each segment's mean removed, one-sided,
    as ``scipy.signal.welch``'s defaults) over the whole mean square (the operating point included:
    the power a motor is asked for), summed over rotors. A command ``c + A sin(2 pi f t)`` with
    ``f > cutoff`` gives ``A^2 / 2 / (c^2 + A^2 / 2)``; bang-bang between 0 and a limit gives 1/2.
    Rows with a NaN end the series (the command at an episode's last state is never computed);
    NaN for fewer than 8 samples; 0 when ``2 * cutoff`` is beyond the sampling rate's Nyquist."""
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"high_frequency_share: dt must be a positive number of seconds, got {dt!r}")
    w = np.asarray(omega, dtype=np.float64)
    w = w.reshape(len(w), -1)
    bad = ~np.all(np.isfinite(w), axis=1)
    if bad.any():
        w = w[: int(np.argmax(bad))]
    n = len(w)
    if n < 8:
        return float("nan")
    total = float(np.mean(np.sum(w * w, axis=1)))
    if total <= 0.0:
        return 0.0
    seg = min(n, max(8, int(round(segment / dt))))
    win = np.hanning(seg + 1)[:-1]  # the periodic Hann window (scipy's get_window("hann", seg))
    x = np.stack([w[s:s + seg] for s in range(0, n - seg + 1, max(1, seg // 2))])  # (segments, seg, rotors)
    x = (x - x.mean(axis=1, keepdims=True)) * win[None, :, None]
    power = np.abs(np.fft.rfft(x, axis=1)) ** 2 / (seg * np.sum(win * win))  # mean square per bin, two-sided
    power[:, 1:(seg + 1) // 2] *= 2.0  # one-sided: every bin but DC and Nyquist stands for two
    high = np.fft.rfftfreq(seg, dt) > cutoff
    return float(power[:, high].sum(axis=(1, 2)).mean() / total)


def lag_overrides(vehicle) -> dict:
    """The ``plant_overrides`` of the lag check for a :class:`quad_gym.Vehicle`: both motor time
    constants raised to ``LAG_CHECK_TAU`` (a vehicle's own longer lag is kept); the controller or
    policy is not told (it still gets the nominal vehicle)."""
    return {"motor_tau": max(float(vehicle.motor_tau), LAG_CHECK_TAU),
            "motor_tau_down": max(float(vehicle.spin_down_tau), LAG_CHECK_TAU)}


def lag_sensitivity(rmse, rmse_lag, terminated, terminated_lag) -> float:
    """A run's lag sensitivity over its episodes: ``mean(rmse_lag) / mean(rmse)``; infinite when
    an episode terminates with the lag and not without; NaN when nothing is finite."""
    rmse, rmse_lag = np.asarray(rmse, dtype=np.float64), np.asarray(rmse_lag, dtype=np.float64)
    if np.any(np.asarray(terminated_lag, dtype=bool) & ~np.asarray(terminated, dtype=bool)):
        return math.inf
    ok = np.isfinite(rmse) & np.isfinite(rmse_lag)
    if not ok.any() or rmse[ok].mean() <= 0.0:
        return float("nan")
    return float(rmse_lag[ok].mean() / rmse[ok].mean())


def run_verdict(saturation, high_frequency, rmse, rmse_lag, terminated, terminated_lag,
                thresholds: FlyableThresholds = FLYABLE) -> dict:
    """One run's flyable figures on one scenario from its per-episode values: the mean saturation
    share, the mean high-frequency share, the lag sensitivity, and which bounds they meet."""
    sat = float(np.nanmean(saturation)) if np.isfinite(saturation).any() else float("nan")
    hf = float(np.nanmean(high_frequency)) if np.isfinite(high_frequency).any() else float("nan")
    lag = lag_sensitivity(rmse, rmse_lag, terminated, terminated_lag)
    return {"saturation": sat, "high_frequency": hf, "lag_sensitivity": lag, **thresholds.check(sat, hf, lag)}
