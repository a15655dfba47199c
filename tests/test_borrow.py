"""gsom_env.borrow: a structref's fields read without reference counts, only where that is safe."""

import numpy as np
import pytest
from numba import njit, types
from numba.core.errors import NumbaError
from numba.experimental import structref

from gsom_env.borrow import borrowed_fields, payload_pointer
from gsom_env.jitopts import NO_REFCOUNT


@structref.register
class _PairType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class _Pair(structref.StructRefProxy):
    pass


structref.define_proxy(_Pair, _PairType, ["arrays", "scale", "flags"])


@njit
def _make(arrays, scale, flags):
    return _Pair(arrays, scale, flags)


@njit(**NO_REFCOUNT)
def _scale_borrowed(st, ptr):
    (a, b), scale, flags = borrowed_fields(st, ptr)
    for i in range(a.size):
        a[i] *= scale
        b[i] += flags[i]
    return a.sum() + b.sum()


@njit
def _scale(st):
    return _scale_borrowed(st, payload_pointer(st))


def test_borrowed_fields_are_the_structrefs_own_arrays_in_declaration_order():
    a, b = np.arange(4.0), np.zeros(4)
    flags = np.array([1.0, 0.0, 2.0, 0.0])
    st = _make((a, b), 3.0, flags)
    for _ in range(50):  # repeated calls: nothing is released that was not taken
        total = _scale(st)
    np.testing.assert_array_equal(a, np.arange(4.0) * 3.0**50)
    np.testing.assert_array_equal(b, flags * 50)
    assert total == pytest.approx(a.sum() + b.sum())
    del a, b  # the structref still owns its arrays
    assert _scale(st) == pytest.approx(np.arange(4.0).sum() * 3.0**51 + flags.sum() * 51)


def test_borrowed_fields_refuse_a_function_compiled_with_reference_counting():
    @njit
    def counted(st):
        (a, _), _, _ = borrowed_fields(st, payload_pointer(st))
        return a.sum()

    st = _make((np.ones(3), np.ones(3)), 1.0, np.ones(3))
    with pytest.raises(NumbaError, match="NO_REFCOUNT"):
        counted(st)


def test_borrowed_fields_type_check_their_arguments():
    @njit(**NO_REFCOUNT)
    def wrong(x, p):
        return borrowed_fields(x, p)

    with pytest.raises(NumbaError, match="structref"):
        wrong(np.ones(3), 0)
