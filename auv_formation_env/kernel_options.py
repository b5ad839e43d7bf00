"""How the simulation's compiled body is built and called: its floating-point options
(:data:`KERNEL_FP`, shared with the phases it calls without inlining them, so that their
arithmetic is compiled under the same rules) and the intrinsics of its calling convention
(:func:`borrow`, :func:`carve`, :func:`call_address` with :func:`entry_address`,
:func:`fetch_add`; the design notes' "one compiled body"), and :class:`Held`, the arguments of a
compiled call unboxed once (:func:`hold`).

``error_model="numpy"``: divisions need no Python ``ZeroDivisionError`` checks (non-finite
states are caught by the kernel's status check instead). ``fastmath``: only the flags that keep
IEEE semantics for NaN/inf (the status check needs them) and the order of every sum
(``reassoc`` is off): fused multiply-adds, reciprocal multiplication, no signed zeros.
"""

from __future__ import annotations

__all__ = [
    "KERNEL_FP",
    "Held",
    "borrow",
    "call_address",
    "carve",
    "entry_address",
    "fetch_add",
    "hold",
]

#: ``nb.njit(**KERNEL_FP)``: the kernel's floating-point options.
KERNEL_FP = {"error_model": "numpy", "fastmath": {"contract", "arcp", "nsz"}}


# --------------------------------------------------------------------------------------------
# Borrowed arrays and calls by address (the compiled body's calling convention)
# --------------------------------------------------------------------------------------------

from llvmlite import ir as _llir  # noqa: E402
from numba.core import cgutils as _cgutils  # noqa: E402
from numba.core import types as _types  # noqa: E402
from numba.core.callconv import excinfo_t as _excinfo_t  # noqa: E402
from numba.extending import intrinsic as _intrinsic  # noqa: E402


@_intrinsic
def borrow(typingctx, arr):
    """``arr`` without its owner: the same data, shape and strides, no reference count.

    Inside a compiled function every array that is assigned, sliced or passed on gets a
    reference-count increment and decrement (atomic, and opaque to LLVM's optimiser, so it
    reloads every array's pointers after each). A borrowed array carries a null owner, so those
    updates fold away. Only for arrays that the caller keeps alive for the whole call (the
    kernel's arguments: the ``Simulation`` holds them).
    """
    if not isinstance(arr, _types.Array):
        return None

    def codegen(context, builder, signature, args):
        src = context.make_array(arr)(context, builder, value=args[0])
        return _ownerless(
            context, builder, arr, src.data, src.shape, src.strides, src.nitems, src.itemsize
        )

    return arr(arr), codegen


def _ownerless(context, builder, ty, data, shape, strides, nitems, itemsize):
    """The LLVM value of an array of type ``ty`` over ``data`` with a null owner (``meminfo``)
    and parent: what :func:`borrow` and :func:`carve` return."""
    out = context.make_array(ty)(context, builder)
    out.meminfo = _cgutils.get_null_value(out.meminfo.type)
    out.parent = _cgutils.get_null_value(out.parent.type)
    out.nitems = nitems
    out.itemsize = itemsize
    out.data = data
    out.shape = shape
    out.strides = strides
    return out._getvalue()


@_intrinsic
def call_address(typingctx, address, args):
    """Call the compiled function at ``address`` (an integer: its entry point, see
    :func:`entry_address`) with the arguments in the tuple ``args``; it returns nothing.

    The callee is not linked into (nor inlined in) the caller: every caller runs the same machine
    code, and a caller compiles in a second whatever the callee's size.
    """
    if not isinstance(address, _types.Integer) or not isinstance(args, _types.BaseTuple):
        return None
    argtys = tuple(args.types)

    def codegen(context, builder, signature, llargs):
        cc = context.call_conv
        fnty = cc.get_function_type(_types.none, argtys)
        fn = builder.inttoptr(llargs[0], fnty.as_pointer())
        retty = cc.get_return_type(_types.none).pointee
        ret = _cgutils.alloca_once(builder, retty)
        builder.store(_cgutils.get_null_value(retty), ret)
        excinfo = _cgutils.alloca_once(builder, _llir.PointerType(_excinfo_t))
        values = [builder.extract_value(llargs[1], i) for i in range(len(argtys))]
        real = [ret, excinfo, *cc._get_arg_packer(argtys).as_arguments(builder, values)]
        code = builder.call(fn, real)
        status = cc._get_return_status(builder, code, builder.load(excinfo))
        with builder.if_then(status.is_error, likely=False):
            cc.return_status_propagate(builder, status)
        return context.get_dummy_value()

    return _types.none(address, args), codegen


