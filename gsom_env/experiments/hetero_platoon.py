"""A ring that can tell GSOM from ARZ and LWR: string-stable mixed platoons with different equilibria
(dataset key ``hetero_platoon_ring`` of the Sec. 3 table, ``gsom_env.experiments.gsom_vs_arz``).

Three platoons of the Appendix C vehicle types (DESIGN 2.1, ``gsom_env.micro.scenarios``) follow
each other around the ring, in driving order (``platoons``):

- A: HV, AV2, AV2, AV2 repeating; B: AV1 / AV2 alternating; C: AV2 only; 48 vehicles each on
  3000 m (48 veh/km).

Each platoon is string-stable on its own in the long-wave sense of
``gsom_env.micro.ovm.ring_low_frequency_growth`` (the AV2s damp what the HVs and AV1s amplify;
checked at construction, with the whole ring's coefficient), and each has its own equilibrium
curve: a platoon whose vehicles all drive at v has the mean spacing
mean_k (l_k + s0_k + T_k v), so at one density the three platoons drive at different speeds and at
one speed they have different densities.

Non-uniform start: every platoon is released at the ring's mean density, in its own equilibrium
(its vehicles at their type's gap for the platoon's speed), so the platoons' speeds differ
(8.1 / 11.4 / 9.0 m/s with the defaults). The ring relaxes towards the common-speed
equilibrium of :func:`gsom_env.micro.ovm.ring_equilibrium` (9.45 m/s) through waves from the
platoon boundaries, and the boundaries themselves (contact discontinuities) travel with the
vehicles: the density keeps a driver-attached pattern. A first-order model with one V(rho) (LWR)
sees a uniform density at the start and predicts almost nothing; a model whose attribute rides
with the vehicles (GSOM's omega, ARZ's w) can follow. :func:`heterogeneity_share` measures how much
of the cells' density variance the drivers' own equilibrium spacing explains.
``gap_perturbation`` > 0 multiplies the gaps by a sinusoid of that amplitude (phase
``perturbation_phase_rad``, rescaled to close the ring), each vehicle at its own equilibrium speed
for its gap: the held-out runs of the scenario set start from such perturbed states.

Why one HV in four in platoon A: the cell attribute of DESIGN 2.5 compares each driver's speed
with V_opt at the *cell's* mean gap; an HV (s0 = 15 m) among AVs (s0 = 5 m) sits 10 m from its own
equilibrium gap there, so the attribute of a mixed cell moves with the traffic state, while GSOM
carries it unchanged with the vehicles. With HV / AV2 alternating that drift is about +-0.7 m/s
within the platoon (correlation 0.48 with density) and the fitted V(rho, omega) propagates waves at
the wrong speed; with one HV in four it is a third of that.

Human drivers get Gaussian acceleration noise (``noise_hv_mps2``), automated ones a smaller one
(``noise_av_mps2``), so the jerk attribute omega^L (DESIGN 2.3) is defined for every vehicle.
``HeteroPlatoonRing.drivers`` holds the simulation's own attributes (V_f, s0, T, length), for
reference and for :func:`heterogeneity_share`; no model of the Sec. 3 comparison uses them (it
calibrates the drivers from the trajectories, :mod:`gsom_env.experiments.macro_protocol`; V_f is
then not identified: no vehicle here comes near its free speed of 30-50 m/s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..micro.ovm import OVMParams, ring_equilibrium, ring_low_frequency_growth
from ..micro.ring import RingState, simulate
from ..micro.scenarios import VEHICLE_TYPES, params_from_types
from ..micro.trajectory import trajectory_from_simulation

__all__ = [
    "HeteroPlatoonConfig",
    "HeteroPlatoonRing",
    "heterogeneity_share",
    "platoon_initial_state",
    "simulate_hetero_platoon",
]


@dataclass(frozen=True)
class HeteroPlatoonConfig:
    """The platoon ring. ``platoons``: (repeating type pattern, vehicles) in driving order."""

    platoons: tuple[tuple[tuple[str, ...], int], ...] = (
        (("HV", "AV2", "AV2", "AV2"), 48),
        (("AV1", "AV2"), 48),
        (("AV2",), 48),
    )
    ring_length_m: float = 3000.0
    duration_s: float = 300.0
    dt_s: float = 0.1
    record_dt_s: float = 0.1
    noise_hv_mps2: float = 0.03
    noise_av_mps2: float = 0.01
    stable_platoons: bool = True  # require every platoon to be long-wave stable on its own (else the ring only)
    seed: int = 0
    # optional perturbation of the start: gaps x (1 + a sin(2 pi i / N + phase)), rescaled to close the
    # ring, each vehicle at its own equilibrium speed for its gap (a = 0: the platoons' equilibria)
    gap_perturbation: float = 0.0
    perturbation_phase_rad: float = 0.0

    def vehicle_types(self) -> list[str]:
        """Type of vehicle 0, 1, ... (vehicle k follows k + 1: index order is driving order)."""
        out: list[str] = []
        for pattern, n in self.platoons:
            out += [pattern[i % len(pattern)] for i in range(int(n))]
        return out

    def platoon_index(self) -> np.ndarray:
        return np.concatenate([np.full(int(n), j) for j, (_, n) in enumerate(self.platoons)])


@dataclass(frozen=True)
class HeteroPlatoonRing:
    """The trajectory table, the drivers' attributes (one row per vehicle) and facts of the ring:
    ``v_star_mps`` (common-speed equilibrium), ``initial_speeds_mps`` (per platoon), the
    long-wave growth coefficients (negative: stable)."""

    table: pd.DataFrame
    drivers: pd.DataFrame
    config: HeteroPlatoonConfig
    params: OVMParams
    v_star_mps: float
    initial_speeds_mps: tuple[float, ...]
    ring_growth: float
    platoon_growth: tuple[float, ...]


def _platoon_speed(p: OVMParams, members: np.ndarray, spacing_m: float) -> float:
    """Speed at which the platoon's vehicles, each at its equilibrium gap, have mean spacing ``spacing_m``."""
    room = spacing_m * members.sum() - np.sum((p.length_m + p.s0_m)[members])
    v = room / np.sum(p.time_gap_s[members])
    return float(np.clip(v, 0.0, np.min(p.v_free_mps[members])))


