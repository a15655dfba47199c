"""Statistics over a pre-registered scenario set: win rates with Wilson intervals and paired
differences of errors with t and bootstrap intervals.

For two models A and B scored on the same n scenarios (errors e_A,s and e_B,s, lower is better):

- **win rate** of A over B: (wins + ties / 2) / n, wins = #{s: e_A,s < e_B,s}; its 95 % interval
  is Wilson's score interval (:func:`wilson_interval`), which stays inside [0, 1] and is not
  degenerate at 0 or n wins (the normal approximation is):

      centre = (p + z^2 / 2n) / (1 + z^2 / n),
      half   = z sqrt(p (1 - p) / n + z^2 / 4n^2) / (1 + z^2 / n),    z = 1.96;

- **paired difference** d_s = e_A,s - e_B,s (negative: A better): its mean with the Student t
  interval mean +- t_{0.975, n-1} sd / sqrt(n) (the protocol's interval, ``agents.protocol``) and
  a percentile bootstrap interval over scenarios (``n_boot`` resamples, seeded), and the median.

Scenarios where either error is not finite are left out of the pair and counted (``missing``).
"""

from __future__ import annotations

import itertools

import numpy as np

__all__ = ["Z95", "pairwise_table", "paired_difference", "wilson_interval", "win_rate"]

Z95 = 1.959963984540054


def wilson_interval(successes: float, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a proportion ``successes / n`` (NaNs for n = 0).

    >>> [round(x, 4) for x in wilson_interval(8, 10)]
    [0.4902, 0.9433]
    """
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact ends (rounding would miss them)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return float(min(lo, p)), float(max(hi, p))


def _pair(a, b) -> tuple[np.ndarray, np.ndarray, int]:
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired errors differ in length ({a.size} vs {b.size})")
    ok = np.isfinite(a) & np.isfinite(b)
    return a[ok], b[ok], int((~ok).sum())


def win_rate(errors_a, errors_b) -> dict:
    """How often A's error is below B's over paired scenarios (ties count half), with Wilson's 95 % interval."""
    a, b, missing = _pair(errors_a, errors_b)
    wins, losses = int(np.sum(a < b)), int(np.sum(a > b))
    ties = int(a.size - wins - losses)
    n = int(a.size)
    score = wins + 0.5 * ties
    return {
        "rate": score / n if n else float("nan"),
        "ci95": list(wilson_interval(score, n)),
        "wins": wins,
        "losses": losses,
        "ties": ties,
        "n": n,
        "missing": missing,
    }


def paired_difference(errors_a, errors_b, *, n_boot: int = 10_000, seed: int = 0) -> dict:
    """Mean of e_A - e_B over paired scenarios with its t and bootstrap 95 % intervals, and the median."""
    from scipy.stats import t as student_t

    a, b, missing = _pair(errors_a, errors_b)
    d = a - b
    n = int(d.size)
    if n == 0:
        nan = float("nan")
        return {
            "mean": nan,
            "ci95": [nan, nan],
            "bootstrap_ci95": [nan, nan],
            "median": nan,
            "n": 0,
            "missing": missing,
        }
    mean = float(d.mean())
    half = float(student_t.ppf(0.975, n - 1) * d.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
    rng = np.random.default_rng(seed)
    boot = d[rng.integers(0, n, size=(n_boot, n))].mean(axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return {
        "mean": mean,
        "ci95": [mean - half, mean + half],
        "bootstrap_ci95": [float(lo), float(hi)],
        "median": float(np.median(d)),
        "n": n,
        "missing": missing,
    }


def pairwise_table(errors: dict[str, list[float]], *, seed: int = 0) -> dict[str, dict]:
    """``{"A_vs_B": {"win_rate": ..., "paired_difference": ...}}`` for every pair of models in
    ``errors`` (model -> errors over the same scenarios, in the same order)."""
    out = {}
    for a, b in itertools.combinations(errors, 2):
        out[f"{a}_vs_{b}"] = {
            "model": a,
            "other": b,
            "win_rate": win_rate(errors[a], errors[b]),
            "paired_difference_pct": paired_difference(errors[a], errors[b], seed=seed),
        }
    return out
