"""One calibration protocol for every macro model of the Sec. 3 comparison (GSOM vs ARZ vs LWR).

Every model is calibrated by :func:`calibrate_models` from a :class:`TrainingSet` only (training
runs of a simulated scenario, or the training window of a recording) and then predicts held-out
data (:class:`MacroData`: a test run, or the rows after the training window) from its first row
(:func:`predict_models`): the initial condition is that row's Edie fields (and the attributes of
the vehicles in it); no later row of the test data reaches a model. Scores
(:func:`score_predictions`) are on the test rows 1.. only (:mod:`gsom_env.macro.metrics`).

The models (:data:`MODELS`) and how each is fitted on the training data:

- ``gsom``: neural V(rho, omega) (DESIGN 2.6) on the training cells, omega the cell attribute of
  DESIGN 2.5 from *calibrated* driver attributes: OVM parameters by the project's calibration
  (``gsom_env.recon.drivers.driver_attributes``, on the first ``calibration_window_s`` of each
  training trajectory set) and the jerk omega^L; initial omega: the test's first row computed
  the same way from the calibrated attributes of the vehicles in it (the paper's initial
  condition). ``gsom_inverted``: the same FD, initial omega inverted so that V(rho, omega) is the
  first row's observed speed.
- ``arz``: V = w - p(rho), p = c (rho / rho_ref)^gamma calibrated in ARZ's own sense, w constant
  along each trajectory (vehicle fixed effects, :func:`gsom_env.macro.arz_calibration.fit_arz_fixed_effects`);
  initial w = v + p(rho) of the first row (ARZ's definition of w).
- ``arz_sim``: the same form, (c, gamma) chosen by the training data's simulation error (ARZ
  run from each training field's first row; the mean of its density, speed and flow E_Y;
  label-free), initial w as ``arz``. (On speed alone the first ``--quick`` run found a nearly
  pressure-free ARZ on the simulated ring, 18.5 % speed but 77 % density error.)
- ``arz_neural``: ARZ's attribute on GSOM's machinery: the cell w = time-weighted mean of the
  vehicles' fitted w_k (from ``arz``), a neural V(rho, w) fitted like GSOM's; initial w from the
  first row's vehicles.
- ``lwr``: neural V(rho) on the training cells.
- ``lwr_multiclass``: :mod:`gsom_env.macro.multiclass` with the vehicles' class labels (HV and
  each AV controller; what a user knows without calibrating anybody).
- ``constant`` (the first row's ring means everywhere) and ``persistence`` (the first row held).

All neural FDs use the same settings (``fd_epochs``, the learning-rate decay, the 3 x 50 network
and penalty of DESIGN 2.6) on the same training cells (at most ``max_fit_cells``, a seeded random
subset); none sees a test cell.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd

from ..macro.arz_calibration import ARZFit, arz_pressure_from, fit_arz_by_simulation, fit_arz_fixed_effects
from ..macro.compare import CellFields, constant_prediction, persistence_prediction, predict_fields
from ..macro.metrics import FIELDS, field_errors
from ..macro.models import ARZPressure, MacroModel, arz_model, gsom_model, lwr_model
from ..macro.multiclass import MulticlassLWR, class_fractions, fit_multiclass_lwr, predict_multiclass_fields
from ..recon.attribute import DriverTable, cell_omega
from ..recon.edie import EdieCells, reconstruct
from ..recon.fd import NeuralFD, NeuralFDConfig
from ..recon.fd.batch import FDJob, fit_neural_fds
from .runtime import pin_torch_threads

__all__ = [
    "MACRO_MODELS",
    "MODELS",
    "Calibration",
    "MacroData",
    "ProtocolConfig",
    "TrainingSet",
    "calibrate_models",
    "initial_fields",
    "macro_data",
    "one_row_ahead",
    "predict_models",
    "split_recording",
    "score_predictions",
]

MODELS = (
    "gsom",
    "gsom_inverted",
    "arz",
    "arz_sim",
    "arz_neural",
    "lwr",
    "lwr_multiclass",
    "constant",
    "persistence",
)
MACRO_MODELS = MODELS[:7]
HOW = {
    "gsom": "neural V(rho, omega) on the training cells; omega of DESIGN 2.5 from calibrated OVM attributes and "
    "jerk omega^L (calibrated on the training trajectories); initial omega from the first test row's vehicles",
    "gsom_inverted": "the gsom FD; initial omega inverted so that V(rho, omega) is the first test row's speed",
    "arz": "V = w - c (rho/rho_ref)^gamma; w constant along each trajectory (vehicle fixed effects), pressure "
    "from within-vehicle speed changes on the training cells; initial w = v + p(rho) of the first test row",
    "arz_sim": "the arz form; (c, gamma) minimising the mean density / speed / flow E_Y of ARZ run from the "
    "training fields' first row (label-free); initial w = v + p(rho)",
    "arz_neural": "neural V(rho, w) on the training cells with the cell w = mean of the vehicles' fitted w_k; "
    "initial w from the first test row's vehicles",
    "lwr": "neural V(rho) on the training cells",
    "lwr_multiclass": "one linear spacing-speed law per vehicle class (spacing additivity, least squares on the "
    "training cells); class densities from the first test row",
    "constant": "the first test row's ring means in every cell and row",
    "persistence": "the first test row held",
}


@dataclass(frozen=True)
class MacroData:
    """Edie cells of one stretch of ring data: the fields, the per-vehicle cells and the class
    label of each vehicle (by vehicle id)."""

    fields: CellFields
    cells: EdieCells
    classes: dict

    @property
    def vehicle_ids(self) -> np.ndarray:
        assert self.cells.per_vehicle is not None
        return np.asarray(self.cells.per_vehicle.vehicle_ids)


def macro_data(
    table: pd.DataFrame, ring_length_m: float, *, dx_m: float, dt_s: float, t0_s: float, t1_s: float, classes: dict
) -> MacroData:
    """Edie cells (per vehicle) of ``table`` over [t0, t1] on a ring grid of ``dx_m`` (must divide the ring)."""
    L = float(ring_length_m)
    cells = reconstruct(table, dx_m=dx_m, dt_s=dt_s, t0_s=t0_s, t1_s=t1_s, ring_length_m=L, per_vehicle=True)
    if abs(cells.grid.shape[1] * dx_m - L) > 1e-6 * L:
        raise ValueError(f"the cell width {dx_m} m does not divide the ring {L} m")
    f = CellFields(cells.density_vpm, cells.speed_mps, cells.flow_vps, cells.grid.t_edges_s, L)
    return MacroData(f, cells, dict(classes))


@dataclass(frozen=True)
class TrainingSet:
    """What calibration may see: the training stretches' cells and trajectories."""

    runs: tuple[MacroData, ...]
    trajectories: tuple[pd.DataFrame, ...]


