"""How numba's OpenMP workers wait between parallel regions (GNU libgomp, numba's threading layer here).

A worker spins ``GOMP_SPINCOUNT`` times (libgomp's docs: about 100 000 per ms), then sleeps;
``OMP_WAIT_POLICY=PASSIVE`` means 0 spins, and libgomp's own default about 3 ms. Thread speedup
of a 2-thread env step on this project's 2-core shared machine (docs/architecture.md,
``scripts/bench_ceilings.py --wait-policies``, ``results/bench/2026-12-25-ceilings/``):

- 0 spins: 1.0-1.3x with the machine quiet, 1.0-1.1x beside a busy process;
- about 0.1 ms (``GOMP_SPINCOUNT=10000``): 1.5-1.7x quiet in one harness but 0.46-1.35x in
  ``bench_env``'s rounds, and 0.5x beside a busy process;
- 1 ms: 1.4-1.6x quiet, 0.09-0.11x beside a busy process.

A spinning worker skips a sleeping one's wake-up, and loses its core whenever anything else
wants it; the package therefore sets 0 spins (:func:`configure_wait`). On a machine with a core to
spare, ``GOMP_SPINCOUNT=10000`` set before Python starts may be faster: measure it there.

libgomp reads the variables once, when the library is loaded, and torch loads its own copy on
import (numba then binds to it), so they must be set before torch or numba's pool start:
``gsom_env/__init__.py`` calls :func:`configure_wait` first. A process that imported torch before
``gsom_env`` keeps libgomp's default (:data:`MISSED`; a core on 2 or more threads warns then).
"""

import os
import sys

__all__ = ["configure_wait", "MISSED"]

MISSED = False  # whether the package set the policy after a libgomp (torch's) had read its own


def configure_wait() -> None:
    """``OMP_WAIT_POLICY=PASSIVE`` (0 spins) unless the user set it or ``GOMP_SPINCOUNT``."""
    global MISSED
    if "OMP_WAIT_POLICY" in os.environ or "GOMP_SPINCOUNT" in os.environ:
        return
    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    MISSED = "torch" in sys.modules
