# SACfD on the same information as RECAP (its step-count reward) with active intervention requests instead of a
# passive human: the robot asks when its critics disagree (u = Var_i Q_i(s, a)) above the quantile that makes
# target_request_rate of the recent steps ask; everything else as sacfd_step_count.yml.
# Run: python train.py --algo sacfd --env RecapReach-v0 -conf zoo_configs/sacfd_requests.yml
RecapReach-v0:
  n_timesteps: 20000
  policy: MlpPolicy
  env_kwargs: {reward_type: recap}
  n_demo_episodes: 20
  demonstration_fraction: 0.5
  intervention: requests
  target_request_rate: 0.02
  learning_starts: 0
  learning_rate: 0.0003
  batch_size: 256
  gamma: 0.95
  buffer_size: 100000
  policy_kwargs: dict(net_arch=[256, 256])
  env_wrapper:
    - sb3_recap.common.wrappers.InterventionWrapper:
        expert: sb3_recap.envs:ReachExpert
        expert_kwargs: {noise: 1.0}
        trigger: requests
  monitor_kwargs: dict(info_keywords=('is_success',))
