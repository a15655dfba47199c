import json

import numpy as np
import pandas as pd
import pytest

from gsom_env.experiments.ring_scenarios import (
    MIN_SCENARIOS,
    SCENARIO_FILE,
    RingScenario,
    load_scenarios,
    scenario_drivers,
    simulate_scenario,
)


def test_the_committed_scenario_file_is_read_and_valid():
    s = load_scenarios()
    names = s.names()
    assert len(names) >= MIN_SCENARIOS == 20 and len(set(names)) == len(names)
    assert "hetero_platoon_ring" in names and "hetero_platoon_ring" in s.quick and len(s.quick) >= 5
    assert set(s.quick) <= set(names)
    pops = {sc.kind for sc in s.scenarios}
    assert pops == {"population", "synthetic", "hetero_platoon"}
    shares = {sc.av_share for sc in s.scenarios if sc.kind == "population"}
    dens = {round(sc.n_vehicles / sc.ring_length_m * 1000) for sc in s.scenarios if sc.kind == "population"}
    orders = {sc.order for sc in s.scenarios if sc.av_share > 0}
    avs = {sc.avs for sc in s.scenarios if sc.av_share > 0}
    assert len(shares) >= 3 and len(dens) >= 3 and orders == {"mixed", "platoon"} and len(avs) >= 3
    for sc in s.scenarios:  # every cell grid divides its ring
        n = sc.ring_length_m / sc.cell_dx_m
        assert abs(n - round(n)) < 1e-9, sc.name
    assert len(s.sha256) == 64 and set(s.populations_sha256) >= {"ngsim_i80"}


def _write(tmp_path, scenarios, quick=None, **extra):
    p = tmp_path / "s.json"
    names = [d["name"] for d in scenarios]
    p.write_text(
        json.dumps({"version": 1, "scenarios": scenarios, "quick": quick if quick is not None else names[:5], **extra})
    )
    return p


def _many(n):
    out = [{"name": "hetero_platoon_ring", "kind": "hetero_platoon"}]
    out += [{"name": f"s{i}", "kind": "synthetic", "seed": i} for i in range(n - 1)]
    return out


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda s: s[:10], "at least 20"),
        (lambda s: s + [dict(s[3])], "duplicate scenario names"),
        (
            lambda s: [dict(d, name="x" + d["name"]) if d["kind"] == "hetero_platoon" else d for d in s],
            "hetero_platoon_ring",
        ),
        (lambda s: s[:-1] + [dict(s[-1], colour="red")], "unknown field"),
        (lambda s: s[:-1] + [dict(s[-1], kind="bus")], "kind must be one of"),
        (lambda s: s[:-1] + [dict(s[-1], av_share=0.3)], "needs avs"),
    ],
)
def test_bad_scenario_files_are_refused_naming_the_problem(tmp_path, mutate, match):
    good = _many(21)
    load_scenarios(_write(tmp_path, good, quick=[d["name"] for d in good[:5]]))
    bad = mutate(good)
    with pytest.raises(ValueError, match=match):
        load_scenarios(_write(tmp_path, bad, quick=[d["name"] for d in good[1:2]] + ["hetero_platoon_ring"] * 4))


def test_quick_must_name_enough_scenarios_with_the_platoon_ring(tmp_path):
    good = _many(21)
    with pytest.raises(ValueError, match="quick"):
        load_scenarios(_write(tmp_path, good, quick=["s1", "s2", "s3", "s4", "s5"]))
    with pytest.raises(ValueError, match="not scenarios"):
        load_scenarios(_write(tmp_path, good, quick=["hetero_platoon_ring", "nope"]))
    with pytest.raises(ValueError, match="not valid JSON"):
        p = tmp_path / "broken.json"
        p.write_text("{")
        load_scenarios(p)
    assert SCENARIO_FILE.name == "ring_scenarios.json"


@pytest.fixture
def population(tmp_path):
    """A small calibrated-looking drivers table (the gsom-env attributes columns a population needs)."""
    rng = np.random.default_rng(0)
    n = 12
    d = pd.DataFrame(
        {
            "vehicle_id": np.arange(n),
            "vehicle_type": ["HV"] * 8 + ["AV"] * 4,
            "tau_s": rng.uniform(0.8, 1.5, n),
            "beta_per_s": rng.uniform(0.6, 1.0, n),
            "s0_m": rng.uniform(2.0, 6.0, n),
            "T_s": rng.uniform(1.0, 1.6, n),
            "v_free_mps": rng.uniform(15.0, 20.0, n),
            "status": ["ok"] * 11 + ["calib_failed"],
        }
    )
    p = tmp_path / "pop.csv"
    d.to_csv(p, index=False)
    return {"tiny": str(p)}


def _tiny(**kw):
    base = dict(
        name="t",
        kind="population",
        humans="tiny:HV",
        avs="appendix_c:AV2",
        av_share=0.25,
        n_vehicles=12,
        ring_length_m=360.0,
        duration_s=40.0,
        cell_dx_m=60.0,
        seed=3,
    )
    return RingScenario(**{**base, **kw})


def test_both_runs_have_the_same_drivers_and_different_starts(population):
    sc = _tiny()
    p, labels, noise = scenario_drivers(sc, population)
    assert labels.count("AV:AV2") == 3 and all(lab in ("HV:tiny:HV", "AV:AV2") for lab in labels)
    hv = np.array([lab.startswith("HV") for lab in labels])
    assert np.all(noise[~hv] == sc.noise_av_mps2) and np.all((noise[hv] >= 0.05) & (noise[hv] <= 0.3))
    train, test = simulate_scenario(sc, "train", files=population), simulate_scenario(sc, "test", files=population)
    assert train.classes == test.classes == tuple(labels)
    pd.testing.assert_frame_equal(train.true_params, test.true_params)
    assert train.facts["phase_rad"] != test.facts["phase_rad"]
    a = train.table[train.table["time_s"] == 0.0]["position_m"].to_numpy()
    b = test.table[test.table["time_s"] == 0.0]["position_m"].to_numpy()
    assert not np.allclose(a, b)
    # reproducible, and the AV platoon order keeps the AVs together
    again = simulate_scenario(sc, "train", files=population)
    pd.testing.assert_frame_equal(train.table, again.table)
    plat = scenario_drivers(_tiny(order="platoon"), population)[1]
    av = np.array([lab.startswith("AV") for lab in plat])
    assert av.sum() == 3 and np.sum(av & ~np.roll(av, 1)) == 1  # one block on the ring
    with pytest.raises(ValueError, match="run must be"):
        simulate_scenario(sc, "validation", files=population)
