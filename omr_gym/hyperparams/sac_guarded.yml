# rl-zoo3 hyperparameters for SAC trained behind the wheel-limit guard on OMRPathFollow-v0
# (docs/baselines.md, "Within the wheel limit"): a pilot, one seed, not a result.
#   python -m rl_zoo3.train --algo sac --env OMRPathFollow-v0 --gym-packages omr_gym \
#     --conf-file "$(python -c 'import omr_gym.hyperparams as h; print(h.recipe("sac_guarded"))')"
# The shipped SAC recipe (sac.yml) with every training env wrapped in
# omr_gym.guard.WheelLimitGuard with a penalty of 0.2 per m/s on the guard's excess (how far
# over q_max the unguarded command's peak wheel would have been), and rated behind the same
# guard. Seed 1000 cost 1.011x MPC15 on the paper scenario but 1.069x on the held-out starts,
# and its training took 2045 s of wall time (1339 s of CPU) under a load of about 5.
OMRPathFollow-v0:
  env_kwargs:
    action_scale: unit
    observation: extended
    path: [eight, circle, random]
    max_episode_steps: 300
  env_wrapper:
    - omr_gym.guard.WheelLimitGuard:
        penalty: 0.2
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
