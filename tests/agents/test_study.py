"""The heterogeneity study (agents.study, `gsom-env study`): definitions, grid, populations, batching.

Ray-backed runs are in tests/test_ray.py; here everything runs on the local backend."""

import json

import numpy as np
import pandas as pd
import pytest
from scipy.stats import t as student_t

from agents.protocol import DEV_SEEDS
from agents.study import (
    METRICS,
    Job,
    _reset,
    base_distribution,
    interval,
    linear_stability,
    make_population,
    make_spec,
    materialise,
    paired_differences,
    paired_interval,
    plan_jobs,
    run_job,
    run_study,
    scale_table,
    select_population,
    split_job,
    spread_ranges,
    target_status,
    wave_growth,
)
from agents.study_report import FIGURE_CAPS, figure_plan, markdown
from gsom_env.cli import main
from gsom_env.envs.config import make_env_config
from gsom_env.envs.core import RingCore
from gsom_env.errors import GsomError
from gsom_env.micro.ovm import OVMParams, ring_equilibrium, string_stability_margin
from gsom_env.micro.population import DriverDistribution

SHORT = {"control_steps": 300, "warmup_s": 20.0}  # 30 s of control after a 20 s warm-up: a few cell rows


def drivers_table(n_hv=12, n_av=6, seed=0):
    """A small calibrated-looking table: HV rows (OVM humans), AV rows (ACC-like: longer T, stronger beta)."""
    r = np.random.default_rng(seed)
    hv = pd.DataFrame(
        {
            "vehicle_id": np.arange(n_hv),
            "vehicle_type": "HV",
            "tau_s": r.uniform(0.8, 1.6, n_hv),
            "beta_per_s": r.uniform(0.6, 1.0, n_hv),
            "s0_m": r.uniform(3, 7, n_hv),
            "T_s": r.uniform(0.5, 1.0, n_hv),
            "v_free_mps": r.uniform(15, 25, n_hv),
            "status": "ok",
        }
    )
    av = pd.DataFrame(
        {
            "vehicle_id": np.arange(n_hv, n_hv + n_av),
            "vehicle_type": "AV",
            "tau_s": r.uniform(0.9, 1.1, n_av),
            "beta_per_s": r.uniform(1.2, 1.5, n_av),
            "s0_m": r.uniform(3, 4, n_av),
            "T_s": r.uniform(1.4, 1.8, n_av),
            "v_free_mps": r.uniform(20, 24, n_av),
            "status": "ok",
        }
    )
    bad = pd.DataFrame(
        {
            "vehicle_id": [99],
            "vehicle_type": ["HV"],
            "tau_s": [np.nan],
            "beta_per_s": [np.nan],
            "s0_m": [np.nan],
            "T_s": [np.nan],
            "v_free_mps": [np.nan],
            "status": ["no_leader"],
        }
    )
    return pd.concat([hv, av, bad], ignore_index=True)


# ------------------------------------------------------------------------------ pure definitions
def test_spread_scales_every_range_about_its_centre():
    base = DriverDistribution()
    assert spread_ranges(base, 1.0)["tau_s"] == pytest.approx(list(base.tau_s))
    zero = spread_ranges(base, 0.0)
    for k in ("tau_s", "beta_per_s", "s0_m", "time_gap_s", "v_free_mps", "accel_noise_mps2"):
        lo, hi = getattr(base, k)
        assert zero[k] == pytest.approx([(lo + hi) / 2] * 2)
    two = spread_ranges(base, 2.0)
    assert two["v_free_mps"] == pytest.approx([10.0, 30.0]) and two["s0_m"] == pytest.approx([1.0, 9.0])
    assert two["accel_noise_mps2"] == pytest.approx([0.0, 0.425])  # the noise range stops at 0
    with pytest.raises(GsomError, match="tau_s .* largest valid spread here is below 3"):
        spread_ranges(base, 3.0)
    # a task with identical humans: centred on them, the default relative widths, its own noise
    sug = base_distribution(make_env_config({}, "sugiyama22"))
    assert np.mean(sug.tau_s) == pytest.approx(1.0) and np.mean(sug.v_free_mps) == pytest.approx(15.0)
    assert sug.accel_noise_mps2 == (0.0, 0.0)


