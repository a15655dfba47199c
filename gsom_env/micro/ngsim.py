"""Import trajectories in the NGSIM 18-column layout (feet, frames) into the SI trajectory table.

NGSIM columns (in this order in the MATLAB/text releases):
``Vehicle_ID, Frame_ID, Total_Frames, Global_Time, Local_X, Local_Y, Global_X, Global_Y,
v_Length, v_Width, v_Class, v_Vel, v_Acc, Lane_ID, Preceding, Following, Space_Headway,
Time_Headway``.

Conversion: ``time_s = Frame_ID * frame_s`` (0.1 s frames), ``position_m = Local_Y * 0.3048``
(Local_Y is the front-bumper longitudinal position, ft), ``speed_mps = v_Vel * 0.3048``,
``accel_mps2 = v_Acc * 0.3048``, ``length_m = v_Length * 0.3048`` (5 m where the release leaves
it 0), ``lane_id = Lane_ID``, ``leader_id = Preceding`` (0 means none and becomes missing).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .trajectory import DEFAULT_LENGTH_M, ValidationReport, validate_trajectory

__all__ = ["NGSIM_COLUMNS", "FT_TO_M", "import_ngsim", "ngsim_frame_to_table"]

FT_TO_M = 0.3048
NGSIM_COLUMNS = (
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",
    "Local_X",
    "Local_Y",
    "Global_X",
    "Global_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
    "Preceding",
    "Following",
    "Space_Headway",
    "Time_Headway",
)


def ngsim_frame_to_table(raw: pd.DataFrame, frame_s: float = 0.1) -> tuple[pd.DataFrame, list[str]]:
    """Convert a DataFrame with NGSIM column names to the SI table; returns (table, notes)."""
    need = ("Vehicle_ID", "Frame_ID", "Local_Y", "v_Vel")
    missing = [c for c in need if c not in raw.columns]
    if missing:
        raise ValueError(f"NGSIM data lacks column(s) {missing}; expected the NGSIM layout {list(NGSIM_COLUMNS)}")
    notes = []
    out = pd.DataFrame(
        {
            "vehicle_id": raw["Vehicle_ID"].astype(np.int64),
            "time_s": raw["Frame_ID"].to_numpy(np.float64) * frame_s,
            "position_m": raw["Local_Y"].to_numpy(np.float64) * FT_TO_M,
            "speed_mps": raw["v_Vel"].to_numpy(np.float64) * FT_TO_M,
        }
    )
    if "v_Acc" in raw:
        out["accel_mps2"] = raw["v_Acc"].to_numpy(np.float64) * FT_TO_M
    if "Lane_ID" in raw:
        out["lane_id"] = raw["Lane_ID"].astype(np.int64)
    if "v_Length" in raw:
        length = raw["v_Length"].to_numpy(np.float64) * FT_TO_M
        n_zero = int(np.sum(length <= 0))
        if n_zero:
            notes.append(f"v_Length is 0 in {n_zero} rows: length_m set to {DEFAULT_LENGTH_M} m there")
        out["length_m"] = np.where(length > 0, length, DEFAULT_LENGTH_M)
    if "Preceding" in raw:
        lead = raw["Preceding"].to_numpy(np.float64)
        out["leader_id"] = pd.array(np.where(lead > 0, lead, np.nan), dtype="Int64")
    return out, notes


def import_ngsim(
    path, *, frame_s: float = 0.1, drop_bad: bool = False, allow_overlap: bool | None = None, check_units: bool = True
) -> tuple[pd.DataFrame, ValidationReport]:
    """Read an NGSIM file (``.mat`` with a ``data`` array, or CSV/TXT with NGSIM headers).

    Returns the validated SI trajectory table and the validation report (with conversion notes).
    ``allow_overlap=None`` (default) allows overlapping vehicles only where the release leaves
    ``v_Length`` 0 (lengths are then a nominal 5 m, so a negative gap says nothing about the data;
    the count is noted): the Coifman & Li (2017) I-80 release has no lengths and 17 samples of 3
    vehicles then overlap their leaders by up to 2.5 m.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"NGSIM file {path} does not exist")
    if path.suffix.lower() == ".mat":
        from scipy.io import loadmat

        mat = loadmat(path)
        if "data" not in mat:
            raise ValueError(f"{path}: no 'data' variable; expected an NGSIM MATLAB release (keys: {list(mat)})")
        data = np.asarray(mat["data"], dtype=np.float64)
        if data.ndim != 2 or data.shape[1] < len(NGSIM_COLUMNS):
            raise ValueError(f"{path}: 'data' has shape {data.shape}, expected (rows, 18) NGSIM columns")
        raw = pd.DataFrame(data[:, : len(NGSIM_COLUMNS)], columns=NGSIM_COLUMNS)
    else:
        raw = pd.read_csv(path, sep=None, engine="python")
    table, notes = ngsim_frame_to_table(raw, frame_s=frame_s)
    if allow_overlap is None:
        allow_overlap = "v_Length" not in raw or bool((raw["v_Length"].to_numpy(np.float64) <= 0).any())
    table, report = validate_trajectory(table, drop_bad=drop_bad, allow_overlap=allow_overlap, check_units=check_units)
    report.notes.extend(notes)
    return table, report
