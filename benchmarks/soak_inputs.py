"""The soak's hostile env-input probes (``python benchmarks/soak.py --inputs K``), judged against the
documented ranges: every invalid input must be a named ValueError at construction, every valid one must run."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np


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
