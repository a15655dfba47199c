"""The outputs of a study (:mod:`agents.study`), all written atomically into one folder, in this
order (so a large grid has its numbers on disk before any figure is drawn):

1. ``study.json``: the grid, seeds, populations, ``paired`` (the paired differences against the
   reference policy, per grid cell and ring length), ``stopping``, every point with its
   per-episode records and intervals (``metrics``: {name: {mean, ci95, n}}), ``figures`` (the
   files and what they show) and ``run`` (backend, wall time, code version: the only part that
   differs between backends);
2. ``study.md``: the paired differences (one table per human spread and ring length, rows policy x
   AV share, ``diff ± 95 % half-width``), then the means (same layout, ``mean ± half-width``), the
   definitions, the stopping rule and links to the figures;
3. ``paired_<spread>.png``: paired differences against AV share with 95 % error bars, one row of
   panels per ring length (and ``pooled``), one line per policy;
   ``impact_<spread>.png``: the per-length means with 95 % bars, the same layout;
   ``fd_<i>_<policy>.png``: the FD scatter (flow vs density) of the first episodes of every
   setting, coloured by the cell attribute omega; rows human spread, columns AV share.

Figures stay readable on any grid: each shows at most :data:`FIGURE_CAPS` of each axis (ring
lengths, policies, human spreads, AV shares; evenly spaced picks that keep the first and last,
policies in the grid's order with the reference first); everything else is in ``study.json``
only, and ``study.md`` says what was left out.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from gsom_env.errors import OutputError
from gsom_env.fileio import atomic_path, write_json_atomic, write_text_atomic

__all__ = ["check_out", "write_study", "markdown", "figure_plan", "COLUMNS", "PAIRED_COLUMNS", "IMPACT", "FIGURE_CAPS"]

COLUMNS = (
    ("score", "score", 3),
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
PAIRED_COLUMNS = (
    ("score", "score", 3),
    ("mean_speed_mps", "mean speed (m/s)", 2),
    ("speed_std_mps", "speed std (m/s)", 2),
    ("throughput_vph", "throughput (veh/h)", 0),
    ("wave_std_mps", "wave std (m/s)", 2),
    ("fd_spread_vph", "FD spread (veh/h)", 1),
    ("omega_spread", "omega spread", 2),
    ("wave_growth_per_s", "wave growth (1/s)", 4),
    ("collision", "collisions", 2),
)
IMPACT = (
    ("score", "score"),
    ("mean_speed_mps", "mean speed (m/s)"),
    ("speed_std_mps", "speed std (m/s)"),
    ("throughput_vph", "throughput (veh/h)"),
    ("fd_spread_vph", "FD spread (veh/h)"),
    ("wave_growth_per_s", "measured wave growth (1/s)"),
)
FIGURE_CAPS = {"lengths": 4, "policies": 6, "spreads": 6, "shares": 8}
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


def _fmt_diff(q: dict | None, digits: int) -> str:
    if q is None or q["diff"] is None:
        return "n/a"
    ci = "n/a" if q["ci95"] is None else f"{q['ci95']:.{digits}f}"
    return f"{q['diff']:+.{digits}f} ± {ci}"


def _pick(values: list, k: int) -> list:
    """At most ``k`` of ``values``, evenly spaced, first and last kept."""
    if len(values) <= k:
        return list(values)
    idx = sorted({int(round(i)) for i in np.linspace(0, len(values) - 1, k)})
    return [values[i] for i in idx]


def _lengths(result) -> list:
    g = result["grid"]["lengths"]
    return [None] if g == "drawn" else [float(x) for x in g]


def figure_plan(result: dict) -> dict:
    """The figure files of ``result`` and which lengths / policies / spreads / shares they show
    (:data:`FIGURE_CAPS`); decided before anything is drawn."""
    g = result["grid"]
    ref = g.get("reference", g["policies"][0])
    pols = [ref] + [p for p in g["policies"] if p != ref]
    shown = {
        "lengths": _pick(_lengths(result), FIGURE_CAPS["lengths"]),
        "policies": pols[: FIGURE_CAPS["policies"]],
        "spreads": _pick(list(g["human_spread"]), FIGURE_CAPS["spreads"]),
        "shares": _pick(list(g["av_share"]), FIGURE_CAPS["shares"]),
    }
    files = []
    for h in shown["spreads"]:
        if len(pols) > 1:
            files.append(f"paired_{_spread_name(h)}.png")
        files.append(f"impact_{_spread_name(h)}.png")
    for p in shown["policies"]:
        files.append(f"fd_{g['policies'].index(p)}_{_slug(p)}.png")
    full = {"lengths": _lengths(result), "policies": pols, "spreads": list(g["human_spread"]), "shares": g["av_share"]}
    left = {k: [v for v in full[k] if v not in shown[k]] for k in shown}
    return {"files": files, "caps": dict(FIGURE_CAPS), "shown": shown, "left_out": left}


def write_study(out: Path, result: dict, scatter: dict) -> dict:
    """Write study.json, then study.md, then every figure; return {name: path}."""
    out.mkdir(parents=True, exist_ok=True)
    plan = figure_plan(result)
    result["figures"] = plan
    write_json_atomic(out / "study.json", result)
    write_text_atomic(out / "study.md", markdown(result))
    files = {}
    g = result["grid"]
    for h in plan["shown"]["spreads"]:
        if len(g["policies"]) > 1:
            path = out / f"paired_{_spread_name(h)}.png"
            _paired_plot(result, h, plan["shown"], path)
            files[path.name] = path
        path = out / f"impact_{_spread_name(h)}.png"
        _impact_plot(result, h, plan["shown"], path)
        files[path.name] = path
    for p in plan["shown"]["policies"]:
        path = out / f"fd_{g['policies'].index(p)}_{_slug(p)}.png"
        _fd_plot(result, p, scatter, plan["shown"], path)
        files[path.name] = path
    return files


def _points(result, **match) -> list:
    return [p for p in result["points"] if all(p[k] == v for k, v in match.items())]


def _paired(result, **match) -> list:
    return [q for q in result["paired"] if all(q[k] == v for k, v in match.items())]


def _length_name(L) -> str:
    if L is None or L == "drawn":
        return "drawn from the task range"
    if L == "pooled":
        return "pooled over the lengths"
    return f"{L:g} m"


def _stopping_text(result) -> str:
    s = result["stopping"]
    if s["rule"] == "fixed":
        return f"Fixed number of episodes: {s['episodes']} per point."
    last = s["rounds"][-1]
    worst = "n/a" if last["worst_ci95"] is None else f"{last['worst_ci95']:.4g}"
    how = (
        f"reached after {len(s['rounds'])} round(s)"
        if s["stopped"] == "target_reached"
        else f"**not reached**: the cap of {s['max_episodes']} episodes was hit with {last['items_above']} of "
        f"{last['items']} differences still wider"
    )
    return (
        f"Target interval width: every paired difference of `{s['metric']}` with ci95 <= {s['target_ci95']:g}, "
        f"adding {s['batch_episodes']} new seeds per round after the first {s['first_episodes']}; {how}, "
        f"{s['episodes']} episodes per point (widest ci95 {worst})."
    )


def markdown(result: dict) -> str:
    g = result["grid"]
    seeds = result["seeds"]
    ref = g.get("reference", g["policies"][0])
    lines = [
        f"# Heterogeneity study: {result['task']}",
        "",
        f"AV share {g['av_share']} x human spread {g['human_spread']} x policies {g['policies']} x ring length "
        f"{g['lengths']}; {g['episodes']} episodes per point on the development seeds {seeds[0]}-{seeds[-1]} "
        f"(`{result['protocol_version']}`, failsafe on). Common random numbers: every point runs the same seeds, "
        "so an episode's drivers, initial state and noise are the same under every policy and only the AV "
        "controller differs. AV share 0 is uncontrolled traffic, the same episodes for every policy; `human` is "
        "uncontrolled traffic at every share (the AV slots drive as themselves). Definitions: docs/studies.md "
        "and `agents/study.py`.",
        "",
        _stopping_text(result),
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
    refused = sum(p.get("refused", 0) for p in result["points"])
    if refused:
        total = sum(len(p["episodes"]) for p in result["points"])
        lines.append(
            f"- refused draws: {refused} of {total} point-episodes did not start (the env refused the draw: its "
            "drivers' jam gaps and lengths exceed the ring, or the warm-up collided); they count in no interval, "
            "and the same seeds are refused under every policy (column `refused`; reasons in study.json)"
        )
    lines.append("")
    paired_lengths = [("drawn" if L is None else L) for L in _lengths(result)]
    if g.get("pool_lengths"):
        paired_lengths.append("pooled")
    if len(g["policies"]) > 1:
        lines += [
            f"## Paired differences against `{ref}`",
            "",
            f"policy minus `{ref}` on the same seeds: mean of the per-seed differences ± the half-width of the "
            "95 % paired t-interval t_{0.975, n-1} sd / sqrt(n); n = seeds with a finite pair (score's). "
            "Share 0 is uncontrolled traffic under both, so its differences are exactly 0.",
            "",
        ]
        head = "| policy | AV share (AVs) | n | " + " | ".join(c for _, c, _ in PAIRED_COLUMNS) + " |"
        for h in g["human_spread"]:
            for L in paired_lengths:
                where = "the task's humans" if h is None else f"human spread {h:g}"
                lines += [
                    f"### {where}, ring length {_length_name(L)}",
                    "",
                    head,
                    "|---|---|---|" + "---|" * len(PAIRED_COLUMNS),
                ]
                for p in g["policies"]:
                    if p == ref:
                        continue
                    for s in g["av_share"]:
                        cell = {
                            q["metric"]: q
                            for q in _paired(result, policy=p, human_spread=h, av_share=float(s), ring_length_m=L)
                        }
                        if not cell:
                            continue
                        a = next(iter(cell.values()))["num_avs"]
                        n = cell.get("score", next(iter(cell.values())))["n"]
                        avs = "no AV" if a == 0 else f"{a} AVs"
                        lines.append(
                            f"| {p} | {float(s):g} ({avs}) | {n} | "
                            + " | ".join(_fmt_diff(cell.get(k), d) for k, _, d in PAIRED_COLUMNS)
                            + " |"
                        )
                lines.append("")
    lines += ["## Means per ring length", "", "Mean ± 95 % half-width over the episodes (t-interval).", ""]
    head = "| policy | AV share (AVs) | n | refused | " + " | ".join(c for _, c, _ in COLUMNS) + " |"
    for h in g["human_spread"]:
        for L in _lengths(result):
            where = "the task's humans" if h is None else f"human spread {h:g}"
            lines += [
                f"### {where}, ring length {_length_name(L)}",
                "",
                head,
                "|---|---|---|---|" + "---|" * len(COLUMNS),
            ]
            for p in _points(result, human_spread=h, ring_length_m=L):
                avs = "no AV" if p["num_avs"] == 0 else f"{p['num_avs']} AVs"
                lines.append(
                    f"| {p['policy']} | {p['av_share']:g} ({avs}) | {p['metrics']['score']['n']} | "
                    f"{p.get('refused', 0)} | " + " | ".join(_fmt(p["metrics"][k], d) for k, _, d in COLUMNS) + " |"
                )
            lines.append("")
    plan = result.get("figures") or figure_plan(result)
    lines += ["## Figures", ""]
    left = {k: v for k, v in plan["left_out"].items() if v}
    if left:
        what = "; ".join(f"{k} {v}" for k, v in left.items())
        lines += [
            f"The figures show at most {plan['caps']} of each axis; left out of them (in study.json and the tables "
            f"above only): {what}.",
            "",
        ]
    for name in plan["files"]:
        lines += [f"![{name[:-4]}]({name})", ""]
    run = result["run"]
    lines += [
        f"Run: backend `{run['backend']}`, {run['episodes']} episodes in {run['jobs']} batched jobs "
        f"({run['tasks']} tasks, {run.get('rounds', 1)} round(s)), {run['wall_s']:.1f} s, code {run['code_version']}.",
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


def _grid_plot(result, h, shown, path, rows, series, metrics, title, ylabel_suffix, zero_line) -> None:
    """Rows of panels (one per ring length in ``rows``), one column per metric; ``series(pol, L,
    key)`` gives (x, y, err) of one line."""
    plt = _plt()
    height = 2.4 * len(rows) + 1.0
    fig, axes = plt.subplots(len(rows), len(metrics), figsize=(2.9 * len(metrics), height), squeeze=False)
    # a fixed layout (constrained layout costs twice the drawing time on a grid of panels)
    fig.subplots_adjust(left=0.06, right=0.99, top=1 - 0.55 / height, bottom=0.75 / height, wspace=0.38, hspace=0.42)
    for r, L in enumerate(rows):
        for c, (key, label) in enumerate(metrics):
            ax = axes[r, c]
            for i, pol in enumerate(shown["pols"]):
                x, y, e = series(pol, L, key)
                ok = [k for k, v in enumerate(y) if v is not None]
                if not ok:
                    continue
                ax.errorbar(
                    [x[k] for k in ok],
                    [y[k] for k in ok],
                    yerr=[0.0 if e[k] is None else e[k] for k in ok],
                    color=f"C{i}",
                    marker="o",
                    ms=4,
                    capsize=3,
                    label=pol,
                )
            if zero_line:
                ax.axhline(0.0, color="0.5", lw=0.8, ls="--")
            if r == len(rows) - 1:
                ax.set_xlabel("AV share", fontsize=8)
            ax.set_title(f"{label}{ylabel_suffix}", fontsize=8)
            if c == 0:
                ax.set_ylabel(_length_name(L) if L not in (None, "drawn") else "drawn lengths", fontsize=8)
            ax.tick_params(labelsize=7)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 6), fontsize=8, frameon=False)
    where = "the task's humans" if h is None else f"human spread {h:g}"
    fig.suptitle(f"{result['task']}, {where}: {title}", fontsize=10)
    _save(fig, path)
    plt.close(fig)


def _paired_plot(result: dict, h, shown: dict, path: Path) -> None:
    g = result["grid"]
    ref = g.get("reference", g["policies"][0])
    rows: list = [("drawn" if L is None else L) for L in shown["lengths"]]
    if g.get("pool_lengths"):
        rows.append("pooled")
    shares = [float(s) for s in g["av_share"]]

    def series(pol, L, key):
        cell = {q["av_share"]: q for q in _paired(result, policy=pol, human_spread=h, ring_length_m=L, metric=key)}
        return (
            shares,
            [cell[s]["diff"] if s in cell else None for s in shares],
            [cell[s]["ci95"] if s in cell else None for s in shares],
        )

    pols = [p for p in shown["policies"] if p != ref]
    _grid_plot(
        result,
        h,
        {"pols": pols},
        path,
        rows,
        series,
        IMPACT,
        f"paired difference against {ref} (same seeds), mean ± 95 % paired interval",
        f" − {ref}",
        True,
    )


def _impact_plot(result: dict, h, shown: dict, path: Path) -> None:
    def series(pol, L, key):
        pts = sorted(_points(result, policy=pol, human_spread=h, ring_length_m=L), key=lambda p: p["av_share"])
        return (
            [p["av_share"] for p in pts],
            [p["metrics"][key]["mean"] for p in pts],
            [p["metrics"][key]["ci95"] for p in pts],
        )

    _grid_plot(
        result,
        h,
        {"pols": shown["policies"]},
        path,
        shown["lengths"],
        series,
        IMPACT,
        "impact of AV penetration per ring length, mean ± 95 % interval",
        "",
        False,
    )


def _fd_plot(result: dict, policy: str, scatter: dict, shown: dict, path: Path) -> None:
    plt = _plt()
    shares = shown["shares"]
    spreads = shown["spreads"]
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
