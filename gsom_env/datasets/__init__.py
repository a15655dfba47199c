"""Loaders for the real trajectory data in ``../shared/data`` (each folder's SOURCE.md).

Every loader returns :class:`LoadedData`: the trajectory table (DESIGN 4) and what it dropped
and why. ``LOADERS`` maps a short name to its loader.
"""

from .arizona import load_arizona_ring
from .base import LoadedData, default_data_dir
from .cats import load_cats
from .ngsim_pairs import load_ngsim_pairs
from .openacc import load_openacc

LOADERS = {
    "openacc": load_openacc,
    "ngsim_pairs": load_ngsim_pairs,
    "cats": load_cats,
    "arizona_ring": load_arizona_ring,
}

__all__ = ["LOADERS", "LoadedData", "default_data_dir", "load_arizona_ring", "load_cats", "load_ngsim_pairs",
           "load_openacc"]
