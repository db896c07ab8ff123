# SB3 SAC baseline on RecapReach-v0 with the dense reward: rl-zoo's MuJoCo-style settings, then the best of a small
# sweep (study/diagnoses/baseline_sweep.py, seed 0, 20k steps): batch 512 + gamma 0.95 reached 0.98 success, vs 0.66
# (batch 256, gamma 0.98), 0.94 (gamma 0.95) and 0.93 (learning_rate 0.001). Batch 256 + gamma 0.95 is used: a
# gradient step at batch 512 costs 1.6x one at 256 here (21 vs 35 steps/s on one core), and the study's SAC runs
# must fit its hour; the 4-point difference is one seed's.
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
