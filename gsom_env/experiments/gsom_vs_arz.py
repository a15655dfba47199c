"""Wave propagation: GSOM vs ARZ vs LWR, and two trivial predictors, against trajectory data (paper
Sec. 3 table, DESIGN 2.4).

Datasets (:data:`DATASETS`):

- ``sim_ring``: the heterogeneous simulated ring (40 drivers, 800 m), 40 m x 20 s cells after the
  300 s warm-up. Its drivers are string-unstable: stop-and-go waves that no first-order-in-speed
  model started from one cell row can keep (see the constant predictor beside the models).
- ``arizona_ring``: Stern et al. (2018) experiment A, cells of L / 5 = 52.02 m (they divide the
  260.095 m ring) x 30 s, over the steady part of the recording
  (:func:`gsom_env.experiments.ring_data.steady_window`: [30 s, 390 s], after the start-up whose
  first rows crawl at 0.2-2.3 m/s against about 3 m/s later).
- ``hetero_platoon_ring``: string-stable mixed platoons of HV / AV1 / AV2 released from a
  non-uniform start (:mod:`gsom_env.experiments.hetero_platoon`), 75 m x 10 s cells: the case
  where driver-attached heterogeneity persists and dominates the density variance, so a model
  whose attribute rides with the vehicles has something to predict.

For each dataset, from the same Edie cells (per-vehicle X, T):

- GSOM (headline, the paper's initial condition): a neural V(rho, omega) fitted on all cells with
  the cell omega from driver attributes (DESIGN 2.5); the run starts from the observed omega of
  row 0. Driver attributes: calibrated OVM (V_f, s0, T; DESIGN 2.2) and jerk omega^L on the two
  recordings; on the platoon ring the simulation's own attributes with the jerk omega^L (V_f is
  not identifiable there: no vehicle comes near its free speed). Variant ``gsom_inverted``:
  omega inverted from the FD so that V(rho, omega) is row 0's observed speed;
- ARZ: V = w - p(rho), p = v_ref (rho / rho_m)^gamma fitted to the cells inside physical bounds
  (``gsom_env.macro.models.fit_arz_pressure``; fit and active bounds reported), w = v + p(rho);
- LWR: neural V(rho) fitted on all cells;
- ``constant``: row 0's ring means everywhere; ``persistence``: row 0 held
  (``gsom_env.macro.compare``).

Every model starts at the mid-time of row 0 and predicts all later rows on the same grid (4
solver cells per Edie cell, Godunov, CFL 0.9). Errors on rows 1.. (:mod:`gsom_env.macro.metrics`):
the paper's mean of pointwise relative errors E_Y and the relative L2 error, for density, speed
and flow; rolling-origin errors (restart from every row, predict H rows) beside them.

Writes ``DIR/errors.json`` (or ``--json``): ``{dataset: {model: {"density", "speed", "flow"
(E_Y, %), "density_rel_l2", "speed_rel_l2", "flow_rel_l2" (%)}}}`` for the models ``gsom``,
``gsom_inverted``, ``arz``, ``lwr``, ``constant``, ``persistence``; ``DIR/details.json``
(fits, windows, rolling errors, the verdicts), ``DIR/table.md``, ``DIR/errors.png`` and
``DIR/space_time_{dataset}_{model}.png``, all written atomically.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from ..fileio import atomic_path, write_json_atomic, write_text_atomic
from ..macro.compare import (
    CellFields,
    constant_prediction,
    persistence_prediction,
    plot_space_time,
    predict_fields,
)
from ..macro.metrics import FIELDS, field_errors
from ..macro.models import arz_model, fit_arz_pressure, gsom_model, lwr_model
from ..recon.attribute import DriverTable, cell_omega
from ..recon.edie import reconstruct
from ..recon.fd import NeuralFDConfig, fit_neural_fd
from .hetero_platoon import (
    HeteroPlatoonConfig,
    heterogeneity_share,
    simulate_hetero_platoon,
)
from .hetero_ring import HeteroRingConfig, simulate_hetero_ring
from .ring_data import load_ring, ring_cell_width, steady_window, whole_rows_end
from .runtime import pin_torch_threads

__all__ = [
    "DATASETS",
    "MODELS",
    "PAPER",
    "GsomArzConfig",
    "MacroCase",
    "evaluate_case",
    "prepare_case",
    "rolling_errors",
    "run_gsom_vs_arz",
]

PAPER = {"arz": (30.86, 30.18, 15.06), "gsom": (25.77, 24.36, 14.09), "improvement": (17.5, 19.3, 6.4)}
MODELS = ("gsom", "gsom_inverted", "arz", "lwr", "constant", "persistence")
MACRO = ("gsom", "gsom_inverted", "arz", "lwr")
DATASETS = ("sim_ring", "arizona_ring", "hetero_platoon_ring")


@dataclass
class GsomArzConfig:
    fd_epochs: int = 50_000
    fd_learning_rate_final_factor: float = 0.03  # NeuralFDConfig default (tuned for 50 000 epochs)
    # the platoon ring's V(rho, omega) has three clusters of omega with their own slopes; its GSOM
    # speed error falls with training (measured, E_Y / rel. L2 %: 3000 epochs 10.1 / 12.1, 4000
    # 7.9 / 10.5, 6000 5.4 / 7.7, 8000 4.0 / 6.3, 12 000 3.0 / 5.1; the constant predictor 10.5 / 11.9)
    platoon_fd_epochs: int = 50_000
    generations: int = 500
    sub_cells: int = 4
    sim_cell_dx_m: float = 40.0
    sim_cell_dt_s: float = 20.0
    arizona_cells: int = 5
    arizona_cell_dt_s: float = 30.0
    platoon: HeteroPlatoonConfig = field(default_factory=HeteroPlatoonConfig)
    platoon_cell_dx_m: float = 75.0
    platoon_cell_dt_s: float = 10.0
    horizons: tuple[int, ...] = (1, 3)
    datasets: tuple[str, ...] = DATASETS
    seed: int = 0

    @classmethod
    def quick(cls) -> GsomArzConfig:
        return cls(fd_epochs=3000, fd_learning_rate_final_factor=0.3, platoon_fd_epochs=8000, generations=100)


@dataclass
class MacroCase:
    """One dataset ready for the models: observed fields with the attribute omega, cells, facts."""

    name: str
    obs: CellFields
    cells: Any  # recon.edie.Cells (per_vehicle=True)
    drivers: pd.DataFrame
    facts: dict


def _drivers_calibrated(table, cfg: GsomArzConfig, progress: bool) -> tuple[pd.DataFrame, dict]:
    from ..recon.calibrate import CalibrationConfig
    from ..recon.drivers import driver_attributes

    drivers = driver_attributes(
        table,
        calibration=CalibrationConfig(generations=cfg.generations, seed=cfg.seed),
        resample_dt_s=0.1,
        progress=progress,
    )
    has = np.isfinite(drivers["v_free_mps"].to_numpy(float)) & np.isfinite(drivers["omega_L"].to_numpy(float))
    return drivers, {
        "source": f"calibrated OVM ({cfg.generations} generations) + jerk omega^L",
        "drivers": len(drivers),
        "drivers_with_attributes": int(has.sum()),
        "calib_status": {str(k): int(v) for k, v in drivers["calib_status"].value_counts().items()},
        "median_E_s_pct": float(drivers.loc[has, "E_s_pct"].median()) if has.any() else float("nan"),
    }


def prepare_case(name: str, cfg: GsomArzConfig, data_dir=None, *, progress: bool = False) -> MacroCase:
    """Trajectories -> driver attributes -> Edie cells with the cell omega (DESIGN 2.5)."""
    ring: Any = None  # the simulated ring (HeteroRing or HeteroPlatoonRing), where there is one
    from ..recon.jerk import jerk_attributes

    facts: dict = {}
    if name == "sim_ring":
        ring = simulate_hetero_ring(HeteroRingConfig())
        table = ring.table[ring.table["time_s"] >= ring.config.warmup_s].reset_index(drop=True)
        table.attrs = dict(ring.table.attrs)
        L = float(ring.config.ring_length_m)
        dx, dt = ring_cell_width(L, cfg.sim_cell_dx_m), cfg.sim_cell_dt_s
        t0 = float(table["time_s"].min())
        t1 = whole_rows_end(t0, float(table["time_s"].max()), dt)
        drivers, facts["drivers"] = _drivers_calibrated(table, cfg, progress)
        facts["window_s"] = [t0, t1]
        facts["window_reason"] = f"after the {ring.config.warmup_s:g} s warm-up"
    elif name == "arizona_ring":
        table, L, facts["loader"] = load_ring("arizona_ring", data_dir)
        start, stop = steady_window(table)
        dx, dt = L / cfg.arizona_cells, cfg.arizona_cell_dt_s
        t0, t1 = start, whole_rows_end(start, stop, dt)
        table = table[(table["time_s"] >= t0) & (table["time_s"] <= t1)].reset_index(drop=True)
        table.attrs["ring_length_m"] = L
        drivers, facts["drivers"] = _drivers_calibrated(table, cfg, progress)
        facts["window_s"] = [t0, t1]
        facts["window_reason"] = (
            f"steady part [{start:g}, {stop:g}] s (ring-mean speed >= 90 % of its median in 10 s "
            f"windows: start-up and final stop excluded), whole {dt:g} s rows"
        )
    elif name == "hetero_platoon_ring":
        ring = simulate_hetero_platoon(cfg.platoon)
        table, L = ring.table, float(cfg.platoon.ring_length_m)
        dx, dt = ring_cell_width(L, cfg.platoon_cell_dx_m), cfg.platoon_cell_dt_s
        t0 = float(table["time_s"].min())
        t1 = whole_rows_end(t0, float(table["time_s"].max()), dt)
        jerk = jerk_attributes(table)
        drivers = ring.drivers.merge(jerk[["vehicle_id", "omega_L", "jerk_status"]], on="vehicle_id", how="left")
        facts["drivers"] = {
            "source": "the simulation's V_f, s0, T, length + jerk omega^L",
            "jerk_ok": int((drivers["jerk_status"] == "ok").sum()),
            "drivers": len(drivers),
        }
        facts["window_s"] = [t0, t1]
        facts["window_reason"] = "from the release"
        facts["platoon_ring"] = {
            "v_star_mps": ring.v_star_mps,
            "initial_platoon_speeds_mps": list(ring.initial_speeds_mps),
            "long_wave_growth_ring": ring.ring_growth,
            "long_wave_growth_platoons": list(ring.platoon_growth),
            "config": asdict(cfg.platoon),
        }
    else:
        raise ValueError(f"unknown dataset {name!r}; known: {list(DATASETS)}")
    cells = reconstruct(table, dx_m=dx, dt_s=dt, t0_s=t0, t1_s=t1, ring_length_m=L, per_vehicle=True)
    if abs(cells.grid.shape[1] * dx - L) > 1e-6 * L:
        raise RuntimeError(f"{name}: the cell width {dx} m does not divide the ring {L} m")
    assert cells.per_vehicle is not None  # reconstructed per vehicle above
    om = cell_omega(cells, DriverTable.from_frame(drivers, cells.per_vehicle.vehicle_ids)).omega
    obs = CellFields(cells.density_vpm, cells.speed_mps, cells.flow_vps, cells.grid.t_edges_s, L, om)
    facts.update(
        {
            "grid": list(cells.grid.shape),
            "cell_dx_m": dx,
            "cell_dt_s": dt,
            "ring_length_m": L,
            "cells": int((cells.total_time_s > 0).sum()),
            "cells_with_omega": int(np.isfinite(om).sum()),
        }
    )
    if name == "hetero_platoon_ring":
        facts["heterogeneity"] = heterogeneity_share(cells, drivers, ring.v_star_mps)
    return MacroCase(name, obs, cells, drivers, facts)


def _errors(obs: CellFields, pred: CellFields, rows=slice(1, None)) -> dict:
    e = field_errors(obs, pred, rows)
    out = {k: e[k]["E_Y_pct"] for k in FIELDS}
    out.update({f"{k}_rel_l2": e[k]["rel_l2_pct"] for k in FIELDS})
    return out


def _slice(f: CellFields, j: int, h: int) -> CellFields:
    sl = slice(j, j + h + 1)
    return CellFields(
        f.density_vpm[sl],
        f.speed_mps[sl],
        f.flow_vps[sl],
        f.t_edges_s[j : j + h + 2],
        f.ring_length_m,
        None if f.omega is None else f.omega[sl],
    )


def rolling_errors(predict, obs: CellFields, horizon: int) -> dict:
    """Mean over start rows j of the errors predicting rows j+1..j+horizon from row j;
    ``predict(part) -> CellFields`` runs one model on the sliced fields."""
    acc: dict[str, list[float]] = {
        k: [] for k in ("density", "speed", "flow", "density_rel_l2", "speed_rel_l2", "flow_rel_l2")
    }
    for j in range(obs.shape[0] - horizon):
        part = _slice(obs, j, horizon)
        e = _errors(part, predict(part))
        for k, values in acc.items():
            values.append(e[k])
    return {k: float(np.mean(v)) for k, v in acc.items()}


def evaluate_case(
    case: MacroCase, cfg: GsomArzConfig, out: Path | None = None, *, progress: bool = False
) -> tuple[dict, dict]:
    """Fit the FDs and the pressure, run every model; (errors per model, details)."""
    obs, cells = case.obs, case.cells
    occ = cells.total_time_s > 0
    assert obs.omega is not None  # prepare_case sets the attribute omega
    ok = occ & np.isfinite(obs.omega)
    rho, v, om = cells.density_vpm[ok], cells.speed_mps[ok], obs.omega[ok]
    epochs = cfg.platoon_fd_epochs if case.name == "hetero_platoon_ring" else cfg.fd_epochs
    fd_cfg = NeuralFDConfig(
        epochs=epochs, seed=cfg.seed, train_fraction=1.0, learning_rate_final_factor=cfg.fd_learning_rate_final_factor
    )
    pin_torch_threads()  # after a calibration numba's OpenMP pool has reset it (see .runtime)
    fd2 = fit_neural_fd(rho, v, om, replace(fd_cfg, inputs=2), progress=progress)
    fd1 = fit_neural_fd(
        cells.density_vpm[occ], cells.speed_mps[occ], None, replace(fd_cfg, inputs=1), progress=progress
    )
    pres, pres_report = fit_arz_pressure(cells.density_vpm[occ], cells.speed_mps[occ])
    w_arz = cells.speed_mps[occ] + pres(cells.density_vpm[occ])
    models = {
        "gsom": gsom_model(fd2),
        "arz": arz_model(pres, (float(w_arz.min()), float(w_arz.max()))),
        "lwr": lwr_model(fd1),
    }
    sub = cfg.sub_cells
    runners = {
        "gsom": lambda f: predict_fields(models["gsom"], f, sub=sub, omega_init="attribute"),
        "gsom_inverted": lambda f: predict_fields(models["gsom"], f, sub=sub, omega_init="inverted"),
        "arz": lambda f: predict_fields(models["arz"], f, sub=sub),
        "lwr": lambda f: predict_fields(models["lwr"], f, sub=sub),
        "constant": constant_prediction,
        "persistence": persistence_prediction,
    }
    errors, preds = {}, {}
    for m in MODELS:
        preds[m] = runners[m](obs)
        errors[m] = _errors(obs, preds[m])
    scored = field_errors(obs, preds["constant"])
    best = min(MACRO, key=lambda m: errors[m]["speed"])
    best_l2 = min(MACRO, key=lambda m: errors[m]["speed_rel_l2"])
    det = {
        **case.facts,
        "scored_cells": scored["cells"],
        "cells_below_speed_floor": scored["cells_below_speed_floor"],
        "fd": {
            "V(rho,omega)": {**fd2.report.as_dict(), "epochs": epochs, "omega_range": list(fd2.omega_range or ())},
            "V(rho)": {**fd1.report.as_dict(), "epochs": epochs},
        },
        "arz_pressure": pres_report,
        "tabulation": {k: m.info.get("tabulation") for k, m in models.items() if "tabulation" in m.info},
        "best_macro_speed": {
            "E_Y": best,
            "rel_l2": best_l2,
            "ratio_to_constant_E_Y": errors[best]["speed"] / errors["constant"]["speed"],
            "ratio_to_constant_rel_l2": errors[best_l2]["speed_rel_l2"] / errors["constant"]["speed_rel_l2"],
        },
        "gsom_vs_arz": {k: 100 * (1 - errors["gsom"][k] / errors["arz"][k]) for k in errors["gsom"]},
        "rolling": {
            f"H{h}": {m: rolling_errors(runners[m], obs, h) for m in MODELS if m != "constant"}
            for h in tqdm(cfg.horizons, desc=f"{case.name}: rolling origin", disable=not progress, leave=False)
        },
    }
    if out is not None:
        for m in ("gsom", "arz", "lwr", "constant"):
            plot_space_time(obs, preds[m], out / f"space_time_{case.name}_{m}.png", title=f"{case.name}: {m}")
    return errors, det


def run_gsom_vs_arz(
    out_dir, cfg: GsomArzConfig | None = None, *, json_out=None, data_dir=None, progress: bool = True
) -> dict:
    """Run every dataset of ``cfg.datasets``; write the JSON, details, table and figures."""
    cfg = cfg or GsomArzConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    json_out = Path(json_out) if json_out is not None else out / "errors.json"
    unknown = [d for d in cfg.datasets if d not in DATASETS]
    if unknown:
        raise ValueError(f"unknown dataset(s) {unknown}; known: {list(DATASETS)}")
    errors: dict[str, Any] = {}
    details: dict[str, Any] = {"config": asdict(cfg), "data_dir": None if data_dir is None else str(data_dir)}
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for name in tqdm(cfg.datasets, desc="GSOM vs ARZ datasets", disable=not progress):
        w, c = time.perf_counter(), time.process_time()
        try:
            case = prepare_case(name, cfg, data_dir, progress=progress)
        except FileNotFoundError as err:
            details[name] = {"skipped": str(err)}
            continue
        prep = {"wall_s": time.perf_counter() - w, "cpu_s": time.process_time() - c}
        errors[name], details[name] = evaluate_case(case, cfg, out, progress=progress)
        details[name]["timing"] = {
            "prepare": prep,
            "total": {"wall_s": time.perf_counter() - w, "cpu_s": time.process_time() - c},
        }
    details["timing"] = {"wall_s": time.perf_counter() - wall0, "cpu_s": time.process_time() - cpu0}
    write_json_atomic(json_out, errors)
    write_json_atomic(out / "details.json", details, default=_json_default)
    _table(errors, details, out / "table.md")
    _plot(errors, out / "errors.png")
    return errors


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _triple(e: dict, suffix: str = "") -> str:
    return " / ".join(f"{e[k + suffix]:.2f}" for k in FIELDS)


def _table(errors: dict, details: dict, path: Path) -> None:
    lines = [
        "# Wave propagation: GSOM vs ARZ vs LWR, and trivial predictors (paper Sec. 3)",
        "",
        (
            "From the first cell row on, same grid. E_Y = mean of pointwise relative errors (the paper's metric), "
            "rel. L2 = ||pred - obs|| / ||obs||; density / speed / flow, %, on occupied cells with an observed "
            "speed >= 0.5 m/s. GSOM starts from the observed driver-attribute omega (the paper's initial "
            "condition); gsom_inverted from omega inverted so that V(rho, omega) is row 0's speed. constant: row "
            "0's ring means everywhere; persistence: row 0 held."
        ),
        "",
    ]
    for name, by_model in errors.items():
        d = details[name]
        lines += [
            f"## {name}",
            "",
            (
                f"Grid {d['grid'][0]} rows x {d['grid'][1]} cells of {d['cell_dx_m']:.3f} m x {d['cell_dt_s']:g} s, "
                f"window {d['window_s'][0]:g}-{d['window_s'][1]:g} s ({d['window_reason']}); drivers: "
                f"{d['drivers']['source']}; {d['scored_cells']} scored cells."
            ),
            "",
            "| model | E_Y density / speed / flow % | rel. L2 density / speed / flow % |",
            "|---|---|---|",
        ]
        for m in MODELS:
            lines.append(f"| {m} | {_triple(by_model[m])} | {_triple(by_model[m], '_rel_l2')} |")
        g = d["gsom_vs_arz"]
        b = d["best_macro_speed"]
        p = d["arz_pressure"]
        verdict = "beats" if by_model["gsom"]["speed"] < by_model["arz"]["speed"] else "does not beat"
        lines += [
            "",
            (
                f"GSOM vs ARZ (E_Y): {g['density']:.1f} / {g['speed']:.1f} / {g['flow']:.1f} % lower error "
                f"(negative: higher); GSOM {verdict} ARZ on speed. Best macro model on speed: {b['E_Y']} "
                f"({b['ratio_to_constant_E_Y']:.2f} x the constant predictor, E_Y; {b['rel_l2']} "
                f"{b['ratio_to_constant_rel_l2']:.2f} x, rel. L2)."
            ),
            (
                f"ARZ pressure p = v_ref (rho / rho_m)^gamma: v_ref = {p['v_ref_mps']:.2f} m/s, rho_m = "
                f"{1000 * p['rho_m_vpm']:.1f} veh/km, gamma = {p['gamma']:.2f} (RMS residual "
                f"{p['rms_residual_mps']:.3f} m/s; active bounds: {', '.join(p['active_bounds']) or 'none'}; "
                f"unbounded fit: v_ref = {p['unbounded']['v_ref_mps']:.1f} m/s, gamma = "
                f"{p['unbounded']['gamma']:.2f}, RMS {p['unbounded']['rms_residual_mps']:.3f} m/s)."
            ),
            (
                f"FD fits: V(rho, omega) E_FD {d['fd']['V(rho,omega)']['train_error_pct']:.2f} %, V(rho) "
                f"{d['fd']['V(rho)']['train_error_pct']:.2f} % on all cells ({d['fd']['V(rho)']['epochs']} epochs)."
            ),
        ]
        if "heterogeneity" in d:
            h = d["heterogeneity"]
            lines.append(
                f"Drivers' equilibrium spacing explains {100 * h['explained_share']:.0f} % of the density "
                f"variance (density CV {h['density_cv']:.3f})."
            )
        lines += [
            "",
            "Rolling origin (restart from every row, predict H rows), E_Y density / speed / flow %:",
            "",
            "| H | " + " | ".join(m for m in MODELS if m != "constant") + " |",
            "|---|" + "---|" * (len(MODELS) - 1),
        ]
        for h, by in d["rolling"].items():
            lines.append(f"| {h[1:]} | " + " | ".join(_triple(by[m]) for m in MODELS if m != "constant") + " |")
        lines += ["", *(f"![{name} {m}](space_time_{name}_{m}.png)" for m in ("gsom", "arz", "lwr", "constant")), ""]
    for name, d in details.items():
        if isinstance(d, dict) and "skipped" in d:
            lines.append(f"{name}: skipped ({d['skipped']})")
    a, g, i = PAPER["arz"], PAPER["gsom"], PAPER["improvement"]
    lines += [
        "",
        "Paper (Ring data, its error metric): ",
        "",
        "| model | density % | speed % | flow % |",
        "|---|---|---|---|",
        f"| ARZ | {a[0]} | {a[1]} | {a[2]} |",
        f"| GSOM | {g[0]} | {g[1]} | {g[2]} |",
        f"| improvement | {i[0]} % | {i[1]} % | {i[2]} % |",
        "",
        "![errors](errors.png)",
    ]
    write_text_atomic(path, "\n".join(lines) + "\n")


def _plot(errors: dict, path: Path) -> None:
    if not errors:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(errors), figsize=(5.2 * len(errors), 3.8), squeeze=False)
    for ax, (name, by_model) in zip(axes[0], errors.items()):
        x = np.arange(len(FIELDS))
        w = 0.8 / len(MODELS)
        for k, m in enumerate(MODELS):
            ax.bar(x + (k - len(MODELS) / 2 + 0.5) * w, [by_model[m][f] for f in FIELDS], w, label=m)
        ax.set_xticks(x, FIELDS)
        ax.set_title(name)
        ax.set_ylabel("E_Y (%)")
        ax.grid(alpha=0.3, axis="y")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
