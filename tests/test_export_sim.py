"""Exported C entrants flown closed-loop in the batched simulator beside their Python entrant.

On every default bench scenario (bench/scenarios.py, its own vehicle), the same episodes are
flown twice: by the Python entrant as the bench flies it, and by its C export through ctypes
(:class:`quad_gym.train.export.build.ExportedController`). The rotor commands must agree to a
relative tolerance at every step both flew, and every bench metric of every episode within 1 %.
"""

import math

import numpy as np
import pytest

from quad_gym.baselines.rollout import run_episodes
from quad_gym.bench.jobs import policy_env_kwargs, policy_interface
from quad_gym.bench.scenarios import DEFAULT_SCENARIOS, SCENARIOS
from quad_gym.envs.config import EnvConfig
from quad_gym.envs.delay_prediction import delay_seconds
from quad_gym.train.inference.actor import ExactActor
from quad_gym.train.export import export
from quad_gym.train.export.build import compiler, exported_factory
from quad_gym.train.export.exporter import resolve_entrant
from quad_gym.train.inference.augment import augmenter_spec, wrap_actor
from quad_gym.train.inference.interface import with_residual_guard
from quad_gym.train.inference.policy import load_policy

pytestmark = [pytest.mark.slow, pytest.mark.skipif(compiler() is None, reason="no C compiler (cc or $CC) on this host")]

#: (entrant, run, episodes per scenario, rotor tolerance, scenario -> looser tolerance).
#: The issue's 1e-4 holds except where the law amplifies the float32 rounding of its inputs.
#: "hard" (8 m/s wind, severe turbulence) drives rotors down to omega_min, where a relative error
#: is largest: SE(3) differentiates R_d twice (x 1/dt^2; the Python law fed float32-rounded inputs
#: deviates by 1.5e-3 from itself), AGDI's inverse divides by A A^T + nu. The learned policies'
#: normalisation divides entries of tiny training variance (the fine error tanh(e / 5 cm), the
#: rotation). Measured values: docs/deploy.md.
CASES = [
    ("pid", None, 1, 1e-4, {}),
    ("se3", None, 1, 1e-4, {"hard": 3e-3}),
    ("agdi", None, 1, 1e-4, {"hard": 2e-3}),
    ("agdi_nominal", None, 1, 1e-4, {"hard": 2e-3}),
    ("gdi", None, 1, 1e-4, {"hard": 4e-3}),
    ("agdi_paper", None, 1, 1e-4, {"hard": 4e-3, "waypoints": 1e-2, "helix_paper": 3e-4}),
    ("ppo_residual_agdi", "seed0", 1, 1e-4, {"hard": 5e-3}),
    # (seed0 of the retrained set flies away on the Crazyflie at once, where the two sides part like any
    # unstable loop; this run too leaves its hover there since the Crazyflie's motors lag by default:
    # 4.2e-3 measured on crazyflie_gusts, at the steps before it ends; 5 episodes per scenario give the
    # 10 000 steps, 4 gave 9 691 once it left the Crazyflie's hover early)
    ("ppo_hover_fast", "seed8000000", 5, 1e-4, {"random_turbulence": 3e-4, "crazyflie_gusts": 5e-3,
                                                "sensors_latency": 3e-4, "crazyflie_onboard": 2e-3}),
    # (the tracker's noise-driven chatter through the EKF: 5.9e-2 measured on sensors_latency_ekf, 5.1e-2 on
    # crazyflie_onboard; hover-fast's 5.8e-4 there. The EKF's rate filter integrates the commands it is sent, so
    # a float32 rounding of one stays in the rate estimate for ~1/K = 18 periods: 0.32 on sensors_latency_ekf at
    # one step of 2000, median 1.3e-4, the metrics within 1 %; 2.3e-2 on crazyflie_onboard)
    ("ppo_tracker", "seed250000000", 1, 1e-3, {"sensors_latency": 1.5e-2, "sensors_latency_ekf": 0.5,
                                               "crazyflie_onboard": 0.1, "hard": 2e-3}),
]
#: Absolute floors of the 1 % metric check. chatter (mean |omega(t) - omega(t - dt)|) of a smooth
#: flight is ~0.05 rad/s, and a few float32 ulps of omega per step (3e-5 rad/s each at 500 rad/s)
#: move it by ~1e-3 rad/s; agdi_paper's limit cycle (no nu floor, docs/agdi.md) by more.
METRIC_FLOOR = {"chatter": 2e-3, "chatter_steady": 2e-3}
LIMIT_CYCLE_FLOOR = {"chatter": 0.05, "chatter_steady": 0.05}


