"""Stern et al. (2018) Arizona ring experiment A: 20 vehicles, 30 Hz, ~260 m ring.

Folder ``ring_stern2018_arizona_expA`` of the data registry. Files ``Vehicle_{i}_Experiment_A.csv``
(or ``.csv.gz``), headerless: time (s), speed (m/s), cumulative
(unwrapped) distance along the ring (m), bumper-to-bumper gap to the leader (m). The leader of
vehicle i is vehicle i - 1 (vehicle 1 follows vehicle 20).

Lengths: ``gap = x_leader - x - l_leader`` holds with a constant l per vehicle, so l_leader is
the median of ``x_leader - x - gap``. Vehicle 8's leader (7) is one lap behind in the unwrapped
frame, so its recorded gap is the true gap minus L; the ring length is not in the files.
It is estimated from the data as the L that gives vehicle 8 the same median gap as the other 19
vehicles (``L = median_other_gaps - median(col3_8)``), about 260 m.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..micro.trajectory import validate_trajectory
from .base import LoadedData, dataset_folder, find_file

__all__ = ["load_arizona_ring"]

FOLDER = "ring_stern2018_arizona_expA"


def load_arizona_ring(data_dir: Path | None = None, *, resample_hz: float | None = None) -> LoadedData:
    """Load the ring as one trajectory table (unwrapped positions, ``attrs['ring_length_m']``).

    ``resample_hz`` keeps every n-th sample (30 Hz / n) when given, e.g. 10.
    """
    folder = dataset_folder(FOLDER, data_dir)
    raw = {}
    for i in range(1, 21):
        a = np.loadtxt(find_file(folder, f"Vehicle_{i}_Experiment_A.csv"), delimiter=",")
        raw[i] = a
    n = min(len(a) for a in raw.values())
    dropped = {"samples past the shortest vehicle's record": sum(len(a) - n for a in raw.values())}
    t = raw[1][:n, 0]
    for i, a in raw.items():
        if not np.allclose(a[:n, 0], t, atol=1e-9):
            raise ValueError(f"Arizona vehicle {i}: time stamps differ from vehicle 1")
    lengths = {}
    other_gaps = []
    for i in range(1, 21):
        lead = 20 if i == 1 else i - 1
        # col3 = x_leader - x - l_leader holds exactly (with the lap error for vehicle 8 in both)
        lengths[lead] = float(np.median(raw[lead][:n, 2] - raw[i][:n, 2] - raw[i][:n, 3]))
        if i != 8:
            other_gaps.append(raw[i][:n, 3])
    ring = float(np.median(np.concatenate(other_gaps)) - np.median(raw[8][:n, 3]))
    stride = 1
    if resample_hz:
        stride = max(1, int(round(30.0 / resample_hz)))
    rows = []
    for i in range(1, 21):
        a = raw[i][:n:stride]
        rows.append(
            pd.DataFrame(
                {
                    "vehicle_id": i,
                    "time_s": a[:, 0],
                    "position_m": a[:, 2],
                    "speed_mps": a[:, 1],
                    "length_m": lengths.get(i, 5.0),
                    "leader_id": 20 if i == 1 else i - 1,
                }
            )
        )
    df = pd.concat(rows, ignore_index=True)
    df, report = validate_trajectory(df, ring_length_m=ring)
    out = LoadedData(
        "arizona_ring", df, dropped, meta={"ring_length_m": ring, "sample_hz": 30.0 / stride, "lengths_m": lengths}
    )
    out.absorb(report)
    out.notes.append(f"ring length {ring:.2f} m estimated from vehicle 8's gap (not recorded in the files)")
    out.notes.append("which vehicle, if any, was automated is not recorded: vehicle_type left unknown")
    return out
