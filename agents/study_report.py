"""The outputs of a study (:mod:`agents.study`), all written atomically into one folder:

- ``study.json``: the grid, seeds, populations, every point with its per-episode records and
  its intervals (``metrics``: {name: {mean, ci95, n}}), and ``run`` (backend, wall time, code
  version: the only part that differs between backends);
- ``study.md``: one table per human spread (and ring length), rows policy x AV share,
  ``mean ± 95 % half-width``, the definitions and links to the figures;
- ``impact_<spread>.png``: metrics against AV share, one line per policy (per length);
- ``fd_<policy>.png``: the FD scatter (flow vs density) of the first episodes of every setting,
  coloured by the cell attribute omega; rows human spread, columns AV share.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from gsom_env.errors import OutputError
from gsom_env.fileio import atomic_path, write_json_atomic, write_text_atomic

__all__ = ["check_out", "write_study", "markdown", "COLUMNS", "IMPACT"]

COLUMNS = (
    ("mean_speed_mps", "mean speed (m/s)", 2),
    ("speed_std_mps", "speed std (m/s)", 2),
    ("throughput_vph", "throughput (veh/h)", 0),
    ("fd_spread_vph", "FD spread (veh/h)", 1),
    ("omega_mean", "omega mean", 2),
    ("omega_spread", "omega spread", 2),
    ("recon_error", "E_FD (%)", 1),
    ("linear_growth_s2", "linear growth (s^2)", 2),
    ("unstable_share", "unstable share", 2),
    ("wave_growth_per_s", "wave growth (1/s)", 4),
    ("collision", "collisions", 2),
)
IMPACT = (
    ("mean_speed_mps", "mean speed (m/s)"),
    ("speed_std_mps", "speed std (m/s)"),
    ("throughput_vph", "throughput (veh/h)"),
    ("fd_spread_vph", "FD spread (veh/h)"),
    ("omega_spread", "omega spread"),
    ("wave_growth_per_s", "measured wave growth (1/s)"),
)
_OUTPUTS = ("study.json", "study.md")


def check_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file; give a folder")
    for f in _OUTPUTS:
        if (out / f).exists() and not force:
            raise OutputError(
                f"{out / f} exists: refusing to overwrite a study; pass --force to replace it or choose another --out"
            )


def _slug(text) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", str(text)).strip("_")[:60] or "policy"


def _spread_name(h) -> str:
    return "task" if h is None else f"spread_{h:g}"


def _fmt(m: dict, digits: int) -> str:
    if m["mean"] is None:
        return "n/a"
    return f"{m['mean']:.{digits}f} ± {m['ci95']:.{digits}f}"


def write_study(out: Path, result: dict, scatter: dict) -> dict:
    """Write every output; return {name: path}."""
    out.mkdir(parents=True, exist_ok=True)
    files = {}
    for h in result["grid"]["human_spread"]:
        path = out / f"impact_{_spread_name(h)}.png"
        _impact_plot(result, h, path)
        files[path.name] = path
    for i, p in enumerate(result["grid"]["policies"]):
        path = out / f"fd_{i}_{_slug(p)}.png"
        _fd_plot(result, p, scatter, path)
        files[path.name] = path
    result["figures"] = sorted(files)
    write_json_atomic(out / "study.json", result)
    write_text_atomic(out / "study.md", markdown(result))
    return files


def _lengths(result) -> list:
    g = result["grid"]["lengths"]
    return [None] if g == "drawn" else [float(x) for x in g]


def _points(result, **match) -> list:
    return [p for p in result["points"] if all(p[k] == v for k, v in match.items())]


def markdown(result: dict) -> str:
    g = result["grid"]
    seeds = result["seeds"]
    lines = [
        f"# Heterogeneity study: {result['task']}",
        "",
        f"AV share {g['av_share']} x human spread {g['human_spread']} x policies {g['policies']} x ring length "
        f"{g['lengths']}; {g['episodes']} episodes per point on the development seeds {seeds[0]}-{seeds[-1]} "
        f"(`{result['protocol_version']}`, failsafe on). Mean ± 95 % half-width over the episodes "
        "(t-interval). AV share 0 is uncontrolled traffic, the same episodes for every policy; `human` is "
        "uncontrolled traffic at every share (the AV slots drive as themselves). Definitions: docs/studies.md "
        "and `agents/study.py`.",
        "",
    ]
    pops = result["populations"]
    for role, p in (("humans", pops["humans"]), ("AVs", pops["avs"])):
        if p:
            lines.append(
                f"- {role}: calibrated population `{p['source']}` ({p['rows']} {p['role']} rows, sha256 "
                f"{p['sha256'][:12]})"
            )
    if result["config"]:
        lines.append(f"- env overrides: `{result['config']}`")
    lines.append("")
    head = "| policy | AV share (AVs) | " + " | ".join(c for _, c, _ in COLUMNS) + " |"
    for h in g["human_spread"]:
        for L in _lengths(result):
            where = "the task's humans" if h is None else f"human spread {h:g}"
            lines += [
                f"## {where}, ring length {'drawn from the task range' if L is None else f'{L:g} m'}",
                "",
                head,
                "|---|---|" + "---|" * len(COLUMNS),
            ]
            for p in _points(result, human_spread=h, ring_length_m=L):
                avs = "no AV" if p["num_avs"] == 0 else f"{p['num_avs']} AVs"
                lines.append(
                    f"| {p['policy']} | {p['av_share']:g} ({avs}) | "
                    + " | ".join(_fmt(p["metrics"][k], d) for k, _, d in COLUMNS)
                    + " |"
                )
            lines.append("")
        lines += [f"![impact of AV share, {_spread_name(h)}](impact_{_spread_name(h)}.png)", ""]
    for i, p in enumerate(g["policies"]):
        lines += [f"![FD scatter coloured by omega: {p}](fd_{i}_{_slug(p)}.png)", ""]
    run = result["run"]
    lines += [
        f"Run: backend `{run['backend']}`, {run['episodes']} episodes in {run['jobs']} batched jobs "
        f"({run['tasks']} tasks), {run['wall_s']:.1f} s, code {run['code_version']}.",
        "",
    ]
    return "\n".join(lines)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)


def _impact_plot(result: dict, h, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5))
    styles = ["-", "--", ":", "-."]
    for i, pol in enumerate(result["grid"]["policies"]):
        for j, L in enumerate(_lengths(result)):
            pts = sorted(_points(result, policy=pol, human_spread=h, ring_length_m=L), key=lambda p: p["av_share"])
            x = [p["av_share"] for p in pts]
            for ax, (key, label) in zip(axes.ravel(), IMPACT):
                y = [p["metrics"][key]["mean"] for p in pts]
                e = [p["metrics"][key]["ci95"] for p in pts]
                ok = [k for k, v in enumerate(y) if v is not None]
                ax.errorbar(
                    [x[k] for k in ok],
                    [y[k] for k in ok],
                    yerr=[e[k] for k in ok],
                    color=f"C{i}",
                    ls=styles[j % len(styles)],
                    marker="o",
                    ms=4,
                    capsize=3,
                    label=pol if L is None else f"{pol}, {L:g} m",
                )
                ax.set_xlabel("AV share")
                ax.set_ylabel(label)
    axes[0, 0].legend(fontsize=7)
    where = "the task's humans" if h is None else f"human spread {h:g}"
    fig.suptitle(f"{result['task']}: impact of AV penetration ({where}); mean ± 95 % interval", fontsize=10)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _fd_plot(result: dict, policy: str, scatter: dict, path: Path) -> None:
    plt = _plt()
    shares = result["grid"]["av_share"]
    spreads = result["grid"]["human_spread"]
    panels = {}
    for r, h in enumerate(spreads):
        for c, s in enumerate(shares):
            runner = "human" if s == 0 else policy
            parts = [
                v
                for (run, sp, key), v in scatter.items()
                if run == runner and sp == h and key.split("|")[0] == repr(float(s))
            ]
            if parts:
                panels[(r, c)] = np.concatenate(parts)
    allv = np.concatenate([v[:, 3] for v in panels.values()]) if panels else np.zeros(1)
    lo, hi = np.percentile(allv, [2, 98]) if allv.size > 1 else (0.0, 1.0)
    if hi <= lo:
        hi = lo + 1e-6
    fig, axes = plt.subplots(
        len(spreads),
        len(shares),
        figsize=(max(2.8 * len(shares) + 1.2, 6.5), 2.5 * len(spreads) + 0.9),
        squeeze=False,
        sharex=True,
        sharey=True,
        layout="constrained",
    )
    sc = None
    for r, h in enumerate(spreads):
        for c, s in enumerate(shares):
            ax = axes[r, c]
            pts = panels.get((r, c))
            if pts is not None and len(pts):
                sc = ax.scatter(
                    pts[:, 0] * 1000,
                    pts[:, 1] * 3600,
                    c=pts[:, 3],
                    s=3,
                    cmap="viridis",
                    vmin=lo,
                    vmax=hi,
                    rasterized=True,
                )
            point = next(
                (
                    p
                    for p in result["points"]
                    if p["policy"] == policy and p["human_spread"] == h and p["av_share"] == s
                ),
                None,
            )
            spread = point["metrics"]["fd_spread_vph"]["mean"] if point else None
            ax.set_title(
                f"share {s:g}, {'task' if h is None else f'h {h:g}'}"
                + (f"\nFD spread {spread:.0f} veh/h" if spread is not None else ""),
                fontsize=7,
            )
            if r == len(spreads) - 1:
                ax.set_xlabel("density (veh/km)", fontsize=7)
            if c == 0:
                ax.set_ylabel("flow (veh/h)", fontsize=7)
            ax.tick_params(labelsize=6)
    if sc is not None:
        fig.colorbar(sc, ax=axes, shrink=0.8, label="omega")
    fig.suptitle(
        f"{result['task']}: FD scatter coloured by omega, policy {policy} (first episodes of each setting)", fontsize=9
    )
    _save(fig, path)
    plt.close(fig)