def split_recording(
    table: pd.DataFrame,
    ring_length_m: float,
    *,
    dx_m: float,
    dt_s: float,
    t0_s: float,
    t1_s: float,
    train_rows: int,
    classes: dict,
) -> tuple[TrainingSet, MacroData]:
    """A split of one recording blocked by time: rows [0, train_rows) of the grid from ``t0_s`` are
    the training set (cells and trajectories up to t_split = t0 + train_rows dt); the test data
    starts at the last training row (its initial condition) and runs to ``t1_s``. Samples after
    t_split never reach the training set."""
    L = float(ring_length_m)
    t_split = t0_s + train_rows * dt_s
    tr = table[(table["time_s"] >= t0_s) & (table["time_s"] <= t_split)].reset_index(drop=True)
    te = table[(table["time_s"] >= t_split - dt_s) & (table["time_s"] <= t1_s)].reset_index(drop=True)
    tr.attrs["ring_length_m"] = te.attrs["ring_length_m"] = L
    train = TrainingSet((macro_data(tr, L, dx_m=dx_m, dt_s=dt_s, t0_s=t0_s, t1_s=t_split, classes=classes),), (tr,))
    return train, macro_data(te, L, dx_m=dx_m, dt_s=dt_s, t0_s=t_split - dt_s, t1_s=t1_s, classes=classes)


