"""The trajectory table (DESIGN 4): record, validate, read and write.

Columns, SI units:

| column        | required | meaning                                               |
|---------------|----------|-------------------------------------------------------|
| vehicle_id    | yes      | integer or string id                                  |
| time_s        | yes      | sample time (s)                                       |
| position_m    | yes      | front-bumper position along the road (m)              |
| speed_mps     | yes      | speed (m/s)                                           |
| accel_mps2    | no       | acceleration (m/s^2)                                  |
| lane_id       | no       | lane number                                           |
| length_m      | no       | vehicle length (m), default 5                         |
| leader_id     | no       | id of the vehicle ahead (missing = none)              |
| vehicle_type  | no       | ``HV`` or ``AV``                                      |
| run_id        | no       | experiment / episode; pairing never crosses runs      |

``length_m = 0`` is allowed: a point vehicle, so the gap behind it is ``x_leader - x`` (use it for
net-gap data whose leader positions are rear bumpers). A vehicle belongs to one run; vehicle ids
are unique across runs (prefix them with the run, e.g. ``"A/3"``).

On a ring the positions may be unwrapped, or wrapped to [0, L) given the ring length, which is
kept in ``df.attrs["ring_length_m"]`` and travels with the file (a ``# ring_length_m=...``
comment line in CSV, schema metadata in parquet).

Validation raises :class:`TrajectoryError` naming the row (0-based data row, as in the file) and
column, unless ``drop_bad=True``, in which case bad rows are dropped and counted per reason in
the returned :class:`ValidationReport`. Then the table's physics is checked
(:mod:`gsom_env.micro.plausibility`: speed against the time derivative of position, magnitudes,
overlapping vehicles, wrapped positions without a ring length); each check has an opt-out
(``check_units=False``, ``allow_overlap=True``, ``allow_jumps=True``) for data that is right
although it looks wrong.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import TableError

__all__ = [
    "REQUIRED_COLUMNS",
    "OPTIONAL_COLUMNS",
    "TrajectoryError",
    "ValidationReport",
    "validate_trajectory",
    "read_trajectory",
    "read_table",
    "write_trajectory",
    "trajectory_from_simulation",
]

REQUIRED_COLUMNS = ("vehicle_id", "time_s", "position_m", "speed_mps")
OPTIONAL_COLUMNS = ("accel_mps2", "lane_id", "length_m", "leader_id", "vehicle_type", "run_id")
DEFAULT_LENGTH_M = 5.0
VEHICLE_TYPES = ("HV", "AV")
_UNIT_COLUMN = re.compile(r"^(time|position|speed|accel|acceleration|length|x|v|a)_([a-z0-9]+)$", re.IGNORECASE)
_SI_HINT = {
    "ft": "feet: multiply by 0.3048",
    "feet": "feet: multiply by 0.3048",
    "fps": "ft/s: multiply by 0.3048",
    "ftps": "ft/s: multiply by 0.3048",
    "mph": "mph: multiply by 0.44704",
    "kmh": "km/h: divide by 3.6",
    "kph": "km/h: divide by 3.6",
    "km": "km: multiply by 1000",
    "ms": "milliseconds: divide by 1000",
    "frame": "frames: multiply by the frame period (NGSIM: 0.1 s)",
    "mi": "miles: multiply by 1609.344",
}


class TrajectoryError(TableError):
    """A malformed trajectory table; the message names the row and/or column and the fix (and the
    file, when read by :func:`read_trajectory`)."""


@dataclass
class ValidationReport:
    """What validation found or dropped. ``dropped`` maps a reason to a row count."""

    n_rows_in: int = 0
    n_rows_out: int = 0
    n_vehicles: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        parts = [f"{self.n_rows_out}/{self.n_rows_in} rows kept, {self.n_vehicles} vehicles"]
        parts += [f"dropped {n} ({reason})" for reason, n in self.dropped.items() if n]
        parts += self.notes
        return "; ".join(parts)


def _fmt(value) -> str:
    """A cell value as the user wrote it (no numpy reprs)."""
    if isinstance(value, np.generic):
        value = value.item()
    return repr(value)


def _row_desc(df: pd.DataFrame, pos: int) -> str:
    row = int(df["_row"].iloc[pos]) if "_row" in df else pos
    return f"row {row} (vehicle_id={_fmt(df['vehicle_id'].iloc[pos])}, time_s={_fmt(df['time_s'].iloc[pos])})"


def _check_columns(df: pd.DataFrame) -> None:
    cols = list(df.columns)
    for c in cols:
        m = _UNIT_COLUMN.match(str(c))
        if m and c not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS:
            unit = m.group(2).lower()
            hint = _SI_HINT.get(unit, "convert to SI (s, m, m/s, m/s^2)")
            raise TrajectoryError(
                f"column {c!r} has unknown units {unit!r}; the trajectory table is SI ({', '.join(REQUIRED_COLUMNS)}"
                f", {', '.join(OPTIONAL_COLUMNS)}). Convert it ({hint}) and rename it, or use `gsom-env import-ngsim` "
                "for NGSIM files"
            )
    missing = [c for c in REQUIRED_COLUMNS if c not in cols]
    if missing:
        raise TrajectoryError(
            f"missing required column(s) {missing}; a trajectory table needs {list(REQUIRED_COLUMNS)} "
            f"(optional: {list(OPTIONAL_COLUMNS)}); found {cols}"
        )


def _numeric(df: pd.DataFrame, col: str, drop_bad: bool) -> pd.Series:
    s = pd.to_numeric(df[col], errors="coerce")
    nonnum = s.isna() & df[col].notna()
    if nonnum.any():
        pos = int(np.flatnonzero(nonnum.to_numpy())[0])
        if not drop_bad:
            raise TrajectoryError(f"{_row_desc(df, pos)}: column {col!r} is not a number ({_fmt(df[col].iloc[pos])})")
    return s.astype(np.float64)


def validate_trajectory(
    df: pd.DataFrame,
    *,
    drop_bad: bool = False,
    ring_length_m: float | None = None,
    check_units: bool = True,
    allow_overlap: bool = False,
    allow_jumps: bool = False,
    source_rows=None,
) -> tuple[pd.DataFrame, ValidationReport]:
    """Check a trajectory table and return it cleaned (sorted by vehicle, time) with a report.

    Rows are named by their 0-based position in ``df``, or by ``source_rows[i]`` (e.g. the rows of
    the file an importer built ``df`` from).

    Errors (or, with ``drop_bad``, dropped rows): NaN/inf or non-numeric values in a numeric
    column; time not increasing within a vehicle in file order ("time going backwards");
    duplicate (vehicle_id, time_s); unknown vehicle_type; length_m < 0; missing run_id. Always
    errors: missing columns, unit-suffixed non-SI columns (``position_ft``), a vehicle in two runs,
    and the plausibility checks (module doc) unless switched off.
    """
    if not isinstance(df, pd.DataFrame):
        raise TrajectoryError(f"expected a pandas DataFrame, got {type(df).__name__}")
    _check_columns(df)
    report = ValidationReport(n_rows_in=len(df))
    if len(df) == 0:
        raise TrajectoryError("the trajectory table has no rows")
    df = df.reset_index(drop=True).copy()
    attrs = dict(df.attrs)
    df["_row"] = np.arange(len(df)) if source_rows is None else np.asarray(source_rows, dtype=np.int64)
    if ring_length_m is not None:
        attrs["ring_length_m"] = float(ring_length_m)
    bad = np.zeros(len(df), dtype=bool)

    if df["vehicle_id"].isna().any():
        pos = int(np.flatnonzero(df["vehicle_id"].isna().to_numpy())[0])
        if not drop_bad:
            raise TrajectoryError(
                f"row {int(df['_row'].iloc[pos])}: column 'vehicle_id' is missing; give every row its vehicle, or pass "
                "drop_bad=True (--drop-bad) to drop such rows"
            )
        report.dropped["missing vehicle_id"] = int(df["vehicle_id"].isna().sum())
        bad |= df["vehicle_id"].isna().to_numpy()

    numeric_cols = [c for c in ("time_s", "position_m", "speed_mps", "accel_mps2", "length_m") if c in df]
    for col in numeric_cols:
        df[col] = _numeric(df, col, drop_bad)
        values = df[col].to_numpy()
        nonfinite = ~np.isfinite(values)
        if col in ("accel_mps2", "length_m"):
            # optional columns: a missing value is allowed (length defaults to 5 m), inf is not
            nonfinite = np.isinf(values)
        nonfinite &= ~bad
        if nonfinite.any():
            pos = int(np.flatnonzero(nonfinite)[0])
            if not drop_bad:
                raise TrajectoryError(
                    f"{_row_desc(df, pos)}: column {col!r} is {_fmt(values[pos])}; give a finite value or pass "
                    "drop_bad=True (--drop-bad) to drop such rows"
                )
            report.dropped[f"NaN/inf {col}"] = int(nonfinite.sum())
            bad |= nonfinite

    if "length_m" in df:
        lengths = df["length_m"].to_numpy()
        nonpos = np.isfinite(lengths) & (lengths < 0) & ~bad
        if nonpos.any():
            pos = int(np.flatnonzero(nonpos)[0])
            if not drop_bad:
                raise TrajectoryError(
                    f"{_row_desc(df, pos)}: length_m must be >= 0 m, got {_fmt(lengths[pos])} (0 is "
                    "a point vehicle: the gap behind it is x_leader - x, as in net-gap data)"
                )
            report.dropped["length_m < 0"] = int(nonpos.sum())
            bad |= nonpos
        # a vehicle has one length: missing values take it, a row that differs is an error
        known = df["length_m"].where(~pd.Series(bad, index=df.index))
        counts = (
            pd.DataFrame({"v": df["vehicle_id"], "l": known})
            .dropna()
            .groupby(["v", "l"], sort=False)
            .size()
            .rename("n")
            .reset_index()
            .sort_values("n", ascending=False, kind="stable")
            .drop_duplicates("v")
        )
        own = df["vehicle_id"].map(counts.set_index("v")["l"]).astype(np.float64)
        varies = (known.notna() & (np.abs(known - own) > 1e-9)).to_numpy() & ~bad
        if varies.any():
            pos = int(np.flatnonzero(varies)[0])
            if not drop_bad:
                raise TrajectoryError(
                    f"{_row_desc(df, pos)}: length_m = {_fmt(lengths[pos])} m but this vehicle's other rows say "
                    f"{_fmt(own.iloc[pos])} m ({int(varies.sum())} such rows); a vehicle has one length: fix the row "
                    "(length_m = 0 is for point vehicles of net-gap data, on every row of the vehicle), or pass "
                    "drop_bad=True (--drop-bad) to drop such rows"
                )
            report.dropped["length_m differs from the vehicle's"] = int(varies.sum())
            bad |= varies
        df["length_m"] = own.fillna(DEFAULT_LENGTH_M).where(known.isna(), df["length_m"])
    else:
        df["length_m"] = DEFAULT_LENGTH_M
        report.notes.append(f"no length_m column: every vehicle {DEFAULT_LENGTH_M} m")

    if "vehicle_type" in df:
        vt = df["vehicle_type"].astype("string").str.upper()
        unknown = vt.notna() & ~vt.isin(VEHICLE_TYPES) & ~bad
        if unknown.any():
            pos = int(np.flatnonzero(unknown.to_numpy())[0])
            if not drop_bad:
                raise TrajectoryError(
                    f"{_row_desc(df, pos)}: vehicle_type {_fmt(df['vehicle_type'].iloc[pos])} is not one of "
                    f"{VEHICLE_TYPES}"
                )
            report.dropped["unknown vehicle_type"] = int(unknown.sum())
            bad |= unknown.to_numpy()
        df["vehicle_type"] = vt

    if "run_id" in df:
        miss = df["run_id"].isna().to_numpy() & ~bad
        if miss.any():
            pos = int(np.flatnonzero(miss)[0])
            if not drop_bad:
                raise TrajectoryError(
                    f"{_row_desc(df, pos)}: column 'run_id' is missing; give every row its run "
                    "(experiment / episode) or drop the column"
                )
            report.dropped["missing run_id"] = int(miss.sum())
            bad |= miss

    df = df[~bad]
    if "run_id" in df and len(df):
        runs = df.groupby("vehicle_id", sort=False)["run_id"].nunique()
        if (runs > 1).any():
            vid = runs.index[np.flatnonzero((runs > 1).to_numpy())[0]]
            names = sorted(map(str, df.loc[df["vehicle_id"] == vid, "run_id"].unique()))[:3]
            raise TrajectoryError(
                f"vehicle_id {_fmt(vid)} appears in runs {names}: vehicle ids must be unique across runs; prefix them "
                f"with the run (e.g. '{names[0]}/{vid}')"
            )
    # time must increase within each vehicle in file order
    prev_max = df.groupby("vehicle_id", sort=False)["time_s"].cummax()
    prev_max = prev_max.groupby(df["vehicle_id"], sort=False).shift(1)
    t = df["time_s"]
    dup = df.duplicated(subset=["vehicle_id", "time_s"], keep="first").to_numpy()
    backwards = (t < prev_max).to_numpy() & ~dup
    if backwards.any():
        pos = int(np.flatnonzero(backwards)[0])
        if not drop_bad:
            idx = int(df["_row"].iloc[pos])
            raise TrajectoryError(
                f"row {idx} (vehicle_id={_fmt(df['vehicle_id'].iloc[pos])}): time_s={_fmt(t.iloc[pos])} goes backwards "
                f"(an earlier row of this vehicle has time_s={_fmt(prev_max.iloc[pos])}); sort the file by vehicle_id "
                "and time_s, or pass drop_bad=True"
            )
        report.dropped["time going backwards"] = int(backwards.sum())
    if dup.any():
        pos = int(np.flatnonzero(dup)[0])
        if not drop_bad:
            idx = int(df["_row"].iloc[pos])
            raise TrajectoryError(
                f"row {idx} (vehicle_id={_fmt(df['vehicle_id'].iloc[pos])}, time_s={_fmt(t.iloc[pos])}): duplicate "
                "sample "
                "(the same vehicle_id and time_s appear earlier); remove duplicates or pass drop_bad=True"
            )
        report.dropped["duplicate (vehicle_id, time_s)"] = int(dup.sum())
    df = df[~(backwards | dup)]
    if len(df) == 0:
        raise TrajectoryError("no valid rows left after dropping bad rows")

    order = ["vehicle_id", "time_s"]
    df = df.sort_values(order, kind="stable").reset_index(drop=True)
    df.attrs = attrs
    report.n_rows_out = len(df)
    report.n_vehicles = int(df["vehicle_id"].nunique())
    L = attrs.get("ring_length_m")
    if L is not None:
        if not (isinstance(L, (int, float, np.floating, np.integer)) and np.isfinite(L) and L > 0):
            raise TrajectoryError(f"ring_length_m must be a positive number, got {L!r}")
        L = float(L)
    from .plausibility import check_plausibility

    check_plausibility(
        df,
        ring_length_m=L,
        check_units=check_units,
        allow_overlap=allow_overlap,
        allow_jumps=allow_jumps,
        report=report,
        error=TrajectoryError,
    )
    df = df.drop(columns="_row")
    df.attrs = attrs
    return df, report


def _read_csv_attrs(path: Path) -> dict:
    attrs: dict[str, float | str] = {}
    with open(path) as fh:
        for line in fh:
            if not line.startswith("#"):
                break
            for m in re.finditer(r"(\w+)=([^\s;]+)", line):
                try:
                    attrs[m.group(1)] = float(m.group(2))
                except ValueError:
                    attrs[m.group(1)] = m.group(2)
    return attrs


def read_trajectory(
    path, *, drop_bad: bool = False, ring_length_m: float | None = None, **checks
) -> tuple[pd.DataFrame, ValidationReport]:
    """Read a CSV (optionally ``.csv.gz``) or parquet trajectory table and validate it (``checks``:
    ``check_units``, ``allow_overlap``, ``allow_jumps`` of :func:`validate_trajectory`). Errors
    start with the file's name."""
    table = read_table(path)
    try:
        return validate_trajectory(table, drop_bad=drop_bad, ring_length_m=ring_length_m, **checks)
    except TrajectoryError as err:
        raise TrajectoryError(f"{path}: {err}") from None


