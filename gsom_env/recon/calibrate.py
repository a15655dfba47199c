"""Per-vehicle car-following calibration from car-following pairs (paper Appendix B, DESIGN 2.2):
OVM (the default, the paper's) or IDM (``law="idm"``, ``gsom-env attributes --model idm``).

For each pair the follower is simulated with the law, driven by the *measured* leader trajectory,
from its measured initial position and speed, with the ring simulator's acceleration
(:func:`gsom_env.micro.laws.law_accel`, through the law seam) and integration
(``gsom_env.micro.ring.ballistic_step``: ballistic step, speed kept >= 0) at the data's sampling
interval. The objective (:mod:`gsom_env.recon.law_cost`) is

    J = sum_j (s_hat_j - s_j)^2 + alpha (v_hat_j - v_j)^2,   alpha = (mean s / mean v)^2

over the pair's samples j = 1..n-1 (mean v floored at 0.1 m/s so a pair that hardly moves
cannot make alpha explode); the reported errors are E_s = sum (s_hat - s)^2 / sum s^2 x 100 %
and E_v likewise (:mod:`gsom_env.recon.fit_quality` adds variance-normalised errors, bound flags
and sensitivities).

Search (:mod:`gsom_env.recon.search`), per vehicle:

- ``islands`` (8) independent populations of ``population`` (30) genes in [0, 1]^5 (the law's five
  calibrated parameters), each with its
  strategy (``method="de"``: ``strategies`` cycled over the islands, default three DE/best/1/bin
  islands to one DE/rand/1/bin, crossover 0.9, F dithered in [0.5, 1); ``method="ga"``: the
  paper's real-coded GA on every island);
- genes map to parameters (``gene_maps``; OVM) log-uniformly for tau and T (their effect scales
  with 1/tau, 1/T), as g^2 for beta (fits sit near 0), linearly for s0, and piecewise linearly for
  V_f with 60 % of the gene range between the median and 1.05 x the maximum measured follower
  speed (a cruising follower pins V_f to ~0.1 m/s there); IDM: v0 piecewise linearly as V_f,
  T, a and b log-uniformly (their effects scale with ratios: v T, sqrt(a b)), s0 linearly. Half of every fresh population has each gene on a bound
  with probability 0.3 (fits often sit on faces of the box: tau = 20 s, beta = 0, T = 0.05 s);
- an island converges when its population agrees or stalls, then polishes its best with CMA-ES;
  a converged island worse than the vehicle's best restarts afresh; the vehicle stops when
  ``min_agree`` (3) islands agree on the best J within ``agree_rtol`` (1e-4) (``converged``), or
  when every island has spent ``generations`` (500);
- second stage (``adaptive``): every vehicle screens (one island of 20, at most 40 generations)
  each face of the box with one parameter on a bound and the outer segments of the V_f gene map,
  and searches in full (4 islands of 20, at most 200 generations, 2 must agree) those whose screen
  comes within 1.5 x its best J, or 3 x for a hard vehicle (an island restarted, not converged, or
  2 parameters of its best within 1 % of a bound) (docs/data.md, "The search").

Each vehicle has its own random stream, ``SeedSequence(entropy=(seed, hash(vehicle_id)))`` (a
stable hash of ``str(vehicle_id)``), and every per-pair sum is taken in sample order, so a
vehicle's result is bit-identical alone, in any batch and in any order. All vehicles are one
compiled call (numba, parallel over vehicles when threads are available).

Why: one DE/best/1 population (the previous default) converges into whichever basin it finds
first; on real ACC data that was a worse local optimum for about 1 vehicle in 12, up to 4.6x
the best J. The islands, the gene maps and the restarts find the best basin far more often; what
remains, measured by ``scripts/calibration_reliability.py`` against many larger searches and
scipy, is a few vehicles whose best basin is a needle no method finds reliably.

Bounds (OVM: DESIGN 2.2; both laws' boxes are ``gsom_env.micro.laws.LAWS[law].bounds``):

| parameter | bounds (DESIGN 2.2) | used here |
|---|---|---|
| tau_s | [0, 20] | [max(0, dt), 20]: tau < dt makes the explicit relaxation overshoot |
| beta_per_s | [0, 5] | [0, 5] |
| s0_m | [1, 20] | [1, 20] |
| time_gap_s | [0, 5] | [0.05, 5]: T = 0 is a step V_opt with an infinite slope |
| v_free_mps | [0, 50] | [0, 50] |

IDM (``law="idm"``; drivers-table columns ``v_free_mps``, ``T_s``, ``s0_m``, ``a_mps2``,
``b_mps2``, ``delta``): v0 in [1, 50] m/s, T in [0.1, 5] s, s0 in [0.5, 20] m, a in [0.1, 5]
m/s^2, b in [0.1, 9] m/s^2 (from gentle to emergency braking), delta fixed at 4 (not
calibrated: it trades off against v0 and a, and every IDM parameter set the project uses has 4).
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from ..errors import GsomError
from ..micro.follow import follow_leader
from ..micro.laws import LAWS, Law, law_by_name
from ..validate import integer, number
from .evolution import GA, STRATEGIES
from .law_cost import population_costs
from .pairing import PairSet
from .search import (
    KNOT_GENES,
    LINEAR,
    LOG,
    PWL,
    SQUARE,
    PairArrays,
    SearchOutputs,
    SearchSpec,
    VehicleBoxes,
    island_search,
    vehicle_seeds,
)

__all__ = [
    "BOUNDS",
    "PARAM_NAMES",
    "DEFAULT_GENE_MAPS",
    "LawLayout",
    "CalibrationConfig",
    "CalibrationResult",
    "calibrate_pairs",
    "law_layout",
    "errors_pct",
    "cost_law_args",
    "objectives",
    "pair_alpha",
    "param_bounds",
    "rollout",
    "row_sum",
]

GENE_KINDS = {"linear": LINEAR, "log": LOG, "square": SQUARE, "pwl": PWL}

PARAM_NAMES = LAWS["ovm"].fields  # OVM: tau_s, beta_per_s, s0_m, time_gap_s, v_free_mps
BOUNDS = dict(LAWS["ovm"].bounds)
DEFAULT_GENE_MAPS = {
    "ovm": ("log", "square", "linear", "log", "pwl"),  # tau, beta, s0, T, V_f
    "idm": ("pwl", "log", "linear", "log", "log"),  # v0, T, s0, a, b
}
MIN_TIME_GAP_S = 0.05
MIN_MEAN_SPEED_MPS = 0.1
ATOL_REL = 1e-12
_CHUNK = 32  # vehicles per compiled call (progress bar granularity; results do not depend on it)


@dataclass(frozen=True)
class LawLayout:
    """How a law's parameters are calibrated: its calibrated ``fields`` (those whose box is not a
    single value, in the law's order), their ``index`` in the law's field order, the ``base`` full
    field vector (a field that is not calibrated keeps its box's value: IDM's delta = 4) and the
    drivers-table ``columns`` of every field of the law."""

    law: Law
    fields: tuple[str, ...]
    index: np.ndarray
    base: np.ndarray

    @property
    def columns(self) -> tuple[str, ...]:
        """The drivers-table column of each calibrated field (``T_s`` for ``time_gap_s``)."""
        return tuple(self.law.table_columns[f] for f in self.fields)

    @property
    def all_columns(self) -> tuple[str, ...]:
        """The drivers-table column of every field of the law (calibrated or fixed)."""
        return tuple(self.law.table_columns[f] for f in self.law.fields)

    def full(self, params: np.ndarray) -> np.ndarray:
        """(M, F) full field vectors (law order) of calibrated parameter rows ``params`` (M, D)."""
        params = np.atleast_2d(np.asarray(params, dtype=np.float64))
        out = np.repeat(self.base[None, :], params.shape[0], axis=0)
        out[:, self.index] = params
        return out


@functools.cache
def law_layout(law: str = "ovm") -> LawLayout:
    """The :class:`LawLayout` of the law named ``law`` (``"ovm"``, ``"idm"``)."""
    spec = law_by_name(law)
    free = tuple(f for f in spec.fields if spec.bounds[f][1] > spec.bounds[f][0])
    base = np.array([spec.bounds[f][0] for f in spec.fields], dtype=np.float64)
    index = np.array([spec.fields.index(f) for f in free], dtype=np.int64)
    base.setflags(write=False)
    index.setflags(write=False)
    return LawLayout(spec, free, index, base)


def param_bounds(dt_s: float, law: str = "ovm") -> np.ndarray:
    """(D, 2) lower/upper bounds actually searched for sampling interval ``dt_s``: the law's box
    (OVM: tau >= dt and T >= 0.05 s, module doc)."""
    lay = law_layout(law)
    b = np.array([lay.law.bounds[n] for n in lay.fields], dtype=np.float64)
    if law == "ovm":
        b[0, 0] = max(b[0, 0], dt_s)
        b[3, 0] = max(b[3, 0], MIN_TIME_GAP_S)
    return b


@dataclass
class CalibrationConfig:
    """Search settings (module doc). Defaults: OVM, 8 islands of population 30, at most 500
    generations each (the paper's GA: 500 generations of 50), three DE/best/1/bin islands to one
    DE/rand/1/bin, stop when 3 islands agree within 1e-4 (relative) on the best J. ``gene_maps``
    None means the law's (:data:`DEFAULT_GENE_MAPS`)."""

    law: str = "ovm"
    method: str = "de"
    generations: int = 500
    population: int = 30
    islands: int = 8
    strategies: tuple[str, ...] = ("best1bin", "best1bin", "best1bin", "rand1bin")
    de_mutation: tuple[float, float] = (0.5, 1.0)
    de_crossover: float = 0.9
    tournament: int = 3
    crossover_prob: float = 0.9
    eta_crossover: float = 15.0
    eta_mutation: float = 20.0
    mutation_prob: float = 0.2
    tol: float = 1e-10
    stall_generations: int = 60
    stall_rtol: float = 1e-10
    agree_rtol: float = 1e-4
    min_agree: int = 3
    oversample: int = 1
    gene_maps: tuple[str, ...] | None = None
    seed: int = 0
    adaptive: bool = True
    corner_params: int = 2
    hard_restarts: int = 1
    face_pins: int = 1
    pwl_segments: bool = True
    stage2_islands: int = 0
    face_islands: int = 4
    face_population: int = 20
    face_generations: int = 200
    face_min_agree: int = 2
    face_screen_islands: int = 1
    face_screen_generations: int = 40
    face_screen_ratio: float = 1.5
    hard_screen_ratio: float = 3.0
    stage2_strategies: tuple[str, ...] = ("rand1bin", "best1bin")

    def __post_init__(self):
        if self.gene_maps is None and self.law in DEFAULT_GENE_MAPS:
            self.gene_maps = DEFAULT_GENE_MAPS[self.law]

    def validate(self) -> CalibrationConfig:
        """Raise :class:`~gsom_env.errors.GsomError` naming the setting that is out of range."""
        if self.law not in LAWS:
            raise GsomError(f"unknown car-following law {self.law!r} to calibrate; use one of {', '.join(LAWS)}")
        if self.method not in ("de", "ga"):
            raise GsomError(f"unknown calibration method {self.method!r}; use 'de' or 'ga'")
        integer(self.generations, "calibration generations", lo=1, hi=1_000_000)
        integer(self.population, "calibration population", lo=4, hi=100_000)
        if self.population % 2:
            raise GsomError(f"calibration population must be an even number >= 4, got {self.population}")
        integer(self.islands, "calibration islands", lo=1, hi=1000)
        integer(self.min_agree, "calibration min_agree", lo=1, hi=1000)
        integer(self.seed, "calibration seed", lo=0, hi=2**63 - 1)
        integer(self.tournament, "calibration tournament", lo=1, hi=self.population)
        integer(self.stall_generations, "calibration stall_generations", lo=1)
        integer(self.oversample, "calibration oversample", lo=1, hi=1000)
        if not isinstance(self.adaptive, (bool, np.bool_)):
            raise GsomError(f"calibration adaptive must be true or false, got {self.adaptive!r}")
        integer(self.corner_params, "calibration corner_params", lo=0, hi=5)
        integer(self.hard_restarts, "calibration hard_restarts", lo=1, hi=1_000_000)
        integer(self.stage2_islands, "calibration stage2_islands", lo=0, hi=1000)
        integer(self.face_pins, "calibration face_pins", lo=0, hi=2)
        integer(self.face_islands, "calibration face_islands", lo=1, hi=1000)
        integer(self.face_population, "calibration face_population", lo=4, hi=100_000)
        if self.face_population % 2:
            raise GsomError(f"calibration face_population must be an even number >= 4, got {self.face_population}")
        integer(self.face_generations, "calibration face_generations", lo=1, hi=1_000_000)
        integer(self.face_min_agree, "calibration face_min_agree", lo=1, hi=1000)
        integer(self.face_screen_islands, "calibration face_screen_islands", lo=1, hi=1000)
        integer(self.face_screen_generations, "calibration face_screen_generations", lo=1, hi=1_000_000)
        number(self.face_screen_ratio, "calibration face_screen_ratio", lo=1, hi=1e12)
        number(self.hard_screen_ratio, "calibration hard_screen_ratio", lo=1, hi=1e12)
        bad2 = [x for x in self.stage2_strategies if x not in STRATEGIES or x == "ga"]
        if bad2 or not self.stage2_strategies:
            raise GsomError(
                f"calibration stage2_strategies {list(self.stage2_strategies)}: each must be one of "
                f"{[x for x in STRATEGIES if x != 'ga']}"
            )
        lay = law_layout(self.law)
        maps = tuple(self.gene_maps or ())
        if len(maps) != len(lay.fields) or any(k not in GENE_KINDS for k in maps):
            raise GsomError(
                f"calibration gene_maps {list(maps)}: give {len(lay.fields)} of {list(GENE_KINDS)} "
                f"({', '.join(lay.fields)})"
            )
        bounds = param_bounds(0.1, self.law)
        for name, k, (lo_d, _) in zip(lay.fields, maps, bounds):
            if k == "log" and lo_d <= 0:
                raise GsomError(
                    f"calibration gene_maps: 'log' needs a lower bound > 0, and {name} starts at {lo_d}; "
                    "use 'linear', 'square' or 'pwl' for it"
                )
        bad = [s for s in self.strategies if s not in STRATEGIES or s == "ga"]
        if self.method == "de" and (bad or not self.strategies):
            raise GsomError(
                f"calibration strategies {list(self.strategies)}: each must be one of "
                f"{[s for s in STRATEGIES if s != 'ga']}"
            )
        lo, hi = self.de_mutation
        number(lo, "calibration de_mutation[0]", lo=0, hi=2)
        number(hi, "calibration de_mutation[1]", lo=lo, hi=2)
        ranges = (
            ("de_crossover", self.de_crossover, 0, 1),
            ("crossover_prob", self.crossover_prob, 0, 1),
            ("mutation_prob", self.mutation_prob, 0, 1),
            ("eta_crossover", self.eta_crossover, 0, 1e6),
            ("eta_mutation", self.eta_mutation, 0, 1e6),
            ("tol", self.tol, 0, 1),
            ("stall_rtol", self.stall_rtol, 0, 1),
            ("agree_rtol", self.agree_rtol, 0, 1),
        )
        for name, v, a, b in ranges:
            number(v, f"calibration {name}", lo=a, hi=b)
        return self

    def search_spec(self) -> SearchSpec:
        """The compiled search's settings (:class:`~gsom_env.recon.search.SearchSpec`)."""
        f_lo, f_hi = (float(v) for v in self.de_mutation)
        lay = law_layout(self.law)
        return SearchSpec(
            lay.law.code,
            np.ascontiguousarray(lay.index),
            np.ascontiguousarray(lay.base),
            self.gene_kinds(),
            self.island_strategies(),
            int(self.oversample),
            int(self.population),
            int(self.generations),
            f_lo,
            f_hi,
            float(self.de_crossover),
            int(self.tournament),
            float(self.crossover_prob),
            float(self.eta_crossover),
            float(self.eta_mutation),
            float(self.mutation_prob),
            float(self.tol),
            float(self.stall_rtol),
            int(self.stall_generations),
            float(self.agree_rtol),
            min(int(self.min_agree), int(self.islands)),
            *self.stage2(),
        )

    def stage2(self):
        """The second stage's searches (module doc), each a sub-box [lo, hi] of gene space:
        ``stage2_islands`` free islands on the whole box; every face with ``face_pins`` (1)
        parameters on a bound (10 faces); for each piecewise-linear gene map the outer segments
        (V_f below the median measured speed, above 1.05 x the maximum: genes [0, 0.2], [0.8, 1]),
        which the whole-box islands cover with few genes."""
        import itertools

        D = len(law_layout(self.law).fields)
        lo_rows: list[np.ndarray] = []
        hi_rows: list[np.ndarray] = []
        sizes = []
        one = (
            int(self.face_islands),
            int(self.face_population),
            min(int(self.face_generations), int(self.generations)),
            min(int(self.face_min_agree), int(self.face_islands)),
        )
        if self.stage2_islands > 0:
            lo_rows.append(np.zeros(D))
            hi_rows.append(np.ones(D))
            sizes.append((self.stage2_islands, self.population, self.generations, min(2, self.stage2_islands)))
        for k in range(1, int(self.face_pins) + 1):
            for dims in itertools.combinations(range(D), k):
                for sides in itertools.product((0.0, 1.0), repeat=k):
                    a, b = np.zeros(D), np.ones(D)
                    a[list(dims)] = sides
                    b[list(dims)] = sides
                    lo_rows.append(a)
                    hi_rows.append(b)
                    sizes.append(one)
        if self.pwl_segments:
            for d, kind in enumerate(self.gene_maps or ()):
                if kind == "pwl":
                    for a_d, b_d in ((KNOT_GENES[0], KNOT_GENES[1]), (KNOT_GENES[2], KNOT_GENES[3])):
                        a, b = np.zeros(D), np.ones(D)
                        a[d], b[d] = a_d, b_d
                        lo_rows.append(a)
                        hi_rows.append(b)
                        sizes.append(one)
        F = len(lo_rows)
        sub_lo = np.array(lo_rows, dtype=np.float64).reshape(F, D)
        sub_hi = np.array(hi_rows, dtype=np.float64).reshape(F, D)
        isl = np.array([z[0] for z in sizes], dtype=np.int64)
        cyc = [STRATEGIES[x] for x in self.stage2_strategies]
        width = max(1, int(isl.max(initial=1)))
        strat = np.array([[cyc[r % len(cyc)] for r in range(width)] for _ in range(F)], dtype=np.int64).reshape(
            F, width
        )
        as_int = lambda j: np.array([z[j] for z in sizes], dtype=np.int64)  # noqa: E731
        return (
            bool(self.adaptive),
            int(self.corner_params),
            int(self.hard_restarts),
            sub_lo,
            sub_hi,
            strat,
            isl,
            as_int(1),
            as_int(2),
            as_int(3),
            int(self.face_screen_islands),
            int(self.face_screen_generations),  # the kernel caps it at each sub-box's generations
            float(self.face_screen_ratio),
            float(self.hard_screen_ratio),
        )

    def gene_kinds(self) -> np.ndarray:
        return np.array([GENE_KINDS[k] for k in self.gene_maps or ()], dtype=np.int64)

    def island_strategies(self) -> np.ndarray:
        if self.method == "ga":
            return np.full(self.islands, GA, dtype=np.int64)
        cyc = [STRATEGIES[s] for s in self.strategies]
        return np.array([cyc[r % len(cyc)] for r in range(self.islands)], dtype=np.int64)


def row_sum(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Sum of each row's masked values, added in sample order (a cumulative sum), so a pair's sum
    does not depend on how far the batch pads it (numpy's pairwise ``sum`` rounds by length)."""
    cs = np.cumsum(np.where(mask, values, 0.0), axis=1)
    return cs[:, -1] if cs.shape[1] else np.zeros(values.shape[0])


def pair_alpha(pairs: PairSet) -> np.ndarray:
    """alpha = (mean s / max(mean v, 0.1 m/s))^2 per pair (s^2)."""
    mask = pairs.mask
    s_mean = row_sum(pairs.gap_m, mask) / pairs.n
    v_mean = row_sum(pairs.follower_v_mps, mask) / pairs.n
    return (s_mean / np.maximum(v_mean, MIN_MEAN_SPEED_MPS)) ** 2


def j_scale(pairs: PairSet) -> np.ndarray:
    """J of a model that predicts zero gap and speed: sum_j s_j^2 + alpha v_j^2 (m^2), j = 1..n-1.
    The search's absolute tolerance is ``ATOL_REL`` times this (J differences below it are round-off)."""
    mask = pairs.mask.copy()
    mask[:, 0] = False
    return row_sum(pairs.gap_m**2 + pair_alpha(pairs)[:, None] * pairs.follower_v_mps**2, mask)


def gene_knots(pairs: PairSet, lo, span, law: str = "ovm") -> np.ndarray:
    """(M, D, 4) values of each parameter at genes (0, 0.2, 0.8, 1) for piecewise-linear maps:
    the free speed (OVM's V_f, IDM's v0) gets 60 % of its gene range between the median and 1.05 x
    the maximum measured follower speed (a cruising follower fixes it to within ~0.1 m/s, so the
    search needs resolution there); other parameters are linear through the knots."""
    k = lo[:, :, None] + span[:, :, None] * np.array([0.0, 0.2, 0.8, 1.0])[None, None, :]
    fields = law_layout(law).fields
    if "v_free_mps" not in fields:
        return np.ascontiguousarray(k)
    d = fields.index("v_free_mps")
    v = np.where(pairs.mask, pairs.follower_v_mps, np.nan)
    a = np.nanmedian(v, axis=1)
    b = 1.05 * np.nanmax(v, axis=1)
    hi = lo[:, d] + span[:, d]
    ok = (a > lo[:, d]) & (b > a) & (b < hi)
    k[ok, d, 1] = a[ok]
    k[ok, d, 2] = b[ok]
    return np.ascontiguousarray(k)


def _cost_arrays(pairs: PairSet) -> PairArrays:
    """The pair arrays of the objective kernels (a tuple: ``pair_cost(m, params, out, *arrays)``)."""
    return PairArrays(
        np.ascontiguousarray(pairs.follower_x_m[:, 0]),
        np.ascontiguousarray(pairs.follower_v_mps[:, 0]),
        np.ascontiguousarray(pairs.leader_x_m),
        np.ascontiguousarray(pairs.leader_v_mps),
        np.ascontiguousarray(pairs.leader_length_m, dtype=np.float64),
        np.ascontiguousarray(pairs.gap_m),
        np.ascontiguousarray(pairs.follower_v_mps),
        np.ascontiguousarray(pairs.n, dtype=np.int64),
        np.ascontiguousarray(pairs.dt_s, dtype=np.float64),
        pair_alpha(pairs),
    )


def cost_law_args(law: str = "ovm") -> tuple[int, np.ndarray, np.ndarray]:
    """The law arguments ``(law, fields, base)`` that lead the objective kernels' arguments
    (:func:`gsom_env.recon.law_cost.pair_cost`)."""
    lay = law_layout(law)
    return lay.law.code, np.ascontiguousarray(lay.index), np.ascontiguousarray(lay.base)


def objectives(pairs: PairSet, params: np.ndarray, law: str = "ovm") -> np.ndarray:
    """Objective J (m^2) of every pair m for every parameter vector ``params[m, p]`` (shape (M, P, D),
    the law's calibrated parameters, :func:`law_layout`)."""
    D = len(law_layout(law).fields)
    params = np.ascontiguousarray(params, dtype=np.float64)
    if params.ndim != 3 or params.shape[0] != len(pairs) or params.shape[2] != D:
        raise ValueError(f"params must be (num_pairs={len(pairs)}, population, {D}), got {params.shape}")
    out = np.empty(params.shape[:2])
    population_costs(*cost_law_args(law), params, *_cost_arrays(pairs), out)
    return out


def rollout(pairs: PairSet, params: np.ndarray, law: str = "ovm") -> tuple[np.ndarray, np.ndarray]:
    """Simulated follower (position, speed), each (M, K), for one calibrated parameter vector per
    pair (M, D) of ``law``."""
    return follow_leader(
        law_layout(law).full(params),
        pairs.follower_x_m[:, 0],
        pairs.follower_v_mps[:, 0],
        pairs.leader_x_m,
        pairs.leader_v_mps,
        pairs.leader_length_m,
        pairs.n,
        pairs.dt_s,
        law=law,
    )


def errors_pct(pairs: PairSet, params: np.ndarray, law: str = "ovm") -> tuple[np.ndarray, np.ndarray]:
    """E_s and E_v (%) of the rollouts with ``params`` (M, D), over the same samples as J."""
    x, v = rollout(pairs, params, law)
    mask = pairs.mask.copy()
    mask[:, 0] = False  # the initial sample is the measured state, as in J
    s_hat = pairs.leader_x_m - x - pairs.leader_length_m[:, None]
    s = pairs.gap_m
    e_s = row_sum((s_hat - s) ** 2, mask) / np.maximum(row_sum(s**2, mask), 1e-12) * 100
    vv = pairs.follower_v_mps
    e_v = row_sum((v - vv) ** 2, mask) / np.maximum(row_sum(vv**2, mask), 1e-12) * 100
    return e_s, e_v


@dataclass
class CalibrationResult:
    """Best parameters (M, D) of the configuration's law (its calibrated fields,
    :func:`law_layout`), objective and errors per pair, the search's bookkeeping per pair
    (evaluations, vehicle-level generations, island restarts, islands agreeing, ``converged``)
    and the best-objective history (G + 1, M)."""

    pairs: PairSet
    params: np.ndarray
    objective: np.ndarray
    E_s_pct: np.ndarray
    E_v_pct: np.ndarray
    history: np.ndarray
    config: CalibrationConfig
    n_evaluations: np.ndarray
    n_generations: np.ndarray
    n_restarts: np.ndarray
    n_agree: np.ndarray
    n_stage2: np.ndarray

    @property
    def converged(self) -> np.ndarray:
        return self.n_agree >= min(self.config.min_agree, self.config.islands)

    def to_frame(self) -> pd.DataFrame:
        """One row per pair: ids, every field of the law under its drivers-table column (OVM:
        ``tau_s, beta_per_s, s0_m, T_s, v_free_mps``; IDM: ``v_free_mps, T_s, s0_m, a_mps2, b_mps2,
        delta``), the errors and the search's bookkeeping."""
        lay = law_layout(self.config.law)
        full = lay.full(self.params)
        return pd.DataFrame(
            {
                "vehicle_id": self.pairs.follower_id,
                "leader_id": self.pairs.leader_id,
                "vehicle_type": self.pairs.vehicle_type,
                **{c: full[:, i] for i, c in enumerate(lay.all_columns)},
                "E_s_pct": self.E_s_pct,
                "E_v_pct": self.E_v_pct,
                "objective": self.objective,
                "n_samples": self.pairs.n,
                "duration_s": (self.pairs.n - 1) * self.pairs.dt_s,
                "dt_s": self.pairs.dt_s,
                "converged": self.converged,
                "islands_agreeing": self.n_agree,
                "restarts": self.n_restarts,
                "generations_run": self.n_generations,
                "evaluations": self.n_evaluations,
                "stage2_searches": self.n_stage2,
            }
        )


def calibrate_pairs(
    pairs: PairSet, cfg: CalibrationConfig | None = None, *, progress: bool = True
) -> CalibrationResult:
    """Run the search on every pair; return the best parameters per pair."""
    cfg = (cfg or CalibrationConfig()).validate()
    if len(pairs) == 0:
        raise GsomError("no car-following pairs to calibrate")
    M, G = len(pairs), int(cfg.generations)
    D = len(law_layout(cfg.law).fields)
    bounds = np.stack([param_bounds(dt, cfg.law) for dt in pairs.dt_s])  # (M, D, 2)
    lo = np.ascontiguousarray(bounds[:, :, 0])
    span = np.ascontiguousarray(bounds[:, :, 1] - bounds[:, :, 0])
    seeds = vehicle_seeds(list(pairs.follower_id), cfg.seed)
    best_params = np.empty((M, D))
    best_obj = np.empty(M)
    history = np.empty((G + 1, M))
    counts = [np.zeros(M, dtype=np.int64) for _ in range(5)]
    arrays = _cost_arrays(pairs)
    atols = ATOL_REL * j_scale(pairs)
    knots = gene_knots(pairs, lo, span, cfg.law)
    spec = cfg.search_spec()
    from tqdm.auto import tqdm

    bar = tqdm(
        total=M,
        desc=f"{cfg.law.upper()} calibration ({cfg.method}, {cfg.islands} islands)",
        disable=not progress,
        leave=False,
        unit="veh",
    )
    for a in range(0, M, _CHUNK):
        b = min(M, a + _CHUNK)
        sl = slice(a, b)
        pa = PairArrays(*(np.ascontiguousarray(x[sl]) for x in arrays))
        box = VehicleBoxes(lo[sl], span[sl], knots[sl], seeds[sl], atols[sl])
        out = SearchOutputs.empty(b - a, D, G)
        island_search(spec, box, pa, out)
        best_params[sl], best_obj[sl], history[:, sl] = out.best_params, out.best_obj, out.history
        for c, o in zip(counts, out[3:]):
            c[sl] = o
        bar.update(b - a)
    bar.close()
    e_s, e_v = errors_pct(pairs, best_params, cfg.law)
    return CalibrationResult(pairs, best_params, best_obj, e_s, e_v, history, cfg, *counts)


def config_dict(cfg: CalibrationConfig) -> dict:
    return asdict(cfg)
