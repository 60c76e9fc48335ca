"""Borrowed array views for the compiled hot loops.

numba counts references to every array it hands around (NRT): each time an array is bound
to a variable or passed to a compiled function its meminfo's count is incremented and
later decremented, atomically. At 1 kHz with a dozen arrays per servo tick those atomics
were half the simulator loop's time. ``borrowed(a)`` is the same array (data, shape,
strides, type) without a meminfo: handing it around costs nothing. It is only valid while
its owner lives, so take it from an argument of the compiled function (whose caller holds
the array) and never return it or store it beyond the call.
"""

from __future__ import annotations

from numba import types
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array


@intrinsic
def borrowed(typingctx, arr):
    """The array arr without a reference count of its own (see the module docstring)."""
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, sig, args):
        aryty = sig.args[0]
        src = make_array(aryty)(context, builder, value=args[0])
        out = make_array(aryty)(context, builder)
        populate_array(out, data=src.data, shape=src.shape, strides=src.strides, itemsize=src.itemsize,
                       meminfo=None, parent=None)
        return out._getvalue()

    return arr(arr), codegen
