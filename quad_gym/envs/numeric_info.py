"""A vector-env wrapper whose ``infos`` hold only numeric arrays, for tensor-based clients.

TorchRL's ``GymWrapper`` infers one spec per info key and stores every key in a
TensorDict: the nested ``reference`` dict becomes a leaf spec that the data does not
match (its fallback ``TensorDictPrimer`` then fails on the batch size) and the ``str``
array ``termination`` has no tensor form. Both have numeric twins in the schema
(:mod:`quad_gym.envs.info`): ``reference_vector`` and ``termination_code``
(``REASONS[code]``), so this wrapper drops the two (and their masks); the env itself
keeps Gymnasium's conventions (``infos["termination"] == "crash"``).
"""

from __future__ import annotations

import gymnasium as gym

__all__ = ["NumericInfo", "NON_NUMERIC_KEYS"]

#: The info keys without a tensor form, each with a numeric twin in the schema.
NON_NUMERIC_KEYS = ("reference", "termination")


class NumericInfo(gym.vector.VectorWrapper):
    """``infos`` without :data:`NON_NUMERIC_KEYS` (everything else, masks included, as is)."""

    @property
    def autoreset_mode(self):
        """The wrapped env's (VectorWrapper forwards no attributes; TorchRL reads this one)."""
        return self.env.autoreset_mode

    @staticmethod
    def _numeric(infos: dict) -> dict:
        for key in NON_NUMERIC_KEYS:
            infos.pop(key, None)
            infos.pop("_" + key, None)
        return infos

    def reset(self, *, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        return obs, self._numeric(infos)

    def step(self, actions):
        obs, rewards, terminated, truncated, infos = self.env.step(actions)
        return obs, rewards, terminated, truncated, self._numeric(infos)