def test_tables_select_by_role_and_scale_about_the_median():
    d = drivers_table()
    hv, av = select_population(d, "HV"), select_population(d, "AV")
    assert len(hv) == 12 and set(hv["vehicle_type"]) == {"HV"} and hv["tau_s"].notna().all()
    assert len(av) == 6 and set(av["vehicle_type"]) == {"AV"}
    untyped = d.drop(columns=["vehicle_type"])
    assert len(select_population(untyped, "AV")) == 18 and len(select_population(untyped, "HV")) == 18
    only_av = d[d["vehicle_type"] == "AV"]
    assert len(select_population(only_av, "AV")) == 6 and len(select_population(only_av, "HV")) == 0
    flat = scale_table(hv, 0.0)
    assert np.allclose(flat["T_s"], np.median(hv["T_s"])) and np.allclose(scale_table(hv, 1.0)["s0_m"], hv["s0_m"])
    half = scale_table(hv, 0.5)
    assert np.allclose(half["tau_s"] - np.median(hv["tau_s"]), 0.5 * (hv["tau_s"] - np.median(hv["tau_s"])))
    with pytest.raises(GsomError, match="outside the model's domain"):
        scale_table(hv, 20.0)


def test_measured_wave_growth_sign_and_rate():
    t = np.arange(20)[:, None] * 5.0
    cells = np.sin(np.arange(12) * 0.7)[None, :]
    assert wave_growth(10 + np.exp(-0.03 * t) * cells, 5.0) == pytest.approx(-0.03)
    assert wave_growth(10 + np.exp(0.01 * t) * cells, 5.0) == pytest.approx(0.01)
    assert wave_growth(np.full((20, 12), 7.0), 5.0) == pytest.approx(0.0)  # uniform flow: the floor, no growth
    h = 10 + np.exp(0.01 * t) * cells
    h[:, 6:] = np.nan  # empty cells are skipped
    assert wave_growth(h, 5.0) == pytest.approx(0.01)
    assert wave_growth(h[:1], 5.0) is None


def test_linear_stability_matches_the_string_stability_criterion():
    n = 24
    hv = OVMParams.of(tau_s=1.7, beta_per_s=0.9, s0_m=15, time_gap_s=0.5, v_free_mps=40, length_m=np.full(n, 5.0))
    growth, unstable = linear_stability(hv, 600.0, np.ones(n, bool))
    assert unstable == 1.0 and growth > 0  # Appendix C HV at s* = 20 m: margin 0.806 1/s
    f_s, f_v, f_dv = (1 / 0.5) / 1.7, 1 / 1.7, 0.9
    assert growth == pytest.approx(n * (2 * f_s - f_v**2 - 2 * f_dv * f_v) / f_s**2)
    av2 = OVMParams.of(tau_s=1.0, beta_per_s=0.6, s0_m=5, time_gap_s=1.2, v_free_mps=30, length_m=np.full(n, 5.0))
    g2, u2 = linear_stability(av2, 600.0, np.ones(n, bool))
    assert u2 == 0.0 and g2 < 0 and bool(np.all(string_stability_margin(ring_equilibrium(600.0, av2)[1], av2) < 0))
    mask = np.zeros(n, bool)
    mask[:12] = True  # only the OVM-driven vehicles count
    assert linear_stability(hv, 600.0, mask)[0] == pytest.approx(growth / 2)
    assert linear_stability(hv, 600.0, np.zeros(n, bool)) == (None, None)
    free = OVMParams.of(tau_s=1.7, beta_per_s=0.9, s0_m=15, time_gap_s=0.5, v_free_mps=10, length_m=np.full(n, 5.0))
    assert linear_stability(free, 2000.0, np.ones(n, bool))[0] is None  # free flow: V_opt flat, long waves damped


def test_interval_is_the_protocol_t_interval():
    v = [1.0, 2.5, 4.0, None, float("nan")]
    out = interval(v)
    x = np.array([1.0, 2.5, 4.0])
    assert out["n"] == 3 and out["mean"] == pytest.approx(2.5)
    assert out["ci95"] == pytest.approx(student_t.ppf(0.975, 2) * x.std(ddof=1) / np.sqrt(3))
    assert interval([2.0]) == {"mean": 2.0, "ci95": 0.0, "n": 1} and interval([None])["mean"] is None


# ----------------------------------------------------------------------------------- the grid
@pytest.fixture(scope="module")
def small_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    spec = make_spec(
        "hetero", [0, 0.2], ["human", "pi_saturation"], 3, human_spreads=[0, 1], lengths=[400, 480], config=SHORT
    )
    return spec, run_study(spec, out, progress=False), out


