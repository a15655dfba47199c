"""Scarce-data pipeline (paper Sec. 5): V(rho) vs V(rho, omega_hat) with the data-driven omega.

Datasets (:data:`DATASETS`; each row says how its cells are made and split):

- ``sim_ring``: the heterogeneous simulated ring (40 drivers, 800 m), cells 80 m x 5 s after the
  warm-up, random 60 % training cells. 80 m is shorter than a vehicle's transit (6.7 s at
  ~12 m/s), so most vehicles are in a cell for all of its duration.
- ``ngsim_i80_0400``: NGSIM I-80 04:00-04:15 (Coifman & Li 2017 re-extraction), lanes 1-6, each
  lane its own cells of 28 m x 5 s on the 84 m section (3 cells per lane, 3-6 vehicles each),
  random 60 % training cells. Small cells: 2.8 % of them are slower than 3 m/s, and a relative
  error divides by that speed.
- ``ngsim_all_lanes``: the same data in the paper's layout, comparable with its table: one cell
  per 5 s over the whole 84 m section and all six lanes (density summed over lanes, about
  160-370 veh/km, the paper's "> 200 veh/km" range; 25-38 vehicles per cell), the paper's random
  80 / 20 split.
- ``highway_sim`` (where the highway-env bridge is available): the simulated 4-lane highway,
  per-lane 100 m x 5 s cells, random 60 %.

For each: V(rho) (neural, one input, DESIGN 2.6) and the 7 x 50 mapping (ALL features, DESIGN
2.7) are fitted on the training cells; on the test cells we report E_FD and the relative L2
error (``gsom_env.recon.fd``) of

- V(rho) alone,
- V(rho, omega_hat) = omega_hat V(rho), with the paper's aggregation omega_hat = sum_k g(f_k) and
  with the mean over the cell's vehicles (``MappingConfig(aggregate="mean")``, not the paper's;
  which one is the row's headline ``V_rho_omega_pct`` is stated per dataset in ``aggregation``),
- the untrained mean-speed baseline: cell speed = the mean of the vehicles' own mean speeds in
  the cell (:func:`mean_speed_baseline`). The mapping's features include each vehicle's own
  speed, so this is what V(rho, omega_hat) must beat to show it learned more than averaging
  them,

and the number of cells slower than 3 m/s (``slow_cells``, all cells; ``slow_test_cells``) with
their share of V(rho)'s squared relative error.

Writes the JSON (``{dataset: {...}}``, the contract of DESIGN 4: ``ngsim_all_lanes`` has
``V_rho_pct, V_rho_omega_pct, mean_speed_baseline_pct, cells, slow_cells``), ``fd_table.md``,
``fd_table.png`` and ``fd_table_config.json`` in the output folder, all atomically.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..fileio import atomic_path, write_json_atomic, write_text_atomic
from ..recon.fd import (
    NeuralFDConfig,
    efd_sums,
    fit_neural_fd,
    relative_l2_pct,
    speed_error_pct,
)
from ..recon.mapping import (
    FEATURE_NAMES,
    CellDataset,
    MappingConfig,
    build_cell_dataset,
    evaluate_mapping,
    fit_mapping,
    omega_targets,
    split_cells,
)
from .hetero_ring import HeteroRingConfig, simulate_hetero_ring
from .runtime import pin_torch_threads

__all__ = [
    "DATASETS",
    "PAPER_TABLE",
    "SLOW_CELL_MPS",
    "DatasetSpec",
    "FDTableConfig",
    "dataset_cells",
    "fit_and_score",
    "mean_speed_baseline",
    "run_fd_table",
]

PAPER_TABLE = {
    "NGSIM (3 periods)": ("8.50 / 11.16 / 12.19", "1.46 / 1.65 / 1.86"),
    "TGSIM (3 sets)": ("11.10 / 18.21 / 21.74", "2.45 / 2.11 / 2.02"),
}
SLOW_CELL_MPS = 3.0
NGSIM_FOLDER, NGSIM_FILE = "ngsim_i80_coifman_li_2017", "CoifmanAndLi2017.mat"


@dataclass(frozen=True)
class DatasetSpec:
    """How a dataset's cells are made (``build(data_dir, cfg)``) and scored."""

    build: Callable
    train_ratio: float
    aggregations: tuple[str, ...]
    headline: str
    layout: str


def _sim_ring(data_dir, cfg=None):
    ring = simulate_hetero_ring(HeteroRingConfig())
    df = ring.table[ring.table["time_s"] >= ring.config.warmup_s]
    df.attrs = dict(ring.table.attrs)
    return build_cell_dataset(df, dx_m=80.0, dt_s=5.0)


