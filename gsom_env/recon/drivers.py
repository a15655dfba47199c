"""Driver attributes per vehicle: calibrated OVM parameters and the jerk attribute omega^L.

``driver_attributes(df)`` is what ``gsom-env attributes`` writes, one row per vehicle:
``vehicle_id, vehicle_type, tau_s, beta_per_s, s0_m, T_s, v_free_mps, E_s_pct, E_v_pct,
omega_L, CE_pct, fit_corr`` plus ``objective``, ``n_samples``, ``calib_status``,
``jerk_status`` and ``status`` (``ok``, or the first reason a vehicle could not be handled:
``nan_samples``, ``no_leader``, ``too_short``, ``constant_speed``). A bad vehicle gets its
status; it never stops the run for the others.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..micro.trajectory import REQUIRED_COLUMNS, validate_trajectory
from .calibrate import CalibrationConfig, calibrate_pairs
from .jerk import jerk_attributes
from .pairing import extract_pairs

__all__ = ["DRIVER_COLUMNS", "driver_attributes"]

DRIVER_COLUMNS = ["vehicle_id", "vehicle_type", "tau_s", "beta_per_s", "s0_m", "T_s", "v_free_mps", "E_s_pct",
                  "E_v_pct", "omega_L", "CE_pct", "fit_corr"]


def driver_attributes(df: pd.DataFrame, *, segment_s: float = 10.0, calibration: CalibrationConfig | None = None,
                      min_pair_s: float = 20.0, resample_dt_s: float | None = None,
                      ring_length_m: float | None = None, fill_gaps_s: float = 0.0,
                      progress: bool = True) -> pd.DataFrame:
    """Per-vehicle attributes of a trajectory table (raw or validated)."""
    df = df.copy()
    attrs = dict(df.attrs)
    numeric = [c for c in REQUIRED_COLUMNS[1:] if c in df]
    vals = df[numeric].apply(pd.to_numeric, errors="coerce")
    bad_rows = ~np.isfinite(vals.to_numpy(dtype=np.float64)).all(axis=1)
    bad_vehicles = set(df.loc[bad_rows, "vehicle_id"])
    df = df[~df["vehicle_id"].isin(bad_vehicles)]
    df.attrs = attrs
    status = {v: "nan_samples" for v in bad_vehicles}
    if len(df):
        df, _ = validate_trajectory(df, drop_bad=True, ring_length_m=ring_length_m)
    vehicles = list(dict.fromkeys(df["vehicle_id"])) if len(df) else []
    types = (df.groupby("vehicle_id")["vehicle_type"].first() if "vehicle_type" in df else
             pd.Series(dtype=object))
    calib = pd.DataFrame(columns=["vehicle_id"])
    calib_status = {}
    if vehicles:
        pairs = extract_pairs(df, min_duration_s=min_pair_s, resample_dt_s=resample_dt_s, fill_gaps_s=fill_gaps_s)
        calib_status = dict(pairs.status)
        if len(pairs):
            calib = calibrate_pairs(pairs, calibration, progress=progress).to_frame().drop(columns=["vehicle_type"])
            calib_status.update({v: "ok" for v in calib["vehicle_id"]})
    jerk = jerk_attributes(df, segment_s=segment_s) if vehicles else pd.DataFrame(columns=["vehicle_id"])
    out = pd.DataFrame({"vehicle_id": vehicles + sorted(bad_vehicles, key=str)})
    out["vehicle_type"] = out["vehicle_id"].map(types) if len(types) else None
    out = out.merge(calib, on="vehicle_id", how="left").merge(jerk, on="vehicle_id", how="left")
    out["calib_status"] = out["vehicle_id"].map(lambda v: status.get(v) or calib_status.get(v, "no_leader"))
    out["jerk_status"] = out["vehicle_id"].map(lambda v: status.get(v)).fillna(out.get("jerk_status"))
    out["status"] = np.where(out["calib_status"] != "ok", out["calib_status"],
                             np.where(out["jerk_status"] != "ok", out["jerk_status"], "ok"))
    for c in DRIVER_COLUMNS:
        if c not in out:
            out[c] = np.nan
    rest = [c for c in out.columns if c not in DRIVER_COLUMNS]
    return out[DRIVER_COLUMNS + rest]


PARAM_COLUMNS = ("tau_s", "beta_per_s", "s0_m", "T_s", "v_free_mps")


def read_drivers(path) -> pd.DataFrame:
    """Read a drivers table (the output of ``gsom-env attributes``) with clear errors.

    Checks: a readable CSV with ``vehicle_id`` and the five OVM parameter columns, numeric. Rows
    whose parameters are missing are kept (their ``status`` says why); consumers filter."""
    from ..errors import GsomError
    from ..fileio import require_file

    p = require_file(path, "drivers table")
    try:
        d = pd.read_csv(p)
    except Exception as err:  # noqa: BLE001 - any parser failure is a bad file
        raise GsomError(f"drivers table {p} could not be read as CSV ({type(err).__name__}: {err}); give the "
                        "drivers.csv written by `gsom-env attributes`") from None
    missing = [c for c in ("vehicle_id",) + PARAM_COLUMNS if c not in d]
    if missing:
        raise GsomError(f"drivers table {p} lacks column(s) {missing}; it must be the output of `gsom-env attributes`")
    for c in PARAM_COLUMNS:
        num = pd.to_numeric(d[c], errors="coerce")
        bad = num.isna() & d[c].notna()
        if bad.any():
            row = int(bad.to_numpy().nonzero()[0][0])
            raise GsomError(f"drivers table {p}, row {row}: column {c!r} is not a number ({d[c].iloc[row]!r})")
        d[c] = num
    return d
