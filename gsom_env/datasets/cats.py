"""CATS Lab ACC field data (Tampa): GPS lon/lat and speed of 5-car HV/AV platoons at 10 Hz
(:func:`load_cats`) and of 2-car ACC runs at 1 Hz (:func:`load_cats_1hz`).

Folder ``cats_acc_tampa`` of the data registry (``gsom-env data fetch cats_acc_tampa``).
Platoons: workbooks ``test1118/test{1..5}.xlsx`` and ``test1124/test{1..10}.xlsx``, sheets
``veh 1`` .. ``veh 5`` (head to tail), no header: index, GPS time ``WWWW:SSSSSS.s``, longitude,
latitude, speed (m/s). veh1 HV, veh2 AV, veh3 AV, veh4 HV, veh5 HV (the tests' descriptions).
1 Hz runs: ``test0501/Leading vehicle.xlsx`` and ``Following vehicle.xlsx``, one sheet per run
group, header ``Index, GPS time, Lat, Lon, SoG`` (latitude first).

Cleaning, in order (counts reported per reason):

1. time = GPS seconds of week (the week number is dropped, as the data's Q&A advises);
2. outlier time stamps: a sample more than ``outlier_s`` (30 s) away from the rolling median
   time of its 51 neighbours is dropped (some sheets hold samples about a day, or ~1200 s, off);
3. parked periods: samples before a vehicle's first and after its last sample at >= 0.5 m/s
   (the cars wait in a parking lot, not in a lane, so their GPS positions are not on the road);
4. samples farther than ``match_radius_m`` (5 m) from the head's path (off the road, or on a
   leg of the route the head drove at another time);
5. rows then out of order or duplicated are dropped by the table validation.

Distance along the road: lon/lat -> local east/north metres (equirectangular projection about
the test's mean latitude), then each sample is projected onto the head vehicle's path: its
samples in time order, decimated to vertices at least 1 m apart (a parked head's GPS jitter adds
no length), segments split to at most 2.5 m (1 Hz data), and extended by 300 m straight lines
before its start and after its end (a car queued behind the head's first position is measured
along the road, not piled onto the path's end point). Candidates are the path vertices within
``match_radius_m`` that the head passed at most 180 s before (and not more than 5 s after) the
sample's time, and of those only the head's most recent pass (vertices passed within 30 s of it),
so a route that comes back along itself (U-turns, crossings) is not confused; the nearest
candidate is taken and the sample projected onto its two path segments. Lengths are a nominal
5 m; GPS antennas sit near the car's middle, so gaps carry an offset of about a car length of
uncertainty (overlaps are allowed and counted).
``run_id`` is the test (platoons) or the run group (1 Hz).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..micro.trajectory import validate_trajectory
from .base import LoadedData, dataset_folder, find_file

__all__ = ["load_cats", "load_cats_1hz", "CATS_TESTS", "VEHICLE_TYPES"]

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


def _head_path(hx, hy, ht, vertex_spacing_m=1.0, extension_m=300.0, max_segment_m=2.5):
    """The head's path as a polyline: its samples in time order, decimated so consecutive vertices
    are at least ``vertex_spacing_m`` apart (GPS jitter of a parked head adds no length), with
    segments longer than ``max_segment_m`` split (times interpolated) so a sample's nearest vertex
    is about as near as the path itself at any sampling rate; extended
    by straight lines of ``extension_m`` before its first and after its last vertex (along its
    heading over the first / last 20 m), so a follower queued behind the head's start, or still
    driving after the head's record ends, is measured along the road instead of piled up on the
    path's end point. Returns (x, y, t, s, extension) per vertex; extension vertices have no time."""
    keep = [0]
    for i in range(1, hx.size):
        if np.hypot(hx[i] - hx[keep[-1]], hy[i] - hy[keep[-1]]) >= vertex_spacing_m:
            keep.append(i)
    x, y, t = hx[keep], hy[keep], ht[keep]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    if x.size < 2:
        raise ValueError("CATS head vehicle never moves: no path to measure positions along")
    seg = np.diff(s)  # split segments longer than max_segment_m (1 Hz data: ~25 m apart)
    parts = np.maximum(1, np.ceil(seg / max_segment_m).astype(int))
    dense = np.concatenate([s[i] + seg[i] * np.arange(parts[i]) / parts[i] for i in range(seg.size)] + [s[-1:]])
    x, y, t, s = np.interp(dense, s, x), np.interp(dense, s, y), np.interp(dense, s, t), dense

    def heading(i0, i1):
        d = np.array([x[i1] - x[i0], y[i1] - y[i0]])
        return d / np.hypot(*d)

    k0 = min(int(np.searchsorted(s, 20.0)), x.size - 1)
    k1 = max(int(np.searchsorted(s, s[-1] - 20.0)) - 1, 0)
    steps = np.arange(1, int(extension_m / vertex_spacing_m) + 1) * vertex_spacing_m
    d0, d1 = heading(0, k0), heading(k1, x.size - 1)
    bx, by = x[0] - steps[::-1] * d0[0], y[0] - steps[::-1] * d0[1]
    ex, ey = x[-1] + steps * d1[0], y[-1] + steps * d1[1]
    ext = np.concatenate([np.ones(steps.size, bool), np.zeros(x.size, bool), np.ones(steps.size, bool)])
    return (
        np.concatenate([bx, x, ex]),
        np.concatenate([by, y, ey]),
        np.concatenate([np.full(steps.size, np.nan), t, np.full(steps.size, np.nan)]),
        np.concatenate([-steps[::-1], s, s[-1] + steps]),
        ext,
    )


