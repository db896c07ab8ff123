# SB3 SAC baseline on RecapReach-v0 with the dense reward: rl-zoo's MuJoCo-style settings, then the best of a small
# sweep (benchmarks/baseline_sweep.py, seed 0, 20k steps): gamma 0.95 reached 0.94 success vs 0.66 with gamma 0.98
# and 0.93 with learning_rate 0.001 (gamma 0.98).
RecapReach-v0:
  n_timesteps: 50000
  policy: MlpPolicy
  env_kwargs: {reward_type: dense}
  learning_starts: 1000
  learning_rate: 0.0003
  batch_size: 256
  gamma: 0.95
  buffer_size: 100000
  policy_kwargs: dict(net_arch=[256, 256])
  monitor_kwargs: dict(info_keywords=('is_success',))
