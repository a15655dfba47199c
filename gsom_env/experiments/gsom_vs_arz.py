"""Wave propagation, GSOM vs ARZ vs LWR (paper Sec. 3, DESIGN 2.4) as a fair test: one
calibration protocol for every model, held-out data, a pre-registered scenario set, win rates
and paired differences with 95 % intervals.

Data:

- the pre-registered ring scenarios of :mod:`gsom_env.experiments.ring_scenarios` (the committed
  ``ring_scenarios.json``; ``--quick`` runs its ``quick`` subset): each has a training run and a
  held-out test run with the same drivers (independent noise and start);
- the Arizona ring recording (Stern et al. 2018, experiment A), one run: a split blocked by time,
  the first ``arizona_train_rows`` rows of its steady part (:func:`gsom_env.experiments.ring_data.steady_window`)
  for calibration, the rest predicted from the last training row.

Protocol (:mod:`gsom_env.experiments.macro_protocol`): every model (``gsom``, ``gsom_inverted``,
``arz``, ``arz_sim``, ``arz_neural``, ``lwr``, ``lwr_multiclass``, ``constant``,
``persistence``) is calibrated on the training data only and predicts the test data from its
first row; errors on the later test rows. Metric (:mod:`gsom_env.macro.metrics`): the paper's
E_Y, the root mean square of the cells' relative errors (``test_{field}_pct``), beside the mean
absolute relative error (``test_{field}_mean_abs_pct``) and the relative L2 error, for density,
speed and flow.

Statistics over the scenarios (:mod:`gsom_env.experiments.stats`): for every pair of models the
win rate on the test speed E_Y (ties half) with Wilson's 95 % interval, and the paired difference
of the errors with t and bootstrap 95 % intervals; a scenario that could not be scored stays in
the list with its ``status`` and counts as missing.

Writes the JSON (``--json``; DESIGN 4 contract): ``scenarios`` [{``name``, ``status``, per model
{``test_speed_pct``, ``test_speed_mean_abs_pct``, ``test_speed_rel_l2_pct``, the same for
density and flow, ``scored_cells``}, ``fits``, ``arz_admissible_spread``, ``facts``, ...}],
``win_rate`` {``A_vs_B``: {``rate``, ``ci95``, ``wins``, ``losses``, ``ties``, ``n``}} (speed),
``paired_difference`` (speed), ``pairwise`` (all three fields), ``calibration`` (how each model
was fitted, the settings, which bounds bound where), ``metric``, ``scenario_file``, and per
dataset ``sim_ring``, ``hetero_platoon_ring``, ``arizona_ring`` {model: {``density``, ``speed``,
``flow`` (E_Y, RMS, %), ``*_mean_abs``, ``*_rel_l2``}}; ``DIR/table.md``, ``DIR/errors.png``,
``DIR/win_rate.png`` and space-time PNGs of the platoon ring and the Arizona ring, atomically.
"""

from __future__ import annotations

import hashlib
import importlib
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from ..fileio import atomic_path, write_json_atomic, write_text_atomic
from ..macro.compare import plot_space_time
from ..macro.metrics import FIELDS
from .macro_protocol import (
    HOW,
    MODELS,
    ProtocolConfig,
    TrainingSet,
    arz_admissible_spread,
    calibrate_models,
    macro_data,
    one_row_ahead,
    predict_models,
    score_predictions,
    split_recording,
)
from .ring_data import load_ring, ring_cell_width, steady_window, whole_rows_end
from .ring_scenarios import RingScenario, ScenarioSet, load_scenarios, simulate_scenario
from .stats import pairwise_table

__all__ = [
    "DATASET_KEYS",
    "MODELS",
    "PAPER",
    "GsomArzConfig",
    "evaluate_recording",
    "evaluate_scenario",
    "run_gsom_vs_arz",
]

PAPER = {"arz": (30.86, 30.18, 15.06), "gsom": (25.77, 24.36, 14.09), "improvement": (17.5, 19.3, 6.4)}
DATASET_KEYS = ("sim_ring", "hetero_platoon_ring", "arizona_ring")
PLOT_MODELS = ("gsom", "arz", "lwr_multiclass", "constant")


