"""Loaders for the public real trajectory datasets of the data registry (:mod:`.registry`).

Get a dataset with ``gsom-env data fetch NAME`` (into ``$GSOM_ENV_DATA`` or the user cache);
every loader takes ``data_dir`` (the folder holding the dataset folders; default the registry's
data folder) and returns :class:`LoadedData`: the trajectory table (DESIGN 4) and what it dropped
and why. ``LOADERS`` maps a short name to its loader.
"""

from .arizona import load_arizona_ring
from .base import LoadedData, default_data_dir
from .cats import load_cats, load_cats_1hz
from .ngsim_pairs import load_ngsim_pairs
from .openacc import load_openacc

LOADERS = {
    "openacc": load_openacc,
    "ngsim_pairs": load_ngsim_pairs,
    "cats": load_cats,
    "cats_1hz": load_cats_1hz,
    "arizona_ring": load_arizona_ring,
}

__all__ = [
    "LOADERS",
    "LoadedData",
    "default_data_dir",
    "load_arizona_ring",
    "load_cats",
    "load_cats_1hz",
    "load_ngsim_pairs",
    "load_openacc",
]
