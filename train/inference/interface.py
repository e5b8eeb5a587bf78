"""A learned policy's env interface: the env settings it was trained with that it must fly with
(action mode, rates, filters, the residual's controller), read from its training config."""

from __future__ import annotations

__all__ = ["POLICY_ENV_KEYS", "RESIDUAL_GUARD", "policy_interface", "policy_env_kwargs", "with_residual_guard"]

#: Env keyword arguments that belong to a policy (its trained interface), not to a scenario.
POLICY_ENV_KEYS = ("action_mode", "residual_scale", "residual_accel_scale", "reference_controller", "control_rate",
                   "physics_rate", "action_time_constant", "action_filter_order", "action_rate_limit", "rate_gain",
                   "rate_limits", "obs_predict_delay")

#: The bench's envelope for residual entrants (``residual_guard``, quad_gym.envs.residual_guard):
#: chosen on validation seeds (benchmarks/residual_guard.py, docs/experiments.md).
RESIDUAL_GUARD = {"max_tilt_deg": 20.0, "max_rate": 1.5, "max_residual": 0.8, "hold_s": 2.0}

_RESIDUAL_MODES = ("residual", "residual_accel")


def policy_interface(train_kw: dict) -> dict:
    """A policy's interface settings (``POLICY_ENV_KEYS``) from its training env kwargs."""
    return {k: train_kw[k] for k in POLICY_ENV_KEYS if train_kw.get(k) is not None}


def policy_env_kwargs(policy_env: dict | None, scenario_kwargs: dict) -> dict:
    """The scenario's env kwargs with a policy's interface settings (``POLICY_ENV_KEYS``)."""
    kw = dict(scenario_kwargs)
    kw.update(policy_env or {})
    return kw


def with_residual_guard(env_kwargs: dict, guard: dict | None = RESIDUAL_GUARD) -> dict:
    """``env_kwargs`` of a residual policy (``action_mode`` "residual" or "residual_accel") with
    the guard ``guard`` (default :data:`RESIDUAL_GUARD`) unless they set ``residual_guard``
    themselves (None: off); other action modes unchanged."""
    if env_kwargs.get("action_mode") not in _RESIDUAL_MODES or "residual_guard" in env_kwargs:
        return dict(env_kwargs)
    return dict(env_kwargs, residual_guard=None if guard is None else dict(guard))
