"""A compiled CMA-ES local phase (Hansen 2016, "The CMA Evolution Strategy: A Tutorial") on [0, 1]^D.

The search runs it from an island's best once differential evolution has converged there: DE
finds the basin, CMA-ES follows the basin's narrow, curved valleys to its bottom (where DE
crawls). (mu/mu_w, lambda)-CMA-ES with lambda = the island's population, mu = lambda / 2,
weights w_i ~ ln(mu + 1/2) - ln i, cumulative step-size adaptation and rank-one + rank-mu
covariance updates:

    x_k = m + sigma B D z_k,  z_k ~ N(0, I);   m' = sum_i w_i x_{i:lambda}
    p_s = (1 - c_s) p_s + sqrt(c_s (2 - c_s) mu_eff) C^{-1/2} (m' - m) / sigma
    p_c = (1 - c_c) p_c + h_s sqrt(c_c (2 - c_c) mu_eff) (m' - m) / sigma
    C   = (1 - c_1 - c_mu) C + c_1 (p_c p_c^T + (1 - h_s) c_c (2 - c_c) C) + c_mu sum_i w_i y_i y_i^T
    sigma = sigma exp(c_s / d_s (|p_s| / E|N(0, I)| - 1))

Bounds: a sample outside the box is projected onto it and its step recomputed from the projected
point (repair), so an optimum on a bound is reached. The state of island r lives in rows of the
caller's arrays: ``mean`` (D,), ``C``, ``B`` (D, D), ``dvec`` (D,), ``pc``, ``ps`` (D,),
``scal`` = [sigma, iteration].
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .evolution import normal

__all__ = ["cma_init", "cma_sample", "cma_update", "cma_step_size"]


@njit(cache=True)
def cma_init(genes, best, mean, C, B, dvec, pc, ps, scal):  # pragma: no cover - compiled
    """Start at gene vector ``best`` with the covariance of the population ``genes`` (P, D)."""
    P, D = genes.shape
    mu = np.zeros(D)
    for i in range(P):
        for d in range(D):
            mu[d] += genes[i, d] / P
    for a in range(D):
        for b in range(D):
            s = 0.0
            for i in range(P):
                s += (genes[i, a] - mu[a]) * (genes[i, b] - mu[b])
            C[a, b] = s / (P - 1)
    tr = 0.0
    for d in range(D):
        tr += C[d, d]
    sigma = max(np.sqrt(tr / D), 1e-6)
    for a in range(D):
        for b in range(D):
            C[a, b] /= sigma * sigma
        C[a, a] += 1e-6
        mean[a] = best[a]
        pc[a] = 0.0
        ps[a] = 0.0
    _decompose(C, B, dvec)
    scal[0] = min(sigma, 0.3)
    scal[1] = 0.0


@njit(cache=True)
def _decompose(C, B, dvec):  # pragma: no cover - compiled
    D = C.shape[0]
    for a in range(D):  # keep C exactly symmetric
        for b in range(a + 1, D):
            s = 0.5 * (C[a, b] + C[b, a])
            C[a, b] = s
            C[b, a] = s
    w, v = np.linalg.eigh(C)
    for d in range(D):
        dvec[d] = np.sqrt(max(w[d], 1e-20))
        for a in range(D):
            B[a, d] = v[a, d]


@njit(cache=True)
def cma_sample(st, mean, B, dvec, scal, x, y):  # pragma: no cover - compiled
    """``x`` (P, D) samples in the box and ``y`` (P, D) their steps (x - mean) / sigma."""
    P, D = x.shape
    sigma = scal[0]
    z = np.empty(D)
    for i in range(P):
        for d in range(D):
            z[d] = normal(st) * dvec[d]
        for a in range(D):
            s = 0.0
            for d in range(D):
                s += B[a, d] * z[d]
            xa = min(max(mean[a] + sigma * s, 0.0), 1.0)
            x[i, a] = xa
            y[i, a] = (xa - mean[a]) / sigma


@njit(cache=True)
def cma_update(obj, x, y, mean, C, B, dvec, pc, ps, scal):  # pragma: no cover - compiled
    """One CMA-ES update from the samples ``x``, steps ``y`` and their objectives ``obj`` (P,)."""
    P, D = x.shape
    mu = P // 2
    w = np.empty(mu)
    for i in range(mu):
        w[i] = np.log(mu + 0.5) - np.log(i + 1.0)
    w /= w.sum()
    mueff = 1.0 / (w * w).sum()
    cs = (mueff + 2.0) / (D + mueff + 5.0)
    ds = 1.0 + 2.0 * max(0.0, np.sqrt((mueff - 1.0) / (D + 1.0)) - 1.0) + cs
    cc = (4.0 + mueff / D) / (D + 4.0 + 2.0 * mueff / D)
    c1 = 2.0 / ((D + 1.3) ** 2 + mueff)
    cmu = min(1.0 - c1, 2.0 * (mueff - 2.0 + 1.0 / mueff) / ((D + 2.0) ** 2 + mueff))
    chin = np.sqrt(D) * (1.0 - 1.0 / (4.0 * D) + 1.0 / (21.0 * D * D))
    order = np.argsort(obj, kind="mergesort")
    sigma = scal[0]
    yw = np.zeros(D)
    for i in range(mu):
        for d in range(D):
            yw[d] += w[i] * y[order[i], d]
    for d in range(D):
        mean[d] = min(max(mean[d] + sigma * yw[d], 0.0), 1.0)
    # C^{-1/2} yw = B diag(1 / dvec) B^T yw
    t = np.zeros(D)
    for d in range(D):
        s = 0.0
        for a in range(D):
            s += B[a, d] * yw[a]
        t[d] = s / dvec[d]
    norm_ps = 0.0
    for a in range(D):
        s = 0.0
        for d in range(D):
            s += B[a, d] * t[d]
        ps[a] = (1.0 - cs) * ps[a] + np.sqrt(cs * (2.0 - cs) * mueff) * s
        norm_ps += ps[a] * ps[a]
    norm_ps = np.sqrt(norm_ps)
    it = scal[1] + 1.0
    hs = 1.0 if norm_ps / np.sqrt(1.0 - (1.0 - cs) ** (2.0 * it)) / chin < 1.4 + 2.0 / (D + 1.0) else 0.0
    for d in range(D):
        pc[d] = (1.0 - cc) * pc[d] + hs * np.sqrt(cc * (2.0 - cc) * mueff) * yw[d]
    for a in range(D):
        for b in range(D):
            rank_mu = 0.0
            for i in range(mu):
                rank_mu += w[i] * y[order[i], a] * y[order[i], b]
            C[a, b] = (
                (1.0 - c1 - cmu) * C[a, b]
                + c1 * (pc[a] * pc[b] + (1.0 - hs) * cc * (2.0 - cc) * C[a, b])
                + cmu * rank_mu
            )
    _decompose(C, B, dvec)
    scal[0] = min(sigma * np.exp(cs / ds * (norm_ps / chin - 1.0)), 0.5)
    scal[1] = it


@njit(cache=True)
def cma_step_size(dvec, scal):  # pragma: no cover - compiled
    """Largest standard deviation of the search distribution (gene units)."""
    return scal[0] * dvec.max()
