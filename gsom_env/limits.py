"""Refuse allocations that cannot fit, before allocating, with the memory they would need.

Every gridded command estimates its grid before allocating it (:func:`grid_cells`,
:func:`require_grid`): ``reconstruct`` (the Edie grid, the occupied cells it writes and the
per-vehicle cell runs, :func:`gsom_env.recon.edie.memory_estimate`), ``macro`` (the solver grid of
the cells table times ``--sub-cells``), ``simulate`` (the recorded samples) and the environments
(their batched state). A request above ``MEMORY_FRACTION`` of the memory available now is a
:class:`~gsom_env.errors.ResourceError` naming the size, the memory it would need and the flag
that makes it smaller.
"""

from __future__ import annotations

import os

from .errors import ResourceError

__all__ = ["available_memory_bytes", "require_memory", "fmt_bytes", "grid_cells", "require_grid"]

MEMORY_FRACTION = 0.6  # of the memory available now


def available_memory_bytes() -> int:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 8 * 1024**3


def fmt_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} PiB"


def require_memory(nbytes: float, what: str, fix: str) -> None:
    """Raise :class:`ResourceError` if ``nbytes`` exceeds the share of available memory we allow."""
    avail = available_memory_bytes()
    if not nbytes <= MEMORY_FRACTION * avail:
        raise ResourceError(
            f"{what} would need {fmt_bytes(float(nbytes))} of memory ({fmt_bytes(avail)} available); {fix}"
        )


def grid_cells(span: float, step: float) -> float:
    """Cells of length ``step`` covering ``span`` (at least 1), as a float: never allocates, and a
    huge count (1e-9 m cells on a 1 km road) stays a number that can be refused."""
    return max(float(span) / float(step), 1.0) + 1.0


def require_grid(shape, bytes_per_cell: float, what: str, fix: str, extra_bytes: float = 0.0) -> None:
    """Refuse a grid of ``shape`` (floats allowed) whose ``bytes_per_cell`` x cells + ``extra_bytes``
    would not fit (:func:`require_memory`); the message gives the grid's shape."""
    n = 1.0
    for s in shape:
        n *= float(s)
    dims = " x ".join(f"{float(s):.4g}" for s in shape)
    require_memory(n * bytes_per_cell + extra_bytes, f"{what} ({dims} = {n:.3g} cells)", fix)
