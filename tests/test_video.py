"""Videos of an episode: the env's rgb frames (gsom_env.envs.render), Gymnasium's RecordVideo on them,
and `gsom-env demo --video`. Tiny episodes: a few dozen frames each."""

import json
import sys

import gymnasium as gym
import imageio.v2 as imageio
import numpy as np
import pytest

import gsom_env  # noqa: F401 - registers the env ids
from gsom_env.envs.render import FrameRenderer, render_frame, write_video
from gsom_env.envs.ring_env import RingMixedEnv

TINY = {"control_steps": 40, "warmup_s": 10.0}


def _ink(img) -> int:
    """Pixels that are not (near) white."""
    return int((np.asarray(img, dtype=np.int64).sum(axis=2) < 3 * 240).sum())


def test_frames_show_the_ring_and_a_growing_space_time_diagram():
    env = RingMixedEnv(config={"control_steps": 300, "warmup_s": 10.0}, task="sugiyama22", render_mode="rgb_array")
    env.reset(seed=0, options={"ring_length_m": 230.0})
    first = env.render()
    for _ in range(200):
        env.step(np.zeros(env.action_space.shape, np.float32))
    later = env.render()
    assert first.shape == later.shape == (288, 640, 3) and later.dtype == np.uint8
    right = slice(first.shape[1] // 2, None)
    assert _ink(later[:, right]) > _ink(first[:, right]) + 2000  # 4 more cell rows of colour
    # the cached renderer (blitting) draws exactly what a fresh one draws for the same state
    assert np.array_equal(later, FrameRenderer(env.core, 0).frame())
    # a new episode on another ring rebuilds the figure: no stale vehicles or rows
    env.reset(seed=1, options={"ring_length_m": 260.0})
    assert np.array_equal(env.render(), FrameRenderer(env.core, 0).frame())


def test_rendering_is_off_the_hot_path_without_a_render_mode(monkeypatch):
    def boom(self):
        raise AssertionError("rendered without a render mode")

    monkeypatch.setattr(FrameRenderer, "frame", boom)
    env = RingMixedEnv(config=TINY, task="sugiyama22")
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros(env.action_space.shape, np.float32))
    assert env.render() is None


def test_record_video_writes_an_mp4_of_the_episode(tmp_path):
    from gymnasium.wrappers import RecordVideo

    env = gym.make("gsom_env/RingMixed-v0", render_mode="rgb_array", config=TINY, task="sugiyama22")
    env = RecordVideo(
        env, str(tmp_path / "videos"), episode_trigger=lambda i: True, name_prefix="ring", disable_logger=True
    )
    env.reset(seed=0)
    steps, done = 0, False
    while not done:
        _, _, term, trunc, _ = env.step(np.zeros(env.action_space.shape, np.float32))
        steps += 1
        done = term or trunc
    env.close()
    (video,) = (tmp_path / "videos").glob("ring-episode-0.mp4")
    assert steps == TINY["control_steps"] and video.stat().st_size > 5000
    frames = imageio.mimread(video, memtest=False)
    assert len(frames) == steps + 1 and frames[0].shape == (288, 640, 3)


def test_write_video_mp4_and_the_gif_fallback(tmp_path, monkeypatch):
    env = RingMixedEnv(config=TINY, task="sugiyama22", render_mode="rgb_array")
    env.reset(seed=0)
    frames = []
    for _ in range(3):
        env.step(np.zeros(env.action_space.shape, np.float32))
        frames.append(render_frame(env.core))
    mp4 = write_video(frames, tmp_path / "a.mp4", fps=5)
    assert mp4.suffix == ".mp4" and len(imageio.mimread(mp4, memtest=False)) == 3
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # not installed: a GIF beside it
    gif = write_video(frames, tmp_path / "b.mp4", fps=5)
    assert gif.name == "b.gif" and len(imageio.mimread(gif)) == 3
    with pytest.raises(ValueError, match="no frames"):
        write_video([], tmp_path / "c.mp4")


def test_demo_video_writes_one_video_per_policy_linked_from_the_report(tmp_path, capsys, monkeypatch):
    import agents.demo as demo
    from gsom_env.cli import main

    # two of the demo's policies keep it short: a controller and the committed PPO (one step() = 1 s)
    monkeypatch.setattr(demo, "POLICIES", ("pi_saturation",))
    out = tmp_path / "demo"
    cfg = json.dumps({"control_steps": 100, "warmup_s": 10.0})
    assert main(["demo", "--out", str(out), "--quick", "--video", "--config", cfg]) == 0
    report = (out / "report.md").read_text()
    videos = sorted(out.glob("video_*.mp4"))
    assert [v.name for v in videos] == ["video_pi_saturation.mp4", "video_ppo_committed.mp4"]
    for v in videos:
        assert f"]({v.name})" in report and v.stat().st_size > 5000
        frames = imageio.mimread(v, memtest=False)
        assert len(frames) >= 10 and frames[0].shape == (288, 640, 3)  # a frame per simulated second, 10 s