def entry_address(dispatcher, args: tuple) -> int:
    """The entry point of ``dispatcher``'s compiled code for ``args`` (compiled, or loaded from
    numba's cache, on first use), for :func:`call_address`."""
    import numba

    sig = tuple(numba.typeof(a) for a in args)
    dispatcher.compile(sig)
    cres = dispatcher.overloads[sig]
    return cres.library.get_pointer_to_function(cres.fndesc.mangled_name)


@_intrinsic
def carve(typingctx, buf, offset, shape):
    """``(view, offset + prod(shape))``: the C-contiguous view of shape ``shape`` (a tuple of 1
    or 2 integers) of ``buf[offset : offset + prod(shape)]`` of a 1-D C-contiguous ``buf``,
    borrowed (no owner, like :func:`borrow`), and the offset of the next view. No bounds check:
    the caller checks that its views fit in ``buf``."""
    if not (
        isinstance(buf, _types.Array)
        and buf.ndim == 1
        and buf.layout == "C"
        and isinstance(offset, _types.Integer)
        and isinstance(shape, _types.UniTuple)
        and isinstance(shape.dtype, _types.Integer)
        and shape.count in (1, 2)
    ):
        return None
    ndim = shape.count
    out_t = buf.copy(ndim=ndim, layout="C")
    ret_t = _types.Tuple((out_t, _types.int64))

    def codegen(context, builder, signature, args):
        src = context.make_array(buf)(context, builder, value=args[0])
        i64 = _types.int64
        o = context.cast(builder, args[1], signature.args[1], i64)
        dims = [
            context.cast(builder, builder.extract_value(args[2], k), shape.dtype, i64)
            for k in range(ndim)
        ]
        item = context.get_constant(
            _types.intp, context.get_abi_sizeof(context.get_data_type(buf.dtype))
        )
        strides = [item] if ndim == 1 else [builder.mul(dims[1], item), item]
        nitems = dims[0] if ndim == 1 else builder.mul(dims[0], dims[1])
        view = _ownerless(
            context, builder, out_t, builder.gep(src.data, [o]),
            _cgutils.pack_array(builder, dims), _cgutils.pack_array(builder, strides), nitems,
            item,
        )  # fmt: skip
        return context.make_tuple(builder, ret_t, [view, builder.add(o, nitems)])

    return ret_t(buf, offset, shape), codegen


@_intrinsic
def fetch_add(typingctx, counter, value):
    """Atomically add ``value`` to ``counter[0]`` (a 1-D int64 array) and return the value it
    held: how the threads of a split batch take their runs of formations, in turn."""
    if not (
        isinstance(counter, _types.Array)
        and counter.ndim == 1
        and counter.dtype == _types.int64
        and isinstance(value, _types.Integer)
    ):
        return None

    def codegen(context, builder, signature, args):
        ary = context.make_array(counter)(context, builder, value=args[0])
        v = context.cast(builder, args[1], signature.args[1], _types.int64)
        return builder.atomic_rmw("add", ary.data, v, "seq_cst")

    return _types.int64(counter, value), codegen


# --------------------------------------------------------------------------------------------
# Arguments unboxed once
# --------------------------------------------------------------------------------------------

import numba as _nb  # noqa: E402
from numba.experimental import structref as _structref  # noqa: E402


@_structref.register
class HeldType(_types.StructRef):
    """numba's type of a :class:`Held` (one field, ``static``: a tuple of any types)."""

    def preprocess_fields(self, fields):
        return tuple((name, _types.unliteral(typ)) for name, typ in fields)


class Held(_structref.StructRefProxy):
    """A tuple of arrays (and scalars) held in compiled form: ``.static`` inside compiled code.

    Every call of a compiled function types and unboxes each array it is given (about 0.1-0.2 us
    each, and the kernel takes about 90); a ``Held`` is unboxed as one pointer. Only for arrays
    that are changed in place, never replaced (the ``Simulation``'s state): it keeps the arrays
    it was made with alive, and reads them, whatever the Python attributes hold later. Made by
    :func:`hold`; not picklable (remake it after unpickling).
    """

    def __reduce__(self):
        raise TypeError("a Held is a compiled object of this process: hold() the arrays again")


_structref.define_boxing(HeldType, Held)
_structref.define_constructor(Held, HeldType, ["static"])


@_nb.njit(cache=True)
def hold(static: tuple) -> Held:
    """``static`` (a tuple) held in compiled form (:class:`Held`); compiled once per tuple type
    and cached."""
    return Held(static)
