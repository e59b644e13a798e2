"""borrowed(x): inside a compiled function, the same arrays (a nested tuple of them, or one)
without numba's reference counts, for the duration of the call that owns them.

numba counts references to every array it passes between functions, unpacks from a tuple or
slices, with an atomic add on the array's memory record: perf put about a quarter of the
compiled search in those adds (most of them the state bounds' ~60 arrays, copied into each
inlined state check, since written out in its loop). An array whose memory record is null is
never counted (numba's incref and decref return at once, as for arrays made from global
constants), so a function that gets its arguments from Python (which keep them alive for the
call) and works on `borrowed(args)` pays no counts below it: on top of the checks written out,
MotionBenchMaker plans ~1-5% faster (2-core EPYC). The views must not outlive the call: never
return or store them.
"""
from __future__ import annotations

from numba.core import cgutils, types
from numba.extending import intrinsic


def _borrow(context, builder, ty, value):
    """The LLVM value of `value` (numba type ty) with every array in it given a null meminfo and
    parent."""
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