def platoon_initial_state(cfg: HeteroPlatoonConfig) -> tuple[RingState, OVMParams, tuple[float, ...]]:
    """Every platoon at the ring's mean density, in its own equilibrium (see the module docstring)."""
    types = cfg.vehicle_types()
    p = params_from_types(types)
    n = len(types)
    L = float(cfg.ring_length_m)
    platoon = cfg.platoon_index()
    spacing = L / n
    gaps = np.empty(n)
    speeds = np.empty(n)
    per_platoon = []
    for j in range(len(cfg.platoons)):
        m = platoon == j
        v = _platoon_speed(p, m, spacing)
        if v <= 0.0:
            raise ValueError(
                f"platoon {j} ({cfg.platoons[j][0]}) is jammed at {1000 / spacing:.1f} veh/km; use a longer ring"
            )
        gaps[m] = p.s0_m[m] + p.time_gap_s[m] * v
        speeds[m] = v
        per_platoon.append(v)
    if cfg.gap_perturbation:
        if not 0.0 < cfg.gap_perturbation < 1.0:
            raise ValueError(f"gap_perturbation must be in [0, 1), got {cfg.gap_perturbation}")
        room = L - float(np.sum(p.length_m))
        gaps = gaps * (1.0 + cfg.gap_perturbation * np.sin(2 * np.pi * np.arange(n) / n + cfg.perturbation_phase_rad))
        gaps *= room / float(np.sum(gaps))
        speeds = np.clip((gaps - p.s0_m) / p.time_gap_s, 0.0, p.v_free_mps)
    # vehicle k's gap is to vehicle k + 1 (its leader); positions follow from the gaps
    pos = np.zeros(n)
    pos[1:] = np.cumsum(gaps[:-1] + p.length_m[1:])
    closing = L - pos[-1] - p.length_m[0]
    if abs(closing - gaps[-1]) > 1e-6 * L:
        raise AssertionError(f"initial gaps do not close the ring ({closing} vs {gaps[-1]})")
    return RingState(pos[None, :], speeds[None, :], np.zeros((1, n))), p, tuple(per_platoon)


