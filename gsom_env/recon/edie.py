"""Exact Edie reconstruction of Lagrangian trajectories on Euclidean space-time cells.

For cell (j, i) = [t_j, t_{j+1}) x [x_i, x_{i+1}) with area |A| = dt_j dx_i (s m), Edie's
generalised definitions are

    rho_ji = sum_k T_jik / |A|          (veh/m; T_jik: time vehicle k spends in the cell, s)
    q_ji   = sum_k X_jik / |A|          (veh/s; X_jik: distance vehicle k covers in it, m)
    v_ji   = q_ji / rho_ji = sum X / sum T   (m/s; undefined where no vehicle was seen)

Between two consecutive samples of one vehicle the trajectory is taken as linear (the only
assumption; the sampled trajectory itself is piecewise linear, so the result is exact for it):
each sample-to-sample segment is split at every cell boundary it crosses, in time and in space,
and each piece adds its duration and signed distance to its own cell. No midpoint rule, no
sample counting.

Arrays are indexed [time, space] = (n_t, n_x): a *row* is one time slab. On a ring of length L
positions are taken modulo L (inputs may be unwrapped); L / dx need not be an integer: the last
cell is shorter and its area says so. On an open road, parts of a trajectory outside the grid
are ignored.

The per-vehicle per-cell X_jik, T_jik (needed for the cell attribute omega, DESIGN 2.5, and the
data-driven mapping, 2.7) come back in sparse (COO) form.

The hot loop is compiled (numba); ``tests/recon/reference.py`` holds the slow reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from numba import njit

__all__ = [
    "EdieGrid",
    "PerVehicleCells",
    "EdieCells",
    "edie_cells",
    "reconstruct",
    "unwrap_ring_positions",
    "CELL_COLUMNS",
    "memory_estimate",
]

CELL_COLUMNS = ("t0_s", "t1_s", "x0_m", "x1_m", "density_vpm", "flow_vps", "speed_mps", "n_vehicles")
# memory per grid cell (four accumulators + temporaries; measured 38 B), per written (occupied)
# cell (a cells-table row and its frame; measured ~100 B) and per per-vehicle cell run (five
# arrays and their merge); +56 B per grid cell for the cell attribute omega (six bincounts)
GRID_BYTES_PER_CELL = 48.0
ROW_BYTES = 160.0
RUN_BYTES = 96.0
OMEGA_BYTES_PER_CELL = 56.0


@dataclass(frozen=True)
class EdieGrid:
    """Cell edges: ``t_edges_s`` (n_t + 1,), ``x_edges_m`` (n_x + 1,), optional ring length.

    On a ring the space edges must run from 0 to ``ring_length_m``.
    """

    t_edges_s: np.ndarray
    x_edges_m: np.ndarray
    ring_length_m: float | None = None

    def __post_init__(self):
        for name in ("t_edges_s", "x_edges_m"):
            e = np.asarray(getattr(self, name), dtype=np.float64)
            if e.ndim != 1 or e.size < 2 or not np.all(np.isfinite(e)) or np.any(np.diff(e) <= 0):
                raise ValueError(f"EdieGrid.{name} must be >= 2 finite, strictly increasing edges")
            object.__setattr__(self, name, np.ascontiguousarray(e))
        if self.ring_length_m is not None:
            L = float(self.ring_length_m)
            if not L > 0:
                raise ValueError(f"ring_length_m must be > 0, got {L}")
            if abs(self.x_edges_m[0]) > 1e-12 or abs(self.x_edges_m[-1] - L) > 1e-9 * L:
                raise ValueError("on a ring the space edges must run from 0 to ring_length_m")
            object.__setattr__(self, "ring_length_m", L)

    @classmethod
    def regular(
        cls,
        *,
        dx_m: float,
        dt_s: float,
        t0_s: float,
        t1_s: float,
        x0_m: float = 0.0,
        x1_m: float | None = None,
        ring_length_m: float | None = None,
    ) -> EdieGrid:
        """Cells of dx x dt from (t0, x0); the last row/column is shorter if the span is not a multiple."""
        from ..limits import require_grid
        from ..validate import number

        dx_m = number(dx_m, "cell length dx_m", lo=0, lo_open=True)
        dt_s = number(dt_s, "cell duration dt_s", lo=0, lo_open=True)
        if ring_length_m is not None:
            x0_m, x1_m = 0.0, number(ring_length_m, "ring_length_m", lo=0, lo_open=True)
        if x1_m is None:
            raise ValueError("x1_m is required on an open road")
        t0_s, t1_s = number(t0_s, "t0_s"), number(t1_s, "t1_s")
        x0_m, x1_m = number(x0_m, "x0_m"), number(x1_m, "x1_m")
        from ..limits import grid_cells

        n_t, n_x = grid_cells(t1_s - t0_s, dt_s), grid_cells(x1_m - x0_m, dx_m)
        require_grid(
            (n_t, n_x),
            GRID_BYTES_PER_CELL,
            f"an Edie grid of dx {dx_m:g} m x dt {dt_s:g} s",
            "use larger cells (--dx-m, --dt-s)",
        )
        return cls(_edges(t0_s, t1_s, dt_s), _edges(x0_m, x1_m, dx_m), ring_length_m)

    @property
    def shape(self) -> tuple[int, int]:
        return self.t_edges_s.size - 1, self.x_edges_m.size - 1

    @property
    def area(self) -> np.ndarray:
        """Cell areas dt_j dx_i (s m), shape (n_t, n_x)."""
        return np.outer(np.diff(self.t_edges_s), np.diff(self.x_edges_m))


def _edges(a: float, b: float, step: float) -> np.ndarray:
    if not b > a:
        raise ValueError(f"empty range [{a}, {b}]")
    n = int(np.floor((b - a) / step * (1 + 1e-12)))
    edges = a + step * np.arange(n + 1)
    if b - edges[-1] > 1e-9 * step:
        edges = np.append(edges, b)
    else:
        edges[-1] = b
    return edges


@dataclass(frozen=True)
class PerVehicleCells:
    """Sparse per-vehicle per-cell totals: entry e is vehicle ``vehicle_ids[vehicle[e]]`` in cell
    (``t_index[e]``, ``x_index[e]``) for ``time_s[e]`` s over ``distance_m[e]`` m (T_jik, X_jik)."""

    t_index: np.ndarray
    x_index: np.ndarray
    vehicle: np.ndarray
    time_s: np.ndarray
    distance_m: np.ndarray
    vehicle_ids: np.ndarray

    def __len__(self) -> int:
        return self.t_index.size


@dataclass(frozen=True)
class EdieCells:
    """Edie totals on a grid. ``total_time_s`` and ``total_distance_m`` are (n_t, n_x)."""

    grid: EdieGrid
    total_time_s: np.ndarray
    total_distance_m: np.ndarray
    n_vehicles: np.ndarray
    per_vehicle: PerVehicleCells | None = None

    @property
    def density_vpm(self) -> np.ndarray:
        return self.total_time_s / self.grid.area

    @property
    def flow_vps(self) -> np.ndarray:
        return self.total_distance_m / self.grid.area

    @property
    def speed_mps(self) -> np.ndarray:
        """Space-mean speed sum X / sum T; NaN in cells no vehicle visited."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(
                self.total_time_s > 0,
                self.total_distance_m / np.where(self.total_time_s > 0, self.total_time_s, 1.0),
                np.nan,
            )

    def to_frame(self, *, occupied_only: bool = True, extra: dict | None = None) -> pd.DataFrame:
        """The cells table of DESIGN 4 (SI units), one row per cell, time-major. With
        ``occupied_only`` (default) only the cells a vehicle visited are materialised, so the
        memory is per occupied cell, not per grid cell."""
        n_t, n_x = self.grid.shape
        te, xe = self.grid.t_edges_s, self.grid.x_edges_m
        tot_t = self.total_time_s.ravel()
        idx = np.flatnonzero(tot_t > 0) if occupied_only else np.arange(n_t * n_x)
        jj, ii = idx // n_x, idx % n_x
        area = (te[jj + 1] - te[jj]) * (xe[ii + 1] - xe[ii])
        tt, xx = tot_t[idx], self.total_distance_m.ravel()[idx]
        with np.errstate(invalid="ignore", divide="ignore"):
            speed = np.where(tt > 0, xx / np.where(tt > 0, tt, 1.0), np.nan)
        df = pd.DataFrame(
            {
                "t0_s": te[jj],
                "t1_s": te[jj + 1],
                "x0_m": xe[ii],
                "x1_m": xe[ii + 1],
                "density_vpm": tt / area,
                "flow_vps": xx / area,
                "speed_mps": speed,
                "n_vehicles": self.n_vehicles.ravel()[idx],
            }
        )
        for name, values in (extra or {}).items():
            df[name] = np.asarray(values).ravel()[idx]
        if self.grid.ring_length_m is not None:
            df.attrs["ring_length_m"] = self.grid.ring_length_m
        return df


