"""Open-loop manoeuvre: cruise, a rudder step and a stern-plane step, plotted.

    python examples/open_loop_manoeuvre.py --out demo-out
"""
import argparse
import pathlib

import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np

import remus_env  # noqa: F401  registers Remus100-v0
from remus_env.state import R, U, X, Y, Z

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--out", default="demo-out")
out = pathlib.Path(parser.parse_args().out)
out.mkdir(parents=True, exist_ok=True)

env = gym.make("Remus100-v0", dt=0.1, max_episode_steps=-1)
obs, info = env.reset(seed=0)
deg = np.pi / 180
t, states = [0.0], [obs]
for k in range(600):  # 60 s: rudder +8 deg from 5 s, stern plane +5 deg from 30 s
    time = k * 0.1
    command = [1500.0, 8 * deg if time >= 5 else 0.0, 5 * deg if time >= 30 else 0.0]
    obs, reward, terminated, truncated, info = env.step(env.unwrapped.physical_to_action(command))
    t.append(info["time"])
    states.append(obs)
s = np.array(states)
fig, ax = plt.subplots(2, 2, figsize=(10, 6))
ax[0, 0].plot(t, s[:, U])
ax[0, 0].set(xlabel="t [s]", ylabel="u [m/s]", title="surge speed")
ax[0, 1].plot(t, np.degrees(s[:, R]))
ax[0, 1].set(xlabel="t [s]", ylabel="r [deg/s]", title="yaw rate")
ax[1, 0].plot(s[:, Y], s[:, X])
ax[1, 0].set(xlabel="east y [m]", ylabel="north x [m]", title="track")
ax[1, 1].plot(t, s[:, Z])
ax[1, 1].invert_yaxis()
ax[1, 1].set(xlabel="t [s]", ylabel="z [m]", title="depth")
fig.tight_layout()
fig.savefig(out / "open_loop_manoeuvre.png", dpi=100)
print(f"mean yaw rate 25-30 s: {np.degrees(s[250:300, R].mean()):.2f} deg/s; final depth {s[-1, Z]:.1f} m")
