"""Episode videos (:mod:`remus_env.video`) and the 3-D track plot (:func:`remus_env.plots.plot_track_3d`)."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from PIL import Image

import remus_env  # noqa: F401
from remus_env import video
from remus_env.paths import lawnmower_path
from remus_env.plots import plot_track_3d
from remus_env.video import VideoError, record_episode, save_episode_video

COLOURS = [(255, 0, 0), (0, 160, 0), (0, 0, 255), (250, 250, 250)]


def solid_frames(size: tuple[int, int] = (40, 60)) -> list[np.ndarray]:
    """One solid colour per frame, a black square moving across."""
    frames = []
    for i, c in enumerate(COLOURS):
        f = np.empty((*size, 3), dtype=np.uint8)
        f[:] = c
        f[5:15, 5 + 10 * i:15 + 10 * i] = 0
        frames.append(f)
    return frames


def test_gif_holds_every_frame_at_its_rate(tmp_path: Path) -> None:
    path = save_episode_video(solid_frames(), tmp_path / "sub" / "a.gif", fps=4)
    with Image.open(path) as im:
        assert im.format == "GIF" and im.n_frames == 4 and im.size == (60, 40) and im.info["loop"] == 0
        for i, c in enumerate(COLOURS):
            im.seek(i)
            rgb = np.asarray(im.convert("RGB"))
            assert tuple(rgb[30, 50]) == c  # the colour survives the palette
            assert tuple(rgb[10, 10 + 10 * i]) == (0, 0, 0)  # and the square is where it was drawn
            assert im.info["duration"] == 250
    assert [p.name for p in path.parent.iterdir()] == ["a.gif"]  # no temporary file left behind
    assert stat.S_IMODE(path.stat().st_mode) & 0o044  # the usual permissions, not mkstemp's 0600


def test_rgba_frames_and_scaling(tmp_path: Path) -> None:
    frames = [np.dstack([f, np.full(f.shape[:2], 255, np.uint8)]) for f in solid_frames((50, 100))]
    path = save_episode_video(frames, tmp_path / "b.gif", fps=10, max_width=40)
    with Image.open(path) as im:
        assert im.size == (40, 20) and im.n_frames == 4


@pytest.mark.parametrize("frames,word", [
    ([], "no frames"),
    ([np.zeros((4, 4, 3), np.float64)], "frame 0: expected an (H, W, 3)"),
    ([np.zeros((4, 4), np.uint8)], "frame 0"),
    ([np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint8)], "frame 1: size 5x4 differs"),
])
def test_bad_frames_are_named(frames: list[np.ndarray], word: str, tmp_path: Path) -> None:
    with pytest.raises(VideoError, match=word.replace("(", r"\(").replace(")", r"\)")):
        save_episode_video(frames, tmp_path / "c.gif")
    assert not (tmp_path / "c.gif").exists()


@pytest.mark.parametrize("name,kwargs,word", [
    ("c.avi", {}, "suffix '.avi'"),
    ("c.gif", {"fps": 0}, "fps must be"),
    ("c.gif", {"fps": 60}, "at most 50"),
    ("c.gif", {"colors": 1}, "colors"),
    ("c.gif", {"max_width": 0}, "max_width"),
])
def test_bad_options(name: str, kwargs: dict, word: str, tmp_path: Path) -> None:
    with pytest.raises(VideoError, match=word):
        save_episode_video(solid_frames(), tmp_path / name, **kwargs)


def test_mp4_needs_ffmpeg(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(video, "ffmpeg_path", lambda: None)
    with pytest.raises(VideoError, match="needs ffmpeg, and there is none on PATH"):
        save_episode_video(solid_frames(), tmp_path / "v.mp4")
    assert not (tmp_path / "v.mp4").exists()


def test_mp4_pipes_the_raw_frames_to_ffmpeg(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A stand-in ffmpeg that copies its input to its output file: what it got is what was sent."""
    fake = tmp_path / "bin" / "ffmpeg"
    fake.parent.mkdir()
    fake.write_text('#!/bin/sh\nfor a; do last="$a"; done\necho "$@" > "$last.args"\ncat > "$last"\n')
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake.parent}{os.pathsep}{os.environ['PATH']}")
    frames = solid_frames()
    path = save_episode_video(frames, tmp_path / "v.mp4", fps=5)
    assert path.read_bytes() == b"".join(f.tobytes() for f in frames)
    args = (tmp_path / ".v.mp4.ffmpeg.mp4.args").read_text()
    assert "-s 60x40" in args and "-r 5" in args and "libx264" in args
    assert not (tmp_path / ".v.mp4.ffmpeg.mp4").exists()


