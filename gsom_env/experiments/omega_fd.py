"""Abundant-data pipeline (paper Sec. 4): driver attributes -> cell omega -> V(rho, omega).

Datasets: the heterogeneous simulated ring (40 drivers on 800 m, ``hetero_ring``) and the
Arizona ring experiment. For each:

1. driver attributes from the trajectories: OVM calibration (V_f, s0, T) and jerk omega^L
   (``gsom_env.recon.drivers``); on the simulated ring the true parameters are also used
   ("oracle") for comparison;
2. exact Edie cells with per-vehicle X, T; cell omega by DESIGN 2.5;
3. neural FDs V(rho) and V(rho, omega), same random 60 % training cells, paper settings
   (3 x 50, p = 1000, 200 penalty points); E_FD on the 40 % test cells.

Writes ``DIR/omega_fd.json``, ``DIR/table.md``, ``DIR/fd_scatter_omega.png``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from ..recon.attribute import DriverTable, cell_omega
from ..recon.calibrate import CalibrationConfig
from ..recon.drivers import driver_attributes
from ..recon.edie import reconstruct
from ..recon.fd import NeuralFDConfig, fd_error_pct, fit_neural_fd
from .hetero_ring import HeteroRingConfig, simulate_hetero_ring

__all__ = ["OmegaFDConfig", "run_omega_fd", "PAPER_E_FD_PCT"]

PAPER_E_FD_PCT = 12.2  # V(rho, omega) on the paper's Ring data


@dataclass
class OmegaFDConfig:
    epochs: int = 50_000
    generations: int = 500
    sim_cell_dx_m: float = 40.0
    sim_cell_dt_s: float = 20.0
    arizona_cell_dx_m: float = 52.0  # a fifth of the ring: smaller cells catch a stopped wave phase
    arizona_cell_dt_s: float = 30.0  # and their near-zero speeds dominate the relative error E_FD
    warmup_s: float = 300.0
    seed: int = 0

    @classmethod
    def quick(cls) -> "OmegaFDConfig":
        return cls(epochs=3000, generations=100)


def _fit_pair(rho, v, omega, cfg: OmegaFDConfig, progress: bool):
    ok = np.isfinite(omega) & np.isfinite(v)
    rho, v, omega = rho[ok], v[ok], omega[ok]
    train = np.zeros(rho.size, dtype=bool)
    train[np.random.default_rng(cfg.seed).permutation(rho.size)[: int(round(0.6 * rho.size))]] = True
    out = {}
    fds = {}
    for name, inputs in (("V(rho)", 1), ("V(rho,omega)", 2)):
        fd = fit_neural_fd(rho, v, omega if inputs == 2 else None,
                           NeuralFDConfig(inputs=inputs, epochs=cfg.epochs, seed=cfg.seed), train_mask=train,
                           progress=progress)
        err, n = fd_error_pct(fd, rho[~train], v[~train], omega[~train] if inputs == 2 else None)
        out[name] = {"E_FD_test_pct": err, "E_FD_train_pct": fd.report.train_error_pct, "test_cells": n,
                     "constraints_ok": fd.report.ok, "neg_speed_fraction": fd.report.neg_speed_fraction,
                     "nonconcave_fraction": fd.report.nonconcave_fraction}
        fds[name] = fd
    return out, fds, (rho, v, omega)


def run_omega_fd(out_dir, cfg: OmegaFDConfig | None = None, *, data_dir=None, progress: bool = True) -> dict:
    cfg = cfg or OmegaFDConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    calib = CalibrationConfig(generations=cfg.generations, seed=cfg.seed)
    results, scatter = {}, {}
    jobs = ["sim_ring", "arizona_ring"]
    for name in tqdm(jobs, desc="omega/FD datasets", disable=not progress):
        if name == "sim_ring":
            ring = simulate_hetero_ring(HeteroRingConfig())
            table = ring.table[ring.table["time_s"] >= cfg.warmup_s].reset_index(drop=True)
            table.attrs = dict(ring.table.attrs)
            dx, dt = cfg.sim_cell_dx_m, cfg.sim_cell_dt_s
        else:
            try:
                from ..datasets import load_arizona_ring

                data = load_arizona_ring(data_dir)
            except FileNotFoundError as err:
                results[name] = {"skipped": str(err)}
                continue
            table = data.table
            dx, dt = cfg.arizona_cell_dx_m, cfg.arizona_cell_dt_s
        drivers = driver_attributes(table, calibration=calib, resample_dt_s=0.1, progress=progress)
        cells = reconstruct(table, dx_m=dx, dt_s=dt, per_vehicle=True)
        ids = cells.per_vehicle.vehicle_ids
        variants = {"calibrated": drivers}
        if name == "sim_ring":
            truth = ring.drivers.merge(drivers[["vehicle_id", "omega_L"]], on="vehicle_id")
            variants["oracle"] = truth
        res = {"cells": int((cells.total_time_s > 0).sum()), "cell_dx_m": dx, "cell_dt_s": dt,
               "drivers_calibrated": int((drivers["calib_status"] == "ok").sum()),
               "drivers_median_E_s_pct": float(drivers["E_s_pct"].median()),
               "omega_L_median": float(drivers["omega_L"].median())}
        for label, dtab in variants.items():
            omega = cell_omega(cells, DriverTable.from_frame(dtab, ids)).omega.ravel()
            occ = cells.total_time_s.ravel() > 0
            fit, fds, pts = _fit_pair(cells.density_vpm.ravel()[occ], cells.speed_mps.ravel()[occ], omega[occ], cfg,
                                      progress)
            r1, r2 = fit["V(rho)"]["E_FD_test_pct"], fit["V(rho,omega)"]["E_FD_test_pct"]
            res[label] = {**fit, "reduction_pct": 100 * (1 - r2 / r1)}
            if label == "calibrated":
                scatter[name] = (pts, fds)
        results[name] = res
    (out / "omega_fd.json").write_text(json.dumps({"config": asdict(cfg), "results": results}, indent=2))
    _plot(scatter, out / "fd_scatter_omega.png")
    _table(results, out / "table.md")
    return results


def _plot(scatter: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not scatter:
        return
    fig, axes = plt.subplots(len(scatter), 2, figsize=(12, 4.4 * len(scatter)), squeeze=False)
    for row, (name, ((rho, v, omega), fds)) in zip(axes, scatter.items()):
        sc = row[0].scatter(rho * 1000, rho * v * 3600, c=omega, s=8, cmap="coolwarm")
        row[1].scatter(rho * 1000, v * 3.6, c=omega, s=8, cmap="coolwarm")
        grid = np.linspace(rho.min(), rho.max(), 200)
        row[1].plot(grid * 1000, fds["V(rho)"](grid) * 3.6, "k-", lw=2, label="V(rho)")
        for q in (10, 50, 90):
            w = np.percentile(omega, q)
            row[1].plot(grid * 1000, fds["V(rho,omega)"](grid, np.full_like(grid, w)) * 3.6, "--", lw=1.3,
                        label=f"V(rho, omega={w:.1f})")
        row[0].set_title(f"{name}: flow-density, coloured by omega")
        row[1].set_title(f"{name}: speed-density and fitted FDs")
        row[0].set_xlabel("density (veh/km)")
        row[1].set_xlabel("density (veh/km)")
        row[0].set_ylabel("flow (veh/h)")
        row[1].set_ylabel("speed (km/h)")
        row[1].legend(fontsize=8)
        fig.colorbar(sc, ax=row[0], label="omega (m/s)")
        for ax in row:
            ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _table(results: dict, path: Path) -> None:
    lines = ["# Cell attribute omega and neural FDs (abundant-data pipeline)", "",
             "E_FD (%) on the 40 % test cells; same training cells for both FDs.", "",
             "| dataset | attributes | cells | V(rho) | V(rho, omega) | reduction | constraints ok |", "|---|---|---|---|---|---|---|"]
    for name, res in results.items():
        if "skipped" in res:
            lines.append(f"| {name} | skipped: {res['skipped']} | | | | | |")
            continue
        for label in ("calibrated", "oracle"):
            if label not in res:
                continue
            r = res[label]
            lines.append(f"| {name} | {label} | {res['cells']} | {r['V(rho)']['E_FD_test_pct']:.2f} | "
                         f"{r['V(rho,omega)']['E_FD_test_pct']:.2f} | {r['reduction_pct']:.0f} % | "
                         f"{r['V(rho)']['constraints_ok'] and r['V(rho,omega)']['constraints_ok']} |")
    lines += ["", f"Paper (Ring data): V(rho, omega) E_FD = {PAPER_E_FD_PCT} %.", "",
              "Notes: on the Arizona ring no vehicle exceeds 6 m/s, so the calibrated V_f of most drivers sits at "
              "their top speed and a few are unidentifiable (up to the 50 m/s bound); the cell omega of DESIGN 2.5 "
              "starts from the mean V_f of the cell's drivers and inherits that noise. On the simulated ring the "
              "'oracle' rows use the true V_f, s0, T (omega^L from jerk) as a reference.", "",
              "![FD scatter coloured by omega](fd_scatter_omega.png)"]
    path.write_text("\n".join(lines) + "\n")