@dataclass
class ProtocolConfig:
    fd_epochs: int = 4000
    fd_learning_rate_final_factor: float = 0.1
    max_fit_cells: int = 512
    generations: int = 150
    calibration_window_s: float = 150.0
    calibration_resample_dt_s: float = 0.2
    sub_cells: int = 4
    arz_gamma_bounds: tuple[float, float] = (0.05, 5.0)
    arz_wide_gamma: tuple[float, float] = (0.005, 20.0)
    seed: int = 0


@dataclass
class Calibration:
    """Everything fitted on the training data (the FDs, the pressures, the class laws, the drivers)."""

    drivers: pd.DataFrame
    gsom_fd: NeuralFD
    arz_neural_fd: NeuralFD
    lwr_fd: NeuralFD
    arz: ARZFit
    arz_sim: ARZPressure
    arz_sim_w_range: tuple[float, float]
    multiclass: MulticlassLWR
    w_by_vehicle: dict
    class_names: tuple[str, ...]
    reports: dict = field(default_factory=dict)

    def parameters(self) -> dict[str, np.ndarray]:
        """Every fitted number, by name (to check that calibration did not change)."""
        out: dict[str, np.ndarray] = {}
        for name, fd in (("gsom", self.gsom_fd), ("arz_neural", self.arz_neural_fd), ("lwr", self.lwr_fd)):
            for k, v in fd.model.state_dict().items():
                out[f"{name}.{k}"] = v.detach().numpy().copy()
        out["arz.pressure"] = np.array(
            [self.arz.pressure.v_ref_mps, self.arz.pressure.rho_m_vpm, self.arz.pressure.gamma]
        )
        out["arz.w"] = np.asarray(self.arz.w_per_vehicle, float)
        out["arz_sim.pressure"] = np.array([self.arz_sim.v_ref_mps, self.arz_sim.rho_m_vpm, self.arz_sim.gamma])
        out["multiclass"] = np.concatenate(
            [self.multiclass.spacing_m, self.multiclass.time_gap_s, [self.multiclass.v_max_mps]]
        )
        num = self.drivers.select_dtypes("number")
        out["drivers"] = num.to_numpy(float)
        return out


# ----------------------------------------------------------------------------------- attributes
def _calibrate_drivers(trajectories, cfg: ProtocolConfig, progress: bool) -> tuple[pd.DataFrame, dict]:
    from ..recon.calibrate import CalibrationConfig
    from ..recon.drivers import driver_attributes

    frames = []
    for k, tab in enumerate(trajectories):
        t0 = float(tab["time_s"].min())
        part = tab[tab["time_s"] <= t0 + cfg.calibration_window_s].reset_index(drop=True)
        part.attrs = dict(tab.attrs)
        d = driver_attributes(
            part,
            calibration=CalibrationConfig(generations=cfg.generations, seed=cfg.seed),
            resample_dt_s=cfg.calibration_resample_dt_s,
            progress=progress,
        )
        d["training_set"] = k
        frames.append(d)
    drivers = pd.concat(frames, ignore_index=True)
    # a vehicle seen in several training sets keeps the attributes of its first successful calibration
    usable = drivers["status"] == "ok"
    drivers = pd.concat([drivers[usable], drivers[~usable]]).drop_duplicates("vehicle_id").reset_index(drop=True)
    has = np.isfinite(drivers["v_free_mps"].to_numpy(float)) & np.isfinite(drivers["omega_L"].to_numpy(float))
    rep = {
        "source": f"calibrated OVM ({cfg.generations} generations, first {cfg.calibration_window_s:g} s of each "
        f"training trajectory set at {cfg.calibration_resample_dt_s:g} s) + jerk omega^L",
        "drivers": len(drivers),
        "drivers_with_attributes": int(has.sum()),
        "calib_status": {str(k): int(v) for k, v in drivers["calib_status"].value_counts().items()},
        "median_E_s_pct": float(drivers.loc[has, "E_s_pct"].median()) if has.any() else float("nan"),
    }
    return drivers, rep


