"""Leaders and car-following pairs from a trajectory table.

Leader of a sample, in order of preference:

1. the table's ``leader_id`` column when it has any value (then a missing value means the
   vehicle has no observed leader: nothing is guessed);
2. on a ring (``ring_length_m``): the next vehicle around the ring at that time;
3. otherwise the nearest vehicle ahead in the same lane at that time (``lane_id`` if present).

Leaders never cross runs: with a ``run_id`` column, 2. and 3. look only at vehicles of the same
run, and a ``leader_id`` pointing into another run is no leader. How leaders were found is
reported (:func:`leader_inference`, ``PairSet.leader_source``): inferred leaders of a table with
neither ``leader_id`` nor ``run_id`` may belong to another experiment recorded at the same time
stamps, so the report says so.

A car-following *pair* is a maximal run of a follower's samples with one leader, both observed
at the same time stamps, and no sampling interval longer than ``max_gap_factor`` x the
follower's own median interval (so a follower's pairs do not depend on other vehicles in the
table). Runs shorter than ``min_duration_s`` are discarded. On a ring the leader's position is
brought into the follower's frame: ``x_l = x_f + ((x_l - x_f) mod L)``.

Pairs are padded into (M, K) arrays (:class:`PairSet`) so calibration can roll out all of them
in one batched kernel; ``n`` holds each pair's true length.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ..micro.plausibility import id_keys

__all__ = ["assign_leaders", "PairSet", "extract_pairs", "pair_status", "leader_inference"]


def leader_inference(df: pd.DataFrame, ring_length_m: float | None = None) -> str:
    """How :func:`assign_leaders` finds leaders in ``df``: ``"leader_id"`` (from the table) or
    the rule used to infer them."""
    L = ring_length_m if ring_length_m is not None else df.attrs.get("ring_length_m")
    if "leader_id" in df and df["leader_id"].notna().any():
        return "leader_id"
    scope = " of the same run" if "run_id" in df else ""
    if L is not None:
        return f"inferred: next vehicle{scope} around the ring at the same time"
    if "lane_id" in df:
        return f"inferred: nearest vehicle{scope} ahead in the same lane at the same time"
    return f"inferred: nearest vehicle{scope} ahead at the same time (no lane_id)"


def assign_leaders(df: pd.DataFrame, ring_length_m: float | None = None) -> pd.DataFrame:
    """Return a copy with ``leader_id`` filled for every sample that has a leader."""
    df = df.copy()
    L = ring_length_m if ring_length_m is not None else df.attrs.get("ring_length_m")
    if "leader_id" in df and df["leader_id"].notna().any():
        return df  # the table says who leads; a missing value means no (observed) leader
    tkey = df["time_s"].round(6)
    group = [tkey] if "lane_id" not in df or L is not None else [df["lane_id"], tkey]
    if "run_id" in df:
        group = [df["run_id"]] + group
    pos = np.mod(df["position_m"].to_numpy(), L) if L is not None else df["position_m"].to_numpy()
    work = pd.DataFrame({"vehicle_id": df["vehicle_id"].to_numpy(), "pos": pos}, index=df.index)
    for i, g in enumerate(group):
        work[f"g{i}"] = np.asarray(g)
    keys = [f"g{i}" for i in range(len(group))]
    work = work.sort_values(keys + ["pos"], kind="stable")
    nxt = work.groupby(keys, sort=False)["vehicle_id"].shift(-1)
    if L is not None:  # the last vehicle of each time follows the first around the ring
        first = work.groupby(keys, sort=False)["vehicle_id"].transform("first")
        size = work.groupby(keys, sort=False)["vehicle_id"].transform("size")
        nxt = nxt.where(nxt.notna(), first.where(size > 1))
    df["leader_id"] = nxt.reindex(df.index)
    return df


@dataclass(frozen=True)
class PairSet:
    """M car-following pairs padded to K samples. Arrays (M, K) unless noted; entries past
    ``n[m]`` are padding (copies of the last valid sample)."""

    follower_id: np.ndarray  # (M,)
    leader_id: np.ndarray  # (M,)
    vehicle_type: np.ndarray  # (M,) "HV" / "AV" / ""
    n: np.ndarray  # (M,) valid samples per pair
    dt_s: np.ndarray  # (M,) sampling interval
    leader_length_m: np.ndarray  # (M,)
    time_s: np.ndarray
    follower_x_m: np.ndarray
    follower_v_mps: np.ndarray
    leader_x_m: np.ndarray
    leader_v_mps: np.ndarray
    status: dict = field(default_factory=dict)  # follower_id -> reason for vehicles without a pair
    leader_source: str = "leader_id"  # leader_inference() of the table the pairs come from

    def __len__(self) -> int:
        return int(self.n.size)

    @property
    def gap_m(self) -> np.ndarray:
        return self.leader_x_m - self.follower_x_m - self.leader_length_m[:, None]

    @property
    def mask(self) -> np.ndarray:
        return np.arange(self.time_s.shape[1])[None, :] < self.n[:, None]

    def select(self, index) -> PairSet:
        idx = np.asarray(index)
        arrays = {
            f: getattr(self, f)[idx]
            for f in (
                "follower_id",
                "leader_id",
                "vehicle_type",
                "n",
                "dt_s",
                "leader_length_m",
                "time_s",
                "follower_x_m",
                "follower_v_mps",
                "leader_x_m",
                "leader_v_mps",
            )
        }
        k = int(arrays["n"].max()) if arrays["n"].size else 1
        for f in ("time_s", "follower_x_m", "follower_v_mps", "leader_x_m", "leader_v_mps"):
            arrays[f] = np.ascontiguousarray(arrays[f][:, :k])
        return PairSet(**arrays, status=dict(self.status), leader_source=self.leader_source)


def _runs(follower_codes, leader_codes, t, max_gap_factor, fill_gaps_s=0.0):
    """Start/stop indices of runs with one follower, one leader and no long sampling gap, and the
    median sampling interval of each row's follower (its own, over all its leaders)."""
    if t.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0)
    dt = np.diff(t)
    same_f = follower_codes[1:] == follower_codes[:-1]
    same = same_f & (leader_codes[1:] == leader_codes[:-1])
    use = same_f & (dt > 0)
    med_f = pd.Series(dt[use]).groupby(follower_codes[1:][use]).median()
    med = med_f.reindex(follower_codes).to_numpy(dtype=np.float64) if t.size else np.zeros(0)
    med = np.where(np.isfinite(med), med, np.inf)
    brk = ~same | (dt <= 0) | (dt > np.maximum(max_gap_factor * med[1:], fill_gaps_s))
    starts = np.concatenate([[0], np.flatnonzero(brk) + 1])
    stops = np.concatenate([np.flatnonzero(brk) + 1, [t.size]])
    return starts, stops, med


