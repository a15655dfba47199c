"""Scarce-data pipeline (paper Sec. 5) as a prediction: V(rho) vs V(rho, omega_hat) with the
data-driven omega, against the predictors that use the same information.

Datasets (:data:`DATASETS`; each row says how its cells are made and split):

- ``sim_ring``: the heterogeneous simulated ring (40 drivers, 800 m), cells 80 m x 5 s after the
  warm-up, random 60 % training cells. 80 m is shorter than a vehicle's transit (6.7 s at
  ~12 m/s), so most vehicles are in a cell for all of its duration.
- ``ngsim_i80_0400``: NGSIM I-80 04:00-04:15 (Coifman & Li 2017 re-extraction), lanes 1-6, each
  lane its own cells of 28 m x 5 s on the 84 m section (3 cells per lane, 3-6 vehicles each),
  random 60 % training cells. Small cells: 2.8 % of them are slower than 3 m/s, and a relative
  error divides by that speed.
- ``ngsim_all_lanes``: the same data as one cell per 5 s over the whole 84 m section and all six
  lanes (density summed over lanes, about 160-370 veh/km, the paper's "> 200 veh/km" range; 25-38
  vehicles per cell; the paper gives no grid, this is our reading of it). Headline split:
  time-blocked (the last 20 % of the rows test, training cells sharing a vehicle with a test cell
  purged); beside it the random 80 / 20 split (``random_split``) and the vehicle split
  (``vehicle_split``), and the scarce-data setting (``scarce_data``).
- ``highway_sim`` (where the highway-env bridge is available): the simulated 4-lane highway,
  per-lane 100 m x 5 s cells, random 60 %.

For each split: V(rho) (neural, one input, DESIGN 2.6) and the 7 x 50 mapping (ALL features,
DESIGN 2.7) are fitted on the training cells; on the test cells every predictor below gets E_FD
(``{name}_pct`` and ``{name}_rms_pct``: the root mean square of relative errors, the paper's
form), the mean absolute relative error (``{name}_mean_abs_pct``), the relative L2 error and a
bootstrap 95 % interval over the test cells (``{name}_ci95_pct``); ``rms_pct`` and
``mean_abs_pct`` collect them by name:

- ``V_rho``: V(rho) alone;
- ``V_rho_omega``: omega_hat V(rho), with the paper's aggregation omega_hat = sum_k g(f_k)
  (``V_rho_omega_sum``) and with the mean over the cell's vehicles (``V_rho_omega_mean``,
  ``MappingConfig(aggregate="mean")``, not the paper's; the headline is named in ``aggregation``);
- ``persistence``, ``in_cell_mean`` (the time-weighted mean of the observed vehicles' samples,
  the reconstruction ceiling) and ``constant`` (:mod:`.fd_prediction`);
- ``mean_speed_baseline``: the unweighted mean of the vehicles' own mean speeds in the cell
  (:func:`mean_speed_baseline`; the mapping's features include each vehicle's own speed);

and the number of cells slower than 3 m/s (``slow_cells``, all cells; ``slow_test_cells``) with
their share of V(rho)'s squared relative error, and whether V(rho) passed its constraint check
(``fd_constraints_ok``). ``scarce_data``: one item per observed fraction (5, 10, 20 % of the
vehicles) with ``fraction``, ``V_rho_omega_pct`` and ``observed_mean_pct`` (the observed
vehicles' time-weighted mean speed), means over ``scarce_draws`` random draws with t intervals.

Writes the JSON (``{dataset: {...}}``, the contract of DESIGN 4), ``fd_table.md``,
``fd_table.png`` and ``fd_table_config.json`` in the output folder, all atomically.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.stats import t as student_t
from tqdm.auto import tqdm

from ..fileio import atomic_path, write_json_atomic, write_text_atomic
from ..recon.fd import NeuralFDConfig, efd_sums, relative_l2_pct
from ..recon.fd.batch import FDJob, fit_neural_fds
from ..recon.mapping import (
    FEATURE_NAMES,
    CellDataset,
    MappingConfig,
    build_cell_dataset,
    fit_mapping,
    omega_targets,
    split_cells,
)
from .fd_prediction import (
    bootstrap_ci,
    in_cell_mean_speed,
    observed_vehicles,
    persistence_speed,
    shared_vehicle_share,
    speed_errors,
    time_blocked_split,
    vehicle_split,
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
    "evaluate_dataset",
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
    """How a dataset's cells are made (``build(data_dir, cfg)``) and scored: ``splits`` (the
    first is the headline, its numbers are the row's top-level keys) and whether the scarce-data
    setting runs on it."""

    build: Callable
    train_ratio: float
    aggregations: tuple[str, ...]
    headline: str
    layout: str
    splits: tuple[str, ...] = ("random",)
    scarce_data: bool = False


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
    "ngsim_all_lanes": DatasetSpec(
        _ngsim_all_lanes,
        0.8,
        ("sum", "mean"),
        "mean",
        "all 6 lanes, 84 m x 5 s",
        splits=("time_blocked", "random", "vehicle"),
        scarce_data=True,
    ),
    "highway_sim": DatasetSpec(_highway, 0.6, ("sum", "mean"), "mean", "per lane, 100 m x 5 s"),
}
PREDICTORS = (
    "V_rho",
    "V_rho_omega",
    "persistence",
    "in_cell_mean",
    "mean_speed_baseline",
    "constant",
)


@dataclass
class FDTableConfig:
    fd_epochs: int = 50_000
    mapping_epochs: int = 6000  # measured on sim_ring: 3000 -> 0.47, 6000 -> 0.40, 10000 -> 0.37 of V(rho)'s error
    seed: int = 0
    datasets: tuple[str, ...] = ("sim_ring", "ngsim_i80_0400", "ngsim_all_lanes", "highway_sim")
    highway_duration_s: float = 300.0  # the simulated highway's recording
    scarce_fractions: tuple[float, ...] = (0.05, 0.10, 0.20)
    scarce_draws: int = 5  # random draws of the observed vehicles per fraction
    n_boot: int = 2000

    @classmethod
    def quick(cls) -> FDTableConfig:
        return cls(fd_epochs=3000, mapping_epochs=800, highway_duration_s=150.0, scarce_draws=3)


def dataset_cells(name: str, data_dir=None, cfg: FDTableConfig | None = None) -> CellDataset:
    """The CellDataset of a named dataset (FileNotFoundError where its data is absent)."""
    if name not in DATASETS:
        raise ValueError(f"unknown dataset {name!r}; known: {list(DATASETS)}")
    return DATASETS[name].build(data_dir, cfg)


def mean_speed_baseline(data: CellDataset) -> np.ndarray:
    """Untrained cell speed: the mean over the cell's vehicles of each one's mean speed in the cell
    (unweighted: a vehicle seen for 0.1 s counts as much as one seen for 5 s).

    This is the feature ``speed_mean`` of the mapping averaged per cell, with no fitted parameter;
    :func:`gsom_env.experiments.fd_prediction.in_cell_mean_speed` is its time-weighted form."""
    col = FEATURE_NAMES.index("speed_mean")
    n = np.bincount(data.cell, minlength=len(data))
    total = np.bincount(data.cell, weights=data.features[:, col], minlength=len(data))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, total / np.maximum(n, 1), np.nan)


def _fit_fd1(data: CellDataset, trains: dict[str, np.ndarray], cfg: FDTableConfig, progress: bool) -> dict:
    """V(rho) per distinct training mask, fitted together (gsom_env.recon.fd.batch)."""
    pin_torch_threads()
    keys = list(trains)
    jobs = [
        FDJob(
            data.density_vpm,
            data.speed_mps,
            None,
            NeuralFDConfig(inputs=1, epochs=cfg.fd_epochs, seed=cfg.seed),
            trains[k],
        )
        for k in keys
    ]
    return dict(zip(keys, fit_neural_fds(jobs, progress=progress)))


def _predictors(data, d_obs, fd1, omega_hat, train, keep=None) -> dict[str, np.ndarray]:
    base = fd1(data.density_vpm)
    out = {
        "V_rho": base,
        "persistence": persistence_speed(data),
        "in_cell_mean": in_cell_mean_speed(data, keep),
        "mean_speed_baseline": mean_speed_baseline(d_obs),
        "constant": np.full(len(data), float(np.mean(data.speed_mps[train]))),
    }
    for agg, om in omega_hat.items():
        out[f"V_rho_omega_{agg}"] = om * base
    return out


def _score(res: dict, preds: dict, v: np.ndarray, mask: np.ndarray, cfg: FDTableConfig) -> None:
    """``{name}_pct`` (E_FD, RMS), ``{name}_rms_pct`` (the same, named), ``{name}_mean_abs_pct``,
    ``{name}_rel_l2_pct``, ``{name}_ci95_pct`` (bootstrap over the test cells), ``{name}_cells``."""
    for name, p in preds.items():
        ok = mask & np.isfinite(p)
        e = speed_errors(p[ok], v[ok])
        res[f"{name}_pct"] = res[f"{name}_rms_pct"] = e["rms_pct"]
        res[f"{name}_mean_abs_pct"] = e["mean_abs_pct"]
        res[f"{name}_rel_l2_pct"] = relative_l2_pct(p[ok], v[ok]) if ok.any() else float("nan")
        res[f"{name}_ci95_pct"] = bootstrap_ci(p[ok], v[ok], n_boot=cfg.n_boot, seed=cfg.seed)["rms_pct"]
        res[f"{name}_cells"] = e["cells"]


def fit_and_score(
    data: CellDataset,
    cfg: FDTableConfig,
    *,
    train_ratio: float = 0.6,
    aggregations: tuple[str, ...] = ("sum",),
    headline: str = "sum",
    train=None,
    test=None,
    keep=None,
    fd1=None,
    split: str = "random",
    features: str = "ALL",
    hidden_layers: int = 7,
    width: int = 50,
    progress: bool = False,
) -> dict:
    """Fit the mapping (one per aggregation) on the training cells and score V(rho), V(rho, omega_hat)
    and the predictors of :mod:`.fd_prediction` on the test cells.

    ``train`` / ``test``: cell masks (default: a random ``train_ratio`` split and its complement);
    ``keep``: the per-vehicle entries whose features may be used (default: all); ``fd1``: V(rho)
    (default: fitted here on the training cells)."""
    if headline not in aggregations:
        raise ValueError(f"headline aggregation {headline!r} is not among {aggregations}")
    pin_torch_threads()
    train = split_cells("random", data, ratio=train_ratio, seed=cfg.seed) if train is None else np.asarray(train, bool)
    test = ~train if test is None else np.asarray(test, bool)
    if fd1 is None:
        fd1 = _fit_fd1(data, {"train": train}, cfg, progress)["train"]
    d_obs = data if keep is None else data.select_entries(keep)
    has = np.bincount(d_obs.cell, minlength=len(data)) > 0
    omega, valid = omega_targets(fd1, data)
    train_ok, test_ok = train & valid & has, test & valid & has
    v = data.speed_mps
    omega_hat = {}
    for agg in aggregations:
        m = fit_mapping(
            d_obs,
            omega,
            train_ok,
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
        omega_hat[agg] = m.predict(d_obs.features, d_obs.cell, len(data))
    preds = _predictors(data, d_obs, fd1, omega_hat, train_ok, keep)
    preds["V_rho_omega"] = preds[f"V_rho_omega_{headline}"]
    res: dict = {"split": split, "aggregation": headline}
    _score(res, preds, v, test_ok, cfg)
    res["rms_pct"] = {k: res[f"{k}_rms_pct"] for k in PREDICTORS}
    res["mean_abs_pct"] = {k: res[f"{k}_mean_abs_pct"] for k in PREDICTORS}
    slow = v < SLOW_CELL_MPS
    sq_all, _ = efd_sums(preds["V_rho"][test_ok], v[test_ok])
    sq_slow, _ = efd_sums(preds["V_rho"][test_ok & slow], v[test_ok & slow])
    res.update(
        {
            "cells": len(data),
            "train_cells": int(train_ok.sum()),
            "test_cells": int(test_ok.sum()),
            "train_ratio": float(train.sum() / len(data)),
            "cells_without_omega": int((~valid).sum()),
            "slow_cells": int(slow.sum()),
            "slow_test_cells": int((test_ok & slow).sum()),
            "slow_share_of_V_rho_sq_error": sq_slow / sq_all if sq_all > 0 else float("nan"),
            "vehicles_per_cell_median": float(np.median(data.n_vehicles)),
            "density_range_vpkm": [float(data.density_vpm.min() * 1000), float(data.density_vpm.max() * 1000)],
            "fd_constraints_ok": bool(fd1.report.ok),
            "fd_report": fd1.report.message,
        }
    )
    if data.vehicle is not None:
        res["shared_vehicle_share"] = shared_vehicle_share(d_obs, train_ok, test_ok)
    res["reduction_pct"] = 100 * (1 - res["V_rho_omega_pct"] / res["V_rho_pct"])
    return res


def _mean_ci(values) -> tuple[float, list[float]]:
    """Mean and Student t 95 % interval of the finite values (over the random draws)."""
    x = np.asarray(values, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), [float("nan"), float("nan")]
    half = float(student_t.ppf(0.975, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size)) if x.size > 1 else float("nan")
    return float(x.mean()), [float(x.mean() - half), float(x.mean() + half)]


def _scarce_data(data: CellDataset, fd1, train, test, cfg: FDTableConfig, progress: bool) -> list[dict]:
    """Features from a random fraction of the vehicles (training and test cells alike; targets the
    cells' own speeds, density from all vehicles) against the mean speed of those observed vehicles."""
    items = []
    for frac in cfg.scarce_fractions:
        draws = []
        for k in range(cfg.scarce_draws):
            keep = observed_vehicles(data, frac, seed=cfg.seed + 1000 * k + 1)
            r = fit_and_score(
                data,
                cfg,
                aggregations=("mean",),
                headline="mean",
                train=train,
                test=test,
                keep=keep,
                fd1=fd1,
                split="time_blocked",
                progress=progress,
            )
            n_obs = np.bincount(data.cell[keep], minlength=len(data))
            draws.append(
                {
                    "seed": cfg.seed + 1000 * k + 1,
                    **{
                        f"{p}_pct": r[f"{p}_pct"]
                        for p in ("V_rho", "V_rho_omega", "in_cell_mean", "persistence", "constant")
                    },
                    **{f"{p}_mean_abs_pct": r[f"{p}_mean_abs_pct"] for p in ("V_rho", "V_rho_omega", "in_cell_mean")},
                    "test_cells": r["test_cells"],
                    "observed_vehicles_per_test_cell_median": float(np.median(n_obs[test & (n_obs > 0)]))
                    if (test & (n_obs > 0)).any()
                    else 0.0,
                }
            )

        item: dict = {"fraction": frac, "aggregation": "mean", "split": "time_blocked", "draws": draws}
        for key, name in (
            ("V_rho_omega_pct", "V_rho_omega_pct"),
            ("in_cell_mean_pct", "observed_mean_pct"),
            ("V_rho_pct", "V_rho_pct"),
            ("V_rho_omega_mean_abs_pct", "V_rho_omega_mean_abs_pct"),
            ("in_cell_mean_mean_abs_pct", "observed_mean_mean_abs_pct"),
        ):
            item[name], item[name.replace("_pct", "_ci95_pct")] = _mean_ci([d[key] for d in draws])
        item["V_rho_omega_rms_pct"], item["observed_mean_rms_pct"] = item["V_rho_omega_pct"], item["observed_mean_pct"]
        diffs = np.array([d["V_rho_omega_pct"] - d["in_cell_mean_pct"] for d in draws], float)
        item["mapping_minus_observed_mean_pct"] = float(diffs.mean())
        item["test_cells"] = float(np.mean([d["test_cells"] for d in draws]))
        item["observed_vehicles_per_test_cell_median"] = float(
            np.median([d["observed_vehicles_per_test_cell_median"] for d in draws])
        )
        items.append(item)
    return items


def evaluate_dataset(name: str, data: CellDataset, cfg: FDTableConfig, *, progress: bool = False) -> dict:
    """Every split of the dataset's spec (the first is the headline) and, where asked, the scarce-data setting."""
    spec = DATASETS[name]
    masks: dict[str, tuple] = {}
    random_train = split_cells("random", data, ratio=spec.train_ratio, seed=cfg.seed)
    for sp in spec.splits:
        if sp == "random":
            masks[sp] = (random_train, ~random_train, None, {"split": "random"})
        elif sp == "time_blocked":
            tr, te, rep = time_blocked_split(data, spec.train_ratio)
            masks[sp] = (tr, te, None, rep)
        elif sp == "vehicle":
            tr, te, keep, rep = vehicle_split(data, spec.train_ratio, seed=cfg.seed, train=random_train)
            masks[sp] = (tr, te, keep, rep)
        else:
            raise ValueError(f"unknown split {sp!r}; use random, time_blocked or vehicle")
        if masks[sp][0].sum() < 2 or masks[sp][1].sum() < 1:
            raise ValueError(
                f"{name}: the {sp} split leaves {int(masks[sp][0].sum())} training and {int(masks[sp][1].sum())} test "
                "cells (a closed ring keeps its vehicles, so the time-blocked purge removes every training cell); "
                "use the random split there"
            )
    fd_train = {sp: m[0] for sp, m in masks.items() if sp != "vehicle"}
    if "vehicle" in masks:
        fd_train.setdefault("random", random_train)
    fds = _fit_fd1(data, fd_train, cfg, progress)
    results = {}
    for sp, (tr, te, keep, rep) in masks.items():
        fd1 = fds["random" if sp == "vehicle" else sp]
        r = fit_and_score(
            data,
            cfg,
            aggregations=spec.aggregations,
            headline=spec.headline,
            train=tr,
            test=te,
            keep=keep,
            fd1=fd1,
            split=sp,
            progress=progress,
        )
        r["split_report"] = rep
        results[sp] = r
    head = spec.splits[0]
    out = dict(results[head])
    for sp in spec.splits[1:]:
        out[f"{sp}_split"] = results[sp]
    out["layout"] = spec.layout
    if spec.scarce_data:
        tr, te, _, _ = masks[head]
        out["scarce_data"] = _scarce_data(data, fds[head], tr, te, cfg, progress)
    return out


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
    results: dict = {}
    skipped: dict = {}
    av_analysis: dict = {}
    timing: dict = {}
    load0 = os.getloadavg()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for name in tqdm(cfg.datasets, desc="FD table datasets", disable=not progress):
        spec = DATASETS[name]
        w, c = time.perf_counter(), time.process_time()
        try:
            data = spec.build(data_dir, cfg)
        except (FileNotFoundError, ImportError) as err:
            skipped[name] = str(err)
            continue
        res = evaluate_dataset(name, data, cfg, progress=progress)
        results[name] = res
        if "is_av" in data.meta:
            av_analysis[name] = _av_vs_hv(data, out / f"av_vs_hv_{name}.png")
        timing[name] = {"wall_s": time.perf_counter() - w, "cpu_s": time.process_time() - c}
    timing["total"] = {
        "wall_s": time.perf_counter() - wall0,
        "cpu_s": time.process_time() - cpu0,
        "load_average_start": list(load0),
        "load_average_end": list(os.getloadavg()),
    }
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
    return f"{_f(r[k])} ({_f(r[f'V_rho_omega_{agg}_mean_abs_pct'])}){star}"


def _err(r: dict, name: str, ci: bool = False) -> str:
    s = f"{_f(r.get(f'{name}_pct'))} ({_f(r.get(f'{name}_mean_abs_pct'))})"
    if ci and f"{name}_ci95_pct" in r:
        lo, hi = r[f"{name}_ci95_pct"]
        s += f" [{_f(lo)}, {_f(hi)}]"
    return s


def _report(results: dict, skipped: dict, out: Path, av_analysis: dict | None = None) -> None:
    lines = [
        "# Calibration error: V(rho) vs V(rho, omega_hat) with the data-driven omega (Sec. 5), as a prediction",
        "",
        (
            "Test cells. Every error is E_FD = sqrt(mean(((v_hat - v) / v)^2)) x 100, the root mean square of the "
            "relative errors (the paper's form), on cells with v >= 0.5 m/s; the mean absolute relative error in "
            "brackets; [95 % bootstrap interval over the test cells] where shown. omega_hat: the paper's sum over the "
            "cell's vehicles, and the mean over them (not the paper's); the headline V(rho, omega_hat) is marked *. "
            "Predictors: persistence = the same cell one row earlier; in-cell mean = time-weighted mean of the "
            "observed vehicles' speed samples in the cell (the reconstruction ceiling); mean-speed baseline = "
            "unweighted mean of the vehicles' own mean speeds; constant = the training cells' mean speed. Slow: "
            f"cells below {SLOW_CELL_MPS:g} m/s (all / test). FD: whether V(rho) passed its constraint check."
        ),
        "",
        (
            "| dataset | cells | split (train / test) | V(rho) % | V(rho, omega_hat) sum % | V(rho, omega_hat) mean % | "
            "persistence % | in-cell mean % | mean-speed baseline % | constant % | slow cells | FD constraints |"
        ),
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        lines.append(
            f"| {name} ({r['layout']}) | {r['cells']} | {r['split']} ({r['train_cells']} / {r['test_cells']}) | "
            f"{_err(r, 'V_rho', ci=True)} | {_agg_cell(r, 'sum')} | {_agg_cell(r, 'mean')} | {_err(r, 'persistence')} | "
            f"{_err(r, 'in_cell_mean')} | {_err(r, 'mean_speed_baseline')} | {_err(r, 'constant')} | "
            f"{r['slow_cells']} / {r['slow_test_cells']} | {'ok' if r['fd_constraints_ok'] else 'FAILED: ' + r['fd_report']} |"
        )
    for name, why in skipped.items():
        lines.append(f"| {name} | skipped: {why} |" + " |" * 10)
    for name, r in results.items():
        splits = [(r["split"], r)] + [
            (k[: -len("_split")], v) for k, v in r.items() if k.endswith("_split") and isinstance(v, dict)
        ]
        if len(splits) > 1:
            lines += [
                "",
                f"## {name}: the splits",
                "",
                "| split | train / test cells | shared vehicles | V(rho) % | V(rho, omega_hat) % | persistence % | in-cell mean % | constant % |",
                "|---|---|---|---|---|---|---|---|",
            ]
            for sp, x in splits:
                sh = x.get("shared_vehicle_share", float("nan"))
                lines.append(
                    f"| {sp} | {x['train_cells']} / {x['test_cells']} | {_f(100 * sh)} % | {_err(x, 'V_rho', True)} | "
                    f"{_err(x, 'V_rho_omega', True)} | {_err(x, 'persistence', True)} | {_err(x, 'in_cell_mean', True)} | "
                    f"{_err(x, 'constant')} |"
                )
        if "scarce_data" in r:
            lines += [
                "",
                f"## {name}: scarce data (features of a random share of the vehicles, {r['split']} split)",
                "",
                (
                    "Mean over the random draws of the observed vehicles, [t 95 % interval over the draws]; the observed "
                    "mean is the time-weighted mean speed of the observed vehicles in the cell."
                ),
                "",
                "| observed share | observed vehicles per test cell (median) | test cells | V(rho, omega_hat) % | observed mean % | V(rho) % | draws |",
                "|---|---|---|---|---|---|---|",
            ]
            for it in r["scarce_data"]:

                def ci(k, it=it):
                    return f"[{_f(it[k][0])}, {_f(it[k][1])}]"

                lines.append(
                    f"| {100 * it['fraction']:.0f} % | {it['observed_vehicles_per_test_cell_median']:.0f} | {it['test_cells']:.0f} | "
                    f"{_f(it['V_rho_omega_pct'])} {ci('V_rho_omega_ci95_pct')} | {_f(it['observed_mean_pct'])} "
                    f"{ci('observed_mean_ci95_pct')} | {_f(it['V_rho_pct'])} | {len(it['draws'])} |"
                )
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
            ("persistence", "persistence_pct"),
            ("in-cell mean", "in_cell_mean_pct"),
            ("constant", "constant_pct"),
        )
        w = 0.8 / len(bars)
        for k, (label, key) in enumerate(bars):
            ax.bar(x + (k - len(bars) / 2 + 0.5) * w, [results[n][key] for n in names], w, label=label)
        ax.set_xticks(x, names)
        ax.set_ylabel("test E_FD, RMS of relative errors (%)")
        ax.set_yscale("log")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3, axis="y")
        fig.tight_layout()
        with atomic_path(out / "fd_table.png") as tmp:
            fig.savefig(tmp, dpi=110)
        plt.close(fig)
