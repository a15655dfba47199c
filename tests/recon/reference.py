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