def _project_on_path(
    px,
    py,
    pt,
    path_x,
    path_y,
    path_t,
    path_s,
    match_radius_m,
    max_lag_s=180.0,
    max_lead_s=5.0,
    extension=None,
    same_pass_s=30.0,
):
    from scipy.spatial import cKDTree

    tree = cKDTree(np.column_stack([path_x, path_y]))
    k = min(32, path_x.size)
    dist, idx = tree.query(np.column_stack([px, py]), k=k)
    dist = dist.reshape(len(px), -1)
    idx = idx.reshape(len(px), -1)
    idx = np.minimum(idx, path_x.size - 1)
    with np.errstate(invalid="ignore"):
        lag = pt[:, None] - path_t[idx]  # how long ago the head passed that vertex
        timely = (lag >= -max_lead_s) & (lag <= max_lag_s)
    if extension is not None:
        timely |= extension[idx]
    valid = (dist <= match_radius_m) & timely
    # the head's most recent pass by the sample (a route crossing itself offers an older pass too)
    lag_v = np.where(valid & np.isfinite(lag), lag, np.inf)
    recent = lag_v.min(axis=1, keepdims=True)
    valid &= ~np.isfinite(lag) | ~np.isfinite(recent) | (lag <= recent + same_pass_s)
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


def _count(out: LoadedData, reason: str, n: int) -> None:
    out.dropped[reason] = out.dropped.get(reason, 0) + int(n)


def _clean_sheet(out: LoadedData, t, lon, lat, v, outlier_s: float, parked_mps: float):
    """Numeric rows, no outlier time stamps, no parked periods before the first / after the last move."""
    finite = np.isfinite(t) & np.isfinite(lon) & np.isfinite(lat) & np.isfinite(v)
    _count(out, "non-numeric GPS row", (~finite).sum())
    t, lon, lat, v = t[finite], lon[finite], lat[finite], v[finite]
    keep = _drop_outlier_times(t, outlier_s)
    _count(out, "outlier time stamp", (~keep).sum())
    t, lon, lat, v = t[keep], lon[keep], lat[keep], v[keep]
    order = np.argsort(t, kind="stable")
    moving = np.flatnonzero(v[order] >= parked_mps)
    parked = np.ones(t.size, bool)
    if moving.size:
        parked[order[moving[0] : moving[-1] + 1]] = False
    _count(out, "parked before the first / after the last move", parked.sum())
    return np.round(t[~parked], 3), lon[~parked], lat[~parked], v[~parked]


def _gps_seconds(col: pd.Series) -> np.ndarray:
    """GPS time ``WWWW:SSSSSS.s`` -> seconds of the week (the week number is dropped, per the Q&A)."""
    return pd.to_numeric(col.astype(str).str.split(":").str[-1], errors="coerce").to_numpy()


def _platoon(out: LoadedData, run: str, veh: dict, names: dict, types: dict, match_radius_m: float) -> list:
    """Frames of one platoon ``veh`` (key 1 = head, k follows k - 1) with positions along the head's path."""
    if 1 not in veh or veh[1][0].size < 2:
        out.notes.append(f"{run}: no head vehicle, skipped")
        return []
    lat0 = float(np.mean(veh[1][2]))
    order = np.argsort(veh[1][0], kind="stable")
    hx, hy = _to_local_m(veh[1][1][order], veh[1][2][order], lat0)
    px_, py_, pt_, ps_, ext = _head_path(hx, hy, veh[1][0][order])
    frames = []
    for k, (t, lon, lat, v) in veh.items():
        x, y = _to_local_m(lon, lat, lat0)
        s = _project_on_path(x, y, t, px_, py_, pt_, ps_, match_radius_m, extension=ext)
        ok = np.isfinite(s)
        _count(out, "off the head vehicle's path", (~ok).sum())
        frames.append(
            pd.DataFrame(
                {
                    "vehicle_id": f"{run}/{names[k]}",
                    "time_s": t[ok],
                    "position_m": s[ok],
                    "speed_mps": v[ok],
                    "length_m": 5.0,
                    "leader_id": f"{run}/{names[k - 1]}" if k > 1 else None,
                    "vehicle_type": types.get(k),
                    "run_id": run,
                }
            )
        )
    return frames