def test_grid_shape_seeds_and_intervals(small_study):
    spec, res, out = small_study
    pts = res["points"]
    assert len(pts) == 2 * 2 * 2 * 2  # policy x spread x share x length
    keys = {(p["policy"], p["human_spread"], p["av_share"], p["ring_length_m"]) for p in pts}
    assert len(keys) == 16
    for p in pts:
        assert [e["seed"] for e in p["episodes"]] == list(DEV_SEEDS[:3])
        assert {e["ring_length_m"] for e in p["episodes"]} == {p["ring_length_m"]}
        assert p["num_avs"] == (0 if p["av_share"] == 0 else 6) and all(
            e["num_avs"] == p["num_avs"] for e in p["episodes"]
        )
        for m, agg in p["metrics"].items():
            vals = [e[m] for e in p["episodes"] if e[m] is not None]
            assert agg["n"] == len(vals)
            if vals:
                assert agg["mean"] == pytest.approx(np.mean(vals))
                assert agg["ci95"] == pytest.approx(
                    student_t.ppf(0.975, len(vals) - 1) * np.std(vals, ddof=1) / np.sqrt(len(vals))
                )
    assert res["run"]["jobs"] == 2 * 2 - 0  # (human, h) with both shares and (pi_saturation, h) with share 0.2
    assert (out / "study.md").read_text().count("| pi_saturation |") == 8 + 8  # means and paired rows
    for f in (
        "study.json",
        "study.md",
        "paired_spread_0.png",
        "paired_spread_1.png",
        "impact_spread_0.png",
        "impact_spread_1.png",
        "fd_0_human.png",
        "fd_1_pi_saturation.png",
    ):
        assert (out / f).stat().st_size > 1000, f
    assert json.loads((out / "study.json").read_text())["points"] == json.loads(json.dumps(pts))


def test_share_zero_is_one_uncontrolled_run_and_human_is_uncontrolled_at_every_share(small_study):
    _, res, _ = small_study

    def point(pol, h, s, L):
        return next(
            p
            for p in res["points"]
            if (p["policy"], p["human_spread"], p["av_share"], p["ring_length_m"]) == (pol, h, s, L)
        )

    traffic = ("mean_speed_mps", "speed_std_mps", "fd_spread_vph", "omega_spread", "wave_growth_per_s")
    for h in (0, 1):
        for L in (400.0, 480.0):
            a, b = point("human", h, 0.0, L), point("pi_saturation", h, 0.0, L)
            assert a["episodes"] == b["episodes"] and a["uncontrolled"] and b["uncontrolled"]
            h02 = point("human", h, 0.2, L)  # AV slots driving as their own humans: the same traffic
            for ea, eb in zip(a["episodes"], h02["episodes"]):
                assert all(ea[k] == eb[k] for k in traffic)
            pi = point("pi_saturation", h, 0.2, L)
            assert not pi["uncontrolled"] and pi["episodes"][0]["mean_speed_mps"] != a["episodes"][0]["mean_speed_mps"]


def test_homogeneous_humans_give_a_tighter_fd_than_a_wide_spread(tmp_path, small_study):
    # Appendix C's finding in stop-and-go traffic (sugiyama22 humans, full episodes): identical drivers lie near
    # one q(rho) curve, heterogeneous ones spread; paired on the same seeds, every episode shows it
    spec = make_spec("sugiyama22", [0], ["human"], 3, human_spreads=[0, 1], lengths="drawn")
    hom, wide = run_study(spec, tmp_path, progress=False)["points"]
    assert hom["human_spread"] == 0 and wide["human_spread"] == 1
    for a, b in zip(hom["episodes"], wide["episodes"]):
        assert a["seed"] == b["seed"] and a["speed_std_mps"] > 3.0  # stop-and-go waves in both
        assert a["fd_spread_vph"] < 0.7 * b["fd_spread_vph"]
        assert a["omega_spread"] < b["omega_spread"]
    assert hom["metrics"]["unstable_share"]["mean"] == 1.0  # identical humans: all string-unstable here
    # on hetero (the small study) the cell attribute spreads with the drivers too
    _, res, _ = small_study
    for L in (400.0, 480.0):
        om = {
            p["human_spread"]: p["metrics"]["omega_spread"]["mean"]
            for p in res["points"]
            if p["policy"] == "human" and p["av_share"] == 0 and p["ring_length_m"] == L
        }
        assert om[0] < om[1]