def _omega(data: MacroData, drivers: pd.DataFrame) -> np.ndarray:
    return cell_omega(data.cells, DriverTable.from_frame(drivers, data.vehicle_ids)).omega


def _cell_w(data: MacroData, w_by_vehicle: dict) -> np.ndarray:
    """Time-weighted mean of the vehicles' w_k in each cell (vehicles without a w left out)."""
    pv = data.cells.per_vehicle
    assert pv is not None
    n_t, n_x = data.cells.grid.shape
    wk = np.array([w_by_vehicle.get(v, np.nan) for v in pv.vehicle_ids], float)[pv.vehicle]
    ok = np.isfinite(wk)
    cid = (pv.t_index * n_x + pv.x_index)[ok]
    num = np.bincount(cid, weights=pv.time_s[ok] * wk[ok], minlength=n_t * n_x)
    den = np.bincount(cid, weights=pv.time_s[ok], minlength=n_t * n_x)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan).reshape(n_t, n_x)


def _fractions(data: MacroData, class_names: tuple[str, ...]) -> np.ndarray:
    index = {c: i for i, c in enumerate(class_names)}
    codes = np.array([index.get(str(data.classes.get(v)), -1) for v in data.vehicle_ids])
    return class_fractions(data.cells, codes, len(class_names))


def _entries(runs) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list]:
    """(rho of the entry's cell, the vehicle's speed in it, vehicle code, time in cell, ids) over runs."""
    rho, v, veh, wt, ids = [], [], [], [], []
    for d in runs:
        pv = d.cells.per_vehicle
        ok = pv.time_s > 0
        rho.append(d.cells.density_vpm[pv.t_index[ok], pv.x_index[ok]])
        v.append(pv.distance_m[ok] / pv.time_s[ok])
        veh.append(np.asarray(pv.vehicle_ids)[pv.vehicle[ok]])
        wt.append(pv.time_s[ok])
    all_ids = np.concatenate(veh)
    codes, uniq = pd.factorize(pd.Series(all_ids), sort=True)
    ids = list(uniq)
    return np.concatenate(rho), np.concatenate(v), np.asarray(codes), np.concatenate(wt), ids


def _fit_cells(rho, v, extra, cfg: ProtocolConfig):
    ok = (rho > 0) & np.isfinite(v) & (np.isfinite(extra) if extra is not None else True)
    idx = np.flatnonzero(ok)
    if idx.size > cfg.max_fit_cells:
        idx = np.sort(np.random.default_rng(cfg.seed).choice(idx, cfg.max_fit_cells, replace=False))
    return idx


def _fd_job(rho, v, om, cfg: ProtocolConfig) -> FDJob:
    fd_cfg = NeuralFDConfig(
        inputs=1 if om is None else 2,
        epochs=cfg.fd_epochs,
        seed=cfg.seed,
        train_fraction=1.0,
        learning_rate_final_factor=cfg.fd_learning_rate_final_factor,
    )
    return FDJob(rho, v, om, fd_cfg)


def _arz_w_range(pres: ARZPressure, rho, v) -> tuple[float, float]:
    w = v + pres(rho)
    return float(np.min(w)), float(np.max(w))


def _speed_ey(obs: CellFields, pred: CellFields) -> float:
    return float(field_errors(obs, pred)["speed"]["E_Y_pct"])


def _fields_ey(obs: CellFields, pred: CellFields) -> float:
    """Mean of the density, speed and flow E_Y (the simulation error arz_sim minimises)."""
    e = field_errors(obs, pred)
    return float(np.mean([e[k]["E_Y_pct"] for k in FIELDS]))