def _finish(out: LoadedData, frames: list) -> LoadedData:
    if not frames:
        raise FileNotFoundError("no CATS vehicle could be loaded (every sheet empty or off the road)")
    # allow_overlap: lengths are nominal and GPS antennas sit mid-car, so a gap is uncertain by about a car
    # length; 9 samples of 2 followers of the platoon tests overlap by up to 1.4 m at standstill (noted)
    df, report = validate_trajectory(pd.concat(frames, ignore_index=True), drop_bad=True, allow_overlap=True)
    out.table = df
    out.absorb(report)
    out.notes.append("positions are arc lengths along the head vehicle's GPS path; lengths nominal 5 m")
    return out


def load_cats(
    data_dir: Path | None = None,
    tests: list[str] | None = None,
    *,
    outlier_s: float = 30.0,
    match_radius_m: float = 5.0,
    parked_mps: float = 0.5,
) -> LoadedData:
    """Load platoon tests (default: all 15) into one table; vehicle ids ``"{test}/veh{k}"``,
    ``run_id`` the test."""
    folder = dataset_folder(FOLDER, data_dir)
    out = LoadedData("cats", pd.DataFrame())
    frames = []
    names = {k: f"veh{k}" for k in range(1, 6)}
    for test in tests or CATS_TESTS:
        sheets = pd.read_excel(find_file(folder, f"{test}.xlsx"), sheet_name=None, header=None)
        veh = {}
        for k in range(1, 6):
            sh = sheets.get(f"veh {k}")
            if sh is None or len(sh) == 0:
                out.notes.append(f"{test} veh {k}: empty sheet")
                continue
            lon, lat, v = (pd.to_numeric(sh[c], errors="coerce").to_numpy() for c in (2, 3, 4))
            veh[k] = _clean_sheet(out, _gps_seconds(sh[1]), lon, lat, v, outlier_s, parked_mps)
        frames += _platoon(out, test, veh, names, VEHICLE_TYPES, match_radius_m)
    return _finish(out, frames)


def load_cats_1hz(
    data_dir: Path | None = None, *, outlier_s: float = 30.0, match_radius_m: float = 5.0, parked_mps: float = 0.5
) -> LoadedData:
    """The 2-car ACC runs of ``test0501`` (1 Hz): one run per sheet (``1-8`` .. ``33-40``),
    vehicle ids ``"test0501/{sheet}/leader"`` and ``".../follower"`` (the ACC car, ``AV``; the
    leader's type is not recorded). ``meta["headway_setting"]`` maps each run to its ACC headway
    setting (1 shortest .. 4 longest; ``Experiment plan new.xlsx``)."""
    folder = dataset_folder(FOLDER, data_dir)
    out = LoadedData("cats_1hz", pd.DataFrame())
    lead = pd.read_excel(find_file(folder, "test0501/Leading vehicle.xlsx"), sheet_name=None)
    foll = pd.read_excel(find_file(folder, "test0501/Following vehicle.xlsx"), sheet_name=None)
    frames, headway = [], {}
    for sheet in lead:
        if sheet not in foll:
            out.notes.append(f"test0501 sheet {sheet}: no follower sheet, skipped")
            continue
        veh = {}
        for k, sh in ((1, lead[sheet]), (2, foll[sheet])):
            lat, lon, v = (pd.to_numeric(sh[c], errors="coerce").to_numpy() for c in ("Lat", "Lon", "SoG"))
            veh[k] = _clean_sheet(out, _gps_seconds(sh["GPS time"]), lon, lat, v, outlier_s, parked_mps)
        run = f"test0501/{sheet}"
        first = int(str(sheet).split("-")[0])
        headway[run] = 1 + (first - 1) // 10
        frames += _platoon(out, run, veh, {1: "leader", 2: "follower"}, {2: "AV"}, match_radius_m)
    out = _finish(out, frames)
    out.meta["headway_setting"] = headway
    out.notes.append("1 Hz GPS; the leader's vehicle type is not recorded")
    return out
