"""``gsom-env demo``: the sugiyama22 ring, uncontrolled vs FollowerStopper vs PI with saturation vs
the committed PPO policy, through the evaluation protocol and the reconstruction core.

Writes ``OUT/report.md`` with: the metrics table (protocol subset: 5 fixed seeds at 220, 245,
270 m and the out-of-range 200 and 300 m), space-time speed diagrams of one episode per policy
(vehicle trajectories coloured by speed), the FD scatter of that episode's Edie cells coloured by
the cell attribute omega, and the ring at the end of the episode; plus ``OUT/metrics.json``; with ``--video`` one video per
policy of that episode (``OUT/video_<policy>.mp4``: the ring and its space-time diagram side by
side, :func:`gsom_env.envs.render.render_frame`), linked from the report.
No data files are needed. Runs in about a minute on 2 cores.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gsom_env.fileio import atomic_path, write_json_atomic, write_text_atomic

from .evaluate import PROTOCOL, evaluate

__all__ = ["run_demo", "committed_policy"]

POLICIES = ("human", "followerstopper", "pi_saturation")
SHOW_LENGTH_M = 250.0
VIDEO_FRAME_S, VIDEO_FPS = 1.0, 10.0  # a frame per simulated second, played 10x faster


def committed_policy() -> Path | None:
    """The PPO policy committed with the repository (models/ppo_sugiyama22), if present."""
    p = Path(__file__).resolve().parents[1] / "models" / "ppo_sugiyama22"
    return p if (p / "policy.safetensors").exists() else None


def _episode(policy_name, path, *, config: dict | None = None, video_frame_s: float | None = None):
    """One sugiyama22 episode at SHOW_LENGTH_M: trajectories, final info, final frame, and with
    ``video_frame_s`` the rendered frames (:func:`gsom_env.envs.render.render_frame`: the ring and
    the growing space-time diagram) every ``video_frame_s`` seconds of simulated time."""
    from gsom_env.envs.render import render_frame
    from gsom_env.envs.ring_env import RingMixedEnv

    from .policies import load_policy, policy_interface
    from .protocol import FORCED_CONFIG

    spec = str(path) if path else policy_name
    over = {**(config or {}), **policy_interface(spec), **FORCED_CONFIG}
    probe = RingMixedEnv(config=over, task="sugiyama22")
    pol = load_policy(spec, probe.config, probe.core.obs_dim, probe.core.slots, task="sugiyama22")
    env = RingMixedEnv(config={**over, **getattr(pol, "env_overrides", {})}, task="sugiyama22")
    obs, _ = env.reset(seed=7, options={"ring_length_m": SHOW_LENGTH_M})
    pol.reset()
    dt = env.core.dt * env.config["action_repeat"]  # one record per step() call
    every = None if video_frame_s is None else max(1, int(round(video_frame_s / dt)))
    frames = [render_frame(env.core, 0)] if every else []
    pos, spd = [], []
    info = {}
    for i in range(env.config["control_steps"]):
        obs, r, term, trunc, info = env.step(np.asarray(pol(obs[None])[0], dtype=np.float32))
        state = env.core.vehicle_state(0)
        pos.append(state["position_m"])
        spd.append(state["speed_mps"])
        if every and ((i + 1) % every == 0 or term or trunc):
            frames.append(render_frame(env.core, 0))
        if term or trunc:
            break
    return {
        "pos": np.array(pos),
        "speed": np.array(spd),
        "info": info,
        "frame": render_frame(env.core, 0),
        "frames": frames,
        "av": env.core.av_indices(0),
        "dt": dt,
        "L": state["ring_length_m"],
    }


def _slug(name: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_") or "policy"


def _videos(runs: dict, out: Path, fps: float) -> dict:
    """One video per policy, ``video_<policy>.mp4`` (a GIF where imageio-ffmpeg is missing)."""
    from gsom_env.envs.render import write_video

    return {n: write_video(r["frames"], out / f"video_{_slug(n)}.mp4", fps=fps).name for n, r in runs.items()}


def _figures(runs: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(runs)
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 4), sharey=True)
    for ax, n in zip(np.atleast_1d(axes), names):
        r = runs[n]
        t = np.arange(len(r["pos"])) * r["dt"]
        x = np.mod(r["pos"], r["L"])
        k = max(1, int(round(0.5 / r["dt"])))  # one point per vehicle every 0.5 s (records every dt)
        sc = ax.scatter(
            np.repeat(t[::k], x.shape[1]),
            x[::k].ravel(),
            c=r["speed"][::k].ravel(),
            s=0.3,
            cmap="RdYlGn",
            vmin=0,
            vmax=12,
        )
        for j in r["av"]:
            ax.plot(t[::k], x[::k, j], "k.", ms=0.6)
        ax.set_title(n)
        ax.set_xlabel("time after warm-up (s)")
    np.atleast_1d(axes)[0].set_ylabel("position on the ring (m)")
    fig.colorbar(sc, ax=axes, label="speed (m/s)")
    fig.suptitle(f"space-time diagrams, {SHOW_LENGTH_M:.0f} m ring (AV in black)")
    with atomic_path(out / "space_time.png") as tmp:
        fig.savefig(tmp, dpi=100, bbox_inches="tight")
    plt.close(fig)

    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.8), sharex=True, sharey=True)
    for ax, n in zip(np.atleast_1d(axes), names):
        info = runs[n]["info"]
        k = info["fd_scatter_count"]
        pts = info["fd_scatter"][:k]
        sc = ax.scatter(pts[:, 0] * 1000, pts[:, 1] * 3600, c=pts[:, 3], cmap="coolwarm", s=6)
        ax.set_title(f"{n}: recon error {info['recon_error']:.1f} % (1D {info['recon_error_1d']:.1f} %)", fontsize=8)
        ax.set_xlabel("density (veh/km)")
    np.atleast_1d(axes)[0].set_ylabel("flow (veh/h)")
    fig.colorbar(sc, ax=axes, label="omega (m/s)")
    fig.suptitle("FD scatter of the streaming Edie cells (20 m x 5 s), coloured by omega")
    with atomic_path(out / "fd_scatter.png") as tmp:
        fig.savefig(tmp, dpi=100, bbox_inches="tight")
    plt.close(fig)

    fig, axes = plt.subplots(len(names), 1, figsize=(8, 3.6 * len(names)))
    for ax, n in zip(np.atleast_1d(axes), names):
        ax.imshow(runs[n]["frame"])
        ax.set_axis_off()
        ax.set_title(n)
    with atomic_path(out / "ring.png") as tmp:
        fig.savefig(tmp, dpi=90, bbox_inches="tight")
    plt.close(fig)


def run_demo(
    out_dir="runs/demo",
    *,
    episodes: int = 5,
    progress: bool = True,
    video: bool = False,
    config: dict | None = None,
    video_frame_s: float = VIDEO_FRAME_S,
    video_fps: float = VIDEO_FPS,
) -> dict:
    """Evaluate the demo's policies, draw the figures, write ``report.md`` and ``metrics.json``;
    with ``video`` also one video per policy of its shown episode (``video_<policy>.mp4``: a frame
    every ``video_frame_s`` s of simulated time, played at ``video_fps``). ``config``: env
    overrides for every run (e.g. a shorter episode)."""
    from tqdm.auto import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ppo = committed_policy()
    policies: dict[str, Path | None] = {n: None for n in POLICIES}
    if ppo is not None:
        policies["ppo (committed)"] = ppo
    results, runs = {}, {}
    for name, path in tqdm(list(policies.items()), desc="demo: policies", disable=not progress):
        results[name] = evaluate(
            "sugiyama22",
            str(path) if path else name,
            episodes=episodes,
            progress=False,
            lengths=PROTOCOL["sugiyama22"],
            test_seeds=True,  # the report shows the protocol's test seeds (evaluate defaults to the development ones)
            config=config,
        )
        runs[name] = _episode(name, path, config=config, video_frame_s=video_frame_s if video else None)
    _figures(runs, out)
    videos = _videos(runs, out, video_fps) if video else {}
    metrics = {n: {"aggregate": r["aggregate"], "by_length": r["by_length"]} for n, r in results.items()}
    write_json_atomic(out / "metrics.json", metrics)
    _report(results, out, ppo, videos, video_frame_s, video_fps)
    return metrics


def _report(results: dict, out: Path, ppo, videos: dict | None = None, frame_s: float = 1.0, fps: float = 10) -> None:
    f = lambda m: "n/a" if m is None or m.get("mean") is None else f"{m['mean']:.2f} ± {m['ci95']:.2f}"  # noqa: E731
    cols = [
        ("mean_speed_mps", "mean speed (m/s)"),
        ("speed_std_mps", "speed std (m/s)"),
        ("throughput_vph", "throughput (veh/h)"),
        ("av_braking_events", "AV braking events"),
        ("fuel_l_per_100km", "fuel (L/100 km)"),
        ("recon_error", "recon error V(rho, omega) (%)"),
        ("recon_error_1d", "recon error V(rho) (%)"),
        ("collision", "collisions"),
    ]
    any_r = next(iter(results.values()))
    lines = [
        "# gsom_env demo: wave damping on the Sugiyama ring",
        "",
        "22 vehicles, 1 AV, OVM human drivers (string-unstable), 75 s warm-up then 300 s of control; seeds "
        f"{any_r['seeds']}; ring lengths {any_r['ring_lengths']}. Mean ± 95 % interval over "
        f"{len(any_r['episodes'])} episodes per policy.",
        "",
        "| policy | " + " | ".join(c for _, c in cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for n, r in results.items():
        lines.append(f"| {n} | " + " | ".join(f(r["aggregate"].get(k)) for k, _ in cols) + " |")
    lines += [
        "",
        "Per ring length (mean speed / speed std, m/s):",
        "",
        "| policy | " + " | ".join(f"{float(L):.0f} m" for L in any_r["by_length"]) + " |",
        "|---|" + "---|" * len(any_r["by_length"]),
    ]
    for n, r in results.items():
        cells = [
            f"{b['mean_speed_mps']['mean']:.2f} / {b['speed_std_mps']['mean']:.2f}" for b in r["by_length"].values()
        ]
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    eq = any_r["aggregate"]["equilibrium_speed_mps"]["mean"]
    lines += ["", f"Reference ceiling: the uniform-flow speed, {eq:.2f} m/s on average over these rings.", ""]
    if ppo is None:
        lines += ["(No committed PPO policy found at models/ppo_sugiyama22.)", ""]
    lines += ["![space-time](space_time.png)", "", "![FD scatter](fd_scatter.png)", "", "![ring](ring.png)"]
    if videos:
        lines += [
            "",
            f"Videos of the shown episode ({SHOW_LENGTH_M:.0f} m ring, seed 7): the ring (left) and its space-time "
            f"diagram filling up (right), one frame every {frame_s:g} s of simulated time played at {fps:g} "
            "frames/s:",
            "",
        ]
        for n, f in videos.items():
            lines.append(f"- [{n}]({f})" if f.endswith(".mp4") else f"- {n}: ![{n}]({f})")
    write_text_atomic(out / "report.md", "\n".join(lines) + "\n")