def test_split_pieces_give_the_same_records_as_one_batch():
    spec = make_spec("hetero", [0.1, 0.3], ["pi_saturation"], 2, human_spreads=[1], lengths="drawn", config=SHORT)
    (job,) = plan_jobs(spec)
    whole = run_job(job)
    pieces = [run_job(p) for p in split_job(job)]
    assert [len(p.episodes) for p in split_job(job)] == [2, 2]
    assert whole["records"] == [r for p in pieces for r in p["records"]]
    for k, pts in whole["scatter"].items():
        got = next(p["scatter"][k] for p in pieces if k in p["scatter"])
        assert np.array_equal(got, pts)
    assert all(400.0 <= r["ring_length_m"] <= 480.0 and r["length_drawn"] for r in whole["records"])


# ---------------------------------------------------------------------------------- populations
def test_drivers_tables_feed_humans_and_avs(tmp_path):
    d = drivers_table()
    path = tmp_path / "drivers.csv"
    d.to_csv(path, index=False)
    spec = make_spec("hetero", [0.5], ["human"], 1, human_spreads=[0, 1], drivers=path, av_drivers=path, config=SHORT)
    jobs = plan_jobs(spec)
    assert [j.spread for j in jobs] == [0, 1] and all(j.humans.rows == 12 and j.avs.rows == 6 for j in jobs)
    hv, av = select_population(d, "HV"), select_population(d, "AV")
    for job in jobs:
        cfg = make_env_config(
            {**job.config, "drivers_csv": materialise(job.humans), "av_drivers_csv": materialise(job.avs)}, "hetero"
        )
        core = RingCore(1, cfg)
        core.seed_each([100])
        core.reset([0], {"num_avs": 15})
        p = core.driver_params(0)
        avs = core.av_indices(0)
        humans = np.setdiff1d(np.arange(30), avs)
        assert set(np.round(p.time_gap_s[avs], 9)) <= set(np.round(av["T_s"], 9))
        if job.spread == 0:  # every human is the population's median driver
            assert np.allclose(p.time_gap_s[humans], np.median(hv["T_s"]))
            assert np.allclose(p.v_free_mps[humans], np.median(hv["v_free_mps"]))
        else:
            assert set(np.round(p.time_gap_s[humans], 9)) <= set(np.round(hv["T_s"], 9))
            assert len(set(np.round(p.time_gap_s[humans], 9))) > 3
    # the population travels by content: the same rows, the same hash, wherever it is materialised
    pop = make_population(str(path), "AV")
    assert pop.rows == 6 and pd.read_csv(materialise(pop))["T_s"].tolist() == pytest.approx(av["T_s"].tolist())


def test_calibrated_avs_change_uncontrolled_traffic_at_their_share(tmp_path):
    d = drivers_table()
    path = tmp_path / "drivers.csv"
    d.to_csv(path, index=False)
    out = tmp_path / "s"
    res = run_study(
        make_spec("hetero", [0, 0.5], ["human"], 2, lengths=[440], drivers=path, av_drivers=path, config=SHORT),
        out,
        progress=False,
    )
    zero, half = res["points"]
    assert zero["num_avs"] == 0 and half["num_avs"] == 15
    # ACC-like AVs (T 1.4-1.8 s) driving as themselves on half the ring: a lower uniform-flow speed
    assert half["metrics"]["equilibrium_speed_mps"]["mean"] < zero["metrics"]["equilibrium_speed_mps"]["mean"]
    assert half["metrics"]["mean_speed_mps"]["mean"] != zero["metrics"]["mean_speed_mps"]["mean"]
    assert res["populations"]["humans"]["rows"] == 12 and res["populations"]["avs"]["rows"] == 6
    assert "calibrated population" in (out / "study.md").read_text()