def read_table(path) -> pd.DataFrame:
    """Read a trajectory file as it is (no validation), with its ``attrs`` (ring length)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"trajectory file {path} does not exist")
    name = path.name.lower()
    if not name.endswith((".parquet", ".pq", ".csv", ".csv.gz")):
        raise TrajectoryError(f"{path}: unknown trajectory file type; use .csv, .csv.gz or .parquet")
    if path.is_dir():
        raise TrajectoryError(f"{path} is a folder; give a trajectory file (.csv, .csv.gz or .parquet)")
    try:
        if name.endswith((".parquet", ".pq")):
            import pyarrow.parquet as pq

            table = pq.read_table(path)
            df = table.to_pandas()
            meta = table.schema.metadata or {}
            df.attrs = json.loads(meta.get(b"gsom_env", b"{}"))
        else:
            attrs = _read_csv_attrs(path) if name.endswith(".csv") else {}
            df = pd.read_csv(path, comment="#")
            df.attrs = attrs
    except (UnicodeDecodeError, ValueError, OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as err:
        kind = "parquet" if name.endswith((".parquet", ".pq")) else "CSV (UTF-8 text, one row per vehicle and time)"
        raise TrajectoryError(
            f"{path} could not be read as {kind} ({type(err).__name__}: {err}); give a trajectory table "
            "with the columns of docs/contracts.md (vehicle_id, time_s, position_m, speed_mps, ...)"
        ) from None
    return df


def write_trajectory(df: pd.DataFrame, path, *, ring_length_m: float | None = None) -> Path:
    """Write a (validated) trajectory table to CSV or parquet, atomically (a temporary file moved
    into place when complete); the ring length travels with it."""
    from ..fileio import atomic_path

    path = Path(path)
    attrs = dict(df.attrs)
    if ring_length_m is not None:
        attrs["ring_length_m"] = float(ring_length_m)
    name = path.name.lower()
    if not name.endswith((".parquet", ".pq", ".csv")):
        raise TrajectoryError(f"{path}: unknown trajectory file type; use .csv or .parquet")
    with atomic_path(path) as tmp:
        if name.endswith((".parquet", ".pq")):
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = pa.Table.from_pandas(df, preserve_index=False)
            meta = dict(table.schema.metadata or {})
            meta[b"gsom_env"] = json.dumps(attrs).encode()
            pq.write_table(table.replace_schema_metadata(meta), tmp)
        else:
            with open(tmp, "w") as fh:
                if attrs:
                    fh.write("# gsom_env trajectory; " + "; ".join(f"{k}={v}" for k, v in attrs.items()) + "\n")
                df.to_csv(fh, index=False)
    return path


def trajectory_from_simulation(
    sim, *, env: int = 0, sample_dt_s: float | None = None, vehicle_types=None, wrap: bool = False
) -> pd.DataFrame:
    """Trajectory table of one env of a :class:`~gsom_env.micro.ring.Simulation`.

    ``sample_dt_s`` must be a multiple of the recording interval (default: every record).
    Positions are unwrapped unless ``wrap`` (then taken mod L). ``leader_id`` is the next
    vehicle around the ring; ``vehicle_type`` is ``HV``/``AV`` from ``vehicle_types``
    (names starting with "AV" are AVs).
    """
    t = sim.time_s
    rec_dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    stride = 1
    if sample_dt_s is not None:
        stride = int(round(sample_dt_s / rec_dt))
        if stride < 1 or abs(stride * rec_dt - sample_dt_s) > 1e-9 * max(1.0, sample_dt_s):
            raise ValueError(f"sample_dt_s={sample_dt_s} is not a multiple of the recording interval {rec_dt} s")
    idx = slice(None, None, stride)
    pos = sim.position_m[idx, env]
    n_t, n_v = pos.shape
    L = float(sim.ring_length_m[env])
    if wrap:
        pos = np.mod(pos, L)
    vid = np.tile(np.arange(n_v), n_t)
    df = pd.DataFrame(
        {
            "vehicle_id": vid,
            "time_s": np.repeat(t[idx], n_v),
            "position_m": pos.reshape(-1),
            "speed_mps": sim.speed_mps[idx, env].reshape(-1),
            "accel_mps2": sim.accel_mps2[idx, env].reshape(-1),
            "length_m": np.tile(sim.params.length_m[env], n_t),
            "leader_id": np.tile((np.arange(n_v) + 1) % n_v, n_t),
        }
    )
    if vehicle_types is not None:
        kinds = np.array(["AV" if str(v).upper().startswith("AV") else "HV" for v in vehicle_types])
        df["vehicle_type"] = np.tile(kinds, n_t)
    df = df.sort_values(["vehicle_id", "time_s"], kind="stable").reset_index(drop=True)
    df.attrs = {"ring_length_m": L}
    return df
