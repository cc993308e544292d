"""Open-loop manoeuvre: cruise, a rudder step and a stern-plane step, plotted.

    python examples/open_loop_manoeuvre.py --out demo-out
"""
import argparse, pathlib
import gymnasium as gym, matplotlib.pyplot as plt, numpy as np
import remus_env  # noqa: F401  registers Remus100-v0

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--out", default="demo-out")
out = pathlib.Path(parser.parse_args().out); out.mkdir(parents=True, exist_ok=True)

env = gym.make("Remus100-v0", dt=0.1, max_episode_steps=-1)
obs, info = env.reset(seed=0)
deg = np.pi / 180
log = [np.r_[0.0, obs, info["command"]]]
for k in range(600):  # 60 s: rudder +8 deg from 5 s, stern plane +5 deg from 30 s
    t = k * 0.1
    command = [1500.0, 8 * deg if t >= 5 else 0.0, 5 * deg if t >= 30 else 0.0]
    obs, reward, terminated, truncated, info = env.step(env.unwrapped.physical_to_action(command))
    log.append(np.r_[info["time"], obs, info["command"]])
log = np.array(log)
fig, ax = plt.subplots(2, 2, figsize=(10, 6))
ax[0, 0].plot(log[:, 0], log[:, 1]); ax[0, 0].set(xlabel="t [s]", ylabel="u [m/s]", title="surge speed")
ax[0, 1].plot(log[:, 0], np.degrees(log[:, 6])); ax[0, 1].set(xlabel="t [s]", ylabel="r [deg/s]", title="yaw rate")
ax[1, 0].plot(log[:, 8], log[:, 7]); ax[1, 0].set(xlabel="east y [m]", ylabel="north x [m]", title="track")
ax[1, 1].plot(log[:, 0], log[:, 9]); ax[1, 1].invert_yaxis(); ax[1, 1].set(xlabel="t [s]", ylabel="z [m]", title="depth")
fig.tight_layout(); fig.savefig(out / "open_loop_manoeuvre.png", dpi=100)
print(f"mean yaw rate 25-30 s: {np.degrees(log[250:300, 6].mean()):.2f} deg/s; final depth {log[-1, 9]:.1f} m")
