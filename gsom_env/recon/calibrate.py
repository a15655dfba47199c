"""Per-vehicle OVM calibration from car-following pairs (paper Appendix B, DESIGN 2.2).

For each pair the follower is simulated with OVM, driven by the *measured* leader trajectory,
from its measured initial position and speed, with the same integration as the ring simulator
(``gsom_env.micro.ring.advance_vehicle``: ballistic step, speed kept >= 0) at the data's
sampling interval. The objective is

    J = sum_j (s_hat_j - s_j)^2 + alpha (v_hat_j - v_j)^2,   alpha = (mean s / mean v)^2

(mean v floored at 0.1 m/s so a pair that hardly moves cannot make alpha explode), and the
reported errors are E_s = sum (s_hat - s)^2 / sum s^2 x 100 % and E_v likewise.

Search: an evolutionary algorithm, seeded, batched over all vehicles and the whole population
(genes = parameters min-max scaled to the bounds), one of

- ``method="de"`` (default): differential evolution DE/best/1/bin as in
  ``scipy.optimize.differential_evolution`` (mutation F dithered in [0.5, 1) per generation,
  crossover 0.7, out-of-bounds genes redrawn uniformly), with deferred updating so a whole
  generation of every vehicle is evaluated in one kernel call;
- ``method="ga"``: the paper's genetic algorithm, real-coded: tournament selection (3),
  simulated binary crossover (eta 15, probability 0.9), polynomial mutation (eta 20, 1/5 per
  gene) and (mu + lambda) survival.

DE is the default because, at the paper's 500 generations and population 50, it reaches the
exact parameters on noise-free synthetic pairs (objective ~1e-20) where the GA stalls about
20-100 (m^2) above (``tests/recon/test_calibrate.py``, ``scripts/bench_calibrate.py``).

Bounds:

| parameter | bounds (DESIGN 2.2) | used here |
|---|---|---|
| tau_s | [0, 20] | [max(0, dt), 20]: tau < dt makes the explicit relaxation overshoot |
| beta_per_s | [0, 5] | [0, 5] |
| s0_m | [1, 20] | [1, 20] |
| time_gap_s | [0, 5] | [0.05, 5]: T = 0 is a step V_opt with an infinite slope |
| v_free_mps | [0, 50] | [0, 50] |

All rollouts of a generation are one compiled call (numba) over (vehicles, population), with
the population as the inner, vectorised loop.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
from numba import njit
from tqdm.auto import tqdm

from ..micro.follow import follow_leader
from ..micro.ring import _FASTMATH, advance_vehicle
from .pairing import PairSet

__all__ = ["BOUNDS", "CalibrationConfig", "param_bounds", "objectives", "rollout", "calibrate_pairs", "PARAM_NAMES",
           "CalibrationResult"]

PARAM_NAMES = ("tau_s", "beta_per_s", "s0_m", "time_gap_s", "v_free_mps")
BOUNDS = {"tau_s": (0.0, 20.0), "beta_per_s": (0.0, 5.0), "s0_m": (1.0, 20.0), "time_gap_s": (0.0, 5.0),
          "v_free_mps": (0.0, 50.0)}
MIN_TIME_GAP_S = 0.05
MIN_MEAN_SPEED_MPS = 0.1


def param_bounds(dt_s: float) -> np.ndarray:
    """(5, 2) lower/upper bounds actually searched for sampling interval ``dt_s``."""
    b = np.array([BOUNDS[n] for n in PARAM_NAMES], dtype=np.float64)
    b[0, 0] = max(b[0, 0], dt_s)
    b[3, 0] = max(b[3, 0], MIN_TIME_GAP_S)
    return b


@dataclass
class CalibrationConfig:
    """Search settings (defaults: the paper's 500 generations, population 50, DE)."""

    method: str = "de"
    generations: int = 500
    population: int = 50
    de_mutation: tuple[float, float] = (0.5, 1.0)
    de_crossover: float = 0.7
    tournament: int = 3
    crossover_prob: float = 0.9
    eta_crossover: float = 15.0
    eta_mutation: float = 20.0
    mutation_prob: float = 0.2
    seed: int = 0


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def _objectives_kernel(params, x0, v0, xl, vl, ll, s_meas, v_meas, n, dt, alpha, out):  # pragma: no cover
    n_pairs, n_pop, _ = params.shape
    x = np.empty(n_pop)
    v = np.empty(n_pop)
    J = np.empty(n_pop)
    inv_tau = np.empty(n_pop)
    beta = np.empty(n_pop)
    s0 = np.empty(n_pop)
    inv_tg = np.empty(n_pop)
    vf = np.empty(n_pop)
    for m in range(n_pairs):
        for p in range(n_pop):
            x[p] = x0[m]
            v[p] = v0[m]
            J[p] = 0.0
            inv_tau[p] = 1.0 / params[m, p, 0]
            beta[p] = params[m, p, 1]
            s0[p] = params[m, p, 2]
            inv_tg[p] = 1.0 / params[m, p, 3]
            vf[p] = params[m, p, 4]
        lm = ll[m]
        am = alpha[m]
        dtm = dt[m]
        for j in range(1, n[m]):
            xlj = xl[m, j - 1]
            vlj = vl[m, j - 1]
            x_next = xl[m, j] - lm - s_meas[m, j]  # follower position that reproduces the measured gap
            vm = v_meas[m, j]
            for p in range(n_pop):
                xn, vn, an = advance_vehicle(x[p], v[p], xlj, vlj, lm, s0[p], inv_tg[p], vf[p], inv_tau[p], beta[p],
                                             0.0, 0.0, False, -np.inf, np.inf, dtm, False, False)
                x[p] = xn
                v[p] = vn
                ds = x_next - xn
                dv = vn - vm
                J[p] += ds * ds + am * dv * dv
        for p in range(n_pop):
            out[m, p] = J[p]


def _alpha(pairs: PairSet) -> np.ndarray:
    mask = pairs.mask
    s_mean = np.where(mask, pairs.gap_m, 0).sum(1) / pairs.n
    v_mean = np.where(mask, pairs.follower_v_mps, 0).sum(1) / pairs.n
    return (s_mean / np.maximum(v_mean, MIN_MEAN_SPEED_MPS)) ** 2


def objectives(pairs: PairSet, params: np.ndarray) -> np.ndarray:
    """Objective J of every pair m for every parameter vector ``params[m, p]`` (shape (M, P, 5))."""
    params = np.ascontiguousarray(params, dtype=np.float64)
    if params.ndim != 3 or params.shape[0] != len(pairs) or params.shape[2] != 5:
        raise ValueError(f"params must be (num_pairs={len(pairs)}, population, 5), got {params.shape}")
    out = np.empty(params.shape[:2])
    _objectives_kernel(params, pairs.follower_x_m[:, 0].copy(), pairs.follower_v_mps[:, 0].copy(), pairs.leader_x_m,
                       pairs.leader_v_mps, pairs.leader_length_m, np.ascontiguousarray(pairs.gap_m),
                       pairs.follower_v_mps, pairs.n, pairs.dt_s, _alpha(pairs), out)
    return out


def rollout(pairs: PairSet, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Simulated follower (position, speed), each (M, K), for one parameter vector per pair (M, 5)."""
    return follow_leader(params, pairs.follower_x_m[:, 0], pairs.follower_v_mps[:, 0], pairs.leader_x_m,
                         pairs.leader_v_mps, pairs.leader_length_m, pairs.n, pairs.dt_s)


def _sbx(p1, p2, rng, cfg: CalibrationConfig):
    """Simulated binary crossover on genes in [0, 1] (Deb & Agrawal 1995)."""
    u = rng.random(p1.shape)
    eta = cfg.eta_crossover
    bq = np.where(u <= 0.5, (2 * u) ** (1 / (eta + 1)), (1 / (2 * (1 - u))) ** (1 / (eta + 1)))
    gene_swap = rng.random(p1.shape) < 0.5
    pair_on = rng.random(p1.shape[:-1] + (1,)) < cfg.crossover_prob
    on = gene_swap & pair_on
    c1 = np.where(on, 0.5 * ((1 + bq) * p1 + (1 - bq) * p2), p1)
    c2 = np.where(on, 0.5 * ((1 - bq) * p1 + (1 + bq) * p2), p2)
    return c1, c2


def _mutate(g, rng, cfg: CalibrationConfig):
    """Polynomial mutation on genes in [0, 1] (bounded form)."""
    eta = cfg.eta_mutation
    u = rng.random(g.shape)
    lo_d, hi_d = g, 1.0 - g
    xy_lo = (1 - lo_d) ** (eta + 1)
    xy_hi = (1 - hi_d) ** (eta + 1)
    with np.errstate(invalid="ignore"):
        d_lo = (2 * u + (1 - 2 * u) * xy_lo) ** (1 / (eta + 1)) - 1
        d_hi = 1 - (2 * (1 - u) + 2 * (u - 0.5) * xy_hi) ** (1 / (eta + 1))
    delta = np.where(u < 0.5, d_lo, d_hi)
    on = rng.random(g.shape) < cfg.mutation_prob
    return np.clip(np.where(on, g + delta, g), 0.0, 1.0)


@dataclass
class CalibrationResult:
    """Best parameters (M, 5), objective and errors per pair, and the objective history (G+1, M)."""

    pairs: PairSet
    params: np.ndarray
    objective: np.ndarray
    E_s_pct: np.ndarray
    E_v_pct: np.ndarray
    history: np.ndarray
    config: CalibrationConfig

    def to_frame(self) -> pd.DataFrame:
        p = self.params
        return pd.DataFrame({
            "vehicle_id": self.pairs.follower_id, "leader_id": self.pairs.leader_id,
            "vehicle_type": self.pairs.vehicle_type, "tau_s": p[:, 0], "beta_per_s": p[:, 1], "s0_m": p[:, 2],
            "T_s": p[:, 3], "v_free_mps": p[:, 4], "E_s_pct": self.E_s_pct, "E_v_pct": self.E_v_pct,
            "objective": self.objective, "n_samples": self.pairs.n,
            "duration_s": (self.pairs.n - 1) * self.pairs.dt_s,
        })


def errors_pct(pairs: PairSet, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """E_s and E_v (%) of the rollouts with ``params`` (M, 5)."""
    x, v = rollout(pairs, params)
    mask = pairs.mask
    s_hat = pairs.leader_x_m - x - pairs.leader_length_m[:, None]
    s = pairs.gap_m
    e_s = np.where(mask, (s_hat - s) ** 2, 0).sum(1) / np.where(mask, s**2, 0).sum(1) * 100
    vv = pairs.follower_v_mps
    e_v = np.where(mask, (v - vv) ** 2, 0).sum(1) / np.maximum(np.where(mask, vv**2, 0).sum(1), 1e-12) * 100
    return e_s, e_v


def _ga_generation(genes, obj, rng, cfg, evaluate):
    M, P, _ = genes.shape
    rows = np.arange(M)[:, None]
    contenders = rng.integers(0, P, (M, P, cfg.tournament))
    pick = np.argmin(obj[rows[:, :, None], contenders], axis=2)
    winner = np.take_along_axis(contenders, pick[..., None], axis=2)[..., 0]
    parents = genes[rows, winner]
    c1, c2 = _sbx(parents[:, 0::2], parents[:, 1::2], rng, cfg)
    children = _mutate(np.concatenate([c1, c2], axis=1), rng, cfg)
    all_genes = np.concatenate([genes, children], axis=1)
    all_obj = np.concatenate([obj, evaluate(children)], axis=1)
    best = np.argsort(all_obj, axis=1, kind="stable")[:, :P]
    return all_genes[rows, best], all_obj[rows, best]


def _de_generation(genes, obj, rng, cfg, evaluate):
    """DE/best/1/bin with deferred updating (one batched evaluation per generation)."""
    M, P, D = genes.shape
    rows = np.arange(M)[:, None]
    i = np.arange(P)[None, :]
    a = rng.integers(0, P - 1, (M, P))
    b = rng.integers(0, P - 2, (M, P))
    b = b + (b >= a)
    r1 = (i + 1 + a) % P  # != i
    r2 = (i + 1 + b) % P  # != i, != r1
    f = rng.uniform(*cfg.de_mutation, size=(M, 1, 1))
    best = genes[np.arange(M), np.argmin(obj, axis=1)][:, None, :]
    mutant = best + f * (genes[rows, r1] - genes[rows, r2])
    cross = rng.random((M, P, D)) < cfg.de_crossover
    cross[rows, i, rng.integers(0, D, (M, P))] = True  # at least one gene from the mutant
    trial = np.where(cross, mutant, genes)
    out = (trial < 0) | (trial > 1)
    trial = np.where(out, rng.random(trial.shape), trial)
    trial_obj = evaluate(trial)
    better = trial_obj <= obj
    return np.where(better[..., None], trial, genes), np.where(better, trial_obj, obj)


_GENERATIONS = {"de": _de_generation, "ga": _ga_generation}


def calibrate_pairs(pairs: PairSet, cfg: CalibrationConfig | None = None, *,
                    progress: bool = True) -> CalibrationResult:
    """Run the search on every pair at once; return the best parameters per pair."""
    cfg = cfg or CalibrationConfig()
    if len(pairs) == 0:
        raise ValueError("no car-following pairs to calibrate")
    if cfg.method not in _GENERATIONS:
        raise ValueError(f"unknown calibration method {cfg.method!r}; use one of {sorted(_GENERATIONS)}")
    if cfg.population < 4 or cfg.population % 2:
        raise ValueError(f"population must be an even number >= 4, got {cfg.population}")
    rng = np.random.default_rng(cfg.seed)
    M, P = len(pairs), cfg.population
    bounds = np.stack([param_bounds(dt) for dt in pairs.dt_s])  # (M, 5, 2)
    lo, span = bounds[:, None, :, 0], (bounds[:, None, :, 1] - bounds[:, None, :, 0])

    def evaluate(g):
        j = objectives(pairs, lo + g * span)
        return np.where(np.isfinite(j), j, np.inf)

    genes = rng.random((M, P, 5))
    obj = evaluate(genes)
    history = [obj.min(axis=1)]
    generation = _GENERATIONS[cfg.method]
    for _ in tqdm(range(cfg.generations), desc=f"OVM calibration ({cfg.method})", disable=not progress, leave=False):
        genes, obj = generation(genes, obj, rng, cfg, evaluate)
        history.append(obj.min(axis=1))
    k = np.argmin(obj, axis=1)
    best_params = (lo + genes * span)[np.arange(M), k]
    e_s, e_v = errors_pct(pairs, best_params)
    return CalibrationResult(pairs, best_params, obj[np.arange(M), k], e_s, e_v, np.array(history), cfg)


def config_dict(cfg: CalibrationConfig) -> dict:
    return asdict(cfg)
