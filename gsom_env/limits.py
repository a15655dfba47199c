"""Refuse allocations that cannot fit, before allocating, with the memory they would need."""

from __future__ import annotations

import os

from .errors import ResourceError

__all__ = ["available_memory_bytes", "require_memory", "fmt_bytes"]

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
