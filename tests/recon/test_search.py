"""The compiled search operators against slow references and known optima."""

import numpy as np

from gsom_env.recon.cmaes import cma_init, cma_sample, cma_step_size, cma_update
from gsom_env.recon.evolution import (
    BEST1BIN,
    RAND1BIN,
    de_trials,
    ga_children,
    latin_hypercube,
    normal,
    survive,
    uniform,
)


def _stream(seed=1):
    return np.array([seed], dtype=np.uint64)


def test_stream_is_reproducible_and_uniform():
    a, b = _stream(7), _stream(7)
    xa = np.array([uniform(a) for _ in range(20000)])
    xb = np.array([uniform(b) for _ in range(20000)])
    np.testing.assert_array_equal(xa, xb)
    assert xa.min() >= 0 and xa.max() < 1 and abs(xa.mean() - 0.5) < 0.01
    z = np.array([normal(a) for _ in range(20000)])
    assert abs(z.mean()) < 0.03 and abs(z.std() - 1) < 0.03


def test_latin_hypercube_has_one_sample_per_stratum():
    g = np.empty((40, 5))
    latin_hypercube(_stream(3), g)
    for d in range(5):
        assert sorted(np.floor(g[:, d] * 40).astype(int)) == list(range(40))


def test_de_trials_stay_in_the_box_and_change_at_least_one_gene():
    rng = np.random.default_rng(0)
    genes = rng.random((30, 5))
    obj = rng.random(30)
    for strategy in (BEST1BIN, RAND1BIN):
        trial = np.empty_like(genes)
        de_trials(_stream(5), genes, obj, strategy, 0.5, 1.0, 0.9, trial)
        assert trial.min() >= 0 and trial.max() <= 1
        assert np.all((trial != genes).any(axis=1))


def test_survival_keeps_the_best_half_parents_first():
    rng = np.random.default_rng(1)
    genes, child = rng.random((10, 5)), rng.random((10, 5))
    obj, child_obj = rng.integers(0, 5, 10).astype(float), rng.integers(0, 5, 10).astype(float)
    ref_order = np.argsort(np.concatenate([obj, child_obj]), kind="stable")[:10]
    ref = np.concatenate([genes, child])[ref_order]
    survive(genes, obj, child, child_obj)
    np.testing.assert_array_equal(genes, ref)
    assert np.all(np.diff(obj) >= 0)


def test_ga_children_stay_in_the_box():
    rng = np.random.default_rng(2)
    genes, obj, child = rng.random((20, 5)), rng.random(20), np.empty((20, 5))
    ga_children(_stream(9), genes, obj, 3, 0.9, 15.0, 20.0, 0.2, child)
    assert child.min() >= 0 and child.max() <= 1 and not np.array_equal(child, genes)


def _run_cma(f, start, iters=600, lam=20, seed=4):
    st = _stream(seed)
    D = start.size
    pop = np.clip(start + 0.05 * np.random.default_rng(seed).standard_normal((lam, D)), 0, 1)
    mean, C, B = np.empty(D), np.empty((D, D)), np.empty((D, D))
    dvec, pc, ps, scal = np.empty(D), np.empty(D), np.empty(D), np.empty(2)
    cma_init(pop, start, mean, C, B, dvec, pc, ps, scal)
    x, y = np.empty((lam, D)), np.empty((lam, D))
    best = np.inf
    for _ in range(iters):
        cma_sample(st, mean, B, dvec, scal, x, y)
        j = np.array([f(xi) for xi in x])
        best = min(best, j.min())
        cma_update(j, x, y, mean, C, B, dvec, pc, ps, scal)
        if cma_step_size(dvec, scal) < 1e-12:
            break
    return mean, best


def test_cma_follows_a_narrow_rotated_valley_to_its_bottom():
    rot = np.linalg.qr(np.random.default_rng(0).standard_normal((5, 5)))[0]
    c = np.array([0.3, 0.7, 0.5, 0.4, 0.6])
    scales = np.array([1.0, 10.0, 100.0, 1e3, 1e4])  # condition number 1e8

    def f(x):
        z = rot @ (x - c)
        return float(np.sum(scales * z * z))

    mean, best = _run_cma(f, np.full(5, 0.5))
    assert best < 1e-10
    np.testing.assert_allclose(mean, c, atol=1e-5)


def test_cma_reaches_an_optimum_on_the_bound():
    c = np.array([0.3, 1.4, 0.5, -0.2, 0.6])  # outside the box in two dimensions

    def f(x):
        return float(np.sum((x - c) ** 2))

    mean, best = _run_cma(f, np.full(5, 0.5))
    np.testing.assert_allclose(mean, np.clip(c, 0, 1), atol=1e-6)
    assert abs(best - np.sum((np.clip(c, 0, 1) - c) ** 2)) < 1e-9
