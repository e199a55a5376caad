"""A software prefetch hint for the force pass: ``prefetch_row(a, i)`` asks the processor to
bring the cache line of ``a[i]`` (1-D) or ``a[i, 0]`` (2-D) towards the core (LLVM's
``llvm.prefetch``, read, highest locality; x86 ``prefetcht0``).  It changes no value and
cannot fault (a prefetch of an invalid address is dropped), so it is only a question of speed.
"""
from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def prefetch_row(typingctx, arr, idx):
    """Prefetch the cache line of ``arr[idx]`` or ``arr[idx, 0]``; no bounds check."""
    if not isinstance(arr, types.Array) or not isinstance(idx, types.Integer):
        return None
    sig = types.void(arr, idx)

    def codegen(context, builder, signature, args):
        aryty, idxty = signature.args
        ary = context.make_array(aryty)(context, builder, args[0])
        i = context.cast(builder, args[1], idxty, types.intp)
        inds = [i] + [context.get_constant(types.intp, 0)] * (aryty.ndim - 1)
        ptr = cgutils.get_item_pointer2(context, builder, data=ary.data,
                                        shape=cgutils.unpack_tuple(builder, ary.shape),
                                        strides=cgutils.unpack_tuple(builder, ary.strides),
                                        layout=aryty.layout, inds=inds, wraparound=False,
                                        boundscheck=False)
        i8p = builder.bitcast(ptr, ir.IntType(8).as_pointer())
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p.type, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0")
        builder.call(fn, [i8p, i32(0), i32(3), i32(1)])   # read, locality 3, data cache
        return context.get_dummy_value()

    return sig, codegen
