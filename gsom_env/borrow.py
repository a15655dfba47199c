"""Reading a numba structref's fields without reference counting (for kernels compiled with
:data:`gsom_env.jitopts.NO_REFCOUNT`).

Reading a field of a structref in compiled code increments the reference count of every array in
the value (its tuples' arrays included) and decrements them when the value goes out of scope: for
the env kernel's :class:`~gsom_env.envs.state.KernelState`, 166 calls of numba's ``NRT_incref`` /
``NRT_decref`` per kernel call (counted with gdb), each an atomic read-modify-write on a MemInfo
record in Python's heap. Read borrowed, 6 remain (measured; no change of the kernel's speed at
1024 envs could be told apart from this machine's noise: docs/architecture.md, fifth session).

The structref itself keeps its arrays alive for as long as the caller holds it (the Python
caller holds it for the whole call), so a kernel may read them as borrowed references:

- :func:`payload_pointer` (in a function compiled *with* numba's runtime, which reading a
  MemInfo's data pointer needs) gives the address of the structref's payload;
- :func:`borrowed_fields` (in a function compiled *without* the runtime: it never releases what
  it is given) reads all fields from that address in declaration order, with no reference
  counting.

Calling :func:`borrowed_fields` from a function compiled with the runtime would release
references it never took: the arrays could be freed while in use. It refuses to compile there (a
caller without ``NO_REFCOUNT`` is an error at compile time; ``tests/test_borrow.py``).
"""

from __future__ import annotations

from numba.core import cgutils, types
from numba.core.errors import TypingError
from numba.extending import intrinsic

__all__ = ["payload_pointer", "borrowed_fields"]


def _payload_type(context, st):
    return context.data_model_manager[st.get_data_type()].get_value_type()


@intrinsic
def payload_pointer(typingctx, st):
    """The address (``voidptr``) of structref ``st``'s payload (needs numba's runtime)."""
    if not isinstance(st, types.StructRef):
        raise TypingError(f"payload_pointer takes a structref, got {st}")

    def codegen(context, builder, sig, args):
        ref = cgutils.create_struct_proxy(st)(context, builder, value=args[0])
        return builder.bitcast(context.nrt.meminfo_data(builder, ref.meminfo), cgutils.voidptr_t)

    return types.voidptr(st), codegen


@intrinsic
def borrowed_fields(typingctx, st, ptr):
    """All fields of structref ``st`` (a tuple in declaration order) read from its payload at
    ``ptr`` (:func:`payload_pointer`), borrowed: no reference counts taken, none released."""
    if not isinstance(st, types.StructRef) or ptr != types.voidptr:
        raise TypingError(f"borrowed_fields takes (structref, voidptr), got ({st}, {ptr})")
    names = list(st.field_dict)  # declaration order
    ret = types.Tuple([st.field_dict[name] for name in names])

    def codegen(context, builder, sig, args):
        if context.enable_nrt:
            raise TypingError(
                "borrowed_fields in a function compiled with numba's runtime would release references it "
                "never took: call it from a function compiled with gsom_env.jitopts.NO_REFCOUNT"
            )
        data = builder.bitcast(args[1], _payload_type(context, st).as_pointer())
        payload = cgutils.create_struct_proxy(st.get_data_type())(context, builder, ref=data)
        return context.make_tuple(builder, ret, [getattr(payload, name) for name in names])

    return ret(st, ptr), codegen
