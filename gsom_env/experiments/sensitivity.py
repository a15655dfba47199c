"""Sensitivity of the data-driven omega mapping (paper Sec. 5): train ratio, splits, features, size.

On one cell dataset (default ``ngsim_i80_0400``; ``sim_ring`` where the NGSIM data is absent):
V(rho) is fitted once on a random 60 % of the cells and gives omega = v / V(rho) for every
cell; each experiment then trains the mapping on its own training cells and reports the test
calibration error of V(rho, omega_hat) (E, % as in ``fd_table``; relative L2 beside it):

- train-ratio curve: random training shares 1 % ... 90 %;
- density split: train on a density band, test outside. The paper uses 100-150 veh/km; where
  fewer than 10 % of the cells fall in it (NGSIM 04:00 has about 1 %), the band becomes the
  data's interquartile range, and the band used is reported;
- omega split: train on omega < 1, test on omega >= 1;
- time split: train on the first 60 % of the period, test on the rest;
- feature ablation: the 9 feature sets of the paper;
- network size: (depth x width) from 2 x 5 to 7 x 100.

Writes ``DIR/sensitivity.json``, ``DIR/sensitivity.md``, ``DIR/sensitivity.png``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from ..fileio import atomic_path, write_json_atomic, write_text_atomic
from ..recon.fd import NeuralFDConfig, fit_neural_fd
from ..recon.mapping import (
    FEATURE_SETS,
    MappingConfig,
    evaluate_mapping,
    fit_mapping,
    omega_targets,
    split_cells,
)
from .fd_table import dataset_cells
from .runtime import pin_torch_threads

__all__ = ["PAPER", "SensitivityConfig", "run_sensitivity"]

PAPER: dict[str, Any] = {
    "features": {
        "MACRO": 13.59,
        "MICRO-v": 14.52,
        "MICRO-j": 14.99,
        "MICRO-a": 15.09,
        "MICRO": 10.79,
        "MACRO-v": 1.93,
        "MACRO-j": 9.96,
        "MACRO-a": 11.17,
        "ALL": 2.02,
    },
    "density_split": 2.65,
    "omega_split": 2.84,
    "small_nn_2x5": 4.0,
}


@dataclass
class SensitivityConfig:
    dataset: str = "ngsim_i80_0400"
    fd_epochs: int = 20_000
    mapping_epochs: int = 2000
    ratios: tuple[float, ...] = (0.01, 0.02, 0.05, 0.1, 0.2, 0.4, 0.6, 0.9)
    sizes: tuple[tuple[int, int], ...] = ((2, 5), (3, 20), (5, 50), (7, 50), (7, 100))
    seed: int = 0

    @classmethod
    def quick(cls) -> SensitivityConfig:
        return cls(fd_epochs=2000, mapping_epochs=1000, ratios=(0.05, 0.2, 0.6), sizes=((2, 5), (7, 50)))


def run_sensitivity(out_dir, cfg: SensitivityConfig | None = None, *, data_dir=None, progress: bool = True) -> dict:
    cfg = cfg or SensitivityConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = cfg.dataset
    fallback: str | None
    try:
        data = dataset_cells(name, data_dir)
    except FileNotFoundError as err:
        fallback = f"{name}: {err}"
        name = "sim_ring"
        data = dataset_cells(name, data_dir)
    else:
        fallback = None
    pin_torch_threads()
    base_train = split_cells("random", data, ratio=0.6, seed=cfg.seed)
    fd1 = fit_neural_fd(
        data.density_vpm,
        data.speed_mps,
        cfg=NeuralFDConfig(inputs=1, epochs=cfg.fd_epochs, seed=cfg.seed),
        train_mask=base_train,
        progress=progress,
    )
    omega, valid = omega_targets(fd1, data)
    res: dict[str, Any] = {
        "dataset": name,
        "cells": len(data),
        "fd_constraints_ok": bool(fd1.report.ok),
        "config": asdict(cfg),
        "cells_without_omega": int((~valid).sum()),
        "fallback_from": fallback,
    }
    jobs: list[tuple[str, float | str, np.ndarray, str, tuple[int, int]]] = []
    for ratio in cfg.ratios:
        jobs.append(("ratio", ratio, split_cells("random", data, ratio=ratio, seed=cfg.seed), "ALL", (7, 50)))
    band = (100.0, 150.0)
    rho_k = data.density_vpm * 1000
    if np.mean((rho_k >= band[0]) & (rho_k <= band[1])) < 0.10:
        q25, q75 = np.percentile(rho_k, [25, 75])
        band = (float(q25), float(q75))
    res["density_band_vpkm"] = band
    jobs.append(("split", "density", split_cells("density", data, density_range_vpkm=band), "ALL", (7, 50)))
    jobs.append(("split", "omega", split_cells("omega", data, np.where(valid, omega, 0.0)), "ALL", (7, 50)))
    jobs.append(("split", "time", split_cells("time", data), "ALL", (7, 50)))
    for fs in FEATURE_SETS:
        jobs.append(("features", fs, base_train, fs, (7, 50)))
    for size in cfg.sizes:
        jobs.append(("size", f"{size[0]}x{size[1]}", base_train, "ALL", size))
    for kind, key, train, fs, (depth, width) in tqdm(jobs, desc="sensitivity", disable=not progress):
        test = ~train & valid
        train = train & valid
        if train.sum() < 2 or test.sum() < 2:
            res.setdefault(kind, {})[str(key)] = {"skipped": "fewer than 2 training or test cells"}
            continue
        m = fit_mapping(
            data,
            omega,
            train,
            MappingConfig(features=fs, hidden_layers=depth, width=width, epochs=cfg.mapping_epochs, seed=cfg.seed),
        )
        r = evaluate_mapping(m, data, fd1, test)
        r["train_cells"] = int(train.sum())
        res.setdefault(kind, {})[str(key)] = r
    write_json_atomic(out / "sensitivity.json", res)
    _report(res, out)
    return res


def _f(x) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.2f}"


def _g(d):
    return d.get("error_2d_pct") if isinstance(d, dict) else None


def _report(res: dict, out: Path) -> None:
    f, g = _f, _g
    lines = [
        f"# Sensitivity of the data-driven omega ({res['dataset']}, {res['cells']} cells)",
        "",
        "Test calibration error of V(rho, omega_hat) (%); V(rho) alone in brackets; relative L2 last.",
        "",
        "## Train ratio",
        "",
        "| train share | cells | E % | V(rho) % | rel. L2 % |",
        "|---|---|---|---|---|",
    ]
    for k, r in res.get("ratio", {}).items():
        lines.append(
            f"| {float(k):.0%} | {r.get('train_cells', '')} | {f(g(r))} | {f(r.get('error_1d_pct'))} | "
            f"{f(r.get('rel_l2_2d_pct'))} |"
        )
    band = res["density_band_vpkm"]
    lines += ["", "## Splits", "", "| split | E % | V(rho) % | paper E % |", "|---|---|---|---|"]
    sp = res.get("split", {})
    lines.append(
        f"| density: train {band[0]:.0f}-{band[1]:.0f} veh/km, test outside | {f(g(sp.get('density', {})))} | "
        f"{f(sp.get('density', {}).get('error_1d_pct'))} | {PAPER['density_split']} (100-150 veh/km) |"
    )
    lines.append(
        f"| omega: train < 1, test >= 1 | {f(g(sp.get('omega', {})))} | "
        f"{f(sp.get('omega', {}).get('error_1d_pct'))} | {PAPER['omega_split']} |"
    )
    lines.append(
        f"| time: first 60 % / last 40 % | {f(g(sp.get('time', {})))} | "
        f"{f(sp.get('time', {}).get('error_1d_pct'))} | - |"
    )
    lines += ["", "## Feature ablation (random 60 %)", "", "| features | E % | paper % |", "|---|---|---|"]
    for k, r in res.get("features", {}).items():
        lines.append(f"| {k} | {f(g(r))} | {PAPER['features'].get(k, '-')} |")
    lines += ["", "## Network size (ALL features)", "", "| depth x width | E % |", "|---|---|"]
    for k, r in res.get("size", {}).items():
        lines.append(f"| {k} | {f(g(r))} |")
    lines += [
        "",
        f"Paper: a 2 x 5 network still gives about {PAPER['small_nn_2x5']} %.",
        "",
        "![sensitivity](sensitivity.png)",
    ]
    write_text_atomic(out / "sensitivity.md", "\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    rat = res.get("ratio", {})
    xs = [float(k) * 100 for k in rat]
    axes[0].plot(xs, [g(r) for r in rat.values()], "o-", label="V(rho, omega_hat)")
    axes[0].plot(xs, [r.get("error_1d_pct") for r in rat.values()], "s--", label="V(rho)")
    axes[0].set_xscale("log")
    axes[0].set_xlabel("training cells (%)")
    axes[0].set_ylabel("test error (%)")
    axes[0].legend()
    feats = res.get("features", {})
    axes[1].bar(list(feats), [g(r) or 0 for r in feats.values()], label="ours")
    axes[1].plot(list(feats), [PAPER["features"].get(k, np.nan) for k in feats], "k_", ms=20, mew=2, label="paper")
    axes[1].set_ylabel("test error (%)")
    axes[1].tick_params(axis="x", rotation=45)
    axes[1].legend()
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(out / "sensitivity.png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