def _ngsim_table(data_dir, cfg=None):
    from ..micro.ngsim import import_ngsim

    if data_dir is None:
        raise FileNotFoundError("NGSIM I-80: no data folder given (pass data_dir / --data-dir)")
    path = Path(data_dir) / NGSIM_FOLDER / NGSIM_FILE
    if not path.exists():
        raise FileNotFoundError(f"NGSIM I-80: {path} not found")
    df, _ = import_ngsim(path)
    return df[df["lane_id"].between(1, 6)]


def _ngsim_per_lane(data_dir, cfg=None):
    df = _ngsim_table(data_dir, cfg)
    return build_cell_dataset(
        df, dx_m=28.0, dt_s=5.0, per_lane=True, x0_m=float(df["position_m"].min()), x1_m=float(df["position_m"].max())
    )


def _ngsim_all_lanes(data_dir, cfg=None):
    df = _ngsim_table(data_dir, cfg)
    x0, x1 = float(df["position_m"].min()), float(df["position_m"].max())
    return build_cell_dataset(df, dx_m=x1 - x0, dt_s=5.0, x0_m=x0, x1_m=x1)


def _highway(data_dir, cfg=None):
    from ..envs.highway_data import highway_cell_dataset

    return highway_cell_dataset(duration_s=(cfg or FDTableConfig()).highway_duration_s)


DATASETS: dict[str, DatasetSpec] = {
    "sim_ring": DatasetSpec(_sim_ring, 0.6, ("sum",), "sum", "80 m x 5 s, one lane"),
    "ngsim_i80_0400": DatasetSpec(_ngsim_per_lane, 0.6, ("sum", "mean"), "sum", "per lane, 28 m x 5 s"),
    "ngsim_all_lanes": DatasetSpec(_ngsim_all_lanes, 0.8, ("sum", "mean"), "mean", "all 6 lanes, 84 m x 5 s"),
    "highway_sim": DatasetSpec(_highway, 0.6, ("sum", "mean"), "mean", "per lane, 100 m x 5 s"),
}


@dataclass
class FDTableConfig:
    fd_epochs: int = 50_000
    mapping_epochs: int = 6000  # measured on sim_ring: 3000 -> 0.47, 6000 -> 0.40, 10000 -> 0.37 of V(rho)'s error
    seed: int = 0
    datasets: tuple[str, ...] = ("sim_ring", "ngsim_i80_0400", "ngsim_all_lanes", "highway_sim")
    highway_duration_s: float = 300.0  # the simulated highway's recording

    @classmethod
    def quick(cls) -> FDTableConfig:
        return cls(fd_epochs=3000, mapping_epochs=800, highway_duration_s=150.0)


def dataset_cells(name: str, data_dir=None, cfg: FDTableConfig | None = None) -> CellDataset:
    """The CellDataset of a named dataset (FileNotFoundError where its data is absent)."""
    if name not in DATASETS:
        raise ValueError(f"unknown dataset {name!r}; known: {list(DATASETS)}")
    return DATASETS[name].build(data_dir, cfg)


def mean_speed_baseline(data: CellDataset) -> np.ndarray:
    """Untrained cell speed: the mean over the cell's vehicles of each one's mean speed in the cell.

    This is the feature ``speed_mean`` of the mapping averaged per cell, with no fitted parameter."""
    col = FEATURE_NAMES.index("speed_mean")
    n = np.bincount(data.cell, minlength=len(data))
    total = np.bincount(data.cell, weights=data.features[:, col], minlength=len(data))
    return np.where(n > 0, total / np.maximum(n, 1), np.nan)


def _score(v_hat, v) -> tuple[float, float]:
    return speed_error_pct(v_hat, v), relative_l2_pct(v_hat, v)


