"""How quad_gym's numba helpers compile: :func:`inlined`.

A kernel, a function Python calls, is ``@njit(cache=True)``. A helper that kernels call
(the RK4 stage, the mixer, a sensor sample, ...) is ``@inlined``: numba types and lowers it
once per signature, and LLVM inlines it into each kernel (``forceinline``). It has no
cache entry of its own: each kernel's cache holds its copy. It can still be called from Python
(tests do), compiling there on first use.

numba's own ``inline="always"`` copies a helper's IR into every call site and types the
copy again. That made the first step of a fresh install compile for 43 s here; with
``@inlined`` it took 25 s. The machine code per step is unchanged: the same IEEE operations
in the same order, so the same bits (``benchmarks/first_step.py``,
``benchmarks/speed_vs.py``).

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
