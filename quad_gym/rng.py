"""Counter-based random numbers for the kernels.

A noise sample is a pure function of ``(key, counter, channel)``:

* ``key``: one per episode and per noise source (e.g. wind), a ``uint64``;
* ``counter``: the time index (control step), so step ``k`` draws the same number whether
  the environment is simulated alone or inside a batch, in any order;
* ``channel``: which of several simultaneous samples (e.g. the five turbulence filter
  inputs of ``quad_gym.wind``).

No per-environment generator object exists, so batched and sequential runs are
bit-identical by construction. The hash is three rounds of SplitMix64 (Steele, Lea and
Flood 2014, the finaliser of ``java.util.SplittableRandom``), whose 64-bit avalanche is
ample for simulation noise (not for cryptography).

Each ``(key, counter, channel)`` triple should serve one purpose: ``hash_normal`` reuses
the ``hash_uniform`` value of the same triple as one of its two Box-Muller uniforms.

All integer work is done in ``np.uint64`` on purpose: in numba, mixing ``uint64`` with
``int64`` promotes to ``float64`` and silently destroys the hash. Multiplication wraps
modulo 2**64, which is what the hash wants. The functions are ``@njit``; they are also
callable from plain Python (numba compiles them on first call).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["splitmix64", "hash_uniform", "hash_normal"]

_TWO_PI = 2.0 * math.pi
_INV_2_52 = 1.0 / 4503599627370496.0  # 2**-52


@njit(cache=True)
def splitmix64(x):
    """SplitMix64 step: a bijective 64-bit mix of ``x`` (taken as uint64)."""
    z = np.uint64(x) + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True)
def _hash3(key, counter, channel):
    # Chained (not xor-summed) so that swapping counter and channel gives another value.
    h = splitmix64(np.uint64(key))
    h = splitmix64(h ^ np.uint64(counter))
    return splitmix64(h ^ np.uint64(channel))


@njit(cache=True)
def _to_unit(h):
    # Top 52 bits, centred in their bin: values 2^-53 ... 1 - 2^-53, all exact in float64,
    # so never 0 or 1 (with 53 bits the top bin centre 1 - 2^-54 would round to 1.0).
    return (float(h >> np.uint64(12)) + 0.5) * _INV_2_52


@njit(cache=True)
def hash_uniform(key, counter, channel):
    """Uniform float64 in the open interval (0, 1), a pure function of the three ints."""
    return _to_unit(_hash3(key, counter, channel))


@njit(cache=True)
def hash_normal(key, counter, channel):
    """Standard normal float64 (Box-Muller on two hashed uniforms of the triple)."""
    h = _hash3(key, counter, channel)
    u1 = _to_unit(h)
    u2 = _to_unit(splitmix64(h))
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(_TWO_PI * u2)
