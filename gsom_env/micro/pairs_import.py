"""Leader-follower car-following data -> the trajectory table (DESIGN 4).

Most car-following data sets are *pairs*: a follower and its leader, sampled together. Two
layouts are read (CSV, ``.csv.gz`` or parquet):

**long**: one row per sample and a column per signal; several pairs in one file are told apart
by a run column (each run is one pair; without one the file is one pair named after the file)::

    t,x_follower,v_follower,x_leader,v_leader,spacing,run
    0.0,0.00,10.00,25.00,10.00,20.00,A
    0.1,1.00,10.00,26.00,10.00,20.00,A
    0.0,0.00,12.00,30.00,12.00,25.00,B

**wide**: one row per time step and, per signal and run, a column ``<signal><sep><run>``
(``sep`` default ``_``, split at its last occurrence); runs of different lengths end in empty
cells::

    t,v_follower_A,v_leader_A,spacing_A,v_follower_B,v_leader_B,spacing_B
    0.0,10.0,10.0,20.0,12.0,12.0,25.0
    0.1,10.0,10.1,20.0,12.0,12.1,25.0

Signals (``ColumnMap``; the defaults are tried in order, flags override them): time ``t`` /
``time`` / ``time_s`` (or none: then ``dt_s`` gives the interval), follower speed ``v_follower``,
leader speed ``v_leader`` (required), follower / leader position ``x_follower`` / ``x_leader``,
gap ``spacing`` / ``gap``, leader length ``leader_length``, run ``run`` / ``run_id`` /
``episode``.

Positions. With both positions, they are used as they are (front bumpers, ``length_m`` from the
leader-length column or ``leader_length_m``). Otherwise the follower's position is the given one
or the trapezoidal integral of its speed from 0, and the leader's comes from the gap:

- ``spacing="net"`` (rear bumper of the leader to front bumper of the follower, the OVM gap):
  x_leader = x_follower + gap + l_leader;
- ``spacing="front"`` (front bumper to front bumper, e.g. radar to a marker): x_leader =
  x_follower + gap, and the gap OVM sees is gap - l_leader.

Units: ``units="ft"`` multiplies positions, gaps, lengths and speeds (ft/s) by 0.3048. Times are
seconds. Vehicles are ``"{run}/follower"`` and ``"{run}/leader"``, ``run_id`` the run; the table is
validated (:func:`gsom_env.micro.trajectory.validate_trajectory`, its plausibility checks
included) and every assumption is listed in the report's notes.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import FileFormatError, GsomError
from .ngsim import FT_TO_M
from .trajectory import DEFAULT_LENGTH_M, TrajectoryError, ValidationReport, validate_trajectory

__all__ = ["ColumnMap", "import_pairs", "pairs_to_table", "read_pairs_file", "LAYOUTS"]

LAYOUTS = ("long", "wide")
SIGNALS = ("time", "x_follower", "v_follower", "x_leader", "v_leader", "spacing", "leader_length", "run")
SOURCE_ROW = "_source_row"  # the row of the file each sample came from (errors name it)


@dataclass(frozen=True)
class ColumnMap:
    """Column name of each signal; ``None`` = try the defaults (first present wins)."""

    time: str | None = None
    x_follower: str | None = None
    v_follower: str | None = None
    x_leader: str | None = None
    v_leader: str | None = None
    spacing: str | None = None
    leader_length: str | None = None
    run: str | None = None

    DEFAULTS = {
        "time": ("t", "time", "time_s", "Time"),
        "x_follower": ("x_follower", "x_f", "follower_x"),
        "v_follower": ("v_follower", "v_f", "follower_speed", "speed_follower"),
        "x_leader": ("x_leader", "x_l", "leader_x"),
        "v_leader": ("v_leader", "v_l", "leader_speed", "speed_leader"),
        "spacing": ("spacing", "gap", "space_gap", "space_headway"),
        "leader_length": ("leader_length", "l_leader", "leader_length_m"),
        "run": ("run", "run_id", "episode", "pair_id"),
    }

    def resolve(self, available) -> dict[str, str | None]:
        """Signal -> column for the names in ``available``; a name given explicitly must exist."""
        avail = list(available)
        out: dict[str, str | None] = {}
        for f in fields(self):
            given = getattr(self, f.name)
            if given is not None:
                if given not in avail:
                    raise FileFormatError(f"column {given!r} (given for {f.name}) is not in the file; columns: {avail}")
                out[f.name] = given
            else:
                out[f.name] = next((c for c in self.DEFAULTS[f.name] if c in avail), None)
        return out


def read_pairs_file(path) -> pd.DataFrame:
    """A CSV / ``.csv.gz`` / parquet file as a DataFrame, with a clear error for anything else."""
    from ..fileio import require_file

    p = require_file(path, "leader-follower file")
    if p.stat().st_size == 0:
        raise FileFormatError(
            f"{p} is empty (no header, no rows); give one row per sample (see docs/data.md, import-pairs)"
        )
    name = p.name.lower()
    try:
        if name.endswith((".parquet", ".pq")):
            return pd.read_parquet(p)
        return pd.read_csv(p, sep=None, engine="python", comment="#")
    except pd.errors.EmptyDataError:
        raise FileFormatError(
            f"{p} is empty (no header, no rows); give one row per sample (see docs/data.md, import-pairs)"
        ) from None
    except Exception as err:  # noqa: BLE001 - any parser failure is a bad file
        raise FileFormatError(f"{p} could not be read as CSV or parquet ({type(err).__name__}: {err})") from None


def _wide_to_long(raw: pd.DataFrame, cols: ColumnMap, sep: str) -> tuple[pd.DataFrame, ColumnMap]:
    """Columns ``<signal><sep><run>`` -> long rows with a ``run`` column."""
    time_col = cols.resolve(raw.columns)["time"]
    known = {
        s: (getattr(cols, s),) if getattr(cols, s) else ColumnMap.DEFAULTS[s]
        for s in SIGNALS
        if s not in ("time", "run")
    }
    per_run: dict[str, dict[str, str]] = {}
    for c in raw.columns:
        if c == time_col or sep not in str(c):
            continue
        sig, run = str(c).rsplit(sep, 1)
        for s, names in known.items():
            if sig in names:
                per_run.setdefault(run, {})[s] = c
    if not per_run:
        raise FileFormatError(
            f"wide layout: no column named <signal>{sep}<run> (e.g. 'v_follower{sep}1'); columns: {list(raw.columns)}"
        )
    frames = []
    for run, m in per_run.items():
        part = pd.DataFrame({s: pd.to_numeric(raw[c], errors="coerce") for s, c in m.items()})
        if time_col is not None:
            part["time"] = pd.to_numeric(raw[time_col], errors="coerce")
        part = part[part[[s for s in m]].notna().any(axis=1)]  # trailing empty cells end a shorter run
        part["run"] = run
        part[SOURCE_ROW] = raw[SOURCE_ROW].to_numpy()[part.index.to_numpy()]
        frames.append(part)
    long = pd.concat(frames, ignore_index=True)
    return long, ColumnMap(
        time="time" if time_col is not None else None, run="run", **{s: s for s in known if s in long}
    )


def _positions(g: pd.DataFrame, c: dict, spacing: str, l_lead: np.ndarray, t: np.ndarray, notes: set):
    vf, vl = g[c["v_follower"]].to_numpy(float), g[c["v_leader"]].to_numpy(float)
    if c["x_follower"] and c["x_leader"]:
        notes.add("positions as given")
        return g[c["x_follower"]].to_numpy(float), g[c["x_leader"]].to_numpy(float), vf, vl
    if not c["spacing"]:
        raise GsomError(
            "the file has neither both positions (x_follower, x_leader) nor a gap column (spacing); "
            "give --spacing-col or --follower-x-col and --leader-x-col"
        )
    if c["x_follower"]:
        xf = g[c["x_follower"]].to_numpy(float)
    else:
        xf = np.concatenate([[0.0], np.cumsum(0.5 * (vf[1:] + vf[:-1]) * np.diff(t))])
        notes.add("follower position = trapezoidal integral of its speed from 0")
    gap = g[c["spacing"]].to_numpy(float)
    if spacing == "net":
        notes.add("leader position = follower position + net gap + leader length")
        return xf, xf + gap + l_lead, vf, vl
    notes.add("leader position = follower position + front-to-front gap")
    return xf, xf + gap, vf, vl


def _check_rows(raw: pd.DataFrame, c: dict, where: str, drop_bad: bool) -> tuple[pd.DataFrame, dict[str, int]]:
    """The file's signal columns as numbers, with bad rows refused (naming the file's row and
    column) or, with ``drop_bad``, dropped and counted per reason (the same reasons as the
    trajectory table's): a value that is not a number (always an error), a missing / NaN / inf
    value, time going backwards within a run, a duplicated time within a run."""
    from ..validate import cell_text, numeric_column

    rows = raw[SOURCE_ROW].to_numpy()
    used = [s for s in ("time", "x_follower", "v_follower", "x_leader", "v_leader", "spacing", "leader_length") if c[s]]
    dropped: dict[str, int] = {}
    bad = np.zeros(len(raw), dtype=bool)
    for s in used:
        col = c[s]
        vals = numeric_column(raw, col, where, rows=rows, error=FileFormatError)
        raw = raw.assign(**{col: vals})
        nonfinite = ~np.isfinite(vals) & ~bad
        if nonfinite.any():
            i = int(np.flatnonzero(nonfinite)[0])
            if not drop_bad:
                raise FileFormatError(
                    f"{where}, row {rows[i]}: column {col!r} ({s}) is {cell_text(raw[col].iloc[i])} "
                    f"({int(nonfinite.sum())} such rows); give a finite value or pass --drop-bad (drop_bad=True) to "
                    "drop such rows"
                )
            dropped[f"NaN/inf {col}"] = int(nonfinite.sum())
            bad |= nonfinite
    raw = raw[~bad]
    if c["time"] is not None and len(raw):
        runs = raw[c["run"]].astype(str) if c["run"] else pd.Series("", index=raw.index)
        t = raw[c["time"]]
        prev = t.groupby(runs.to_numpy(), sort=False).cummax().groupby(runs.to_numpy(), sort=False).shift(1)
        dup = pd.DataFrame({"r": runs.to_numpy(), "t": t.to_numpy()}).duplicated(keep="first").to_numpy()
        back = (t < prev).to_numpy() & ~dup
        for mask, reason, fix in (
            (back, "time going backwards", "goes backwards (an earlier row of this run has a later time)"),
            (dup, "duplicate time", "repeats an earlier row's time in this run"),
        ):
            if mask.any():
                i = int(np.flatnonzero(mask)[0])
                if not drop_bad:
                    raise FileFormatError(
                        f"{where}, row {raw[SOURCE_ROW].iloc[i]}: column {c['time']!r} (time) = "
                        f"{cell_text(t.iloc[i])} {fix} ({int(mask.sum())} such rows); sort the file by run and time, "
                        "remove repeated rows, or pass --drop-bad (drop_bad=True) to drop them"
                    )
                dropped[reason] = int(mask.sum())
        raw = raw[~(back | dup)]
    if len(raw) == 0:
        raise FileFormatError(f"{where}: no valid rows left after dropping bad rows")
    return raw, dropped


RELATIVE_SPEED_WINDOW_S = 5.0
RELATIVE_SPEED_MIN_CHANGE_M = 1.0


def _check_relative_speed(g: pd.DataFrame, c: dict, t: np.ndarray, where: str, run) -> None:
    """The gap must change as the relative speed says: over windows of ``RELATIVE_SPEED_WINDOW_S``
    in which the gap changes by >= 1 m, the median of (integral of v_leader - v_follower) / (gap
    change) must lie in [0.8, 1.25] (SI). It catches speeds in km/h, mph or ft/s next to gaps in
    metres, which the positions integrated from the speeds cannot (they are as wrong as the speeds)."""
    from .plausibility import RATIO_TOL, _guess

    gap = g[c["spacing"]].to_numpy(float)
    dv = g[c["v_leader"]].to_numpy(float) - g[c["v_follower"]].to_numpy(float)
    if t.size < 3:
        return
    integ = np.concatenate([[0.0], np.cumsum(0.5 * (dv[1:] + dv[:-1]) * np.diff(t))])
    step = max(1, int(round(RELATIVE_SPEED_WINDOW_S / max(float(np.median(np.diff(t))), 1e-9))))
    idx = np.arange(0, t.size - step, step)
    d_gap = gap[idx + step] - gap[idx]
    d_int = integ[idx + step] - integ[idx]
    use = np.abs(d_gap) >= RELATIVE_SPEED_MIN_CHANGE_M
    if use.sum() < 5:
        return
    ratio = float(np.median(d_int[use] / d_gap[use]))
    if 1 / RATIO_TOL <= ratio <= RATIO_TOL:
        return
    row = int(g[SOURCE_ROW].iloc[idx[use][0]])
    raise FileFormatError(
        f"{where}, run {run!r} (e.g. row {row}): the gap column {c['spacing']!r} does not change as the speeds "
        f"{c['v_leader']!r} - {c['v_follower']!r} say: the median of (integral of the relative speed) / (gap change) "
        f"over {int(use.sum())} windows of {RELATIVE_SPEED_WINDOW_S:g} s is {ratio:.3g} (1.0 for SI data). "
        f"{_guess(ratio).replace('speed_mps', 'the speeds')}; convert the speeds to m/s (or --units ft for feet), or "
        "pass --no-check-units if the columns are right"
    )


def pairs_to_table(
    raw: pd.DataFrame,
    *,
    layout: str = "long",
    columns: ColumnMap | None = None,
    units: str = "m",
    spacing: str = "net",
    dt_s: float | None = None,
    leader_length_m: float = DEFAULT_LENGTH_M,
    follower_length_m: float = DEFAULT_LENGTH_M,
    follower_type: str | None = None,
    leader_type: str | None = None,
    default_run: str = "pair",
    sep: str = "_",
    drop_bad: bool = False,
    where: str = "leader-follower file",
    check_units: bool = True,
) -> tuple[pd.DataFrame, list[str]]:
    """The (unvalidated) trajectory table of leader-follower data, and notes on what was assumed.

    The file's rows are checked first (:func:`_check_rows`: errors name ``where``, the file's row
    and its column); the table's ``_source_row`` column keeps each sample's file row."""
    from ..validate import number

    if layout not in LAYOUTS:
        raise GsomError(f"layout {layout!r}: use one of {LAYOUTS}")
    if units not in ("m", "ft"):
        raise GsomError(f"units {units!r}: use 'm' (SI) or 'ft' (feet, ft/s)")
    if spacing not in ("front", "net"):
        raise GsomError(
            f"spacing {spacing!r}: use 'net' (leader rear bumper to follower front bumper) or 'front' "
            "(front bumper to front bumper)"
        )
    from ..validate import require_rows

    require_rows(raw, where, "leader-follower file", "give one row per sample (see docs/data.md, import-pairs)")
    raw = raw.reset_index(drop=True)
    raw[SOURCE_ROW] = np.arange(len(raw))
    number(leader_length_m, "leader_length_m", lo=0, hi=50)
    number(follower_length_m, "follower_length_m", lo=0, hi=50)
    if dt_s is not None:
        number(dt_s, "dt_s", lo=0, lo_open=True, hi=3600)
    cols = columns or ColumnMap()
    if layout == "wide":
        raw, cols = _wide_to_long(raw, cols, sep)
    c = cols.resolve(raw.columns)
    missing = [s for s in ("v_follower", "v_leader") if c[s] is None]
    if missing:
        raise FileFormatError(
            f"no column for {missing}; name them with --{missing[0].replace('_', '-')}-col (tried "
            f"{[n for s in missing for n in ColumnMap.DEFAULTS[s]]}); columns: {list(raw.columns)}"
        )
    if c["time"] is None and dt_s is None:
        raise GsomError(
            "the file has no time column (tried t, time, time_s): give the sampling interval with "
            "--dt-s, or name the column with --time-col"
        )
    raw, dropped = _check_rows(raw, c, where, drop_bad)
    notes: set[str] = set()
    notes.update(f"dropped {n} rows of the file ({k})" for k, n in dropped.items() if n)
    scale = FT_TO_M if units == "ft" else 1.0
    if units == "ft":
        notes.add("feet and ft/s converted to m and m/s (x 0.3048)")
    runs = raw[c["run"]].astype(str) if c["run"] else pd.Series(default_run, index=raw.index)
    frames = []
    for run, g in raw.groupby(runs.to_numpy(), sort=False):
        if c["time"] is not None:
            t = g[c["time"]].to_numpy(float)
            if dt_s is not None and t.size > 1:
                med = float(np.median(np.diff(t)))
                if abs(med - dt_s) > 0.01 * dt_s:
                    raise GsomError(
                        f"run {run!r}: --dt-s {dt_s} disagrees with the time column {c['time']!r} (median "
                        f"interval {med:.6g} s); drop --dt-s or fix it"
                    )
        else:
            assert dt_s is not None  # no time column: dt_s was required above
            t = np.arange(len(g)) * float(dt_s)
            notes.add(f"time = row number x {dt_s} s")
        if check_units and c["spacing"] and not (c["x_follower"] and c["x_leader"]):
            _check_relative_speed(g, c, t, where, run)
        l_lead = (
            g[c["leader_length"]].to_numpy(float) * scale
            if c["leader_length"]
            else np.full(len(g), float(leader_length_m))
        )
        xf, xl, vf, vl = _positions(g, c, spacing, l_lead / scale, t, notes)
        xf, xl, vf, vl = xf * scale, xl * scale, vf * scale, vl * scale
        if spacing == "front" and not (c["x_follower"] and c["x_leader"]):
            notes.add(f"OVM gap = front-to-front gap - leader length ({leader_length_m:g} m unless a column gives it)")
        frames.append(
            pd.DataFrame(
                {
                    "vehicle_id": f"{run}/follower",
                    "time_s": t,
                    "position_m": xf,
                    "speed_mps": vf,
                    "length_m": float(follower_length_m),
                    "leader_id": f"{run}/leader",
                    "vehicle_type": follower_type,
                    "run_id": run,
                    SOURCE_ROW: g[SOURCE_ROW].to_numpy(),
                }
            )
        )
        frames.append(
            pd.DataFrame(
                {
                    "vehicle_id": f"{run}/leader",
                    "time_s": t,
                    "position_m": xl,
                    "speed_mps": vl,
                    "length_m": l_lead,
                    "leader_id": None,
                    "vehicle_type": leader_type,
                    "run_id": run,
                    SOURCE_ROW: g[SOURCE_ROW].to_numpy(),
                }
            )
        )
    table = pd.concat(frames, ignore_index=True)
    return table, sorted(notes)


def import_pairs(
    path,
    *,
    layout: str = "long",
    columns: ColumnMap | None = None,
    units: str = "m",
    spacing: str = "net",
    dt_s: float | None = None,
    leader_length_m: float = DEFAULT_LENGTH_M,
    follower_length_m: float = DEFAULT_LENGTH_M,
    follower_type: str | None = None,
    leader_type: str | None = None,
    sep: str = "_",
    drop_bad: bool = False,
    check_units: bool = True,
    allow_overlap: bool = False,
    allow_jumps: bool = False,
) -> tuple[pd.DataFrame, ValidationReport]:
    """Read a leader-follower file (module doc) and return the validated trajectory table and report."""
    raw = read_pairs_file(path)
    table, notes = pairs_to_table(
        raw,
        layout=layout,
        columns=columns,
        units=units,
        spacing=spacing,
        dt_s=dt_s,
        leader_length_m=leader_length_m,
        follower_length_m=follower_length_m,
        follower_type=follower_type,
        leader_type=leader_type,
        default_run=Path(path).name.split(".")[0],
        sep=sep,
        drop_bad=drop_bad,
        where=str(path),
        check_units=check_units,
    )
    n_file = int(table[SOURCE_ROW].max()) + 1 if len(table) else 0
    try:
        table, report = validate_trajectory(
            table.drop(columns=SOURCE_ROW),
            drop_bad=drop_bad,
            check_units=check_units,
            allow_overlap=allow_overlap,
            allow_jumps=allow_jumps,
            source_rows=table[SOURCE_ROW].to_numpy(),
        )
    except TrajectoryError as err:
        raise TrajectoryError(f"{path}: the trajectory table built from it (rows are the file's): {err}") from None
    report.notes.insert(0, f"{n_file} rows of the file, each giving a follower and a leader sample")
    report.notes.extend(notes)
    report.notes.append(f"{table['run_id'].nunique()} runs (pairs)")
    return table, report