def fit_and_score(
    data: CellDataset,
    cfg: FDTableConfig,
    *,
    train_ratio: float = 0.6,
    aggregations: tuple[str, ...] = ("sum",),
    headline: str = "sum",
    train=None,
    features: str = "ALL",
    hidden_layers: int = 7,
    width: int = 50,
    progress: bool = False,
) -> dict:
    """Fit V(rho) and the mapping (one per aggregation) on the training cells; score on the rest."""
    if headline not in aggregations:
        raise ValueError(f"headline aggregation {headline!r} is not among {aggregations}")
    pin_torch_threads()
    train = split_cells("random", data, ratio=train_ratio, seed=cfg.seed) if train is None else train
    fd1 = fit_neural_fd(
        data.density_vpm,
        data.speed_mps,
        cfg=NeuralFDConfig(inputs=1, epochs=cfg.fd_epochs, seed=cfg.seed),
        train_mask=train,
        progress=progress,
    )
    omega, valid = omega_targets(fd1, data)
    test = ~train & valid
    v = data.speed_mps
    res: dict = {}
    for agg in aggregations:
        m = fit_mapping(
            data,
            omega,
            train & valid,
            MappingConfig(
                features=features,
                hidden_layers=hidden_layers,
                width=width,
                epochs=cfg.mapping_epochs,
                seed=cfg.seed,
                aggregate=agg,
            ),
            progress=progress,
        )
        ev = evaluate_mapping(m, data, fd1, test)
        res["V_rho_pct"], res["V_rho_rel_l2_pct"] = ev["error_1d_pct"], ev["rel_l2_1d_pct"]
        res[f"V_rho_omega_{agg}_pct"], res[f"V_rho_omega_{agg}_rel_l2_pct"] = ev["error_2d_pct"], ev["rel_l2_2d_pct"]
    res["V_rho_omega_pct"] = res[f"V_rho_omega_{headline}_pct"]
    res["V_rho_omega_rel_l2_pct"] = res[f"V_rho_omega_{headline}_rel_l2_pct"]
    res["aggregation"] = headline
    base = mean_speed_baseline(data)
    res["mean_speed_baseline_pct"], res["mean_speed_baseline_rel_l2_pct"] = _score(base[test], v[test])
    slow = v < SLOW_CELL_MPS
    sq_all, _ = efd_sums(fd1(data.density_vpm)[test], v[test])
    sq_slow, _ = efd_sums(fd1(data.density_vpm)[test & slow], v[test & slow])
    res.update(
        {
            "cells": len(data),
            "train_cells": int((train & valid).sum()),
            "test_cells": int(test.sum()),
            "train_ratio": train_ratio,
            "cells_without_omega": int((~valid).sum()),
            "slow_cells": int(slow.sum()),
            "slow_test_cells": int((test & slow).sum()),
            "slow_share_of_V_rho_sq_error": sq_slow / sq_all if sq_all > 0 else float("nan"),
            "vehicles_per_cell_median": float(np.median(data.n_vehicles)),
            "density_range_vpkm": [float(data.density_vpm.min() * 1000), float(data.density_vpm.max() * 1000)],
            "fd_constraints_ok": bool(fd1.report.ok),
            "fd_report": fd1.report.message,
        }
    )
    res["reduction_pct"] = 100 * (1 - res["V_rho_omega_pct"] / res["V_rho_pct"])
    return res


def run_fd_table(
    out_dir, cfg: FDTableConfig | None = None, *, json_out=None, data_dir=None, progress: bool = True
) -> dict:
    """Run the table; write ``json_out`` (default ``out_dir/errors.json``) and the report files."""
    cfg = cfg or FDTableConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    json_out = Path(json_out) if json_out is not None else out / "errors.json"
    unknown = [d for d in cfg.datasets if d not in DATASETS]
    if unknown:
        raise ValueError(f"unknown dataset(s) {unknown}; known: {list(DATASETS)}")
    results, skipped, av_analysis, timing = {}, {}, {}, {}
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for name in tqdm(cfg.datasets, desc="FD table datasets", disable=not progress):
        spec = DATASETS[name]
        w, c = time.perf_counter(), time.process_time()
        try:
            data = spec.build(data_dir, cfg)
        except (FileNotFoundError, ImportError) as err:
            skipped[name] = str(err)
            continue
        res = fit_and_score(
            data,
            cfg,
            train_ratio=spec.train_ratio,
            aggregations=spec.aggregations,
            headline=spec.headline,
            progress=progress,
        )
        res["layout"] = spec.layout
        results[name] = res
        if "is_av" in data.meta:
            av_analysis[name] = _av_vs_hv(data, out / f"av_vs_hv_{name}.png")
        timing[name] = {"wall_s": time.perf_counter() - w, "cpu_s": time.process_time() - c}
    timing["total"] = {"wall_s": time.perf_counter() - wall0, "cpu_s": time.process_time() - cpu0}
    write_json_atomic(json_out, results)
    meta = {
        "config": asdict(cfg),
        "skipped": skipped,
        "av_vs_hv_cells": av_analysis,
        "timing": timing,
        "data_dir": None if data_dir is None else str(data_dir),
    }
    write_json_atomic(out / "fd_table_config.json", meta)
    _report(results, skipped, out, av_analysis)
    return results


