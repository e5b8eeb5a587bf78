"""A batch's kernels run over env ranges on several threads (the vector env's ``threads``).

Every per-env array of a batch has the env as its leading axis and every env's arithmetic
is its own, so a kernel called on rows ``lo:hi`` of each per-env array (views, no copies)
computes exactly those envs, bit for bit as in the whole-batch call. The step kernels and the
estimator's step release the GIL (``nogil=True``), so the ranges run side by side on
Python threads: the calling thread runs the first range, a shared pool the others.

Range boundaries are multiples of :data:`LANES` (the estimator's SIMD block and the
physics' one), so no block is split. A range is worth a thread only with enough envs in it:
below :data:`MIN_ENVS_PER_THREAD` per thread the hand-off (some 10-50 us) costs more than
the thread saves, and fewer ranges are used.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

__all__ = ["LANES", "MIN_ENVS_PER_THREAD", "EnvThreads", "env_ranges", "check_threads"]

#: Envs per SIMD block of the kernels (quad_gym.ekf_covariance._BLOCK): ranges never split one.
LANES = 16
#: Fewest envs a range takes (below it the hand-off costs more than the thread saves).
MIN_ENVS_PER_THREAD = 256

_POOL = None
_POOL_LOCK = threading.Lock()


def check_threads(threads) -> int:
    """``threads`` as an int, or a named ``ValueError``: an integer in [1, 64]."""
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or not 1 <= threads <= 64:
        raise ValueError(f"threads must be an integer in [1, 64] (the kernels' worker threads), got {threads!r}")
    return int(threads)


def env_ranges(n: int, threads: int) -> list[tuple[int, int]]:
    """``n`` envs split into at most ``threads`` contiguous ranges of nearly equal size, each of at
    least :data:`MIN_ENVS_PER_THREAD` envs (one range when there are fewer), the inner
    boundaries multiples of :data:`LANES`."""
    k = max(1, min(threads, n // MIN_ENVS_PER_THREAD))
    blocks = -(-n // LANES)
    cuts = [min(n, (blocks * j // k) * LANES) for j in range(k + 1)]
    return [(lo, hi) for lo, hi in zip(cuts[:-1], cuts[1:]) if hi > lo]


def _pool() -> ThreadPoolExecutor:
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=63, thread_name_prefix="quad_gym-kernel")  # threads <= 64
        return _POOL


def _rows(args: tuple, lo: int, hi: int, shared: frozenset) -> tuple:
    """``args`` with rows ``lo:hi`` of each per-env item: an array, or a tuple of arrays (a
    record); the items at the positions in ``shared`` (the settings) as they are."""
    return tuple(a if k in shared else (tuple(x[lo:hi] for x in a) if isinstance(a, tuple) else a[lo:hi])
                 for k, a in enumerate(args))


class EnvThreads:
    """One kernel's argument tuples for each env range of a batch, and the call that runs them.

    ``args``: what the kernel takes for the whole batch; ``shared``: the positions in it that
    are not per env. The per-range tuples hold views of the batch's own arrays, built once:
    a batch never replaces its arrays, it writes into them."""

    def __init__(self, n: int, threads: int, args: tuple, shared: tuple[int, ...]):
        self.ranges = env_ranges(n, threads)
        self._source, self._shared = args, frozenset(shared)
        self.args = self._views()

    def _views(self) -> list:
        return [_rows(self._source, lo, hi, self._shared) for lo, hi in self.ranges]

    # A pickle (or deep copy) keeps the source arrays as the batch's own (its memo), but would turn
    # the views into copies of their own: they are rebuilt from the source instead.
    def __getstate__(self) -> dict:
        return {"ranges": self.ranges, "_source": self._source, "_shared": self._shared}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.args = self._views()

    @property
    def parallel(self) -> bool:
        return len(self.ranges) > 1

    def run(self, kernel, tail: tuple = ()):
        """``kernel(*range_args, *tail_rows)`` for every range, side by side; ``tail``: per-env
        arrays of this call (sliced by range too). Returns the ranges' results, in order."""
        pool = _pool()
        calls = [(a, tuple(t[lo:hi] for t in tail)) for a, (lo, hi) in zip(self.args, self.ranges)]
        futures = [pool.submit(kernel, *a, *t) for a, t in calls[1:]]
        try:
            first = kernel(*calls[0][0], *calls[0][1])
        finally:  # every range has ended before the batch is read or stepped again, even on an error
            rest = [f.result() for f in futures]
        return [first] + rest
