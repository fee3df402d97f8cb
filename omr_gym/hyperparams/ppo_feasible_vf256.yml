# rl-zoo3 hyperparameters for PPO that keeps the wheel limit by its action space, with a
# wider critic, on OMRPathFollow-v0 (docs/baselines.md, "Within the wheel limit: a wider
# critic (ppo_feasible_vf256)"):
#   python -m rl_zoo3.train --algo ppo --env OMRPathFollow-v0 --gym-packages omr_gym \
#     --conf-file "$(python -c 'import omr_gym.hyperparams as h; print(h.recipe("ppo_feasible_vf256"))')"
# ppo_feasible.yml (the feasible-speed action, near-path starts, magnitude features; its
# comments say why each) with one change: the value network is 256-256 (the policy stays
# 64-64). The critic fits costs-to-go from a start transient (errors of metres) down to the
# path (errors of millimetres), where what is left to learn, slowing from the limit to u_ref,
# is worth about 1-3 % of an episode's cost; with a 64-64 critic one seed in five kept the
# limit speed on the path.
# A policy trained with it is read on the feasible speed by harness.zoo.load_agent and
# evaluate.py --policy, from the run's saved env_wrapper (omr_gym.guard.FeasibleSpeedAgent).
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
  policy_kwargs: "dict(features_extractor_class=importlib.import_module('agents.features').ErrorLogFeatures, features_extractor_kwargs=dict(scale=1e-3, gain=0.145, magnitude=True), log_std_init=-1.0, ortho_init=True, activation_fn=nn.Tanh, net_arch=dict(pi=[64, 64], vf=[256, 256]))"