def _av_vs_hv(data, png) -> dict:
    """Paper Sec. 5.3: FD scatter of cells with AVs vs HV-only cells, and their spread."""
    from ..recon.scatter import fd_spread

    is_av = np.asarray(data.meta["is_av"], dtype=bool)
    out = {}
    for label, m in (("with_av", is_av), ("hv_only", ~is_av)):
        r, q, v = data.density_vpm[m] * 1000, data.flow_vps[m] * 3600, data.speed_mps[m]
        out[label] = {
            "cells": int(m.sum()),
            "mean_speed_mps": float(v.mean()) if m.any() else float("nan"),
            "mean_density_vpkm": float(r.mean()) if m.any() else float("nan"),
            "fd_spread_vph": fd_spread(r, q, 2.0) if m.sum() > 2 else float("nan"),
        }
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
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def _f(x) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.2f}"


def _agg_cell(r: dict, agg: str) -> str:
    k = f"V_rho_omega_{agg}_pct"
    if k not in r:
        return "-"
    star = " *" if r["aggregation"] == agg else ""
    return f"{_f(r[k])} ({_f(r[f'V_rho_omega_{agg}_rel_l2_pct'])}){star}"


def _report(results: dict, skipped: dict, out: Path, av_analysis: dict | None = None) -> None:
    lines = [
        "# Calibration error: V(rho) vs V(rho, omega_hat) with the data-driven omega (Sec. 5)",
        "",
        (
            "Test cells; E_FD = sqrt(mean(((v_hat - v) / v)^2)) x 100 on cells with v >= 0.5 m/s, relative L2 = "
            "||v_hat - v|| / ||v|| x 100 in brackets. omega_hat: the paper's sum over the cell's vehicles, and the "
            "mean over them (not the paper's); the headline V(rho, omega_hat) is marked *. Baseline: the "
            "untrained cell speed = mean of the vehicles' own mean speeds in the cell. Slow: cells below "
            f"{SLOW_CELL_MPS:g} m/s (all / test) and their share of V(rho)'s squared relative error."
        ),
        "",
        (
            "| dataset | cells | split | V(rho) % | V(rho, omega_hat) sum % | V(rho, omega_hat) mean % | "
            "mean-speed baseline % | slow cells | slow share of V(rho) error |"
        ),
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        lines.append(
            f"| {name} ({r['layout']}) | {r['cells']} | {r['train_ratio']:.0%} / {1 - r['train_ratio']:.0%} | "
            f"{_f(r['V_rho_pct'])} ({_f(r['V_rho_rel_l2_pct'])}) | {_agg_cell(r, 'sum')} | "
            f"{_agg_cell(r, 'mean')} | {_f(r['mean_speed_baseline_pct'])} "
            f"({_f(r['mean_speed_baseline_rel_l2_pct'])}) | {r['slow_cells']} / {r['slow_test_cells']} | "
            f"{_f(100 * r['slow_share_of_V_rho_sq_error'])} % |"
        )
    for name, why in skipped.items():
        lines.append(f"| {name} | skipped: {why} | | | | | | | |")
    lines += ["", "Paper:", "", "| data | V(rho) % | V(rho, omega) % |", "|---|---|---|"]
    lines += [f"| {k} | {a} | {b} |" for k, (a, b) in PAPER_TABLE.items()]
    for name, a in (av_analysis or {}).items():
        lines += [
            "",
            f"AV vs HV cells ({name}, paper Sec. 5.3):",
            "",
            ("| cells | count | mean speed (m/s) | mean density (veh/km) | FD spread (veh/h) |"),
            "|---|---|---|---|---|",
        ]
        for label, st in a.items():
            lines.append(
                f"| {label} | {st['cells']} | {st['mean_speed_mps']:.2f} | {st['mean_density_vpkm']:.1f} | "
                f"{st['fd_spread_vph']:.1f} |"
            )
        lines.append(f"\n![AV vs HV cells](av_vs_hv_{name}.png)")
    lines += ["", "![errors](fd_table.png)"]
    write_text_atomic(out / "fd_table.md", "\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if results:
        fig, ax = plt.subplots(figsize=(7.5, 3.8))
        names = list(results)
        x = np.arange(len(names))
        bars = (
            ("V(rho)", "V_rho_pct"),
            ("V(rho, omega_hat) *", "V_rho_omega_pct"),
            ("mean-speed baseline", "mean_speed_baseline_pct"),
        )
        for k, (label, key) in enumerate(bars):
            ax.bar(x + (k - 1) * 0.27, [results[n][key] for n in names], 0.27, label=label)
        ax.set_xticks(x, names)
        ax.set_ylabel("test E_FD (%)")
        ax.legend()
        ax.grid(alpha=0.3, axis="y")
        fig.tight_layout()
        with atomic_path(out / "fd_table.png") as tmp:
            fig.savefig(tmp, dpi=110)
        plt.close(fig)
