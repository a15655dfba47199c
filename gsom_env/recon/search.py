"""Multi-start memetic search of a box, per vehicle, all vehicles in one compiled call.

Each vehicle m owns ``islands`` independent populations of ``population`` genes in [0, 1]^D
(D = the calibrated parameters of one car-following law, :mod:`.law_cost`: OVM's five, IDM's
five with delta fixed; mapped to the vehicle's box) and its own random stream, so its
result does not depend on which other vehicles are searched with it, or in which order.

Random stream: ``seeds[m]`` starts vehicle m's splitmix64 sequence (:mod:`.evolution`);
:func:`vehicle_seeds` derives it from ``numpy.random.SeedSequence(entropy=(seed, h))`` with h a
stable 64-bit hash of the vehicle key.

An island runs in two phases (one *generation* = one batch of ``population`` evaluations, all
evaluated in one rollout pass with the population as the inner, vectorised loop):

1. global: differential evolution with the island's strategy (DE/best/1/bin, DE/rand/1/bin,
   current-to-(p)best) or the paper's GA (:mod:`.evolution`), until the population agrees,

       max J - min J <= atol + tol |min J|,

   or its best improved by less than ``stall_rtol`` (relative) in the last ``stall`` generations;
2. local: CMA-ES (:mod:`.cmaes`) from the island's best with the population's covariance, until
   its step size falls below ``XTOL`` (gene units), or its samples agree as above, or it stalls
   likewise. Its improvements are written into the island's best member.

The island has then *converged*. With B = the vehicle's best J over all islands, a converged island
*agrees* when its best is <= B + atol + agree_rtol |B|; agreeing islands stop (they cost nothing
more); a converged island that does not agree sits in a worse local optimum and is restarted from a
fresh Latin-hypercube population (its unspent generation budget carries over). The vehicle stops
when ``min_agree`` islands agree (it has converged) or when no island can continue (every island
spent its ``generations``).

Second stage (``adaptive``), on sub-boxes [sub_lo, sub_hi] of gene space (faces of the box, the
outer segments of a piecewise-linear gene map): a *hard* vehicle (an island restarted, fewer than
``min_agree`` agreed, or ``corner_params`` parameters of its best within ``CORNER_FRACTION`` of a
bound) is flagged; every vehicle *screens* every sub-box (``screen_islands`` islands, at most
``screen_generations``, one must agree), and a sub-box whose screen J <= screen_ratio B + atol
(``hard_screen_ratio`` for a hard vehicle: it searches more sub-boxes in full) gets the full island
search. The vehicle keeps the best of all.
"""

from __future__ import annotations

import hashlib
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .cmaes import cma_init, cma_sample, cma_step_size, cma_update
from .evolution import CMAES, GA, STRATEGIES, de_trials, ga_children, latin_hypercube, survive, uniform
from .law_cost import pair_cost

__all__ = [
    "STRATEGIES",
    "GA",
    "vehicle_seeds",
    "island_search",
    "stable_key_hash",
    "XTOL",
    "SearchSpec",
    "VehicleBoxes",
    "PairArrays",
    "SearchOutputs",
]

XTOL = 1e-9
SNAP = 0.3
CORNER_FRACTION = 0.01  # a parameter this close to a bound (share of its range) is on it
LINEAR, LOG, SQUARE, PWL = 0, 1, 2, 3
KNOT_GENES = np.array([0.0, 0.2, 0.8, 1.0])
_DE, _LOCAL, _AGREED, _SPENT = 0, 1, 2, 3


