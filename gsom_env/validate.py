"""Validation of numeric settings: finite, in range, the field named in every message.

    number(x, "config['dt_s']", lo=0, lo_open=True, hi=10)   # -> float
    integer(n, "--episodes", lo=1, hi=10)

numpy scalars are accepted; bools, strings, NaN and inf are not (unless ``allow_inf``).
"""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import SupportsInt, cast

from .errors import GsomError

__all__ = ["number", "integer", "describe_range"]


def describe_range(lo=None, hi=None, lo_open=False, hi_open=False) -> str:
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    return f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{right}"


def number(
    value,
    field: str,
    *,
    lo=None,
    hi=None,
    lo_open: bool = False,
    hi_open: bool = False,
    allow_inf: bool = False,
    error=GsomError,
) -> float:
    """``value`` as a float, or ``error`` naming ``field`` and the allowed range."""
    rng = describe_range(lo, hi, lo_open, hi_open)
    if isinstance(value, bool) or not isinstance(value, Real):
        raise error(f"{field} must be a number in {rng}, got {value!r}")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise error(f"{field} must be a finite number in {rng}, got {v}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise error(f"{field} must be in {rng}, got {v}")
    if hi is not None and (v >= hi if hi_open else v > hi):
        raise error(f"{field} must be in {rng}, got {v}")
    return v


def integer(value, field: str, *, lo=None, hi=None, error=GsomError) -> int:
    """``value`` as an int (numpy integers and integral floats such as 3.0 accepted)."""
    rng = describe_range(lo, hi)
    if isinstance(value, bool):
        raise error(f"{field} must be an integer in {rng}, got {value!r}")
    if isinstance(value, Integral):
        v = int(value)
    elif isinstance(value, Real) and math.isfinite(float(value)) and float(value).is_integer():
        v = int(cast(SupportsInt, value))  # Real's stubs declare no __int__
    else:
        raise error(f"{field} must be an integer in {rng}, got {value!r}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise error(f"{field} must be an integer in {rng}, got {v}")
    return v
