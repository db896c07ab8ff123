# SB3 PPO baseline on RecapReach-v0 with the dense reward; rl-zoo's MuJoCo-style settings, not tuned here.
RecapReach-v0:
  n_timesteps: 50000
  policy: MlpPolicy
  env_kwargs: {reward_type: dense}
  n_envs: 4
  n_steps: 512
  batch_size: 64
  gae_lambda: 0.95
  gamma: 0.98
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: 0.0003
  clip_range: 0.2
  normalize: true
  monitor_kwargs: dict(info_keywords=('is_success',))
