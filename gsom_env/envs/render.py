"""Headless rendering: the ring with its vehicles, and a space-time speed strip.

``render_frame(core, e)`` returns an RGB array (H, W, 3) of env ``e``: left, the ring seen from
above, every vehicle a dot coloured by its speed, AVs drawn as larger red-edged triangles;
right, the space-time diagram of the episode's cell speeds (rows of the streaming
reconstruction). ``render_simulation_video`` writes a GIF/MP4 of a recorded
:class:`~gsom_env.micro.ring.Simulation`. Matplotlib's Agg backend: no display needed.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["render_frame", "render_simulation_video", "ring_axes"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def ring_axes(ax, positions_m, speeds_mps, ring_length_m, is_av, v_max, title=""):
    """Draw vehicles on a circle of circumference ``ring_length_m`` into ``ax``."""
    theta = 2 * np.pi * np.mod(positions_m, ring_length_m) / ring_length_m
    r = ring_length_m / (2 * np.pi)
    circle = np.linspace(0, 2 * np.pi, 200)
    ax.plot(r * np.cos(circle), r * np.sin(circle), color="0.8", lw=6, zorder=0)
    x, y = r * np.cos(theta), r * np.sin(theta)
    hv = ~is_av
    sc = ax.scatter(x[hv], y[hv], c=speeds_mps[hv], cmap="RdYlGn", vmin=0, vmax=v_max, s=45, zorder=2)
    if is_av.any():
        ax.scatter(
            x[is_av],
            y[is_av],
            c=speeds_mps[is_av],
            cmap="RdYlGn",
            vmin=0,
            vmax=v_max,
            s=140,
            marker="^",
            edgecolors="red",
            linewidths=1.5,
            zorder=3,
        )
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=9)
    return sc


def _to_array(fig) -> np.ndarray:
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    _plt().close(fig)
    return img


def render_frame(core, e: int = 0) -> np.ndarray:
    plt = _plt()
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(8, 3.6), dpi=80, gridspec_kw={"width_ratios": [1, 1.4]})
    state = core.vehicle_state(e)
    is_av = np.zeros(core.N, dtype=bool)
    is_av[core.av_indices(e)] = True
    t = core.episode.control_step[e] * core.dt
    L = state["ring_length_m"]
    sc = ring_axes(
        a0,
        state["position_m"],
        state["speed_mps"],
        L,
        is_av,
        core.v_max,
        f"t = {t:.1f} s, mean speed {state['speed_mps'].mean():.1f} m/s",
    )
    fig.colorbar(sc, ax=a0, fraction=0.046, label="speed (m/s)")
    hist = core.speed_history(e)
    if hist.size:
        im = a1.imshow(
            hist * 3.6,
            origin="lower",
            aspect="auto",
            cmap="RdYlGn",
            vmin=0,
            vmax=core.v_max * 3.6,
            extent=[0, L, 0, hist.shape[0] * core.steps_per_row * core.dt],
        )
        fig.colorbar(im, ax=a1, label="cell speed (km/h)")
    a1.set_xlabel("position (m)")
    a1.set_ylabel("time in episode (s)")
    a1.set_title("space-time speed (streaming Edie cells)", fontsize=9)
    fig.tight_layout()
    return _to_array(fig)


def render_simulation_video(
    sim, path, *, vehicle_types=None, env: int = 0, every: int = 1, fps: int = 10, max_frames: int = 300
) -> Path:
    """GIF or MP4 of a recorded simulation: the ring (left) and the trajectories so far (right)."""
    import imageio.v2 as imageio

    plt = _plt()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    L = float(sim.ring_length_m[env])
    n_rec = sim.position_m.shape[0]
    idx = np.arange(0, n_rec, max(every, int(np.ceil(n_rec / max_frames))))
    is_av = (
        np.array([str(t).upper().startswith("AV") for t in vehicle_types])
        if vehicle_types is not None
        else np.zeros(sim.position_m.shape[2], dtype=bool)
    )
    v_max = float(np.max(sim.speed_mps[:, env])) or 1.0
    frames: list[ArrayLike] = []
    for r in idx:
        fig, (a0, a1) = plt.subplots(1, 2, figsize=(8, 3.6), dpi=70)
        ring_axes(a0, sim.position_m[r, env], sim.speed_mps[r, env], L, is_av, v_max, f"t = {sim.time_s[r]:.0f} s")
        wrapped = np.mod(sim.position_m[: r + 1, env], L)
        a1.scatter(
            wrapped.ravel(),
            np.repeat(sim.time_s[: r + 1], wrapped.shape[1]),
            c=sim.speed_mps[: r + 1, env].ravel(),
            cmap="RdYlGn",
            vmin=0,
            vmax=v_max,
            s=1,
        )
        a1.set_xlim(0, L)
        a1.set_ylim(sim.time_s[0], sim.time_s[-1])
        a1.set_xlabel("position (m)")
        a1.set_ylabel("time (s)")
        fig.tight_layout()
        frames.append(_to_array(fig))
    if path.suffix.lower() == ".gif":
        imageio.mimsave(path, frames, duration=1.0 / fps, loop=0)
    else:
        imageio.mimsave(path, frames, fps=fps)
    return path
