"""Leader-follower files in each documented layout import with one command and calibrate."""

import json

import numpy as np
import pandas as pd
import pytest

from gsom_env.cli import main
from gsom_env.errors import GsomError
from gsom_env.micro.pairs_import import import_pairs, pairs_to_table
from gsom_env.micro.synthetic import synthetic_pairs_table

from ..conftest import data_path

TRUE = np.array([(1.2, 0.4, 3.0, 1.2, 20.0), (0.8, 0.8, 5.0, 0.9, 24.0)])


def _signals(duration_s=120.0):
    """Per run: time, follower position/speed, leader position/speed, net gap (SI, lengths 5 m)."""
    df = synthetic_pairs_table(TRUE, duration_s=duration_s)
    runs = {}
    for m in range(len(TRUE)):
        f = df[df.vehicle_id == f"f{m}"].reset_index(drop=True)
        ld = df[df.vehicle_id == f"l{m}"].reset_index(drop=True)
        runs[f"r{m}"] = pd.DataFrame(
            {
                "t": f.time_s,
                "x_follower": f.position_m,
                "v_follower": f.speed_mps,
                "x_leader": ld.position_m,
                "v_leader": ld.speed_mps,
                "spacing": ld.position_m - f.position_m - 5.0,
            }
        )
    return runs


def _long(runs, drop=()):
    return pd.concat([r.drop(columns=list(drop)).assign(run=k) for k, r in runs.items()], ignore_index=True)


def _wide(runs, signals=("v_follower", "v_leader", "spacing")):
    t = next(iter(runs.values()))["t"]
    cols = {"t": t}
    for k, r in runs.items():
        for s in signals:
            cols[f"{s}_{k}"] = r[s]
    return pd.DataFrame(cols)


def _calibrated(tmp_path, traj):
    out = tmp_path / "drivers.csv"
    assert (
        main(
            [
                "attributes",
                str(traj),
                "--out",
                str(out),
                "--generations",
                "200",
                "--islands",
                "3",
                "--population",
                "20",
                "--min-agree",
                "2",
                "--no-plots",
            ]
        )
        == 0
    )
    d = pd.read_csv(out).set_index("vehicle_id")
    return d


@pytest.mark.parametrize("layout", ["long", "wide"])
def test_each_layout_imports_with_one_command_and_calibrates(tmp_path, capsys, layout):
    runs = _signals()
    raw = _long(runs, drop=("x_leader",)) if layout == "long" else _wide(runs)
    src = tmp_path / f"pairs_{layout}.csv"
    raw.to_csv(src, index=False)
    traj = tmp_path / "traj.csv"
    assert main(["import-pairs", str(src), "--layout", layout, "--out", str(traj), "--follower-type", "AV"]) == 0
    status = json.loads(capsys.readouterr().out)
    assert status["runs"] == 2 and status["vehicles"] == 4
    d = _calibrated(tmp_path, traj)
    for m, true in enumerate(TRUE):
        row = d.loc[f"r{m}/follower"]
        assert row["status"] == "ok" and row["vehicle_type"] == "AV" and row["run_id"] == f"r{m}"
        got = row[["tau_s", "beta_per_s", "s0_m", "T_s", "v_free_mps"]].to_numpy(float)
        assert np.all(np.abs(got - true) / true < 0.02), (got, true)
    assert d.loc["r0/leader", "status"] == "no_leader"


def test_feet_and_front_spacing_give_the_same_table():
    runs = _signals(60.0)
    si, _ = pairs_to_table(_long(runs, drop=("x_leader",)), spacing="net")
    ft = _long(runs, drop=("x_leader",))
    ft[["x_follower", "v_follower", "v_leader", "spacing"]] /= 0.3048
    feet, notes = pairs_to_table(ft, units="ft", spacing="net")
    np.testing.assert_allclose(feet[["position_m", "speed_mps"]], si[["position_m", "speed_mps"]], rtol=1e-12)
    assert any("0.3048" in n for n in notes)
    front = _long(runs, drop=("x_leader",)).assign(spacing=lambda d: d.spacing + 5.0)
    fr, _ = pairs_to_table(front, spacing="front")
    np.testing.assert_allclose(fr.position_m, si.position_m, rtol=1e-12)


def test_positions_from_speed_and_dt_when_there_is_no_time_or_position(tmp_path):
    r = _signals(60.0)["r0"]
    raw = r[["v_follower", "v_leader", "spacing"]]
    src = tmp_path / "p.csv"
    raw.to_csv(src, index=False)
    with pytest.raises(GsomError, match="no time column.*--dt-s"):
        import_pairs(src)
    df, rep = import_pairs(src, dt_s=0.1)
    f = df[df.vehicle_id == "p/follower"]
    assert f.time_s.iloc[-1] == pytest.approx(0.1 * (len(r) - 1))
    assert any("trapezoidal integral" in n for n in rep.notes)
    gap = df[df.vehicle_id == "p/leader"].position_m.to_numpy() - f.position_m.to_numpy() - 5.0
    np.testing.assert_allclose(gap, r.spacing, atol=1e-9)


def test_net_gap_with_zero_length_points(tmp_path):
    r = _signals(60.0)["r0"].drop(columns="x_leader")
    df, _ = pairs_to_table(r, leader_length_m=0.0)
    lead = df[df.vehicle_id.str.endswith("leader")]
    assert (lead.length_m == 0).all()
    np.testing.assert_allclose(
        lead.position_m.to_numpy() - df[df.vehicle_id.str.endswith("follower")].position_m, r.spacing, atol=1e-9
    )


@pytest.mark.parametrize(
    "mutate, kw, match",
    [
        (lambda d: d.drop(columns="v_leader"), {}, r"no column for \['v_leader'\].*--v-leader-col"),
        (lambda d: d.drop(columns=["spacing", "x_leader"]), {}, "neither both positions"),
        (
            lambda d: d.assign(spacing=["a"] + list(d.spacing[1:])),
            {},
            r"row 0: column 'spacing' is not a number \('a'",
        ),
        (lambda d: d, {"dt_s": 0.5}, r"--dt-s 0.5 disagrees with the time column 't'"),
        (lambda d: d, {"units": "km"}, "units 'km'"),
    ],
)
def test_bad_files_name_the_column_and_the_fix(mutate, kw, match):
    with pytest.raises(GsomError, match=match):
        pairs_to_table(mutate(_signals(30.0)["r0"]), **kw)


def test_import_refuses_out_equal_to_input(tmp_path, capsys):
    src = tmp_path / "p.csv"
    _signals(30.0)["r0"].to_csv(src, index=False)
    before = src.read_bytes()
    assert main(["import-pairs", str(src), "--layout", "long", "--out", str(src)]) == 2
    assert "refusing to overwrite an input" in capsys.readouterr().err and src.read_bytes() == before


def test_real_pair_files_import(tmp_path):
    oa = data_path("openacc_astazero_pairs", "oa_pair_040719_platoon7_f2_Tesla_Model3.csv.gz")
    df, rep = import_pairs(oa)  # SI, leader_length column 0: positions give the net gap
    assert df.vehicle_id.nunique() == 2 and "positions as given" in rep.notes
    ng = sorted(data_path("ngsim_i80_cf_pairs", "train").glob("*.csv"))[0]
    df, _ = import_pairs(ng, units="ft")  # (feet for both positions and speeds agree with each other: only
    # the magnitudes could tell, and congested I-80 at <= 52 ft/s is a plausible speed in m/s too)
    assert df.speed_mps.max() < 30
