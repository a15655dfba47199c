"""Data-driven traffic attribute for scarce data (paper Sec. 5, DESIGN 2.7).

Step 1. Fit a one-input neural FD V(rho) (``gsom_env.recon.fd``) and set, per cell,
omega_ji = v_ji / V(rho_ji), so that V(rho, omega) = omega V(rho). omega is defined only where
V(rho) >= 0.5 m/s (:func:`omega_targets`): near jam density V -> 0 and the ratio explodes (one
NGSIM cell with V = -0.002 m/s gave omega = -40); such cells are left out of training and
testing and counted.

Step 2. Every vehicle k seen in cell (j, i) gets a feature vector f_jik of 8 values, all from its
own samples inside that cell: the cell density; mean and std of its speed; mean and std of its
acceleration; mean, mean-absolute and std of its jerk (acceleration and jerk by the
Savitzky-Golay derivatives of ``gsom_env.recon.jerk``, computed on the whole trajectory, then
cut by cell). A network g (7 hidden layers x 50, tanh) maps f to a contribution and

    omega_hat_ji = sum_{k in N_ji} g(f_jik),     loss = mean_ji (omega_hat_ji - omega_ji)^2.

``MappingConfig.aggregate = "mean"`` (not the paper's; "sum" is the default) uses the mean
(1 / |N_ji|) sum_k g(f_jik) instead: where the number of vehicles in a cell varies a lot at the
same density (sparse, fast multi-lane cells, 1 to 7 vehicles in a 100 m x 5 s lane cell), the sum
cannot be normalised by any function of the features, and the mean can.

Features are z-scored with the training cells' statistics. Adam (1e-3 decaying to 5e-5), full
batch. The calibration error of
V(rho, omega_hat) = omega_hat V(rho) against the measured cell speed, E = sqrt(mean(((v_hat - v)
/ v)^2)) x 100 % on test cells (v >= 0.5 m/s), is compared with V(rho)'s on the same cells.

Feature variants (:data:`FEATURE_SETS`): MACRO (density only), MICRO-v/-a/-j (one kind of
micro statistic), MICRO (all seven micro statistics), MACRO-v/-a/-j (density plus one kind),
ALL (the 8). Splits (:func:`split_cells`): random train ratio, density range (train on
100-150 veh/km), omega (train on omega < 1, test on > 1), time (train on the first part).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np
import pandas as pd

from .edie import EdieGrid, edie_cells, unwrap_ring_positions
from .fd import MIN_SPEED_FOR_ERROR_MPS, NeuralFD, relative_l2_pct, speed_error_pct
from .jerk import _window

__all__ = [
    "FEATURE_NAMES",
    "FEATURE_SETS",
    "CellDataset",
    "build_cell_dataset",
    "split_cells",
    "MappingConfig",
    "OmegaMapping",
    "fit_mapping",
    "evaluate_mapping",
    "speed_error_pct",
    "omega_targets",
    "MAPPING_FORMAT",
]

MAPPING_FORMAT = "gsom_env.omega_mapping/2"

FEATURE_NAMES = (
    "density",
    "speed_mean",
    "speed_std",
    "accel_mean",
    "accel_std",
    "jerk_mean",
    "jerk_absmean",
    "jerk_std",
)
_V, _A, _J = ["speed_mean", "speed_std"], ["accel_mean", "accel_std"], ["jerk_mean", "jerk_absmean", "jerk_std"]
FEATURE_SETS = {
    "MACRO": ["density"],
    "MICRO-v": _V,
    "MICRO-a": _A,
    "MICRO-j": _J,
    "MICRO": _V + _A + _J,
    "MACRO-v": ["density"] + _V,
    "MACRO-a": ["density"] + _A,
    "MACRO-j": ["density"] + _J,
    "ALL": list(FEATURE_NAMES),
}


@dataclass(frozen=True)
class CellDataset:
    """Occupied cells (arrays (C,)) and per-vehicle per-cell features (E, 8) with ``cell`` (E,)
    the row of the cell each entry belongs to; where known (:func:`build_cell_dataset`),
    ``vehicle`` (E,) the vehicle's integer code (one code per ``vehicle_id`` over all lanes) and
    ``n_samples`` (E,) how many of its samples fell in the cell (its time there, in sampling
    intervals)."""

    density_vpm: np.ndarray
    speed_mps: np.ndarray
    flow_vps: np.ndarray
    t0_s: np.ndarray
    x0_m: np.ndarray
    lane: np.ndarray
    n_vehicles: np.ndarray
    cell: np.ndarray
    features: np.ndarray
    meta: dict = field(default_factory=dict)
    vehicle: np.ndarray | None = None
    n_samples: np.ndarray | None = None

    def __len__(self) -> int:
        return self.density_vpm.size

    def select_entries(self, keep: np.ndarray) -> CellDataset:
        """The same cells with only the per-vehicle entries of ``keep`` (E,) (e.g. the observed
        vehicles); a cell may be left without entries (the mapping then has nothing to say there)."""
        keep = np.asarray(keep, dtype=bool)
        if keep.shape != self.cell.shape:
            raise ValueError(f"keep has {keep.size} values for {self.cell.size} entries")
        return replace(
            self,
            cell=self.cell[keep],
            features=self.features[keep],
            vehicle=None if self.vehicle is None else self.vehicle[keep],
            n_samples=None if self.n_samples is None else self.n_samples[keep],
        )

    def frame(self) -> pd.DataFrame:
        return pd.DataFrame(
            {
                "t0_s": self.t0_s,
                "x0_m": self.x0_m,
                "lane": self.lane,
                "density_vpm": self.density_vpm,
                "flow_vps": self.flow_vps,
                "speed_mps": self.speed_mps,
                "n_vehicles": self.n_vehicles,
            }
        )


def _kinematics(g: pd.DataFrame, window_s: float):
    from scipy.signal import savgol_filter

    v = g["speed_mps"].to_numpy()
    t = g["time_s"].to_numpy()
    if v.size < 3:
        return np.zeros_like(v), np.zeros_like(v)
    dt = float(np.median(np.diff(t)))
    w = _window(dt, window_s, 3)
    if v.size < w:
        return np.gradient(v, t), np.zeros_like(v)
    return (
        savgol_filter(v, w, 3, deriv=1, delta=dt, mode="interp"),
        savgol_filter(v, w, 3, deriv=2, delta=dt, mode="interp"),
    )


def build_cell_dataset(
    df: pd.DataFrame,
    *,
    dx_m: float,
    dt_s: float,
    ring_length_m: float | None = None,
    per_lane: bool = False,
    t0_s: float | None = None,
    t1_s: float | None = None,
    x0_m: float | None = None,
    x1_m: float | None = None,
    window_s: float = 1.0,
    max_gap_s: float | None = None,
) -> CellDataset:
    """Edie cells (per lane if ``per_lane``) and the 8 features of every vehicle in every cell."""
    L = ring_length_m if ring_length_m is not None else df.attrs.get("ring_length_m")
    lanes = sorted(df["lane_id"].dropna().unique()) if per_lane else [None]
    t_lo = float(df["time_s"].min()) if t0_s is None else t0_s
    t_hi = float(df["time_s"].max()) if t1_s is None else t1_s
    out: dict[str, list[np.ndarray]] = {
        k: []
        for k in (
            "density_vpm",
            "speed_mps",
            "flow_vps",
            "t0_s",
            "x0_m",
            "lane",
            "n_vehicles",
            "cell",
            "features",
            "vehicle",
            "n_samples",
        )
    }
    _, all_ids = pd.factorize(df["vehicle_id"], sort=True)
    global_code = {v: i for i, v in enumerate(all_ids)}
    offset = 0
    for lane in lanes:
        d = df if lane is None else df[df["lane_id"] == lane]
        d = d.sort_values(["vehicle_id", "time_s"], kind="stable")
        codes, lane_ids = pd.factorize(d["vehicle_id"])  # lane_ids[code] = vehicle_id
        t = d["time_s"].to_numpy(float)
        x = d["position_m"].to_numpy(float)
        if L is not None:
            x = unwrap_ring_positions(codes, x, float(L))
            grid = EdieGrid.regular(dx_m=dx_m, dt_s=dt_s, t0_s=t_lo, t1_s=t_hi, ring_length_m=float(L))
        else:
            lo = float(df["position_m"].min()) if x0_m is None else x0_m
            hi = float(df["position_m"].max()) if x1_m is None else x1_m
            grid = EdieGrid.regular(dx_m=dx_m, dt_s=dt_s, t0_s=t_lo, t1_s=t_hi, x0_m=lo, x1_m=hi)
        same = codes[1:] == codes[:-1]
        dts = np.diff(t)[same]
        gap = (
            max_gap_s if max_gap_s is not None else (2.5 * float(np.median(dts[dts > 0])) if np.any(dts > 0) else None)
        )
        cells = edie_cells(codes, t, x, grid, max_gap_s=gap)
        n_t, n_x = grid.shape
        # sample kinematics per vehicle, then cut by cell
        acc = np.empty(len(d))
        jerk = np.empty(len(d))
        starts = np.flatnonzero(np.concatenate([[True], ~same]))
        stops = np.append(starts[1:], len(d))
        for a, b in zip(starts, stops):
            acc[a:b], jerk[a:b] = _kinematics(d.iloc[a:b], window_s)
        xm = np.mod(x, L) if L is not None else x
        j = np.searchsorted(grid.t_edges_s, t, side="right") - 1
        i = np.searchsorted(grid.x_edges_m, xm, side="right") - 1
        inside = (j >= 0) & (j < n_t) & (i >= 0) & (i < n_x)
        flat = j * n_x + i
        occupied = cells.total_time_s.ravel() > 0
        inside &= np.where(inside, occupied[np.clip(flat, 0, n_t * n_x - 1)], False)
        s = pd.DataFrame(
            {
                "cell": flat[inside],
                "veh": codes[inside],
                "v": d["speed_mps"].to_numpy(float)[inside],
                "a": acc[inside],
                "j": jerk[inside],
            }
        )
        s["absj"] = np.abs(s["j"])
        agg = (
            s.groupby(["cell", "veh"], sort=True)
            .agg(
                speed_mean=("v", "mean"),
                speed_std=("v", "std"),
                accel_mean=("a", "mean"),
                accel_std=("a", "std"),
                jerk_mean=("j", "mean"),
                jerk_absmean=("absj", "mean"),
                jerk_std=("j", "std"),
                n_samples=("v", "size"),
            )
            .fillna(0.0)
            .reset_index()
        )
        occ_idx = np.flatnonzero(occupied)
        row_of = np.full(n_t * n_x, -1)
        row_of[occ_idx] = np.arange(occ_idx.size) + offset
        agg = agg[row_of[agg["cell"]] >= 0]
        feat = np.column_stack(
            [cells.density_vpm.ravel()[agg["cell"]]] + [agg[c].to_numpy() for c in FEATURE_NAMES[1:]]
        )
        out["features"].append(feat)
        out["cell"].append(row_of[agg["cell"].to_numpy()])
        out["vehicle"].append(
            np.array([global_code[v] for v in np.asarray(lane_ids)[agg["veh"].to_numpy()]], dtype=np.int64)
        )
        out["n_samples"].append(agg["n_samples"].to_numpy(np.int64))
        jj, ii = np.divmod(occ_idx, n_x)
        out["density_vpm"].append(cells.density_vpm.ravel()[occ_idx])
        out["flow_vps"].append(cells.flow_vps.ravel()[occ_idx])
        out["speed_mps"].append(cells.speed_mps.ravel()[occ_idx])
        out["t0_s"].append(grid.t_edges_s[jj])
        out["x0_m"].append(grid.x_edges_m[ii])
        out["lane"].append(np.full(occ_idx.size, -1 if lane is None else lane))
        out["n_vehicles"].append(cells.n_vehicles.ravel()[occ_idx])
        offset += occ_idx.size
    arrays = {k: np.concatenate(v) for k, v in out.items()}
    # cells without any feature entry (a vehicle that crossed only between samples) are dropped
    has = np.zeros(offset, dtype=bool)
    has[arrays["cell"]] = True
    keep = np.flatnonzero(has)
    remap = np.full(offset, -1)
    remap[keep] = np.arange(keep.size)
    for k in ("density_vpm", "speed_mps", "flow_vps", "t0_s", "x0_m", "lane", "n_vehicles"):
        arrays[k] = arrays[k][keep]
    vehicle_ids = list(all_ids)
    arrays["cell"] = remap[arrays["cell"]]
    return CellDataset(
        **arrays,
        meta={
            "dx_m": dx_m,
            "dt_s": dt_s,
            "per_lane": per_lane,
            "dropped_cells_without_samples": int(offset - keep.size),
            "vehicle_ids": vehicle_ids,
        },
    )


def split_cells(
    kind: str,
    data: CellDataset,
    omega: np.ndarray | None = None,
    *,
    ratio: float = 0.6,
    seed: int = 0,
    density_range_vpkm=(100.0, 150.0),
    time_fraction: float = 0.6,
) -> np.ndarray:
    """Boolean train mask over the cells; the test set is the complement.

    ``random``: a random ``ratio`` of cells; ``density``: train on cells with density inside
    ``density_range_vpkm`` (veh/km), test outside; ``omega``: train on omega < 1, test on
    omega >= 1; ``time``: train on cells starting before the ``time_fraction`` quantile of
    time, test on the later ones.
    """
    n = len(data)
    if kind == "random":
        m = np.zeros(n, dtype=bool)
        m[np.random.default_rng(seed).permutation(n)[: max(1, int(round(ratio * n)))]] = True
        return m
    if kind == "density":
        r = data.density_vpm * 1000.0
        return (r >= density_range_vpkm[0]) & (r <= density_range_vpkm[1])
    if kind == "omega":
        if omega is None:
            raise ValueError("the omega split needs the cells' omega")
        return omega < 1.0
    if kind == "time":
        return data.t0_s < np.quantile(data.t0_s, time_fraction)
    raise ValueError(f"unknown split {kind!r}; use random, density, omega or time")


def omega_targets(fd1, data: CellDataset, *, min_speed_mps: float = MIN_SPEED_FOR_ERROR_MPS):
    """omega = v / V(rho) per cell and the mask of cells where it is defined (V(rho) >= floor)."""
    base = fd1(data.density_vpm)
    valid = base >= min_speed_mps
    omega = np.where(valid, data.speed_mps / np.where(valid, base, 1.0), np.nan)
    return omega, valid


@dataclass
class MappingConfig:
    """Mapping network settings (paper: 7 x 50)."""

    features: str = "ALL"
    hidden_layers: int = 7
    width: int = 50
    epochs: int = 3000
    learning_rate: float = 1e-3
    seed: int = 0
    aggregate: str = "sum"  # "sum" (the paper) or "mean" over the cell's vehicles


class OmegaMapping:
    """A trained per-vehicle mapping: ``predict(features, cell, n_cells)`` -> omega_hat per cell."""

    def __init__(
        self,
        model,
        cfg: MappingConfig,
        mean: np.ndarray,
        std: np.ndarray,
        columns: list[int],
        report: dict | None = None,
    ):
        self.model, self.config, self.mean, self.std, self.columns = model, cfg, mean, std, columns
        self.report = report or {}

    def contributions(self, features: np.ndarray) -> np.ndarray:
        import torch

        f = (np.asarray(features, float)[:, self.columns] - self.mean) / self.std
        with torch.no_grad():
            return self.model(torch.as_tensor(f, dtype=torch.float32)).numpy().astype(np.float64).ravel()

    def predict(self, features: np.ndarray, cell: np.ndarray, n_cells: int) -> np.ndarray:
        total = np.bincount(cell, weights=self.contributions(features), minlength=n_cells)
        if self.config.aggregate == "mean":
            return total / np.maximum(np.bincount(cell, minlength=n_cells), 1)
        return total

    def save(self, path):
        """Write the mapping in the safe format (safetensors + JSON metadata, ``gsom_env.omega_mapping/2``)."""
        from ..artifacts import save_tensors

        tensors = {f"model.{k}": v for k, v in self.model.state_dict().items()}
        tensors.update({"feature_mean": np.asarray(self.mean, float), "feature_std": np.asarray(self.std, float)})
        meta = {
            "format": MAPPING_FORMAT,
            "config": asdict(self.config),
            "columns": [int(c) for c in self.columns],
            "report": self.report,
        }
        return save_tensors(path, tensors, meta)

    @classmethod
    def load(cls, path, *, trust_pickle: bool = False) -> OmegaMapping:
        """Load a mapping file; pickled ``/1`` files (gsom_env 0.1) only with ``trust_pickle``."""
        import torch

        from ..artifacts import PICKLE_KINDS, file_kind, load_pickled, load_tensors
        from ..errors import FileFormatError
        from ..validate import integer
        from .fd import mlp

        where = f"omega-mapping file {path}"
        if file_kind(path) in PICKLE_KINDS and trust_pickle:
            blob = load_pickled(path, what="omega-mapping file", trust_pickle=True)
            if not isinstance(blob, dict) or blob.get("format") != "gsom_env.omega_mapping/1":
                raise FileFormatError(f"{where} is not a gsom_env omega-mapping file")
            state = {k: torch.as_tensor(np.asarray(v)) for k, v in blob["state_dict"].items()}
            meta, mean, std = blob, np.asarray(blob["mean"], float), np.asarray(blob["std"], float)
        else:
            arrays, meta = load_tensors(path, formats=(MAPPING_FORMAT,), what="omega-mapping file")
            state = {k[len("model.") :]: torch.as_tensor(v) for k, v in arrays.items() if k.startswith("model.")}
            if "feature_mean" not in arrays or "feature_std" not in arrays:
                raise FileFormatError(f"{where} lacks the feature normalisation (feature_mean, feature_std)")
            mean, std = arrays["feature_mean"].astype(float), arrays["feature_std"].astype(float)
        raw = meta.get("config")
        if not isinstance(raw, dict):
            raise FileFormatError(f"{where}: config must be an object")
        cfg = MappingConfig(**{k: v for k, v in raw.items() if k in MappingConfig.__dataclass_fields__})
        cols = meta.get("columns")
        if (
            not isinstance(cols, list)
            or not cols
            or len(set(cols)) != len(cols)
            or any(not isinstance(c, int) or not 0 <= c < len(FEATURE_NAMES) for c in cols)
        ):
            raise FileFormatError(f"{where}: columns must be distinct feature indices in [0, {len(FEATURE_NAMES)})")
        integer(cfg.hidden_layers, f"{where} config.hidden_layers", lo=1, hi=64, error=FileFormatError)
        integer(cfg.width, f"{where} config.width", lo=1, hi=4096, error=FileFormatError)
        if cfg.aggregate not in ("sum", "mean"):
            raise FileFormatError(f"{where}: config.aggregate must be 'sum' or 'mean', got {cfg.aggregate!r}")
        if (
            mean.shape != (len(cols),)
            or std.shape != (len(cols),)
            or not np.all(np.isfinite(mean))
            or not np.all(std > 0)
        ):
            raise FileFormatError(f"{where}: feature normalisation must be {len(cols)} finite means and positive stds")
        model = mlp(len(cols), cfg.hidden_layers, cfg.width)
        try:
            model.load_state_dict(state)
        except (RuntimeError, TypeError, ValueError) as err:
            raise FileFormatError(
                f"{where}: network weights do not match its config ({str(err).splitlines()[0]})"
            ) from None
        model.eval()
        report = meta.get("report") if isinstance(meta.get("report"), dict) else {}
        return cls(model, cfg, mean, std, list(cols), report)


def fit_mapping(
    data: CellDataset,
    omega: np.ndarray,
    train_mask: np.ndarray,
    cfg: MappingConfig | None = None,
    *,
    progress: bool = False,
) -> OmegaMapping:
    """Train g on the cells of ``train_mask`` so that sum_k g(f_jik) matches omega_ji."""
    import torch
    from tqdm.auto import tqdm

    from .fd import mlp

    cfg = cfg or MappingConfig()
    if cfg.features not in FEATURE_SETS:
        raise ValueError(f"unknown feature set {cfg.features!r}; use one of {list(FEATURE_SETS)}")
    if cfg.aggregate not in ("sum", "mean"):
        raise ValueError(f"MappingConfig.aggregate must be 'sum' (the paper) or 'mean', got {cfg.aggregate!r}")
    omega = np.asarray(omega, dtype=np.float64)
    if omega.shape != (len(data),) or not np.all(np.isfinite(omega[train_mask])):
        raise ValueError("omega must be finite for every training cell, one value per cell")
    cols = [FEATURE_NAMES.index(c) for c in FEATURE_SETS[cfg.features]]
    torch.manual_seed(cfg.seed)
    entry_train = train_mask[data.cell]
    f = data.features[:, cols]
    mean = f[entry_train].mean(axis=0)
    std = f[entry_train].std(axis=0)
    std = np.where(std > 0, std, 1.0)
    train_cells = np.flatnonzero(train_mask)
    remap = np.full(len(data), -1)
    remap[train_cells] = np.arange(train_cells.size)
    x = torch.as_tensor((f[entry_train] - mean) / std, dtype=torch.float32)
    idx = torch.as_tensor(remap[data.cell[entry_train]], dtype=torch.long)
    target = torch.as_tensor(omega[train_cells], dtype=torch.float32)
    counts = np.bincount(remap[data.cell[entry_train]], minlength=train_cells.size)
    weight = torch.as_tensor(
        1.0 / counts[remap[data.cell[entry_train]]] if cfg.aggregate == "mean" else np.ones(int(entry_train.sum())),
        dtype=torch.float32,
    )
    model = mlp(len(cols), cfg.hidden_layers, cfg.width)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda e: 0.05 ** (e / max(1, cfg.epochs)))
    for _ in tqdm(range(cfg.epochs), desc=f"omega mapping ({cfg.features})", disable=not progress, leave=False):
        opt.zero_grad()
        contrib = model(x).squeeze(1)
        pred = torch.zeros(train_cells.size).index_add(0, idx, weight * contrib)
        loss = torch.mean((pred - target) ** 2)
        loss.backward()
        opt.step()
        sched.step()
    return OmegaMapping(
        model, cfg, mean, std, cols, {"final_loss": float(loss.detach()), "n_train_cells": int(train_cells.size)}
    )


def evaluate_mapping(mapping: OmegaMapping, data: CellDataset, fd1: NeuralFD, mask: np.ndarray) -> dict:
    """Errors on the cells of ``mask``: V(rho) alone vs V(rho, omega_hat) = omega_hat V(rho)."""
    omega_hat = mapping.predict(data.features, data.cell, len(data))
    base = fd1(data.density_vpm)
    v = data.speed_mps
    return {
        "error_1d_pct": speed_error_pct(base[mask], v[mask]),
        "error_2d_pct": speed_error_pct((omega_hat * base)[mask], v[mask]),
        "rel_l2_1d_pct": relative_l2_pct(base[mask], v[mask]),
        "rel_l2_2d_pct": relative_l2_pct((omega_hat * base)[mask], v[mask]),
        "omega_error_pct": speed_error_pct(omega_hat[mask], (v / base)[mask], min_speed_mps=0.0),
        "n_cells": int(mask.sum()),
    }
