"""Appendix C: FD scatter of homogeneous vs heterogeneous rings (the paper's first finding).

For each mix (``hv``, ``av1``, ``hv_av1``, ``hv_av1_hv_av2``) and each N in the sweep, the
600 m ring starts from the Appendix C initial condition and runs ``duration_s``; trajectories
are recorded every ``record_dt_s`` and reconstructed exactly on 30 m x 30 s Edie cells after a
``warmup_s`` transient. The scatter's spread (``gsom_env.recon.scatter.fd_spread``, veh/h,
2 veh/km density bins) summarises each mix.

Default sweep: N = 17..29, the vehicle counts for which uniform flow of *every* mix is
string-unstable on 600 m (so all four mixes develop waves at the same densities).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from ..micro.ring import simulate
from ..micro.scenarios import SCENARIOS, VEHICLE_TYPES
from ..micro.trajectory import trajectory_from_simulation
from ..recon.edie import reconstruct
from ..recon.scatter import equilibrium_flow_vps, fd_spread

__all__ = ["AppendixCConfig", "common_unstable_range", "run_appendix_c"]

PAPER_FINDING = (
    "homogeneous traffic lies on (near) one curve q(rho); heterogeneous traffic spreads, "
    "and HV-AV1-HV-AV2 spreads more than HV/AV1"
)


def common_unstable_range() -> list[int]:
    sets = [set(sc.unstable_range()) for sc in SCENARIOS.values()]
    return sorted(set.intersection(*sets))


@dataclass
class AppendixCConfig:
    """Settings of the reproduction (defaults are the full run; ``quick()`` a small one)."""

    vehicles: list[int] = field(default_factory=common_unstable_range)
    duration_s: float = 1800.0
    dt_s: float = 0.1
    record_dt_s: float = 0.5
    warmup_s: float = 300.0
    cell_dx_m: float = 30.0
    cell_dt_s: float = 30.0
    bin_width_vpkm: float = 2.0

    @classmethod
    def quick(cls) -> AppendixCConfig:
        return cls(vehicles=list(range(17, 30, 2)), duration_s=900.0)


def _mix_cells(name: str, cfg: AppendixCConfig):
    sc = SCENARIOS[name]
    rows = []
    n_steps = int(round(cfg.duration_s / cfg.dt_s))
    every = int(round(cfg.record_dt_s / cfg.dt_s))
    for n in cfg.vehicles:
        p = sc.params(n)
        sim = simulate(
            sc.initial_state(n), p.broadcast((1, n)), sc.ring_length_m, cfg.dt_s, n_steps, record_every=every
        )
        if sim.collided[0]:
            raise RuntimeError(f"{name} N={n}: collision at step {sim.first_collision_step[0]}")
        cells = reconstruct(trajectory_from_simulation(sim), dx_m=cfg.cell_dx_m, dt_s=cfg.cell_dt_s, t0_s=cfg.warmup_s)
        df = cells.to_frame()
        df.insert(0, "num_vehicles", n)
        rows.append(df)
    import pandas as pd

    return pd.concat(rows, ignore_index=True)


def _plot(cells_by_mix: dict, metrics: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(18, 4.6), sharex=True, sharey=True)
    for ax, (name, df) in zip(axes, cells_by_mix.items()):
        sc = ax.scatter(df["density_vpm"] * 1000, df["flow_vps"] * 3600, c=df["num_vehicles"], s=4, cmap="viridis")
        if len(SCENARIOS[name].pattern) == 1:
            t = VEHICLE_TYPES[SCENARIOS[name].pattern[0]]
            rho = np.linspace(1e-4, 1.0 / (t.s0_m + t.length_m), 400)
            q = equilibrium_flow_vps(rho, t.s0_m, t.time_gap_s, t.v_free_mps, t.length_m)
            ax.plot(rho * 1000, q * 3600, "k--", lw=1, label=f"{t.name} equilibrium")
            ax.legend(loc="upper right", fontsize=8)
        ax.set_title(f"{name}: spread {metrics[name]['spread']:.1f} veh/h")
        ax.set_xlabel("density (veh/km)")
        ax.grid(alpha=0.3)
    rho_max = max(df["density_vpm"].max() for df in cells_by_mix.values()) * 1000
    axes[0].set_xlim(0, 1.15 * rho_max)
    axes[0].set_ylabel("flow (veh/h)")
    fig.colorbar(sc, ax=axes, label="N (vehicles on 600 m)", shrink=0.9)
    fig.suptitle("Appendix C: Edie cells (30 m x 30 s) of the four mixes")
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def run_appendix_c(out_dir, cfg: AppendixCConfig | None = None, *, progress: bool = True) -> dict:
    """Run the sweep, write fd_scatter.png, metrics.json, summary.md, cells.csv; return metrics."""
    cfg = cfg or AppendixCConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cells_by_mix = {}
    metrics: dict[str, dict[str, Any]] = {}
    for name in tqdm(list(SCENARIOS), desc="Appendix C mixes", disable=not progress):
        df = _mix_cells(name, cfg)
        cells_by_mix[name] = df
        metrics[name] = {
            "spread": fd_spread(df["density_vpm"] * 1000, df["flow_vps"] * 3600, cfg.bin_width_vpkm),
            "spread_unit": "veh/h",
            "n_cells": int(len(df)),
            "vehicles": list(map(int, cfg.vehicles)),
        }
    s = {k: v["spread"] for k, v in metrics.items()}
    holds = max(s["hv"], s["av1"]) < min(s["hv_av1"], s["hv_av1_hv_av2"]) and s["hv_av1_hv_av2"] > s["hv_av1"]
    _plot(cells_by_mix, metrics, out / "fd_scatter.png")
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    (out / "config.json").write_text(json.dumps(asdict(cfg), indent=2))
    import pandas as pd

    pd.concat([df.assign(mix=k) for k, df in cells_by_mix.items()]).to_csv(out / "cells.csv", index=False)
    lines = [
        "# Appendix C: FD scatter of the four mixes",
        "",
        f"Ring 600 m, N = {cfg.vehicles[0]}..{cfg.vehicles[-1]} ({len(cfg.vehicles)} runs per mix), "
        f"{cfg.duration_s:.0f} s at dt = {cfg.dt_s} s, cells {cfg.cell_dx_m:.0f} m x {cfg.cell_dt_s:.0f} s after "
        f"{cfg.warmup_s:.0f} s warm-up.",
        "",
        f"Spread = median |q - q_curve(rho)| about the binned-median curve ({cfg.bin_width_vpkm} veh/km bins), veh/h.",
        "",
        "| mix | spread (veh/h) | cells |",
        "|---|---|---|",
        *[f"| {k} | {v['spread']:.1f} | {v['n_cells']} |" for k, v in metrics.items()],
        "",
        f"Paper's finding: {PAPER_FINDING}. Holds here: **{'yes' if holds else 'no'}**.",
        "",
        "![FD scatter](fd_scatter.png)",
    ]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    return metrics