# ------------------------------------------------------------------------------------------ CLI
def test_cli_writes_the_study_and_refuses_bad_grids(tmp_path, capsys):
    out = tmp_path / "A"
    args = [
        "study",
        "--task",
        "sugiyama22",
        "--av-share",
        "0,0.1",
        "--policy",
        "followerstopper",
        "--episodes",
        "2",
        "--lengths",
        "drawn",
        "--out",
        str(out),
        "--config",
        json.dumps(SHORT),
        "--no-progress",
    ]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["points"] == 2 and summary["episodes"] == 4
    res = json.loads((out / "study.json").read_text())
    assert res["grid"]["lengths"] == "drawn" and res["grid"]["human_spread"] == [None]
    assert all(220.0 <= e["ring_length_m"] <= 270.0 for p in res["points"] for e in p["episodes"])
    assert main(args) == 2 and "refusing to overwrite a study" in capsys.readouterr().err
    bad = [
        (["--av-share", "0,0.01"], "gives no AV among 22 vehicles"),
        (["--av-share", "0,1.5"], "--av-share value"),
        (["--av-share", "0.1,0.1"], "lists a value twice"),
        (["--policy", "pi_saturation,nope"], "unknown policy 'nope'"),
        (["--human-spread", "9"], "outside the model's domain"),
        (["--drivers", str(tmp_path / "missing.csv")], "is neither"),
        (["--drivers", "no_such_population"], "is neither"),
        (["--reference", "acc"], "--reference 'acc' is not one of the study's policies"),
        (["--pool-lengths", "", "--lengths", "drawn"], "--pool-lengths needs fixed --lengths"),
        (["--target-ci95", "0.05"], "--target-ci95 needs at least two policies"),
        (["--max-episodes", "9"], "--max-episodes is for --target-ci95"),
        (["--lengths", "long"], "neither 'drawn' nor a comma-separated list of ring lengths"),
        (["--target-ci95", "0", "--policy", "human,acc"], "--target-ci95"),
        (["--target-ci95", "0.1", "--policy", "human,acc", "--target-metric", "nope"], "--target-metric 'nope'"),
        (["--address", "127.0.0.1:1"], "--address is for --backend ray"),
        (["--config", '{"num_avs": 3}'], "set by the study's own flags"),
        (["--episodes", "101"], "--episodes"),
    ]
    for extra, msg in bad:
        base = {"--av-share": "0,0.1", "--policy": "followerstopper"}
        argv = ["study", "--task", "sugiyama22", "--episodes", "1", "--out", str(tmp_path / "B"), "--no-progress"]
        flags = dict(zip(extra[::2], extra[1::2]))
        for k, v in {**base, **flags}.items():
            argv += [k] if v == "" else [k, v]
        try:
            rc = main(argv)
        except SystemExit as stop:  # argparse's own refusals
            rc = stop.code
        assert rc == 2, extra
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and msg in err, (extra, err)
    assert not (tmp_path / "B" / "study.json").exists()


def test_job_is_plain_data():
    import pickle

    spec = make_spec("hetero", [0, 0.5], ["pi_saturation"], 2, config=SHORT)
    jobs = plan_jobs(spec)
    assert all(isinstance(j, Job) for j in jobs) and pickle.loads(pickle.dumps(jobs)) == jobs
    assert sorted(j.runner for j in jobs) == ["human", "pi_saturation"]


# ------------------------------------------------------------------------- paired differences
def _ep(seed, L, **m):
    return {"seed": seed, "ring_length_m": L, "runner": "x", **m}


def _pt(policy, L, eps, share=0.2):
    return {
        "policy": policy,
        "human_spread": None,
        "av_share": share,
        "num_avs": 4,
        "ring_length_m": L,
        "episodes": eps,
    }


