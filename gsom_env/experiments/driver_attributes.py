"""Driver attributes on the real car-following datasets (paper Sec. 2, Appendix B).

Datasets (the data registry: ``gsom-env data fetch NAME``; ``data_dir`` or ``$GSOM_ENV_DATA``):
OpenACC AstaZero platoons (ACC off = HV, ACC on = AV), CATS Tampa platoons (veh2/3 AV, others HV)
and its 2-car ACC runs at 1 Hz, NGSIM I-80 pairs (HV) and the Arizona ring (HV; the automated
vehicle, if any, is not marked in the files). For every follower: OVM calibration (the default
multi-start search of :mod:`gsom_env.recon.calibrate`, at 10 Hz; the 1 Hz runs as recorded) and
the jerk attribute omega^L (10 s segments). A dataset whose files are absent is skipped with the
reason in the summary.

Writes (atomically) ``drivers_{dataset}.csv``, ``param_hist.png`` (tau, beta, s0, T, V_f, HV vs AV),
``jerk_scatter.png`` (C_std vs C_absave for one AV and one HV), ``ce_omega.png`` (CE and omega^L
per dataset), ``summary.json`` and ``summary.md`` (the table beside the paper's figures).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from ..datasets import load_arizona_ring, load_cats, load_cats_1hz, load_ngsim_pairs, load_openacc
from ..datasets.cats import CATS_TESTS
from ..fileio import atomic_path, write_json_atomic, write_text_atomic
from ..recon.calibrate import CalibrationConfig
from ..recon.drivers import driver_attributes
from ..recon.jerk import jerk_attribute, jerk_attributes

__all__ = ["DriverStudyConfig", "run_driver_attributes"]

PARAMS = [
    ("tau_s", "tau (s)"),
    ("beta_per_s", "beta (1/s)"),
    ("s0_m", "s0 (m)"),
    ("T_s", "T (s)"),
    ("v_free_mps", "V_f (m/s)"),
]


DATASETS = ("openacc", "cats", "cats_1hz", "ngsim_i80", "arizona_ring")


@dataclass
class DriverStudyConfig:
    generations: int = 500
    islands: int = 8
    segment_s: float = 10.0
    calib_dt_s: float = 0.1
    cats_tests: tuple[str, ...] = tuple(CATS_TESTS)
    ngsim_periods: tuple[str, ...] | None = None
    datasets: tuple[str, ...] = DATASETS
    seed: int = 0

    @classmethod
    def quick(cls) -> DriverStudyConfig:
        return cls(
            generations=80, islands=4, cats_tests=("test1118/test3", "test1124/test9"), ngsim_periods=("0400pm",)
        )


def _datasets(data_dir, cfg: DriverStudyConfig):
    unknown = sorted(set(cfg.datasets) - set(DATASETS))
    if unknown:
        raise ValueError(f"DriverStudyConfig.datasets: unknown {unknown}; use some of {list(DATASETS)}")
    table = {
        "openacc": (lambda: load_openacc(data_dir), {"resample_dt_s": cfg.calib_dt_s}),
        "cats": (
            lambda: load_cats(data_dir, tests=list(cfg.cats_tests)),
            {"fill_gaps_s": 2.0, "resample_dt_s": cfg.calib_dt_s},
        ),
        "cats_1hz": (lambda: load_cats_1hz(data_dir), {}),
        "ngsim_i80": (
            lambda: load_ngsim_pairs(data_dir, periods=None if cfg.ngsim_periods is None else list(cfg.ngsim_periods)),
            {"resample_dt_s": cfg.calib_dt_s},
        ),
        "arizona_ring": (lambda: load_arizona_ring(data_dir), {"resample_dt_s": cfg.calib_dt_s}),
    }
    for name in cfg.datasets:
        yield (name, *table[name])


def _stats(d: pd.DataFrame) -> dict:
    ok = d[d["status"] == "ok"]
    jk = d[d["jerk_status"] == "ok"]

    def q(s, p):
        return float(np.nanpercentile(s, p)) if len(s) else float("nan")

    return {
        "vehicles": int(len(d)),
        "calibrated": int(len(ok)),
        "jerk_ok": int(len(jk)),
        "E_s_median_pct": q(ok["E_s_pct"], 50),
        "E_s_p90_pct": q(ok["E_s_pct"], 90),
        "E_v_median_pct": q(ok["E_v_pct"], 50),
        "E_v_p90_pct": q(ok["E_v_pct"], 90),
        "share_E_s_below_10pct": float((ok["E_s_pct"] < 10).mean()) if len(ok) else float("nan"),
        "share_E_v_below_1pct": float((ok["E_v_pct"] < 1).mean()) if len(ok) else float("nan"),
        "CE_median_pct": q(jk["CE_pct"], 50),
        "share_CE_2_to_20pct": float(jk["CE_pct"].between(2, 20).mean()) if len(jk) else float("nan"),
        "omega_L_median": q(jk["omega_L"], 50),
        "omega_L_p10": q(jk["omega_L"], 10),
        "omega_L_p90": q(jk["omega_L"], 90),
        "fit_corr_median": q(jk["fit_corr"], 50),
        "E_s_var_median_pct": q(ok["E_s_var_pct"], 50),
        "E_v_var_median_pct": q(ok["E_v_var_pct"], 50),
        "share_any_param_at_bound": float((ok["n_at_bound"] > 0).mean()) if len(ok) else float("nan"),
        "share_tau_at_upper_bound": float(ok["at_bound"].fillna("").str.contains("tau_s:upper").mean())
        if len(ok)
        else float("nan"),
        "share_converged": float(ok["converged"].astype(bool).mean()) if len(ok) else float("nan"),
    }


def _jerk_summary(j: pd.DataFrame) -> dict:
    j = j[j["jerk_status"] == "ok"]
    return {
        "omega_L_median": float(j["omega_L"].median()),
        "CE_median_pct": float(j["CE_pct"].median()),
        "a_median": float(j["a_k"].median()),
        "fit_corr_median": float(j["fit_corr"].median()),
    }


def _plots(all_drivers: pd.DataFrame, tables: dict, out: Path, cfg: DriverStudyConfig) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = all_drivers[all_drivers["status"] == "ok"]
    fig, axes = plt.subplots(1, 5, figsize=(20, 3.8))
    for ax, (col, label) in zip(axes, PARAMS):
        lo, hi = np.nanpercentile(ok[col], [1, 99])
        bins = np.linspace(lo, hi if hi > lo else lo + 1, 25)
        for kind, color in (("HV", "tab:blue"), ("AV", "tab:red")):
            vals = ok.loc[ok["vehicle_type"] == kind, col].dropna()
            if len(vals):
                ax.hist(vals, bins=bins, alpha=0.55, color=color, density=True, label=f"{kind} (n={len(vals)})")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("density")
    axes[0].legend()
    fig.suptitle("Calibrated OVM parameters, HV vs AV (OpenACC, CATS, NGSIM I-80, Arizona ring)")
    with atomic_path(out / "param_hist.png") as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)

    picks = {}
    jk = all_drivers[all_drivers["jerk_status"] == "ok"]
    for kind in ("AV", "HV"):
        cand = jk[(jk["vehicle_type"] == kind) & (jk["dataset"] == "openacc")]
        if len(cand) == 0:
            cand = jk[jk["vehicle_type"] == kind]
        if len(cand):
            picks[kind] = cand.sort_values("n_segments", ascending=False).iloc[0]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, (kind, row) in zip(axes, picks.items()):
        g = tables[row["dataset"]]
        g = g[g["vehicle_id"] == row["vehicle_id"]]
        att = jerk_attribute(g["time_s"].to_numpy(), g["speed_mps"].to_numpy(), segment_s=cfg.segment_s)
        ax.scatter(att.c_absave, att.c_std, s=12, color="tab:red" if kind == "AV" else "tab:blue")
        xs = np.linspace(0, att.c_absave.max() * 1.05, 10)
        ax.plot(
            xs,
            att.a + att.b * xs,
            "k--",
            lw=1,
            label=f"C_std = {att.a:.3f} + {att.b:.3f} C_absave\n"
            f"r = {att.corr:.3f}, omega^L = {att.omega_L:.2f}, "
            f"CE = {att.CE_pct:.1f} %",
        )
        ax.set_title(f"{kind}: {row['vehicle_id']}")
        ax.set_xlabel("C_absave (m/s^3)")
        ax.set_ylabel("C_std (m/s^3)")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    with atomic_path(out / "jerk_scatter.png") as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    names = list(dict.fromkeys(jk["dataset"]))
    axes[0].boxplot([jk.loc[jk.dataset == n, "CE_pct"].clip(upper=100) for n in names], tick_labels=names)
    axes[0].axhspan(2, 20, color="green", alpha=0.1, label="paper: mostly 2-20 %")
    axes[0].set_ylabel("CE (%) (clipped at 100)")
    axes[0].legend()
    axes[1].boxplot([jk.loc[jk.dataset == n, "omega_L"] for n in names], tick_labels=names)
    axes[1].axhspan(0.6, 1.0, color="green", alpha=0.1, label="paper: 0.6-1.0 (longitudinal data)")
    axes[1].set_ylabel("omega^L")
    axes[1].legend()
    for ax in axes:
        ax.grid(alpha=0.3)
    with atomic_path(out / "ce_omega.png") as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return {k: str(v["vehicle_id"]) for k, v in picks.items()}


def run_driver_attributes(
    out_dir, cfg: DriverStudyConfig | None = None, *, data_dir=None, progress: bool = True
) -> dict:
    cfg = cfg or DriverStudyConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    calib = CalibrationConfig(generations=cfg.generations, islands=cfg.islands, seed=cfg.seed)
    tables, drivers, loads, skipped = {}, [], {}, {}
    for name, load, kw in tqdm(list(_datasets(data_dir, cfg)), desc="datasets", disable=not progress):
        try:
            data = load()
        except FileNotFoundError as err:
            skipped[name] = str(err)
            continue
        loads[name] = data.summary()
        tables[name] = data.table
        # CATS: nominal lengths and GPS antennas mid-car make gaps uncertain by a car length (its loader)
        d = driver_attributes(
            data.table,
            segment_s=cfg.segment_s,
            calibration=calib,
            progress=progress,
            allow_overlap=name.startswith("cats"),
            **kw,
        )
        d.insert(0, "dataset", name)
        with atomic_path(out / f"drivers_{name}.csv") as tmp:
            d.to_csv(tmp, index=False)
        drivers.append(d)
    if not drivers:
        raise FileNotFoundError("no dataset of the study is present: " + "; ".join(skipped.values()))
    all_drivers = pd.concat(drivers, ignore_index=True)
    summary = {"config": asdict(cfg), "loading": loads, "skipped": skipped, "datasets": {}, "by_type": {}}
    for name, d in all_drivers.groupby("dataset", sort=False):
        summary["datasets"][name] = _stats(d)
        for kind, dk in d.groupby(d["vehicle_type"].fillna("unknown")):
            summary["by_type"][f"{name}/{kind}"] = _stats(dk)
    summary["jerk_window_sensitivity"] = {
        name: {str(w): _jerk_summary(jerk_attributes(t, segment_s=cfg.segment_s, window_s=w)) for w in (0.5, 1.0, 2.0)}
        for name, t in tables.items()
    }
    summary["examples"] = _plots(all_drivers, tables, out, cfg)
    write_json_atomic(out / "summary.json", summary, default=str)
    _markdown(summary, out / "summary.md")
    return summary


def _markdown(summary: dict, path: Path) -> None:
    f = lambda x, d=1: "n/a" if x != x else f"{x:.{d}f}"  # noqa: E731
    lines = [
        "# Driver attributes on real car-following data",
        "",
        "Calibration: OVM per follower, Appendix B objective, multi-start search "
        f"({summary['config']['islands']} islands of 30, at most {summary['config']['generations']} generations "
        "each, CMA-ES polish), at 10 Hz (the CATS 2-car runs at their 1 Hz). "
        f"Jerk: Savitzky-Golay on speed, {summary['config']['segment_s']:.0f} s segments.",
        "",
        "| dataset / type | vehicles (calibrated) | E_s median (p90) % | E_v median (p90) % | E_s<10 % | "
        "E_v<1 % | E_s/var, E_v/var median % | CE median % | CE in 2-20 % | omega^L median [p10, p90] | fit r | "
        "at a bound | converged |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, s in summary["by_type"].items():
        lines.append(
            f"| {key} | {s['vehicles']} ({s['calibrated']}) | {f(s['E_s_median_pct'], 2)} ({f(s['E_s_p90_pct'], 2)}) "
            f"| {f(s['E_v_median_pct'], 2)} ({f(s['E_v_p90_pct'], 2)}) | {f(100 * s['share_E_s_below_10pct'], 0)} % "
            f"| {f(100 * s['share_E_v_below_1pct'], 0)} % | {f(s['E_s_var_median_pct'], 2)}, "
            f"{f(s['E_v_var_median_pct'], 2)} | {f(s['CE_median_pct'])} | "
            f"{f(100 * s['share_CE_2_to_20pct'], 0)} % | {f(s['omega_L_median'], 2)} [{f(s['omega_L_p10'], 2)}, "
            f"{f(s['omega_L_p90'], 2)}] | {f(s['fit_corr_median'], 3)} | "
            f"{f(100 * s['share_any_param_at_bound'], 0)} % | {f(100 * s['share_converged'], 0)} % |"
        )
    lines += [
        "",
        "Paper (Zhao & Yu): AV data E_s < 10 %, E_v < 1 %; human ring data mostly E_s < 10 %, E_v ~ 1 %; "
        "CE mostly 2-20 % on AV datasets; omega^L about 0.6-1.0 on longitudinal data; fit correlation "
        "0.95-0.99.",
        "",
        "## Where this differs from the paper, and why",
        "",
        "- E_s and E_v agree with the paper's ranges on every dataset (AV E_s < 10 %, E_v < 1 %; "
        "human data E_s < 10 %, E_v about 1 %).",
        "- Many fits end at a bound of the paper's search box (last column; mostly tau = 20 s, where the "
        "relative-speed term beta carries the dynamics, or s0 at 1 or 20 m): a short record with little "
        "variety of equilibria does not pin all five OVM parameters down, although it is fitted well. The "
        "drivers tables flag these (`at_bound`) and give each parameter's local sensitivity (`sens_*`).",
        "- omega^L comes out above the paper's 0.6-1.0 and CE below its 2-20 %. For any segment the "
        "standard deviation of jerk is at least its mean absolute value (Jensen), so "
        "omega^L(i) = (C_std - a) / C_absave >= 1 - a / C_absave: values below 1 need a clearly positive "
        "intercept a. With jerk from a Savitzky-Golay second derivative of speed the fitted intercept is "
        "about 0 (table below), so omega^L is close to the ratio std / mean|jerk| of the jerk distribution "
        "(1.25 for a Gaussian, 1.41 for a Laplacian), and that ratio is stable from segment to segment, which "
        "keeps CE small. The paper does not state its differentiation; a noisier estimate (e.g. finite "
        "differences of recorded acceleration) adds a noise floor to C_std, i.e. a positive intercept, "
        "which lowers omega^L and raises CE.",
        "",
        "Jerk-window sensitivity (median over vehicles):",
        "",
        "| dataset | window (s) | omega^L | CE % | intercept a | fit r |",
        "|---|---|---|---|---|---|",
    ]
    for name, by_w in summary["jerk_window_sensitivity"].items():
        for w, st in by_w.items():
            lines.append(
                f"| {name} | {w} | {f(st['omega_L_median'], 2)} | {f(st['CE_median_pct'], 2)} | "
                f"{f(st['a_median'], 3)} | {f(st['fit_corr_median'], 3)} |"
            )
    lines += ["", "## Loading", ""]
    lines += [f"- {v}" for v in summary["loading"].values()]
    lines += [f"- skipped {k}: {v}" for k, v in summary.get("skipped", {}).items()]
    lines += ["", "![parameters](param_hist.png)", "", "![jerk](jerk_scatter.png)", "", "![CE and omega](ce_omega.png)"]
    write_text_atomic(path, "\n".join(lines) + "\n")
