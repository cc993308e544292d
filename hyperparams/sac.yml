# SAC on Remus100-v0's depth + heading task, in rl-baselines3-zoo's format (see ppo.yml):
# one env, SB3's default SAC hyperparameters (as examples/sb3_depth_heading.py), learning_starts
# 1000. The single-env baseline beside PPO through the native vector env.
Remus100-v0:
  env_wrapper: remus_env.wrappers.TaskObservation
  n_envs: 1
  n_timesteps: !!float 1e5
  policy: MlpPolicy
  learning_starts: 1000
