"""Counter-based Gaussian noise: the draw of vehicle k at step t of episode m of an env is a pure
function of (env key, m, t, k), so a vehicle's noise never depends on which other envs share
its batch, how many there are, or in which order they are stepped.

    z = normal(key, counter),   counter = (m * 2^40 + t) * 2^16 + k   (t < 2^40, k < 2^16)

Two splitmix64 outputs of ``key ^ mix(counter)`` give two uniforms in (0, 1) and Box-Muller
one standard normal. splitmix64 (Steele, Lea & Flood 2014) passes BigCrush as a generator; here
it is used as a hash of distinct counters. ``tests/micro/test_noise.py`` checks mean, variance
and independence of neighbouring counters.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, uint64

__all__ = ["normal_draw", "normal_draws", "MAX_VEHICLES"]

MAX_VEHICLES = 1 << 16
_GOLDEN = 0x9E3779B97F4A7C15
_M1 = 0xBF58476D1CE4E5B9
_M2 = 0x94D049BB133111EB
_INV53 = 1.0 / 9007199254740992.0  # 2^-53


@njit(cache=True, inline="always")
def _splitmix(x):  # pragma: no cover - compiled
    z = x + uint64(_GOLDEN)
    z = (z ^ (z >> uint64(30))) * uint64(_M1)
    z = (z ^ (z >> uint64(27))) * uint64(_M2)
    return z ^ (z >> uint64(31))


@njit(cache=True, inline="always")
def normal_draw(key, episode, step, vehicle):  # pragma: no cover - compiled
    """One standard normal for (key, episode, step, vehicle); all arguments non-negative ints."""
    c = ((uint64(episode) << uint64(40)) + uint64(step)) * uint64(MAX_VEHICLES) + uint64(vehicle)
    h1 = _splitmix(uint64(key) ^ _splitmix(c))
    h2 = _splitmix(h1)
    u1 = (float(h1 >> uint64(11)) + 0.5) * _INV53
    u2 = float(h2 >> uint64(11)) * _INV53
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@njit(cache=True)
def _draws(key, episode, step, n, out):  # pragma: no cover - compiled
    for k in range(n):
        out[k] = normal_draw(key, episode, step, k)


def normal_draws(key: int, episode: int, step: int, n: int) -> np.ndarray:
    """``n`` standard normals for vehicles 0..n-1 (numpy-facing, for tests and references)."""
    out = np.empty(n)
    _draws(np.uint64(key), np.int64(episode), np.int64(step), int(n), out)
    return out
