#!/usr/bin/env python
"""Soak test of QuadAGDI-v0: many short randomized fuzz episodes on the vector env.

Each *round* draws a random configuration (task, wind preset or random wind, parameter
randomization, action mode, control/physics rate, motor lag, initial noise, episode
length of 0.1-1 s), builds a ``QuadAGDIVectorEnv`` of ``--num-envs`` envs, resets it with
a random seed and a random (valid) initial state, and steps it with random actions
(uniform, bang-bang with huge magnitudes, hover plus noise, held random values) until
every env has finished about two episodes (same-step autoresets). It checks after
every step:

* observations, rewards, every numeric info value, ``final_obs`` and ``final_info``
  are finite; observations lie in the observation box;
* rewards obey the documented bounds (at most 1.2; at least -10.45 - 0.02 |Omega|);
* no ground penetration (z >= 0), unit quaternions, rotor speeds within [0, omega_max];
* no episode ends with the ``non_finite`` termination reason.

It also injects documented errors and checks that they are raised as documented: a
NaN/inf action in one env (``ValueError`` naming ``actions[i]``, no env moved), a
wrong-shape action batch and an invalid initial state (``ValueError``). Any other
exception is counted as a failure, with the configuration and seed needed to replay it.

Before the episodes, ``--inputs K`` hostile constructor and reset inputs are drawn
(randomization ranges far beyond +-0.3 and plants that cannot hover, rates from 1e-300 to
1e12 Hz, noise and hold times up to 1e308, numpy scalars, wrong types, unknown keywords,
broken reference controllers, bad seeds, step before reset). Each is judged against the
documented ranges (an independent oracle, e.g. the hover condition at the worst corner of
the ranges) and counted as a *named error* (a ``ValueError`` at construction naming the
argument), an *unnamed error* (another exception or a message that names nothing), a
*silent acceptance* (an invalid input accepted), a *late failure* (accepted, then an
exception at a later reset or step), a *false rejection* (a valid input refused) or a
*hang* (over ``--input-seconds``). Targets: 0 of every kind but named errors.

Writes a JSON summary (``--output``) and exits with status 1 when anything failed.

    python benchmarks/soak.py --episodes 20000 --seed 1 --output soak_results.json
    python benchmarks/soak.py --episodes 2000 --inputs 500 --output soak_results.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np


def _parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--episodes", type=int, default=100_000, help="completed episodes to run (default 100000)")
    p.add_argument("--seed", type=int, default=0, help="master seed: the whole soak is reproducible from it (default 0)")
    p.add_argument("--num-envs", type=int, default=64, help="envs per vector env (default 64)")
    p.add_argument("--output", default="soak_results.json", help="JSON results file (default soak_results.json)")
    p.add_argument("--max-seconds", type=float, default=None, help="stop after this wall time even if fewer episodes ran")
    p.add_argument("--no-residual", action="store_true", help="never use action_mode='residual' (needs baselines.agdi)")
    p.add_argument("--inject-rate", type=float, default=0.01,
                   help="per-step probability of injecting each kind of documented bad input (default 0.01)")
    p.add_argument("--max-failures", type=int, default=50, help="failures kept in the JSON file (default 50)")
    p.add_argument("--extreme-initial-states", action="store_true",
                   help="in 10%% of the rounds, use initial states that validation accepts but no vehicle reaches "
                        "(|v| up to 1e5 m/s, |Omega| up to 1e5 rad/s)")
    p.add_argument("--inputs", type=int, default=200,
                   help="hostile constructor/reset inputs to try before the episodes (default 200; 0 to skip)")
    p.add_argument("--input-seconds", type=float, default=20.0,
                   help="an input whose construction and short run take longer counts as a hang (default 20)")
    p.add_argument("--file-probes", type=int, default=0,
                   help="hostile policy-file and set-file probes to load before the episodes (default 0; needs "
                        "the rl extra): counted as named / silent / deep / hang")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    args = p.parse_args(argv)
    if args.episodes < 0 or args.num_envs < 1 or args.inputs < 0:
        p.error("--episodes and --inputs must be >= 0, --num-envs >= 1")
    return args


# --- random configurations -------------------------------------------------------------------


def _random_wind(rng, presets):
    if rng.random() < 0.8:
        return str(rng.choice(presets))
    return {
        "speed": float(rng.uniform(0, 12)),
        "direction_deg": float(rng.uniform(-180, 180)),
        "vertical": float(rng.uniform(-2, 2)),
        "random_direction": bool(rng.random() < 0.5),
        "gust_amplitude": float(rng.uniform(0, 5)),
        "gust_period": float(rng.uniform(0.5, 20)),
        "turbulence": str(rng.choice(["none", "light", "moderate", "severe"])),
    }


def _random_randomize(rng, presets, randomizable):
    u = rng.random()
    if u < 0.6:
        return str(rng.choice(presets))
    if u < 0.8:
        return float(rng.uniform(0, 0.3))
    names = rng.choice(randomizable, size=int(rng.integers(1, len(randomizable) + 1)), replace=False)
    out = {}
    for n in names:
        lo = float(rng.uniform(-0.25, 0.2))
        out[str(n)] = (lo, float(lo + rng.uniform(0, 0.05)))
    return out


def _random_config(rng, modes, task_names, wind_presets, rand_presets, randomizable, x4):
    control = float(rng.choice([50.0, 100.0, 200.0]))
    mult = int(rng.choice([1, 2, 5, 10]))
    physics = control * mult
    if physics > 2000:
        physics = control * 5
    return dict(
        task=str(rng.choice(task_names)),
        wind=_random_wind(rng, wind_presets),
        randomize=_random_randomize(rng, rand_presets, randomizable),
        action_mode=str(rng.choice(modes)),
        control_rate=control,
        physics_rate=physics,
        episode_length=float(rng.uniform(0.1, 1.0)),
        initial_noise=float(rng.choice([0.0, 0.2, 0.5, 1.0])),
        vehicle=x4.replace(motor_tau=float(rng.choice([0.0, 0.0, 0.02, 0.05]))),
        max_tilt_deg=float(rng.choice([90.0, 90.0, 60.0, 179.0])),
    )


def _random_initial_state(rng, omega_max):
    init = {}
    if rng.random() < 0.5:
        init["position"] = [float(rng.uniform(-5, 5)), float(rng.uniform(-5, 5)),
                            float(0.0 if rng.random() < 0.2 else rng.uniform(0, 20))]
    if rng.random() < 0.5:
        init["velocity"] = rng.uniform(-10, 10, 3).tolist()
    if rng.random() < 0.5:
        init["euler"] = [float(rng.uniform(-math.pi, math.pi)), float(rng.uniform(-math.pi / 2, math.pi / 2)),
                         float(rng.uniform(-math.pi, math.pi))]
    if rng.random() < 0.4:
        init["rates"] = rng.uniform(-15, 15, 3).tolist()
    if rng.random() < 0.3:
        init["rotors"] = rng.uniform(0, omega_max, 4).tolist()
    return init


def _invalid_initial_state(rng):
    return [
        {"position": [0.0, float("nan"), 1.0]},
        {"position": [0.0, 0.0, -0.5]},
        {"euler": [0.0, 2.0, 0.0]},
        {"velocity": [float("inf"), 0.0, 0.0]},
        {"rotors": [-5.0, 0.0, 0.0, 0.0]},
        {"attitude": [1.0, 0.0, 0.0, 0.0]},
        {"rates": [1.0, 2.0]},
    ][int(rng.integers(7))]


class _Policy:
    """Per-env random action generators (kind drawn per env per round)."""

    def __init__(self, rng, n, hover):
        self.rng, self.n, self.hover = rng, n, hover
        self.kind = rng.integers(0, 4, n)
        self.held = rng.uniform(-1, 1, (n, 4))

    def __call__(self):
        rng, n = self.rng, self.n
        a = np.empty((n, 4))
        k = self.kind
        m = k == 0
        a[m] = rng.uniform(-1.5, 1.5, (m.sum(), 4))
        m = k == 1
        a[m] = rng.choice([-1.0, 1.0], (m.sum(), 4)) * rng.choice([1.0, 3.0, 1e3, 1e12], (m.sum(), 1))
        m = k == 2
        a[m] = self.hover + rng.normal(0, 0.1, (m.sum(), 4))
        m = k == 3
        change = rng.random(n) < 0.05
        self.held[change] = rng.uniform(-1, 1, (change.sum(), 4))
        a[m] = self.held[m]
        return a


# --- checks ----------------------------------------------------------------------------------


def _numeric_leaves(d, prefix="infos"):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _numeric_leaves(v, f"{prefix}[{k!r}]")
        elif isinstance(v, np.ndarray) and v.dtype != object and v.dtype.kind in "fiub":
            yield f"{prefix}[{k!r}]", v


def _check_step(obs, rew, infos, space, batch, problems):
    if not np.all(np.isfinite(obs)):
        problems["nonfinite_obs"] += 1
    elif not (np.all(obs >= space.low) and np.all(obs <= space.high)):
        problems["obs_outside_box"] += 1
    if not np.all(np.isfinite(rew)):
        problems["nonfinite_reward"] += 1
    for _, v in _numeric_leaves(infos):
        if v.dtype.kind == "f" and not np.all(np.isfinite(v)):
            problems["nonfinite_info"] += 1
            break
    done = infos.get("_final_info")
    rates = infos["body_rates"].copy()
    if done is not None:
        rates[done] = infos["final_info"]["body_rates"][done]
        for i in np.flatnonzero(infos["_final_obs"]):
            if not np.all(np.isfinite(infos["final_obs"][i])):
                problems["nonfinite_final_obs"] += 1
        if np.any(infos["final_info"]["position"][done, 2] < 0):
            problems["ground_penetration"] += 1
    bound = -10.45 - 0.02 * np.linalg.norm(rates, axis=1) - 1e-9
    if np.any(rew > 1.2 + 1e-9) or np.any(rew < bound):
        problems["reward_out_of_bounds"] += 1
    if np.any(infos["position"][:, 2] < 0):
        problems["ground_penetration"] += 1
    q = batch.state[:, 6:10]
    if np.any(np.abs(np.linalg.norm(q, axis=1) - 1.0) > 1e-9):
        problems["non_unit_quaternion"] += 1
    w = batch.state[:, 13:17]
    if np.any(w < 0) or np.any(w > batch.params[:, 10:11] + 1e-9):
        problems["rotor_speed_out_of_range"] += 1


# --- main loop -------------------------------------------------------------------------------


# --- hostile inputs (issue 10): judged against the documented ranges ------------------------

_G = 9.81


def _can_hover(randomize_ranges, overrides, x4):
    """Independent oracle: the worst corner (heaviest, weakest rotors) still hovers."""
    m_hi = randomize_ranges.get("mass", (0.0, 0.0))[1]
    b_lo = randomize_ranges.get("b", (0.0, 0.0))[0]
    mass = overrides.get("mass", x4.mass * (1 + m_hi))
    b = overrides.get("b", x4.b * (1 + b_lo))
    omega_max = overrides.get("omega_max", x4.omega_max)
    return math.sqrt(mass * _G / (4 * b)) < omega_max


def _draw_input(rng, x4, randomizable):
    """One hostile input: (kind, kwargs or call, valid-by-documentation, names the error may give)."""
    k = int(rng.integers(14))
    if k == 0:  # a number f: +-f on mass, J, b, k, arm, drag
        f = float(rng.choice([rng.uniform(0, 1.2), -rng.uniform(0, 1), np.nan, np.inf]))
        f = np.float32(f) if rng.random() < 0.3 else f
        ok = math.isfinite(f) and 0 <= f < 1 and _can_hover({"mass": (-f, f), "b": (-f, f)}, {}, x4)
        return "randomize_number", {"randomize": f}, ok, ("randomize",)
    if k == 1:  # a dict of ranges, well beyond +-0.3, sometimes reversed
        names = rng.choice(randomizable, size=int(rng.integers(1, 4)), replace=False)
        ranges = {}
        for n in names:
            lo, hi = sorted(rng.uniform(-1.3, 1.3, 2).tolist())
            if rng.random() < 0.1:
                lo, hi = hi, lo
            ranges[str(n)] = (lo, hi)
        ok = all(-1 < lo <= hi for lo, hi in ranges.values()) and _can_hover(ranges, {}, x4)
        return "randomize_ranges", {"randomize": ranges}, ok, ("randomize",)
    if k == 2:  # a harsh preset with a lowered rotor limit
        om = float(rng.uniform(850, 1400))
        ok = _can_hover({"mass": (-0.3, 0.3), "b": (-0.3, 0.3)}, {"omega_max": om}, x4) and om > x4.hover_omega
        return "uniform30_omega_max", {"randomize": "uniform30", "plant_overrides": {"omega_max": om}}, ok, \
            ("randomize", "plant_overrides", "omega_max")
    if k == 3:  # rates from 1e-300 to 1e12 Hz
        cr = float(10 ** rng.uniform(-300, 12)) if rng.random() < 0.5 else float(rng.choice([1.0, 50.0, 100.0, 1e4, 2e4]))
        pr = cr * int(rng.choice([1, 2, 5, 10, 10**6]))
        if rng.random() < 0.3:
            cr, pr = np.float32(cr), np.float32(pr)
        ok = 1 <= float(cr) <= 1e4 and float(pr) <= 1e5 and math.isfinite(float(pr))
        return "rates", {"control_rate": cr, "physics_rate": pr}, ok, ("control_rate", "physics_rate")
    if k == 4:  # initial noise up to 1e308
        v = float(10 ** rng.uniform(-3, 308)) * (1 if rng.random() < 0.9 else -1)
        return "initial_noise", {"initial_noise": v}, 0 <= v <= 2.5 * math.pi, ("initial_noise",)
    if k == 5:  # waypoint hold times up to 1e308
        h = float(10 ** rng.uniform(-1, 308))
        duration = 1.0 + 4 * h + 30  # start hold + 4 holds + flight (~30 s): the episode length
        return "waypoint_hold", {"task": "waypoints", "task_options": {"hold": h}}, duration <= 1e7, \
            ("duration", "hold")
    if k == 6:
        v = float(10 ** rng.uniform(-5, 300))
        return "episode_length", {"episode_length": v}, v <= 1e7, ("episode_length",)
    if k == 7:  # wrong types and shapes
        key, val = [("world_box", 5), ("world_box", "ab"), ("world_box", (1.0, 2.0, 3.0)), ("world_box", (np.nan, 1.0)),
                    ("task_options", 5), ("task_options", [1]), ("plant_overrides", [1]), ("plant_overrides", 3),
                    ("action_mode", 3), ("max_tilt_deg", "90"), ("max_tilt_deg", 200.0), ("residual_scale", 2.0),
                    ("vehicle", 3), ("vehicle", "nope"), ("vehicle", {"weight": 3.0}), ("task", 7),
                    ("wind", 3.5), ("randomize", [0.1])][int(rng.integers(18))]
        return f"wrong_type_{key}", {key: val}, False, (key,)
    if k == 8:  # unknown keyword
        name = str(rng.choice(["foo", "physics_hz", "render", "max_episode_step", "seed"]))
        return "unknown_kwarg", {name: 1}, False, (name,)
    if k == 9:  # broken reference controllers
        class _NoCompute:
            def __init__(self, vehicle, dt, num_envs):
                pass

        class _Shape(_NoCompute):
            def reset(self, mask=None):
                pass

            def compute(self, measured, reference):
                return np.zeros(3)

        rc = [5, None, "no_such_controller", "no.such.module:X", lambda **kw: None, lambda vehicle: None,
              _NoCompute, _Shape][int(rng.integers(8))]
        return "reference_controller", {"action_mode": "residual", "reference_controller": rc}, False, \
            ("reference_controller",)
    if k == 10:  # numpy scalars everywhere: valid
        return "numpy_scalars", {"randomize": np.float32(0.1), "control_rate": np.float32(100),
                                 "physics_rate": np.int64(500), "initial_noise": np.float64(0.2)}, True, ()
    if k == 11:  # vector env seeds
        seed = [-1, [None, 1], np.uint64(2**64 - 1), [0], [0, 1, 2, 3], 1.5, "7", [0, -2], 2**70, 2**63 - 16,
                np.uint64(2**63 - 1)][int(rng.integers(11))]
        # documented: every env's seed s + i (16 envs) in [0, 2**63)
        ok = (isinstance(seed, (int, np.integer)) and 0 <= int(seed) <= 2**63 - 16)
        return "vector_seed", {"_seed": seed}, ok, ("seed",)
    if k == 12:  # step before reset
        return "step_before_reset", {"_step_first": True}, False, ("reset",)
    # valid plain configurations, to catch false rejections
    r = float(rng.uniform(0, 0.3))
    return "valid_config", {"randomize": r, "task": str(rng.choice(["hover", "helix", "random", "waypoints"])),
                            "initial_noise": float(rng.uniform(0, 1))}, True, ()


class _Timeout(Exception):
    pass


def fuzz_inputs(rng, count, seconds, x4, randomizable, venv_cls):
    """Try ``count`` hostile inputs; returns the counts and up to 20 examples per outcome."""
    import signal

    counts = Counter()
    kinds = Counter()
    examples = {}

    def alarm(signum, frame):
        raise _Timeout()

    old = signal.signal(signal.SIGALRM, alarm)
    try:
        for _ in range(count):
            kind, kw, valid, names = _draw_input(rng, x4, randomizable)
            kinds[kind] += 1
            seed = kw.pop("_seed", 0)
            step_first = kw.pop("_step_first", False)
            outcome, detail = None, ""
            signal.setitimer(signal.ITIMER_REAL, seconds)
            try:
                try:
                    # Short episodes, so the run below crosses several resets; but a task's own
                    # duration is the episode length when the input is about that duration.
                    short = {} if kind == "waypoint_hold" else {"episode_length": 0.05}
                    env = venv_cls(num_envs=16, autoreset_mode="SameStep", **{**short, **kw})
                except ValueError as e:
                    named = not names or any(n in str(e) for n in names)
                    outcome = ("named_errors" if named else "unnamed_errors") if not valid else "false_rejections"
                    detail = str(e)[:200]
                except Exception as e:  # noqa: BLE001
                    outcome, detail = ("unnamed_errors" if not valid else "false_rejections"), f"{type(e).__name__}: {e}"[:200]
                if outcome is None:
                    if step_first:
                        try:
                            env.step(np.zeros((16, 4)))
                            outcome = "silent_acceptances"
                        except RuntimeError as e:
                            outcome, detail = "named_errors", str(e)[:200]
                    else:
                        try:
                            env.reset(seed=seed)
                        except ValueError as e:
                            named = any(n in str(e) for n in names)
                            outcome = ("named_errors" if named else "unnamed_errors") if not valid else "false_rejections"
                            detail = str(e)[:200]
                        except Exception as e:  # noqa: BLE001
                            outcome, detail = ("unnamed_errors" if not valid else "false_rejections"), \
                                f"{type(e).__name__}: {e}"[:200]
                if outcome is None:
                    try:  # accepted: it must keep running (resets draw new plants every episode)
                        for _ in range(4):
                            for _ in range(6):
                                env.step(np.zeros((16, 4)))
                            env.reset()
                        outcome = "accepted_valid" if valid else "silent_acceptances"
                    except _Timeout:
                        raise
                    except Exception as e:  # noqa: BLE001
                        outcome, detail = "late_failures", f"{type(e).__name__}: {e}"[:200]
            except _Timeout:
                outcome, detail = "hangs", f"over {seconds} s"
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
            counts[outcome] += 1
            if outcome != "accepted_valid" and outcome != "named_errors" or len(examples.get(outcome, [])) < 3:
                ex = examples.setdefault(outcome, [])
                if len(ex) < 20:
                    ex.append({"kind": kind, "input": _jsonable({**kw, **({"seed": seed} if kind == "vector_seed" else {})}),
                               "detail": detail})
    finally:
        signal.signal(signal.SIGALRM, old)
    return {"inputs_tried": count, "by_kind": dict(kinds), **{k: counts[k] for k in
            ("named_errors", "unnamed_errors", "silent_acceptances", "late_failures", "false_rejections", "hangs",
             "accepted_valid")}, "examples": examples}


# --- policy-file and set-file probes (issue 27) -------------------------------------------------
# Each probe copies a shipped run folder (or builds a two-run set) and spoils one thing: a file
# replaced by a device, a FIFO, a folder, nothing, a truncated / random / oversized file; one
# JSON value made invalid; a config naming code shipped beside it; a set's runs malformed,
# duplicated, out of the set or of mixed interfaces. Every probe is invalid by construction, so
# loading it must end in one line naming the file: a *named* error. A *silent* load (or code from
# the folder running), a *deep* error (another type, several lines, or the file not named) and a
# *hang* (over --input-seconds) are failures.
_BAD_JSON = {
    "config.json": {"reference_controller": ["payload:ctrl", "os:system", "nope", 5, None], "algo": ["dqn", None],
                    "net_arch": [[], "x", [0], [2**40]], "norm_obs": ["yes", 1], "action_mode": ["fly", 3],
                    "gamma": [2.0, "x", None], "task": ["", 5, "nope"], "obs_error_integral": [-1.0, "x"],
                    "total_timesteps": [-5, 1.5], "env_options": [[], "x"]},
    "policy.json": {"policy_kwargs": [None, [], "x", {"net_arch": {"pi": [10**5, 10**5], "vf": [64, 64]}},
                                      {"net_arch": {"pi": [128, 128], "vf": [64, 64]}}, {"net_arch": "x"}],
                    "observation_space": [None, "x", {"shape": [10**9]}, {"shape": [33], "dtype": "object"}],
                    "action_space": [{"shape": [5], "dtype": "float32", "low": [-1] * 5, "high": [1] * 5}, None],
                    "algo": ["dqn", None], "policy_class": ["os.system", None], "format": ["x", None],
                    "actor": ["x", {"layers": 5}, {"layers": [["nope", None, "Tanh"]]}]},
    "obs_norm.json": {"epsilon": [0, -1, 2.0, "x", None], "clip_obs": [0, -5, 1e9, "10"], "mean": [[0.0] * 3, None, "x"],
                      "var": [[-1.0] * 33, None], "norm_obs": ["yes", 1, None], "count": [-1, "x"]},
}
_POLICY_FILES = ("config.json", "policy.json", "obs_norm.json", "policy.safetensors")


def _spoil_file(rng, path: Path) -> str:
    """Replace ``path`` by something that is not a valid file of its kind; returns what."""
    import os

    kind = str(rng.choice(["dev_zero", "dev_null", "fifo", "folder", "missing", "empty", "truncated", "random",
                           "oversized"]))
    data = path.read_bytes()
    path.unlink()
    if kind == "dev_zero":
        path.symlink_to("/dev/zero")
    elif kind == "dev_null":
        path.symlink_to("/dev/null")
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "folder":
        path.mkdir()
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":
        path.write_bytes(data[: int(rng.integers(1, max(2, len(data) - 1)))])
    elif kind == "random":
        path.write_bytes(rng.bytes(int(rng.integers(1, 4096))))
    elif kind == "oversized":
        with open(path, "wb") as f:  # sparse, past every cap
            f.truncate((1 << 30) + 1)
    return f"{path.name}: {kind}"


def _policy_probe(rng, folder: Path, marker: Path) -> tuple[str, Path]:
    """Spoil a copy of a run folder; returns (description, what to load)."""
    kind = str(rng.choice(["file", "json", "code"], p=[0.35, 0.55, 0.10]))
    if kind == "file":
        name = str(rng.choice([f for f in _POLICY_FILES if f != "obs_norm.json" or rng.random() < 0.5]))
        return _spoil_file(rng, folder / name), folder
    name = "config.json" if kind == "code" else str(rng.choice(list(_BAD_JSON)))
    d = json.loads((folder / name).read_text())
    key = "reference_controller" if kind == "code" else str(rng.choice(list(_BAD_JSON[name])))
    values = _BAD_JSON[name][key]
    value = "payload:ctrl" if kind == "code" else values[int(rng.integers(len(values)))]
    if isinstance(d.get(key), dict) and isinstance(value, dict):
        value = {**d[key], **value}
    d[key] = value
    (folder / name).write_text(json.dumps(d))
    (folder / "payload.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\nctrl = object\n")
    return f"{name}: {key} = {json.dumps(value)[:80]}", folder


def _set_probe(rng, root: Path, base_config) -> tuple[str, Path]:
    """A two-run set with one thing wrong; returns (description, set folder)."""

    d = root / "set"
    for run, cfg in (("r1", {}), ("r2", {})):
        (d / run).mkdir(parents=True)
        base_config.replace(**cfg).to_json(d / run / "config.json")
    runs: object = ["r1", "r2"]
    kind = str(rng.choice(["runs", "set_file", "outside", "mixed"]))
    what = kind
    if kind == "runs":
        runs = [["r1", "r1"], "r1", {"r1": 1}, [f"r{k}" for k in range(1001)], ["../r1"], ["r\x00"], [".."], [],
                ["gone"], [1], None][int(rng.integers(11))]
        what = f"runs = {json.dumps(runs)[:60]}"
    elif kind == "outside":
        outside = root / "outside"
        base_config.to_json((outside.mkdir() or outside) / "config.json")
        if rng.random() < 0.5:
            import shutil

            shutil.rmtree(d / "r2")
            (d / "r2").symlink_to(outside)
            what = "run r2 is a link out of the set"
        else:
            (d / "r2" / "config.json").unlink()
            (d / "r2" / "config.json").symlink_to(outside / "config.json")
            what = "r2/config.json is a link out of the set"
    elif kind == "mixed":
        change = [{"action_mode": "wrench"}, {"residual": True}, {"obs_error_integral": 0.5},
                  {"action_time_constant": 0.05, "action_filter_order": 2}][int(rng.integers(4))]
        base_config.replace(**change).to_json(d / "r2" / "config.json")
        what = f"mixed: r2 {change}"
    (d / "set.json").write_text(json.dumps({"runs": runs}))
    if kind == "set_file":
        what = _spoil_file(rng, d / "set.json")
        if what.endswith(("missing",)):  # no set.json: not a set at all; load_set must still name it
            pass
    return what, d


def fuzz_files(rng, count: int, seconds: float) -> dict:
    """``count`` policy-file and set-file probes; counts ``named`` / ``silent`` / ``deep`` / ``hangs``."""
    import shutil
    import signal
    import tempfile

    from quad_gym.train import __file__ as train_init
    from quad_gym.train.config import TrainConfig
    from quad_gym.train.inference.policy import load_policy
    from quad_gym.train.inference.sets import load_set

    base_run = Path(train_init).resolve().parent / "policies" / "ppo_hover_fast" / "seed0"
    base_config = TrainConfig(task="hover", wind="none", randomize="none")
    out = Counter()
    examples: dict = {}

    class _Hang(Exception):
        pass

    def alarm(*_):
        raise _Hang()

    previous = signal.signal(signal.SIGALRM, alarm)
    with tempfile.TemporaryDirectory(prefix="soak_files_") as tmp:
        for k in range(count):
            root = Path(tmp) / f"p{k}"
            root.mkdir()
            marker = root / "payload_ran"
            policy = rng.random() < 0.6
            if policy:
                shutil.copytree(base_run, root / "run")
                what, target = _policy_probe(rng, root / "run", marker)
            else:
                what, target = _set_probe(rng, root, base_config)
            t0 = time.perf_counter()
            signal.setitimer(signal.ITIMER_REAL, seconds)
            try:
                if policy:
                    pol = load_policy(target)
                    pol.act(np.zeros((1, pol.observation_size), dtype=np.float32))
                else:
                    load_set(target)
                outcome, detail = "silent", "loaded"
            except _Hang:
                outcome, detail = "hangs", f"over {seconds} s"
            except Exception as e:  # noqa: BLE001 - judged below
                msg = str(e)
                named = isinstance(e, (ValueError, OSError)) and "\n" not in msg and str(target) in msg
                outcome, detail = ("named" if named else "deep"), f"{type(e).__name__}: {msg}"[:240]
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
            if marker.exists():
                outcome, detail = "silent", "code shipped in the folder ran"
                out["code_ran"] += 1
            out[outcome] += 1
            out["policy_probes" if policy else "set_probes"] += 1
            if outcome != "named" or len(examples.get(outcome, [])) < 3:
                examples.setdefault(outcome, []).append({"probe": what, "detail": detail,
                                                         "seconds": round(time.perf_counter() - t0, 3)})
            shutil.rmtree(root, ignore_errors=True)
    signal.signal(signal.SIGALRM, previous)
    return {"probes_tried": count, **{key: out[key] for key in ("named", "silent", "deep", "hangs", "code_ran",
                                                                "policy_probes", "set_probes")},
            "examples": {k: v[:10] for k, v in examples.items()}}


def main(argv=None) -> int:
    args = _parse(argv)
    try:
        import quad_gym  # noqa: F401
    except ImportError:  # run from a checkout without `pip install -e .`
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        import quad_gym  # noqa: F401
    from quad_gym.envs.kernel import REASONS
    from quad_gym.envs.vector_env import QuadAGDIVectorEnv
    from quad_gym.randomization import RANDOMIZABLE, RANDOMIZATION_PRESETS
    from quad_gym.tasks import TASK_NAMES
    from quad_gym.vehicle import X4_FLYER
    from quad_gym.wind import WIND_PRESETS

    modes = ["rotors", "wrench"]
    residual_note = "disabled by --no-residual"
    if not args.no_residual:
        try:
            import quad_gym.baselines.agdi  # noqa: F401

            modes.append("residual")
            residual_note = "enabled (baselines.agdi:AGDI)"
        except Exception as e:  # noqa: BLE001 - report why residual mode is not soaked
            residual_note = f"skipped: baselines.agdi not importable ({type(e).__name__}: {e})"

    rng = np.random.default_rng(args.seed)
    hover = 2.0 * (X4_FLYER.hover_omega - X4_FLYER.omega_min) / (X4_FLYER.omega_max - X4_FLYER.omega_min) - 1.0
    totals = Counter()
    reasons = Counter()
    problems = Counter()
    by_config = {"task": Counter(), "action_mode": Counter(), "wind": Counter(), "randomize": Counter()}
    failures = []
    t0 = time.perf_counter()
    last_print = t0
    n = args.num_envs
    rnd = 0

    current = {"init": None}

    inputs = None
    if args.inputs:
        inputs = fuzz_inputs(np.random.default_rng([args.seed, 1]), args.inputs, args.input_seconds, X4_FLYER,
                             list(RANDOMIZABLE), QuadAGDIVectorEnv)
        bad = sum(inputs[k] for k in ("unnamed_errors", "silent_acceptances", "late_failures", "false_rejections", "hangs"))
        totals["failures"] += bad
        if not args.quiet:
            print(f"inputs: {inputs['inputs_tried']} tried, {inputs['named_errors']} named errors, "
                  f"{inputs['accepted_valid']} valid accepted; unnamed errors {inputs['unnamed_errors']}, silent "
                  f"acceptances {inputs['silent_acceptances']}, late failures {inputs['late_failures']}, false "
                  f"rejections {inputs['false_rejections']}, hangs {inputs['hangs']}", flush=True)

    files = None
    if args.file_probes:
        files = fuzz_files(np.random.default_rng([args.seed, 2]), args.file_probes, args.input_seconds)
        totals["failures"] += files["silent"] + files["deep"] + files["hangs"]
        if not args.quiet:
            print(f"file probes: {files['probes_tried']} tried ({files['policy_probes']} policy, {files['set_probes']} "
                  f"set): {files['named']} named, {files['silent']} silent, {files['deep']} deep, {files['hangs']} "
                  f"hangs", flush=True)

    def fail(kind, cfg, seed, detail):
        totals["failures"] += 1
        if len(failures) < args.max_failures:
            failures.append({"kind": kind, "round": rnd, "seed": seed, "config": _jsonable(cfg),
                             "initial_state": current["init"], "num_envs": n, "detail": detail})

    while totals["episodes"] < args.episodes:
        if args.max_seconds is not None and time.perf_counter() - t0 > args.max_seconds:
            totals["stopped_by_time_limit"] = 1
            break
        rnd += 1
        cfg = _random_config(rng, modes, list(TASK_NAMES), list(WIND_PRESETS), list(RANDOMIZATION_PRESETS),
                             list(RANDOMIZABLE), X4_FLYER)
        seed = int(rng.integers(2**31))
        try:
            env = QuadAGDIVectorEnv(num_envs=n, autoreset_mode="SameStep", **cfg)
        except ValueError:
            # A random configuration may be invalid (e.g. a plant that cannot hover): that is a
            # documented error, as long as it is a ValueError.
            totals["rejected_configs"] += 1
            continue
        except Exception:  # noqa: BLE001
            fail("exception_in_constructor", cfg, seed, traceback.format_exc(limit=4))
            problems["exceptions"] += 1
            continue
        b = env.batch
        try:
            init = _random_initial_state(rng, X4_FLYER.omega_max) if rng.random() < 0.7 else None
            if args.extreme_initial_states and rng.random() < 0.1:
                init = dict(init or {})
                scale = 10.0 ** rng.uniform(2, 5)
                init["velocity" if rng.random() < 0.5 else "rates"] = (rng.uniform(-1, 1, 3) * scale).tolist()
                totals["extreme_rounds"] += 1
            current["init"] = init
            obs, infos = env.reset(seed=seed, options={"initial_state": init} if init else None)
            before = Counter(problems)
            _check_step(obs, np.zeros(n), infos, env.single_observation_space, b, problems)
            policy = _Policy(rng, n, hover)
            steps = 2 * b.max_steps + 1
            for _ in range(steps):
                # Documented bad inputs: must raise ValueError and move nothing.
                if rng.random() < args.inject_rate:
                    bad = policy()
                    i = int(rng.integers(n))
                    bad[i, int(rng.integers(4))] = rng.choice([np.nan, np.inf, -np.inf])
                    snap = b.state.copy()
                    try:
                        env.step(bad)
                        fail("nonfinite_action_accepted", cfg, seed, f"env {i}")
                    except ValueError as e:
                        totals["documented_errors"] += 1
                        if f"actions[{i}]" not in str(e) or not np.array_equal(snap, b.state):
                            fail("nonfinite_action_wrong_error_or_moved", cfg, seed, str(e))
                if rng.random() < args.inject_rate:
                    try:
                        env.step(np.zeros((n + 1, 4)))
                        fail("wrong_shape_accepted", cfg, seed, "")
                    except ValueError:
                        totals["documented_errors"] += 1
                a = policy()
                obs, rew, term, trunc, infos = env.step(a)
                totals["env_steps"] += n
                _check_step(obs, rew, infos, env.single_observation_space, b, problems)
                done = term | trunc
                if done.any():
                    codes = infos["final_info"]["termination_code"][done]
                    for c in codes:
                        reasons[REASONS[int(c)]] += 1
                        if REASONS[int(c)] == "non_finite":
                            problems["non_finite_termination"] += 1
                    totals["episodes"] += int(done.sum())
                    totals["terminated"] += int(term.sum())
                    totals["truncated"] += int(trunc.sum())
            # An invalid initial state at reset is a documented ValueError.
            if rng.random() < 0.2:
                try:
                    env.reset(options={"initial_state": _invalid_initial_state(rng)})
                    fail("invalid_initial_state_accepted", cfg, seed, "")
                except ValueError:
                    totals["documented_errors"] += 1
            new = Counter(problems)
            new.subtract(before)
            for kind, count in new.items():
                if count > 0:
                    fail(kind, cfg, seed, f"{count} step(s) in this round")
        except Exception as e:  # noqa: BLE001 - anything undocumented is a finding
            problems["exceptions"] += 1
            fail(f"exception:{type(e).__name__}", cfg, seed, traceback.format_exc(limit=6))
        totals["rounds"] += 1
        by_config["task"][cfg["task"]] += 1
        by_config["action_mode"][cfg["action_mode"]] += 1
        by_config["wind"][cfg["wind"] if isinstance(cfg["wind"], str) else "custom"] += 1
        r = cfg["randomize"]
        by_config["randomize"][r if isinstance(r, str) else ("float" if isinstance(r, float) else "dict")] += 1
        now = time.perf_counter()
        if not args.quiet and now - last_print > 5:
            last_print = now
            print(f"[{now - t0:6.1f} s] rounds {totals['rounds']}, episodes {totals['episodes']}/{args.episodes}, "
                  f"env-steps {totals['env_steps']}, failures {totals['failures']}", flush=True)

    elapsed = time.perf_counter() - t0
    nonfinite = sum(problems[k] for k in ("nonfinite_obs", "nonfinite_reward", "nonfinite_info", "nonfinite_final_obs"))
    result = {
        "command": " ".join([sys.executable, *sys.argv]),
        "args": vars(args),
        "residual_mode": residual_note,
        "elapsed_s": round(elapsed, 2),
        "env_steps_per_s": round(totals["env_steps"] / elapsed, 1) if elapsed > 0 else None,
        "totals": dict(totals),
        "termination_reasons": dict(reasons),
        "nan_inf_steps": nonfinite,
        "exceptions": problems["exceptions"],
        "problems": {k: v for k, v in problems.items() if v},
        "rounds_by_config": {k: dict(v) for k, v in by_config.items()},
        "inputs": inputs,
        "files": files,
        "failures": failures,
        "ok": totals["failures"] == 0,
    }
    with open(args.output, "w") as f:
        json.dump(result, f, indent=2, default=str)
    print(f"soak: {totals['episodes']} episodes, {totals['env_steps']} env-steps, {totals['rounds']} rounds "
          f"({totals['rejected_configs']} configs rejected as invalid) in {elapsed:.1f} s")
    print(f"      termination reasons: {dict(reasons)}")
    print(f"      documented errors raised correctly: {totals['documented_errors']}")
    print(f"      NaN/inf steps: {nonfinite}; undocumented exceptions: {problems['exceptions']}; "
          f"other problems: {dict((k, v) for k, v in problems.items() if v and not k.startswith('nonfinite'))}")
    print(f"      residual mode: {residual_note}")
    print(f"      {'OK' if result['ok'] else 'FAILED'}; results in {args.output}")
    return 0 if result["ok"] else 1


def _jsonable(cfg):
    out = {}
    for k, v in cfg.items():
        if hasattr(v, "as_dict"):
            v = v.as_dict()
        elif isinstance(v, (np.floating, np.integer)):
            v = f"np.{type(v).__name__}({v})"
        elif callable(v):
            v = repr(v)
        out[k] = v
    return out


if __name__ == "__main__":
    sys.exit(main())
