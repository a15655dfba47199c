"""Scarce-data pipeline (paper Sec. 5): V(rho) vs V(rho, omega_hat) with the data-driven omega.

Datasets:

- ``sim_ring``: the heterogeneous simulated ring (40 drivers, 800 m), cells 80 m x 5 s: shorter
  than a vehicle's transit (80 m at ~12 m/s is 6.7 s), so most vehicles are in a cell for all of
  its duration and the sum over vehicles of the mapping can match the cell's time-weighted mean
  speed (with 40 m x 20 s cells most vehicles are present for a fraction of the cell, a share
  none of the 8 features carries, and the mapping's gain shrinks: 3.5 % -> 2.4 %, measured);
- ``ngsim_i80_0400``: NGSIM I-80 04:00-04:15 (Coifman & Li re-extraction), lanes 1-6, each
  lane its own cells of 28 m x 5 s. The section is 84 m long, so 28 m gives 3 cells per lane
  (3-6 vehicles at the observed densities); at the median cell speed (8.5 m/s) a vehicle needs
  3.3 s to cross a cell, so 5 s cells mostly see whole passes while keeping 200 time rows.
- ``highway_sim`` (when the highway-env bridge is available): multi-lane simulated highway.

For each: a random 60 % of the cells trains V(rho) (neural, 1 input) and the 7 x 50 mapping
(ALL features); errors on the other 40 %. Writes ``OUT`` (the JSON contract
``{dataset: {"error_1d_pct", "error_2d_pct"}}``) and, next to it, ``fd_table.md`` and
``fd_table.png``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..recon.fd import NeuralFDConfig, fit_neural_fd
from ..recon.mapping import (MappingConfig, build_cell_dataset, evaluate_mapping, fit_mapping, omega_targets,
                              split_cells)
from .hetero_ring import HeteroRingConfig, simulate_hetero_ring

__all__ = ["FDTableConfig", "dataset_cells", "run_fd_table", "PAPER_TABLE"]

PAPER_TABLE = {"NGSIM (3 periods)": ("8.50 / 11.16 / 12.19", "1.46 / 1.65 / 1.86"),
               "TGSIM (3 sets)": ("11.10 / 18.21 / 21.74", "2.45 / 2.11 / 2.02")}


@dataclass
class FDTableConfig:
    fd_epochs: int = 50_000
    mapping_epochs: int = 6000  # measured on sim_ring: 3000 -> 0.47, 6000 -> 0.40, 10000 -> 0.37 of V(rho)'s error
    train_ratio: float = 0.6
    seed: int = 0
    datasets: tuple[str, ...] = ("sim_ring", "ngsim_i80_0400", "highway_sim")
    # also fit the mapping with the mean over the cell's vehicles (MappingConfig.aggregate) here:
    # sparse multi-lane cells, whose vehicle count varies at the same density
    mean_aggregation: tuple[str, ...] = ("highway_sim",)

    @classmethod
    def quick(cls) -> "FDTableConfig":
        return cls(fd_epochs=3000, mapping_epochs=800)


def dataset_cells(name: str, data_dir=None):
    """The CellDataset of a named dataset (raises FileNotFoundError where data is absent)."""
    if name == "sim_ring":
        ring = simulate_hetero_ring(HeteroRingConfig())
        df = ring.table[ring.table["time_s"] >= ring.config.warmup_s]
        df.attrs = dict(ring.table.attrs)
        return build_cell_dataset(df, dx_m=80.0, dt_s=5.0)
    if name == "ngsim_i80_0400":
        from ..datasets.base import default_data_dir
        from ..micro.ngsim import import_ngsim

        path = Path(data_dir or default_data_dir()) / "ngsim_i80_coifman_li_2017" / "CoifmanAndLi2017.mat"
        df, _ = import_ngsim(path)
        df = df[df["lane_id"].between(1, 6)]
        return build_cell_dataset(df, dx_m=28.0, dt_s=5.0, per_lane=True, x0_m=float(df["position_m"].min()),
                                  x1_m=float(df["position_m"].max()))
    if name == "highway_sim":
        from ..envs.highway_data import highway_cell_dataset

        return highway_cell_dataset()
    raise ValueError(f"unknown dataset {name!r}")


def fit_and_score(data, cfg: FDTableConfig, train=None, features: str = "ALL", hidden_layers: int = 7,
                  width: int = 50, progress: bool = False, also_mean: bool = False) -> dict:
    """V(rho) and the mapping (the paper's sum aggregation) on the train cells, errors on the rest;
    ``also_mean``: one more mapping with the mean aggregation on the same V(rho), reported as
    ``error_2d_mean_aggregation_pct``."""
    train = split_cells("random", data, ratio=cfg.train_ratio, seed=cfg.seed) if train is None else train
    fd1 = fit_neural_fd(data.density_vpm, data.speed_mps, cfg=NeuralFDConfig(inputs=1, epochs=cfg.fd_epochs,
                                                                           seed=cfg.seed), train_mask=train,
                        progress=progress)
    omega, valid = omega_targets(fd1, data)
    mapping = fit_mapping(data, omega, train & valid, MappingConfig(features=features, hidden_layers=hidden_layers,
                                                            width=width, epochs=cfg.mapping_epochs, seed=cfg.seed),
                          progress=progress)
    res = evaluate_mapping(mapping, data, fd1, ~train & valid)
    if also_mean:
        mean_map = fit_mapping(data, omega, train & valid,
                               MappingConfig(features=features, hidden_layers=hidden_layers, width=width,
                                             epochs=cfg.mapping_epochs, seed=cfg.seed, aggregate="mean"),
                               progress=progress)
        res["error_2d_mean_aggregation_pct"] = evaluate_mapping(mean_map, data, fd1, ~train & valid)["error_2d_pct"]
    res["fd_constraints_ok"] = bool(fd1.report.ok)
    res["train_cells"] = int((train & valid).sum())
    res["cells_without_omega"] = int((~valid).sum())
    return res


def run_fd_table(json_out, cfg: FDTableConfig | None = None, *, data_dir=None, progress: bool = True) -> dict:
    cfg = cfg or FDTableConfig()
    json_out = Path(json_out)
    json_out.parent.mkdir(parents=True, exist_ok=True)
    results, skipped, av_analysis = {}, {}, {}
    for name in tqdm(cfg.datasets, desc="FD table datasets", disable=not progress):
        try:
            data = dataset_cells(name, data_dir)
        except (FileNotFoundError, ImportError) as err:
            skipped[name] = str(err)
            continue
        res = fit_and_score(data, cfg, progress=progress, also_mean=name in cfg.mean_aggregation)
        res["cells"] = len(data)
        res["reduction_pct"] = 100 * (1 - res["error_2d_pct"] / res["error_1d_pct"])
        results[name] = res
        if "is_av" in data.meta:
            av_analysis[name] = _av_vs_hv(data, json_out.parent / f"av_vs_hv_{name}.png")
    json_out.write_text(json.dumps(results, indent=2))
    meta = {"config": asdict(cfg), "skipped": skipped, "av_vs_hv_cells": av_analysis}
    (json_out.parent / "fd_table_config.json").write_text(json.dumps(meta, indent=2))
    _report(results, skipped, json_out.parent, av_analysis)
    return results


def _av_vs_hv(data, png) -> dict:
    """Paper Sec. 5.3: FD scatter of cells with AVs vs HV-only cells, and their spread."""
    from ..recon.scatter import fd_spread

    is_av = np.asarray(data.meta["is_av"], dtype=bool)
    out = {}
    for label, m in (("with_av", is_av), ("hv_only", ~is_av)):
        r, q, v = data.density_vpm[m] * 1000, data.flow_vps[m] * 3600, data.speed_mps[m]
        out[label] = {"cells": int(m.sum()), "mean_speed_mps": float(v.mean()) if m.any() else float("nan"),
                      "mean_density_vpkm": float(r.mean()) if m.any() else float("nan"),
                      "fd_spread_vph": fd_spread(r, q, 2.0) if m.sum() > 2 else float("nan")}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.scatter(data.density_vpm[~is_av] * 1000, data.flow_vps[~is_av] * 3600, s=5, alpha=0.5, label="HV-only cells")
    ax.scatter(data.density_vpm[is_av] * 1000, data.flow_vps[is_av] * 3600, s=9, c="red", label="cells with AVs")
    ax.set_xlabel("density (veh/km)")
    ax.set_ylabel("flow (veh/h)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.savefig(png, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def _report(results: dict, skipped: dict, out: Path, av_analysis: dict | None = None) -> None:
    lines = ["# Calibration error: V(rho) vs V(rho, omega) with the data-driven omega (Sec. 5)", "",
             "Test cells (40 %), E = sqrt(mean(((v_hat - v) / v)^2)) x 100 on cells with v >= 0.5 m/s.", "",
             "| dataset | cells | V(rho) % | V(rho, omega) % | reduction | V(rho, omega), mean aggregation % |",
             "|---|---|---|---|---|---|"]
    for name, r in results.items():
        mean = r.get("error_2d_mean_aggregation_pct")
        lines.append(f"| {name} | {r['cells']} | {r['error_1d_pct']:.2f} | {r['error_2d_pct']:.2f} | "
                     f"{r['reduction_pct']:.0f} % | {'-' if mean is None else f'{mean:.2f}'} |")
    for name, why in skipped.items():
        lines.append(f"| {name} | skipped: {why} | | | | |")
    lines += ["", "V(rho, omega) uses the paper's omega_hat = sum_k g(f_k) over the cell's vehicles; the last column "
              "(where fitted) the mean over them (MappingConfig.aggregate='mean'), for cells whose vehicle count "
              "varies at the same density."]
    lines += ["", "Paper:", "", "| data | V(rho) % | V(rho, omega) % |", "|---|---|---|"]
    lines += [f"| {k} | {a} | {b} |" for k, (a, b) in PAPER_TABLE.items()]
    for name, a in (av_analysis or {}).items():
        lines += ["", f"AV vs HV cells ({name}, paper Sec. 5.3):", "", "| cells | count | mean speed (m/s) | "
                  "mean density (veh/km) | FD spread (veh/h) |", "|---|---|---|---|---|"]
        for label, st in a.items():
            lines.append(f"| {label} | {st['cells']} | {st['mean_speed_mps']:.2f} | {st['mean_density_vpkm']:.1f} | "
                         f"{st['fd_spread_vph']:.1f} |")
        lines.append(f"\n![AV vs HV cells](av_vs_hv_{name}.png)")
    lines += ["", "![errors](fd_table.png)"]
    (out / "fd_table.md").write_text("\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if results:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        names = list(results)
        x = np.arange(len(names))
        ax.bar(x - 0.2, [results[n]["error_1d_pct"] for n in names], 0.4, label="V(rho)")
        ax.bar(x + 0.2, [results[n]["error_2d_pct"] for n in names], 0.4, label="V(rho, omega)")
        ax.set_xticks(x, names)
        ax.set_ylabel("test calibration error (%)")
        ax.legend()
        ax.grid(alpha=0.3, axis="y")
        fig.tight_layout()
        fig.savefig(out / "fd_table.png", dpi=110)
        plt.close(fig)