@dataclass
class GsomArzConfig:
    """``subset``: ``all`` scenarios of the file or its ``quick`` subset; ``scenarios`` (names)
    overrides both. ``population_files`` maps population names to drivers tables (default: the
    shipped populations by name)."""

    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    subset: str = "all"
    scenarios: tuple[str, ...] | None = None
    scenario_file: str | None = None
    population_files: dict = field(default_factory=dict)
    arizona: bool = True
    arizona_cells: int = 5
    arizona_cell_dt_s: float = 30.0
    arizona_train_rows: int = 6
    plots: bool = True

    @classmethod
    def quick(cls) -> GsomArzConfig:
        """The ``--quick`` run: the file's quick subset, 1500 FD epochs, 100 calibration generations."""
        return cls(
            protocol=ProtocolConfig(fd_epochs=1500, generations=100, fd_learning_rate_final_factor=0.1), subset="quick"
        )


def _whole_rows(table, dt_s: float) -> tuple[float, float]:
    t0 = float(table["time_s"].min())
    return t0, whole_rows_end(t0, float(table["time_s"].max()), dt_s)


def _errors_entry(errors: dict) -> dict:
    """{density, speed, flow, *_mean_abs, *_rel_l2} of one model (the per-dataset contract)."""
    out = {}
    for k in FIELDS:
        out[k] = errors[f"test_{k}_pct"]
        out[f"{k}_mean_abs"] = errors[f"test_{k}_mean_abs_pct"]
        out[f"{k}_rel_l2"] = errors[f"test_{k}_rel_l2_pct"]
    return out


def _add_one_row(scores: dict, one: dict) -> None:
    """``test_{field}_1row_pct`` (E_Y, RMS) and ``..._1row_mean_abs_pct`` of the one-row-ahead predictions."""
    for m, e in one.items():
        for k in FIELDS:
            scores[m][f"test_{k}_1row_pct"] = e[f"test_{k}_pct"]
            scores[m][f"test_{k}_1row_mean_abs_pct"] = e[f"test_{k}_mean_abs_pct"]


def _nan_models() -> dict:
    nan = float("nan")
    return {m: {f"test_{k}_{s}": nan for k in FIELDS for s in ("pct", "mean_abs_pct", "rel_l2_pct")} for m in MODELS}


