"""Views of arrays without numba's reference counting, for the compiled kernels (numba; optional extra ``fast``).

numba increments and decrements (atomically) the reference count of every array bound to a variable,
passed to an inlined helper or sliced, and calls a routine for every ``reshape``; in the kernels' row loops
that was most of the time (docs/performance.md, "Session 4: batched filter" and "Session 5").  The three
intrinsics here are the one implementation every kernel module uses (:mod:`c3bf.batch._kernels`,
:mod:`c3bf._numba.single`, :mod:`c3bf._numba.qp`, :mod:`c3bf._numba.lv2`):

* :func:`borrow` -- the same array with a NULL meminfo (each count becomes a test of a null pointer);
* :func:`keep` -- a use of an array that does nothing, after the last use of its borrowed views;
* :func:`view` -- a borrowed C-order view of ``shape`` at an element offset of a contiguous array.

A borrowed array is valid only while its owner lives: the kernels borrow their arguments (held by the
caller for the whole call) and their scratch arrays (kept alive by :func:`keep`).  Data, shapes and
strides are unchanged, so results are bit for bit those of the plain arrays.
"""

from __future__ import annotations

from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

__all__ = ["borrow", "keep", "view"]


@intrinsic
def borrow(typingctx, arr):
    """A view of ``arr`` without its reference count (a borrowed array: valid while ``arr`` lives).

    numba increments and decrements (atomically) the reference count of every array bound to a
    variable, passed to an inlined helper or sliced; in the row loops that is tens of atomic
    operations per (row, obstacle) pair, most of the kernels' time.  A view whose meminfo is NULL
    turns each of them into a test of a null pointer.  The kernels borrow their array arguments
    (held by the caller for the whole call) and their scratch arrays (kept alive by :func:`_keep`
    at the end of the kernel); the data, shapes and strides are those of ``arr``, so results are
    unchanged bit for bit.
    """
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, sig, args):
        src = context.make_array(arr)(context, builder, value=args[0])
        dst = context.make_array(arr)(context, builder)
        context.populate_array(dst, data=src.data, shape=src.shape, strides=src.strides, itemsize=src.itemsize,
                               meminfo=None, parent=None)
        return dst._getvalue()

    return arr(arr), codegen


@intrinsic
def keep(typingctx, arr):
    """A use of ``arr`` that does nothing: placed after the last use of its borrowed views, so the array
    (the owner of their memory) is not freed before."""

    def codegen(context, builder, sig, args):
        return context.get_dummy_value()

    return types.none(arr), codegen


@intrinsic
def view(typingctx, arr, offset, shape):
    """The C-order array of ``shape`` on the elements ``offset, offset + 1, ...`` of the contiguous ``arr``,
    borrowed: ``arr.reshape(-1)[offset:offset + prod(shape)].reshape(shape)`` without a slice's bound
    normalisation or numba's reshape routine (a call per reshape: half of a one-obstacle step), and
    with a NULL meminfo like :func:`borrow` (valid while the owner of ``arr`` lives).
    The caller guarantees the range (every use is a part of the workspace, a row of ``T`` or of ``P``).
    """
    if not (isinstance(arr, types.Array) and arr.layout == "C" and isinstance(offset, types.Integer)
            and isinstance(shape, types.UniTuple) and isinstance(shape.dtype, types.Integer)):
        return None
    nd = shape.count
    ret = types.Array(arr.dtype, nd, "C")

    def codegen(context, builder, sig, args):
        src = context.make_array(arr)(context, builder, value=args[0])
        dims = [context.cast(builder, v, shape.dtype, types.intp) for v in cgutils.unpack_tuple(builder, args[2], nd)]
        strides = [None] * nd
        step = src.itemsize
        for k in range(nd - 1, -1, -1):
            strides[k] = step
            step = builder.mul(step, dims[k])
        start = context.cast(builder, args[1], offset, types.intp)
        data = builder.gep(src.data, [start])
        dst = context.make_array(ret)(context, builder)
        context.populate_array(dst, data=data, shape=dims, strides=strides, itemsize=src.itemsize,
                               meminfo=None, parent=None)
        return dst._getvalue()

    return ret(arr, offset, shape), codegen
