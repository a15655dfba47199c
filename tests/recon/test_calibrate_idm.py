"""Calibration of either car-following law through the law seam (gsom_env.micro.laws): the objective
of both laws equals a readable reference, ``gsom-env attributes --model idm`` recovers known
heterogeneous IDM followers, and the OVM default and the IDM table contract hold."""

import json

import numpy as np
import pandas as pd
import pytest

from gsom_env.cli import main
from gsom_env.errors import GsomError
from gsom_env.micro.laws import LAWS
from gsom_env.micro.synthetic import synthetic_pairs_table
from gsom_env.recon.calibrate import (
    DEFAULT_GENE_MAPS,
    CalibrationConfig,
    calibrate_pairs,
    law_layout,
    objectives,
    param_bounds,
    rollout,
)
from gsom_env.recon.drivers import driver_columns, validate_drivers
from gsom_env.recon.pairing import extract_pairs

from .reference import pair_objective_reference

# heterogeneous IDM followers (v0, T, s0, a, b, delta): v0 below the leader's 26 m/s cruise, so
# each one reaches its free speed; the leader's stop brings each one to its jam gap s0
IDM_TRUE = np.array(
    [
        (22.0, 1.2, 2.0, 1.0, 1.5, 4.0),
        (25.0, 0.9, 3.0, 1.6, 2.0, 4.0),
        (18.0, 1.6, 1.5, 0.7, 1.2, 4.0),
        (24.0, 1.0, 2.5, 1.3, 2.5, 4.0),
        (20.0, 1.4, 4.0, 2.0, 3.0, 4.0),
    ]
)
OVM_TRUE = np.array([(1.2, 0.4, 3.0, 1.2, 20.0), (0.8, 0.8, 5.0, 0.9, 24.0)])


@pytest.mark.parametrize("law, true", [("ovm", OVM_TRUE), ("idm", IDM_TRUE[:2])])
def test_the_objective_and_rollout_of_both_laws_equal_the_readable_reference(law, true):
    """J and the simulated follower of random parameter vectors of the box (and the true ones)
    equal the sample-by-sample reference (tests/recon/reference.py) to round-off."""
    pairs = extract_pairs(
        synthetic_pairs_table(true, law=law, duration_s=40.0, position_noise_m=0.3, speed_noise_mps=0.2, seed=1)
    )
    lay = law_layout(law)
    rng = np.random.default_rng(4)
    b = param_bounds(0.1, law)
    params = rng.uniform(b[:, 0], b[:, 1], (len(pairs), 6, len(lay.fields)))
    j = objectives(pairs, params, law)
    x, v = rollout(pairs, params[:, 0], law)
    for m in range(len(pairs)):
        n = int(pairs.n[m])
        data = [pairs.follower_x_m[m, :n], pairs.follower_v_mps[m, :n], pairs.leader_x_m[m, :n]]
        data += [pairs.leader_v_mps[m, :n], float(pairs.leader_length_m[m]), float(pairs.dt_s[m])]
        for p in range(params.shape[1]):
            ref, xs, vs = pair_objective_reference(law, lay.full(params[m, p])[0], *data)
            assert j[m, p] == pytest.approx(ref, rel=1e-9), (m, p)
            if p == 0:
                np.testing.assert_allclose(x[m, :n], xs, rtol=1e-12, atol=1e-9)
                np.testing.assert_allclose(v[m, :n], vs, rtol=1e-12, atol=1e-9)
    # the parameters that made noise-free data have J = 0 (the same law through the same seam)
    exact = extract_pairs(synthetic_pairs_table(true, law=law, duration_s=40.0))
    order = np.argsort([int(f[1:]) for f in exact.follower_id])
    j_true = objectives(exact, true[np.argsort(order)][:, None, lay.index], law)
    assert np.all(j_true < 1e-12)
    assert np.all(objectives(exact, 1.1 * true[np.argsort(order)][:, None, lay.index], law) > 1.0)


