"""Episode videos: ``render_mode="rgb_array"`` frames assembled into a GIF (or an MP4 with ffmpeg).

:func:`save_episode_video` writes the frames an env's :meth:`render` returned (each an (H, W, 3)
or (H, W, 4) uint8 array, all of one size) as an animation; :func:`record_episode` steps an env
with a policy and collects them.

Decisions:

- **GIF through Pillow**, which matplotlib depends on (every install that renders has it; no
  ``imageio``, no new dependency). All frames share one palette of at most ``colors`` colours
  (default 32), made (median cut) from all frames together (from evenly spaced ones, up to
  :data:`PALETTE_PIXELS` pixels, in a long video), and are mapped to it without dithering: the
  render's plots have few colours, and a shared palette lets the GIF store only what changes
  between frames (about 8 kB a 720 x 256 frame of the path-following render, against 12 kB with
  a palette per frame). Every frame gets the same duration
  ``round(1000 / fps)`` ms (GIF stores centiseconds, so fps above 50 is refused: browsers slow
  such GIFs down anyway). The GIF loops forever (``loop=0``).
- **MP4 only with ffmpeg**: ``.mp4`` pipes the raw frames to the ``ffmpeg`` found on ``PATH``
  (H.264, yuv420p, frame size padded to even numbers, as most players need); without ffmpeg it
  raises :class:`VideoError` saying so (write a ``.gif`` instead). matplotlib's writers are not
  used for it: they draw through a figure, which would resample the frames.
- Files are written atomically (:func:`remus_env.files.atomic_write`): a reader sees the previous
  file or the whole new one. The folder is created if missing.
- ``max_width``: frames wider than it are scaled down (Lanczos, aspect kept) before writing. It
  makes the picture smaller, not the GIF: the smoothed edges add colours, and a scaled-down GIF
  of the render is about as large as the full-size one. Fewer frames (``every`` of
  :func:`record_episode`) is what keeps a README GIF at a few hundred kB.
"""

from __future__ import annotations

import io
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .files import atomic_write

#: the file types :func:`save_episode_video` writes
VIDEO_SUFFIXES = (".gif", ".mp4")

#: the most pixels the GIF palette is computed from (frames evenly spaced beyond it)
PALETTE_PIXELS = 16_000_000

#: the fastest frame rate a GIF is written at [frames/s] (GIF durations are in 1/100 s)
MAX_GIF_FPS = 50.0


class VideoError(ValueError):
    """Frames or an output that cannot be made into a video (the message says why)."""


def check_frames(frames: Sequence[Any]) -> list[np.ndarray]:
    """The frames as (H, W, 3) uint8 arrays, all of one size (an alpha channel is dropped).

    :param frames: (H, W, 3|4) uint8 arrays, at least one
    :raises VideoError: no frames, or the first one of the wrong type, shape or size, by index
    """
    out: list[np.ndarray] = []
    for i, f in enumerate(frames):
        a = np.asarray(f)
        if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] not in (3, 4) or a.shape[0] < 1 or a.shape[1] < 1:
            raise VideoError(f"frame {i}: expected an (H, W, 3) or (H, W, 4) uint8 image (what render() returns), "
                             f"got {a.dtype} of shape {a.shape}")
        if out and a.shape[:2] != out[0].shape[:2]:
            raise VideoError(f"frame {i}: size {a.shape[1]}x{a.shape[0]} differs from frame 0's "
                             f"{out[0].shape[1]}x{out[0].shape[0]}; every frame must have one size")
        out.append(np.ascontiguousarray(a[..., :3]))
    if not out:
        raise VideoError("no frames to write")
    return out


def _scaled(frames: list[np.ndarray], max_width: "int | None") -> list[np.ndarray]:
    from PIL import Image

    w = frames[0].shape[1]
    if max_width is None or w <= max_width:
        return frames
    h = max(1, round(frames[0].shape[0] * max_width / w))
    return [np.asarray(Image.fromarray(f).resize((max_width, h), Image.Resampling.LANCZOS)) for f in frames]


