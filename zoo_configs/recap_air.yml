# RECAP + active intervention requests, trajectory labels. Run: python train.py --algo recap --env RecapReach-v0 -conf zoo_configs/recap_air.yml
RecapReach-v0:
  n_timesteps: 20000
  policy: MlpPolicy
  expert: sb3_recap.envs:ReachExpert
  expert_kwargs: {noise: 1.0}
  labeling: trajectory
  intervention: requests
  env_wrapper:
    - sb3_recap.common.wrappers.InterventionWrapper:
        expert: sb3_recap.envs:ReachExpert
        expert_kwargs: {noise: 1.0}
        trigger: requests
  monitor_kwargs: dict(info_keywords=('is_success',))
