"""The streaming reconstruction on its own equals offline Edie of the recorded trajectory, and
its oracle omega equals the cell attribute of DESIGN 2.5 (gsom_env.recon.attribute)."""

import numpy as np
import pandas as pd

from gsom_env.micro.ovm import OVMParams
from gsom_env.micro.ring import RingState, simulate
from gsom_env.micro.trajectory import validate_trajectory
from gsom_env.recon.attribute import DriverTable, cell_omega
from gsom_env.recon.edie import reconstruct
from gsom_env.recon.streaming import StreamingRecon


def test_streaming_rows_equal_offline_edie_and_the_cell_attribute(rng):
    E, N, L, dt = 2, 12, np.array([203.0, 251.0]), 0.1  # 203 / 17 and 251 / 17 leave a shorter last cell
    p = OVMParams.of(
        tau_s=rng.uniform(0.8, 1.5, (E, N)),
        beta_per_s=rng.uniform(0.8, 1.2, (E, N)),
        s0_m=rng.uniform(2, 4, (E, N)),
        time_gap_s=rng.uniform(0.4, 0.8, (E, N)),
        v_free_mps=rng.uniform(12, 20, (E, N)),
        length_m=np.full((E, N), 5.0),
    )
    x0 = np.stack([np.arange(N) * L[e] / N + rng.uniform(-0.5, 0.5, N) for e in range(E)])
    state = RingState(x0, np.full((E, N), 4.0), np.zeros((E, N)))
    sim = simulate(state, p, L, dt, 600)
    omega_L = rng.uniform(0.5, 1.5, (E, N))
    s = StreamingRecon(L, p, dx_m=17.0, cell_dt_s=3.0, dt_s=dt, rows_max=30, omega_L=omega_L)
    for t in range(600):
        s.push(sim.position_m[t], sim.position_m[t + 1], sim.speed_mps[t + 1], sim.accel_mps2[t + 1], sim.accel_mps2[t])
    rec = s.rec
    for e in range(E):
        df = pd.DataFrame(
            {
                "vehicle_id": np.repeat(np.arange(N)[None], 601, 0).T.ravel(),
                "time_s": np.tile(sim.time_s, N),
                "position_m": sim.position_m[:, e].T.ravel(),
                "speed_mps": sim.speed_mps[:, e].T.ravel(),
            }
        )
        df, _ = validate_trajectory(df, ring_length_m=float(L[e]))
        cells = reconstruct(df, dx_m=17.0, dt_s=3.0, t0_s=0.0, t1_s=60.0, per_vehicle=True, max_gap_s=None)
        k = rec.hist_rows[e]
        nc = rec.n_cells[e]
        assert k == 20 and nc == int(np.ceil(L[e] / 17.0))
        np.testing.assert_allclose(rec.hist[e, :k, :nc, 0], cells.density_vpm[:k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(rec.hist[e, :k, :nc, 1], cells.flow_vps[:k], rtol=0, atol=1e-12)
        drivers = DriverTable(p.v_free_mps[e], omega_L[e], p.s0_m[e], p.time_gap_s[e], p.length_m[e])
        om = cell_omega(cells, drivers).omega[:k]
        ok = rec.hist_ok[e, :k, :nc]
        np.testing.assert_allclose(rec.hist[e, :k, :nc, 3][ok], om[ok], rtol=0, atol=1e-9)


def test_the_predicted_cell_speed_ignores_the_cells_own_speeds():
    """recon_error's prediction (omega_pred) uses a completed cell's density and drivers only: scaling
    the vehicles' distances in the cells (their speeds) with their times kept changes the measured
    speed and the oracle omega, never omega_pred."""
    from gsom_env.micro.laws import IDMParams, kernel_params
    from gsom_env.recon.streaming import ReconSpec, complete_row_env, new_recon_arrays, population_fd

    rng = np.random.default_rng(4)
    for params in (
        OVMParams.of(
            tau_s=rng.uniform(0.8, 1.5, (1, 6)),
            beta_per_s=0.9,
            s0_m=rng.uniform(2, 4, (1, 6)),
            time_gap_s=rng.uniform(0.4, 0.9, (1, 6)),
            v_free_mps=rng.uniform(12, 20, (1, 6)),
        ),
        IDMParams.of(
            v_free_mps=rng.uniform(20, 30, (1, 6)),
            time_gap_s=rng.uniform(0.8, 1.5, (1, 6)),
            s0_m=2.0,
            a_mps2=1.0,
            b_mps2=1.5,
        ),
    ):
        rec = new_recon_arrays(1, 6, 4, 3, False, 64)
        rec.n_cells[:] = 4
        law = 0 if isinstance(params, OVMParams) else 1
        rec.pop_fd[:] = population_fd(_one_row(params), 0.2, 64)
        sp = ReconSpec(20.0, 5.0, 0.1, False, True, False, 0.5, law, 0.2)
        kp, length = kernel_params(params), np.asfortranarray(params.length_m)
        controlled = np.zeros((1, 6), dtype=np.bool_, order="F")
        controlled[0, 2] = True  # an AV: the population FD stands in for it
        pos = np.zeros((1, 6), order="F")
        t = rng.uniform(0.5, 2.5, (6, 4)) * (rng.random((6, 4)) < 0.7)
        x = t * rng.uniform(2, 10, (6, 4))
        out = []
        for scale in (1.0, 1.3):
            rec.veh_t[0] = t
            rec.veh_x[0] = x * scale
            rec.t_in_s[:] = sp.cell_dt_s  # no open piece to close
            rec.x_in_m[:] = 0.0
            complete_row_env(0, rec, pos, np.array([80.0]), kp, length, controlled, sp)
            out.append((rec.row_v[0].copy(), rec.row_om[0].copy(), rec.row_om_pred[0].copy(), rec.row_rho[0].copy()))
        (v1, om1, pred1, rho1), (v2, om2, pred2, rho2) = out
        ok = t.sum(axis=0) > 0
        np.testing.assert_allclose(v2[ok], 1.3 * v1[ok], rtol=1e-12)  # the measured speeds moved
        assert np.all(np.abs(om2[ok] - om1[ok]) > 1e-9)  # and so did the oracle attribute
        np.testing.assert_array_equal(pred2, pred1)  # the prediction did not
        np.testing.assert_array_equal(rho2, rho1)


def _one_row(params):
    from gsom_env.micro.laws import law_of_params

    law = law_of_params(params)
    return law.make_params({f: getattr(params, f).ravel() for f in law.fields}, params.length_m.ravel())