def calibrate_models(train: TrainingSet, cfg: ProtocolConfig | None = None, *, progress: bool = False) -> Calibration:
    """Fit every macro model on the training data (see the module docstring)."""
    cfg = cfg or ProtocolConfig()
    reports: dict[str, Any] = {}
    timing: dict[str, float] = {}
    t = time.perf_counter()
    drivers, reports["drivers"] = _calibrate_drivers(train.trajectories, cfg, progress)
    timing["driver_attributes_s"] = time.perf_counter() - t
    rho = np.concatenate([d.fields.density_vpm.ravel() for d in train.runs])
    v = np.concatenate([d.fields.speed_mps.ravel() for d in train.runs])
    om = np.concatenate([_omega(d, drivers).ravel() for d in train.runs])
    # ARZ in its own sense: w_k constant along each trajectory
    e_rho, e_v, e_code, e_t, ids = _entries(train.runs)
    arz = fit_arz_fixed_effects(
        e_rho, e_v, e_code, e_t, n_vehicles=len(ids), gamma_bounds=cfg.arz_gamma_bounds, wide_gamma=cfg.arz_wide_gamma
    )
    occ = (rho > 0) & np.isfinite(v)
    arz = replace(arz, w_range=_arz_w_range(arz.pressure, rho[occ], v[occ]))
    w_by_vehicle = {vid: float(w) for vid, w in zip(ids, arz.w_per_vehicle) if np.isfinite(w)}
    w_cells = np.concatenate([_cell_w(d, w_by_vehicle).ravel() for d in train.runs])
    reports["arz"] = arz.report
    # neural FDs on the same (sub-sampled) training cells, trained together (gsom_env.recon.fd.batch)
    i2, iw, i1 = _fit_cells(rho, v, om, cfg), _fit_cells(rho, v, w_cells, cfg), _fit_cells(rho, v, None, cfg)
    pin_torch_threads()
    t = time.perf_counter()
    gsom_fd, arz_neural_fd, lwr_fd = fit_neural_fds(
        [
            _fd_job(rho[i2], v[i2], om[i2], cfg),
            _fd_job(rho[iw], v[iw], w_cells[iw], cfg),
            _fd_job(rho[i1], v[i1], None, cfg),
        ],
        progress=progress,
    )
    timing["neural_fds_s"] = time.perf_counter() - t
    reports["fd"] = {
        name: {
            **fd.report.as_dict(),
            "epochs": cfg.fd_epochs,
            "fit_cells": int(idx.size),
            "omega_range": list(fd.omega_range or ()),
        }
        for name, fd, idx in (("gsom", gsom_fd, i2), ("arz_neural", arz_neural_fd, iw), ("lwr", lwr_fd, i1))
    }

    # ARZ by simulation error on the training fields (label-free)
    def objective(pres: ARZPressure) -> float:
        model = arz_model(pres, _arz_w_range(pres, rho[occ], v[occ]))
        errs = [_fields_ey(d.fields, predict_fields(model, d.fields, sub=cfg.sub_cells)) for d in train.runs]
        return float(np.mean(errs))

    t = time.perf_counter()
    arz_sim, reports["arz_sim"] = fit_arz_by_simulation(
        objective,
        rho_ref_vpm=arz.pressure.rho_m_vpm,
        start=(arz.pressure.v_ref_mps, arz.pressure.gamma),
        gamma_bounds=cfg.arz_gamma_bounds,
    )
    timing["arz_sim_s"] = time.perf_counter() - t
    # multi-class LWR from the class labels
    class_names = tuple(sorted({c for d in train.runs for c in d.classes.values()}))
    fr = np.concatenate([_fractions(d, class_names).reshape(len(class_names), -1) for d in train.runs], axis=1)
    mc = fit_multiclass_lwr(rho, v, fr, class_names)
    reports["lwr_multiclass"] = mc.report
    reports["timing"] = timing
    return Calibration(
        drivers=drivers,
        gsom_fd=gsom_fd,
        arz_neural_fd=arz_neural_fd,
        lwr_fd=lwr_fd,
        arz=arz,
        arz_sim=arz_sim,
        arz_sim_w_range=_arz_w_range(arz_sim, rho[occ], v[occ]),
        multiclass=mc,
        w_by_vehicle=w_by_vehicle,
        class_names=class_names,
        reports=reports,
    )