def extract_pairs(
    df: pd.DataFrame,
    *,
    min_duration_s: float = 20.0,
    max_gap_factor: float = 1.5,
    ring_length_m: float | None = None,
    resample_dt_s: float | None = None,
    longest_per_follower: bool = True,
    fill_gaps_s: float = 0.0,
) -> PairSet:
    """Car-following pairs of a (validated) trajectory table.

    ``resample_dt_s`` keeps every n-th sample (n = resample_dt_s / median dt) inside each pair.
    ``longest_per_follower`` keeps one pair per follower (its longest), which is what the
    per-vehicle calibration uses. ``fill_gaps_s`` > 0 lets a pair run across recording gaps up
    to that long; the pair is then linearly interpolated onto a uniform grid at the median
    interval (the rollout of the calibration needs uniform sampling). Vehicles without a usable
    pair get a reason in ``status`` (``no_leader``, ``too_short``, ``nan_samples``).
    """
    L = ring_length_m if ring_length_m is not None else df.attrs.get("ring_length_m")
    source = leader_inference(df, L)
    df = assign_leaders(df, L)
    if "length_m" not in df:
        df["length_m"] = 5.0
    status: dict = {}
    cols = ["vehicle_id", "time_s", "position_m", "speed_mps", "length_m"]
    runcol = ["run_id"] if "run_id" in df else []
    f = df[cols + ["leader_id"] + (["vehicle_type"] if "vehicle_type" in df else []) + runcol].copy()
    f["tkey"] = f["time_s"].round(6)
    has_leader = f["leader_id"].notna()
    for vid in set(f["vehicle_id"]) - set(f.loc[has_leader, "vehicle_id"]):
        status[vid] = "no_leader"
    lead = df[["vehicle_id", "time_s", "position_m", "speed_mps", "length_m"] + runcol].copy()
    lead["tkey"] = lead["time_s"].round(6)
    lead["lkey"] = id_keys(lead["vehicle_id"])
    lead = lead.rename(
        columns={"vehicle_id": "leader_vid", "position_m": "x_l", "speed_mps": "v_l", "length_m": "l_l"}
    ).drop(columns="time_s")
    f = f[has_leader].copy()
    f["lkey"] = id_keys(f["leader_id"]) if len(f) else np.zeros(0, dtype=object)
    j = f.merge(lead, on=["lkey", "tkey"] + runcol, how="inner", sort=False)
    j["leader_id"] = j["leader_vid"]
    for vid in set(f["vehicle_id"]) - set(j["vehicle_id"]) - set(status):
        status[vid] = "no_leader"
    j = j.sort_values(["vehicle_id", "time_s"], kind="stable").reset_index(drop=True)
    if L is not None:
        j["x_l"] = j["position_m"] + np.mod(j["x_l"] - j["position_m"], L)
    fcode, _ = pd.factorize(j["vehicle_id"])
    lcode, _ = pd.factorize(j["leader_id"])
    t = j["time_s"].to_numpy()
    starts, stops, med_dt = _runs(fcode, lcode, t, max_gap_factor, fill_gaps_s)
    keep = []
    for a, b in zip(starts, stops):
        if t[b - 1] - t[a] >= min_duration_s:
            keep.append((a, b))
    runs_by_vehicle: dict = {}
    for a, b in keep:
        vid = j["vehicle_id"].iat[a]
        runs_by_vehicle.setdefault(vid, []).append((a, b))
    for vid in set(j["vehicle_id"]) - set(runs_by_vehicle) - set(status):
        status[vid] = "too_short"
    chosen = []
    for runs in runs_by_vehicle.values():
        runs = sorted(runs, key=lambda r: t[r[1] - 1] - t[r[0]], reverse=True)
        chosen.extend(runs[:1] if longest_per_follower else runs)
    chosen.sort()
    arrays: dict[str, list[np.ndarray]] = {
        k: [] for k in ("time_s", "follower_x_m", "follower_v_mps", "leader_x_m", "leader_v_mps")
    }
    meta: dict[str, list[Any]] = {
        k: [] for k in ("follower_id", "leader_id", "vehicle_type", "n", "dt_s", "leader_length_m")
    }
    src = {
        "time_s": t,
        "follower_x_m": j["position_m"].to_numpy(),
        "follower_v_mps": j["speed_mps"].to_numpy(),
        "leader_x_m": j["x_l"].to_numpy(),
        "leader_v_mps": j["v_l"].to_numpy(),
    }
    good = []
    for a, b in chosen:
        vals = {k: v[a:b] for k, v in src.items()}
        dt_f = float(med_dt[a])
        if fill_gaps_s > 0:  # uniform grid over the run, interpolating across short gaps
            grid = vals["time_s"][0] + dt_f * np.arange(
                int(np.floor((vals["time_s"][-1] - vals["time_s"][0]) / dt_f + 1e-9)) + 1
            )
            vals = {k: (grid if k == "time_s" else np.interp(grid, vals["time_s"], v)) for k, v in vals.items()}
        stride = 1
        if resample_dt_s is not None and np.isfinite(dt_f) and dt_f > 0:
            stride = max(1, int(round(resample_dt_s / dt_f)))
        vals = {k: v[::stride] for k, v in vals.items()}
        vid = j["vehicle_id"].iat[a]
        if not all(np.all(np.isfinite(v)) for v in vals.values()):
            status[vid] = "nan_samples"
            continue
        good.append(vid)
        for k, v in vals.items():
            arrays[k].append(v)
        meta["follower_id"].append(vid)
        meta["leader_id"].append(j["leader_id"].iat[a])
        meta["vehicle_type"].append(
            str(j["vehicle_type"].iat[a]) if "vehicle_type" in j and pd.notna(j["vehicle_type"].iat[a]) else ""
        )
        meta["n"].append(vals["time_s"].size)
        meta["dt_s"].append(float(np.median(np.diff(vals["time_s"]))))
        meta["leader_length_m"].append(float(j["l_l"].iat[a]))
    m = len(meta["n"])
    n_max = max(meta["n"]) if m else 1
    padded = {}
    for name, lst in arrays.items():
        out = np.empty((m, n_max))
        for i, v in enumerate(lst):
            out[i, : v.size] = v
            out[i, v.size :] = v[-1]
        padded[name] = out
    return PairSet(
        follower_id=np.array(meta["follower_id"], dtype=object),
        leader_id=np.array(meta["leader_id"], dtype=object),
        vehicle_type=np.array(meta["vehicle_type"], dtype=object),
        n=np.array(meta["n"], dtype=np.int64),
        dt_s=np.array(meta["dt_s"]),
        leader_length_m=np.array(meta["leader_length_m"]),
        status=status,
        **padded,
        leader_source=source,
    )


def pair_status(pairs: PairSet, vehicle_ids) -> dict:
    """``ok`` for vehicles with a pair, else the recorded reason (default ``no_leader``)."""
    have = set(pairs.follower_id.tolist())
    return {v: ("ok" if v in have else pairs.status.get(v, "no_leader")) for v in vehicle_ids}
