"""Ring trajectory data for the Sec. 3 / Sec. 4 reproductions: cell widths that divide the ring and the
steady part of a recording.

- :func:`ring_cell_width`: the cell width closest to a wanted one that divides the ring into equal
  cells. A 52 m cell on the 260.095 m Arizona ring leaves a 0.095 m sliver column whose few seconds
  of occupancy give wild densities and speeds; 260.095 / 5 = 52.019 m leaves none.
- :func:`steady_window`: the part of a ring recording between the start-up and the final stop.
  The ring-mean speed is taken in consecutive windows of ``window_s``; the steady part starts at
  the first window whose mean reaches ``fraction`` of the median window mean and ends after the
  last such window. On the Arizona ring (experiment A) the ring-mean speed is 0.17, 1.73, 2.32 m/s
  in the first three 10 s windows and about 3 m/s afterwards, and falls to 1.4 m/s in the last
  6 s: the steady part is [30 s, 410 s].
- :func:`load_ring`: a named ring dataset as (table, ring length) with the data folder passed
  explicitly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["load_ring", "ring_cell_width", "steady_window", "whole_rows_end"]


def ring_cell_width(ring_length_m: float, target_dx_m: float) -> float:
    """L / n with n = the whole number of cells closest to L / ``target_dx_m`` (at least 1)."""
    if not ring_length_m > 0 or not target_dx_m > 0:
        raise ValueError(f"ring length and cell width must be > 0, got {ring_length_m}, {target_dx_m}")
    n = max(1, round(ring_length_m / target_dx_m))
    return ring_length_m / n


def steady_window(table: pd.DataFrame, *, window_s: float = 10.0, fraction: float = 0.9) -> tuple[float, float]:
    """(start, stop) in s of the steady part of a ring recording (see the module docstring)."""
    t = table["time_s"].to_numpy(float)
    t0 = float(t.min())
    k = np.floor((t - t0) / window_s).astype(np.int64)
    means = pd.Series(table["speed_mps"].to_numpy(float)).groupby(k).mean()
    level = fraction * float(np.median(means.to_numpy()))
    ok = np.flatnonzero(means.to_numpy() >= level)
    if ok.size == 0:
        raise ValueError("no window of the recording reaches the typical ring-mean speed")
    idx = means.index.to_numpy()
    start = t0 + window_s * float(idx[ok[0]])
    stop = min(float(t.max()), t0 + window_s * float(idx[ok[-1]] + 1))
    return start, stop


def whole_rows_end(start_s: float, stop_s: float, dt_s: float) -> float:
    """The last time a grid of whole rows of ``dt_s`` from ``start_s`` reaches within ``stop_s``."""
    n = int(np.floor((stop_s - start_s) / dt_s + 1e-9))
    if n < 2:
        raise ValueError(f"[{start_s}, {stop_s}] s holds fewer than 2 rows of {dt_s} s")
    return start_s + n * dt_s


def load_ring(name: str, data_dir) -> tuple[pd.DataFrame, float, dict]:
    """(trajectory table, ring length (m), loader facts) of a real ring dataset in ``data_dir``."""
    if name != "arizona_ring":
        raise ValueError(f"unknown ring dataset {name!r}; known: ['arizona_ring']")
    if data_dir is None:
        raise FileNotFoundError("Arizona ring data: no data folder given (pass data_dir / --data-dir)")
    from ..datasets import load_arizona_ring

    d = load_arizona_ring(Path(data_dir))
    table = d.table
    L = float(d.meta["ring_length_m"])
    table.attrs["ring_length_m"] = L
    return table, L, {"notes": list(d.notes), "dropped": dict(d.dropped)}