@njit(cache=True)
def _edie_kernel(
    veh, t, x, t_edges, x_edges, ring_length, max_gap, tot_t, tot_x, n_veh, last_veh, run_j, run_i, run_k, run_t, run_x
):  # pragma: no cover - compiled
    n_t = t_edges.size - 1
    n_x = x_edges.size - 1
    ring = ring_length > 0.0
    L = ring_length
    cap = run_j.size
    nr = 0
    cur_k = -1
    cur_j = -1
    cur_i = -1
    acc_t = 0.0
    acc_x = 0.0
    for s in range(t.size - 1):
        if veh[s + 1] != veh[s]:
            continue
        ta = t[s]
        tb = t[s + 1]
        if not (tb > ta) or tb - ta > max_gap:
            continue
        if tb <= t_edges[0] or ta >= t_edges[n_t]:
            continue
        xa = x[s]
        v = (x[s + 1] - xa) / (tb - ta)
        tc = ta if ta > t_edges[0] else t_edges[0]
        j = np.searchsorted(t_edges, tc, side="right") - 1
        xc = xa + v * (tc - ta)
        base = 0.0
        if ring:
            lap = np.floor(xc / L)
            xr = xc - lap * L
            if v < 0.0:
                i = np.searchsorted(x_edges, xr, side="left") - 1
                if i < 0:
                    i = n_x - 1
                    lap -= 1.0
            else:
                i = np.searchsorted(x_edges, xr, side="right") - 1
                if i >= n_x:
                    i = 0
                    lap += 1.0
            base = lap * L
        else:
            if v < 0.0:
                i = np.searchsorted(x_edges, xc, side="left") - 1
            else:
                i = np.searchsorted(x_edges, xc, side="right") - 1
        k = veh[s]
        while True:
            t_end = tb
            hit = 0
            if t_edges[j + 1] < t_end:
                t_end = t_edges[j + 1]
                hit = 1
            xbnd = 0.0
            if v > 0.0 and (ring or i < n_x):
                xbnd = base + x_edges[i + 1]
                tx = ta + (xbnd - xa) / v
                if tx < t_end:
                    t_end = tx
                    hit = 2
            elif v < 0.0 and (ring or i > -1):
                xbnd = base + x_edges[i]
                tx = ta + (xbnd - xa) / v
                if tx < t_end:
                    t_end = tx
                    hit = 2
            xn = xbnd if hit == 2 else xa + v * (t_end - ta)
            dtp = t_end - tc
            if dtp > 0.0 and i >= 0 and i < n_x:
                dxp = xn - xc
                tot_t[j, i] += dtp
                tot_x[j, i] += dxp
                if last_veh[j, i] != k:
                    last_veh[j, i] = k
                    n_veh[j, i] += 1
                if k == cur_k and j == cur_j and i == cur_i:
                    acc_t += dtp
                    acc_x += dxp
                else:
                    if cur_k >= 0:
                        if nr < cap:
                            run_j[nr] = cur_j
                            run_i[nr] = cur_i
                            run_k[nr] = cur_k
                            run_t[nr] = acc_t
                            run_x[nr] = acc_x
                        nr += 1
                    cur_k = k
                    cur_j = j
                    cur_i = i
                    acc_t = dtp
                    acc_x = dxp
            tc = t_end
            xc = xn
            if hit == 0:
                break
            if hit == 1:
                j += 1
                if j >= n_t:
                    break
            elif v > 0.0:
                i += 1
                if ring and i == n_x:
                    i = 0
                    base += L
            else:
                i -= 1
                if ring and i < 0:
                    i = n_x - 1
                    base -= L
    if cur_k >= 0:
        if nr < cap:
            run_j[nr] = cur_j
            run_i[nr] = cur_i
            run_k[nr] = cur_k
            run_t[nr] = acc_t
            run_x[nr] = acc_x
        nr += 1
    return nr