def _same_metrics(a: dict, b: dict, rtol=0.01, floors=METRIC_FLOOR) -> list:
    """The records' differences beyond ``rtol``; not ``return``: the reward's action penalties
    are those of the action interface flown (the policy's own, the export's ``rotors``)."""
    bad = []
    for key, va in a.items():
        if key == "return":
            continue
        vb = b[key]
        if isinstance(va, float) and isinstance(vb, float):
            if math.isnan(va) and math.isnan(vb):
                continue
            if not abs(va - vb) <= max(rtol * abs(va), floors.get(key, 1e-6)):
                bad.append((key, va, vb))
        elif va != vb and key != "waypoint_closest":
            bad.append((key, va, vb))
    return bad


def _obs_delay(entrant, run, kw) -> float:
    """What the export predicts over on this scenario: the latency the Python entrant's env predicts over
    (``obs_predict_delay``, quad_gym.envs.delay_prediction), 0 for a controller or where nothing is predicted."""
    ent = resolve_entrant(entrant, run)
    if ent.controller is not None:
        return 0.0
    pol = load_policy(ent.runs[0][0])
    cfg = EnvConfig(**policy_env_kwargs(policy_interface(pol.env_kwargs()), kw))
    if not cfg.predicts_delay:
        return 0.0
    lat = np.asarray([cfg.latency.sample(None, 1.0 / cfg.physics_rate, cfg.substeps)])
    return float(delay_seconds(lat, cfg.substeps, 1.0 / cfg.physics_rate)[0])


@pytest.mark.parametrize("entrant,run,episodes,rtol,looser", CASES, ids=[c[0] for c in CASES])
def test_export_flies_like_the_python_entrant_on_every_default_scenario(tmp_path, entrant, run, episodes, rtol, looser):
    steps = 0
    for name in DEFAULT_SCENARIOS:
        sc = SCENARIOS[name]
        kw, seeds = sc.env_kwargs(), sc.seeds(episodes)
        vehicle = kw.get("vehicle", "x4_flyer")
        delay = _obs_delay(entrant, run, kw)
        out = tmp_path / f"{vehicle}-{delay:g}"
        if not out.exists():
            export(entrant, "c", out, run=run, vehicle=vehicle, obs_delay=delay)
        opts = dict(skip=sc.skip, bound=sc.bound, waypoint_tolerance=sc.waypoint_tolerance, traces=("omega_cmd",))
        ent = resolve_entrant(entrant, run)
        if ent.controller is not None:
            py = run_episodes(entrant, kw, seeds, **opts)
        else:  # as the bench flies a policy: its interface on the scenario (a residual guarded), the exact actor
            pol = load_policy(ent.runs[0][0])
            actor = wrap_actor(ExactActor(pol.actor_spec()), augmenter_spec(pol.config))
            py_kw = with_residual_guard(policy_env_kwargs(policy_interface(pol.env_kwargs()), kw))
            py = run_episodes(actor, py_kw, seeds, **opts)
        c = run_episodes(exported_factory(out, build_dir=tmp_path / "build"), kw, seeds, **opts)
        for rec_py, rec_c in zip(py.records, c.records, strict=True):
            floors = LIMIT_CYCLE_FLOOR if entrant == "agdi_paper" else METRIC_FLOOR
            assert _same_metrics(rec_py, rec_c, floors=floors) == [], name
        w_py, w_c = py.rollout.omega_cmd, c.rollout.omega_cmd
        assert w_py.shape == w_c.shape
        both = np.isfinite(w_py).all(-1) & np.isfinite(w_c).all(-1)
        assert np.array_equal(both, np.isfinite(w_py).all(-1)), name  # the same steps were flown
        # relative to the command, floored at 1 rad/s: a rotor commanded to rest (omega_min = 0) gives 0 / 0
        rel = np.abs(w_c[both] - w_py[both]) / np.maximum(np.abs(w_py[both]), 1.0)
        assert rel.max() < looser.get(name, rtol), (name, float(rel.max()))
        steps += int(both.sum())
    assert steps >= 10_000


