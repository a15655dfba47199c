import numpy as np
import pytest
from scipy.stats import t as student_t

from gsom_env.experiments.stats import paired_difference, pairwise_table, wilson_interval, win_rate


def test_wilson_interval_on_known_counts():
    assert wilson_interval(8, 10) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)  # not degenerate at 0 wins
    assert wilson_interval(10, 10)[1] == 1.0 and wilson_interval(10, 10)[0] == pytest.approx(0.7225, abs=1e-4)
    assert wilson_interval(11, 22) == pytest.approx((0.3072, 0.6928), abs=1e-4)
    assert all(np.isnan(wilson_interval(0, 0)))
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_win_rate_counts_ties_half_and_leaves_out_missing_scenarios():
    a = [1.0, 2.0, 3.0, 4.0, np.nan]
    b = [2.0, 1.0, 3.0, 5.0, 1.0]
    w = win_rate(a, b)
    assert (w["wins"], w["losses"], w["ties"], w["n"], w["missing"]) == (2, 1, 1, 4, 1)
    assert w["rate"] == pytest.approx(2.5 / 4)
    assert w["ci95"] == pytest.approx(list(wilson_interval(2.5, 4)))


def test_paired_difference_is_the_t_interval_of_the_differences():
    a, b = np.array([3.0, 5.0, 4.0, 6.0]), np.array([2.0, 2.0, 3.0, 3.0])
    d = a - b
    out = paired_difference(a, b, n_boot=2000, seed=1)
    half = student_t.ppf(0.975, 3) * d.std(ddof=1) / 2.0
    assert out["mean"] == pytest.approx(2.0) and out["median"] == pytest.approx(2.0)
    assert out["ci95"] == pytest.approx([2.0 - half, 2.0 + half])
    lo, hi = out["bootstrap_ci95"]
    assert 1.0 <= lo <= 2.0 <= hi <= 3.0
    assert paired_difference(a, b, n_boot=2000, seed=1) == out  # seeded


def test_pairwise_table_has_every_pair_once():
    t = pairwise_table({"x": [1.0, 2.0], "y": [2.0, 3.0], "z": [0.5, 5.0]})
    assert set(t) == {"x_vs_y", "x_vs_z", "y_vs_z"}
    assert t["x_vs_y"]["win_rate"]["wins"] == 2 and t["x_vs_y"]["paired_difference_pct"]["mean"] == -1.0
