"""Jerk-based stochasticity attribute omega^L and its constancy error (paper Sec. 2.2, DESIGN 2.3).

Jerk. Differentiating measured positions twice amplifies noise by 1/dt^2 (10-30 Hz data), so
jerk is the second derivative of the *speed* signal by a Savitzky-Golay filter: a cubic
polynomial least-squares fitted over a sliding window of ``window_s`` seconds (default 1 s:
11 samples at 10 Hz, 31 at 30 Hz; the window is made odd and at least polyorder + 2 = 5
samples), differentiated analytically (``scipy.signal.savgol_filter(deriv=2)``). The filter is
exact for speeds that are cubic over a window and acts as a low-pass filter of ~1/window_s Hz
otherwise. At a coarse sampling interval the window is *widened* to 5 samples (5 s at 1 Hz):
:func:`jerk_window` returns the window actually used, and the drivers table reports it
(``jerk_window_s``). Each contiguous run of samples (no gap longer than 1.5 x the median
interval) is filtered on its own.

Attribute. The run is cut into consecutive segments of ``segment_s`` seconds (a last partial
segment shorter than that is dropped). For segment i:
C_absave(i) = mean |jerk|, C_std(i) = std(jerk). Least squares C_std(i) = a_k + b_k C_absave(i)
over the vehicle's segments gives a_k, b_k and the correlation r_k; then

    omega^L_k(i) = (C_std(i) - a_k) / C_absave(i),     omega^L_k = mean_i omega^L_k(i),
    CE_k = (1/n) sum_i ((omega^L_k(i) - omega^L_k) / omega^L_k)^2 x 100 %.

Quiet segments. Where a driver holds a constant speed, jerk is ~0 and omega^L(i) =
(C_std - a) / C_absave divides by ~0 (noise-free simulation makes this exact). A segment is
*quiet* when

    C_absave(i) <= max(jerk_floor_rel x median_i C_absave(i), JERK_FLOOR_ABS_MPS3)

(default 5 % of the vehicle's own median segment, so the floor scales with the data's jerk
level, which depends on the sampling rate, the window and the sensor; the absolute 1e-6 m/s^3
only catches numerically constant speed). Quiet segments carry no information about
stochasticity and are left out of the regression and the mean; their count is reported
(``n_quiet``).

Per-vehicle status: ``ok``; ``too_short`` (fewer than 3 segments); ``constant_speed`` (fewer
than 3 segments above the jerk floor, e.g. cruise control or a noise-free leader);
``nan_samples``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.signal import savgol_filter

__all__ = [
    "jerk_from_speed",
    "JerkAttribute",
    "jerk_attribute",
    "jerk_attributes",
    "segment_stats",
    "attribute_from_segments",
    "JERK_FLOOR_REL",
    "JERK_FLOOR_ABS_MPS3",
    "jerk_window",
]

MIN_SEGMENTS = 3
JERK_FLOOR_REL = 0.05
JERK_FLOOR_ABS_MPS3 = 1e-6


def _window(dt_s: float, window_s: float, polyorder: int) -> int:
    w = int(round(window_s / dt_s))
    w = max(w, polyorder + 2)
    return w if w % 2 else w + 1


def jerk_window(dt_s: float, window_s: float = 1.0, polyorder: int = 3) -> tuple[int, float]:
    """(samples, seconds) of the Savitzky-Golay window used at sampling interval ``dt_s`` for a
    requested ``window_s``: odd and at least polyorder + 2 samples (so wider than asked at coarse
    sampling, e.g. 5 samples = 5 s at 1 Hz)."""
    w = _window(dt_s, window_s, polyorder)
    return w, w * dt_s


def jerk_from_speed(speed_mps: np.ndarray, dt_s: float, *, window_s: float = 1.0, polyorder: int = 3) -> np.ndarray:
    """Jerk (m/s^3) of a uniformly sampled speed signal by Savitzky-Golay second derivative."""
    v = np.asarray(speed_mps, dtype=np.float64)
    w = _window(dt_s, window_s, polyorder)
    if v.size < w:
        raise ValueError(f"speed signal of {v.size} samples is shorter than the {w}-sample jerk window")
    return savgol_filter(v, w, polyorder, deriv=2, delta=dt_s, mode="interp")


def segment_stats(jerk: np.ndarray, samples_per_segment: int) -> tuple[np.ndarray, np.ndarray]:
    """C_absave and C_std of consecutive full segments of ``samples_per_segment`` samples."""
    n = jerk.size // samples_per_segment
    j = jerk[: n * samples_per_segment].reshape(n, samples_per_segment)
    return np.abs(j).mean(axis=1), j.std(axis=1)


@dataclass(frozen=True)
class JerkAttribute:
    """omega^L of one vehicle with everything it was computed from (non-quiet segments only)."""

    c_absave: np.ndarray
    c_std: np.ndarray
    a: float
    b: float
    corr: float
    omega_i: np.ndarray
    omega_L: float
    CE_pct: float
    status: str = "ok"
    n_quiet: int = 0


def _nan_attribute(status: str, c_absave=None, c_std=None, n_quiet: int = 0) -> JerkAttribute:
    nan = float("nan")
    c_absave = np.empty(0) if c_absave is None else c_absave
    c_std = np.empty(0) if c_std is None else c_std
    return JerkAttribute(c_absave, c_std, nan, nan, nan, np.full(c_absave.size, nan), nan, nan, status, n_quiet)


def attribute_from_segments(
    c_absave: np.ndarray, c_std: np.ndarray, jerk_floor_rel: float = JERK_FLOOR_REL
) -> JerkAttribute:
    """The regression, omega^L and CE from per-segment statistics (quiet segments left out)."""
    if c_absave.size < MIN_SEGMENTS:
        return _nan_attribute("too_short", c_absave, c_std)
    floor = max(jerk_floor_rel * float(np.median(c_absave)), JERK_FLOOR_ABS_MPS3)
    active = c_absave > floor
    n_quiet = int((~active).sum())
    c_absave, c_std = c_absave[active], c_std[active]
    if c_absave.size < MIN_SEGMENTS:
        return _nan_attribute("constant_speed", c_absave, c_std, n_quiet)
    b, a = np.polyfit(c_absave, c_std, 1)
    corr = float(np.corrcoef(c_absave, c_std)[0, 1]) if np.std(c_absave) > 0 and np.std(c_std) > 0 else float("nan")
    omega_i = (c_std - a) / c_absave
    omega = float(np.mean(omega_i))
    ce = float(np.mean(((omega_i - omega) / omega) ** 2) * 100.0) if omega != 0 else float("inf")
    return JerkAttribute(c_absave, c_std, float(a), float(b), corr, omega_i, omega, ce, "ok", n_quiet)


def jerk_attribute(
    time_s,
    speed_mps,
    *,
    segment_s: float = 10.0,
    window_s: float = 1.0,
    max_gap_factor: float = 1.5,
    jerk_floor_rel: float = JERK_FLOOR_REL,
) -> JerkAttribute:
    """omega^L of one vehicle from its (time, speed) samples."""
    t = np.asarray(time_s, dtype=np.float64)
    v = np.asarray(speed_mps, dtype=np.float64)
    if t.size != v.size:
        raise ValueError("time_s and speed_mps must have the same length")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
        return _nan_attribute("nan_samples")
    if t.size < 3:
        return _nan_attribute("too_short")
    dt_all = np.diff(t)
    dt = float(np.median(dt_all))
    brk = np.flatnonzero((dt_all > max_gap_factor * dt) | (dt_all <= 0)) + 1
    per_seg = int(round(segment_s / dt))
    if per_seg < 2:
        raise ValueError(f"segment_s={segment_s} s holds fewer than 2 samples at dt={dt} s")
    w = _window(dt, window_s, 3)
    cab, cst = [], []
    for run in np.split(v, brk):
        if run.size < max(w, per_seg):
            continue
        a, s = segment_stats(jerk_from_speed(run, dt, window_s=window_s), per_seg)
        cab.append(a)
        cst.append(s)
    if not cab:
        return _nan_attribute("too_short")
    return attribute_from_segments(np.concatenate(cab), np.concatenate(cst), jerk_floor_rel)


def jerk_attributes(
    df: pd.DataFrame, *, segment_s: float = 10.0, window_s: float = 1.0, jerk_floor_rel: float = JERK_FLOOR_REL
) -> pd.DataFrame:
    """omega^L per vehicle of a trajectory table: vehicle_id, omega_L, CE_pct, fit_corr, a_k, b_k,
    n_segments (used), n_quiet, jerk_window_s (the Savitzky-Golay window actually used), jerk_status."""
    rows = []
    for vid, g in df.groupby("vehicle_id", sort=False):
        t = g["time_s"].to_numpy()
        att = jerk_attribute(
            t, g["speed_mps"].to_numpy(), segment_s=segment_s, window_s=window_s, jerk_floor_rel=jerk_floor_rel
        )
        dts = np.diff(t)
        dt = float(np.median(dts[dts > 0])) if np.any(dts > 0) else float("nan")
        rows.append(
            {
                "vehicle_id": vid,
                "omega_L": att.omega_L,
                "CE_pct": att.CE_pct,
                "fit_corr": att.corr,
                "a_k": att.a,
                "b_k": att.b,
                "n_segments": int(att.c_absave.size),
                "n_quiet": att.n_quiet,
                "jerk_window_s": jerk_window(dt, window_s)[1] if np.isfinite(dt) else float("nan"),
                "jerk_status": att.status,
            }
        )
    return pd.DataFrame(
        rows,
        columns=[
            "vehicle_id",
            "omega_L",
            "CE_pct",
            "fit_corr",
            "a_k",
            "b_k",
            "n_segments",
            "n_quiet",
            "jerk_window_s",
            "jerk_status",
        ],
    )
