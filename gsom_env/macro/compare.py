"""Macro models against trajectory data: start from the Edie fields of the first cell row, run
forward, compare with the Edie fields of the later rows (paper Sec. 4, DESIGN 2.4).

The ring's Edie grid (n_t rows of dt, n_x cells of dx = L / n_x) is refined by ``sub`` solver
cells per Edie cell. Initial state, at the mid-time of row 0 (whose averages it is): density of
row 0 in every sub-cell of its Edie cell, and the model's attribute: ARZ w = v + p(rho) (the
empty-road speed implied by the observed speed); GSOM either the cell omega from driver
attributes (DESIGN 2.5, ``omega_init="attribute"``, the paper's initial condition) or omega with
V(rho, omega) = the observed speed, the learned FD inverted in omega and clamped to the range it
was fitted on (``"inverted"``); LWR none. Cells row 0 left empty take the nearest occupied cell's
attribute. The solver's averages of density and flow over each row's duration [t_j, t_{j+1}],
averaged over the sub-cells of an Edie cell, are the predicted Edie fields (Edie cells are
averages over their duration, so the comparison is like for like).

Errors on rows 1 .. n_t - 1 (row 0 is the initial condition), on the cells the data occupies
with an observed speed of at least 0.5 m/s (:mod:`.metrics`): the relative L2 error
||pred - obs|| / ||obs|| x 100 %, the paper's E_Y (root mean square of the pointwise relative
errors) and the mean absolute relative error, for density, speed and flow.

Trivial predictors on the same grid, for the models to beat: :func:`constant_prediction` (row 0's
ring means in every cell and row: on a ring the mean density is conserved, so this is the uniform
flow with the observed number of vehicles) and :func:`persistence_prediction` (row 0 held: the
field does not move).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .metrics import FIELDS, field_errors
from .models import MacroModel
from .solver import GSOMSolver

__all__ = [
    "CellFields",
    "constant_prediction",
    "fields_from_cells_table",
    "initial_attribute",
    "invert_omega",
    "macro_errors",
    "persistence_prediction",
    "plot_space_time",
    "predict_fields",
]


@dataclass(frozen=True)
class CellFields:
    """Edie fields on a ring grid, each (n_t, n_x): density (veh/m), speed (m/s), flow (veh/s),
    optional omega; ``t_edges_s`` (n_t + 1,), ``ring_length_m``."""

    density_vpm: np.ndarray
    speed_mps: np.ndarray
    flow_vps: np.ndarray
    t_edges_s: np.ndarray
    ring_length_m: float
    omega: np.ndarray | None = None

    @property
    def shape(self):
        return self.density_vpm.shape

    @property
    def dx_m(self) -> float:
        return self.ring_length_m / self.shape[1]


def fields_from_cells_table(df: pd.DataFrame, ring_length_m: float | None = None) -> CellFields:
    """Rebuild the (n_t, n_x) fields of a cells table (DESIGN 4) on a uniform ring grid."""
    need = ["t0_s", "t1_s", "x0_m", "x1_m", "density_vpm", "flow_vps", "speed_mps"]
    missing = [c for c in need if c not in df]
    if missing:
        raise ValueError(f"cells table lacks {missing}; make it with `gsom-env reconstruct`")
    t_edges = np.unique(np.concatenate([df["t0_s"], df["t1_s"]]))
    x_edges = np.unique(np.concatenate([df["x0_m"], df["x1_m"]]))
    L = float(ring_length_m or df.attrs.get("ring_length_m") or x_edges[-1])
    widths = np.diff(x_edges)
    if abs(x_edges[0]) > 1e-9 or abs(x_edges[-1] - L) > 1e-6 * L or np.ptp(widths) > 1e-6 * widths.mean():
        raise ValueError(
            "the macro comparison needs a ring grid of equal cells covering [0, L): reconstruct with "
            "dx = L / n (e.g. --dx-m for a whole number of cells on the ring)"
        )
    n_t, n_x = t_edges.size - 1, x_edges.size - 1
    j = np.searchsorted(t_edges, df["t0_s"].to_numpy(), side="right") - 1
    i = np.searchsorted(x_edges, df["x0_m"].to_numpy() + 1e-9, side="right") - 1
    out = {}
    for col in ("density_vpm", "speed_mps", "flow_vps") + (("omega",) if "omega" in df else ()):
        a = np.full((n_t, n_x), np.nan if col in ("speed_mps", "omega") else 0.0)
        a[j, i] = df[col].to_numpy(float)
        out[col] = a
    return CellFields(out["density_vpm"], out["speed_mps"], out["flow_vps"], t_edges, L, out.get("omega"))


def _fill_nearest(values: np.ndarray) -> np.ndarray:
    """Replace NaN on a ring by the nearest finite value."""
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    if ok.all():
        return v
    if not ok.any():
        raise ValueError("no cell of the first row has an attribute")
    idx = np.flatnonzero(ok)
    n = v.size
    pos = np.arange(n)
    d = np.abs(pos[:, None] - idx[None, :])
    d = np.minimum(d, n - d)
    return v[idx[np.argmin(d, axis=1)]]


def invert_omega(model: MacroModel, rho, v, n_grid: int = 801) -> np.ndarray:
    """omega with V(rho, omega) = v for each cell, searched over the model's omega range (the
    range its FD was fitted on, so the result is clamped to it): the grid value closest in
    speed, refined linearly between its neighbours."""
    rho = np.asarray(rho, float)
    v = np.asarray(v, float)
    grid = np.linspace(*model.w_range, n_grid)
    speeds = model.speed(np.repeat(rho[:, None], n_grid, axis=1), np.broadcast_to(grid, (rho.size, n_grid)))
    k = np.argmin(np.abs(speeds - v[:, None]), axis=1)
    out = grid[k]
    lo, hi = np.clip(k - 1, 0, n_grid - 1), np.clip(k + 1, 0, n_grid - 1)
    rows = np.arange(rho.size)
    s_lo, s_hi = speeds[rows, lo], speeds[rows, hi]
    slope = (s_hi - s_lo) / np.where(hi > lo, grid[hi] - grid[lo], 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        refined = out + np.where(np.abs(slope) > 1e-12, (v - speeds[rows, k]) / slope, 0.0)
    refined = np.clip(refined, grid[lo], grid[hi])
    return np.where(np.isfinite(v) & np.isfinite(refined), refined, np.nan)


def initial_attribute(
    model: MacroModel, fields: CellFields, row: int = 0, *, omega_init: str = "inverted"
) -> np.ndarray:
    """The model's attribute in every cell of ``row``.

    ARZ: w = v + p(rho). GSOM: ``omega_init="inverted"`` inverts the model's FD so that
    V(rho, omega) equals the observed speed (as ARZ's w does; DESIGN 2.4), ``"attribute"``
    uses the cells' omega (DESIGN 2.5, from driver attributes). LWR: none.
    """
    if model.name == "lwr":
        return np.zeros(fields.shape[1])
    rho, v = fields.density_vpm[row], fields.speed_mps[row]
    if model.name == "arz":
        from .models import ARZPressure

        pres = ARZPressure(**model.info["pressure"])
        return _fill_nearest(v + pres(rho))
    if omega_init == "inverted":
        return _fill_nearest(np.where(rho > 0, invert_omega(model, rho, np.where(rho > 0, v, 0.0)), np.nan))
    if omega_init != "attribute":
        raise ValueError(f"omega_init must be 'inverted' or 'attribute', got {omega_init!r}")
    if fields.omega is None:
        raise ValueError("GSOM with omega_init='attribute' needs the cell omega (reconstruct --drivers)")
    return _fill_nearest(fields.omega[row])


def predict_fields(
    model: MacroModel,
    fields: CellFields,
    *,
    sub: int = 4,
    flux: str = "godunov",
    cfl: float = 0.9,
    omega_init: str = "inverted",
) -> CellFields:
    """Predicted Edie fields (rows 0..n_t-1) from row 0 of ``fields``.

    Row 0's Edie fields are averages over [t_0, t_1], i.e. the state at its mid-time t_0 + dt_0 / 2
    to second order, so the run starts there; predicted row 0 is then the average over
    [t_0 + dt_0 / 2, t_1] (not scored), rows 1.. are averages over their whole duration.
    """
    n_t, n_x = fields.shape
    rho0 = np.repeat(fields.density_vpm[0], sub)
    w0 = np.repeat(initial_attribute(model, fields, omega_init=omega_init), sub)
    solver = GSOMSolver(model, fields.dx_m / sub, flux=flux, cfl=cfl)
    t_start = 0.5 * float(fields.t_edges_s[0] + fields.t_edges_s[1])
    run = solver.run(rho0, w0, fields.t_edges_s[1:], t0_s=t_start)
    rho = run.mean_rho_vpm.reshape(n_t, n_x, sub).mean(axis=2)
    q = run.mean_flow_vps.reshape(n_t, n_x, sub).mean(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        v = np.where(rho > 0, q / np.where(rho > 0, rho, 1.0), np.nan)
    om = run.omega.reshape(n_t, n_x, sub).mean(axis=2) if model.name != "lwr" else None
    return CellFields(rho, v, q, fields.t_edges_s, fields.ring_length_m, om)


def constant_prediction(fields: CellFields, row: int = 0) -> CellFields:
    """Row ``row``'s ring means in every cell of every row: density = mean density (veh/m), flow =
    mean flow, speed = mean flow / mean density (the ring's space-mean speed)."""
    n_t, n_x = fields.shape
    rho = float(np.mean(fields.density_vpm[row]))
    q = float(np.mean(fields.flow_vps[row]))
    v = q / rho if rho > 0 else np.nan
    full = np.ones((n_t, n_x))
    om = None if fields.omega is None else np.full((n_t, n_x), float(np.nanmean(fields.omega[row])))
    return CellFields(rho * full, v * full, q * full, fields.t_edges_s, fields.ring_length_m, om)


def persistence_prediction(fields: CellFields, row: int = 0) -> CellFields:
    """Row ``row`` of every field repeated in every row (nothing moves)."""
    n_t = fields.shape[0]

    def hold(a):
        return None if a is None else np.repeat(a[row : row + 1], n_t, axis=0)

    return CellFields(
        hold(fields.density_vpm),
        hold(fields.speed_mps),
        hold(fields.flow_vps),
        fields.t_edges_s,
        fields.ring_length_m,
        hold(fields.omega),
    )


def macro_errors(observed: CellFields, predicted: CellFields, rows=slice(1, None)) -> dict:
    """Errors (%) of density, speed and flow on the scored cells of ``rows`` (:mod:`.metrics`):
    ``{field}_pct`` the relative L2 error, ``{field}_EY_pct`` the paper's E_Y (root mean square of
    the pointwise relative errors), ``{field}_mean_abs_pct`` their mean absolute value; ``cells``
    scored, ``cells_below_speed_floor`` left out."""
    e = field_errors(observed, predicted, rows)
    out = {f"{k}_pct": e[k]["rel_l2_pct"] for k in FIELDS}
    out.update({f"{k}_EY_pct": e[k]["E_Y_pct"] for k in FIELDS})
    out.update({f"{k}_mean_abs_pct": e[k]["mean_abs_pct"] for k in FIELDS})
    out["cells"] = e["cells"]
    out["cells_below_speed_floor"] = e["cells_below_speed_floor"]
    return out


def plot_space_time(observed: CellFields, predicted: CellFields, path, title: str = "") -> None:
    """Observed vs predicted density (veh/km), speed (km/h), flow (veh/h) in space-time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 2, figsize=(11, 10), sharex=True, sharey=True)
    extent = [0, observed.ring_length_m, observed.t_edges_s[0], observed.t_edges_s[-1]]
    specs = [
        ("density_vpm", 1000, "density (veh/km)", "viridis"),
        ("speed_mps", 3.6, "speed (km/h)", "RdYlGn"),
        ("flow_vps", 3600, "flow (veh/h)", "magma"),
    ]
    for row, (name, scale, label, cmap) in zip(axes, specs):
        o, p = getattr(observed, name) * scale, getattr(predicted, name) * scale
        lo, hi = np.nanpercentile(o, [2, 98])
        for ax, data, which in ((row[0], o, "observed (Edie)"), (row[1], p, "predicted")):
            im = ax.imshow(data, origin="lower", aspect="auto", extent=extent, cmap=cmap, vmin=lo, vmax=hi)
            ax.set_title(f"{label}: {which}")
        fig.colorbar(im, ax=row, label=label)
    for ax in axes[-1]:
        ax.set_xlabel("position on the ring (m)")
    for ax in axes[:, 0]:
        ax.set_ylabel("time (s)")
    if title:
        fig.suptitle(title)
    from ..fileio import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, bbox_inches="tight")
    plt.close(fig)