def edie_cells(
    vehicle: np.ndarray,
    time_s: np.ndarray,
    position_m: np.ndarray,
    grid: EdieGrid,
    *,
    max_gap_s: float | None = None,
    per_vehicle: bool = False,
    vehicle_ids: np.ndarray | None = None,
) -> EdieCells:
    """Exact Edie totals from sample arrays sorted by (vehicle, time).

    Args:
        vehicle: integer vehicle code per sample (consecutive samples of one vehicle adjacent).
        time_s, position_m: sample times and positions (unwrapped or wrapped on a ring; on a
            ring wrapped positions must be unwrapped first, see :func:`unwrap_ring_positions`).
        grid: the cells.
        max_gap_s: a sample-to-sample interval longer than this is not interpolated (the
            vehicle was not observed in between); None means no limit.
        per_vehicle: also return the sparse per-vehicle per-cell T_jik, X_jik.
        vehicle_ids: ids reported in ``per_vehicle.vehicle_ids`` (default: the codes).
    """
    veh = np.ascontiguousarray(vehicle, dtype=np.int64)
    t = np.ascontiguousarray(time_s, dtype=np.float64)
    x = np.ascontiguousarray(position_m, dtype=np.float64)
    if not (veh.shape == t.shape == x.shape) or veh.ndim != 1:
        raise ValueError(
            f"vehicle, time_s and position_m must be 1-D of equal length, got {veh.shape}, {t.shape}, {x.shape}"
        )
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
        raise ValueError("time_s and position_m must be finite; validate the trajectory table first")
    n_t, n_x = grid.shape
    tot_t = np.zeros((n_t, n_x))
    tot_x = np.zeros((n_t, n_x))
    n_veh = np.zeros((n_t, n_x), dtype=np.int64)
    last = np.full((n_t, n_x), -1, dtype=np.int64)
    gap = np.inf if max_gap_s is None else float(max_gap_s)
    L = 0.0 if grid.ring_length_m is None else grid.ring_length_m
    cap = (4 * (int(veh.max()) + 1 if veh.size else 1) + t.size // 4) if per_vehicle else 0
    runs = [np.empty(cap, np.int64) for _ in range(3)] + [np.empty(cap) for _ in range(2)]
    args = (veh, t, x, grid.t_edges_s, grid.x_edges_m, L, gap)
    nr = _edie_kernel(*args, tot_t, tot_x, n_veh, last, *runs)
    pv = None
    if per_vehicle:
        if nr > cap:  # rare: many short runs; redo with the exact size
            tot_t[:] = 0.0
            tot_x[:] = 0.0
            n_veh[:] = 0
            last[:] = -1
            runs = [np.empty(nr, np.int64) for _ in range(3)] + [np.empty(nr) for _ in range(2)]
            _edie_kernel(*args, tot_t, tot_x, n_veh, last, *runs)
        rj, ri, rk, rt, rx = (r[:nr] for r in runs)
        key = (rk * n_t + rj) * n_x + ri
        if np.any(np.diff(key) <= 0):  # a vehicle re-entered a cell: merge its runs
            uniq, inv = np.unique(key, return_inverse=True)
            rt = np.bincount(inv, weights=rt)
            rx = np.bincount(inv, weights=rx)
            ri = (uniq % n_x).astype(np.int64)
            rj = ((uniq // n_x) % n_t).astype(np.int64)
            rk = (uniq // (n_x * n_t)).astype(np.int64)
        ids = np.arange(int(veh.max()) + 1) if vehicle_ids is None else np.asarray(vehicle_ids)
        pv = PerVehicleCells(rj, ri, rk, rt, rx, ids)
    return EdieCells(grid, tot_t, tot_x, n_veh, pv)


def unwrap_ring_positions(vehicle: np.ndarray, position_m: np.ndarray, ring_length_m: float) -> np.ndarray:
    """Undo wrapping to [0, L): a backward jump of more than L / 2 between consecutive samples of
    a vehicle adds one lap. Positions already unwrapped come back unchanged."""
    pos = np.asarray(position_m, dtype=np.float64)
    veh = np.asarray(vehicle)
    d = np.diff(pos)
    same = veh[1:] == veh[:-1]
    laps = np.where(same & (d < -0.5 * ring_length_m), 1.0, 0.0) - np.where(same & (d > 0.5 * ring_length_m), 1.0, 0.0)
    csum = np.concatenate([[0.0], np.cumsum(laps)])
    # restart the lap count at each vehicle's first sample
    starts = np.concatenate([[True], ~same])
    start_val = np.maximum.accumulate(np.where(starts, np.arange(pos.size), 0))
    return pos + ring_length_m * (csum - csum[start_val])


def cell_crossings(codes: np.ndarray, time_s: np.ndarray, position_m: np.ndarray, dx_m: float, dt_s: float) -> float:
    """Upper bound on the pieces the kernel cuts the trajectories into: per sample-to-sample
    segment of one vehicle, 1 + |dx| / dx_m + dt / dt_s (the cell boundaries it can cross). It
    bounds the kernel's work, the occupied cells and the per-vehicle cell runs."""
    same = codes[1:] == codes[:-1]
    dxs = np.abs(np.diff(position_m))[same]
    dts = np.abs(np.diff(time_s))[same]
    return float(np.sum(1.0 + dxs / dx_m + dts / dt_s)) + float(codes.size)


def memory_estimate(n_t: float, n_x: float, crossings: float, *, per_vehicle: bool, omega: bool = False) -> float:
    """Bytes a reconstruction needs (peak): the grid, the occupied cells written (at most
    min(cells, crossings)) and, with ``per_vehicle``, the cell runs (at most ``crossings``)."""
    cells = float(n_t) * float(n_x)
    need = cells * (GRID_BYTES_PER_CELL + (OMEGA_BYTES_PER_CELL if omega else 0.0))
    need += min(cells, crossings) * ROW_BYTES
    if per_vehicle:
        need += crossings * RUN_BYTES
    return need


def reconstruct(
    df: pd.DataFrame,
    *,
    dx_m: float,
    dt_s: float,
    ring_length_m: float | None = None,
    t0_s: float | None = None,
    t1_s: float | None = None,
    x0_m: float | None = None,
    x1_m: float | None = None,
    lane: int | None = None,
    max_gap_s: float | str | None = "auto",
    per_vehicle: bool = False,
) -> EdieCells:
    """Edie cells of a (validated) trajectory table.

    The grid starts at the first sample time (or ``t0_s``) and ends at the last (or ``t1_s``).
    On a ring (``ring_length_m`` given or in ``df.attrs``) it covers [0, L); on an open road it
    covers [min, max] of the positions unless ``x0_m``/``x1_m`` are given. ``lane`` restricts
    to the rows of one ``lane_id``. ``max_gap_s="auto"`` is 2.5 x the median sampling interval,
    so a vehicle that leaves a lane and comes back is not interpolated across its absence.
    """
    if lane is not None:
        if "lane_id" not in df:
            raise ValueError("lane given but the trajectory table has no lane_id column")
        df = df[df["lane_id"] == lane]
        if len(df) == 0:
            raise ValueError(f"no samples in lane {lane}")
    L = ring_length_m if ring_length_m is not None else df.attrs.get("ring_length_m")
    codes, ids = pd.factorize(df["vehicle_id"], sort=False)
    t = df["time_s"].to_numpy(np.float64)
    x = df["position_m"].to_numpy(np.float64)
    if L is not None:
        x = unwrap_ring_positions(codes, x, float(L))
    gap: float | None
    if max_gap_s == "auto":
        same = codes[1:] == codes[:-1]
        dts = np.diff(t)[same]
        dts = dts[dts > 0]
        gap = 2.5 * float(np.median(dts)) if dts.size else None
    else:
        gap = None if max_gap_s is None else float(max_gap_s)
    from ..limits import grid_cells, require_memory
    from ..validate import number

    dx_m = number(dx_m, "cell length dx_m", lo=0, lo_open=True)
    dt_s = number(dt_s, "cell duration dt_s", lo=0, lo_open=True)
    lo_t = float(t.min()) if t0_s is None else float(t0_s)
    hi_t = float(t.max()) if t1_s is None else float(t1_s)
    lo_x = float(np.min(x)) if x0_m is None else float(x0_m)
    hi_x = float(np.max(x)) if x1_m is None else float(x1_m)
    span_x = float(L) if L is not None else hi_x - lo_x
    n_t, n_x = grid_cells(hi_t - lo_t, dt_s), grid_cells(span_x, dx_m)
    crossings = cell_crossings(codes, t, x, dx_m, dt_s)
    need = memory_estimate(n_t, n_x, crossings, per_vehicle=per_vehicle, omega=per_vehicle)
    require_memory(
        need,
        f"reconstructing on cells of dx {dx_m:g} m x dt {dt_s:g} s ({n_t:.4g} x {n_x:.4g} grid, up to "
        f"{min(n_t * n_x, crossings):.3g} occupied cells{', per-vehicle cell runs' if per_vehicle else ''})",
        "use larger cells (--dx-m, --dt-s)",
    )
    grid = EdieGrid.regular(
        dx_m=dx_m,
        dt_s=dt_s,
        t0_s=float(t.min()) if t0_s is None else t0_s,
        t1_s=float(t.max()) if t1_s is None else t1_s,
        x0_m=float(np.min(x)) if x0_m is None else x0_m,
        x1_m=float(np.max(x)) if x1_m is None else x1_m,
        ring_length_m=None if L is None else float(L),
    )
    return edie_cells(codes, t, x, grid, max_gap_s=gap, per_vehicle=per_vehicle, vehicle_ids=np.asarray(ids))