def test_paired_differences_on_hand_made_points():
    a = [
        _ep(100, 400.0, score=0.5),
        _ep(101, 400.0, score=0.7),
        _ep(102, 400.0, score=None),
        _ep(103, 400.0, score=0.2),
    ]
    b = [_ep(100, 400.0, score=0.4), _ep(101, 400.0, score=0.4), _ep(102, 400.0, score=0.9), _ep(103, 400.0, score=0.3)]
    c = [_ep(100, 480.0, score=0.6), _ep(101, 480.0, score=0.9), _ep(102, 480.0, score=0.1), _ep(103, 480.0, score=0.1)]
    d = [_ep(100, 480.0, score=0.5), _ep(101, 480.0, score=0.5), _ep(102, 480.0, score=0.0), _ep(103, 480.0, score=0.4)]
    pts = [_pt("pi", 400.0, a), _pt("pi", 480.0, c), _pt("ref", 400.0, b), _pt("ref", 480.0, d)]
    out = paired_differences(pts, "ref", metrics=("score",), pool_lengths=True, lengths=(400.0, 480.0))
    assert [(q["policy"], q["reference"], q["ring_length_m"]) for q in out] == [
        ("pi", "ref", 400.0),
        ("pi", "ref", 480.0),
        ("pi", "ref", "pooled"),
    ]
    d400 = np.array([0.1, 0.3, -0.1])  # seed 102 has no finite pair at 400 m
    q = out[0]
    assert q["n"] == 3 and q["seeds"] == [100, 101, 103] and q["diff"] == pytest.approx(d400.mean())
    assert q["ci95"] == pytest.approx(student_t.ppf(0.975, 2) * d400.std(ddof=1) / np.sqrt(3))
    assert q["mean_policy"] - q["mean_reference"] == pytest.approx(q["diff"])
    d480 = np.array([0.1, 0.4, 0.1, -0.3])
    assert out[1]["n"] == 4 and out[1]["diff"] == pytest.approx(d480.mean())
    pooled = (d400 + d480[[0, 1, 3]]) / 2  # per seed, averaged over the lengths; seed 102 is missing at 400 m
    p = out[2]
    assert p["n"] == 3 and p["diff"] == pytest.approx(pooled.mean()) and p["lengths"] == [400.0, 480.0]
    assert p["ci95"] == pytest.approx(student_t.ppf(0.975, 2) * pooled.std(ddof=1) / np.sqrt(3))
    # a policy against itself: exactly 0 with a 0 interval (the pairing aligns seeds and lengths)
    twin = [_pt("pi", 400.0, a), _pt("pi again", 400.0, [dict(e) for e in a])]
    (self_q,) = paired_differences(twin, "pi", metrics=("score",))
    assert (self_q["diff"], self_q["ci95"], self_q["n"]) == (0.0, 0.0, 3)
    # one pair: no interval; drawn lengths are labelled; a length mismatch is not CRN
    assert paired_interval([0.3]) == {"diff": 0.3, "ci95": None, "sd": None, "n": 1}
    drawn = paired_differences([_pt("pi", None, a[:1]), _pt("ref", None, b[:1])], "ref", metrics=("score",))
    assert drawn[0]["ring_length_m"] == "drawn" and drawn[0]["ci95"] is None
    bad = [_pt("pi", None, [_ep(100, 401.0, score=1.0)]), _pt("ref", None, [_ep(100, 402.0, score=1.0)])]
    with pytest.raises(GsomError, match="not common random numbers"):
        paired_differences(bad, "ref", metrics=("score",))
    # the target rule: every item's ci95 at or below it; an undefined interval is not reached
    st = target_status(out, "score", 1.0)
    assert st["reached"] and st["items"] == 3 and st["worst_ci95"] == max(q["ci95"] for q in out)
    assert not target_status(out, "score", min(q["ci95"] for q in out))["reached"]
    assert not target_status(drawn, "score", 1e9)["reached"]


def test_common_random_numbers_give_every_policy_the_same_traffic():
    """Same seed, share and length under `human` and under a controller: bit-identical drivers, noise key
    and state after the warm-up (the AV slots drive as their humans in both); only the control differs."""
    spec = make_spec("hetero", [0.2], ["human", "pi_saturation"], 2, human_spreads=[1], lengths=[400], config=SHORT)
    jobs = {j.runner: j for j in plan_jobs(spec)}
    assert jobs["human"].episodes == jobs["pi_saturation"].episodes  # same (share, AVs, length, seed) list
    cores = {}
    for name, job in jobs.items():
        core = RingCore(len(job.episodes), make_env_config(job.config, job.task))
        seeds = [e[3] for e in job.episodes]
        _reset(core, range(core.E), seeds, [{"num_avs": e[1], "ring_length_m": e[2]} for e in job.episodes])
        cores[name] = core
    h, c = cores["human"], cores["pi_saturation"]
    assert not h.external and c.external
    for e in range(h.E):
        for k in ("tau_s", "beta_per_s", "s0_m", "time_gap_s", "v_free_mps"):
            assert np.array_equal(getattr(h.driver_params(e), k), getattr(c.driver_params(e), k))
        for k in ("position_m", "speed_mps"):
            assert np.array_equal(h.vehicle_state(e)[k], c.vehicle_state(e)[k])
        assert np.array_equal(h.av_indices(e), c.av_indices(e))
    assert np.array_equal(h.drivers.noise_key, c.drivers.noise_key)
    assert not np.array_equal(h.vehicle_state(0)["position_m"], h.vehicle_state(1)["position_m"])  # seeds differ


