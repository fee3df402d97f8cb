# rl-zoo3 hyperparameters for SAC on OMRPathFollow-v0 (docs/tuning.md):
#   python -m rl_zoo3.train --algo sac --env OMRPathFollow-v0 --gym-packages omr_gym \
#     --conf-file "$(python -c 'import omr_gym.hyperparams as h; print(h.recipe("sac"))')"
# action_scale unit: the squashed Gaussian's tanh spans [-1, 1], mapped onto u_R in
# [0, u_max]. The extended observation carries the curvature ahead and the largest feasible
# u_R. The path choice draws the eight, the default circle or a new random closed curve at
# every reset (random curves alone turn left almost everywhere and never as tightly as the
# eight, where the policies trained on them parked); training episodes end after 300 steps
# (truncated: the critic bootstraps), so a budget holds four times as many start transients.
# 4 sub-envs, 2 gradient steps per vector step (one per 2 env steps), learning rate 3e-4,
# 256-256 networks (with 64-64 the deterministic policy parked on a few held-out starts:
# held-out 1.15-1.46x MPC15 against 0.97-1.06x, for about twice the wall time).
# Only the reward is normalised (the stage costs are of order 1e-3): the observation is
# bounded and of order one, so the zip alone is the policy. docs/baselines.md: what it reaches.
OMRPathFollow-v0:
  env_kwargs:
    action_scale: unit
    observation: extended
    path: [eight, circle, random]
    max_episode_steps: 300
  n_envs: 4
  n_timesteps: !!float 1.2e5
  policy: MlpPolicy
  learning_rate: !!float 3e-4
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 2
  ent_coef: auto
  normalize: "{'norm_obs': False, 'norm_reward': True}"
  policy_kwargs: "dict(net_arch=[256, 256])"
