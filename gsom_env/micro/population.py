"""Heterogeneous human-driver populations: every driver with its own OVM parameters.

:class:`DriverDistribution` draws independent uniform parameters per driver (defaults below),
or resamples rows of a calibrated ``drivers.csv`` (``from_drivers_table``). The default ranges
make most drivers string-unstable (1/T in [1, 2] 1/s against 1/(2 tau) + beta in
[0.9, 1.6] 1/s), so a ring of them develops stop-and-go waves as human traffic does, while the
relative-speed gain beta >= 0.6 keeps OVM drivers from braking too late: with weaker beta
(0.1-0.5) or faster free speeds (V_f up to 35 m/s) OVM rings collided within minutes. Measured
on 40 drivers / 800 m, 16 seeds, 1800 s with noise: no collision, waves (speed std > 1 m/s)
in 11.

| parameter | default range |
|---|---|
| tau_s | [0.8, 1.6] |
| beta_per_s | [0.6, 1.0] |
| s0_m | [3.0, 7.0] |
| time_gap_s | [0.5, 1.0] |
| v_free_mps | [15, 25] |
| length_m | 5.0 |
| accel_noise_mps2 | [0.05, 0.3] (std of additive Gaussian acceleration noise) |

The acceleration noise gives each driver its own stochasticity, so the jerk attribute omega^L
of simulated drivers is meaningful and differs between drivers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .ovm import OVMParams

__all__ = ["DriverDistribution", "DriverSample"]


@dataclass(frozen=True)
class DriverSample:
    params: OVMParams
    accel_noise_mps2: np.ndarray


@dataclass(frozen=True)
class DriverDistribution:
    """Independent uniform ranges (low, high) per parameter, or a table to resample from."""

    tau_s: tuple[float, float] = (0.8, 1.6)
    beta_per_s: tuple[float, float] = (0.6, 1.0)
    s0_m: tuple[float, float] = (3.0, 7.0)
    time_gap_s: tuple[float, float] = (0.5, 1.0)
    v_free_mps: tuple[float, float] = (15.0, 25.0)
    length_m: tuple[float, float] = (5.0, 5.0)
    accel_noise_mps2: tuple[float, float] = (0.05, 0.3)
    table: pd.DataFrame | None = None

    @classmethod
    def from_drivers_table(
        cls,
        drivers: pd.DataFrame,
        *,
        accel_noise_mps2=(0.05, 0.3),
        vehicle_type: str | None = "HV",
        where: str = "drivers table",
    ) -> DriverDistribution:
        """Resample calibrated drivers (``gsom-env attributes`` output, rows with status ok).

        The table is validated (:func:`gsom_env.recon.drivers.validate_drivers`): a usable row with
        tau_s <= 0, T_s <= 0 or a missing parameter is an error naming the row, never clamped."""
        from ..errors import GsomError
        from ..recon.drivers import validate_drivers

        d = validate_drivers(drivers, where)
        if "status" in d:
            d = d[d["status"] == "ok"]
        if vehicle_type is not None and "vehicle_type" in d and d["vehicle_type"].notna().any():
            d = d[d["vehicle_type"] == vehicle_type]
        need = ["tau_s", "beta_per_s", "s0_m", "T_s", "v_free_mps"]
        if len(d) == 0:
            kind = f", vehicle_type {vehicle_type}" if vehicle_type is not None else ""
            raise GsomError(f"{where} has no usable calibrated drivers (status ok{kind})")
        return cls(accel_noise_mps2=accel_noise_mps2, table=d[need].reset_index(drop=True))

    def sample(self, shape, rng: np.random.Generator) -> DriverSample:
        """Draw parameters for ``shape`` = (num_envs, num_vehicles) or (num_vehicles,) drivers."""
        shape = tuple(np.atleast_1d(shape))
        noise = rng.uniform(*self.accel_noise_mps2, size=shape)
        if self.table is not None:
            rows = self.table.iloc[rng.integers(0, len(self.table), size=int(np.prod(shape)))]
            get = lambda c: rows[c].to_numpy(float).reshape(shape)  # noqa: E731
            p = OVMParams.of(
                tau_s=get("tau_s"),
                beta_per_s=get("beta_per_s"),
                s0_m=get("s0_m"),
                time_gap_s=get("T_s"),
                v_free_mps=get("v_free_mps"),
                length_m=np.full(shape, 5.0),
            )
            return DriverSample(p, noise)

        def draw(r: tuple[float, float]) -> np.ndarray:
            return rng.uniform(*r, size=shape)

        p = OVMParams.of(
            tau_s=draw(self.tau_s),
            beta_per_s=draw(self.beta_per_s),
            s0_m=draw(self.s0_m),
            time_gap_s=draw(self.time_gap_s),
            v_free_mps=draw(self.v_free_mps),
            length_m=draw(self.length_m),
        )
        return DriverSample(p, noise)