def test_the_exported_residual_hands_back_to_its_controller_like_the_guarded_env(tmp_path, monkeypatch):
    """A tight guard envelope that engages often: the C program's guard (hold, zeroed filter states)
    gives the env's rotor commands step for step."""
    from quad_gym.train.export import learned

    tight = {"max_tilt_deg": 3.0, "max_rate": 0.3, "max_residual": 0.8, "hold_s": 0.3}
    monkeypatch.setattr(learned, "with_residual_guard", lambda kw: with_residual_guard(kw, tight))
    export("ppo_residual_agdi", "c", tmp_path / "c", run="seed0")
    sc = SCENARIOS["random_turbulence"]
    kw, seeds = sc.env_kwargs(), sc.seeds(2)
    pol = load_policy(resolve_entrant("ppo_residual_agdi", "seed0").runs[0][0])
    actor = wrap_actor(ExactActor(pol.actor_spec()), augmenter_spec(pol.config))
    py_kw = with_residual_guard(policy_env_kwargs(policy_interface(pol.env_kwargs()), kw), tight)
    py = run_episodes(actor, py_kw, seeds, traces=("omega_cmd",))
    assert np.nanmax(py.rollout.extras["guard_triggers"]) >= 3  # the guard engaged, more than once
    c = run_episodes(exported_factory(tmp_path / "c", build_dir=tmp_path / "build"), kw, seeds, traces=("omega_cmd",))
    w_py, w_c = py.rollout.omega_cmd, c.rollout.omega_cmd
    both = np.isfinite(w_py).all(-1) & np.isfinite(w_c).all(-1)
    assert both.sum() > 1000
    assert np.max(np.abs(w_c[both] - w_py[both]) / np.abs(w_py[both])) < 1e-3


def test_bench_flies_an_export_like_its_python_entrant(tmp_path):
    from quad_gym.bench.cli import main as bench_main
    from quad_gym.bench.results import read_rows

    export("pid", "c", tmp_path / "pid")
    out = tmp_path / "bench"
    assert bench_main(["--controllers", "pid", "--no-shipped", "--exported", str(tmp_path / "pid"), "--episodes", "2",
                       "--scenarios", "hover_gusts,random_turbulence", "--workers", "1", "--no-plots",
                       "--no-progress", "--out", str(out)]) == 0
    rows = read_rows(out / "results.jsonl")
    by = {(r["entrant"], r["scenario"], r["seed"]): r for r in rows}
    exported = [r for r in rows if r["entrant"] == "pid@c"]
    assert len(exported) == 4 and all(r["kind"] == "exported" for r in exported)
    for r in exported:
        assert _same_metrics(by[("pid", r["scenario"], r["seed"])]["metrics"], r["metrics"]) == []


def test_onnx_equals_the_trained_torch_actor_for_every_shipped_run(tmp_path):
    ort = pytest.importorskip("onnxruntime", reason="the 'export' extra (onnxruntime) is not installed")
    pytest.importorskip("torch", reason="the 'rl' extra (torch) is not installed")
    from quad_gym.train.export.exporter import SHIPPED_DIR

    rng = np.random.default_rng(2)
    for name in sorted(p.name for p in SHIPPED_DIR.iterdir() if p.is_dir()):
        m = export(name, "onnx", tmp_path / name)
        for r in m["runs"]:
            pol = load_policy(SHIPPED_DIR / name / r["run"] if r["run"] else SHIPPED_DIR / name)
            spec = pol.actor_spec()
            obs = (rng.normal(size=(128, spec["obs_size"])) * 3 * spec["obs_scale"] + spec["obs_mean"]).astype(np.float32)
            sess = ort.InferenceSession(str(tmp_path / name / r["folder"] / f"{r['prefix']}.onnx"))
            got = sess.run(["action"], {"observation": obs})[0]
            assert np.max(np.abs(got - pol.act(obs))) < 1e-5, (name, r["run"])
