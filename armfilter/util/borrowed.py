"""borrowed(x): inside a compiled function, the same arrays (a nested tuple of them, or one)
without numba's reference counts, for the duration of the call that owns them.

numba counts references to every array it passes between functions, unpacks from a tuple or
slices, with an atomic add on the array's memory record: the compiled search spent about a
quarter of its time in those adds (the state bounds' ~60 arrays, copied into each inlined
state check). An array whose memory record is null is never counted (numba's incref and decref
return at once, as for arrays made from global constants), so a function that gets its
arguments from Python (which keep them alive for the call) and passes on `borrowed(args)`
pays no counts below it. The views must not outlive the call: never return or store them.
"""
from __future__ import annotations

from numba.core import cgutils, types
from numba.extending import intrinsic


def _borrow(context, builder, ty, value):
    if isinstance(ty, types.Array):
        array = context.make_array(ty)(context, builder, value=value)
        view = context.make_array(ty)(context, builder)
        for field in ("nitems", "itemsize", "data", "shape", "strides"):
            setattr(view, field, getattr(array, field))
        view.meminfo = cgutils.get_null_value(view.meminfo.type)
        view.parent = cgutils.get_null_value(view.parent.type)
        return view._getvalue()
    if isinstance(ty, types.BaseTuple):
        out = cgutils.get_null_value(value.type)
        for i, member in enumerate(ty):
            out = builder.insert_value(out, _borrow(context, builder, member, builder.extract_value(value, i)), i)
        return out
    return value


@intrinsic
def borrowed(typingctx, x):
    """x (an array, or a tuple of arrays, tuples and scalars, nested) with every array's memory
    record null: the same data, shapes and strides, never reference counted."""
    def codegen(context, builder, signature, args):
        return _borrow(context, builder, signature.args[0], args[0])

    return x(x), codegen

