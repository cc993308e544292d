"""Record an episode as a GIF: the ALOS path-following baseline on a small 3-D lawnmower.

    python examples/episode_video.py --out demo-out [--every 40] [--fps 10] [--max-width W] [--mp4]

``Remus100-v0`` with ``task="path_following"`` and ``render_mode="rgb_array"`` flies the
:class:`~remus_control.path_autopilot.PathAutopilot` (ALOS guidance over the PID autopilot) along
a lawnmower of 3 legs of 60 m, 25 m apart, from 10 m down to 16 m depth; every ``--every``-th
step's frame (track from above, depth, attitude) goes into ``OUT/episode.gif``
(:func:`remus_env.video.save_episode_video`, played at 10 frames/s: at the default 40 steps of
0.1 s per frame, 40x real time; about 300 kB), the 3-D track with the path into ``OUT/episode_track3d.png``
(:func:`remus_env.plots.plot_track_3d`, depth downwards), and ``--mp4`` adds ``OUT/episode.mp4``
when ffmpeg is installed (else it says so).
"""
import argparse
import pathlib

import gymnasium as gym

import remus_env  # noqa: F401  registers Remus100-v0
from remus_control.path_autopilot import PathAutopilot, path_start_state
from remus_env.paths import lawnmower_path
from remus_env.plots import plot_track_3d
from remus_env.video import VideoError, record_episode, save_episode_video

parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("--out", default="demo-out")
parser.add_argument("--every", type=int, default=40, help="a frame every this many 0.1 s steps (default 40)")
parser.add_argument("--max-width", type=int, default=None, help="scale frames down to this width [px]")
parser.add_argument("--fps", type=float, default=10.0, help="frames per second of the video")
parser.add_argument("--mp4", action="store_true", help="also write an MP4 (needs ffmpeg)")
args = parser.parse_args()
out = pathlib.Path(args.out)

path = lawnmower_path(legs=3, leg_length=60.0, spacing=25.0, depth=10.0, depth_step=3.0)
env = gym.make("Remus100-v0", dt=0.1, task="path_following", render_mode="rgb_array", max_episode_steps=-1)
pilot = PathAutopilot(path, dt=0.1)
frames, result = record_episode(env, pilot.act, steps=3000, every=args.every, on_reset=pilot.reset,
                                reset_kwargs={"options": {"state": path_start_state(path), "path": path}})
gif = save_episode_video(frames, out / "episode.gif", fps=args.fps, max_width=args.max_width)
print(f"{result['steps']} steps ({result['info']['termination'] or 'not ended'}), {len(frames)} frames -> {gif} "
      f"({gif.stat().st_size / 1e3:.0f} kB)")
plot_track_3d(result["observations"], path, out=out / "episode_track3d.png", labels=["ALOS"],
              title="ALOS on a 3-D lawnmower (depth downwards)")
print(f"3-D track -> {out / 'episode_track3d.png'}")
if args.mp4:
    try:
        print(f"-> {save_episode_video(frames, out / 'episode.mp4', fps=args.fps)}")
    except VideoError as e:
        print(f"no MP4: {e}")
