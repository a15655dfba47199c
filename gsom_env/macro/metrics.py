"""Error metrics of a macro prediction against observed Edie fields (DESIGN 2.4).

Three metrics, side by side, for density, speed and flow over the scored cells C:

- the paper's wave-propagation error E_Y, the root mean square of the pointwise relative errors
  (the paper's "relative RMSE")

      E_Y = sqrt((1 / |C|) sum_{c in C} ((Y_hat_c - Y_c) / Y_c)^2) x 100 %   (:func:`rms_relative_error_pct`);

- the mean absolute relative error (1 / |C|) sum_c |Y_hat_c - Y_c| / Y_c x 100 %
  (:func:`pointwise_relative_error_pct`; what this project called E_Y before; never larger than
  the RMS, equal to it only when every cell has the same relative error);

- the relative L2 error ||Y_hat - Y|| / ||Y|| x 100 % (``gsom_env.recon.fd.relative_l2_pct``, written
  once there), which near-empty or near-stopped cells cannot dominate.

Scored cells (:func:`scored_cells`): the rows after the initial condition, cells the data occupy,
whose observed speed is at least ``MIN_SPEED_FOR_ERROR_MPS`` (0.5 m/s; the E_FD floor of
``gsom_env.recon.fd``): E_Y divides by the observed value, and a cell that is almost empty or
almost stopped would otherwise dominate it. Both metrics use the same cells; the count of cells
left out for the floor is reported.
"""

from __future__ import annotations

import numpy as np

from ..recon.fd import MIN_SPEED_FOR_ERROR_MPS, relative_l2_pct

__all__ = ["FIELDS", "field_errors", "pointwise_relative_error_pct", "rms_relative_error_pct", "scored_cells"]

FIELDS = ("density", "speed", "flow")
_ATTR = {"density": "density_vpm", "speed": "speed_mps", "flow": "flow_vps"}


def _relative_errors(predicted, observed) -> np.ndarray:
    p = np.asarray(predicted, dtype=np.float64).ravel()
    o = np.asarray(observed, dtype=np.float64).ravel()
    if p.shape != o.shape:
        raise ValueError(f"predicted and observed differ in size ({p.size} vs {o.size})")
    if o.size and (np.any(o == 0) or not np.all(np.isfinite(o))):
        raise ValueError("relative errors divide by the observed values: give finite, non-zero observations only")
    return (p - o) / np.abs(o)


def pointwise_relative_error_pct(predicted, observed) -> float:
    """Mean absolute relative error mean(|Y_hat - Y| / |Y|) x 100 (all Y != 0); NaN on no values.

    >>> round(pointwise_relative_error_pct([1.1, 1.8], [1.0, 2.0]), 9)   # 10 % and 10 %
    10.0
    """
    r = _relative_errors(predicted, observed)
    return float(np.mean(np.abs(r)) * 100.0) if r.size else float("nan")


def rms_relative_error_pct(predicted, observed) -> float:
    """The paper's E_Y: sqrt(mean(((Y_hat - Y) / Y)^2)) x 100 (all Y != 0); NaN on no values.

    >>> round(rms_relative_error_pct([1.3, 2.0], [1.0, 2.0]), 9)   # 30 % and 0 %: sqrt(0.09 / 2)
    21.213203436
    """
    r = _relative_errors(predicted, observed)
    return float(np.sqrt(np.mean(r * r)) * 100.0) if r.size else float("nan")


def scored_cells(observed, rows=slice(1, None), *, min_speed_mps: float = MIN_SPEED_FOR_ERROR_MPS):
    """(mask of scored cells over ``rows``, count of occupied cells left out for the speed floor).

    ``observed`` is a :class:`~gsom_env.macro.compare.CellFields`."""
    rho = observed.density_vpm[rows]
    v = observed.speed_mps[rows]
    occ = (rho > 0) & np.isfinite(v)
    with np.errstate(invalid="ignore"):
        fast = occ & (v >= min_speed_mps)
    return fast, int(occ.sum() - fast.sum())


def field_errors(observed, predicted, rows=slice(1, None), *, min_speed_mps: float = MIN_SPEED_FOR_ERROR_MPS) -> dict:
    """Both metrics for density, speed and flow on the scored cells of ``rows``.

    Returns ``{"density": {"E_Y_pct" (the paper's, RMS), "mean_abs_pct", "rel_l2_pct"}, "speed": ...,
    "flow": ..., "cells", "cells_below_speed_floor"}``. A predicted cell without a value (NaN: the model left it empty)
    counts as 0 (density, flow) or as the observed speed's opposite error (speed 0).
    """
    mask, slow = scored_cells(observed, rows, min_speed_mps=min_speed_mps)
    out: dict = {}
    for name in FIELDS:
        o = getattr(observed, _ATTR[name])[rows][mask]
        p = np.nan_to_num(getattr(predicted, _ATTR[name])[rows][mask], nan=0.0)
        out[name] = {
            "E_Y_pct": rms_relative_error_pct(p, o),
            "mean_abs_pct": pointwise_relative_error_pct(p, o),
            "rel_l2_pct": relative_l2_pct(p, o),
        }
    out["cells"] = int(mask.sum())
    out["cells_below_speed_floor"] = slow
    return out
