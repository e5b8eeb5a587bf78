"""How quad_gym's numba helpers compile: :func:`inlined`.

A kernel, a function Python calls, is ``@njit(cache=True)``. A helper that kernels call
(the RK4 stage, the mixer, a sensor sample, ...) is ``@inlined``: numba types and lowers it
once per signature, and LLVM inlines it into each kernel (``forceinline``). It has no
cache entry of its own: each kernel's cache holds its copy. It can still be called from Python
(tests do), compiling there on first use.

numba's own ``inline="always"`` copies a helper's IR into every call site and types the
copy again: it was most of the first step's compile time (``benchmarks/first_step.py``: 38 s
with it, 20 s with ``@inlined``, side by side). The machine code per step is unchanged: the
same IEEE operations in the same order, the same bench rows bit for bit. The EKF's helpers keep
numba's inlining (:mod:`quad_gym.estimator`, at its kernels): an ``@inlined`` helper is compiled
with its own fast-math flags, so inside the estimator step (``reassoc``, ``contract``) its
results moved in the last bits; compiled with the step's flags they keep every bit, but the
filter ran 5-30 % slower. ``dynamics.euler_to_quat``, which the filter also calls, stays with them.

A helper compiled without an explicit ``error_model`` takes the one of the kernel that first
compiles it. The physics helpers state theirs (``dynamics._inlined``), so their code does not
depend on which kernel a process compiles first.
"""

from __future__ import annotations

from numba import njit

__all__ = ["inlined"]


def inlined(fn=None, **options):
    """``@inlined`` or ``@inlined(**numba_options)``: a helper for numba kernels (see the module)."""
    decorate = njit(forceinline=True, **options)
    return decorate if fn is None else decorate(fn)
