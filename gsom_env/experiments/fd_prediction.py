"""Sec. 5 as a prediction: splits that keep test vehicles out of training, the simple predictors a
data-driven omega must beat, and the scarce-data setting (a few observed vehicles per cell).

Splits of a :class:`~gsom_env.recon.mapping.CellDataset` (boolean train / test masks over cells):

- :func:`time_blocked_split`: train on the cells that start before the ``train_fraction``
  quantile of time, test on the later ones; training cells that share a vehicle with any test
  cell are dropped (``purged``), so no test vehicle was seen in training;
- :func:`vehicle_split`: cells split at random, and the vehicles too: training cells keep only the
  features of the training vehicles, test cells only those of the others (the cell speeds, the
  targets, stay the cells' own);
- the random split of :func:`gsom_env.recon.mapping.split_cells`, for comparison; its leak is
  measured by :func:`shared_vehicle_share` (the share of a test cell's vehicles seen in training).

Predictors of a cell's speed (m/s; NaN where undefined), each from information a user has:

- :func:`persistence_speed`: the speed of the same cell (lane, position) one row earlier;
- :func:`in_cell_mean_speed`: the time-weighted mean of the observed vehicles' speed samples in the
  cell (weights: their sample counts), the reconstruction ceiling (with every vehicle observed it
  is the cell's Edie speed up to the sampling);
- the constant: the training cells' mean speed.

Errors (:func:`speed_errors`): E_FD = sqrt(mean(((v_hat - v) / v)^2)) x 100 (the paper's RMS form,
``gsom_env.recon.fd``) and the mean absolute relative error, on cells with v >= 0.5 m/s;
:func:`bootstrap_ci` gives a percentile 95 % interval over the test cells.
"""

from __future__ import annotations

import numpy as np

from ..recon.fd import MIN_SPEED_FOR_ERROR_MPS, speed_error_pct
from ..recon.mapping import CellDataset

__all__ = [
    "bootstrap_ci",
    "in_cell_mean_speed",
    "observed_vehicles",
    "persistence_speed",
    "shared_vehicle_share",
    "speed_errors",
    "time_blocked_split",
    "vehicle_split",
]


def _need_vehicles(data: CellDataset) -> np.ndarray:
    if data.vehicle is None:
        raise ValueError("this needs the vehicles of each cell (CellDataset.vehicle): build it with build_cell_dataset")
    return data.vehicle


def in_cell_mean_speed(data: CellDataset, keep: np.ndarray | None = None) -> np.ndarray:
    """Time-weighted mean of the (kept) vehicles' speed samples per cell; NaN where none is kept."""
    from ..recon.mapping import FEATURE_NAMES

    w = np.ones(data.cell.size) if data.n_samples is None else data.n_samples.astype(float)
    if keep is not None:
        w = w * np.asarray(keep, bool)
    v = data.features[:, FEATURE_NAMES.index("speed_mean")]
    num = np.bincount(data.cell, weights=w * v, minlength=len(data))
    den = np.bincount(data.cell, weights=w, minlength=len(data))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)


def persistence_speed(data: CellDataset) -> np.ndarray:
    """The observed speed of the cell at the same lane and position one row (``meta["dt_s"]``) earlier."""
    dt = float(data.meta.get("dt_s", np.nan))
    if not np.isfinite(dt):
        raise ValueError("persistence needs the cell duration (CellDataset.meta['dt_s'])")
    key = {
        (int(ln), round(float(x), 6), round(float(t), 6)): i
        for i, (ln, x, t) in enumerate(zip(data.lane, data.x0_m, data.t0_s))
    }
    out = np.full(len(data), np.nan)
    for i, (ln, x, t) in enumerate(zip(data.lane, data.x0_m, data.t0_s)):
        j = key.get((int(ln), round(float(x), 6), round(float(t - dt), 6)))
        if j is not None:
            out[i] = data.speed_mps[j]
    return out


def shared_vehicle_share(data: CellDataset, train: np.ndarray, test: np.ndarray) -> float:
    """Share of the test cells' (vehicle, cell) entries whose vehicle is also in a training cell."""
    veh = _need_vehicles(data)
    seen = np.unique(veh[np.asarray(train, bool)[data.cell]])
    in_test = np.asarray(test, bool)[data.cell]
    return float(np.isin(veh[in_test], seen).mean()) if in_test.any() else float("nan")


