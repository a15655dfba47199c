"""Abundant-data pipeline (paper Sec. 4): driver attributes -> cell omega -> V(rho, omega).

Datasets: the heterogeneous simulated ring (40 drivers on 800 m, ``hetero_ring``) and the
Arizona ring experiment. For each:

1. driver attributes from the trajectories: OVM calibration (V_f, s0, T) and jerk omega^L
   (``gsom_env.recon.drivers``); on the simulated ring the true parameters are also used
   ("oracle") for comparison;
2. exact Edie cells with per-vehicle X, T, on cells that divide the ring
   (``gsom_env.experiments.ring_data.ring_cell_width``: 40 m on 800 m; L / 5 = 52.019 m on the
   260.095 m Arizona ring, where a 52 m cell left 0.095 m sliver columns) over the steady part of
   the recording (after the simulated ring's warm-up; Arizona: [30 s, 390 s], the start-up and
   the final stop excluded, whole 30 s rows);
3. neural FDs V(rho) and V(rho, omega), same random 60 % training cells, paper settings
   (3 x 50, p = 1000, 200 penalty points). Reported: E_FD on the 40 % test cells, and E_FD over
   all cells (training and test, the paper's figure) of the same fits; on the Arizona ring (about
   60 cells) the test figure depends on which cells the split leaves out, so the fit is repeated
   for ``split_seeds`` and the spread is reported.

Writes ``DIR/omega_fd.json``, ``DIR/table.md``, ``DIR/fd_scatter_omega.png`` (atomically).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..fileio import atomic_path, write_json_atomic, write_text_atomic
from ..recon.attribute import DriverTable, cell_omega
from ..recon.calibrate import CalibrationConfig
from ..recon.drivers import driver_attributes
from ..recon.edie import reconstruct
from ..recon.fd import NeuralFDConfig, fd_error_pct, fit_neural_fd
from .hetero_ring import HeteroRingConfig, simulate_hetero_ring
from .ring_data import load_ring, ring_cell_width, steady_window, whole_rows_end
from .runtime import pin_torch_threads

__all__ = ["PAPER_E_FD_PCT", "OmegaFDConfig", "run_omega_fd"]

PAPER_E_FD_PCT = 12.2  # V(rho, omega) on the paper's Ring data


@dataclass
class OmegaFDConfig:
    epochs: int = 50_000
    generations: int = 500
    sim_cell_dx_m: float = 40.0
    sim_cell_dt_s: float = 20.0
    arizona_cells: int = 5  # cells of L / 5 = 52.02 m: smaller cells catch a stopped wave phase
    arizona_cell_dt_s: float = 30.0  # and their near-zero speeds dominate the relative error E_FD
    warmup_s: float = 300.0
    split_seeds: tuple[int, ...] = (0, 1, 2, 3, 4)  # Arizona: the split's effect on the test E_FD
    datasets: tuple[str, ...] = ("sim_ring", "arizona_ring")
    seed: int = 0

    @classmethod
    def quick(cls) -> OmegaFDConfig:
        return cls(epochs=3000, generations=100, split_seeds=(0, 1, 2))


def _fit_pair(rho, v, omega, cfg: OmegaFDConfig, progress: bool, seed: int | None = None):
    """V(rho) and V(rho, omega) on the same random 60 % of the cells; E_FD on the test cells and on all."""
    seed = cfg.seed if seed is None else seed
    pin_torch_threads()  # after a calibration numba's OpenMP pool has reset it (see .runtime)
    ok = np.isfinite(omega) & np.isfinite(v)
    rho, v, omega = rho[ok], v[ok], omega[ok]
    train = np.zeros(rho.size, dtype=bool)
    train[np.random.default_rng(seed).permutation(rho.size)[: round(0.6 * rho.size)]] = True
    out = {}
    fds = {}
    for name, inputs in (("V(rho)", 1), ("V(rho,omega)", 2)):
        fd = fit_neural_fd(
            rho,
            v,
            omega if inputs == 2 else None,
            NeuralFDConfig(inputs=inputs, epochs=cfg.epochs, seed=seed),
            train_mask=train,
            progress=progress,
        )
        om = omega if inputs == 2 else None
        err, n = fd_error_pct(fd, rho[~train], v[~train], None if om is None else om[~train])
        err_all, n_all = fd_error_pct(fd, rho, v, om)
        out[name] = {
            "E_FD_test_pct": err,
            "E_FD_all_cells_pct": err_all,
            "E_FD_train_pct": fd.report.train_error_pct,
            "test_cells": n,
            "all_cells": n_all,
            "constraints_ok": fd.report.ok,
            "neg_speed_fraction": fd.report.neg_speed_fraction,
            "nonconcave_fraction": fd.report.nonconcave_fraction,
        }
        fds[name] = fd
    return out, fds, (rho, v, omega)


def _dataset(name: str, cfg: OmegaFDConfig, data_dir):
    """(table, dx, dt, t0, t1, facts, ring) of a dataset (ring: the simulated one, else None)."""
    if name == "sim_ring":
        ring = simulate_hetero_ring(HeteroRingConfig())
        table = ring.table[ring.table["time_s"] >= cfg.warmup_s].reset_index(drop=True)
        table.attrs = dict(ring.table.attrs)
        L = float(ring.config.ring_length_m)
        t0 = float(table["time_s"].min())
        t1 = whole_rows_end(t0, float(table["time_s"].max()), cfg.sim_cell_dt_s)
        return (
            table,
            ring_cell_width(L, cfg.sim_cell_dx_m),
            cfg.sim_cell_dt_s,
            t0,
            t1,
            {"window_reason": f"after the {cfg.warmup_s:g} s warm-up"},
            ring,
        )
    if name != "arizona_ring":
        raise ValueError(f"unknown dataset {name!r}; known: ['sim_ring', 'arizona_ring']")
    table, L, _ = load_ring("arizona_ring", data_dir)
    start, stop = steady_window(table)
    t1 = whole_rows_end(start, stop, cfg.arizona_cell_dt_s)
    table = table[(table["time_s"] >= start) & (table["time_s"] <= t1)].reset_index(drop=True)
    table.attrs["ring_length_m"] = L
    return (
        table,
        L / cfg.arizona_cells,
        cfg.arizona_cell_dt_s,
        start,
        t1,
        {"window_reason": f"steady part [{start:g}, {stop:g}] s: start-up and final stop excluded"},
        None,
    )


def run_omega_fd(out_dir, cfg: OmegaFDConfig | None = None, *, data_dir=None, progress: bool = True) -> dict:
    cfg = cfg or OmegaFDConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    calib = CalibrationConfig(generations=cfg.generations, seed=cfg.seed)
    results, scatter = {}, {}
    for name in tqdm(cfg.datasets, desc="omega/FD datasets", disable=not progress):
        try:
            table, dx, dt, t0, t1, facts, ring = _dataset(name, cfg, data_dir)
        except FileNotFoundError as err:
            results[name] = {"skipped": str(err)}
            continue
        drivers = driver_attributes(table, calibration=calib, resample_dt_s=0.1, progress=progress)
        cells = reconstruct(table, dx_m=dx, dt_s=dt, t0_s=t0, t1_s=t1, per_vehicle=True)
        L = cells.grid.ring_length_m
        assert L is not None and cells.per_vehicle is not None  # a ring, reconstructed per vehicle
        if abs(cells.grid.shape[1] * dx - L) > 1e-6 * L:
            raise RuntimeError(f"{name}: the cell width {dx} m does not divide the ring {L} m")
        ids = cells.per_vehicle.vehicle_ids
        variants = {"calibrated": drivers}
        if ring is not None:
            variants["oracle"] = ring.drivers.merge(drivers[["vehicle_id", "omega_L"]], on="vehicle_id")
        widths = np.diff(cells.grid.x_edges_m)
        res = {
            "cells": int((cells.total_time_s > 0).sum()),
            "grid": list(cells.grid.shape),
            "cell_dx_m": dx,
            "cell_width_range_m": [float(widths.min()), float(widths.max())],
            "cell_dt_s": dt,
            "window_s": [t0, t1],
            **facts,
            "drivers_calibrated": int((drivers["calib_status"] == "ok").sum()),
            "calib_status": {str(k): int(v) for k, v in drivers["calib_status"].value_counts().items()},
            "drivers_median_E_s_pct": float(drivers["E_s_pct"].median()),
            "omega_L_median": float(drivers["omega_L"].median()),
        }
        occ = cells.total_time_s.ravel() > 0
        rho_c, v_c = cells.density_vpm.ravel()[occ], cells.speed_mps.ravel()[occ]
        for label, dtab in variants.items():
            omega = cell_omega(cells, DriverTable.from_frame(dtab, ids)).omega.ravel()[occ]
            fit, fds, pts = _fit_pair(rho_c, v_c, omega, cfg, progress)
            r1, r2 = fit["V(rho)"]["E_FD_test_pct"], fit["V(rho,omega)"]["E_FD_test_pct"]
            res[label] = {**fit, "reduction_pct": 100 * (1 - r2 / r1)}
            if label == "calibrated":
                scatter[name] = (pts, fds)
                if name == "arizona_ring" and len(cfg.split_seeds) > 1:
                    res[label]["split_seeds"] = _split_spread(rho_c, v_c, omega, cfg, progress, {cfg.seed: fit})
        results[name] = res
    write_json_atomic(out / "omega_fd.json", {"config": asdict(cfg), "results": results})
    _plot(scatter, out / "fd_scatter_omega.png")
    _table(results, out / "table.md")
    return results


def _split_spread(rho, v, omega, cfg: OmegaFDConfig, progress: bool, done: dict | None = None) -> dict:
    """Test and all-cells E_FD of both FDs for every seed of ``cfg.split_seeds`` (min, max, per seed);
    ``done`` holds fits already made, by seed."""
    done = done or {}
    per = {s: done[s] if s in done else _fit_pair(rho, v, omega, cfg, progress, seed=s)[0] for s in cfg.split_seeds}
    out = {}
    for fd in ("V(rho)", "V(rho,omega)"):
        for k in ("E_FD_test_pct", "E_FD_all_cells_pct"):
            vals = [per[s][fd][k] for s in cfg.split_seeds]
            out[f"{fd} {k}"] = {"min": float(np.min(vals)), "max": float(np.max(vals)), "per_seed": vals}
    return out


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
            row[1].plot(
                grid * 1000,
                fds["V(rho,omega)"](grid, np.full_like(grid, w)) * 3.6,
                "--",
                lw=1.3,
                label=f"V(rho, omega={w:.1f})",
            )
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
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _table(results: dict, path: Path) -> None:
    lines = [
        "# Cell attribute omega and neural FDs (abundant-data pipeline)",
        "",
        (
            "E_FD (%) of the same fits on the 40 % test cells and on all cells (the paper's figure); same training "
            "cells for both FDs. Cells divide the ring; start-up excluded."
        ),
        "",
        (
            "| dataset | attributes | cells | V(rho) test / all | V(rho, omega) test / all | reduction (test) | "
            "constraints ok |"
        ),
        "|---|---|---|---|---|---|---|",
    ]
    for name, res in results.items():
        if "skipped" in res:
            lines.append(f"| {name} | skipped: {res['skipped']} | | | | | |")
            continue
        for label in ("calibrated", "oracle"):
            if label not in res:
                continue
            r = res[label]
            a, b = r["V(rho)"], r["V(rho,omega)"]
            lines.append(
                f"| {name} | {label} | {res['cells']} | {a['E_FD_test_pct']:.2f} / "
                f"{a['E_FD_all_cells_pct']:.2f} | {b['E_FD_test_pct']:.2f} / {b['E_FD_all_cells_pct']:.2f} | "
                f"{r['reduction_pct']:.0f} % | "
                f"{a['constraints_ok'] and b['constraints_ok']} |"
            )
    for name, res in results.items():
        spread = res.get("calibrated", {}).get("split_seeds") if isinstance(res, dict) else None
        if spread:
            lines += [
                "",
                (f"{name}: E_FD over {len(next(iter(spread.values()))['per_seed'])} random 60/40 splits (min - max):"),
                "",
                "| FD | test | all cells |",
                "|---|---|---|",
            ]
            for fd in ("V(rho)", "V(rho,omega)"):
                t, a = spread[f"{fd} E_FD_test_pct"], spread[f"{fd} E_FD_all_cells_pct"]
                lines.append(f"| {fd} | {t['min']:.2f} - {t['max']:.2f} | {a['min']:.2f} - {a['max']:.2f} |")
    for name, res in results.items():
        if isinstance(res, dict) and "grid" in res:
            lines.append(
                f"\n{name}: grid {res['grid'][0]} x {res['grid'][1]} cells of {res['cell_dx_m']:.3f} m "
                f"(widths {res['cell_width_range_m'][0]:.3f}-{res['cell_width_range_m'][1]:.3f} m) x "
                f"{res['cell_dt_s']:g} s over {res['window_s'][0]:g}-{res['window_s'][1]:g} s "
                f"({res['window_reason']})."
            )
    lines += [
        "",
        f"Paper (Ring data): V(rho, omega) E_FD = {PAPER_E_FD_PCT} %.",
        "",
        (
            "Notes: on the Arizona ring no vehicle exceeds 6 m/s, so the calibrated V_f of most drivers sits at "
            "their top speed and a few are unidentifiable (up to the 50 m/s bound); the cell omega of DESIGN 2.5 "
            "starts from the mean V_f of the cell's drivers and inherits that noise. On the simulated ring the "
            "'oracle' rows use the true V_f, s0, T (omega^L from jerk) as a reference."
        ),
        "",
        "![FD scatter coloured by omega](fd_scatter_omega.png)",
    ]
    write_text_atomic(path, "\n".join(lines) + "\n")
