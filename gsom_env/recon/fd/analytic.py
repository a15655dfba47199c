"""Analytic fundamental diagrams: Greenshields, triangular, OVM equilibrium, and omega-scaled.

Interface of every FD in :mod:`gsom_env.recon.fd`: ``fd(rho_vpm, omega=None) -> speed_mps`` on
numpy arrays (broadcasting), ``fd.flow(rho, omega)``, ``fd.inputs`` (1: V(rho), 2: V(rho,
omega)), ``fd.rho_max_vpm`` and ``fd.omega_range``. Densities in veh/m, speeds in m/s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ...micro.ovm import density_speed

__all__ = ["GreenshieldsFD", "TriangularFD", "OVMEquilibriumFD", "ScaledFD", "analytic_from_spec", "ANALYTIC_KINDS"]


# ------------------------------------------------------------------------------------------ analytic FDs
class _BaseFD(Protocol):
    """What :class:`ScaledFD` needs of its base V(rho)."""

    @property
    def rho_max_vpm(self) -> float: ...

    def __call__(self, rho, omega=None) -> Any: ...

    def spec(self) -> dict: ...


class _Analytic:
    inputs = 1
    omega_range = None
    kind = "analytic"

    def flow(self, rho, omega=None):
        return np.asarray(rho, dtype=np.float64) * self(rho, omega)

    def spec(self) -> dict:
        return {"kind": self.kind, "params": dict(self.__dict__)}


@dataclass(frozen=True)
class GreenshieldsFD(_Analytic):
    """V = v_f (1 - rho / rho_jam), 0 beyond jam."""

    v_free_mps: float
    rho_jam_vpm: float
    kind = "greenshields"

    @property
    def rho_max_vpm(self) -> float:
        return self.rho_jam_vpm

    def __call__(self, rho, omega=None):
        return self.v_free_mps * np.clip(1.0 - np.asarray(rho, dtype=np.float64) / self.rho_jam_vpm, 0.0, 1.0)


@dataclass(frozen=True)
class TriangularFD(_Analytic):
    """q = min(v_f rho, w (rho_jam - rho)); V = q / rho (v_f at rho = 0)."""

    v_free_mps: float
    wave_speed_mps: float
    rho_jam_vpm: float
    kind = "triangular"

    @property
    def rho_max_vpm(self) -> float:
        return self.rho_jam_vpm

    @property
    def rho_crit_vpm(self) -> float:
        return self.wave_speed_mps * self.rho_jam_vpm / (self.v_free_mps + self.wave_speed_mps)

    def __call__(self, rho, omega=None):
        rho = np.asarray(rho, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            cong = self.wave_speed_mps * (self.rho_jam_vpm - rho) / np.where(rho > 0, rho, 1.0)
        return np.clip(np.where(rho > 0, np.minimum(self.v_free_mps, cong), self.v_free_mps), 0.0, None)


@dataclass(frozen=True)
class OVMEquilibriumFD(_Analytic):
    """Uniform flow of one OVM type: V = V_opt(1 / rho - l) = clip((1/rho - l - s0) / T, 0, V_f)."""

    s0_m: float
    time_gap_s: float
    v_free_mps: float
    length_m: float = 5.0
    kind = "ovm"

    @property
    def rho_max_vpm(self) -> float:
        return 1.0 / (self.s0_m + self.length_m)

    def __call__(self, rho, omega=None):
        return density_speed(rho, self.s0_m, self.time_gap_s, self.v_free_mps, self.length_m)


@dataclass(frozen=True)
class ScaledFD(_Analytic):
    """V(rho, omega) = omega x base(rho) (omega dimensionless, as in Sec. 5)."""

    base: _BaseFD
    omega_min: float = 0.0
    omega_max: float = 2.0
    inputs = 2
    kind = "scaled"

    @property
    def rho_max_vpm(self) -> float:
        return self.base.rho_max_vpm

    @property
    def omega_range(self):
        return (self.omega_min, self.omega_max)

    def __call__(self, rho, omega=None):
        if omega is None:
            raise ValueError("ScaledFD needs omega")
        return np.asarray(omega, dtype=np.float64) * self.base(rho)

    def spec(self) -> dict:
        return {
            "kind": "scaled",
            "params": {"omega_min": self.omega_min, "omega_max": self.omega_max},
            "base": self.base.spec(),
        }


ANALYTIC_KINDS: dict[str, type[GreenshieldsFD] | type[TriangularFD] | type[OVMEquilibriumFD]] = {
    "greenshields": GreenshieldsFD,
    "triangular": TriangularFD,
    "ovm": OVMEquilibriumFD,
}


def analytic_from_spec(spec: object, where: str = "FD spec"):
    """Rebuild an analytic FD from :meth:`spec` output, checking every field (it may come from a file)."""
    from ...errors import FileFormatError
    from ...validate import number

    if not isinstance(spec, dict) or not isinstance(spec.get("params"), dict):
        raise FileFormatError(f"{where}: expected {{'kind': ..., 'params': {{...}}}}, got {spec!r:.200}")
    kind: Any = spec.get("kind")  # anything a file holds; checked below
    cls: type[ScaledFD] | type[GreenshieldsFD] | type[TriangularFD] | type[OVMEquilibriumFD] | None = (
        ScaledFD if kind == "scaled" else ANALYTIC_KINDS.get(kind)
    )
    if cls is None:
        raise FileFormatError(f"{where}: unknown analytic FD kind {kind!r}; known: {['scaled', *ANALYTIC_KINDS]}")
    names = [f for f in cls.__dataclass_fields__ if f != "base"]
    extra = sorted(set(spec["params"]) - set(names))
    if extra:
        raise FileFormatError(f"{where}: unknown parameter(s) {extra} for a {kind} FD; valid: {names}")
    params = {k: number(v, f"{where} {kind}.{k}", error=FileFormatError) for k, v in spec["params"].items()}
    if issubclass(cls, ScaledFD):
        return ScaledFD(analytic_from_spec(spec.get("base"), where), **params)
    for k in ("v_free_mps", "rho_jam_vpm", "wave_speed_mps", "time_gap_s", "length_m"):
        if k in params and not params[k] > 0:
            raise FileFormatError(f"{where}: {kind}.{k} must be > 0, got {params[k]}")
    try:
        return cls(**params)
    except TypeError as err:
        raise FileFormatError(f"{where}: {err}") from None
