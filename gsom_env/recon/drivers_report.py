"""What a person looks at after ``gsom-env attributes``: a summary (JSON, markdown, a short text
table) of a drivers table and figures of its fits.

- :func:`summarize_drivers`: per-stage status counts; E_s, E_v and their variance-normalised
  versions (median, 90th percentile) over the calibrated vehicles; convergence; parameters on a
  bound (share, per parameter); parameter medians per vehicle type; omega^L and CE; how leaders
  were found and the jerk window used (from ``drivers.attrs["report"]``); the best, median and
  worst fit (ranked by E_s).
- :func:`plot_fits`: measured vs fitted gap and speed of those three vehicles (the rollout of
  :func:`gsom_env.recon.calibrate.rollout` with their parameters).
- :func:`plot_histograms`: the five calibrated parameters (per vehicle type) and the four errors.

The parameters are the law's whose columns the table has (:func:`gsom_env.recon.drivers.law_of_table`:
OVM's ``tau_s .. v_free_mps``, or IDM's ``v_free_mps, T_s, s0_m, a_mps2, b_mps2``).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .calibrate import law_layout

__all__ = ["summarize_drivers", "summary_markdown", "summary_lines", "plot_fits", "plot_histograms", "example_vehicles"]

ERRORS = ("E_s_pct", "E_v_pct", "E_s_var_pct", "E_v_var_pct")
LABELS = {
    "tau_s": "tau (s)",
    "beta_per_s": "beta (1/s)",
    "s0_m": "s0 (m)",
    "T_s": "T (s)",
    "v_free_mps": "V_f (m/s)",
    "a_mps2": "a (m/s^2)",
    "b_mps2": "b (m/s^2)",
    "E_s_pct": "E_s (%)",
    "E_v_pct": "E_v (%)",
    "E_s_var_pct": "E_s / var (%)",
    "E_v_var_pct": "E_v / var (%)",
}


def _law(drivers: pd.DataFrame) -> str:
    from .drivers import law_of_table

    return law_of_table(drivers.columns)


def _label(c: str, law: str) -> str:
    return "v0 (m/s)" if (law, c) == ("idm", "v_free_mps") else LABELS[c]


def _q(s: pd.Series, p: float) -> float:
    s = pd.to_numeric(s, errors="coerce").dropna()
    s = s[np.isfinite(s)]
    return float(np.percentile(s, p)) if len(s) else float("nan")


def example_vehicles(drivers: pd.DataFrame) -> dict[str, object]:
    """The best, median and worst calibrated fits by E_s (vehicle ids)."""
    ok = drivers[(drivers["status"] == "ok") & np.isfinite(pd.to_numeric(drivers["E_s_pct"], errors="coerce"))]
    if not len(ok):
        return {}
    ok = ok.sort_values("E_s_pct", kind="stable")
    return {
        "best": ok["vehicle_id"].iloc[0],
        "median": ok["vehicle_id"].iloc[(len(ok) - 1) // 2],
        "worst": ok["vehicle_id"].iloc[-1],
    }


def summarize_drivers(drivers: pd.DataFrame) -> dict:
    """The summary of a drivers table (module doc) as a JSON-ready dict."""
    ok = drivers[drivers["status"] == "ok"]
    law = _law(drivers)
    cols = law_layout(law).columns
    out: dict = {"law": law, "vehicles": int(len(drivers)), "calibrated": int(len(ok))}
    for stage in ("pair_status", "calib_status", "jerk_status", "status"):
        if stage in drivers:
            out[stage] = {str(k): int(v) for k, v in drivers[stage].value_counts().items()}
    out["errors"] = {e: {"median": _q(ok[e], 50), "p90": _q(ok[e], 90)} for e in ERRORS if e in ok}
    if "converged" in ok and len(ok):
        out["converged_share"] = float(ok["converged"].astype(bool).mean())
    if "n_at_bound" in ok and len(ok):
        out["share_any_param_at_bound"] = float((ok["n_at_bound"] > 0).mean())
        flags = ok["at_bound"].fillna("").astype(str)
        out["at_bound"] = {p: int(flags.str.contains(f"{p}:").sum()) for p in cols}
    by_type = {}
    kinds = ok["vehicle_type"].fillna("unknown") if "vehicle_type" in ok else pd.Series("unknown", index=ok.index)
    for kind, g in ok.groupby(kinds):
        by_type[str(kind)] = {"n": int(len(g)), **{p: _q(g[p], 50) for p in cols}}
    out["parameter_medians_by_type"] = by_type
    jk = drivers[drivers.get("jerk_status", pd.Series(dtype=object)) == "ok"] if "jerk_status" in drivers else ok
    out["jerk"] = {
        "omega_L_median": _q(jk["omega_L"], 50),
        "CE_median_pct": _q(jk["CE_pct"], 50),
        "fit_corr_median": _q(jk["fit_corr"], 50),
    }
    out["report"] = drivers.attrs.get("report", {})
    out["examples"] = {k: str(v) for k, v in example_vehicles(drivers).items()}
    return out


def _f(x, d: int = 3) -> str:
    """``d`` significant digits (small errors stay visible), n/a for missing."""
    return "n/a" if x is None or x != x else f"{x:.{d}g}"


def summary_lines(s: dict) -> list[str]:
    """A short text table of :func:`summarize_drivers` (what the CLI prints)."""
    law = s.get("law", "ovm")
    cols = law_layout(law).columns
    lines = [f"{s['vehicles']} vehicles, {s['calibrated']} calibrated (status ok), {law.upper()}"]
    for stage in ("pair_status", "calib_status", "jerk_status", "status"):
        if stage in s:
            lines.append(f"  {stage:<13}" + ", ".join(f"{k} {v}" for k, v in s[stage].items()))
    rep = s.get("report", {})
    if rep.get("validation"):
        lines.append(f"  validation   {rep['validation']}")
    if "leaders" in rep:
        ld = rep["leaders"]
        lines.append(f"  leaders      {ld['source']} ({ld['pairs']} pairs, {ld['inferred_pairs']} inferred)")
        if "warning" in ld:
            lines.append(f"  warning      {ld['warning']}")
    jw = rep.get("jerk_window", {})
    if "used_s" in jw:
        lines.append(
            f"  jerk window  {jw['used_s']:g} s ({jw['samples']} samples at dt = {jw['dt_s']:g} s)"
            + (f"; WIDENED from {jw['requested_s']:g} s" if jw.get("widened") else "")
        )
    if s.get("errors"):
        lines.append(f"  {'error':<13}{'median':>9}{'p90':>9}")
        for e, v in s["errors"].items():
            lines.append(f"  {e:<13}{_f(v['median']):>9}{_f(v['p90']):>9}")
    if "share_any_param_at_bound" in s:
        per = ", ".join(f"{p} {n}" for p, n in s["at_bound"].items() if n)
        lines.append(f"  at a bound   {100 * s['share_any_param_at_bound']:.0f} % of fits ({per or 'none'})")
    if "converged_share" in s:
        lines.append(f"  converged    {100 * s['converged_share']:.0f} % of fits")
    if s.get("parameter_medians_by_type"):
        lines.append("  medians      " + " ".join(f"{p:>10}" for p in cols))
        for kind, v in s["parameter_medians_by_type"].items():
            label = f"{kind} ({v['n']})"
            lines.append(f"  {label:<13}" + " ".join(f"{_f(v[p]):>10}" for p in cols))
    j = s["jerk"]
    lines.append(
        f"  omega^L      median {_f(j['omega_L_median'])}, CE median {_f(j['CE_median_pct'])} %, fit r "
        f"{_f(j['fit_corr_median'])}"
    )
    return lines


def summary_markdown(s: dict, figures: list[str]) -> str:
    lines = (
        ["# Driver attributes", "", "```"]
        + summary_lines(s)
        + [
            "```",
            "",
            "Statuses per stage and the columns: `gsom_env.recon.drivers` (module docstring). E_s and E_v are the "
            "paper's errors (divided by sum s^2, sum v^2); E_s/var and E_v/var divide by the signal's variance "
            "(1 - R^2), so they do not look small just because the signal is far from zero. A parameter within 1 % "
            "of a bound, or with a small sensitivity `sens_*`, is not identified by the data.",
            "",
        ]
    )
    for k, v in s.get("examples", {}).items():
        lines.append(f"- {k} fit (by E_s): `{v}`")
    for note in s.get("report", {}).get("notes", []):
        lines.append(f"- validation: {note}")
    lines.append("")
    lines += [f"![{f}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def plot_fits(pairs, drivers: pd.DataFrame, path) -> list[object]:
    """Measured vs fitted gap and speed of the best, median and worst fit; returns their ids."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .calibrate import rollout

    ex = example_vehicles(drivers)
    law = _law(drivers)
    cols = list(law_layout(law).columns)
    fit = f"{law.upper()} fit"
    ids = list(pairs.follower_id)
    picks = [(k, v) for k, v in ex.items() if v in ids]
    fig, axes = plt.subplots(2, max(1, len(picks)), figsize=(5 * max(1, len(picks)), 6), squeeze=False)
    d = drivers.set_index("vehicle_id")
    for col, (kind, vid) in enumerate(picks):
        m = ids.index(vid)
        sub = pairs.select([m])
        p = d.loc[vid, cols].to_numpy(float)[None, :]
        x, v = rollout(sub, p, law)
        n = int(sub.n[0])
        t = sub.time_s[0, :n] - sub.time_s[0, 0]
        s_hat = sub.leader_x_m[0, :n] - x[0, :n] - sub.leader_length_m[0]
        axes[0, col].plot(t, sub.gap_m[0, :n], "k", lw=1, label="measured")
        axes[0, col].plot(t, s_hat, "tab:red", lw=1, label=fit)
        axes[0, col].set_title(f"{kind}: {vid} (E_s {d.loc[vid, 'E_s_pct']:.3g} %)", fontsize=9)
        axes[0, col].set_ylabel("gap (m)")
        axes[1, col].plot(t, sub.follower_v_mps[0, :n], "k", lw=1, label="measured")
        axes[1, col].plot(t, v[0, :n], "tab:red", lw=1, label=fit)
        axes[1, col].plot(t, sub.leader_v_mps[0, :n], color="0.6", lw=0.8, label="leader")
        axes[1, col].set_ylabel("speed (m/s)")
        axes[1, col].set_xlabel("time (s)")
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return [v for _, v in picks]


