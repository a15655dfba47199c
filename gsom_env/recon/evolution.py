"""Compiled operators of the evolutionary search: a per-stream random generator, Latin-hypercube
initialisation, DE trial vectors and the paper's GA (all on genes in [0, 1]^D).

Random stream: the state is a one-element ``uint64`` array; draw k returns
``splitmix64(seed + k golden) >> 11`` x 2^-53 (``gsom_env.micro.noise._splitmix``), uniform in [0, 1).

DE trial of target i (``de_trials``), with F drawn once per call uniformly in [F_lo, F_hi):

- ``BEST1BIN``:             v = x_best + F (x_r1 - x_r2)
- ``RAND1BIN``:             v = x_r3 + F (x_r1 - x_r2)
- ``CURRENT_TO_BEST1BIN``:  v = x_i + F (x_best - x_i) + F (x_r1 - x_r2)
- ``CURRENT_TO_PBEST1BIN``: as above with x_best drawn from the best 20 % (JADE)

then binomial crossover (rate CR, one forced gene); a mutant gene outside [0, 1] is set halfway
between the target's gene and the violated bound.

GA (``ga_children`` + ``survive``): tournament selection, simulated binary crossover (Deb &
Agrawal 1995; per pair with probability p_cross, per gene with probability 1/2), bounded
polynomial mutation (probability p_mut per gene), (mu + lambda) survival.
"""

from __future__ import annotations

import numpy as np
from numba import njit, uint64

from ..micro.noise import _splitmix

__all__ = [
    "BEST1BIN",
    "RAND1BIN",
    "CURRENT_TO_BEST1BIN",
    "CURRENT_TO_PBEST1BIN",
    "GA",
    "STRATEGIES",
    "uniform",
    "normal",
    "below",
    "latin_hypercube",
    "de_trials",
    "ga_children",
    "survive",
]

BEST1BIN, RAND1BIN, CURRENT_TO_BEST1BIN, CURRENT_TO_PBEST1BIN, GA, CMAES = 0, 1, 2, 3, 4, 5
STRATEGIES = {
    "best1bin": BEST1BIN,
    "rand1bin": RAND1BIN,
    "currenttobest1bin": CURRENT_TO_BEST1BIN,
    "currenttopbest1bin": CURRENT_TO_PBEST1BIN,
    "ga": GA,
    "cmaes": CMAES,
}
PBEST_FRACTION = 0.2
_GOLDEN = 0x9E3779B97F4A7C15
_INV53 = 1.0 / 9007199254740992.0  # 2^-53


@njit(cache=True, inline="always")
def uniform(st):  # pragma: no cover - compiled
    """Next uniform in [0, 1) of the stream whose state is ``st[0]``."""
    z = _splitmix(st[0])
    st[0] = st[0] + uint64(_GOLDEN)
    return float(z >> uint64(11)) * _INV53


@njit(cache=True, inline="always")
def below(st, n):  # pragma: no cover - compiled
    """Uniform integer in [0, n)."""
    return min(int(uniform(st) * n), n - 1)


@njit(cache=True, inline="always")
def normal(st):  # pragma: no cover - compiled
    """Standard normal (Box-Muller)."""
    u1 = 1.0 - uniform(st)  # (0, 1]
    u2 = uniform(st)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


@njit(cache=True)
def latin_hypercube(st, genes):  # pragma: no cover - compiled
    """Fill ``genes`` (P, D): per dimension one sample in each of P equal strata, shuffled."""
    P, D = genes.shape
    perm = np.empty(P, dtype=np.int64)
    for d in range(D):
        for i in range(P):
            perm[i] = i
        for i in range(P - 1, 0, -1):  # Fisher-Yates
            j = below(st, i + 1)
            t = perm[i]
            perm[i] = perm[j]
            perm[j] = t
        for i in range(P):
            genes[i, d] = (perm[i] + uniform(st)) / P


@njit(cache=True, inline="always")
def _into_box(t, parent):  # pragma: no cover - compiled
    if t < 0.0:
        return 0.5 * parent
    if t > 1.0:
        return 0.5 * (parent + 1.0)
    return t