def test_study_json_has_paired_differences_on_common_seeds(small_study, tmp_path):
    spec, res, out = small_study
    assert res["grid"]["reference"] == "human" and res["stopping"] == {"rule": "fixed", "episodes": 3}
    paired = res["paired"]
    assert len(paired) == 2 * 2 * 2 * len(METRICS)  # pi_saturation x spread x share x length, per metric
    index = {(p["policy"], p["human_spread"], p["av_share"], p["ring_length_m"]): p for p in res["points"]}
    for q in paired:
        assert {"policy", "reference", "ring_length_m", "diff", "ci95", "n", "metric"} <= set(q)
        pol, ref = (
            index[("pi_saturation", q["human_spread"], q["av_share"], q["ring_length_m"])],
            index[("human", q["human_spread"], q["av_share"], q["ring_length_m"])],
        )
        d = [
            a[q["metric"]] - b[q["metric"]]
            for a, b in zip(pol["episodes"], ref["episodes"])
            if a[q["metric"]] is not None and b[q["metric"]] is not None
        ]
        assert q["n"] == len(d)
        if d:
            assert q["diff"] == pytest.approx(np.mean(d), abs=1e-12)
        if q["av_share"] == 0.0 and q["n"]:  # uncontrolled under both: the same episodes
            assert q["diff"] == 0.0 and q["ci95"] == 0.0
    moved = [q for q in paired if q["metric"] == "score" and q["av_share"] == 0.2]
    assert len(moved) == 4 and all(q["diff"] > 0 and q["ci95"] > 0 for q in moved)  # PI's AVs damp the waves
    assert all(q["diff"] > q["ci95"] for q in moved if q["human_spread"] == 0.0)  # excluding 0 on the common drivers
    # human vs human from a different run (another grid, another batch): exactly 0 with a 0 interval
    again = run_study(
        make_spec("hetero", [0.2], ["human"], 3, human_spreads=[0, 1], lengths=[400, 480], config=SHORT),
        tmp_path / "again",
        progress=False,
    )
    twin = [dict(p, policy="human again") for p in again["points"]]
    base = [p for p in res["points"] if p["policy"] == "human" and p["av_share"] == 0.2]
    for q in paired_differences(base + twin, "human"):
        assert q["n"] == 0 or (q["diff"] == 0.0 and q["ci95"] == 0.0), q
    text = (out / "study.md").read_text()
    assert "## Paired differences against `human`" in text and text.index("Paired") < text.index("Means per ring")
    assert (out / "paired_spread_0.png").stat().st_size > 1000


def test_target_width_adds_seeds_until_reached_and_equals_the_fixed_study(tmp_path):
    common = dict(lengths=[245], config=SHORT)
    spec = make_spec(
        "sugiyama22",
        [0.05],
        ["human", "pi_saturation"],
        2,
        target_ci95=0.08,
        batch_episodes=2,
        max_episodes=12,
        **common,
    )
    res = run_study(spec, tmp_path / "T", progress=False)
    st = res["stopping"]
    assert st["rule"] == "target_ci95" and st["stopped"] == "target_reached" and st["metric"] == "score"
    n = res["grid"]["episodes"]
    assert [r["episodes"] for r in st["rounds"]] == list(range(2, n + 1, 2)) and len(st["rounds"]) >= 2
    assert [r["reached"] for r in st["rounds"]] == [False] * (len(st["rounds"]) - 1) + [True]
    scores = [q for q in res["paired"] if q["metric"] == "score"]
    assert all(q["ci95"] <= 0.08 for q in scores) and st["rounds"][-2]["worst_ci95"] > 0.08
    assert res["seeds"] == list(DEV_SEEDS[:n]) and res["run"]["rounds"] == len(st["rounds"])
    fixed = run_study(
        make_spec("sugiyama22", [0.05], ["human", "pi_saturation"], n, **common), tmp_path / "F", progress=False
    )
    assert fixed["points"] == res["points"] and fixed["paired"] == res["paired"]  # rounds change nothing
    # a target it cannot reach stops at the cap and says so
    capped = run_study(
        make_spec("sugiyama22", [0.05], ["human", "pi_saturation"], 2, target_ci95=1e-6, max_episodes=3, **common),
        tmp_path / "C",
        progress=False,
    )
    cs = capped["stopping"]
    assert cs["stopped"] == "max_episodes" and cs["episodes"] == 3 and [r["episodes"] for r in cs["rounds"]] == [2, 3]
    assert "**not reached**" in (tmp_path / "C" / "study.md").read_text()


