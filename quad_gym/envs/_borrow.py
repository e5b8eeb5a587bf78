"""``borrow(arr)``: the same array without its reference-counting handle (numba internals).

Every row view (``state[n]``) of a normal array increments and decrements its reference
count with an atomic instruction, about 30 of them per env in the step kernel, a large
share of its time. Views of a borrowed array skip that. Only for arrays that outlive the
call (the kernel's arguments, which the caller holds), never for anything a kernel
returns or stores.

It rebuilds numba's array struct with a null meminfo, through ``numba.np.arrayobj`` and
``numba.core.cgutils``: internals, so ``pyproject.toml`` bounds numba to the tested
versions and ``tests/test_speed_fences.py`` checks that a build with ``QUAD_GYM_NO_BORROW=1``
(``borrow`` is then the identity) gives the same bits. The numba cache keeps the two
builds apart (``quad_gym._numba_cache``).
"""

from __future__ import annotations

from numba import njit

from .._numba_cache import borrow_enabled

#: False when the environment sets ``QUAD_GYM_NO_BORROW=1``: plain (reference-counted) views.
ENABLED = borrow_enabled()

if ENABLED:
    from numba.core import cgutils
    from numba.extending import intrinsic
    from numba.np.arrayobj import make_array

    @intrinsic
    def borrow(typingctx, arr):
        """The same array (data, shape, strides) without its meminfo: a borrowed reference."""

        def codegen(context, builder, sig, args):
            src = make_array(sig.args[0])(context, builder, value=args[0])
            dst = make_array(sig.return_type)(context, builder)
            dst.meminfo = cgutils.get_null_value(src.meminfo.type)
            dst.parent = src.parent
            dst.nitems = src.nitems
            dst.itemsize = src.itemsize
            dst.data = src.data
            dst.shape = src.shape
            dst.strides = src.strides
            return dst._getvalue()

        return arr(arr), codegen

else:

    @njit(inline="always")
    def borrow(arr):
        return arr
