"""Batch-invariant inference of a trained SB3 MLP actor, in float64 without torch.

:func:`extract_actor` turns a loaded :class:`train.inference.policy.LearnedPolicy` into plain
arrays (picklable, no torch); :class:`ExactActor` evaluates them row by row with
:func:`mlp_forward`, so a row's action does not depend on the batch around it and
results do not depend on how episodes are chunked into batches. :func:`check_actor`
compares it with the torch forward pass. Architectures it does not recognise fall back
to :class:`PaddedActor`: torch in fixed, zero-padded batches of ``POLICY_BATCH`` rows.
Used by the benchmark (``bench/``); importing this module imports neither torch nor
stable-baselines3.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["mlp_forward", "extract_actor", "ExactActor", "RoutedActor", "check_actor", "PaddedActor", "POLICY_BATCH"]

#: Rows per torch call of :class:`PaddedActor` (fixed, so float32 products keep one shape).
POLICY_BATCH = 32

@njit(cache=True)
def mlp_forward(x, params, table, out):
    """Row by row MLP in float64. ``table`` rows are ``(offset, n_in, n_out, activation)``;
    a layer's weights are ``params[offset : offset + n_in * n_out]`` stored (n_in, n_out)
    row-major, then its ``n_out`` biases. Each output element is the same sequence of
    IEEE operations whatever the batch (no reassociation, no fastmath), so a row's result
    does not depend on the rows around it."""
    width = x.shape[1]
    for layer in range(table.shape[0]):
        width = max(width, table[layer, 1], table[layer, 2])
    N = x.shape[0]
    A = np.empty((N, width))
    B = np.empty((N, width))
    A[:, : x.shape[1]] = x
    n_last = x.shape[1]
    for layer in range(table.shape[0]):
        off, n_in, n_out, act = table[layer, 0], table[layer, 1], table[layer, 2], table[layer, 3]
        W = params[off : off + n_in * n_out].reshape((n_in, n_out))
        bias = params[off + n_in * n_out : off + n_in * n_out + n_out]
        for n in range(N):
            row = B[n]
            arow = A[n]
            for j in range(n_out):
                row[j] = 0.0
            for k in range(n_in):
                xk = arow[k]
                wk = W[k]
                for j in range(n_out):
                    row[j] += xk * wk[j]
            for j in range(n_out):
                v = row[j] + bias[j]
                if act == 1:
                    v = math.tanh(v)
                elif act == 2:
                    v = v if v > 0.0 else 0.0
                elif act == 3:
                    v = v if v > 0.0 else math.expm1(v)
                elif act == 4:
                    v = v if v > 0.0 else 0.01 * v
                elif act == 5:
                    v = 1.0 / (1.0 + math.exp(-v))
                elif act == 6:
                    v = v / (1.0 + math.exp(-v))
                row[j] = v
        A, B = B, A
        n_last = n_out
    for n in range(N):
        for j in range(n_last):
            out[n, j] = A[n, j]


def extract_actor(policy) -> dict | None:
    """The deterministic actor of a loaded :class:`train.inference.policy.LearnedPolicy` as plain float64
    arrays (picklable, no torch): ``{"params", "table", "obs_mean", "obs_scale", "clip_obs",
    "obs_size"}``, read from its stored weights (:meth:`train.inference.policy.LearnedPolicy.actor_spec`:
    PPO/A2C Gaussian or unsquashed gSDE mean, SAC tanh(mean), TD3 mu); None when the
    architecture is not a plain MLP."""
    return policy.actor_spec()


class ExactActor:
    """Observation normalisation + :func:`mlp_forward` (float64, row by row) + clip to [-1, 1]."""

    def __init__(self, spec: dict):
        self.params = np.ascontiguousarray(spec["params"], dtype=np.float64)
        self.table = np.ascontiguousarray(spec["table"], dtype=np.int64)
        self.mean = np.asarray(spec["obs_mean"], dtype=np.float64)
        self.scale = np.asarray(spec["obs_scale"], dtype=np.float64)
        self.clip = float(spec["clip_obs"])

    def __call__(self, obs) -> np.ndarray:
        x = (np.asarray(obs, dtype=np.float64) - self.mean) / self.scale
        if math.isfinite(self.clip):
            np.clip(x, -self.clip, self.clip, out=x)
        out = np.empty((x.shape[0], 4))
        mlp_forward(np.ascontiguousarray(x), self.params, self.table, out)
        return np.clip(out, -1.0, 1.0)


class RoutedActor:
    """Several actors side by side in one batch: rows come in blocks of ``block``, block ``j``
    going to ``actors[j % len(actors)]`` (the bench flies a set's runs on the same episodes as
    one batch: run-major, the nominal episodes then their lag twins). Each row goes through its
    own actor alone, and :class:`ExactActor` is row by row, so every row's action is bit for bit
    what that actor gives when it flies alone."""

    def __init__(self, actors, block: int):
        if not actors or block < 1:
            raise ValueError("RoutedActor needs at least one actor and a block of >= 1 rows")
        self.actors = list(actors)
        self.block = int(block)
        self._rows: dict = {}

    def _route(self, n: int) -> list:
        rows = self._rows.get(n)
        if rows is None:
            owner = (np.arange(n) // self.block) % len(self.actors)
            rows = self._rows[n] = [np.flatnonzero(owner == j) for j in range(len(self.actors))]
        return rows

    def __call__(self, obs) -> np.ndarray:
        obs = np.asarray(obs)
        out = np.empty((obs.shape[0], 4))
        for act, rows in zip(self.actors, self._route(obs.shape[0])):
            if rows.size:
                out[rows] = act(obs[rows])
        return out


def check_actor(spec, policy, n: int = 64, tol: float = 1e-4) -> float:
    """Largest |exact - torch| action difference on typical observations; raises if > tol."""
    rng = np.random.default_rng(0)
    obs = (rng.normal(size=(n, policy.observation_size)) * spec["obs_scale"] + spec["obs_mean"]).astype(np.float32)
    diff = float(np.max(np.abs(ExactActor(spec)(obs) - np.asarray(policy.act(obs), dtype=np.float64))))
    if not diff <= tol:
        raise ValueError(f"the float64 re-implementation of the policy differs from torch by {diff:.2e}")
    return diff


class PaddedActor:
    """Fallback: the policy's own (torch) ``act`` in fixed-size, zero-padded batches of
    ``batch`` rows, so the float32 matrix products always have the same shape."""

    def __init__(self, act, obs_size: int, batch: int = POLICY_BATCH):
        self.act = act
        self.batch = int(batch)
        self._buf = np.zeros((self.batch, obs_size), dtype=np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        n = obs.shape[0]
        out = np.empty((n, 4), dtype=np.float64)
        for lo in range(0, n, self.batch):
            hi = min(n, lo + self.batch)
            self._buf[:] = 0.0
            self._buf[: hi - lo] = obs[lo:hi]
            out[lo:hi] = np.asarray(self.act(self._buf), dtype=np.float64)[: hi - lo]
        return out
