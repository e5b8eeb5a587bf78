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

sys.path.insert(0, str(Path(__file__).resolve().parent))  # its two probe modules beside it, however it is loaded
from soak_files import fuzz_files  # noqa: E402 - policy-file and set-file probes (benchmarks/soak_files.py)
from soak_inputs import _jsonable, fuzz_inputs  # noqa: E402 - hostile env inputs (benchmarks/soak_inputs.py)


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
    from quad_gym.envs import layout as L  # quad_gym imports after main() put the checkout on sys.path
    from quad_gym.vehicle import P_OMEGA_MAX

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
    q = batch.state[:, L.STATE_QUAT]
    if np.any(np.abs(np.linalg.norm(q, axis=1) - 1.0) > 1e-9):
        problems["non_unit_quaternion"] += 1
    w = batch.state[:, L.STATE_ROTORS]
    if np.any(w < 0) or np.any(w > batch.params[:, P_OMEGA_MAX:P_OMEGA_MAX + 1] + 1e-9):
        problems["rotor_speed_out_of_range"] += 1


# --- main loop -------------------------------------------------------------------------------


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


if __name__ == "__main__":
    sys.exit(main())
