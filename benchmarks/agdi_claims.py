"""The AGDI paper's claims that the scenario benchmark never flies, for every controller.

    python benchmarks/agdi_claims.py            # ~10 s on 2 cores
    python benchmarks/agdi_claims.py --noise-streams 4

Prints one table per claim and writes ``benchmarks/results/agdi_claims.json``. The probes
are :mod:`baselines.probes` (``QuadAGDI-v0`` through the one runner: RK4 physics at 500 Hz,
control at 100 Hz, calm air unless a wind step is asked for, disturbances injected exactly
through the runner's hooks); ``tests/test_agdi_claims.py``
holds the pass/fail bound of each claim. Controllers: ``agdi`` (the shipped, floored nu),
``agdi_paper`` (eq 40 as printed), ``gdi``, ``pid``, ``se3``.

1. **Recovery** from hover at 10 m with a large initial attitude or body rate: time to
   upright (tilt < 10 deg), time until the position stays within 0.1 m, height lost.
2. **Torque steps** at t = 1 s (0.1 N m roll; 0.05 N m yaw): peak roll deviation, settled
   position error and settled yaw error (4-7 s after the step).
3. **Force steps** at t = 1 s (+4 N collective thrust; a 5 m/s wind step): settled offset.
4. **Yaw**: helix with the nose along the path (yaw RMSE after 5 s), a raw 90 deg yaw step
   (time to within 9 deg, overshoot) and a 90 deg turn planned within the yaw limits
   (largest error).
5. **Sensor noise** (the env's sensor model: white, on what the controller sees), helix, ``--noise-streams``
   streams (seeds 1000+): rotor chatter (mean |delta omega| per step) with 95 % CIs.
6. **Adaptive gain on +50 % inertia**: AGDI against AGDI with g2 = 0 (no adaptation).
7. **Model error** (``--model-episodes`` seeded episodes each): a calm helix on a plant
   40 % heavier than the controllers' nominal mass (env rollouts, start offsets drawn with
   ``initial_noise`` 0.5, RMSE after 5 s); the recovery from a 150 deg roll at 10 m
   (probes, pitch and yaw of the start drawn per seed); scenario B (helix, paper wind,
   -10 % parameters, 100 s, the seeds of ``benchmarks/controller_targets.py``).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from quad_gym.baselines.agdi import AGDI, AGDIGains  # noqa: E402
from quad_gym.baselines.probes import probe, recovery_metrics, step_metrics  # noqa: E402
from quad_gym.baselines.rollout import episode_record, rollout  # noqa: E402
from quad_gym.stats import bootstrap_ci  # noqa: E402
from quad_gym.envs import layout as L  # noqa: E402
from quad_gym.vehicle import X4_FLYER  # noqa: E402

CONTROLLERS = ("agdi", "agdi_paper", "gdi", "pid", "se3", "agdi_nominal")
HIGH = {"position": (0.0, 0.0, 10.0)}
STARTS = {
    "roll 60 deg": dict(euler0=(math.radians(60), 0.0, 0.0)),
    "roll 85 deg": dict(euler0=(math.radians(85), 0.0, 0.0)),
    "roll 120 deg": dict(euler0=(math.radians(120), 0.0, 0.0)),
    "roll 150 deg": dict(euler0=(math.radians(150), 0.0, 0.0)),
    "pitch 89.97 deg": dict(euler0=(0.0, math.radians(89.97), 0.0)),
    "p = 5 rad/s": dict(rates0=(5.0, 0.0, 0.0)),
    "p = q = r = 5 rad/s": dict(rates0=(5.0, 5.0, 5.0)),
}


def _yaw_err_deg(r):
    m, ref = r["measured"][:, 0], r["reference"][:, 0]
    return np.degrees((m[:, 8] - ref[:, 9] + math.pi) % (2 * math.pi) - math.pi)


def recovery():
    out = {}
    print("\n1. Recovery from hover at 10 m: upright s / back within 0.1 m s / height lost m")
    print(f"{'start':<22}" + "".join(f"{c:>22}" for c in CONTROLLERS))
    for name, kw in STARTS.items():
        cells = []
        for c in CONTROLLERS:
            m = recovery_metrics(probe(c, duration=10.0, task_options=HIGH, **kw))
            row = {k: float(np.asarray(v, dtype=float)[0]) for k, v in m.items()}
            out.setdefault(name, {})[c] = row
            cells.append("crash" if row["crashed"] else
                         f"{row['upright_time']:.2f}/{row['settle_time']:.2f}/{row['altitude_loss']:.2f}")
        print(f"{name:<22}" + "".join(f"{x:>22}" for x in cells))
    return out


def torque_and_force():
    out = {}
    print("\n2-3. Disturbance steps at t = 1 s, hover (settled = 4-7 s after the step)")
    print(f"{'controller':<14} {'roll 0.1 N m: peak deg':>23} {'pos cm':>7} {'yaw 0.05 N m: deg':>18} "
          f"{'thrust +4 N: dz cm':>19} {'wind 5 m/s: dx cm':>18}")
    for c in CONTROLLERS:
        rx = probe(c, duration=8.0, step_time=1.0, torque_step=(0.1, 0.0, 0.0))
        rz = probe(c, duration=8.0, step_time=1.0, torque_step=(0.0, 0.0, 0.05))
        rt = probe(c, duration=8.0, step_time=1.0, thrust_step=4.0)
        rw = probe(c, duration=8.0, step_time=1.0, wind_step=(5.0, 0.0, 0.0))
        mx, mz = step_metrics(rx, 1.0, (4.0, None)), step_metrics(rz, 1.0, (4.0, None))
        dz = float(rt["measured"][-100:, 0, 2].mean() - rt["reference"][-1, 0, 2])
        dx = float(rw["measured"][-100:, 0, 0].mean() - rw["reference"][-1, 0, 0])
        row = {"roll_torque_att_peak_deg": float(mx["att_peak_deg"][0]), "roll_torque_pos_settled_m": float(mx["pos_settled"][0]),
               "yaw_torque_yaw_settled_deg": float(mz["yaw_settled_deg"][0]), "thrust_step_dz_m": dz,
               "wind_step_dx_m": dx, "exact_fraction": min(rx["exact_fraction"], rz["exact_fraction"], rt["exact_fraction"])}
        out[c] = row
        print(f"{c:<14} {row['roll_torque_att_peak_deg']:>23.3f} {100 * row['roll_torque_pos_settled_m']:>7.2f} "
              f"{row['yaw_torque_yaw_settled_deg']:>18.3f} {100 * dz:>19.2f} {100 * dx:>18.2f}")
    return out


def yaw():
    out = {}
    print("\n4. Yaw: helix nose along the path (yaw RMSE deg) / raw 90 deg step (s to 9 deg, overshoot deg) / "
          "planned 90 deg turn (max error deg)")
    turn = {"waypoints": ((0.0, 0.0, 5.0, 0.0), (0.0, 0.0, 5.0, math.pi / 2)), "hold": 3.0}
    for c in CONTROLLERS:
        rh = probe(c, task="helix", duration=30.0, yaw=("along_path",))
        e = _yaw_err_deg(rh)[rh["t"] >= 5.0]
        rs = probe(c, duration=8.0, yaw=("step", math.pi / 2, 1.0))
        t, es = rs["t"], _yaw_err_deg(rs)
        reach = t[(t >= 1.0) & (np.abs(es) < 9.0)]
        over = float(np.degrees(rs["measured"][:, 0, 8]).max() - 90.0)
        rt = probe(c, task="waypoints", task_options=turn, duration=8.0)
        row = {"helix_yaw_rmse_deg": float(np.sqrt(np.mean(e**2))), "step_time_to_9deg_s": float(reach[0] - 1.0),
               "step_overshoot_deg": over, "turn_max_error_deg": float(np.abs(_yaw_err_deg(rt)).max())}
        out[c] = row
        print(f"{c:<14} {row['helix_yaw_rmse_deg']:>10.4f} {row['step_time_to_9deg_s']:>8.2f} {over:>8.1f} "
              f"{row['turn_max_error_deg']:>8.2f}")
    return out


def noise(streams):
    out = {}
    cases = {"att 1e-4 rad": dict(att_noise=1e-4), "att 5e-4 rad": dict(att_noise=5e-4),
             "rate 1e-3 rad/s": dict(rate_noise=1e-3), "att 1e-4 + rate 1e-3": dict(att_noise=1e-4, rate_noise=1e-3)}
    print(f"\n5. Sensor noise, helix 10 s, {streams} streams: chatter rad/s per step, mean [95 % CI]")
    print(f"{'noise':<22}" + "".join(f"{c:>22}" for c in CONTROLLERS))
    for name, kw in cases.items():
        cells = []
        for c in CONTROLLERS:
            r = probe(c, task="helix", duration=10.0, num_envs=streams, seed=1000, step_time=2.0, **kw)
            ch = step_metrics(r, 2.0, (0.0, None))["chatter"]
            mean, lo, hi = bootstrap_ci(ch)
            out.setdefault(name, {})[c] = {"chatter": [mean, lo, hi], "crashed": int(r["crashed"].sum())}
            cells.append(f"{mean:.3f} [{lo:.3f}, {hi:.3f}]")
        print(f"{name:<22}" + "".join(f"{x:>22}" for x in cells))
    return out


def adaptation():
    plant = X4_FLYER.replace(Jx=1.5 * X4_FLYER.Jx, Jy=1.5 * X4_FLYER.Jy, Jz=1.5 * X4_FLYER.Jz)
    out, runs = {}, {}
    print("\n6. Adaptive gain (eq 55) on a +50 % inertia plant: helix, 0.1 N m roll torque step at 10 s")
    for label, g2 in (("AGDI", AGDIGains().g2), ("AGDI, g2 = 0", 0.0)):
        holder = {}

        def make(_g2=g2, _holder=holder, **k):
            _holder["c"] = AGDI(gains=AGDIGains().replace(g2=_g2), **k)
            return _holder["c"]

        r = probe(make, task="helix", duration=20.0, plant=plant, step_time=10.0, torque_step=(0.1, 0.0, 0.0))
        runs[label] = r
        err = np.linalg.norm(r["measured"][:, 0, :3] - r["reference"][:, 0, :3], axis=1)
        out[label] = {"position_rmse_m": float(np.sqrt(np.mean(err[r["t"] >= 5.0] ** 2))),
                      "c_hat_end": float(holder["c"].c_hat[0]), "crashed": bool(r["crashed"][0])}
        print(f"{label:<14} position RMSE after 5 s {out[label]['position_rmse_m']:.5f} m, "
              f"C_hat at the end {out[label]['c_hat_end']:.2e}")
    a, b = runs["AGDI"], runs["AGDI, g2 = 0"]
    out["max_position_difference_m"] = float(np.abs(a["measured"][..., :3] - b["measured"][..., :3]).max())
    out["max_attitude_difference_deg"] = float(np.degrees(np.abs(a["measured"][..., L.MEAS_EULER] - b["measured"][..., L.MEAS_EULER]).max()))
    print(f"largest difference between the two flights: {out['max_position_difference_m']:.2e} m, "
          f"{out['max_attitude_difference_deg']:.2e} deg")
    return out


PAYLOAD = dict(task="helix", wind="none", randomize="none", plant_overrides={"mass": 1.4 * X4_FLYER.mass},
               initial_noise=0.5)
SCENARIO_B = dict(task="helix", wind="paper", randomize="paper")
MODEL_SEED = 2_000_000  # the first seed of benchmarks/controller_targets.py (no training seed)


def _seeded_rmse(c, env, episodes):
    r = rollout(c, num_envs=episodes, seed=MODEL_SEED, **env)
    rows = [episode_record(r, n, skip=5.0) for n in range(episodes)]
    rmse = [m["position_rmse"] for m in rows]
    return {"position_rmse": list(bootstrap_ci(rmse)), "position_max": float(max(m["position_max"] for m in rows)),
            "terminated": int(sum(m["terminated"] for m in rows)), "episodes": episodes}


def model_error(episodes):
    out = {"payload_plus40": {}, "roll150": {}, "scenario_b": {}}
    print(f"\n7. Model error, {episodes} seeded episodes each: payload +40 % (calm helix) position RMSE m "
          f"[95 % CI] / terminated; 150 deg roll at 10 m: height lost m, peak position error m (mean / max), "
          f"crashed; scenario B position RMSE m")
    rng = np.random.default_rng(MODEL_SEED)
    starts = [(math.radians(150.0), math.radians(rng.uniform(-10.0, 10.0)), rng.uniform(-math.pi, math.pi))
              for _ in range(episodes)]
    for c in CONTROLLERS:
        pay = out["payload_plus40"][c] = _seeded_rmse(c, PAYLOAD, episodes)
        rec = [recovery_metrics(probe(c, duration=10.0, task_options=HIGH, euler0=e)) for e in starts]
        loss = [float(m["altitude_loss"][0]) for m in rec]
        peak = [float(m["position_max"][0]) for m in rec]
        roll = out["roll150"][c] = {"altitude_loss_mean": float(np.mean(loss)), "altitude_loss_max": max(loss),
                                    "position_max_mean": float(np.mean(peak)), "position_max_max": max(peak),
                                    "crashed": int(sum(bool(m["crashed"][0]) for m in rec)), "episodes": episodes}
        b = out["scenario_b"][c] = _seeded_rmse(c, SCENARIO_B, episodes)
        p_mean, p_lo, p_hi = pay["position_rmse"]
        print(f"{c:<14} payload {p_mean:.4f} [{p_lo:.4f}, {p_hi:.4f}] / {pay['terminated']}   roll 150: "
              f"{roll['altitude_loss_mean']:.2f} / {roll['altitude_loss_max']:.2f} m lost, peak "
              f"{roll['position_max_mean']:.2f} / {roll['position_max_max']:.2f} m, {roll['crashed']} crashed   "
              f"scenario B {b['position_rmse'][0]:.5f} / {b['terminated']}")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--noise-streams", type=int, default=8, help="noise streams per case (default 8)")
    p.add_argument("--model-episodes", type=int, default=8, help="seeded episodes per model-error case (default 8)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "agdi_claims.json"))
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    res = {
        "command": " ".join(["python", "benchmarks/agdi_claims.py"] + (argv if argv is not None else sys.argv[1:])),
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
        "recovery": recovery(), "disturbance_steps": torque_and_force(), "yaw": yaw(),
        "sensor_noise": noise(args.noise_streams), "adaptation_inertia_plus50": adaptation(),
        "model_error": model_error(args.model_episodes),
    }
    res["wall_s"] = time.perf_counter() - t0
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1) + "\n")
    print(f"\nwrote {out} ({res['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
