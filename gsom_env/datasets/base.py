"""What every loader returns: the trajectory table and an account of what it dropped and why."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ..micro.trajectory import ValidationReport

__all__ = ["LoadedData", "default_data_dir", "require"]


@dataclass
class LoadedData:
    """A loaded dataset: ``table`` (trajectory table, DESIGN 4), ``dropped`` (reason -> rows),
    ``notes`` (what was assumed), ``meta`` (per-source facts, e.g. the ring length)."""

    name: str
    table: pd.DataFrame
    dropped: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    meta: dict = field(default_factory=dict)

    def absorb(self, report: ValidationReport) -> None:
        for k, v in report.dropped.items():
            if v:
                self.dropped[k] = self.dropped.get(k, 0) + v
        self.notes.extend(report.notes)

    def summary(self) -> str:
        t = self.table
        parts = [f"{self.name}: {len(t)} samples, {t['vehicle_id'].nunique()} vehicles"]
        parts += [f"dropped {n} ({k})" for k, n in self.dropped.items() if n]
        return "; ".join(parts + self.notes)


def default_data_dir() -> Path:
    """``$GSOM_ENV_DATA`` or ``../shared/data`` relative to the working directory."""
    return Path(os.environ.get("GSOM_ENV_DATA", Path.cwd() / ".." / "shared" / "data")).resolve()


def require(path: Path, what: str) -> Path:
    if not path.exists():
        raise FileNotFoundError(f"{what}: {path} not found; pass data_dir= (or set GSOM_ENV_DATA) to the folder "
                                "holding the shared datasets")
    return path
