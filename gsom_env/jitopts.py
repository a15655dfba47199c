"""Compile options shared by the step kernels.

``NO_REFCOUNT``: numba's runtime (NRT) reference-counts every array view a compiled function
makes and every array it takes out of a tuple or a structref: an atomic increment and decrement
each, which numba's pruning pass removes only within simple control flow. The step's column
loops make views per column (``speed[start:stop, k]``), so one control step of a block of 64
envs did about 1100 of them (496 increments and 600 decrements, counted with breakpoints on
``NRT_incref`` / ``NRT_decref``), and a kernel call that steps nothing spent 86 % of its 20 µs
(1024 envs) in their two atomic adds (``perf``). The kernels allocate nothing (their scratch
arrays live in the state), so they are compiled without the runtime: no reference counting, and
numba refuses at compile time any allocation in them (``np.zeros`` in a kernel is a typing
error, not a leak). Every array they touch belongs to the caller for the whole call.

Functions that numba inlines (``inline="always"``) take their caller's options.
"""

from typing import Any

NO_REFCOUNT: dict[str, Any] = {"_nrt": False}  # numba's private option: the stubs do not list it

__all__ = ["NO_REFCOUNT"]