def test_study_json_is_written_before_any_figure(tmp_path, monkeypatch):
    import agents.study_report as rep

    def boom(*a, **k):
        raise RuntimeError("figure failed")

    monkeypatch.setattr(rep, "_paired_plot", boom)
    spec = make_spec("sugiyama22", [0.05], ["human", "pi_saturation"], 1, lengths=[245], config=SHORT)
    with pytest.raises(RuntimeError, match="figure failed"):
        run_study(spec, tmp_path, progress=False)
    res = json.loads((tmp_path / "study.json").read_text())
    assert res["paired"] and (tmp_path / "study.md").exists() and not list(tmp_path.glob("*.png"))


def test_figures_are_capped_and_the_rest_is_said_to_be_in_the_json():
    lengths = [200.0 + 10 * i for i in range(7)]
    pols = ["human"] + [f"p{i}" for i in range(8)]
    result = {
        "task": "sugiyama22",
        "protocol_version": "v",
        "grid": {
            "av_share": [0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5],
            "human_spread": [0, 0.25, 0.5, 0.75, 1, 1.25, 1.5, 2],
            "policies": pols,
            "lengths": lengths,
            "episodes": 2,
            "reference": "p3",
        },
    }
    plan = figure_plan(result)
    sh = plan["shown"]
    assert len(sh["lengths"]) == FIGURE_CAPS["lengths"] and sh["lengths"][0] == 200.0 and sh["lengths"][-1] == 260.0
    assert sh["policies"][0] == "p3" and len(sh["policies"]) == FIGURE_CAPS["policies"]
    assert len(sh["spreads"]) == FIGURE_CAPS["spreads"] and len(sh["shares"]) == FIGURE_CAPS["shares"]
    assert sorted(plan["left_out"]["lengths"] + sh["lengths"]) == lengths
    assert len(plan["files"]) == 2 * FIGURE_CAPS["spreads"] + FIGURE_CAPS["policies"]
    assert "fd_4_p3.png" in plan["files"] and "paired_spread_0.png" in plan["files"]
    result.update(
        seeds=[100, 101],
        stopping={"rule": "fixed", "episodes": 2},
        populations={"humans": None, "avs": None},
        config={},
        paired=[],
        points=[],
        figures=plan,
        run={"backend": "local", "episodes": 0, "jobs": 0, "tasks": 0, "wall_s": 0.0, "code_version": "x"},
    )
    text = markdown(result)
    assert "left out of them (in study.json and the tables above only)" in text and "lengths [210.0" in text


def test_the_issue_command_on_a_shipped_population(tmp_path, capsys):
    """Issue 21's check, exactly as written: a shipped population by name, nothing fetched, paired items.
    Most ngsim_i80 draws of 22 do not fit a 230 m ring (jam gaps + lengths > 230 m): the env draws again
    from the episode's own stream (the population conditioned on fitting), so every seed runs, the same
    drivers under both policies; a draw the env refuses anyway would be a refused record in no interval."""
    out = tmp_path / "DIR"
    argv = "study --task sugiyama22 --drivers ngsim_i80 --av-share 0.05 --policy human,pi_saturation --lengths 230,260 --episodes 5 --out".split()
    assert main([*argv, str(out), "--no-progress"]) == 0
    res = json.loads((out / "study.json").read_text())
    assert res["populations"]["humans"]["source"] == "ngsim_i80" and res["populations"]["humans"]["rows"] > 100
    assert res["paired"] and all(
        {"policy", "reference", "ring_length_m", "diff", "ci95"} <= set(q) for q in res["paired"]
    )
    assert {q["ring_length_m"] for q in res["paired"]} == {230.0, 260.0}
    assert {(q["policy"], q["reference"]) for q in res["paired"]} == {("pi_saturation", "human")}
    pts = {(p["policy"], p["ring_length_m"]): p for p in res["points"]}
    for L in (230.0, 260.0):
        h, c = pts[("human", L)], pts[("pi_saturation", L)]
        refused = [e["seed"] for e in h["episodes"] if e["refused"]]
        assert refused == [e["seed"] for e in c["episodes"] if e["refused"]] and h["refused"] == len(refused)
        for e in h["episodes"]:
            assert (e["score"] is None) == bool(e["refused"])
            if e["refused"]:
                assert "no room to move" in e["refused"] or "warm-up" in e["refused"]
        (score,) = [q for q in res["paired"] if q["metric"] == "score" and q["ring_length_m"] == L]
        assert score["n"] == 5 - len(refused) == h["metrics"]["score"]["n"]
        assert sorted(set(DEV_SEEDS[:5]) - set(refused)) == score["seeds"]
        assert not refused and score["ci95"] is not None  # redrawn, not refused: 5 pairs with an interval
