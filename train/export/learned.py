"""Export of learned runs: the C program (observation, features, MLP, action map) and the ONNX actor.

The C reproduces what the simulator does around the network when the bench flies the
policy: the env's observation (:func:`quad_gym.envs.kernel.observe`), the policy's extra
entries (:mod:`train.obs_integral`: error integral, fine error), the frozen normalisation, the
actor MLP (:meth:`train.policy.LearnedPolicy.actor_spec`), the action clip, the env's action
low-pass and action map (rotors, wrench through the mixer, or the body-rate loop and the
mixer, or the residual on the reference controller's acceleration, composed with that
controller's own C as static functions).
"""

from __future__ import annotations

import json
import math

import numpy as np

import quad_gym
from quad_gym.envs import layout as L
from quad_gym.vehicle import P_ROTOR_X, P_ROTOR_Y

from quad_gym.envs.batch import EnvConfig, load_controller
from quad_gym.train.inference.augment import augmenter_spec
from quad_gym.train.inference.interface import policy_env_kwargs, policy_interface, with_residual_guard
from quad_gym.train.inference.policy import load_policy, policy_files

from .ccode import Block, CProgram, Table, c_float, c_prefix, check_finite, vehicle_tables
from .contract import contract_lines, entrant_hash, file_sha256
from .controllers import EXPORTERS
from .onnx_export import onnx_bytes
from .errors import NotExportableError

__all__ = ["learned_files", "policy_hash", "policy_interface_config", "C_MODES"]

#: action modes the C program implements (quad_gym.envs.kernel.ACTION_MODES codes)
C_MODES = {"rotors": 0, "wrench": 1, "residual_accel": 3, "rates": 4}
_ACT_NAMES = ("identity", "tanh", "relu", "elu", "leaky_relu", "sigmoid", "silu")


def policy_hash(run_dir) -> str:
    """sha256 over the run's stored files (weights, architecture, normalisation, config)."""


    files = policy_files(run_dir)
    return entrant_hash({"policy": {p.name: file_sha256(p) for p in files}})


def policy_interface_config(pol, vehicle):
    """The env config the policy flies in: its training interface (action mode, rate,
    low-pass, rate loop) on ``vehicle``, and a residual's guard, as the bench builds it
    (:func:`bench.jobs.run_job`)."""

    return EnvConfig(**with_residual_guard(policy_env_kwargs(policy_interface(pol.env_kwargs()), {"vehicle": vehicle})))


def _guard_rows(cfg) -> list:
    """The residual guard's constants (quad_gym.envs.residual_guard; unbounded keys never trigger)."""
    g = cfg.residual_guard
    if g is None:
        return []
    cos_tilt = math.cos(math.radians(g.max_tilt_deg)) if g.max_tilt_deg < 180.0 else -2.0
    return [("QG_GUARD_COS_TILT", cos_tilt, "guard: cos of the largest tilt (cos phi cos theta below it engages)"),
            ("QG_GUARD_RATE2", g.max_rate ** 2 if math.isfinite(g.max_rate) else float(np.finfo(np.float32).max),
             "guard: the largest squared body-rate norm, rad^2/s^2"),
            ("QG_GUARD_MAX_RESIDUAL", g.max_residual if math.isfinite(g.max_residual)
             else float(np.finfo(np.float32).max), "guard: the largest |applied residual| entry"),
            ("QG_GUARD_HOLD_STEPS", float(cfg.guard_hold_steps), "guard: control steps it holds the residual at 0")]


def _guard_text(g) -> str:
    return ", ".join(f"{k} {v:g}" for k, v in g.as_dict().items())


def _load(run_dir, name):

    pol = load_policy(run_dir)
    spec = pol.actor_spec()
    if spec is None:
        raise NotExportableError(f"entrant {name!r}: its actor is not a plain MLP (train.policy.actor_spec), "
                                 "it cannot be exported")
    return pol, spec, augmenter_spec(pol.config)


