"""Rebuild the calibrated driver populations shipped in ``gsom_env/populations/data/``.

    python scripts/build_populations.py --data-dir DIR [--only ngsim_i80,openacc_human] [--out-dir D]

``--data-dir`` is the folder holding the dataset folders of the data registry
(``gsom-env data fetch ngsim_i80_cf_pairs`` etc.; default ``$GSOM_ENV_DATA`` or the user cache).
For each source dataset the script

1. loads it with its loader of :mod:`gsom_env.datasets` and writes the trajectory table to a
   temporary ``traj.parquet``;
2. runs ``gsom-env attributes traj.parquet --out drivers.csv --seed 0 ...`` (the project's own
   calibration command, default search settings, the options listed in ``SOURCES``);
3. keeps, per population, the rows of one vehicle type that were followers (``pair_status`` not
   ``no_leader``: a platoon head or a pure leader was never calibrated) and the columns a
   population needs (:data:`gsom_env.populations.KEPT_COLUMNS`, in the order ``attributes`` wrote
   them), and writes ``<name>.csv`` with ``<name>.json`` and ``<name>.md`` (provenance, the
   commands, the calibration settings and seed, summary statistics) beside it, atomically.

The calibration is deterministic (every vehicle's search stream is the seed hashed with its id), so
the same data and seed give byte-identical tables. Nothing of the raw trajectories is kept.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

from gsom_env import __version__
from gsom_env.cli import main as gsom_env_main
from gsom_env.datasets import load_cats, load_ngsim_pairs, load_openacc
from gsom_env.datasets.registry import DATASETS, data_dir
from gsom_env.fileio import atomic_path, write_json_atomic, write_text_atomic
from gsom_env.populations import DATA_DIR, KEPT_COLUMNS
from gsom_env.recon.calibrate import BOUNDS, CalibrationConfig
from gsom_env.recon.drivers import PARAM_COLUMNS, read_drivers

SEED = 0
# 12 significant digits: the search's objective J can differ in its last bits between processes
# (fastmath SIMD lanes; the parameters themselves were bit-identical), so full repr is not byte-stable
FLOAT_FORMAT = "%.12g"

# source: (registry dataset, loader call as written in the provenance, loader, attributes options)
SOURCES = {
    "ngsim": (
        "ngsim_i80_cf_pairs",
        "gsom_env.datasets.load_ngsim_pairs(DATA_DIR)",
        lambda d: load_ngsim_pairs(d),
        ["--resample-dt-s", "0.1"],
    ),
    "openacc": (
        "openacc_astazero_pairs",
        "gsom_env.datasets.load_openacc(DATA_DIR)",
        lambda d: load_openacc(d),
        ["--resample-dt-s", "0.1"],
    ),
    "cats": (
        "cats_acc_tampa",
        "gsom_env.datasets.load_cats(DATA_DIR)",
        lambda d: load_cats(d),
        # GPS antennas near the car's middle: nominal lengths, overlaps allowed (the loader's own opt-out)
        ["--resample-dt-s", "0.1", "--fill-gaps-s", "2", "--allow-overlap"],
    ),
}

# population: (source, vehicle type kept, title, how to use it, citation)
POPULATIONS = {
    "ngsim_i80": (
        "ngsim",
        "HV",
        "NGSIM I-80 human drivers (car-following pairs, 4:00-5:30 pm, congested freeway)",
        "drivers_csv / --drivers (humans)",
        "NGSIM I-80 (US DOT / FHWA, 2005); pairs prepared by TeRyZh, Segment-based-Calibration-of-Car-Following-Dynamics",
    ),
    "openacc_human": (
        "openacc",
        "HV",
        "OpenACC AstaZero human drivers (ACC off: platoons 3 and 10)",
        "drivers_csv / --drivers (humans)",
        "Makridis, Mattas, Anesiadou, Ciuffo (2021), OpenACC, TR-C 125:103047 (EC JRC)",
    ),
    "openacc_acc": (
        "openacc",
        "AV",
        "OpenACC AstaZero ACC followers (platoon 4: max headway setting, platoon 7: min)",
        "av_drivers_csv / --av-drivers (the AV slots' own driving)",
        "Makridis, Mattas, Anesiadou, Ciuffo (2021), OpenACC, TR-C 125:103047 (EC JRC)",
    ),
    "cats_hv": (
        "cats",
        "HV",
        "CATS Tampa human drivers (veh4, veh5 of the 5-car HV/AV platoons, 15 tests)",
        "drivers_csv / --drivers (humans)",
        "Shi & Li (2021), TR-C, doi:10.1016/j.trc.2021.103134 (CATS Lab, USF)",
    ),
    "cats_acc": (
        "cats",
        "AV",
        "CATS Tampa ACC followers (veh2, veh3: Lincoln MKZ with ACC, 15 tests)",
        "av_drivers_csv / --av-drivers (the AV slots' own driving)",
        "Shi & Li (2021), TR-C, doi:10.1016/j.trc.2021.103134 (CATS Lab, USF)",
    ),
}


def _attributes_argv(traj: Path, out: Path, opts: list[str]) -> list[str]:
    return ["attributes", str(traj), "--out", str(out), "--seed", str(SEED), *opts, "--no-plots"]


def _q(s: pd.Series) -> dict:
    s = pd.to_numeric(s, errors="coerce").dropna()
    if not len(s):
        return {"n": 0}
    return {
        "n": int(len(s)),
        "median": float(s.median()),
        "p10": float(np.percentile(s, 10)),
        "p90": float(np.percentile(s, 90)),
        "min": float(s.min()),
        "max": float(s.max()),
    }


def summarize(d: pd.DataFrame) -> dict:
    """Counts, status counts, and per-column quantiles over the ``ok`` rows."""
    ok = d[d["status"] == "ok"]
    return {
        "rows": int(len(d)),
        "ok": int(len(ok)),
        "status": {str(k): int(v) for k, v in d["status"].value_counts().sort_index().items()},
        "calib_status": {str(k): int(v) for k, v in d["calib_status"].value_counts().sort_index().items()},
        "converged": int(ok["converged"].astype(bool).sum()),
        "any_param_at_bound": int((ok["n_at_bound"] > 0).sum()),
        "omega_L_finite": int(np.isfinite(ok["omega_L"].to_numpy(float)).sum()),
        "params_ok": {c: _q(ok[c]) for c in PARAM_COLUMNS},
        "errors_ok": {c: _q(ok[c]) for c in ("E_s_pct", "E_v_pct", "rmse_s_m", "rmse_v_mps")},
        "omega_L_ok": _q(ok["omega_L"]),
        "duration_s_ok": _q(ok["duration_s"]),
    }


def _markdown(name: str, prov: dict) -> str:
    s = prov["summary"]
    src = prov["source"]
    lines = [
        f"# `{name}`: {prov['title']}",
        "",
        f'Use: {prov["use"]}; select it by name (`drivers_csv="{name}"`, `--drivers {name}`).',
        "",
        "## Provenance",
        f"- Dataset `{src['dataset']}`: `{src['repo']}` @ `{src['commit']}` ({src['url']}).",
        f"- Licence: {src['terms']}.",
        f"- Cite: {prov['cite']}.",
        f"- Rows: the {prov['selection']['vehicle_type']} followers of that dataset "
        f"({prov['selection']['note']}). Derived parameters only; no trajectories.",
        "",
        "## How it was built",
        "```",
        *prov["build"]["commands"],
        "```",
        f"Calibration: `gsom-env attributes` defaults (method {prov['build']['calibration']['method']}, "
        f"{prov['build']['calibration']['islands']} islands x {prov['build']['calibration']['population']}, "
        f"at most {prov['build']['calibration']['generations']} generations, "
        f"{prov['build']['calibration']['min_agree']} must agree), seed {prov['build']['seed']}, "
        f"options `{' '.join(prov['build']['attributes_options'])}`; gsom_env {prov['build']['gsom_env_version']}.",
        "",
        "## Summary (rows with status `ok`)",
        f"{s['rows']} rows, {s['ok']} `ok` (status counts {s['status']}), {s['converged']} converged, "
        f"{s['any_param_at_bound']} with a parameter on a search bound, {s['omega_L_finite']} with omega^L.",
        "",
        "| column | median | p10 | p90 | min | max |",
        "|---|---|---|---|---|---|",
    ]
    for group in ("params_ok", "errors_ok"):
        for c, q in s[group].items():
            if q["n"]:
                lines.append(
                    f"| {c} | {q['median']:.3g} | {q['p10']:.3g} | {q['p90']:.3g} | {q['min']:.3g} | {q['max']:.3g} |"
                )
    q = s["omega_L_ok"]
    if q["n"]:
        lines.append(
            f"| omega_L (n={q['n']}) | {q['median']:.3g} | {q['p10']:.3g} | {q['p90']:.3g} | {q['min']:.3g} | {q['max']:.3g} |"
        )
    lines.append("")
    lines.append(f"File `{name}.csv`, SHA-256 `{prov['sha256']}`.")
    return "\n".join(lines) + "\n"


def build_source(key: str, names: list[str], data: Path, out_dir: Path) -> list[dict]:
    dataset, loader_call, loader, opts = SOURCES[key]
    ds = DATASETS[dataset]
    t0 = time.perf_counter()
    print(f"[{key}] loading {dataset} from {data} ...", flush=True)
    loaded = loader(data)
    print(f"[{key}] {loaded.summary()}", flush=True)
    made = []
    with tempfile.TemporaryDirectory(prefix=f"gsom_pop_{key}_") as tmp:
        traj, drv = Path(tmp) / "traj.parquet", Path(tmp) / "drivers.csv"
        loaded.table.to_parquet(traj, index=False)
        argv = _attributes_argv(traj, drv, opts)
        print(
            f"[{key}] gsom-env {' '.join(argv[:1] + ['traj.parquet', '--out', 'drivers.csv'] + argv[4:])}", flush=True
        )
        rc = gsom_env_main(argv)
        if rc != 0:
            raise SystemExit(f"build_populations: gsom-env attributes failed on {dataset} (exit {rc})")
        full = read_drivers(drv)
    for name in names:
        _, vtype, title, use, cite = POPULATIONS[name]
        d = full[(full["vehicle_type"] == vtype) & (full["pair_status"] != "no_leader")]
        dropped = int(((full["vehicle_type"] == vtype) & (full["pair_status"] == "no_leader")).sum())
        d = d[[c for c in full.columns if c in KEPT_COLUMNS]].reset_index(drop=True)
        csv = out_dir / f"{name}.csv"
        with atomic_path(csv) as tmp_csv:
            d.to_csv(tmp_csv, index=False, float_format=FLOAT_FORMAT)
        sha = hashlib.sha256(csv.read_bytes()).hexdigest()
        cfg = asdict(CalibrationConfig(seed=SEED))
        prov = {
            "name": name,
            "title": title,
            "use": use,
            "vehicle_type": vtype,
            "source": {
                "dataset": dataset,
                "repo": ds.repo,
                "commit": ds.commit,
                "url": ds.source,
                "terms": ds.terms,
            },
            "cite": cite,
            "selection": {
                "vehicle_type": vtype,
                "note": f"rows of vehicle_type {vtype} that had a leader; {dropped} {vtype} vehicles without a "
                "leader (platoon heads, pure leaders) dropped",
                "no_leader_dropped": dropped,
            },
            "columns": list(d.columns),
            "build": {
                "commands": [
                    f"python scripts/build_populations.py --data-dir DATA_DIR --only {name}",
                    "# which runs:",
                    f"#   {loader_call}.table.to_parquet('traj.parquet')",
                    f"#   gsom-env attributes traj.parquet --out drivers.csv --seed {SEED} {' '.join(opts)} --no-plots",
                    f"#   rows vehicle_type == {vtype!r} and pair_status != 'no_leader', columns KEPT_COLUMNS",
                ],
                "loader": loader_call,
                "attributes_options": ["--seed", str(SEED), *opts],
                "float_format": FLOAT_FORMAT,
                "seed": SEED,
                "calibration": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.items()},
                "search_bounds": {k: list(v) for k, v in BOUNDS.items()},
                "gsom_env_version": __version__,
            },
            "loader_report": {"dropped": {k: int(v) for k, v in loaded.dropped.items() if v}, "notes": loaded.notes},
            "summary": summarize(d),
            "sha256": sha,
        }
        write_json_atomic(out_dir / f"{name}.json", prov)
        write_text_atomic(out_dir / f"{name}.md", _markdown(name, prov))
        s = prov["summary"]
        print(
            f"[{key}] wrote {csv} ({csv.stat().st_size / 1e3:.1f} KB): {s['rows']} rows, {s['ok']} ok, "
            f"{time.perf_counter() - t0:.0f} s",
            flush=True,
        )
        made.append(prov)
    return made


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-dir", type=Path, default=None, help="default: $GSOM_ENV_DATA or the user cache")
    ap.add_argument("--only", default=",".join(POPULATIONS), help="comma-separated populations to rebuild")
    ap.add_argument("--out-dir", type=Path, default=DATA_DIR, help="default: the package's populations/data")
    a = ap.parse_args(argv)
    want = [n for n in a.only.split(",") if n]
    unknown = sorted(set(want) - set(POPULATIONS))
    if unknown:
        ap.error(f"unknown population(s) {unknown}; choose from {list(POPULATIONS)}")
    data = Path(a.data_dir) if a.data_dir is not None else data_dir()
    for key in SOURCES:
        names = [n for n in POPULATIONS if n in want and POPULATIONS[n][0] == key]
        if not names:
            continue
        folder = data / SOURCES[key][0]
        if not folder.is_dir():
            raise SystemExit(
                f"build_populations: {folder} not found; fetch it with `gsom-env data fetch {SOURCES[key][0]}` "
                "or pass --data-dir"
            )
        made = build_source(key, names, data, a.out_dir)
        for p in made:
            print(json.dumps({"population": p["name"], "rows": p["summary"]["rows"], "ok": p["summary"]["ok"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