class SearchSpec(NamedTuple):
    """The search settings shared by every vehicle of one call (:class:`~.calibrate.CalibrationConfig`)."""

    law: int  # the car-following law's code (gsom_env.micro.laws.OVM / IDM)
    fields: np.ndarray  # (D,) int64 index in the law's field order of each calibrated parameter
    base: np.ndarray  # (F,) the law's full field vector: the value of every field not calibrated
    kind: np.ndarray  # (D,) int64 gene map per parameter (LINEAR, LOG, SQUARE, PWL)
    strategies: np.ndarray  # (R,) int64 strategy per island
    oversample: int  # a fresh island keeps the best P of oversample x P samples
    population: int  # P
    generations: int  # most generations per island
    f_lo: float  # DE mutation factor, dithered in [f_lo, f_hi)
    f_hi: float
    cr: float  # DE crossover
    tournament: int  # GA tournament size
    p_cross: float  # GA crossover probability
    eta_c: float  # GA SBX crossover index
    eta_m: float  # GA polynomial mutation index
    p_mut: float  # GA mutation probability per gene
    tol: float  # an island's population agrees: max J - min J <= atol + tol |min J|
    stall_rtol: float  # relative improvement that counts as progress
    stall: int  # generations without progress before a phase ends
    agree_rtol: float  # a converged island agrees: J <= B + atol + agree_rtol |B|
    min_agree: int  # islands that must agree for the vehicle to stop
    adaptive: bool  # run the second stage (screens, then full searches of sub-boxes)
    corner_params: int  # a best with this many parameters on a bound is near a corner (hard)
    hard_restarts: int  # this many island restarts (islands that disagreed) make a vehicle hard
    sub_lo: np.ndarray  # (F, D) second-stage searches: the sub-box [sub_lo, sub_hi] of gene space
    sub_hi: np.ndarray  # (F, D) (sub_lo = sub_hi: a face)
    face_strategies: np.ndarray  # (F, R2) int64 island strategies of each (first face_islands[f] used)
    face_islands: np.ndarray  # (F,) int64
    face_population: np.ndarray  # (F,) int64
    face_generations: np.ndarray  # (F,) int64
    face_min_agree: np.ndarray  # (F,) int64
    screen_islands: int  # islands of each sub-box's screen (every vehicle; first ones of face_strategies)
    screen_generations: int  # most generations of each screen
    screen_ratio: float  # a sub-box whose screen J <= screen_ratio x best (+ atol) gets the full search
    hard_screen_ratio: float  # the same for a hard vehicle


class VehicleBoxes(NamedTuple):
    """Per vehicle (M rows): its search box, gene knots, stream start and absolute tolerance."""

    lo: np.ndarray  # (M, D) lower bounds
    span: np.ndarray  # (M, D) upper - lower
    knots: np.ndarray  # (M, D, 4) piecewise-linear gene maps
    seeds: np.ndarray  # (M,) uint64 splitmix64 stream starts
    atols: np.ndarray  # (M,) absolute J tolerance (m^2)


class PairArrays(NamedTuple):
    """The pair arrays of the objective kernels (:mod:`.law_cost`), in their argument order."""

    x0: np.ndarray  # (M,) follower's first position
    v0: np.ndarray  # (M,) and speed
    xl: np.ndarray  # (M, K) leader positions
    vl: np.ndarray  # (M, K) leader speeds
    ll: np.ndarray  # (M,) leader length
    s_meas: np.ndarray  # (M, K) measured gaps
    v_meas: np.ndarray  # (M, K) measured follower speeds
    n: np.ndarray  # (M,) int64 samples per pair
    dt: np.ndarray  # (M,) sampling interval
    alpha: np.ndarray  # (M,) speed weight of J


class SearchOutputs(NamedTuple):
    """What :func:`island_search` fills, per vehicle."""

    best_params: np.ndarray  # (M, D) parameter units
    best_obj: np.ndarray  # (M,)
    history: np.ndarray  # (generations + 1, M) best J after each vehicle-level generation
    n_eval: np.ndarray  # (M,) int64 evaluations
    n_gen: np.ndarray  # vehicle-level generations run
    n_restart: np.ndarray  # island restarts (first stage)
    n_agree: np.ndarray  # islands agreeing at the first stage's stop
    n_stage2: np.ndarray  # second-stage searches run (0: an easy vehicle)

    @classmethod
    def empty(cls, M: int, D: int, generations: int) -> SearchOutputs:
        return cls(
            np.empty((M, D)),
            np.empty(M),
            np.empty((generations + 1, M)),
            *(np.zeros(M, dtype=np.int64) for _ in range(5)),
        )