def time_blocked_split(data: CellDataset, train_fraction: float = 0.8) -> tuple[np.ndarray, np.ndarray, dict]:
    """(train, test, report): cells before the ``train_fraction`` time quantile train, the rest test;
    training cells sharing a vehicle with a test cell are purged."""
    if not 0 < train_fraction < 1:
        raise ValueError(f"train_fraction must be in (0, 1), got {train_fraction}")
    veh = _need_vehicles(data)
    t_split = float(np.quantile(data.t0_s, train_fraction))
    test = data.t0_s >= t_split
    early = ~test
    test_veh = np.unique(veh[test[data.cell]])
    touches = np.zeros(len(data), dtype=bool)
    touches[np.unique(data.cell[np.isin(veh, test_veh)])] = True
    train = early & ~touches
    rep = {
        "split": "time_blocked",
        "t_split_s": t_split,
        "train_cells": int(train.sum()),
        "test_cells": int(test.sum()),
        "purged_cells": int((early & touches).sum()),
        "purge_s": float(t_split - data.t0_s[train].max() - float(data.meta.get("dt_s", 0.0)))
        if train.any()
        else float("nan"),
        "shared_vehicle_share": shared_vehicle_share(data, train, test),
    }
    return train, test, rep


def vehicle_split(
    data: CellDataset, ratio: float = 0.8, *, seed: int = 0, train: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """(train cells, test cells, entries kept, report): random cells (or the given ``train`` mask)
    and random halves of the vehicles (training cells keep the training vehicles' features, test
    cells the others')."""
    veh = _need_vehicles(data)
    rng = np.random.default_rng(seed)
    if train is None:
        train = np.zeros(len(data), dtype=bool)
        train[rng.permutation(len(data))[: max(1, int(round(ratio * len(data))))]] = True
    train = np.asarray(train, bool)
    ids = np.unique(veh)
    train_veh = np.zeros(int(ids.max()) + 1, dtype=bool)
    train_veh[rng.permutation(ids)[: ids.size // 2]] = True
    on_train = train[data.cell]
    keep = np.where(on_train, train_veh[veh], ~train_veh[veh])
    test = ~train
    has = np.bincount(data.cell[keep], minlength=len(data)) > 0
    rep = {
        "split": "vehicle",
        "train_cells": int((train & has).sum()),
        "test_cells": int((test & has).sum()),
        "training_vehicles": int(train_veh[ids].sum()),
        "test_vehicles": int((~train_veh[ids]).sum()),
        "shared_vehicle_share": 0.0,
    }
    return train & has, test & has, keep, rep


def observed_vehicles(data: CellDataset, fraction: float, *, seed: int = 0) -> np.ndarray:
    """Entry mask of a random ``fraction`` of the vehicles (at least one), for the scarce-data setting."""
    veh = _need_vehicles(data)
    ids = np.unique(veh)
    k = max(1, int(round(fraction * ids.size)))
    chosen = np.random.default_rng(seed).choice(ids, size=k, replace=False)
    return np.isin(veh, chosen)


def _rel(v_hat, v):
    v_hat, v = np.asarray(v_hat, float), np.asarray(v, float)
    m = v >= MIN_SPEED_FOR_ERROR_MPS
    return (v_hat[m] - v[m]) / v[m]


def speed_errors(v_hat, v) -> dict:
    """``rms_pct`` (E_FD), ``mean_abs_pct``, ``cells`` on cells with v >= 0.5 m/s (finite predictions only)."""
    v_hat, v = np.asarray(v_hat, float), np.asarray(v, float)
    ok = np.isfinite(v_hat) & np.isfinite(v)
    r = _rel(v_hat[ok], v[ok])
    return {
        "rms_pct": speed_error_pct(v_hat[ok], v[ok]),
        "mean_abs_pct": float(np.mean(np.abs(r)) * 100.0) if r.size else float("nan"),
        "cells": int(r.size),
    }


def bootstrap_ci(v_hat, v, *, n_boot: int = 2000, seed: int = 0) -> dict:
    """Percentile 95 % intervals of E_FD (RMS) and the mean absolute error over resampled cells."""
    r = _rel(*(np.asarray(a, float)[np.isfinite(v_hat) & np.isfinite(v)] for a in (v_hat, v)))
    if r.size == 0:
        nan = float("nan")
        return {"rms_pct": [nan, nan], "mean_abs_pct": [nan, nan]}
    idx = np.random.default_rng(seed).integers(0, r.size, size=(n_boot, r.size))
    s = r[idx]
    rms = np.sqrt(np.mean(s * s, axis=1)) * 100.0
    mab = np.mean(np.abs(s), axis=1) * 100.0
    return {
        "rms_pct": [float(x) for x in np.percentile(rms, [2.5, 97.5])],
        "mean_abs_pct": [float(x) for x in np.percentile(mab, [2.5, 97.5])],
    }
