"""NGSIM I-80 car-following pairs (feet, 10 Hz) as one trajectory table in SI units.

Each pair file gives a follower and its leader over the pair's duration. Vehicle ids become
``"{period}:{ngsim_id}"`` (period e.g. ``0400pm``); the follower's rows carry ``leader_id``.
A vehicle that is a leader in one pair and a follower in another appears twice at overlapping
times: the follower copy (which has the leader) is kept, the duplicate is dropped and counted.
Positions are NGSIM Local_Y (front bumper), ``spacing = x_leader - x_follower - leader_length``.
"""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd

from ..micro.ngsim import FT_TO_M
from ..micro.trajectory import validate_trajectory
from .base import LoadedData, dataset_folder, find_file

__all__ = ["load_ngsim_pairs"]

FOLDER = "ngsim_i80_cf_pairs"


def _period(src: str) -> str:
    m = re.search(r"(\d{4}pm)-\d{4}pm", src)
    return m.group(1) if m else src


def load_ngsim_pairs(
    data_dir: Path | None = None, *, periods: list[str] | None = None, split: str | None = None
) -> LoadedData:
    """``periods`` like ``["0400pm"]`` and ``split`` (``train``/``test``) filter the manifest."""
    folder = dataset_folder(FOLDER, data_dir)
    manifest = pd.read_csv(folder / "manifest.csv")
    manifest["period"] = manifest["src"].map(_period)
    if periods is not None:
        manifest = manifest[manifest["period"].isin(periods)]
    if split is not None:
        manifest = manifest[manifest["split"] == split]
    followers, leaders = [], []
    for row in manifest.itertuples():
        p = pd.read_csv(find_file(folder, row.path))
        fid, lid = f"{row.period}:{int(row.follower)}", f"{row.period}:{int(row.leader)}"
        followers.append(
            pd.DataFrame(
                {
                    "vehicle_id": fid,
                    "time_s": p["t"],
                    "position_m": p["x_follower"] * FT_TO_M,
                    "speed_mps": p["v_follower"] * FT_TO_M,
                    "accel_mps2": p["a_follower"] * FT_TO_M,
                    "lane_id": int(row.lane),
                    "leader_id": lid,
                    "vehicle_type": "HV",
                }
            )
        )
        leaders.append(
            pd.DataFrame(
                {
                    "vehicle_id": lid,
                    "time_s": p["t"],
                    "position_m": p["x_leader"] * FT_TO_M,
                    "speed_mps": p["v_leader"] * FT_TO_M,
                    "accel_mps2": p["a_leader"] * FT_TO_M,
                    "lane_id": int(row.lane),
                    "length_m": p["leader_length"] * FT_TO_M,
                    "leader_id": None,
                    "vehicle_type": "HV",
                }
            )
        )
    df = pd.concat(followers + leaders, ignore_index=True)
    n0 = len(df)
    df["time_s"] = df["time_s"].round(6)
    # leader rows that duplicate a follower copy of the same vehicle at the same time
    df = df.drop_duplicates(subset=["vehicle_id", "time_s"], keep="first")
    lengths = df.dropna(subset=["length_m"]).groupby("vehicle_id")["length_m"].median()
    df["length_m"] = df["vehicle_id"].map(lengths).fillna(5.0)
    table, report = validate_trajectory(df.reset_index(drop=True))
    out = LoadedData("ngsim_pairs", table)
    out.dropped["leader copy duplicating a follower sample"] = n0 - len(df)
    out.absorb(report)
    out.meta["pairs"] = int(len(manifest))
    out.notes.append("follower lengths from the pairs where the vehicle leads, else 5 m")
    return out