def test_attributes_model_idm_recovers_heterogeneous_idm_followers(tmp_path, capsys):
    """Issue 23 "Must show": trajectories simulated with known IDM followers behind a leader that
    oscillates, cruises above their v0 and stops (measurement noise 0.1 m, 0.05 m/s; leaders with a
    blank leader_id) -> drivers.csv with the IDM columns, v0, T, s0 within 5 %, a, b within 10 %."""
    traj = tmp_path / "idm.csv"
    table = synthetic_pairs_table(
        IDM_TRUE, law="idm", duration_s=200.0, position_noise_m=0.1, speed_noise_mps=0.05, seed=2
    )
    table.to_csv(traj, index=False)
    out = tmp_path / "run" / "drivers.csv"
    assert main(["attributes", str(traj), "--out", str(out), "--model", "idm", "--no-plots"]) == 0
    capsys.readouterr()
    d = pd.read_csv(out)
    assert list(d.columns[:14]) == driver_columns("idm") + ["objective"]
    assert driver_columns("idm")[2:8] == ["v_free_mps", "T_s", "s0_m", "a_mps2", "b_mps2", "delta"]
    assert not {"tau_s", "beta_per_s", "sens_tau_s"} & set(d.columns)
    assert {"sens_a_mps2", "sens_b_mps2", "at_bound", "E_s_var_pct"} <= set(d.columns)
    f = d[d["vehicle_id"].str.startswith("f")].set_index("vehicle_id").loc[[f"f{m}" for m in range(len(IDM_TRUE))]]
    assert (f["status"] == "ok").all() and (f["delta"] == 4.0).all()
    got = f[["v_free_mps", "T_s", "s0_m", "a_mps2", "b_mps2"]].to_numpy()
    rel = np.abs(got - IDM_TRUE[:, :5]) / IDM_TRUE[:, :5]
    assert np.all(rel[:, :3] < 0.05), rel
    assert np.all(rel[:, 3:] < 0.10), rel
    s = json.loads((out.parent / "summary.json").read_text())
    assert s["law"] == "idm" and s["config"]["calibration"]["law"] == "idm"
    assert set(s["parameter_medians_by_type"]["HV"]) == {"n", "v_free_mps", "T_s", "s0_m", "a_mps2", "b_mps2"}
    # an OVM consumer of drivers tables refuses the IDM table by name, before using any row
    with pytest.raises(GsomError, match="an IDM drivers table"):
        validate_drivers(d, str(out))


def test_ovm_stays_the_default_and_each_law_has_its_own_box_and_gene_maps():
    assert CalibrationConfig().law == "ovm" and CalibrationConfig().gene_maps == DEFAULT_GENE_MAPS["ovm"]
    assert CalibrationConfig(law="idm").gene_maps == DEFAULT_GENE_MAPS["idm"]
    assert law_layout("idm").fields == ("v_free_mps", "time_gap_s", "s0_m", "a_mps2", "b_mps2")
    assert law_layout("idm").columns == ("v_free_mps", "T_s", "s0_m", "a_mps2", "b_mps2")
    assert law_layout("ovm").fields == LAWS["ovm"].fields
    np.testing.assert_array_equal(
        param_bounds(1.0, "idm"), [LAWS["idm"].bounds[f] for f in law_layout("idm").fields]
    )  # no sampling-interval floor for IDM
    assert param_bounds(1.0, "ovm")[0, 0] == 1.0  # OVM: tau >= dt
    with pytest.raises(GsomError, match="unknown car-following law 'krauss'"):
        CalibrationConfig(law="krauss").validate()
    with pytest.raises(GsomError, match="give 5 of"):
        CalibrationConfig(law="idm", gene_maps=("log",) * 6).validate()


def test_one_idm_vehicle_gets_the_same_result_alone_and_in_a_batch():
    pairs = extract_pairs(
        synthetic_pairs_table(IDM_TRUE[:3], law="idm", duration_s=60.0, position_noise_m=0.2, speed_noise_mps=0.1)
    )
    cfg = CalibrationConfig(law="idm", seed=5, islands=3, population=20, generations=80, min_agree=2)
    full = calibrate_pairs(pairs, cfg, progress=False)
    alone = calibrate_pairs(pairs.select([1]), cfg, progress=False)
    np.testing.assert_array_equal(alone.params[0], full.params[1])
    assert alone.objective[0] == full.objective[1]