@njit(cache=True, inline="always")
def _other(st, P, i, a, b):  # pragma: no cover - compiled
    """Uniform index in [0, P) other than i, a and b (a, b may equal i to mean 'none')."""
    while True:
        r = below(st, P - 1)
        r += r >= i
        if r != a and r != b:
            return r


@njit(cache=True)
def de_trials(st, genes, obj, strategy, f_lo, f_hi, cr, trial):  # pragma: no cover - compiled
    """One trial vector per target (``trial`` (P, D)) by ``strategy`` (module doc)."""
    P, D = genes.shape
    f = f_lo + (f_hi - f_lo) * uniform(st)
    b = 0
    for i in range(1, P):
        if obj[i] < obj[b]:
            b = i
    order = np.argsort(obj, kind="mergesort")
    n_top = max(2, int(PBEST_FRACTION * P))
    for i in range(P):
        if strategy == CURRENT_TO_PBEST1BIN:
            b = order[below(st, n_top)]
        r1 = _other(st, P, i, i, i)
        r2 = _other(st, P, i, r1, r1)
        r3 = _other(st, P, i, r1, r2) if strategy == RAND1BIN else i
        forced = below(st, D)
        for d in range(D):
            x = genes[i, d]
            if d == forced or uniform(st) < cr:
                diff = f * (genes[r1, d] - genes[r2, d])
                if strategy == BEST1BIN:
                    t = genes[b, d] + diff
                elif strategy == RAND1BIN:
                    t = genes[r3, d] + diff
                else:
                    t = x + f * (genes[b, d] - x) + diff
                trial[i, d] = _into_box(t, x)
            else:
                trial[i, d] = x


@njit(cache=True)
def ga_children(st, genes, obj, tournament, p_cross, eta_c, eta_m, p_mut, child):  # pragma: no cover - compiled
    """P children (``child`` (P, D)) by tournament selection, SBX and polynomial mutation."""
    P, D = genes.shape
    par = np.empty(2, dtype=np.int64)
    for i in range(0, P, 2):
        for k in range(2):
            w = below(st, P)
            for _ in range(tournament - 1):
                c = below(st, P)
                if obj[c] < obj[w]:
                    w = c
            par[k] = w
        cross = uniform(st) < p_cross
        for d in range(D):
            a = genes[par[0], d]
            b = genes[par[1], d]
            c1, c2 = a, b
            u = uniform(st)
            if cross and uniform(st) < 0.5:
                if u <= 0.5:
                    bq = (2.0 * u) ** (1.0 / (eta_c + 1.0))
                else:
                    bq = (1.0 / (2.0 * (1.0 - u))) ** (1.0 / (eta_c + 1.0))
                c1 = 0.5 * ((1.0 + bq) * a + (1.0 - bq) * b)
                c2 = 0.5 * ((1.0 - bq) * a + (1.0 + bq) * b)
            child[i, d] = c1
            if i + 1 < P:
                child[i + 1, d] = c2
    for i in range(P):
        for d in range(D):
            g = min(max(child[i, d], 0.0), 1.0)
            if uniform(st) < p_mut:
                u = uniform(st)
                if u < 0.5:
                    xy = (1.0 - g) ** (eta_m + 1.0)
                    delta = (2.0 * u + (1.0 - 2.0 * u) * xy) ** (1.0 / (eta_m + 1.0)) - 1.0
                else:
                    xy = g ** (eta_m + 1.0)
                    delta = 1.0 - (2.0 * (1.0 - u) + 2.0 * (u - 0.5) * xy) ** (1.0 / (eta_m + 1.0))
                g = min(max(g + delta, 0.0), 1.0)
            child[i, d] = g


@njit(cache=True)
def survive(genes, obj, child, child_obj):  # pragma: no cover - compiled
    """(mu + lambda): keep the best P of parents and children (stable: parents first on ties)."""
    P, D = genes.shape
    allg = np.concatenate((genes, child))
    allo = np.concatenate((obj, child_obj))
    order = np.argsort(allo, kind="mergesort")
    for i in range(P):
        k = order[i]
        obj[i] = allo[k]
        for d in range(D):
            genes[i, d] = allg[k, d]
