"""OpenACC AstaZero 5-vehicle platoons (SI, 10 Hz), from per-link car-following pair files.

Folder: ``openacc_astazero_pairs`` of the data registry (``gsom-env data fetch openacc_astazero_pairs``);
pair files may be plain (as fetched) or gzip-compressed (``.csv.gz``).

Each pair file has its own position frame (``x_follower`` starts at 0), so platoons are chained
through the measured net spacing (IVS): the head's position is ``x_leader`` of link 1->2 and
``x_k = x_{k-1} - l - spacing_k`` with a nominal length l = 5 m for every car, so the gaps of
the table equal the measured spacing exactly. Speeds are the pairs' own speed channels.
``vehicle_type`` is ``AV`` for a follower with ACC engaged (manifest ``is_av_follower``) and for
the head when ``is_av_leader``; otherwise ``HV``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..micro.trajectory import validate_trajectory
from .base import LoadedData, dataset_folder, find_file

__all__ = ["load_openacc"]

FOLDER = "openacc_astazero_pairs"
NOMINAL_LENGTH_M = 5.0


def _pair_file(folder: Path, name: str):
    try:
        return find_file(folder, name)
    except FileNotFoundError:
        return None  # not in this copy (the shared copy holds 16 of the manifest's 40 pairs)


def load_openacc(data_dir: Path | None = None, runs: list[str] | None = None) -> LoadedData:
    """Load the platoons (``runs``: e.g. ``["040719_platoon3"]``; default all present)."""
    folder = dataset_folder(FOLDER, data_dir)
    manifest = pd.read_csv(folder / "manifest.csv")
    manifest["file"] = manifest["path"].map(lambda p: _pair_file(folder, Path(p).name))
    present = manifest[manifest["file"].notna()]
    out = LoadedData("openacc", pd.DataFrame())
    missing_runs = sorted(set(manifest["run"]) - set(present["run"]))
    if missing_runs:
        out.notes.append(f"{len(missing_runs)} manifest runs have no pair files in this copy: skipped")
    frames = []
    meta_runs = {}
    for run, links in present.groupby("run"):
        if runs is not None and run not in runs:
            continue
        links = links.sort_values("follower_position")
        if list(links["follower_position"]) != list(range(2, 2 + len(links))):
            out.dropped[f"run {run}: incomplete chain"] = len(links)
            continue
        pairs = [pd.read_csv(f) for f in links["file"]]
        t = pairs[0]["t"].to_numpy()
        if any(len(p) != len(t) or not np.allclose(p["t"].to_numpy(), t) for p in pairs):
            raise ValueError(f"OpenACC run {run}: pair files do not share the same time stamps")
        head = links.iloc[0]
        x = pairs[0]["x_leader"].to_numpy()
        v = pairs[0]["v_leader"].to_numpy()
        a = pairs[0]["a_leader"].to_numpy()
        kind = "AV" if bool(head["is_av_leader"]) else "HV"
        rows = [dict(pos=1, x=x, v=v, a=a, kind=kind, leader=None, make=head["leader_make"])]
        for link, p in zip(links.itertuples(), pairs):
            x = x - NOMINAL_LENGTH_M - p["spacing"].to_numpy()
            rows.append(
                dict(
                    pos=link.follower_position,
                    x=x,
                    v=p["v_follower"].to_numpy(),
                    a=p["a_follower"].to_numpy(),
                    kind="AV" if bool(link.is_av_follower) else "HV",
                    leader=f"{run}/{link.follower_position - 1}",
                    make=link.follower_make,
                )
            )
        for r in rows:
            frames.append(
                pd.DataFrame(
                    {
                        "vehicle_id": f"{run}/{r['pos']}",
                        "time_s": t,
                        "position_m": r["x"],
                        "speed_mps": r["v"],
                        "accel_mps2": r["a"],
                        "length_m": NOMINAL_LENGTH_M,
                        "leader_id": r["leader"],
                        "vehicle_type": r["kind"],
                    }
                )
            )
        meta_runs[run] = {
            "acc": str(links["distance_setting"].iloc[0]),
            "acc_engaged": bool(links["acc_engaged"].any()),
            "makes": [r["make"] for r in rows],
        }
    if not frames:
        raise FileNotFoundError(f"no OpenACC pair files found in {folder}")
    df, report = validate_trajectory(pd.concat(frames, ignore_index=True))
    out.table = df
    out.absorb(report)
    out.meta["runs"] = meta_runs
    out.notes.append(f"platoons chained through the measured spacing with nominal {NOMINAL_LENGTH_M} m lengths")
    return out