def _first_row_only(a: np.ndarray) -> np.ndarray:
    out = np.full_like(a, np.nan, dtype=np.float64)
    out[0] = a[0]
    return out


def initial_fields(test: MacroData) -> CellFields:
    """The part of the test data a model may use: the first row (later rows' values masked)."""
    f = test.fields
    return CellFields(
        _first_row_only(f.density_vpm),
        _first_row_only(f.speed_mps),
        _first_row_only(f.flow_vps),
        f.t_edges_s,
        f.ring_length_m,
    )


def macro_model(cal: Calibration, name: str) -> MacroModel:
    """The solver model of a calibrated macro model (``gsom``, ``arz``, ``arz_sim``, ``arz_neural``, ``lwr``)."""
    if name in ("gsom", "gsom_inverted"):
        return gsom_model(cal.gsom_fd)
    if name == "arz":
        return arz_model(cal.arz.pressure, cal.arz.w_range)
    if name == "arz_sim":
        return arz_model(cal.arz_sim, cal.arz_sim_w_range)
    if name == "arz_neural":
        return replace(gsom_model(cal.arz_neural_fd), name="arz_neural")
    if name == "lwr":
        return lwr_model(cal.lwr_fd)
    raise ValueError(f"no solver model named {name!r}")


def predict_models(
    cal: Calibration, test: MacroData, cfg: ProtocolConfig | None = None, models=MODELS
) -> dict[str, CellFields]:
    """Every model's prediction of the test data from its first row (see the module docstring)."""
    cfg = cfg or ProtocolConfig()
    init = initial_fields(test)
    sub = cfg.sub_cells
    out: dict[str, CellFields] = {}
    for m in models:
        if m in ("gsom", "gsom_inverted"):
            f = replace(init, omega=_first_row_only(_omega(test, cal.drivers)))
            out[m] = predict_fields(
                macro_model(cal, m), f, sub=sub, omega_init="attribute" if m == "gsom" else "inverted"
            )
        elif m == "arz_neural":
            f = replace(init, omega=_first_row_only(_cell_w(test, cal.w_by_vehicle)))
            out[m] = predict_fields(macro_model(cal, m), f, sub=sub, omega_init="attribute")
        elif m in ("arz", "arz_sim", "lwr"):
            out[m] = predict_fields(macro_model(cal, m), init, sub=sub)
        elif m == "lwr_multiclass":
            out[m] = predict_multiclass_fields(cal.multiclass, init, _fractions(test, cal.class_names)[:, 0], sub=sub)
        elif m == "constant":
            out[m] = constant_prediction(init)
        elif m == "persistence":
            out[m] = persistence_prediction(init)
        else:
            raise ValueError(f"unknown model {m!r}; known: {list(MODELS)}")
    return out


def _row_fields(f: CellFields, j: int, omega=None) -> CellFields:
    """Row j of ``f`` as the initial row of a two-row field (the next row masked)."""

    def two(a):
        out = np.full((2, a.shape[1]), np.nan)
        out[0] = a[j]
        return out

    return CellFields(
        two(f.density_vpm),
        two(f.speed_mps),
        two(f.flow_vps),
        f.t_edges_s[j : j + 3],
        f.ring_length_m,
        None if omega is None else two(omega),
    )


