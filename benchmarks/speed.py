#!/usr/bin/env python
"""Throughput of quad_gym: single env, batched env, controllers, and peer simulators.

Everything is measured in ONE run, side by side: the cases are timed in interleaved
passes (pass 1 of every case, then pass 2 of every case, ...), so that a machine shared
with other work slows all of them alike and the ratios stay meaningful. The last pass
runs after the peers, so the table also shows whether the machine changed during the run
(``spread``). Rates are reported per CPU-second of this process (``cpu``, robust to
other processes taking the cores) and per wall-clock second (``wall``); targets are
judged on both.

    python benchmarks/speed.py                 # everything (about 1.5 minutes on 2 cores)
    python benchmarks/speed.py --quick         # short chunks, 2 passes, N=65536 smoke
    python benchmarks/speed.py --no-peers      # skip PyFlyt / RotorPy

Peers (``PyFlyt``, ``rotorpy``) are looked for in ``--peer-python`` (default: the
``QUAD_GYM_PEER_PYTHON`` environment variable, else ``/work/peers-venv/bin/python`` if
it exists, else this interpreter). They live in their own virtual environment because
PyFlyt pins ``numpy<2`` (see ``benchmarks/README.md``). A peer that is not installed
or fails is reported with the reason, never with a number.

Writes ``benchmarks/results/throughput-<UTC time>.json`` (and ``latest.json``) with the
machine, the versions, the command line, every pass of every case, the targets and,
for a missed target, what limits it (a measured breakdown and a pyinstrument profile).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import resource
import shutil
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from speed_limits import (ANALYSIS, Case, _random_actions, _time_per_call, child_big, default_peer_python,
                          machine_info, profile_case, run_big, run_peer, single_env_breakdown, versions)

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))

RESULTS_DIR = ROOT / "benchmarks" / "results"
DEFAULT_SIZES = (1, 16, 256, 1024, 4096)
BIG_N = 65536

#: name -> (case key, kind, threshold, unit); kind "min": rate >= threshold, "min_wall": the same on
#: the wall clock alone, "max_us": microseconds per call <= threshold.
TARGETS = {
    "batched env >= 1,000,000 env-steps/s at N=4096 (random actions)": ("vec_n4096", "min", 1_000_000, "env-steps/s"),
    "batched AGDI >= 1,000,000 calls/s at N=4096": ("ctrl_agdi_n4096", "min", 1_000_000, "calls/s"),
    "batched env, sensors + latency on, >= 800,000 env-steps/s at N=4096":
        ("vec_n4096_sensors_latency", "min", 800_000, "env-steps/s"),
    # issue 29: 1.5M at N = 4096; on two threads the CPU seconds add up, so the wall clock judges it
    "batched env, threads=2, >= 1,500,000 env-steps/s per wall-clock second at N=4096 (random actions)":
        ("vec_n4096_threads2", "min_wall", 1_500_000, "env-steps/s"),
    "single env >= 50,000 steps/s through gym.make": ("single_default", "min", 50_000, "steps/s"),
    "one AGDI call <= 20 us (N=1)": ("ctrl_agdi_n1", "max_us", 20.0, "us/call"),
    "random-task draw <= 50 us per reset whatever the duration (1e6 s)": ("task_random_1e6s", "max_us", 50.0, "us/call"),
}


CHUNK_S = 0.4


# ---------------------------------------------------------------------------------------
# Our cases
# ---------------------------------------------------------------------------------------
def single_env_case(key, label, **kwargs):
    import gymnasium as gym

    import quad_gym  # noqa: F401  (registers QuadAGDI-v0)

    env = gym.make("QuadAGDI-v0", **kwargs)
    env.reset(seed=0)
    acts = _random_actions(np.random.default_rng(1), (4,), 4096)
    state = {"i": 0, "resets": 0, "steps": 0}

    def run(k):
        i = state["i"]
        step, reset = env.step, env.reset
        resets = 0
        for _ in range(k):
            _, _, term, trunc, _ = step(acts[i & 4095])
            i += 1
            if term or trunc:
                reset()
                resets += 1
        state["i"] = i
        state["resets"] += resets
        state["steps"] += k
        return k

    def extra():
        return {"resets_per_step": state["resets"] / max(state["steps"], 1)}

    return Case(key, label, "steps/s", run, 1, "single env (gym.make)",
                note="random actions in [-1, 1], autoreset by the loop (reset time included)", extra=extra)


def vector_env_case(key, label, n, actions="random", warmup=300, autoreset_mode="SameStep", **kwargs):
    """``autoreset_mode`` "SameStep" (the default cases), "NextStep" or "Disabled" (the loop
    then resets the finished envs with ``reset(options={"reset_mask": ...})``, as a user would)."""
    import gymnasium as gym

    import quad_gym  # noqa: F401

    env = gym.make_vec("QuadAGDI-v0", num_envs=n, vectorization_mode="vector_entry_point",
                       autoreset_mode=autoreset_mode, **kwargs)
    env.reset(seed=0)
    rng = np.random.default_rng(2)
    pool = max(2, min(16, 65536 // n))
    disabled = autoreset_mode == "Disabled"
    if actions == "random":
        acts = _random_actions(rng, (n, 4), pool)
        note = f"random actions in [-1, 1] ({autoreset_mode} autoreset included)"
    else:  # near hover: few resets, isolates the per-step cost
        hover = float(env.unwrapped.batch.hover_action[0]) if hasattr(env, "unwrapped") else 0.384
        acts = [(hover + rng.normal(0.0, 0.01, (n, 4))).astype(np.float32) for _ in range(pool)]
        note = "actions hover +- 0.01 (almost no resets): per-step cost without autoreset"
    # Warm up past the first, synchronised episode ends (all envs start together), so the
    # autoreset rate is the steady one of random actions (~1 % of envs per step).
    for i in range(warmup if actions == "random" else 0):
        _, _, term, trunc, _ = env.step(acts[i % pool])
        if disabled and (term.any() or trunc.any()):
            env.reset(options={"reset_mask": term | trunc})
    state = {"i": 0, "resets": 0, "steps": 0}

    def run(k):
        i = state["i"]
        resets = 0
        step = env.step
        for _ in range(k):
            _, _, term, trunc, _ = step(acts[i % pool])
            i += 1
            ended = int(np.count_nonzero(term) + np.count_nonzero(trunc))
            resets += ended
            if disabled and ended:
                env.reset(options={"reset_mask": term | trunc})
        state["i"] = i
        state["resets"] += resets
        state["steps"] += k
        return k * n

    def extra():
        return {"num_envs": n, "resets_per_step": state["resets"] / max(state["steps"], 1)}

    return Case(key, label, "env-steps/s", run, n, "batched env (make_vec)", note=note, extra=extra)


def render_case(key, label, warmup=700, **kwargs):
    """``env.render()`` of an rgb_array env with the path buffer full (600 points drawn)."""
    import gymnasium as gym

    import quad_gym  # noqa: F401

    env = gym.make("QuadAGDI-v0", render_mode="rgb_array", action_mode="residual", **kwargs)
    env.reset(seed=0)
    zero = np.zeros(4, np.float32)
    for _ in range(warmup):  # AGDI flies (zero residual); fills the drawn path
        env.step(zero)

    def run(k):
        render = env.render
        for _ in range(k):
            render()
        return k

    return Case(key, label, "frames/s", run, 1, "rendering (rgb_array, 480x960)",
                note="env.render() with the drawn path full (600 steps); Pillow ImageDraw")


def kernel_case(key, label, n, **kwargs):
    """The fused kernel alone (``QuadBatch.step``): no Python around it, no resets."""
    import gymnasium as gym

    import quad_gym  # noqa: F401

    env = gym.make_vec("QuadAGDI-v0", num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode="SameStep", **kwargs)
    env.reset(seed=0)
    b = env.unwrapped.batch if hasattr(env, "unwrapped") else env.batch
    act = np.full((n, 4), float(b.hover_action[0]))

    def run(k):
        step = b.step
        for _ in range(k):
            step(act)
        return k * n

    return Case(key, label, "env-steps/s", run, n, "fused kernel (QuadBatch.step)",
                note="hover actions, states not reset; no obs/info copies, no autoreset")


def reset_case(key, label, **kwargs):
    """``env.reset()`` of the single env (the whole reset: plant, task, wind, first observation)."""
    import gymnasium as gym

    import quad_gym  # noqa: F401  (registers QuadAGDI-v0)

    env = gym.make("QuadAGDI-v0", **kwargs)
    env.reset(seed=0)

    def run(k):
        for _ in range(k):
            env.reset()
        return k

    return Case(key, label, "calls/s", run, 1, "single env reset")


def task_draw_case(key, label, task, **options):
    """One episode's task parameters (``TaskSpec.sample_params``), the task's share of a reset."""
    from quad_gym.tasks import make_task

    spec = make_task(task, **options)
    rng = np.random.default_rng(0)

    def run(k):
        for _ in range(k):
            spec.sample_params(rng)
        return k

    return Case(key, label, "calls/s", run, 1, "single env reset")


def controller_cases(sizes=(1, 4096)):
    """Every registered controller (quad_gym.plugins) on states of the default env."""
    import gymnasium as gym

    import quad_gym  # noqa: F401
    from quad_gym import plugins
    from quad_gym.envs import layout as L

    ctrls = []
    for name in plugins.controller_names():
        try:
            ctrls.append((name, plugins.controller_class(name)))
        except Exception as e:  # noqa: BLE001 - a controller that does not load is reported, not fatal
            SKIPPED.append({"case": f"controller {name}", "reason": f"{type(e).__name__}: {e}"})
    nmax = max(sizes)
    env = gym.make_vec("QuadAGDI-v0", num_envs=nmax, vectorization_mode="vector_entry_point", autoreset_mode="SameStep")
    _, info = env.reset(seed=3)
    rng = np.random.default_rng(4)
    meas = np.ascontiguousarray(info["measured"])
    ref = np.ascontiguousarray(info["reference_vector"])
    # Perturb the measured states so the controllers work away from the reference.
    meas[:, L.MEAS_POS] += rng.uniform(-0.5, 0.5, (nmax, 3))
    meas[:, L.MEAS_VEL] += rng.uniform(-0.5, 0.5, (nmax, 3))
    meas[:, L.MEAS_EULER] += rng.uniform(-0.1, 0.1, (nmax, 3))
    meas[:, L.MEAS_RATES] += rng.uniform(-0.3, 0.3, (nmax, 3))
    cases = []
    for name, cls in ctrls:
        for n in sizes:
            c = cls(num_envs=n, dt=0.01)
            m_, r_ = np.ascontiguousarray(meas[:n]), np.ascontiguousarray(ref[:n])

            def run(k, c=c, m_=m_, r_=r_, n=n):
                compute = c.compute
                for _ in range(k):
                    compute(m_, r_)
                return k * n

            cases.append(Case(f"ctrl_{name}_n{n}", f"{cls.__name__} compute, N={n}", "calls/s", run, n,
                              "controllers", note="compute(measured, reference) on perturbed env states"))
    return cases


SKIPPED: list = []


def vector_env_breakdown(n=4096):
    """Per-step milliseconds at N: kernel alone, env step with hover actions, with random actions."""
    out = {}
    for key, case in (("kernel_ms", kernel_case("k", "", n)), ("env_step_hover_ms", vector_env_case("h", "", n, "hover")),
                      ("env_step_random_ms", vector_env_case("r", "", n, "random"))):
        case.calibrate(0.3)
        for _ in range(3):
            case.measure()
        s = case.summary()
        out[key] = 1e3 * n / s["best_cpu"]
        if "resets_per_step" in s:
            out[key.replace("_ms", "_resets_per_step")] = s["resets_per_step"]
    out["python_overhead_ms (hover step - kernel)"] = out["env_step_hover_ms"] - out["kernel_ms"]
    out["autoreset_ms (random - hover step)"] = out["env_step_random_ms"] - out["env_step_hover_ms"]
    import gymnasium as gym

    env = gym.make_vec("QuadAGDI-v0", num_envs=64, vectorization_mode="vector_entry_point", autoreset_mode="SameStep")
    env.reset(seed=0)
    b = env.unwrapped.batch if hasattr(env, "unwrapped") else env.batch
    rngs = [np.random.default_rng(i) for i in range(64)]
    count = [0]

    def one_reset():
        j = count[0] = (count[0] + 1) % 64
        b.reset_env(j, rngs[j])

    out["reset_env_us (one env, Python)"] = 1e6 * _time_per_call(one_reset)
    every = np.arange(64)
    out["reset_envs_us_per_env (64 envs, one call)"] = 1e6 * _time_per_call(lambda: b.reset_envs(every, rngs)) / 64
    return out


# ---------------------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------------------
def fmt_rate(x):
    if x is None or not math.isfinite(x):
        return "-"
    return f"{x:,.0f}"


def judge(results):
    out = []
    for name, (key, kind, thr, unit) in TARGETS.items():
        r = results.get(key)
        if r is None:
            out.append({"target": name, "case": key, "status": "not measured"})
            continue
        if kind in ("min", "min_wall"):
            vc, vw = r["best_cpu"], r["best_wall"]
            met_c, met_w = vc >= thr, vw >= thr
            if kind == "min_wall":  # the CPU rate is reported, not judged
                met_c = met_w
            margin_c, margin_w = vc / thr, vw / thr
        else:
            vc, vw = r["us_per_call_best_cpu"], r["us_per_call_best_wall"]
            met_c, met_w = vc <= thr, vw <= thr
            margin_c, margin_w = thr / vc, thr / vw
        status = "met" if met_c and met_w else ("met (CPU time only; missed on wall clock)" if met_c else "MISSED")
        out.append({"target": name, "case": key, "threshold": thr, "unit": unit, "value_cpu": vc, "value_wall": vw,
                    "factor_vs_target_cpu": margin_c, "factor_vs_target_wall": margin_w, "status": status})
    return out


def print_table(results, peers, big, targets, ref_single, ref_vec):
    w = 58
    print()
    print(f"{'case':{w}s} {'best/CPU-s':>13s} {'best/wall-s':>13s} {'spread(wall)':>14s}  unit")
    print("-" * (w + 60))
    group = None
    for r in results.values():
        if r["group"] != group:
            group = r["group"]
            print(f"[{group}]")
        spread = f"{r['min_wall'] / r['best_wall']:.2f}-1.00" if r["best_wall"] else "-"
        unit = r["unit"]
        extra = ""
        if "us_per_call_best_cpu" in r and r["us_per_call_best_cpu"]:
            extra = f"  ({r['us_per_call_best_cpu']:.2f} us/call CPU)"
        if "resets_per_step" in r:
            extra += f"  resets/step {r['resets_per_step']:.3g}"
        print(f"  {r['label']:{w - 2}s} {fmt_rate(r['best_cpu']):>13s} {fmt_rate(r['best_wall']):>13s} {spread:>14s}  {unit}{extra}")
    if big:
        print(f"[N = {big.get('num_envs')} (child process)]")
        if big.get("ok"):
            print(f"  {'runs: ' + str(big['steps']) + ' random-action steps':{w - 2}s} {fmt_rate(big['rate_cpu']):>13s} "
                  f"{fmt_rate(big['rate_wall']):>13s} {'':>14s}  env-steps/s")
            print(f"  memory: arrays {big['state_array_bytes_per_env']:.0f} B/env, RSS {big['rss_per_env_bytes']:.0f} "
                  f"B/env, traced {big['traced_bytes_per_env_after_reset']:.0f} B/env (+{big['traced_peak_bytes_per_env_during_step']:.0f}"
                  f" B/env peak in a step), peak RSS {big['peak_rss_mib']:.0f} MiB; make {big['make_s']:.1f} s, "
                  f"reset {big['reset_s']:.1f} s")
        else:
            print(f"  FAILED: {big.get('error', '')[:300]}")
    if peers:
        print("[peers: same random-action loop, their own interpreter]")
        for p in peers:
            if not p.get("ok"):
                print(f"  {p['peer']}: not measured - {p['reason'][:200]}")
                continue
            for r in p["results"]:
                ref = ref_single if r["num_envs"] == 1 else ref_vec.get(r["num_envs"])
                ratio = f"  ours/peer x{ref / r['best_wall']:,.0f} (wall)" if ref else ""
                print(f"  {p['peer'] + ' ' + p.get('version', '') + ': ' + r['case']:{w - 2}s} "
                      f"{fmt_rate(r['best_cpu']):>13s} {fmt_rate(r['best_wall']):>13s} {'':>14s}  env-steps/s{ratio}")
                print(f"      rates: {r['env_steps_per_sim_second']} env steps per simulated s, control "
                      f"{r['control_hz']} Hz, physics {r['physics_hz']} Hz; simulated s per wall s "
                      f"{r['best_wall'] / r['env_steps_per_sim_second']:,.1f} (ours: 100 steps per simulated s)")
    print()
    print("targets:")
    for t in targets:
        if "value_cpu" not in t:
            print(f"  {t['target']}: {t['status']}")
            continue
        print(f"  {t['target']}: {t['status']}  (CPU {t['value_cpu']:,.2f}, wall {t['value_wall']:,.2f} {t['unit']}; "
              f"x{t['factor_vs_target_cpu']:.2f} / x{t['factor_vs_target_wall']:.2f} of target)")
    for s in SKIPPED:
        print(f"  skipped {s['case']}: {s['reason']}")


def main(argv=None):
    global CHUNK_S
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=textwrap.dedent(__doc__.split("\n\n", 1)[1]))
    ap.add_argument("--quick", action="store_true", help="short chunks (0.15 s), 2 passes, N=65536 for 3 steps")
    ap.add_argument("--chunk", type=float, default=None, help="seconds per case per pass (default 0.4)")
    ap.add_argument("--passes", type=int, default=None, help="interleaved passes per case (default 3; the last runs after the peers)")
    ap.add_argument("--sizes", default=",".join(map(str, DEFAULT_SIZES)), help="batch sizes of the vector env")
    ap.add_argument("--big", type=int, default=BIG_N, help="the large batch that must run (0 to skip)")
    ap.add_argument("--big-steps", type=int, default=None, help="steps at --big (default 10; 3 with --quick)")
    ap.add_argument("--peers", action=argparse.BooleanOptionalAction, default=True, help="measure PyFlyt and RotorPy if installed")
    ap.add_argument("--peer-python", default=None, help="interpreter with the peers installed (default: $QUAD_GYM_PEER_PYTHON, "
                    "/work/peers-venv/bin/python, or this one)")
    ap.add_argument("--peer-seconds", type=float, default=None, help="seconds per peer case per pass (default 2)")
    ap.add_argument("--peer-sizes", default="256,1024", help="batch sizes for RotorPy's batched env ('' for none)")
    ap.add_argument("--profile", choices=("auto", "always", "never"), default="auto",
                    help="pyinstrument profile of the cases of missed targets (auto), of all target cases, or none")
    ap.add_argument("--out", default=None, help="results file (default benchmarks/results/throughput-<UTC>.json)")
    ap.add_argument("--_child-big", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--_child-steps", type=int, default=10, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args._child_big:
        print(json.dumps(child_big(args._child_big, args._child_steps)))
        return 0

    CHUNK_S = args.chunk or (0.15 if args.quick else 0.4)
    passes = args.passes or (2 if args.quick else 3)
    peer_seconds = args.peer_seconds or (1.0 if args.quick else 2.0)
    big_steps = args.big_steps or (3 if args.quick else 10)
    sizes = [int(s) for s in args.sizes.split(",") if s]
    started = _dt.datetime.now(_dt.timezone.utc)
    t_start = time.perf_counter()
    machine = machine_info()
    print(f"quad_gym throughput - {machine.get('cpu_model', '?')}, {machine['cpu_count']} CPUs, "
          f"load {machine['loadavg_start'][0]:.2f}; chunk {CHUNK_S} s x {passes} passes", flush=True)

    # Build every case (compiles the kernels on first use; cached afterwards).
    cases = [single_env_case("single_default", "QuadAGDI-v0 defaults (scenario B: helix, wind 'paper')"),
             single_env_case("single_nowind", "QuadAGDI-v0 wind=None", wind=None)]
    for n in sizes:
        cases.append(vector_env_case(f"vec_n{n}", f"make_vec N={n}, defaults", n))
    if 4096 in sizes:
        cases.append(vector_env_case("vec_n4096_threads2", "make_vec N=4096, defaults, threads=2", 4096, threads=2))
        cases.append(vector_env_case("vec_n4096_nowind", "make_vec N=4096, wind=None", 4096, wind=None))
        cases.append(vector_env_case("vec_n4096_hover", "make_vec N=4096, defaults, near-hover actions", 4096, "hover"))
        # Gymnasium's other autoreset modes, side by side with vec_n4096 (SameStep).
        cases.append(vector_env_case("vec_n4096_nextstep", "make_vec N=4096, autoreset_mode=NextStep", 4096,
                                     autoreset_mode="NextStep"))
        cases.append(vector_env_case("vec_n4096_disabled", "make_vec N=4096, Disabled + reset(reset_mask)", 4096,
                                     autoreset_mode="Disabled"))
        # Sensors and latency (issue 12), side by side with vec_n4096 (both off).
        cases.append(vector_env_case("vec_n4096_sensors", "make_vec N=4096, sensors='onboard'", 4096,
                                     sensors="onboard"))
        cases.append(vector_env_case("vec_n4096_sensors_latency",
                                     "make_vec N=4096, sensors='mocap', latency 16 ms meas + 4 ms act", 4096,
                                     sensors="mocap", latency={"measurement": 0.016, "actuation": 0.004}))
        cases.append(kernel_case("kernel_n4096", "fused kernel N=4096, defaults", 4096))
        cases.append(kernel_case("kernel_n4096_nowind", "fused kernel N=4096, wind=None", 4096, wind=None))
    cases.append(reset_case("reset_random_20s", "reset(), task 'random' (20 s)", task="random"))
    cases.append(reset_case("reset_random_1e6s", "reset(), task 'random' with duration 1e6 s", task="random",
                            task_options={"duration": 1e6}))
    cases.append(task_draw_case("task_random_1e6s", "random task draw (sample_params), duration 1e6 s", "random",
                                duration=1e6))
    cases += controller_cases()
    cases.append(render_case("render_rgb_array", "QuadAGDI-v0 render() (rgb_array), helix"))
    for c in cases:
        c.calibrate(CHUNK_S)
    print(f"set up {len(cases)} cases in {time.perf_counter() - t_start:.1f} s; measuring ...", flush=True)

    for p in range(passes - 1 if passes > 1 else 1):
        for c in cases:
            c.measure()
        print(f"  pass {p + 1}/{passes} done", flush=True)

    big = None
    if args.big:
        print(f"N = {args.big}: child process ...", flush=True)
        big = run_big(args.big, big_steps, timeout=600)

    peers = []
    if args.peers:
        py = args.peer_python or default_peer_python()
        peer_sizes = [int(s) for s in args.peer_sizes.split(",") if s]
        for which in ("pyflyt", "rotorpy"):
            print(f"peer {which} ({py}) ...", flush=True)
            peers.append(run_peer(which, py, peer_seconds, 2, peer_sizes, timeout=900))

    if passes > 1:
        for c in cases:
            c.measure()
        print(f"  pass {passes}/{passes} (after the peers) done", flush=True)

    results = {c.key: c.summary() for c in cases}
    modes = {}
    if "vec_n4096" in results:  # each autoreset mode against same-step, same run
        same = results["vec_n4096"]
        for key in ("vec_n4096_nextstep", "vec_n4096_disabled"):
            r = results.get(key)
            if r:
                modes[key] = {"ratio_best_wall_vs_same_step": r["best_wall"] / same["best_wall"],
                              "ratio_best_cpu_vs_same_step": (r["best_cpu"] / same["best_cpu"]
                                                              if r["best_cpu"] and same["best_cpu"] else None)}
    targets = judge(results)
    ref_single = results["single_default"]["best_wall"]
    ref_vec = {n: results[f"vec_n{n}"]["best_wall"] for n in sizes}
    for p in peers:
        for r in p.get("results", []):
            ref = ref_single if r["num_envs"] == 1 else ref_vec.get(r["num_envs"])
            r["ours_case"] = "single_default" if r["num_envs"] == 1 else (f"vec_n{r['num_envs']}" if ref else None)
            r["ratio_ours_over_peer_wall"] = ref / r["best_wall"] if ref else None
            # Simulated seconds per wall second (ours: 100 env steps per simulated s).
            r["sim_seconds_per_wall_second"] = r["best_wall"] / r["env_steps_per_sim_second"]
            r["ratio_ours_over_peer_sim_time"] = (ref / 100.0) / r["sim_seconds_per_wall_second"] if ref else None

    limits = {}
    missed = [t for t in targets if t["status"] != "met"]
    want_profile = {t["case"] for t in (targets if args.profile == "always" else missed)} if args.profile != "never" else set()
    if 4096 in sizes:  # cheap (a few seconds) and the best account of where the time goes
        print("breakdown ...", flush=True)
        limits["vector_env_breakdown_n4096"] = vector_env_breakdown(4096)
    limits["single_env_breakdown_us"] = single_env_breakdown()
    by_key = {c.key: c for c in cases}
    for key in sorted(want_profile):
        if key in by_key:
            limits[f"profile_{key}"] = profile_case(by_key[key])
    limits["analysis"] = ANALYSIS

    ours_sim = {k: r["best_wall"] / 100.0 for k, r in results.items() if r["unit"] != "calls/s"}
    doc = {
        "benchmark": "quad_gym throughput", "started_utc": started.isoformat(timespec="seconds"),
        "duration_s": time.perf_counter() - t_start,
        "command": " ".join([Path(sys.executable).name, *sys.argv]), "cwd": os.getcwd(),
        "machine": {**machine, "loadavg_end": os.getloadavg()}, "versions": versions(),
        "method": {"chunk_s": CHUNK_S, "passes": passes,
                   "note": "cases interleaved pass by pass; best = max over passes; rates per CPU-second of this "
                           "process (cpu) and per wall second (wall); the last pass ran after the peers"},
        "ours_control_hz": 100, "ours_physics_hz": 500,
        "ours_sim_seconds_per_wall_second": ours_sim,
        "results": results, "autoreset_modes_vs_same_step_n4096": modes, "n_big": big, "peers": peers, "targets": targets, "skipped": SKIPPED,
        "limits": limits,
        "peak_rss_mib_this_process": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }
    print_table(results, peers, big, targets, ref_single, ref_vec)
    vb = limits.get("vector_env_breakdown_n4096")
    if vb:
        print(f"\nwhere the time goes at N=4096 (CPU ms per step): kernel {vb['kernel_ms']:.2f}, env step with "
              f"near-hover actions {vb['env_step_hover_ms']:.2f} ({vb['env_step_hover_resets_per_step']:.1f} resets), "
              f"with random actions {vb['env_step_random_ms']:.2f} ({vb['env_step_random_resets_per_step']:.1f} "
              f"resets); one QuadBatch.reset_env {vb['reset_env_us (one env, Python)']:.1f} us, "
              f"reset_envs of 64 {vb['reset_envs_us_per_env (64 envs, one call)']:.1f} us per env")
    if modes:
        print("autoreset modes at N=4096 vs SameStep (best, CPU / wall): " + ", ".join(
            f"{k.rsplit('_', 1)[1]} x{m['ratio_best_cpu_vs_same_step'] or float('nan'):.3f} / "
            f"x{m['ratio_best_wall_vs_same_step']:.3f}" for k, m in modes.items()))
    sb = limits.get("single_env_breakdown_us")
    if sb:
        print("single env, us per call: " + ", ".join(f"{k} {v:.2f}" for k, v in sb.items()))
    out = Path(args.out) if args.out else RESULTS_DIR / f"throughput-{started.strftime('%Y%m%dT%H%M%SZ')}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1, default=float) + "\n")
    if not args.out:
        shutil.copyfile(out, RESULTS_DIR / "latest.json")
    print(f"\nwrote {out} ({time.perf_counter() - t_start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
