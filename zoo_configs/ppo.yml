# SB3 PPO baseline on RecapReach-v0 with the dense reward: rl-zoo's MuJoCo-style settings, then the best of a small
# sweep (study/diagnoses/baseline_sweep.py, seed 0, 20k steps): n_envs 1 / n_steps 1024 reached 0.91 success vs 0.86
# (n_envs 4 / n_steps 512), 0.84 (gamma 0.95), 0.70 (n_epochs 20, gamma 0.95).
RecapReach-v0:
  n_timesteps: 50000
  policy: MlpPolicy
  env_kwargs: {reward_type: dense}
  n_envs: 1
  n_steps: 1024
  batch_size: 64
  gae_lambda: 0.95
  gamma: 0.98
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: 0.0003
  clip_range: 0.2
  normalize: true
  monitor_kwargs: dict(info_keywords=('is_success',))
