"""Headless rendering: the ring with its vehicles, and a space-time speed strip.

``render_frame(core, e)`` returns an RGB array (H, W, 3) of env ``e``: left, the ring seen from
above, every vehicle a dot coloured by its speed, AVs drawn as larger red-edged triangles;
right, the space-time diagram of the episode's cell speeds (rows of the streaming
reconstruction) on the episode's whole time axis, filling up row by row: consecutive frames are
a video of the episode (``env.render()`` in ``render_mode="rgb_array"``, which is what
Gymnasium's ``RecordVideo`` records). The figure is built once per episode and only its artists
are updated per frame (:class:`FrameRenderer`). Nothing here runs unless a frame is asked for:
with ``render_mode=None`` the env never imports this module. ``write_video`` writes frames as
MP4 (imageio-ffmpeg) or GIF; ``render_simulation_video`` writes a GIF/MP4 of a recorded
:class:`~gsom_env.micro.ring.Simulation`. Matplotlib's Agg backend: no display needed.
"""

from __future__ import annotations

import weakref
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["FrameRenderer", "render_frame", "write_video", "render_simulation_video", "ring_axes", "FRAME_SIZE_IN"]

FRAME_SIZE_IN, FRAME_DPI = (8.0, 3.6), 80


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


class FrameRenderer:
    """The frames of one env of a core: a figure built once per episode, its artists updated per frame.

    Left the ring (vehicles coloured by speed, AVs as red-edged triangles), right the space-time
    diagram of the episode's completed cell rows, drawn on the episode's full time axis so it
    grows row by row. Frames have a fixed size (``FRAME_SIZE_IN`` x ``FRAME_DPI``: 640 x 288 px,
    divisible by 16 as video encoders want)."""

    def __init__(self, core, e: int = 0):
        self.core, self.e = core, int(e)
        self._key: tuple | None = None
        self._fig: Any = None

    def _episode_key(self) -> tuple:
        c, e = self.core, self.e
        return (int(c.episode.episode[e]), float(c.ring.ring_length_m[e]), tuple(c.av_indices(e).tolist()))

    def _build(self) -> None:
        plt = _plt()
        if self._fig is not None:
            plt.close(self._fig)
        c, e = self.core, self.e
        state = c.vehicle_state(e)
        L = float(state["ring_length_m"])
        is_av = np.zeros(c.N, dtype=bool)
        is_av[c.av_indices(e)] = True
        fig, (a0, a1) = plt.subplots(1, 2, figsize=FRAME_SIZE_IN, dpi=FRAME_DPI, gridspec_kw={"width_ratios": [1, 1.4]})
        sc = ring_axes(a0, state["position_m"], state["speed_mps"], L, is_av, c.v_max, "")
        fig.colorbar(sc, ax=a0, fraction=0.046, label="speed (m/s)")
        self._hv = sc
        self._av = a0.collections[-1] if is_av.any() else None
        self._title = a0.title
        # the episode's rows: the warm-up's last one, then one per steps_per_row control steps
        rows_max = min(c.recon.hist.shape[1], 1 + -(-int(c.config.control_steps) // int(c.steps_per_row)))
        n_cells = int(c.recon.n_cells[e])
        row_s = c.steps_per_row * c.dt
        self._canvas = np.full((rows_max, n_cells), np.nan)
        self._im = a1.imshow(
            self._canvas,
            origin="lower",
            aspect="auto",
            cmap="RdYlGn",
            vmin=0,
            vmax=c.v_max * 3.6,
            extent=[0, L, 0, rows_max * row_s],
            interpolation="nearest",
        )
        fig.colorbar(self._im, ax=a1, label="cell speed (km/h)")
        a1.set_xlabel("position (m)")
        a1.set_ylabel("time in episode (s)")
        a1.set_title("space-time speed (streaming Edie cells)", fontsize=9)
        self._title.set_text("t = 0000.0 s, mean speed 00.0 m/s")  # the layout's room for the live title
        fig.tight_layout()
        self._dynamic = [a for a in (self._hv, self._av, self._title, self._im) if a is not None]
        for a in self._dynamic:
            a.set_animated(True)  # not in the static background; drawn per frame (blitting)
        fig.canvas.draw()
        self._background = fig.canvas.copy_from_bbox(fig.bbox)
        self._fig, self._is_av, self._L, self._a1 = fig, is_av, L, a1
        self._key = self._episode_key()

    def frame(self) -> np.ndarray:
        """The RGB frame (H, W, 3) uint8 of the env's current state."""
        if self._fig is None or self._episode_key() != self._key:
            self._build()
        c, e = self.core, self.e
        state = c.vehicle_state(e)
        L = self._L
        theta = 2 * np.pi * np.mod(state["position_m"], L) / L
        r = L / (2 * np.pi)
        xy = np.column_stack([r * np.cos(theta), r * np.sin(theta)])
        v = state["speed_mps"]
        hv = ~self._is_av
        self._hv.set_offsets(xy[hv])
        self._hv.set_array(v[hv])
        if self._av is not None:
            self._av.set_offsets(xy[self._is_av])
            self._av.set_array(v[self._is_av])
        t = c.episode.control_step[e] * c.dt
        self._title.set_text(f"t = {t:.1f} s, mean speed {v.mean():.1f} m/s")
        hist = c.speed_history(e)
        rows = min(hist.shape[0], self._canvas.shape[0])
        self._canvas[:rows] = hist[:rows, : self._canvas.shape[1]] * 3.6
        self._im.set_data(self._canvas)
        fig = self._fig
        fig.canvas.restore_region(self._background)
        for a in self._dynamic:
            fig.draw_artist(a)
        for spine in self._a1.spines.values():
            fig.draw_artist(spine)
        return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        if self._fig is not None:
            _plt().close(self._fig)
            self._fig = None


_RENDERERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def render_frame(core, e: int = 0) -> np.ndarray:
    """The RGB frame of env ``e`` of ``core`` (:class:`FrameRenderer`; one renderer per core and env,
    kept while the core lives, so consecutive frames only redraw)."""
    per_core = _RENDERERS.setdefault(core, {})
    if e not in per_core:
        per_core[e] = FrameRenderer(core, e)
    return per_core[e].frame()


def write_video(frames, path, *, fps: float = 10.0) -> Path:
    """Write RGB frames (each (H, W, 3) uint8, one size) as ``path``: MP4 (H.264 through imageio-ffmpeg)
    or GIF by the suffix. An MP4 asked for without imageio-ffmpeg installed is written as a GIF beside
    it (same stem); the path written is returned."""
    import imageio.v2 as imageio

    from ..fileio import atomic_path

    path = Path(path)
    frames = [np.asarray(f, dtype=np.uint8) for f in frames]
    if not frames:
        raise ValueError(f"no frames to write to {path}")
    if path.suffix.lower() == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            path = path.with_suffix(".gif")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        if path.suffix.lower() == ".gif":
            imageio.mimsave(tmp, frames, format="GIF", duration=1000.0 / fps, loop=0)
        else:
            imageio.mimsave(tmp, frames, format="FFMPEG", fps=fps, codec="libx264", macro_block_size=16)
    return path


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
