"""The validation layer: numeric settings and the tables every command reads.

Settings: finite, in range, the field named in every message::

    number(x, "config['dt_s']", lo=0, lo_open=True, hi=10)   # -> float
    integer(n, "--episodes", lo=1, hi=10)

numpy scalars are accepted; bools, strings, NaN and inf are not (unless ``allow_inf``).

Tables: every check names the file, the row (0-based data row, as pandas numbers them: the
first line after the header is row 0), the column and the fix, in one :class:`TableError`:

- :func:`numeric_column`, :func:`check_column` (a rule per value), :func:`require_rows`,
  :func:`require_columns`: the building blocks, also used by the trajectory validator
  (:func:`gsom_env.micro.trajectory.validate_trajectory`) and the drivers table
  (:func:`gsom_env.recon.drivers.validate_drivers`);
- :func:`validate_cells`: a cells table (``gsom-env reconstruct`` output) for ``fd fit``,
  ``fd eval`` (density in [0, ``MAX_DENSITY_VPM``], speed in [-``SPEED_JITTER_MPS``,
  ``MAX_SPEED_MPS``], a speed for
  every occupied cell, omega finite where an FD needs it) and ``macro`` (the same, plus one row per
  cell: no duplicated (t0_s, x0_m), at least two time rows, a grid that fits in memory).
"""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import SupportsInt, cast

import numpy as np

from .errors import GsomError, TableError

__all__ = [
    "number",
    "integer",
    "describe_range",
    "cell_text",
    "numeric_column",
    "check_column",
    "require_rows",
    "require_columns",
    "validate_cells",
    "CELL_COLUMNS",
    "MAX_DENSITY_VPM",
    "MAX_SPEED_MPS",
    "SPEED_JITTER_MPS",
]

MAX_SPEED_MPS = 90.0  # 324 km/h: faster than any road vehicle (also the trajectory limit)
MAX_DENSITY_VPM = 5.0  # veh/m summed over lanes: 25 lanes of stopped 5 m cars (veh/km mislabelled as veh/m fails)
# a cell's space-mean speed may be slightly negative where stopped vehicles' measured positions
# jitter backwards (measured: -0.27 m/s in 5 m x 1 s cells of the Arizona ring); below this it is
# not jitter but data going the wrong way (or another unit)
SPEED_JITTER_MPS = 1.0
CELL_COLUMNS = ("t0_s", "t1_s", "x0_m", "x1_m", "density_vpm", "flow_vps", "speed_mps", "n_vehicles")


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


# ------------------------------------------------------------------------------------ tables
def cell_text(value) -> str:
    """A cell value as the user wrote it (no numpy reprs)."""
    if isinstance(value, np.generic):
        value = value.item()
    return repr(value)


def _at(where: str, row) -> str:
    return f"{where}, row {row}" if where else f"row {row}"


def require_rows(df, where: str, what: str, fix: str, error=TableError) -> None:
    """A table with no data rows (empty, or a header only) is an error."""
    if len(df) == 0:
        cols = f" (only a header: {list(map(str, df.columns))})" if len(df.columns) else ""
        raise error(f"{where}: the {what} has no rows{cols}; {fix}")


def require_columns(df, need, where: str, what: str, fix: str, error=TableError) -> None:
    missing = [c for c in need if c not in df]
    if missing:
        raise error(f"{where}: the {what} lacks column(s) {missing} (found {list(map(str, df.columns))}); {fix}")


def numeric_column(df, col: str, where: str, *, rows=None, error=TableError) -> np.ndarray:
    """Column ``col`` as float64; a value that is not a number (``"x"``, ``"12 m"``) is an error
    naming the row. Missing values stay NaN (the caller's rules say whether they are allowed).
    ``rows`` relabels the rows (e.g. the rows of the file a table was built from)."""
    import pandas as pd

    raw = df[col]
    num = pd.to_numeric(raw, errors="coerce")
    bad = (num.isna() & raw.notna()).to_numpy()
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        row = i if rows is None else rows[i]
        raise error(
            f"{_at(where, row)}: column {col!r} is not a number ({cell_text(raw.iloc[i])}; {int(bad.sum())} such "
            "rows); write plain numbers in SI units (no units or text in the cells)"
        )
    return num.to_numpy(dtype=np.float64)


def check_column(values, ok, col: str, where: str, rule: str, fix: str, *, rows=None, error=TableError) -> None:
    """Raise naming the first row where ``ok`` is False: ``"{where}, row i: column col = v {rule}
    (n such rows); {fix}"``."""
    ok = np.asarray(ok, dtype=bool)
    if ok.all():
        return
    i = int(np.flatnonzero(~ok)[0])
    row = i if rows is None else rows[i]
    raise error(
        f"{_at(where, row)}: column {col!r} = {cell_text(values[i])} {rule} ({int((~ok).sum())} such rows); {fix}"
    )


_CELLS_FIX = "make the cells table with `gsom-env reconstruct TRAJ --dx-m DX --dt-s DT --out cells.csv`"


