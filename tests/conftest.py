"""Shared fixtures for the env tests."""

import numpy as np
import pytest


class StubReferenceController:
    """A minimal reference controller for ``action_mode="residual"`` (the real default,
    ``baselines.agdi:AGDI``, is tested separately once it exists).

    It follows the :class:`baselines.base.Controller` protocol the env relies on
    (``factory(vehicle=, dt=, num_envs=)``, ``reset(mask)``, ``compute(measured, ref)``
    -> rotor speeds (N, 4) in rad/s): hover speed plus a small altitude P-D term, and an
    internal step counter per env so that a missed ``reset`` would show.
    """

    def __init__(self, vehicle, dt, num_envs):
        self.vehicle = vehicle
        self.dt = dt
        self.num_envs = num_envs
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self.resets = 0

    def reset(self, mask=None):
        self.resets += 1
        if mask is None:
            self.steps[:] = 0
        else:
            self.steps[np.asarray(mask, dtype=bool)] = 0

    def compute(self, measured, reference):
        measured = np.asarray(measured)
        reference = np.asarray(reference)
        ez = reference[:, 2] - measured[:, 2]
        evz = reference[:, 5] - measured[:, 5]
        h = self.vehicle.hover_omega
        w = h * (1.0 + 0.05 * np.tanh(ez + 0.5 * evz)) + 0.01 * np.minimum(self.steps, 10)
        self.steps += 1
        return np.repeat(w[:, None], 4, axis=1)


@pytest.fixture
def stub_controller():
    return StubReferenceController
