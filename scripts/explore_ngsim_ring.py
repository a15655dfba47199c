"""Do rings of real (NGSIM I-80) drivers form stop-and-go waves? The sweep behind the ``ngsim_ring`` task.

    python scripts/explore_ngsim_ring.py --json results/ngsim_ring/explore.json [--seeds 10] [--quick]

Uncontrolled traffic through the public env API: ``RingCore`` with ``drivers_csv="ngsim_i80"``
(every one of the N vehicles, the AV slot included, a driver resampled from the shipped table) and
``av_policy="human"``; vehicle count x ring length (densities from free flow to jam) x the config's
``human_accel_noise_mps2``, ``--seeds`` episodes each (env i of a setting seeded with seed i, so
every setting sees the same driver draws at the same seed). Per episode (``episode_summary``):

- ``v_star_mps``: the ring's uniform-flow speed v* of the drawn drivers (``equilibrium_speed_mps``);
- ``mean_speed_mps``, ``speed_std_mps`` (the std of the vehicles' speeds at each step, averaged over
  the control steps), ``ratio`` = speed_std / v* (None when v* < 0.05 m/s: a jammed ring),
  ``wave_std_mps`` (spatial std of the 20 m x 5 s Edie cell speeds, averaged over the rows),
  ``collision`` (in the control phase) and ``warmup_collision`` (the reset refused the episode);
- the linear analysis of the drawn drivers at their uniform-flow gaps
  (:func:`gsom_env.micro.ovm.ring_low_frequency_growth`: > 0 means the ring amplifies long waves;
  ``share_unstable``: drivers with :func:`~gsom_env.micro.ovm.string_stability_margin` > 0).

The env draws each table driver's acceleration noise from ``DriverDistribution``'s default
U(0.05, 0.3) m/s^2; the sweep includes the config key to measure whether it acts. A second arm
(``micro``) runs the same drawn drivers in :func:`gsom_env.micro.ring.simulate` (pure OVM, no
human failsafe) from the same uniform flow with noise std ``--micro-noise`` (0 = noise-free), so
the role of noise is measured too. Summaries per setting: means over the seeds (and the min and
max of ``ratio``). Writes ``--json``, and beside it ``<stem>.md`` (tables) and ``<stem>.png``
(speed std / v* against density), atomically. One thread; about 2-4 minutes on a busy machine.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from gsom_env.envs.core import RingCore
from gsom_env.errors import GsomError
from gsom_env.fileio import atomic_path, write_json_atomic, write_text_atomic
from gsom_env.micro.ovm import OVMParams, ring_equilibrium, ring_low_frequency_growth, string_stability_margin
from gsom_env.micro.ring import RingState, simulate
from gsom_env.populations import resolve_drivers
from gsom_env.recon.drivers import read_drivers

POPULATION = "ngsim_i80"
MIN_V_STAR_MPS = 0.05  # below this the ring is jammed and speed std / v* is not defined
WAVE_RATIO = 0.25  # the brief's threshold: speed std >= 0.25 v*


def _base_config(a, n: int, length_m: float, noise: float) -> dict:
    return {
        "drivers_csv": POPULATION,
        "av_policy": "human",
        "num_vehicles": n,
        "ring_length_m": float(length_m),
        "human_accel_noise_mps2": float(noise),
        "warmup_s": a.warmup_s,
        "control_steps": a.control_steps,
        "dt_s": a.dt_s,
    }


def _linear(p: OVMParams, length_m: float) -> dict:
    v, gaps = ring_equilibrium(length_m, p)
    g = float(ring_low_frequency_growth(gaps, p))
    return {
        "growth": g if np.isfinite(g) else None,  # None: a driver on a flat V_opt branch damps all long waves
        "linearly_unstable": bool(g > 0),
        "share_unstable": float(np.mean(string_stability_margin(gaps, p) > 0)),
    }


def _refusal(err: GsomError) -> str | None:
    msg = str(err)
    if "warm-up" in msg and "collision" in msg:
        return "warmup_collision"
    if "no room to move" in msg:
        return "jam"
    return None


def _episodes(a, n: int, length_m: float, noise: float, seeds: list[int]) -> tuple[list[dict], list[OVMParams]]:
    """The episodes of one setting; a warm-up collision (the reset refuses the batch) is retried per seed."""
    cfg = _base_config(a, n, length_m, noise)
    try:
        core = RingCore(len(seeds), cfg, threads=1)
        core.seed_each(seeds)
        core.reset()
        groups = [(core, list(range(len(seeds))), seeds)]
    except GsomError as err:
        if _refusal(err) is None:
            raise
        groups = []
        for s in seeds:
            c = RingCore(1, cfg, threads=1)
            c.seed_each([s])
            try:
                c.reset()
            except GsomError as e1:
                if _refusal(e1) is None:
                    raise
                groups.append((_refusal(e1), [0], [s]))
                continue
            groups.append((c, [0], [s]))
    rows, params = [], []
    for c, ids, ss in groups:
        if isinstance(c, str):  # the env refused this draw: a jam (no room to move) or a warm-up collision
            rows.append({"seed": ss[0], "refused": c, "warmup_collision": c == "warmup_collision", "collision": False})
            params.append(None)
            continue
        act = np.zeros((c.E, c.slots))
        while not (c.terminated | c.truncated).all():
            c.step(act)
        for e, s in zip(ids, ss):
            m = c.episode_summary(e)
            v = m["equilibrium_speed_mps"]
            p = c.driver_params(e)
            rows.append(
                {
                    "seed": s,
                    "v_star_mps": v,
                    "mean_speed_mps": m["mean_speed_mps"],
                    "speed_std_mps": m["speed_std_mps"],
                    "ratio": m["speed_std_mps"] / v if v >= MIN_V_STAR_MPS else None,
                    "wave_std_mps": m["wave_std_mps"],
                    "min_gap_m": m["min_gap_m"],
                    "collision": bool(m["collision"]),
                    "warmup_collision": False,
                    **_linear(p, length_m),
                }
            )
            params.append(p)
    return rows, params


def _micro(a, params: list[OVMParams | None], length_m: float, noise: float, seeds: list[int]) -> list[dict]:
    """The same drivers in the pure-OVM simulator from uniform flow (+ 1 m offsets), noise std ``noise``."""
    keep = [(p, s) for p, s in zip(params, seeds) if p is not None]
    if not keep:
        return []
    P = OVMParams(*(np.stack([getattr(p, f) for p, _ in keep]) for f in OVMParams.__dataclass_fields__))
    E, N = P.shape
    rng = np.random.default_rng(12345)
    pos = np.zeros((E, N))
    v0 = np.zeros(E)
    for e in range(E):
        pe = OVMParams(*(getattr(P, f)[e] for f in OVMParams.__dataclass_fields__))
        v, gaps = ring_equilibrium(length_m, pe)
        # vehicle k's leader is k + 1 (as RingCore places them): x_k = sum_{j<k} (gap_j + length of j's leader)
        lead_len = np.roll(pe.length_m, -1)
        x = np.concatenate([[0.0], np.cumsum(gaps[:-1] + lead_len[:-1])])
        pos[e] = x + np.clip(rng.normal(0.0, 1.0, N), -gaps.min() / 4, gaps.min() / 4)
        v0[e] = v
    state = RingState(pos, np.repeat(v0[:, None], N, axis=1), np.zeros((E, N)))
    warm = int(round(a.warmup_s / a.dt_s))
    sim = simulate(
        state,
        P,
        np.full(E, float(length_m)),
        a.dt_s,
        warm + a.control_steps,
        noise_std_mps2=noise if noise > 0 else None,
        seed=7,
        accel_min_mps2=-9.0,
        accel_max_mps2=4.0,
    )
    sp = sim.speed_mps[warm + 1 :]  # (T, E, N), the control phase
    std = sp.std(axis=2).mean(axis=0)
    return [
        {
            "seed": s,
            "v_star_mps": float(v0[e]),
            "speed_std_mps": float(std[e]),
            "ratio": float(std[e] / v0[e]) if v0[e] >= MIN_V_STAR_MPS else None,
            "collision": bool(sim.collided[e]),
        }
        for e, (_, s) in enumerate(keep)
    ]


def _summary(rows: list[dict]) -> dict:
    ok = [r for r in rows if not r.get("refused")]

    def mean(k):
        x = [r[k] for r in ok if r.get(k) is not None]
        return float(np.mean(x)) if x else None

    ratios = [r["ratio"] for r in ok if r.get("ratio") is not None]
    return {
        "episodes": len(rows),
        "v_star_mps": mean("v_star_mps"),
        "mean_speed_mps": mean("mean_speed_mps"),
        "speed_std_mps": mean("speed_std_mps"),
        "ratio": float(np.mean(ratios)) if ratios else None,
        "ratio_min": float(np.min(ratios)) if ratios else None,
        "ratio_max": float(np.max(ratios)) if ratios else None,
        "ratio_median": float(np.median(ratios)) if ratios else None,
        "share_waves": float(np.mean(np.array(ratios) >= WAVE_RATIO)) if ratios else None,
        "jammed": len(ok) - len(ratios),
        "jam_refused": int(sum(r.get("refused") == "jam" for r in rows)),
        "wave_std_mps": mean("wave_std_mps"),
        "collisions": int(sum(bool(r["collision"]) for r in rows)),
        "min_gap_m": float(min(r["min_gap_m"] for r in ok)) if ok and "min_gap_m" in ok[0] else None,
        "warmup_collisions": int(sum(bool(r.get("warmup_collision")) for r in rows)),
        "linearly_unstable": int(sum(bool(r.get("linearly_unstable")) for r in ok))
        if ok and "growth" in ok[0]
        else None,
        "share_unstable": mean("share_unstable"),
    }


def _jam_probability(n: int, length_m: float, draws: int = 20000) -> float:
    """P(sum of N resampled jam gaps s0 + N x 5 m >= L): the share of driver draws the env refuses as jammed
    (rows drawn uniformly with replacement from the ok rows, as DriverDistribution does; fixed seed)."""
    d = read_drivers(POPULATION)
    s0 = d.loc[d["status"] == "ok", "s0_m"].to_numpy(float)
    rng = np.random.default_rng(2024)
    need = s0[rng.integers(0, s0.size, size=(draws, n))].sum(axis=1) + 5.0 * n
    return float(np.mean(need >= length_m))


def _population_linear(speeds) -> dict:
    """Share of the table's ok drivers that are string-unstable in uniform flow at speed v (own gap s0 + T v)."""
    d = read_drivers(POPULATION)
    d = d[d["status"] == "ok"]
    p = OVMParams.of(
        tau_s=d["tau_s"].to_numpy(float),
        beta_per_s=d["beta_per_s"].to_numpy(float),
        s0_m=d["s0_m"].to_numpy(float),
        time_gap_s=d["T_s"].to_numpy(float),
        v_free_mps=d["v_free_mps"].to_numpy(float),
    )
    out = {}
    for v in speeds:
        below = p.v_free_mps > v
        gap = p.s0_m + p.time_gap_s * v
        unstable = (string_stability_margin(gap, p) > 0) & below
        out[f"{v:g}"] = {"share_below_v_free": float(below.mean()), "share_unstable": float(unstable.mean())}
    return {
        "drivers": int(len(d)),
        "by_speed_mps": out,
        "median_margin_per_s": float(np.median(1.0 / p.time_gap_s - 1.0 / (2.0 * p.tau_s) - p.beta_per_s)),
    }


