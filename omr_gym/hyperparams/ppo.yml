# rl-zoo3 hyperparameters for PPO on OMRPathFollow-v0 (docs/tuning.md):
#   python -m rl_zoo3.train --algo ppo --env OMRPathFollow-v0 --gym-packages omr_gym \
#     --conf-file "$(python -c 'import omr_gym.hyperparams as h; print(h.recipe("ppo"))')"
# action_scale unit: the action is in [-1, 1], mapped onto u_R in [0, u_max]; the Gaussian
# policy's initial mean 0 is u_R = 0.2 m/s = u_ref (the physical Box(0, 0.4) would start it
# at a standstill). The extended observation carries the path's curvature ahead and the
# largest feasible u_R, what a policy needs to slow down before a bend on any path. The path
# choice draws the eight, the default circle or a new random closed curve at every reset
# (random curves alone turn left almost everywhere and never as tightly as the eight);
# training episodes end after 300 steps (truncated: the value bootstraps), so a budget holds
# four times as many start transients, where most of the cost is. Only the reward is
# normalised (VecNormalize): the model zip alone is then the policy, with no statistics to
# carry (the observation is bounded and of order one). The learning rate decays linearly to 0
# over the budget (rl-zoo3's "lin_" schedule): at a constant rate the last model's paper cost
# moved by 5-10 % between checkpoints. docs/baselines.md: what it reaches.
OMRPathFollow-v0:
  env_kwargs:
    action_scale: unit
    observation: extended
    path: [eight, circle, random]
    max_episode_steps: 300
  n_envs: 8
  n_timesteps: !!float 1.6e6
  policy: MlpPolicy
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  normalize: "{'norm_obs': False, 'norm_reward': True}"
  policy_kwargs: "dict(log_std_init=-1.0, ortho_init=True, activation_fn=nn.Tanh, net_arch=dict(pi=[64, 64], vf=[64, 64]))"
