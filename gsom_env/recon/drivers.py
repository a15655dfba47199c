"""Driver attributes per vehicle: calibrated OVM parameters and the jerk attribute omega^L.

``driver_attributes(df)`` is what ``gsom-env attributes`` writes (``drivers.csv``), one row per
vehicle. The first 12 columns are the contract

    vehicle_id, vehicle_type, tau_s, beta_per_s, s0_m, T_s, v_free_mps, E_s_pct, E_v_pct,
    omega_L, CE_pct, fit_corr

followed by ``objective`` (J of DESIGN 2.2 over the vehicle's calibration samples, m^2) and

- the pair: ``leader_id``, ``leader_source`` (``leader_id`` or how the leader was inferred),
  ``run_id`` (if the table has one), ``n_samples``, ``duration_s``, ``dt_s``;
- the search: ``converged``, ``islands_agreeing``, ``restarts``, ``generations_run``,
  ``evaluations`` (:mod:`gsom_env.recon.calibrate`);
- the fit's quality (:mod:`gsom_env.recon.fit_quality`): ``at_bound``, ``n_at_bound``,
  ``sens_<param>``, ``E_s_var_pct``, ``E_v_var_pct``, ``rmse_s_m``, ``rmse_v_mps``;
- the jerk attribute (:mod:`gsom_env.recon.jerk`): ``a_k``, ``b_k``, ``n_segments``,
  ``n_quiet``, ``jerk_window_s``;
- one status per stage, then the overall ``status``:

- ``pair_status``: ``ok``; ``no_leader`` (no leader observed at the same time stamps);
  ``too_short`` (no car-following run of ``min_pair_s``); ``nan_samples``;
- ``calib_status``: ``ok`` (converged: ``min_agree`` search islands agree on the best J);
  ``not_converged`` (the generation budget ran out first: the parameters are the best found,
  usable, less certain); ``failed`` (no finite J); ``skipped`` (no pair);
- ``jerk_status``: ``ok``; ``too_short`` (fewer than 3 segments of ``segment_s``);
  ``constant_speed`` (fewer than 3 segments above the jerk floor); ``nan_samples``;
- ``status``: ``ok`` when the pair and the calibration succeeded (``calib_status`` ``ok`` or
  ``not_converged``): the OVM parameters are usable; else the first failing stage's reason
  (``no_leader``, ``too_short``, ``nan_samples``, ``calib_failed``).

The jerk stage does not decide ``status``: a vehicle whose calibration succeeded is ``ok`` even
when its record is too short for omega^L (then ``omega_L`` is NaN and ``jerk_status`` says why;
consumers of omega^L treat NaN as unknown). A bad vehicle gets its status; it never stops the
run for the others. ``out.attrs["report"]`` says how leaders were found and how many, the jerk
window used (and whether it was widened), and the validation notes.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..micro.trajectory import REQUIRED_COLUMNS, validate_trajectory
from .calibrate import CalibrationConfig, calibrate_pairs
from .fit_quality import PARAM_COLUMNS, fit_quality
from .jerk import JERK_FLOOR_REL, jerk_attributes, jerk_window
from .pairing import extract_pairs

__all__ = ["DRIVER_COLUMNS", "PARAM_COLUMNS", "STAGES", "driver_attributes", "pairs_of", "read_drivers"]

DRIVER_COLUMNS = [
    "vehicle_id",
    "vehicle_type",
    "tau_s",
    "beta_per_s",
    "s0_m",
    "T_s",
    "v_free_mps",
    "E_s_pct",
    "E_v_pct",
    "omega_L",
    "CE_pct",
    "fit_corr",
]
STAGES = ("pair_status", "calib_status", "jerk_status", "status")


def _drop_nan_vehicles(df: pd.DataFrame) -> tuple[pd.DataFrame, set]:
    numeric = [c for c in REQUIRED_COLUMNS[1:] if c in df]
    vals = df[numeric].apply(pd.to_numeric, errors="coerce")
    bad_rows = ~np.isfinite(vals.to_numpy(dtype=np.float64)).all(axis=1)
    bad = set(df.loc[bad_rows, "vehicle_id"])
    attrs = dict(df.attrs)
    out = df[~df["vehicle_id"].isin(bad)]
    out.attrs = attrs
    return out, bad


def _window_report(df: pd.DataFrame, window_s: float) -> dict:
    g = df.groupby("vehicle_id", sort=False)["time_s"]
    dts = g.diff().to_numpy()
    dts = dts[np.isfinite(dts) & (dts > 0)]
    if not dts.size:
        return {"requested_s": window_s}
    dt = float(np.median(dts))
    w, used = jerk_window(dt, window_s)
    # odd samples may add one interval; more than that is a widening (5 samples at 1 Hz = 5 s for 1 s asked)
    rep: dict[str, object] = {
        "requested_s": window_s,
        "used_s": used,
        "samples": w,
        "dt_s": dt,
        "widened": bool(used > window_s + 1.01 * dt),
    }
    if rep["widened"]:
        rep["note"] = (
            f"jerk window {window_s:g} s widened to {used:g} s ({w} samples at dt = {dt:g} s: a cubic "
            "Savitzky-Golay fit needs >= 5 samples)"
        )
    return rep


def driver_attributes(
    df: pd.DataFrame,
    *,
    segment_s: float = 10.0,
    calibration: CalibrationConfig | None = None,
    min_pair_s: float = 20.0,
    resample_dt_s: float | None = None,
    ring_length_m: float | None = None,
    fill_gaps_s: float = 0.0,
    jerk_window_s: float = 1.0,
    jerk_floor_rel: float = JERK_FLOOR_REL,
    check_units: bool = True,
    allow_overlap: bool = False,
    allow_jumps: bool = False,
    progress: bool = True,
) -> pd.DataFrame:
    """Per-vehicle attributes of a trajectory table (raw or validated); see the module doc."""
    df, bad_vehicles = _drop_nan_vehicles(df.copy())
    notes: list[str] = []
    if len(df):
        df, rep = validate_trajectory(
            df,
            drop_bad=True,
            ring_length_m=ring_length_m,
            check_units=check_units,
            allow_overlap=allow_overlap,
            allow_jumps=allow_jumps,
        )
        notes = list(rep.notes) + [f"dropped {n} rows ({k})" for k, n in rep.dropped.items() if n]
    vehicles = list(dict.fromkeys(df["vehicle_id"])) if len(df) else []
    types = df.groupby("vehicle_id")["vehicle_type"].first() if "vehicle_type" in df else pd.Series(dtype=object)
    runs = df.groupby("vehicle_id")["run_id"].first() if "run_id" in df else None
    calib = pd.DataFrame(columns=["vehicle_id"])
    pair_status: dict = {}
    report: dict = {"notes": notes}
    if vehicles:
        pairs = extract_pairs(df, min_duration_s=min_pair_s, resample_dt_s=resample_dt_s, fill_gaps_s=fill_gaps_s)
        pair_status = dict(pairs.status)
        report["leaders"] = {
            "source": pairs.leader_source,
            "pairs": len(pairs),
            "inferred_pairs": 0 if pairs.leader_source == "leader_id" else len(pairs),
        }
        if pairs.leader_source != "leader_id" and "run_id" not in df and len(pairs):
            report["leaders"]["warning"] = (
                "leaders were inferred without run_id: vehicles of different experiments "
                "recorded at the same time stamps can be taken as leaders; add run_id"
            )
        if len(pairs):
            res = calibrate_pairs(pairs, calibration, progress=progress)
            calib = res.to_frame().drop(columns=["vehicle_type"])
            calib["leader_source"] = pairs.leader_source
            calib = calib.merge(fit_quality(pairs, res.params, res.objective), on="vehicle_id", how="left")
            finite = np.isfinite(res.objective)
            calib["calib_status"] = np.where(~finite, "failed", np.where(res.converged, "ok", "not_converged"))
            pair_status.update({v: "ok" for v in calib["vehicle_id"]})
    jerk = (
        jerk_attributes(df, segment_s=segment_s, window_s=jerk_window_s, jerk_floor_rel=jerk_floor_rel)
        if vehicles
        else pd.DataFrame(columns=["vehicle_id", "jerk_status"])
    )
    report["jerk_window"] = _window_report(df, jerk_window_s) if vehicles else {"requested_s": jerk_window_s}
    out = pd.DataFrame({"vehicle_id": vehicles + sorted(bad_vehicles, key=str)})
    out["vehicle_type"] = out["vehicle_id"].map(types) if len(types) else None
    if runs is not None:
        out["run_id"] = out["vehicle_id"].map(runs)
    out = out.merge(calib, on="vehicle_id", how="left").merge(jerk, on="vehicle_id", how="left")
    nan_v = out["vehicle_id"].isin(bad_vehicles)
    out["pair_status"] = np.where(
        nan_v, "nan_samples", out["vehicle_id"].map(lambda v: pair_status.get(v, "no_leader"))
    )
    cs = out["calib_status"] if "calib_status" in out else pd.Series(np.nan, index=out.index)
    out["calib_status"] = np.where(out["pair_status"] == "ok", cs.fillna("failed"), "skipped")
    out["jerk_status"] = np.where(nan_v, "nan_samples", out["jerk_status"].fillna("too_short"))
    usable = (out["pair_status"] == "ok") & out["calib_status"].isin(["ok", "not_converged"])
    out["status"] = np.where(usable, "ok", np.where(out["pair_status"] != "ok", out["pair_status"], "calib_failed"))
    for c in DRIVER_COLUMNS:
        if c not in out:
            out[c] = np.nan
    front = DRIVER_COLUMNS + ["objective"]
    rest = [c for c in out.columns if c not in front and c not in STAGES]
    out = out[front + rest + list(STAGES)]
    out.attrs = {"report": report}
    return out


def pairs_of(
    df: pd.DataFrame,
    vehicle_ids,
    *,
    min_pair_s: float = 20.0,
    resample_dt_s: float | None = None,
    ring_length_m: float | None = None,
    fill_gaps_s: float = 0.0,
    **checks,
):
    """The car-following pairs :func:`driver_attributes` calibrated for ``vehicle_ids`` (same
    options), e.g. to plot their fits."""
    df, _ = _drop_nan_vehicles(df.copy())
    df, _ = validate_trajectory(df, drop_bad=True, ring_length_m=ring_length_m, **checks)
    pairs = extract_pairs(df, min_duration_s=min_pair_s, resample_dt_s=resample_dt_s, fill_gaps_s=fill_gaps_s)
    want = set(vehicle_ids)
    return pairs.select([i for i, v in enumerate(pairs.follower_id) if v in want])


def read_drivers(path) -> pd.DataFrame:
    """Read a drivers table (the output of ``gsom-env attributes``) with clear errors.

    ``path`` is a file, or the name of a population shipped with the package (``"ngsim_i80"``,
    see :func:`gsom_env.populations.resolve_drivers`; an existing file wins over a name).
    Checks: a readable CSV with ``vehicle_id`` and the five OVM parameter columns, numeric. Rows
    whose parameters are missing are kept (their ``status`` says why); consumers filter."""
    from ..errors import GsomError
    from ..fileio import require_file
    from ..populations import resolve_drivers

    p = require_file(resolve_drivers(path), "drivers table")
    try:
        d = pd.read_csv(p)
    except Exception as err:  # noqa: BLE001 - any parser failure is a bad file
        raise GsomError(
            f"drivers table {p} could not be read as CSV ({type(err).__name__}: {err}); give the "
            "drivers.csv written by `gsom-env attributes`"
        ) from None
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
