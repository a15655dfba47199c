"""What every loader returns: the trajectory table and an account of what it dropped and why."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ..micro.trajectory import ValidationReport

__all__ = ["LoadedData", "default_data_dir", "require", "dataset_folder", "find_file"]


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
    """The data folder of :mod:`gsom_env.datasets.registry`: ``$GSOM_ENV_DATA``, else the user cache
    (``~/.cache/gsom_env`` on Linux), where ``gsom-env data fetch NAME`` puts dataset NAME."""
    from .registry import data_dir

    return data_dir()


def dataset_folder(name: str, data_dir: Path | str | None = None) -> Path:
    """``data_dir / name`` (default :func:`default_data_dir`), or a clear error saying how to get it."""
    from .registry import dataset_dir

    return dataset_dir(name, data_dir)


def find_file(folder: Path, name: str) -> Path:
    """``folder / name``, or its gzip-compressed copy ``name.gz`` (the shared copies are gzipped;
    ``gsom-env data fetch`` keeps the upstream, uncompressed files)."""
    for cand in (folder / name, folder / (name + ".gz")):
        if cand.is_file():
            return cand
    raise FileNotFoundError(
        f"{folder / name} not found (nor {name}.gz); fetch the dataset again with `gsom-env data fetch {folder.name}`"
    )


def require(path: Path, what: str) -> Path:
    if not path.exists():
        raise FileNotFoundError(
            f"{what}: {path} not found; run `gsom-env data fetch {path.name}`, set GSOM_ENV_DATA "
            "to a folder holding it, or pass data_dir="
        )
    return path
