# rl-zoo3 hyperparameters for PPO that keeps the wheel limit by its action space, on
# OMRPathFollow-v0 (docs/baselines.md, "Within the wheel limit: the feasible-speed recipe"):
#   python -m rl_zoo3.train --algo ppo --env OMRPathFollow-v0 --gym-packages omr_gym \
#     --conf-file "$(python -c 'import omr_gym.hyperparams as h; print(h.recipe("ppo_feasible"))')"
# The shipped PPO recipe (ppo.yml) with three changes, each aimed at what ppo_guarded could
# not learn: slowing to u_ref once on the path, where MPC15 does and which is worth ~3 % on
# the held-out starts.
# - omr_gym.guard.FeasibleSpeedAction: the action in [-1, 1] is u_R from 0 to the largest
#   feasible speed at the state, so no action exceeds the limit (the raw policy is within it)
#   and "at the limit" is the action 1 everywhere. Behind WheelLimitGuard every action over
#   the state's limit had the same effect: a plateau without a gradient toward u_ref.
# - omr_gym.starts.NearPathStarts (share 0.5): half the training episodes start with the
#   lateral and heading errors scaled by a log-uniform factor in [1e-3, 1], so the on-path
#   regime is in the training return and not a fraction of a percent of it.
# - agents.features.ErrorLogFeatures with magnitude=True: the network also sees
#   0.145 log(1 + |e| / 1e-3) of x_e, y_e, theta_e (about 1 at 1 m), so "every error small" is one
#   half-space of its inputs. The observation and the zip's variant stay "extended".
# A policy trained with it is read on the feasible speed: harness.zoo.load_agent and
# evaluate.py --policy do so from the run's saved env_wrapper (omr_gym.guard.FeasibleSpeedAgent).
OMRPathFollow-v0:
  env_kwargs:
    action_scale: unit
    observation: extended
    path: [eight, circle, random]
    max_episode_steps: 300
  env_wrapper:
    - omr_gym.starts.NearPathStarts:
        share: 0.5
    - omr_gym.guard.FeasibleSpeedAction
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
  policy_kwargs: "dict(features_extractor_class=importlib.import_module('agents.features').ErrorLogFeatures, features_extractor_kwargs=dict(scale=1e-3, gain=0.145, magnitude=True), log_std_init=-1.0, ortho_init=True, activation_fn=nn.Tanh, net_arch=dict(pi=[64, 64], vf=[64, 64]))"
