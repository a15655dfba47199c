"""Physical plausibility of a trajectory table: units, magnitudes, overlaps, wrapped positions.

Run by :func:`gsom_env.micro.trajectory.validate_trajectory` on the cleaned table (sorted by
vehicle and time). All checks are vectorised over the whole table (no loop per vehicle). Each
failing check raises :class:`~gsom_env.micro.trajectory.TrajectoryError` naming the row (0-based
data row of the input), the column and the fix; each can be switched off by a user who knows
better.

1. **Speed agrees with the time derivative of position** (``check_units``). Over consecutive
   samples of one vehicle i -> i+1 with 0 < dt <= 3 x the median interval and a position change
   of at least 1 unit/s x dt, the ratio r_i = (v_i + v_{i+1}) / 2 x dt / dx must be about 1 in SI
   units. The median over all such intervals (at least ``MIN_INTERVALS``) must lie in
   [1 / 1.25, 1.25]; otherwise the likely cause is named from the ratio (3.6: speed in km/h; 3.28:
   speed in ft/s with positions in m; 2.24: mph; 0.3048: positions in feet; 10: time in 0.1-s
   frames; 1000: time in ms or positions in km; 1/60: time in minutes).
2. **Magnitudes** (``check_units``): |speed_mps| <= 90 m/s (324 km/h), length_m <= 30 m. A
   larger |accel_mps2| than 30 m/s^2 is only noted (simulators record -v/dt for a stop inside
   a step).
3. **No overlapping vehicles** (``allow_overlap``; when allowed, the count is noted): at every
   time a vehicle and its leader are both recorded (same ``run_id``), the gap
   x_leader - x - length_leader (on a ring taken modulo the ring length) must be
   >= -``OVERLAP_TOL_M`` (1 cm). The leader is ``leader_id`` when the table has any; otherwise the
   nearest vehicle ahead in the same run and lane at that time, or the next one around the ring.
4. **No wrapped positions without a ring length** (``allow_jumps``): without ``ring_length_m`` a
   vehicle's position may not jump back by more than 20 m + 2 |v| dt between samples (it does
   when positions were taken modulo a ring length).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = [
    "MAX_LENGTH_M",
    "MAX_SPEED_MPS",
    "MIN_INTERVALS",
    "OVERLAP_TOL_M",
    "UNIT_RATIOS",
    "check_plausibility",
    "id_keys",
]

MAX_SPEED_MPS = 90.0
MAX_LENGTH_M = 30.0
MAX_ACCEL_NOTE_MPS2 = 30.0
OVERLAP_TOL_M = 0.01
MIN_INTERVALS = 10
RATIO_TOL = 1.25
JUMP_M = 20.0
UNIT_RATIOS = (
    (3.6, "speed_mps looks like km/h: divide it by 3.6"),
    (1 / 0.3048, "speed_mps looks like ft/s while position_m is in metres: multiply speed_mps by 0.3048"),
    (1 / 0.44704, "speed_mps looks like mph: multiply it by 0.44704"),
    (
        0.3048,
        "position_m looks like feet: multiply position_m (and length_m) by 0.3048, or import the file with "
        "`gsom-env import-pairs --units ft` / `gsom-env import-ngsim`",
    ),
    (
        0.3048 / 0.44704,
        "speed_mps looks like mph with position_m in feet: multiply speed_mps by 0.44704 and position_m by 0.3048",
    ),
    (10.0, "time_s looks like 0.1-s frames (NGSIM Frame_ID): multiply it by 0.1"),
    (1000.0, "time_s looks like milliseconds (divide it by 1000), or position_m like km (multiply it by 1000)"),
    (1 / 60.0, "time_s looks like minutes: multiply it by 60"),
)


def _row(df: pd.DataFrame, pos: int) -> str:
    from .trajectory import _fmt

    src = df["_row"].iloc[pos] if "_row" in df else pos
    return f"row {int(src)} (vehicle_id={_fmt(df['vehicle_id'].iloc[pos])}, time_s={_fmt(df['time_s'].iloc[pos])})"


def _guess(ratio: float) -> str:
    if not ratio > 0:
        return (
            "speed_mps is zero or of the opposite sign while position_m changes: give the measured speeds (m/s, "
            "positive in the direction positions increase)"
        )
    best = min(UNIT_RATIOS, key=lambda c: abs(np.log(ratio / c[0])))
    if abs(np.log(ratio / best[0])) < np.log(1.1):
        return best[1]
    return "convert speed_mps to m/s, position_m to m and time_s to s"


def _intervals(df: pd.DataFrame, ring_length_m):
    """Consecutive-sample differences within each vehicle (and run)."""
    same = df["vehicle_id"].to_numpy()[1:] == df["vehicle_id"].to_numpy()[:-1]
    if "run_id" in df:
        same &= df["run_id"].to_numpy()[1:] == df["run_id"].to_numpy()[:-1]
    x = df["position_m"].to_numpy()
    t = df["time_s"].to_numpy()
    v = df["speed_mps"].to_numpy()
    dx = np.diff(x)
    if ring_length_m is not None:  # wrapped or not, the step is the short way round
        L = float(ring_length_m)
        dx = np.mod(dx + 0.5 * L, L) - 0.5 * L
    return same, dx, np.diff(t), 0.5 * (v[1:] + v[:-1])


def _check_units(df: pd.DataFrame, same, dx, dt, vm, TrajectoryError, report) -> None:
    pos_dt = dt[same & (dt > 0)]
    if pos_dt.size == 0:
        return
    med_dt = float(np.median(pos_dt))
    use = same & (dt > 0) & (dt <= 3 * med_dt) & (np.abs(dx) >= 1.0 * dt)
    if use.sum() < MIN_INTERVALS:
        report.notes.append(f"speed/position consistency not checked: only {int(use.sum())} moving intervals")
        return
    with np.errstate(divide="ignore", invalid="ignore"):
        r = vm[use] * dt[use] / dx[use]
    ratio = float(np.median(r))
    if 1 / RATIO_TOL <= ratio <= RATIO_TOL:
        return
    worst = int(np.flatnonzero(use)[np.argsort(r)[r.size // 2]])  # an interval at the median ratio
    raise TrajectoryError(
        f"speed_mps does not agree with the time derivative of position_m: the median of speed x dt / (position "
        f"change) is {ratio:.3g} over {int(use.sum())} moving intervals (1.0 for SI data; e.g. {_row(df, worst + 1)}). "
        f"{_guess(ratio)}; pass check_units=False (--no-check-units) if the columns are right"
    )


def _check_magnitudes(df: pd.DataFrame, TrajectoryError, report) -> None:
    v = np.abs(df["speed_mps"].to_numpy())
    if v.size and v.max() > MAX_SPEED_MPS:
        pos = int(np.argmax(v))
        raise TrajectoryError(
            f"{_row(df, pos)}: speed_mps = {df['speed_mps'].iloc[pos]:.4g} m/s is faster than any road vehicle "
            f"(> {MAX_SPEED_MPS:.0f} m/s = {3.6 * MAX_SPEED_MPS:.0f} km/h); convert it to m/s (km/h: divide by 3.6, "
            "ft/s: multiply by 0.3048), or pass check_units=False (--no-check-units)"
        )
    if "length_m" in df:
        ln = df["length_m"].to_numpy()
        if ln.size and np.nanmax(ln) > MAX_LENGTH_M:
            pos = int(np.nanargmax(ln))
            raise TrajectoryError(
                f"{_row(df, pos)}: length_m = {ln[pos]:.4g} m is longer than any road vehicle "
                f"(> {MAX_LENGTH_M:.0f} m); "
                "convert it to metres (feet: multiply by 0.3048), or pass check_units=False (--no-check-units)"
            )
    if "accel_mps2" in df:
        a = np.abs(df["accel_mps2"].to_numpy())
        n_big = int(np.sum(a > MAX_ACCEL_NOTE_MPS2))
        if n_big:
            report.notes.append(f"{n_big} samples with |accel_mps2| > {MAX_ACCEL_NOTE_MPS2:.0f} m/s^2")


def _check_jumps(df: pd.DataFrame, same, dx, dt, vm, TrajectoryError) -> None:
    jump = same & (dx < -(JUMP_M + 2 * np.abs(vm) * np.abs(dt)))
    if not jump.any():
        return
    i = int(np.flatnonzero(jump)[0])
    n_veh = df["vehicle_id"].to_numpy()[1:][jump]
    raise TrajectoryError(
        f"{_row(df, i + 1)}: position_m jumps back by {-dx[i]:.1f} m since the previous sample while speed_mps is "
        f"{vm[i]:.3g} m/s ({int(jump.sum())} such jumps in {len(set(n_veh.tolist()))} vehicles): positions look "
        "wrapped "
        f"around a ring of about {-dx[i] + vm[i] * dt[i]:.0f} m; give the ring length (ring_length_m=, "
        "--ring-length-m), or unwrap the positions; pass allow_jumps=True (--allow-jumps) if the jumps are real"
    )


def id_keys(s: pd.Series) -> np.ndarray:
    """Vehicle ids as strings that match across columns: ``3``, ``3.0`` and ``"3"`` all give ``"3"``
    (a leader_id column with missing values is read as float)."""
    num = pd.to_numeric(s, errors="coerce")
    if num.notna().sum() == s.notna().sum() and s.notna().any():
        vals = num.to_numpy(dtype=np.float64)
        finite = np.isfinite(vals)
        if np.all(vals[finite] == np.round(vals[finite])):
            out = np.array([str(int(v)) if f else "" for v, f in zip(vals, finite)], dtype=object)
            return out
    return s.astype(str).to_numpy()


def _leader_rows(df: pd.DataFrame, ring_length_m) -> tuple[np.ndarray, np.ndarray, str]:
    """(follower positions, leader positions) into df for every sample that has a recorded leader."""
    idx = np.arange(len(df))
    tkey = np.round(df["time_s"].to_numpy(), 6)
    run = df["run_id"].astype(str).to_numpy() if "run_id" in df else np.zeros(len(df), dtype=object)
    if "leader_id" in df and df["leader_id"].notna().any():
        lid = df["leader_id"]
        has = lid.notna().to_numpy()
        f = pd.DataFrame({"i": idx[has], "key": id_keys(lid)[has], "t": tkey[has], "run": run[has]})
        lead = pd.DataFrame({"j": idx, "key": id_keys(df["vehicle_id"]), "t": tkey, "run": run})
        m = f.merge(lead, on=["key", "t", "run"], how="inner")
        return m["i"].to_numpy(), m["j"].to_numpy(), "leader_id"
    groups = [run, tkey]
    how = "nearest vehicle ahead at the same time"
    if "lane_id" in df and ring_length_m is None:
        groups.insert(1, df["lane_id"].astype(str).to_numpy())
        how = "nearest vehicle ahead in the same lane at the same time"
    x = df["position_m"].to_numpy()
    pos = np.mod(x, ring_length_m) if ring_length_m is not None else x
    order = np.lexsort([pos] + groups[::-1])
    g_sorted = [np.asarray(g)[order] for g in groups]
    same = np.ones(len(df) - 1, dtype=bool) if len(df) > 1 else np.zeros(0, dtype=bool)
    for g in g_sorted:
        same &= g[1:] == g[:-1]
    fol, lea = order[:-1][same], order[1:][same]
    if ring_length_m is not None:  # the last vehicle of each group follows the first around the ring
        first = np.concatenate([[True], ~same])
        last = np.concatenate([~same, [True]])
        starts, ends = order[first], order[last]
        multi = starts != ends
        fol = np.concatenate([fol, ends[multi]])
        lea = np.concatenate([lea, starts[multi]])
        how = "next vehicle around the ring at the same time"
    return fol, lea, how


def _check_overlap(df: pd.DataFrame, ring_length_m, TrajectoryError, allow: bool, report) -> None:
    fol, lea, how = _leader_rows(df, ring_length_m)
    if fol.size == 0:
        return
    x = df["position_m"].to_numpy()
    ln = df["length_m"].to_numpy() if "length_m" in df else np.full(len(df), 5.0)
    dxl = x[lea] - x[fol]
    if ring_length_m is not None:
        dxl = np.mod(dxl, float(ring_length_m))
    gap = dxl - ln[lea]
    bad = gap < -OVERLAP_TOL_M
    if not bad.any():
        return
    if allow:
        report.notes.append(f"{int(bad.sum())} samples overlap their leader (min gap {gap.min():.2f} m; allowed)")
        return
    k = int(np.flatnonzero(bad)[np.argmin(gap[bad])])
    i, j = int(fol[k]), int(lea[k])
    n_f = len(set(df["vehicle_id"].to_numpy()[fol[bad]].tolist()))
    from .trajectory import _fmt

    raise TrajectoryError(
        f"{_row(df, i)}: vehicle {_fmt(df['vehicle_id'].iloc[i])} overlaps its leader {_fmt(df['vehicle_id'].iloc[j])} "
        f"(leader from {how}): gap = x_leader - x - length_leader = {gap[k]:.2f} m ({int(bad.sum())} overlapping "
        f"samples, {n_f} vehicles). Check that position_m is the front bumper in the driving direction and length_m "
        "the vehicle length (0 for net-gap data), add lane_id or leader_id if the vehicles are in different lanes, "
        "add run_id if they are from different runs, or pass allow_overlap=True (--allow-overlap) to keep them"
    )


def check_plausibility(
    df: pd.DataFrame, *, ring_length_m, check_units: bool, allow_overlap: bool, allow_jumps: bool, report, error
) -> None:
    """Run the checks of the module doc on ``df`` (validated, sorted by vehicle and time)."""
    same, dx, dt, vm = _intervals(df, ring_length_m)
    if check_units:  # the ratio first: it names the unit, where a magnitude only says "too fast"
        _check_units(df, same, dx, dt, vm, error, report)
        _check_magnitudes(df, error, report)
    if ring_length_m is None and not allow_jumps:
        _check_jumps(df, same, dx, dt, vm, error)
    _check_overlap(df, ring_length_m, error, allow_overlap, report)
