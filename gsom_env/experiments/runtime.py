"""Process settings the reproductions need.

:func:`pin_torch_threads`: the neural FDs and omega mappings are small networks (3 x 50, 7 x 50)
trained full-batch on at most a few thousand cells; one thread runs them fastest. The OVM
calibration's compiled kernels run in numba's parallel (OpenMP) thread pool, which sets the
process-wide OpenMP thread count to the number of cores; torch shares that runtime and afterwards
trains on two threads that wait on each other and on numba's pool. Measured on 2 cores: 2000 epochs
of a one-input FD took 188 s after a calibration against 8 s with the threads pinned again. The
experiments therefore pin torch's threads before every fit.
"""

from __future__ import annotations

__all__ = ["pin_torch_threads"]

TORCH_THREADS = 1


def pin_torch_threads(n: int = TORCH_THREADS) -> int:
    """Set torch's intra-op thread count to ``n`` (if torch is importable); returns the count before."""
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency
        return 0
    before = torch.get_num_threads()
    if before != n:
        torch.set_num_threads(n)
    return before