def evaluate_scenario(sc: RingScenario, cfg: GsomArzConfig, out: Path | None = None, *, progress: bool = False) -> dict:
    """Simulate the scenario's two runs, calibrate on the training run, score on the test run."""
    w0, c0 = time.perf_counter(), time.process_time()
    item: dict[str, Any] = {"name": sc.name, "kind": sc.kind, "description": sc.description, "spec": asdict(sc)}
    runs = {r: simulate_scenario(sc, r, files=cfg.population_files) for r in ("train", "test")}
    item["facts"] = {r: run.facts for r, run in runs.items()}
    if any(run.facts.get("collided") for run in runs.values()):
        item.update(status="collided", **_nan_models())
        return item
    L = float(sc.ring_length_m)
    dx = ring_cell_width(L, sc.cell_dx_m)
    data = {}
    for r, run in runs.items():
        t0, t1 = _whole_rows(run.table, sc.cell_dt_s)
        data[r] = macro_data(
            run.table, L, dx_m=dx, dt_s=sc.cell_dt_s, t0_s=t0, t1_s=t1, classes=dict(enumerate(run.classes))
        )
    train = TrainingSet((data["train"],), (runs["train"].table,))
    cal = calibrate_models(train, cfg.protocol, progress=progress)
    preds = predict_models(cal, data["test"], cfg.protocol)
    scores = score_predictions(data["test"], preds)
    _add_one_row(scores, score_predictions(data["test"], one_row_ahead(cal, data["test"], cfg.protocol)))
    item.update(status="ok", **scores)
    item["scored_cells"] = scores["constant"]["scored_cells"]
    item["grid"] = list(data["test"].fields.shape)
    item["cell_dx_m"] = dx
    item["fits"] = cal.reports
    item["arz_admissible_spread"] = arz_admissible_spread(cal, train, data["test"], cfg.protocol)
    if sc.kind == "hetero_platoon":
        from .hetero_platoon import heterogeneity_share

        true = runs["test"].true_params.rename(columns={"time_gap_s": "T_s"})
        item["heterogeneity"] = heterogeneity_share(data["test"].cells, true, runs["test"].facts["v_star_mps"])
    if out is not None and cfg.plots and sc.name == "hetero_platoon_ring":
        for m in PLOT_MODELS:
            plot_space_time(
                data["test"].fields, preds[m], out / f"space_time_{sc.name}_{m}.png", title=f"{sc.name} (test run): {m}"
            )
    item["timing"] = {"wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0}
    return item


def evaluate_recording(cfg: GsomArzConfig, data_dir, out: Path | None = None, *, progress: bool = False) -> dict:
    """The Arizona ring: calibrate on the first rows of its steady part, predict the rest."""
    w0, c0 = time.perf_counter(), time.process_time()
    table, L, loader = load_ring("arizona_ring", data_dir)
    start, stop = steady_window(table)
    dt = cfg.arizona_cell_dt_s
    dx = L / cfg.arizona_cells
    t1 = whole_rows_end(start, stop, dt)
    n_rows = round((t1 - start) / dt)
    k = int(cfg.arizona_train_rows)
    if not 2 <= k <= n_rows - 2:
        raise ValueError(f"arizona_train_rows must leave at least 2 training and 2 test rows of {n_rows}")
    types = table["vehicle_type"] if "vehicle_type" in table else ["HV"] * len(table)
    classes = dict(zip(table["vehicle_id"], types))
    train, test = split_recording(table, L, dx_m=dx, dt_s=dt, t0_s=start, t1_s=t1, train_rows=k, classes=classes)
    cal = calibrate_models(train, replace(cfg.protocol, calibration_window_s=k * dt), progress=progress)
    preds = predict_models(cal, test, cfg.protocol)
    scores = score_predictions(test, preds)
    _add_one_row(scores, score_predictions(test, one_row_ahead(cal, test, cfg.protocol)))
    if out is not None and cfg.plots:
        for m in PLOT_MODELS:
            plot_space_time(
                test.fields, preds[m], out / f"space_time_arizona_ring_{m}.png", title=f"Arizona ring (test rows): {m}"
            )
    return {
        "name": "arizona_ring",
        "status": "ok",
        **scores,
        "scored_cells": scores["constant"]["scored_cells"],
        "split": "time_blocked",
        "window_s": [start, t1],
        "train_rows": k,
        "test_rows_scored": n_rows - k,
        "grid_train": list(train.runs[0].fields.shape),
        "grid_test": list(test.fields.shape),
        "cell_dx_m": dx,
        "cell_dt_s": dt,
        "loader": loader,
        "fits": cal.reports,
        "arz_admissible_spread": arz_admissible_spread(cal, train, test, cfg.protocol),
        "timing": {"wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0},
    }


def _population_hashes(scenarios: list[RingScenario], files: dict) -> dict:
    out = {}
    names = {s.partition(":")[0] for sc in scenarios for s in (sc.humans, sc.avs) if s and sc.kind == "population"}
    for name in sorted(n for n in names if n != "appendix_c"):
        path = files.get(name)
        if path is None:
            try:  # the shipped populations (gsom_env.populations), where installed
                path = importlib.import_module("gsom_env.populations").resolve_drivers(name)
            except (ImportError, FileNotFoundError, KeyError):
                path = name
        p = Path(path)
        out[name] = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None
    return out


def _calibration_summary(items: list[dict], protocol: ProtocolConfig) -> dict:
    ok = [it for it in items if it.get("status") == "ok"]

    def bound(model):
        return {it["name"]: it["fits"][model]["active_bounds"] for it in ok if it["fits"][model]["active_bounds"]}

    fd_failed = {it["name"]: [m for m, r in it["fits"]["fd"].items() if not r["ok"]] for it in ok}
    return {
        "protocol": (
            "every model is calibrated on the training data only (the scenario's training run; the recording's "
            "first rows) and predicts the held-out data (the test run; the later rows) from its first row; no model "
            "sees a test row beyond that initial condition"
        ),
        "models": HOW,
        "settings": asdict(protocol),
        "gsom_attributes": "calibrated (OVM by gsom_env.recon.drivers.driver_attributes, jerk omega^L), never the simulation's",
        "arz_bounds_binding": bound("arz"),
        "arz_sim_bounds_binding": bound("arz_sim"),
        "lwr_multiclass_bounds_binding": bound("lwr_multiclass"),
        "fd_constraint_check_failed": {k: v for k, v in fd_failed.items() if v},
    }


def run_gsom_vs_arz(
    out_dir, cfg: GsomArzConfig | None = None, *, json_out=None, data_dir=None, progress: bool = True
) -> dict:
    """Run the scenarios (and the Arizona recording); write the JSON, table and figures; return the JSON."""
    cfg = cfg or GsomArzConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    json_out = Path(json_out) if json_out is not None else out / "errors.json"
    sset: ScenarioSet = load_scenarios(cfg.scenario_file)
    if cfg.subset not in ("all", "quick"):
        raise ValueError(f"subset must be 'all' or 'quick', got {cfg.subset!r}")
    names = cfg.scenarios or (sset.quick if cfg.subset == "quick" else tuple(sset.names()))
    chosen = sset.select(names)
    load0 = os.getloadavg()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    items = []
    for sc in tqdm(chosen, desc="GSOM vs ARZ scenarios", disable=not progress):
        items.append(evaluate_scenario(sc, cfg, out, progress=False))
    res: dict[str, Any] = {"scenarios": items}
    recording: dict | None = None
    if cfg.arizona:
        try:
            recording = evaluate_recording(cfg, data_dir, out, progress=False)
        except FileNotFoundError as err:
            recording = {"name": "arizona_ring", "status": f"skipped: {err}"}
    errors = {m: [it[m]["test_speed_pct"] for it in items] for m in MODELS}
    res["win_rate"] = {k: v["win_rate"] for k, v in pairwise_table(errors).items()}
    res["paired_difference"] = {k: v["paired_difference_pct"] for k, v in pairwise_table(errors).items()}
    res["pairwise"] = {f: pairwise_table({m: [it[m][f"test_{f}_pct"] for it in items] for m in MODELS}) for f in FIELDS}
    res["calibration"] = _calibration_summary(items, cfg.protocol)
    res["metric"] = {
        "test_{field}_pct": "the paper's E_Y: sqrt(mean(((y_hat - y) / y)^2)) x 100 over the scored test cells",
        "test_{field}_mean_abs_pct": "mean(|y_hat - y| / y) x 100 over the same cells",
        "test_{field}_rel_l2_pct": "||y_hat - y|| / ||y|| x 100 over the same cells",
        "scored_cells": "test rows after the initial one, occupied, observed speed >= 0.5 m/s",
        "win_rate": "share of scenarios where the first model's test speed E_Y is below the second's (ties half), "
        "Wilson 95 % interval",
        "paired_difference": "mean over scenarios of (first - second) test speed E_Y, points; t and bootstrap 95 % intervals",
    }
    res["scenario_file"] = {
        "path": sset.path,
        "sha256": sset.sha256,
        "version": sset.version,
        "subset": list(names),
        "populations_sha256_registered": sset.populations_sha256,
        "populations_sha256_used": _population_hashes(chosen, cfg.population_files),
    }
    by_name = {it["name"]: it for it in items}
    for key in DATASET_KEYS:
        src = recording if key == "arizona_ring" else by_name.get(key)
        if src is not None and src.get("status") == "ok":
            res[key] = {m: _errors_entry(src[m]) for m in MODELS}
    if recording is not None:
        res["recording"] = recording
    res["timing"] = {
        "wall_s": time.perf_counter() - wall0,
        "cpu_s": time.process_time() - cpu0,
        "load_average_start": list(load0),
        "load_average_end": list(os.getloadavg()),
        "cpus": os.cpu_count(),
    }
    write_json_atomic(json_out, res, default=_json_default)
    _table(res, out / "table.md")
    if cfg.plots:
        _plots(res, out)
    return res


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


# ------------------------------------------------------------------------------------------ report
def _f(x, nd=2) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def _ci(pair: dict) -> str:
    w = pair
    return f"{_f(100 * w['rate'], 0)} % [{_f(100 * w['ci95'][0], 0)}, {_f(100 * w['ci95'][1], 0)}] ({w['n']})"


def _table(res: dict, path: Path) -> None:
    items = res["scenarios"]
    lines = [
        "# Wave propagation: GSOM vs ARZ vs LWR on pre-registered rings, held-out data (paper Sec. 3)",
        "",
        res["calibration"]["protocol"] + ".",
        "",
        (
            "E_Y = sqrt(mean(((y_hat - y) / y)^2)) x 100 (the paper's metric, root mean square of relative errors) on "
            "the test rows after the initial one; mean |y_hat - y| / y in brackets where shown. Lower is better."
        ),
        "",
        "## Test speed E_Y per scenario (%)",
        "",
        "| scenario | " + " | ".join(MODELS) + " | best |",
        "|---|" + "---|" * (len(MODELS) + 1),
    ]
    for it in items:
        if it.get("status") != "ok":
            lines.append(f"| {it['name']} | {it.get('status')} |" + " |" * len(MODELS))
            continue
        vals = {m: it[m]["test_speed_pct"] for m in MODELS}
        best = min(vals, key=lambda m: vals[m])
        lines.append(f"| {it['name']} | " + " | ".join(_f(vals[m]) for m in MODELS) + f" | {best} |")
    ok = [it for it in items if it.get("status") == "ok"]
    if ok:
        for f in FIELDS:
            med = [np.median([it[m][f"test_{f}_pct"] for it in ok]) for m in MODELS]
            mab = [np.median([it[m][f"test_{f}_mean_abs_pct"] for it in ok]) for m in MODELS]
            lines.append(
                f"| median {f} (mean-abs) | " + " | ".join(f"{_f(a)} ({_f(b)})" for a, b in zip(med, mab)) + " | |"
            )
    if ok:
        lines += [
            "",
            "One row ahead (every model restarted from each test row, predicting the next one), median over the "
            "scenarios of the test speed E_Y %:",
            "",
            "| | " + " | ".join(MODELS) + " |",
            "|---|" + "---|" * len(MODELS),
            "| median | "
            + " | ".join(_f(np.median([it[m]["test_speed_1row_pct"] for it in ok])) for m in MODELS)
            + " |",
        ]
    lines += [
        "",
        "## Win rates on the test speed E_Y (row model beats column model; share of scenarios, Wilson 95 % interval, n)",
        "",
        "| | " + " | ".join(MODELS) + " |",
        "|---|" + "---|" * len(MODELS),
    ]
    wr = res["win_rate"]
    for a in MODELS:
        row = []
        for b in MODELS:
            if a == b:
                row.append("-")
            elif f"{a}_vs_{b}" in wr:
                row.append(_ci(wr[f"{a}_vs_{b}"]))
            else:
                w = wr[f"{b}_vs_{a}"]
                flip = {"rate": 1 - w["rate"], "ci95": [1 - w["ci95"][1], 1 - w["ci95"][0]], "n": w["n"]}
                row.append(_ci(flip))
        lines.append(f"| {a} | " + " | ".join(row) + " |")
    lines += [
        "",
        "## Paired differences of the test speed E_Y (first minus second, points; negative: the first is better)",
        "",
        "| pair | mean | t 95 % | bootstrap 95 % | median | n |",
        "|---|---|---|---|---|---|",
    ]
    for k, d in res["paired_difference"].items():
        if k.split("_vs_")[0] in ("gsom", "arz", "lwr_multiclass") or k.endswith("constant"):
            lines.append(
                f"| {k} | {_f(d['mean'])} | [{_f(d['ci95'][0])}, {_f(d['ci95'][1])}] | "
                f"[{_f(d['bootstrap_ci95'][0])}, {_f(d['bootstrap_ci95'][1])}] | {_f(d['median'])} | {d['n']} |"
            )
    lines += [
        "",
        "## Calibration per scenario",
        "",
        (
            "ARZ fixed effects: p = c (rho / rho_ref)^gamma, within-vehicle R^2, the bounds that bind, the unbounded "
            "fit's gamma and residual, the test speed E_Y over the admissible pressures; arz_sim: the same form by "
            "simulation error; multi-class LWR: its speed residual on the training cells; V(rho, omega) / V(w) / "
            "V(rho) training E_FD."
        ),
        "",
        "| scenario | arz c, gamma | R^2 | arz bounds | unbounded gamma (RMS m/s) | arz spread % | arz_sim c, gamma (bounds) "
        "| multiclass RMS m/s | E_FD gsom / arz_neural / lwr % |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    recs = ok + ([res["recording"]] if res.get("recording", {}).get("status") == "ok" else [])
    for it in recs:
        a, s, fd = it["fits"]["arz"], it["fits"]["arz_sim"], it["fits"]["fd"]
        sp = it["arz_admissible_spread"]
        lines.append(
            f"| {it['name']} | {_f(a['c_mps'])}, {_f(a['gamma'], 3)} | {_f(a['within_vehicle_r2'])} | "
            f"{', '.join(a['active_bounds']) or 'none'} | {_f(a['unbounded']['gamma'], 3)} ({_f(a['unbounded']['rms_residual_mps'], 3)} "
            f"vs {_f(a['rms_residual_mps'], 3)}) | {_f(sp['min_pct'])}-{_f(sp['max_pct'])} | {_f(s['c_mps'])}, "
            f"{_f(s['gamma'], 3)} ({', '.join(s['active_bounds']) or 'none'}) | "
            f"{_f(it['fits']['lwr_multiclass']['rms_speed_residual_mps'])} | "
            f"{_f(fd['gsom']['train_error_pct'])} / {_f(fd['arz_neural']['train_error_pct'])} / {_f(fd['lwr']['train_error_pct'])} |"
        )
    for key in DATASET_KEYS:
        if key not in res:
            continue
        lines += [
            "",
            f"## {key}: test E_Y density / speed / flow % (mean-abs in brackets)",
            "",
            "| model | E_Y density / speed / flow | mean-abs density / speed / flow | rel. L2 density / speed / flow |",
            "|---|---|---|---|",
        ]
        for m in MODELS:
            e = res[key][m]
            lines.append(
                f"| {m} | {' / '.join(_f(e[f]) for f in FIELDS)} | {' / '.join(_f(e[f + '_mean_abs']) for f in FIELDS)} | "
                f"{' / '.join(_f(e[f + '_rel_l2']) for f in FIELDS)} |"
            )
    rec = res.get("recording")
    if rec is not None and rec.get("status") != "ok":
        lines += ["", f"arizona_ring: {rec['status']}"]
    pa, pg, pi = PAPER["arz"], PAPER["gsom"], PAPER["improvement"]
    t = res["timing"]
    lines += [
        "",
        f"Paper (its Ring data, its protocol): ARZ {pa[0]} / {pa[1]} / {pa[2]} %, GSOM {pg[0]} / {pg[1]} / {pg[2]} % "
        f"(GSOM {pi[0]} / {pi[1]} / {pi[2]} % better).",
        "",
        f"Scenario file {res['scenario_file']['path']} (sha256 {res['scenario_file']['sha256'][:12]}...), "
        f"{len(items)} scenarios. Run: {t['wall_s']:.0f} s wall, {t['cpu_s']:.0f} s CPU, load average "
        f"{t['load_average_start'][0]:.1f} -> {t['load_average_end'][0]:.1f} on {t['cpus']} cores.",
        "",
        "![errors](errors.png) ![win rates](win_rate.png)",
    ]
    write_text_atomic(path, "\n".join(lines) + "\n")


def _plots(res: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [it for it in res["scenarios"] if it.get("status") == "ok"]
    if not ok:
        return
    fig, ax = plt.subplots(figsize=(10, 4.2))
    for k, m in enumerate(MODELS):
        y = [it[m]["test_speed_pct"] for it in ok]
        x = k + np.linspace(-0.25, 0.25, len(y)) if len(y) > 1 else [k]
        ax.scatter(x, y, s=14, alpha=0.8, label=m)
        ax.plot([k - 0.3, k + 0.3], [np.median(y)] * 2, color="k", lw=1.5)
    ax.set_xticks(range(len(MODELS)), MODELS, rotation=30, ha="right")
    ax.set_ylabel("test speed E_Y (%)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, axis="y")
    ax.set_title(f"{len(ok)} scenarios, held-out runs (bar: median)")
    fig.tight_layout()
    with atomic_path(out / "errors.png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 3.6))
    others = [m for m in MODELS if m != "gsom"]
    for k, b in enumerate(others):
        w = res["win_rate"][f"gsom_vs_{b}"]
        err = [[max(0.0, w["rate"] - w["ci95"][0])], [max(0.0, w["ci95"][1] - w["rate"])]]
        ax.errorbar(k, w["rate"], yerr=err, fmt="o", capsize=4)
    ax.axhline(0.5, color="gray", lw=1)
    ax.set_xticks(range(len(others)), others, rotation=30, ha="right")
    ax.set_ylim(0, 1)
    ax.set_ylabel("GSOM's win rate (speed E_Y)")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    with atomic_path(out / "win_rate.png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
