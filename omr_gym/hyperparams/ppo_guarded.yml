# rl-zoo3 hyperparameters for PPO trained behind the wheel-limit guard on OMRPathFollow-v0
# (docs/baselines.md, "Within the wheel limit"):
#   python -m rl_zoo3.train --algo ppo --env OMRPathFollow-v0 --gym-packages omr_gym \
#     --conf-file "$(python -c 'import omr_gym.hyperparams as h; print(h.recipe("ppo_guarded"))')"
# The shipped PPO recipe (ppo.yml) with every training env wrapped in
# omr_gym.guard.WheelLimitGuard: u_R is clamped to the largest feasible speed, so no wheel is
# ever commanded over q_max, and the policy learns what the guarded robot does. A policy
# trained behind the guard acts behind it (benchmarks/baselines.py rates it so, from this
# file's env_wrapper). No penalty on the guard's excess: the pilots with one (w = 0.02, 0.2,
# 1.0 per m/s) cost more on the paper scenario and on the held-out starts. Every pilot,
# with or without a penalty, drives near the limit (0.28-0.31 m/s) after the start
# transient where MPC15 drives u_ref = 0.2 m/s: that steady-state speed cost is all of the
# remaining held-out gap to MPC15 (docs/baselines.md has the numbers).
OMRPathFollow-v0:
  env_kwargs:
    action_scale: unit
    observation: extended
    path: [eight, circle, random]
    max_episode_steps: 300
  env_wrapper: omr_gym.guard.WheelLimitGuard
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