def _c_program(pol, spec, aug, cfg, prefix, provenance, digest, obs_delay: float = 0.0) -> CProgram:
    mode = cfg.action_mode
    v = cfg.vehicle
    p = v.to_array()
    dt = cfg.dt
    order = int(cfg.action_filter_order)
    base = L.OBS_SIZE + (L.FILTER_STAGE_OBS_SIZE if order == 2 else 0)
    bound = float(aug.get("error_integral") or 0.0) if aug else 0.0
    fine = float(aug.get("fine_error") or 0.0) if aug else 0.0
    obs_size = base + (3 if bound > 0 else 0) + (6 if fine > 0 else 0)
    if obs_size != spec["obs_size"]:
        raise NotExportableError(f"entrant {provenance[0]}: observation of {spec['obs_size']} entries, the export "
                                 f"builds {obs_size}")
    hover = _hover_action(mode, v)
    sx = 0.5 * sum(abs(p[P_ROTOR_Y + i]) for i in range(4))
    sy = 0.5 * sum(abs(p[P_ROTOR_X + i]) for i in range(4))
    hi2 = v.omega_max ** 2
    rate_gain = np.asarray(cfg.rate_gain, dtype=np.float64).reshape(-1) if mode == "rates" else np.zeros(3)
    rate_limit = np.asarray(cfg.rate_limits, dtype=np.float64).reshape(-1) if mode == "rates" else np.zeros(3)
    clip = spec["clip_obs"] if np.isfinite(spec["clip_obs"]) else float(np.finfo(np.float32).max)
    interface = Table("qg_interface", [
        ("QG_OBS_POS_SCALE", L.OBS_POS_SCALE, "m per observation unit"),
        ("QG_OBS_VEL_SCALE", L.OBS_VEL_SCALE, "m/s"), ("QG_OBS_RATE_SCALE", L.OBS_RATE_SCALE, "rad/s"),
        ("QG_OBS_REF_SCALE", L.OBS_REF_SCALE, "m/s and m/s^2"), ("QG_OBS_LIMIT", L.OBS_LIMIT, "saturation"),
        ("QG_INTEGRAL_BOUND", bound or 1.0, "error integral bound B, m s"),
        ("QG_FINE_SCALE", fine or 1.0, "fine error scale s, m"),
        ("QG_CLIP_OBS", clip, "clip of the normalised observation"),
        ("QG_ACTION_ALPHA", cfg.action_alpha, "action low-pass weight exp(-dt / tau) (0: off)"),
        ("QG_ACTION_MAX_STEP", cfg.action_rate_limit * dt, "action rate limit: the most the applied action moves "
         "per step (0: off)"),
        ("QG_THRUST_RANGE", 4.0 * v.b * hi2, "wrench/rates: thrust at action +1, N"),
        ("QG_TORQUE_X", v.arm * v.b * hi2 * sx, "wrench: torques at action +1, N m"),
        ("QG_TORQUE_Y", v.arm * v.b * hi2 * sy, ""), ("QG_TORQUE_Z", 2.0 * v.k * hi2, ""),
        ("QG_ACCEL_SCALE", cfg.residual_accel_scale, "residual_accel: m/s^2 (rad/s^2 on yaw) at action +-1"),
        ("QG_OBS_DELAY", obs_delay, "obs_predict_delay: the measurement's age plus the actuation delay, s, the "
         "observation is predicted over (0: the state estimate is current)"),
    ] + _guard_rows(cfg), "the env's observation and action interface (quad_gym.envs.layout, EnvConfig)")
    layers = np.asarray(spec["table"], dtype=np.int64)
    weights, table = [], []
    for off, n_in, n_out, act in layers:
        w = np.asarray(spec["params"][off:off + n_in * n_out]).reshape(n_in, n_out)
        b = np.asarray(spec["params"][off + n_in * n_out:off + n_in * n_out + n_out])
        table.append((sum(x.size for x in weights), n_in, n_out, act))
        weights += [np.ascontiguousarray(w.T).ravel(), b]
    flat = np.concatenate(weights)
    mean, scale = np.asarray(spec["obs_mean"]), np.asarray(spec["obs_scale"])
    check_finite(np.concatenate([flat, mean, 1.0 / scale]), "policy weights and normalisation")
    width = int(max(obs_size, layers[:, 1].max(), layers[:, 2].max()))
    tables = vehicle_tables(v, dt) + [
        interface,
        Block("QG_HOVER_ACTION", np.asarray(hover), "the previous action at a reset (the env's hover action)"),
    ] + ([Block("QG_RATE_GAIN", rate_gain, "rates: body-rate loop gain, 1/s"),
          Block("QG_RATE_LIMIT", rate_limit, "rates: body rate at action +-1, rad/s")] if mode == "rates" else []) + [
        Block("QG_OBS_MEAN", mean, "observation normalisation: mean"),
        Block("QG_OBS_INV_SCALE", 1.0 / scale, "1 / sqrt(var + eps)"),
        Block("QG_LAYERS", np.asarray(table, dtype=np.int64), "layers: weight offset, n_in, n_out, activation "
              f"({', '.join(f'{i} {a}' for i, a in enumerate(_ACT_NAMES))})", ctype="int"),
        Block("QG_WEIGHTS", flat, f"actor weights, {flat.size} floats: per layer (n_out, n_in) row-major, then biases"),
    ]
    defines = {"DT": c_float(dt), "OMEGA_MIN": c_float(v.omega_min), "OMEGA_MAX": c_float(v.omega_max),
               "ENTRANT_HASH": f'"{digest}"', "OBS_SIZE": str(obs_size)}
    macros = [f"#define QG_OBS_SIZE {obs_size}", f"#define QG_MLP_WIDTH {width}", f"#define QG_NUM_LAYERS {len(table)}",
              f"#define QG_ACTION_MODE {C_MODES[mode]}", f"#define QG_FILTER_ORDER {order}",
              f"#define QG_ERROR_INTEGRAL {int(bound > 0)}", f"#define QG_FINE_ERROR {int(fine > 0)}",
              f"#define QG_GUARD {int(cfg.residual_guard is not None)}", f"#define QG_PREDICT_DELAY {int(obs_delay > 0)}"]
    arch = " -> ".join([str(obs_size)] + [f"{n_out} {_ACT_NAMES[a]}" for _, _, n_out, a in table])
    law = [f"Law: learned policy, action mode {mode!r}: the env's observation ({base} entries: errors, rotation,",
           "rates, reference, previous action), " + ("the error integral (bound %g m s), " % bound if bound else "")
           + ("the fine error (scale %g m), " % fine if fine else "") + "the frozen normalisation,",
           f"the MLP {arch}, the clip to [-1, 1], the action low-pass (tau {cfg.action_time_constant:g} s, "
           f"order {order}), " + (f"the rate limit ({cfg.action_rate_limit:g} per s) " if cfg.action_rate_limit else "")
           + (f"the residual guard ({_guard_text(cfg.residual_guard)}) " if cfg.residual_guard else "")
           + "and the action map",
           {"rotors": "(rotor speeds linear in the action).",
            "wrench": "(collective thrust and body torques through the mixer).",
            "rates": "(collective thrust, the body-rate loop, then the mixer).",
            "residual_accel": "(the reference controller's command for the shaped reference, below)."}[mode],
           "The observation is built from measured[] in float32; the rotation matrix from the Euler angles"
           + (f"; its position error and rotation predicted over {obs_delay:g} s (obs_predict_delay)." if obs_delay
              else ".")]
    fields_ = ["float prev_action[4];  /* the previous applied action (the low-pass state) */",
               "float filter_stage[4]; /* action_filter_order 2: the low-pass's first stage */",
               "float integral[3];     /* error integral, m s */",
               "float attitude_command[3]; /* NaN: a policy commands no attitude */",
               "int started;           /* 1 once a step ran since the reset */",
               "int guard_hold;        /* residual guard: steps it still holds the residual at zero */",
               "int guard_triggers;    /* residual guard: times it engaged since the reset */"]
    frags, subs, types = ["common.c", "rotmat.c", "policy.c"], {}, []
    if mode == "residual_accel":  # the reference controller's C, as static functions over a nested state

        ref = reference_controller(pol, cfg)
        ref_law, ref_fields, ref_tables, ref_frags, switches = EXPORTERS[type(ref)](ref)
        tables += ref_tables
        macros += [f"#define {k} {x}" for k, x in switches.items()]
        macros += ["", f"static const {prefix}_ref_state qg_ref_zero; /* the reference controller after a reset */"]
        frags = ["common.c", "rotmat.c", "agdi.c", "policy.c"]
        subs = {"A": "qg_ref", "AS": f"{prefix}_ref_state", "AZ": "qg_ref_zero", "LINK": "static "}
        types = ["/* The reference controller's state, part of the policy's. */", "typedef struct {"]
        types += [f"    {f}" for f in ref_fields] + [f"}} {prefix}_ref_state;", ""]
        fields_.append(f"{prefix}_ref_state ref; /* the reference controller ({type(ref).__name__}) */")
        law += [f"Residual: the action adds {cfg.residual_accel_scale:g} m/s^2 (rad/s^2 on yaw) per unit to the "
                "reference",
                "acceleration the reference controller tracks; its rotor command flies. " + " ".join(ref_law)]
    prog = CProgram(prefix=prefix, title="learned policy exported by quad_gym", provenance=provenance,
                    contract=contract_lines(prefix, v, dt, law), state_fields=fields_, tables=tables,
                    fragments=frags, defines=defines, macros=macros, subs=subs, types=types)
    return prog


