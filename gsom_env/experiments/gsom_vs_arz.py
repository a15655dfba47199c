"""Wave propagation: GSOM vs ARZ vs LWR against trajectory data (paper Sec. 4 table).

Datasets: ``sim_ring`` (the heterogeneous simulated ring, 40 m x 20 s cells after the warm-up)
and ``arizona_ring`` (Stern et al. 2018, 5 cells of L/5 x 30 s). For each dataset, from the same
Edie cells:

- GSOM: neural V(rho, omega) fitted on all cells, omega = the cell attribute of DESIGN 2.5 from
  calibrated driver attributes (OVM per driver, jerk omega^L);
- ARZ: V = w - p(rho), pressure p = v_ref (rho / rho_m)^gamma fitted to the cells;
- LWR: neural V(rho) fitted on all cells.

Every model starts from row 0 and predicts all later rows on the same grid (4 solver cells per
Edie cell, Godunov, CFL 0.9); errors are relative RMSE of density, speed and flow
(``gsom_env.macro.compare``). GSOM's initial omega inverts its FD so that V(rho, omega) is the
observed speed (as ARZ's w = v + p(rho) does); the run with the driver-attribute omega of
DESIGN 2.5 instead is reported as ``gsom_attribute`` in details.json. Because a periodic macro
model started from one row relaxes towards uniform flow within minutes while the micro ring
keeps its waves, the full-horizon errors mostly measure the wave amplitude; details.json and
the table therefore also give rolling-origin errors: restart from every row and predict the
next H rows (H = 1 and 3). Writes ``DIR/errors.json`` as
``{dataset: {model: {"density_pct", "speed_pct", "flow_pct"}}}``, ``DIR/table.md`` beside the
paper's numbers, ``DIR/details.json`` and ``DIR/space_time_{dataset}_{model}.png``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..macro.compare import CellFields, macro_errors, plot_space_time, predict_fields
from ..macro.models import arz_model, calibrate_arz_pressure, gsom_model, lwr_model
from ..recon.attribute import DriverTable, cell_omega
from ..recon.calibrate import CalibrationConfig
from ..recon.drivers import driver_attributes
from ..recon.edie import reconstruct
from ..recon.fd import NeuralFDConfig, fit_neural_fd
from .hetero_ring import HeteroRingConfig, simulate_hetero_ring

__all__ = ["GsomArzConfig", "run_gsom_vs_arz", "PAPER"]

PAPER = {"arz": (30.86, 30.18, 15.06), "gsom": (25.77, 24.36, 14.09), "improvement": (17.5, 19.3, 6.4)}
MODELS = ("gsom", "arz", "lwr")


@dataclass
class GsomArzConfig:
    fd_epochs: int = 50_000
    generations: int = 500
    sub_cells: int = 4
    sim_cell_dx_m: float = 40.0
    sim_cell_dt_s: float = 20.0
    arizona_cells: int = 5
    arizona_cell_dt_s: float = 30.0
    horizons: tuple[int, ...] = (1, 3)
    seed: int = 0

    @classmethod
    def quick(cls) -> "GsomArzConfig":
        return cls(fd_epochs=3000, generations=100)


def _dataset(name: str, cfg: GsomArzConfig, data_dir):
    if name == "sim_ring":
        ring = simulate_hetero_ring(HeteroRingConfig())
        t = ring.table[ring.table["time_s"] >= ring.config.warmup_s].reset_index(drop=True)
        t.attrs = dict(ring.table.attrs)
        return t, cfg.sim_cell_dx_m, cfg.sim_cell_dt_s
    from ..datasets import load_arizona_ring

    d = load_arizona_ring(data_dir)
    return d.table, d.meta["ring_length_m"] / cfg.arizona_cells, cfg.arizona_cell_dt_s


def rolling_errors(model, obs: CellFields, horizon: int, *, sub: int = 4) -> dict:
    """Mean over start rows j of the errors predicting rows j+1..j+horizon from row j."""
    n_t = obs.shape[0]
    acc = {"density_pct": [], "speed_pct": [], "flow_pct": []}
    for j in range(n_t - horizon):
        sl = slice(j, j + horizon + 1)
        part = CellFields(obs.density_vpm[sl], obs.speed_mps[sl], obs.flow_vps[sl], obs.t_edges_s[j:j + horizon + 2],
                          obs.ring_length_m, None if obs.omega is None else obs.omega[sl])
        e = macro_errors(part, predict_fields(model, part, sub=sub))
        for k in acc:
            acc[k].append(e[k])
    return {k: float(np.mean(v)) for k, v in acc.items()}


def run_gsom_vs_arz(out_dir, cfg: GsomArzConfig | None = None, *, data_dir=None, progress: bool = True) -> dict:
    cfg = cfg or GsomArzConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    errors, details = {}, {"config": asdict(cfg)}
    for name in tqdm(("sim_ring", "arizona_ring"), desc="GSOM vs ARZ datasets", disable=not progress):
        try:
            table, dx, dt = _dataset(name, cfg, data_dir)
        except FileNotFoundError as err:
            details[name] = {"skipped": str(err)}
            continue
        drivers = driver_attributes(table, calibration=CalibrationConfig(generations=cfg.generations, seed=cfg.seed),
                                    resample_dt_s=0.1, progress=progress)
        cells = reconstruct(table, dx_m=dx, dt_s=dt, per_vehicle=True)
        om = cell_omega(cells, DriverTable.from_frame(drivers, cells.per_vehicle.vehicle_ids)).omega
        L = cells.grid.ring_length_m
        if cells.grid.shape[1] * dx - L > 1e-6:
            raise RuntimeError(f"{name}: the cell width {dx} m does not divide the ring {L} m")
        obs = CellFields(cells.density_vpm, cells.speed_mps, cells.flow_vps, cells.grid.t_edges_s, L, om)
        occ = cells.total_time_s > 0
        ok = occ & np.isfinite(om)
        rho, v = cells.density_vpm[ok], cells.speed_mps[ok]
        fd2 = fit_neural_fd(rho, v, om[ok], NeuralFDConfig(inputs=2, epochs=cfg.fd_epochs, seed=cfg.seed,
                                                           train_fraction=1.0), progress=progress)
        fd1 = fit_neural_fd(rho, v, None, NeuralFDConfig(inputs=1, epochs=cfg.fd_epochs, seed=cfg.seed,
                                                         train_fraction=1.0), progress=progress)
        pres = calibrate_arz_pressure(rho, v)
        w_arz = v + pres(rho)
        models = {"gsom": gsom_model(fd2), "arz": arz_model(pres, (float(w_arz.min()), float(w_arz.max()))),
                  "lwr": lwr_model(fd1)}
        errors[name] = {}
        det = {"cells": int(occ.sum()), "grid": list(cells.grid.shape), "cell_dx_m": dx, "cell_dt_s": dt,
               "fd_constraints_ok": {"V(rho,omega)": fd2.report.ok, "V(rho)": fd1.report.ok},
               "arz_pressure": asdict(pres) if hasattr(pres, "__dataclass_fields__") else pres.__dict__,
               "tabulation": {k: m.info.get("tabulation") for k, m in models.items() if "tabulation" in m.info}}
        for mname, model in models.items():
            pred = predict_fields(model, obs, sub=cfg.sub_cells)
            errors[name][mname] = {k: v for k, v in macro_errors(obs, pred).items() if k.endswith("_pct")}
            plot_space_time(obs, pred, out / f"space_time_{name}_{mname}.png", title=f"{name}: {mname.upper()}")
        pred = predict_fields(models["gsom"], obs, sub=cfg.sub_cells, omega_init="attribute")
        det["gsom_attribute"] = {k: v for k, v in macro_errors(obs, pred).items() if k.endswith("_pct")}
        det["rolling"] = {f"H{h}": {m: rolling_errors(model, obs, h, sub=cfg.sub_cells) for m, model in models.items()}
                          for h in cfg.horizons}
        e = errors[name]
        det["gsom_improvement_over_arz_pct"] = {
            k: 100 * (1 - e["gsom"][k] / e["arz"][k]) for k in ("density_pct", "speed_pct", "flow_pct")}
        details[name] = det
    (out / "errors.json").write_text(json.dumps(errors, indent=2))
    (out / "details.json").write_text(json.dumps(details, indent=2, default=str))
    _table(errors, details, out / "table.md")
    return errors


def _table(errors: dict, details: dict, path: Path) -> None:
    lines = ["# Wave propagation: GSOM vs ARZ vs LWR", "",
             "Relative RMSE (%) of the predicted Edie fields from the first cell row on; same grid, same metric.", "",
             "| dataset | model | density % | speed % | flow % |", "|---|---|---|---|---|"]
    for name, by_model in errors.items():
        for m in MODELS:
            e = by_model[m]
            lines.append(f"| {name} | {m.upper()} | {e['density_pct']:.2f} | {e['speed_pct']:.2f} | {e['flow_pct']:.2f} |")
        imp = details[name]["gsom_improvement_over_arz_pct"]
        lines.append(f"| {name} | GSOM vs ARZ improvement | {imp['density_pct']:.1f} % | {imp['speed_pct']:.1f} % | "
                     f"{imp['flow_pct']:.1f} % |")
    for name, d in details.items():
        if isinstance(d, dict) and "skipped" in d:
            lines.append(f"| {name} | skipped: {d['skipped']} | | | |")
    lines += ["", "GSOM started from the driver-attribute omega (DESIGN 2.5) instead of the inverted FD:", "",
              "| dataset | density % | speed % | flow % |", "|---|---|---|---|"]
    for name in errors:
        e = details[name]["gsom_attribute"]
        lines.append(f"| {name} | {e['density_pct']:.2f} | {e['speed_pct']:.2f} | {e['flow_pct']:.2f} |")
    lines += ["", "Rolling origin: restart from every row, predict the next H rows (mean relative RMSE %, "
              "density / speed / flow):", "", "| dataset | H | GSOM | ARZ | LWR |", "|---|---|---|---|---|"]
    for name in errors:
        for h, by_model in details[name]["rolling"].items():
            cells = [f"{by_model[m]['density_pct']:.2f} / {by_model[m]['speed_pct']:.2f} / {by_model[m]['flow_pct']:.2f}"
                     for m in MODELS]
            lines.append(f"| {name} | {h[1:]} | " + " | ".join(cells) + " |")
    a, g, i = PAPER["arz"], PAPER["gsom"], PAPER["improvement"]
    lines += ["", "Paper (Ring data): ", "", "| model | density % | speed % | flow % |", "|---|---|---|---|",
              f"| ARZ | {a[0]} | {a[1]} | {a[2]} |", f"| GSOM | {g[0]} | {g[1]} | {g[2]} |",
              f"| improvement | {i[0]} % | {i[1]} % | {i[2]} % |", ""]
    lines += [f"![{n} {m}](space_time_{n}_{m}.png)" for n in errors for m in MODELS]
    path.write_text("\n".join(lines) + "\n")
