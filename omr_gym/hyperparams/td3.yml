# rl-zoo3 hyperparameters for TD3 on OMRPathFollow-v0 (docs/tuning.md):
#   python -m rl_zoo3.train --algo td3 --env OMRPathFollow-v0 --gym-packages omr_gym \
#     --conf-file "$(python -c 'import omr_gym.hyperparams as h; print(h.recipe("td3"))')"
# action_scale unit: the actor's tanh spans [-1, 1], mapped onto u_R in
# [0, u_max]. The extended observation carries the curvature ahead and the largest feasible
# u_R. The path choice draws the eight, the default circle or a new random closed curve at
# every reset (random curves alone turn left almost everywhere and never as tightly as the
# eight, where the policies trained on them parked); training episodes end after 300 steps
# (truncated: the critic bootstraps), so a budget holds four times as many start transients.
# 4 sub-envs, 2 gradient steps per vector step (one per 2 env steps), learning rate 3e-4.
# Only the reward is normalised (the stage costs are of order 1e-3): the observation is
# bounded and of order one, so the zip alone is the policy. docs/baselines.md: what it reaches.
OMRPathFollow-v0:
  env_kwargs:
    action_scale: unit
    observation: extended
    path: [eight, circle, random]
    max_episode_steps: 300
  n_envs: 4
  n_timesteps: !!float 2.4e5
  policy: MlpPolicy
  learning_rate: !!float 3e-4
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 2
  noise_type: normal
  noise_std: 0.1
  normalize: "{'norm_obs': False, 'norm_reward': True}"
  policy_kwargs: "dict(net_arch=[64, 64])"