def island_search(spec: SearchSpec, box: VehicleBoxes, pairs: PairArrays, out: SearchOutputs) -> SearchOutputs:
    """Search every vehicle m = 0..M-1 of ``box`` / ``pairs`` (module doc) with the settings
    ``spec``, filling ``out``; all vehicles in one compiled call (:func:`_island_kernel`, parallel
    over vehicles). The kernel takes the fields one by one: numba compiled it 40 % slower, and its
    J differently in the last bit, when it read them from the named tuples (measured)."""
    _island_kernel(
        spec.law,
        spec.fields,
        spec.base,
        box.lo,
        box.span,
        spec.kind,
        box.knots,
        box.seeds,
        spec.strategies,
        spec.oversample,
        spec.population,
        spec.generations,
        spec.f_lo,
        spec.f_hi,
        spec.cr,
        spec.tournament,
        spec.p_cross,
        spec.eta_c,
        spec.eta_m,
        spec.p_mut,
        spec.tol,
        box.atols,
        spec.stall_rtol,
        spec.stall,
        spec.agree_rtol,
        spec.min_agree,
        bool(spec.adaptive),
        spec.corner_params,
        spec.hard_restarts,
        spec.sub_lo,
        spec.sub_hi,
        spec.face_strategies,
        spec.face_islands,
        spec.face_population,
        spec.face_generations,
        spec.face_min_agree,
        spec.screen_islands,
        spec.screen_generations,
        spec.screen_ratio,
        spec.hard_screen_ratio,
        *pairs,
        *out,
    )
    return out


def stable_key_hash(key) -> int:
    """A 64-bit hash of ``str(key)``, the same in every process and on every machine (Python's
    ``hash`` of a string is salted per process). ``3`` and ``"3"`` hash alike, so an id keeps its
    stream whether a file was read with integer or string ids."""
    return int.from_bytes(hashlib.blake2b(str(key).encode("utf-8"), digest_size=8).digest(), "little")


def vehicle_seeds(keys, seed: int) -> np.ndarray:
    """One 64-bit stream start per key: ``SeedSequence(entropy=(seed, stable_key_hash(key)))``."""
    if int(seed) < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    out = np.empty(len(keys), dtype=np.uint64)
    for i, k in enumerate(keys):
        out[i] = np.random.SeedSequence(entropy=(int(seed), stable_key_hash(k))).generate_state(1, np.uint64)[0]
    return out


@njit(cache=True)
def _scale(genes, lo, span, kind, knots, out):  # pragma: no cover - compiled
    """Parameters from genes: linear lo + g span, log-uniform lo (1 + span / lo)^g, square
    lo + g^2 span (finer near the lower bound), or piecewise linear through ``knots[d]`` (values at
    genes ``KNOT_GENES``)."""
    P, D = genes.shape
    for i in range(P):
        for d in range(D):
            g = genes[i, d]
            if kind[d] == PWL:
                k = 0
                while k < KNOT_GENES.size - 2 and g > KNOT_GENES[k + 1]:
                    k += 1
                w = (g - KNOT_GENES[k]) / (KNOT_GENES[k + 1] - KNOT_GENES[k])
                out[i, d] = knots[d, k] + w * (knots[d, k + 1] - knots[d, k])
            elif kind[d] == LOG:
                out[i, d] = min(lo[d] * np.exp(g * np.log1p(span[d] / lo[d])), lo[d] + span[d])
            elif kind[d] == SQUARE:
                out[i, d] = lo[d] + g * g * span[d]
            else:
                out[i, d] = lo[d] + g * span[d]


