"""Train the data-driven attribute mapping (DESIGN 2.7) on the env's own streamed features.

``attributes="data-driven"`` computes each vehicle's 8 features online (jerk as the backward
difference of acceleration at dt), so its mapping must be trained on features computed the same
way, not on the offline Savitzky-Golay ones. ``collect_cells`` runs the env (any task, AVs
driving as humans by default) and keeps every completed cell row with its per-vehicle
features; ``train_env_mapping`` fits V(rho) (1-input neural FD) on those cells, sets omega =
v / V(rho) and fits the 7 x 50 mapping, and saves both files: the mapping (its report says
``kinematics: streaming``) and V(rho) (use it as ``fd1_path`` so recon_error uses the same FD).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..recon.fd import NeuralFDConfig, fit_neural_fd
from ..recon.mapping import CellDataset, MappingConfig, evaluate_mapping, fit_mapping, omega_targets, split_cells
from .config import make_config
from .core import RingCore

__all__ = ["collect_cells", "train_env_mapping"]


def collect_cells(
    config: dict | None = None, task: str | None = "hetero", *, num_envs: int = 8, episodes: int = 2, seed: int = 0
) -> CellDataset:
    """Cells and per-vehicle features of ``episodes`` rounds of ``num_envs`` envs."""
    cfg = make_config({"av_policy": "human", **(config or {})}, task)
    core = RingCore(num_envs, cfg, collect_features=True)
    core.seed(seed)
    actions = np.zeros((num_envs, core.slots))
    for _ in range(episodes):
        core.reset()
        for _ in range(cfg["control_steps"]):
            core.step(actions)
            if core.terminated.any():
                core.reset(np.flatnonzero(core.terminated))
    parts = core.collected
    if parts is None:  # RingCore(collect_features=True) collects
        raise RuntimeError("the core collected no cells")
    offsets = np.cumsum([0] + [len(p["density_vpm"]) for p in parts])
    cat = {k: np.concatenate([p[k] for p in parts]) for k in ("density_vpm", "speed_mps", "flow_vps")}
    feats = np.concatenate([p["features"] for p in parts])
    cell = np.concatenate([p["cell"] + o for p, o in zip(parts, offsets[:-1])])
    n = cat["density_vpm"].size
    zeros = np.zeros(n)
    return CellDataset(
        cat["density_vpm"],
        cat["speed_mps"],
        cat["flow_vps"],
        zeros,
        zeros,
        np.full(n, -1),
        np.bincount(cell, minlength=n),
        cell,
        feats,
        {"source": "streamed env features", "task": task},
    )


def train_env_mapping(
    out_dir,
    *,
    task: str | None = "hetero",
    config: dict | None = None,
    num_envs: int = 8,
    episodes: int = 2,
    fd_epochs: int = 5000,
    mapping_epochs: int = 3000,
    seed: int = 0,
    progress: bool = True,
) -> dict:
    """Collect, fit V(rho) and the mapping, save ``mapping.pt`` and ``fd_rho.pt`` in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = collect_cells(config, task, num_envs=num_envs, episodes=episodes, seed=seed)
    train = split_cells("random", data, ratio=0.6, seed=seed)
    fd1 = fit_neural_fd(
        data.density_vpm,
        data.speed_mps,
        cfg=NeuralFDConfig(inputs=1, epochs=fd_epochs, seed=seed),
        train_mask=train,
        progress=progress,
    )
    omega, valid = omega_targets(fd1, data)
    mapping = fit_mapping(
        data, omega, train & valid, MappingConfig(epochs=mapping_epochs, seed=seed), progress=progress
    )
    res = evaluate_mapping(mapping, data, fd1, ~train & valid)
    mapping.report.update({"kinematics": "streaming", "task": task, "cells": len(data), **res})
    mapping.save(out / "mapping.pt")
    fd1.save(out / "fd_rho.pt")
    return {"mapping": str(out / "mapping.pt"), "fd_rho": str(out / "fd_rho.pt"), **res, "cells": len(data)}