def plot_histograms(drivers: pd.DataFrame, params_path, errors_path) -> None:
    """Histograms of the five parameters (per vehicle type) and of the four errors (calibrated fits)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = drivers[drivers["status"] == "ok"]
    law = _law(drivers)
    kinds = ok["vehicle_type"].fillna("unknown") if "vehicle_type" in ok else pd.Series("unknown", index=ok.index)
    for cols, path in ((law_layout(law).columns, params_path), (ERRORS, errors_path)):
        fig, axes = plt.subplots(1, len(cols), figsize=(4 * len(cols), 3.4), squeeze=False)
        for ax, c in zip(axes[0], cols):
            vals = pd.to_numeric(ok[c], errors="coerce") if c in ok else pd.Series(dtype=float)
            vals = vals[np.isfinite(vals)]
            if len(vals):
                lo, hi = float(vals.min()), float(vals.max())
                bins = np.linspace(lo, hi if hi > lo else lo + 1, 21)
                for kind in sorted(set(kinds)):
                    vk = vals[kinds.loc[vals.index] == kind]
                    if len(vk):
                        ax.hist(vk, bins=bins, alpha=0.55, label=f"{kind} (n={len(vk)})")
                ax.legend(fontsize=7)
            ax.set_xlabel(_label(c, law))
            ax.grid(alpha=0.3)
        axes[0, 0].set_ylabel("vehicles")
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
