"""How good and how identifiable a calibrated car-following fit (OVM or IDM) is, per vehicle
(DESIGN 2.2 diagnostics).

For the best parameters p* (J* = J(p*)) of each pair:

- **bound flags**: parameter i is *at a bound* when it lies within ``BOUND_FRACTION`` (1 %) of
  the searched range of its lower or upper bound; ``at_bound`` lists them by drivers-table column
  (``"tau_s:upper"``),
  ``n_at_bound`` counts them. A parameter on a bound is not identified by the data (the search
  would have gone further);
- **local sensitivity** of J to each parameter: the relative increase of J when the parameter
  alone moves by delta_i = 1 % of its searched range, averaged over the directions that stay in
  the box,

      sens_i = mean_{+-} (J(p* +- delta_i e_i) - J*) / J*     (dimensionless),

  small values (below ~1e-3) mean J hardly notices the parameter: it is not identified;
- **variance-normalised errors** next to the paper's E_s / E_v (which divide by sum s^2 and so
  look small for any signal far from zero):

      E_s_var_pct = sum_j (s_hat_j - s_j)^2 / sum_j (s_j - mean s)^2 x 100 %    (= (1 - R^2) x 100)

  and E_v_var_pct likewise; ``rmse_s_m`` and ``rmse_v_mps`` are the root-mean-square errors.

All sums run over the samples of J (j = 1..n-1); everything is one batched rollout call. The
columns are the law's (``sens_tau_s`` .. for OVM, ``sens_v_free_mps``, ``sens_T_s``, ``sens_s0_m``,
``sens_a_mps2``, ``sens_b_mps2`` for IDM).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .calibrate import ATOL_REL, j_scale, law_layout, objectives, param_bounds, rollout, row_sum
from .pairing import PairSet

__all__ = ["fit_quality", "BOUND_FRACTION", "SENSITIVITY_STEP", "PARAM_COLUMNS"]

PARAM_COLUMNS = law_layout("ovm").columns  # OVM's: tau_s, beta_per_s, s0_m, T_s, v_free_mps
BOUND_FRACTION = 0.01
SENSITIVITY_STEP = 0.01


def _bound_flags(params: np.ndarray, bounds: np.ndarray, columns) -> tuple[list[str], np.ndarray]:
    lo, hi = bounds[:, :, 0], bounds[:, :, 1]
    tol = BOUND_FRACTION * (hi - lo)
    low = params - lo <= tol
    high = hi - params <= tol
    flags = []
    for m in range(params.shape[0]):
        parts = [
            f"{columns[i]}:{'lower' if low[m, i] else 'upper'}" for i in range(len(columns)) if low[m, i] or high[m, i]
        ]
        flags.append(",".join(parts))
    return flags, (low | high).sum(axis=1)


def _sensitivity(pairs: PairSet, params: np.ndarray, objective: np.ndarray, bounds: np.ndarray, law) -> np.ndarray:
    M, D = params.shape
    lo, hi = bounds[:, :, 0], bounds[:, :, 1]
    step = SENSITIVITY_STEP * (hi - lo)
    trial = np.repeat(params[:, None, :], 2 * D, axis=1)
    for i in range(D):
        trial[:, 2 * i, i] = params[:, i] + step[:, i]
        trial[:, 2 * i + 1, i] = params[:, i] - step[:, i]
    inside = (trial >= lo[:, None, :] - 1e-12) & (trial <= hi[:, None, :] + 1e-12)
    ok = inside.all(axis=2)
    j = objectives(pairs, np.clip(trial, lo[:, None, :], hi[:, None, :]), law)
    denom = np.maximum(objective, ATOL_REL * j_scale(pairs))[:, None]
    rel = np.where(ok, (j - objective[:, None]) / denom, np.nan).reshape(M, D, 2)
    with np.errstate(invalid="ignore"):
        cnt = np.isfinite(rel).sum(axis=2)
        return np.where(cnt > 0, np.nansum(rel, axis=2) / np.maximum(cnt, 1), np.nan)


def _errors(pairs: PairSet, params: np.ndarray, law) -> dict[str, np.ndarray]:
    x, v = rollout(pairs, params, law)
    mask = pairs.mask.copy()
    mask[:, 0] = False
    cnt = mask.sum(axis=1)
    s = pairs.gap_m
    s_hat = pairs.leader_x_m - x - pairs.leader_length_m[:, None]
    vv = pairs.follower_v_mps
    out = {}
    for name, a, b in (("s", s_hat, s), ("v", v, vv)):
        err = row_sum((a - b) ** 2, mask)
        mean = row_sum(b, mask) / np.maximum(cnt, 1)
        var = row_sum((b - mean[:, None]) ** 2, mask)
        out[f"E_{name}_var_pct"] = np.where(var > 0, err / np.where(var > 0, var, 1) * 100, np.inf)
        out[f"rmse_{name}"] = np.sqrt(err / np.maximum(cnt, 1))
    return {
        "E_s_var_pct": out["E_s_var_pct"],
        "E_v_var_pct": out["E_v_var_pct"],
        "rmse_s_m": out["rmse_s"],
        "rmse_v_mps": out["rmse_v"],
    }


def fit_quality(pairs: PairSet, params: np.ndarray, objective: np.ndarray, law: str = "ovm") -> pd.DataFrame:
    """One row per pair: ``at_bound``, ``n_at_bound``, ``sens_<param>``, ``E_s_var_pct``,
    ``E_v_var_pct``, ``rmse_s_m``, ``rmse_v_mps`` (module doc), for ``params`` (M, D) of ``law``."""
    params = np.asarray(params, dtype=np.float64)
    objective = np.asarray(objective, dtype=np.float64)
    columns = law_layout(law).columns
    bounds = np.stack([param_bounds(dt, law) for dt in pairs.dt_s])
    flags, n_at = _bound_flags(params, bounds, columns)
    sens = _sensitivity(pairs, params, objective, bounds, law)
    out = pd.DataFrame({"vehicle_id": pairs.follower_id, "at_bound": flags, "n_at_bound": n_at})
    for i, name in enumerate(columns):
        out[f"sens_{name}"] = sens[:, i]
    for k, v in _errors(pairs, params, law).items():
        out[k] = v
    return out
