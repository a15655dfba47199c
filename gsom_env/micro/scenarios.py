"""Appendix C vehicle types, the four mixes and their initial condition (DESIGN 2.1).

Vehicle types (l = 5 m for all):

| type | tau (s) | beta (1/s) | s0 (m) | T (s) | V_f (m/s) |
|------|---------|------------|--------|-------|-----------|
| HV   | 1.7     | 0.9        | 15     | 0.5   | 40        |
| AV1  | 1.7     | 0.9        | 5      | 0.7   | 50        |
| AV2  | 1.0     | 0.6        | 5      | 1.2   | 30        |

Ring L = 600 m, N vehicles, s* = L / N - l. Initial gaps (vehicle i = 1..N, leader i + 1):
s_i(0) = s* (1 + 0.5 sin(2 pi i / N)) for i < N, s_N(0) = L - sum_{i<N} s_i(0) - N l,
v_i(0) = V_opt,i(s_i(0)). The type of vehicle i repeats the mix's pattern.

Scenarios are looked up by name in :data:`SCENARIOS` (``get_scenario``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .ovm import OVMParams, ring_equilibrium, ring_low_frequency_growth, v_opt
from .ring import RingState

__all__ = ["VehicleType", "VEHICLE_TYPES", "Scenario", "SCENARIOS", "get_scenario", "params_from_types"]


@dataclass(frozen=True)
class VehicleType:
    """One OVM vehicle type (scalar parameters, SI units)."""

    name: str
    tau_s: float
    beta_per_s: float
    s0_m: float
    time_gap_s: float
    v_free_mps: float
    length_m: float = 5.0
    is_av: bool = False


VEHICLE_TYPES: dict[str, VehicleType] = {
    "HV": VehicleType("HV", tau_s=1.7, beta_per_s=0.9, s0_m=15.0, time_gap_s=0.5, v_free_mps=40.0),
    "AV1": VehicleType("AV1", tau_s=1.7, beta_per_s=0.9, s0_m=5.0, time_gap_s=0.7, v_free_mps=50.0, is_av=True),
    "AV2": VehicleType("AV2", tau_s=1.0, beta_per_s=0.6, s0_m=5.0, time_gap_s=1.2, v_free_mps=30.0, is_av=True),
}


def params_from_types(type_names) -> OVMParams:
    """OVMParams (1-D, one entry per vehicle) from a sequence of vehicle-type names."""
    try:
        types = [VEHICLE_TYPES[t] for t in type_names]
    except KeyError as err:
        raise ValueError(f"unknown vehicle type {err.args[0]!r}; known: {sorted(VEHICLE_TYPES)}") from None
    return OVMParams.of(
        **{
            f: np.array([getattr(t, f) for t in types])
            for f in ("tau_s", "beta_per_s", "s0_m", "time_gap_s", "v_free_mps", "length_m")
        }
    )


@dataclass(frozen=True)
class Scenario:
    """A repeating pattern of vehicle types on a ring with the Appendix C initial condition."""

    name: str
    pattern: tuple[str, ...]
    description: str
    ring_length_m: float = 600.0

    def vehicle_types(self, num_vehicles: int) -> list[str]:
        return [self.pattern[i % len(self.pattern)] for i in range(num_vehicles)]

    def params(self, num_vehicles: int) -> OVMParams:
        return params_from_types(self.vehicle_types(num_vehicles))

    def initial_gaps_m(self, num_vehicles: int) -> np.ndarray:
        """Appendix C initial gaps s_i(0), i = 1..N (index 0 is vehicle 1)."""
        n = int(num_vehicles)
        p = self.params(n)
        L = self.ring_length_m
        if n < 2:
            raise ValueError("num_vehicles must be >= 2")
        if np.sum(p.length_m) >= L:
            raise ValueError(f"{n} vehicles of total length {np.sum(p.length_m)} m do not fit on a {L} m ring")
        s_star = L / n - 5.0
        i = np.arange(1, n)
        gaps = np.empty(n)
        gaps[:-1] = s_star * (1.0 + 0.5 * np.sin(2.0 * np.pi * i / n))
        gaps[-1] = L - gaps[:-1].sum() - p.length_m.sum()
        if np.any(gaps <= 0):
            raise ValueError(f"initial gaps are not all positive for N = {n} on L = {L} m; use fewer vehicles")
        return gaps

    def initial_state(self, num_vehicles: int) -> RingState:
        """(1, N) state: vehicle 1 at x = 0, x_{i+1} = x_i + s_i + l_{i+1}, v_i = V_opt,i(s_i)."""
        p = self.params(num_vehicles)
        gaps = self.initial_gaps_m(num_vehicles)
        pos = np.zeros(num_vehicles)
        pos[1:] = np.cumsum(gaps[:-1] + p.length_m[1:])
        speed = v_opt(gaps, p.s0_m, p.time_gap_s, p.v_free_mps)
        return RingState(pos[None, :], speed[None, :], np.zeros((1, num_vehicles)))

    def equilibrium_speed_mps(self, num_vehicles: int) -> float:
        return ring_equilibrium(self.ring_length_m, self.params(num_vehicles))[0]

    def is_string_unstable(self, num_vehicles: int) -> bool:
        """True when uniform flow of this mix amplifies long waves (see ``ring_low_frequency_growth``)."""
        p = self.params(num_vehicles)
        v_star, gaps = ring_equilibrium(self.ring_length_m, p)
        return bool(ring_low_frequency_growth(gaps, p) > 0)

    def unstable_range(self, n_max: int | None = None) -> list[int]:
        """Vehicle counts N for which uniform flow on this ring is string-unstable."""
        n_max = n_max or int(self.ring_length_m // 5.0) - 1
        return [n for n in range(2, n_max + 1) if self.is_string_unstable(n)]


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("hv", ("HV",), "Appendix C (a): all human-driven (HV)"),
        Scenario("av1", ("AV1",), "Appendix C (b): all AV1"),
        Scenario("hv_av1", ("HV", "AV1"), "Appendix C (c): HV / AV1 alternating (50 % AV)"),
        Scenario("hv_av1_hv_av2", ("HV", "AV1", "HV", "AV2"), "Appendix C (d): repeating HV-AV1-HV-AV2"),
    )
}


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; valid names: {', '.join(SCENARIOS)}") from None
