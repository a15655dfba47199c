"""Slow, obviously-correct Edie reference: per segment, collect every boundary-crossing time,
split there, and put each piece in the cell that contains its midpoint."""

import bisect
import math


def edie_reference(samples, t_edges, x_edges, ring_length=None, max_gap=math.inf):
    """samples: dict vehicle -> list of (t, x) sorted by t. Returns (T, X, per_vehicle) where T, X are
    dicts (j, i) -> total and per_vehicle is a dict (j, i, vehicle) -> (T, X)."""
    T, X, PV = {}, {}, {}
    n_x = len(x_edges) - 1
    for veh, pts in samples.items():
        for (ta, xa), (tb, xb) in zip(pts[:-1], pts[1:]):
            if not tb > ta or tb - ta > max_gap:
                continue
            v = (xb - xa) / (tb - ta)
            cuts = {ta, tb}
            cuts.update(te for te in t_edges if ta < te < tb)
            if v != 0:
                lo, hi = min(xa, xb), max(xa, xb)
                if ring_length is None:
                    bounds = x_edges
                else:
                    laps = range(math.floor(lo / ring_length) - 1, math.floor(hi / ring_length) + 2)
                    bounds = [m * ring_length + e for m in laps for e in x_edges]
                for xe in bounds:
                    if lo < xe < hi:
                        tc = ta + (xe - xa) / v
                        if ta < tc < tb:
                            cuts.add(tc)
            cuts = sorted(cuts)
            for t0, t1 in zip(cuts[:-1], cuts[1:]):
                tm = 0.5 * (t0 + t1)
                xm = xa + v * (tm - ta)
                if ring_length is not None:
                    xm = xm % ring_length
                j = bisect.bisect_right(t_edges, tm) - 1
                i = bisect.bisect_right(x_edges, xm) - 1
                if not (0 <= j < len(t_edges) - 1 and 0 <= i < n_x):
                    continue
                dt, dx = t1 - t0, v * (t1 - t0)
                T[(j, i)] = T.get((j, i), 0.0) + dt
                X[(j, i)] = X.get((j, i), 0.0) + dx
                a, b = PV.get((j, i, veh), (0.0, 0.0))
                PV[(j, i, veh)] = (a + dt, b + dx)
    return T, X, PV


def car_following_accel_reference(law, gap, v, vl, p):
    """The car-following laws written out (DESIGN 2.1; Treiber et al. 2000 as Flow's IDMController).
    ``p``: OVM (tau_s, beta_per_s, s0_m, time_gap_s, v_free_mps); IDM (v_free_mps, time_gap_s, s0_m,
    a_mps2, b_mps2, delta)."""
    if law == "ovm":
        tau, beta, s0, T, vf = p
        v_opt = min(max((gap - s0) / T, 0.0), vf)
        return (v_opt - v) / tau + beta * (vl - v)
    v0, T, s0, a, b, delta = p
    s_star = s0 + max(0.0, v * T + v * (v - vl) / (2.0 * math.sqrt(a * b)))
    return a * (1.0 - (max(v, 0.0) / v0) ** delta - (s_star / max(gap, 1e-3)) ** 2)


def pair_objective_reference(law, p, x_f, v_f, x_l, v_l, leader_length, dt):
    """J of DESIGN 2.2 for one pair and one full parameter vector ``p`` of ``law``, one sample at a
    time: the follower starts at the measured (x_f[0], v_f[0]); at sample j - 1 it takes the law's
    acceleration at its simulated gap to the measured leader, then a ballistic step (speed kept >= 0:
    a vehicle that would go backwards stops where its speed reaches 0); J sums (s_hat - s)^2 +
    alpha (v_hat - v)^2 over j = 1..n-1 with alpha = (mean s / max(mean v, 0.1))^2 over all samples.
    Returns (J, simulated positions, simulated speeds)."""
    n = len(x_f)
    gaps = [x_l[j] - x_f[j] - leader_length for j in range(n)]
    alpha = (sum(gaps) / n / max(sum(v_f) / n, 0.1)) ** 2
    x, v = x_f[0], v_f[0]
    xs, vs, J = [x], [v], 0.0
    for j in range(1, n):
        a = car_following_accel_reference(law, x_l[j - 1] - x - leader_length, v, v_l[j - 1], p)
        v_new = v + a * dt
        if v_new < 0.0:
            x, v = x + (v * v / (-2.0 * a) if a < 0.0 else 0.0), 0.0
        else:
            x, v = x + 0.5 * (v + v_new) * dt, v_new
        xs.append(x)
        vs.append(v)
        s_hat = x_l[j] - x - leader_length
        J += (s_hat - gaps[j]) ** 2 + alpha * (v - v_f[j]) ** 2
    return J, xs, vs