def simulate_hetero_platoon(cfg: HeteroPlatoonConfig | None = None) -> HeteroPlatoonRing:
    """Simulate the ring (``gsom_env.micro.ring.simulate``); raise if it is not string-stable or collides."""
    cfg = cfg or HeteroPlatoonConfig()
    state, p, v0 = platoon_initial_state(cfg)
    n = p.shape[0]
    v_star, g_eq = ring_equilibrium(cfg.ring_length_m, p)
    platoon = cfg.platoon_index()
    growth = float(ring_low_frequency_growth(g_eq, p))
    coeff = [
        float(ring_low_frequency_growth(g_eq[platoon == j], p.take(platoon == j))) for j in range(len(cfg.platoons))
    ]
    if growth >= 0 or (cfg.stable_platoons and max(coeff) >= 0):
        raise ValueError(
            f"the platoon ring is not string-stable (long-wave growth: ring {growth:.3f}, platoons "
            f"{[round(c, 3) for c in coeff]}); add AV2s to the platoons"
        )
    types = cfg.vehicle_types()
    noise = np.array([cfg.noise_hv_mps2 if t == "HV" else cfg.noise_av_mps2 for t in types])
    n_steps = round(cfg.duration_s / cfg.dt_s)
    every = round(cfg.record_dt_s / cfg.dt_s)
    sim = simulate(
        state,
        p.broadcast((1, n)),
        cfg.ring_length_m,
        cfg.dt_s,
        n_steps,
        record_every=every,
        noise_std_mps2=noise[None, :],
        seed=cfg.seed,
        accel_min_mps2=-9.0,
        accel_max_mps2=4.0,
    )
    if sim.collided[0]:
        raise RuntimeError(f"platoon ring collided at step {sim.first_collision_step[0]}")
    table = trajectory_from_simulation(sim, vehicle_types=types)
    table.attrs["ring_length_m"] = float(cfg.ring_length_m)
    drivers = pd.DataFrame(
        {
            "vehicle_id": np.arange(n),
            "type": types,
            "platoon": platoon,
            "v_free_mps": [VEHICLE_TYPES[t].v_free_mps for t in types],
            "s0_m": [VEHICLE_TYPES[t].s0_m for t in types],
            "T_s": [VEHICLE_TYPES[t].time_gap_s for t in types],
            "length_m": [VEHICLE_TYPES[t].length_m for t in types],
            "tau_s": [VEHICLE_TYPES[t].tau_s for t in types],
            "beta_per_s": [VEHICLE_TYPES[t].beta_per_s for t in types],
        }
    )
    return HeteroPlatoonRing(table, drivers, cfg, p, float(v_star), v0, growth, tuple(coeff))


def heterogeneity_share(cells, drivers: pd.DataFrame, v_star_mps: float) -> dict:
    """How much of the cells' density variance the drivers' own equilibrium spacing explains.

    For each cell, rho_eq = sum_k T_k / sum_k T_k d_k with d_k = l_k + s0_k + T_k v* the spacing
    vehicle k keeps in the ring's equilibrium and T_k its time in the cell: the density the cell
    would have if its vehicles kept their equilibrium spacing. The estimate is exact for cells of one
    kind of spacing; for a ring in its exact equilibrium it explains 95-99 % of the variance (75 m x
    10 s cells of the default ring: 98.7 %), the rest coming from cells that straddle a change of
    spacing (a platoon boundary, the HV in platoon A). Returns the explained share
    1 - var(rho - rho_eq) / var(rho), both variances and the coefficient of variation of rho over
    the occupied cells (``cells`` must carry ``per_vehicle``)."""
    pv = cells.per_vehicle
    d = drivers.set_index("vehicle_id").reindex(list(pv.vehicle_ids))
    spacing = (d["length_m"] + d["s0_m"] + d["T_s"] * v_star_mps).to_numpy(float)[pv.vehicle]
    n_t, n_x = cells.grid.shape
    cid = pv.t_index * n_x + pv.x_index
    t_sum = np.bincount(cid, weights=pv.time_s, minlength=n_t * n_x)
    ts_sum = np.bincount(cid, weights=pv.time_s * spacing, minlength=n_t * n_x)
    occ = t_sum > 0
    rho = cells.density_vpm.ravel()[occ]
    rho_eq = t_sum[occ] / ts_sum[occ]
    var, var_res = float(np.var(rho)), float(np.var(rho - rho_eq))
    return {
        "explained_share": 1.0 - var_res / var if var > 0 else float("nan"),
        "density_var": var,
        "residual_var": var_res,
        "density_cv": float(np.std(rho) / np.mean(rho)),
        "cells": int(occ.sum()),
    }
