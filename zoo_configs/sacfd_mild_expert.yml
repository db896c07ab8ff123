# SACfD (sacfd.yml, dense reward) taught by the milder expert (ReachExpert noise 0.3 instead of 1.0).
# Run: python train.py --algo sacfd --env RecapReach-v0 -conf zoo_configs/sacfd_mild_expert.yml
RecapReach-v0:
  n_timesteps: 20000
  policy: MlpPolicy
  env_kwargs: {reward_type: dense}
  n_demo_episodes: 20
  demonstration_fraction: 0.5
  learning_starts: 0
  learning_rate: 0.0003
  batch_size: 256
  gamma: 0.95
  buffer_size: 100000
  policy_kwargs: dict(net_arch=[256, 256])
  env_wrapper:
    - sb3_recap.common.wrappers.InterventionWrapper:
        expert: sb3_recap.envs:ReachExpert
        expert_kwargs: {noise: 0.3}
        trigger: passive
  monitor_kwargs: dict(info_keywords=('is_success',))