def one_row_ahead(
    cal: Calibration, test: MacroData, cfg: ProtocolConfig | None = None, models=MODELS
) -> dict[str, CellFields]:
    """Every model restarted from each test row j (its fields and, for the attribute models, the
    attributes of its vehicles) predicting row j + 1 only; returns per model the field whose row
    j + 1 is that prediction (row 0 NaN), to score like :func:`predict_models`' output."""
    cfg = cfg or ProtocolConfig()
    f = test.fields
    n_t, n_x = f.shape
    om, wc = _omega(test, cal.drivers), _cell_w(test, cal.w_by_vehicle)
    fr = _fractions(test, cal.class_names)
    out = {m: [np.full((n_t, n_x), np.nan) for _ in range(3)] for m in models}
    for j in range(n_t - 1):
        for m in models:
            if m in ("gsom", "gsom_inverted"):
                p = predict_fields(
                    macro_model(cal, m),
                    _row_fields(f, j, om),
                    sub=cfg.sub_cells,
                    omega_init="attribute" if m == "gsom" else "inverted",
                )
            elif m == "arz_neural":
                p = predict_fields(
                    macro_model(cal, m), _row_fields(f, j, wc), sub=cfg.sub_cells, omega_init="attribute"
                )
            elif m in ("arz", "arz_sim", "lwr"):
                p = predict_fields(macro_model(cal, m), _row_fields(f, j), sub=cfg.sub_cells)
            elif m == "lwr_multiclass":
                p = predict_multiclass_fields(cal.multiclass, _row_fields(f, j), fr[:, j], sub=cfg.sub_cells)
            elif m == "constant":
                p = constant_prediction(_row_fields(f, j))
            else:
                p = persistence_prediction(_row_fields(f, j))
            for k, a in enumerate((p.density_vpm, p.speed_mps, p.flow_vps)):
                out[m][k][j + 1] = a[1]
    return {m: CellFields(d, v, q, f.t_edges_s, f.ring_length_m) for m, (d, v, q) in out.items()}


def score_predictions(test: MacroData, preds: dict[str, CellFields]) -> dict[str, dict]:
    """Per model: ``test_{field}_pct`` (the paper's E_Y, RMS of relative errors), ``test_{field}_mean_abs_pct``,
    ``test_{field}_rel_l2_pct`` for density, speed, flow, on the test rows 1.. (scored cells of :mod:`gsom_env.macro.metrics`)."""
    out = {}
    for m, p in preds.items():
        e = field_errors(test.fields, p)
        r = {}
        for k in FIELDS:
            r[f"test_{k}_pct"] = e[k]["E_Y_pct"]
            r[f"test_{k}_mean_abs_pct"] = e[k]["mean_abs_pct"]
            r[f"test_{k}_rel_l2_pct"] = e[k]["rel_l2_pct"]
        r["scored_cells"] = e["cells"]
        out[m] = r
    return out


def arz_admissible_spread(
    cal: Calibration, train: TrainingSet, test: MacroData, cfg: ProtocolConfig, n: int = 5
) -> dict:
    """ARZ's test speed E_Y over the admissible pressures of the fixed-effects fit: gammas of the
    wide range whose residual is within the tolerance of the best there, each with its profiled c."""
    from ..macro.arz_calibration import within_vehicle_profile

    lo, hi = cal.arz.report["admissible_gamma_unbounded"]
    gammas = np.unique(np.geomspace(lo, hi, n)) if hi > lo else np.array([lo])
    e_rho, e_v, e_code, e_t, _ = _entries(train.runs)
    cs, _ = within_vehicle_profile(e_rho, e_v, e_code, e_t, gammas, cal.arz.pressure.rho_m_vpm)
    rho = np.concatenate([d.fields.density_vpm.ravel() for d in train.runs])
    v = np.concatenate([d.fields.speed_mps.ravel() for d in train.runs])
    occ = (rho > 0) & np.isfinite(v)
    init = initial_fields(test)
    errs = []
    for g, c in zip(gammas, cs):
        pres = arz_pressure_from(c, g, cal.arz.pressure.rho_m_vpm)
        pred = predict_fields(arz_model(pres, _arz_w_range(pres, rho[occ], v[occ])), init, sub=cfg.sub_cells)
        errs.append(_speed_ey(test.fields, pred))
    return {
        "gamma": gammas.tolist(),
        "c_mps": [float(x) for x in cs],
        "test_speed_pct": errs,
        "min_pct": float(np.min(errs)),
        "max_pct": float(np.max(errs)),
    }