def save_episode_video(frames: Sequence[Any], path: "str | os.PathLike[str]", fps: float = 10.0, *,
                       max_width: "int | None" = None, colors: int = 32) -> Path:
    """Write ``frames`` as an animated GIF (``.gif``) or an MP4 (``.mp4``, needs ffmpeg).

    :param frames: the frames, (H, W, 3|4) uint8 each, all of one size (``env.render()``)
    :param path: the file; its suffix picks the format
    :param fps: frames per second, > 0 (GIF: at most :data:`MAX_GIF_FPS`)
    :param max_width: scale wider frames down to this width [px] (None: keep the size)
    :param colors: GIF palette size, 2..256
    :returns: the path written
    :raises VideoError: bad frames, fps, suffix or palette, or ``.mp4`` without ffmpeg
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise VideoError(f"{path}: a video is a {' or '.join(VIDEO_SUFFIXES)} file, got suffix {path.suffix!r}")
    fps = float(fps)
    if not (np.isfinite(fps) and fps > 0):
        raise VideoError(f"{path}: fps must be a number > 0, got {fps!r}")
    if suffix == ".gif" and fps > MAX_GIF_FPS:
        raise VideoError(f"{path}: a GIF plays at most {MAX_GIF_FPS:g} frames/s (its delays are in 1/100 s), "
                         f"got fps {fps:g}; keep every n-th frame instead")
    if max_width is not None and max_width < 1:
        raise VideoError(f"{path}: max_width must be >= 1 px, got {max_width!r}")
    if not 2 <= colors <= 256:
        raise VideoError(f"{path}: colors must be in 2..256, got {colors!r}")
    images = _scaled(check_frames(frames), max_width)
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        data = _gif_bytes(images, fps, colors)
    else:
        data = _mp4_bytes(images, fps, path)
    atomic_write(path, lambda f: f.write(data))
    return path


def _gif_bytes(images: list[np.ndarray], fps: float, colors: int) -> bytes:
    from PIL import Image

    h, w = images[0].shape[:2]
    k = max(1, min(len(images), PALETTE_PIXELS // (h * w)))
    picks = sorted({int(i) for i in np.linspace(0, len(images) - 1, k).round()})
    reference = Image.fromarray(np.concatenate([images[i] for i in picks])).quantize(
        colors=colors, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    pal = [Image.fromarray(a).quantize(palette=reference, dither=Image.Dither.NONE) for a in images]
    buf = io.BytesIO()
    pal[0].save(buf, format="GIF", save_all=True, append_images=pal[1:], duration=max(20, round(1000.0 / fps)),
                loop=0, optimize=True)
    return buf.getvalue()


def ffmpeg_path() -> "str | None":
    """The ``ffmpeg`` executable on ``PATH``, or None."""
    return shutil.which("ffmpeg")


def _mp4_bytes(images: list[np.ndarray], fps: float, path: Path) -> bytes:
    exe = ffmpeg_path()
    if exe is None:
        raise VideoError(f"{path}: writing an MP4 needs ffmpeg, and there is none on PATH; write a .gif instead "
                         f"(or install ffmpeg)")
    h, w = images[0].shape[:2]
    tmp = path.with_name(f".{path.name}.ffmpeg.mp4")
    cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
           "-r", f"{fps:g}", "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-c:v", "libx264",
           "-pix_fmt", "yuv420p", "-movflags", "+faststart", str(tmp)]
    try:
        proc = subprocess.run(cmd, input=b"".join(a.tobytes() for a in images), capture_output=True)
        if proc.returncode != 0 or not tmp.is_file():
            raise VideoError(f"{path}: ffmpeg failed (exit status {proc.returncode}): "
                             f"{proc.stderr.decode(errors='replace').strip()[-500:]}")
        return tmp.read_bytes()
    finally:
        if tmp.exists():
            tmp.unlink()


def record_episode(env: Any, policy: Callable[[Any, dict[str, Any]], Any], *, steps: int, every: int = 1,
                   reset_kwargs: "dict[str, Any] | None" = None,
                   on_reset: "Callable[[Any, dict[str, Any]], None] | None" = None
                   ) -> tuple[list[np.ndarray], dict[str, Any]]:
    """Step ``env`` (made with ``render_mode="rgb_array"``) with ``policy`` and collect its frames.

    A frame after the reset and after every ``every``-th step, and the last one, up to
    ``steps`` steps or the episode's end.

    :param env: a Gymnasium env rendering ``rgb_array`` frames
    :param policy: ``(obs, info) -> action``
    :param steps: the most steps, >= 1
    :param every: keep a frame every this many steps, >= 1
    :param reset_kwargs: what ``env.reset`` gets (``seed``, ``options``)
    :param on_reset: called with the reset's ``(obs, info)`` before the first step (a
        controller's ``reset``), or None
    :returns: the frames and ``{"steps", "terminated", "truncated", "return", "info", "observations"}``
        (the last info; the observations after the reset and after every step)
    :raises VideoError: the env does not render ``rgb_array`` frames, or bad ``steps`` / ``every``
    """
    if getattr(env, "render_mode", None) != "rgb_array":
        raise VideoError(f"record_episode needs an env made with render_mode='rgb_array', got "
                         f"{getattr(env, 'render_mode', None)!r}")
    if steps < 1 or every < 1:
        raise VideoError(f"steps and every must be >= 1, got steps={steps!r}, every={every!r}")
    obs, info = env.reset(**(reset_kwargs or {}))
    if on_reset is not None:
        on_reset(obs, info)
    frames = [env.render()]
    observations = [np.asarray(obs)]
    total, terminated, truncated, k = 0.0, False, False, 0
    for k in range(1, steps + 1):
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        total += float(reward)
        observations.append(np.asarray(obs))
        done = terminated or truncated
        if k % every == 0 or done or k == steps:
            frames.append(env.render())
        if done:
            break
    return frames, {"steps": k, "terminated": bool(terminated), "truncated": bool(truncated), "return": total,
                    "info": info, "observations": np.array(observations)}
