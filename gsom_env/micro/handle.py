"""One compiled-side handle on everything a ring step reads and writes (:class:`RingHandle`).

Calling a compiled function from Python unboxes each argument: about 0.1-0.2 µs per array, and
:func:`gsom_env.micro.ring.ring_kernels`' ``step_all`` takes two named tuples holding 18 arrays
and three more arrays. A numba structref of the same objects (nothing copied) unboxes as one pointer, so
:class:`gsom_env.micro.ring.RingBuffers` builds one handle per set of arrays and steps through it
(one ring: 2.5-2.6 against 0.9 µs per call; 64 rings: 7.0-7.3 against 5.0 µs; measured in
loops of calls from Python). The environments do the same with their own
:class:`gsom_env.envs.state.KernelState`.

Fields (:data:`HANDLE_FIELDS`): ``ring`` (:class:`~gsom_env.micro.ring.RingArrays`), ``drivers``
(:class:`~gsom_env.micro.ring.DriverArrays`), ``ext`` the external accelerations (E, N),
``controlled`` (E, N) bool, ``live`` (E,) bool, ``clock`` (E,) int64, ``params``
(:class:`~gsom_env.micro.ring.RingStepParams`), ``collided`` (E,) bool (written by the step). A
handle holds its objects for its whole life: give an attribute a new object and the handle must
be rebuilt (``RingBuffers`` drops it on every attribute assignment).
"""

from __future__ import annotations

from numba import njit, types
from numba.experimental import structref

__all__ = ["HANDLE_FIELDS", "RingHandle", "new_ring_handle"]

HANDLE_FIELDS = ("ring", "drivers", "ext", "controlled", "live", "clock", "params", "collided")


@structref.register
class RingHandleType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class RingHandle(structref.StructRefProxy):
    """The arrays of one batch of rings (fields :data:`HANDLE_FIELDS`); build with :func:`new_ring_handle`."""


structref.define_proxy(RingHandle, RingHandleType, list(HANDLE_FIELDS))


@njit(cache=True)
def _make_handle(ring, drivers, ext, controlled, live, clock, params, collided):  # pragma: no cover - compiled
    return RingHandle(ring, drivers, ext, controlled, live, clock, params, collided)


def new_ring_handle(ring, drivers, ext, controlled, live, clock, params, collided) -> RingHandle:
    """The :class:`RingHandle` of these objects (its constructor is compiled once and cached on
    disk: numba's own structref constructor would compile in every new process)."""
    return _make_handle(ring, drivers, ext, controlled, live, clock, params, collided)
