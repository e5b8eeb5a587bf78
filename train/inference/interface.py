"""A learned policy's env interface: the env settings it was trained with that it must fly with
(action mode, rates, filters, the residual's controller), read from its training config."""

from __future__ import annotations

__all__ = ["POLICY_ENV_KEYS", "policy_interface", "policy_env_kwargs"]

#: Env keyword arguments that belong to a policy (its trained interface), not to a scenario.
POLICY_ENV_KEYS = ("action_mode", "residual_scale", "residual_accel_scale", "reference_controller", "control_rate",
                   "physics_rate", "action_time_constant", "action_filter_order", "rate_gain", "rate_limits")


def policy_interface(train_kw: dict) -> dict:
    """A policy's interface settings (``POLICY_ENV_KEYS``) from its training env kwargs."""
    return {k: train_kw[k] for k in POLICY_ENV_KEYS if train_kw.get(k) is not None}


def policy_env_kwargs(policy_env: dict | None, scenario_kwargs: dict) -> dict:
    """The scenario's env kwargs with a policy's interface settings (``POLICY_ENV_KEYS``)."""
    kw = dict(scenario_kwargs)
    kw.update(policy_env or {})
    return kw
