"""Speed of a peer simulator (PyFlyt or RotorPy), run by ``benchmarks/speed.py`` with the
peer's own interpreter (PyFlyt pins numpy<2), so it imports nothing of quad_gym.

    python benchmarks/peers/run_peer.py {pyflyt|rotorpy} SECONDS PASSES [SIZES]

Prints one line ``@@JSON@@{...}``: the peer's versions and, per case, the rates of each pass.
"""

import json
import sys
import time
import warnings

import numpy as np


def timed(step, n_per, seconds, passes, on_reset=None):
    rates = []
    for _ in range(passes):
        k, resets, step_wall = 0, 0, 0.0
        w0, c0 = time.perf_counter(), time.process_time()
        while time.perf_counter() - w0 < seconds:
            s0 = time.perf_counter()
            r = step(k)
            step_wall += time.perf_counter() - s0
            resets += r
            k += 1
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        rates.append({"steps": k, "rate_wall": k * n_per / wall, "rate_cpu": k * n_per / cpu if cpu > 0 else None,
                      "rate_wall_step_only": k * n_per / step_wall, "resets": resets})
    return rates


def main():
    warnings.filterwarnings("ignore")
    which, seconds, passes = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
    sizes = [int(s) for s in sys.argv[4].split(",")] if len(sys.argv) > 4 and sys.argv[4] else []
    out = {"peer": which, "python": sys.version.split()[0], "numpy": np.__version__, "results": []}
    import gymnasium as gym
    out["gymnasium"] = gym.__version__
    if which == "pyflyt":
        import PyFlyt, PyFlyt.gym_envs  # noqa
        from importlib.metadata import version
        out["version"] = version("PyFlyt")
        env_id = [k for k in gym.registry if k.startswith("PyFlyt/QuadX-Hover")]
        env_id = sorted(env_id)[-1]
        env = gym.make(env_id)
        env.reset(seed=0)
        u = env.unwrapped
        rng = np.random.default_rng(0)
        acts = rng.uniform(env.action_space.low, env.action_space.high, (4096, env.action_space.shape[0])).astype(np.float32)
        def step(k):
            _, _, te, tr, _ = env.step(acts[k & 4095])
            if te or tr:
                env.reset()
                return 1
            return 0
        step(0)
        agent_hz = 120 // u.env_step_ratio if hasattr(u, "env_step_ratio") else None
        physics_hz = getattr(getattr(u, "env", None), "physics_hz", None)
        drone = u.env.drones[0] if hasattr(u, "env") and hasattr(u.env, "drones") else None
        control_hz = round(1.0 / drone.control_period, 6) if drone is not None and hasattr(drone, "control_period") else None
        out["results"].append({"case": f"{env_id} via gym.make, N=1", "num_envs": 1,
            "env_steps_per_sim_second": agent_hz, "control_hz": control_hz, "physics_hz": physics_hz,
            "flight_mode": getattr(u, "flight_mode", None),
            "rates_note": "env step at agent_hz; the drone's own controller runs at control_hz inside it; pybullet at physics_hz",
            "passes": timed(step, 1, seconds, passes)})
    elif which == "rotorpy":
        import torch
        torch.set_num_threads(1)
        from importlib.metadata import version
        out["version"], out["torch"] = version("rotorpy"), torch.__version__
        import rotorpy.learning  # noqa: F401 - registers Quadrotor-v0
        from rotorpy.learning.quadrotor_environments import QuadrotorEnv
        from rotorpy.vehicles.crazyflie_params import quad_params
        for n in [1] + sizes:
            init = {"x": np.zeros((n, 3)), "v": np.zeros((n, 3)), "q": np.tile([0, 0, 0, 1.0], (n, 1)),
                    "w": np.zeros((n, 3)), "wind": np.zeros((n, 3)), "rotor_speeds": np.full((n, 4), 1788.53)}
            how = "gym.make"
            try:
                env = gym.make("Quadrotor-v0", num_envs=n, initial_states=init, control_mode="cmd_motor_speeds",
                               quad_params=dict(quad_params))
            except TypeError as e:  # rotorpy >= 2: an SB3 VecEnv, which gym.make refuses
                how = "QuadrotorEnv(...) directly (gym.make refuses it: " + str(e).split(".")[0] + ")"
                env = QuadrotorEnv(num_envs=n, initial_states=init, control_mode="cmd_motor_speeds",
                                   quad_params=dict(quad_params))
            env.reset()
            rng = np.random.default_rng(0)
            pool = max(2, min(64, 4096 // n))
            acts = [rng.uniform(-1, 1, (n, 4)).astype(np.float32) for _ in range(pool)]
            def step(k, env=env, acts=acts, pool=pool):
                res = env.step(acts[k % pool])
                return int(np.count_nonzero(res[2]))
            step(0)
            out["results"].append({"case": f"Quadrotor-v0, N={n}", "num_envs": n, "constructed_by": how,
                "env_steps_per_sim_second": env.sim_rate, "control_hz": env.sim_rate, "physics_hz": env.sim_rate,
                "integrator": "rk4, one step per control step (torchdiffeq odeint over [0, 1/sim_rate])",
                "control_mode": "cmd_motor_speeds", "torch_threads": 1,
                "passes": timed(step, n, seconds, passes)})
    print("@@JSON@@" + json.dumps(out))



if __name__ == "__main__":
    main()
