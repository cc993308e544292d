# PPO on Remus100-v0's depth + heading task, in rl-baselines3-zoo's format
# (rl_zoo3 hyperparams/ppo.yml: one entry per env id; the keys rl-zoo takes out before the
# algorithm's own: n_envs, n_timesteps, policy, normalize, env_wrapper; the rest go to PPO).
# The env's own arguments are not part of the format: rl-zoo takes them on its command line
# (--env-kwargs), the examples from their ENV_KWARGS (task depth_heading, dt 0.5 s, 200 steps).
#
#   python examples/ppo_vec_env.py --hyperparams hyperparams/ppo.yml --seconds 600
#       steps the 32 vehicles with the native vector env (remus_control.sb3_vec_env);
#   python -m rl_zoo3.train --algo ppo --env Remus100-v0 --gym-packages remus_env \
#       --conf-file hyperparams/ppo.yml \
#       --env-kwargs task:"'depth_heading'" dt:0.5 max_episode_steps:200
#       is rl-zoo's own reading of the same file (its DummyVecEnv of single envs, 7x slower).
#
# The values: those of examples/ppo_vec_env.py, which reached 186.7 of 200 after 120 CPU s
# (n_steps 128 x 32 envs = 4096 steps per update, minibatches of 512, 5 epochs, gamma 0.98
# for 100 s episodes at 0.5 s). Not tuned beyond that.
Remus100-v0:
  env_wrapper: remus_env.wrappers.TaskObservation
  normalize: true
  n_envs: 32
  n_timesteps: !!float 2e6
  policy: MlpPolicy
  n_steps: 128
  batch_size: 512
  n_epochs: 5
  gamma: 0.98