def _hover_action(mode: str, v) -> list:
    """The env's previous action at a reset (``QuadBatch._hover_action``)."""
    if mode == "rotors":
        return [2.0 * (w - v.omega_min) / (v.omega_max - v.omega_min) - 1.0 for w in v.hover_omegas]
    if mode in ("wrench", "rates"):
        return [2.0 * v.mass * v.g / v.max_thrust - 1.0, 0.0, 0.0, 0.0]
    return [0.0, 0.0, 0.0, 0.0]


def reference_controller(pol, cfg):
    """The residual's reference controller as the env builds it (its nominal vehicle and rate)."""

    return load_controller(pol.config.reference_controller, cfg.vehicle, cfg.dt, 1)


def learned_files(ent, fmt: str, vehicle="x4_flyer", obs_delay: float = 0.0):
    """``({relative path: text}, runs)`` of every run of the learned entrant ``ent``; ``obs_delay`` (s): what a
    policy with ``obs_predict_delay`` predicts its observation over in C (0: the estimate it is given is current)."""

    loaded = []
    for run_dir, run in ent.runs:  # every check before any text is made
        label = f"{ent.name}/{run}" if run else ent.name
        pol, spec, aug = _load(run_dir, label)
        cfg = policy_interface_config(pol, vehicle)
        if fmt == "c" and cfg.action_mode not in C_MODES:
            raise NotExportableError(
                f"entrant {label!r} cannot be exported to C: action mode {cfg.action_mode!r} is not one the C "
                f"export implements ({', '.join(C_MODES)}; --format onnx exports its actor)")
        if fmt == "c" and cfg.action_mode == "residual_accel":

            ref = reference_controller(pol, cfg)
            if type(ref) not in EXPORTERS:
                raise NotExportableError(f"entrant {label!r} cannot be exported to C: its reference controller "
                                         f"{pol.config.reference_controller} has no export hook")
        if obs_delay and not cfg.obs_predict_delay:
            raise NotExportableError(f"--obs-delay: entrant {label!r} does not predict its observation "
                                     "(obs_predict_delay is off in its config); leave --obs-delay at 0")
        if obs_delay and fmt != "c":
            raise NotExportableError("--obs-delay is for --format c (an ONNX actor takes the env's observation, "
                                     "already predicted)")
        loaded.append((run_dir, run, label, pol, spec, aug, cfg))
    files, runs = {}, []
    for run_dir, run, label, pol, spec, aug, cfg in loaded:
        digest = policy_hash(run_dir)
        prefix = c_prefix(ent.name, run)
        folder = run or "."
        at = "" if folder == "." else folder + "/"
        if fmt == "c":
            provenance = [f"Entrant: learned policy {label!r} ({pol.config.algo}, action mode {cfg.action_mode!r}), "
                          f"vehicle {vehicle if isinstance(vehicle, str) else json.dumps(vehicle, sort_keys=True)}, "
                          f"{1.0 / cfg.dt:g} Hz",
                          f"Entrant hash (sha256 of its weights, architecture, normalisation, config): {digest}",
                          f"Written by quad_gym {quad_gym.__version__} (quad-gym export); do not edit."]
            prog = _c_program(pol, spec, aug, cfg, prefix, provenance, digest, obs_delay)
            names = {f"{at}{prefix}.h": prog.header(), f"{at}{prefix}.c": prog.source()}
        else:

            names = {f"{at}{prefix}.onnx": onnx_bytes(spec, f"{label} ({digest[:12]})")}
        files.update(names)
        runs.append({"run": run, "folder": folder, "prefix": prefix, "hash": digest, "kind": "policy",
                     "action_mode": cfg.action_mode, "obs_size": int(spec["obs_size"]),
                     "vehicle": cfg.vehicle.to_array().tolist(), "dt": cfg.dt,
                     "files": sorted(n.rpartition("/")[2] for n in names)})
    return files, runs