def validate_cells(df, where: str, *, purpose: str = "fd", inputs: int = 1):
    """Check a cells table for ``purpose`` ``"fd"`` (``fd fit`` / ``fd eval``; ``inputs`` = 2
    needs omega) or ``"macro"``; return it with its numeric columns as float64.

    Always: at least one row; the needed columns; every present cell column numeric; density_vpm
    finite in [0, MAX_DENSITY_VPM] (veh/m); speed_mps in [-SPEED_JITTER_MPS, MAX_SPEED_MPS] and present
    where the density is > 0 (an empty cell has no speed). FD: omega finite on every row when ``inputs`` = 2.
    Macro: t0_s < t1_s and x0_m < x1_m finite, no cell twice (duplicated (t0_s, x0_m)), at least
    two time rows (row 0 is the initial condition, the later rows are compared).
    """
    import pandas as pd

    if purpose not in ("fd", "macro"):
        raise ValueError(f"purpose must be 'fd' or 'macro', got {purpose!r}")
    need = ["density_vpm", "speed_mps"]
    if purpose == "macro":
        need = list(CELL_COLUMNS[:7])
    if inputs == 2:
        need.append("omega")
    require_rows(df, where, "cells table", _CELLS_FIX)
    if inputs == 2 and "omega" not in df:
        raise TableError(
            f"{where}: no omega column (V(rho, omega) needs the cell attribute); add it with `gsom-env reconstruct "
            "TRAJ --drivers drivers.csv ...`, or fit V(rho) (--inputs rho)"
        )
    require_columns(df, need, where, "cells table", _CELLS_FIX)
    out = df.copy()
    for col in [c for c in CELL_COLUMNS + ("omega",) if c in df]:
        out[col] = numeric_column(df, col, where)
    rho = out["density_vpm"].to_numpy()
    check_column(
        rho,
        np.isfinite(rho) & (rho >= 0) & (rho <= MAX_DENSITY_VPM),
        "density_vpm",
        where,
        f"is not a density in [0, {MAX_DENSITY_VPM:g}] veh/m",
        "density_vpm is vehicles per metre (veh/km: divide by 1000); give a finite value >= 0",
    )
    v = out["speed_mps"].to_numpy()
    occupied = rho > 0
    check_column(
        v,
        ~occupied | np.isfinite(v),
        "speed_mps",
        where,
        "is missing in an occupied cell (density_vpm > 0)",
        "give every occupied cell its space-mean speed, or drop the row",
    )
    check_column(
        v,
        ~np.isfinite(v) | ((v >= -SPEED_JITTER_MPS) & (v <= MAX_SPEED_MPS)),
        "speed_mps",
        where,
        f"is not a speed in [-{SPEED_JITTER_MPS:g}, {MAX_SPEED_MPS:g}] m/s",
        "speed_mps is m/s (km/h: divide by 3.6), >= 0 along the road (down to -1 m/s for the position jitter "
        "of stopped vehicles); drop cells whose vehicles go backwards",
    )
    if "flow_vps" in out:
        q = out["flow_vps"].to_numpy()
        check_column(
            q,
            ~occupied | np.isfinite(q),
            "flow_vps",
            where,
            "is missing in an occupied cell (density_vpm > 0)",
            "give every occupied cell its flow (density x speed), or drop the row",
        )
    if inputs == 2:
        w = out["omega"].to_numpy()
        check_column(
            w,
            np.isfinite(w),
            "omega",
            where,
            "is missing (the cell's vehicles have no driver attributes)",
            "drop cells without omega, or reconstruct with a drivers table that covers every vehicle "
            "(`gsom-env reconstruct --drivers drivers.csv`)",
        )
    if purpose == "macro":
        t0, t1 = out["t0_s"].to_numpy(), out["t1_s"].to_numpy()
        x0, x1 = out["x0_m"].to_numpy(), out["x1_m"].to_numpy()
        for col, a in (("t0_s", t0), ("t1_s", t1), ("x0_m", x0), ("x1_m", x1)):
            check_column(a, np.isfinite(a), col, where, "is not finite", "give every cell its edges")
        check_column(t1, t1 > t0, "t1_s", where, "is not after t0_s", "a cell spans [t0_s, t1_s) with t1_s > t0_s")
        check_column(x1, x1 > x0, "x1_m", where, "is not after x0_m", "a cell spans [x0_m, x1_m) with x1_m > x0_m")
        keys = pd.DataFrame({"t": np.round(t0, 9), "x": np.round(x0, 9)})
        dup = keys.duplicated(keep=False).to_numpy()
        if dup.any():
            rows = np.flatnonzero(dup)
            first = rows[
                (keys.iloc[rows]["t"] == keys.iloc[rows[0]]["t"]) & (keys.iloc[rows]["x"] == keys.iloc[rows[0]]["x"])
            ]
            raise TableError(
                f"{where}, rows {int(first[0])} and {int(first[1])}: the same cell (t0_s = {t0[first[0]]:g}, x0_m = "
                f"{x0[first[0]]:g}) appears twice ({int(dup.sum())} rows in duplicated cells); a cells table has one "
                "row per cell: remove the duplicates (were two tables concatenated?)"
            )
        n_t = np.unique(np.round(t0, 9)).size
        if n_t < 2:
            raise TableError(
                f"{where}: the cells table has {n_t} time row (t0_s = {t0[0]:g}); the macro comparison starts from "
                "the first row and compares the later ones, so it needs >= 2: reconstruct a longer trajectory or "
                "use a smaller --dt-s"
            )
    return out
