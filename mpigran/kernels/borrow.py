"""Borrowed references: arrays (and generators) without reference counting.

A compiled function increments and decrements the reference count of every
array it receives (an atomic operation each) on every call. In the
avalanche loop, where a move calls a few kernels with a dozen arrays, that
bookkeeping costs more than the geometry. The loop therefore works on
*borrowed* views: the same data, shape and strides, with no memory-info
pointer, which reference counting skips. A borrowed view must not outlive
the array it came from; the loop holds the originals (in the ``BinState``)
for its whole run.
"""

from numba import config, types
from numba.core import cgutils
from numba.extending import intrinsic


def _same(a):
    return a


if config.DISABLE_JIT:
    borrow = _same
else:

    @intrinsic
    def borrow(typingctx, a):
        """The same array or generator, without a reference to count."""
        if not isinstance(a, types.Array | types.NumPyRandomGeneratorType):
            return None

        def codegen(context, builder, sig, args):
            proxy = cgutils.create_struct_proxy(a)(context, builder, value=args[0])
            proxy.meminfo = cgutils.get_null_value(proxy.meminfo.type)
            proxy.parent = cgutils.get_null_value(proxy.parent.type)
            return proxy._getvalue()

        return a(a), codegen
