"""Driver attributes per vehicle: calibrated car-following parameters and the jerk attribute omega^L.

``driver_attributes(df)`` is what ``gsom-env attributes`` writes (``drivers.csv``), one row per
vehicle. The first columns are the contract (:func:`driver_columns`): with OVM (the default)

    vehicle_id, vehicle_type, tau_s, beta_per_s, s0_m, T_s, v_free_mps, E_s_pct, E_v_pct,
    omega_L, CE_pct, fit_corr

and with IDM (``CalibrationConfig(law="idm")``, ``gsom-env attributes --model idm``)

    vehicle_id, vehicle_type, v_free_mps, T_s, s0_m, a_mps2, b_mps2, delta, E_s_pct, E_v_pct,
    omega_L, CE_pct, fit_corr

(the drivers-table columns of the law's fields, ``gsom_env.micro.laws.LAWS[law].table_columns``;
IDM's delta is fixed at 4), followed by ``objective`` (J of DESIGN 2.2 over the vehicle's calibration samples, m^2) and

- the pair: ``leader_id``, ``leader_source`` (``leader_id`` or how the leader was inferred),
  ``run_id`` (if the table has one), ``n_samples``, ``duration_s``, ``dt_s``;
- the search: ``converged``, ``islands_agreeing``, ``restarts``, ``generations_run``,
  ``evaluations`` (:mod:`gsom_env.recon.calibrate`);
- the fit's quality (:mod:`gsom_env.recon.fit_quality`): ``at_bound``, ``n_at_bound``,
  ``sens_<param>`` (one per calibrated column), ``E_s_var_pct``, ``E_v_var_pct``, ``rmse_s_m``, ``rmse_v_mps``;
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

Consumers of drivers tables (:func:`validate_drivers`: ``reconstruct --drivers``, the env's
``drivers_csv``, the shipped populations) take OVM tables; an IDM table is refused by name.

The jerk stage does not decide ``status``: a vehicle whose calibration succeeded is ``ok`` even
when its record is too short for omega^L (then ``omega_L`` is NaN and ``jerk_status`` says why;
consumers of omega^L treat NaN as unknown). A bad vehicle gets its status; it never stops the
run for the others. ``out.attrs["report"]`` says how leaders were found and how many, the jerk
window used (and whether it was widened), and the validation notes.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..errors import GsomError, TableError
from ..micro.trajectory import validate_trajectory
from .calibrate import CalibrationConfig, calibrate_pairs, law_layout
from .fit_quality import PARAM_COLUMNS, fit_quality
from .jerk import JERK_FLOOR_REL, jerk_attributes, jerk_window
from .pairing import extract_pairs

__all__ = [
    "DRIVER_COLUMNS",
    "PARAM_COLUMNS",
    "PARAM_RULES",
    "STAGES",
    "driver_attributes",
    "driver_columns",
    "law_of_table",
    "pairs_of",
    "read_drivers",
    "validate_drivers",
]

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


def driver_columns(law: str = "ovm") -> list[str]:
    """The contract columns of a drivers table of ``law`` (module doc): ids, the law's parameter
    columns, the errors and the jerk attribute."""
    return ["vehicle_id", "vehicle_type", *law_layout(law).all_columns, *DRIVER_COLUMNS[7:]]


def law_of_table(columns) -> str:
    """The car-following law whose parameter columns a drivers table has (``"ovm"`` or ``"idm"``:
    ``tau_s`` / ``beta_per_s`` are OVM's, ``a_mps2`` / ``b_mps2`` IDM's); ``"ovm"`` when neither."""
    cols = set(columns)
    if {"a_mps2", "b_mps2"} <= cols and not {"tau_s", "beta_per_s"} & cols:
        return "idm"
    return "ovm"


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
    drop_bad: bool = False,
    check_units: bool = True,
    allow_overlap: bool = False,
    allow_jumps: bool = False,
    validated: bool = False,
    progress: bool = True,
) -> pd.DataFrame:
    """Per-vehicle attributes of a trajectory table; see the module doc.

    The table is validated as every command validates it
    (:func:`~gsom_env.micro.trajectory.validate_trajectory`: bad rows are an error naming the row
    and column, or with ``drop_bad`` dropped and counted in ``attrs["report"]["dropped"]``), unless
    ``validated`` says it already was (then ``ring_length_m`` and the checks are not used)."""
    report: dict = {"notes": [], "dropped": {}, "law": (calibration or CalibrationConfig()).law}
    if not validated:
        df, rep = validate_trajectory(
            df,
            drop_bad=drop_bad,
            ring_length_m=ring_length_m,
            check_units=check_units,
            allow_overlap=allow_overlap,
            allow_jumps=allow_jumps,
        )
        report["notes"] = list(rep.notes) + [f"dropped {n} rows ({k})" for k, n in rep.dropped.items() if n]
        report["dropped"] = {k: int(n) for k, n in rep.dropped.items() if n}
        report["validation"] = rep.summary()
    vehicles = list(dict.fromkeys(df["vehicle_id"])) if len(df) else []
    types = df.groupby("vehicle_id")["vehicle_type"].first() if "vehicle_type" in df else pd.Series(dtype=object)
    runs = df.groupby("vehicle_id")["run_id"].first() if "run_id" in df else None
    calib = pd.DataFrame(columns=["vehicle_id"])
    pair_status: dict = {}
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
            quality = fit_quality(pairs, res.params, res.objective, res.config.law)
            calib = calib.merge(quality, on="vehicle_id", how="left")
            finite = np.isfinite(res.objective)
            calib["calib_status"] = np.where(~finite, "failed", np.where(res.converged, "ok", "not_converged"))
            pair_status.update({v: "ok" for v in calib["vehicle_id"]})
    jerk = (
        jerk_attributes(df, segment_s=segment_s, window_s=jerk_window_s, jerk_floor_rel=jerk_floor_rel)
        if vehicles
        else pd.DataFrame(columns=["vehicle_id", "jerk_status"])
    )
    report["jerk_window"] = _window_report(df, jerk_window_s) if vehicles else {"requested_s": jerk_window_s}
    out = pd.DataFrame({"vehicle_id": vehicles})
    out["vehicle_type"] = out["vehicle_id"].map(types) if len(types) else None
    if runs is not None:
        out["run_id"] = out["vehicle_id"].map(runs)
    out = out.merge(calib, on="vehicle_id", how="left").merge(jerk, on="vehicle_id", how="left")
    out["pair_status"] = out["vehicle_id"].map(lambda v: pair_status.get(v, "no_leader"))
    cs = out["calib_status"] if "calib_status" in out else pd.Series(np.nan, index=out.index)
    out["calib_status"] = np.where(out["pair_status"] == "ok", cs.fillna("failed"), "skipped")
    out["jerk_status"] = out["jerk_status"].fillna("too_short")
    usable = (out["pair_status"] == "ok") & out["calib_status"].isin(["ok", "not_converged"])
    out["status"] = np.where(usable, "ok", np.where(out["pair_status"] != "ok", out["pair_status"], "calib_failed"))
    law = (calibration or CalibrationConfig()).law
    columns = driver_columns(law)
    for c in columns:
        if c not in out:
            out[c] = np.nan
    front = columns + ["objective"]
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
    drop_bad: bool = False,
    validated: bool = False,
    **checks,
):
    """The car-following pairs :func:`driver_attributes` calibrated for ``vehicle_ids`` (same
    options), e.g. to plot their fits. Ids match as :func:`~gsom_env.micro.plausibility.id_keys`
    does (``3``, ``3.0`` and ``"3"`` are one vehicle)."""
    from ..micro.plausibility import id_keys

    if not validated:
        df, _ = validate_trajectory(df, drop_bad=drop_bad, ring_length_m=ring_length_m, **checks)
    pairs = extract_pairs(df, min_duration_s=min_pair_s, resample_dt_s=resample_dt_s, fill_gaps_s=fill_gaps_s)
    want = set(id_keys(pd.Series(list(vehicle_ids), dtype=object)))
    have = id_keys(pd.Series(list(pairs.follower_id), dtype=object))
    return pairs.select(np.array([i for i, k in enumerate(have) if k in want], dtype=np.int64))


# the physical domain of each OVM parameter of a usable row (the calibration box lies inside it)
PARAM_RULES = {
    "tau_s": (0.0, True, "tau_s is the relaxation time: > 0 s (the calibration searches [dt, 20] s)"),
    "beta_per_s": (0.0, False, "beta_per_s is the relative-speed gain: >= 0 1/s"),
    "s0_m": (0.0, False, "s0_m is the jam gap: >= 0 m"),
    "T_s": (0.0, True, "T_s is the time gap: > 0 s (the calibration searches [0.05, 5] s)"),
    "v_free_mps": (0.0, False, "v_free_mps is the free speed: >= 0 m/s"),
}


def validate_drivers(d: pd.DataFrame, where: str = "drivers table") -> pd.DataFrame:
    """Check a drivers table (module doc) and return it with numeric parameter columns.

    Errors name the row and column: no rows; no ``vehicle_id`` or parameter column; a missing or
    duplicated ``vehicle_id``; a parameter that is not a number; on every *usable* row (``status``
    ``ok``, or every row of a table without ``status``) a parameter that is missing or outside
    its physical domain (``PARAM_RULES``: tau_s > 0, T_s > 0, the others >= 0, v_free_mps <=
    90 m/s); a non-finite ``omega_L`` that is not missing. Rows that are not usable may have
    missing parameters (their ``status`` says why); consumers use only the usable rows.
    """
    from ..validate import MAX_SPEED_MPS, check_column, numeric_column, require_columns, require_rows

    fix = "it must be the drivers.csv written by `gsom-env attributes`"
    require_rows(d, where, "drivers table", fix)
    if law_of_table(d.columns) != "ovm":
        raise TableError(
            f"{where}: an IDM drivers table (columns v_free_mps, T_s, s0_m, a_mps2, b_mps2: `gsom-env attributes "
            "--model idm`); drivers tables are used as OVM drivers here: calibrate with `gsom-env attributes` "
            "(--model ovm, the default)"
        )
    require_columns(d, ("vehicle_id",) + PARAM_COLUMNS, where, "drivers table", fix)
    d = d.copy()
    ids = d["vehicle_id"]
    check_column(ids.to_numpy(), ids.notna().to_numpy(), "vehicle_id", where, "is missing", "give every row its id")
    keys = ids.astype(str)
    dup = keys.duplicated(keep=False).to_numpy()
    if dup.any():
        rows = np.flatnonzero(keys.to_numpy() == keys.iloc[int(np.flatnonzero(dup)[0])])
        raise TableError(
            f"{where}, rows {int(rows[0])} and {int(rows[1])}: vehicle_id {ids.iloc[rows[0]]!r} appears twice; a "
            "drivers table has one row per vehicle (were two tables concatenated? prefix the ids with the run)"
        )
    usable = (d["status"] == "ok").to_numpy() if "status" in d else np.ones(len(d), dtype=bool)
    for c in PARAM_COLUMNS + tuple(c for c in ("omega_L", "length_m") if c in d):
        d[c] = numeric_column(d, c, where)
    for c, (lo, strict, meaning) in PARAM_RULES.items():
        v = d[c].to_numpy()
        ok = ~usable | (np.isfinite(v) & ((v > lo) if strict else (v >= lo)))
        if c == "v_free_mps":
            ok &= ~usable | ~(v > MAX_SPEED_MPS)
        status = "status ok" if "status" in d else "a table without a status column: every row is used"
        check_column(
            v,
            ok,
            c,
            where,
            f"is not usable ({status})",
            f"{meaning}; fix the value, or set the row's status to something other than ok to leave it out",
        )
    if "omega_L" in d:
        w = d["omega_L"].to_numpy()
        check_column(w, ~np.isinf(w), "omega_L", where, "is infinite", "omega_L is finite, or missing (unknown)")
    if "length_m" in d:
        ln = d["length_m"].to_numpy()
        check_column(ln, ~(ln < 0) & ~np.isinf(ln), "length_m", where, "is not >= 0", "vehicle lengths are >= 0 m")
    return d


def read_drivers(path) -> pd.DataFrame:
    """Read a drivers table (the output of ``gsom-env attributes``) and validate it
    (:func:`validate_drivers`: errors name the file, the row and the column).

    ``path`` is a file, or the name of a population shipped with the package (``"ngsim_i80"``,
    see :func:`gsom_env.populations.resolve_drivers`; an existing file wins over a name)."""
    from ..fileio import require_file
    from ..populations import resolve_drivers

    p = require_file(resolve_drivers(path), "drivers table")
    try:
        d = pd.read_csv(p)
    except pd.errors.EmptyDataError:
        d = pd.DataFrame()
    except Exception as err:  # noqa: BLE001 - any parser failure is a bad file
        raise GsomError(
            f"drivers table {p} could not be read as CSV ({type(err).__name__}: {err}); give the "
            "drivers.csv written by `gsom-env attributes`"
        ) from None
    return validate_drivers(d, f"drivers table {p}")