def _rounded(x):
    """``x`` with every float rounded to 6 significant digits (the JSON's size; the numbers are far coarser)."""
    if isinstance(x, float):
        return float(f"{x:.6g}")
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_rounded(v) for v in x]
    return x


def _fmt(x, f="{:.2f}"):
    return "-" if x is None else f.format(x)


def _markdown(res: dict) -> str:
    lines = [
        "# ngsim_ring exploration: uncontrolled rings of NGSIM I-80 drivers",
        "",
        f"`{res['command']}`; {res['seeds']} seeds per setting; warm-up {res['config']['warmup_s']:g} s, "
        f"{res['config']['control_steps']} control steps of {res['config']['dt_s']:g} s; "
        f"{res['elapsed_s']:.0f} s on one thread (shared machine).",
        "",
        "Env arm (RingCore, drivers_csv='ngsim_i80', av_policy='human'). ratio = speed std / v* (mean over "
        "seeds, [min, max]); 'unstable' = seeds whose drawn ring is linearly string-unstable; jam = seeds with v* < 0.05 m/s, (refused) = draws "
        "the env refused because their jam gaps and lengths do not fit the ring.",
        "",
        "| N | L (m) | density (veh/km) | noise key | v* (m/s) | mean speed | speed std | ratio [min, max] | seeds >= 0.25 | wave std | collisions (warm-up) | min gap (m) | unstable | jam (refused, P) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["env"]:
        s = r["summary"]
        lines.append(
            f"| {r['num_vehicles']} | {r['ring_length_m']:g} | {r['density_veh_per_km']:.1f} | {r['noise_key_mps2']:g} | "
            f"{_fmt(s['v_star_mps'])} | {_fmt(s['mean_speed_mps'])} | {_fmt(s['speed_std_mps'])} | "
            f"{_fmt(s['ratio'])} [{_fmt(s['ratio_min'])}, {_fmt(s['ratio_max'])}] | {_fmt(s['share_waves'])} | "
            f"{_fmt(s['wave_std_mps'])} | "
            f"{s['collisions']} ({s['warmup_collisions']}) | {_fmt(s['min_gap_m'])} | {s['linearly_unstable']}/{s['episodes']} | "
            f"{s['jammed']} ({s['jam_refused']}, {s['p_jam_refused']:.3f}) |"
        )
    lines += [
        "",
        f"Noise key: `human_accel_noise_mps2` changed nothing with a drivers table: {res['noise_key_no_effect']}.",
        "",
        "Micro arm (the same drawn drivers, pure OVM `simulate`, no human failsafe), speed std / v* by noise std:",
        "",
        "| N | L (m) | " + " | ".join(f"noise {n:g}: ratio (collisions)" for n in res["micro_noise_mps2"]) + " |",
        "|---|---|" + "---|" * len(res["micro_noise_mps2"]),
    ]
    for r in res["micro"]:
        cells = [f"{_fmt(x['summary']['ratio'])} ({x['summary']['collisions']})" for x in r["by_noise"]]
        lines.append(f"| {r['num_vehicles']} | {r['ring_length_m']:g} | " + " | ".join(cells) + " |")
    lines += ["", "Population (all ok rows of ngsim_i80): share string-unstable in uniform flow at speed v:", ""]
    lines += ["| v (m/s) | share with V_f > v | share unstable |", "|---|---|---|"]
    for v, x in res["population_linear"]["by_speed_mps"].items():
        lines.append(f"| {v} | {x['share_below_v_free']:.2f} | {x['share_unstable']:.2f} |")
    rec = res["recommendation"]
    lines += ["", "## Recommendation", "", "```", *[f"{k}: {v}" for k, v in rec.items()], "```", ""]
    return "\n".join(lines)


def _plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    noise0 = res["noise_keys"][0]
    for n in res["vehicle_counts"]:
        pts = [r for r in res["env"] if r["num_vehicles"] == n and r["noise_key_mps2"] == noise0]
        x = [r["density_veh_per_km"] for r in pts if r["summary"]["ratio"] is not None]
        y = [r["summary"]["ratio"] for r in pts if r["summary"]["ratio"] is not None]
        lo = [r["summary"]["ratio"] - r["summary"]["ratio_min"] for r in pts if r["summary"]["ratio"] is not None]
        hi = [r["summary"]["ratio_max"] - r["summary"]["ratio"] for r in pts if r["summary"]["ratio"] is not None]
        ax.errorbar(x, y, yerr=[lo, hi], marker="o", capsize=3, label=f"env, N = {n} (min-max over seeds)")
    for nz in res["micro_noise_mps2"]:
        for n in res["vehicle_counts"][:1]:
            pts = [r for r in res["micro"] if r["num_vehicles"] == n]
            xy = [
                (r["density_veh_per_km"], b["summary"]["ratio"])
                for r in pts
                for b in r["by_noise"]
                if b["noise_mps2"] == nz and b["summary"]["ratio"] is not None
            ]
            if xy:
                ax.plot(*zip(*xy), ls="--", marker=".", alpha=0.7, label=f"pure OVM, N = {n}, noise {nz:g} m/s^2")
    ax.axhline(WAVE_RATIO, color="k", lw=0.8, ls=":", label=f"{WAVE_RATIO} v*")
    for n, c in zip(res["vehicle_counts"], ("tab:blue", "tab:orange", "tab:green")):
        refused = [
            r["density_veh_per_km"]
            for r in res["env"]
            if r["num_vehicles"] == n and r["noise_key_mps2"] == noise0 and r["summary"]["p_jam_refused"] >= 1e-3
        ]
        if refused:
            ax.axvline(
                min(refused), color=c, lw=0.8, ls="-.", label=f"N = {n}: denser draws refused as jammed (P >= 0.1 %)"
            )
    ax.set_xlabel("density N / L (veh/km)")
    ax.set_ylabel("speed std / v*")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title("Uncontrolled rings of NGSIM I-80 drivers (ngsim_i80)")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight")
    plt.close(fig)


def _recommend(res: dict, n: int) -> dict:
    """In-range: usable, ratio mean >= 0.25 and at least 80 % of the seeds with ratio >= 0.25; pick 3 spread over that
    band. Out-of-range: usable, ratio mean < 0.25 and at most 20 % of the seeds with waves, the nearest on each side.
    Usable: every draw starts (none refused, P(jam) < 0.1 %) and no collision."""
    noise0 = res["noise_keys"][0]
    pts = sorted(
        (r for r in res["env"] if r["num_vehicles"] == n and r["noise_key_mps2"] == noise0),
        key=lambda r: r["ring_length_m"],
    )

    def waves(s):
        return s["ratio"] is not None and s["ratio"] >= WAVE_RATIO and s["share_waves"] >= 0.8 and usable(s)

    def calm(s):
        return s["ratio"] is not None and s["ratio"] < WAVE_RATIO and s["share_waves"] <= 0.2 and usable(s)

    def usable(s):  # every draw of this length starts (no jam refusal, P < 0.1 %) and no collision
        return (
            s["jammed"] + s["jam_refused"] + s["warmup_collisions"] + s["collisions"] == 0 and s["p_jam_refused"] < 1e-3
        )

    band = [r for r in pts if waves(r["summary"])]
    if not band:
        return {
            "num_vehicles": n,
            "finding": f"no usable ring length with speed std >= {WAVE_RATIO} v* on 80 % of seeds",
        }
    lengths = [r["ring_length_m"] for r in band]
    pick = sorted({lengths[0], lengths[len(lengths) // 2], lengths[-1]})
    short = [r for r in pts if r["ring_length_m"] < lengths[0] and calm(r["summary"])]
    long = [r for r in pts if r["ring_length_m"] > lengths[-1] and calm(r["summary"])]
    out_short = short[-1] if short else None
    out_long = long[:2] if long and out_short is None else long[:1]

    def desc(r):
        s = r["summary"]
        return (
            f"{r['ring_length_m']:g} m: v* {_fmt(s['v_star_mps'])} m/s, speed std {_fmt(s['speed_std_mps'])} m/s, "
            f"ratio {_fmt(s['ratio'])} [{_fmt(s['ratio_min'])}, {_fmt(s['ratio_max'])}], seeds with waves "
            f"{_fmt(s['share_waves'])}, jammed {s['jammed']}, "
            f"jam refused {s['jam_refused']} (P {s['p_jam_refused']:.4f}), "
            f"collisions {s['collisions']} (warm-up {s['warmup_collisions']})"
        )

    byL = {r["ring_length_m"]: r for r in pts}
    return {
        "num_vehicles": n,
        "criterion": f"in range: mean speed std / v* >= {WAVE_RATIO} and >= 80 % of seeds >= {WAVE_RATIO}; out of range: "
        f"mean < {WAVE_RATIO} and <= 20 % of seeds >= {WAVE_RATIO}; both: no collision, every draw starts (P(jam) < 0.1 %)",
        "wave_band_m": [lengths[0], lengths[-1]],
        "shorter_out_of_range": "none: every shorter length has waves or is refused as jammed (P(jam) >= 0.1 %); "
        "both out-of-range lengths are longer"
        if out_short is None
        else "ok",
        "in_range_lengths_m": pick,
        "in_range": [desc(byL[L]) for L in pick],
        "out_of_range_lengths_m": [r["ring_length_m"] for r in [out_short, *out_long] if r is not None],
        "out_of_range": [desc(r) for r in [out_short, *out_long] if r is not None],
        "warmup_s": res["config"]["warmup_s"],
        "control_steps": res["config"]["control_steps"],
        "noise": "the env's per-driver U(0.05, 0.3) m/s^2 (drivers_csv ignores human_accel_noise_mps2)",
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, required=True, help="output JSON (the .md and .png go beside it)")
    ap.add_argument("--seeds", type=int, default=20, help="episodes per setting (seeds 0, 1, ...)")
    ap.add_argument("--vehicles", default="22,30", help="vehicle counts, comma-separated")
    ap.add_argument(
        "--spacings-m",
        default="9,10,11,12,13,13.5,14,14.5,15,15.5,16,17,18,20,22,25,30",
        help="ring length per vehicle L / N (m), comma-separated",
    )
    ap.add_argument("--noise-keys", default="0,0.3", help="values of the config's human_accel_noise_mps2")
    ap.add_argument("--micro-noise", default="0,0.1,0.3", help="noise std of the pure-OVM arm (m/s^2)")
    ap.add_argument("--warmup-s", type=float, default=300.0)
    ap.add_argument("--control-steps", type=int, default=3000)
    ap.add_argument("--dt-s", type=float, default=0.1)
    ap.add_argument("--quick", action="store_true", help="3 seeds, N = 22, 5 spacings (a smoke run)")
    a = ap.parse_args(argv)
    if a.quick:
        a.seeds, a.vehicles, a.spacings_m = 3, "22", "9,12,15,20,30"
    counts = [int(x) for x in a.vehicles.split(",")]
    spacings = [float(x) for x in a.spacings_m.split(",")]
    noise_keys = [float(x) for x in a.noise_keys.split(",")]
    micro_noise = [float(x) for x in a.micro_noise.split(",")]
    seeds = list(range(a.seeds))
    t0 = time.perf_counter()
    env_rows, micro_rows = [], []
    grid = [(n, s, nz) for n in counts for s in spacings for nz in noise_keys]
    same = True
    for n, sp, nz in tqdm(grid, desc="env settings", unit="setting"):
        L = round(n * sp, 6)
        rows, params = _episodes(a, n, L, nz, seeds)
        env_rows.append(
            {
                "num_vehicles": n,
                "ring_length_m": L,
                "spacing_m": sp,
                "density_veh_per_km": 1000.0 * n / L,
                "noise_key_mps2": nz,
                "episodes": rows,
                "summary": {**_summary(rows), "p_jam_refused": _jam_probability(n, L)},
            }
        )
        if nz != noise_keys[0]:
            ref = next(
                r
                for r in env_rows
                if r["num_vehicles"] == n and r["spacing_m"] == sp and r["noise_key_mps2"] == noise_keys[0]
            )
            same &= ref["episodes"] == rows
        else:
            micro_rows.append(
                {
                    "num_vehicles": n,
                    "ring_length_m": L,
                    "density_veh_per_km": 1000.0 * n / L,
                    "by_noise": [
                        {"noise_mps2": m, "summary": _summary(r), "episodes": r}
                        for m in micro_noise
                        for r in [_micro(a, params, L, m, seeds)]
                    ],
                }
            )
    res = {
        "command": "python scripts/explore_ngsim_ring.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "population": POPULATION,
        "population_table": str(resolve_drivers(POPULATION).name),
        "seeds": a.seeds,
        "vehicle_counts": counts,
        "spacings_m": spacings,
        "noise_keys": noise_keys,
        "micro_noise_mps2": micro_noise,
        "config": {"warmup_s": a.warmup_s, "control_steps": a.control_steps, "dt_s": a.dt_s, "av_policy": "human"},
        "noise_key_no_effect": bool(same) if len(noise_keys) > 1 else None,
        "env": env_rows,
        "micro": micro_rows,
        "population_linear": _population_linear([0, 1, 2, 3, 4, 5, 6, 8, 10, 12, 15]),
    }
    res["elapsed_s"] = time.perf_counter() - t0
    res["recommendation"] = {f"N{n}": _recommend(res, n) for n in counts}
    out = a.json
    write_json_atomic(out, _rounded(res), indent=None)  # compact: per-episode rows of every setting
    write_text_atomic(out.with_suffix(".md"), _markdown(res))
    _plot(res, out.with_suffix(".png"))
    print(_markdown(res).split("## Recommendation")[1])
    print(f"wrote {out}, {out.with_suffix('.md')}, {out.with_suffix('.png')} in {res['elapsed_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
