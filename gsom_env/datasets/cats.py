"""CATS Lab ACC field data (Tampa): 5-vehicle HV/AV platoons, GPS lon/lat and speed at 10 Hz.

Workbooks ``test1118/test{1..5}.xlsx`` and ``test1124/test{1..10}.xlsx``, sheets ``veh 1`` ..
``veh 5`` (head to tail), no header: index, GPS time ``WWWW:SSSSSS.s``, longitude, latitude,
speed (m/s). veh1 HV, veh2 AV, veh3 AV, veh4 HV, veh5 HV (the tests' descriptions).

Cleaning, in order (counts reported per reason):

1. time = GPS seconds of week (the week number is dropped, as the data's Q&A advises);
2. outlier time stamps: a sample more than ``outlier_s`` (30 s) away from the rolling median
   time of its 51 neighbours is dropped (some sheets hold samples about a day, or ~1200 s, off);
3. rows then out of order or duplicated are dropped by the table validation.

Distance along the road: lon/lat -> local east/north metres (equirectangular projection about
the test's mean latitude), then each sample is projected onto the head vehicle's path
(polyline in time order, arc length from its first sample). Candidates are the path vertices
within ``match_radius_m`` of the sample that the head passed at most 180 s before (and not more
than 5 s after) the sample's time, so a route that comes back along itself (U-turns) is not
confused; the nearest candidate is taken and the sample projected onto its two path segments. Lengths are a nominal 5 m; GPS antennas sit near the car's
middle, so gaps carry an offset of about a car length of uncertainty.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..micro.trajectory import validate_trajectory
from .base import LoadedData, default_data_dir, require

__all__ = ["load_cats", "CATS_TESTS", "VEHICLE_TYPES"]

FOLDER = "cats_acc_tampa"
CATS_TESTS = [f"test1118/test{i}" for i in range(1, 6)] + [f"test1124/test{i}" for i in range(1, 11)]
VEHICLE_TYPES = {1: "HV", 2: "AV", 3: "AV", 4: "HV", 5: "HV"}
EARTH_RADIUS_M = 6_371_000.0


def _to_local_m(lon, lat, lat0):
    x = np.radians(lon) * EARTH_RADIUS_M * np.cos(np.radians(lat0))
    y = np.radians(lat) * EARTH_RADIUS_M
    return x, y


def _drop_outlier_times(t: np.ndarray, outlier_s: float) -> np.ndarray:
    med = pd.Series(t).rolling(51, center=True, min_periods=1).median().to_numpy()
    return np.abs(t - med) <= outlier_s


def _project_on_path(px, py, pt, path_x, path_y, path_t, path_s, match_radius_m, max_lag_s=180.0, max_lead_s=5.0):
    from scipy.spatial import cKDTree

    tree = cKDTree(np.column_stack([path_x, path_y]))
    k = min(32, path_x.size)
    dist, idx = tree.query(np.column_stack([px, py]), k=k)
    dist = dist.reshape(len(px), -1)
    idx = idx.reshape(len(px), -1)
    idx = np.minimum(idx, path_x.size - 1)
    lag = pt[:, None] - path_t[idx]  # how long ago the head passed that vertex
    valid = (dist <= match_radius_m) & (lag >= -max_lead_s) & (lag <= max_lag_s)
    d_valid = np.where(valid, dist, np.inf)
    best = idx[np.arange(len(px)), np.argmin(d_valid, axis=1)]
    ok = np.isfinite(d_valid.min(axis=1))
    s = np.full(len(px), np.nan)
    best_d = np.full(len(px), np.inf)
    for shift in (-1, 0):  # the segments before and after the matched vertex
        a = np.clip(best + shift, 0, path_x.size - 2)
        ax, ay, bx, by = path_x[a], path_y[a], path_x[a + 1], path_y[a + 1]
        seg = np.hypot(bx - ax, by - ay)
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.clip(((px - ax) * (bx - ax) + (py - ay) * (by - ay)) / np.where(seg > 0, seg**2, 1.0), 0, 1)
        d = np.hypot(ax + u * (bx - ax) - px, ay + u * (by - ay) - py)
        better = d < best_d
        s = np.where(better, path_s[a] + u * seg, s)
        best_d = np.where(better, d, best_d)
    return np.where(ok, s, np.nan)


def load_cats(data_dir: Path | None = None, tests: list[str] | None = None, *, outlier_s: float = 30.0,
              match_radius_m: float = 15.0) -> LoadedData:
    """Load platoon tests (default: all 15) into one table; vehicle ids ``"{test}/veh{k}"``."""
    folder = require(Path(data_dir or default_data_dir()) / FOLDER, "CATS ACC data")
    out = LoadedData("cats", pd.DataFrame())
    frames = []
    for test in tests or CATS_TESTS:
        sheets = pd.read_excel(folder / f"{test}.xlsx", sheet_name=None, header=None)
        veh = {}
        for k in range(1, 6):
            sh = sheets.get(f"veh {k}")
            if sh is None or len(sh) == 0:
                out.notes.append(f"{test} veh {k}: empty sheet")
                continue
            t = pd.to_numeric(sh[1].astype(str).str.split(":").str[-1], errors="coerce").to_numpy()
            lon, lat, v = (pd.to_numeric(sh[c], errors="coerce").to_numpy() for c in (2, 3, 4))
            finite = np.isfinite(t) & np.isfinite(lon) & np.isfinite(lat) & np.isfinite(v)
            out.dropped["non-numeric GPS row"] = out.dropped.get("non-numeric GPS row", 0) + int((~finite).sum())
            t, lon, lat, v = t[finite], lon[finite], lat[finite], v[finite]
            keep = _drop_outlier_times(t, outlier_s)
            out.dropped["outlier time stamp"] = out.dropped.get("outlier time stamp", 0) + int((~keep).sum())
            veh[k] = (np.round(t[keep], 3), lon[keep], lat[keep], v[keep])
        if 1 not in veh:
            out.notes.append(f"{test}: no head vehicle, test skipped")
            continue
        lat0 = float(np.mean(veh[1][2]))
        order = np.argsort(veh[1][0], kind="stable")
        hx, hy = _to_local_m(veh[1][1][order], veh[1][2][order], lat0)
        ht = veh[1][0][order]
        hs = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(hx), np.diff(hy)))])
        for k, (t, lon, lat, v) in veh.items():
            x, y = _to_local_m(lon, lat, lat0)
            s = hs[np.argsort(order)] if k == 1 else _project_on_path(x, y, t, hx, hy, ht, hs, match_radius_m)
            ok = np.isfinite(s)
            out.dropped["off the head vehicle's path"] = out.dropped.get("off the head vehicle's path", 0) + int(
                (~ok).sum())
            frames.append(pd.DataFrame({
                "vehicle_id": f"{test}/veh{k}", "time_s": t[ok], "position_m": s[ok], "speed_mps": v[ok],
                "length_m": 5.0, "leader_id": f"{test}/veh{k - 1}" if k > 1 else None,
                "vehicle_type": VEHICLE_TYPES[k],
            }))
    df, report = validate_trajectory(pd.concat(frames, ignore_index=True), drop_bad=True)
    out.table = df
    out.absorb(report)
    out.notes.append("positions are arc lengths along the head vehicle's GPS path; lengths nominal 5 m")
    return out
