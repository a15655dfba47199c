"""Calibrated driver populations shipped with the package, selectable by name.

Each population is a drivers table in the format ``gsom-env attributes`` writes (and
:func:`gsom_env.recon.drivers.read_drivers` reads), calibrated from one of the public datasets of
the data registry and kept to the columns a population needs (:data:`KEPT_COLUMNS`): the five
calibrated OVM parameters, the errors, omega^L, the vehicle type, the ids and the statuses. No
trajectories are shipped. Beside each ``data/<name>.csv`` are ``<name>.json`` (provenance: dataset,
upstream repository @ commit, licence status, the commands that rebuilt it, the calibration
settings and seed, summary statistics, the table's SHA-256) and ``<name>.md`` (the same for
people). ``scripts/build_populations.py --data-dir DIR`` rebuilds them (same data and seed, same
bytes).

    >>> from gsom_env.populations import list_populations, resolve_drivers
    >>> "ngsim_i80" in list_populations()
    True
    >>> resolve_drivers("ngsim_i80").name
    'ngsim_i80.csv'

Anything that takes a drivers table (``read_drivers``, the env config keys ``drivers_csv`` /
``av_drivers_csv``, ``gsom-env study --drivers / --av-drivers``) accepts a shipped name where a
path is asked for; an existing file always wins over a name.
"""

from __future__ import annotations

import json
import os
from importlib import resources
from pathlib import Path

__all__ = ["DATA_DIR", "KEPT_COLUMNS", "list_populations", "population_info", "resolve_drivers"]

DATA_DIR = Path(str(resources.files(__name__) / "data"))

# the columns of a shipped table, a subset of what `gsom-env attributes` writes (in its order)
KEPT_COLUMNS = (
    "vehicle_id",
    "vehicle_type",
    "tau_s",
    "beta_per_s",
    "s0_m",
    "T_s",
    "v_free_mps",
    "E_s_pct",
    "E_v_pct",
    "omega_L",
    "CE_pct",
    "fit_corr",
    "objective",
    "run_id",
    "leader_id",
    "n_samples",
    "duration_s",
    "dt_s",
    "converged",
    "at_bound",
    "n_at_bound",
    "E_s_var_pct",
    "E_v_var_pct",
    "rmse_s_m",
    "rmse_v_mps",
    "pair_status",
    "calib_status",
    "jerk_status",
    "status",
)


def list_populations() -> list[str]:
    """The names of the shipped populations (sorted)."""
    return sorted(p.stem for p in DATA_DIR.glob("*.csv") if (DATA_DIR / f"{p.stem}.json").is_file())


def population_info(name: str) -> dict:
    """The provenance of shipped population ``name`` (its ``<name>.json``)."""
    path = DATA_DIR / f"{name}.json"
    if name not in list_populations():
        raise KeyError(f"no shipped population {name!r}; shipped: {', '.join(list_populations())}")
    return json.loads(path.read_text())


def resolve_drivers(spec: str | os.PathLike) -> Path:
    """The drivers table that ``spec`` names: an existing path as is, else a shipped population's
    table (``ngsim_i80`` -> ``.../populations/data/ngsim_i80.csv``), else a FileNotFoundError that
    lists the shipped names."""
    p = Path(spec)
    if p.exists():
        return p
    name = os.fspath(spec)
    if isinstance(name, str) and name in list_populations():
        return DATA_DIR / f"{name}.csv"
    raise FileNotFoundError(
        f"drivers table {name!s} is neither an existing file nor a shipped population "
        f"({', '.join(list_populations())}); give the path of a drivers.csv written by `gsom-env attributes` "
        "(the path must exist) or one of those names"
    )