def test_mp4_reports_an_ffmpeg_failure(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fake = tmp_path / "bin" / "ffmpeg"
    fake.parent.mkdir()
    fake.write_text("#!/bin/sh\necho 'Unknown encoder libx264' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake.parent}{os.pathsep}{os.environ['PATH']}")
    with pytest.raises(VideoError, match="ffmpeg failed.*Unknown encoder"):
        save_episode_video(solid_frames(), tmp_path / "v.mp4")


def test_record_an_episode_of_the_env(tmp_path: Path) -> None:
    env = gym.make("Remus100-v0", render_mode="rgb_array", max_episode_steps=5)
    cruise = np.array([0.5, 0.1, 0.0], dtype=np.float32)
    seen = []
    frames, result = record_episode(env, lambda obs, info: cruise, steps=50, every=2,
                                    reset_kwargs={"seed": 1}, on_reset=lambda obs, info: seen.append(info["time"]))
    assert seen == [0.0]
    assert len(frames) == 4  # after the reset, steps 2 and 4, and the last (5, truncated)
    assert result["steps"] == 5 and result["truncated"] and not result["terminated"]
    assert result["observations"].shape == (6, 12)
    assert frames[0].dtype == np.uint8 and frames[0].ndim == 3 and frames[0].shape[2] == 3
    assert not np.array_equal(frames[0], frames[-1])
    path = save_episode_video(frames, tmp_path / "ep.gif", fps=env.metadata["render_fps"])
    with Image.open(path) as im:
        assert im.n_frames == 4 and im.size == (frames[0].shape[1], frames[0].shape[0])
    with pytest.raises(VideoError, match="render_mode='rgb_array'"):
        record_episode(gym.make("Remus100-v0"), lambda obs, info: cruise, steps=2)


def test_track_3d_depth_downwards(tmp_path: Path) -> None:
    path = lawnmower_path(legs=2, leg_length=30.0, spacing=10.0, depth=10.0, depth_step=4.0)
    states = np.zeros((50, 12))
    states[:, 6] = np.linspace(0, 30, 50)
    states[:, 8] = np.linspace(10, 14, 50)
    fig = plot_track_3d([states, states[:, 6:9] + [0, 1, 0]], path, out=tmp_path / "t.png", labels=["a", "b"],
                        title="two")
    ax = fig.axes[0]
    top, bottom = ax.get_zlim()
    assert top > 14.0 and bottom < 10.0  # z axis inverted: deeper is lower
    assert len(ax.get_lines()) == 3  # the path and two tracks
    assert (tmp_path / "t.png").stat().st_size > 10_000
    plot_track_3d(states)  # one track, no path
    with pytest.raises(ValueError, match=r"track 0: a track is a \(N, 12\)"):
        plot_track_3d(np.zeros((5, 4)))
    bad = states.copy()
    bad[7, 7] = np.nan
    with pytest.raises(ValueError, match="row 7"):
        plot_track_3d(bad)
    with pytest.raises(ValueError, match="1 labels for 2 tracks"):
        plot_track_3d([states, states], labels=["a"])


def test_the_example_writes_a_gif_and_a_3d_track(tmp_path: Path) -> None:
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, str(root / "examples" / "episode_video.py"), "--out", str(tmp_path),
                           "--every", "300", "--mp4"], capture_output=True, text=True, cwd=root, timeout=300,
                          env={**os.environ, "PATH": os.path.dirname(sys.executable)})  # no ffmpeg on this PATH
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "(path complete)" in proc.stdout and "no MP4: " in proc.stdout
    words = proc.stdout.split()
    steps, frames = int(words[0]), int(words[words.index("frames") - 1])
    assert frames == 1 + steps // 300 + (steps % 300 > 0) and steps > 600
    with Image.open(tmp_path / "episode.gif") as im:
        assert im.n_frames == frames and im.size == (720, 256)
    assert (tmp_path / "episode_track3d.png").stat().st_size > 20_000
