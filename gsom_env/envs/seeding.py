"""One seeding convention for every env shell and the evaluation protocol.

    env i of a batch seeded with s  ->  SeedSequence(s, spawn_key=(i,))

so a single env seeded with s (i = 0) runs exactly env 0 of a vector env seeded with s, and the
evaluation protocol's episode with seed s (it seeds each env of its batch with its own seed and
i = 0). Streams of different base seeds share nothing (unlike "env i uses seed + i"), and no
env's stream depends on the batch size. From an env's SeedSequence come two independent
children: a ``numpy.random.Generator`` for its episode draws (ring length, AV count, drivers,
initial offsets; consumed in order, episode after episode) and the 64-bit key of its humans'
acceleration noise (:mod:`gsom_env.micro.noise`, counted by episode and step).
"""

from __future__ import annotations

import numpy as np

__all__ = ["env_seed_sequence", "env_streams"]


def env_seed_sequence(seed, index: int) -> np.random.SeedSequence:
    """The SeedSequence of env ``index`` of a batch seeded with ``seed`` (None: fresh entropy)."""
    if isinstance(seed, np.random.SeedSequence):
        return np.random.SeedSequence(seed.entropy, spawn_key=tuple(seed.spawn_key) + (int(index),))
    if seed is not None:
        from ..validate import integer

        seed = integer(seed, "seed", lo=0)
    return np.random.SeedSequence(seed, spawn_key=(int(index),))


def env_streams(seed, index: int) -> tuple[np.random.Generator, np.uint64]:
    """(episode-draw Generator, noise key) of env ``index`` (module doc)."""
    ss = env_seed_sequence(seed, index)
    draws = np.random.SeedSequence(ss.entropy, spawn_key=tuple(ss.spawn_key) + (0,))
    noise = np.random.SeedSequence(ss.entropy, spawn_key=tuple(ss.spawn_key) + (1,))
    return np.random.default_rng(draws), np.uint64(noise.generate_state(1, np.uint64)[0])