@njit(cache=True)
def _snap(st, genes):  # pragma: no cover - compiled
    """Put each gene of the second half of a fresh population on a bound with probability ``SNAP``
    (half lower, half upper): fits of real data often sit on faces and corners of the box (tau on
    20 s, beta on 0, T on 0.05 s), which uniform samples almost never reach."""
    P, D = genes.shape
    for i in range(P // 2, P):
        for d in range(D):
            u = uniform(st)
            if u < 0.5 * SNAP:
                genes[i, d] = 0.0
            elif u < SNAP:
                genes[i, d] = 1.0


@njit(cache=True)
def _to_box(u, g_lo, g_hi, out):  # pragma: no cover - compiled
    """Genes of the whole box from an island's own genes ``u`` in [0, 1]: g = g_lo + u (g_hi - g_lo)
    (the island searches the sub-box [g_lo, g_hi] of gene space; a face where g_lo = g_hi)."""
    P, D = u.shape
    for i in range(P):
        for d in range(D):
            out[i, d] = g_lo[d] + u[i, d] * (g_hi[d] - g_lo[d])


@njit(cache=True)
def _fresh(
    law,
    fields,
    base,
    st,
    genes,
    obj,
    oversample,
    m,
    lo,
    span,
    kind,
    knots,
    g_lo,
    g_hi,
    x0,
    v0,
    xl,
    vl,
    ll,
    s_meas,
    v_meas,
    n,
    dt,
    alpha,
):  # pragma: no cover - compiled
    """A fresh island: the best P of ``oversample`` x P Latin-hypercube samples (half of them with
    genes snapped to bounds) of the sub-box [g_lo, g_hi]. Returns the number of evaluations."""
    P, D = genes.shape
    N = oversample * P
    pool = np.empty((N, D))
    latin_hypercube(st, pool)
    _snap(st, pool)
    mapped = np.empty((N, D))
    _to_box(pool, g_lo, g_hi, mapped)
    params = np.empty((N, D))
    _scale(mapped, lo, span, kind, knots, params)
    pj = np.empty(N)
    pair_cost(law, fields, base, m, params, pj, x0, v0, xl, vl, ll, s_meas, v_meas, n, dt, alpha)
    order = np.argsort(pj, kind="mergesort")
    for i in range(P):
        obj[i] = pj[order[i]]
        for d in range(D):
            genes[i, d] = pool[order[i], d]
    return N


@njit(cache=True)
def _argmin(a):  # pragma: no cover - compiled
    b = 0
    for i in range(1, a.size):
        if a[i] < a[b]:
            b = i
    return b


@njit(cache=True)
def _islands(
    law,
    fields,
    base,
    st,
    m,
    g_lo,
    g_hi,
    strategies,
    oversample,
    P,
    generations,
    f_lo,
    f_hi,
    cr,
    tournament,
    p_cross,
    eta_c,
    eta_m,
    p_mut,
    tol,
    atol,
    stall_rtol,
    stall,
    agree_rtol,
    min_agree,
    lo,
    span,
    kind,
    knots,
    x0,
    v0,
    xl,
    vl,
    ll,
    s_meas,
    v_meas,
    n,
    dt,
    alpha,
    history,
    best_genes,
):  # pragma: no cover - compiled
    """One island search of vehicle m (module doc) on the sub-box [g_lo, g_hi] of gene space
    ([0, 1]^D: the whole box; g_lo = g_hi in a dimension: a face). Fills ``history``
    (generations + 1,) and ``best_genes`` (D,, whole-box genes); returns (best J, evaluations,
    generations, restarts, islands agreeing)."""
    D = lo.size
    R = strategies.size
    genes = np.empty((R, P, D))
    obj = np.empty((R, P))
    trial = np.empty((P, D))
    step = np.empty((P, D))
    trial_obj = np.empty(P)
    params = np.empty((P, D))
    mapped = np.empty((P, D))
    c_mean = np.empty((R, D))
    c_cov = np.empty((R, D, D))
    c_b = np.empty((R, D, D))
    c_d = np.empty((R, D))
    c_pc = np.empty((R, D))
    c_ps = np.empty((R, D))
    c_scal = np.empty((R, 2))
    used = np.zeros(R, dtype=np.int64)  # generations spent per island (over restarts)
    ref = np.empty(R)  # island's best J at its last significant improvement
    since = np.zeros(R, dtype=np.int64)
    stage = np.zeros(R, dtype=np.int64)
    whole = True
    flat = np.zeros(D, dtype=np.bool_)  # dimensions of a face: no gene to search
    for d in range(D):
        whole = whole and g_lo[d] == 0.0 and g_hi[d] == 1.0
        flat[d] = g_hi[d] == g_lo[d]
    evals = 0
    restarts = 0
    best = np.inf
    for r in range(R):
        evals += _fresh(
            law,
            fields,
            base,
            st,
            genes[r],
            obj[r],
            oversample,
            m,
            lo,
            span,
            kind,
            knots,
            g_lo,
            g_hi,
            x0,
            v0,
            xl,
            vl,
            ll,
            s_meas,
            v_meas,
            n,
            dt,
            alpha,
        )
        ref[r] = obj[r].min()
        best = min(best, ref[r])
        if strategies[r] == CMAES:
            stage[r] = _LOCAL
            cma_init(
                genes[r], genes[r, _argmin(obj[r])], c_mean[r], c_cov[r], c_b[r], c_d[r], c_pc[r], c_ps[r], c_scal[r]
            )
    history[0] = best
    g = 0
    agree = 0
    while g < generations:
        g += 1
        finished = np.zeros(R, dtype=np.bool_)
        for r in range(R):
            if stage[r] >= _AGREED:
                continue
            if stage[r] == _DE:
                if strategies[r] == GA:
                    ga_children(st, genes[r], obj[r], tournament, p_cross, eta_c, eta_m, p_mut, trial)
                else:
                    de_trials(st, genes[r], obj[r], strategies[r], f_lo, f_hi, cr, trial)
            else:
                cma_sample(st, c_mean[r], c_b[r], c_d[r], c_scal[r], trial, step)
            if not whole:
                for d in range(D):
                    if flat[d]:  # a face: the gene stays at 0 (and the CMA-ES step says so)
                        for i in range(P):
                            trial[i, d] = 0.0
                            if stage[r] != _DE:
                                step[i, d] = -c_mean[r, d] / c_scal[r, 0]
                _to_box(trial, g_lo, g_hi, mapped)
                _scale(mapped, lo, span, kind, knots, params)
            else:
                _scale(trial, lo, span, kind, knots, params)
            pair_cost(law, fields, base, m, params, trial_obj, x0, v0, xl, vl, ll, s_meas, v_meas, n, dt, alpha)
            evals += P
            used[r] += 1
            if stage[r] == _DE:
                if strategies[r] == GA:
                    survive(genes[r], obj[r], trial, trial_obj)
                else:
                    for i in range(P):
                        if trial_obj[i] <= obj[r, i]:
                            obj[r, i] = trial_obj[i]
                            for d in range(D):
                                genes[r, i, d] = trial[i, d]
            else:
                k = _argmin(trial_obj)
                b = _argmin(obj[r])
                if trial_obj[k] < obj[r, b]:
                    obj[r, b] = trial_obj[k]
                    for d in range(D):
                        genes[r, b, d] = trial[k, d]
                cma_update(trial_obj, trial, step, c_mean[r], c_cov[r], c_b[r], c_d[r], c_pc[r], c_ps[r], c_scal[r])
            jmin = obj[r].min()
            if jmin < ref[r] * (1.0 - stall_rtol) - atol:
                ref[r] = jmin
                since[r] = 0
            else:
                since[r] += 1
            best = min(best, jmin)
            if stage[r] == _DE:
                if obj[r].max() - jmin <= atol + tol * abs(jmin) or since[r] >= stall:
                    stage[r] = _LOCAL
                    cma_init(
                        genes[r],
                        genes[r, _argmin(obj[r])],
                        c_mean[r],
                        c_cov[r],
                        c_b[r],
                        c_d[r],
                        c_pc[r],
                        c_ps[r],
                        c_scal[r],
                    )
                    since[r] = 0
            else:
                spread = trial_obj.max() - trial_obj.min()
                finished[r] = (
                    cma_step_size(c_d[r], c_scal[r]) < XTOL or spread <= atol + tol * abs(jmin) or since[r] >= stall
                )
        agree = 0
        active = 0
        for r in range(R):
            if stage[r] == _SPENT:
                continue
            if stage[r] == _AGREED or finished[r]:
                if obj[r].min() <= best + atol + agree_rtol * abs(best):
                    stage[r] = _AGREED
                    agree += 1
                    continue
                if used[r] < generations:  # a worse local optimum: start this island afresh
                    evals += _fresh(
                        law,
                        fields,
                        base,
                        st,
                        genes[r],
                        obj[r],
                        oversample,
                        m,
                        lo,
                        span,
                        kind,
                        knots,
                        g_lo,
                        g_hi,
                        x0,
                        v0,
                        xl,
                        vl,
                        ll,
                        s_meas,
                        v_meas,
                        n,
                        dt,
                        alpha,
                    )
                    ref[r] = obj[r].min()
                    since[r] = 0
                    stage[r] = _DE
                    if strategies[r] == CMAES:
                        stage[r] = _LOCAL
                        cma_init(
                            genes[r],
                            genes[r, _argmin(obj[r])],
                            c_mean[r],
                            c_cov[r],
                            c_b[r],
                            c_d[r],
                            c_pc[r],
                            c_ps[r],
                            c_scal[r],
                        )
                    restarts += 1
                    best = min(best, ref[r])
                    active += 1
                else:
                    stage[r] = _SPENT
            elif used[r] >= generations:
                stage[r] = _SPENT
            else:
                active += 1
        history[g] = best
        if agree >= min_agree or active == 0:
            break
    for k in range(g + 1, generations + 1):
        history[k] = best
    rb = 0
    ib = 0
    for r in range(R):
        for i in range(P):
            if obj[r, i] < obj[rb, ib]:
                rb = r
                ib = i
    for d in range(D):
        best_genes[d] = g_lo[d] + genes[rb, ib, d] * (g_hi[d] - g_lo[d])
    return obj[rb, ib], evals, g, restarts, agree


@njit(cache=True)
def _near_bounds(genes, lo, span, kind, knots, frac):  # pragma: no cover - compiled
    """Parameters of ``genes`` within ``frac`` of their range from a bound (as fit_quality flags them)."""
    D = lo.size
    p = np.empty((1, D))
    _scale(genes.reshape(1, D), lo, span, kind, knots, p)
    k = 0
    for d in range(D):
        if span[d] > 0 and (p[0, d] - lo[d] <= frac * span[d] or lo[d] + span[d] - p[0, d] <= frac * span[d]):
            k += 1
    return k


@njit(cache=True, parallel=True)
def _island_kernel(
    law,
    fields,
    base,
    lo,
    span,
    kind,
    knots,
    seeds,
    strategies,
    oversample,
    P,
    generations,
    f_lo,
    f_hi,
    cr,
    tournament,
    p_cross,
    eta_c,
    eta_m,
    p_mut,
    tol,
    atols,
    stall_rtol,
    stall,
    agree_rtol,
    min_agree,
    adaptive,
    corner_params,
    hard_restarts,
    sub_lo,
    sub_hi,
    face_strategies,
    face_islands,
    face_population,
    face_generations,
    face_min_agree,
    screen_islands,
    screen_generations,
    screen_ratio,
    hard_screen_ratio,
    x0,
    v0,
    xl,
    vl,
    ll,
    s_meas,
    v_meas,
    n,
    dt,
    alpha,
    best_params,
    best_obj,
    history,
    n_eval,
    n_gen,
    n_restart,
    n_agree,
    n_stage2,
):  # pragma: no cover
    """:func:`island_search` compiled: every vehicle m = 0..M-1 (module doc) on the pair objective
    of ``law`` (:func:`gsom_env.recon.law_cost.pair_cost` with ``fields``, ``base`` and the pair
    arrays ``x0 .. alpha``).

    Outputs (filled): ``best_params`` (M, D) in parameter units, ``best_obj`` (M,), ``history``
    (generations + 1, M) best J after each vehicle-level generation of the first stage (held after
    its stop), ``n_eval`` (both stages), ``n_gen`` (first-stage vehicle-level generations),
    ``n_restart``, ``n_agree`` (first stage), ``n_stage2`` (sub-boxes given the full search by the
    second stage; 0: the vehicle was easy and no screen came close)."""
    M, D = lo.shape
    F = sub_lo.shape[0]
    zeros = np.zeros(D)
    ones = np.ones(D)
    for m in prange(M):
        st = np.empty(1, dtype=np.uint64)
        st[0] = seeds[m]
        g_best = np.empty(D)
        j_best, evals, g, restarts, agree = _islands(
            law,
            fields,
            base,
            st,
            m,
            zeros,
            ones,
            strategies,
            oversample,
            P,
            generations,
            f_lo,
            f_hi,
            cr,
            tournament,
            p_cross,
            eta_c,
            eta_m,
            p_mut,
            tol,
            atols[m],
            stall_rtol,
            stall,
            agree_rtol,
            min_agree,
            lo[m],
            span[m],
            kind,
            knots[m],
            x0,
            v0,
            xl,
            vl,
            ll,
            s_meas,
            v_meas,
            n,
            dt,
            alpha,
            history[:, m],
            g_best,
        )
        hard = adaptive and (
            restarts >= hard_restarts
            or agree < min_agree
            or _near_bounds(g_best, lo[m], span[m], kind, knots[m], CORNER_FRACTION) >= corner_params
        )
        searched = 0
        if adaptive:
            g_face = np.empty(D)
            scratch = np.empty(face_generations.max() + 1)
            screen = np.empty(F)
            ratio = hard_screen_ratio if hard else screen_ratio
            for phase in range(2):  # 0: screen every sub-box; 1: the full search where it came close
                for f in range(F):
                    if phase == 0:
                        isl, agree_f, gens = (
                            min(screen_islands, face_islands[f]),
                            1,
                            min(screen_generations, face_generations[f]),
                        )
                    else:
                        if not (screen[f] <= ratio * j_best + atols[m]):
                            continue
                        isl, agree_f, gens = face_islands[f], face_min_agree[f], face_generations[f]
                    j, e, _g, _r, _a = _islands(
                        law,
                        fields,
                        base,
                        st,
                        m,
                        sub_lo[f],
                        sub_hi[f],
                        face_strategies[f, :isl],
                        oversample,
                        face_population[f],
                        gens,
                        f_lo,
                        f_hi,
                        cr,
                        tournament,
                        p_cross,
                        eta_c,
                        eta_m,
                        p_mut,
                        tol,
                        atols[m],
                        stall_rtol,
                        stall,
                        agree_rtol,
                        agree_f,
                        lo[m],
                        span[m],
                        kind,
                        knots[m],
                        x0,
                        v0,
                        xl,
                        vl,
                        ll,
                        s_meas,
                        v_meas,
                        n,
                        dt,
                        alpha,
                        scratch[: gens + 1],
                        g_face,
                    )
                    evals += e
                    if phase == 0:
                        screen[f] = j
                    else:
                        searched += 1
                    if j < j_best:
                        j_best = j
                        for d in range(D):
                            g_best[d] = g_face[d]
        _scale(g_best.reshape(1, D), lo[m], span[m], kind, knots[m], best_params[m : m + 1])
        best_obj[m] = j_best
        n_eval[m] = evals
        n_gen[m] = g
        n_restart[m] = restarts
        n_agree[m] = agree
        n_stage2[m] = searched
